"""Choosing where to ask (query states) and what to do there (the robot's action).

A *criterion* is one function ``(masks[N, Q, A], slot_weights[N]) -> scores[Q]``
of the reward particles' optimal-action sets at the Q query states; the
active strategy asks where the score is highest (ties broken uniformly at
random), the random strategy uniformly. A new criterion is one function added
to ``CRITERIA``.

- ``mutual_information`` (default): ``H(sum_i w_i pi_i) - sum_i w_i H(pi_i)``
  with ``pi_i`` uniform over ``A*(x, R_i)``. A tie shared by every particle
  scores 0.
- ``entropy``: the paper-literal ``H(sum_i w_i pi_i)``; it also rewards
  genuine ties, which MODEL.md records as no better than random.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from birl_jax.mdp import DEFAULT_TIE_TOL, optimal_action_mask

__all__ = ["ACTION_CHOICES", "CRITERIA", "STRATEGIES", "choose_action", "choose_query", "entropy",
           "mutual_information"]


def _entropy(p: jax.Array) -> jax.Array:
    return -jnp.sum(jnp.where(p > 0, p * jnp.log(jnp.where(p > 0, p, 1.0)), 0.0), axis=-1)


def _uniform_over(masks: jax.Array) -> jax.Array:
    masks = masks.astype(jnp.float32)
    return masks / jnp.sum(masks, axis=-1, keepdims=True)


def entropy(masks: jax.Array, slot_weights: jax.Array) -> jax.Array:
    """Entropy of the posterior-mean optimal-action distribution: ``[N, Q, A]``, ``[N]`` -> ``[Q]``."""
    return _entropy(jnp.einsum("n,nqa->qa", slot_weights, _uniform_over(masks)))


def mutual_information(masks: jax.Array, slot_weights: jax.Array) -> jax.Array:
    """Mutual information between the optimal action and the reward particle: ``[Q]``."""
    policies = _uniform_over(masks)
    return entropy(masks, slot_weights) - slot_weights @ _entropy(policies)


CRITERIA = {"mi": mutual_information, "entropy": entropy}
STRATEGIES = ("active", "random")
ACTION_CHOICES = ("boltzmann", "greedy", "epsilon_greedy")


def choose_query(rng_key, strategy: str, query_states, q_values, slot_weights, *, criterion: str = "mi",
                 tie_tol: float = DEFAULT_TIE_TOL):
    """A query state (int32 ``[]``).

    Args:
      strategy: ``"active"`` or ``"random"``.
      query_states: ``[Q]`` the task's query states.
      q_values: ``[N, S, A]`` the reward slots' Q-values; slot_weights ``[N]``.
    """
    if strategy == "random":
        return query_states[jax.random.randint(rng_key, (), 0, query_states.shape[0])]
    scores = CRITERIA[criterion](optimal_action_mask(q_values[:, query_states, :], tie_tol), slot_weights)
    best = scores >= jnp.max(scores) - 1e-6
    return query_states[jax.random.categorical(rng_key, jnp.where(best, 0.0, -jnp.inf))]


def choose_action(rng_key, choice: str, q_at_x, slot_weights, *, temperature: float = 10.0,
                  epsilon: float = 0.1):
    """The robot's action at the query state (int32 ``[]``).

    Args:
      choice: ``"boltzmann"``: sampled from the posterior-mean Boltzmann policy
        ``sum_i w_i softmax(temperature * Q_i(x))``; ``"greedy"``: the argmax of
        the posterior-mean Q; ``"epsilon_greedy"``: greedy but uniform with
        probability epsilon.
      q_at_x: ``[N, A]`` the slots' Q-values at the query state.
    """
    if choice == "boltzmann":
        policy = slot_weights @ jax.nn.softmax(temperature * q_at_x, axis=-1)
        return jax.random.categorical(rng_key, jnp.log(policy)).astype(jnp.int32)
    greedy = jnp.argmax(slot_weights @ q_at_x).astype(jnp.int32)
    if choice == "greedy":
        return greedy
    explore_key, action_key = jax.random.split(rng_key)
    uniform = jax.random.randint(action_key, (), 0, q_at_x.shape[-1])
    return jnp.where(jax.random.bernoulli(explore_key, epsilon), uniform, greedy).astype(jnp.int32)
