"""What is measured at every step of a run (docs/model.md section 6).

- ``policy_loss``: mean over states of ``V*_true(s) - V^pi(s)`` under the true
  reward, pi uniform over the optimal set of the posterior-mean reward (both
  values by exact policy evaluation, so a perfect policy scores 0);
- ``wrong_action_fraction``: fraction of states where pi puts mass outside
  ``A*(s, R_true)``;
- ``true_profile_weight``: ``M_bar . M_true`` (the posterior-mean weight of the
  true profile for a pure teacher); ``mixture_tv``: ``0.5 |M_bar - M_true|_1``;
- ``symbols_correct``: unknown words whose most probable meaning is the true
  one; ``identifiable_symbols_correct``: the same over the words whose true
  meaning the teacher's profiles can express;
- ``heard_symbols``: unknown words heard at least ``HEARD_TIMES`` (3) times with
  their true meaning so far; ``heard_symbols_correct``: of those, the words whose
  most probable meaning is the true one (the fairest of the three counts: a word
  never heard cannot be learned);
- ``heard_distinguishable_symbols`` and ``heard_distinguishable_symbols_correct``:
  the same two counts over the words whose true meaning is distinguishable
  under the truth (``distinguishable_meanings``). Where two meanings are
  interchangeable (in a task with nothing to collect, every move, stay and
  release is optimal in every state), swapping them in the table leaves the
  likelihood of every log unchanged, so no learner can tell which word is which;
  a hearing of such a word is evidence of nothing.

"Heard with its true meaning" is decided from what a log shows, the step
``(x, a, g)`` and the truth: ``g`` is unknown word w and w's true meaning is one
the teacher could have meant after ``a`` in ``x`` (``teacher_meanings``). Noise
that turns the teacher's word into one that does not fit is excluded; noise that
happens to draw a word whose meaning fits (probability at most epsilon / U per
step) cannot be told from the teacher saying it, and counts.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from birl_jax.families import PARTICLE
from birl_jax.feedback import NAME_ACTION, PROFILE_TABLE, SAY_CORRECT, SAY_NONE, SAY_WRONG
from birl_jax.mdp import (
    DEFAULT_TIE_TOL,
    greedy_policy,
    optimal_action_mask,
    policy_evaluation,
    value_iteration,
)

__all__ = ["HEARD_TIMES", "METRIC_NAMES", "MetricValues", "Truth", "distinguishable_meanings", "expressible_meanings",
           "heard_increment", "initial_metric_values", "make_truth", "run_metrics", "teacher_meanings", "warm_run_metrics"]

METRIC_NAMES = PARTICLE.metric_names  # what a run records per step (``[steps + 1]``), its home: families
HEARD_TIMES = 3


class Truth(NamedTuple):
    """What a run is scored against (a pytree, vmappable over runs)."""

    reward: jax.Array  # [S, A] float32
    optimal_mask: jax.Array  # [S, A] bool
    optimal_values: jax.Array  # [S] float32
    mixture: jax.Array  # [8] float32
    table: jax.Array  # [n_unknown] int32, true meanings of the unknown words
    identifiable: jax.Array  # [n_unknown] bool, true meaning expressible by the mixture
    distinguishable: jax.Array  # [n_unknown] bool, true meaning distinguishable under the truth


def expressible_meanings(mixture: jax.Array, num_actions: int) -> jax.Array:
    """``[F]`` bool: the meanings some profile of the mixture's support can mean."""
    used = jnp.zeros(4, bool)
    for column in (0, 1):
        used = used | jnp.any((mixture[:, None] > 0) & (jnp.asarray(PROFILE_TABLE[:, column])[:, None] == jnp.arange(4)), axis=0)
    actions = jnp.full(num_actions, used[NAME_ACTION])
    return jnp.concatenate([actions, used[jnp.asarray([SAY_CORRECT, SAY_WRONG, SAY_NONE])]])


