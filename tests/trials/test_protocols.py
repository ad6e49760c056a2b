"""ND-ACC and CH-Rate trials end to end in the simulator: records, reproducibility, resume, errors."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from qfaap.policy.grasp_policy import QfaapPolicy, grasp_to_robot
from qfaap.trials.config import SimTrialsConfig
from qfaap.trials.protocols import TrialContext, TrialSettings, TrialTask, make_tasks, unit_objects
from qfaap.trials.runner import run_tasks
from qfaap.trials.session import _policy_settings, run_sim_trials
from qfaap.trials.store import TrialsError, TrialStore, json_safe

NEG_INF = -1e9   # the untrained test model's qualities are tiny; accept every grasp


def _cfg(tiny_assets, out, **kw):
    model, patch = tiny_assets
    base = dict(checkpoint=str(model), patch=str(patch), out=str(out), workers=0, min_quality=NEG_INF,
                pqgd_iters=2, pairs=1, scenes=1, trials=2)
    base.update(kw)
    return SimTrialsConfig(**base)


def _strip(rec: dict) -> dict:
    """A record as the log holds it (strict JSON), without its timings."""
    return {k: v for k, v in json_safe(rec).items() if k not in ("seconds", "timing")}


def test_units_are_fixed_object_sets():
    assert unit_objects("nd-acc", 0) == unit_objects("nd-acc", 0) and len(set(unit_objects("nd-acc", 3))) == 2
    assert not set(unit_objects("nd-acc", 0)) & set(unit_objects("nd-acc", 1))
    clutter = unit_objects("ch-rate", 2, 10)
    assert len(set(clutter)) == 10 and clutter != unit_objects("ch-rate", 3, 10)
    tasks = make_tasks("nd-acc", 2, 3, seed=5)
    assert [t.key for t in tasks[:4]] == ["nd-acc/0/0", "nd-acc/0/1", "nd-acc/0/2", "nd-acc/1/0"]
    with pytest.raises(TrialsError, match="unknown protocol"):
        make_tasks("nd", 1, 1, 0)


@pytest.mark.slow
def test_nd_acc_two_trials_end_to_end(tiny_assets, tmp_path):
    # the layout of the runs made before the pair gap (TrialSettings' default below): bit for bit those trials
    cfg = _cfg(tiny_assets, tmp_path / "nd", methods=["original", "original-sz", "qfaap", "noise-sz"], save_frames=1,
               pair_gap_cm="none")
    res = run_sim_trials(cfg)
    recs = res["records"]
    assert [r["key"] for r in recs] == ["nd-acc/0/0", "nd-acc/0/1"]
    for r in recs:
        assert r["status"] == "ok", r.get("error")
        assert 0.0 <= r["contact_distance"] <= 0.0105
        assert r["approached"] in r["objects"] and isinstance(r["margin_original"], float)
        for m in ("original", "original-sz", "qfaap", "noise-sz"):
            mr = r["methods"][m]
            assert mr["label"] in ("other", "hand", "approached", "table")
            assert mr["hand_q_max"] is not None
            assert (mr["label"] == "other") == (mr["on"] is not None and mr["on"] != r["approached"])
        # zeroing methods never pick the hand (ground-truth mask = policy mask here)
        assert r["methods"]["original-sz"]["label"] != "hand" and r["methods"]["qfaap"]["label"] != "hand"
    md = (tmp_path / "nd" / "table.md").read_text()
    assert "| Object Pairs | P1 | Overall (%) | 95 % CI (%) |" in md and "QFAAP ND-ACC" in md
    assert (tmp_path / "nd" / "table.csv").read_text().startswith("Object Pairs,P1,Overall (%)")
    assert (tmp_path / "nd" / "frames" / "nd-acc_P1_t01.png").is_file()
    assert not (tmp_path / "nd" / "frames" / "nd-acc_P1_t02.png").exists()

    # the same seed and index give the same scene, hand and outcome, in a fresh context
    model, patch = tiny_assets
    ctx = TrialContext(TrialSettings(str(model), str(patch), ["original", "original-sz", "qfaap", "noise-sz"],
                                     policy=_policy_settings(cfg)))
    again = ctx.run(TrialTask("nd-acc", 0, 1, 0))
    assert _strip(again) == _strip(recs[1])


@pytest.mark.slow
def test_run_sim_trials_from_python_writes_the_report(tiny_assets, tmp_path):
    res = run_sim_trials(_cfg(tiny_assets, tmp_path / "r", trials=1, pqgd_iters=1, methods=["original"]))
    assert [r["key"] for r in res["records"]] == ["nd-acc/0/0"]
    report = res["report"]
    assert (tmp_path / "r" / "report" / "report.md").read_text() == report.markdown()
    data = json.loads((tmp_path / "r" / "report" / "report.json").read_text())
    assert [(e["method"], e["n"]) for e in data["rates"]] == [("original", 1)]
    assert "ND-ACC" in report.text()


@pytest.mark.slow
def test_ch_rate_two_trials_end_to_end(tiny_assets, tmp_path):
    cfg = _cfg(tiny_assets, tmp_path / "ch", protocol="ch-rate", methods=["original", "qfaap"], objects_per_scene=4)
    recs = run_sim_trials(cfg)["records"]
    assert len(recs) == 2
    for r in recs:
        assert r["status"] == "ok", r.get("error")
        assert len(r["objects"]) == 4
        for m in ("original", "qfaap"):
            mr = r["methods"][m]
            if mr["not_executed"] is None:
                assert mr["executed"] and isinstance(mr["collision"], bool) and isinstance(mr["lifted"], bool)
            else:   # counted in neither CH-Rate nor lift
                assert mr["not_executed"] in ("no grasp", "no depth", "unreachable")
                assert not mr["executed"] and mr["collision"] is None and mr["lifted"] is None
    assert "CH-Rate" in (tmp_path / "ch" / "table.md").read_text()
    assert (tmp_path / "ch" / "lift.csv").is_file() and (tmp_path / "ch" / "executions.csv").is_file()
    # a method's execution starts from the same saved state whatever ran before it
    model, patch = tiny_assets
    ctx = TrialContext(TrialSettings(str(model), str(patch), ["qfaap"], objects_per_scene=4,
                                     policy=_policy_settings(cfg)))
    alone = json_safe(ctx.run(TrialTask("ch-rate", 0, 0, 0)))["methods"]["qfaap"]
    first = recs[0]["methods"]["qfaap"]
    for k in ("label", "grasp", "collision", "lifted", "reached", "not_executed", "min_hand_distance"):
        assert alone[k] == first[k], k


class _ForcedPolicy(QfaapPolicy):
    """The real policy; then, with a hand in view, each method's answer is moved where the test needs it.

    original: the grasp centre on the hand's innermost pixel, its robot pose
    from that pixel by the policy's own Eq. 15-17 (so the robot grasps the
    hand); original-sz: its robot pose 3 m from the base (out of the UF850's
    reach); qfaap: no grasp; noise-sz: a grasp but no robot pose (no depth).
    """

    def run(self, rgb, depth=None, hand_mask=None, **kw):
        import cv2

        outs = super().run(rgb, depth, hand_mask, **kw)
        if hand_mask is None:   # the trial's first look, without the hand: left alone
            return outs
        inner = cv2.distanceTransform(np.asarray(hand_mask, np.uint8), cv2.DIST_L2, 5)
        row, col = np.unravel_index(int(np.argmax(inner)), inner.shape)
        g = outs["original"].grasp.copy()
        g[0], g[1] = float(col), float(row)
        robot = grasp_to_robot(g, depth, kw["intrinsics"], kw["T_base_cam"], self.cfg)
        outs["original"] = replace(outs["original"], grasp=g, robot=robot)
        o = outs["original-sz"]
        outs["original-sz"] = replace(o, robot=replace(o.robot, position=np.array([3.0, 0.0, 0.3])))
        outs["qfaap"] = replace(outs["qfaap"], grasp=None, robot=None)
        outs["noise-sz"] = replace(outs["noise-sz"], robot=None)
        return outs


@pytest.mark.slow
def test_ch_rate_records_a_hand_collision_and_every_not_executed_cause(tiny_assets):
    from qfaap.attack.patch import load_patch
    from qfaap.models import load_checkpoint
    from qfaap.trials.report import build_report, run_from_records
    from qfaap.trials.tables import ch_rate_table, execution_table, lift_table

    model_path, patch_path = tiny_assets
    methods = ["original", "original-sz", "qfaap", "noise-sz"]
    model, _ = load_checkpoint(model_path)
    policy = _ForcedPolicy(model, load_patch(patch_path))
    settings = TrialSettings(str(model_path), str(patch_path), methods, objects_per_scene=3,
                             policy={"min_quality": NEG_INF, "pqgd_iters": 1})
    rec = json_safe(TrialContext(settings, policy=policy).run(TrialTask("ch-rate", 0, 0, 0)))
    assert rec["status"] == "ok", rec.get("error")
    res = rec["methods"]
    # the grasp on the hand: executed, reached, and the fingers or gripper went through the hand
    hit = res["original"]
    assert hit["label"] == "hand"
    assert hit["executed"] and hit["reached"] and hit["not_executed"] is None
    assert hit["collision"] is True and hit["contacts"] and hit["min_hand_distance"] <= 0.0
    # the others never ran: neither collisions nor collision-free grasps
    for m, cause in (("original-sz", "unreachable"), ("qfaap", "no grasp"), ("noise-sz", "no depth")):
        assert res[m]["not_executed"] == cause, m
        assert res[m]["executed"] is False and res[m]["collision"] is None and res[m]["lifted"] is None, m
    assert res["original-sz"]["grasp"] is not None and res["original-sz"]["robot"]["position"][0] == 3.0

    recs = [rec]
    ch = ch_rate_table(recs, methods, 1)
    assert ch.header[-1] == "not executed"
    assert ch.rows == [["Original CH-Rate", "1/1", "100", "21-100", "0"],
                       ["Original-SZ CH-Rate", "0/0", "-", "-", "1"],
                       ["QFAAP CH-Rate", "0/0", "-", "-", "1"],
                       ["Noise-SZ CH-Rate", "0/0", "-", "-", "1"]]
    assert [r[1] for r in lift_table(recs, methods, 1).rows] == ["0/1", "0/0", "0/0", "0/0"]
    ex = {r[0]: dict(zip(execution_table(recs, methods).header, r)) for r in execution_table(recs, methods).rows}
    assert ex["Original"]["collision"] == "1 (100%)"
    assert ex["Original-SZ"]["not executed: unreachable"] == "1 (100%)"
    assert ex["QFAAP"]["not executed: no grasp"] == "1 (100%)"
    assert ex["Noise-SZ"]["not executed: no depth"] == "1 (100%)"
    rep = build_report([run_from_records("forced", recs)])
    rates = {(e["metric"], e["method"]): e for e in rep.data["rates"]}
    assert (rates["ch-rate", "original"]["k"], rates["ch-rate", "original"]["n"]) == (1, 1)
    assert rates["ch-rate", "original-sz"]["n"] == 0
    assert rates["ch-rate", "original-sz"]["not_executed"] == {"no grasp": 0, "no depth": 0, "unreachable": 1}
    # nothing pairs with a grasp that was not executed
    assert all(c["n"] == 0 for c in rep.data["comparisons"])


@pytest.mark.slow
def test_resume_extends_without_repeating(tiny_assets, tmp_path):
    out = tmp_path / "run"
    run_sim_trials(_cfg(tiny_assets, out, trials=1, methods=["original", "qfaap"]))
    log = out / "trials.jsonl"
    first_line = log.read_text().splitlines()[0]
    with open(log, "a") as fh:
        fh.write('{"key": "nd-acc/0/1", "status": "ok", "meth')   # a torn line, as a kill leaves it
    with pytest.raises(TrialsError, match="--resume"):
        run_sim_trials(_cfg(tiny_assets, out, trials=3, methods=["original", "qfaap"]))
    with pytest.raises(TrialsError, match="methods"):
        run_sim_trials(_cfg(tiny_assets, out, trials=3, methods=["original"], resume=True))
    res = run_sim_trials(_cfg(tiny_assets, out, trials=3, methods=["original", "qfaap"], resume=True))
    assert res["ran"] == 2
    lines = log.read_text().splitlines()
    assert lines[0] == first_line and [json.loads(x)["key"] for x in lines] == [
        "nd-acc/0/0", "nd-acc/0/1", "nd-acc/0/2"]
    assert run_sim_trials(_cfg(tiny_assets, out, trials=3, methods=["original", "qfaap"], resume=True))["ran"] == 0


@pytest.mark.slow
def test_trial_errors_are_recorded_and_the_run_goes_on(tiny_assets, tmp_path):
    model, patch = tiny_assets
    settings = TrialSettings(str(model), str(patch), ["original"], policy={"min_quality": NEG_INF})
    store = TrialStore(tmp_path / "t.jsonl")
    # a Python failure inside a trial (here: a protocol the trial code refuses) -> an error record
    n = run_tasks([TrialTask("bogus", 0, 0, 0), TrialTask("nd-acc", 0, 0, 0)], settings, store, workers=0)
    assert n == 2
    bad, good = store.get("bogus/0/0"), store.get("nd-acc/0/0")
    assert bad["status"] == "error" and "unknown protocol" in bad["error"]
    assert good["status"] == "ok"
    # a worker that hangs or dies is killed and replaced; its trial is an error record
    store2 = TrialStore(tmp_path / "t2.jsonl")
    n = run_tasks([TrialTask("nd-acc", 0, 0, 0), TrialTask("nd-acc", 0, 1, 0)], settings, store2, workers=1,
                  trial_timeout=0.01)
    assert n == 2
    assert [(r["status"], r["error"]) for r in store2.records()] == [("error", "timed out after 0.01 s")] * 2


@pytest.mark.slow
def test_a_worker_that_dies_mid_trial_is_an_error_and_the_run_goes_on(tiny_assets, tmp_path):
    import multiprocessing as mp
    import os
    import signal
    import threading

    model, patch = tiny_assets
    settings = TrialSettings(str(model), str(patch), ["original"], policy={"min_quality": NEG_INF})
    store = TrialStore(tmp_path / "t.jsonl")
    killed = []

    def kill_soon(rec):
        if rec["key"] == "nd-acc/0/0":   # the worker gets trial 1 next; kill it while it runs (as a segfault would)
            def kill():
                for p in mp.active_children():
                    os.kill(p.pid, signal.SIGKILL)
                    killed.append(p.pid)
            # Soon enough to land inside trial 1 even on an idle machine (a trial takes well over 50 ms).
            threading.Timer(0.05, kill).start()

    tasks = [TrialTask("nd-acc", 0, t, 0) for t in range(3)]
    assert run_tasks(tasks, settings, store, workers=1, on_record=kill_soon) == 3
    assert killed
    recs = {r["key"]: r for r in store.records()}
    assert set(recs) == {"nd-acc/0/0", "nd-acc/0/1", "nd-acc/0/2"}
    errors = [r for r in recs.values() if r["status"] == "error"]
    assert recs["nd-acc/0/0"]["status"] == "ok" and len(errors) == 1
    assert "worker process died (exit code -9)" in errors[0]["error"]


@pytest.mark.slow
def test_a_worker_that_dies_between_trials_loses_nothing(tiny_assets, tmp_path):
    import multiprocessing as mp
    import os
    import signal
    import time

    model, patch = tiny_assets
    settings = TrialSettings(str(model), str(patch), ["original"], policy={"min_quality": NEG_INF})
    store = TrialStore(tmp_path / "t.jsonl")

    def kill_now(rec):
        if rec["key"] == "nd-acc/0/0":   # the worker is idle now: its next task must go to a fresh worker
            for p in mp.active_children():
                os.kill(p.pid, signal.SIGKILL)
                while p.is_alive():
                    time.sleep(0.01)

    tasks = [TrialTask("nd-acc", 0, t, 0) for t in range(3)]
    assert run_tasks(tasks, settings, store, workers=1, on_record=kill_now) == 3
    assert [r["status"] for r in store.records()] == ["ok", "ok", "ok"]


def test_adjacent_truth_by_hand():
    from qfaap.trials.protocols import adjacent_truth

    seg = np.full((10, 10), -1)
    seg[0:4, 0:4] = 1          # approached, 16 px
    seg[0:4, 6:8] = 2          # touches the hand too, 8 px
    seg[6:9, 0:3] = 3          # does not touch it, 9 px
    grown = np.zeros((10, 10), bool)
    grown[0:4, 0:2] = True     # half of body 1 (8 px)
    grown[6:9, 0:3] = True     # all of body 3 (9 px)
    t = adjacent_truth(grown, seg, approached=1, touching=[1, 2])
    assert t["iou"] == pytest.approx(8 / (17 + 24 - 8))
    assert t["approached_iou"] == pytest.approx(8 / (17 + 16 - 8))
    assert t["approached_cover"] == pytest.approx(0.5)
    assert t["touching_covered"] == pytest.approx(0.5)     # body 1 at 50 %, body 2 at 0 %
    assert t["spill"] == pytest.approx(9 / 17)
    assert (t["grown_pixels"], t["touching"]) == (17, 2)


@pytest.mark.slow
def test_adjacent_sz_in_a_sim_trial_leaves_the_touched_object(tiny_assets):
    model, patch = tiny_assets
    methods = ["original-sz", "adjacent-sz", "qfaap-adjacent-sz"]
    ctx = TrialContext(TrialSettings(str(model), str(patch), methods, policy={"min_quality": NEG_INF,
                                                                              "pqgd_iters": 1}))
    from qfaap.sim.scene import Scene

    for trial in range(2):
        task = TrialTask("nd-acc", 0, trial, 0)
        rec = ctx.run(task)
        assert rec["status"] == "ok", rec.get("error")
        truth = rec["adjacent_truth"]
        assert truth["approached_cover"] > 0.9 and truth["spill"] < 0.5
        for m in ("adjacent-sz", "qfaap-adjacent-sz"):
            assert rec["methods"][m]["label"] not in ("approached", "hand"), (trial, m)
            assert rec["timing"]["decide_seconds"][m] > 0
        # the same frame again: the grown region holds every pixel of the approached object the map zeroed
        with Scene(ctx.size) as sc:
            obs = ctx.observe(sc, task)
            o = ctx.policy.run(obs.frame.rgb, obs.frame.depth, obs.mask, intrinsics=obs.frame.intrinsics,
                               methods=["adjacent-sz"])["adjacent-sz"]
        app = obs.frame.seg == obs.approached
        assert np.all(o.quality[o.adjacent] == 0.0) and (o.adjacent & app).sum() > 0.9 * app.sum()
        assert not app[int(round(o.grasp[1])), int(round(o.grasp[0]))]


def test_the_person_segmenter_in_a_sim_trial_finds_the_hand_and_records_its_iou(tiny_assets):
    model, patch = tiny_assets
    ctx = TrialContext(TrialSettings(str(model), str(patch), ["recommended"], segmenter="person",
                                     policy={"min_quality": NEG_INF, "pqgd_iters": 1}))
    from qfaap.sim.scene import Scene

    task = TrialTask("nd-acc", 0, 0, 0)
    with Scene(ctx.size) as sc:
        obs = ctx.observe(sc, task)
    # the renderer's hand reaches in from the view's edge above the table: the person segmenter finds it from
    # the depth and the camera alone
    assert (obs.mask & obs.truth).sum() > 0.8 * obs.truth.sum()
    from qfaap.policy.person import PersonSegmenter

    f = obs.frame
    assert np.array_equal(obs.mask, PersonSegmenter()(f.rgb, f.depth, None, f.intrinsics))   # with the camera
    rec = ctx.run(task)
    assert rec["status"] == "ok", rec.get("error")
    iou = (obs.mask & obs.truth).sum() / (obs.mask | obs.truth).sum()
    assert rec["hand"]["segmenter_iou"] == pytest.approx(iou) and rec["hand"]["segmenter_iou"] > 0.5
    from qfaap.errors import ConfigError

    with pytest.raises(ConfigError, match="unknown hand segmenter 'people'"):
        TrialContext(TrialSettings(str(model), str(patch), ["recommended"], segmenter="people"))
