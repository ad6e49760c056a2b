import math

import numpy as np
import pytest
import torch

from qfaap.grasp import (GraspRect, decode_grasps, draw_label_maps, fold_angle, gaussian_blur, peak_pixels,
                         rects_from_corners, rects_to_corners, rotate_rects, zoom_rects)

# First rectangle of the real pcd0100cpos.txt after the reference's rounding, as (x, y).
PCD0100_RECT0 = np.array([[[253, 320], [309, 324], [307, 350], [251, 346]]], float)


def test_corners_test_vector_from_datasets_md():
    r = rects_from_corners(PCD0100_RECT0)[0]
    assert math.degrees(r[2]) == pytest.approx(-4.09, abs=0.01)
    assert r[3] == pytest.approx(56.14, abs=0.01)
    assert r[4] == pytest.approx(26.08, abs=0.01)
    assert (int(r[1]), int(r[0])) == (335, 280)


def test_corners_round_trip_random():
    rng = np.random.default_rng(1)
    rects = np.column_stack([rng.uniform(0, 200, 50), rng.uniform(0, 200, 50), rng.uniform(-1.57, 1.57, 50),
                             rng.uniform(5, 80, 50), rng.uniform(5, 40, 50)])
    back = rects_from_corners(rects_to_corners(rects))
    np.testing.assert_allclose(back, rects, atol=1e-9)


def test_opening_axis_is_p0_p1_and_ccw_on_screen():
    # 90 degrees CCW on screen points up, i.e. towards smaller rows.
    c = rects_to_corners([[10, 10, math.pi / 2 - 1e-9, 8, 2]])[0]
    d01 = c[1] - c[0]
    assert d01[1] == pytest.approx(-8, abs=1e-6) and abs(d01[0]) < 1e-6


def test_grasprect_dataclass_round_trip():
    g = GraspRect(5.0, 6.0, 0.3, 20.0, 10.0)
    assert GraspRect.from_corners(g.corners()).to_array() == pytest.approx(g.to_array())


def test_fold_angle_range():
    a = fold_angle(np.linspace(-10, 10, 1001))
    assert a.min() >= -math.pi / 2 and a.max() < math.pi / 2


def test_rotate_matches_rot90_on_a_marked_pixel():
    s = 32
    img = np.zeros((s, s))
    img[5, 20] = 1  # row 5, col 20
    for k in range(4):
        rot = np.rot90(img, k)
        row, col = np.argwhere(rot == 1)[0]
        r = rotate_rects([[20, 5, 0.1, 4, 2]], k * math.pi / 2, ((s - 1) / 2, (s - 1) / 2))[0]
        assert (r[0], r[1]) == pytest.approx((col, row))
        assert r[2] == pytest.approx(fold_angle(0.1 + k * math.pi / 2))


def test_zoom_scales_about_centre():
    r = zoom_rects([[20, 10, 0.0, 6, 4]], 0.5, (16, 16))[0]
    assert r.tolist() == pytest.approx([24, 4, 0.0, 12, 8])
    with pytest.raises(ValueError):
        zoom_rects([[0, 0, 0, 1, 1]], 0.0, (0, 0))


def test_label_maps_central_third_and_values():
    rect = rects_from_corners(PCD0100_RECT0)
    maps = draw_label_maps(rect, (480, 640), width_scale=112)
    area = maps[0].sum()
    # datasets.md: the compact polygon covers 489 px, a third of the rectangle.
    assert area == pytest.approx(rect[0, 3] * rect[0, 4] / 3, rel=0.03)
    on = maps[0] > 0
    assert np.allclose(maps[1][on], math.cos(2 * rect[0, 2]))
    assert np.allclose(maps[2][on], math.sin(2 * rect[0, 2]))
    assert np.allclose(maps[3][on], rect[0, 3] / 112)
    assert not maps[:, ~on].any()


