"""The trials report: rates with Wilson intervals, paired McNemar tests, several runs side by side."""

from __future__ import annotations

import csv
import json

import pytest

from qfaap.cli import main
from qfaap.trials.report import build_report, load_run, run_from_records
from qfaap.trials.store import TrialsError, TrialStore


def _nd(trial, labels, seed=0, unit=0, status="ok"):
    return {"key": f"nd-acc/{unit}/{trial}", "protocol": "nd-acc", "unit": unit, "trial": trial, "seed": seed,
            "status": status, "objects": ["a", "b"], "methods": {m: {"label": lab} for m, lab in labels.items()}}


def _nd_run(n_both, n_a_only, n_b_only, n_neither, a="original-sz", b="qfaap", **kw):
    """Trials in blocks: both succeed, only A, only B, neither."""
    recs = []
    for kind, count in ((("other", "other"), n_both), (("other", "hand"), n_a_only),
                        (("approached", "other"), n_b_only), (("hand", "approached"), n_neither)):
        for _ in range(count):
            recs.append(_nd(len(recs), {a: kind[0], b: kind[1]}, **kw))
    return recs


def _table(report, name):
    return next(t for t in report.tables if t.name == name)


def test_one_run_rates_and_the_paired_test():
    # QFAAP better in 14 trials, original-SZ in 1: the example, p = 2 * 16 / 2^15
    run = run_from_records("m8", _nd_run(3, 1, 14, 2))
    rep = build_report([run])
    rates = {e["method"]: e for e in rep.data["rates"]}
    assert (rates["original-sz"]["k"], rates["original-sz"]["n"]) == (4, 20)
    assert (rates["qfaap"]["k"], rates["qfaap"]["n"]) == (17, 20)
    assert rates["qfaap"]["ci95"] == pytest.approx([0.6396, 0.9476], abs=1e-4)   # Wilson 17/20 by hand
    [c] = rep.data["comparisons"]
    assert (c["a"]["method"], c["b"]["method"], c["n"], c["a_better"], c["b_better"]) == ("original-sz", "qfaap",
                                                                                           20, 1, 14)
    assert c["p_value"] == pytest.approx(0.000977, abs=5e-7)
    paired = _table(rep, "nd-acc-paired")
    assert paired.rows == [["Original-SZ", "QFAAP", "20", "1", "14", "0.00098"]]
    side = _table(rep, "nd-acc-summary")
    assert side.rows == [["m8", "20 % [8-42] (4/20)", "85 % [64-95] (17/20)"]]
    # the paper's table is in it too
    assert _table(rep, "nd-acc").rows[1] == ["QFAAP ND-ACC", "17/20", "85", "64-95"]


def test_several_runs_pair_only_identical_trials(tmp_path):
    m0 = _nd_run(2, 4, 10, 4)                              # original-sz 6/20, qfaap 12/20
    m8 = _nd_run(2, 4, 10, 4)
    for r in m8[:10]:   # margin 8 changes qfaap's outcome in the first 10 trials
        r["methods"]["qfaap"]["label"] = "hand" if r["methods"]["qfaap"]["label"] == "other" else "other"
    other_seed = _nd_run(20, 0, 0, 0, seed=1)             # other trials: must not pair with either
    errs = _nd_run(2, 0, 0, 0) + [{"key": "nd-acc/0/2", "protocol": "nd-acc", "unit": 0, "trial": 2, "seed": 0,
                                   "status": "error", "error": "boom"}]
    for name, recs in (("m0", m0), ("m8", m8), ("seed1", other_seed), ("err", errs)):
        store = TrialStore(tmp_path / name / "trials.jsonl")
        for r in recs:
            store.append(r)
    (tmp_path / "m8" / "run.json").write_text(json.dumps({"protocol": "nd-acc", "seed": 0,
                                                           "methods": ["original-sz", "qfaap"],
                                                           "policy": {"safety_margin_px": 8, "pqgd_iters": 5}}))
    rep = build_report([load_run(tmp_path / n) for n in ("m0", "m8", "seed1", "err")])
    comps = {(c["a"]["run"], c["a"]["method"], c["b"]["run"], c["b"]["method"]): c for c in rep.data["comparisons"]}
    # the same method across runs, on the 20 trials m0 and m8 share; seed1 pairs with neither
    q = comps[("m0", "qfaap", "m8", "qfaap")]
    # m0 qfaap: trials 0-1 good, 2-5 bad, 6-15 good, 16-19 bad; m8 flips trials 0-9
    # -> m0 better in 0, 1, 6-9 (6 trials), m8 better in 2-5 (4 trials)
    assert (q["n"], q["a_better"], q["b_better"]) == (20, 6, 4)
    assert q["p_value"] == pytest.approx(0.7539, abs=1e-4)   # 2 * (1+10+45+120+210) / 1024
    assert ("m0", "original-sz", "m8", "original-sz") in comps and comps[("m0", "original-sz", "m8",
                                                                          "original-sz")]["a_better"] == 0
    assert not any("seed1" in (k[0], k[2]) and k[0] != k[2] for k in comps)
    # different methods across runs are not compared
    assert ("m0", "original-sz", "m8", "qfaap") not in comps
    # the error run: 2 counted, 1 error, stated per rate
    err = next(e for e in rep.data["rates"] if e["run"] == "err" and e["method"] == "qfaap")
    assert (err["n"], err["errors"], err["trials"]) == (2, 1, 2)
    runs = _table(rep, "runs")
    assert runs.header[:7] == ["Run", "protocol", "seed", "pairs / scenes", "trials", "counted", "errors"]
    assert runs.rows[1][0] == "m8" and runs.rows[1][8] == "8" and runs.rows[3][5:7] == ["2", "1"]
    assert [r[0] for r in _table(rep, "nd-acc-summary").rows] == ["m0", "m8", "seed1", "err"]
    # each run's paper table, named per run
    assert _table(rep, "m8-nd-acc").title.startswith("m8: ")


