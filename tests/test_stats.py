"""The summary's statistics against scipy and against enumeration by hand, on fixed data."""

import itertools
import json

import numpy as np
import pytest
import scipy.stats
from hypothesis import given, settings
from hypothesis import strategies as st

from birl_jax.cli import main
from birl_jax.metrics import METRIC_NAMES
from birl_jax.report import compare_strategies, comparison_table, markdown_table, summarize
from birl_jax.stats import bootstrap_interval, paired_comparison, wilcoxon_p, wilson_interval

# Paired differences of steps to solve (active - random), as a sweep's table would hold them.
DIFFERENCES = np.asarray([-13, -4, 7, -22, -1, -9, 3, -30, -6, -15, 2, -11], np.float64)


@pytest.mark.parametrize("successes, trials", [(0, 10), (3, 10), (99, 100), (100, 100), (800, 800), (1, 1)])
@pytest.mark.parametrize("level", [0.95, 0.8])
def test_wilson_interval_against_its_closed_form(successes, trials, level):
    """SciPy computes it; the Wilson score interval's formula, by hand, checks it."""
    z = scipy.stats.norm.ppf(0.5 + level / 2)
    p, n = successes / trials, trials
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z / (1 + z * z / n) * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    np.testing.assert_allclose(wilson_interval(successes, trials, level), (max(0.0, centre - half),
                                                                         min(1.0, centre + half)), atol=1e-12)
    if (successes, trials) == (99, 100) and level == 0.95:
        np.testing.assert_allclose(wilson_interval(99, 100), (0.946, 0.998), atol=5e-4)  # the docstring's


def test_wilson_interval_refuses_bad_counts():
    with pytest.raises(ValueError, match="trials must be positive"):
        wilson_interval(0, 0)
    with pytest.raises(ValueError, match="successes must be in 0..5"):
        wilson_interval(6, 5)


def test_wilcoxon_against_exact_enumeration():
    """12 distinct non-zero |d|: the exact two-sided p is the share of the 2^12 sign patterns whose W+ is at
    least as far from its mean n(n+1)/4 as the data's (scipy's exact method, which its default picks here)."""
    ranks = scipy.stats.rankdata(np.abs(DIFFERENCES))
    observed = ranks[DIFFERENCES > 0].sum()
    mean = len(ranks) * (len(ranks) + 1) / 4
    w_plus = np.asarray([ranks[np.asarray(signs, bool)].sum()
                         for signs in itertools.product((0, 1), repeat=len(ranks))])
    exact = np.mean(np.abs(w_plus - mean) >= abs(observed - mean) - 1e-9)
    assert wilcoxon_p(DIFFERENCES) == pytest.approx(exact, rel=1e-12)
    assert wilcoxon_p(DIFFERENCES) == pytest.approx(scipy.stats.wilcoxon(DIFFERENCES).pvalue, rel=1e-12)
    assert wilcoxon_p(np.zeros(7)) is None  # nothing to test


def _hand_percentile_bootstrap(values, statistic, n_resamples, level, seed):
    """The percentile bootstrap written out (birl_jax's own until SciPy's replaced it): the independent check."""
    values = np.asarray(values, np.float64)
    rng = np.random.default_rng(seed)
    resampled = statistic(values[rng.integers(0, values.size, (n_resamples, values.size))], axis=1)
    return tuple(np.quantile(resampled, [(1 - level) / 2, (1 + level) / 2]))


@pytest.mark.parametrize("statistic", [np.median, np.mean])
def test_bootstrap_interval_equals_the_hand_written_one(statistic):
    """SciPy's percentile bootstrap against the one written out. At the same seed they are the same interval
    (SciPy draws its resamples as ``rng.integers(0, n, (n_resamples, n))``, as the hand-written one did: the
    intervals published in docs/ did not move when SciPy's replaced it); at another seed, within the Monte Carlo
    error of a 2.5 % quantile at 40,000 resamples."""
    ours = bootstrap_interval(DIFFERENCES, statistic, n_resamples=40_000, seed=1)
    np.testing.assert_allclose(ours, _hand_percentile_bootstrap(DIFFERENCES, statistic, 40_000, 0.95, seed=1),
                               rtol=1e-12, atol=1e-12)
    hand = _hand_percentile_bootstrap(DIFFERENCES, statistic, 40_000, 0.95, seed=2)
    np.testing.assert_allclose(ours, hand, atol=0.05 * np.ptp(DIFFERENCES))
    assert ours == bootstrap_interval(DIFFERENCES, statistic, n_resamples=40_000, seed=1)  # data and seed decide
    if statistic is np.mean:  # a median of integers lands on the same order statistics under most seeds
        assert ours != bootstrap_interval(DIFFERENCES, statistic, n_resamples=40_000, seed=3)
    assert ours[0] <= statistic(DIFFERENCES) <= ours[1]


def test_bootstrap_interval_of_one_value_or_of_equal_values_is_that_value():
    """One value SciPy refuses (stats.py answers it); equal values SciPy's bootstrap gives exactly."""
    assert bootstrap_interval([4.0]) == (4.0, 4.0)
    assert bootstrap_interval([2.0, 2.0, 2.0], np.mean) == (2.0, 2.0)
    with pytest.raises(ValueError, match="no values"):
        bootstrap_interval([])


