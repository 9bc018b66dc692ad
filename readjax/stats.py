"""Paired tests and intervals for the tables: is a method's SR, NQ or ES different from a
reference method's on the same seeds?

Every method runs on the same seeds, so the unit is the seed: a method's episode and the
reference's episode of one seed are one pair (`pair`; episodes are matched on their seed, and two
methods whose seeds differ are not tested at all, `Unpaired`). A pooled claim over levels pairs
(level, seed) with (level, seed).

- SR: the exact McNemar test: the two-sided binomial test of the discordant pairs (seeds where
  exactly one of the two succeeds) against 1/2 (`scipy.stats.binomtest`); p = 1 without
  discordant pairs. The SR difference's 95% interval is Newcombe's for paired rates (his method
  10: the two rates' Wilson intervals combined with the pairs' phi correlation).
- NQ, ES: the Wilcoxon signed-rank test of the paired differences (`scipy.stats.wilcoxon`,
  two-sided, zero differences dropped, scipy's method="auto": the exact null distribution without
  ties or zeros up to 50 pairs, the exact enumeration of the sign patterns with ties or zeros up
  to 13 pairs (numpy's here, `signed_rank_enumerated`: the p of scipy's permutation test, faster),
  else the normal approximation with the ties' variance correction and no continuity
  correction); p = 1 when every difference is 0, no test (None) with fewer than 2 pairs.
- A family of tests (a table's): Holm's step-down adjusted p-values (`holm`).

`fisher_p` is Fisher's exact test for two independent samples, for counts that have no pairing
(the tables do not use it).

Host-side numpy / scipy, no jax.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Hashable, Optional, Sequence

import numpy as np
from scipy import stats as scipy_stats

Z95 = 1.959963984540054      # the standard normal's 97.5% quantile
ALPHA = 0.05                  # the level at which tables mark a difference (on Holm-adjusted p)
METRICS = ("SR", "NQ", "ES")
TESTS = {"SR": "mcnemar_exact", "NQ": "wilcoxon_signed_rank", "ES": "wilcoxon_signed_rank"}
ENUMERATED_PAIRS = 13         # scipy's: ties or zeros among this many pairs at most are enumerated exactly


class Unpaired(ValueError):
    """Two methods' episodes cannot be paired: their seeds differ (or one repeats a seed)."""


def fisher_p(successes_a: int, n_a: int, successes_b: int, n_b: int) -> Optional[float]:
    """Fisher's exact two-sided p of the success rates a vs b of two independent samples; None when
    a group is empty."""
    if n_a <= 0 or n_b <= 0:
        return None
    table = [[successes_a, n_a - successes_a], [successes_b, n_b - successes_b]]
    return float(scipy_stats.fisher_exact(table, alternative="two-sided").pvalue)


def mcnemar_p(a: Sequence[float], b: Sequence[float]) -> Optional[float]:
    """The exact McNemar two-sided p of paired successes a[i] vs b[i] (0/1): the binomial test of
    the pairs where a alone succeeds among the discordant ones; 1 without discordant pairs, None
    without pairs."""
    a, b = np.asarray(a, bool), np.asarray(b, bool)
    if a.size == 0:
        return None
    only_a, only_b = int(np.sum(a & ~b)), int(np.sum(~a & b))
    if only_a + only_b == 0:
        return 1.0
    return float(scipy_stats.binomtest(only_a, only_a + only_b, 0.5, alternative="two-sided").pvalue)


def wilcoxon_p(a: Sequence[float], b: Sequence[float]) -> Optional[float]:
    """The Wilcoxon signed-rank two-sided p of the paired differences a[i] - b[i] (zeros dropped);
    1 when every difference is 0, None with fewer than 2 pairs. scipy's method="auto": with ties
    or zeros among up to ENUMERATED_PAIRS pairs, the enumeration of every sign pattern
    (`signed_rank_enumerated`, which scipy runs as a permutation test, ~0.2 s a call; the same p),
    else `scipy.stats.wilcoxon`."""
    d = np.asarray(a, np.float64) - np.asarray(b, np.float64)
    if d.size < 2:
        return None
    nonzero = d[d != 0]
    if nonzero.size == 0:
        return 1.0
    ties = np.unique(np.abs(nonzero)).size < nonzero.size
    if (ties or nonzero.size < d.size) and d.size <= ENUMERATED_PAIRS:
        return signed_rank_enumerated(nonzero)
    return float(scipy_stats.wilcoxon(d, zero_method="wilcox", alternative="two-sided").pvalue)


