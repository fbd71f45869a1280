"""What the learner's tests share: a tiny task and config, random histories, brute-force likelihoods, filters."""

import jax.numpy as jnp
import numpy as np

from birl_jax.feedback import NUM_PROFILES, action_model, profile_meaning_probs
from birl_jax.learner import LearnerConfig
from birl_jax.learner.state import History, MixtureFilter, TableFilter
from birl_jax.tasks import chain

TASK = chain(5)
CONFIG = LearnerConfig(n_reward=6, reward_moves=3, n_unknown=1, n_tables=5, max_steps=6, table_moves=0)


def random_history(rng, vocabulary, steps=6, filled=5):
    return History(jnp.asarray(rng.integers(0, 5, steps), jnp.int32), jnp.asarray(rng.integers(0, 3, steps), jnp.int32),
                   jnp.asarray(rng.integers(0, vocabulary.num_utterances, steps), jnp.int32), jnp.int32(filled))


def brute_likelihoods(q, history, emissions):
    """``L[s, k, j] = prod_t sum_f p_k(f | x_t, a_t, R_s) E_j(f, g_t)`` over the filled steps, in float64."""
    q, emissions = np.asarray(q, np.float64), np.asarray(emissions, np.float64)
    out = np.ones((q.shape[0], NUM_PROFILES, emissions.shape[0]))
    for t in range(int(history.count)):
        x, a, g = (int(b[t]) for b in history[:3])
        for s in range(q.shape[0]):
            probs = np.asarray(profile_meaning_probs(*action_model(jnp.asarray(q[s, x], jnp.float32), a)))  # [8, F]
            out[s] *= probs @ emissions[:, :, g].T
    return out


def filters(rng, spec):
    mixtures = MixtureFilter(jnp.eye(NUM_PROFILES), jnp.zeros(NUM_PROFILES),
                             jnp.asarray(np.log(rng.dirichlet(np.ones(NUM_PROFILES))), jnp.float32))
    tables = TableFilter(jnp.asarray(rng.integers(0, spec.num_meanings, (5, spec.vocabulary.num_unknown)), jnp.int32),
                         jnp.zeros(5), jnp.asarray(np.log(rng.dirichlet(np.ones(5))), jnp.float32))
    return mixtures, tables
