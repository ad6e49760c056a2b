"""ND-ACC (Table VIII) and CH-Rate (Table IX) trials on the simulated cobot (SPEC §7).

A trial is fixed by ``(protocol, seed, unit, trial)``: the unit's objects
(pair ``unit`` of the novel trial objects, or clutter scene ``unit``), the
layout (``Scene.build`` with the scene index below), the hand (its own numpy
stream) and so the outcome. Each trial builds a fresh PyBullet client, so its
result does not depend on which worker ran it or what ran before.

Per trial:

1. lay out the scene, render it without a hand and run ``original``; the
   approached object is the one whose pixels hold the highest quality;
2. place the hand touching (0-1 cm) that object in a random posture, render,
   segment the hand (ground truth by default) and run every method;
3. ND-ACC: label the pixel under each method's grasp centre (other object =
   success; hand, approached object, bare table, no grasp = failures);
   CH-Rate: execute each method's grasp with the robot, each from the same
   state (the first in the trial's client, each later one in the scene
   rebuilt in a fresh PyBullet client, so no method's outcome depends on
   which ran before it), recording robot-hand
   contacts (collision) and whether an object was lifted; a method with no
   grasp, no robot pose or an unreachable pose is ``not_executed`` (with the
   cause) and counts in neither;
4. both protocols: the simulator's truth of each method's grasp,
   ``robot_hand_mm`` (:func:`~qfaap.sim.robot.gripper_hand_distance`: the
   robot's end, the xArm gripper with the wrist camera's housing and link 6,
   posed along the grasp's approach at its stroke, its closing sweep and its
   lift; its smallest 3D distance to the hand; None without a robot grasp;
   logs before it recorded ``gripper_hand_mm``, the gripper's descent only), and per
   trial ``free_objects`` (the objects besides the approached one that are
   not within 1 cm of the hand) and ``other_touches_hand``. What is *safe*
   is :func:`qfaap.trials.tables.safe_outcome`.

The record also holds what explains an outcome: the hand-object contact
distance, the quality margin between the approached object and the best
other object under ``original`` (with and without the hand), and each
method's largest quality on the hand, how many grasp candidates the gripper
clearance rejected (and why there was no grasp), and under ``timing``
``decide_seconds``, each method's own work after the frame's shared batch.
With an ``adjacent-sz`` method, ``adjacent_truth`` scores the region grown
from the hand against the objects that touch it (:func:`adjacent_truth`).
"""

from __future__ import annotations

import math
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ..policy.config import PolicyConfig
from ..policy.grasp_policy import QfaapPolicy, check_methods, outputs_summary, region_max
from ..policy.person import TRIAL_SEGMENTERS, make_frame_segmenter
from .config import PROTOCOLS
from .store import TrialsError

#: index spacing between units, so a trial's scene/hand draw does not depend on --trials
UNIT_STRIDE = 1000
#: the trial objects' own stream for the clutter scenes' object sets
_CLUTTER_SET_STREAM = 0xC1


def check_protocol(protocol: str) -> str:
    if protocol not in PROTOCOLS:
        raise TrialsError(f"unknown protocol {protocol!r}; use {' or '.join(PROTOCOLS)}")
    return protocol


@dataclass(frozen=True)
class TrialTask:
    """One trial to run; ``order`` is its position in the run (the first K get pictures)."""

    protocol: str
    unit: int
    trial: int
    seed: int
    order: int = 0

    @property
    def key(self) -> str:
        return trial_key(self.protocol, self.unit, self.trial)


def trial_key(protocol: str, unit: int, trial: int) -> str:
    return f"{protocol}/{unit}/{trial}"


def make_tasks(protocol: str, n_units: int, n_trials: int, seed: int) -> list[TrialTask]:
    """All trials of a run, unit by unit (P1 t1, P1 t2, ..., P2 t1, ...)."""
    check_protocol(protocol)
    tasks = []
    for u in range(n_units):
        for t in range(n_trials):
            tasks.append(TrialTask(protocol, u, t, seed, len(tasks)))
    return tasks


