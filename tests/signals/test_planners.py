"""Planners: each bonus against loops in NumPy on tiny worlds, the planner's value iteration against a reference
solver, the switch to exploitation once confident, and the planners through sessions and the sweep command."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from birl_jax.cli import main
from birl_jax.mdp import q_iteration
from birl_jax.runner import run_batch
from birl_jax.signals import datasets, planners
from birl_jax.signals.session import SignalsConfig, _choose_action, make_likelihood, make_planner
from birl_jax.signals.sweep import make_conditions, signals_runner
from birl_jax.signals.worlds import GAMMA, gridworld, world_from_arrays

EASY = "synthetic:d=2,quality=0.99-1.0"


def _labels_by_hand(frame: str, optimal: np.ndarray, alpha: float) -> np.ndarray:
    """``W[h, s, a, c]`` by loops: the frames' definitions written out again."""
    num_hyp, num_states, num_actions = optimal.shape
    count = 2 if frame == "feedback" else 4
    labels = np.zeros((num_hyp, num_states, num_actions, count))
    for h in range(num_hyp):
        for s in range(num_states):
            for a in range(num_actions):
                if frame == "feedback":
                    p = np.array([1.0, 0.0]) if optimal[h, s, a] else np.array([0.0, 1.0])
                else:
                    moves = optimal[h, s, :4].astype(float)
                    p = moves / moves.sum() if moves.sum() else np.full(4, 0.25)
                labels[h, s, a] = (1 - alpha) * p + alpha * (1 - p) / (count - 1)
    return labels


def _random_case(seed: int, frame: str, num_hyp=3, num_states=4, num_actions=5, samples=6):
    rng = np.random.default_rng(seed)
    optimal = rng.random((num_hyp, num_states, num_actions)) < 0.4
    optimal[..., 0] |= ~optimal.any(-1)  # at least one optimal action
    probs = rng.dirichlet(np.ones(num_hyp))
    count = 2 if frame == "feedback" else 4
    predicted = rng.dirichlet(np.ones(count), size=(samples, num_hyp))
    mask = (rng.random(samples) < 0.7).astype(float)
    return optimal, probs, predicted, mask


@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 10_000), frame=st.sampled_from(["feedback", "guidance"]), alpha=st.sampled_from([0.0, 0.1]))
def test_the_bonuses_equal_loops_in_numpy(seed, frame, alpha):
    optimal, probs, predicted, mask = _random_case(seed, frame)
    labels = _labels_by_hand(frame, optimal, alpha)
    num_hyp, num_states, num_actions, _ = labels.shape
    task = np.zeros((num_states, num_actions))
    signal = np.zeros((num_states, num_actions))
    for s in range(num_states):
        for a in range(num_actions):
            vote = sum(probs[h] * labels[h, s, a] for h in range(num_hyp))
            task[s, a] = -sum(v * np.log(v) for v in vote if v > 0)
            for n in range(len(mask)):
                match = np.array([labels[h, s, a] @ predicted[n, h] for h in range(num_hyp)])
                mean = probs @ match
                signal[s, a] += mask[n] * (probs @ (match - mean) ** 2)
    with jax.enable_x64(True):
        tables = planners.plan_tables(frame, optimal, alpha, None, jnp.float64)
        got_task = planners.task_uncertainty(tables, jnp.asarray(probs))
        got_signal = planners.signal_uncertainty(tables, jnp.asarray(probs), jnp.asarray(predicted),
                                                 jnp.asarray(mask))
    np.testing.assert_allclose(np.asarray(got_task).reshape(num_states, num_actions), task, atol=1e-12)
    np.testing.assert_allclose(np.asarray(got_signal).reshape(num_states, num_actions), signal, atol=1e-12)


def test_the_signal_bonus_in_float32_is_close_to_float64():
    optimal, probs, predicted, mask = _random_case(7, "feedback", num_hyp=25, num_states=25, samples=20)
    exact = planners.signal_uncertainty(planners.plan_tables("feedback", optimal, 0.01, None, jnp.float32),
                                        jnp.asarray(probs, jnp.float32), jnp.asarray(predicted, jnp.float32),
                                        jnp.asarray(mask, jnp.float32))
    with jax.enable_x64(True):
        reference = planners.signal_uncertainty(planners.plan_tables("feedback", optimal, 0.01, None, jnp.float64),
                                                jnp.asarray(probs), jnp.asarray(predicted), jnp.asarray(mask))
    np.testing.assert_allclose(np.asarray(exact), np.asarray(reference), atol=1e-5)


