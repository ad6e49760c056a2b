"""Wilson intervals and the exact McNemar test against values worked out by hand."""

from __future__ import annotations

import math

import pytest

from qfaap.trials.stats import Z95, format_p, mcnemar_exact, paired_comparison, wilson_interval


def test_mcnemar_exact_hand_computed():
    # b=14, c=1: 2 * (C(15,0) + C(15,1)) / 2^15 = 2 * 16 / 32768
    assert mcnemar_exact(14, 1) == pytest.approx(0.000977, abs=5e-7)
    assert mcnemar_exact(14, 1) == 32 / 32768
    # b=10, c=4: 2 * (1 + 14 + 91 + 364 + 1001) / 2^14 = 2942 / 16384
    assert mcnemar_exact(10, 4) == pytest.approx(0.1796, abs=5e-5)
    assert mcnemar_exact(10, 4) == 2942 / 16384
    assert mcnemar_exact(4, 10) == mcnemar_exact(10, 4)          # two-sided: symmetric
    assert mcnemar_exact(0, 0) == 1.0                            # no discordant trial: no evidence
    assert mcnemar_exact(6, 0) == 2 / 64                         # 6 against none: 0.031
    assert mcnemar_exact(3, 3) == 1.0                            # the doubled tail passes 1: clipped
    with pytest.raises(ValueError):
        mcnemar_exact(-1, 2)


def test_mcnemar_large_counts_stay_exact():
    # 1000 against 0: 2 / 2^1000, far below float's normal range yet not 0 (an approximation would underflow)
    assert mcnemar_exact(1000, 0) == 2.0 ** -999


def test_wilson_hand_computed():
    z2 = Z95 ** 2
    # 8/10: centre (0.8 + z^2/20) / (1 + z^2/10), half-width z/(1 + z^2/10) * sqrt(0.016 + z^2/400)
    lo, hi = wilson_interval(8, 10)
    assert (lo, hi) == pytest.approx((0.4902, 0.9433), abs=1e-4)
    # 0/10: [0, z^2 / (10 + z^2)]; 10/10: [10 / (10 + z^2), 1]
    assert wilson_interval(0, 10) == pytest.approx((0.0, z2 / (10 + z2)))
    assert wilson_interval(0, 10)[1] == pytest.approx(0.2775, abs=1e-4)
    assert wilson_interval(10, 10) == pytest.approx((10 / (10 + z2), 1.0))
    assert wilson_interval(10, 10)[0] == pytest.approx(0.7225, abs=1e-4)
    assert all(math.isnan(v) for v in wilson_interval(0, 0))
    with pytest.raises(ValueError):
        wilson_interval(11, 10)


def test_paired_comparison_counts_only_trials_both_count():
    a = {"t1": True, "t2": True, "t3": False, "t4": None, "t5": True, "t6": False}
    b = {"t1": False, "t2": True, "t3": False, "t4": True, "t5": False, "t7": True}
    p = paired_comparison(a, b)   # event good (ND-ACC): t1, t5 A only; t2 both; t3 neither; t4, t6, t7 unpaired
    assert (p.n, p.a_better, p.b_better, p.both_good, p.both_bad) == (4, 2, 0, 1, 1)
    assert p.p_value == mcnemar_exact(2, 0) == 0.5
    # collisions: the event is bad, so A (two collisions B avoided) is the worse one
    q = paired_comparison(a, b, event_is_good=False)
    assert (q.a_better, q.b_better, q.both_good, q.both_bad) == (0, 2, 1, 1)


def test_format_p():
    assert format_p(0.0009765625) == "0.00098"
    assert format_p(0.1795654296875) == "0.180"
    assert format_p(0.03125) == "0.031"
    assert format_p(0.0051) == "0.0051"
    assert format_p(1.0) == "1"
