#!/usr/bin/env python3
"""The development data of the real-hands protocol, taken out of the datasets' git mirrors (nothing else read).

Two datasets (``../shared/data/real-samples/SOURCES.md``, "Real hands"); neither has a licence file, so what
this writes stays outside the repository and is never committed (``real_hands.sh`` reads it from ``../data/...``
beside the checkout by default):

* ``dexycb MIRROR OUT``: hankpan99/DexYCB-Reproduction, sequence ``20221001_171108``. For each development view
  (141722075121, 140122073562; the six others are a held-out test and are refused) and frame (default 0-72
  every 6th; only 0-75 are labelled, later ones are refused) it writes, in the layout of
  ``../shared/data/real-samples/dexycb-dev/`` so that one reader serves both, ``OUT/<serial>/``:
  ``<serial>_color_NNNNNN.jpg`` (the JPEG as stored), ``<serial>_depth_NNNNNN.npy`` (float32 millimetres,
  aligned to colour, as stored), ``<serial>_intrinsics.json`` (``fx, fy, cx, cy`` of the ``color:`` block of
  ``data/calibration/intrinsics/<serial>_640x480.yml``) and ``hand_keypoints.json``
  (``{"<serial>_NNNNNN": 21 x [x, y, visible]}``) from the CVAT files ``cvat_kpts/annotations_{1,2}.xml``.
* ``handseg MIRROR OUT``: CristianBold4/HandSegmentationCV, images 01-10 (11-30 are a held-out test and are
  refused): ``OUT/rgb/NN.jpg`` and ``OUT/mask/NN.png`` as stored.

The CVAT files, as read here: a file's tasks (one per view, listed in its ``<meta>``) number their frames
consecutively, so task ``k`` (in the meta's order) holds global frames ``148 k .. 148 k + 147``; each of a
view's 21 tracks (label ``00``-``20``, the keypoint index) has one ``<points>`` per frame whose attributes come
in a different order in the two files (they are read by name); a point after its track's last keyframe is a
stale copy of that keyframe, so it is written with ``visible`` 0, as are ``outside`` and ``occluded`` points.
Tracks of the held-out views are skipped by their ``task_id`` before any of their points is looked at.

Usage::

    python scripts/results/real_data.py dexycb MIRROR/hankpan99+DexYCB-Reproduction/repo ../data/dexycb-dev-full
    python scripts/results/real_data.py handseg MIRROR/CristianBold4+HandSegmentationCV/repo ../data/handseg-dev

(``MIRROR/...``: a bare git copy of each repository, e.g. ``git clone --mirror``; ``../data``: beside the
checkout, outside it, where ``scripts/results/real_hands.sh`` looks.)
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any, Callable

#: the development views; the other six are a held-out test
DEV_VIEWS = ("141722075121", "140122073562")
#: frames with keypoint labels (later frames repeat the last keyframe)
LABELLED_FRAMES = range(0, 76)
DEFAULT_FRAMES = tuple(range(0, 76, 6))
#: HandSegmentationCV's development images; 11-30 are a held-out test
DEV_IMAGES = tuple(range(1, 11))
SEQUENCE = "data/20221001_171108"
ANNOTATIONS = tuple(f"{SEQUENCE}/cvat_kpts/annotations_{i}.xml" for i in (1, 2))
KEYPOINTS = 21


class HeldOutError(SystemExit):
    """A request for held-out or unlabelled data: refused, never silently skipped."""


def _refuse(items: list, allowed, what: str, why: str, name: Callable[[Any], str] = str) -> list:
    """``items`` when every one is in ``allowed``; otherwise a one-line refusal naming the others."""
    bad = [i for i in items if i not in allowed]
    if bad:
        raise HeldOutError(f"real_data.py: {what} {', '.join(map(name, bad))} {why}; refused")
    return list(items)


def check_views(views: list[str]) -> list[str]:
    """``views`` when every one is a development view; otherwise a refusal naming the held-out ones."""
    return _refuse(views, DEV_VIEWS, "view(s)", f"are held out (development views: {', '.join(DEV_VIEWS)})")


def check_frames(frames: list[int]) -> list[int]:
    """``frames`` when every one is labelled (0-75); otherwise a refusal."""
    return _refuse(frames, LABELLED_FRAMES, "frame(s)", "have no keypoint labels (only 0-75 are labelled)")


def check_images(images: list[int]) -> list[int]:
    """``images`` when every one is a development image (1-10); otherwise a refusal naming the held-out ones."""
    return _refuse(images, DEV_IMAGES, "HandSegmentationCV image(s)", "are held out (development images: 01-10)",
                   lambda i: f"{i:02d}")


def git_blob(git_dir: Path, path: str, rev: str = "HEAD") -> bytes:
    """The bytes of ``rev:path`` in the bare mirror ``git_dir`` (one-line error naming the file)."""
    r = subprocess.run(["git", f"--git-dir={git_dir}", "show", f"{rev}:{path}"], capture_output=True)
    if r.returncode != 0:
        msg = (r.stderr.decode(errors="replace").strip().splitlines() or ["git show failed"])[-1]
        raise SystemExit(f"real_data.py: cannot read {path} from {git_dir}: {msg}")
    return r.stdout


def color_intrinsics(text: bytes, name: str) -> dict[str, float]:
    """``{fx, fy, cx, cy}`` of the ``color:`` block of a RealSense-style intrinsics YAML, read by qfaap's own
    reader (:func:`qfaap.policy.frames.read_intrinsics`, which wants a file)."""
    import tempfile

    from qfaap.errors import QfaapError
    from qfaap.policy.frames import read_intrinsics

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / Path(name).name
        path.write_bytes(text)
        try:
            intr = read_intrinsics(path)
        except QfaapError as exc:
            raise SystemExit(f"real_data.py: {name}: {str(exc).splitlines()[0]}") from None
    return {"fx": intr.fx, "fy": intr.fy, "cx": intr.cx, "cy": intr.cy}


def _task_starts(root: ET.Element) -> dict[str, tuple[str, int]]:
    """``{task id: (view serial, first global frame)}`` of a CVAT project file's meta, in its task order."""
    starts: dict[str, tuple[str, int]] = {}
    first = 0
    for task in root.iterfind("meta/project/tasks/task"):
        starts[task.findtext("id")] = (task.findtext("name"), first)
        first += int(task.findtext("size"))
    return starts


