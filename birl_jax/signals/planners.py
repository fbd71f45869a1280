"""Planners: where a robot that walks goes next (Grizou's thesis, chapter ``planning``; UAI 2014).

The robot acts only where it stands. Before ``init_steps`` signals it acts at random, and once a
hypothesis is identified it follows that hypothesis's optimal policy (``session``); in between, the
planner chooses:

- ``random``: any action, uniformly.
- ``greedy``: an optimal action of the most probable hypothesis.
- ``epsilon-greedy``: greedy, a random action with probability ``planner_epsilon``.
- ``task-uncertainty``: an exploration bonus per state and action, the entropy of the hypotheses'
  weighted vote on what the teacher would mean there, ``H(sum_h p_h W[h, s, a, :])`` (``W``: the
  frame's meaning probabilities; lfui's ``task_uncertainty_discrete_policies`` uses the weighted variance
  ``sum_c var_p(W[:, s, a, c])``, which orders the actions the same in a noiseless two-meaning frame);
  planned by value iteration.
- ``signal-uncertainty``: the thesis's measure in the signal space. For ``N`` signals sampled from those
  received, hypothesis ``h``'s decoder says how likely each meaning is (``P[n, h, c]``, tempered by its
  confusion like the likelihood), so ``m[h, s, a, n] = sum_c W[h, s, a, c] P[n, h, c]`` is how well signal
  ``n`` would match what ``h`` expects after ``a`` in ``s``; the bonus is how much the hypotheses, weighted
  by their probability, disagree on it: ``sum_n var_p(m[:, s, a, n])`` (lfui's
  ``signal_uncertainty_discrete_policies_sample_based``); planned by value iteration.
- ``signal-and-goal`` (beyond the thesis): the signal bonus weighed by how near the probable goals it
  is collected, ``B[s, a] (1 + planner_goal_weight near[s] / max near)`` with
  ``near[s] = sum_h p_h gamma^{d(s, goal_h)}`` (``(1 - gamma) max_a Q*_h[s, a]``, ``Q*_h`` the value of
  ``h``'s goal, one a step there), planned by value iteration: once the robot is confident it is then
  near the goal, and where no signal would tell the hypotheses apart nothing draws it. See
  ``docs/planning.md`` for why.

Value iteration on a bonus ``B[s, a]``: ``Q[s, a] = B[s, a] + gamma max_a' Q[next(s, a), a']``, discount
``worlds.GAMMA``, to a relative tolerance; the robot takes a best action of ``Q`` at its state, uniform
among ties.

Every hypothesis, state, action and sampled signal is one computation: the bonus's mean and second
moment over hypotheses are two matrix products, ``[S A, H C] x [H C, N]`` and ``[S A, H P] x [H P, N]``
(``P = C (C + 1) / 2`` products of two meanings), against tables built once per session.

Axes: H hypotheses, S states, A actions, C meanings, N sampled signals.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from birl_jax.configs import LEGACY_PLANNERS, PLANNERS
from birl_jax.signals.frames import meaning_probs
from birl_jax.signals.worlds import GAMMA

__all__ = ["BONUS_PLANNERS", "LEGACY_PLANNERS", "PLANNERS", "PlanTables", "best_action", "goal_proximity",
           "plan_tables", "signal_uncertainty", "task_uncertainty"]

BONUS_PLANNERS = ("task-uncertainty", "signal-uncertainty", "signal-and-goal")


class PlanTables(NamedTuple):
    """A session's constant planning arrays (``K = S A`` state-action pairs, ``s A + a``)."""

    labels: jax.Array  # [H, K, C] the learner's meaning probabilities W
    label_pairs: jax.Array  # [H, K, P] W_c W_c' for c <= c', off-diagonal pairs doubled
    proximity: jax.Array  # [H, S] gamma^{d(s, goal_h)}, (1 - gamma) max_a Q*_h (signal-and-goal; else [H, 0])


def _pairs(count: int) -> tuple[np.ndarray, np.ndarray]:
    return np.triu_indices(count)


def plan_tables(frame: str, optimal: np.ndarray, alpha: float, q_values: np.ndarray | None,
                dtype=jnp.float32, gamma: float = GAMMA) -> PlanTables:
    """The tables of the bonuses (planned by ``mdp.q_iteration``) from ``optimal [H, S, A]`` (and ``q_values [H, S, A]``, the
    hypotheses' optimal values of discount ``gamma``, or None)."""
    optimal = jnp.asarray(optimal)
    num_hyp, num_states, num_actions = optimal.shape
    per_action = jax.vmap(lambda here: jax.vmap(lambda a: meaning_probs(frame, here, a, alpha))(
        jnp.arange(num_actions)), in_axes=1)  # [S, A, H, C]
    labels = jnp.moveaxis(per_action(optimal), 2, 0).reshape(num_hyp, num_states * num_actions, -1).astype(dtype)
    first, second = _pairs(labels.shape[-1])
    doubled = jnp.where(first == second, 1.0, 2.0).astype(dtype)
    pairs = labels[..., first] * labels[..., second] * doubled
    proximity = jnp.zeros((num_hyp, 0), dtype) if q_values is None else \
        jnp.asarray((1.0 - gamma) * np.asarray(q_values).max(axis=2), dtype)
    return PlanTables(labels, pairs, proximity)


def task_uncertainty(tables: PlanTables, probs: jax.Array) -> jax.Array:
    """``[K]``: the entropy of the hypotheses' weighted vote on the meaning, ``probs [H]``."""
    vote = jnp.einsum("h,hkc->kc", probs, tables.labels)
    return -jnp.sum(jnp.where(vote > 0, vote * jnp.log(jnp.where(vote > 0, vote, 1.0)), 0.0), axis=-1)


def signal_uncertainty(tables: PlanTables, probs: jax.Array, predicted: jax.Array, mask: jax.Array) -> jax.Array:
    """``[K]``: ``sum_n mask[n] var_p(m[:, k, n])`` with ``m[h, k, n] = sum_c W[h, k, c] predicted[n, h, c]``.

    ``probs [H]`` the hypotheses' probabilities, ``predicted [N, H, C]`` each decoder's meaning probabilities
    of ``N`` sampled signals, ``mask [N]`` which samples count. The variance is ``E_p[m^2] - E_p[m]^2``, each
    moment one matrix product.
    """
    first, second = _pairs(predicted.shape[-1])
    by_hypothesis = jnp.swapaxes(predicted, 0, 1)  # [H, N, C]
    weighted = probs[:, None, None] * by_hypothesis
    mean = jnp.einsum("hkc,hnc->kn", tables.labels, weighted)
    square = jnp.einsum("hkp,hnp->kn", tables.label_pairs, weighted[..., first] * by_hypothesis[..., second])
    return jnp.sum(jnp.maximum(square - mean**2, 0.0) * mask, axis=-1)


def goal_proximity(tables: PlanTables, probs: jax.Array) -> jax.Array:
    """``near [S]``: how near each state is to the probable goals, ``sum_h p_h gamma^{d(s, goal_h)}``."""
    return probs @ tables.proximity


def best_action(key, q_here: jax.Array) -> jax.Array:
    """An action of ``q_here [A]`` within ``1e-6`` (relative) of the best, uniform among them."""
    top = q_here.max()
    best = q_here >= top - 1e-6 * jnp.maximum(jnp.abs(top), 1e-30)
    return jax.random.choice(key, q_here.shape[0], p=best / best.sum()).astype(jnp.int32)
