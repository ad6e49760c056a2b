"""The 3D check: the robot end's slabs (gripper, wrist camera, link 6) posed at a grasp, against hand and scene
points."""

from __future__ import annotations

import json

import numpy as np
import pytest

from qfaap.policy.config import PolicyError
from qfaap.policy.gripper import grasp_frame, hand_envelope, hand_hits, load_gripper, scene_shares
from qfaap.policy.pose import base_rotation, folded_yaw, gripper_axes

TCP = np.array([[0.0, 0.0, 0.60]])     # camera frame (x right, y down, z along the optical axis), m
R = base_rotation(None)                # a camera looking straight down


def _axes(angle: float) -> np.ndarray:
    """The gripper's axes (1, 3, 3) of a grasp closing along image angle ``angle``, as the robot is posed."""
    return gripper_axes(folded_yaw(np.array([angle]), R), R)


AXES = _axes(0.0)                      # closing along image x


def _cam(u_mm, v_mm, w_mm, tcp=TCP[0], axes=AXES[0]):
    """The camera-frame point at gripper-frame (u, v, w) mm (u its y axis, v its x axis, w up the tool axis)."""
    return tcp + (u_mm * axes[:, 1] + v_mm * axes[:, 0] - w_mm * axes[:, 2]) / 1000.0


def _hits(points, opening=60.0, clearance=0.0, tcp=TCP, axes=AXES, **kw):
    return int(hand_hits(np.atleast_2d(points), tcp, axes, np.array([opening]), clearance, **kw)[0])


def test_the_table_is_the_measured_gripper():
    g = load_gripper()
    # the pads stand at half the opening, at the fingertips' height
    for opening in (24.0, 60.0, 84.0):
        slabs = g.at(opening)
        pads = slabs[(g.bands_mm >= 15) & (g.bands_mm <= 40)]
        assert np.allclose(pads[:, 0, 1], -opening / 2, atol=1.5) and np.allclose(pads[:, 1, 0], opening / 2, atol=1.5)
    # the body spans the centre line high up, and nothing is left above 200 mm
    top = g.at(84.0)[(g.bands_mm >= 80) & (g.bands_mm <= 160)]
    assert np.all(top[:, 0, 1] == 0.0) and np.isnan(g.at(84.0)[g.bands_mm >= 195]).all()


@pytest.mark.parametrize("w_mm", [20.0, 45.0])
def test_a_hand_point_in_a_finger_or_the_palm_rejects_at_two_depths(w_mm):
    assert _hits(_cam(-40.0, 0.0, w_mm)) == 1            # inside the left finger (pad at -30, 60 mm opening)
    assert _hits(_cam(40.0, 5.0, w_mm)) == 1             # the right one
    assert _hits(_cam(0.0, 0.0, 120.0)) == 1             # the palm, well above the fingers
    assert _hits(_cam(0.0, 80.0, w_mm)) == 0             # 80 mm along the jaws: beside the gripper
    assert _hits(_cam(120.0, 0.0, w_mm)) == 0            # 120 mm along the closing axis: clear of it


def test_the_clearance_grows_the_gripper():
    beside = _cam(0.0, 28.0, 25.0)      # 28 mm along the jaw axis from the finger centre (fingers reach ~18 mm)
    assert _hits(beside, clearance=0.0) == 0 and _hits(beside, clearance=12.0) == 1


@pytest.mark.parametrize("opening", [10.0, 40.0, 84.0])
def test_a_grasp_centred_on_a_finger_is_rejected_whatever_the_opening(opening):
    # a finger (a 15 mm thick slab of hand points) lying across the grasp centre, below the TCP's height
    finger = np.array([_cam(u, v, w) for u in np.linspace(-7, 7, 5) for v in np.linspace(-30, 30, 13)
                       for w in (5.0, 12.0)])
    assert _hits(finger, opening=opening) > 0
    assert _hits(finger, opening=opening, clearance=10.0) > 0


def test_a_hand_above_the_object_in_the_approach_corridor_rejects():
    # a hand 60 mm above the grasp, high over the object: clear of the gripper at the grasp, not of its descent
    hand = np.array([_cam(u, v, 190.0 + 40.0) for u in (-20.0, 0.0, 20.0) for v in (-10.0, 10.0)])
    hits_descent = _hits(hand, approach_mm=100.0, lift_mm=0.0)
    hits_no_descent = _hits(hand, approach_mm=0.0, lift_mm=0.0)
    assert hits_descent > 0 and hits_no_descent == 0
    assert _hits(hand, approach_mm=0.0) > 0      # the lift (100 mm, the robot's) sweeps the same corridor