def _track_points(track: ET.Element, first: int) -> dict[int, list]:
    """``{local frame: [x, y, visible]}`` of one keypoint track (``first``: the task's first global frame)."""
    rows = [(int(p.get("frame")) - first, p) for p in track.iterfind("points")]
    keyframes = [f for f, p in rows if p.get("keyframe") == "1"]
    last_key = max(keyframes) if keyframes else -1
    out = {}
    for f, p in rows:
        x, y = (float(v) for v in p.get("points").split(","))
        visible = p.get("outside") == "0" and p.get("occluded") == "0" and f <= last_key
        out[f] = [x, y, int(visible)]
    return out


def parse_cvat(xml: bytes, views: list[str], name: str = "annotations") -> dict[str, dict[int, list[list]]]:
    """``{serial: {frame: 21 x [x, y, visible]}}`` of the development ``views`` found in one CVAT file.

    Tracks of any other task are skipped by their ``task_id`` without reading their points; a keypoint with
    no ``<points>`` in a frame is ``[0, 0, 0]``.
    """
    views = check_views(views)
    try:
        root = ET.fromstring(xml)
    except ET.ParseError as exc:
        raise SystemExit(f"real_data.py: {name} is not CVAT XML ({exc})") from None
    tasks = _task_starts(root)
    found: dict[str, dict[int, dict[int, list]]] = {}
    for track in root.iterfind("track"):
        serial, first = tasks.get(track.get("task_id"), (None, 0))
        if serial not in views:
            continue   # a held-out view (or an unknown task): its points are never read
        found.setdefault(serial, {})[int(track.get("label"))] = _track_points(track, first)
    out: dict[str, dict[int, list[list]]] = {}
    for serial, tracks in found.items():
        frames = sorted({f for t in tracks.values() for f in t})
        out[serial] = {f: [tracks.get(k, {}).get(f, [0.0, 0.0, 0]) for k in range(KEYPOINTS)] for f in frames}
    return out


