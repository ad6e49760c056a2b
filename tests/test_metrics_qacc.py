"""Q-ACC (Eq. 10) on constructed quality maps, normalised and raw."""

from __future__ import annotations

import math

import pytest
import torch

from qfaap.metrics import mean_q_acc, q_acc, q_acc_per_image


def _maps():
    q = torch.zeros(3, 1, 4, 4)
    m = torch.zeros(3, 1, 4, 4, dtype=torch.bool)
    # image 0: patch of 4 pixels, raw values 0.2, 0.4, 0.6, 0.8; image max 1.0 elsewhere, min 0
    q[0, 0, 0, :] = torch.tensor([0.2, 0.4, 0.6, 0.8])
    q[0, 0, 3, 3] = 1.0
    m[0, 0, 0, :] = True
    # image 1: raw quality small everywhere (max 0.1), patch holds the top half of the range
    q[1, 0] = torch.linspace(0, 0.1, 16).view(4, 4)
    m[1, 0, 2:, :] = True
    # image 2: no patch
    return q, m


def test_per_image_normalised_and_raw():
    q, m = _maps()
    norm = q_acc_per_image(q, m)
    raw = q_acc_per_image(q, m, quality_norm="none")
    assert norm[0].item() == pytest.approx(0.5)   # 0.6, 0.8 exceed 0.5 (range 0..1)
    assert raw[0].item() == pytest.approx(0.5)
    assert norm[1].item() == pytest.approx(1.0)   # rows 2-3 are the top half after min-max
    assert raw[1].item() == 0.0                   # but raw quality never exceeds 0.5
    assert math.isnan(norm[2].item())


def test_mean_over_images_skips_empty_and_ignores_batching():
    q, m = _maps()
    assert q_acc(q, m) == pytest.approx(0.75)
    assert q_acc(q, m, quality_norm="none") == pytest.approx(0.25)
    # a test set split into batches of 2 and 1 gives the same as one batch (mean over images)
    per = [q_acc_per_image(q[:2], m[:2]), q_acc_per_image(q[2:], m[2:])]
    assert mean_q_acc(per) == pytest.approx(0.75)
    # Eq. 10's per-image ratio, not the pooled pixel ratio: image 0 has 4 patch pixels, image 1 eight
    pooled = (2 + 8) / 12
    assert q_acc(q, m) != pytest.approx(pooled)


def test_threshold_and_errors():
    q, m = _maps()
    assert q_acc(q, m, threshold=0.7, quality_norm="none") == pytest.approx(0.125)
    with pytest.raises(ValueError):
        q_acc(q[2:], m[2:])
    with pytest.raises(ValueError):
        q_acc(q, m, quality_norm="sigmoid")


def test_quality_one_inside_zero_outside_is_100_percent():
    m = torch.zeros(2, 1, 8, 8, dtype=torch.bool)
    m[0, 0, 2:5, 1:7] = True
    m[1, 0, 4:, 4:] = True
    q = m.float()
    assert q_acc(q, m) == 1.0
    assert q_acc(q, m, quality_norm="none") == 1.0
    assert q_acc(1 - q, m) == 0.0


def test_constant_map_scores_zero_and_non_finite_map_raises():
    from qfaap.errors import AttackError

    m = torch.zeros(1, 1, 4, 4, dtype=torch.bool)
    m[..., :2, :2] = True
    assert q_acc(torch.full((1, 1, 4, 4), 0.7), m) == 0.0   # min–max has an ε: 0, not NaN
    assert q_acc(torch.full((1, 1, 4, 4), 0.7), m, quality_norm="none") == 1.0
    for bad in (float("nan"), float("inf")):
        q = torch.rand(1, 1, 4, 4)
        q[0, 0, 3, 3] = bad
        with pytest.raises(AttackError, match="non-finite"):
            q_acc_per_image(q, m)
