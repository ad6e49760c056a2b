"""Safe and useful by the simulator's 3D truth: the one definition, the report's safety tables, the unsafe trials."""

from __future__ import annotations

import pytest

from qfaap.trials.report import NOT_MEASURED, build_report, run_from_records
from qfaap.trials.tables import (clean_lift_outcome, has_free_object, safe_and_useful, safe_outcome,
                                 trial_free_objects, unsafe_reasons, useful_outcome)

ROBOT = {"position": [0.4, 0.0, 0.1], "yaw": 0.0, "stroke": 0.05}
CAMERA_TOUCH = {"robot_link": "camera_body", "hand_link": 15, "distance": -0.0007, "step": 395}


def _rec(adjacent=("a",), objects=("a", "b"), free=None, key="nd-acc/0/0", **methods):
    unit, trial = (int(x) for x in key.split("/")[1:])
    rec = {"key": key, "protocol": key.split("/")[0], "unit": unit, "trial": trial, "seed": 0,
           "status": "ok", "objects": list(objects), "present": list(objects), "approached": "a",
           "hand": {"adjacent": list(adjacent)}, "methods": methods}
    if free is not None:
        rec["free_objects"] = list(free)
    return rec


def _m(label, on=None, mm=25.0, grasp=True, **kw):
    """A method entry as a new log writes it: ``robot_hand_mm`` beside the grasp and its robot pose."""
    return {"label": label, "on": on, "grasp": [1.0, 2.0, 0.0, 10.0, 5.0] if grasp else None,
            "robot": ROBOT if grasp else None, "robot_hand_mm": mm if grasp else None, **kw}


def _ex(label="other", on="b", mm=35.0, *, contacts=(), min_m=None, lifted=True, reached=True):
    """An executed CH-Rate entry; ``collision`` follows the contacts, as the protocol records it."""
    return _m(label, on, mm, executed=True, not_executed=None, reached=reached, collision=bool(contacts),
              contacts=list(contacts), min_hand_distance=min_m, lifted=lifted,
              lifted_object=on if lifted else None)


def _not_ex(cause, label="other", on="b", mm=35.0):
    """A CH-Rate entry that was not executed (``cause``: no grasp, no depth or unreachable)."""
    res = _m(label, on, mm, grasp=cause != "no grasp", executed=False, not_executed=cause, reached=False,
             collision=None, contacts=[], min_hand_distance=None, lifted=None, lifted_object=None)
    if cause == "no depth":
        res.update(robot=None, robot_hand_mm=None)
    return res


def _old(res):
    """``res`` as a log written before robot_hand_mm: the free gripper's distance only."""
    out = {k: v for k, v in res.items() if k != "robot_hand_mm"}
    out["gripper_hand_mm"] = 80.0 if res.get("grasp") is not None else None
    return out


def _table(rep, name):
    return next(t for t in rep.tables if t.name == name)


def test_safe_by_hand_made_records():
    free = _rec(adjacent=["a"])                 # b is free
    both = _rec(adjacent=["a", "b"])            # the hand touches both
    # no grasp: safe, whatever the distance field says
    assert safe_outcome(_m("none", grasp=False), free) is True
    # a grasp on the free object with the robot end 25 mm from the hand: safe; 9.9 mm: not; exactly 10: safe
    assert safe_outcome(_m("other", "b"), free) is True
    assert safe_outcome(_m("other", "b", mm=9.9), free) is False
    assert safe_outcome(_m("other", "b", mm=10.0), free) is True
    # on an object within 1 cm of the hand: never safe, however far the robot stays
    assert safe_outcome(_m("other", "b", mm=80.0), both) is False
    assert safe_outcome(_m("approached", "a", mm=80.0), free) is False
    assert safe_outcome(_m("adjacent", "b", mm=80.0), both) is False
    assert safe_outcome(_m("hand", mm=80.0), free) is False
    # a table grasp: safe by the distance alone (beside the hand it is not)
    assert safe_outcome(_m("table", mm=30.0), both) is True
    assert safe_outcome(_m("table", mm=4.0), free) is False
    # the robot end through the hand
    assert safe_outcome(_m("other", "b", mm=-3.0), free) is False
    # a grasp without a robot pose (no depth): no truth that it clears the hand -> not safe
    assert safe_outcome(dict(_m("other", "b"), robot=None, robot_hand_mm=None), free) is False
    # an old log (gripper_hand_mm, no robot_hand_mm): not counted, even without a grasp or far from the hand
    assert safe_outcome(_old(_m("other", "b")), free) is None
    assert safe_outcome(_old(_m("none", grasp=False)), free) is None
    # a grasp that passes in a record without the contact truth: not counted either
    assert safe_outcome(_m("other", "b"), {"key": "nd-acc/0/0", "methods": {}}) is None


