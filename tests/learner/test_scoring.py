"""Whole-history scores, each against a brute force or the per-step sum."""

import dataclasses
import math

import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from support import TASK, brute_likelihoods, random_history

from birl_jax.feedback import NUM_PROFILES
from birl_jax.learner import LearnerConfig, scoring
from birl_jax.learner import coupling as C
from birl_jax.learner.config import resolve
from birl_jax.learner.state import History


def test_joint_log_lik_and_masked_sums_by_brute_force():
    rng = np.random.default_rng(0)
    spec = resolve(TASK, LearnerConfig(n_reward=4, reward_moves=1, n_unknown=1))
    q = jnp.asarray(np.round(rng.normal(size=(5, 5, 3)), 1), jnp.float32)  # rounding makes ties
    history = random_history(rng, spec.vocabulary)
    features = scoring.history_features(q, history, None, 1e-4)
    got = np.asarray(scoring.joint_log_lik(spec.vocabulary, spec.all_tables, features, history, 0.1))
    emissions = spec.vocabulary.emission_probs(spec.all_tables, 0.1)  # [P_g, F, U]
    np.testing.assert_allclose(got, np.log(brute_likelihoods(q, history, emissions)), rtol=1e-5)
    at_steps = np.asarray(scoring.emission_at_steps(emissions, history))  # [P_g, T, F]
    np.testing.assert_array_equal(at_steps[2, 4], np.asarray(emissions)[2, :, int(history.utterances[4])])
    assert float(scoring.masked_log_sum(jnp.asarray([0.5, 0.25, 0.0]), jnp.asarray([True, True, False]))) == \
        pytest.approx(math.log(0.125))


@settings(max_examples=10)
@given(seed=st.integers(0, 10_000))
def test_mixture_likelihoods_equal_the_per_profile_sum(seed):
    rng = np.random.default_rng(seed)
    named = jnp.asarray(np.moveaxis(rng.dirichlet(np.ones(3), size=(7, 5)), -1, 1), jnp.float32)  # [T, A, N]
    p_correct = jnp.asarray(rng.integers(0, 2, size=(7, 5)) * rng.random((7, 5)), jnp.float32)
    features = scoring.Features(named, p_correct)
    emission = jnp.asarray(rng.random((NUM_PROFILES, 7, 6)), jnp.float32)
    mixture = jnp.asarray(rng.dirichlet(np.ones(NUM_PROFILES)), jnp.float32)
    expected = jnp.einsum("tkn,k->tn", scoring.profile_likelihoods_each(features, emission), mixture)
    np.testing.assert_allclose(scoring.mixture_likelihoods(features, emission, mixture), expected, rtol=1e-5)


