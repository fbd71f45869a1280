"""Tables of a sweep: each metric's mean and std over runs at chosen steps, per condition; solved fractions
with Wilson intervals; paired comparisons of two strategies (``birl_jax.stats``)."""

from __future__ import annotations

import json
from collections.abc import Callable

import numpy as np

from birl_jax.stats import paired_comparison, wilson_interval

__all__ = ["DEFAULT_SUMMARY_STEPS", "SUMMARY_METRICS", "compare_strategies", "comparison_table", "default_summary_steps",
           "markdown_table", "paired_event_steps", "steps_to_solve",
           "summarize"]

SUMMARY_METRICS = ("policy_loss", "true_profile_weight", "symbols_correct", "identifiable_symbols_correct",
                   "heard_symbols", "heard_symbols_correct", "heard_distinguishable_symbols",
                   "heard_distinguishable_symbols_correct")


def steps_to_solve(policy_loss: np.ndarray, solved_below: float = 0.01) -> np.ndarray:
    """``[runs, steps + 1] -> [runs]``: the first step from which the loss stays below ``solved_below``
    to the end (NaN steps skipped), or -1 for a run not solved at its last step."""
    loss = np.asarray(policy_loss, np.float64)
    out = np.full(loss.shape[0], -1, np.int64)
    for r, values in enumerate(loss):
        steps = np.nonzero(np.isfinite(values))[0]
        solved = values[steps] < solved_below
        if solved[-1]:
            unsolved = np.nonzero(~solved)[0]
            out[r] = steps[unsolved[-1] + 1] if unsolved.size else steps[0]
    return out


DEFAULT_SUMMARY_STEPS = (50, 100, 200)


def default_summary_steps(last: int, candidates: tuple[int, ...] = DEFAULT_SUMMARY_STEPS) -> list[int]:
    """The steps a summary shows by default: those of ``candidates`` (the particle learner's
    ``DEFAULT_SUMMARY_STEPS``; a family's own) within a sweep of ``last`` steps, and its last step."""
    return sorted({t for t in candidates if t <= last} | {last})


def summarize(metrics: dict[str, np.ndarray], conditions: list[dict], steps, names=SUMMARY_METRICS,
              solved_below: float = 0.01) -> list[dict]:
    """One row per condition: ``{"profile", "strategy", "runs", metric: {step: (mean, std)}, "solved": {step: f},
    "solved_interval": {step: (low, high)}, "steps_to_solve": (median over solved runs, runs never solved)}``.

    ``metrics[name]`` is ``[conditions, runs, steps + 1]``; ``solved`` is the
    fraction of runs whose policy loss is below ``solved_below``, with its 95 %
    Wilson interval. Metrics of ``names`` the sweep lacks (older sweeps) are left
    out. Steps past the sweep's end are refused.
    """
    last = next(iter(metrics.values())).shape[2] - 1
    bad = [t for t in steps if not 0 <= t <= last]
    if bad:
        raise ValueError(f"steps {bad} are outside the sweep's 0..{last}")
    names = [name for name in names if name in metrics]
    rows = []
    for c, condition in enumerate(conditions):
        row = {"profile": condition["profile"], "strategy": condition["strategy"],
               "runs": int(metrics["policy_loss"].shape[1])}
        for name in names:
            values = np.asarray(metrics[name][c], np.float64)
            row[name] = {t: (float(np.nanmean(values[:, t])), float(np.nanstd(values[:, t]))) for t in steps}
        loss = np.asarray(metrics["policy_loss"][c], np.float64)
        row["solved"] = {t: float(np.mean(loss[:, t] < solved_below)) for t in steps}
        row["solved_interval"] = {t: wilson_interval(int(np.sum(loss[:, t] < solved_below)), loss.shape[0])
                                  for t in steps}
        first = steps_to_solve(loss, solved_below)
        row["steps_to_solve"] = (float(np.median(first[first >= 0])) if (first >= 0).any() else float("nan"),
                                 int((first < 0).sum()))
        rows.append(row)
    return rows


