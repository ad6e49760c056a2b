"""scripts/real_cornell.py: one row per scored image and checkpoint, each checkpoint labelled by its path as given,
and the report rebuilt from its CSV alone."""

from __future__ import annotations

import csv

from helpers import load_script, write_tiny_assets


def test_rows_carry_the_checkpoint_path_and_only_the_asked_ids(toy_cornell_root, tmp_path):
    runs = []
    for name in ("a", "b"):   # two runs' checkpoints with the same file name
        (tmp_path / name).mkdir()
        runs.append(write_tiny_assets(tmp_path / name, input_size=48)[0])
    script = load_script("real_cornell")
    ids = sorted(p.name[:7] for p in toy_cornell_root.rglob("pcd*r.png"))
    first, last = ids[2], ids[5]
    out = tmp_path / "report.md"
    for checkpoints in ([runs[0]], runs):   # a label does not depend on what else is scored
        assert script.main(["--root", str(toy_cornell_root), "--ids", first, last, "--checkpoint",
                            *map(str, checkpoints), "--out", str(out)]) == 0
        rows = list(csv.DictReader(open(out.with_suffix(".csv"), newline="")))
        assert [(r["checkpoint"], r["id"]) for r in rows] == [(p.as_posix(), i) for p in checkpoints
                                                              for i in ids[2:6]]
    text = out.read_text()
    assert f"## {runs[0].as_posix()} on {toy_cornell_root} ({first}-{last}) (4 images)" in text
    rebuilt = tmp_path / "again.md"
    assert script.main(["--from-csv", str(out.with_suffix(".csv")), "--out", str(rebuilt)]) == 0
    assert rebuilt.read_text().split("\n", 3)[3] == text.split("\n", 3)[3]   # all but the made-by line