@pytest.mark.parametrize("count, capacity, block", [(0, 6, 4), (1, 6, 4), (5, 6, 4), (6, 6, 4), (6, 6, 32), (9, 10, 3)])
def test_blocked_scoring_equals_the_whole_history(count, capacity, block):
    """Only the filled blocks are scored; the last block is shifted back into the buffers and its repeated
    steps are masked out: the same sums as scoring the whole history at once."""
    rng = np.random.default_rng(count + 10 * capacity + 100 * block)
    spec = resolve(TASK, LearnerConfig(n_reward=4, reward_moves=1, n_unknown=1))
    q = jnp.asarray(np.round(rng.normal(size=(5, 5, 3)), 1), jnp.float32)
    history = random_history(rng, spec.vocabulary, steps=capacity, filled=count)
    features = scoring.history_features(q, history, None, 1e-4)
    filled = scoring.filled_history_features(q, history, None, 1e-4, block)
    valid = np.arange(capacity) < count
    np.testing.assert_array_equal(np.asarray(filled.named)[valid], np.asarray(features.named)[valid])
    np.testing.assert_array_equal(np.asarray(filled.p_correct)[valid], np.asarray(features.p_correct)[valid])
    weights = jnp.asarray(rng.dirichlet(np.ones(5)), jnp.float32)
    pbar = scoring.profile_meaning_average(features, weights)
    np.testing.assert_allclose(np.asarray(scoring.filled_profile_meaning_average(features, weights, history, block))[valid],
                               np.asarray(pbar)[valid], rtol=1e-6)
    tables = jnp.asarray(rng.integers(0, 6, (4, 1)), jnp.int32)
    np.testing.assert_allclose(scoring.table_log_lik(spec.vocabulary, tables, history, pbar, 0.1, block),
                               scoring.table_log_lik(spec.vocabulary, tables, history, pbar, 0.1), rtol=1e-5, atol=1e-6)
    emission = scoring.emission_at_steps(jnp.broadcast_to(spec.vocabulary.emission_probs(tables[0], 0.1),
                                                          (NUM_PROFILES, 6, spec.vocabulary.num_utterances)), history)
    mixture = jnp.asarray(rng.dirichlet(np.ones(NUM_PROFILES)), jnp.float32)
    blocked = C.plugin_reward_scores(dataclasses.replace(spec, config=dataclasses.replace(spec.config,
                                                                                          history_block=block)),
                                     features, history, mixture, spec.vocabulary.emission_probs(tables, 0.1)[0][None]
                                     .repeat(NUM_PROFILES, 0))
    whole = scoring.masked_log_sum(scoring.mixture_likelihoods(features, emission, mixture), jnp.asarray(valid))
    np.testing.assert_allclose(blocked, whole, rtol=1e-5, atol=1e-6)


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 10_000), epsilon=st.sampled_from([0.0, 0.1]), extra_synonyms=st.integers(0, 2),
       block=st.sampled_from([None, 2, 5]))
def test_table_scores_from_utterance_terms_equal_the_per_step_sum(seed, epsilon, extra_synonyms, block):
    """``sum_u terms[u, m(u), c]`` is ``sum_t log p(g_t | m)`` step by step (float64 by hand), for vocabularies
    with several known synonyms of a meaning, and ``-inf`` (never NaN) where some step has probability 0."""
    from birl_jax.language import Vocabulary

    rng = np.random.default_rng(seed)
    actions = ("left", "right", "stay")
    pairs = [(a, a) for a in actions] + [("ok", "CORRECT"), ("error", "WRONG"), ("", "NONE")]
    pairs += [(f"syn{i}", "CORRECT") for i in range(extra_synonyms)] + [("ba", None), ("ko", None)]
    vocab = Vocabulary.from_pairs(pairs, actions)
    steps = 7
    q = rng.dirichlet(np.ones(vocab.num_meanings), size=(steps, 3))  # [T, 3 extra, F]
    q[(rng.random(q.shape) < 0.3) & (q < q.max(-1, keepdims=True))] = 0.0  # with epsilon 0 some tables are impossible
    q /= q.sum(-1, keepdims=True)  # a predictive distribution over meanings at each step
    history = History(jnp.zeros(steps, jnp.int32), jnp.zeros(steps, jnp.int32),
                      jnp.asarray(rng.integers(0, vocab.num_utterances, steps), jnp.int32), jnp.int32(6))
    tables = jnp.asarray(rng.integers(0, vocab.num_meanings, (9, 2)), jnp.int32)
    got = np.asarray(scoring.table_log_lik(vocab, tables, history, jnp.asarray(q, jnp.float32), epsilon, block))
    assert not np.any(np.isnan(got))
    for j in range(tables.shape[0]):
        emission = np.asarray(vocab.emission_probs(tables[j], epsilon), np.float64)  # [F, U]
        with np.errstate(divide="ignore"):
            hand = sum(np.log(q[t] @ emission[:, int(history.utterances[t])]) for t in range(6))  # [3]
        np.testing.assert_allclose(got[j], hand, rtol=1e-5, atol=1e-5)
    assert scoring.max_synonyms(vocab) == 1 + extra_synonyms + 2
