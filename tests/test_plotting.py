"""Figures 2 and 3: the data handed to matplotlib, and the PNG written."""

import json
import struct

import numpy as np
import pytest

from birl_jax.cli import main
from birl_jax.metrics import METRIC_NAMES
from birl_jax.plotting import PANELS, figure_series


def _fake_sweep(tmp_path):
    rng = np.random.default_rng(0)
    metrics = {name: rng.random((4, 5, 11)).astype(np.float32) for name in METRIC_NAMES}
    metrics["policy_loss"][:, :, 3] = np.nan  # a step without metrics
    conditions = [{"profile": p, "strategy": s} for p in (3, 5) for s in ("active", "random")]
    np.savez(tmp_path / "metrics.npz", **metrics)
    (tmp_path / "conditions.json").write_text(json.dumps(conditions))
    return metrics, conditions


def test_figure_series_are_the_means_and_stds_over_runs(tmp_path):
    metrics, conditions = _fake_sweep(tmp_path)
    fig3 = figure_series(metrics, conditions, figure=3, profile=5)
    assert list(fig3) == ["active", "random"]
    steps, mean, std = fig3["random"]["true_profile_weight"]
    np.testing.assert_allclose(mean, metrics["true_profile_weight"][3].mean(0), rtol=1e-6)
    np.testing.assert_allclose(std, metrics["true_profile_weight"][3].std(0), rtol=1e-5)
    steps, mean, _ = fig3["active"]["policy_loss"]
    assert 3 not in steps.tolist() and len(steps) == 10
    fig2 = figure_series(metrics, conditions, figure=2, profile=3, strategy="random")
    assert list(fig2) == ["random"] and set(fig2["random"]) == {name for name, _ in PANELS}
    with pytest.raises(ValueError, match="no condition with profile 7"):
        figure_series(metrics, conditions, figure=2, profile=7)


def test_plot_command_writes_a_png_of_the_expected_size(tmp_path, capsys):
    _fake_sweep(tmp_path)
    out = tmp_path / "fig.png"
    assert main(["plot", str(tmp_path), "--out", str(out), "--figure", "3", "--profile", "5"]) == 0
    header = out.read_bytes()[:24]
    assert header[:8] == b"\x89PNG\r\n\x1a\n"
    assert struct.unpack(">II", header[16:24]) == (600, 700)
    assert main(["plot", str(tmp_path / "missing"), "--out", str(out)]) == 2
    assert "cannot read a sweep" in capsys.readouterr().err
