"""Statistics for verdicts over seeds: intervals that cover, paired differences, rliable's
aggregates.

**The std.** Every reported std and the stability-adjusted score ``mean - kappa * std``
(Eq. 3, :mod:`metapg_gp.scoring.fitness`) use the population std, ``ddof = 0``
(:data:`STD_DDOF`): it is the default of numpy and JAX, with which the paper's scores were most
likely computed, so our adjusted scores compare with its tables; it is also what every run store
holds, so evolution and tables never disagree. With n seeds it is sqrt((n-1)/n) of the sample
std (0.82 at n = 3, 0.95 at n = 10): the adjusted score is a point value, stated with its n.

**Intervals.** A mean over n seeds gets Student's t-interval ``mean +- t_{n-1} s / sqrt(n)``
(``s`` the sample std, ``ddof = 1``, as the t-interval is defined). For normal seed scores it
covers the true mean at its nominal rate at every n (tested by simulation), unlike the
percentile bootstrap of few seeds, whose interval of a mean is at most [min, max] of the seeds
and covered ~52 % at n = 3. At n = 3 the t quantile is 4.30, so intervals are wide: that width is
the honest statement of what three seeds can show.

**Comparisons.** Two rows trained on the same seeds are compared seed by seed: the same seed
means the same env seeds (initial states, evaluation episodes) and the same network
initialization streams, so ``d_s = x_s - y_s`` removes what the seed does to both. The mean of
``d`` gets a t-interval with ``n - 1`` degrees of freedom, and :func:`verdict` reads it: *holds*
when it lies above 0, *reversed* below 0, else *unresolved at n = N*.

**rliable's aggregates** (Agarwal et al., "Deep RL at the edge of the statistical precipice",
NeurIPS 2021), computed here with numpy/scipy by their definitions: the interquartile mean
(the mean of the middle 50 % of the scores, ``scipy.stats.trim_mean(x, 0.25)``) and the
probability of improvement P(X > Y) (Mann-Whitney's U / (n m), ties counted one half).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy import stats as sps

STD_DDOF = 0
LEVEL = 0.95


@dataclass(frozen=True)
class Interval:
    """A point estimate with its two-sided interval over ``n`` seeds (NaN ends for n < 2)."""

    value: float
    low: float
    high: float
    n: int

    def excludes_zero(self) -> bool:
        return self.low > 0.0 or self.high < 0.0

    def negated(self) -> Interval:
        """The interval of ``-value`` (a difference read the other way round)."""
        return Interval(-self.value, -self.high, -self.low, self.n)


def _array(x: Sequence[float] | np.ndarray) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64).reshape(-1)
    if a.size == 0:
        raise ValueError("no values")
    return a


@functools.lru_cache(maxsize=256)
def t_quantile(df: int, level: float = LEVEL) -> float:
    """The two-sided ``level`` quantile of Student's t with ``df`` degrees of freedom (4.30 for
    df = 2 at 95 %)."""
    return float(sps.t.ppf(0.5 + level / 2, df))


def mean_interval(x: Sequence[float] | np.ndarray, level: float = LEVEL) -> Interval:
    """Student's t-interval of the mean of ``x`` (one value per seed)."""
    a = _array(x)
    n, m = a.size, float(a.mean())
    if n < 2:
        return Interval(m, math.nan, math.nan, n)
    half = t_quantile(n - 1, level) * float(a.std(ddof=1)) / math.sqrt(n)
    return Interval(m, m - half, m + half, n)


def paired_difference(x: Sequence[float] | np.ndarray, y: Sequence[float] | np.ndarray,
                      level: float = LEVEL) -> Interval:
    """The seed-paired difference ``mean(x_s - y_s)`` with its t-interval.

    Raises:
        ValueError: ``x`` and ``y`` have different lengths (not paired by seed).
    """
    a, b = _array(x), _array(y)
    if a.shape != b.shape:
        raise ValueError(f"paired scores need one value per seed on both sides, got "
                         f"{a.size} and {b.size}")
    return mean_interval(a - b, level)


def _format_end(x: float, signed: bool) -> str:
    """Three decimals, more for a nonzero value that would round to 0 (so an interval's end
    on one side of 0 never prints as 0)."""
    digits = 3 if x == 0 or abs(x) >= 0.0005 else -math.floor(math.log10(abs(x)))
    return f"{x:{'+' if signed else ''}.{digits}f}"


def format_interval(iv: Interval, signed: bool = False) -> str:
    """``value [low, high]`` with three decimals (signed: a difference), the value alone when
    the ends are not finite (n < 2)."""
    value = f"{iv.value:{'+' if signed else ''}.3f}"
    if not (math.isfinite(iv.low) and math.isfinite(iv.high)):
        return value
    return f"{value} [{_format_end(iv.low, signed)}, {_format_end(iv.high, signed)}]"


def verdict(diff: Interval) -> str:
    """``holds`` (interval above 0), ``reversed`` (below 0) or ``unresolved at n = N``."""
    if diff.low > 0.0:
        return "holds"
    if diff.high < 0.0:
        return "reversed"
    return f"unresolved at n = {diff.n}"


def std(x: Sequence[float] | np.ndarray) -> float:
    """The reported spread over seeds (:data:`STD_DDOF`)."""
    return float(_array(x).std(ddof=STD_DDOF))


def iqm(x: Sequence[float] | np.ndarray) -> float:
    """rliable's interquartile mean: the mean of the middle 50 % of the values."""
    return float(sps.trim_mean(_array(x), 0.25))


def probability_of_improvement(x: Sequence[float] | np.ndarray,
                               y: Sequence[float] | np.ndarray) -> float:
    """rliable's P(X > Y): the fraction of (x_i, y_j) pairs with x_i > y_j, ties one half."""
    a, b = _array(x)[:, None], _array(y)[None, :]
    return float(((a > b) + 0.5 * (a == b)).mean())
