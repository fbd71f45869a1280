"""Figures of the paper: metric curves over interaction steps (matplotlib, Agg, imported lazily)."""

from __future__ import annotations

import warnings
from typing import NamedTuple

import numpy as np

from birl_jax.paths import make_parent

__all__ = ["BANDS", "PANELS", "SYMBOL_PANELS", "Line", "band", "figure_series", "plot_figure", "plot_run"]

# (metric, axis label) of the paper's three panels: policy loss, the true feedback model, the symbols.
PANELS = (
    ("policy_loss", "policy loss"),
    ("true_profile_weight", "weight of the true profile"),
    ("symbols_correct", "correctly assigned symbols"),
)
# What the symbols panel shows: every word (the paper's count), the heard words and how many of them are right,
# or the same over the heard words whose meaning the truth lets a learner tell apart (metrics.distinguishable_meanings).
SYMBOL_PANELS = {
    "all": (("symbols_correct", "correctly assigned symbols"),),
    "heard": (("heard_symbols_correct", "heard symbols: correct (solid), heard (dashed)"),
              ("heard_symbols", None)),
    "distinguishable": (("heard_distinguishable_symbols_correct",
                         "distinguishable symbols:\ncorrect (solid), heard (dashed)"),
                        ("heard_distinguishable_symbols", None)),
}
# How the spread over runs is drawn: mean +/- one std clipped to the metric's range (the default), the same
# unclipped, mean +/- the standard error of the mean, or the median with its interquartile range.
BANDS = ("clip", "std", "sem", "iqr")
# The range each metric lives in (None: unbounded); symbol counts are bounded above by n_unknown where known.
RANGES = {"policy_loss": (0.0, None), "wrong_action_fraction": (0.0, 1.0), "true_profile_weight": (0.0, 1.0),
          "mixture_tv": (0.0, 1.0)}


class Line(NamedTuple):
    """One metric of one series: its steps ``[T]``, centre line ``[T]`` and band ``[T]`` (None: a line alone)."""

    steps: np.ndarray
    centre: np.ndarray
    low: np.ndarray | None = None
    high: np.ndarray | None = None


def band(values: np.ndarray, kind: str = "clip", value_range: tuple[float | None, float | None] = (None, None)):
    """``values [runs, T] -> (centre, low, high)``, each ``[T]``, over the runs (NaN runs skipped).

    ``kind``: ``"clip"`` mean +/- std (ddof 0) clipped to ``value_range``;
    ``"std"`` the same unclipped; ``"sem"`` mean +/- std (ddof 1) / sqrt(runs);
    ``"iqr"`` the median and the 25th and 75th percentiles.
    """
    if kind not in BANDS:
        raise ValueError(f"band: {kind!r} is not allowed; allowed: {', '.join(BANDS)}")
    values = np.asarray(values, np.float64)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN columns and single runs give NaN quietly
        if kind == "iqr":
            low, centre, high = np.nanpercentile(values, [25, 50, 75], axis=0)
            return centre, low, high
        centre = np.nanmean(values, axis=0)
        if kind == "sem":
            spread = np.nanstd(values, axis=0, ddof=1) / np.sqrt(np.sum(np.isfinite(values), axis=0))
        else:
            spread = np.nanstd(values, axis=0)
    low, high = centre - spread, centre + spread
    if kind == "clip":
        lower, upper = value_range
        low = low if lower is None else np.maximum(low, lower)
        high = high if upper is None else np.minimum(high, upper)
    return centre, low, high


def _panels(symbols: str) -> tuple[tuple[tuple[str, str | None], ...], ...]:
    """The three panels, each its ``(metric, axis label)`` pairs (the first banded, the others dashed lines)."""
    if symbols not in SYMBOL_PANELS:
        raise ValueError(f"symbols: {symbols!r} is not allowed; allowed: {', '.join(SYMBOL_PANELS)}")
    return ((PANELS[0],), (PANELS[1],), SYMBOL_PANELS[symbols])


