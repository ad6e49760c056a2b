"""The 3D gripper check: the xArm gripper's slabs posed at a grasp, against hand points and scene points."""

from __future__ import annotations

import numpy as np
import pytest

from qfaap.policy.gripper import hand_hits, load_gripper, scene_shares

TCP = np.array([[0.0, 0.0, 0.60]])     # camera frame (x right, y down, z along the optical axis), m
ANGLE = np.array([0.0])                # closing along image x


def _cam(u_mm, v_mm, w_mm, tcp=TCP[0], angle=0.0):
    """The camera-frame point at grasp-frame (u, v, w) mm (u closing, v jaw, w up the tool axis)."""
    c, s = np.cos(angle), np.sin(angle)
    u_dir, v_dir = np.array([c, -s, 0.0]), np.array([-s, -c, 0.0])
    return tcp + (u_mm * u_dir + v_mm * v_dir + w_mm * np.array([0.0, 0.0, -1.0])) / 1000.0


def _hits(points, opening=60.0, clearance=0.0, tcp=TCP, angle=ANGLE):
    return int(hand_hits(np.atleast_2d(points), tcp, angle, np.array([opening]), clearance)[0])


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
    hits_descent = hand_hits(hand, TCP, ANGLE, np.array([60.0]), 0.0, approach_mm=100.0)[0]
    hits_no_descent = hand_hits(hand, TCP, ANGLE, np.array([60.0]), 0.0, approach_mm=0.0)[0]
    assert hits_descent > 0 and hits_no_descent == 0


def test_candidates_are_checked_each_in_its_own_frame():
    # one hand point beside the grasp centre along image y: a grasp closing along x has it between the jaws'
    # ends (clear), a grasp closing along y has it inside a finger
    point = np.array([[0.0, 0.04, 0.58]])     # 40 mm down the image, 20 mm above the TCP
    tcp = np.repeat(TCP, 2, axis=0)
    hits = hand_hits(point, tcp, np.array([0.0, np.pi / 2]), np.array([60.0, 60.0]), 0.0)
    assert hits[0] == 0 and hits[1] == 1


def test_scene_points_inside_the_fingers_count_as_a_collision():
    # a flat table 30 mm under the TCP: under the fingertips, not in them
    table = np.array([_cam(u, v, -30.0) for u in np.linspace(-80, 80, 41) for v in np.linspace(-30, 30, 13)])
    assert scene_shares(table, TCP, ANGLE, np.array([60.0]))[0] == 0.0
    # a wide box top 20 mm above the TCP: the fingers would land on it
    box = np.array([_cam(u, v, 20.0) for u in np.linspace(-80, 80, 41) for v in np.linspace(-30, 30, 13)])
    assert scene_shares(box, TCP, ANGLE, np.array([60.0]))[0] > 0.3   # the pads' part of the footprint
    # an object that fits between the pads is grasped, not hit
    narrow = np.array([_cam(u, v, 20.0) for u in np.linspace(-20, 20, 11) for v in np.linspace(-30, 30, 13)])
    assert scene_shares(narrow, TCP, ANGLE, np.array([60.0]))[0] == 0.0
