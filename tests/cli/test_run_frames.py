"""``qfaap run-frames`` on a small video and an image folder, and its one-line errors."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from qfaap.cli import main
from helpers import write_tiny_assets

SIZE = 48


@pytest.fixture(scope="module")
def assets(tmp_path_factory):
    return write_tiny_assets(tmp_path_factory.mktemp("rf_assets"), input_size=SIZE)


def _scene(i: int) -> np.ndarray:
    """A grey table, a green block, and a skin-coloured hand blob moving towards it (BGR)."""
    img = np.full((60, 80, 3), 120, np.uint8)
    cv2.rectangle(img, (15, 22), (30, 38), (40, 160, 40), -1)
    cv2.ellipse(img, (52 - 2 * i, 30), (12, 7), 0, 0, 360, (120, 150, 205), -1)
    return img


def _error_line(capsys, argv) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: "), err
    return err[0]


def test_video_with_depth(assets, tmp_path, capsys):
    model, patch = assets
    video = tmp_path / "clip.mp4"
    w = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"mp4v"), 5, (80, 60))
    assert w.isOpened()
    (tmp_path / "depth").mkdir()
    for i in range(3):
        w.write(_scene(i))
        d = np.full((60, 80), 600, np.uint16)
        d[22:38, 15:30] = 560
        cv2.imwrite(str(tmp_path / "depth" / f"{i:06d}.png"), d)
    w.release()
    out = tmp_path / "out"
    assert main(["run-frames", "--checkpoint", str(model), "--patch", str(patch), "--input", str(video),
                 "--depth", str(tmp_path / "depth"), "--out", str(out), "--min-quality=-1e9",
                 "--pqgd-iters", "1", "--methods", "original", "qfaap"]) == 0
    printed = capsys.readouterr().out
    assert "3 frame(s)" in printed and ", fp32)" in printed   # the precision that ran (auto -> fp32 in tests)
    assert "precision: fp32" in (out / "config.yaml").read_text()
    cap = cv2.VideoCapture(str(out / "clip_qfaap.mp4"))
    n = 0
    while cap.read()[0]:
        n += 1
    assert n == 3
    recs = [json.loads(x) for x in (out / "grasps.jsonl").read_text().splitlines()]
    assert [r["frame"] for r in recs] == ["000000", "000001", "000002"]
    for r in recs:
        assert r["hand_pixels"] > 0 and r["has_depth"]
        q = r["methods"]["qfaap"]
        # 16-bit PNG millimetres -> metres; no camera pose -> the grasp is in the camera frame
        assert 0.55 <= q["robot"]["depth"] <= 0.61
        assert q["robot"]["position"] == pytest.approx(q["robot"]["camera_point"])
    assert not list(out.glob(".*tmp*"))


@pytest.mark.parametrize("check", ["box", "pads"])
def test_clearance_and_adjacent_sz_on_frames_with_depth(assets, tmp_path, check):
    model, patch = assets
    frames, depth = tmp_path / "frames", tmp_path / "depth"
    frames.mkdir()
    depth.mkdir()
    for i in range(2):
        cv2.imwrite(str(frames / f"f{i}.png"), _scene(i))
        d = np.full((60, 80), 600, np.uint16)
        d[22:38, 15:30] = 560
        cv2.imwrite(str(depth / f"f{i}.png"), d)
    out = tmp_path / "out"
    assert main(["run-frames", "--checkpoint", str(model), "--input", str(frames), "--depth", str(depth),
                 "--out", str(out), "--min-quality=-1e9", "--methods", "original", "adjacent-sz",
                 "--clearance-mm", "5", "--clearance-check", check]) == 0
    recs = [json.loads(x) for x in (out / "grasps.jsonl").read_text().splitlines()]
    assert len(recs) == 2
    for r in recs:
        for m in ("original", "adjacent-sz"):
            s = r["methods"][m]
            assert s["clearance_depth"] == "grasp" and s["candidates_rejected"] >= 0
            assert (s["grasp"] is None) == (s["no_grasp_reason"] is not None)
            if s["grasp"] is not None and check == "pads":
                assert s["pad_hand_distance_mm"] > 5
            if check == "box":   # the 3D check reports no pad distance, and says what it rejected
                assert s["pad_hand_distance_mm"] is None
                if s["grasp"] is None:
                    assert "hit the hand" in s["no_grasp_reason"]


def test_image_folder_with_camera_pose(assets, tmp_path):
    model, patch = assets
    frames = tmp_path / "frames"
    frames.mkdir()
    for i in range(2):
        cv2.imwrite(str(frames / f"f{i}.png"), _scene(i))
    pose = np.eye(4)
    pose[:3, 3] = [0.4, 0.0, 0.7]
    np.save(tmp_path / "pose.npy", pose)
    depth = tmp_path / "depth"
    depth.mkdir()
    for i in range(2):
        np.save(depth / f"f{i}.npy", np.full((60, 80), 0.5, np.float32))
    out = tmp_path / "out"
    assert main(["run-frames", "--checkpoint", str(model), "--patch", str(patch), "--input", str(frames),
                 "--depth", str(depth), "--camera-pose", str(tmp_path / "pose.npy"), "--out", str(out),
                 "--min-quality=-1e9", "--pqgd-iters", "1", "--crop", "resize"]) == 0
    assert sorted(p.name for p in out.glob("*.png")) == ["f0.png", "f1.png"]
    img = cv2.imread(str(out / "f0.png"))
    assert img is not None and img.shape[0] > SIZE
    r = json.loads((out / "grasps.jsonl").read_text().splitlines()[0])
    g = r["methods"]["qfaap"]["robot"]
    assert r["frame_of_grasp"] == "robot"
    np.testing.assert_allclose(g["position"], np.array(g["camera_point"]) + [0.4, 0.0, 0.7])


def test_bad_inputs_give_one_line(assets, tmp_path, capsys):
    model, patch = assets
    not_video = tmp_path / "broken.mp4"
    not_video.write_text("this is not a video")
    base = ["run-frames", "--checkpoint", str(model), "--patch", str(patch), "--out", str(tmp_path / "o")]
    assert "cannot open video" in _error_line(capsys, base + ["--input", str(not_video)])
    assert "input not found" in _error_line(capsys, base + ["--input", str(tmp_path / "nope.mp4")])
    assert "ONNX hand-segmentation model not found" in _error_line(
        capsys, base + ["--input", str(not_video), "--segmenter", "onnx", "--onnx-model", str(tmp_path / "m.onnx")])
    empty = tmp_path / "empty"
    empty.mkdir()
    assert "no images" in _error_line(capsys, base + ["--input", str(empty)])
    assert "checkpoint not found" in _error_line(
        capsys, ["run-frames", "--checkpoint", str(tmp_path / "x.pt"), "--patch", str(patch), "--input",
                 str(_folder(tmp_path)), "--out", str(tmp_path / "o")])
    assert "patch file not found" in _error_line(
        capsys, ["run-frames", "--checkpoint", str(model), "--patch", str(tmp_path / "p.png"), "--input",
                 str(_folder(tmp_path)), "--out", str(tmp_path / "o")])
    assert "unknown method" in _error_line(capsys, base + ["--input", str(empty), "--methods", "qfap"])
    frames = str(_folder(tmp_path))
    assert "adjacent-sz read what touches the hand from the depth image: pass --depth" in _error_line(
        capsys, base + ["--input", frames, "--methods", "adjacent-sz"])
    assert "--clearance-mm needs --depth" in _error_line(capsys, base + ["--input", frames, "--clearance-mm", "10"])
    assert "clearance_mm must be >= 0" in _error_line(capsys, base + ["--input", frames, "--clearance-mm", "-1",
                                                                      "--clearance-depth-m", "0.6"])
    same = _folder(tmp_path)
    assert "overwrite" in _error_line(capsys, ["run-frames", "--checkpoint", str(model), "--input", str(same),
                                               "--out", str(same)])


def _folder(tmp_path):
    d = tmp_path / "one"
    d.mkdir(exist_ok=True)
    cv2.imwrite(str(d / "a.png"), _scene(0))
    return d


# ----------------------------------------------------------------------------- real frames in (issue 36)


def _real_layout(tmp_path, depth_of=lambda i: np.full((60, 80), 600.0, np.float32)):
    """A RealSense-like recording: color_NNNNNN.png and, beside it, aligned_depth_to_color_NNNNNN.npy in float mm."""
    frames = tmp_path / "cam"
    frames.mkdir(parents=True)
    for i in range(2):
        cv2.imwrite(str(frames / f"color_{i:06d}.png"), _scene(i))
        d = depth_of(i)
        if d is not None:
            np.save(frames / f"aligned_depth_to_color_{i:06d}.npy", d)
    return frames


def test_intrinsics_roi_and_grasps_in_the_recorded_frames_pixels(assets, tmp_path):
    model, patch = assets
    frames = _real_layout(tmp_path)
    (tmp_path / "cam.yml").write_text("color:\n  fx: 500.0\n  fy: 520.0\n  ppx: 41.0\n  ppy: 28.0\n  width: 80\n"
                                      "  height: 60\n")
    out = tmp_path / "out"
    # depth as float millimetres: --depth-scale 0.001 (metres per unit) applies to .npy too
    assert main(["run-frames", "--checkpoint", str(model), "--patch", str(patch), "--input", str(frames),
                 "--depth", str(frames), "--depth-scale", "0.001", "--intrinsics", str(tmp_path / "cam.yml"),
                 "--fy", "510", "--roi", "10", "5", "60", "50", "--crop", "resize", "--min-quality=-1e9",
                 "--pqgd-iters", "1", "--out", str(out)]) == 0
    recs = [json.loads(x) for x in (out / "grasps.jsonl").read_text().splitlines()]
    assert [r["frame"] for r in recs] == ["color_000000", "color_000001"]
    sx, sy = SIZE / 60, SIZE / 50   # the 60×50 region squeezed into the model's 48×48
    for r in recs:
        for m in ("original", "qfaap"):
            s = r["methods"][m]
            x, y = s["grasp"][:2]
            assert s["grasp_original"][:2] == pytest.approx([(x + 0.5) / sx - 0.5 + 10, (y + 0.5) / sy - 0.5 + 5])
            assert s["robot"]["depth"] == pytest.approx(0.6, abs=1e-4)   # 600 mm
            # Eq. 15 with the fitted camera (fx 500 * 0.8; fy 510, the flag over the file's 520, * 0.96)
            cx, cy = (41.0 - 10 + 0.5) * sx - 0.5, (28.0 - 5 + 0.5) * sy - 0.5
            X, Y, Z = s["robot"]["camera_point"]
            z = Z - 0.01   # the TCP goes grasp_depth beyond the surface along the optical axis
            assert (X, Y) == pytest.approx(((x - cx) / (500 * sx) * z, (y - cy) / (510 * sy) * z), abs=1e-6)


def test_bad_real_frames_give_one_line(assets, tmp_path, capsys):
    model, patch = assets
    base = ["run-frames", "--checkpoint", str(model), "--patch", str(patch), "--out", str(tmp_path / "o"),
            "--min-quality=-1e9"]
    cam = tmp_path / "cam.json"
    cam.write_text('{"fy": 600, "cx": 39.5, "cy": 29.5}')
    frames = _real_layout(tmp_path)
    line = _error_line(capsys, base + ["--input", str(frames), "--intrinsics", str(cam)])
    assert line == (f"error: {cam}: no 'fx' (an intrinsics file holds fx, fy, cx, cy, or a RealSense 'color:' "
                    "block with fx, fy, ppx, ppy)")
    cam.write_text('{"fx": 600, "fy": 600, "cx": 319.5, "cy": 239.5, "width": 640, "height": 480}')
    assert f"error: intrinsics {cam}: for 640×480 frames, but frame color_000000 is 80×60" in _error_line(
        capsys, base + ["--input", str(frames), "--intrinsics", str(cam)])
    assert "--roi 40 0 60 50 does not lie inside the 80×60 frame" in _error_line(
        capsys, base + ["--input", str(frames), "--roi", "40", "0", "60", "50"])
    assert "--roi takes X Y W H" in _error_line(capsys, base + ["--input", str(frames), "--roi", "1", "2", "3"])
    assert "--camera-pose table fits the table plane to the depth image" in _error_line(
        capsys, base + ["--input", str(frames), "--camera-pose", "table"])
    small = _real_layout(tmp_path / "small", lambda i: np.full((30, 40), 600.0, np.float32))
    depth = small / "aligned_depth_to_color_000000.npy"
    assert _error_line(capsys, base + ["--input", str(small), "--depth", str(small)]) == (
        f"error: depth {depth}: 40×30 px, but its colour frame color_000000 is 80×60 px (depth must be aligned "
        "to the colour frame, at its size)")


@pytest.mark.parametrize("blank", [0.0, np.nan])
def test_depth_all_zero_or_nan_is_never_a_grasp_on_unknown_depth(assets, tmp_path, capsys, blank):
    model, patch = assets
    frames = _real_layout(tmp_path, lambda i: np.full((60, 80), blank, np.float32))
    base = ["run-frames", "--checkpoint", str(model), "--patch", str(patch), "--input", str(frames), "--depth",
            str(frames), "--min-quality=-1e9", "--out", str(tmp_path / "o")]
    line = _error_line(capsys, base + ["--methods", "recommended"])
    assert line == (f"error: depth {frames / 'aligned_depth_to_color_000000.npy'} holds no valid depth (every "
                    "pixel 0 or NaN), which recommended needs")
    assert main(base + ["--methods", "original"]) == 0   # a method that needs no depth: pixel grasps, no pose
    for r in map(json.loads, (tmp_path / "o" / "grasps.jsonl").read_text().splitlines()):
        assert not r["has_depth"] and r["methods"]["original"]["grasp"] and r["methods"]["original"]["robot"] is None


def test_png_depth_beside_the_colour_frames_says_to_give_it_its_own_folder(assets, tmp_path, capsys):
    model, patch = assets
    frames = _real_layout(tmp_path, lambda i: None)
    for i in range(2):   # 16-bit PNG depth named as DexYCB names it, beside the colour PNGs it could be one of
        cv2.imwrite(str(frames / f"depth_{i:06d}.png"), np.full((60, 80), 600, np.uint16))
    base = ["run-frames", "--checkpoint", str(model), "--patch", str(patch), "--methods", "recommended",
            "--input", str(frames), "--out", str(tmp_path / "o")]
    line = _error_line(capsys, base + ["--depth", str(frames)])
    assert line == (f"error: frame color_000000 has no depth image in {frames} (beside the colour frames only "
                    ".npy, .tiff, .tif, .exr files are depth: give image depth its own folder), which recommended "
                    "needs")
    apart = tmp_path / "depth"
    apart.mkdir()
    for f in frames.glob("depth_*.png"):
        f.rename(apart / f.name)
    assert main(base + ["--depth", str(apart), "--min-quality=-1e9"]) == 0