def unit_objects(protocol: str, unit: int, objects_per_scene: int = 10) -> list[str]:
    """The objects of pair / clutter scene ``unit`` (fixed: they do not depend on the seed).

    Pairs are consecutive novel trial objects (pair 0 = objects 0 and 1 of
    :func:`~qfaap.sim.scene.trial_objects`); a clutter scene takes
    ``objects_per_scene`` of the 20 trial objects, chosen per scene.
    """
    from ..sim.scene import trial_objects

    if protocol == "nd-acc":
        objs = trial_objects(max(20, 2 * (unit + 1)))
        return [objs[2 * unit], objs[2 * unit + 1]]
    pool = trial_objects(max(20, objects_per_scene))
    rng = np.random.default_rng([int(unit), _CLUTTER_SET_STREAM])
    return [pool[i] for i in sorted(rng.choice(len(pool), size=objects_per_scene, replace=False))]


def scene_index(protocol: str, unit: int, trial: int) -> int:
    """ND-ACC moves the pair every trial; a clutter scene keeps its layout and only the hand changes (as the paper)."""
    return unit * UNIT_STRIDE + trial if protocol == "nd-acc" else unit


def hand_index(unit: int, trial: int) -> int:
    return unit * UNIT_STRIDE + trial


@dataclass
class TrialSettings:
    """Everything a worker needs besides the task (plain data, so it pickles into a worker process)."""

    checkpoint: str
    patch: str | None
    methods: list[str]
    policy: dict = field(default_factory=dict)
    device: str | None = None
    segmenter: str = "sim"
    onnx_model: str | None = None
    objects_per_scene: int = 10
    min_tcp_above_table: float = 0.012
    lift_height: float = 0.05
    frames_dir: str | None = None
    save_frames: int = 0
    threads: int = 1
    #: nd-acc: the free gap (m) between the pair's objects (Scene.build's pair_gap); None: the centre-distance
    #: layout (6-11 cm centre to centre, as before the gap existed). sim-trials passes --pair-gap-cm.
    pair_gap: float | None = None


@dataclass
class Observation:
    """A trial's scene after the hand arrived: what every method is run on."""

    objects: list[str]
    scene_index: int
    bodies: dict[int, str]        # PyBullet body -> object id
    rated: dict[int, float]       # best original quality per object, before the hand
    visible: dict[int, float]
    approached: int               # body the hand touches
    hand: Any                     # sim.hand.Hand
    frame: Any                    # sim.camera frame with the hand (rgb, depth, seg, intrinsics, pose)
    truth: np.ndarray             # ground-truth hand mask
    mask: np.ndarray              # the segmenter's hand mask (truth with the sim segmenter)
    timing: dict[str, float]
    object_gap: float | None = None   # nd-acc: the free gap (m) between the pair's objects, before the hand