def markdown_table(rows: list[dict], metric: str) -> str:
    """One metric of ``summarize``'s rows as a Markdown table, ``mean ± std`` per step (``"solved"``: fractions
    with their 95 % intervals; ``"steps_to_solve"``: the median over solved runs and the count of runs never
    solved)."""
    if metric == "steps_to_solve":
        lines = ["| profile | strategy | runs | median steps to solve | never solved |", "|---|---|---|---|---|"]
        for row in rows:
            median, never = row["steps_to_solve"]
            lines.append(f"| {row['profile']} | {row['strategy']} | {row['runs']} | {median:.1f} | {never} |")
        return "\n".join(lines)
    steps = list(rows[0]["solved"])
    lines = ["| profile | strategy | runs | " + " | ".join(f"step {t}" for t in steps) + " |",
             "|---|---|---|" + "---|" * len(steps)]
    for row in rows:
        if metric == "solved":
            cells = [f"{row['solved'][t]:.2f} [{row['solved_interval'][t][0]:.2f}, {row['solved_interval'][t][1]:.2f}]"
                     for t in steps]
        else:
            cells = [f"{row[metric][t][0]:.2f} ± {row[metric][t][1]:.2f}" for t in steps]
        lines.append(f"| {row['profile']} | {row['strategy']} | {row['runs']} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def compare_strategies(metrics: dict[str, np.ndarray], conditions: list[dict], strategies: tuple[str, str], *,
                       solved_below: float = 0.01, n_resamples: int = 10_000, level: float = 0.95,
                       seed: int = 0) -> list[dict]:
    """Paired comparisons of the steps to solve of two strategies, per profile and pooled over profiles.

    Run r of each condition has the same true task, so the pairs are (profile, run).
    A run never solved counts as solved at ``steps + 1`` (one past the sweep's
    horizon: ranked behind every solved run). One row per profile that has both
    strategies, then ``"profile": "pooled"``: ``{"profile", "pairs",
    "unsolved": [first, second], "first_median", "second_median",
    "median_difference" (of first - second), "interval", "p_value"}``
    (``stats.paired_comparison``; the pooled row's bootstrap resamples pairs).
    """
    first, second = strategies
    present = {c["strategy"] for c in conditions}
    missing = [s for s in strategies if s not in present]
    if missing or first == second:
        raise ValueError(f"--compare: two different strategies of the sweep ({', '.join(sorted(present))}), "
                         f"got {','.join(strategies)}")
    horizon = metrics["policy_loss"].shape[2]  # steps + 1
    rows, pooled = [], ([], [])
    for c, steps in paired_event_steps(conditions, strategies, lambda c: c["strategy"], ("strategy",),
                                       lambda c: steps_to_solve(metrics["policy_loss"][c], solved_below), horizon):
        rows.append({"profile": conditions[c]["profile"], "unsolved": [int(np.sum(s == horizon)) for s in steps],
                     **paired_comparison(*steps, n_resamples=n_resamples, level=level, seed=seed)})
        pooled[0].append(steps[0])
        pooled[1].append(steps[1])
    if not rows:
        raise ValueError(f"--compare: no profile has both {first} and {second}")
    both = [np.concatenate(part) for part in pooled]
    rows.append({"profile": "pooled", "unsolved": [int(np.sum(s == horizon)) for s in both],
                 **paired_comparison(*both, n_resamples=n_resamples, level=level, seed=seed)})
    return rows


def paired_event_steps(conditions: list[dict], pair: tuple[str, str], token_of: Callable[[dict], str],
                       compared: tuple[str, ...], event_steps: Callable[[int], np.ndarray],
                       horizon: int) -> list[tuple[int, list[np.ndarray]]]:
    """The pairs of a paired comparison, the one rule of every family's ``--compare``.

    Conditions that agree on every field but the ``compared`` ones form a group; a group that holds both
    members of ``pair`` (read by ``token_of``: a strategy, a planner) gives ``(its first condition's index,
    [steps of the first member [runs], steps of the second [runs]])``, groups in the order of their first
    condition. ``event_steps(condition) -> [runs]`` is the step of each run's event (solved, a first target)
    or -1 for none, which counts as ``horizon`` (one past the sweep's last step: ranked behind every run that
    had one). Run r of every condition has the same teacher, so the runs pair up.
    """
    groups: dict[str, dict[str, int]] = {}
    for c, condition in enumerate(conditions):
        key = json.dumps({k: v for k, v in condition.items() if k not in compared}, sort_keys=True)
        groups.setdefault(key, {}).setdefault(token_of(condition), c)
    out = []
    for members in groups.values():
        if all(token in members for token in pair):
            steps = [event_steps(members[token]) for token in pair]
            out.append((min(members.values()), [np.where(s >= 0, s, horizon) for s in steps]))
    return out


def comparison_table(rows: list[dict], strategies: tuple[str, str]) -> str:
    """``compare_strategies``' rows as a Markdown table."""
    first, second = strategies
    lines = [f"| profile | pairs | median steps, {first} | median steps, {second} | median difference "
             f"({first} - {second}) [95 % CI] | Wilcoxon p | unsolved ({first}, {second}) |",
             "|---|---|---|---|---|---|---|"]
    for row in rows:
        p = "n/a (all equal)" if row["p_value"] is None else f"{row['p_value']:.3g}"
        low, high = row["interval"]
        lines.append(f"| {row['profile']} | {row['pairs']} | {row['first_median']:.1f} | {row['second_median']:.1f} | "
                     f"{row['median_difference']:+.1f} [{low:+.1f}, {high:+.1f}] | {p} | "
                     f"{row['unsolved'][0]}, {row['unsolved'][1]} |")
    return "\n".join(lines)
