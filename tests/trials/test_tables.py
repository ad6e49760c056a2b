"""Tables VIII / IX in the paper's layout from trial records."""

from __future__ import annotations

from qfaap.trials.tables import ch_rate_table, lift_table, nd_acc_table, outcome_table, protocol_tables


def _rec(unit, trial, labels, status="ok", **extra):
    methods = {m: {"label": lab, **extra.get(m, {})} for m, lab in labels.items()}
    return {"key": f"x/{unit}/{trial}", "unit": unit, "trial": trial, "status": status, "methods": methods}


def test_nd_acc_counts_and_overall():
    recs = [
        _rec(0, 0, {"original": "hand", "qfaap": "other"}),
        _rec(0, 1, {"original": "other", "qfaap": "other"}),
        _rec(1, 0, {"original": "approached", "qfaap": "table"}),
        {"key": "x/1/1", "unit": 1, "trial": 1, "status": "error", "error": "boom"},
    ]
    t = nd_acc_table(recs, ["original", "qfaap"], 2)
    assert t.header == ["Object Pairs", "P1", "P2", "Overall (%)"]
    assert t.rows[0] == ["Original ND-ACC", "1/2", "0/1", "33"]
    assert t.rows[1] == ["QFAAP ND-ACC", "2/2", "0/1", "67"]
    assert t.rows[2] == ["errors (not counted)", "0", "1", "1"]
    md = t.markdown()
    assert "| Object Pairs | P1 | P2 | Overall (%) |" in md
    assert t.csv_rows()[0]["P1"] == "1/2"


def test_ch_rate_and_lift():
    recs = [
        _rec(0, 0, {"original": "hand", "qfaap": "other"}, original={"collision": True}, qfaap={"lifted": True}),
        _rec(0, 1, {"original": "other", "qfaap": "other"}, original={"collision": False, "lifted": True}),
    ]
    ch = ch_rate_table(recs, ["original", "qfaap"], 1)
    assert ch.header[0] == "Scenarios" and ch.header[1] == "S1"
    assert ch.rows == [["Original CH-Rate", "1/2", "50"], ["QFAAP CH-Rate", "0/2", "0"]]
    lift = lift_table(recs, ["original", "qfaap"], 1)
    assert lift.rows == [["Original lift", "1/2", "50"], ["QFAAP lift", "1/2", "50"]]
    assert len(protocol_tables("ch-rate", recs, ["original"], 1)) == 3


def test_outcome_table_lists_failure_kinds():
    recs = [_rec(0, 0, {"original": "hand"}, original={"hand_distance_px": 0.0}),
            _rec(0, 1, {"original": "adjacent"}, original={"hand_distance_px": 2.0}),
            _rec(0, 2, {"original": "other"}, original={"hand_distance_px": 30.0})]
    t = outcome_table(recs, ["original"])
    assert "hand" in t.header and "object next to the hand" in t.header
    row = dict(zip(t.header, t.rows[0]))
    assert row["hand"] == "1 (33%)" and row["trials"] == "3"
    assert row["off the hand but <= 5 px from it"] == "1 (33%)"
