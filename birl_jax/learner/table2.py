"""Baseline, kept for comparison (not the default learner): the paper's Table II as written: current observation only, MAP plug-ins, jitter after resampling.

Each step samples a meaning f_t from ``p(f | g_t)`` under the table plug-in
(uniform prior over meanings), then updates each filter's weights with the
current observation only, plugging in the others' estimate (``map`` by
default): rewards with ``p(f_t | x, a, R, M*)``, mixtures with
``p(f_t | x, a, R*, M)``, tables with ``p(g_t | f_t, m)``. A filter is
resampled on low ESS, and its resampled particles are jittered (moved
without accept/reject). docs/model.md section 5 records how this locks in; it is
kept for comparison on the same seeds.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from birl_jax.learner.config import LearnerSpec
from birl_jax.learner.coupling import Coupling
from birl_jax.learner.moves import move_rewards, propose_mixtures, propose_tables, record_features
from birl_jax.learner.scoring import emission_at_steps, history_features, profile_likelihoods
from birl_jax.learner.state import (
    History,
    LearnerState,
    MixtureFilter,
    RewardFilter,
    StepInfo,
    TableFilter,
    drop_impossible_step,
    no_particle_left,
)
from birl_jax.particles import effective_sample_size, resample_if_needed

__all__ = ["build_kernel", "update_mixtures", "update_rewards", "update_tables"]


def update_rewards(resample_key, jitter_key, spec: LearnerSpec, rewards: RewardFilter, history: History,
                   meaning_lik: jax.Array):
    """Reweight by ``meaning_lik[N] = p(f_t | x, a, R_s, M*)``, resample on low ESS, jitter the resampled.

    Nothing is resampled or jittered where every particle's weight is zero (the step is then dropped).

    Returns:
      ``(rewards, ess, resampled, value iterations solved, impossible)``: ``impossible`` where every
      particle's weight is zero.
    """
    config = spec.config
    log_w = rewards.log_weights + jnp.log(meaning_lik)[rewards.slot]
    ess = effective_sample_size(log_w)
    impossible = no_particle_left(log_w)
    ancestors, log_w, resampled = resample_if_needed(resample_key, log_w, config.ess_threshold, config.resampling)
    resampled = resampled & ~impossible
    rewards = rewards._replace(slot=rewards.slot[ancestors], log_weights=log_w)
    jittered, _, solved = move_rewards(jitter_key, spec, rewards, history, lambda f: jnp.zeros(f.p_correct.shape[-1]),
                               accept_all=True)
    rewards = jax.tree.map(lambda new, old: jnp.where(resampled, new, old), jittered, rewards)
    return rewards, ess, resampled, jnp.where(resampled, solved, 0), impossible


def update_mixtures(resample_key, jitter_key, spec: LearnerSpec, mixtures: MixtureFilter, meaning_lik_best):
    """Reweight by ``p(f_t | x, a, R*, M)`` (``meaning_lik_best[8]``), resample, jitter (Dirichlet prior)."""
    config = spec.config
    log_w = mixtures.log_weights + jnp.log(mixtures.mixtures @ meaning_lik_best)
    ess = effective_sample_size(log_w)
    ancestors, log_w, resampled = resample_if_needed(resample_key, log_w, config.ess_threshold, config.resampling)
    jitter, _ = propose_mixtures(jitter_key, mixtures.mixtures[ancestors], config.mixture_concentration)
    moved = jitter if config.mixture_prior == "dirichlet" else mixtures.mixtures[ancestors]
    return mixtures._replace(mixtures=jnp.where(resampled, moved, mixtures.mixtures[ancestors]),
                             log_weights=log_w), ess


def update_tables(resample_key, jitter_key, spec: LearnerSpec, tables: TableFilter, meaning, utterance):
    """Reweight by ``p(g_t | f_t, m_j)``, resample on low ESS, jitter the resampled tables."""
    config = spec.config
    emissions = spec.vocabulary.emission_probs(tables.tables, spec.epsilon)
    log_w = tables.log_weights + jnp.log(emissions[:, meaning, utterance])
    ess = effective_sample_size(log_w)
    ancestors, log_w, resampled = resample_if_needed(resample_key, log_w, config.ess_threshold, config.resampling)
    jitter, _ = propose_tables(jitter_key, tables.tables[ancestors], spec.num_meanings)
    if spec.config.known_table is not None:  # the one known table stays
        jitter = tables.tables[ancestors]
    return tables._replace(tables=jnp.where(resampled, jitter, tables.tables[ancestors]), log_weights=log_w), ess


def build_kernel(spec: LearnerSpec, coupling: Coupling, scoring=None):
    """``step(rng_key, state, x, a, g) -> (state, StepInfo)`` of the Table II scheme (which scores the reward
    particles on the newest step alone, so it takes no ``scoring``)."""
    del scoring

    def step(rng_key, state: LearnerState, x, a, g) -> tuple[LearnerState, StepInfo]:
        (meaning_key, reward_resample_key, reward_jitter_key, mixture_resample_key, mixture_jitter_key,
         table_resample_key, table_jitter_key) = jax.random.split(rng_key, 7)
        history = state.history.append(x, a, g)
        now = History(jnp.asarray(x)[None], jnp.asarray(a)[None], jnp.asarray(g)[None], jnp.int32(1))
        emission = coupling.emission(state.tables)  # the table plug-in's p(g | f)
        meaning = jax.random.categorical(meaning_key, jnp.log(emission[:, g]))  # f_t ~ p(f | g_t)
        observed = jax.nn.one_hot(meaning, spec.num_meanings)[None, :]  # an "emission" that saw exactly f_t
        rewards, feats = record_features(spec, state.rewards, history)
        mixture = coupling.mixture(state.mixtures)
        lik_now = mixture @ profile_likelihoods(feats, emission_at_steps(emission, now))[0]
        predictive = jnp.log(coupling.reward_weights(rewards) @ lik_now)
        meaning_lik = mixture @ profile_likelihoods(feats, observed)[0]  # [N]
        rewards, ess_reward, resampled, solved, impossible = update_rewards(reward_resample_key, reward_jitter_key, spec, rewards,
                                                                history, meaning_lik)
        feats = history_features(rewards.q_values, now, spec.config.eta, spec.config.tie_tol)
        meaning_lik_best = profile_likelihoods(feats, observed)[0] @ coupling.reward_weights(rewards)  # [8]
        mixtures, ess_m = update_mixtures(mixture_resample_key, mixture_jitter_key, spec, state.mixtures,
                                          meaning_lik_best)
        tables, ess_g = update_tables(table_resample_key, table_jitter_key, spec, state.tables, meaning, g)
        impossible = impossible | ~jnp.isfinite(predictive)  # the plug-ins give g_t probability zero
        zero = jnp.float32(0.0)
        info = StepInfo(predictive, ess_reward, ess_m, ess_g, resampled, zero, zero, zero, solved, impossible)
        new_emission = jnp.broadcast_to(coupling.emission(tables), state.profile_emission.shape)
        new_state = LearnerState(rewards, mixtures, tables, history, new_emission, state.log_evidence + predictive,
                                 state.profile_log_prior)
        return drop_impossible_step(impossible, state, new_state), info

    return step
