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


def test_o_acc_on_a_thousand_images_with_noisy_predictions():
    rng = np.random.default_rng(0)
    gts = [_random_rects(rng, 30) for _ in range(1000)]
    preds = [g[:1] + rng.normal(0, 2, (1, 5)) for g in gts]
    acc = o_acc(preds, gts)
    assert acc == pytest.approx(np.mean([grasp_success(p, g) for p, g in zip(preds, gts)]))
    assert 0.3 < acc < 1.0
