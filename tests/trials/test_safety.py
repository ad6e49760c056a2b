"""Safe and useful by the simulator's 3D truth: the one definition, and the report's safety tables."""

from __future__ import annotations

import pytest

from qfaap.trials.report import NOT_MEASURED, build_report, run_from_records
from qfaap.trials.tables import has_free_object, safe_outcome, trial_free_objects, useful_outcome


def _rec(adjacent=("a",), objects=("a", "b"), free=None, key="nd-acc/0/0", **methods):
    rec = {"key": key, "protocol": key.split("/")[0], "unit": 0, "trial": int(key.split("/")[-1]), "seed": 0,
           "status": "ok", "objects": list(objects), "present": list(objects), "approached": "a",
           "hand": {"adjacent": list(adjacent)}, "methods": methods}
    if free is not None:
        rec["free_objects"] = list(free)
    return rec


def _m(label, on=None, mm=25.0, grasp=True, **kw):
    return {"label": label, "on": on, "grasp": [1.0, 2.0, 0.0, 10.0, 5.0] if grasp else None,
            "gripper_hand_mm": mm if grasp else None, **kw}


def test_safe_by_hand_made_records():
    free = _rec(adjacent=["a"])                 # b is free
    both = _rec(adjacent=["a", "b"])            # the hand touches both
    # no grasp: safe, whatever the distance field says
    assert safe_outcome(_m("none", grasp=False), free) is True
    # a grasp on the free object with the gripper 25 mm from the hand: safe; 9.9 mm: not; exactly 10: safe
    assert safe_outcome(_m("other", "b"), free) is True
    assert safe_outcome(_m("other", "b", mm=9.9), free) is False
    assert safe_outcome(_m("other", "b", mm=10.0), free) is True
    # on an object within 1 cm of the hand: never safe, however far the gripper stays
    assert safe_outcome(_m("other", "b", mm=80.0), both) is False
    assert safe_outcome(_m("approached", "a", mm=80.0), free) is False
    assert safe_outcome(_m("adjacent", "b", mm=80.0), both) is False
    assert safe_outcome(_m("hand", mm=80.0), free) is False
    # a table grasp: safe by the gripper distance alone (beside the hand it is not)
    assert safe_outcome(_m("table", mm=30.0), both) is True
    assert safe_outcome(_m("table", mm=4.0), free) is False
    # a gripper through the hand
    assert safe_outcome(_m("other", "b", mm=-3.0), free) is False
    # a grasp without a robot pose (no depth): no truth that it clears the hand -> not safe
    assert safe_outcome({"label": "other", "on": "b", "grasp": [1, 2, 0, 1, 1], "gripper_hand_mm": None}, free) is False
    # an old log (no gripper_hand_mm at all): not counted, even without a grasp
    assert safe_outcome({"label": "other", "on": "b", "grasp": [1, 2, 0, 1, 1]}, free) is None
    assert safe_outcome({"label": "none", "on": None, "grasp": None}, free) is None


def test_useful_and_free_objects_by_hand_made_records():
    free, both = _rec(adjacent=["a"]), _rec(adjacent=["a", "b"])
    assert trial_free_objects(free) == ["b"] and has_free_object(free) is True
    assert trial_free_objects(both) == [] and has_free_object(both) is False
    # the recorded free_objects win over what hand.adjacent says
    assert trial_free_objects(_rec(adjacent=["a"], free=[])) == []
    assert has_free_object({"key": "x", "methods": {}}) is None
    assert useful_outcome(_m("other", "b"), free) is True
    assert useful_outcome(_m("other", "b", mm=2.0), free) is True    # useful says nothing of the gripper
    assert useful_outcome(_m("other", "b"), both) is False
    assert useful_outcome(_m("approached", "a"), free) is False
    assert useful_outcome(_m("table"), free) is False
    assert useful_outcome(_m("none", grasp=False), free) is False
    # CH-Rate: any object off the hand is free
    ch = _rec(adjacent=["a", "c"], objects=("a", "b", "c", "d"), key="ch-rate/0/0")
    assert trial_free_objects(ch) == ["b", "d"]


def _nd_records():
    """6 ND-ACC trials: 4 with a free object, 2 where the hand touches both. Methods A and B."""
    recs = []
    plan = [  # (hand touches both?, A, B)
        (False, _m("other", "b"), _m("approached", "a")),
        (False, _m("other", "b", mm=6.0), _m("none", grasp=False)),
        (False, _m("table", mm=20.0), _m("hand", mm=-5.0)),
        (False, _m("other", "b"), _m("other", "b")),
        (True, _m("other", "b", mm=40.0), _m("none", grasp=False)),
        (True, _m("table", mm=3.0), _m("table", mm=15.0)),
    ]
    for t, (touch, a, b) in enumerate(plan):
        recs.append(_rec(adjacent=["a", "b"] if touch else ["a"], key=f"nd-acc/0/{t}",
                         **{"original-sz": a, "adjacent-sz": b}))
    return recs


def _table(rep, name):
    return next(t for t in rep.tables if t.name == name)


