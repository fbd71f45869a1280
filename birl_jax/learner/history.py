"""The default scheme: every filter re-scored on the whole history at every step.

At each step each filter is scored on the whole history under the current
estimate of the other two (``birl_jax.learner.coupling``); the change of a
particle's score is its incremental weight (SMC with a moving target), the
ESS triggers resampling, and ``reward_moves`` reward particles, every mixture
particle and every meaning table take Metropolis-Hastings moves scored on the
whole history. Re-scoring lets an early mistake of one filter be undone once
the others improve; moves at every step keep the reward particles exploring
even when their weights are equal (docs/model.md section 5, failure (b)).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp

from birl_jax.learner.config import LearnerSpec
from birl_jax.learner.coupling import Coupling, ProtocolKeys
from birl_jax.learner.moves import adaptive_movers, move_rewards, record_features
from birl_jax.learner.reward_scoring import RewardScoring
from birl_jax.learner.state import (
    Features,
    History,
    LearnerState,
    RewardFilter,
    StepInfo,
    drop_impossible_step,
    no_particle_left,
)
from birl_jax.particles import effective_sample_size, resample_if_needed

__all__ = ["Recorded", "Reweighted", "Stages", "build_kernel", "make_stages", "reweight_rewards"]


def reweight_rewards(rng_key, spec: LearnerSpec, coupling: Coupling, rewards: RewardFilter, history: History,
                     mixture, profile_emission, profile_log_prior, scores=None):
    """Re-score every slot on the whole history, reweight the particles by the change, resample on low ESS.

    ``scores``: ``[N]`` the slots' new scores where the caller has them (the collapsed scoring's cache), else
    ``coupling.score_rewards`` on the whole history.

    Returns:
      ``(rewards, increment[P], ess, resampled)``: each particle's change of
      score (its incremental log-weight) and the ESS, before resampling.
    """
    if scores is None:
        scores = coupling.score_rewards(rewards.features, history, mixture, profile_emission, profile_log_prior)
    old = rewards.log_lik[rewards.slot]
    increment = jnp.where(old > -jnp.inf, scores[rewards.slot] - old, -jnp.inf)  # a dead particle stays dead
    log_w = rewards.log_weights + increment
    ess = effective_sample_size(log_w)
    ancestors, log_w, resampled = resample_if_needed(rng_key, log_w, spec.config.ess_threshold,
                                                     spec.config.resampling)
    rewards = rewards._replace(slot=rewards.slot[ancestors], log_weights=log_w, log_lik=scores)
    return rewards, increment, ess, resampled


class Recorded(NamedTuple):
    """The step's observation recorded: the history with it, the mixture plug-in, the slots with its features."""

    history: History
    mixture: jax.Array  # [8]
    rewards: RewardFilter
    newest: Features  # the newest step's action models, [1, ..., N]


class Reweighted(NamedTuple):
    """The slots re-scored and the particles reweighted (and resampled on low ESS)."""

    rewards: RewardFilter
    increment: jax.Array  # [P] each particle's incremental log-weight
    ess: jax.Array  # [] before resampling
    resampled: jax.Array  # [] bool


class Stages(NamedTuple):
    """The history kernel's step as named stages, each a pure function of the state before the step and of
    what the stages before it returned; ``build_kernel`` composes them, ``birl-jax bench`` times each.

    ``record(state, x, a, g) -> Recorded``; ``reweight(key, state, recorded) -> Reweighted``;
    ``predict(state, recorded, reweighted) -> (log_predictive[], impossible[])``;
    ``move(key, state, recorded, reweighted, allowed) -> (rewards, acceptance[], solved[])``;
    ``protocol(keys, state, recorded, rewards) -> coupling.ProtocolUpdate``;
    ``finish(state, recorded, reweighted, predictive, impossible, moved, protocol) -> (state, StepInfo)``.
    """

    record: Callable
    reweight: Callable
    predict: Callable
    move: Callable
    protocol: Callable
    finish: Callable


