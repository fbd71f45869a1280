"""The default scheme: every filter re-scored on the whole history at every step.

At each step each filter is scored on the whole history under the current
estimate of the other two (``birl_jax.learner.coupling``); the change of a
particle's score is its incremental weight (SMC with a moving target), the
ESS triggers resampling, and ``reward_moves`` reward particles, every mixture
particle and every meaning table take Metropolis-Hastings moves scored on the
whole history. Re-scoring lets an early mistake of one filter be undone once
the others improve; moves at every step keep the reward particles exploring
even when their weights are equal (MODEL.md section 5, failure (b)).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from birl_jax.learner import collapsed
from birl_jax.learner.config import LearnerSpec
from birl_jax.learner.coupling import Coupling, ProtocolKeys
from birl_jax.learner.moves import move_rewards, record_features
from birl_jax.learner.state import (
    Features,
    History,
    LearnerState,
    RewardFilter,
    StepInfo,
    drop_impossible_step,
    no_particle_left,
)
from birl_jax.particles import effective_sample_size, normalize, resample_if_needed

__all__ = ["build_kernel", "collapsed_scores", "reweight_rewards"]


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


def collapsed_scores(spec: LearnerSpec, rewards: RewardFilter, before: LearnerState, newest: Features,
                     history: History) -> tuple[RewardFilter, jax.Array]:
    """The collapsed scoring's step: every slot's cached terms with the newest step added, and its scores ``[N]``.

    ``rewards`` already holds the newest step's features (``record_features``);
    ``before`` is the state before the step, whose last feature row the append
    overwrote if the history was full.
    """
    last = before.rewards.features
    replaced = Features(last.named[-1:], last.p_correct[-1:])
    terms = collapsed.add_step(spec.vocabulary, spec.config.epsilon, rewards.terms, newest, history,
                               before.history, replaced)
    return rewards._replace(terms=terms), collapsed.scores(terms, normalize(before.profile_log_prior))


def build_kernel(spec: LearnerSpec, coupling: Coupling):
    """``step(rng_key, state, x, a, g) -> (state, StepInfo)`` of the history scheme."""

    def step(rng_key, state: LearnerState, x, a, g) -> tuple[LearnerState, StepInfo]:
        resample_key, move_key, mixture_resample_key, mixture_move_key, table_key = jax.random.split(rng_key, 5)
        history = state.history.append(x, a, g)
        mixture = coupling.mixture(state.mixtures)
        rewards, newest = record_features(spec, state.rewards, history)
        cached = None
        if spec.reward_scoring == "collapsed":  # each slot's terms cached: add the newest step's, score from them
            rewards, cached = collapsed_scores(spec, rewards, state, newest, history)
        rewards, increment, ess_reward, resampled = reweight_rewards(
            resample_key, spec, coupling, rewards, history, mixture, state.profile_emission,
            state.profile_log_prior, cached)
        predictive = coupling.log_predictive(coupling.reward_weights(state.rewards), state.rewards.log_weights,
                                             newest, increment, history, mixture, state.profile_emission)
        impossible = no_particle_left(state.rewards.log_weights + increment)  # every particle's likelihood is 0
        if spec.reward_scoring == "collapsed":  # proposals: their terms on the whole history, scored from them
            config = spec.config
            terms = functools.partial(collapsed.history_terms, spec.vocabulary, config.epsilon, history=history,
                                      block=config.history_block)
            score = functools.partial(collapsed.scores, profile_log_prior=normalize(state.profile_log_prior))
        else:
            terms = None
            score = functools.partial(coupling.score_rewards, history=history, mixture=mixture,
                                      profile_emission=state.profile_emission,
                                      profile_log_prior=state.profile_log_prior)
        rewards, accept_reward, solved = move_rewards(move_key, spec, rewards, history, score,
                                                      allowed=jnp.isfinite(predictive) & ~impossible, terms=terms)
        protocol = coupling.update_protocol(
            ProtocolKeys(mixture_resample_key, mixture_move_key, table_key), rewards.features,
            coupling.reward_weights(rewards), history, state.mixtures, state.tables, state.profile_emission,
            state.profile_log_prior)
        impossible = impossible | no_particle_left(protocol.tables.log_weights) | no_particle_left(
            protocol.mixtures.log_weights)
        info = StepInfo(predictive, ess_reward, protocol.ess_mixture, protocol.ess_tables, resampled,
                        accept_reward, protocol.accept_mixture, protocol.accept_tables, solved, impossible)
        new_state = LearnerState(rewards, protocol.mixtures, protocol.tables, history, protocol.profile_emission,
                                 state.log_evidence + predictive, state.profile_log_prior)
        return drop_impossible_step(impossible, state, new_state), info

    return step