def test_label_maps_width_clipped_and_later_rect_overwrites():
    a = [30, 30, 0.0, 300, 10]
    b = [30, 30, 1.0, 30, 10]
    maps = draw_label_maps([a, b], (64, 64), width_scale=32)
    assert maps[3, 30, 30] == pytest.approx(30 / 32)
    assert maps[1, 30, 30] == pytest.approx(math.cos(2.0))
    only_a = draw_label_maps([a], (64, 64), width_scale=32)
    assert only_a[3].max() == pytest.approx(1.0)


@pytest.mark.parametrize("angle", [-1.4, -0.6, 0.0, 0.7, 1.5])
def test_label_maps_redecode_to_their_rectangle(angle):
    s = 96
    rect = np.array([[50.0, 44.0, angle, 36.0, 16.0]])
    maps = torch.from_numpy(draw_label_maps(rect, (s, s), width_scale=s / 2))
    g = decode_grasps(*maps, width_scale=s / 2)[0]
    assert g.shape == (1, 6)
    assert np.hypot(g[0, 0] - 50, g[0, 1] - 44) < 4
    assert abs(fold_angle(g[0, 2] - angle)) < math.radians(3)
    assert g[0, 3] == pytest.approx(36, rel=0.05)
    assert g[0, 4] == pytest.approx(g[0, 3] / 2)


def test_decode_no_grasp_below_threshold():
    z = torch.zeros(1, 1, 16, 16)
    assert decode_grasps(z, z, z, z, width_scale=8)[0].shape == (0, 6)


def test_peaks_respect_min_distance_and_order():
    q = torch.zeros(1, 1, 40, 40)
    q[0, 0, 5, 5], q[0, 0, 6, 6], q[0, 0, 30, 30] = 0.9, 0.95, 0.5
    peaks = peak_pixels(q, k=3, min_distance=5, threshold=0.2)[0].tolist()
    assert peaks == [[6, 6], [30, 30]]
    # A border peak is allowed (the reference's skimage default would drop it).
    q2 = torch.zeros(1, 1, 20, 20)
    q2[0, 0, 0, 3] = 1.0
    assert peak_pixels(q2, k=2, min_distance=5)[0].tolist() == [[0, 3]]


def test_gaussian_blur_preserves_mass_and_constant():
    x = torch.zeros(1, 1, 31, 31)
    x[0, 0, 15, 15] = 1.0
    y = gaussian_blur(x, 2.0)
    assert y.sum().item() == pytest.approx(1.0, abs=1e-5)
    assert y[0, 0, 15, 15] == y.max()
    c = torch.full((1, 1, 9, 9), 3.0)
    assert torch.allclose(gaussian_blur(c, 1.0), c)


def test_offset_and_scale():
    from qfaap.grasp import offset_rects, scale_rects

    r = np.array([[10.0, 20.0, 0.3, 8.0, 4.0]])
    assert offset_rects(r, -2, 5)[0].tolist() == pytest.approx([8, 25, 0.3, 8, 4])
    assert scale_rects(r, 0.5)[0].tolist() == pytest.approx([5, 10, 0.3, 4, 2])
    assert r[0, 0] == 10.0  # inputs are not modified


def test_rect_footprint_matches_the_polygon():
    import cv2

    from qfaap.grasp import rect_footprint

    rng = np.random.default_rng(4)
    for _ in range(5):
        rect = [rng.uniform(10, 30), rng.uniform(10, 30), rng.uniform(-1.5, 1.5), rng.uniform(5, 20),
                rng.uniform(3, 10)]
        got = rect_footprint(rect, (40, 40))
        poly = rects_to_corners(np.array([rect]))[0].astype(np.float32)
        dist = np.array([[cv2.pointPolygonTest(poly, (float(c), float(r)), True) for c in range(40)]
                         for r in range(40)])
        clear = np.abs(dist) > 1e-4
        np.testing.assert_array_equal(got[clear], dist[clear] > 0)
        grown = rect_footprint(rect, (40, 40), grow=1.0)
        assert (grown >= got).all() and grown[(dist > -0.999) & clear].all()


