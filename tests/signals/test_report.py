"""A signal sweep's report against hand counts: first targets and how often a confident identification was right."""

import numpy as np
import pytest

from birl_jax.signals.report import first_targets, reliability, summarize_signals, summary_markdown
from birl_jax.stats import wilson_interval


def test_first_targets_and_reliability_by_hand():
    # 3 runs x 5 steps of cumulative counts: a right first task at step 2, a wrong one at step 1, none
    right = np.asarray([[0, 0, 1, 1, 2], [0, 0, 0, 1, 1], [0, 0, 0, 0, 0]])
    wrong = np.asarray([[0, 0, 0, 0, 0], [0, 1, 1, 1, 1], [0, 0, 0, 0, 0]])
    steps, first_right = first_targets(right, wrong)
    assert steps.tolist() == [2, 1, -1] and first_right.tolist() == [True, False, False]
    out = reliability(right[:, -1], wrong[:, -1])
    assert (out["tasks"], out["right"], out["share_right"]) == (4, 3, 0.75)
    assert out["share_right_ci95"] == pytest.approx(list(wilson_interval(3, 4)))
    assert reliability(np.zeros(2), np.zeros(2))["share_right"] is None  # no identification: no share

    metrics = {"tasks_right": right[None], "tasks_wrong": wrong[None], "decoder_accuracy": np.full((1, 3, 5), 0.5)}
    rows = summarize_signals(metrics, [{"planner": "signal-and-goal", "calibration": 0, "likelihood": "simple"}],
                             [4])
    assert rows[0]["identified"]["right"] == 3 and rows[0]["wrong_total"] == 1
    assert "3/4 (" in summary_markdown(rows, [4])
