#!/usr/bin/env python3
"""Keep a finished sim-trials run as published evidence (``qfaap.trials.store.publish_run``) and say which report
it belongs to, so ``scripts/results/regenerate.sh`` can rebuild that report from the kept runs alone.

    python scripts/results/keep.py runs/results/grconvnet/nd_acc/margin0 docs/results/grconvnet/runs/nd_acc_margin0 \\
        --report nd_acc --title "ND-ACC ..." --name "margin 0 px" --order 0 --made-by "qfaap sim-trials ..."

Writes ``DEST/{trials.jsonl.gz, run.json, made_by.txt, report.json}``; ``report.json`` lists the reports the
run is a column of: each report's name (its file, ``<DEST's grandparent>/<report>.md``), title, this run's column
name and place, trials-report options of the report (``--baseline``) and the script that made the run. Keeping a run that is already kept
there under another report adds that report (one copy of the log serves several reports).
"""

from __future__ import annotations

import argparse
import json
import sys

from qfaap.fileio import atomic_write_text
from qfaap.trials.store import publish_run


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("src", help="the finished run folder (trials.jsonl, run.json)")
    ap.add_argument("dest", help="docs/results/<model>/runs/<name>")
    ap.add_argument("--report", required=True, help="the report it is a column of (docs/results/<model>/<report>.md)")
    ap.add_argument("--title", required=True)
    ap.add_argument("--name", required=True, help="its column name in the report")
    ap.add_argument("--order", type=int, default=0, help="its place among the report's runs")
    ap.add_argument("--baseline", default=None, help="trials-report --baseline of the report")
    ap.add_argument("--made-by", required=True, help="the command that made the run")
    ap.add_argument("--script", default=None, help="the script that ran that command (scripts/results/*.sh)")
    args = ap.parse_args(argv)
    dest = publish_run(args.src, args.dest, args.made_by)
    spec = {"report": args.report, "title": args.title, "name": args.name, "order": args.order,
            "baseline": args.baseline, "script": args.script}
    index = dest / "report.json"
    specs = json.loads(index.read_text()) if index.is_file() else []
    specs = [s for s in specs if s["report"] != args.report] + [spec]
    atomic_write_text(index, json.dumps(sorted(specs, key=lambda s: s["report"]), indent=1) + "\n")
    print(f"kept {args.src} as {dest} (report {args.report!r}, column {args.name!r})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