def plot_run(metrics: dict[str, np.ndarray], path: str, *, title: str = "") -> None:
    """Three stacked panels of one run's metrics ``[steps + 1]`` (NaN steps skipped), saved to ``path``."""
    lines = {}
    for name, _ in PANELS:
        values = np.asarray(metrics[name], float)
        steps = np.nonzero(np.isfinite(values))[0]
        lines[name] = Line(steps, values[steps])
    plot_figure({"": lines}, path, title=title)


def figure_series(metrics: dict[str, np.ndarray], conditions: list[dict], *, figure: int, profile: int,
                  strategy: str | None = None, band_kind: str = "clip", symbols: str = "all",
                  n_unknown: int | None = None) -> dict[str, dict[str, Line]]:
    """What Figure 2 or 3 draws: ``{line label: {metric: Line}}`` over runs.

    Figure 2 is one condition (``profile``, ``strategy``); Figure 3 every
    strategy of ``profile`` on the same axes. Steps where no run has a value
    (``metric_every > 1``) are left out. ``band_kind`` is one of ``BANDS``;
    ``symbols`` picks the third panel (``SYMBOL_PANELS``: under ``"heard"``,
    ``heard_symbols_correct`` with its band and ``heard_symbols`` as a line;
    under ``"distinguishable"`` the same two over the distinguishable words);
    ``n_unknown`` bounds the symbol counts' clipped bands from above.
    """
    if figure not in (2, 3):
        raise ValueError(f"figure must be 2 or 3, got {figure!r}")
    if band_kind not in BANDS:
        raise ValueError(f"band: {band_kind!r} is not allowed; allowed: {', '.join(BANDS)}")
    panels = _panels(symbols)
    missing = [name for panel in panels for name, _ in panel if name not in metrics]
    if missing:
        hint = (" or add them with benchmarks/heard_distinguishable.py of commit 64835b7"
                if symbols == "distinguishable" else "")
        raise ValueError(f"the sweep has no {', '.join(missing)} (it predates them); use symbols='all'{hint}")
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
        for panel in panels:
            for k, (name, _) in enumerate(panel):
                values = np.asarray(metrics[name][i], float)  # [runs, steps + 1]
                keep = np.isfinite(values).any(axis=0)
                value_range = RANGES.get(name, (0.0, None if n_unknown is None else float(n_unknown)))
                centre, low, high = band(values[:, keep], band_kind, value_range)
                steps = np.nonzero(keep)[0]
                lines[name] = Line(steps, centre, low, high) if k == 0 else Line(steps, centre)
        series[conditions[i]["strategy"]] = lines
    return series


def plot_figure(series, path: str, *, title: str = "", symbols: str | None = None) -> None:
    """Three stacked panels, a centre line and its band per series, saved to ``path``.

    ``series`` is ``{label: {metric: Line}}`` (``figure_series``); a Line without
    a band is drawn as a line alone, and a panel's second metric dashed. The
    third panel is the symbols panel ``symbols`` picks (default: what ``series``
    holds). A legend appears when series are labelled.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if symbols is None:
        first = next(iter(series.values()), {})
        symbols = next((kind for kind, panel in SYMBOL_PANELS.items() if all(name in first for name, _ in panel)),
                       "all")
    panels = _panels(symbols)
    fig, axes = plt.subplots(len(panels), 1, figsize=(7.5, 7.5), sharex=True)
    for (label, lines), colour in zip(series.items(), ("tab:blue", "tab:orange", "tab:green", "tab:red")):
        for ax, panel in zip(axes, panels):
            for k, (name, _) in enumerate(panel):
                line = Line(*lines[name])
                ax.plot(line.steps, line.centre, color=colour, linestyle="-" if k == 0 else "--",
                        label=(label or None) if k == 0 else None)
                if line.low is not None:
                    ax.fill_between(line.steps, line.low, line.high, color=colour, alpha=0.2)
            ax.set_ylabel(panel[0][1], fontsize=9)
            ax.grid(alpha=0.3)
    if any(series):
        axes[0].legend(loc="best")
    axes[-1].set_xlabel("interaction step")
    if title:
        axes[0].set_title(title, fontsize=10, wrap=True)  # a long title (the band named) stays on the page
    fig.tight_layout()
    fig.savefig(make_parent(path), dpi=100)
    plt.close(fig)