def _value_iteration_by_hand(bonus: np.ndarray, next_state: np.ndarray, gamma: float) -> np.ndarray:
    q = np.zeros_like(bonus)
    for _ in range(5000):
        new = np.empty_like(q)
        for s in range(bonus.shape[0]):
            for a in range(bonus.shape[1]):
                new[s, a] = bonus[s, a] + gamma * q[next_state[s, a]].max()
        if np.abs(new - q).max() < 1e-13:
            return new
        q = new
    raise AssertionError("no convergence")


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_planner_s_value_iteration_equals_a_reference_solver(seed):
    rng = np.random.default_rng(seed)
    next_state = rng.integers(0, 6, size=(6, 3))
    bonus = rng.random((6, 3)) * (rng.random((6, 3)) < 0.5)
    with jax.enable_x64(True):
        q = np.asarray(q_iteration(jnp.asarray(bonus), jnp.asarray(next_state), GAMMA, tol=1e-12))
    np.testing.assert_allclose(q, _value_iteration_by_hand(bonus, next_state, GAMMA), rtol=1e-9)
    q32 = np.asarray(q_iteration(jnp.asarray(bonus, jnp.float32), jnp.asarray(next_state), GAMMA))
    np.testing.assert_allclose(q32, _value_iteration_by_hand(bonus, next_state, GAMMA), rtol=2e-4, atol=1e-5)


def test_goal_proximity_is_the_discount_to_the_power_of_the_distance():
    world = gridworld(3)
    by_hand = np.zeros((world.num_hypotheses, world.num_states, world.num_actions))
    for h in range(world.num_hypotheses):  # the hypotheses' values: reward 1 a step in the goal state
        reward = (np.arange(world.num_states) == h).astype(float)
        by_hand[h] = _value_iteration_by_hand(np.repeat(reward[:, None], 5, 1), world.next_state, GAMMA)
    np.testing.assert_allclose(world.q_values, by_hand, rtol=1e-5)
    rows, cols = np.arange(9) % 3, np.arange(9) // 3  # Manhattan distances on the open grid
    distance = np.abs(rows[:, None] - rows[None, :]) + np.abs(cols[:, None] - cols[None, :])
    probs = np.random.default_rng(0).dirichlet(np.ones(world.num_hypotheses))
    tables = planners.plan_tables("feedback", world.optimal, 0.1, world.q_values)
    np.testing.assert_allclose(np.asarray(tables.proximity), GAMMA ** distance, rtol=1e-5)
    np.testing.assert_allclose(np.asarray(planners.goal_proximity(tables, jnp.asarray(probs, jnp.float32))),
                               probs @ GAMMA ** distance, rtol=1e-5)


def test_best_action_breaks_ties_uniformly():
    q_here = jnp.asarray([1.0, 3.0, 3.0, 0.0])
    picks = jax.vmap(lambda k: planners.best_action(k, q_here))(jax.random.split(jax.random.key(0), 400))
    counts = np.bincount(np.asarray(picks), minlength=4)
    assert counts[0] == counts[3] == 0 and 150 < counts[1] < 250


@pytest.mark.parametrize("planner", planners.BONUS_PLANNERS)
def test_a_bonus_planner_switches_to_the_identified_task_once_confident(planner):
    config = SignalsConfig(signals=EASY, planner=planner)
    planner = make_planner(config, make_likelihood(config))
    optimal_here = jnp.asarray([[True, False, False], [False, False, True]])  # hypothesis 1: action 2
    q_here = jnp.asarray([5.0, 0.0, 0.0])  # the bonus says action 0
    keys = jax.random.split(jax.random.key(0), 3)
    assert int(_choose_action(planner, keys, optimal_here, 1, True, True, q_here)) == 2  # identified: its policy
    assert int(_choose_action(planner, keys, optimal_here, 1, False, True, q_here)) == 0  # exploring: the bonus's
    randoms = {int(_choose_action(planner, jax.random.split(k, 3), optimal_here, 1, False, False, q_here))
               for k in jax.random.split(jax.random.key(1), 30)}
    assert randoms == {0, 1, 2}  # before init_steps: at random


