"""Figures of the paper: metric curves over interaction steps (matplotlib, Agg, imported lazily)."""

from __future__ import annotations

import numpy as np

__all__ = ["PANELS", "plot_run"]

# (metric, axis label) of the paper's three panels: policy loss, the true feedback model, the symbols.
PANELS = (
    ("policy_loss", "policy loss"),
    ("true_profile_weight", "weight of the true profile"),
    ("symbols_correct", "correctly assigned symbols"),
)


def plot_run(metrics: dict[str, np.ndarray], path: str, *, title: str = "") -> None:
    """Three stacked panels of one run's metrics ``[steps + 1]`` (NaN steps skipped), saved to ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(PANELS), 1, figsize=(6, 7), sharex=True)
    for ax, (name, label) in zip(axes, PANELS):
        values = np.asarray(metrics[name], float)
        steps = np.arange(values.shape[-1])
        keep = np.isfinite(values)
        ax.plot(steps[keep], values[keep])
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("interaction step")
    if title:
        axes[0].set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