def make_stages(spec: LearnerSpec, coupling: Coupling, scoring: RewardScoring) -> Stages:
    """The stages of the history scheme's step (see ``Stages``)."""

    def record(state: LearnerState, x, a, g) -> Recorded:
        history = state.history.append(x, a, g)
        rewards, newest = record_features(spec, state.rewards, history)
        return Recorded(history, coupling.mixture(state.mixtures), rewards, newest)

    def reweight(rng_key, state: LearnerState, recorded: Recorded) -> Reweighted:
        rewards, cached = scoring.step_scores(recorded.rewards, state, recorded.newest, recorded.history)
        return Reweighted(*reweight_rewards(rng_key, spec, coupling, rewards, recorded.history, recorded.mixture,
                                            state.profile_emission, state.profile_log_prior, cached))

    def predict(state: LearnerState, recorded: Recorded, reweighted: Reweighted):
        predictive = coupling.log_predictive(coupling.reward_weights(state.rewards), state.rewards.log_weights,
                                             recorded.newest, reweighted.increment, recorded.history,
                                             recorded.mixture, state.profile_emission)
        return predictive, no_particle_left(state.rewards.log_weights + reweighted.increment)  # every likelihood 0

    def move(rng_key, state: LearnerState, recorded: Recorded, reweighted: Reweighted, allowed):
        terms, score = scoring.for_proposals(state, recorded.history, recorded.mixture)
        movers = adaptive_movers(spec, state.rewards.log_weights, reweighted.increment, recorded.history.count) \
            if spec.config.rejuvenation == "adaptive" else None
        return move_rewards(rng_key, spec, reweighted.rewards, recorded.history, score, allowed=allowed, terms=terms,
                            num_movers=movers)

    def protocol(keys: ProtocolKeys, state: LearnerState, recorded: Recorded, rewards: RewardFilter):
        return coupling.update_protocol(keys, rewards.features, coupling.reward_weights(rewards), recorded.history,
                                        state.mixtures, state.tables, state.profile_emission, state.profile_log_prior)

    def finish(state: LearnerState, recorded: Recorded, reweighted: Reweighted, predictive, impossible, moved,
               protocol) -> tuple[LearnerState, StepInfo]:
        rewards, accept_reward, solved = moved
        impossible = impossible | no_particle_left(protocol.tables.log_weights) | no_particle_left(
            protocol.mixtures.log_weights)
        info = StepInfo(predictive, reweighted.ess, protocol.ess_mixture, protocol.ess_tables, reweighted.resampled,
                        accept_reward, protocol.accept_mixture, protocol.accept_tables, solved, impossible)
        new_state = LearnerState(rewards, protocol.mixtures, protocol.tables, recorded.history,
                                 protocol.profile_emission, state.log_evidence + predictive, state.profile_log_prior)
        return drop_impossible_step(impossible, state, new_state), info

    return Stages(record, reweight, predict, move, protocol, finish)


def build_kernel(spec: LearnerSpec, coupling: Coupling, scoring: RewardScoring):
    """``step(rng_key, state, x, a, g) -> (state, StepInfo)`` of the history scheme: its ``Stages`` in turn."""
    stages = make_stages(spec, coupling, scoring)

    def step(rng_key, state: LearnerState, x, a, g) -> tuple[LearnerState, StepInfo]:
        resample_key, move_key, mixture_resample_key, mixture_move_key, table_key = jax.random.split(rng_key, 5)
        recorded = stages.record(state, x, a, g)
        reweighted = stages.reweight(resample_key, state, recorded)
        predictive, impossible = stages.predict(state, recorded, reweighted)
        moved = stages.move(move_key, state, recorded, reweighted, jnp.isfinite(predictive) & ~impossible)
        protocol = stages.protocol(ProtocolKeys(mixture_resample_key, mixture_move_key, table_key), state, recorded,
                                   moved[0])
        return stages.finish(state, recorded, reweighted, predictive, impossible, moved, protocol)

    return step