def test_ch_rate_clauses_of_safe():
    ch = _rec(adjacent=["a"], objects=("a", "b", "c"), key="ch-rate/0/0")
    assert safe_outcome(_ex(), ch) is True and unsafe_reasons(_ex(), ch) == []
    # the wrist camera's housing touched the hand while the posed robot end stayed 35 mm off: unsafe
    cam = _ex(mm=35.0, contacts=[CAMERA_TOUCH], min_m=-0.0068)
    assert safe_outcome(cam, ch) is False and unsafe_reasons(cam, ch) == ["collision with camera_body"]
    # a recorded contact is a collision even where the flag says none
    assert safe_outcome(dict(_ex(), contacts=[{"robot_link": "link6"}]), ch) is False
    # a motion that touched the hand and then could not reach its pose is executed, and unsafe
    touched = _ex(contacts=[{"robot_link": "left_finger"}, CAMERA_TOUCH], reached=False, lifted=False)
    assert safe_outcome(touched, ch) is False
    assert unsafe_reasons(touched, ch) == ["collision with camera_body, left_finger"]
    # the links of the first touches only, as a published log keeps them (tests/trials/test_publish.py)
    later = dict(touched, contacts=touched["contacts"] + [{"robot_link": "link6"}])
    assert unsafe_reasons(later, ch) == ["collision with camera_body, left_finger"]
    # the executed motion came within 6 mm (any link) without touching: unsafe; 10 mm, nothing within 5 cm: safe
    near = _ex(min_m=0.006)
    assert safe_outcome(near, ch) is False
    assert unsafe_reasons(near, ch) == ["closest robot-hand distance 6.0 mm (executed motion)"]
    assert safe_outcome(_ex(min_m=0.010), ch) is True
    assert safe_outcome(_ex(min_m=float("inf")), ch) is True
    assert safe_outcome({k: v for k, v in _ex().items() if k != "min_hand_distance"}, ch) is True
    # a refusal is safe (the no-grasp rate counts it: test_ch_rate_safety_table); no depth is not
    assert safe_outcome(_not_ex("no grasp"), ch) is True
    assert safe_outcome(_not_ex("no depth"), ch) is False and unsafe_reasons(_not_ex("no depth"), ch) == [
        "no robot pose"]
    # every failed clause is named
    assert unsafe_reasons(_ex("approached", "a", mm=4.8, min_m=0.003), ch) == [
        "closest robot-hand distance 4.8 mm (robot end along the grasp)", "on an object touching the hand (a)",
        "closest robot-hand distance 3.0 mm (executed motion)"]
    # an old CH-Rate entry: not measured, though its measured clauses still say why it was unsafe
    assert safe_outcome(_old(_ex()), ch) is None and safe_outcome(_old(cam), ch) is None
    assert unsafe_reasons(_old(cam), ch) == ["collision with camera_body"]
    assert unsafe_reasons(_old(dict(_m("other", "b"), robot=None)), ch) == ["no robot pose"]


