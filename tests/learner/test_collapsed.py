"""The collapsed scoring (the default learner's): reward slots scored with the unknown words' meanings summed out."""

import itertools
import math

import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from birl_jax.feedback import PROFILE_TABLE
from birl_jax.language import default_vocabulary
from birl_jax.learner import LearnerConfig
from birl_jax.learner.collapsed import inverse_synonyms
from birl_jax.learner.config import resolve
from birl_jax.learner.coupling import collapsed_reward_scores
from birl_jax.learner.scoring import history_features, profile_meanings
from birl_jax.learner.state import History
from birl_jax.mdp import value_iteration
from birl_jax.tasks import chain


def _numpy_meanings(q_row, action, num_actions):
    """``[8, F]`` what each profile means after ``action`` under Q-values ``q_row[A]`` (Table I, by hand)."""
    best = np.flatnonzero(q_row >= q_row.max() - 1e-4)
    name = np.zeros(num_actions + 3)
    name[best] = 1.0 / best.size
    fixed = [np.eye(num_actions + 3)[num_actions + i] for i in range(3)]  # CORRECT, WRONG, NONE
    responses = [name, *fixed]
    correct = action in best
    return np.stack([responses[PROFILE_TABLE[k, 0 if correct else 1]] for k in range(8)])


def _mean_inverse_synonyms(vocabulary):
    """The prior means of 1 / (number of synonyms) by enumerating every table (small vocabularies only)."""
    num_f, num_w = vocabulary.num_meanings, vocabulary.num_unknown
    known = np.asarray(vocabulary.known_meanings)
    inverse_known, inverse_unknown = np.zeros(num_f), np.zeros(num_f)
    tables = list(itertools.product(range(num_f), repeat=num_w))
    for table in tables:
        counts = np.bincount(np.concatenate([known[known >= 0], table]), minlength=num_f)
        inverse_known += 1 / counts / len(tables)
    for f in range(num_f):  # the first unknown word means f; the others anything
        rest = list(itertools.product(range(num_f), repeat=num_w - 1))
        for table in rest:
            counts = np.bincount(np.concatenate([known[known >= 0], [f], table]).astype(int), minlength=num_f)
            inverse_unknown[f] += 1 / counts[f] / len(rest)
    return inverse_known, inverse_unknown


def test_inverse_synonyms_are_the_prior_means_by_enumeration():
    vocabulary, _ = default_vocabulary(chain(5).action_names, 3)
    for got, expected in zip(inverse_synonyms(vocabulary), _mean_inverse_synonyms(vocabulary)):
        np.testing.assert_allclose(got, expected, rtol=1e-6)


def _setup(seed, steps, unknown, epsilon, capacity=12):
    task = chain(5)
    vocabulary, _ = default_vocabulary(task.action_names, unknown)
    spec = resolve(task, LearnerConfig(n_reward=5, reward_moves=1, coupling="mean", n_unknown=unknown,
                                       max_steps=capacity, history_block=4, reward_scoring="collapsed",
                                       epsilon=epsilon))
    rng = np.random.default_rng(seed)
    rows = np.zeros((3, capacity), np.int32)
    rows[0, :steps] = rng.integers(0, 5, steps)
    rows[1, :steps] = rng.integers(0, 3, steps)
    rows[2, :steps] = rng.integers(0, vocabulary.num_utterances, steps)
    history = History(*(jnp.asarray(r) for r in rows), jnp.int32(steps))
    q, _ = value_iteration(task.mdp, task.reward(task.all_hypotheses()), max_iters=80)
    log_prior = np.log(rng.dirichlet(np.ones(8)))
    return task, vocabulary, spec, rows[:, :steps].T, history, np.asarray(q), log_prior


def test_profile_meanings_follow_table_one():
    task, vocabulary, spec, steps, history, q, *_ = _setup(0, 9, 2, 0.1)
    meanings = np.asarray(profile_meanings(history_features(jnp.asarray(q), history, None, 1e-4)))  # [T, 8, F, N]
    for t, (x, a, _) in enumerate(steps):
        for s in range(q.shape[0]):
            np.testing.assert_allclose(meanings[t, :, :, s], _numpy_meanings(q[s, x], a, task.num_actions))


@settings(max_examples=8, deadline=None)
@given(seed=st.integers(0, 10_000), steps=st.integers(0, 11), unknown=st.integers(1, 3),
       epsilon=st.sampled_from([0.05, 0.1, 0.3]))
