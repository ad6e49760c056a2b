"""The simulator's truth in every trial record, and CH-Rate executions that do not depend on the method order."""

from __future__ import annotations

import json

import pytest

from qfaap.errors import ConfigError
from qfaap.trials.config import METHOD_NAMES, SimTrialsConfig, parse_pair_gap_cm
from qfaap.trials.protocols import TrialContext, TrialSettings, TrialTask
from qfaap.trials.session import run_sim_trials, validate
from qfaap.trials.store import json_safe

NEG_INF = -1e9   # the untrained test model's qualities are tiny; accept every grasp


def test_method_names_are_the_policys_and_pair_gap_values():
    from qfaap.policy.methods import METHODS

    assert METHOD_NAMES is METHODS
    assert parse_pair_gap_cm(8) == pytest.approx(0.08) and parse_pair_gap_cm("0") == 0.0
    for off in ("none", "None", "centres", None, ""):
        assert parse_pair_gap_cm(off) is None
    for bad, what in ((-1, "within 0-12 cm"), ("-0.5", "within 0-12 cm"), (13, "within 0-12 cm"),
                      ("wide", "a number of cm")):
        with pytest.raises(ConfigError, match=what) as err:
            parse_pair_gap_cm(bad)
        assert "\n" not in str(err.value)


def test_a_negative_pair_gap_is_refused_before_anything_loads(tiny_assets, tmp_path):
    model, patch = tiny_assets
    with pytest.raises(ConfigError, match="--pair-gap-cm must be within 0-12 cm"):
        validate(SimTrialsConfig(checkpoint=str(model), patch=str(patch), out=str(tmp_path), pair_gap_cm=-2.0))


def _state(sc) -> list:
    """Everything PyBullet shows of a scene's state: each body's pose and velocity, each joint's state."""
    c = sc.client
    out = []
    for i in range(c.getNumBodies()):
        b = c.getBodyUniqueId(i)
        out.append((b, c.getBasePositionAndOrientation(b), c.getBaseVelocity(b),
                    [c.getJointState(b, j)[:2] for j in range(c.getNumJoints(b))]))
    return out


@pytest.mark.slow
def test_nd_acc_record_holds_the_3d_truth(tiny_assets, tmp_path):
    model, patch = tiny_assets
    methods = ["original", "original-sz", "qfaap"]
    cfg = SimTrialsConfig(checkpoint=str(model), patch=str(patch), out=str(tmp_path / "nd"), workers=0,
                          min_quality=NEG_INF, pqgd_iters=1, pairs=1, trials=1, methods=methods)
    res = run_sim_trials(cfg)
    [rec] = res["records"]
    assert rec["status"] == "ok", rec.get("error")
    assert isinstance(rec["other_touches_hand"], bool) and isinstance(rec["free_objects"], list)
    assert set(rec["free_objects"]) <= set(rec["objects"]) - {rec["approached"]}
    assert rec["other_touches_hand"] == (not rec["free_objects"])
    assert abs(rec["object_gap_mm"] - 10 * cfg.pair_gap_cm) < 5.0          # the default gap, measured
    for m in methods:
        r = rec["methods"][m]
        assert "robot_hand_mm" in r
        if r["robot"] is None:
            assert r["robot_hand_mm"] is None
        else:
            assert isinstance(r["robot_hand_mm"], float) and -100.0 < r["robot_hand_mm"] < 1000.0
    assert rec["timing"]["gripper_truth"] > 0
    assert json.loads((tmp_path / "nd" / "run.json").read_text())["pair_gap_cm"] == cfg.pair_gap_cm
    assert any(t.name == "safety" for t in res["report"].tables)
    assert "Safety by the simulator's 3D truth (ND-ACC)" in (tmp_path / "nd" / "report" / "report.md").read_text()

    # the same trial again, in a fresh context and the old layout: a different scene, the same fields
    ctx = TrialContext(TrialSettings(str(model), str(patch), methods, policy={"min_quality": NEG_INF,
                                                                              "pqgd_iters": 1}))
    old = json_safe(ctx.run(TrialTask("nd-acc", 0, 0, 0)))
    assert old["status"] == "ok" and "robot_hand_mm" in old["methods"]["original"]
    assert old["object_gap_mm"] != pytest.approx(rec["object_gap_mm"], abs=0.5)


@pytest.mark.slow
def test_a_rebuilt_execution_scene_is_the_observed_one(tiny_assets):
    from qfaap.sim.scene import Scene

    model, patch = tiny_assets
    ctx = TrialContext(TrialSettings(str(model), str(patch), ["original"], objects_per_scene=4,
                                     policy={"min_quality": NEG_INF}))
    task = TrialTask("ch-rate", 1, 2, 0)
    with Scene(ctx.size, with_robot=True) as sc:
        obs = ctx.observe(sc, task)
        rebuilt = ctx.execution_scene(task, obs)
        try:
            assert _state(rebuilt) == _state(sc)
        finally:
            rebuilt.close()


@pytest.mark.slow
def test_ch_rate_outcomes_do_not_depend_on_the_method_order():
    """10 CH-Rate trials, three methods in two orders: every method's execution is the same, bit for bit.

    The shipped default model (real grasps, so objects do get lifted). With
    one saved state restored for each method, lifts depended on which method
    ran before: here each method runs once first and once after another.
    """
    from qfaap.shipped.registry import shipped_model

    shipped = shipped_model()
    fields = ("robot", "collision", "lifted", "lifted_object", "contacts", "not_executed", "reached",
              "min_hand_distance", "robot_hand_mm")
    orders = (["original", "original-sz", "qfaap"], ["qfaap", "original-sz", "original"])
    seen: list[dict] = []
    for methods in orders:
        ctx = TrialContext(TrialSettings(str(shipped.checkpoint), str(shipped.patch), methods, objects_per_scene=4,
                                         policy={"pqgd_iters": 1}))
        got = {}
        for t in range(10):
            rec = json_safe(ctx.run(TrialTask("ch-rate", t % 5, t // 5, 0)))
            assert rec["status"] == "ok", rec.get("error")
            assert rec["timing"]["rebuild"] >= 0
            for m, r in rec["methods"].items():
                got[t, m] = {k: r[k] for k in fields}
        seen.append(got)
    first, second = seen
    assert first.keys() == second.keys()
    for key in first:
        assert first[key] == second[key], key
    outcomes = list(first.values())
    assert sum(1 for o in outcomes if o["not_executed"] is None) >= 15      # most grasps ran
    assert any(o["lifted"] for o in outcomes)                               # and some lifted an object
