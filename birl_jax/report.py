"""Tables of a sweep: each metric's mean and std over runs at chosen steps, per condition."""

from __future__ import annotations

import numpy as np

__all__ = ["SUMMARY_METRICS", "markdown_table", "steps_to_solve", "summarize"]

SUMMARY_METRICS = ("policy_loss", "true_profile_weight", "symbols_correct", "identifiable_symbols_correct")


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


def summarize(metrics: dict[str, np.ndarray], conditions: list[dict], steps, names=SUMMARY_METRICS,
              solved_below: float = 0.01) -> list[dict]:
    """One row per condition: ``{"profile", "strategy", "runs", metric: {step: (mean, std)}, "solved": {step: f},
    "steps_to_solve": (median over solved runs, runs never solved)}``.

    ``metrics[name]`` is ``[conditions, runs, steps + 1]``; ``solved`` is the
    fraction of runs whose policy loss is below ``solved_below``. Steps past
    the sweep's end are refused.
    """
    last = next(iter(metrics.values())).shape[2] - 1
    bad = [t for t in steps if not 0 <= t <= last]
    if bad:
        raise ValueError(f"steps {bad} are outside the sweep's 0..{last}")
    rows = []
    for c, condition in enumerate(conditions):
        row = {"profile": condition["profile"], "strategy": condition["strategy"],
               "runs": int(metrics[names[0]].shape[1])}
        for name in names:
            values = np.asarray(metrics[name][c], np.float64)
            row[name] = {t: (float(np.nanmean(values[:, t])), float(np.nanstd(values[:, t]))) for t in steps}
        loss = np.asarray(metrics["policy_loss"][c], np.float64)
        row["solved"] = {t: float(np.mean(loss[:, t] < solved_below)) for t in steps}
        first = steps_to_solve(loss, solved_below)
        row["steps_to_solve"] = (float(np.median(first[first >= 0])) if (first >= 0).any() else float("nan"),
                                 int((first < 0).sum()))
        rows.append(row)
    return rows


def markdown_table(rows: list[dict], metric: str) -> str:
    """One metric of ``summarize``'s rows as a Markdown table, ``mean ± std`` per step (``"solved"``: fractions;
    ``"steps_to_solve"``: the median over solved runs and the count of runs never solved)."""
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
            cells = [f"{row['solved'][t]:.2f}" for t in steps]
        else:
            cells = [f"{row[metric][t][0]:.2f} ± {row[metric][t][1]:.2f}" for t in steps]
        lines.append(f"| {row['profile']} | {row['strategy']} | {row['runs']} | " + " | ".join(cells) + " |")
    return "\n".join(lines)
