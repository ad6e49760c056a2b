#!/usr/bin/env python3
"""Rebuild every results file and every quoted table from the committed evidence; no simulation, no model.

* ``<docs>/<model>/<report>.md`` for each report the kept runs under ``<docs>/<model>/runs/*/`` name (their
  ``report.json``, written by ``scripts/results/keep.py``): ``trials-report`` over those runs, in their order,
  with their column names, titles and the commands that made them;
* ``<docs>/real/*.md`` from the committed per-image CSVs and eval tables (``scripts/real_cornell.py
  --from-csv``, ``scripts/results/aqp_report.py``) and ``real_hands.md`` from its summary CSV
  (``scripts/results/real_hands.py --from-csv``), as ``<docs>/sim2real/hands_kfold.md`` (the folds' models);
* ``<docs>/sim2real/levers.md`` and ``real_dev.md``, ``levers_kfold.md`` and ``real_kfold_*.md`` from their CSVs
  (``scripts/results/levers.py report``, ``scripts/real_cornell.py --from-csv``);
* the quoted tables in README.md and docs/*.md (``scripts/results/quote.py``).

``bash scripts/results/regenerate.sh`` runs it; CI runs it and fails when a committed file changes.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def report_groups(docs: Path) -> dict[Path, list[tuple[dict, Path]]]:
    """``{<docs>/<model>/<report>.md: [(spec, run folder), ...] in order}`` from the kept runs' report.json."""
    groups: dict[Path, list[tuple[dict, Path]]] = {}
    for spec_file in sorted(docs.glob("*/runs/*/report.json")):
        for spec in json.loads(spec_file.read_text()):
            out = spec_file.parents[2] / f"{spec['report']}.md"
            groups.setdefault(out, []).append((spec, spec_file.parent))
    return {out: sorted(runs, key=lambda sr: (sr[0]["order"], sr[0]["name"])) for out, runs in groups.items()}


def made_by_note(spec: dict, run: Path) -> str:
    """``NAME: made by `bash SCRIPT`, which ran `COMMAND``` (without the script where the spec names none)."""
    command = (run / "made_by.txt").read_text().strip()
    script = f"`bash {spec['script']}`, which ran " if spec.get("script") else ""
    return f"{spec['name']}: made by {script}`{command}`"


def trials_report(out: Path, runs: list[tuple[dict, Path]], qfaap: list[str]) -> None:
    """``qfaap trials-report`` over ``runs`` into ``out`` (its Markdown)."""
    spec = runs[0][0]
    notes = [made_by_note(spec, run) for spec, run in runs]
    notes.append("Regenerated from the kept trial logs by `bash scripts/results/regenerate.sh`.")
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [*qfaap, "trials-report", *(str(d.relative_to(ROOT) if d.is_relative_to(ROOT) else d) for _, d in runs),
               "--names", *(s["name"] for s, _ in runs), "--title", spec["title"], "--note", *notes, "--out", tmp]
        if spec.get("baseline"):
            cmd += ["--baseline", spec["baseline"]]
        subprocess.run(cmd, check=True, cwd=ROOT, stdout=subprocess.DEVNULL)
        shutil.copyfile(Path(tmp) / "report.md", out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--docs", default=str(ROOT / "docs" / "results"), help="the results folder (default docs/results)")
    ap.add_argument("--no-quotes", action="store_true", help="leave README.md and docs/*.md alone")
    args = ap.parse_args(argv)
    docs = Path(args.docs).resolve()
    qfaap = [sys.executable, "-m", "qfaap"]
    for out, runs in report_groups(docs).items():
        trials_report(out, runs, qfaap)
        print(f"{out.relative_to(ROOT) if out.is_relative_to(ROOT) else out}: {len(runs)} run(s)")
    real = docs / "real"
    for csv in sorted(real.glob("cornell*.csv")):
        key = csv.stem[len("cornell_"):] if csv.stem.startswith("cornell_") else csv.stem
        cmd = [sys.executable, str(ROOT / "scripts" / "real_cornell.py"), "--from-csv", str(csv),
               "--out", str(csv.with_suffix(".md"))]
        if (real / f"authors_{key}.json").is_file():   # the authors' own code on the same images
            cmd += ["--authors", str(real / f"authors_{key}.json")]
        subprocess.run(cmd, check=True, cwd=ROOT, stdout=subprocess.DEVNULL)
        print(f"{csv.with_suffix('.md').relative_to(ROOT)}")
    # scripts/results/real_hands.sh's summaries: the shipped models', and the cross-validation folds' models'
    for hands in (real / "real_hands.csv", docs / "sim2real" / "hands_kfold.csv"):
        if not hands.is_file():
            continue
        md = hands.with_suffix(".md")
        subprocess.run([sys.executable, str(ROOT / "scripts" / "results" / "real_hands.py"), "--from-csv",
                        str(hands), "--out", str(md)], check=True, cwd=ROOT, stdout=subprocess.DEVNULL)
        print(md.relative_to(ROOT) if md.is_relative_to(ROOT) else md)
    if (real / "aqp_metrics.csv").is_file():
        subprocess.run([sys.executable, str(ROOT / "scripts" / "results" / "aqp_report.py"), "--out",
                        str(real / "aqp_cornell.md")], check=True, cwd=ROOT, stdout=subprocess.DEVNULL)
        print(f"{(real / 'aqp_cornell.md').relative_to(ROOT)}")
    for table, kfold in (("levers", False), ("levers_kfold", True)):
        levers = docs / "sim2real" / f"{table}.csv"
        if not levers.is_file():
            continue
        subprocess.run([sys.executable, str(ROOT / "scripts" / "results" / "levers.py"), "report", "--csv",
                        str(levers), "--out", str(levers.with_suffix(".md")), *(["--kfold"] if kfold else [])],
                       check=True, cwd=ROOT)
        print(f"{levers.with_suffix('.md').relative_to(ROOT)}")
    for real_dev in sorted((docs / "sim2real").glob("real_*.csv")):
        subprocess.run([sys.executable, str(ROOT / "scripts" / "real_cornell.py"), "--from-csv", str(real_dev),
                        "--out", str(real_dev.with_suffix(".md"))], check=True, cwd=ROOT, stdout=subprocess.DEVNULL)
    if not args.no_quotes:
        pages = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
        subprocess.run([sys.executable, str(ROOT / "scripts" / "results" / "quote.py"), *map(str, pages)],
                       check=True, cwd=ROOT)
    return 0


if __name__ == "__main__":
    sys.exit(main())
