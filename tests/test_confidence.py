"""The Wilson score interval and Newcombe's intervals of a difference: published values, edge cases."""

import math

import pytest

from fcca_mj.confidence import difference_interval, wilson_interval


@pytest.mark.parametrize("successes,n,lower,upper", [
    (5, 10, 0.2366, 0.7634),   # Brown, Cai & DasGupta (2001) / Newcombe (1998) tables
    (0, 10, 0.0, 0.2775),
    (10, 10, 0.7225, 1.0),
    (17, 20, 0.6396, 0.9476),
    (85, 100, 0.7672, 0.9069),
])
def test_known_values(successes, n, lower, upper):
    lo, hi = wilson_interval(successes, n)
    assert lo == pytest.approx(lower, abs=5e-5) and hi == pytest.approx(upper, abs=5e-5)


def test_shape():
    assert wilson_interval(0, 0) == (0.0, 1.0)  # no episodes: nothing is known
    lo, hi = wilson_interval(255, 300)
    assert lo < 0.85 < hi and (hi - lo) / 2 == pytest.approx(0.0405, abs=5e-4)
    # more episodes, a narrower interval around the same rate
    assert wilson_interval(85, 100)[0] > wilson_interval(17, 20)[0]
    # for a fixed n the bound grows with the successes: ranking by it ranks by success
    lowers = [wilson_interval(s, 20)[0] for s in range(21)]
    assert lowers == sorted(lowers) and len(set(lowers)) == 21
    # a 90 % confidence interval is narrower than the 95 % one
    assert wilson_interval(17, 20, z=1.6448536)[0] > wilson_interval(17, 20)[0]
    assert all(math.isfinite(x) for x in wilson_interval(1, 1))
    with pytest.raises(ValueError):
        wilson_interval(3, 2)


@pytest.mark.parametrize("k1,n1,k2,n2,lower,upper", [
    (56, 70, 48, 80, 0.0524, 0.3339),  # Newcombe (1998), independent proportions, method 10
    (9, 10, 3, 10, 0.1705, 0.8090),
    (5, 56, 0, 29, -0.0381, 0.1926),
])
def test_difference_interval_known_values(k1, n1, k2, n2, lower, upper):
    lo, hi = difference_interval(k1, n1, k2, n2)
    assert lo == pytest.approx(lower, abs=5e-5) and hi == pytest.approx(upper, abs=5e-5)


def test_difference_interval_shape():
    assert difference_interval(3, 5, 0, 0) == (-1.0, 1.0)  # an empty sample: nothing is known
    lo, hi = difference_interval(30, 40, 20, 40)
    assert difference_interval(20, 40, 30, 40) == pytest.approx((-hi, -lo))  # swapping negates it
    # the same rates on four times the episodes: about half the width
    lo4, hi4 = difference_interval(120, 160, 80, 160)
    assert (hi4 - lo4) / (hi - lo) == pytest.approx(0.5, abs=0.03)


def test_paired_difference_interval():
    from fcca_mj.confidence import paired_difference_interval as paired

    # no discordant pair: the interval is what n episodes cannot exclude, +- (1 - Wilson lower bound of n/n)
    for n in (10, 50, 100):
        lo, hi = paired(n, 0, 0, 0)
        assert -lo == pytest.approx(1 - wilson_interval(n, n)[0]) and hi == pytest.approx(-lo)
    assert paired(0, 0, 0, 0) == (-1.0, 1.0)
    # swapping the two conditions negates the interval; the estimate lies inside it
    lo, hi = paired(40, 7, 2, 1)
    assert paired(40, 2, 7, 1) == pytest.approx((-hi, -lo))
    assert lo < (7 - 2) / 50 < hi and -1 <= lo and hi <= 1
    # positively correlated outcomes (the same hard episodes fail in both) narrow the interval below the
    # unpaired square-and-add one built from the same Wilson bounds
    unpaired = difference_interval(45, 50, 43, 50)
    lo, hi = paired(42, 3, 1, 4)
    assert unpaired[0] < lo and hi < unpaired[1]
    with pytest.raises(ValueError, match="counts"):
        paired(-1, 0, 0, 0)