@pytest.fixture(scope="module")
def easy():
    return datasets.load_signals(EASY, 2)


@pytest.mark.parametrize("planner", planners.BONUS_PLANNERS)
def test_bonus_planner_sessions_learn_and_are_the_same_alone_and_in_a_batch(easy, planner):
    world = world_from_arrays(gridworld(4).next_state, goals=np.arange(16))
    config = SignalsConfig(signals=EASY, planner=planner, steps=60, init_steps=10, learner_alpha=0.01,
                           likelihood="simple", batch_runs=2)
    runner = signals_runner(world, easy, config)
    batch = run_batch(runner, 0, np.arange(4))
    alone = run_batch(runner, 0, [3])
    for name, value in alone.metrics.items():
        np.testing.assert_array_equal(value[0], batch.metrics[name][3])
    assert batch.metrics["tasks_right"][:, -1].sum() >= 4 and batch.metrics["tasks_wrong"][:, -1].sum() == 0


def test_planner_conditions_and_their_errors(tmp_path, capsys):
    assert make_conditions(["epsilon-greedy:0.5", "greedy"], [0], ["simple"]) == [
        {"planner": "epsilon-greedy", "planner_epsilon": 0.5, "calibration": 0, "likelihood": "simple"},
        {"planner": "greedy", "calibration": 0, "likelihood": "simple"}]
    base = ["sweep", "--task", "gridworld:3", "--signals", EASY, "--runs", "2", "--steps", "20", "--out"]
    for planners_flag, message in (("greedy,teleport", "'teleport' is not a planner"),
                                   ("greedy:0.5", "only epsilon-greedy takes a value"),
                                   ("epsilon-greedy:2", "the epsilon must be a number in [0, 1]"),
                                   ("greedy,greedy", "each value at most once")):
        assert main([*base, str(tmp_path / "bad"), "--planners", planners_flag]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "--planners" in err[0] and message in err[0]
        assert not (tmp_path / "bad").exists()
    out = tmp_path / "sweep"
    assert main([*base, str(out), "--planners", "random,epsilon-greedy:0.5,signal-uncertainty"]) == 0
    conditions = json.loads((out / "conditions.json").read_text())
    assert [c["planner"] for c in conditions] == ["random", "epsilon-greedy", "signal-uncertainty"]
    assert conditions[1]["planner_epsilon"] == 0.5
    capsys.readouterr()
    assert main(["summary", str(out)]) == 0
    out_text = capsys.readouterr().out
    assert "| epsilon-greedy 0.5, self-calibrating, matching |" in out_text
    assert "| signal-uncertainty, self-calibrating, matching |" in out_text

    # several worlds in one sweep: each condition names its task, worlds outermost; comparisons per world
    both = tmp_path / "worlds"
    args = [*base, str(both), "--planners", "random,signal-uncertainty"]  # gridworld:3's: compiled above
    args[args.index("gridworld:3")] = "gridworld:3,gridworld:2"
    assert main(args) == 0
    conditions = json.loads((both / "conditions.json").read_text())
    assert [(c["task"], c["planner"]) for c in conditions] == [
        ("gridworld:3", "random"), ("gridworld:3", "signal-uncertainty"),
        ("gridworld:2", "random"), ("gridworld:2", "signal-uncertainty")]
    assert np.load(both / "metrics.npz")["tasks_right"].shape == (4, 2, 21)
    capsys.readouterr()
    assert main(["summary", str(both), "--compare", "signal-uncertainty,random", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)["comparison"]["rows"]
    assert [row["task"] for row in rows] == ["gridworld:3", "gridworld:2"] and rows[0]["pairs"] == 2
    assert main(["run", "--task", "gridworld:3,gridworld:2", "--signals", EASY, "--steps", "5"]) == 2
    assert "--task: one world here" in capsys.readouterr().err


def test_the_first_sweeps_configurations_read_as_planners():
    config = SignalsConfig.from_dict({"signals": EASY, "strategy": "egreedy", "greedy_epsilon": 0.5})
    assert (config.planner, config.planner_epsilon) == ("epsilon-greedy", 0.5)
