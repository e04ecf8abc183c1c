"""Comparing strategies over seeds: means with 95 % intervals, Pareto fronts, visit shares.

Pure (no I/O). ``patrol evaluate`` (patrol.harness.evaluate) is the shell.

- 95 % interval of a mean over K seeds: mean +- t_{0.975, K-1} s / sqrt(K), s the
  sample standard deviation (Student t; 0 half-width for one seed, there is no spread).
- Pareto front: the strategies no other is at least as good as on both axes and
  strictly better on one (lower worst idleness, higher capture).
- Visit shares: the sector visits pooled over seeds against the operator's shares:
  the largest absolute deviation of a share, and Pearson's chi-square statistic
  with its p-value (df = visitable sectors - 1). Visits of one run are not
  independent draws (the paper's rule and the tours make them more regular than a
  multinomial), so the p-value is a guide, the deviation the figure.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

# two-sided 95 % Student t quantiles t_{0.975, df}, df = 1..30
_T975 = (
    12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228,
    2.201, 2.179, 2.160, 2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086,
    2.080, 2.074, 2.069, 2.064, 2.060, 2.056, 2.052, 2.048, 2.045, 2.042,
)  # fmt: skip


def t975(df: int) -> float:
    """Two-sided 95 % Student t quantile (tabled to df 30; 2.0 to df 60, then 1.96)."""
    if df < 1:
        return math.nan
    if df <= 30:
        return _T975[df - 1]
    return 2.0 if df <= 60 else 1.96


def mean_ci(values: Sequence[float | None]) -> tuple[float | None, float | None, int]:
    """(mean, 95 % half-width, n) over the values that are not None."""
    xs = [float(v) for v in values if v is not None]
    n = len(xs)
    if not n:
        return None, None, 0
    m = math.fsum(xs) / n
    if n == 1:
        return m, 0.0, 1
    var = math.fsum((x - m) ** 2 for x in xs) / (n - 1)
    return m, t975(n - 1) * math.sqrt(var / n), n


def pareto_front(points: Mapping[str, tuple[float, float]]) -> list[str]:
    """Names of the non-dominated points (x lower is better, y higher is better), by x."""
    front = []
    for a, (xa, ya) in points.items():
        dominated = any(
            xb <= xa and yb >= ya and (xb < xa or yb > ya)
            for b, (xb, yb) in points.items()
            if b != a
        )
        if not dominated:
            front.append(a)
    return sorted(front, key=lambda k: points[k])


def dominates(
    a: Mapping[str, float | None],
    b: Mapping[str, float | None],
    lower: Sequence[str],
    higher: Sequence[str],
) -> bool:
    """a at least as good as b on every key (lower or higher is better) and better on one."""
    better = False
    for key in lower:
        va, vb = a.get(key), b.get(key)
        if va is None or vb is None or va > vb:
            return False
        better |= va < vb
    for key in higher:
        va, vb = a.get(key), b.get(key)
        if va is None or vb is None or va < vb:
            return False
        better |= va > vb
    return better


def _gamma_q(a: float, x: float) -> float:
    """Regularised upper incomplete gamma Q(a, x) (series / continued fraction)."""
    if x <= 0.0:
        return 1.0
    ln_pre = a * math.log(x) - x - math.lgamma(a)
    if x < a + 1.0:  # series for P
        term = total = 1.0 / a
        ap = a
        for _ in range(1000):
            ap += 1.0
            term *= x / ap
            total += term
            if abs(term) < abs(total) * 1e-15:
                break
        return max(0.0, 1.0 - total * math.exp(ln_pre))
    # Lentz's continued fraction for Q
    tiny = 1e-300
    b = x + 1.0 - a
    c = 1.0 / tiny
    d = 1.0 / b
    h = d
    for i in range(1, 1000):
        an = -i * (i - a)
        b += 2.0
        d = an * d + b
        d = tiny if abs(d) < tiny else d
        c = b + an / c
        c = tiny if abs(c) < tiny else c
        d = 1.0 / d
        delta = d * c
        h *= delta
        if abs(delta - 1.0) < 1e-15:
            break
    return math.exp(ln_pre) * h


def chi2_sf(stat: float, df: int) -> float:
    """P(X >= stat) for X chi-square with df degrees of freedom."""
    return _gamma_q(df / 2.0, stat / 2.0) if df > 0 else math.nan


def share_check(visits: Sequence[int], shares: Sequence[float]) -> dict[str, float | int | None]:
    """Visit shares against the operator's: max |observed - share|, chi-square and p-value."""
    total = sum(visits)
    idx = [i for i, s in enumerate(shares) if s > 0.0]
    if total == 0 or not idx:
        return {
            "visits": total,
            "zero_share_visits": 0,
            "max_share_deviation": None,
            "chi2": None,
            "chi2_p": None,
        }
    observed = [v / total for v in visits]
    dev = max(abs(observed[i] - shares[i]) for i in range(len(shares)))
    stat = math.fsum((visits[i] - total * shares[i]) ** 2 / (total * shares[i]) for i in idx)
    return {
        "visits": total,
        "zero_share_visits": sum(v for v, s in zip(visits, shares, strict=True) if s <= 0.0),
        "max_share_deviation": dev,
        "chi2": stat,
        "chi2_p": chi2_sf(stat, len(idx) - 1),
    }