@settings(max_examples=25, deadline=None)
@given(st.lists(st.integers(-50, 50), min_size=1, max_size=30), st.integers(0, 2**31))
def test_bootstrap_interval_lies_within_the_data(values, seed):
    low, high = bootstrap_interval(values, n_resamples=200, seed=seed)
    assert min(values) <= low <= high <= max(values)


def test_paired_comparison_by_hand():
    first = np.asarray([10, 20, 30, 40, 50.0])
    second = np.asarray([12, 25, 30, 41, 60.0])  # differences -2, -5, 0, -1, -10
    out = paired_comparison(first, second, n_resamples=500)
    assert out["pairs"] == 5 and out["median_difference"] == -2.0
    assert out["first_median"] == 30.0 and out["second_median"] == 30.0
    assert out["p_value"] == pytest.approx(scipy.stats.wilcoxon([-2, -5, -1, -10]).pvalue)  # the zero dropped
    with pytest.raises(ValueError, match="one shape"):
        paired_comparison(first, second[:3])


def _sweep_metrics():
    """Profiles 3 and 5, active then random, 4 runs, 6 steps (0..5): run r's loss drops to 0 at a step chosen
    per condition; -1 never."""
    conditions = [{"profile": p, "strategy": s} for p in (3, 5) for s in ("active", "random")]
    solved_at = [[1, 2, 3, -1], [3, 2, 5, 4], [2, 2, 2, 2], [1, 4, 2, 5]]
    metrics = {name: np.zeros((4, 4, 6), np.float32) for name in METRIC_NAMES}
    for c, row in enumerate(solved_at):
        for r, t in enumerate(row):
            metrics["policy_loss"][c, r, : (6 if t < 0 else t)] = 1.0
    return metrics, conditions


def test_compare_strategies_by_hand():
    metrics, conditions = _sweep_metrics()
    rows = compare_strategies(metrics, conditions, ("active", "random"), n_resamples=500)
    assert [r["profile"] for r in rows] == [3, 5, "pooled"]
    # profile 3: active (1, 2, 3, never = 6) - random (3, 2, 5, 4) = (-2, 0, -2, 2)
    assert rows[0]["unsolved"] == [1, 0] and rows[0]["median_difference"] == -1.0
    assert rows[0]["p_value"] == pytest.approx(scipy.stats.wilcoxon([-2, 0, -2, 2]).pvalue)
    # profile 5: (2, 2, 2, 2) - (1, 4, 2, 5) = (1, -2, 0, -3)
    assert rows[1]["median_difference"] == -1.0 and rows[1]["unsolved"] == [0, 0]
    pooled = [-2, 0, -2, 2, 1, -2, 0, -3]
    assert rows[2]["pairs"] == 8 and rows[2]["median_difference"] == float(np.median(pooled))
    assert rows[2]["p_value"] == pytest.approx(scipy.stats.wilcoxon(pooled).pvalue)
    table = comparison_table(rows, ("active", "random")).splitlines()
    assert table[2].startswith("| 3 | 4 | 2.5 | 3.5 | -1.0 [") and table[2].endswith("| 1, 0 |")
    with pytest.raises(ValueError, match="two different strategies"):
        compare_strategies(metrics, conditions, ("active", "greedy"))


def test_solved_fractions_carry_wilson_intervals():
    metrics, conditions = _sweep_metrics()
    rows = summarize(metrics, conditions, [5])
    assert rows[0]["solved"][5] == 0.75 and rows[0]["solved_interval"][5] == wilson_interval(3, 4)
    line = markdown_table(rows, "solved").splitlines()[2]
    low, high = wilson_interval(3, 4)
    assert line == f"| 3 | active | 4 | 0.75 [{low:.2f}, {high:.2f}] |"


def test_summary_compare_command(tmp_path, capsys):
    metrics, conditions = _sweep_metrics()
    np.savez(tmp_path / "metrics.npz", **metrics)
    (tmp_path / "conditions.json").write_text(json.dumps(conditions))
    (tmp_path / "config.json").write_text("{}")
    assert main(["summary", str(tmp_path), "--steps", "5", "--compare", "active,random"]) == 0
    out = capsys.readouterr().out
    assert "median difference (active - random) [95 % CI]" in out and "| pooled | 8 |" in out
    assert "heard_symbols_correct, mean ± std" in out
    assert main(["summary", str(tmp_path), "--steps", "5", "--compare", "active,random", "--json"]) == 0
    document = json.loads(capsys.readouterr().out)
    assert [r["profile"] for r in document["comparison"]["rows"]] == [3, 5, "pooled"]
    assert document["conditions"][0]["solved"] == {"5": 0.75}
    assert main(["summary", str(tmp_path), "--compare", "active"]) == 2
    assert "--compare: two comma-separated strategies" in capsys.readouterr().err
    assert main(["summary", str(tmp_path), "--steps", "5", "--compare", "active,greedy"]) == 2
    assert "--compare: two different strategies of the sweep (active, random), got active,greedy" in \
        capsys.readouterr().err


def test_probability_clips_only_rounding_past_the_ends():
    from birl_jax.stats import probability

    assert probability(1.0000000000000004) == 1.0 and probability(-1e-17) == 0.0
    assert probability(np.float32(0.25)) == 0.25 and isinstance(probability(np.float64(0.5)), float)
