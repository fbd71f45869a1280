"""Feedback meanings and the eight teaching profiles of the paper's Table I.

Meanings, ``F = A + 3`` of them, are indexed: ``0..A-1`` the action names,
then ``CORRECT = A``, ``WRONG = A + 1``, ``NONE = A + 2`` (silence).

A profile says what the teacher means after a correct and after a wrong
robot action:

| profile | 1 | 2 | 3 | 4 | 5 | 6 | 7 | 8 |
|---|---|---|---|---|---|---|---|---|
| correct action | A | A | A | NONE | NONE | CORRECT | CORRECT | CORRECT |
| wrong action   | A | NONE | WRONG | A | WRONG | A | NONE | WRONG |

"A" names an optimal action, uniformly over ``A*(x, R)``. A teacher mixes the
profiles with weights ``M[8]``. The *action model* of a reward at a query is a
pair ``(named[..., A], p_correct[...])``: the distribution of the action named
under "A", and the probability that the robot's action counts as correct. The
hard model takes both from the optimal-action set; the soft model (docs/model.md
section 5) from ``softmax(eta * Q)`` and ``exp(eta * (Q(x, a) - max Q(x)))``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from birl_jax.configs import NUM_PROFILES
from birl_jax.mdp import DEFAULT_TIE_TOL, optimal_action_mask, sum_over_actions

__all__ = [
    "NUM_PROFILES",
    "PROFILE_TABLE",
    "RESPONSES",
    "action_model",
    "meaning_distribution",
    "meaning_names",
    "profile_meaning_probs",
]

RESPONSES = ("A", "CORRECT", "WRONG", "NONE")
NAME_ACTION, SAY_CORRECT, SAY_WRONG, SAY_NONE = range(4)
# PROFILE_TABLE[k] = (response after a correct action, after a wrong one), profiles 1..8 as rows 0..7.
PROFILE_TABLE = np.array(
    [
        [NAME_ACTION, NAME_ACTION],
        [NAME_ACTION, SAY_NONE],
        [NAME_ACTION, SAY_WRONG],
        [SAY_NONE, NAME_ACTION],
        [SAY_NONE, SAY_WRONG],
        [SAY_CORRECT, NAME_ACTION],
        [SAY_CORRECT, SAY_NONE],
        [SAY_CORRECT, SAY_WRONG],
    ],
    dtype=np.int32,
)


def meaning_names(action_names: tuple[str, ...]) -> tuple[str, ...]:
    """The F meaning names: the action names, then ``CORRECT``, ``WRONG``, ``NONE``."""
    return tuple(action_names) + ("CORRECT", "WRONG", "NONE")


def action_model(q_values: jax.Array, action, eta=None, tie_tol: float = DEFAULT_TIE_TOL):
    """The action model of rewards at a query state.

    Args:
      q_values: ``[..., A]`` Q-values at the query state.
      action: ``[...]`` int, the robot's action (broadcast against the batch).
      eta: None for the hard model, else the Boltzmann rationality ``> 0``.

    Returns:
      ``(named[..., A], p_correct[...])``.
    """
    action = jnp.asarray(action)
    if eta is None:
        mask = optimal_action_mask(q_values, tie_tol).astype(jnp.float32)
        named = mask / sum_over_actions(mask)[..., None]
        picked = jnp.take_along_axis(mask, jnp.broadcast_to(action, mask.shape[:-1])[..., None], axis=-1)
        return named, picked[..., 0]
    named = jax.nn.softmax(eta * q_values, axis=-1)
    gap = jnp.take_along_axis(q_values, jnp.broadcast_to(action, q_values.shape[:-1])[..., None], axis=-1)[..., 0]
    return named, jnp.exp(eta * (gap - jnp.max(q_values, axis=-1)))


def profile_meaning_probs(named: jax.Array, p_correct: jax.Array) -> jax.Array:
    """``p_k(f | x, a, R)`` for the eight profiles.

    Args:
      named: ``[..., A]`` distribution of the action named under "A".
      p_correct: ``[...]`` probability that the robot's action is correct.

    Returns:
      ``[..., 8, F]``, each row a distribution over meanings.
    """
    num_actions = named.shape[-1]
    batch = jnp.broadcast_shapes(named.shape[:-1], jnp.shape(p_correct))
    named = jnp.broadcast_to(named, batch + (num_actions,))
    name_row = jnp.concatenate([named, jnp.zeros(batch + (3,), named.dtype)], axis=-1)
    fixed = jnp.broadcast_to(jnp.eye(3, num_actions + 3, num_actions, dtype=named.dtype), batch + (3, num_actions + 3))
    responses = jnp.concatenate([name_row[..., None, :], fixed], axis=-2)  # [..., 4, F]
    on_correct = responses[..., PROFILE_TABLE[:, 0], :]
    on_wrong = responses[..., PROFILE_TABLE[:, 1], :]
    p = jnp.asarray(p_correct, named.dtype)[..., None, None]
    return p * on_correct + (1.0 - p) * on_wrong


def meaning_distribution(mixture: jax.Array, profile_probs: jax.Array) -> jax.Array:
    """``p(f | x, a, R, M) = sum_k M_k p_k(f | x, a, R)``: ``[..., 8]`` x ``[..., 8, F]`` -> ``[..., F]``."""
    return jnp.sum(mixture[..., :, None] * profile_probs, axis=-2)
