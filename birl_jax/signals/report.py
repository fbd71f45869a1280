"""What a signal session or sweep shows: first targets, right and wrong tasks per N steps, their plots.

From the cumulative counts ``tasks_right``, ``tasks_wrong`` ``[conditions, runs, steps + 1]``: the first
target is the first step where one of them reaches 1 (a run that never reaches a target has none), and it
was right if ``tasks_right`` is 1 there.
"""

from __future__ import annotations

import warnings

import numpy as np

from birl_jax.stats import bootstrap_interval, wilson_interval

__all__ = ["first_targets", "is_signals_sweep", "plot_signals", "summary_markdown", "summarize_signals"]


def is_signals_sweep(metrics: dict) -> bool:
    """Whether a sweep's metrics are a signal sweep's (they hold ``tasks_right``)."""
    return "tasks_right" in metrics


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
        accuracy = metrics["decoder_accuracy"][c][:, -1]
        row["decoder_accuracy_final"] = float(np.nanmean(accuracy)) if np.isfinite(accuracy).any() else None
        rows.append(row)
    return rows


def _label(condition: dict) -> str:
    calibration = f"calibration {condition['calibration']}" if condition.get("calibration") else "self-calibrating"
    return f"{condition.get('strategy', '?')}, {calibration}, {condition.get('likelihood', '?')}"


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
                "wrong tasks; final decoder accuracy", "",
            "| condition | " + " | ".join(f"right @{s} | wrong @{s}" for s in steps) + " | wrong, all runs | accuracy |",
            "|---|" + "---|---|" * len(steps) + "---|---|"]
    for row in rows:
        cells = []
        for s in steps:
            for name in ("tasks_right", "tasks_wrong"):
                v = row[name][str(s)]
                cells.append(f"{v['mean']:.2f} ± {v['std']:.2f} [{v['ci95'][0]:.2f}, {v['ci95'][1]:.2f}]")
        accuracy = "-" if row["decoder_accuracy_final"] is None else f"{row['decoder_accuracy_final']:.3f}"
        out.append(f"| {_label(row)} | " + " | ".join(cells) + f" | {row['wrong_total']} | {accuracy} |")
    return "\n".join(out)


def plot_signals(metrics: dict, conditions: list[dict], path: str, *, title: str = "") -> None:
    """Right and wrong tasks against steps (mean and a ± std band over runs) per condition, and the decoder's
    accuracy, to a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (tasks, accuracy) = plt.subplots(1, 2, figsize=(11, 4))
    steps = np.arange(metrics["tasks_right"].shape[2])
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for c, condition in enumerate(conditions):
        color = colors[c % len(colors)]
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
    tasks.set(xlabel="step", ylabel="tasks reached (cumulative)", title="right (solid) and wrong (dashed) tasks")
    accuracy.set(xlabel="step", ylabel="accuracy", ylim=(0, 1), title="decoder of the identified task")
    tasks.legend(fontsize=7)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