def _write(path: Path, data: bytes, wrote: list[Path]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data)
    wrote.append(path)


def extract_dexycb(git_dir: Path, out: Path, views: list[str], frames: list[int]) -> list[Path]:
    """Write the development views' frames, intrinsics and keypoints under ``out/<serial>/``; returns the files."""
    views, frames = check_views(views), check_frames(frames)
    keypoints: dict[str, dict[int, list]] = {}
    for ann in ANNOTATIONS:
        for serial, per_frame in parse_cvat(git_blob(git_dir, ann), views, ann).items():
            keypoints.setdefault(serial, {}).update(per_frame)
    wrote: list[Path] = []
    for serial in views:
        if serial not in keypoints:
            raise SystemExit(f"real_data.py: no keypoint tracks for view {serial} in {', '.join(ANNOTATIONS)}")
        folder = out / serial
        for f in frames:
            _write(folder / f"{serial}_color_{f:06d}.jpg", git_blob(git_dir, f"{SEQUENCE}/{serial}/color_{f:06d}.jpg"),
                   wrote)
            _write(folder / f"{serial}_depth_{f:06d}.npy",
                   git_blob(git_dir, f"{SEQUENCE}/{serial}/aligned_depth_to_color_{f:06d}.npy"), wrote)
        yml = f"data/calibration/intrinsics/{serial}_640x480.yml"
        intr = color_intrinsics(git_blob(git_dir, yml), yml)
        _write(folder / f"{serial}_intrinsics.json", (json.dumps(intr) + "\n").encode(), wrote)
        missing = [f for f in frames if f not in keypoints[serial]]
        if missing:
            raise SystemExit(f"real_data.py: view {serial} has no keypoints for frame(s) {missing}")
        labels = {f"{serial}_{f:06d}": keypoints[serial][f] for f in frames}
        _write(folder / "hand_keypoints.json", json.dumps(labels, indent=0).encode(), wrote)
    return wrote


def extract_handseg(git_dir: Path, out: Path, images: list[int]) -> list[Path]:
    """Write HandSegmentationCV's development images and masks under ``out/{rgb,mask}/``; returns the files."""
    wrote: list[Path] = []
    for i in check_images(images):
        for kind, suffix in (("rgb", "jpg"), ("mask", "png")):
            _write(out / kind / f"{i:02d}.{suffix}", git_blob(git_dir, f"HandSegmentation/{kind}/{i:02d}.{suffix}"),
                   wrote)
    return wrote


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("dataset", choices=("dexycb", "handseg"))
    ap.add_argument("mirror", type=Path, help="the dataset's git directory (the fetch tool's mirror)")
    ap.add_argument("out", type=Path, help="the output folder (outside the repository)")
    ap.add_argument("--views", nargs="+", default=list(DEV_VIEWS), help="dexycb: development views to write")
    ap.add_argument("--frames", nargs="+", type=int, default=list(DEFAULT_FRAMES),
                    help="dexycb: frames to write (default 0-72 every 6th)")
    ap.add_argument("--images", nargs="+", type=int, default=list(DEV_IMAGES),
                    help="handseg: image numbers to write (default 1-10)")
    args = ap.parse_args(argv)
    if args.dataset == "dexycb":
        wrote = extract_dexycb(args.mirror, args.out, args.views, args.frames)
    else:
        wrote = extract_handseg(args.mirror, args.out, args.images)
    for p in wrote:
        print(p)
    print(f"{len(wrote)} file(s) written under {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
