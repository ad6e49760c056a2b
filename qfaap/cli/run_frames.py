"""``qfaap run-frames``: the QFAAP policy on recorded frames (a video file or an image folder).

For a user with a camera and no robot: each frame (or its ``--roi``) is
centre-cropped (or resized) to the model's input size, the camera model
(``--intrinsics`` or ``--fx --fy --cx --cy``) following it, the hand is
segmented (skin colour or an ONNX model), every method runs, and the frame is
written with each method's quality map and chosen grasp (a video for a video
input, one image per frame for a folder), plus ``grasps.jsonl`` with each
method's grasp in the model's and the recorded frame's pixels and, given depth,
in the camera (or, with ``--camera-pose``, the robot or the table) frame, and
``config.yaml`` (the resolved settings, with the ``--precision`` that ran).

The frame loop and its files are :mod:`qfaap.policy.frames`; this module parses the flags and prints.
"""

from __future__ import annotations

import argparse

# RunFramesConfig and the suffix lists lived here before the loop moved into the library; they stay
# importable from here
from ..policy.frames import DEPTH_SUFFIXES, IMAGE_SUFFIXES, RunFramesConfig


def register(subparsers, name: str, help_text: str) -> None:
    from ..config import add_config_args

    p = subparsers.add_parser(
        name, help=help_text,
        description="Run the QFAAP policy on a video or an image folder and write annotated frames. "
                    "Example: qfaap run-frames --checkpoint model.pt --patch aqp.png --input clip.mp4 "
                    "--out runs/clip  (add --depth DEPTH_DIR for grasp positions in metres, --intrinsics FILE for "
                    "the camera's focal lengths and principal point).")
    add_config_args(p, RunFramesConfig)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..config import config_from_args
    from ..policy.frames import run_frames

    result = run_frames(config_from_args(RunFramesConfig, args), log=lambda s: print(s, flush=True))
    print(result.summary())
    return 0


__all__ = ["DEPTH_SUFFIXES", "IMAGE_SUFFIXES", "RunFramesConfig", "register", "run"]
