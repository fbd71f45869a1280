"""Figures of the paper: metric curves over interaction steps (matplotlib, Agg, imported lazily)."""

from __future__ import annotations

import numpy as np

__all__ = ["PANELS", "figure_series", "plot_figure", "plot_run"]

# (metric, axis label) of the paper's three panels: policy loss, the true feedback model, the symbols.
PANELS = (
    ("policy_loss", "policy loss"),
    ("true_profile_weight", "weight of the true profile"),
    ("symbols_correct", "correctly assigned symbols"),
)


def plot_run(metrics: dict[str, np.ndarray], path: str, *, title: str = "") -> None:
    """Three stacked panels of one run's metrics ``[steps + 1]`` (NaN steps skipped), saved to ``path``."""
    lines = {}
    for name, _ in PANELS:
        values = np.asarray(metrics[name], float)
        steps = np.nonzero(np.isfinite(values))[0]
        lines[name] = (steps, values[steps], None)
    plot_figure({"": lines}, path, title=title)


def figure_series(metrics: dict[str, np.ndarray], conditions: list[dict], *, figure: int, profile: int,
                  strategy: str | None = None) -> dict[str, dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]]:
    """What Figure 2 or 3 draws: ``{line label: {metric: (steps, mean, std)}}`` over runs.

    Figure 2 is one condition (``profile``, ``strategy``); Figure 3 every
    strategy of ``profile`` on the same axes. Steps where no run has a value
    (``metric_every > 1``) are left out.
    """
    if figure not in (2, 3):
        raise ValueError(f"figure must be 2 or 3, got {figure!r}")
    chosen = [i for i, c in enumerate(conditions)
              if c["profile"] == profile and (figure == 3 or strategy is None or c["strategy"] == strategy)]
    if not chosen:
        available = sorted({(c["profile"], c["strategy"]) for c in conditions})
        raise ValueError(f"no condition with profile {profile}" + (f" and strategy {strategy!r}" if strategy else "")
                         + f"; available (profile, strategy): {available}")
    if figure == 2:
        chosen = chosen[:1]
    series = {}
    for i in chosen:
        lines = {}
        for name, _ in PANELS:
            values = np.asarray(metrics[name][i], float)  # [runs, steps + 1]
            keep = np.isfinite(values).any(axis=0)
            with np.errstate(invalid="ignore"):
                mean, std = np.nanmean(values[:, keep], axis=0), np.nanstd(values[:, keep], axis=0)
            lines[name] = (np.nonzero(keep)[0], mean, std)
        series[conditions[i]["strategy"]] = lines
    return series


def plot_figure(series, path: str, *, title: str = "") -> None:
    """Three stacked panels, a mean line and a +/- one-std band per series, saved to ``path``.

    A series whose std is None is drawn as a line alone; a legend appears when series are labelled.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(PANELS), 1, figsize=(6, 7), sharex=True)
    for (label, lines), colour in zip(series.items(), ("tab:blue", "tab:orange", "tab:green", "tab:red")):
        for ax, (name, axis_label) in zip(axes, PANELS):
            steps, mean, std = lines[name]
            ax.plot(steps, mean, color=colour, label=label or None)
            if std is not None:
                ax.fill_between(steps, mean - std, mean + std, color=colour, alpha=0.2)
            ax.set_ylabel(axis_label)
            ax.grid(alpha=0.3)
    if any(series):
        axes[0].legend(loc="best")
    axes[-1].set_xlabel("interaction step")
    if title:
        axes[0].set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
