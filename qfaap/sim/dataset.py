"""``qfaap make-dataset``: render simulated scenes and write them as Cornell or OCID datasets.

* ``single`` scenes (one object) go to the Cornell layout
  (``DIR/NN/pcdNNXXr.png``, ``pcdNNXXd.tiff``, ``pcdNNXXcpos.txt``), read by
  ``--dataset cornell --root DIR``;
* ``clutter`` scenes (10 objects) go to the OCID layout
  (``DIR/sim_clutter/table/top/seqNNN/{rgb,depth,seg_mask_*,Annotations}`` and
  ``DIR/data_split/{training_0,validation_0}.txt``), read by
  ``--dataset ocid --root DIR``.

Scene ``i`` is a pure function of ``(seed, i)``; finished scenes are skipped,
so an interrupted run resumes, and every file is written atomically (the
rectangle file last, so a scene counts as done only when complete). A
manifest (``qfaap_sim_dataset.json``) records the parameters, so a folder that
holds another dataset is refused instead of being mixed into.
"""

from __future__ import annotations

import json
import os
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Literal

import numpy as np

from ..fileio import atomic_imwrite, atomic_write_text
from ._bullet import SimError, min_distance
from .randomize import Randomization, apply_to_scene, draw_look, finish_frame
from .scene import OBJECT_MASS, STREAM_HAND, STREAM_LABELS, TABLE_TOP, Scene, rng_for

if TYPE_CHECKING:
    from .camera import Frame
    from .hand import Hand

MANIFEST = "qfaap_sim_dataset.json"
FORMAT = "qfaap-sim-dataset"
VERSION = 1
OCID_SEQ_LEN = 10


@dataclass(frozen=True)
class DatasetSpec:
    kind: Literal["single", "clutter"] = "single"
    n: int = 100
    seed: int = 0
    size: int = 224
    split: Literal["train", "novel", "all"] = "train"
    verify_physics: bool = False
    hand_prob: float = 0.0
    hands: float = 0.0
    randomize: Randomization | None = None   # domain randomisation (qfaap.sim.randomize); None = off

    def validate(self) -> None:
        if self.kind not in ("single", "clutter"):
            raise SimError(f"unknown --kind {self.kind!r}: use single or clutter")
        if int(self.n) < 1:
            raise SimError(f"--n must be at least 1, got {self.n}")
        if self.kind == "single" and self.n > 10000:
            raise SimError(f"--n {self.n} is too large for the Cornell layout (4-digit ids): at most 10000")
        if not 32 <= int(self.size) <= 1024:
            raise SimError(f"--size must be within 32-1024 px, got {self.size}")
        if self.split not in ("train", "novel", "all"):
            raise SimError(f"unknown --objects split {self.split!r}: use train, novel or all")
        if not 0.0 <= float(self.hand_prob) <= 1.0:
            raise SimError(f"--hand-prob must be within 0-1, got {self.hand_prob}")
        if not 0.0 <= float(self.hands) <= 1.0:
            raise SimError(f"--hands must be within 0-1 (the share of scenes with a hand), got {self.hands}")
        if self.hands > 0 and self.hand_prob > 0:
            raise SimError(f"--hands {self.hands} and --hand-prob {self.hand_prob} both place hands: use one "
                           "(--hands leaves the touched objects unlabelled, --hand-prob labels them)")
        if self.randomize is not None:
            self.randomize.validate()

    @property
    def hand_share(self) -> float:
        """The share of scenes with a hand, whichever option asked for it."""
        return float(self.hands or self.hand_prob)

    def manifest(self) -> dict:
        d = asdict(self)
        d.pop("n")   # more scenes may be added later to the same dataset
        if not self.hands:
            d.pop("hands")   # datasets made before --hands existed keep their manifest
        d.pop("randomize")
        if self.randomize is not None:   # recorded in full, so a resume with other knobs is refused
            d["randomize"] = self.randomize.to_dict()
        return {"format": FORMAT, "version": VERSION, **d}