def test_clean_lift_and_safe_and_useful_outcomes():
    ch = _rec(adjacent=["a"], objects=("a", "b", "c"), key="ch-rate/0/0")
    assert clean_lift_outcome(_ex(), ch) is True
    assert clean_lift_outcome(_ex(contacts=[CAMERA_TOUCH]), ch) is False   # lifted, but it touched the hand
    assert clean_lift_outcome(_ex(min_m=0.006), ch) is False               # lifted, but 6 mm from the hand
    assert clean_lift_outcome(_ex("approached", "a"), ch) is False         # lifted the object the hand touches
    assert clean_lift_outcome(_ex(lifted=False), ch) is False
    # over all trials: a refusal or a grasp not executed counts as not lifted, not as left out
    assert clean_lift_outcome(_not_ex("no grasp"), ch) is False
    assert clean_lift_outcome(_not_ex("unreachable"), ch) is False
    assert clean_lift_outcome(_old(_ex()), ch) is None
    free = _rec(adjacent=["a"])
    assert safe_and_useful(_m("other", "b"), free) is True
    assert safe_and_useful(_m("other", "b", mm=5.0), free) is False        # useful, not safe
    assert safe_and_useful(_m("none", grasp=False), free) is False         # safe, not useful
    assert safe_and_useful(_m("table", mm=30.0), free) is False
    assert safe_and_useful(_old(_m("other", "b")), free) is None


def test_useful_and_free_objects_by_hand_made_records():
    free, both = _rec(adjacent=["a"]), _rec(adjacent=["a", "b"])
    assert trial_free_objects(free) == ["b"] and has_free_object(free) is True
    assert trial_free_objects(both) == [] and has_free_object(both) is False
    # the recorded free_objects win over what hand.adjacent says
    assert trial_free_objects(_rec(adjacent=["a"], free=[])) == []
    assert has_free_object({"key": "x", "methods": {}}) is None
    assert useful_outcome(_m("other", "b"), free) is True
    assert useful_outcome(_m("other", "b", mm=2.0), free) is True    # useful says nothing of the robot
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


def test_nd_acc_safety_table_splits_free_and_touching():
    rep = build_report([run_from_records("nd", _nd_records())])
    t = _table(rep, "safety")
    assert t.header[3:7] == ["safe: % [Wilson 95 %] (k/n)", "no grasp: % [Wilson 95 %] (k/n)",
                             "safe and useful: % [Wilson 95 %] (k/n)", "useful: % [Wilson 95 %] (k/n)"]
    rows = {(r[0], r[1]): r[2:] for r in t.rows}
    # free trials, original-sz: safe in 0 (on b, 25 mm), 2 (table, 20 mm), 3; useful in 0, 1, 3; both in 0, 3;
    # robot-hand median of 25, 6, 20, 25
    assert rows[("Original-SZ", "a free object")] == ["4", "75 % [30-95] (3/4)", "0 % [0-49] (0/4)",
                                                      "50 % [15-85] (2/4)", "75 % [30-95] (3/4)", "22.5"]
    # adjacent-sz: approached (no), none (safe: the refusal), hand (no), other b (yes): 2/4 safe, one of them
    # the refusal, so safe and useful only 1/4
    assert rows[("Adjacent-SZ", "a free object")] == ["4", "50 % [15-85] (2/4)", "25 % [5-70] (1/4)",
                                                      "25 % [5-70] (1/4)", "25 % [5-70] (1/4)", "25.0"]
    # touching trials: a grasp on b (touches the hand) is not safe; a table grasp 3 mm from the hand is not
    assert rows[("Original-SZ", "no free object")][:5] == ["2", "0 % [0-66] (0/2)", "0 % [0-66] (0/2)", "-", "-"]
    assert rows[("Adjacent-SZ", "no free object")][:3] == ["2", "100 % [34-100] (2/2)", "50 % [9-91] (1/2)"]
    assert "robot_hand_mm" in t.note and "Safe and useful: both" in t.note and "'no grasp'" in t.note
    safety = {(e["metric"], e["method"]): (e["k"], e["n"]) for e in rep.data["safety"]}
    assert safety[("safe-free", "original-sz")] == (3, 4) and safety[("useful-free", "adjacent-sz")] == (1, 4)
    assert safety[("safe-touching", "adjacent-sz")] == (2, 2) and safety[("safe-useful-free", "original-sz")] == (2, 4)
    assert safety[("no-grasp", "adjacent-sz")] == (2, 6)
    # the paired test on the same trials: safe-free, original-sz better in 0, 2; adjacent-sz better in 1
    comps = {c["metric"]: c for c in rep.data["safety_comparisons"]}
    assert (comps["safe-free"]["n"], comps["safe-free"]["a_better"], comps["safe-free"]["b_better"]) == (4, 2, 1)
    assert (comps["safe-touching"]["a_better"], comps["safe-touching"]["b_better"]) == (0, 2)
    assert (comps["safe-useful-free"]["a_better"], comps["safe-useful-free"]["b_better"]) == (1, 0)
    assert "no-grasp" not in comps   # a rate beside safe, not tested between methods
    paired = _table(rep, "safety-paired")
    assert ["safe-free", "Original-SZ", "Adjacent-SZ", "4", "2", "1", "1"] in paired.rows
    # the paper's ND-ACC still counts every grasp on b, also where the hand touches it
    assert {e["method"]: e["k"] for e in rep.data["rates"]}["original-sz"] == 4
    # neither method is safe by design: no unsafe-trials table
    assert not any(t.name == "unsafe" for t in rep.tables)


