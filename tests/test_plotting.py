"""Figures 2 and 3: the data handed to matplotlib, and the PNG written."""

import json
import struct

import numpy as np
import pytest

from birl_jax.cli import main
from birl_jax.metrics import METRIC_NAMES
from birl_jax.plotting import BANDS, PANELS, band, figure_series, plot_figure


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
    steps, mean, low, high = fig3["random"]["true_profile_weight"]
    values = metrics["true_profile_weight"][3].astype(np.float64)
    np.testing.assert_allclose(mean, values.mean(0), rtol=1e-6)
    np.testing.assert_allclose(low, np.maximum(values.mean(0) - values.std(0), 0), rtol=1e-5)
    np.testing.assert_allclose(high, np.minimum(values.mean(0) + values.std(0), 1), rtol=1e-5)
    steps, mean, _, _ = fig3["active"]["policy_loss"]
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
    assert struct.unpack(">II", header[16:24]) == (750, 750)
    assert main(["plot", str(tmp_path / "missing"), "--out", str(out)]) == 2
    assert "cannot read a sweep" in capsys.readouterr().err


# Five runs of three steps: losses with one outlier (mean - std < 0), weights near 1 (mean + std > 1).
LOSS = np.asarray([[0.0, 0.0, 0.0], [0.0, 0.0, 0.1], [0.0, 0.2, 0.0], [0.0, 0.0, 0.0], [4.0, 3.0, 2.0]])
WEIGHT = np.asarray([[1.0, 1.0, 1.0], [1.0, 1.0, 0.9], [0.2, 1.0, 1.0], [1.0, 0.5, 1.0], [1.0, 1.0, 1.0]])


def _by_hand(values, kind, upper):
    mean, std = values.mean(0), values.std(0)
    if kind == "iqr":
        return np.median(values, 0), np.percentile(values, 25, 0), np.percentile(values, 75, 0)
    if kind == "sem":
        sem = values.std(0, ddof=1) / np.sqrt(len(values))
        return mean, mean - sem, mean + sem
    if kind == "std":
        return mean, mean - std, mean + std
    return mean, np.maximum(mean - std, 0.0), mean + std if upper is None else np.minimum(mean + std, upper)


@pytest.mark.parametrize("kind", BANDS)
def test_each_band_kind_is_what_matplotlib_is_handed(kind, tmp_path, monkeypatch):
    """The (steps, low, high) of every ``fill_between`` call and the centre of every line, per band kind,
    against NumPy by hand: only the unclipped std band leaves [0, inf) for the loss and [0, 1] for the weight."""
    import matplotlib.axes

    handed = {"fill": [], "line": []}
    real_fill, real_plot = matplotlib.axes.Axes.fill_between, matplotlib.axes.Axes.plot
    monkeypatch.setattr(matplotlib.axes.Axes, "fill_between",
                        lambda self, x, low, high, **kw: handed["fill"].append((x, low, high)) or real_fill(
                            self, x, low, high, **kw))
    monkeypatch.setattr(matplotlib.axes.Axes, "plot",
                        lambda self, x, y, **kw: handed["line"].append((x, y)) or real_plot(self, x, y, **kw))
    symbols = np.asarray([[0, 1, 2], [0, 2, 3], [0, 1, 3], [0, 0, 2], [0, 3, 3]], np.float64)
    metrics = {"policy_loss": LOSS[None], "true_profile_weight": WEIGHT[None], "symbols_correct": symbols[None]}
    series = figure_series(metrics, [{"profile": 3, "strategy": "active"}], figure=2, profile=3, band_kind=kind,
                           n_unknown=3)
    plot_figure(series, str(tmp_path / "fig.png"))
    assert len(handed["fill"]) == len(handed["line"]) == 3
    for (x, low, high), (_, centre), values, upper in zip(handed["fill"], handed["line"], (LOSS, WEIGHT, symbols),
                                                          (None, 1.0, 3.0)):
        expected = _by_hand(values, kind, upper)
        np.testing.assert_array_equal(x, [0, 1, 2])
        for got, want in zip((centre, low, high), expected):
            np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
    low_loss, high_weight = handed["fill"][0][1], handed["fill"][1][2]
    assert (low_loss.min() < 0 or high_weight.max() > 1) == (kind == "std")


def test_band_refuses_an_unknown_kind():
    with pytest.raises(ValueError, match="allowed: clip, std, sem, iqr"):
        band(LOSS, "minmax")


def test_heard_symbols_panel(tmp_path, capsys):
    """--symbols heard draws heard_symbols_correct with its band and heard_symbols as a dashed line."""
    metrics, conditions = _fake_sweep(tmp_path)
    series = figure_series(metrics, conditions, figure=3, profile=3, symbols="heard", band_kind="iqr")
    lines = series["active"]
    assert "symbols_correct" not in lines and lines["heard_symbols"].low is None
    np.testing.assert_allclose(lines["heard_symbols_correct"].centre, np.median(metrics["heard_symbols_correct"][0], 0),
                               rtol=1e-6)
    out = tmp_path / "heard.png"
    assert main(["plot", str(tmp_path), "--out", str(out), "--symbols", "heard", "--band", "sem"]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert main(["plot", str(tmp_path), "--out", str(out), "--band", "minmax"]) == 2
    assert "--band: 'minmax' is not allowed; allowed: clip, std, sem, iqr" in capsys.readouterr().err
    old = {name: value for name, value in metrics.items() if not name.startswith("heard")}
    with pytest.raises(ValueError, match="has no heard_symbols_correct, heard_symbols"):
        figure_series(old, conditions, figure=3, profile=3, symbols="heard")


def test_distinguishable_symbols_panel(tmp_path):
    """--symbols distinguishable draws heard_distinguishable_symbols_correct with its band and
    heard_distinguishable_symbols as a dashed line; a sweep without them is refused, naming them."""
    metrics, conditions = _fake_sweep(tmp_path)
    series = figure_series(metrics, conditions, figure=2, profile=5, strategy="random", symbols="distinguishable",
                           band_kind="std")
    lines = series["random"]
    assert "heard_symbols" not in lines and lines["heard_distinguishable_symbols"].low is None
    values = metrics["heard_distinguishable_symbols_correct"][3].astype(np.float64)
    np.testing.assert_allclose(lines["heard_distinguishable_symbols_correct"].centre, values.mean(0), rtol=1e-6)
    np.testing.assert_allclose(lines["heard_distinguishable_symbols_correct"].high, values.mean(0) + values.std(0),
                               rtol=1e-6)
    out = tmp_path / "distinguishable.png"
    assert main(["plot", str(tmp_path), "--out", str(out), "--symbols", "distinguishable"]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    old = {name: value for name, value in metrics.items() if "distinguishable" not in name}
    with pytest.raises(ValueError, match="has no heard_distinguishable_symbols_correct, heard_distinguishable_symbols"):
        figure_series(old, conditions, figure=3, profile=3, symbols="distinguishable")
