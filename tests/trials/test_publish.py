"""Published runs: a run kept as evidence (compacted, gzip'd) gives the same report as the run itself."""

from __future__ import annotations

import pytest

from qfaap.trials.config import SimTrialsConfig
from qfaap.trials.report import build_report, load_run
from qfaap.trials.session import run_sim_trials
from qfaap.trials.store import TrialsError, TrialStore, compact_record, publish_run


def test_compaction_drops_only_what_no_table_reads():
    rec = {"key": "ch-rate/0/0", "status": "error", "error": "boom", "traceback": "Traceback ...",
           "methods": {"qfaap": {"label": "other", "robot": {"position": [1, 2, 3], "yaw": 0.1, "stroke": 0.02,
                                                             "depth": 0.6, "camera_point": [0, 0, 0.6]},
                                 "contacts": [{"robot_link": "a"}, {"robot_link": "b"}, {"robot_link": "c"}]}}}
    out = compact_record(rec)
    assert "traceback" not in out and out["error"] == "boom"
    res = out["methods"]["qfaap"]
    assert res["robot"] == {"position": [1, 2, 3], "yaw": 0.1, "stroke": 0.02, "depth": 0.6}
    assert [c["robot_link"] for c in res["contacts"]] == ["a", "b"]
    assert rec["methods"]["qfaap"]["robot"]["camera_point"] == [0, 0, 0.6]   # the input is left alone


@pytest.mark.slow
@pytest.mark.parametrize("protocol", ["nd-acc", "ch-rate"])
def test_a_published_run_reports_as_the_run_and_its_bytes_repeat(tiny_assets, tmp_path, protocol):
    checkpoint, patch = tiny_assets
    cfg = SimTrialsConfig(protocol=protocol, checkpoint=str(checkpoint), patch=str(patch), pairs=1, scenes=1,
                          trials=2, objects_per_scene=4, pqgd_iters=1, workers=0, methods=["original", "recommended"],
                          min_quality=float("-inf"), out=str(tmp_path / "run"))
    run_sim_trials(cfg)
    kept = publish_run(tmp_path / "run", tmp_path / "kept", "qfaap sim-trials ... (the test)")
    assert sorted(p.name for p in kept.iterdir()) == ["made_by.txt", "run.json", "trials.jsonl.gz"]
    original, published = load_run(tmp_path / "run", "the run"), load_run(kept, "the run")
    assert build_report([published]).markdown() == build_report([original]).markdown()
    first = (kept / "trials.jsonl.gz").read_bytes()
    publish_run(tmp_path / "run", tmp_path / "again", "qfaap sim-trials ... (the test)")
    assert (tmp_path / "again" / "trials.jsonl.gz").read_bytes() == first
    with pytest.raises(TrialsError, match="compressed log"):
        TrialStore(kept / "trials.jsonl.gz").append({"key": "x"})
