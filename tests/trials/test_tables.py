"""Tables VIII / IX in the paper's layout from trial records; CH-Rate and lift over executed grasps only."""

from __future__ import annotations

from qfaap.policy.methods import method_label
from qfaap.trials.tables import (ch_rate_table, execution_table, lift_table, nd_acc_table,
                                 not_executed_cause, outcome_table, protocol_tables)

ROBOT = {"position": [0.4, 0.0, 0.1], "yaw": 0.0, "stroke": 0.05}


def _rec(unit, trial, labels, status="ok", **extra):
    methods = {m: {"label": lab, **extra.get(m, {})} for m, lab in labels.items()}
    return {"key": f"x/{unit}/{trial}", "unit": unit, "trial": trial, "status": status, "methods": methods}


def _ex(collision=False, lifted=False, reached=True, contacts=None, not_executed=None):
    """A CH-Rate method result as _execute writes it."""
    if not_executed is not None:
        return {"collision": None, "lifted": None, "reached": False, "executed": False, "contacts": [],
                "not_executed": not_executed}
    return {"collision": collision, "lifted": lifted, "reached": reached, "executed": True, "not_executed": None,
            "contacts": contacts if contacts is not None else ([{"robot_link": "left_finger"}] if collision else [])}


def test_nd_acc_counts_overall_and_interval():
    recs = [
        _rec(0, 0, {"original": "hand", "qfaap": "other"}),
        _rec(0, 1, {"original": "other", "qfaap": "other"}),
        _rec(1, 0, {"original": "approached", "qfaap": "table"}),
        {"key": "x/1/1", "unit": 1, "trial": 1, "status": "error", "error": "boom"},
    ]
    t = nd_acc_table(recs, ["original", "qfaap"], 2)
    assert t.header == ["Object Pairs", "P1", "P2", "Overall (%)", "95 % CI (%)"]
    # Wilson 95 % of 1/3: [0.0615, 0.7923]; of 2/3: [0.2077, 0.9385]
    assert t.rows[0] == ["Original ND-ACC", "1/2", "0/1", "33", "6-79"]
    assert t.rows[1] == ["QFAAP ND-ACC", "2/2", "0/1", "67", "21-94"]
    assert t.rows[2] == ["errors (not counted)", "0", "1", "1", ""]
    md = t.markdown()
    assert "| Object Pairs | P1 | P2 | Overall (%) | 95 % CI (%) |" in md
    assert t.csv_rows()[0]["P1"] == "1/2"


def test_ch_rate_and_lift_count_executed_grasps_only():
    recs = [
        _rec(0, 0, {"original": "hand", "qfaap": "other"}, original=_ex(collision=True),
             qfaap=_ex(lifted=True)),
        _rec(0, 1, {"original": "other", "qfaap": "other"}, original=_ex(lifted=True),
             qfaap=_ex(not_executed="unreachable")),
        _rec(0, 2, {"original": "other", "qfaap": "none"}, original=_ex(),
             qfaap=_ex(not_executed="no grasp")),
    ]
    ch = ch_rate_table(recs, ["original", "qfaap"], 1)
    assert ch.header == ["Scenarios", "S1", "Overall (%)", "95 % CI (%)", "not executed"]
    # QFAAP: one executed grasp, no collision -> 0/1; the two grasps never executed are not in the denominator
    assert ch.rows == [["Original CH-Rate", "1/3", "33", "6-79", "0"], ["QFAAP CH-Rate", "0/1", "0", "0-79", "2"]]
    assert "not executed" in ch.note and "denominator" in ch.note
    lift = lift_table(recs, ["original", "qfaap"], 1)
    assert lift.rows == [["Original lift", "1/3", "33", "6-79", "0"], ["QFAAP lift", "1/1", "100", "21-100", "2"]]
    ex = execution_table(recs, ["original", "qfaap"])
    row = dict(zip(ex.header, ex.rows[1]))
    assert row["collision"] == "0 (0%)" and row["no collision"] == "1 (33%)"
    assert row["not executed: unreachable"] == "1 (33%)" and row["not executed: no grasp"] == "1 (33%)"
    assert row["not executed: no depth"] == "0 (0%)" and row["trials"] == "3"
    assert len(protocol_tables("ch-rate", recs, ["original"], 1)) == 4


def test_a_grasp_that_touched_the_hand_before_it_became_unreachable_is_a_collision():
    res = _ex(collision=True, reached=False)
    assert not_executed_cause(res) is None
    t = ch_rate_table([_rec(0, 0, {"original": "hand"}, original=res)], ["original"], 1)
    assert t.rows[0][1:3] == ["1/1", "100"]
    assert execution_table([_rec(0, 0, {"original": "hand"}, original=res)], ["original"]).rows[0][-2] == "1"


def test_logs_written_before_not_executed_was_recorded():
    # old records: collision False and executed False (no grasp / no depth) or reached False (unreachable)
    assert not_executed_cause({"grasp": None, "robot": None, "collision": False}) == "no grasp"
    assert not_executed_cause({"grasp": [1, 2, 3, 4, 5], "robot": None, "collision": False}) == "no depth"
    assert not_executed_cause({"grasp": [1, 2, 3, 4, 5], "robot": ROBOT, "reached": False, "contacts": [],
                               "collision": False}) == "unreachable"
    assert not_executed_cause({"grasp": [1, 2, 3, 4, 5], "robot": ROBOT, "reached": True, "contacts": [],
                               "collision": False}) is None


def test_outcome_table_lists_failure_kinds():
    recs = [_rec(0, 0, {"original": "hand"}, original={"hand_distance_px": 0.0}),
            _rec(0, 1, {"original": "adjacent"}, original={"hand_distance_px": 2.0}),
            _rec(0, 2, {"original": "other"}, original={"hand_distance_px": 30.0})]
    t = outcome_table(recs, ["original"])
    assert "hand" in t.header and "object next to the hand" in t.header
    row = dict(zip(t.header, t.rows[0]))
    assert row["hand"] == "1 (33%)" and row["trials"] == "3"
    assert row["off the hand but <= 5 px from it"] == "1 (33%)"


def test_unknown_methods_get_a_readable_label():
    assert method_label("qfaap") == "QFAAP" and method_label("original-sz") == "Original-SZ"
    assert method_label("adjacent-sz") == "Adjacent-SZ"
    assert method_label("qfaap-adjacent-sz") == "QFAAP-Adjacent-SZ"
    t = nd_acc_table([_rec(0, 0, {"adjacent-sz": "other"})], ["adjacent-sz"], 1)
    assert t.rows[0][0] == "Adjacent-SZ ND-ACC"