@dataclass
class SceneStats:
    index: int
    seconds: float
    objects: int
    rects_per_object: list[int] = field(default_factory=list)
    verify_tried: int = 0
    verify_passed: int = 0
    skipped: bool = False


# ---------------------------------------------------------------------------------------------
# output folder

def prepare_out_dir(out: str | Path, spec: DatasetSpec) -> Path:
    """Create/check the output folder: writable, and empty or holding this same dataset."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise SimError(f"output {out} exists and is not a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / f".qfaap_write_test_{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise SimError(f"output folder {out} is not writable: {exc.strerror or exc}") from None
    mpath = out / MANIFEST
    want = spec.manifest()
    if mpath.is_file():
        try:
            have = json.loads(mpath.read_text())
        except (OSError, ValueError):
            raise SimError(f"{mpath} is not a qfaap dataset manifest (unreadable JSON)") from None
        if have != want:
            raise SimError(f"output folder {out} holds another dataset: {_manifest_diff(have, want)}")
    else:
        if any(p.name != MANIFEST and not p.name.startswith(".") for p in out.iterdir()):
            raise SimError(f"output folder {out} holds another dataset (files without a {MANIFEST}); "
                           "use an empty folder")
        atomic_write_text(mpath, json.dumps(want, indent=2, sort_keys=True) + "\n")
    return out


def _manifest_diff(have: dict, want: dict) -> str:
    """The keys where a folder's manifest and the asked dataset differ (randomisation knob by knob)."""
    parts = []
    for k in sorted(set(have) | set(want)):
        a, b = have.get(k), want.get(k)
        if a == b:
            continue
        if k == "randomize" and isinstance(a, dict) and isinstance(b, dict):
            parts += [f"randomize.{n}={a.get(n)!r} (asked {b.get(n)!r})" for n in sorted(set(a) | set(b))
                      if a.get(n) != b.get(n)]
        elif k == "randomize":
            parts.append(f"randomize={'off' if a is None else 'on'} (asked {'off' if b is None else 'on'})")
        else:
            parts.append(f"{k}={a!r} (asked {b!r})")
    return ", ".join(parts)


def ocid_location(index: int) -> tuple[str, str]:
    return f"sim_clutter/table/top/seq{index // OCID_SEQ_LEN:03d}", f"result_{index:05d}.png"


def scene_done(out: Path, kind: str, index: int) -> bool:
    if kind == "single":
        from ..data.cornell import cornell_paths
        return cornell_paths(out, index)["grasps"].is_file()
    seq, name = ocid_location(index)
    return (out / seq / "Annotations" / f"{name[:-4]}.txt").is_file()


# ---------------------------------------------------------------------------------------------
# one scene

@dataclass
class SceneSample:
    rgb: np.ndarray
    depth: np.ndarray
    rects: dict[int, np.ndarray]    # object body -> (N, 5)
    bodies: list[int]               # object bodies in instance order (instance k+1 = bodies[k])
    seg: np.ndarray
    hand_mask: np.ndarray | None
    verify_tried: int = 0
    verify_passed: int = 0
    touched: list[int] = field(default_factory=list)   # --hands: the object bodies the hand touches (unlabelled)

    def all_rects(self) -> np.ndarray:
        parts = [self.rects[b] for b in self.bodies if len(self.rects[b])]
        return np.concatenate(parts) if parts else np.zeros((0, 5))

    def instance_mask(self) -> np.ndarray:
        inst = np.zeros(self.seg.shape, np.uint16)
        for k, b in enumerate(self.bodies, 1):
            inst[self.seg == b] = k
        return inst


#: how many times unlabelled objects are removed and the scene re-labelled
MAX_PRUNE_ROUNDS = 3


