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
                    "other object. ch-rate: clutter scenes x trials, the robot executes each method's grasp, "
                    "a collision = any robot-hand contact, over the executed grasps (no grasp, no depth or out of "
                    "reach: not executed, counted apart). Results stream to RUN/trials.jsonl one trial at a "
                    "time; --resume continues an interrupted run; the report (as qfaap trials-report) ends the "
                    "run. --shard I/N runs every N-th trial (a SLURM array or Kubernetes indexed job spreads a "
                    "study over machines); --merge RUN_DIR ... --out DIR joins the shards. "
                    "Example: qfaap sim-trials --protocol nd-acc "
                    "--checkpoint model.pt --patch aqp.png --out runs/nd --workers 2")
    add_config_args(p, SimTrialsConfig)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..config import config_from_args
    from ..errors import ConfigError
    from ..trials.config import SimTrialsConfig
    from ..trials.report import build_report, load_run
    from ..trials.session import merge_runs, run_sim_trials

    cfg = config_from_args(SimTrialsConfig, args)
    if cfg.merge:
        if cfg.shard is not None or cfg.resume:
            raise ConfigError("--merge joins finished runs; it takes neither --shard nor --resume")
        result = merge_runs(cfg.merge, cfg.out, log=lambda s: print(s, flush=True))
        n_units = None   # the merged run.json holds the study's size
    else:
        result = run_sim_trials(cfg, log=lambda s: print(s, flush=True))
        n_units = cfg.pairs if cfg.protocol == "nd-acc" else cfg.scenes
    run_dir = result["run_dir"]
    # the same report as `qfaap trials-report RUN_DIR`, over this run's trials only
    report = build_report([load_run(run_dir, keys={r["key"] for r in result["records"]}, n_units=n_units)])
    report.write(run_dir / "report")
    print()
    print(report.text())
    print(f"tables: {run_dir / 'table.md'} (and .csv); report: {run_dir / 'report' / 'report.md'}; "
          f"trials: {run_dir / 'trials.jsonl'}")
    return 0