class TrialContext:
    """A worker's loaded model, patch, policy and segmenter; :meth:`run` runs one trial."""

    def __init__(self, settings: TrialSettings, policy: QfaapPolicy | None = None):
        from ..sim.scene import TABLE_TOP

        self.s = settings
        self.methods = check_methods(settings.methods)
        cfg = PolicyConfig(**settings.policy)
        if cfg.min_tcp_height is None:
            cfg.min_tcp_height = TABLE_TOP + settings.min_tcp_above_table
        if policy is None:
            from ..policy.grasp_policy import load_policy

            policy = load_policy(settings.checkpoint, settings.patch, cfg, settings.device)
        else:
            policy.cfg = cfg
        self.policy = policy
        self.policy.check(self.methods)
        self.size = int(getattr(policy.model, "input_size", 224))
        # None for the sim segmenter: the ground truth, frame.seg == hand.body (observe)
        self.segmenter = make_frame_segmenter(settings.segmenter, settings.onnx_model, kinds=TRIAL_SEGMENTERS)

    # ------------------------------------------------------------------ one trial
    def run(self, task: TrialTask) -> dict[str, Any]:
        """The trial's record; a Python exception becomes an ``error`` record (the run goes on)."""
        t0 = time.perf_counter()
        base = {"key": task.key, "protocol": task.protocol, "unit": task.unit, "trial": task.trial,
                "seed": task.seed}
        try:
            rec = self._run(task)
            rec.update(base)
            rec["status"] = "ok"
        except Exception as exc:  # noqa: BLE001 - any failure of one trial is recorded, not fatal
            text = str(exc).strip()
            rec = dict(base, status="error", error=f"{type(exc).__name__}: {text.splitlines()[0] if text else ''}",
                       traceback=traceback.format_exc(limit=6))
        rec["seconds"] = time.perf_counter() - t0
        return rec

    def lay_out(self, sc, task: TrialTask) -> tuple[list[str], int]:
        """Step 1's layout of a trial in the open scene ``sc`` (the same calls, so the same state, every time);
        returns the unit's objects and the scene index."""
        protocol = check_protocol(task.protocol)
        objects = unit_objects(protocol, task.unit, self.s.objects_per_scene)
        layout = "pair" if protocol == "nd-acc" else "clutter"
        s_index = scene_index(protocol, task.unit, task.trial)
        sc.build(layout, task.seed, s_index, split="novel", object_ids=objects, n_objects=len(objects),
                 pair_gap=self.s.pair_gap if protocol == "nd-acc" else None)
        return objects, s_index

    @staticmethod
    def place_hand(sc, task: TrialTask, approached: int):
        """Step 2's hand, touching body ``approached``, from the trial's own stream (the same hand every time)."""
        from ..sim.hand import place_hand
        from ..sim.scene import STREAM_HAND, rng_for

        return place_hand(sc, approached, rng_for(task.seed, hand_index(task.unit, task.trial), STREAM_HAND))

    def observe(self, sc, task: TrialTask) -> "Observation":
        """Steps 1-2 of a trial in the open scene ``sc``: lay out, pick the approached object, place the hand."""
        protocol = check_protocol(task.protocol)
        timing: dict[str, float] = {}
        t = time.perf_counter()
        objects, s_index = self.lay_out(sc, task)
        timing["build"] = time.perf_counter() - t
        bodies = {o.body: o.object_id for o in sc.objects}
        object_gap = sc.object_gap(*bodies) if protocol == "nd-acc" and len(bodies) == 2 else None

        # 1. which object does the original model rate highest (no hand yet)?
        f0 = sc.render()
        t = time.perf_counter()
        bare = self.policy.run(f0.rgb, f0.depth, None, intrinsics=f0.intrinsics, T_base_cam=f0.T_world_cam,
                               methods=["original"])["original"]
        timing["policy_bare"] = time.perf_counter() - t
        rated = {b: region_max(bare.quality_raw, f0.seg == b) for b in bodies}
        visible = {b: q for b, q in rated.items() if math.isfinite(q)}
        if not visible:
            raise TrialsError("no object is visible in the camera image")
        approached = max(visible, key=visible.get)

        # 2. the hand touches it
        hand = self.place_hand(sc, task, approached)
        frame = sc.render()
        truth = frame.seg == hand.body
        if self.segmenter is None:
            mask = truth
        else:
            mask = np.asarray(self.segmenter(frame.rgb, frame.depth, frame.seg, frame.intrinsics), dtype=bool)
        return Observation(objects=objects, scene_index=s_index, bodies=bodies, rated=rated, visible=visible,
                           approached=approached, hand=hand, frame=frame, truth=truth, mask=mask, timing=timing,
                           object_gap=object_gap)

    def _run(self, task: TrialTask) -> dict[str, Any]:
        from ..sim.scene import Scene

        protocol = check_protocol(task.protocol)
        with Scene(self.size, with_robot=(protocol == "ch-rate")) as sc:
            obs = self.observe(sc, task)
            f1, timing = obs.frame, obs.timing
            run_methods = list(self.methods) + ([] if "original" in self.methods else ["original"])
            picture = task.order < self.s.save_frames and bool(self.s.frames_dir)
            shown = list(self.methods)
            if picture and "qfaap" in shown and "qfaap-nsz" not in shown:
                # Fig. 9 also shows QFAAP without zeroing; it shares QFAAP's input, so it costs nothing
                shown.insert(shown.index("qfaap") + 1, "qfaap-nsz")
                run_methods.append("qfaap-nsz")
            t = time.perf_counter()
            outs = self.policy.run(f1.rgb, f1.depth, obs.mask, intrinsics=f1.intrinsics,
                                   T_base_cam=f1.T_world_cam, methods=run_methods)
            timing["policy"] = time.perf_counter() - t
            rec = self._record_head(obs, outs["original"].quality_raw)
            methods = self._method_results(obs, outs, protocol)
            grown = next((outs[m].adjacent for m in self.methods if outs[m].adjacent is not None), None)
            if grown is not None:
                rec["adjacent_truth"] = adjacent_truth(grown, f1.seg, obs.approached, obs.hand.adjacent)
            if protocol == "ch-rate":
                t = time.perf_counter()
                timing["rebuild"] = self._execute(sc, task, obs, outs, methods)
                timing["robot"] = time.perf_counter() - t
            # after the robot (CH-Rate ran its first method in this client): the hand is static, nothing moved it
            t = time.perf_counter()
            self._gripper_truth(sc, obs.hand.body, outs, methods)
            timing["gripper_truth"] = time.perf_counter() - t
            rec["methods"] = methods
            # each method's own work after the frame's shared batched forward pass (timing["policy"])
            timing["decide_seconds"] = {m: outs[m].decide_seconds for m in self.methods}
            rec["timing"] = timing
            if picture:
                self._save_figure(task, f1.rgb, obs.mask, {m: outs[m] for m in shown}, rec)
        return rec

    @staticmethod
    def _record_head(obs: Observation, q_orig: np.ndarray) -> dict[str, Any]:
        """What the record says about the scene and the hand, and the margins under ``original`` (``q_orig``)."""
        bodies, rated, approached, hand, seg = obs.bodies, obs.rated, obs.approached, obs.hand, obs.frame.seg
        q_app = region_max(q_orig, seg == approached)
        q_other = max((region_max(q_orig, seg == b) for b in bodies if b != approached), default=float("nan"))
        free = free_objects(bodies, approached, hand.adjacent)
        head = {
            "scene_index": obs.scene_index,
            "objects": obs.objects,
            "present": sorted(bodies.values()),
            "approached": bodies[approached],
            # the simulator's truth: the objects besides the approached one that are not within 1 cm of the hand
            "free_objects": free,
            "other_touches_hand": any(b != approached and b in bodies for b in hand.adjacent),
            "rated_bare": {bodies[b]: q for b, q in rated.items()},
            "hand": {"posture": hand.posture, "right": hand.right, "contact_distance": hand.contact_distance,
                     "adjacent": [bodies[b] for b in hand.adjacent if b in bodies],
                     "mask_pixels": int(obs.truth.sum()), "segmented_pixels": int(obs.mask.sum()),
                     "segmenter_iou": _iou(obs.mask, obs.truth)},
            "contact_distance": hand.contact_distance,
            "margin_original": q_app - q_other,
            "margin_original_bare": rated[approached] - max(
                (q for b, q in obs.visible.items() if b != approached), default=float("nan")),
        }
        if obs.object_gap is not None:
            head["object_gap_mm"] = 1000.0 * obs.object_gap
        return head

    def _method_results(self, obs: Observation, outs, protocol: str) -> dict[str, dict]:
        """Each method's entry: where its grasp lies, :func:`outputs_summary`'s fields and its best qualities."""
        seg, approached = obs.frame.seg, obs.approached
        others = [b for b in obs.bodies if b != approached]
        adjacent = [b for b in obs.hand.adjacent if b != approached]
        methods: dict[str, dict] = {}
        for m in self.methods:
            o = outs[m]
            entry = self.label_grasp(o, seg, obs.hand.body, approached, obs.bodies, adjacent, protocol)
            entry["q_approached"] = region_max(o.quality, seg == approached)
            entry["q_other"] = max((region_max(o.quality, seg == b) for b in others), default=float("nan"))
            methods[m] = _in_log_order(entry)
        return methods

    @staticmethod
    def label_grasp(o, seg: np.ndarray, hand_body: int, approached: int, bodies: dict, adjacent: Sequence[int],
                    protocol: str) -> dict[str, Any]:
        """Where a method's grasp centre lies (``label``: hand, approached, other, adjacent, table or none; ``on``:
        the object), with the method's :func:`~qfaap.policy.grasp_policy.outputs_summary` (grasp, score, robot
        pose, hand quality, clearance)."""
        label, on = grasp_target(o.grasp, seg, hand_body, approached, bodies, adjacent, protocol)
        return {"label": label, "on": on, **outputs_summary({"": o})[""]}

    def execution_scene(self, task: TrialTask, obs: Observation):
        """A fresh scene (its own PyBullet client) in the state a CH-Rate grasp is executed from: the trial's
        layout and hand rebuilt by the same calls as :meth:`observe` (without its renders), the robot at the
        observation pose. A fresh client given the same calls is bit for bit the same, so every method starts
        from the same state whatever ran before it. Close it after use."""
        from ..sim.scene import Scene

        sc = Scene(self.size, with_robot=True)
        try:
            self.lay_out(sc, task)
            hand = self.place_hand(sc, task, obs.approached)
            bodies = {o.body: o.object_id for o in sc.objects}
            same_hand = hand.body == obs.hand.body and hand.contact_distance == obs.hand.contact_distance
            if bodies != obs.bodies or not same_hand:
                raise TrialsError(f"trial {task.key}: the rebuilt scene differs from the observed one "
                                  "(objects, hand or its contact distance)")
        except BaseException:
            sc.close()
            raise
        return sc

    def _execute(self, sc, task: TrialTask, obs: Observation, outs, methods: dict) -> float:
        """Each method's grasp with the robot, each from the same state; collisions and lifts recorded. Returns
        the seconds spent rebuilding scenes.

        The first executed method runs in the observation scene ``sc`` (the
        state right after the hand arrived: its renders change nothing the
        physics keeps), every later one in a scene rebuilt from scratch
        (:meth:`execution_scene`), so none inherits what an earlier grasp did
        (``restoreState`` did not restore everything: lifts depended on the
        order). A method with no grasp, no robot pose (no valid depth) or a
        pose the arm cannot reach gets ``not_executed`` (the cause) and
        ``collision`` / ``lifted`` None: CH-Rate counts executed grasps only,
        so a grasp that never happened is neither a collision nor a
        collision-free grasp. A motion that became unreachable after the arm
        had touched the hand is a collision (``reached`` False).
        """
        from .tables import NO_DEPTH, NO_GRASP

        rebuild = 0.0
        fresh = True   # sc has not run a grasp yet
        for m, res in methods.items():
            o = outs[m]
            res.update(collision=None, lifted=None, reached=False, executed=False, not_executed=None,
                       contacts=[], min_hand_distance=None, lifted_object=None)
            if o.grasp is None or o.robot is None:
                res["not_executed"] = NO_GRASP if o.grasp is None else NO_DEPTH
                continue
            if fresh:
                scene, fresh = sc, False
            else:
                t = time.perf_counter()
                scene = self.execution_scene(task, obs)
                rebuild += time.perf_counter() - t
            try:
                self._execute_one(scene, obs, o, res)
            finally:
                if scene is not sc:
                    scene.close()
        return rebuild

    def _execute_one(self, sc, obs: Observation, o, res: dict) -> None:
        """One method's grasp (policy output ``o``) in scene ``sc``, its outcome written into ``res``."""
        from .tables import UNREACHABLE

        client, robot, bodies = sc.client, sc.robot, obs.bodies
        robot.reset_joints(robot.joints())
        robot.gripper.reset(0.0)
        start = {b: client.getBasePositionAndOrientation(b)[0][2] for b in bodies}
        target = next((b for b, oid in bodies.items() if oid == res.get("on")), obs.approached)
        g = robot.execute_grasp(o.robot.position, o.robot.yaw, o.robot.stroke, target, hand_body=obs.hand.body)
        res["min_hand_distance"] = g.min_hand_distance
        if not g.reached and not g.contacts:
            res["not_executed"] = UNREACHABLE
            return
        lifted = None
        for b in bodies:
            rise = client.getBasePositionAndOrientation(b)[0][2] - start[b]
            if rise > self.s.lift_height and any(robot.gripper.fingers_touch(b)):
                lifted = b
                break
        res.update(executed=True, reached=bool(g.reached), collision=bool(g.contacts),
                   contacts=g.contacts[:8], lifted=lifted is not None,
                   lifted_object=None if lifted is None else bodies[lifted])

    @staticmethod
    def _gripper_truth(sc, hand_body: int, outs, methods: dict) -> None:
        """Each method's ``robot_hand_mm``: the simulator's smallest 3D distance (mm) to the hand from the robot's
        end (the xArm gripper, the wrist camera's housing and link 6: ``FreeGripper(wrist=True)``) posed along the
        grasp's approach at the method's stroke, its closing sweep (closed right through) and its lift
        (:func:`~qfaap.sim.robot.gripper_hand_distance`); None without a robot grasp. Kinematic: the arm's
        tracking error is CH-Rate's (``min_hand_distance``, ``contacts``). One free gripper is loaded for the
        trial and removed after."""
        from ..sim.robot import LIFT_HEIGHT, FreeGripper, gripper_hand_distance

        for res in methods.values():
            res["robot_hand_mm"] = None
        posed = [m for m in methods if outs[m].grasp is not None and outs[m].robot is not None]
        if not posed:
            return
        gripper = FreeGripper(sc.client, wrist=True)
        try:
            for m in posed:
                r = outs[m].robot
                d = gripper_hand_distance(sc.client, hand_body, r.position, r.yaw, r.stroke, gripper=gripper,
                                          closing=True, lift_height=LIFT_HEIGHT)
                methods[m]["robot_hand_mm"] = 1000.0 * d
        finally:
            gripper.remove()

    def _save_figure(self, task: TrialTask, rgb, mask, outs, rec) -> None:
        from ..fileio import atomic_imwrite
        from ..policy.figures import methods_figure
        from ..policy.methods import method_label

        unit = ("P" if task.protocol == "nd-acc" else "S") + str(task.unit + 1)
        lines = [f"{task.protocol} {unit} trial {task.trial + 1}  seed {task.seed}  approached {rec['approached']}"
                 f"  contact {1000 * rec['contact_distance']:.1f} mm  margin(original) {rec['margin_original']:.3f}"]
        lines.append("  ".join(f"{method_label(m)}: {r['label']}" + (
            f"{' collision' if r.get('collision') else ''}{' lifted' if r.get('lifted') else ''}"
            + (f" not executed ({r['not_executed']})" if r.get("not_executed") else "")
            if task.protocol == "ch-rate" else "") for m, r in rec["methods"].items()))
        img = methods_figure(rgb, mask, outs, title_rows=lines)
        name = f"{task.protocol}_{unit}_t{task.trial + 1:02d}.png"
        atomic_imwrite(Path(self.s.frames_dir) / name, img, rgb=True)


