import json
from pathlib import Path

import pytest
from helpers import load_script, write_tiny_assets

pytest.importorskip("pybullet")



def test_probe_ceiling_runs_every_condition_on_the_sim_trials_scenes(tmp_path, capsys):
    ckpt, png = write_tiny_assets(tmp_path, input_size=228, patch_side=32)
    out = tmp_path / "ceiling"
    assert load_script("probe_ceiling").main(["--checkpoint", str(ckpt), "--patch", str(png), "--pairs", "1",
                                              "--trials", "2", "--steps", "2", "--pqgd-iters", "1",
                                              "--out", str(out)]) == 0
    records = [json.loads(line) for line in (out / "trials.jsonl").read_text().splitlines()]
    assert [r["key"] for r in records] == ["nd-acc/0/0", "nd-acc/0/1"]
    for r in records:
        assert set(r["methods"]) == {"original-sz", "qfaap", "band", "oracle-suppress", "oracle-promote", "repel"}
        # every condition zeroes the hand (and margin), so none may choose it
        assert all(c["label"] != "hand" for c in r["methods"].values())
    table = (out / "table.md").read_text()
    assert "| oracle-promote |" in table and "2 trials" in table
    assert "oracle-promote" in capsys.readouterr().out
    # trials-report reads the probe's folder: each condition's ND-ACC, compared pairwise on the same trials
    from qfaap.trials.report import build_report, load_run

    rep = build_report([load_run(out)])
    rates = {e["method"]: e for e in rep.data["rates"]}
    assert list(rates) == ["original-sz", "qfaap", "band", "oracle-suppress", "oracle-promote", "repel"]
    for cond, e in rates.items():
        assert e["n"] == 2 and e["k"] == sum(r["methods"][cond]["label"] == "other" for r in records)
    assert len(rep.data["comparisons"]) == 15 and all(c["n"] == 2 for c in rep.data["comparisons"])


def test_probe_ceiling_resumes_from_its_log_and_refuses_other_settings(tmp_path):
    ckpt, png = write_tiny_assets(tmp_path, input_size=228, patch_side=32)
    out = tmp_path / "ceiling"

    def args(trials: int, steps: int = 1) -> list[str]:
        return ["--checkpoint", str(ckpt), "--patch", str(png), "--pairs", "1", "--trials", str(trials),
                "--steps", str(steps), "--pqgd-iters", "1", "--conditions", "original-sz", "repel", "--out", str(out)]

    probe = load_script("probe_ceiling")
    assert probe.main(args(1)) == 0
    first = (out / "trials.jsonl").read_text()
    assert probe.main(args(2)) == 0
    lines = (out / "trials.jsonl").read_text().splitlines()
    # the finished trial is kept byte for byte (not run again); only the new one is appended
    assert len(lines) == 2 and lines[0] + "\n" == first
    assert json.loads(lines[1])["key"] == "nd-acc/0/1"
    assert "2 trials" in (out / "table.md").read_text()
    with pytest.raises(SystemExit, match="steps"):
        probe.main(args(2, steps=3))


def test_a_run_with_more_conditions_adds_only_the_missing_ones_to_finished_trials(tmp_path):
    ckpt, png = write_tiny_assets(tmp_path, input_size=228, patch_side=32)
    out = tmp_path / "ceiling"

    def args(*conditions: str) -> list[str]:
        return ["--checkpoint", str(ckpt), "--patch", str(png), "--pairs", "1", "--trials", "1", "--steps", "1",
                "--pqgd-iters", "1", "--conditions", *conditions, "--out", str(out)]

    probe = load_script("probe_ceiling")
    assert probe.main(args("original-sz")) == 0
    # mark the finished condition: a rerun of it would write the real label back
    first = json.loads((out / "trials.jsonl").read_text())
    first["methods"]["original-sz"]["label"] = "marker"
    (out / "trials.jsonl").write_text(json.dumps(first) + "\n")
    assert probe.main(args("original-sz", "repel")) == 0
    lines = (out / "trials.jsonl").read_text().splitlines()
    assert len(lines) == 2   # the fuller record supersedes the first one (the store keeps a key's last line)
    merged = json.loads(lines[1])
    assert merged["key"] == first["key"] and set(merged["methods"]) == {"original-sz", "repel"}
    # the finished condition is carried over, not run again
    assert merged["methods"]["original-sz"] == first["methods"]["original-sz"]
    assert merged["methods"]["repel"]["label"] in ("other", "approached", "table", "hand", "none")
    assert merged["seconds"] >= first["seconds"]
    # a later run with fewer conditions reuses the record and keeps every condition the log holds in run.json
    assert probe.main(args("repel")) == 0
    assert len((out / "trials.jsonl").read_text().splitlines()) == 2
    assert json.loads((out / "run.json").read_text())["methods"] == ["original-sz", "repel"]


def test_summary_skips_the_nulls_a_resumed_log_holds():
    # a frame with no other object in view stores q_other = NaN, which trials.jsonl keeps as null
    probe = load_script("probe_ceiling")
    recs = [{"methods": {"band": {"label": "other", "q_approached": 0.5, "q_other": 0.7}}},
            {"methods": {"band": {"label": "approached", "q_approached": 0.9, "q_other": None}}},
            {"methods": {"band": {"label": "approached", "q_approached": 0.7, "q_other": 0.3}}}]
    args = probe.argparse.Namespace(seed=0, margin=8, band=24, steps=25, conditions=["band"])
    row = [line for line in probe.summarise(recs, args).splitlines() if line.startswith("| band |")][0]
    assert row.endswith("| 0.700 | 0.500 |")   # median of 0.5, 0.9, 0.7; of 0.7 and 0.3 (the null left out)


def test_two_shards_sharing_one_folder_equal_the_unsharded_probe(tmp_path):
    ckpt, png = write_tiny_assets(tmp_path, input_size=228, patch_side=32)
    probe = load_script("probe_ceiling")

    def args(out: Path, *extra: str) -> list[str]:
        return ["--checkpoint", str(ckpt), "--patch", str(png), "--pairs", "1", "--trials", "3", "--steps", "1",
                "--conditions", "original-sz", "band", "--out", str(out), *extra]

    whole, sharded = tmp_path / "whole", tmp_path / "sharded"
    assert probe.main(args(whole)) == 0
    assert probe.main(args(sharded, "--shard", "1/2")) == 0
    assert [json.loads(x)["key"] for x in (sharded / "trials.jsonl").read_text().splitlines()] == ["nd-acc/0/1"]
    assert not (sharded / "table.md").exists()   # a shard's table would cover a third of the trials
    assert probe.main(args(sharded, "--shard", "0/2")) == 0
    assert probe.main(args(sharded)) == 0        # nothing left to run: only the table of all three
    by_key = {}
    for folder in (whole, sharded):
        recs = [json.loads(x) for x in (folder / "trials.jsonl").read_text().splitlines()]
        by_key[folder.name] = {r["key"]: r["methods"] for r in recs}
        assert all(r["seconds"] > 0 for r in recs)
    assert by_key["sharded"] == by_key["whole"]
    assert (sharded / "table.md").read_text() == (whole / "table.md").read_text()
    with pytest.raises(SystemExit, match="I/N"):
        probe.main(args(sharded, "--shard", "2"))
