"""The statistics every report, benchmark and Monte Carlo summary shares.

One percentile (linear interpolation between order statistics, numpy's default
and the R-7 / Excel PERCENTILE.INC definition) and the Wilson score bound on a
rate, so the figures of ``patrol report``, ``patrol batch`` and ``patrol bench``
mean the same thing.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np


def percentile(values: Sequence[float] | np.ndarray, q: float) -> float:
    """The q-th percentile (q in [0, 100]) of a non-empty sequence, linearly interpolated."""
    if len(values) == 0:
        raise ValueError("percentile of no values")
    return float(np.percentile(np.asarray(values, dtype=float), q))


def wilson_upper(k: int, n: int, z: float = 1.959963984540054) -> float:
    """Upper bound of the Wilson score interval for k successes in n trials (95 % for z=1.96)."""
    if n == 0:
        return 1.0
    p = k / n
    z2 = z * z
    centre = p + z2 / (2 * n)
    half = z * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n))
    return min(1.0, (centre + half) / (1 + z2 / n))
