"""Trials split across machines: --shard I/N runs every N-th trial, --merge joins the shards into one run."""

from __future__ import annotations

import json
import shutil

import pytest

from qfaap.cli import main
from qfaap.errors import ConfigError
from qfaap.trials.config import SimTrialsConfig
from qfaap.trials.protocols import make_tasks
from qfaap.trials.session import merge_runs, parse_shard, run_sim_trials, shard_tasks
from qfaap.trials.store import TrialsError, json_safe


def test_parse_shard():
    assert parse_shard(None) is None
    assert parse_shard("0/1") == (0, 1) and parse_shard("3/4") == (3, 4) and parse_shard(" 1 / 2 ") == (1, 2)
    for bad, why in [("3/2", "below N"), ("2/2", "below N"), ("-1/2", "I/N"), ("a/b", "I/N"), ("1/0", ">= 1"),
                     ("1", "I/N"), ("", "I/N"), ("1/2/3", "I/N"), ("1.0/2", "I/N")]:
        with pytest.raises(ConfigError, match=why) as exc:
            parse_shard(bad)
        assert repr(bad) in str(exc.value) and "\n" not in str(exc.value)


@pytest.mark.parametrize("n", [1, 2, 3, 4, 7, 40])
def test_shards_partition_the_run_evenly_and_keep_the_order(n):
    tasks = make_tasks("nd-acc", 3, 5, seed=9)
    shards = [shard_tasks(tasks, (i, n)) for i in range(n)]
    keys = [t.key for s in shards for t in s]
    assert sorted(keys) == sorted(t.key for t in tasks) and len(keys) == len(set(keys))   # each trial once
    sizes = [len(s) for s in shards]
    assert max(sizes) - min(sizes) <= 1
    for s in shards:   # a shard keeps the run's order and each task its index (the first K get pictures)
        assert [t.order for t in s] == sorted(t.order for t in s)
        assert all(t == tasks[t.order] for t in s)
    assert shard_tasks(tasks, None) == tasks


