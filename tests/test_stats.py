"""readjax.stats' paired tests against hand computation: the exact McNemar test, the Wilcoxon
signed-rank test (exact, with ties by enumeration of the sign flips, and the normal approximation),
Holm's step-down adjustment, Newcombe's paired interval, the pairing of episodes by seed, and
the bootstrap interval of a mean."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from scipy.stats import binomtest, norm, rankdata, wilcoxon

from readjax import stats


def test_mcnemar_is_the_binomial_test_of_the_discordant_pairs():
    assert stats.mcnemar_p([1] * 10, [0] * 10) == pytest.approx(2 / 2 ** 10, rel=1e-12)
    # 7 seeds where only a succeeds, 2 where only b does: 2 * P(X <= 2), X ~ Bin(9, 1/2)
    a = [1] * 7 + [0] * 2 + [1] * 5 + [0] * 6
    b = [0] * 7 + [1] * 2 + [1] * 5 + [0] * 6
    assert stats.mcnemar_p(a, b) == pytest.approx(2 * (1 + 9 + 36) / 2 ** 9, rel=1e-12)
    # the concordant pairs (5 both, 6 neither) do not change it
    assert stats.mcnemar_p(a[:9], b[:9]) == stats.mcnemar_p(a, b)
    for only_a, only_b in ((3, 0), (4, 1), (6, 6), (12, 3)):
        x, y = [1] * only_a + [0] * only_b, [0] * only_a + [1] * only_b
        assert stats.mcnemar_p(x, y) == pytest.approx(binomtest(only_a, only_a + only_b, 0.5).pvalue, rel=1e-12)
    assert stats.mcnemar_p([1, 0, 1], [1, 0, 1]) == 1.0          # no discordant pair
    assert stats.mcnemar_p([], []) is None


def test_mcnemar_is_not_fishers_test():
    """8 of 10 against 4 of 10 where a succeeds on every seed b does: 4 discordant pairs, all one
    way (2 / 2^4), where Fisher's independent-samples test gives another p."""
    a, b = [1] * 8 + [0] * 2, [1] * 4 + [0] * 6
    assert stats.mcnemar_p(a, b) == pytest.approx(0.125, rel=1e-12)
    assert stats.fisher_p(8, 10, 4, 10) == pytest.approx(0.16980, rel=1e-4)


def _signed_rank_by_enumeration(d) -> float:
    """Two-sided p of the signed-rank statistic by every sign flip of the non-zero |d| (average
    ranks for ties): 2 min(P(T+ >= t), P(T+ <= t)), capped at 1."""
    d = np.asarray([x for x in d if x != 0], np.float64)
    r = rankdata(np.abs(d))
    t = r[d > 0].sum()
    totals = [sum(ri for ri, s in zip(r, signs) if s) for signs in itertools.product((0, 1), repeat=d.size)]
    ge = np.mean([x >= t - 1e-9 for x in totals])
    le = np.mean([x <= t + 1e-9 for x in totals])
    return min(1.0, 2 * min(ge, le))


def test_wilcoxon_exact_and_with_ties_against_hand_computation():
    assert stats.wilcoxon_p([1, 2, 3, 4, 5, 6], [0] * 6) == pytest.approx(2 / 2 ** 6, rel=1e-12)
    # T- = 1: the sign patterns with T- <= 1 are 2 of 32
    assert stats.wilcoxon_p([-1, 2, 3, 4, 5], [0] * 5) == pytest.approx(2 * 2 / 32, rel=1e-12)
    nq_a = [20, 23, 18, 30, 25, 22, 19, 24, 27, 21]      # ties and a zero difference
    nq_b = [18, 20, 18, 26, 22, 23, 17, 20, 22, 19]
    d = np.subtract(nq_a, nq_b)
    assert stats.wilcoxon_p(nq_a, nq_b) == pytest.approx(_signed_rank_by_enumeration(d), rel=1e-9)
    for seed in range(4):                                       # the same p as scipy's permutation test
        rng = np.random.default_rng(seed)
        x, y = rng.integers(10, 16, 10), rng.integers(10, 16, 10)
        if np.any(x != y):
            assert stats.wilcoxon_p(x, y) == pytest.approx(wilcoxon(x - y).pvalue, rel=1e-9)
    assert stats.wilcoxon_p([5, 5, 5], [5, 5, 5]) == 1.0       # every difference 0
    assert stats.wilcoxon_p([1.0], [2.0]) is None              # one pair


def test_wilcoxon_of_many_pairs_is_the_normal_approximation():
    """60 distinct differences (a pooled row): scipy's z, without a continuity correction."""
    rng = np.random.default_rng(0)
    d = rng.permutation(np.arange(1, 61)) * np.where(rng.random(60) < 0.7, 1, -1)
    n = d.size
    t = rankdata(np.abs(d))[d > 0].sum()
    mean, sd = n * (n + 1) / 4, math.sqrt(n * (n + 1) * (2 * n + 1) / 24)
    z = (t - mean) / sd
    assert stats.wilcoxon_p(d, np.zeros(n)) == pytest.approx(2 * norm.sf(abs(z)), rel=1e-9)