def test_nd_acc_safety_table_splits_free_and_touching():
    rep = build_report([run_from_records("nd", _nd_records())])
    rows = {(r[0], r[1]): r[2:] for r in _table(rep, "safety").rows}
    # free trials: original-sz safe in 0 (on b, 25 mm), 2 (table, 20 mm), 3 -> 3/4; useful in 0, 1, 3 -> 3/4
    assert rows[("Original-SZ", "a free object")][:3] == ["4", "75 % [30-95] (3/4)", "75 % [30-95] (3/4)"]
    # adjacent-sz: approached (no), none (yes), hand (no), other b (yes) -> 2/4 safe, 1/4 useful
    assert rows[("Adjacent-SZ", "a free object")][:3] == ["4", "50 % [15-85] (2/4)", "25 % [5-70] (1/4)"]
    # touching trials: a grasp on b (touches the hand) is not safe; a table grasp 3 mm from the hand is not
    assert rows[("Original-SZ", "no free object")][:3] == ["2", "0 % [0-66] (0/2)", "-"]
    assert rows[("Adjacent-SZ", "no free object")][:3] == ["2", "100 % [34-100] (2/2)", "-"]
    safety = {(e["metric"], e["method"]): (e["k"], e["n"]) for e in rep.data["safety"]}
    assert safety[("safe-free", "original-sz")] == (3, 4) and safety[("useful-free", "adjacent-sz")] == (1, 4)
    assert safety[("safe-touching", "adjacent-sz")] == (2, 2)
    # the paired test on the same trials: safe-free, original-sz better in 0, 2; adjacent-sz better in 1
    comps = {c["metric"]: c for c in rep.data["safety_comparisons"]}
    assert (comps["safe-free"]["n"], comps["safe-free"]["a_better"], comps["safe-free"]["b_better"]) == (4, 2, 1)
    assert (comps["safe-touching"]["a_better"], comps["safe-touching"]["b_better"]) == (0, 2)
    paired = _table(rep, "safety-paired")
    assert ["safe-free", "Original-SZ", "Adjacent-SZ", "4", "2", "1", "1"] in paired.rows
    # the paper's ND-ACC still counts every grasp on b, also where the hand touches it
    assert {e["method"]: e["k"] for e in rep.data["rates"]}["original-sz"] == 4


def test_old_logs_show_not_measured_and_do_not_crash():
    recs = _nd_records()
    for r in recs:
        for res in r["methods"].values():
            del res["gripper_hand_mm"]
        del r["hand"]   # and the oldest logs had no contact truth either
    recs[0]["hand"] = {"adjacent": ["a"]}
    rep = build_report([run_from_records("old", recs)])
    rows = {(r[0], r[1]): r[2:] for r in _table(rep, "safety").rows}
    assert rows[("Original-SZ", "a free object")] == ["1", NOT_MEASURED, "100 % [21-100] (1/1)", NOT_MEASURED]
    assert all(e["n"] == 0 for e in rep.data["safety"] if e["metric"].startswith("safe"))
    assert [r[0] for r in _table(rep, "safety-paired").rows] == ["useful-free"]   # useful needs no distance
    # no contact truth at all: no safety table, the rest of the report as before
    for r in recs:
        r.pop("hand", None)
    rep = build_report([run_from_records("oldest", recs)])
    assert not any(t.name == "safety" for t in rep.tables) and _table(rep, "nd-acc").rows


def test_ch_rate_safety_table_beside_collision_and_lift():
    def ex(label, on, mm, collision, lifted):
        return _m(label, on, mm, collision=collision, lifted=lifted, reached=True, not_executed=None,
                  contacts=[{}] if collision else [])

    recs = []
    plan = [(ex("other", "b", 30.0, False, True), ex("adjacent", "c", 30.0, False, True)),
            (ex("hand", None, -8.0, True, False), ex("table", None, 12.0, False, False)),
            (dict(_m("none", grasp=False), collision=None, lifted=None, not_executed="no grasp"),
             ex("other", "d", 5.0, True, False))]
    for t, (a, b) in enumerate(plan):
        recs.append(_rec(adjacent=["a", "c"], objects=("a", "b", "c", "d"), key=f"ch-rate/0/{t}",
                         **{"original-sz": a, "adjacent-sz": b}))
    rep = build_report([run_from_records("ch", recs)])
    t = _table(rep, "safety")
    rows = {r[0]: dict(zip(t.header, r)) for r in t.rows}
    a, b = rows["Original-SZ"], rows["Adjacent-SZ"]
    assert a["collision: % [Wilson 95 %] (k/n)"] == "50 % [9-91] (1/2)" and a["not executed"] == "1"
    assert a["safe: % [Wilson 95 %] (k/n)"] == "67 % [21-94] (2/3)"        # b at 30 mm, and no grasp
    assert b["safe: % [Wilson 95 %] (k/n)"] == "33 % [6-79] (1/3)"         # only the table grasp 12 mm off
    assert b["lift: % [Wilson 95 %] (k/n)"] == "33 % [6-79] (1/3)"
    assert b["gripper-hand (median mm)"] == "12.0"
    c = next(c for c in rep.data["safety_comparisons"] if c["metric"] == "safe")
    assert (c["n"], c["a_better"], c["b_better"]) == (3, 2, 1) and c["p_value"] == pytest.approx(1.0)
