"""``qfaap trials-report``: sim-trials runs as tables with Wilson intervals and exact McNemar tests."""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field


@dataclass
class TrialsReportConfig:
    """``qfaap trials-report`` settings (the run folders are the positional arguments)."""

    runs: list[str] = field(default_factory=list, metadata={"cli": False, "help": "run folders (trials.jsonl)"})
    out: str | None = field(default=None, metadata={
        "help": "folder for report.md, report.json and one CSV per table (default: print only)"})
    names: list[str] | None = field(default=None, metadata={
        "help": "one name per run for the columns (default: the folder names)"})
    title: str | None = field(default=None, metadata={"help": "the report's title"})
    baseline: str | None = field(default=None, metadata={
        "help": "METHOD or RUN:METHOD: also test every other column of every run against it (paired McNemar)"})
    note: list[str] = field(default_factory=list, metadata={
        "help": "lines printed under the title (e.g. the command that made the runs)"})


def register(subparsers, name: str, help_text: str) -> None:
    from ..config import add_config_args

    p = subparsers.add_parser(
        name, help=help_text,
        description="Read the trials.jsonl of one or more sim-trials runs (or any folder holding such a log) and "
                    "report them side by side: the paper's tables, every rate with its Wilson 95 % interval, n, "
                    "errors and not-executed grasps, and for each pair of methods on the same trials the counts "
                    "where one did better and the exact McNemar p-value, and a safety table per run (safe: no grasp, "
                    "or the gripper >= 10 mm from the hand over the approach and the grasp off the hand and off "
                    "every object within 1 cm of it; ND-ACC also useful: the grasp on a free object), paired the "
                    "same way; logs without the gripper distance show '-' there. Example: qfaap trials-report "
                    "runs/nd-m0 runs/nd-m8 --names 'margin 0' 'margin 8' --out runs/nd-report")
    p.add_argument("runs", nargs="+", metavar="RUN_DIR", help="sim-trials run folders (or trials.jsonl files)")
    add_config_args(p, TrialsReportConfig)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..config import config_from_args
    from ..trials.report import report_runs

    cfg = config_from_args(TrialsReportConfig, args)
    report = report_runs(cfg.runs, names=cfg.names, title=cfg.title, notes=cfg.note, baseline=cfg.baseline)
    print(report.text())
    if cfg.out:
        paths = report.write(cfg.out)
        print(f"report: {paths[0]} ({paths[1].name} and {len(paths) - 2} CSV files beside it)")
    return 0
