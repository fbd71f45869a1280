"""The simulated teacher against the likelihood, and the likelihood by hand."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from birl_jax.language import default_vocabulary
from birl_jax.likelihood import joint_log_likelihood, observation_log_likelihood, utterance_distribution
from birl_jax.mdp import value_iteration
from birl_jax.tasks import chain, grid
from birl_jax.teacher import make_teacher, pure_mixture

NUM_KEYS = 20_000
# With 20k draws over U <= 9 outcomes the expected total variation is below
# 0.5 * sqrt(U / n) ~ 0.011; 0.03 is about 3 standard deviations above it.
TV_TOLERANCE = 0.03


@jax.jit
def _respond_many(teacher, keys, state, action):
    return jax.vmap(lambda key: teacher.respond(key, state, action))(keys)


def _frequencies(teacher, state, action, num_utterances):
    keys = jax.random.split(jax.random.key(123), NUM_KEYS)
    heard = _respond_many(teacher, keys, state, action)
    return np.bincount(np.asarray(heard), minlength=num_utterances) / NUM_KEYS


MIXTURES = [pure_mixture(k) for k in range(1, 9)] + [np.array([0.3, 0, 0.2, 0, 0.1, 0, 0, 0.4])]


@pytest.mark.parametrize("epsilon", [0.0, 0.1])
@pytest.mark.parametrize("mixture_index", range(len(MIXTURES)))
def test_teacher_frequencies_match_the_model(mixture_index, epsilon):
    task = grid(3)
    goal = task.hypothesis(goal=8)
    vocab, table = default_vocabulary(task.action_names, 2)
    mixture = MIXTURES[mixture_index]
    teacher = make_teacher(task, goal, mixture, vocab, table, epsilon)
    Q, _ = value_iteration(task.mdp, task.reward(goal), max_iters=500, tol=1e-5)
    # state 0 has two optimal actions (down, right); try a correct and a wrong action.
    for action in (1, 0):
        freq = _frequencies(teacher, 0, action, vocab.num_utterances)
        model = np.asarray(utterance_distribution(vocab, Q[0], action, mixture, jnp.asarray(table), epsilon))
        assert 0.5 * np.abs(freq - model).sum() < TV_TOLERANCE


def test_teacher_vmaps_over_runs():
    task = chain(5)
    vocab, table = default_vocabulary(task.action_names, 1)
    teachers = [make_teacher(task, task.hypothesis(goal=g), pure_mixture(1), vocab, table, 0.0) for g in (0, 4)]
    stacked = jax.tree.map(lambda *xs: jnp.stack(xs), *teachers)
    keys = jax.random.split(jax.random.key(0), 2)
    heard = jax.vmap(lambda t, k: t.respond(k, 2, 2))(stacked, keys)
    # with no noise, a profile-1 teacher names the optimal action, or its unknown synonym
    # (word 0 means "left")
    assert vocab.utterances[int(heard[0])] in ("left", "ba")
    assert vocab.utterances[int(heard[1])] == "right"


def test_likelihood_by_hand():
    task = chain(3)
    vocab, _ = default_vocabulary(task.action_names, 1)  # U = 7: left right stay ok error "" ba
    Q, _ = value_iteration(task.mdp, task.reward(task.hypothesis(goal=2)), max_iters=500, tol=1e-5)
    ok, ba = vocab.index("ok"), vocab.index("ba")
    mixture = np.array([0.5, 0, 0, 0, 0, 0, 0, 0.5])  # half profile 1, half profile 8
    # at state 0, "right" is correct: profile 1 says "right", profile 8 says CORRECT.
    for table, hand in [
        ([3], 0.5 * (0.1 / 7) + 0.5 * (0.9 / 2 + 0.1 / 7)),  # ba = CORRECT shares it with ok
        ([0], 0.5 * (0.1 / 7) + 0.5 * (0.9 + 0.1 / 7)),
    ]:
        got = observation_log_likelihood(vocab, Q[0], 1, ok, mixture, jnp.asarray(table), 0.1)
        np.testing.assert_allclose(np.exp(got), hand, rtol=1e-5)
    got = observation_log_likelihood(vocab, Q[0], 1, ba, mixture, jnp.asarray([1]), 0.1)  # ba = right
    np.testing.assert_allclose(np.exp(got), 0.5 * (0.9 / 2 + 0.1 / 7) + 0.5 * 0.1 / 7, rtol=1e-5)


@given(
    seed=st.integers(0, 10_000),
    epsilon=st.floats(1e-3, 1.0),
    eta=st.one_of(st.none(), st.floats(0.1, 50.0)),
    action=st.integers(0, 4),
)
def test_likelihoods_sum_to_one_and_are_finite(seed, epsilon, eta, action):
    rng = np.random.default_rng(seed)
    vocab, _ = default_vocabulary(("up", "down", "left", "right", "stay"), 3)
    Q = jnp.asarray(rng.normal(size=(4, 5)) * 3, jnp.float32)
    mixtures = jnp.asarray(rng.dirichlet(np.ones(8) * 0.3, size=4), jnp.float32)
    tables = jnp.asarray(rng.integers(0, 8, size=(4, 3)))
    dist = utterance_distribution(vocab, Q, action, mixtures, tables, epsilon, eta)
    np.testing.assert_allclose(dist.sum(-1), 1.0, atol=1e-5)
    for g in range(vocab.num_utterances):
        log_lik = observation_log_likelihood(vocab, Q, action, g, mixtures, tables, epsilon, eta)
        assert np.all(np.isfinite(np.asarray(log_lik)))
        np.testing.assert_allclose(np.exp(log_lik), dist[:, g], rtol=1e-4, atol=1e-7)


def test_likelihood_stacks_and_joint_agree():
    rng = np.random.default_rng(1)
    vocab, _ = default_vocabulary(("left", "right", "stay"), 2)
    Q = jnp.asarray(rng.normal(size=(5, 3)), jnp.float32)
    M = jnp.asarray(rng.dirichlet(np.ones(8), size=4), jnp.float32)
    m = jnp.asarray(rng.integers(0, 6, size=(3, 2)))
    joint = joint_log_likelihood(vocab, Q, 0, 6, M, m, 0.1)
    assert joint.shape == (5, 4, 3)
    by_reward = observation_log_likelihood(vocab, Q, 0, 6, M[2], m[1], 0.1)  # all reward particles
    by_mixture = observation_log_likelihood(vocab, Q[3], 0, 6, M, m[1], 0.1)  # all mixtures
    by_table = observation_log_likelihood(vocab, Q[3], 0, 6, M[2], m, 0.1)  # all tables
    np.testing.assert_allclose(joint[:, 2, 1], by_reward, rtol=1e-6)
    np.testing.assert_allclose(joint[3, :, 1], by_mixture, rtol=1e-6)
    np.testing.assert_allclose(joint[3, 2, :], by_table, rtol=1e-6)


def test_zero_noise_contradiction_gives_minus_infinity_not_nan():
    vocab, _ = default_vocabulary(("left", "right", "stay"), 0)
    Q = jnp.array([1.0, 0.0, 0.0])
    # a pure profile-8 teacher never names an action
    log_lik = observation_log_likelihood(vocab, Q, 0, vocab.index("left"), np.eye(8)[7], jnp.zeros(0, jnp.int32), 0.0)
    assert float(log_lik) == -np.inf


def test_pure_mixture_validation():
    with pytest.raises(ValueError, match="1..8"):
        pure_mixture(9)
    task = chain(3)
    vocab, table = default_vocabulary(task.action_names, 1)
    with pytest.raises(ValueError, match="mixture"):
        make_teacher(task, task.hypothesis(goal=0), np.ones(8), vocab, table)
    with pytest.raises(ValueError, match="epsilon"):
        make_teacher(task, task.hypothesis(goal=0), pure_mixture(1), vocab, table, epsilon=1.5)
