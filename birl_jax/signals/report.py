"""What a signal session or sweep shows: first targets, right and wrong tasks per N steps, their plots.

From the cumulative counts ``tasks_right``, ``tasks_wrong`` ``[conditions, runs, steps + 1]``: the first
target is the first step where one of them reaches 1 (a run that never reaches a target has none), and it
was right if ``tasks_right`` is 1 there.
"""

from __future__ import annotations

import warnings

import numpy as np

from birl_jax.paths import make_parent
from birl_jax.report import paired_event_steps
from birl_jax.signals.datasets import parse_synthetic
from birl_jax.signals.planners import LEGACY_PLANNERS
from birl_jax.stats import bootstrap_interval, paired_comparison, wilson_interval

__all__ = ["compare_planners", "comparison_markdown", "first_targets", "planner_token",
           "plot_quality_curve", "plot_signals", "quality_of", "reliability", "summary_markdown", "summarize_signals"]


def first_targets(tasks_right: np.ndarray, tasks_wrong: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(steps [...], right [...])`` of each run's first target (steps -1, right False where none)."""
    reached = (tasks_right + tasks_wrong) >= 1
    steps = np.where(reached.any(-1), reached.argmax(-1), -1)
    right = np.take_along_axis(tasks_right, np.maximum(steps, 0)[..., None], -1)[..., 0] >= 1
    return steps, right & (steps >= 0)


def _mean_ci(values: np.ndarray) -> dict:
    values = np.asarray(values, np.float64)
    low, high = bootstrap_interval(values, np.mean, n_resamples=2000) if values.size > 1 else (values[0],) * 2
    return {"mean": float(values.mean()), "std": float(values.std()), "ci95": [float(low), float(high)]}


def summarize_signals(metrics: dict, conditions: list[dict], steps: list[int]) -> list[dict]:
    """One row per condition: first target (steps: median and quartiles of the runs that reach one; right:
    count, runs and a 95 % Wilson interval), right and wrong tasks at each of ``steps`` (mean, std, 95 %
    bootstrap interval of the mean) and the final decoder accuracy."""
    last = metrics["tasks_right"].shape[2] - 1
    bad = [s for s in steps if not 0 <= s <= last]
    if bad:
        raise ValueError(f"steps {bad} outside 0..{last}")
    rows = []
    for c, condition in enumerate(conditions):
        right, wrong = metrics["tasks_right"][c], metrics["tasks_wrong"][c]
        first, first_right = first_targets(right, wrong)
        runs = right.shape[0]
        reached = first >= 0
        row = {**condition, "runs": runs, "first_target": {
            "reached": int(reached.sum()), "right": int(first_right.sum()),
            "right_ci95": list(wilson_interval(int(first_right.sum()), runs)),
            "steps_median": float(np.median(first[reached])) if reached.any() else None,
            "steps_quartiles": [float(q) for q in np.percentile(first[reached], [25, 75])] if reached.any() else None}}
        row["tasks_right"] = {str(s): _mean_ci(right[:, s]) for s in steps}
        row["tasks_wrong"] = {str(s): _mean_ci(wrong[:, s]) for s in steps}
        row["wrong_total"] = int(wrong[:, -1].sum())
        row["identified"] = reliability(right[:, -1], wrong[:, -1])
        accuracy = metrics["decoder_accuracy"][c][:, -1]
        row["decoder_accuracy_final"] = float(np.nanmean(accuracy)) if np.isfinite(accuracy).any() else None
        rows.append(row)
    return rows


def reliability(right: np.ndarray, wrong: np.ndarray) -> dict:
    """How often a confident identification was right: the tasks counted (reached with confidence) over all
    runs, ``right [runs]`` and ``wrong [runs]``, with the right share's 95 % Wilson interval (None without any)."""
    total, good = int(np.sum(right) + np.sum(wrong)), int(np.sum(right))
    return {"tasks": total, "right": good, "share_right": good / total if total else None,
            "share_right_ci95": list(wilson_interval(good, total)) if total else None}


def planner_token(condition: dict) -> str:
    """A condition's planner as ``--planners`` writes it (``epsilon-greedy:0.5``; the first sweeps' strategy
    names read as planners)."""
    planner = condition.get("planner", LEGACY_PLANNERS.get(condition.get("strategy"), "?"))
    return f"{planner}:{condition['planner_epsilon']:g}" if "planner_epsilon" in condition else planner


def quality_of(condition: dict) -> tuple[float, float] | None:
    """The quality range of a condition's synthetic signal set (``--qualities``), or None."""
    spec = condition.get("signals", "")
    return parse_synthetic(spec)["quality"] if spec.startswith("synthetic") else None


def _label(condition: dict) -> str:
    calibration = f"calibration {condition['calibration']}" if condition.get("calibration") else "self-calibrating"
    label = f"{planner_token(condition).replace(':', ' ')}, {calibration}, {condition.get('likelihood', '?')}"
    quality = quality_of(condition)
    if quality is not None:
        label = f"quality {quality[0]:g}-{quality[1]:g}: {label}"
    return f"{condition['task']}: {label}" if "task" in condition else label


def plot_quality_curve(metrics: dict, conditions: list[dict], path: str, *, title: str = "") -> None:
    """A ``--qualities`` sweep against the signal sets' quality (the middle of each range), one line per other
    condition (planner, calibration, likelihood, world): right and wrong tasks per session (mean over runs; wrong
    also summed over all runs) and the steps to the first task (median of the runs that reach one). To a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups: dict[str, list[tuple[float, int]]] = {}
    for c, condition in enumerate(conditions):
        low, high = quality_of(condition)
        key = _label({k: v for k, v in condition.items() if k != "signals"})
        groups.setdefault(key, []).append(((low + high) / 2, c))
    fig, (right, wrong, first) = plt.subplots(1, 3, figsize=(15, 4))
    for key, points in groups.items():
        points.sort()
        x = [q for q, _ in points]
        rows = [c for _, c in points]
        right.plot(x, [metrics["tasks_right"][c][:, -1].mean() for c in rows], "o-", label=key)
        wrong.plot(x, [metrics["tasks_wrong"][c][:, -1].sum() for c in rows], "o-", label=key)
        steps = [first_targets(metrics["tasks_right"][c], metrics["tasks_wrong"][c])[0] for c in rows]
        first.plot(x, [np.median(s[s >= 0]) if (s >= 0).any() else np.nan for s in steps], "o-", label=key)
    last = metrics["tasks_right"].shape[2] - 1
    right.set(xlabel="dataset quality (10-fold accuracy)", ylabel=f"right tasks in {last} steps (mean of runs)")
    wrong.set(xlabel="dataset quality (10-fold accuracy)", ylabel="wrong tasks, all runs")
    first.set(xlabel="dataset quality (10-fold accuracy)", ylabel="steps to the first task (median)")
    right.legend(fontsize=7)
    _save(fig, path, title)


def compare_planners(metrics: dict, conditions: list[dict], planners: tuple[str, str], *, n_resamples: int = 10_000,
                     seed: int = 0) -> list[dict]:
    """Paired comparisons of two planners' steps to the first target, one row per (task, calibration,
    likelihood) that has both (``task`` None in a one-world sweep). Run r of every condition has the same
    teacher (first target, start state, signal order), so the pairs are runs; a run with no target counts as
    ``steps + 1``. Rows: ``{"task", "calibration", "likelihood", "unreached": [first, second],
    **stats.paired_comparison}`` (differences first - second)."""
    first, second = planners
    present = [planner_token(c) for c in conditions]
    if first == second or first not in present or second not in present:
        raise ValueError(f"--compare: two different planners of the sweep ({', '.join(dict.fromkeys(present))}), "
                         f"got {first},{second}")
    horizon = metrics["tasks_right"].shape[2]  # steps + 1
    rows = []
    for c, steps in paired_event_steps(
            conditions, planners, planner_token, ("planner", "planner_epsilon", "strategy", "greedy_epsilon"),
            lambda c: first_targets(metrics["tasks_right"][c], metrics["tasks_wrong"][c])[0], horizon):
        rows.append({"task": conditions[c].get("task"), "calibration": conditions[c].get("calibration", 0),
                     "likelihood": conditions[c].get("likelihood"),
                     "unreached": [int(np.sum(s == horizon)) for s in steps],
                     **paired_comparison(*steps, n_resamples=n_resamples, seed=seed)})
    if not rows:
        raise ValueError(f"--compare: no calibration and likelihood has both {first} and {second}")
    return rows


def comparison_markdown(rows: list[dict], planners: tuple[str, str], horizon: int) -> str:
    """``compare_planners``' rows as a Markdown table with its heading."""
    first, second = planners
    lines = [f"paired comparison of the steps to the first target, {first} - {second} (run r of each condition has "
             f"the same teacher; a run with no target counts as {horizon}): median difference with a 95 % "
             "percentile-bootstrap interval (10,000 resamples), Wilcoxon signed-rank p-value", "",
             f"| condition | pairs | median steps, {first} | median steps, {second} | median difference "
             f"[95 % CI] | Wilcoxon p | no target ({first}, {second}) |", "|---|---|---|---|---|---|---|"]
    for row in rows:
        p = "n/a (all equal)" if row["p_value"] is None else f"{row['p_value']:.3g}"
        low, high = row["interval"]
        calibration = f"calibration {row['calibration']}" if row["calibration"] else "self-calibrating"
        task = f"{row['task']}: " if row.get("task") else ""
        lines.append(f"| {task}{calibration}, {row['likelihood']} | {row['pairs']} | {row['first_median']:.1f} | "
                     f"{row['second_median']:.1f} | {row['median_difference']:+.1f} [{low:+.1f}, {high:+.1f}] | {p} | "
                     f"{row['unreached'][0]}, {row['unreached'][1]} |")
    return "\n".join(lines)


