"""The active criteria and the run metrics against numbers worked out by hand."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from birl_jax.acquisition import choose_query, entropy, mutual_information, policy_cache
from birl_jax.metrics import make_truth, run_metrics
from birl_jax.tasks import chain
from birl_jax.teacher import pure_mixture

LN2 = math.log(2)

# Optimal-action masks [N particles, Q query states, A = 3 actions] and the particles' weights.
MASKS = np.asarray([
    [[1, 0, 0], [1, 1, 0], [1, 0, 0]],
    [[0, 1, 1], [1, 1, 0], [1, 0, 0]],
    [[0, 1, 1], [1, 1, 0], [0, 0, 1]],
], bool)


@pytest.mark.parametrize("weights, mi, ent", [
    # state 0: pi_1 = (1, 0, 0), pi_2 = pi_3 = (0, 1/2, 1/2); with weights (1/2, 1/4, 1/4) the mean is
    # (1/2, 1/4, 1/4): H = 1.5 ln 2, sum_i w_i H(pi_i) = 0.5 ln 2, so MI = ln 2.
    # state 1: the same tie {0, 1} in every particle: MI 0, entropy ln 2.
    # state 2: (1, 0, 0) with weight 3/4 against (0, 0, 1): MI = H = H(3/4) (deterministic policies).
    ((0.5, 0.25, 0.25), (LN2, 0.0, -(0.75 * math.log(0.75) + 0.25 * math.log(0.25))),
     (1.5 * LN2, LN2, -(0.75 * math.log(0.75) + 0.25 * math.log(0.25)))),
    # one particle holds all the weight: no disagreement anywhere; the entropy is that particle's own.
    ((0.0, 0.0, 1.0), (0.0, 0.0, 0.0), (LN2, LN2, 0.0)),
])
def test_criteria_by_hand(weights, mi, ent):
    w = jnp.asarray(weights, jnp.float32)
    np.testing.assert_allclose(mutual_information(jnp.asarray(MASKS), w), mi, atol=1e-6)
    np.testing.assert_allclose(entropy(jnp.asarray(MASKS), w), ent, atol=1e-6)


def test_the_query_cache_holds_each_policy_and_its_entropy():
    """A slot's cached policy is uniform over its optimal actions, and its entropy ``-sum p log p`` (in NumPy)."""
    masks = np.random.default_rng(0).random((30, 5, 7)) < 0.4
    masks[np.arange(30), :, np.arange(30) % 7] = True  # at least one optimal action
    cache = policy_cache(jnp.asarray(masks))
    policies = masks / masks.sum(-1, keepdims=True)
    np.testing.assert_allclose(cache.policies, policies, rtol=1e-6)
    with np.errstate(divide="ignore", invalid="ignore"):
        expected = -np.sum(np.where(masks, policies * np.log(policies), 0.0), axis=-1)
    np.testing.assert_allclose(cache.entropies, expected, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("num_slots, positive", [(150, 70), (40, 0)])  # two chunks, the last shifted; none
def test_weighted_sum_reads_only_the_weighted_slots_and_equals_the_dense_sum(num_slots, positive):
    """Chunks of 64 slots of positive weight, the last shifted back: the dense ``w @ x`` in float64."""
    from birl_jax.acquisition import weighted_sum

    rng = np.random.default_rng(num_slots + positive)
    weights = np.zeros(num_slots, np.float32)  # the weighted slots spread over the array
    weights[rng.choice(num_slots, positive, replace=False)] = rng.random(positive)
    values = (rng.random((num_slots, 5, 3)).astype(np.float32), rng.random(num_slots) > 0.5)
    out = jax.jit(weighted_sum)(jnp.asarray(weights), jax.tree.map(jnp.asarray, values))
    for got, x in zip(out, values):
        expected = np.tensordot(weights.astype(np.float64), x.astype(np.float64), axes=1)
        np.testing.assert_allclose(np.asarray(got), expected, rtol=1e-5, atol=1e-6)


def test_active_query_asks_where_the_particles_disagree():
    """The masks above as Q-values (1 on optimal actions): MI is highest at query state 0; the entropy
    criterion asks at its own argmax (with equal weights: state 0, ln 3, over state 1's shared tie, ln 2)."""
    q_values = jnp.asarray(MASKS, jnp.float32)  # [N, S = Q, A]
    states = jnp.arange(3, dtype=jnp.int32)
    w = jnp.asarray((0.5, 0.25, 0.25), jnp.float32)
    picks = {int(choose_query(jax.random.key(k), "active", states, q_values, w)) for k in range(20)}
    assert picks == {0}
    flat = jnp.asarray((1 / 3, 1 / 3, 1 / 3), jnp.float32)
    np.testing.assert_allclose(entropy(jnp.asarray(MASKS), flat), [math.log(3), LN2, math.log(3) - 2 / 3 * LN2],
                               atol=1e-6)
    picks = {int(choose_query(jax.random.key(k), "active", states, q_values, flat, criterion="entropy"))
             for k in range(20)}
    assert picks == {0}


def test_run_metrics_by_hand_on_a_chain():
    """chain(5), gamma 0.9, the goal is state 4. The truth scores 0; believing the goal is state 0 sends the
    robot left everywhere: V^pi = (0, 0, 0, 0, 1) against V* = 10 * 0.9**(4 - s), a loss of 39.951 / 5."""
    task = chain(5)
    table = jnp.asarray([0, 3], jnp.int32)
    truth = make_truth(task, task.reward(task.hypothesis(4)), pure_mixture(3), table)
    marginals = jnp.asarray([[0.1, 0.6, 0.1, 0.1, 0.05, 0.05], [0.0, 0.1, 0.2, 0.6, 0.1, 0.0]])  # argmax 1, 3
    mixture = jnp.asarray([0.1, 0.0, 0.7, 0.0, 0.2, 0.0, 0.0, 0.0])
    at_truth = run_metrics(task, truth, task.reward(task.hypothesis(4)), mixture, marginals)
    assert float(at_truth["policy_loss"]) == pytest.approx(0.0, abs=1e-5)
    assert float(at_truth["wrong_action_fraction"]) == 0.0
    assert float(at_truth["true_profile_weight"]) == pytest.approx(0.7)
    assert float(at_truth["mixture_tv"]) == pytest.approx(0.3)
    assert float(at_truth["symbols_correct"]) == 1.0  # word 0 means 0 but reads 1; word 1 means 3 and reads 3
    # profile 3 expresses action names and WRONG: meaning 3 (CORRECT, with A = 3 actions) is not expressible
    assert float(at_truth["identifiable_symbols_correct"]) == 0.0
    wrong = run_metrics(task, truth, task.reward(task.hypothesis(0)), mixture, marginals)
    assert float(wrong["policy_loss"]) == pytest.approx((6.561 + 7.29 + 8.1 + 9 + 9) / 5, rel=1e-4)
    assert float(wrong["wrong_action_fraction"]) == 1.0


def test_warm_metrics_equal_the_from_scratch_ones_along_a_run():
    """The run's metrics (warm-started, to tolerances) against ``run_metrics`` solved from scratch to
    convergence, at several steps of a real run. Values of order 10 carry float32 rounding of about
    ulp / (1 - gamma) = 2e-5 from any fixed-point iteration, hence the absolute tolerance beside 1e-4."""
    import dataclasses

    from birl_jax.experiment import RunConfig, make_run_steps, run_key
    from birl_jax.learner import LearnerConfig, make_learner
    from birl_jax.tasks import object_collecting

    task = object_collecting(size=3, n_classes=2)
    config = RunConfig(learner=LearnerConfig(n_reward=60, reward_moves=15, n_tables=32, n_unknown=3), steps=30)
    config = dataclasses.replace(config, learner=dataclasses.replace(config.learner, max_steps=config.steps))
    pieces = make_run_steps(task, make_learner(task, config.learner), config)
    learner = pieces.learner
    step = jax.jit(pieces.step)
    # the beliefs the metrics are computed from, in one program (eagerly, op by op, a third of the test)
    beliefs = jax.jit(lambda state: (learner.mean_reward(state, task), learner.mixture_mean(state),
                                     learner.meaning_marginals(state)))
    checked = 0
    for run in range(1):
        context, carry, _ = jax.jit(pieces.start)(jax.random.key_data(run_key(0, run)),
                                                      jnp.asarray(pure_mixture(5)))
        for t in range(config.steps):
            carry, (metrics, _, _) = step(context, carry, t)
            if t + 1 not in (1, 3, 10, 20, 30):
                continue
            state = carry.state
            scratch = run_metrics(task, context.truth, *beliefs(state), heard_counts=carry.heard_counts,
                                  solve_iters=1500, eval_iters=1500)
            for name, value in scratch.items():
                if name == "policy_loss":
                    np.testing.assert_allclose(metrics[name], value, rtol=1e-4, atol=1e-4)
                else:
                    assert float(metrics[name]) == float(value), (run, t, name)
            checked += 1
    assert checked == 5


# Table I by hand: what a profile means after a correct and after a wrong action.
TABLE_I = {1: ("A", "A"), 2: ("A", "NONE"), 3: ("A", "WRONG"), 4: ("NONE", "A"), 5: ("NONE", "WRONG"),
           6: ("CORRECT", "A"), 7: ("CORRECT", "NONE"), 8: ("CORRECT", "WRONG")}


def test_heard_symbols_by_hand_on_a_logged_run():
    """Two runs of a noisy (epsilon 0.3) teacher mixing profiles 3 and 7 on chain(5), six unknown words (one
    per meaning): from the logged ``(x, a, g)`` and the truth alone, a word counts as heard when its true
    meaning is one the teacher could have meant (an optimal action's name after a correct action under profile 3, WRONG after a
    wrong one, CORRECT or NONE under profile 7); ``heard_symbols`` counts the words heard 3 times or more,
    ``heard_symbols_correct`` those of them whose most probable meaning is the true one."""
    import dataclasses

    from birl_jax.experiment import RunConfig, make_run_steps, run_key
    from birl_jax.learner import LearnerConfig, make_learner

    task = chain(5)
    config = RunConfig(learner=LearnerConfig(n_reward=20, n_tables=16, n_unknown=6), steps=30, teacher_epsilon=0.3)
    config = dataclasses.replace(config, learner=dataclasses.replace(config.learner, max_steps=config.steps))
    pieces = make_run_steps(task, make_learner(task, config.learner), config)
    vocabulary = pieces.learner.vocabulary
    meanings = vocabulary.meanings  # the 3 action names, CORRECT, WRONG, NONE
    mixture = np.zeros(8, np.float32)
    mixture[[2, 6]] = 0.5
    start, step = jax.jit(pieces.start), jax.jit(pieces.step)
    noise_excluded = kinds = 0
    seen_values = set()
    for run in (3, 4):  # two runs, so that the counts surely move (the check below)
        context, carry, first = start(jax.random.key_data(run_key(0, run)), jnp.asarray(mixture))
        assert float(first["heard_symbols"]) == 0.0 and float(first["heard_symbols_correct"]) == 0.0
        mask = np.asarray(context.truth.optimal_mask)
        true_meaning = {vocabulary.unknown_indices[i]: meanings[f]
                        for i, f in enumerate(np.asarray(context.truth.table))}
        counts = dict.fromkeys(true_meaning, 0)
        for t in range(config.steps):
            carry, (metrics, (x, a, g), _) = step(context, carry, t)
            x, a, g = int(x), int(a), int(g)
            could_mean = set()
            for profile in (3, 7):
                response = TABLE_I[profile][0 if mask[x, a] else 1]
                could_mean |= {meanings[b] for b in np.nonzero(mask[x])[0]} if response == "A" else {response}
            if g in counts:
                if true_meaning[g] in could_mean:
                    counts[g] += 1
                else:
                    noise_excluded += 1
            assert np.asarray(carry.heard_counts).tolist() == [counts[w] for w in vocabulary.unknown_indices], t
            heard = {w for w, n in counts.items() if n >= 3}
            argmax = np.argmax(np.asarray(pieces.learner.meaning_marginals(carry.state)), axis=-1)
            correct = {w for i, w in enumerate(vocabulary.unknown_indices)
                       if argmax[i] == np.asarray(context.truth.table)[i]}
            assert float(metrics["heard_symbols"]) == len(heard), t
            assert float(metrics["heard_symbols_correct"]) == len(heard & correct), t
            kinds = max(kinds, len(heard))
            seen_values.add((run, len(heard), len(heard & correct)))
    assert noise_excluded > 0  # the noise said some words with a meaning that did not fit
    assert kinds >= 2 and len(seen_values) >= 4  # the counts moved along the runs


def _stochastic_mdp(seed: int, states: int = 5, actions: int = 3, successors: int = 2):
    from birl_jax.mdp import FiniteMDP

    rng = np.random.default_rng(seed)
    next_state = rng.integers(0, states, size=(states, actions, successors))
    next_prob = rng.dirichlet(np.ones(successors), size=(states, actions))
    return FiniteMDP(next_state, next_prob, 0.9), next_state, next_prob


@pytest.mark.parametrize("seed", [0, 1])
def test_the_walking_plan_s_value_iteration_equals_loops_in_numpy(seed):
    from birl_jax.acquisition import plan_values

    mdp, next_state, next_prob = _stochastic_mdp(seed)
    bonus = np.random.default_rng(seed + 10).random((5, 3))
    q = np.zeros((5, 3))
    for _ in range(3000):  # Q[s, a] = b[s, a] + gamma sum_k p_k max_a' Q[next_k, a']
        q = np.asarray([[bonus[s, a] + 0.9 * sum(next_prob[s, a, k] * q[next_state[s, a, k]].max() for k in range(2))
                         for a in range(3)] for s in range(5)])
    np.testing.assert_allclose(np.asarray(plan_values(mdp, jnp.asarray(bonus, jnp.float32), rel_tol=1e-7)), q,
                               rtol=1e-4)


def test_the_information_of_one_action_by_hand():
    from birl_jax.acquisition import action_information, policy_cache

    # state 0: action 0 optimal for particle 1 only (weight 1/2), actions 1 and 2 for particles 2 and 3 (1/2);
    # state 1: every particle has the tie {0, 1}: nothing to learn there; state 2: action 0 with weight 3/4.
    info = np.asarray(action_information(policy_cache(jnp.asarray(MASKS)), jnp.asarray([0.5, 0.25, 0.25])))
    h = lambda p: -(p * math.log(p) + (1 - p) * math.log(1 - p))  # noqa: E731
    np.testing.assert_allclose(info, [[LN2, LN2, LN2], [0.0, 0.0, 0.0], [h(0.75), 0.0, h(0.75)]], atol=1e-6)


def test_a_walking_robot_plans_toward_where_the_particles_disagree():
    from birl_jax.acquisition import move, plan_action, policy_cache

    task = chain(6)
    # Two particles agree everywhere but at state 5 (the far end): the MI bonus is there only.
    masks = np.zeros((2, 6, task.num_actions), bool)
    masks[:, :, 0] = True
    masks[1, 5] = False
    masks[1, 5, 1] = True
    cache = policy_cache(jnp.asarray(masks))
    weights = jnp.asarray([0.5, 0.5])
    action = plan_action(jax.random.key(0), task.mdp, task.query_states, cache, weights, 2)
    assert int(task.mdp.next_state[2, int(action), 0]) == 3  # one step closer to state 5
    keys = jax.random.split(jax.random.key(1), 2000)
    mdp, next_state, next_prob = _stochastic_mdp(3)
    drawn = np.asarray(jax.vmap(lambda k: move(k, mdp, 1, 2))(keys))
    successors = set(next_state[1, 2].tolist())
    assert len(successors) == 2  # the case checks two distinct successors
    for successor in successors:  # each drawn at its probability
        expected = next_prob[1, 2][next_state[1, 2] == successor].sum()
        assert abs(np.mean(drawn == successor) - expected) < 0.04


@pytest.mark.parametrize("strategy", ["plan", "walk"])
def test_a_walking_run_is_a_trajectory_of_the_task(strategy):
    from birl_jax.experiment import RunConfig
    from birl_jax.learner import LearnerConfig
    from birl_jax.runner import make_runner, run_batch
    from birl_jax.tasks import object_collecting

    task = object_collecting(size=3)
    config = RunConfig(learner=LearnerConfig(n_reward=64), steps=30, strategy=strategy, batch_runs=1)
    result = run_batch(make_runner(task, config), 0, [0, 1], pure_mixture(3))
    states, actions, _ = (np.asarray(part) for part in result.log)
    next_state, next_prob = np.asarray(task.mdp.next_state), np.asarray(task.mdp.next_prob)
    for run in range(2):
        for t in range(29):
            possible = next_state[states[run, t], actions[run, t]][next_prob[states[run, t], actions[run, t]] > 0]
            assert states[run, t + 1] in possible
    assert len(set(actions[0])) > 1