def test_collapsed_scores_equal_the_word_by_word_marginal_by_hand(seed, steps, unknown, epsilon):
    """``log sum_k pi_k prod_known l_t(k, m(g_t)) prod_w (1/F) sum_f prod_{t: g_t = w} l_t(k, f)``, in NumPy."""
    task, vocabulary, spec, log, history, q, log_prior = _setup(seed, steps, unknown, epsilon)
    scores = np.asarray(collapsed_reward_scores(spec, history_features(jnp.asarray(q), history, None, 1e-4),
                                                history, None, None, jnp.asarray(log_prior)))
    num_u, num_f = vocabulary.num_utterances, vocabulary.num_meanings
    known = np.asarray(vocabulary.known_meanings)
    inverse_known, inverse_unknown = _mean_inverse_synonyms(vocabulary)
    for s in range(q.shape[0]):
        per_profile = []
        for k in range(8):
            word_logs = {w: np.zeros(num_f) for w in vocabulary.unknown_indices}
            total = 0.0
            for x, a, g in log:
                meant = _numpy_meanings(q[s, x], a, task.num_actions)[k]
                if known[g] >= 0:
                    total += math.log((1 - epsilon) * meant[known[g]] * inverse_known[known[g]] + epsilon / num_u)
                else:
                    word_logs[g] += np.log((1 - epsilon) * meant * inverse_unknown + epsilon / num_u)
            total += sum(np.logaddexp.reduce(v) - math.log(num_f) for v in word_logs.values())
            per_profile.append(total + log_prior[k])
        assert scores[s] == pytest.approx(np.logaddexp.reduce(per_profile), abs=2e-3, rel=1e-5)


def test_collapsed_scoring_is_refused_where_it_cannot_apply():
    with pytest.raises(ValueError, match="reward_scoring 'collapsed' needs mixture_prior 'pure'"):
        resolve(chain(5), LearnerConfig(reward_scoring="collapsed", mixture_prior="dirichlet"))
    # epsilon 0 is floored in the learner's model (NOISE_FLOOR), so no cached term is ever -inf: collapsed applies
    assert resolve(chain(5), LearnerConfig(coupling="mean", n_unknown=2, epsilon=0.0)).reward_scoring == "collapsed"
    with pytest.raises(ValueError, match="reward_scoring 'collapsed' needs scheme 'history'"):
        resolve(chain(5), LearnerConfig(reward_scoring="collapsed", scheme="table2", coupling="mean", n_unknown=2))
    with pytest.raises(ValueError, match="reward_scoring 'collapsed' marginalises what the unknown words mean"):
        resolve(chain(5), LearnerConfig(reward_scoring="collapsed", coupling="mean", n_unknown=1,
                                        known_table=(3,)))


def test_cached_terms_equal_the_terms_from_scratch():
    """After every step, each slot's cached terms and score are those of the whole history, from scratch
    (11 steps in a history of 8: the last three overwrite the full history's last step)."""
    import jax

    from birl_jax.learner import make_learner
    from birl_jax.learner.collapsed import history_terms

    task = chain(5)
    config = LearnerConfig(n_reward=16, n_unknown=2, coupling="mean", n_tables=16, max_steps=8, history_block=3)
    learner = make_learner(task, config)
    spec = resolve(task, config)
    assert spec.reward_scoring == "collapsed"  # the default here
    state = learner.init(jax.random.key(0))
    step = jax.jit(learner.step)
    from_scratch = jax.jit(lambda features, history, log_prior: (
        history_terms(learner.vocabulary, config.epsilon, features, history, config.history_block),
        collapsed_reward_scores(spec, features, history, None, None, log_prior)))
    rng = np.random.default_rng(1)
    for t in range(11):
        x, a, g = int(rng.integers(5)), int(rng.integers(3)), int(rng.integers(learner.vocabulary.num_utterances))
        state, _ = step(jax.random.key(t), state, x, a, g)
        scratch, fresh_scores = from_scratch(state.rewards.features, state.history, state.profile_log_prior)
        for cached, fresh in zip(state.rewards.terms, scratch):
            np.testing.assert_allclose(np.asarray(cached), np.asarray(fresh), rtol=1e-4, atol=1e-3)
        np.testing.assert_allclose(np.asarray(state.rewards.log_lik), np.asarray(fresh_scores), rtol=1e-4,
                                   atol=1e-3)