def summary_markdown(rows: list[dict], steps: list[int]) -> str:
    """The summary's two tables: first targets, and right / wrong tasks at each step."""
    out = ["first target: runs that reach one, right (95 % Wilson interval), steps (median [quartiles])", "",
           "| condition | reached | right | right 95 % | steps |", "|---|---|---|---|---|"]
    for row in rows:
        first = row["first_target"]
        spread = "-" if first["steps_median"] is None else \
            f"{first['steps_median']:.0f} [{first['steps_quartiles'][0]:.0f}, {first['steps_quartiles'][1]:.0f}]"
        out.append(f"| {_label(row)} | {first['reached']}/{row['runs']} | {first['right']}/{row['runs']} | "
                   f"{first['right_ci95'][0]:.2f}-{first['right_ci95'][1]:.2f} | {spread} |")
    out += ["", "tasks right / wrong after N steps: mean ± std [95 % bootstrap interval of the mean]; all runs' "
                "wrong tasks; the share of all runs' tasks that were right (95 % Wilson); final decoder accuracy", "",
            "| condition | " + " | ".join(f"right @{s} | wrong @{s}" for s in steps)
            + " | wrong, all runs | right share | accuracy |",
            "|---|" + "---|---|" * len(steps) + "---|---|---|"]
    for row in rows:
        cells = []
        for s in steps:
            for name in ("tasks_right", "tasks_wrong"):
                v = row[name][str(s)]
                cells.append(f"{v['mean']:.2f} ± {v['std']:.2f} [{v['ci95'][0]:.2f}, {v['ci95'][1]:.2f}]")
        accuracy = "-" if row["decoder_accuracy_final"] is None else f"{row['decoder_accuracy_final']:.3f}"
        identified = row["identified"]
        share = "-" if identified["share_right"] is None else \
            f"{identified['right']}/{identified['tasks']} ({identified['share_right_ci95'][0]:.3f}-" \
            f"{identified['share_right_ci95'][1]:.3f})"
        out.append(f"| {_label(row)} | " + " | ".join(cells) + f" | {row['wrong_total']} | {share} | {accuracy} |")
    return "\n".join(out)