def _maps(h=64, w=64):
    q = torch.zeros(1, 1, h, w)
    return q, torch.ones(1, 1, h, w), torch.zeros(1, 1, h, w), torch.zeros(1, 1, h, w)


def test_reference_decoding_reads_the_width_times_150_whatever_the_size():
    from qfaap.grasp import decode_grasps

    q, cos, sin, width = _maps()
    q[0, 0, 27:34, 29:36] = 1.0
    width.fill_(0.4)
    exact = decode_grasps(q, cos, sin, width, width_scale=32.0)[0]
    ref = decode_grasps(q, cos, sin, width, width_scale=32.0, protocol="reference")[0]
    assert exact[0, 3] == pytest.approx(0.4 * 32) and ref[0, 3] == pytest.approx(0.4 * 150)
    assert ref[0, 4] == pytest.approx(ref[0, 3] / 2)


def test_reference_blurs_the_raw_angle_so_plus_and_minus_90_degrees_average_to_0():
    from qfaap.grasp import decode_grasps

    q, cos, sin, width = _maps()
    q[0, 0, 29:36, 29:36] = 1.0
    q[0, 0, 32, 32] = 1.5
    cos.fill_(-1.0)                    # 2a = 180 degrees: a = +-90 degrees
    sin[..., :32] = 1e-6                # left half: atan2 -> +180 / 2 = +90 degrees
    sin[..., 32:] = -1e-6               # right half: -90 degrees
    exact = decode_grasps(q, cos, sin, width, width_scale=32.0)[0]
    ref = decode_grasps(q, cos, sin, width, width_scale=32.0, protocol="reference")[0]
    assert abs(abs(exact[0, 2]) - math.pi / 2) < 1e-3     # cos/sin blurred: still a vertical opening
    assert abs(ref[0, 2]) < math.pi / 4                   # the raw angles average towards 0: the opening turns


def test_reference_leaves_out_a_20_px_border_and_takes_a_local_maximum():
    from qfaap.grasp import decode_grasps

    q, cos, sin, width = _maps()
    q[0, 0, 2:9, 37:44] = 3.0             # the global peak, centred 5 px from the top edge
    q[0, 0, 37:44, 27:34] = 1.0
    exact = decode_grasps(q, cos, sin, width, width_scale=32.0)[0]
    ref = decode_grasps(q, cos, sin, width, width_scale=32.0, protocol="reference")[0]
    assert (exact[0, 1], exact[0, 0]) == (5, 40)
    assert (ref[0, 1], ref[0, 0]) == (40, 30)
    with pytest.raises(ValueError, match="unknown O-ACC protocol"):
        decode_grasps(q, cos, sin, width, width_scale=32.0, protocol="nearest")


def test_crop_resize_rects_maps_pixel_centres_as_cv2_resize():
    import cv2

    from qfaap.grasp import crop_resize_rects

    out = crop_resize_rects(np.array([[10.5, 7.5, 0.4, 8.0, 4.0]]), 2, 1, 0.5)
    # (10.5 - 2 + 0.5) * 0.5 - 0.5 = 4.0, (7.5 - 1 + 0.5) * 0.5 - 0.5 = 3.0; sizes halve, the angle stays
    np.testing.assert_allclose(out, [[4.0, 3.0, 0.4, 4.0, 2.0]])
    img = np.zeros((16, 16), np.float32)
    img[7, 10] = img[7, 11] = img[8, 10] = img[8, 11] = 1.0      # a 2 x 2 block centred on (10.5, 7.5)
    small = cv2.resize(img[1:15, 2:16], (7, 7), interpolation=cv2.INTER_AREA)  # 14 px crop halved
    assert np.unravel_index(small.argmax(), small.shape) == (3, 4)  # (row y, column x) of the mapped centre
