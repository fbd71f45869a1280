"""Intervals and tests for a sweep's tables: Wilson intervals on fractions, paired comparisons of strategies.

A sweep's run r has the same true task in every condition (``experiment.run_key``),
so two strategies under one profile are compared run by run: the paired
differences of their steps to solve, summarised by their median with a
percentile-bootstrap interval and tested with the Wilcoxon signed-rank test
(``scipy.stats.wilcoxon``).
"""

from __future__ import annotations

import numpy as np

__all__ = ["bootstrap_interval", "paired_comparison", "probability", "wilcoxon_p",
           "wilson_interval"]


def probability(p) -> float:
    """A probability as a Python float in [0, 1]: a sum of weights that rounding took to 1.0000000000000004 (or a
    hair below 0) is printed and written as 1 (or 0)."""
    return min(max(float(p), 0.0), 1.0)


def wilson_interval(successes: int, trials: int, level: float = 0.95) -> tuple[float, float]:
    """The Wilson score interval of a binomial fraction ``successes / trials`` (SciPy's
    ``binomtest(...).proportion_ci(method="wilson")``, with this module's errors).

    Unlike the normal (Wald) interval it stays inside [0, 1] and is not empty at
    0 or 1 (99 of 100 solved: [0.946, 0.998]).
    """
    from scipy.stats import binomtest

    if trials <= 0:
        raise ValueError(f"wilson_interval: trials must be positive, got {trials}")
    if not 0 <= successes <= trials:
        raise ValueError(f"wilson_interval: successes must be in 0..{trials}, got {successes}")
    interval = binomtest(int(successes), int(trials)).proportion_ci(confidence_level=level, method="wilson")
    return max(0.0, float(interval.low)), min(1.0, float(interval.high))


def bootstrap_interval(values, statistic=np.median, *, n_resamples: int = 10_000, level: float = 0.95,
                       seed: int = 0) -> tuple[float, float]:
    """The percentile-bootstrap interval of ``statistic`` of ``values`` ``[n]`` (SciPy's
    ``scipy.stats.bootstrap(method="percentile")``, with this module's errors).

    ``n_resamples`` resamples of ``n`` values with replacement, drawn by a NumPy generator seeded with ``seed``
    (the interval is a function of the data and the seed); it runs between the ``(1 - level) / 2`` and
    ``(1 + level) / 2`` quantiles of the resampled statistics. ``statistic`` takes an ``axis``. One value's
    interval is its statistic (every resample is that value; SciPy refuses a sample of one).
    """
    from scipy.stats import bootstrap

    values = np.asarray(values, np.float64).reshape(-1)
    if values.size == 0:
        raise ValueError("bootstrap_interval: no values")
    if values.size == 1:  # every resample is this one value
        return (float(statistic(values)),) * 2
    interval = bootstrap((values,), statistic, n_resamples=n_resamples, confidence_level=level,
                         method="percentile", vectorized=True, rng=np.random.default_rng(seed)).confidence_interval
    return float(interval.low), float(interval.high)


def wilcoxon_p(differences) -> float | None:
    """The two-sided Wilcoxon signed-rank p-value of paired ``differences`` (``scipy.stats.wilcoxon`` with its
    defaults: zero differences dropped, exact for small samples); None when every difference is zero."""
    from scipy.stats import wilcoxon

    differences = np.asarray(differences, np.float64).reshape(-1)
    if not np.any(differences != 0):
        return None
    return float(wilcoxon(differences).pvalue)


def paired_comparison(first, second, *, n_resamples: int = 10_000, level: float = 0.95,
                      seed: int = 0) -> dict:
    """Paired differences ``first - second`` ``[n]`` (e.g. steps to solve, active minus random).

    Returns ``{"pairs", "median_difference", "interval": [low, high], "p_value", "first_median",
    "second_median"}``; ``p_value`` is None where every difference is zero.
    """
    first, second = np.asarray(first, np.float64), np.asarray(second, np.float64)
    if first.shape != second.shape or first.ndim != 1 or first.size == 0:
        raise ValueError(f"paired_comparison: two non-empty [n] arrays of one shape, got {first.shape} "
                         f"and {second.shape}")
    differences = first - second
    return {"pairs": int(first.size), "median_difference": float(np.median(differences)),
            "interval": list(bootstrap_interval(differences, n_resamples=n_resamples, level=level, seed=seed)),
            "p_value": wilcoxon_p(differences), "first_median": float(np.median(first)),
            "second_median": float(np.median(second))}