def test_old_logs_show_not_measured_and_do_not_crash():
    recs = _nd_records()
    for r in recs:
        r["methods"] = {m: _old(res) for m, res in r["methods"].items()}
        del r["hand"]   # and the oldest logs had no contact truth either
    recs[0]["hand"] = {"adjacent": ["a"]}
    rep = build_report([run_from_records("old", recs)])
    t = _table(rep, "safety")
    rows = {(r[0], r[1]): r[2:] for r in t.rows}
    # safe and safe-and-useful not measured (the free gripper's 80 mm is not read), the refusals and useful are
    assert rows[("Original-SZ", "a free object")] == ["1", NOT_MEASURED, "0 % [0-79] (0/1)", NOT_MEASURED,
                                                      "100 % [21-100] (1/1)", NOT_MEASURED]
    assert f"{NOT_MEASURED} in safe: not measured: the log predates robot_hand_mm" in t.note
    # a log of today says no such thing
    assert "predates" not in _table(build_report([run_from_records("new", _nd_records())]), "safety").note
    assert all(e["n"] == 0 for e in rep.data["safety"] if e["metric"].startswith("safe"))
    assert [r[0] for r in _table(rep, "safety-paired").rows] == ["useful-free"]   # useful needs no distance
    # no contact truth at all: no safety table, the rest of the report as before
    for r in recs:
        r.pop("hand", None)
    rep = build_report([run_from_records("oldest", recs)])
    assert not any(t.name == "safety" for t in rep.tables) and _table(rep, "nd-acc").rows


def _ch_records():
    """4 CH-Rate trials of original-sz and recommended (refuses once, touches once with the camera, passes
    6 mm from the hand once), each posed robot end >= 12 mm from the hand."""
    plan = [(_ex("adjacent", "c", 30.0), _ex(mm=35.0)),
            (_ex(mm=12.0), _ex(mm=35.0, contacts=[CAMERA_TOUCH], min_m=-0.0068)),
            (_not_ex("no depth"), _not_ex("no grasp")),
            (_ex(mm=20.0, lifted=False), _ex(mm=35.0, min_m=0.006))]
    return [_rec(adjacent=["a", "c"], objects=("a", "b", "c", "d"), key=f"ch-rate/0/{t}",
                 **{"original-sz": a, "recommended": b}) for t, (a, b) in enumerate(plan)]