def test_ch_rate_rates_exclude_not_executed():
    def rec(t, a, b):
        return {"key": f"ch-rate/0/{t}", "protocol": "ch-rate", "unit": 0, "trial": t, "seed": 0, "status": "ok",
                "objects": list("abcd"), "methods": {"original-sz": a, "qfaap": b}}

    hit = {"label": "hand", "collision": True, "lifted": False, "reached": True, "not_executed": None,
           "contacts": [{}]}
    clear = {"label": "other", "collision": False, "lifted": True, "reached": True, "not_executed": None,
             "contacts": []}
    away = {"label": "other", "collision": None, "lifted": None, "reached": False, "not_executed": "unreachable"}
    recs = [rec(0, hit, clear), rec(1, hit, away), rec(2, clear, away), rec(3, hit, hit)]
    rep = build_report([run_from_records("ch", recs)])
    ch = {e["method"]: e for e in rep.data["rates"] if e["metric"] == "ch-rate"}
    assert (ch["qfaap"]["k"], ch["qfaap"]["n"]) == (1, 2)            # 2 executed grasps, one collision
    assert ch["qfaap"]["not_executed"] == {"no grasp": 0, "no depth": 0, "unreachable": 2}
    assert (ch["original-sz"]["k"], ch["original-sz"]["n"]) == (3, 4)
    # paired only where both executed: trials 0 and 3; QFAAP avoided the hand in trial 0
    c = next(c for c in rep.data["comparisons"] if c["metric"] == "ch-rate")
    assert (c["n"], c["a_better"], c["b_better"]) == (2, 0, 1)
    rates = _table(rep, "ch-rate-rates")
    row = dict(zip(rates.header, rates.rows[1]))
    assert row["k/n"] == "1/2" and row["not executed"] == "2" and row["not executed: unreachable"] == "2"
    lift = {e["method"]: e for e in rep.data["rates"] if e["metric"] == "lift"}
    assert (lift["qfaap"]["k"], lift["qfaap"]["n"]) == (1, 2)


