"""Summary tables of a sweep, against hand-computed means."""

import json

import numpy as np
import pytest

from birl_jax.cli import main
from birl_jax.metrics import METRIC_NAMES
from birl_jax.report import markdown_table, steps_to_solve, summarize

CONDITIONS = [{"profile": 3, "strategy": "active"}, {"profile": 3, "strategy": "random"}]


def _metrics():
    metrics = {name: np.zeros((2, 3, 5), np.float32) for name in METRIC_NAMES}
    metrics["policy_loss"][0, :, 4] = [0.0, 0.005, 0.5]  # 2 of 3 solved at step 4
    metrics["true_profile_weight"][1, :, 2] = [0.2, 0.4, 0.9]
    return metrics


def test_summarize_by_hand():
    rows = summarize(_metrics(), CONDITIONS, [2, 4])
    assert [(r["profile"], r["strategy"], r["runs"]) for r in rows] == [(3, "active", 3), (3, "random", 3)]
    assert rows[0]["solved"] == {2: 1.0, 4: pytest.approx(2 / 3)}
    mean, std = rows[1]["true_profile_weight"][2]
    assert mean == pytest.approx(0.5) and std == pytest.approx(np.std([0.2, 0.4, 0.9]))
    assert rows[0]["policy_loss"][4][0] == pytest.approx(0.505 / 3, rel=1e-6)
    with pytest.raises(ValueError, match=r"steps \[5\] are outside the sweep's 0..4"):
        summarize(_metrics(), CONDITIONS, [5])


def test_markdown_table():
    rows = summarize(_metrics(), CONDITIONS, [2, 4])
    assert markdown_table(rows, "solved").splitlines() == [
        "| profile | strategy | runs | step 2 | step 4 |", "|---|---|---|---|---|",
        "| 3 | active | 3 | 1.00 [0.44, 1.00] | 0.67 [0.21, 0.94] |",
        "| 3 | random | 3 | 1.00 [0.44, 1.00] | 1.00 [0.44, 1.00] |"]
    assert markdown_table(rows, "true_profile_weight").splitlines()[3] == "| 3 | random | 3 | 0.50 ± 0.29 | 0.00 ± 0.00 |"


def test_summary_command(tmp_path, capsys):
    np.savez(tmp_path / "metrics.npz", **_metrics())
    (tmp_path / "conditions.json").write_text(json.dumps(CONDITIONS))
    (tmp_path / "config.json").write_text("{}")
    assert main(["summary", str(tmp_path), "--steps", "2,4"]) == 0
    out = capsys.readouterr().out
    assert "| 3 | active | 3 | 1.00 [0.44, 1.00] | 0.67 [0.21, 0.94] |" in out and "true_profile_weight, mean ± std" in out
    assert main(["summary", str(tmp_path), "--steps", "9"]) == 2
    assert "--steps: steps [9] are outside" in capsys.readouterr().err
    assert main(["summary", str(tmp_path / "none")]) == 2
    assert "not a finished sweep" in capsys.readouterr().err


def test_steps_to_solve_by_hand():
    nan = np.nan
    loss = np.array([[1.0, 0.0, 0.5, 0.0, 0.0],   # solved from step 3 (it relapsed at 2)
                     [0.0, 0.0, 0.0, 0.0, 0.0],   # solved from the start
                     [1.0, 0.0, 0.0, 0.0, 0.5],   # not solved at the end
                     [1.0, nan, 0.0, nan, 0.0]])  # metric_every=2: solved from step 2
    np.testing.assert_array_equal(steps_to_solve(loss), [3, 0, -1, 2])
    rows = summarize(_metrics(), CONDITIONS, [4])
    assert rows[0]["steps_to_solve"] == (0.0, 1) and rows[1]["steps_to_solve"] == (0.0, 0)
    assert markdown_table(rows, "steps_to_solve").splitlines()[2] == "| 3 | active | 3 | 0.0 | 1 |"


def test_paired_event_steps_pairs_conditions_that_differ_only_in_the_compared_field():
    from birl_jax.report import paired_event_steps

    conditions = [{"profile": 3, "strategy": "active"}, {"profile": 3, "strategy": "random"},
                  {"profile": 5, "strategy": "active"}, {"profile": 7, "strategy": "active"},
                  {"profile": 7, "strategy": "random"}]
    steps = {0: np.array([4, -1]), 1: np.array([9, 2]), 2: np.array([1, 1]), 3: np.array([-1, -1]),
             4: np.array([3, 8])}
    pairs = paired_event_steps(conditions, ("random", "active"), lambda c: c["strategy"], ("strategy",),
                               steps.__getitem__, horizon=11)
    assert [c for c, _ in pairs] == [0, 3]  # profile 5 has no random condition; groups in condition order
    (_, (first, second)), (_, (first7, second7)) = pairs
    np.testing.assert_array_equal(first, [9, 2])  # the pair's order, not the conditions'
    np.testing.assert_array_equal(second, [4, 11])  # no event: the horizon
    np.testing.assert_array_equal(second7, [11, 11])
    assert paired_event_steps(conditions, ("random", "plan"), lambda c: c["strategy"], ("strategy",),
                              steps.__getitem__, horizon=11) == []
