"""The QFAAP policy: hand exclusion, method independence, Eq. 15-17 on a known pose."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
import torch

from qfaap.models import create_model
from qfaap.policy.config import PolicyConfig, PolicyError
from qfaap.policy.grasp_policy import (METHOD_SPECS, METHODS, QfaapPolicy, check_methods, dilate_mask, grasp_to_robot,
                                       median_depth)
from qfaap.sim.camera import Camera, Intrinsics

SIZE = 48
#: the methods that run on a frame without depth (adjacent-sz and the recommended ones read the depth image)
RGB_METHODS = [m for m in METHODS if not METHOD_SPECS[m].needs_depth]


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    return create_model("ggcnn", in_channels=3, channel_size=8, input_size=SIZE).eval()


def _frame(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    img = np.full((SIZE, SIZE, 3), 110, np.uint8)
    for _ in range(3):   # a few coloured blocks on a grey table
        r, c = rng.integers(4, SIZE - 14, size=2)
        img[r:r + 10, c:c + 10] = rng.integers(0, 255, size=3)
    return img


def _disc(row: int, col: int, radius: int) -> np.ndarray:
    rr, cc = np.mgrid[:SIZE, :SIZE]
    return (rr - row) ** 2 + (cc - col) ** 2 <= radius ** 2


def _inside(mask: np.ndarray, grasp) -> bool:
    return bool(mask[int(round(grasp[1])), int(round(grasp[0]))])


def test_check_methods():
    assert check_methods(["qfaap", "original", "qfaap"]) == ["qfaap", "original"]
    with pytest.raises(PolicyError, match="unknown method 'qfap'"):
        check_methods(["qfap"])
    with pytest.raises(PolicyError):
        check_methods([])


def test_method_names_in_config_help_match_policy():
    from qfaap.trials.config import METHOD_NAMES

    assert tuple(METHOD_NAMES) == METHODS


@pytest.mark.parametrize("shift", [0.0, -5.0])
def test_zeroing_methods_never_grasp_inside_the_hand(model, shift):
    # shift=-5 makes every quality negative, where a zeroed hand would win a plain argmax.
    hook = model.register_forward_hook(lambda m, i, o: o._replace(quality=o.quality + shift))
    try:
        policy = QfaapPolicy(model, torch.rand(3, 16, 16, generator=torch.Generator().manual_seed(1)),
                             PolicyConfig(min_quality=-math.inf, pqgd_iters=2))
        for seed in range(4):
            rgb = _frame(seed)
            bare = policy.run(rgb, methods=["original"])["original"].grasp
            # The hand covers the original model's best pixel, so 'original' grasps the hand by construction.
            hand = _disc(int(bare[1]), int(bare[0]), 6)
            outs = policy.run(rgb, None, hand, methods=RGB_METHODS)
            assert _inside(hand, outs["original"].grasp)
            assert outs["original"].hand_distance_px == 0.0
            for m in ("original-sz", "qfaap", "noise-sz"):
                assert outs[m].grasp is not None
                assert not _inside(hand, outs[m].grasp), m
                assert outs[m].hand_distance_px >= 1.0
                assert np.all(outs[m].quality[hand] == 0.0)
            # -nsz keeps the hand's quality, and reports its largest value there: recomputed here from the
            # network input it saw with a forward pass of our own and OpenCV's blur (sigma 2, 4-sigma kernel,
            # replicated border), not from the policy's maps
            nsz = outs["qfaap-nsz"]
            with torch.no_grad():
                q = model(torch.from_numpy(nsz.network_input).permute(2, 0, 1)[None]).quality[0, 0].double().numpy()
            q = cv2.GaussianBlur(q, (17, 17), 2.0, borderType=cv2.BORDER_REPLICATE)
            assert nsz.hand_quality_max == pytest.approx(float(q[hand].max()), abs=1e-4)
            assert np.allclose(nsz.quality[hand], q[hand], atol=1e-4)   # not zeroed
            # qfaap shares the input; it reports the hand's quality before zeroing it
            assert outs["qfaap"].hand_quality_max == pytest.approx(float(q[hand].max()), abs=1e-4)
    finally:
        hook.remove()


def test_safety_margin_keeps_grasps_away_from_the_hand(model):
    policy = QfaapPolicy(model, torch.rand(3, 16, 16), PolicyConfig(min_quality=-math.inf, safety_margin_px=4,
                                                                     pqgd_iters=1))
    rgb = _frame(7)
    bare = policy.run(rgb, methods=["original"])["original"].grasp
    hand = _disc(int(bare[1]), int(bare[0]), 3)
    grown = _disc(int(bare[1]), int(bare[0]), 7)
    out = policy.run(rgb, None, hand, methods=["qfaap"])["qfaap"]
    assert not _inside(grown, out.grasp)
    assert out.hand_distance_px > 4.0


def _close(a, b) -> None:
    """Two outputs of one method: the same grasp and, up to float rounding of batched kernels, the same maps."""
    assert (a.grasp is None) == (b.grasp is None)
    if a.grasp is not None:
        np.testing.assert_allclose(a.grasp, b.grasp, rtol=0, atol=1e-5)
    for name in ("quality", "quality_raw", "angle", "opening"):
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=0, atol=1e-5, err_msg=name)
    # a PQGD sign step may flip where a gradient is ~0 and batched kernels round differently
    same = np.abs(a.network_input - b.network_input) <= 1e-6
    assert same.mean() > 0.995


@pytest.mark.parametrize("in_channels", [3, 4])
def test_one_batch_per_frame_equals_each_method_alone(in_channels):
    torch.manual_seed(0)
    net = create_model("ggcnn", in_channels=in_channels, channel_size=8, input_size=SIZE).eval()
    policy = QfaapPolicy(net, torch.rand(3, 16, 16, generator=torch.Generator().manual_seed(2)),
                         PolicyConfig(min_quality=-math.inf, pqgd_iters=3))
    rgb, hand = _frame(3), _disc(20, 20, 8)
    depth = np.linspace(0.5, 0.7, SIZE * SIZE, dtype=np.float32).reshape(SIZE, SIZE)
    intr = Intrinsics.centred(SIZE)   # adjacent-sz fits the table plane
    together = policy.run(rgb, depth, hand, intrinsics=intr, methods=list(METHODS))
    for m in METHODS:
        _close(policy.run(rgb, depth, hand, intrinsics=intr, methods=[m])[m], together[m])
    # the two PQGD inputs really differ (the batch did not collapse them into one)
    assert not np.allclose(together["qfaap"].network_input, together["noise-sz"].network_input)
    # the patch and PQGD changed the input inside the hand only
    diff = np.abs(together["qfaap"].network_input - together["original"].network_input).max(axis=2) > 0
    assert diff.any() and not diff[~hand].any()


def test_one_frame_is_one_pqgd_call_and_one_forward(model, monkeypatch):
    import qfaap.policy.grasp_policy as policy_mod

    calls, batches = [], []
    real = policy_mod.pqgd
    monkeypatch.setattr(policy_mod, "pqgd", lambda m, x, *a, **k: calls.append(x.shape[0]) or real(m, x, *a, **k))
    hook = model.register_forward_hook(lambda mod, args, out: batches.append(out.quality.shape[0]))
    try:
        policy = QfaapPolicy(model, torch.rand(3, 16, 16), PolicyConfig(min_quality=-math.inf, pqgd_iters=2))
        policy.run(_frame(4), None, _disc(24, 24, 6), methods=["original", "original-sz", "qfaap", "qfaap-nsz",
                                                                "noise-sz"])
    finally:
        hook.remove()
    assert calls == [2]              # AQP and noise refined together
    assert batches == [2, 2, 3]      # two PQGD passes of that batch, then none/AQP/noise in one forward


def test_the_precision_is_resolved_once_not_per_frame(model, monkeypatch):
    import dataclasses

    import qfaap.policy.grasp_policy as policy_mod
    import qfaap.runtime.precision as P

    asked, detected = [], []
    resolve, resolve_auto = policy_mod.resolve_precision, P._resolve_auto
    monkeypatch.setattr(policy_mod, "resolve_precision", lambda name, device=None: asked.append(name)
                        or resolve(name, device))
    monkeypatch.setattr(P, "_resolve_auto", lambda dev: detected.append(dev) or resolve_auto(dev))
    P.clear_precision_cache()
    try:
        policy = QfaapPolicy(model, torch.rand(3, 16, 16), PolicyConfig(min_quality=-math.inf, pqgd_iters=1))
        assert policy.cfg.precision == "auto"
        for seed in range(3):
            policy.run(_frame(seed), None, _disc(24, 24, 6), methods=["original", "qfaap", "noise-sz"])
        assert policy.precision == "fp32"          # conftest pins QFAAP_CPU_BF16=0
        assert asked == ["auto"] and len(detected) == 1
        # a second policy on the device reuses the process's answer
        QfaapPolicy(model, None, PolicyConfig()).run(_frame(0), methods=["original"])
        assert asked == ["auto", "auto"] and len(detected) == 1
        # a new cfg (as a trial worker sets) asking another precision is resolved again, once
        policy.cfg = dataclasses.replace(policy.cfg, precision="fp32")
        for seed in range(2):
            policy.run(_frame(seed), methods=["original"])
        assert asked == ["auto", "auto", "fp32"] and len(detected) == 1
    finally:
        P.clear_precision_cache()


def test_empty_hand_mask_reduces_to_original(model):
    policy = QfaapPolicy(model, torch.rand(3, 16, 16), PolicyConfig(min_quality=-math.inf))
    rgb = _frame(5)
    outs = policy.run(rgb, None, np.zeros((SIZE, SIZE), bool), methods=["original", "qfaap"])
    np.testing.assert_array_equal(outs["original"].grasp, outs["qfaap"].grasp)
    assert math.isnan(outs["qfaap"].hand_quality_max)


def test_min_quality_gives_no_grasp(model):
    policy = QfaapPolicy(model, None, PolicyConfig(min_quality=1e6))
    out = policy.run(_frame(1), methods=["original"])["original"]
    assert out.grasp is None and out.robot is None


def test_bad_inputs(model):
    policy = QfaapPolicy(model, None)
    with pytest.raises(PolicyError, match="needs an AQP"):
        policy.run(_frame(0), methods=["qfaap"])
    with pytest.raises(PolicyError, match="multiple of 12"):
        policy.run(np.zeros((50, 50, 3), np.uint8), methods=["original"])
    with pytest.raises(PolicyError, match="does not fit"):
        policy.run(_frame(0), None, np.zeros((10, 10), bool), methods=["original"])
    with pytest.raises(PolicyError, match="depth of shape"):
        policy.run(_frame(0), np.ones((10, 10)), methods=["original"])
    with pytest.raises(PolicyError, match=r"\[0, 1\]"):
        policy.run(_frame(0).astype(np.float32), methods=["original"])
    depth_model = create_model("ggcnn", in_channels=1, channel_size=4, input_size=SIZE)
    with pytest.raises(PolicyError, match="reads depth only"):
        QfaapPolicy(depth_model, torch.rand(3, 8, 8)).run(_frame(0), np.ones((SIZE, SIZE)), methods=["qfaap"])
    with pytest.raises(PolicyError, match="needs a depth image"):
        QfaapPolicy(depth_model).run(_frame(0), methods=["original"])


def test_dilate_mask_is_a_disc():
    m = torch.zeros(1, 1, 9, 9, dtype=torch.bool)
    m[0, 0, 4, 4] = True
    assert int(dilate_mask(m, 2).sum()) == 13   # the lattice points within radius 2
    assert torch.equal(dilate_mask(m, 0), m)


def test_median_depth_skips_holes():
    d = np.full((5, 5), 0.5, np.float32)
    d[2, 2] = 0.0
    d[1, 2] = np.nan
    assert median_depth(d, 2, 2, 3) == pytest.approx(0.5)
    assert median_depth(np.zeros((5, 5)), 2, 2, 3) is None


# ----------------------------------------------------------------------------- Eq. 15-17 on a known pose


def test_camera_to_robot_on_the_observation_pose():
    from qfaap.sim.scene import TABLE_TOP, observation_camera_pose

    T = observation_camera_pose()   # tool down, yaw 0: image x = -world y, image y = -world x
    intr = Intrinsics.centred(224)
    cam = Camera(intr)
    P = np.array([0.47, 0.06, TABLE_TOP + 0.02])   # a point on an object top in view
    u, v, z = cam.world_to_pixel(P, T)
    assert 0 <= u < 224 and 0 <= v < 224
    cfg = PolicyConfig(grasp_depth=0.01, stroke_scale=1.0, stroke_offset=0.01)
    depth = np.full((224, 224), z, np.float32)

    # Eq. 15 by hand: K^-1 [u v 1]^T d
    K = np.array([[intr.fx, 0, intr.cx], [0, intr.fy, intr.cy], [0, 0, 1.0]])
    cam_pt = np.linalg.inv(K) @ np.array([u, v, 1.0]) * z + np.array([0, 0, 0.01])

    g0 = grasp_to_robot(np.array([u, v, 0.0, 50.0, 25.0, 1.0]), depth, intr, T, cfg)
    np.testing.assert_allclose(g0.camera_point, cam_pt, atol=1e-9)
    # Eq. 16: the TCP target is P pushed 1 cm further along the optical axis (straight down here)
    np.testing.assert_allclose(g0.position, P + np.array([0, 0, -0.01]), atol=1e-6)
    # Eq. 17: closing along image x = world -y -> gripper yaw 0; stroke = 50 px at depth z, + 1 cm
    assert math.isclose((g0.yaw + math.pi / 2) % math.pi - math.pi / 2, 0.0, abs_tol=1e-9)
    assert g0.stroke == pytest.approx(50.0 * z / intr.fx + 0.01)

    g90 = grasp_to_robot(np.array([u, v, math.pi / 2, 50.0, 25.0, 1.0]), depth, intr, T, cfg)
    # closing along image up = world +x: the gripper's y axis (sin yaw, -cos yaw) must be +-x
    assert abs(math.sin(g90.yaw)) == pytest.approx(1.0, abs=1e-9)

    wide = grasp_to_robot(np.array([u, v, 0.0, 500.0, 25.0, 1.0]), depth, intr, T, cfg)
    assert wide.stroke == pytest.approx(cfg.max_stroke)
    floor = PolicyConfig(grasp_depth=0.05, min_tcp_height=TABLE_TOP + 0.012)
    assert grasp_to_robot(np.array([u, v, 0.0, 50.0, 25.0, 1.0]), depth, intr, T, floor).position[2] == \
        pytest.approx(TABLE_TOP + 0.012)
    assert grasp_to_robot(np.array([u, v, 0.0, 50.0, 25.0, 1.0]), None, intr, T, cfg) is None


def test_policy_returns_robot_grasps_with_depth(model):
    policy = QfaapPolicy(model, None, PolicyConfig(min_quality=-math.inf))
    intr = Intrinsics.centred(SIZE)
    out = policy.run(_frame(2), np.full((SIZE, SIZE), 0.6, np.float32), intrinsics=intr,
                     methods=["original"])["original"]
    # no T_base_cam: the camera frame; the grasp lies 0.6 m + grasp_depth in front of the camera
    assert out.robot.position[2] == pytest.approx(0.6 + policy.cfg.grasp_depth)
    u, v = out.grasp[:2]
    assert out.robot.position[0] == pytest.approx((u - intr.cx) / intr.fx * 0.6)


# ----------------------------------------------------------------------------- adjacent-sz


def test_adjacent_sz_zeroes_what_touches_the_hand(model):
    policy = QfaapPolicy(model, torch.rand(3, 16, 16, generator=torch.Generator().manual_seed(2)),
                         PolicyConfig(min_quality=-math.inf, pqgd_iters=1))
    intr = Intrinsics.centred(SIZE)
    for seed in range(3):
        rgb = _frame(seed)
        x, y = (int(v) for v in policy.run(rgb, methods=["original"])["original"].grasp[:2])
        # a box (3 cm tall) around the original model's best pixel, the hand resting against its side
        depth = np.full((SIZE, SIZE), 0.6, np.float32)
        rr, cc = np.mgrid[:SIZE, :SIZE]
        box = (np.abs(rr - y) <= 5) & (np.abs(cc - x) <= 5)
        depth[box] = 0.57
        side = 1 if x < SIZE // 2 else -1
        hand = (np.abs(rr - y) <= 8) & (side * (cc - x) >= 6) & (side * (cc - x) <= 14)
        depth[hand] = 0.58
        outs = policy.run(rgb, depth, hand, intrinsics=intr,
                          methods=["original-sz", "adjacent-sz", "qfaap", "qfaap-adjacent-sz"])
        assert _inside(box, outs["original-sz"].grasp)        # zeroing the hand alone keeps the box
        for m in ("adjacent-sz", "qfaap-adjacent-sz"):
            o = outs[m]
            np.testing.assert_array_equal(o.adjacent, box)
            assert not _inside(box | hand, o.grasp), m
            assert np.all(o.quality[box | hand] == 0.0)
        assert outs["original-sz"].adjacent is None
        # the -adjacent-sz methods share their network input with original-sz / qfaap
        np.testing.assert_array_equal(outs["adjacent-sz"].quality_raw, outs["original-sz"].quality_raw)
        np.testing.assert_array_equal(outs["qfaap-adjacent-sz"].network_input, outs["qfaap"].network_input)
        np.testing.assert_array_equal(outs["qfaap-adjacent-sz"].quality_raw, outs["qfaap"].quality_raw)


def test_adjacent_sz_needs_depth_and_intrinsics(model):
    policy = QfaapPolicy(model, None, PolicyConfig(min_quality=-math.inf))
    hand = _disc(20, 20, 5)
    with pytest.raises(PolicyError, match="'adjacent-sz' .* needs a depth image") as err:
        policy.run(_frame(0), None, hand, intrinsics=Intrinsics.centred(SIZE), methods=["adjacent-sz"])
    assert "\n" not in str(err.value)
    with pytest.raises(PolicyError, match="needs the camera intrinsics"):
        policy.run(_frame(0), np.full((SIZE, SIZE), 0.6, np.float32), hand, methods=["adjacent-sz"])
    with pytest.raises(PolicyError, match="adjacent-sz: .*valid pixels"):
        policy.run(_frame(0), np.zeros((SIZE, SIZE), np.float32), hand, intrinsics=Intrinsics.centred(SIZE),
                   methods=["adjacent-sz"])


def test_min_object_height_grasps_only_what_stands_off_the_table(model):
    intr = Intrinsics.centred(SIZE)
    plain = QfaapPolicy(model, None, PolicyConfig(min_quality=-math.inf))
    policy = QfaapPolicy(model, None, PolicyConfig(min_quality=-math.inf, min_object_height_mm=10))
    rr, cc = np.mgrid[:SIZE, :SIZE]
    for seed in range(3):
        rgb = _frame(seed)
        x, y = (int(v) for v in plain.run(rgb, methods=["original"])["original"].grasp[:2])
        # a 3 cm box in the corner farthest from the unconstrained best pixel; everything else is the table
        by, bx = (SIZE - 10 if y < SIZE // 2 else 2), (SIZE - 10 if x < SIZE // 2 else 2)
        box = (rr >= by) & (rr < by + 8) & (cc >= bx) & (cc < bx + 8)
        depth = np.full((SIZE, SIZE), 0.6, np.float32)
        depth[box] = 0.57
        hand = _disc(SIZE // 2, SIZE // 2, 3) & ~box
        depth[hand] = 0.58
        free = plain.run(rgb, depth, hand, intrinsics=intr, methods=["original"])["original"]
        assert not _inside(box, free.grasp)          # the constraint is what moves it
        for m, o in policy.run(rgb, depth, hand, intrinsics=intr, methods=["original", "original-sz"]).items():
            # the best smoothed quality among the box's pixels (the hand, 2 cm up, is off the table too but
            # original-sz zeroes it)
            allowed = box if m == "original-sz" else box | hand
            best = np.unravel_index(np.argmax(np.where(allowed, o.quality_raw, -np.inf)), allowed.shape)
            assert (int(round(o.grasp[1])), int(round(o.grasp[0]))) == tuple(int(v) for v in best), m
            assert np.all(o.quality[~allowed] == 0.0)
    with pytest.raises(PolicyError, match="min_object_height_mm .* depth image"):
        policy.run(_frame(0), None, None, intrinsics=intr, methods=["original"])
    with pytest.raises(PolicyError, match="min_object_height_mm must be >= 0"):
        PolicyConfig(min_object_height_mm=-1)