def distinguishable_meanings(optimal_mask: jax.Array, mixture: jax.Array, query_states: jax.Array,
                             table: jax.Array, known_counts=None) -> jax.Array:
    """``[F]`` bool: the meanings no other meaning can stand in for under the truth.

    Meanings f and f' are interchangeable when every profile of the mixture's
    support means them with the same probability after every action in every
    query state (Table I: ``p_k(f | x, a, R_true)``, "A" spread over the
    optimal set), and either they have as many known words and as many unknown
    words (in ``table``), or neither is ever meant (their words are heard only
    as noise, whatever their counts). Then swapping f and f' among the unknown
    words leaves ``p(g | x, a)`` of every utterance unchanged: the true table
    and the swapped one have the same posterior after any session. f is
    distinguishable when it has no such partner. (For a mixed teacher the
    likelihood sees only the mixture's average, so profile by profile is the
    stricter test for a partner: it may call a meaning distinguishable that
    the average would not; for a pure teacher the two agree.)

    Args:
      optimal_mask: ``[S, A]`` bool, ``A*(s, R_true)``.
      mixture: ``[8]`` the true mixture.
      query_states: ``[Q]`` the states a query can place the learner in.
      table: ``[n_unknown]`` int, the unknown words' true meanings.
      known_counts: ``[F]`` known words per meaning (default: one each).
    """
    mask = optimal_mask[query_states]  # [Q, A]
    num_actions = mask.shape[1]
    num_f = num_actions + 3
    responses = jnp.asarray(PROFILE_TABLE)[:, jnp.where(mask, 0, 1)]  # [8, Q, A] response after each action
    responses = jnp.where((jnp.asarray(mixture) > 0)[:, None, None], responses, -1)  # off the support: nothing
    share = mask / jnp.sum(mask, axis=-1, keepdims=True)  # [Q, B] each optimal name's share of "A"
    names = jnp.where((responses == NAME_ACTION)[..., None], share[None, :, None, :], 0.0)  # [8, Q, A, B]
    others = jnp.stack([responses == SAY_CORRECT, responses == SAY_WRONG, responses == SAY_NONE], -1)
    rows = jnp.concatenate([names, others.astype(names.dtype)], -1).reshape(-1, num_f).T  # [F, 8 * Q * A]
    known = jnp.ones(num_f, jnp.int32) if known_counts is None else jnp.asarray(known_counts, jnp.int32)
    unknown = jnp.zeros(num_f, jnp.int32).at[jnp.asarray(table, jnp.int32)].add(1)
    never = ~jnp.any(rows > 0, axis=-1)  # [F]
    counts_agree = (known[:, None] == known[None, :]) & (unknown[:, None] == unknown[None, :])
    same = jnp.all(rows[:, None, :] == rows[None, :, :], axis=-1) & (counts_agree | never[:, None])
    return ~jnp.any(same & ~jnp.eye(num_f, dtype=bool), axis=-1)


def make_truth(task, reward, mixture, table, *, known_counts=None, solve_iters: int = 400, eval_iters: int = 1000,
               tie_tol: float = DEFAULT_TIE_TOL) -> Truth:
    """The truth of one run: solves the true task (jittable). ``known_counts``: ``[F]`` known words per
    meaning, for ``distinguishable_meanings`` (default: one each)."""
    q, _ = value_iteration(task.mdp, reward, max_iters=solve_iters)
    mask = optimal_action_mask(q, tie_tol)
    values = policy_evaluation(task.mdp, reward, greedy_policy(q, tie_tol), max_iters=eval_iters)
    mixture = jnp.asarray(mixture, jnp.float32)
    table = jnp.asarray(table, jnp.int32)
    identifiable = expressible_meanings(mixture, task.num_actions)[table]
    distinguishable = distinguishable_meanings(mask, mixture, task.query_states, table, known_counts)[table]
    return Truth(reward, mask, values, mixture, table, identifiable, distinguishable)


def teacher_meanings(truth: Truth, state, action) -> jax.Array:
    """``[F]`` bool: what the teacher could mean after ``action`` in ``state`` under some profile of its mixture
    (an optimal action's name, CORRECT, WRONG or NONE, as Table I says for a correct or a wrong action)."""
    mask = truth.optimal_mask[state]  # [A]
    responses = jnp.asarray(PROFILE_TABLE)[:, jnp.where(mask[action], 0, 1)]  # [8]
    said = jnp.any((truth.mixture[:, None] > 0) & (responses[:, None] == jnp.arange(4)), axis=0)  # [4] by response
    return jnp.concatenate([mask & said[NAME_ACTION], said[jnp.asarray([SAY_CORRECT, SAY_WRONG, SAY_NONE])]])


def heard_increment(truth: Truth, unknown_indices: tuple[int, ...], state, action, utterance) -> jax.Array:
    """``[n_unknown]`` int32: 1 for the unknown word heard at this step when its true meaning fits it
    (``teacher_meanings``), 0 elsewhere. ``unknown_indices`` are the words' utterance indices."""
    heard = jnp.asarray(unknown_indices, jnp.int32) == utterance
    fits = teacher_meanings(truth, state, action)[truth.table]
    return (heard & fits).astype(jnp.int32)