def signed_rank_enumerated(d: np.ndarray) -> float:
    """The two-sided p of the signed-rank statistic of non-zero differences `d` (average ranks
    for ties) over all 2^n sign patterns: 2 min(P(T+ >= t), P(T+ <= t)), capped at 1."""
    r = scipy_stats.rankdata(np.abs(d))
    t = r[d > 0].sum()
    signs = (np.arange(2 ** d.size)[:, None] >> np.arange(d.size)) & 1
    totals = signs @ r
    tail = min(np.mean(totals >= t - 1e-9), np.mean(totals <= t + 1e-9))
    return float(min(1.0, 2 * tail))


def holm(ps: Sequence[Optional[float]]) -> list[Optional[float]]:
    """Holm's step-down adjusted p-values of a family, in the given order: the i-th smallest of the
    m tests times (m - i + 1), made monotone and capped at 1; a None (no test) stays None and is
    not counted in m."""
    tested = sorted((p, i) for i, p in enumerate(ps) if p is not None)
    m, out, running = len(tested), [None] * len(ps), 0.0
    for rank, (p, i) in enumerate(tested):
        running = max(running, min(1.0, (m - rank) * p))
        out[i] = running
    return out


def wilson(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """The Wilson score interval of a success rate."""
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return max(0.0, centre - half), min(1.0, centre + half)


def paired_sr_ci(both: int, only_a: int, only_b: int, neither: int,
                 z: float = Z95) -> Optional[tuple[float, float]]:
    """Newcombe's 95% interval (paired data, his method 10) of rate_a - rate_b from the pairs'
    2 x 2 counts: each rate's Wilson interval, combined with the continuity-corrected phi of the
    pairs; None without pairs."""
    n = both + only_a + only_b + neither
    if n <= 0:
        return None
    pa, pb = (both + only_a) / n, (both + only_b) / n
    la, ua = wilson(both + only_a, n, z)
    lb, ub = wilson(both + only_b, n, z)
    margins = (both + only_a) * (only_b + neither) * (both + only_b) * (only_a + neither)
    cross = both * neither - only_a * only_b
    excess = cross - n / 2 if cross > n / 2 else (cross if cross < 0 else 0.0)
    phi = excess / math.sqrt(margins) if margins > 0 else 0.0
    d = pa - pb
    low = d - math.sqrt(max(0.0, (pa - la) ** 2 - 2 * phi * (pa - la) * (ub - pb) + (ub - pb) ** 2))
    high = d + math.sqrt(max(0.0, (ua - pa) ** 2 - 2 * phi * (ua - pa) * (pb - lb) + (pb - lb) ** 2))
    return max(-1.0, low), min(1.0, high)


@dataclasses.dataclass(frozen=True)
class Pairs:
    """Two methods' per-episode values matched on their keys (seeds, or (level, seed) pooled):
    a[m][i] and b[m][i] are the same key's, per metric."""
    keys: tuple[Hashable, ...]
    a: dict[str, np.ndarray]
    b: dict[str, np.ndarray]


def _by_key(outcomes: dict[str, list], who: str) -> dict[Hashable, int]:
    keys = outcomes.get("seed")
    if keys is None:
        raise Unpaired(f"{who} has no seeds to pair on")
    index = {k: i for i, k in enumerate(keys)}
    if len(index) != len(keys):
        raise Unpaired(f"{who} repeats a seed")
    return index


def pair(outcomes: dict[str, list], reference: dict[str, list]) -> Pairs:
    """`outcomes` and `reference` ({"seed": keys, "SR": 0/1, "NQ": [...], "ES": [...]}, one entry per
    episode) matched on their keys; Unpaired unless both have the same set of keys."""
    ia, ib = _by_key(outcomes, "the method"), _by_key(reference, "the reference")
    if set(ia) != set(ib):
        only_a, only_b = sorted(map(str, set(ia) - set(ib))), sorted(map(str, set(ib) - set(ia)))
        raise Unpaired(f"the seeds differ (only the method: {', '.join(only_a) or '-'}; "
                       f"only the reference: {', '.join(only_b) or '-'})")
    keys = tuple(outcomes["seed"])
    return Pairs(keys, _take(outcomes, ia, keys), _take(reference, ib, keys))


def _take(outcomes: dict[str, list], index: dict[Hashable, int], keys: tuple) -> dict[str, np.ndarray]:
    return {m: np.asarray([outcomes[m][index[k]] for k in keys], np.float64) for m in METRICS if m in outcomes}


@dataclasses.dataclass(frozen=True)
class Comparison:
    """A method's episodes against a reference's on the same seeds: the paired pairs' count, the raw
    p per metric (None: no test), the Holm-adjusted p within its family (set by the table: empty
    when the comparison is in none), the SR difference and its paired 95% interval; `unpaired` says
    why there is no test when the seeds differ."""
    reference: str
    pairs: int
    p: dict[str, Optional[float]]
    sr_difference: Optional[float]
    sr_ci: Optional[tuple[float, float]]
    unpaired: str = ""
    p_adjusted: dict[str, Optional[float]] = dataclasses.field(default_factory=dict)

    def differs(self, metric: str, level: float = ALPHA) -> bool:
        """Does the Holm-adjusted p of `metric` fall below `level`?"""
        p = self.p_adjusted.get(metric)
        return p is not None and p < level


def compare(outcomes: dict[str, list], reference: dict[str, list], name: str) -> Comparison:
    """The paired tests of `outcomes` against `reference` (per-episode values {"seed": [...],
    "SR": 0/1 successes, "NQ": [...], "ES": [...]}); no test when their seeds differ."""
    try:
        pairs = pair(outcomes, reference)
    except Unpaired as e:
        return Comparison(name, 0, {m: None for m in METRICS}, None, None, unpaired=str(e))
    sa, sb = pairs.a["SR"].astype(bool), pairs.b["SR"].astype(bool)
    p = {"SR": mcnemar_p(sa, sb)}
    for m in ("NQ", "ES"):
        p[m] = wilcoxon_p(pairs.a[m], pairs.b[m])
    counts = [int(np.sum(sa & sb)), int(np.sum(sa & ~sb)), int(np.sum(~sa & sb)), int(np.sum(~sa & ~sb))]
    diff = float(sa.mean() - sb.mean()) if sa.size else None
    return Comparison(name, len(pairs.keys), p, diff, paired_sr_ci(*counts))


def se_of_mean_of_means(ses: Sequence[Optional[float]]) -> float:
    """The standard error of the average of L independent means with standard errors `ses`:
    sqrt(sum se_i^2) / L."""
    ses = [s or 0.0 for s in ses]
    return math.sqrt(sum(s * s for s in ses)) / len(ses)


def bootstrap_mean_ci(xs: Sequence[float], resamples: int = 2000, level: float = 0.95,
                      seed: int = 0) -> Optional[tuple[float, float]]:
    """The percentile bootstrap interval of the mean of `xs` (`resamples` draws of len(xs) values
    with replacement, numpy's generator seeded by `seed`: the same xs give the same interval);
    None without values."""
    x = np.asarray(xs, np.float64)
    if x.size == 0:
        return None
    means = np.random.default_rng(seed).choice(x, size=(resamples, x.size), replace=True).mean(axis=1)
    low, high = np.quantile(means, [(1 - level) / 2, (1 + level) / 2])
    return float(low), float(high)