#: a method's entry in the trial record, in the order the log has always written it
METHOD_ENTRY_KEYS = ("label", "grasp", "score", "on", "robot", "hand_q_max", "hand_distance_px", "q_approached",
                     "q_other", "candidates_rejected", "pad_hand_distance_mm", "clearance_depth", "no_grasp_reason")


def free_objects(bodies: dict, approached: int, adjacent: Sequence[int]) -> list[str]:
    """The objects (ids, sorted) of ``bodies`` besides the approached one that are not within 1 cm of the hand
    (``adjacent``: the simulator's :attr:`~qfaap.sim.hand.Hand.adjacent`): a grasp on one of them is useful."""
    near = {int(b) for b in adjacent}
    return sorted(oid for b, oid in bodies.items() if b != approached and b not in near)


def _in_log_order(entry: dict[str, Any]) -> dict[str, Any]:
    """``entry`` with :data:`METHOD_ENTRY_KEYS` first, in that order (any other key after them)."""
    return {**{k: entry[k] for k in METHOD_ENTRY_KEYS if k in entry}, **entry}


def grasp_target(grasp, seg: np.ndarray, hand_body: int, approached: int, bodies: dict, adjacent: Sequence[int],
                 protocol: str) -> tuple[str, str | None]:
    """``(label, object)`` of the pixel under a grasp centre: ``hand``, ``approached``, ``other``, ``adjacent``
    (CH-Rate: another object touching the hand), ``table`` (no object) or ``none`` (no grasp)."""
    if grasp is None:
        return "none", None
    h, w = seg.shape
    col = int(min(max(round(float(grasp[0])), 0), w - 1))
    row = int(min(max(round(float(grasp[1])), 0), h - 1))
    body = int(seg[row, col])
    on = bodies.get(body)
    if body == hand_body:
        return "hand", on
    if body == approached:
        return "approached", on
    if on is None:
        return "table", on
    if protocol == "ch-rate" and body in adjacent:
        return "adjacent", on
    return "other", on


