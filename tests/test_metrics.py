import math

import numpy as np
import pytest

from qfaap.grasp import fold_angle
from qfaap.metrics import angle_difference, grasp_success, iou_matrix, match_matrix, o_acc, rect_iou


def _random_rects(rng, n):
    return np.column_stack([rng.uniform(40, 180, n), rng.uniform(40, 180, n), rng.uniform(-1.5, 1.5, n),
                            rng.uniform(15, 60, n), rng.uniform(8, 30, n)])


def test_iou_exact_values():
    a = [0, 0, 0.0, 10, 10]
    assert rect_iou(a, a) == pytest.approx(1.0)
    assert rect_iou(a, [5, 0, 0.0, 10, 10]) == pytest.approx(50 / 150)  # half overlap
    assert rect_iou(a, [100, 0, 0.0, 10, 10]) == 0.0
    # A square rotated 45 degrees about its centre: intersection is a regular octagon.
    octagon = 2 * (1 + math.sqrt(2)) * (10 * (math.sqrt(2) - 1)) ** 2
    assert rect_iou(a, [0, 0, math.pi / 4, 10, 10]) == pytest.approx(octagon / (200 - octagon), rel=1e-4)


def test_angle_difference_folds_180():
    assert angle_difference(math.radians(179), math.radians(-1)) == pytest.approx(0.0, abs=1e-9)
    assert angle_difference(math.radians(89), math.radians(-89)) == pytest.approx(math.radians(2))


def test_angle_gate_29_vs_31_degrees():
    g = np.array([[100, 100, 0.3, 50, 25]])
    for deg, ok in ((29, True), (30, True), (31, False), (179, True), (181, True)):
        p = g.copy()
        p[0, 2] = fold_angle(g[0, 2] + math.radians(deg))
        assert grasp_success(p, g) is ok, deg


def test_iou_threshold_at_a_quarter():
    g = np.array([[0, 0, 0.0, 10, 10]])
    assert rect_iou(g, [6, 0, 0.0, 10, 10]) == pytest.approx(0.25, abs=1e-5)
    assert not grasp_success(np.array([[6.1, 0, 0.0, 10, 10]]), g)  # IoU 0.242
    assert grasp_success(np.array([[5.9, 0, 0.0, 10, 10]]), g)  # IoU 0.258


def test_o_acc_ground_truth_against_itself_is_100_and_rotated_90_is_0():
    rng = np.random.default_rng(0)
    gts = [_random_rects(rng, int(rng.integers(1, 6))) for _ in range(40)]
    assert o_acc(gts, gts) == 1.0
    singles = [g[:1] for g in gts]
    rotated = [np.column_stack([g[:, :2], fold_angle(g[:, 2] + math.pi / 2), g[:, 3:]]) for g in singles]
    assert o_acc(rotated, singles) == 0.0
    assert o_acc([np.zeros((0, 6))] * 40, gts) == 0.0


def test_match_matrix_agrees_with_pairwise():
    rng = np.random.default_rng(3)
    p, g = _random_rects(rng, 12), _random_rects(rng, 9)
    m = match_matrix(p, g)
    for i in range(12):
        for j in range(9):
            expect = angle_difference(p[i, 2], g[j, 2]) <= math.pi / 6 and rect_iou(p[i], g[j]) > 0.25
            assert m[i, j] == expect
    assert iou_matrix(p, g).shape == (12, 9)


def test_o_acc_rejects_mismatched_lengths():
    with pytest.raises(ValueError, match="2 predictions for 1"):
        o_acc([np.zeros((0, 5))] * 2, [np.zeros((1, 5))])


# ----------------------------------------------------------------------------- a second implementation of the
# rectangle metric: exact IoU by Sutherland-Hodgman clipping of the two rectangles' corners (no OpenCV)