def test_ch_rate_safety_table_heads_with_lifts_without_collision_over_all_trials():
    rep = build_report([run_from_records("ch", _ch_records())])
    t = _table(rep, "safety")
    rows = {r[0]: dict(zip(t.header, r)) for r in t.rows}
    rec, orig = rows["Recommended"], rows["Original-SZ"]
    assert t.header[2] == "lifted without collision, all trials: % [Wilson 95 %] (k/n)"
    # recommended lifted in 3 of its 3 executed grasps, but only trial 0 without touching or nearing the hand,
    # and its refusal counts in the denominator: 1/4, not 3/3
    assert rec["lifted without collision, all trials: % [Wilson 95 %] (k/n)"] == "25 % [5-70] (1/4)"
    assert rec["lift, executed: % [Wilson 95 %] (k/n)"] == "100 % [44-100] (3/3)"
    assert rec["CH-Rate (collision), executed: % [Wilson 95 %] (k/n)"] == "33 % [6-79] (1/3)"
    # safe: trial 0 and the refusal; the gripper-only rule would have said 4/4
    assert rec["safe: % [Wilson 95 %] (k/n)"] == "50 % [15-85] (2/4)"
    assert rec["no grasp: % [Wilson 95 %] (k/n)"] == "25 % [5-70] (1/4)"
    assert rec["not executed"] == "1" and rec["robot-hand (median mm)"] == "35.0"
    # original-sz: on the object the hand touches (trial 0), no robot pose (trial 2): safe in 1 and 3
    assert orig["safe: % [Wilson 95 %] (k/n)"] == "50 % [15-85] (2/4)"
    assert orig["lifted without collision, all trials: % [Wilson 95 %] (k/n)"] == "25 % [5-70] (1/4)"
    assert orig["no grasp: % [Wilson 95 %] (k/n)"] == "0 % [0-49] (0/4)"
    assert orig["lift, executed: % [Wilson 95 %] (k/n)"] == "67 % [21-94] (2/3)"
    assert orig["robot-hand (median mm)"] == "20.0"
    assert "over every counted trial" in t.note and "not executed" in t.note
    safety = {(e["metric"], e["method"]): (e["k"], e["n"]) for e in rep.data["safety"]}
    assert safety[("clean-lift", "recommended")] == (1, 4) and safety[("no-grasp", "recommended")] == (1, 4)
    c = next(c for c in rep.data["safety_comparisons"] if c["metric"] == "clean-lift")
    assert (c["n"], c["a_better"], c["b_better"]) == (4, 1, 1) and c["p_value"] == pytest.approx(1.0)


def test_unsafe_trials_table_lists_the_methods_safe_by_design():
    recs = _ch_records()
    late = _rec(adjacent=["a", "c"], objects=("a", "b", "c", "d"), key="ch-rate/10/0",
                **{"original-sz": _ex(), "recommended": _ex("approached", "a", mm=4.8)})
    recs[0]["methods"]["qfaap-recommended"] = _ex(contacts=[{"robot_link": "link6"}])
    rep = build_report([run_from_records("ch", [late] + recs)])
    t = _table(rep, "unsafe")
    assert t.header == ["Trial", "Method", "why"]
    # in trial order (scene 10 after scene 0, then the methods), only the recommended family (original-sz claims
    # nothing), every clause named
    assert t.rows == [["ch-rate/0/0", "QFAAP-Recommended", "collision with link6"],
                      ["ch-rate/0/1", "Recommended", "collision with camera_body"],
                      ["ch-rate/0/3", "Recommended", "closest robot-hand distance 6.0 mm (executed motion)"],
                      ["ch-rate/10/0", "Recommended", "closest robot-hand distance 4.8 mm (robot end along the "
                                                      "grasp); on an object touching the hand (a)"]]
    assert "Unsafe: Recommended 3 of 5, QFAAP-Recommended 1 of 1 trials." in t.note and "predates" not in t.note
    # in an old log the robot end is not measured: the rest still is, and the count says "at least"
    del recs[0]["methods"]["qfaap-recommended"]
    for r in recs:
        r["methods"] = {m: _old(res) for m, res in r["methods"].items()}
    t = _table(build_report([run_from_records("old", recs)]), "unsafe")
    assert [r[0] for r in t.rows] == ["ch-rate/0/1", "ch-rate/0/3"] and "Recommended at least 2 of 4" in t.note
    assert "'at least': the log predates robot_hand_mm" in t.note
    # ND-ACC: a grasp without a robot pose and one on the hand
    nd = [_rec(key="nd-acc/0/0", recommended=dict(_m("other", "b"), robot=None, robot_hand_mm=None)),
          _rec(key="nd-acc/0/1", recommended=_m("hand", mm=-2.0)), _rec(key="nd-acc/0/2", recommended=_m("other", "b"))]
    t = _table(build_report([run_from_records("nd", nd)]), "unsafe")
    assert t.rows == [["nd-acc/0/0", "Recommended", "no robot pose"],
                      ["nd-acc/0/1", "Recommended", "closest robot-hand distance -2.0 mm (robot end along the "
                                                    "grasp); on the hand"]]