def render_scene(sc: Scene, spec: DatasetSpec, index: int) -> SceneSample:
    """Lay out, render and label scene ``index`` (and verify its rectangles when asked).

    With a hand (``hand_prob`` or ``hands``, the same draw), labels avoid the
    hand. ``hand_prob`` still labels the object the hand touches; ``hands``
    labels only the objects the hand does not touch (within 1 cm, as the
    trials' ``Hand.adjacent``): the hand and what it touches carry no
    rectangle, and no rectangle's footprint reaches onto them.

    With ``spec.randomize``, the scene is rendered under its drawn look
    (table, light, camera: :mod:`qfaap.sim.randomize`) and labelled on that
    very frame, and the sample holds the textured, sensor-degraded RGB and
    depth; the scene's camera is restored afterwards.
    """
    sc.build("single" if spec.kind == "single" else "clutter", spec.seed, index, split=spec.split)
    hand = _place_hand(sc, spec, index)
    look = draw_look(spec.randomize, spec.seed, index) if spec.randomize is not None else None
    camera, pose = sc.camera, None
    if look is not None:
        sc.camera, pose = apply_to_scene(sc, look)
    try:
        frame, sample = _label_scene(sc, spec, index, hand, pose)
        if spec.verify_physics:
            verify_rects(sc, frame, sample)
    finally:
        sc.camera = camera
    if look is not None:
        sample.rgb, sample.depth = finish_frame(frame, look, sc.table, sample.bodies, TABLE_TOP)
    return sample


def _place_hand(sc: Scene, spec: DatasetSpec, index: int) -> Hand | None:
    """The scene's hand (None without one): the share's draw, then a target object, from the hand's stream."""
    from .hand import place_hand

    hrng = rng_for(spec.seed, index, STREAM_HAND)
    if spec.hand_share > 0 and hrng.random() < spec.hand_share:
        target = sc.objects[int(hrng.integers(len(sc.objects)))]
        try:
            return place_hand(sc, target, hrng)
        except SimError:
            return None
    return None


def _label_scene(sc: Scene, spec: DatasetSpec, index: int, hand: Hand | None,
                 pose: np.ndarray | None) -> tuple[Frame, SceneSample]:
    """Render and label the built scene, pruning objects no grasp reaches; ``(frame, sample)``.

    ``pose`` is the camera pose to render from (None: the scene's own).
    """
    from .labels import label_frame

    exclude_touched = hand is not None and spec.hands > 0
    label_rng = rng_for(spec.seed, index, STREAM_LABELS)
    touched: list[int] = []
    for _ in range(MAX_PRUNE_ROUNDS + 1):
        frame = sc.render(pose)
        hand_mask = hand.mask(frame) if hand is not None else None
        table_px = frame.seg == sc.table
        table_depth = float(np.median(frame.depth[table_px])) if table_px.any() else float(frame.depth.max())
        bodies = [b for b in sc.object_bodies() if (frame.seg == b).any()]
        if exclude_touched:
            # objects settle again after a pruning round, so what the hand touches is measured each time
            touched = [b for b in sc.object_bodies() if hand.distance_to(b, 0.011) <= TOUCH_DISTANCE]
        keep_out = hand_mask
        if touched:
            keep_out = hand_mask | np.isin(frame.seg, touched)
        rects = label_frame(frame, [b for b in bodies if b not in touched], table_depth, label_rng,
                            obstacle=keep_out)
        if touched:
            rects = {b: _off_region(r, keep_out) for b, r in rects.items()}
            rects.update({b: np.zeros((0, 5)) for b in bodies if b in touched})
        # A grasp dataset labels every object it shows: objects that no antipodal grasp can reach in this
        # arrangement (hemmed in by taller neighbours, cut by the border) are taken out, the rest settle
        # again and are labelled anew. The hand's object stays (the hand rests against it), and so does
        # every object it touches under --hands (unlabelled on purpose).
        keep = ({hand.target_body} if hand is not None else set()) | set(touched)
        unlabelled = [o for o in sc.objects if o.body in rects and not len(rects[o.body]) and o.body not in keep]
        if not unlabelled:
            break
        for o in unlabelled:
            sc.remove_object(o)
        sc.settle()
    return frame, SceneSample(frame.rgb, frame.depth, rects, bodies, frame.seg, hand_mask, touched=touched)