class MetricValues(NamedTuple):
    """What the next step's metrics start from (their warm start)."""

    mean_values: jax.Array  # [S] float32, optimal values of the posterior-mean reward
    policy_values: jax.Array  # [S] float32, V^pi of its greedy policy under the true reward


def _scores(truth: Truth, policy, values, mixture_mean, meaning_marginals, heard_counts) -> dict[str, jax.Array]:
    """The metrics from the greedy policy ``[S, A]``, its true values ``[S]`` and the words' hearing counts."""
    wrong = jnp.any((policy > 0) & ~truth.optimal_mask, axis=-1)
    correct_symbols = jnp.argmax(meaning_marginals, axis=-1) == truth.table
    if heard_counts is None:
        heard_counts = jnp.zeros(truth.table.shape, jnp.int32)
    heard = heard_counts >= HEARD_TIMES
    return {
        "policy_loss": jnp.mean(truth.optimal_values - values),
        "wrong_action_fraction": jnp.mean(wrong.astype(jnp.float32)),
        "true_profile_weight": mixture_mean @ truth.mixture,
        "mixture_tv": 0.5 * jnp.sum(jnp.abs(mixture_mean - truth.mixture)),
        "symbols_correct": jnp.sum(correct_symbols).astype(jnp.float32),
        "identifiable_symbols_correct": jnp.sum(correct_symbols & truth.identifiable).astype(jnp.float32),
        "heard_symbols": jnp.sum(heard).astype(jnp.float32),
        "heard_symbols_correct": jnp.sum(correct_symbols & heard).astype(jnp.float32),
        "heard_distinguishable_symbols": jnp.sum(heard & truth.distinguishable).astype(jnp.float32),
        "heard_distinguishable_symbols_correct": jnp.sum(correct_symbols & heard & truth.distinguishable
                                                         ).astype(jnp.float32),
    }


def run_metrics(task, truth: Truth, mean_reward, mixture_mean, meaning_marginals, *, heard_counts=None,
                solve_iters: int = 200, eval_iters: int = 1000, tie_tol: float = DEFAULT_TIE_TOL) -> dict[str, jax.Array]:
    """The metrics of one run at one step (scalars), solved from scratch with fixed iteration counts.

    Args:
      mean_reward: ``[S, A]`` the posterior-mean reward.
      mixture_mean: ``[8]`` the posterior-mean mixture.
      meaning_marginals: ``[n_unknown, F]``.
      heard_counts: ``[n_unknown]`` int, the sum of ``heard_increment`` over the steps so far (None: none heard).
    """
    q, _ = value_iteration(task.mdp, mean_reward, max_iters=solve_iters)
    policy = greedy_policy(q, tie_tol)
    values = policy_evaluation(task.mdp, truth.reward, policy, max_iters=eval_iters)
    return _scores(truth, policy, values, mixture_mean, meaning_marginals, heard_counts)


def initial_metric_values(task) -> MetricValues:
    """Zeros: the first step's metrics solve from scratch."""
    zeros = jnp.zeros(task.num_states, jnp.float32)
    return MetricValues(zeros, zeros)


def warm_run_metrics(task, truth: Truth, mean_reward, mixture_mean, meaning_marginals, previous: MetricValues, *,
                     heard_counts=None, solve_tol: float = 1e-5, max_iters: int = 1000,
                     tie_tol: float = DEFAULT_TIE_TOL) -> tuple[dict[str, jax.Array], MetricValues]:
    """``run_metrics`` warm-started from the previous step's values and solved to tolerances.

    The posterior-mean reward moves a little per step and its greedy policy
    often not at all, so both solves start next to their answer: value
    iteration stops at a Bellman residual of ``solve_tol`` (a value error of at
    most ``solve_tol * gamma / (1 - gamma)``, which moves an optimal-action set
    only where two actions are that close to a tie), policy evaluation once its
    residual stops shrinking (float32 rounding: what the 1000 sweeps of
    ``run_metrics`` reach), each within ``max_iters`` sweeps. An unchanged
    policy takes two sweeps.

    Returns:
      ``(metrics, the values the next step starts from)``.
    """
    q, _ = value_iteration(task.mdp, mean_reward, max_iters=max_iters, tol=solve_tol,
                           init_values=previous.mean_values)
    policy = greedy_policy(q, tie_tol)
    values = policy_evaluation(task.mdp, truth.reward, policy, max_iters=max_iters, tol=0.0,
                               init_values=previous.policy_values, stop_on_stall=True)
    return (_scores(truth, policy, values, mixture_mean, meaning_marginals, heard_counts),
            MetricValues(q.max(-1), values))