def test_holm_steps_down_and_stays_monotone():
    assert stats.holm([0.01, 0.04, 0.03, 0.005]) == pytest.approx([0.03, 0.06, 0.06, 0.02])
    # the second smallest alone would be 2 x 0.011 = 0.022: monotone, it takes the first's 0.03
    assert stats.holm([0.011, 0.01, 0.5]) == pytest.approx([0.03, 0.03, 0.5])
    assert stats.holm([0.6, 0.7]) == [1.0, 1.0]
    adjusted = stats.holm([0.02, None, 0.04])                  # None: no test, not counted
    assert adjusted[1] is None and adjusted[0] == pytest.approx(0.04) and adjusted[2] == pytest.approx(0.04)
    assert stats.holm([]) == []


def test_paired_interval_matches_the_published_example():
    # Fagerland, Lydersen & Laake, Statistical Analysis of Contingency Tables (2017), Chapter 8:
    # complete response before and after consolidation therapy (Cavo et al., 2012), the 2 x 2
    # table (59, 6; 16, 80): Newcombe's square-and-add interval -0.0621 (-0.1186 to -0.0046)
    lo, hi = stats.paired_sr_ci(59, 6, 16, 80)
    assert (round(lo, 4), round(hi, 4)) == (-0.1186, -0.0046)
    lo, hi = stats.paired_sr_ci(5, 0, 0, 5)                    # identical outcomes
    assert lo < 0 < hi
    assert stats.paired_sr_ci(0, 0, 0, 0) is None


def _outcomes(seeds, success, nq, es):
    return {"seed": list(seeds), "SR": [float(s) for s in success], "NQ": list(nq), "ES": list(es)}


def test_episodes_are_paired_by_seed_not_by_position():
    """The same episodes listed in another order are the same (p = 1, no discordant pair); by
    position they would differ on every seed."""
    a = _outcomes([0, 1, 2, 3], [1, 1, 0, 0], [10, 20, 11, 21], [5, 9, 6, 8])
    b = _outcomes([2, 3, 0, 1], [0, 0, 1, 1], [11, 21, 10, 20], [6, 8, 5, 9])
    c = stats.compare(a, b, "B")
    assert c.pairs == 4 and c.p == {"SR": 1.0, "NQ": 1.0, "ES": 1.0} and c.sr_difference == 0.0
    assert all(x != y for x, y in zip(a["SR"], b["SR"])) and all(x != y for x, y in zip(a["NQ"], b["NQ"]))
    pairs = stats.pair(a, b)
    assert pairs.keys == (0, 1, 2, 3) and list(pairs.b["NQ"]) == [10, 20, 11, 21]


def test_methods_with_different_seeds_get_no_test():
    a = _outcomes([0, 1, 2], [1, 1, 1], [1, 2, 3], [1, 1, 1])
    b = _outcomes([0, 1, 5], [0, 0, 0], [4, 5, 6], [2, 2, 2])
    c = stats.compare(a, b, "B")
    assert c.pairs == 0 and c.p == {"SR": None, "NQ": None, "ES": None} and c.sr_ci is None
    assert "seeds differ" in c.unpaired and "2" in c.unpaired and "5" in c.unpaired
    assert not c.differs("SR")
    with pytest.raises(stats.Unpaired, match="repeats a seed"):
        stats.pair(_outcomes([0, 0], [1, 1], [1, 1], [1, 1]), _outcomes([0, 1], [1, 1], [1, 1], [1, 1]))


def test_pooled_levels_pair_level_and_seed():
    """Pooled over two levels, the keys are (level, seed): seed 0 of one level is not seed 0 of the
    other."""
    a = _outcomes([("x", 0), ("x", 1), ("y", 0), ("y", 1)], [1, 1, 1, 1], [1, 2, 3, 4], [1, 1, 1, 1])
    b = _outcomes([("y", 0), ("y", 1), ("x", 0), ("x", 1)], [0, 0, 0, 0], [3, 4, 1, 2], [1, 1, 1, 1])
    c = stats.compare(a, b, "B")
    assert c.pairs == 4 and c.p["SR"] == pytest.approx(2 / 2 ** 4) and c.p["NQ"] == 1.0


def test_star_follows_the_adjusted_p():
    c = stats.Comparison("B", 10, {"SR": 0.01}, 0.5, (0.1, 0.8))
    assert not c.differs("SR")                                  # not in a family: no adjusted p
    assert stats.Comparison("B", 10, {"SR": 0.01}, 0.5, None, p_adjusted={"SR": 0.04}).differs("SR")
    assert not stats.Comparison("B", 10, {"SR": 0.01}, 0.5, None, p_adjusted={"SR": 0.06}).differs("SR")


def test_bootstrap_interval_of_the_mean_is_seeded_and_brackets_it():
    """The percentile bootstrap of a mean: the same values give the same interval, it holds the
    sample mean, a constant sample's is that constant, and more values make it narrower."""
    xs = [10, 12, 14, 16, 18, 20]
    low, high = stats.bootstrap_mean_ci(xs)
    assert stats.bootstrap_mean_ci(xs) == (low, high)
    assert 10 <= low < 15 < high <= 20
    assert stats.bootstrap_mean_ci([7, 7, 7]) == (7.0, 7.0)
    wide, narrow = stats.bootstrap_mean_ci(xs), stats.bootstrap_mean_ci(xs * 10)
    assert narrow[1] - narrow[0] < wide[1] - wide[0]
    assert stats.bootstrap_mean_ci([]) is None
