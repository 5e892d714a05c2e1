"""The Wilson score interval of a success rate: how sure a rate measured on n episodes is.

Used by the tuning loop to choose among candidates by what their evaluation shows beyond chance
(`fcca_mj.tune.selection_key`). Wilson rather than the normal approximation p +- z sqrt(p(1-p)/n):
that one collapses to zero width at p = 0 or 1 and leaves [0, 1] near them, exactly where the
success rates of a good policy sit (Brown, Cai, DasGupta 2001, "Interval estimation for a binomial
proportion").
"""

from __future__ import annotations

import math

Z95 = 1.959963984540054  # two-sided 95 %: the 0.975 quantile of the standard normal


def wilson_interval(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """(lower, upper) bound of the success probability after `successes` of `n` trials; (0, 1) for n = 0."""
    if n < 0 or not 0 <= successes <= n:
        raise ValueError(f"wilson_interval: need 0 <= successes <= n, got {successes} of {n}")
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    z2 = z * z
    centre = (p + z2 / (2 * n)) / (1 + z2 / n)
    half = z * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / (1 + z2 / n)
    # the exact bounds at 0 and n are 0 and 1; the clamp only removes rounding error
    return max(0.0, centre - half), min(1.0, centre + half)
