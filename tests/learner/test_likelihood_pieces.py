"""The learner's likelihood pieces against the independent feedback/language path."""

import jax.numpy as jnp
import numpy as np

from birl_jax.feedback import action_model, profile_meaning_probs
from birl_jax.language import default_vocabulary
from birl_jax.learner import scoring
from birl_jax.learner.state import History

ACTIONS = ("left", "right", "stay")


def _setup(seed=0, num_slots=4, steps=6):
    rng = np.random.default_rng(seed)
    vocab, _ = default_vocabulary(ACTIONS, 2)
    q = jnp.asarray(np.round(rng.normal(size=(num_slots, 5, 3)), 1), jnp.float32)  # rounding makes ties
    history = History(jnp.asarray(rng.integers(0, 5, steps)), jnp.asarray(rng.integers(0, 3, steps)),
                        jnp.asarray(rng.integers(0, vocab.num_utterances, steps)), jnp.int32(steps - 1))
    return rng, vocab, q, history


def test_profile_likelihoods_match_feedback_and_language():
    rng, vocab, q, history = _setup()
    emission = vocab.emission_probs(jnp.asarray([3, 5]), 0.1)  # [F, U]
    per_profile = jnp.stack([emission] * 4 + [vocab.emission_probs(jnp.asarray([1, 2]), 0.1)] * 4)
    features = scoring.history_features(q, history, None, 1e-4)
    got = np.asarray(scoring.profile_likelihoods_each(features, scoring.emission_at_steps(per_profile, history)))
    for s in range(q.shape[0]):
        for t in range(history.states.shape[0]):
            x, a, g = int(history.states[t]), int(history.actions[t]), int(history.utterances[t])
            probs = np.asarray(profile_meaning_probs(*action_model(q[s, x], a)))  # [8, F]
            expected = [probs[k] @ np.asarray(per_profile[k])[:, g] for k in range(8)]
            np.testing.assert_allclose(got[t, :, s], expected, rtol=1e-5)  # [T, 8, N]


def test_profile_average_and_table_scores_by_brute_force():
    rng, vocab, q, history = _setup(seed=1)
    features = scoring.history_features(q, history, None, 1e-4)
    weights = jnp.asarray(rng.dirichlet(np.ones(q.shape[0])), jnp.float32)
    pbar = np.asarray(scoring.profile_meaning_average(features, weights))  # [T, 8, F]
    tables = jnp.asarray(rng.integers(0, 6, size=(5, 2)))
    got = np.asarray(scoring.table_log_lik(vocab, tables, history, jnp.asarray(pbar), 0.1))  # [5, 8]
    valid = np.arange(history.states.shape[0]) < int(history.count)
    for t in range(history.states.shape[0]):
        x, a = int(history.states[t]), int(history.actions[t])
        expected = sum(float(weights[s]) * np.asarray(profile_meaning_probs(*action_model(q[s, x], a)))
                       for s in range(q.shape[0]))
        np.testing.assert_allclose(pbar[t], expected, rtol=1e-5, atol=1e-7)
    for j in range(5):
        emission = np.asarray(vocab.emission_probs(tables[j], 0.1))  # [F, U]
        for k in range(8):
            hand = sum(np.log(pbar[t, k] @ emission[:, int(history.utterances[t])])
                       for t in range(len(valid)) if valid[t])
            np.testing.assert_allclose(got[j, k], hand, rtol=1e-5)
