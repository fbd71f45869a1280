"""How each filter sees the other two: the plug-ins, the joint coupling and the profile-table pairs."""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
from support import CONFIG, TASK, brute_likelihoods, filters, random_history

from birl_jax.feedback import NUM_PROFILES, action_model, profile_meaning_probs
from birl_jax.learner import LearnerConfig, make_learner, scoring
from birl_jax.learner import coupling as C
from birl_jax.learner.config import resolve


def test_plugins_map_and_mean_by_hand():
    rng = np.random.default_rng(1)
    spec = resolve(TASK, dataclasses.replace(CONFIG, coupling="mean"))
    mixtures, tables = filters(rng, spec)
    w_m, w_g = np.exp(np.asarray(mixtures.log_weights)), np.exp(np.asarray(tables.log_weights))
    np.testing.assert_allclose(C.mean_mixture(mixtures), w_m, rtol=1e-5)
    np.testing.assert_array_equal(C.map_mixture(mixtures), np.eye(NUM_PROFILES)[np.argmax(w_m)])
    emissions = np.asarray(spec.vocabulary.emission_probs(tables.tables, 0.1))
    np.testing.assert_allclose(C.mean_emission(spec, tables), np.einsum("j,jfu->fu", w_g, emissions), rtol=1e-5)
    np.testing.assert_allclose(C.map_emission(spec, tables), emissions[np.argmax(w_g)], rtol=1e-6)
    state = make_learner(TASK, spec.config).init(jax.random.key(0))
    rewards = state.rewards._replace(slot=jnp.asarray([0, 0, 4, 2, 2, 2], jnp.int32),
                                     log_weights=jnp.log(jnp.asarray([0.1, 0.1, 0.3, 0.2, 0.2, 0.1])))
    np.testing.assert_allclose(C.mean_reward_weights(spec, rewards), [0.2, 0, 0.5, 0, 0.3, 0, 0, 0, 0], atol=1e-6)
    np.testing.assert_array_equal(C.map_reward_weights(spec, rewards), np.eye(spec.num_slots)[4])


def test_joint_scores_and_update_by_enumeration():
    rng = np.random.default_rng(2)
    spec = resolve(TASK, LearnerConfig(n_reward=4, reward_moves=1, n_unknown=1))
    q = jnp.asarray(np.round(rng.normal(size=(5, 5, 3)), 1), jnp.float32)
    history = random_history(rng, spec.vocabulary)
    features = scoring.history_features(q, history, None, 1e-4)
    lik = brute_likelihoods(q, history, spec.vocabulary.emission_probs(spec.all_tables, 0.1))  # [N, 8, P_g]
    scores = C.joint_reward_scores(spec, features, history, None, None)
    np.testing.assert_allclose(scores, np.log(lik.mean(axis=(1, 2))), rtol=1e-5)
    weights = rng.dirichlet(np.ones(5))
    state = make_learner(TASK, spec.config).init(jax.random.key(0))
    update = C.joint_update(spec, None, features, jnp.asarray(weights, jnp.float32), history, state.mixtures,
                            state.tables, None)
    posterior = np.einsum("n,nkj->kj", weights, lik / lik.sum(axis=(1, 2), keepdims=True))  # p(k, j | D)
    np.testing.assert_allclose(np.exp(update.mixtures.log_weights), posterior.sum(1), rtol=1e-4)
    np.testing.assert_allclose(np.exp(update.tables.log_weights), posterior.sum(0), rtol=1e-4)


def test_pairs_update_gives_each_profile_its_exact_weight():
    """Under the mean reward plug-in, profile k's weight is sum_j L[j, k] / sum L (uniform table weights)."""
    rng = np.random.default_rng(3)
    spec = resolve(TASK, dataclasses.replace(CONFIG, coupling="mean", ess_threshold=0.0))
    q = jnp.asarray(np.round(rng.normal(size=(spec.num_slots, 5, 3)), 1), jnp.float32)
    history = random_history(rng, spec.vocabulary)
    weights = rng.dirichlet(np.ones(spec.num_slots))
    mixtures, tables = filters(rng, spec)
    tables = tables._replace(log_weights=jnp.full(5, -math.log(5)))
    update = C.pairs_update(spec, C.ProtocolKeys(*jax.random.split(jax.random.key(0), 3)),
                            scoring.history_features(q, history, None, 1e-4), jnp.asarray(weights, jnp.float32),
                            history, mixtures, tables, None)
    emissions = np.asarray(spec.vocabulary.emission_probs(tables.tables, 0.1), np.float64)  # [P_g, F, U]
    lik = np.ones((5, NUM_PROFILES))
    for t in range(int(history.count)):
        x, a, g = (int(b[t]) for b in history[:3])
        pbar = sum(w * np.asarray(profile_meaning_probs(*action_model(q[s, x], a))) for s, w in enumerate(weights))
        lik *= emissions[:, :, g] @ pbar.T  # [P_g, 8]
    np.testing.assert_allclose(np.exp(update.mixtures.log_weights), lik.sum(0) / lik.sum(), rtol=1e-4)
    np.testing.assert_allclose(np.exp(update.tables.log_weights), lik.sum(1) / lik.sum(), rtol=1e-4)
