"""Statistics of trial counts: Wilson intervals for rates and the exact McNemar test for paired methods.

Pure Python (``math.comb`` and integer arithmetic), so the p-values are exact
and the report needs no SciPy. A trial outcome is a bool (the event happened)
or None (the trial does not count for that method: an error, or a grasp that
was not executed).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Hashable, Iterable, Mapping

#: the two-sided 95 % normal quantile
Z95 = 1.959963984540054


def median(values: Iterable[float]) -> float:
    """The median of ``values``: the middle one, or the mean of the two middle ones; nan when there is none."""
    v = sorted(values)
    if not v:
        return math.nan
    mid = len(v) // 2
    return v[mid] if len(v) % 2 else 0.5 * (v[mid - 1] + v[mid])


def wilson_interval(k: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of the rate ``k / n`` (default 95 %); ``(nan, nan)`` when ``n`` is 0.

    Unlike the normal approximation it stays inside [0, 1] and is not empty
    at 0/n or n/n, which small trial counts hit often.
    """
    if n < 0 or not 0 <= k <= n:
        raise ValueError(f"need 0 <= k <= n, got k={k}, n={n}")
    if n == 0:
        return math.nan, math.nan
    p = k / n
    z2 = z * z
    centre = (p + z2 / (2 * n)) / (1 + z2 / n)
    half = z / (1 + z2 / n) * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n))
    # at k = 0 (k = n) the bound is exactly 0 (1); rounding must not move it off
    return (0.0 if k == 0 else max(0.0, centre - half)), (1.0 if k == n else min(1.0, centre + half))


def mcnemar_exact(b: int, c: int) -> float:
    """Exact two-sided McNemar p-value from the discordant counts ``b`` and ``c``.

    Under the null each discordant trial goes either way with probability
    1/2, so min(b, c) is binomial(b + c, 1/2) in the lower tail:
    ``p = min(1, 2 * sum_{i <= min(b, c)} C(b + c, i) / 2^(b + c))``; 1 without
    discordant trials.
    """
    if b < 0 or c < 0:
        raise ValueError(f"discordant counts must be >= 0, got b={b}, c={c}")
    n = b + c
    if n == 0:
        return 1.0
    tail = sum(math.comb(n, i) for i in range(min(b, c) + 1))
    # integer numerator and denominator: exact up to the one final rounding
    return min(1.0, (2 * tail) / (1 << n))


@dataclass(frozen=True)
class Paired:
    """Two methods on the trials where both count: who was better where they differ, and the test."""

    n: int            # trials where both count
    a_better: int     # trials where only A did well
    b_better: int     # trials where only B did well
    both_good: int
    both_bad: int
    p_value: float    # exact two-sided McNemar

    def to_dict(self) -> dict:
        return {"n": self.n, "a_better": self.a_better, "b_better": self.b_better, "both_good": self.both_good,
                "both_bad": self.both_bad, "p_value": self.p_value}


def paired_comparison(a: Mapping[Hashable, bool | None], b: Mapping[Hashable, bool | None], *,
                      event_is_good: bool = True) -> Paired:
    """Pair two methods' outcomes on the trial keys both hold with a non-None outcome.

    ``a`` and ``b`` map a trial key to whether the event happened (ND-ACC:
    the grasp was on the other object; CH-Rate: a collision). With
    ``event_is_good=False`` (collisions) doing well means the event did not
    happen.
    """
    counts = {(True, True): 0, (True, False): 0, (False, True): 0, (False, False): 0}
    for key, va in a.items():
        vb = b.get(key)
        if va is None or vb is None:
            continue
        counts[(bool(va) == event_is_good, bool(vb) == event_is_good)] += 1
    a_better, b_better = counts[(True, False)], counts[(False, True)]
    return Paired(n=sum(counts.values()), a_better=a_better, b_better=b_better, both_good=counts[(True, True)],
                  both_bad=counts[(False, False)], p_value=mcnemar_exact(a_better, b_better))


def format_p(p: float) -> str:
    """A p-value for a table: 3 decimals, 4 below 0.01, two significant digits below 0.001."""
    if math.isnan(p):
        return "-"
    if p >= 0.9995:
        return "1"
    if p < 0.001:
        return f"{p:.2g}"
    return f"{p:.3f}" if p >= 0.01 else f"{p:.4f}"