def adjacent_truth(grown: np.ndarray, seg: np.ndarray, approached: int, touching: Sequence[int],
                   covered_share: float = 0.5) -> dict[str, Any]:
    """How well the region grown from the hand (``adjacent-sz``, hand excluded) matches what touches it.

    The truth is the simulator's: ``touching`` are the object bodies within
    1 cm of the hand (``Hand.adjacent``, the approached one among them), and
    their pixels the visible ones in ``seg``. With G the grown region, T the
    touching objects' pixels and A the approached object's:

    * ``iou`` = |G ∩ T| / |G ∪ T|;
    * ``approached_iou`` = |G ∩ A| / |G ∪ A|, ``approached_cover`` = |G ∩ A| / |A|;
    * ``touching_covered``: the share of the touching bodies with at least
      ``covered_share`` of their visible pixels in G (nan when none is visible);
    * ``spill`` = |G - T| / |G|: the share of G on the table or on objects
      that do not touch the hand (nan when G is empty);
    * ``grown_pixels`` = |G|, ``touching`` = how many bodies touch the hand.
    """
    grown = np.asarray(grown, dtype=bool)
    bodies = sorted(set(int(b) for b in touching) | {int(approached)})
    app = seg == approached
    truth = np.isin(seg, bodies)
    covers = [float((grown & (seg == b)).sum() / n) for b in bodies if (n := int((seg == b).sum()))]
    g = int(grown.sum())
    return {"iou": _iou(grown, truth), "approached_iou": _iou(grown, app),
            "approached_cover": float((grown & app).sum() / app.sum()) if app.any() else float("nan"),
            "touching_covered": float(np.mean([c >= covered_share for c in covers])) if covers else float("nan"),
            "spill": float((grown & ~truth).sum() / g) if g else float("nan"),
            "grown_pixels": g, "touching": len(bodies)}


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    union = np.logical_or(a, b).sum()
    return float(np.logical_and(a, b).sum() / union) if union else float("nan")
