"""What is measured at every step of a run (MODEL.md section 6).

- ``policy_loss``: mean over states of ``V*_true(s) - V^pi(s)`` under the true
  reward, pi uniform over the optimal set of the posterior-mean reward (both
  values by exact policy evaluation, so a perfect policy scores 0);
- ``wrong_action_fraction``: fraction of states where pi puts mass outside
  ``A*(s, R_true)``;
- ``true_profile_weight``: ``M_bar . M_true`` (the posterior-mean weight of the
  true profile for a pure teacher); ``mixture_tv``: ``0.5 |M_bar - M_true|_1``;
- ``symbols_correct``: unknown words whose most probable meaning is the true
  one; ``identifiable_symbols_correct``: the same over the words whose true
  meaning the teacher's profiles can express.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from birl_jax.feedback import NAME_ACTION, PROFILE_TABLE, SAY_CORRECT, SAY_NONE, SAY_WRONG
from birl_jax.mdp import (
    DEFAULT_TIE_TOL,
    greedy_policy,
    optimal_action_mask,
    policy_evaluation,
    value_iteration,
)

__all__ = ["METRIC_NAMES", "Truth", "expressible_meanings", "make_truth", "run_metrics"]

METRIC_NAMES = (
    "policy_loss",
    "wrong_action_fraction",
    "true_profile_weight",
    "mixture_tv",
    "symbols_correct",
    "identifiable_symbols_correct",
)


class Truth(NamedTuple):
    """What a run is scored against (a pytree, vmappable over runs)."""

    reward: jax.Array  # [S, A] float32
    optimal_mask: jax.Array  # [S, A] bool
    optimal_values: jax.Array  # [S] float32
    mixture: jax.Array  # [8] float32
    table: jax.Array  # [n_unknown] int32, true meanings of the unknown words
    identifiable: jax.Array  # [n_unknown] bool


def expressible_meanings(mixture: jax.Array, num_actions: int) -> jax.Array:
    """``[F]`` bool: the meanings some profile of the mixture's support can mean."""
    used = jnp.zeros(4, bool)
    for column in (0, 1):
        used = used | jnp.any((mixture[:, None] > 0) & (jnp.asarray(PROFILE_TABLE[:, column])[:, None] == jnp.arange(4)), axis=0)
    actions = jnp.full(num_actions, used[NAME_ACTION])
    return jnp.concatenate([actions, used[jnp.asarray([SAY_CORRECT, SAY_WRONG, SAY_NONE])]])


def make_truth(task, reward, mixture, table, *, solve_iters: int = 400, eval_iters: int = 1000,
               tie_tol: float = DEFAULT_TIE_TOL) -> Truth:
    """The truth of one run: solves the true task (jittable)."""
    q, _ = value_iteration(task.mdp, reward, max_iters=solve_iters)
    mask = optimal_action_mask(q, tie_tol)
    values = policy_evaluation(task.mdp, reward, greedy_policy(q, tie_tol), max_iters=eval_iters)
    mixture = jnp.asarray(mixture, jnp.float32)
    table = jnp.asarray(table, jnp.int32)
    identifiable = expressible_meanings(mixture, task.num_actions)[table]
    return Truth(reward, mask, values, mixture, table, identifiable)


def run_metrics(task, truth: Truth, mean_reward, mixture_mean, meaning_marginals, *, solve_iters: int = 200,
                eval_iters: int = 1000, tie_tol: float = DEFAULT_TIE_TOL) -> dict[str, jax.Array]:
    """The six metrics of one run at one step (scalars).

    Args:
      mean_reward: ``[S, A]`` the posterior-mean reward.
      mixture_mean: ``[8]`` the posterior-mean mixture.
      meaning_marginals: ``[n_unknown, F]``.
    """
    q, _ = value_iteration(task.mdp, mean_reward, max_iters=solve_iters)
    policy = greedy_policy(q, tie_tol)
    values = policy_evaluation(task.mdp, truth.reward, policy, max_iters=eval_iters)
    wrong = jnp.any((policy > 0) & ~truth.optimal_mask, axis=-1)
    correct_symbols = jnp.argmax(meaning_marginals, axis=-1) == truth.table
    return {
        "policy_loss": jnp.mean(truth.optimal_values - values),
        "wrong_action_fraction": jnp.mean(wrong.astype(jnp.float32)),
        "true_profile_weight": mixture_mean @ truth.mixture,
        "mixture_tv": 0.5 * jnp.sum(jnp.abs(mixture_mean - truth.mixture)),
        "symbols_correct": jnp.sum(correct_symbols).astype(jnp.float32),
        "identifiable_symbols_correct": jnp.sum(correct_symbols & truth.identifiable).astype(jnp.float32),
    }



