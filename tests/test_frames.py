"""``qfaap.policy.frames``: fitting a recorded frame to the model, the frame loop in memory, and its file edge."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from qfaap.errors import ConfigError
from qfaap.policy.frames import fit_frame, policy_frames, read_depth, read_pose
from helpers import write_tiny_assets


def _scene(i: int) -> np.ndarray:
    """A grey table, a green block and a skin-coloured hand blob (RGB, 60×80)."""
    img = np.full((60, 80, 3), 120, np.uint8)
    cv2.rectangle(img, (15, 22), (30, 38), (40, 160, 40), -1)
    cv2.ellipse(img, (52 - 2 * i, 30), (12, 7), 0, 0, 360, (205, 150, 120), -1)
    return img


def test_fit_frame_crops_and_moves_the_principal_point():
    rgb = np.arange(60 * 80 * 3, dtype=np.uint32).reshape(60, 80, 3).astype(np.uint8)
    depth = np.linspace(0.5, 0.7, 60 * 80, dtype=np.float32).reshape(60, 80)
    out, d, intr = fit_frame(rgb, depth, 48, "center", fx=600.0)
    # the centre 48×48: rows 6..53, columns 16..63; the frame centre (39.5, 29.5) moves to (23.5, 23.5)
    np.testing.assert_array_equal(out, rgb[6:54, 16:64])
    np.testing.assert_array_equal(d, depth[6:54, 16:64])
    assert (intr.fx, intr.fy, intr.cx, intr.cy) == (600.0, 600.0, 23.5, 23.5)
    # resize: the whole frame, the focal lengths scaled per axis (0.6 across, 0.8 down)
    out, d, intr = fit_frame(rgb, depth, 48, "resize", fx=600.0, fy=500.0, cx=40.0, cy=30.0)
    assert out.shape == (48, 48, 3) and d.shape == (48, 48)
    assert intr.fx == pytest.approx(360.0) and intr.fy == pytest.approx(400.0)
    assert intr.cx == pytest.approx(40.5 * 0.6 - 0.5) and intr.cy == pytest.approx(30.5 * 0.8 - 0.5)
    # a frame smaller than the model input is scaled up (×2 here) before the crop
    out, _, intr = fit_frame(rgb[:24, :40], None, 48, "center", fx=100.0)
    assert out.shape == (48, 48, 3) and intr.fx == 200.0
    with pytest.raises(ConfigError, match="unknown --crop 'middle'"):
        fit_frame(rgb, None, 48, "middle")


def test_read_pose_and_depth(tmp_path):
    T = np.eye(4)
    T[:3, 3] = [0.1, -0.2, 0.3]
    (tmp_path / "pose.txt").write_text("[" + ", ".join(map(str, T.reshape(-1))) + "]")
    np.testing.assert_array_equal(read_pose(tmp_path / "pose.txt"), T)
    (tmp_path / "bad.txt").write_text("1 2 3")
    with pytest.raises(ConfigError, match="16 numbers"):
        read_pose(tmp_path / "bad.txt")
    cv2.imwrite(str(tmp_path / "f0.png"), np.full((4, 5), 750, np.uint16))   # millimetres
    assert read_depth(tmp_path, "f0") == pytest.approx(np.full((4, 5), 0.75, np.float32))
    assert read_depth(tmp_path, "f1") is None and read_depth(None, "f0") is None


@pytest.mark.slow
def test_the_loop_in_memory_gives_what_the_command_writes(tmp_path):
    from qfaap.cli import main
    from qfaap.policy.config import PolicyConfig
    from qfaap.policy.grasp_policy import load_policy

    model, patch = write_tiny_assets(tmp_path, input_size=48)
    frames = tmp_path / "frames"
    frames.mkdir()
    rgbs = [_scene(i) for i in range(2)]
    for i, rgb in enumerate(rgbs):
        cv2.imwrite(str(frames / f"f{i}.png"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    out = tmp_path / "out"
    assert main(["run-frames", "--checkpoint", str(model), "--patch", str(patch), "--input", str(frames),
                 "--out", str(out), "--min-quality=-1e9", "--pqgd-iters", "1", "--fx", "500",
                 "--device", "cpu"]) == 0
    written = [json.loads(x) for x in (out / "grasps.jsonl").read_text().splitlines()]

    policy = load_policy(str(model), str(patch), PolicyConfig(pqgd_iters=1, min_quality=-1e9), "cpu")
    results = list(policy_frames(policy, [(f"f{i}", rgb, None) for i, rgb in enumerate(rgbs)],
                                 methods=["original", "qfaap"], fx=500.0))
    assert [r.stem for r in results] == ["f0", "f1"]
    for r, rec in zip(results, written):
        assert r.record() == rec
        assert r.mask.shape == (48, 48) and 0 < r.mask.sum() < 48 * 48   # the skin blob is the hand
        assert r.outputs["qfaap"].grasp is not None
        assert not r.mask[int(round(r.outputs["qfaap"].grasp[1])), int(round(r.outputs["qfaap"].grasp[0]))]
        assert r.figure().shape == cv2.imread(str(out / f"{r.stem}.png")).shape
