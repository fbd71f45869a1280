"""Choosing where to ask (query states) and what to do there (the robot's action).

A *criterion* is one function ``(cache: QueryCache, slot_weights[N]) -> scores[Q]``
of the reward slots' uniform optimal-action policies at the Q query states
(``QueryCache``: the policies ``pi_i(. | x)`` and their entropies); the active
strategy asks where the score is highest (ties broken uniformly at random), the
random strategy uniformly. A new criterion is one function added to ``CRITERIA``.

- ``mutual_information`` (default): ``H(sum_i w_i pi_i) - sum_i w_i H(pi_i)``
  with ``pi_i`` uniform over ``A*(x, R_i)``. A tie shared by every particle
  scores 0.
- ``entropy``: the paper-literal ``H(sum_i w_i pi_i)``; it also rewards
  genuine ties, which docs/model.md records as no better than random.

The learner keeps each slot's ``QueryCache`` rows with its Q values and
updates them only where a move writes a slot, so a step's criterion is two
weighted sums over the slots (``birl_jax.learner``).

Teleporting strategies (``active``, ``random``) place the robot anywhere before
each question. Walking ones act where the robot stands, and the MDP moves it:
``plan`` takes the MI criterion of the one question it can ask, an action
where it stands (``action_information``: is that action optimal there?), as a
reward per state and action, plans it by value iteration on the task's
dynamics and takes a best action of the plan (``plan_action``; Grizou's thesis,
chapter ``planning``); ``walk`` takes a uniform action (a random walk). The
state criterion as the reward failed: a robot that reached the most
informative state stayed there, repeating the one action that kept it there
(docs/planning.md).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from birl_jax.configs import ACTION_CHOICES, STRATEGIES, TELEPORT_STRATEGIES, WALKING_OF, WALKING_STRATEGIES
from birl_jax.mdp import DEFAULT_TIE_TOL, FiniteMDP, optimal_action_mask, sum_over_actions, value_iteration
from birl_jax.particles import over_positive
from birl_jax.sampling import categorical_from_uniform, index_from_bits, uniform_choice

__all__ = ["ACTION_CHOICES", "CRITERIA", "STRATEGIES", "TELEPORT_STRATEGIES", "WALKING_OF", "WALKING_STRATEGIES",
           "QueryCache", "action_information", "choose_action", "choose_query", "entropy", "move",
           "mutual_information", "plan_action", "plan_values", "query_cache"]


class QueryCache(NamedTuple):
    """What the active criteria need of each reward slot at the query states."""

    policies: jax.Array  # [N, Q, A] float32, uniform over each slot's optimal actions
    entropies: jax.Array  # [N, Q] float32, the entropy of each of those policies


def _entropy(p: jax.Array) -> jax.Array:
    return -sum_over_actions(jnp.where(p > 0, p * jnp.log(jnp.where(p > 0, p, 1.0)), 0.0))


def policy_cache(masks: jax.Array) -> QueryCache:
    """The cache of optimal-action masks ``[N, Q, A]``.

    Each policy is uniform over its optimal actions, so its entropy is the log of their number: one log per
    (slot, state) instead of one per action (the logs were most of a proposal chunk's query cache)."""
    counts = sum_over_actions(masks.astype(jnp.float32))  # [N, Q], at least 1
    return QueryCache(masks / counts[..., None], jnp.log(counts))


def query_cache(q_values: jax.Array, query_states: jax.Array, tie_tol: float = DEFAULT_TIE_TOL) -> QueryCache:
    """The cache of slots' Q-values ``[N, S, A]`` at the query states ``[Q]``."""
    return policy_cache(optimal_action_mask(q_values[:, query_states, :], tie_tol))


def weighted_sum(slot_weights: jax.Array, values):
    """``sum_n w_n values[n]`` for a pytree of ``[N, ...]`` leaves, over the slots of positive weight only
    (``particles.over_positive``): the query cache's 31 MB at full size are mostly not read."""
    zeros = jax.tree.map(lambda x: jnp.zeros(x.shape[1:], jnp.float32), values)
    return over_positive(slot_weights, lambda picked, w: jax.tree.map(
        lambda x: jnp.tensordot(w, x[picked], axes=1), values), zeros)


def cached_entropy(cache: QueryCache, slot_weights: jax.Array) -> jax.Array:
    """Entropy of the posterior-mean optimal-action distribution at each query state: ``[Q]``."""
    return _entropy(weighted_sum(slot_weights, cache.policies))


def cached_mutual_information(cache: QueryCache, slot_weights: jax.Array) -> jax.Array:
    """Mutual information between the optimal action and the reward particle: ``[Q]``."""
    policy, entropy = weighted_sum(slot_weights, (cache.policies, cache.entropies))
    return _entropy(policy) - entropy


def entropy(masks: jax.Array, slot_weights: jax.Array) -> jax.Array:
    """Entropy of the posterior-mean optimal-action distribution: ``[N, Q, A]``, ``[N]`` -> ``[Q]``."""
    return cached_entropy(policy_cache(masks), slot_weights)


def mutual_information(masks: jax.Array, slot_weights: jax.Array) -> jax.Array:
    """Mutual information between the optimal action and the reward particle: ``[N, Q, A]``, ``[N]`` -> ``[Q]``."""
    return cached_mutual_information(policy_cache(masks), slot_weights)


CRITERIA = {"mi": cached_mutual_information, "entropy": cached_entropy}


def choose_query(rng_key, strategy: str, query_states, q_values, slot_weights, *, criterion: str = "mi",
                 tie_tol: float = DEFAULT_TIE_TOL, cache: QueryCache | None = None):
    """A query state (int32 ``[]``).

    Args:
      strategy: ``"active"`` or ``"random"``.
      query_states: ``[Q]`` the task's query states.
      q_values: ``[N, S, A]`` the reward slots' Q-values; slot_weights ``[N]``.
      cache: the slots' ``QueryCache`` if kept (else computed from ``q_values``).
    """
    if strategy == "random":
        return query_states[index_from_bits(jax.random.bits(rng_key), query_states.shape[0])]
    cache = query_cache(q_values, query_states, tie_tol) if cache is None else cache
    scores = CRITERIA[criterion](cache, slot_weights)
    best = scores >= jnp.max(scores) - 1e-6
    return query_states[uniform_choice(jax.random.bits(rng_key, best.shape), best)]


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
        return categorical_from_uniform(jax.random.uniform(rng_key), policy)
    greedy = jnp.argmax(slot_weights @ q_at_x).astype(jnp.int32)
    if choice == "greedy":
        return greedy
    explore, action = jax.random.uniform(rng_key, (2,))
    uniform = categorical_from_uniform(action, jnp.ones(q_at_x.shape[-1], jnp.float32))
    return jnp.where(explore < epsilon, uniform, greedy).astype(jnp.int32)


def action_information(cache: QueryCache, slot_weights: jax.Array) -> jax.Array:
    """``[Q, A]``: the mutual information between "action a is optimal at query state q" and the reward
    particle, ``H_b(sum_i w_i [a in A*_i(q)])`` (each particle's answer is certain): the MI criterion for the
    question a walking robot can ask, one action where it stands."""
    optimal = weighted_sum(slot_weights, cache.policies > 0)
    optimal = jnp.clip(optimal, 0.0, 1.0)
    return _entropy(jnp.stack([optimal, 1.0 - optimal], axis=-1))


def plan_values(mdp: FiniteMDP, bonus: jax.Array, *, rel_tol: float = 1e-4, max_iters: int = 2000) -> jax.Array:
    """``Q [S, A]`` of the reward ``bonus [S, A]``, by value iteration on ``mdp`` until the values move by less
    than ``rel_tol`` times the largest bonus."""
    tol = rel_tol * jnp.maximum(jnp.max(jnp.abs(bonus)), 1e-12)
    return value_iteration(mdp, bonus, max_iters=max_iters, tol=tol)[0]


def plan_action(rng_key, mdp: FiniteMDP, query_states, cache: QueryCache, slot_weights, position) -> jax.Array:
    """The walking robot's action at ``position`` (int32 ``[]``): ``action_information`` at the query states as a
    reward per state and action (0 elsewhere), planned by ``plan_values``; a best action there, uniform among
    ties."""
    bonus = jnp.zeros((mdp.num_states, mdp.num_actions), jnp.float32).at[query_states].set(
        action_information(cache, slot_weights))
    q_here = plan_values(mdp, bonus)[position]
    best = q_here >= jnp.max(q_here) - 1e-6 * jnp.maximum(jnp.abs(jnp.max(q_here)), 1e-12)
    return uniform_choice(jax.random.bits(rng_key, best.shape), best)


def move(rng_key, mdp: FiniteMDP, state, action) -> jax.Array:
    """A successor of ``(state, action)`` drawn from ``mdp``'s dynamics (int32 ``[]``)."""
    k = categorical_from_uniform(jax.random.uniform(rng_key), mdp.next_prob[state, action])
    return mdp.next_state[state, action, k].astype(jnp.int32)