def _corners(r) -> list[np.ndarray]:
    x, y, a, opening, jaw = (float(v) for v in r[:5])
    # the angle turns counter-clockwise on screen, where image y points down: the opening axis is (cos a, -sin a)
    u = np.array([math.cos(a), -math.sin(a)]) * opening / 2
    v = np.array([math.sin(a), math.cos(a)]) * jaw / 2
    c = np.array([x, y])
    return [c + u + v, c - u + v, c - u - v, c + u - v]   # counter-clockwise in (x, y): v is u turned +90 deg


def _cross(o, a, b) -> float:
    return float((a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]))


def _clip(subject: list, clipper: list) -> list:
    out = subject
    for i in range(len(clipper)):
        a, b = clipper[i], clipper[(i + 1) % len(clipper)]
        pts, out = out, []
        for j, e in enumerate(pts):
            s = pts[j - 1]
            e_in, s_in = _cross(a, b, e) >= 0, _cross(a, b, s) >= 0
            if e_in != s_in:   # the edge s->e crosses the clip line a->b
                d1, d2 = _cross(a, b, s), _cross(a, b, e)
                out.append(s + (e - s) * (d1 / (d1 - d2)))
            if e_in:
                out.append(e)
        if not out:
            break
    return out


def _area(poly: list) -> float:
    return 0.5 * abs(sum(p[0] * q[1] - q[0] * p[1] for p, q in zip(poly, poly[1:] + poly[:1]))) if poly else 0.0


def _iou_by_clipping(a, b) -> float:
    inter = _area(_clip(_corners(a), _corners(b)))
    return inter / (a[3] * a[4] + b[3] * b[4] - inter)


def _success_by_hand(preds, gts) -> bool:
    for p in preds:
        for g in gts:
            d = abs((p[2] - g[2] + math.pi / 2) % math.pi - math.pi / 2)
            if d <= math.pi / 6 + 1e-9 and _iou_by_clipping(p, g) > 0.25:
                return True
    return False


def test_iou_agrees_with_polygon_clipping():
    rng = np.random.default_rng(5)
    a, b = _random_rects(rng, 200), _random_rects(rng, 200)
    b[:, :2] = a[:, :2] + rng.normal(0, 8, (200, 2))   # mostly overlapping pairs
    for p, g in zip(a, b):
        assert rect_iou(p, g) == pytest.approx(_iou_by_clipping(p, g), abs=1e-5)


def test_o_acc_on_a_hand_built_set():
    sq = [100.0, 100.0, 0.0, 10.0, 10.0]
    far = [10.0, 10.0, 0.0, 10.0, 10.0]
    preds = [
        np.array([sq]),                                  # exactly a ground truth: hit
        np.array([[100, 100, math.radians(45), 10, 10]]),  # same place, 45 degrees off: miss (angle gate)
        np.array([[106.1, 100, 0.0, 10, 10]]),           # IoU 39/161 = 0.242: miss
        np.array([[105.9, 100, 0.0, 10, 10]]),           # IoU 41/159 = 0.258: hit
        np.array([far, [150, 150, 0.0, 40, 20]]),        # top-2: the second matches the second ground truth
        np.zeros((0, 6)),                                # no grasp: miss
    ]
    gts = [np.array([sq, far])] * 4 + [np.array([sq, [150, 150, 0.1, 40, 20]])] + [np.array([sq])]
    assert [_success_by_hand(p, g) for p, g in zip(preds, gts)] == [True, False, False, True, True, False]
    assert o_acc(preds, gts) == 0.5
    assert o_acc(preds[:1], gts[:1]) == 1.0 and o_acc(preds[1:4], gts[1:4]) == pytest.approx(1 / 3)


def test_o_acc_on_noisy_predictions_agrees_with_a_second_implementation():
    rng = np.random.default_rng(0)
    gts = [_random_rects(rng, 12) for _ in range(300)]
    # noise of a few px and degrees around one ground truth: many images near the IoU and angle gates
    preds = [g[:1] + rng.normal(0, [4, 4, 0.35, 6, 3], (1, 5)) for g in gts]
    expect = np.mean([_success_by_hand(p, g) for p, g in zip(preds, gts)])
    assert 0.3 < expect < 0.9
    assert o_acc(preds, gts) == pytest.approx(expect)


