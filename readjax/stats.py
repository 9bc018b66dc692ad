"""Two-sample tests and intervals for the tables: is a method's SR, NQ or ES different from a
reference method's over the same seeds?

- SR: Fisher's exact test on the 2 x 2 table of successes and failures (`scipy.stats.fisher_exact`,
  two-sided), and a 95% interval of the difference of the two success rates by Newcombe's hybrid
  score method (his method 10: Wilson score intervals of each rate combined; sensible at 10 seeds,
  where the Wald interval is degenerate at SR 0 or 1).
- NQ, ES: Welch's t-test on the per-episode values (`scipy.stats.ttest_ind(equal_var=False)`,
  two-sided). Two samples without spread (every value equal in each) give p = 1 when their means
  are equal and p = 0 when they differ; a sample of fewer than two values gives no test (None).

Host-side numpy / scipy, no jax.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from typing import Optional, Sequence

import numpy as np
from scipy import stats as scipy_stats

Z95 = 1.959963984540054      # the standard normal's 97.5% quantile
ALPHA = 0.05                  # the level at which tables mark a difference


def fisher_p(successes_a: int, n_a: int, successes_b: int, n_b: int) -> Optional[float]:
    """Fisher's exact two-sided p of the success rates a vs b; None when a group is empty."""
    if n_a <= 0 or n_b <= 0:
        return None
    table = [[successes_a, n_a - successes_a], [successes_b, n_b - successes_b]]
    return float(scipy_stats.fisher_exact(table, alternative="two-sided").pvalue)


def welch_p(a: Sequence[float], b: Sequence[float]) -> Optional[float]:
    """Welch's t-test two-sided p of the means of a vs b; None with fewer than 2 values in either."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    if a.size < 2 or b.size < 2:
        return None
    if a.var() == 0 and b.var() == 0:          # t is 0/0 or x/0: the means either agree or differ
        return 1.0 if a.mean() == b.mean() else 0.0
    with warnings.catch_warnings():            # scipy warns of precision when one sample is constant
        warnings.simplefilter("ignore", RuntimeWarning)
        return float(scipy_stats.ttest_ind(a, b, equal_var=False).pvalue)


def wilson(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """The Wilson score interval of a success rate."""
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return max(0.0, centre - half), min(1.0, centre + half)


def sr_difference_ci(successes_a: int, n_a: int, successes_b: int, n_b: int,
                     z: float = Z95) -> Optional[tuple[float, float]]:
    """Newcombe's hybrid score 95% interval of rate_a - rate_b; None when a group is empty."""
    if n_a <= 0 or n_b <= 0:
        return None
    pa, pb = successes_a / n_a, successes_b / n_b
    la, ua = wilson(successes_a, n_a, z)
    lb, ub = wilson(successes_b, n_b, z)
    d = pa - pb
    low = d - math.sqrt((pa - la) ** 2 + (ub - pb) ** 2)
    high = d + math.sqrt((ua - pa) ** 2 + (pb - lb) ** 2)
    return low, high


@dataclasses.dataclass(frozen=True)
class Comparison:
    """A method's episodes against a reference's: p per metric (None: no test), the SR difference
    and its 95% interval."""
    reference: str
    p: dict[str, Optional[float]]
    sr_difference: Optional[float]
    sr_ci: Optional[tuple[float, float]]

    def differs(self, metric: str, level: float = ALPHA) -> bool:
        p = self.p.get(metric)
        return p is not None and p < level


def compare(outcomes: dict[str, list[float]], reference: dict[str, list[float]], name: str) -> Comparison:
    """`outcomes` and `reference`: per-episode values {"SR": 0/1 successes, "NQ": [...], "ES": [...]}."""
    sa, sb = outcomes.get("SR", []), reference.get("SR", [])
    ka, kb = int(round(sum(sa))), int(round(sum(sb)))
    p = {"SR": fisher_p(ka, len(sa), kb, len(sb))}
    for m in ("NQ", "ES"):
        p[m] = welch_p(outcomes.get(m, []), reference.get(m, []))
    diff = (ka / len(sa) - kb / len(sb)) if sa and sb else None
    return Comparison(name, p, diff, sr_difference_ci(ka, len(sa), kb, len(sb)))


def se_of_mean_of_means(ses: Sequence[Optional[float]]) -> float:
    """The standard error of the average of L independent means with standard errors `ses`:
    sqrt(sum se_i^2) / L."""
    ses = [s or 0.0 for s in ses]
    return math.sqrt(sum(s * s for s in ses)) / len(ses)