def test_candidates_are_checked_each_in_its_own_frame():
    # one hand point beside the grasp centre along image y: a grasp closing along x has it between the jaws'
    # ends (clear), a grasp closing along y has it inside a finger
    point = np.array([[0.0, 0.04, 0.58]])     # 40 mm down the image, 20 mm above the TCP
    tcp = np.repeat(TCP, 2, axis=0)
    axes = np.concatenate([_axes(0.0), _axes(np.pi / 2)])
    hits = hand_hits(point, tcp, axes, np.array([60.0, 60.0]), 0.0, approach_mm=0.0, lift_mm=0.0)
    assert hits[0] == 0 and hits[1] == 1


def test_scene_points_inside_the_fingers_count_as_a_collision():
    # a flat table 30 mm under the TCP: under the fingertips, not in them
    table = np.array([_cam(u, v, -30.0) for u in np.linspace(-80, 80, 41) for v in np.linspace(-30, 30, 13)])
    assert scene_shares(table, TCP, AXES, np.array([60.0]))[0] == 0.0
    # a wide box top 20 mm above the TCP: the fingers would land on it
    box = np.array([_cam(u, v, 20.0) for u in np.linspace(-80, 80, 41) for v in np.linspace(-30, 30, 13)])
    assert scene_shares(box, TCP, AXES, np.array([60.0]))[0] > 0.3   # the pads' part of the footprint
    # an object that fits between the pads is grasped, not hit
    narrow = np.array([_cam(u, v, 20.0) for u in np.linspace(-20, 20, 11) for v in np.linspace(-30, 30, 13)])
    assert scene_shares(narrow, TCP, AXES, np.array([60.0]))[0] == 0.0


def test_the_gripper_frame_is_right_handed_and_the_robots():
    """u, v, w are the gripper's y, x and -z axes: u x v = w, and a point along the gripper's x axis reads +v."""
    for angle in (0.0, 0.7, -2.0):
        axes = _axes(angle)
        x, y, z = axes[0, :, 0], axes[0, :, 1], axes[0, :, 2]
        assert np.allclose(np.cross(y, x), -z)           # u x v = w
        p = grasp_frame(np.array([TCP[0] + 0.01 * x, TCP[0] + 0.01 * y, TCP[0] - 0.01 * z]), TCP, axes)[0]
        assert np.allclose(p, [[0, 10, 0], [10, 0, 0], [0, 0, 10]], atol=1e-4)


def test_the_wrist_camera_is_on_one_side_only():
    """The camera housing (v 55-80 mm, 150-175 mm above the TCP) rejects a hand point on its side and not the
    same point mirrored to the other side of the grasp; the turned pose (x, y negated) swaps them."""
    cam_side, other_side = _cam(-20.0, 67.0, 160.0), _cam(-20.0, -67.0, 160.0)
    kw = dict(approach_mm=0.0, lift_mm=0.0)
    assert _hits(cam_side, **kw) == 1 and _hits(other_side, **kw) == 0
    turned = AXES.copy()
    turned[:, :, :2] *= -1
    assert _hits(cam_side, axes=turned, **kw) == 0 and _hits(other_side, axes=turned, **kw) == 1


def test_the_closing_sweep_reaches_below_the_open_fingers():
    """The fingertips drop as the gripper closes (~12 mm): a point under the open fingertips, where the closed
    ones end up, is hit only because the check sweeps the closing (the open gripper never comes that low)."""
    g = load_gripper()
    lowest = [int(np.flatnonzero(np.isfinite(g.at(o)[:, 1, 0]))[0]) for o in (84.0, 0.0)]
    assert g.bands_mm[lowest[1]] < g.bands_mm[lowest[0]] - 6.0
    tip = g.at(0.0)[lowest[1], 1]                         # the closed right fingertip's slab
    point = _cam(float(tip[:2].mean()), float(tip[2:].mean()), float(g.bands_mm[lowest[1]]) + 1.0)
    assert _hits(point, opening=84.0, approach_mm=0.0, lift_mm=0.0) == 1
    assert _hits(point, opening=84.0, tcp=TCP + [[0.0, 0.0, -0.03]], approach_mm=0.0, lift_mm=0.0) == 0


def test_an_old_profile_is_refused_by_name(tmp_path):
    old = tmp_path / "old.json"
    old.write_text(json.dumps({"format": "qfaap-gripper-slabs/1", "slabs": []}))
    with pytest.raises(PolicyError, match="old.json is not a qfaap-gripper-slabs/2"):
        load_gripper(str(old))