def test_miss_kind_tells_angle_size_and_location_apart():
    from qfaap.metrics import MISS_KINDS, miss_kind

    gt = np.array([[50.0, 50.0, 0.0, 40.0, 20.0]])
    assert miss_kind(gt.copy(), gt) == "hit"
    assert miss_kind(np.array([[50.0, 50.0, np.deg2rad(60), 40.0, 20.0]]), gt) == "angle"   # 60 deg off, same box
    # right angle and nearly the right place, but four times too wide: IoU 0.25 at most
    assert miss_kind(np.array([[55.0, 50.0, 0.0, 160.0, 20.0]]), gt) == "size"
    assert miss_kind(np.array([[150.0, 150.0, 0.0, 40.0, 20.0]]), gt) == "location"
    assert miss_kind(np.zeros((0, 5)), gt) == "none"
    # the kind follows the best of the top-k rows: one matching row makes a hit
    assert miss_kind(np.array([[150.0, 150.0, 0.0, 40.0, 20.0], [50.0, 50.0, 0.0, 40.0, 20.0]]), gt) == "hit"
    assert set(MISS_KINDS) == {"hit", "angle", "size", "location", "none"}


def test_miss_kind_hits_are_exactly_the_o_acc_successes():
    from qfaap.metrics import grasp_success, miss_kind

    rng = np.random.default_rng(3)
    for _ in range(200):
        gt = np.column_stack([rng.uniform(20, 80, 3), rng.uniform(20, 80, 3), rng.uniform(-1.5, 1.5, 3),
                              rng.uniform(10, 40, 3), rng.uniform(5, 20, 3)])
        pred = gt[:1] + rng.normal(0, [6, 6, 0.5, 8, 3])
        assert (miss_kind(pred, gt) == "hit") == grasp_success(pred, gt)


def test_polygon_pixels_count_centres_inside_and_on_the_boundary():
    from qfaap.metrics import polygon_pixels

    # the square with corners (1, 1) and (3, 3) in (row, col): its 3 x 3 pixel centres, edges included
    px = polygon_pixels([1, 1, 3, 3], [1, 3, 3, 1])
    assert sorted(map(tuple, px.tolist())) == [(r, c) for r in (1, 2, 3) for c in (1, 2, 3)]
    # a thin diagonal sliver holds only the centres it passes through
    assert sorted(map(tuple, polygon_pixels([0, 0.2, 4.2, 4], [0, -0.2, 3.8, 4]).tolist())) == [
        (0, 0), (1, 1), (2, 2), (3, 3), (4, 4)]


def test_reference_iou_rasterises_and_gates_the_angle_at_30_degrees():
    from qfaap.grasp import rects_to_corners
    from qfaap.metrics import reference_corners, reference_iou

    a = rects_to_corners([[20, 20, 0.0, 10, 4]])[0]
    assert reference_iou(a, a) == 1.0
    shifted = rects_to_corners([[25, 20, 0.0, 10, 4]])[0]   # half the opening over: 6 of 16 columns shared
    assert reference_iou(a, shifted) == pytest.approx(6 * 5 / (16 * 5))
    assert reference_iou(a, rects_to_corners([[20, 20, math.radians(31), 10, 4]])[0]) == 0.0
    assert reference_iou(a, rects_to_corners([[20, 20, math.radians(29), 10, 4]])[0]) > 0.25
    # a predicted grasp's polygon is the rectangle of its opening and jaw
    assert np.allclose(sorted(map(tuple, reference_corners([20, 20, 0.0, 10, 4]))), sorted(map(tuple, a)))


def test_grasp_success_under_both_protocols():
    gt = np.array([[30.0, 30.0, 0.0, 40.0, 20.0]])
    assert grasp_success(gt, gt, protocol="reference") and grasp_success(gt, gt)
    far = gt + np.array([[30.0, 0, 0, 0, 0]])
    assert not grasp_success(far, gt, protocol="reference") and not grasp_success(far, gt)
    with pytest.raises(ValueError, match="unknown O-ACC protocol"):
        grasp_success(gt, gt, protocol="nope")
