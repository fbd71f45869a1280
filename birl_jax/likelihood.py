"""The observation likelihood ``log p(g | x, a, R, M, m)`` (docs/model.md section 5).

    p(g | x, a, R, M, m) = sum_f p(g | f, m) * sum_k M_k * p_k(f | x, a, R)

One broadcasting function serves every particle stack: give the reward side
as Q-values at the query state ``[..., A]``, the mixtures as ``[..., 8]`` and
the meaning tables as ``[..., n_unknown]``; the leading axes broadcast. For
all reward particles given one mixture and table, pass ``q[P, A]``, ``M[8]``,
``m[n_u]``; for all mixtures, ``q[A]``, ``M[P, 8]``; for all tables,
``m[P, n_u]``; ``joint_log_likelihood`` gives the full product.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from birl_jax.feedback import action_model, meaning_distribution, profile_meaning_probs
from birl_jax.language import Vocabulary
from birl_jax.mdp import DEFAULT_TIE_TOL

__all__ = ["joint_log_likelihood", "observation_log_likelihood", "utterance_distribution"]


def utterance_distribution(
    vocabulary: Vocabulary, q_values, action, mixture, table, epsilon, eta=None, tie_tol=DEFAULT_TIE_TOL
) -> jax.Array:
    """``p(g | x, a, R, M, m)`` for every utterance: broadcast batch ``[...]`` -> ``[..., U]``.

    Args:
      q_values: ``[..., A]`` Q-values at the query state x.
      action: the robot's action (int).
      mixture: ``[..., 8]`` profile weights.
      table: ``[..., n_unknown]`` meanings of the unknown words.
      epsilon: perceptual noise.
      eta: None for the hard model, else the Boltzmann rationality.
    """
    named, p_correct = action_model(q_values, action, eta, tie_tol)
    meanings = meaning_distribution(jnp.asarray(mixture, jnp.float32), profile_meaning_probs(named, p_correct))
    emission = vocabulary.emission_probs(table, epsilon)  # [..., F, U]
    return jnp.sum(meanings[..., :, None] * emission, axis=-2)


def observation_log_likelihood(
    vocabulary: Vocabulary, q_values, action, utterance, mixture, table, epsilon, eta=None,
    tie_tol=DEFAULT_TIE_TOL,
) -> jax.Array:
    """``log p(g | x, a, R, M, m)`` of one heard utterance g, broadcast over the stacks.

    Args as ``utterance_distribution``, plus ``utterance`` (int index of g).
    Returns the broadcast batch ``[...]``; ``-inf`` only where epsilon = 0
    and the utterance is impossible.
    """
    named, p_correct = action_model(q_values, action, eta, tie_tol)
    meanings = meaning_distribution(jnp.asarray(mixture, jnp.float32), profile_meaning_probs(named, p_correct))
    emission = vocabulary.emission_probs(table, epsilon)[..., utterance]  # [..., F]
    return jnp.log(jnp.sum(meanings * emission, axis=-1))


def joint_log_likelihood(
    vocabulary: Vocabulary, q_values, action, utterance, mixtures, tables, epsilon, eta=None,
    tie_tol=DEFAULT_TIE_TOL,
) -> jax.Array:
    """The full product: ``q[P_r, A]``, ``M[P_m, 8]``, ``m[P_g, n_u]`` -> ``[P_r, P_m, P_g]``."""
    return observation_log_likelihood(
        vocabulary, q_values[:, None, None, :], action, utterance, mixtures[None, :, None, :],
        tables[None, None, :, :], epsilon, eta, tie_tol,
    )