#: m: an object this close to the hand touches it (as ``Hand.adjacent``, the trials' hand-object gap)
TOUCH_DISTANCE = 0.01


def _off_region(rects: np.ndarray, region: np.ndarray) -> np.ndarray:
    """The rectangles whose footprint (grown by a pixel) holds no pixel of ``region``."""
    from ..grasp import rect_footprint

    if not len(rects):
        return rects
    keep = [not (rect_footprint(r, region.shape, grow=1.0) & region).any() for r in rects]
    return rects[np.asarray(keep, dtype=bool)]


def verify_rects(sc: Scene, frame, sample: SceneSample) -> None:
    """Keep only rectangles whose free-gripper close-and-lift succeeds (each try from the same state)."""
    from .labels import rect_to_grasp
    from .robot import FreeGripper

    client = sc.client
    gripper = FreeGripper(client)
    state = client.saveState()
    bodies = sc.object_bodies()
    try:
        for b in sample.bodies:
            if not len(sample.rects[b]):
                continue
            # Objects more than 2 cm from the target cannot take part in its grasp: freeze them
            # (mass 0) while it is tried, which makes each physics step several times cheaper.
            frozen = [o for o in bodies if o != b and min_distance(client, b, o, 0.02) > 0.02]
            inertia = {o: client.getDynamicsInfo(o, -1)[2] for o in frozen}
            for o in frozen:
                client.changeDynamics(o, -1, mass=0.0)
            keep = []
            for rect in sample.rects[b]:
                client.restoreState(state)
                pos, yaw, stroke = rect_to_grasp(sc.camera, frame, rect, TABLE_TOP)
                ok = gripper.try_grasp(pos, yaw, min(stroke + 0.004, 0.084), b)
                sample.verify_tried += 1
                sample.verify_passed += int(ok)
                keep.append(ok)
            for o in frozen:
                client.changeDynamics(o, -1, mass=OBJECT_MASS, localInertiaDiagonal=inertia[o])
            sample.rects[b] = sample.rects[b][np.asarray(keep, dtype=bool)]
        client.restoreState(state)
    finally:
        client.removeState(state)
        gripper.remove()


def write_scene(out: Path, spec: DatasetSpec, index: int, sample: SceneSample) -> None:
    rects = sample.all_rects()
    if spec.kind == "single":
        from ..data.cornell import cornell_paths, write_cornell_sample
        if sample.hand_mask is not None:
            stem = cornell_paths(out, index)["rgb"]
            atomic_imwrite(stem.with_name(stem.name.replace("r.png", "hand.png")),
                           sample.hand_mask.astype(np.uint8) * 255, rgb=False)
        write_cornell_sample(out, index, sample.rgb, sample.depth, rects)
    else:
        from ..data.ocid import write_ocid_sample
        seq, name = ocid_location(index)
        if sample.hand_mask is not None:
            atomic_imwrite(out / seq / "hand_mask" / name, sample.hand_mask.astype(np.uint8) * 255, rgb=False)
        inst = sample.instance_mask()
        # Synthetic objects have no OCID class: instance k is written as class k, so the
        # per-class evaluation of OCID becomes a per-object one.
        write_ocid_sample(out, seq, name, sample.rgb, sample.depth, rects,
                          semantic_mask=np.minimum(inst, 31).astype(np.uint8), instance_mask=inst)


def _work(out: str, spec: DatasetSpec, index: int) -> SceneStats:
    t0 = time.perf_counter()
    with Scene(size=spec.size) as sc:
        sample = render_scene(sc, spec, index)
    write_scene(Path(out), spec, index, sample)
    return SceneStats(index, time.perf_counter() - t0, len(sample.bodies),
                      [len(sample.rects[b]) for b in sample.bodies], sample.verify_tried, sample.verify_passed)


