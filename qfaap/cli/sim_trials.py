"""``qfaap sim-trials``: ND-ACC (Table VIII) and CH-Rate (Table IX) on the simulated cobot."""

from __future__ import annotations

import argparse


def register(subparsers, name: str, help_text: str) -> None:
    from ..config import add_config_args
    from ..trials.config import SimTrialsConfig

    p = subparsers.add_parser(
        name, help=help_text,
        description="Run the paper's robot protocols in PyBullet. nd-acc: object pairs x trials, the hand "
                    "touches the object the original model rates highest, success = the grasp centre on the "
                    "other object; the pair's objects lie --pair-gap-cm apart (their free gap; 'none': the old "
                    "6-11 cm centre-distance layout). ch-rate: clutter scenes x trials, the robot executes each "
                    "method's grasp, each from the scene rebuilt in a fresh client, a collision = any robot-hand "
                    "contact, over the executed grasps (no grasp, no depth or out of reach: not executed, counted "
                    "apart). Every record holds the simulator's truth: the smallest distance to the hand of the "
                    "robot's end (gripper, wrist camera, link 6) over the grasp's approach, closing and lift "
                    "(robot_hand_mm) and which objects are free of the hand; the report's safety table "
                    "reads it. Results stream to RUN/trials.jsonl one trial at a "
                    "time; --resume continues an interrupted run; the report (as qfaap trials-report) ends the "
                    "run. --shard I/N runs every N-th trial (a SLURM array or Kubernetes indexed job spreads a "
                    "study over machines); --merge RUN_DIR ... --out DIR joins the shards. "
                    "Example: qfaap sim-trials --protocol nd-acc "
                    "--checkpoint model.pt --patch aqp.png --out runs/nd --workers 2")
    add_config_args(p, SimTrialsConfig)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..config import config_from_args
    from ..trials.config import SimTrialsConfig
    from ..trials.session import run_sim_trials

    # the library runs the trials (or, with --merge, joins the shards), writes the tables and RUN/report/
    result = run_sim_trials(config_from_args(SimTrialsConfig, args), log=lambda s: print(s, flush=True))
    run_dir, report = result["run_dir"], result["report"]
    if report is not None:
        print()
        print(report.text())
    where = f"report: {run_dir / 'report' / 'report.md'}" if report is not None else "report: none (no trials)"
    print(f"tables: {run_dir / 'table.md'} (and .csv); {where}; trials: {run_dir / 'trials.jsonl'}")
    return 0