def test_cli_writes_markdown_csv_and_json(tmp_path, capsys):
    store = TrialStore(tmp_path / "run" / "trials.jsonl")
    for r in _nd_run(1, 0, 6, 3):
        store.append(r)
    out = tmp_path / "rep"
    assert main(["trials-report", str(tmp_path / "run"), "--out", str(out), "--names", "shipped",
                 "--title", "ND-ACC, margin 8", "--note", "made by scripts/results/x.sh"]) == 0
    printed = capsys.readouterr().out
    assert "ND-ACC, margin 8" in printed and "0.031" in printed      # 6 against 0: p = 2/64
    md = (out / "report.md").read_text()
    assert md.startswith("# ND-ACC, margin 8\n") and "made by scripts/results/x.sh" in md
    assert "| Original-SZ | QFAAP | 10 | 0 | 6 | 0.031 |" in md
    data = json.loads((out / "report.json").read_text())
    assert data["comparisons"][0]["p_value"] == 0.03125 and data["runs"][0]["name"] == "shipped"
    with open(out / "nd-acc-rates.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert rows[1]["Method"] == "QFAAP" and rows[1]["k/n"] == "7/10" and rows[1]["95 % CI (%)"] == "40-89"


def test_cli_errors_are_one_line(tmp_path, capsys):
    assert main(["trials-report", str(tmp_path / "missing")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: no trial log") and "missing" in err[0]
    store = TrialStore(tmp_path / "r" / "trials.jsonl")
    store.append(_nd(0, {"qfaap": "other"}))
    assert main(["trials-report", str(tmp_path / "r"), "--names", "a", "b"]) == 2
    assert "2 names for 1 runs" in capsys.readouterr().err
    with pytest.raises(TrialsError, match="cannot tell the protocol"):
        run_from_records("x", [{"key": "", "methods": {}}])


def test_median_qualities_per_method():
    recs = []
    for t, (hq, qa, d) in enumerate([(0.9, 0.7, 0.0), (1.1, 0.6, 3.0), (None, 0.8, None), (0.5, 0.5, 10.0)]):
        r = _nd(t, {"qfaap": "other"})
        r["methods"]["qfaap"].update(hand_q_max=hq, q_approached=qa, q_other=0.4, hand_distance_px=d)
        r["margin_original"] = [0.2, -0.1, 0.05, 0.3][t]
        recs.append(r)
    rep = build_report([run_from_records("q", recs)])
    t = _table(rep, "qualities")
    # medians: hand 0.9 (of 0.5, 0.9, 1.1; a missing value is skipped), approached (0.6 + 0.7) / 2,
    # distance 3.0 (of 0, 3, 10), margin (0.05 + 0.2) / 2
    assert t.rows == [["QFAAP", "0.900", "0.650", "0.400", "3.0", "4"]]
    assert "median +0.125" in t.note


def test_baseline_pairs_every_column_across_runs():
    plain = _nd_run(2, 4, 10, 4)                            # original-sz 6/20, qfaap 12/20
    clear = _nd_run(2, 4, 10, 4, a="original", b="adjacent-sz")
    rep = build_report([run_from_records("plain", plain), run_from_records("clear", clear)],
                       baseline="plain:original-sz")
    got = {(c["a"]["run"], c["a"]["method"], c["b"]["run"], c["b"]["method"]): (c["n"], c["a_better"], c["b_better"])
           for c in rep.data["comparisons"]}
    # against the baseline column: the same trials, so the same block counts as within a run
    assert got[("plain", "original-sz", "clear", "adjacent-sz")] == (20, 4, 10)
    assert got[("plain", "original-sz", "clear", "original")] == (20, 0, 0)
    assert ("plain", "original-sz", "plain", "qfaap") in got and len(got) == 4   # + the two within-run pairs
    with pytest.raises(TrialsError, match="baseline 'x:qfaap'"):
        build_report([run_from_records("plain", plain)], baseline="x:qfaap")


def test_safeguards_table_seconds_rejections_and_region():
    recs = []
    for t, (sec, rej, reason) in enumerate([(0.2, 0, None), (0.4, 3, "all 3 candidates' finger pads come within "
                                                                   "10 mm of the hand"), (0.3, 1, None)]):
        r = _nd(t, {"adjacent-sz": "other"})
        r["methods"]["adjacent-sz"].update(candidates_rejected=rej, no_grasp_reason=reason)
        r["timing"] = {"decide_seconds": {"adjacent-sz": sec}, "policy": 1.0 + t}
        r["adjacent_truth"] = {"iou": [0.5, 0.9, 0.7][t], "approached_cover": 1.0, "spill": 0.1}
        recs.append(r)
    t = _table(build_report([run_from_records("s", recs)]), "safeguards")
    assert t.rows == [["Adjacent-SZ", "0.300", "1.33", "1", "3"]]
    assert "iou 0.70" in t.note and "over 3 trials" in t.note and "median 2.000 s" in t.note
    assert build_report([run_from_records("old", _nd_run(1, 0, 0, 0))]).tables[-1].name != "safeguards"


def test_contact_table_splits_by_whether_the_hand_touches_the_other_object():
    recs = []
    # (other touches the hand?, adjacent-sz label): a free other object grasped, one refused, one table grasp;
    # a touched other object grasped (unsafe although ND-ACC counts it) and one refused (safe)
    for touched, lab in ((False, "other"), (False, "none"), (False, "table"), (True, "other"), (True, "none")):
        r = _nd(len(recs), {"adjacent-sz": lab, "original": "hand"})
        r["approached"] = "a"
        r["hand"] = {"adjacent": ["a", "b"] if touched else ["a"]}
        recs.append(r)
    recs.append(_nd(len(recs), {"adjacent-sz": "other", "original": "other"}))   # no contact truth: left out
    rep = build_report([run_from_records("m8", recs)])
    rows = {(r[0], r[1]): r[2:] for r in _table(rep, "contact").rows}
    #                                     trials other approached hand table none
    assert rows[("Adjacent-SZ", "free")] == ["3", "1", "0", "0", "1", "1"]
    assert rows[("Adjacent-SZ", "touches the hand")] == ["2", "1", "0", "0", "0", "1"]
    assert rows[("Original", "free")] == ["3", "0", "0", "3", "0", "0"]
    # safe and useful are the safety table's (one definition, tests/trials/test_safety.py); this log has no
    # robot-end distance, so safe (and safe and useful) is not measured, the refusal is, and useful needs the
    # grasp's object
    safety = {(r[0], r[1]): r[2:] for r in _table(rep, "safety").rows}
    assert safety[("Adjacent-SZ", "a free object")][:5] == ["3", "\u2013", "33 % [6-79] (1/3)", "\u2013",
                                                            "0 % [0-56] (0/3)"]
    # the paper's ND-ACC still counts the touched other object as a success, and the record without truth
    assert {e["method"]: e["k"] for e in rep.data["rates"]}["adjacent-sz"] == 3