def write_ocid_splits(out: Path, n: int) -> None:
    """``training_0`` / ``validation_0`` over the finished scenes: every tenth scene is validation.

    Scenes of one sequence are independent layouts (unlike OCID's, which add
    objects one by one), so a scene-wise split leaks nothing.
    """
    from ..data.ocid import write_ocid_split

    train, val = [], []
    for i in range(n):
        if scene_done(out, "clutter", i):
            seq, name = ocid_location(i)
            (val if i % 10 == 9 else train).append((seq, name))
    write_ocid_split(out, "training_0", train)
    write_ocid_split(out, "validation_0", val)


def make_dataset(spec: DatasetSpec, out: str | Path, *, workers: int = 1, progress: bool = True) -> list[SceneStats]:
    """Render scenes ``0 .. n-1`` into ``out`` (skipping finished ones); return per-scene statistics."""
    spec.validate()
    out = prepare_out_dir(out, spec)
    todo = [i for i in range(spec.n) if not scene_done(out, spec.kind, i)]
    stats: list[SceneStats] = [SceneStats(i, 0.0, 0, skipped=True) for i in range(spec.n) if i not in set(todo)]
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=spec.n, initial=spec.n - len(todo), desc=f"make-dataset {spec.kind}", unit="scene")
    try:
        if workers <= 1 or len(todo) <= 1:
            for i in todo:
                stats.append(_work(str(out), spec, i))
                if bar is not None:
                    bar.update(1)
        else:
            import multiprocessing as mp
            with ProcessPoolExecutor(max_workers=int(workers), mp_context=mp.get_context("spawn")) as pool:
                futs = [pool.submit(_work, str(out), spec, i) for i in todo]
                for fut in as_completed(futs):
                    stats.append(fut.result())
                    if bar is not None:
                        bar.update(1)
    finally:
        if bar is not None:
            bar.close()
        if spec.kind == "clutter":
            write_ocid_splits(out, spec.n)
    return sorted(stats, key=lambda s: s.index)


def write_preview(spec: DatasetSpec, path: str | Path, index: int = 0) -> Path:
    """A PNG of one clutter scene with a hand: RGB with the labelled rectangles | the hand mask.

    With ``spec.randomize`` the scene wears its drawn look, as the dataset's scenes do.
    """
    import cv2

    from ..grasp import rects_to_corners
    from .hand import place_hand
    from .labels import label_frame

    with Scene(size=spec.size) as sc:
        sc.build("clutter", spec.seed, index, split=spec.split)
        hrng = rng_for(spec.seed, index, STREAM_HAND)
        hand = place_hand(sc, sc.objects[int(hrng.integers(len(sc.objects)))], hrng)
        look = draw_look(spec.randomize, spec.seed, index) if spec.randomize is not None else None
        pose = None
        if look is not None:
            sc.camera, pose = apply_to_scene(sc, look)
        frame = sc.render(pose)
        mask = hand.mask(frame)
        table_depth = float(np.median(frame.depth[frame.seg == sc.table]))
        bodies = [b for b in sc.object_bodies() if (frame.seg == b).any()]
        rects = label_frame(frame, bodies, table_depth, rng_for(spec.seed, index, STREAM_LABELS), obstacle=mask)
        rgb = frame.rgb if look is None else finish_frame(frame, look, sc.table, bodies)[0]
    img = rgb.copy()
    for r in rects.values():
        for cs in rects_to_corners(r):
            pts = np.round(cs).astype(np.int32)
            cv2.polylines(img, [pts], True, (255, 40, 40), 1, cv2.LINE_AA)
            cv2.line(img, tuple(int(v) for v in pts[1]), tuple(int(v) for v in pts[2]), (40, 220, 40), 1)
    over = rgb.copy()
    over[mask] = (0.45 * over[mask] + 0.55 * np.array([255, 0, 255])).astype(np.uint8)
    mask_rgb = np.repeat((mask * 255).astype(np.uint8)[..., None], 3, axis=2)
    big = np.concatenate([img, over, mask_rgb], axis=1)
    big = cv2.resize(big, None, fx=2, fy=2, interpolation=cv2.INTER_NEAREST)
    return atomic_imwrite(path, big)
