"""The learner's state and step diagnostics: NamedTuples of arrays, one shape comment per leaf.

Axis letters (package docstring): N reward slots, P reward particles, P_m
mixture particles, P_g table particles, T history capacity, S states, A
actions, F meanings, U utterances.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from birl_jax.acquisition import QueryCache
from birl_jax.particles import normalize

__all__ = ["Features", "History", "LearnerState", "MixtureFilter", "RewardFilter", "StepInfo", "TableFilter",
           "drop_impossible_step", "no_particle_left", "slot_weights"]


class History(NamedTuple):
    """The steps seen so far, in fixed-size buffers."""

    states: jax.Array  # [T] int32
    actions: jax.Array  # [T] int32
    utterances: jax.Array  # [T] int32
    count: jax.Array  # [] int32, steps filled

    def steps(self, start, size: int) -> History:
        """Steps ``start .. start + size - 1`` of the buffers (``count`` kept)."""
        return History(*(jax.lax.dynamic_slice_in_dim(b, start, size) for b in self[:3]), self.count)

    def append(self, state, action, utterance) -> History:
        """The history with one more step (once full, the last step is overwritten)."""
        capacity = self.states.shape[0]
        i = jnp.minimum(self.count, capacity - 1)
        return History(self.states.at[i].set(state), self.actions.at[i].set(action),
                       self.utterances.at[i].set(utterance), jnp.minimum(self.count + 1, capacity))


class Features(NamedTuple):
    """The action model of each slot at each history step (see ``feedback.action_model``).

    Time-major, slots last (``learner.scoring``): a block of steps is one contiguous slice.
    """

    named: jax.Array  # [T, A, N] distribution of the action named under "A"
    p_correct: jax.Array  # [T, N] probability that the step's action is correct


class RewardFilter(NamedTuple):
    """Reward particles as an index map into slots of hypotheses with cached Q."""

    hypotheses: Any  # pytree, leaves [N, ...]
    q_values: jax.Array  # [N, S, A] float32
    features: Features  # cached action models at the history steps
    queries: QueryCache  # cached optimal-action policies at the query states (for the active criteria)
    log_lik: jax.Array  # [N] float32, whole-history score under the current coupling
    slot: jax.Array  # [P] int32, each particle's slot
    log_weights: jax.Array  # [P] float32
    terms: Any = None  # collapsed scoring: each slot's sufficient statistics (``collapsed.CollapsedTerms``)


class MixtureFilter(NamedTuple):
    """Feedback-mixture particles (the 8 one-hot profiles under the pure prior)."""

    mixtures: jax.Array  # [P_m, 8] float32
    log_lik: jax.Array  # [P_m] float32
    log_weights: jax.Array  # [P_m] float32


class TableFilter(NamedTuple):
    """Meaning-table particles: each unknown word's meaning index."""

    tables: jax.Array  # [P_g, n_unknown] int32
    log_lik: jax.Array  # [P_g] float32
    log_weights: jax.Array  # [P_g] float32


class LearnerState(NamedTuple):
    """One run's learner: the three filters, the history, and the per-profile emission plug-in."""

    rewards: RewardFilter
    mixtures: MixtureFilter
    tables: TableFilter
    history: History
    profile_emission: jax.Array  # [8, F, U] float32, the p(g | f) each profile's scoring plugs in
    log_evidence: jax.Array  # [] float32, running sum of log predictive probabilities
    profile_log_prior: jax.Array  # [8] float32, log prior of the pure profiles (-inf: ruled out, as --known does)


class StepInfo(NamedTuple):
    """A step's diagnostics (scalars; a run's scan stacks them to ``[T]``)."""

    log_predictive: jax.Array  # [] float32, log p(g_t | the past) under the learner before the step
    ess_reward: jax.Array  # [] float32, ESS of the reward weights before resampling
    ess_mixture: jax.Array  # [] float32
    ess_tables: jax.Array  # [] float32
    resampled_reward: jax.Array  # [] bool, the reward particles were resampled
    accept_reward: jax.Array  # [] float32, MH acceptance rate of the reward moves
    accept_mixture: jax.Array  # [] float32
    accept_tables: jax.Array  # [] float32
    solved_reward: jax.Array  # [] int32, reward proposals whose value iteration ran (the others reused a slot's Q)
    impossible: jax.Array  # [] bool, the utterance had probability zero under every reward particle (table2: or
    #                        under its plug-ins): the step was dropped (``drop_impossible_step``)


def drop_impossible_step(impossible, before: LearnerState, after: LearnerState) -> LearnerState:
    """``after``, or ``before`` where the step was ``impossible`` (every particle gave its utterance probability
    zero, as epsilon = 0 with contradicting feedback does): the observation is dropped instead of turning every
    weight into NaN. Only the small leaves are selected (history, weights, scores, protocol filters, evidence);
    a kernel must withhold its writes into the slot caches on such a step (``move_rewards(allowed=...)``), and a
    cache entry past the restored ``history.count`` is never read.
    """
    def keep(new, old):
        return jax.tree.map(lambda n, o: jnp.where(impossible, o, n), new, old)

    rewards = after.rewards._replace(
        log_lik=keep(after.rewards.log_lik, before.rewards.log_lik), slot=keep(after.rewards.slot, before.rewards.slot),
        log_weights=keep(after.rewards.log_weights, before.rewards.log_weights))
    return LearnerState(rewards, keep(after.mixtures, before.mixtures), keep(after.tables, before.tables),
                        keep(after.history, before.history), keep(after.profile_emission, before.profile_emission),
                        keep(after.log_evidence, before.log_evidence), after.profile_log_prior)


def no_particle_left(log_weights: jax.Array) -> jax.Array:
    """``[]`` bool: no particle of the stack has positive weight (every log-weight -inf or NaN)."""
    return ~jnp.any(log_weights > -jnp.inf)


def slot_weights(rewards: RewardFilter, num_slots: int) -> jax.Array:
    """``[N]`` posterior weight of each reward slot (zero where no particle refers to it)."""
    w = jnp.exp(normalize(rewards.log_weights))
    return jax.ops.segment_sum(w, rewards.slot, num_segments=num_slots)