def plot_signals(metrics: dict, conditions: list[dict], path: str, *, title: str = "") -> None:
    """Per condition against steps: the share of runs whose first (confident) target is reached by then, right
    (solid) or wrong (dashed); right and wrong tasks (mean and a ± std band over runs); the decoder's accuracy.
    To a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (first, tasks, accuracy) = plt.subplots(1, 3, figsize=(15, 4))
    steps = np.arange(metrics["tasks_right"].shape[2])
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for c, condition in enumerate(conditions):
        color = colors[c % len(colors)]
        reached_at, right = first_targets(metrics["tasks_right"][c], metrics["tasks_wrong"][c])
        for chosen, style in ((right, "-"), ((reached_at >= 0) & ~right, "--")):
            by_step = ((reached_at[chosen][None, :] >= 0) & (reached_at[chosen][None, :] <= steps[:, None])).sum(1)
            if style == "-" or chosen.any():
                first.plot(steps, by_step / reached_at.shape[0], style, color=color, label=_label(condition)
                           if style == "-" else None)
        for name, style in (("tasks_right", "-"), ("tasks_wrong", "--")):
            values = metrics[name][c]
            mean, std = values.mean(0), values.std(0)
            tasks.plot(steps, mean, style, color=color,
                       label=f"{_label(condition)}: {'right' if name == 'tasks_right' else 'wrong'}")
            tasks.fill_between(steps, np.maximum(mean - std, 0), mean + std, color=color, alpha=0.15, lw=0)
        values = metrics["decoder_accuracy"][c]
        with warnings.catch_warnings():  # step 0 (and calibration) has no signal yet: NaN, not plotted
            warnings.simplefilter("ignore", RuntimeWarning)
            accuracy.plot(steps, np.nanmean(values, 0), color=color, label=_label(condition))
    first.set(xlabel="step", ylabel="share of runs", ylim=(0, 1.02),
              title="first confident target reached: right (solid), wrong (dashed)")
    tasks.set(xlabel="step", ylabel="tasks reached (cumulative)", title="right (solid) and wrong (dashed) tasks")
    accuracy.set(xlabel="step", ylabel="accuracy", ylim=(0, 1), title="decoder of the identified task")
    first.legend(fontsize=7)
    _save(fig, path, title)


def _save(fig, path: str, title: str) -> None:
    """The figure with its title (if any) to a PNG, then closed."""
    import matplotlib.pyplot as plt

    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(make_parent(path), dpi=110)
    plt.close(fig)
