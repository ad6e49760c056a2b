"""``qfaap.policy.frames``: fitting a recorded frame to the model, the frame loop in memory, and its file edge."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from qfaap.errors import ConfigError, DatasetError
from qfaap.policy.frames import (fit_frame, fit_map, frame_intrinsics, load_depth, policy_frames, read_depth,
                                 read_intrinsics, read_pose)
from qfaap.sim.camera import Intrinsics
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


# ----------------------------------------------------------------------------- real frames in (issue 36)

REAL = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "real-samples" / "dexycb-dev"


def test_read_intrinsics_reads_top_level_keys_and_a_realsense_color_block(tmp_path):
    (tmp_path / "a.json").write_text('{"fx": 605.5, "fy": 606, "cx": 328.25, "cy": 244, "width": 640, "height": 480}')
    assert read_intrinsics(tmp_path / "a.json") == Intrinsics(640, 480, 605.5, 606.0, 328.25, 244.0)
    # YAML, no size (0: frames of any size); YAML 1.1 reads 6e2 as text, a number all the same
    (tmp_path / "b.yaml").write_text("fx: 6e2\nfy: 601.5\ncx: 320\ncy: 240.5\n")
    assert read_intrinsics(tmp_path / "b.yaml") == Intrinsics(0, 0, 600.0, 601.5, 320.0, 240.5)
    # RealSense: the colour block's ppx/ppy, the depth block ignored
    (tmp_path / "c.yml").write_text("color:\n  fx: 604.018\n  fy: 604.082\n  ppx: 325.111\n  ppy: 249.987\n"
                                    "depth:\n  fx: 386.65\n  fy: 386.65\n  ppx: 325.288\n  ppy: 236.473\n")
    assert read_intrinsics(tmp_path / "c.yml") == Intrinsics(0, 0, 604.018, 604.082, 325.111, 249.987)


@pytest.mark.skipif(not REAL.is_dir(), reason="../shared/data/real-samples is absent")
def test_read_intrinsics_reads_the_dexycb_dev_files():
    files = sorted(REAL.glob("*_intrinsics.json"))
    assert files
    for f in files:
        raw = json.loads(f.read_text())
        assert read_intrinsics(f) == Intrinsics(0, 0, raw["fx"], raw["fy"], raw["cx"], raw["cy"])


@pytest.mark.parametrize("text, message", [
    ('{"fy": 600, "cx": 320, "cy": 240}', "{f}: no 'fx' (an intrinsics file holds fx, fy, cx, cy, or a RealSense "
                                          "'color:' block with fx, fy, ppx, ppy)"),
    ('{"color": {"fx": 600, "fy": 600, "ppx": 320}}', "{f}: no 'cy' in its 'color:' block"),
    ('{"fx": -600, "fy": 600, "cx": 320, "cy": 240}', "{f}: bad 'fx' = -600 (a finite number > 0, in pixels)"),
    ('{"fx": NaN, "fy": 600, "cx": 320, "cy": 240}', "{f}: bad 'fx' = nan"),
    ('{"fx": 600, "fy": Infinity, "cx": 320, "cy": 240}', "{f}: bad 'fy' = inf"),
    ('{"fx": 600, "fy": 600, "cx": "left", "cy": 240}', "{f}: bad 'cx' = 'left'"),
    ('{"fx": 600, "fy": 600, "cx": 320, "cy": 240, "width": 640}', "{f}: width without height"),
    ('{"fx": 600, "fy": 600, "cx": 320, "cy": 240, "width": 64.5, "height": 48}', "{f}: bad 'width' = 64.5"),
    ("[600, 600, 320, 240]", "{f}: must hold a mapping"),
    ('{"fx": 600,', "{f}: not a JSON file"),
])
def test_a_bad_intrinsics_file_is_one_line_naming_the_file_and_the_key(tmp_path, text, message):
    f = tmp_path / "cam.json"
    f.write_text(text)
    with pytest.raises(ConfigError) as err:
        read_intrinsics(f)
    assert str(err.value).startswith(message.format(f=f)) and "\n" not in str(err.value)
    with pytest.raises(ConfigError, match="intrinsics file not found"):
        read_intrinsics(tmp_path / "none.json")


def test_flags_replace_the_files_values_and_a_size_must_match():
    cam = Intrinsics(80, 60, 500.0, 510.0, 41.0, 29.0)
    assert frame_intrinsics(80, 60, cam, cx=40.0) == Intrinsics(80, 60, 500.0, 510.0, 40.0, 29.0)
    assert frame_intrinsics(80, 60, fx=400.0) == Intrinsics(80, 60, 400.0, 400.0, 39.5, 29.5)
    assert frame_intrinsics(64, 48, Intrinsics(0, 0, 500.0, 510.0, 31.0, 23.0)).width == 64   # no size: any frame
    with pytest.raises(ConfigError, match="for 80×60 frames, but frame is 64×48"):
        frame_intrinsics(64, 48, cam)


def test_a_roi_crop_maps_every_pixel_back_to_where_it_came_from():
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 255, (60, 80, 3), dtype=np.uint8)
    fmap = fit_map(80, 60, 24, "center", roi=(30, 10, 40, 36))   # the centre 24×24 of a 40×36 region
    assert fmap.offset == (8, 6) and fmap.scale == (1.0, 1.0)
    out = fmap.fit(rgb)
    v, u = np.mgrid[0:24, 0:24]
    u0, v0 = fmap.to_frame(u, v)
    np.testing.assert_array_equal(out, rgb[v0.astype(int), u0.astype(int)])
    assert fmap.to_frame(0, 0) == (38.0, 16.0)   # 30 + 8, 10 + 6, by hand
    with pytest.raises(ConfigError, match=r"--roi 50 10 40 36 does not lie inside the 80×60 frame"):
        fit_map(80, 60, 24, "center", roi=(50, 10, 40, 36))
    with pytest.raises(ConfigError, match="does not lie inside"):
        fit_map(80, 60, 24, "resize", roi=(0, 0, 0, 10))


def test_the_fitted_intrinsics_and_the_pixel_map_agree_on_every_point():
    """A 3D point projected by the fitted camera and mapped back lands where the recorded camera projects it,
    for a cut and a resize that is not square."""
    cam = Intrinsics(80, 60, 500.0, 520.0, 41.0, 28.0)
    fmap = fit_map(80, 60, 48, "resize", roi=(10, 5, 60, 50))
    intr = fmap.intrinsics(cam)
    assert fmap.scale == (0.8, 0.96) and intr.fx == pytest.approx(400.0) and intr.fy == pytest.approx(499.2)
    pts = np.random.default_rng(1).uniform([-0.05, -0.04, 0.5], [0.05, 0.04, 0.8], (20, 3))
    u, v = intr.fx * pts[:, 0] / pts[:, 2] + intr.cx, intr.fy * pts[:, 1] / pts[:, 2] + intr.cy
    u0, v0 = fmap.to_frame(u, v)
    np.testing.assert_allclose(u0, cam.fx * pts[:, 0] / pts[:, 2] + cam.cx, atol=1e-9)
    np.testing.assert_allclose(v0, cam.fy * pts[:, 1] / pts[:, 2] + cam.cy, atol=1e-9)
    # a grasp across x keeps its angle and opens by 1/0.8; one along y by 1/0.96, its jaw by 1/0.8
    x, y, a, w, j = fmap.grasp_to_frame([24.0, 24.0, 0.0, 16.0, 8.0, 0.9])
    assert (x, y, a) == pytest.approx(((24.5 / 0.8) - 0.5 + 10, (24.5 / 0.96) - 0.5 + 5, 0.0))
    assert (w, j) == pytest.approx((20.0, 8 / 0.96))
    _, _, a, w, j = fmap.grasp_to_frame([24.0, 24.0, -np.pi / 2, 16.0, 8.0, 0.9])
    assert (a, w, j) == pytest.approx((-np.pi / 2, 16 / 0.96, 10.0))
    # 45° in the model's square is flatter in the frame, which was squeezed more across than down
    assert fmap.grasp_to_frame([24.0, 24.0, np.pi / 4, 16.0, 8.0, 0.9])[2] == pytest.approx(np.arctan(0.8 / 0.96))


def test_depth_units_holes_and_pairing(tmp_path):
    mm = np.full((6, 8), 650.0, np.float32)
    mm[0, :3] = 0.0
    mm[1, 0] = np.nan
    np.save(tmp_path / "aligned_depth_to_color_000036.npy", mm)
    d = load_depth(tmp_path / "aligned_depth_to_color_000036.npy", 0.001)   # float millimetres
    assert np.nanmax(d) == pytest.approx(0.65) and np.isnan(d).sum() == 4   # holes stay unknown
    assert np.nanmax(load_depth(tmp_path / "aligned_depth_to_color_000036.npy")) == pytest.approx(650.0)  # float: m
    np.save(tmp_path / "int.npy", np.full((6, 8), 700, np.int32))   # integer: mm
    assert load_depth(tmp_path / "int.npy") == pytest.approx(np.full((6, 8), 0.7, np.float32))
    # a colour frame's depth: the same stem, or else the same trailing frame number
    assert read_depth(tmp_path, "color_000036", 0.001) == pytest.approx(d, nan_ok=True)
    assert read_depth(tmp_path, "color_000037") is None and read_depth(tmp_path, "color") is None
    cv2.imwrite(str(tmp_path / "depth_000036.png"), np.full((6, 8), 650, np.uint16))
    with pytest.raises(ConfigError, match="2 depth files of frame number 36 "):
        read_depth(tmp_path, "color_000036")
    cv2.imwrite(str(tmp_path / "pic.png"), np.full((6, 8), 65, np.uint8))
    with pytest.raises(DatasetError, match="8-bit, a picture of depth"):
        load_depth(tmp_path / "pic.png")
    assert load_depth(tmp_path / "pic.png", 0.01) == pytest.approx(np.full((6, 8), 0.65, np.float32))


@pytest.fixture(scope="module")
def tiny_policy(tmp_path_factory):
    from qfaap.policy.config import PolicyConfig
    from qfaap.policy.grasp_policy import load_policy

    model, patch = write_tiny_assets(tmp_path_factory.mktemp("frames_policy"), input_size=48)
    return load_policy(str(model), str(patch), PolicyConfig(pqgd_iters=1, min_quality=-1e9), "cpu")


def test_depth_of_another_size_or_all_unknown_is_refused_never_guessed(tiny_policy):
    from qfaap.policy.config import PolicyError

    rgb = _scene(0)
    with pytest.raises(ConfigError, match=r"^the depth: 40×30 px, but its colour frame f0 is 80×60 px"):
        next(policy_frames(tiny_policy, [("f0", rgb, np.full((30, 40), 0.6, np.float32))], methods=["original"]))
    for blank in (np.zeros((60, 80), np.float32), np.full((60, 80), np.nan, np.float32)):
        with pytest.raises(PolicyError, match="the recommended methods: the depth image has 0 valid pixels"):
            next(policy_frames(tiny_policy, [("f0", rgb, blank)], methods=["recommended"]))
        r = next(policy_frames(tiny_policy, [("f0", rgb, blank)], methods=["original"]))
        assert r.outputs["original"].grasp is not None and r.outputs["original"].robot is None


def test_a_grasp_centre_without_valid_depth_gets_no_robot_pose(tiny_policy):
    depth = np.full((60, 80), np.nan, np.float32)
    depth[:4, :4] = 0.6   # known only in the corner, far from any grasp the map can give
    r = next(policy_frames(tiny_policy, [("f0", _scene(0), depth)], methods=["original", "qfaap"]))
    for o in r.outputs.values():
        x, y = o.grasp[:2]
        assert max(x, y) > 6   # the 5 px depth window around the centre holds no valid pixel
        assert o.robot is None and r.record()["methods"][o.method]["robot"] is None
    depth[:] = 0.6   # the same frame with its depth known: a pose
    r = next(policy_frames(tiny_policy, [("f0", _scene(0), depth)], methods=["original"]))
    assert r.outputs["original"].robot is not None


def test_camera_pose_table_approaches_along_the_tilted_tables_normal(tiny_policy):
    tilt = np.deg2rad(30.0)
    n = np.array([0.0, -np.sin(tilt), -np.cos(tilt)])   # towards the camera, 0.6 m away, tilted about x
    intr = frame_intrinsics(80, 60, fx=100.0)
    v, u = np.mgrid[0:60, 0:80]
    rays = np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones_like(u, dtype=float)], -1)
    depth = (0.6 / -(rays @ n)).astype(np.float32)   # z of the ray through each pixel meeting n.X + 0.6 = 0
    (r,) = policy_frames(tiny_policy, [("f0", _scene(0), depth)], methods=["original"], fx=100.0, T_base_cam="table")
    rec = r.record()
    assert rec["frame_of_grasp"] == "table" and r.grasp_frame == "table"
    T = np.array(rec["T_base_cam"])
    np.testing.assert_allclose(T[2, :3], n, atol=1e-3)   # base z is the table's normal
    robot = rec["methods"]["original"]["robot"]
    # the TCP goes grasp_depth (1 cm) beyond the table's surface along its normal: 1 cm below the table
    assert robot["position"][2] == pytest.approx(-tiny_policy.cfg.grasp_depth, abs=1e-3)
    with pytest.raises(ConfigError, match="frame f0 has no depth: --camera-pose table"):
        next(policy_frames(tiny_policy, [("f0", _scene(0), None)], methods=["original"], T_base_cam="table"))


def test_a_network_that_reads_depth_sees_holes_inpainted_the_geometry_sees_them_unknown():
    import torch

    from qfaap.data.io import inpaint_depth
    from qfaap.models import create_model
    from qfaap.policy.grasp_policy import QfaapPolicy

    torch.manual_seed(0)
    policy = QfaapPolicy(create_model("ggcnn", in_channels=1, channel_size=4, input_size=48).eval())
    depth = np.linspace(0.55, 0.65, 48 * 48, dtype=np.float32).reshape(48, 48)
    depth[10:20, 5:30] = np.nan   # a RealSense hole
    rgb = np.zeros((48, 48, 3), np.uint8)
    out = policy.run(rgb, depth, intrinsics=Intrinsics.centred(48), methods=["original"])["original"]
    filled = policy.run(rgb, inpaint_depth(np.nan_to_num(depth)), methods=["original"])["original"]
    assert np.isfinite(out.quality_raw).all()
    np.testing.assert_array_equal(out.quality_raw, filled.quality_raw)