def _fake_run(folder, **changes):
    """A run folder as sim-trials writes it (run.json + trials.jsonl), with two finished trials."""
    folder.mkdir(parents=True)
    meta = {"protocol": "nd-acc", "seed": 0, "methods": ["original", "qfaap"],
            "policy": {"pqgd_iters": 5, "safety_margin_px": 0, "min_quality": 0.2, "grasp_depth": 0.015},
            "precision": "fp32", "checkpoint_sha256": "a" * 64, "patch_sha256": "b" * 64, "objects_per_scene": None,
            "segmenter": "sim", "onnx_sha256": None, "shard": [0, 2], "units": 1, "trials": 4}
    meta.update(changes)
    (folder / "run.json").write_text(json.dumps(meta))
    shard = meta["shard"] or [0, 1]
    recs = [{"key": f"nd-acc/0/{t}", "protocol": "nd-acc", "unit": 0, "trial": t, "status": "ok", "seconds": 1.0,
             "methods": {m: {"label": "other"} for m in meta["methods"]}}
            for t in range(meta["trials"]) if t % shard[1] == shard[0]]
    (folder / "trials.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs))
    return folder


def test_merge_refuses_runs_that_disagree(tmp_path):
    a = _fake_run(tmp_path / "a")
    for i, (key, value) in enumerate([("seed", 1), ("checkpoint_sha256", "c" * 64), ("methods", ["original"]),
                                      ("protocol", "ch-rate"), ("precision", "bf16"),
                                      ("policy", {"pqgd_iters": 1, "safety_margin_px": 0, "min_quality": 0.2,
                                                  "grasp_depth": 0.015})]):
        b = _fake_run(tmp_path / f"b{i}", shard=[1, 2], **{key: value})
        with pytest.raises(TrialsError, match=f"cannot merge .*b{i} with .*a: {key} is"):
            merge_runs([a, b], tmp_path / f"out{i}")
    # a run folder from before precisions were recorded ran fp32
    old = _fake_run(tmp_path / "old", shard=[1, 2])
    meta = json.loads((old / "run.json").read_text())
    del meta["precision"]
    (old / "run.json").write_text(json.dumps(meta))
    assert merge_runs([a, old], tmp_path / "ok")["missing"] == []
    with pytest.raises(TrialsError, match="not a sim-trials run folder"):
        merge_runs([a, tmp_path / "nothing"], tmp_path / "out-x")
    with pytest.raises(ConfigError, match="--out"):
        merge_runs([a], None)
    with pytest.raises(ConfigError, match="one of the runs"):
        merge_runs([a], a)


def test_merge_reports_missing_and_duplicate_trials(tmp_path):
    a = _fake_run(tmp_path / "a", trials=6, shard=[0, 3])
    b = _fake_run(tmp_path / "b", trials=6, shard=[1, 3])
    logged = []
    res = merge_runs([a, b, a], tmp_path / "out", log=logged.append)
    assert res["missing"] == ["nd-acc/0/2", "nd-acc/0/5"]           # shard 2/3 never ran
    assert res["duplicates"] == ["nd-acc/0/0", "nd-acc/0/3"]        # run a given twice
    assert [r["key"] for r in res["records"]] == [f"nd-acc/0/{t}" for t in (0, 1, 3, 4)]
    assert any("missing 2 trial(s): nd-acc/0/2, nd-acc/0/5" in line for line in logged)
    assert any("duplicate 2 trial(s)" in line for line in logged)
    meta = json.loads((tmp_path / "out" / "run.json").read_text())
    assert meta["shard"] is None and meta["trials"] == 6 and len(meta["merged_from"]) == 3
    with pytest.raises(TrialsError, match="already holds trials"):
        merge_runs([a, b], tmp_path / "out")


def test_merge_compares_the_resolved_precisions(tmp_path, capsys):
    a = _fake_run(tmp_path / "a")                                       # resolved fp32
    b = _fake_run(tmp_path / "b", shard=[1, 2], precision="bf16")     # resolved bf16 (auto on an AMX node)
    with pytest.raises(TrialsError) as exc:
        merge_runs([a, b], tmp_path / "out")
    msg = str(exc.value)
    assert "\n" not in msg and "precision is 'bf16' there but 'fp32'" in msg and str(a) in msg and str(b) in msg
    assert "--precision fp32 or bf16" in msg
    assert not (tmp_path / "out").exists()
    # a run.json that names no precision that ran cannot be compared
    c = _fake_run(tmp_path / "c", shard=[1, 2], precision="auto")
    with pytest.raises(TrialsError, match="records precision 'auto', not the one that ran"):
        merge_runs([a, c], tmp_path / "out")
    # equal resolved precisions merge, whatever the commands said (run.json holds only the resolved one)
    d = _fake_run(tmp_path / "d", shard=[1, 2], precision="fp32")
    assert json.loads((merge_runs([a, d], tmp_path / "ok")["run_dir"] / "run.json").read_text())["precision"] == "fp32"


def test_merge_conflicts_and_the_report_are_the_librarys(tmp_path):
    a = _fake_run(tmp_path / "a")
    b = _fake_run(tmp_path / "b", shard=[1, 2])
    for bad in (dict(shard="0/2"), dict(resume=True)):
        with pytest.raises(ConfigError, match="neither --shard nor --resume") as exc:
            run_sim_trials(SimTrialsConfig(merge=[str(a), str(b)], out=str(tmp_path / "m"), **bad))
        assert "\n" not in str(exc.value)
    assert not (tmp_path / "m").exists()
    # a merge from Python writes the tables and RUN/report/ as `qfaap sim-trials --merge` does
    res = run_sim_trials(SimTrialsConfig(merge=[str(a), str(b)], out=str(tmp_path / "m")))
    assert res["report"] is not None and "ND-ACC" in res["report"].text()
    assert (tmp_path / "m" / "report" / "report.md").read_text() == res["report"].markdown()
    assert (tmp_path / "m" / "table.md").is_file()
    assert merge_runs([a, b], tmp_path / "m2")["report"] is not None
    assert (tmp_path / "m2" / "report" / "report.md").is_file()


def _error_line(capsys, argv) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: "), err
    return err[0]


def test_cli_errors_are_one_line(tmp_path, capsys):
    (tmp_path / "model.pt").write_bytes(b"x")
    base = ["sim-trials", "--checkpoint", str(tmp_path / "model.pt"), "--methods", "original", "--workers", "0",
            "--out", str(tmp_path / "r")]
    assert "--shard '3/2'" in _error_line(capsys, base + ["--shard", "3/2"])
    assert "--shard '-1/2'" in _error_line(capsys, base + ["--shard=-1/2"])
    assert "--shard 'a/b'" in _error_line(capsys, base + ["--shard", "a/b"])
    a = _fake_run(tmp_path / "a")
    b = _fake_run(tmp_path / "b", shard=[1, 2], seed=7)
    c = _fake_run(tmp_path / "c", shard=[1, 2], checkpoint_sha256="c" * 64)
    merge = ["sim-trials", "--out", str(tmp_path / "m"), "--merge"]
    assert "seed is 7 there but 0" in _error_line(capsys, merge + [str(a), str(b)])
    assert "checkpoint_sha256 is" in _error_line(capsys, merge + [str(a), str(c)])
    assert "neither --shard" in _error_line(capsys, merge + [str(a), "--shard", "0/2"])


NEG_INF = -1e9


def _cfg(tiny_assets, out, **kw):
    model, patch = tiny_assets
    base = dict(checkpoint=str(model), patch=str(patch), out=str(out), workers=0, min_quality=NEG_INF,
                pqgd_iters=1, pairs=1, trials=3, methods=["original", "qfaap"], save_frames=2)
    base.update(kw)
    return SimTrialsConfig(**base)


def _strip(rec: dict) -> dict:
    return {k: v for k, v in json_safe(rec).items() if k not in ("seconds", "timing")}


@pytest.mark.slow
def test_two_shards_merged_equal_the_unsharded_run(tiny_assets, tmp_path, capsys):
    whole = run_sim_trials(_cfg(tiny_assets, tmp_path / "whole"))
    s0 = run_sim_trials(_cfg(tiny_assets, tmp_path / "s0", shard="0/2"))
    s1 = run_sim_trials(_cfg(tiny_assets, tmp_path / "s1", shard="1/2"))
    assert [r["key"] for r in s0["records"]] == ["nd-acc/0/0", "nd-acc/0/2"]
    assert [r["key"] for r in s1["records"]] == ["nd-acc/0/1"]
    assert json.loads((tmp_path / "s1" / "run.json").read_text())["shard"] == [1, 2]
    for res, d in ((s0, "s0"), (s1, "s1")):   # each shard records the precision it resolved, and its report
        assert json.loads((tmp_path / d / "run.json").read_text())["precision"] == res["precision"] == "fp32"
        assert (tmp_path / d / "report" / "report.md").read_text() == res["report"].markdown()
    # the first --save-frames trials' pictures come from whichever shard ran them
    assert sorted(p.name for p in (tmp_path / "s0" / "frames").iterdir()) == ["nd-acc_P1_t01.png"]
    assert sorted(p.name for p in (tmp_path / "s1" / "frames").iterdir()) == ["nd-acc_P1_t02.png"]

    assert main(["sim-trials", "--merge", str(tmp_path / "s1"), str(tmp_path / "s0"),
                 "--out", str(tmp_path / "merged")]) == 0
    printed = capsys.readouterr().out
    assert "merged 3 trial(s) of 3 from 2 run(s)" in printed and "ND-ACC" in printed and "missing" not in printed
    merged = [json.loads(x) for x in (tmp_path / "merged" / "trials.jsonl").read_text().splitlines()]
    assert len(merged) == len(whole["records"]) == 3
    for m, w in zip(merged, whole["records"]):   # trial for trial, in the run's order
        assert _strip(m) == _strip(w)
        assert {k: v["label"] for k, v in m["methods"].items()} == {k: v["label"] for k, v in w["methods"].items()}
        assert {k: v["grasp"] for k, v in m["methods"].items()} == {k: v["grasp"] for k, v in w["methods"].items()}
    assert (tmp_path / "merged" / "table.csv").read_text() == (tmp_path / "whole" / "table.csv").read_text()
    assert sorted(p.name for p in (tmp_path / "merged" / "frames").iterdir()) == [
        "nd-acc_P1_t01.png", "nd-acc_P1_t02.png"]
    meta = json.loads((tmp_path / "merged" / "run.json").read_text())
    whole_meta = json.loads((tmp_path / "whole" / "run.json").read_text())
    assert meta["shard"] is None and {k: meta[k] for k in whole_meta} == whole_meta
    assert "shard: null" in (tmp_path / "merged" / "config.yaml").read_text()

    # a shard resumes as the same shard only; its log is not touched by the merge
    with pytest.raises(TrialsError, match="it ran shard 0/2, now shard 1/2"):
        run_sim_trials(_cfg(tiny_assets, tmp_path / "s0", shard="1/2", resume=True))
    with pytest.raises(TrialsError, match="it ran shard 0/2, now the whole run"):
        run_sim_trials(_cfg(tiny_assets, tmp_path / "s0", resume=True))
    assert run_sim_trials(_cfg(tiny_assets, tmp_path / "s0", shard="0/2", resume=True))["ran"] == 0
    # a shard made with another seed is refused
    other = run_sim_trials(_cfg(tiny_assets, tmp_path / "seed1", shard="1/2", seed=1, trials=1))
    assert other["records"] == [] and other["report"] is None   # shard 1/2 of a one-trial run is empty
    assert not (tmp_path / "seed1" / "report").exists()
    with pytest.raises(TrialsError, match="seed is 1 there but 0"):
        merge_runs([tmp_path / "s0", tmp_path / "seed1"], tmp_path / "bad")
    shutil.rmtree(tmp_path / "bad", ignore_errors=True)


@pytest.mark.slow
def test_shards_merge_when_their_resolved_precisions_agree(tiny_assets, tmp_path, monkeypatch, capsys):
    """--precision auto on one shard, fp32 on the other: both ran fp32, so they are one study; a shard whose
    auto resolved to bf16 (a CPU with AMX: forced here) is refused with one line naming both."""
    import qfaap.runtime.precision as precision

    explicit = precision.resolve_precision

    def auto_resolves_to(value: str) -> None:   # what auto decides on this "machine" (run_sim_trials asks once)
        monkeypatch.setattr(precision, "resolve_precision",
                            lambda name, device=None: value if name == "auto" else explicit(name, device))

    auto_resolves_to("fp32")
    kw = dict(trials=2, methods=["original"], save_frames=0)
    s0 = run_sim_trials(_cfg(tiny_assets, tmp_path / "s0", shard="0/2", precision="auto", **kw))
    s1 = run_sim_trials(_cfg(tiny_assets, tmp_path / "s1", shard="1/2", precision="fp32", **kw))
    for res in (s0, s1):
        assert res["precision"] == "fp32"
        assert json.loads((res["run_dir"] / "run.json").read_text())["precision"] == "fp32"
    assert main(["sim-trials", "--merge", str(tmp_path / "s0"), str(tmp_path / "s1"),
                 "--out", str(tmp_path / "merged")]) == 0
    assert "merged 2 trial(s) of 2 from 2 run(s)" in capsys.readouterr().out
    assert json.loads((tmp_path / "merged" / "run.json").read_text())["precision"] == "fp32"
    assert (tmp_path / "merged" / "report" / "report.md").is_file()

    auto_resolves_to("bf16")   # a node with AMX, where the start-up timing chose bf16
    bf = run_sim_trials(_cfg(tiny_assets, tmp_path / "s1-bf16", shard="1/2", precision="auto", **kw))
    assert bf["precision"] == "bf16"
    assert json.loads((tmp_path / "s1-bf16" / "run.json").read_text())["precision"] == "bf16"
    line = _error_line(capsys, ["sim-trials", "--merge", str(tmp_path / "s0"), str(tmp_path / "s1-bf16"),
                                "--out", str(tmp_path / "bad")])
    assert "precision is 'bf16' there but 'fp32'" in line
    assert str(tmp_path / "s0") in line and str(tmp_path / "s1-bf16") in line
