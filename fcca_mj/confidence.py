"""How sure a success rate measured on n episodes is: Wilson's interval, and Newcombe's of a difference.

Used by the tuning loop to choose among candidates by what their evaluation shows beyond chance
(`fcca_mj.design.tune.selection_key`); by the plateau stopping rule to tell a stalled run from a noisy
one (`fcca_mj.rl.callbacks.PlateauRule`), and, in the paired form, by the sim-to-sim gate to tell
whether its episodes can decide a success drop (`fcca_mj.deploy.sim2sim.judge`). Wilson rather than
the normal approximation p +- z sqrt(p(1-p)/n): that one collapses to zero width at p = 0 or 1 and
leaves [0, 1] near them, exactly where the success rates of a good policy sit (Brown, Cai, DasGupta
2001, "Interval estimation for a binomial proportion").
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


def difference_interval(successes1: int, n1: int, successes2: int, n2: int, z: float = Z95) -> tuple[float, float]:
    """(lower, upper) bound of p1 - p2 for two independent samples, from the Wilson bounds of each.

    Newcombe's square-and-add ("hybrid score") interval, method 10 of Newcombe 1998, "Interval estimation
    for the difference between independent proportions: comparison of eleven methods".
    """
    return _square_and_add(successes1, n1, successes2, n2, 0.0, z)


def paired_difference_interval(both: int, first_only: int, second_only: int, neither: int,
                               z: float = Z95) -> tuple[float, float]:
    """(lower, upper) bound of p1 - p2 for paired successes, from the Wilson bounds of p1 and p2.

    The counts are the paired table of n = both + first_only + second_only + neither trials run
    under two conditions: p1 = (both + first_only) / n, p2 = (both + second_only) / n. This is
    Newcombe's square-and-add interval for paired data ("method 10"; Newcombe 1998, "Improved
    confidence intervals for the difference between binomial proportions based on paired data"),
    with his continuity-corrected correlation; (-1, 1) for n = 0.
    """
    a, b, c, d = both, first_only, second_only, neither
    if min(a, b, c, d) < 0:
        raise ValueError(f"paired_difference_interval: counts must be >= 0, got {a, b, c, d}")
    n = a + b + c + d
    margins = (a + b) * (c + d) * (a + c) * (b + d)
    cross = a * d - b * c
    # the corrected correlation of the two outcomes: 0 when it cannot be estimated (a margin is empty)
    corrected = cross - n / 2 if cross > n / 2 else min(cross, 0)
    phi = corrected / math.sqrt(margins) if margins > 0 else 0.0
    return _square_and_add(a + b, n, a + c, n, phi, z)


def _square_and_add(k1: int, n1: int, k2: int, n2: int, phi: float, z: float) -> tuple[float, float]:
    """Newcombe's bounds of p1 - p2 from the Wilson bounds of p1 and p2, their correlation `phi` (0 when
    the samples are independent); (-1, 1) when either sample is empty."""
    if n1 == 0 or n2 == 0:
        return -1.0, 1.0
    p1, p2 = k1 / n1, k2 / n2
    l1, u1 = wilson_interval(k1, n1, z)
    l2, u2 = wilson_interval(k2, n2, z)
    low = (p1 - l1) ** 2 - 2 * phi * (p1 - l1) * (u2 - p2) + (u2 - p2) ** 2
    high = (p2 - l2) ** 2 - 2 * phi * (p2 - l2) * (u1 - p1) + (u1 - p1) ** 2
    diff = p1 - p2
    return max(-1.0, diff - math.sqrt(max(low, 0.0))), min(1.0, diff + math.sqrt(max(high, 0.0)))
