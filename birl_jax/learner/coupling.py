"""How each filter sees the other two: one small interface, chosen once per learner.

- ``map``: the other filters' maximum-a-posteriori particle (the paper's
  choice, the default of ``table2``).
- ``mean``: their posterior mean. The likelihood is linear in the mixture and
  in the emission matrix ``p(g | f, m)``, so this marginalises the other
  filters' particles exactly at each step. Under the pure-profile prior
  profiles and tables are not split (``pairs``): each table particle carries
  the exact posterior over the 8 profiles given the reward posterior, tables
  are scored by their marginal over profiles, and rewards see one mean
  emission matrix per profile.
- ``joint``: the profiles and every meaning table are enumerated and weighted
  exactly given each reward slot; rewards are scored by their marginal
  likelihood. Exact up to the reward particles.

``make_coupling(spec) -> Coupling`` returns the plug-ins of the three filters,
the reward scoring, the one-step predictive, and the history scheme's update
of the protocol filters (mixtures and tables), each a module-level function
with the spec bound.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp

from birl_jax.feedback import NUM_PROFILES
from birl_jax.learner import collapsed
from birl_jax.learner.config import LearnerSpec
from birl_jax.learner.moves import draw_table_proposal, propose_mixtures, redraw_word, reweight_resample_move
from birl_jax.learner.scoring import (
    emission_at_steps,
    feature_steps,
    filled_log_sum,
    filled_profile_meaning_average,
    joint_log_lik,
    masked_log_sum,
    mixture_likelihoods,
    profile_likelihoods_each,
    table_log_lik_from_terms,
    utterance_log_terms,
    valid_steps,
)
from birl_jax.learner.state import Features, History, MixtureFilter, RewardFilter, TableFilter, slot_weights
from birl_jax.mdp import short_logsumexp
from birl_jax.particles import effective_sample_size, normalize

__all__ = ["Coupling", "ProtocolKeys", "ProtocolUpdate", "make_coupling"]


class ProtocolKeys(NamedTuple):
    """The keys of one protocol update (each variant uses those it needs)."""

    mixture_resample: jax.Array
    mixture_move: jax.Array
    tables: jax.Array


class ProtocolUpdate(NamedTuple):
    """The protocol filters after a step, the emission plug-in they give, and their diagnostics."""

    mixtures: MixtureFilter
    tables: TableFilter
    profile_emission: jax.Array  # [8, F, U]
    ess_mixture: jax.Array  # [] float32
    ess_tables: jax.Array  # [] float32
    accept_mixture: jax.Array  # [] float32
    accept_tables: jax.Array  # [] float32


class Coupling(NamedTuple):
    """How each filter sees the other two (the spec is bound; see the module docstring)."""

    reward_weights: Callable  # (RewardFilter) -> [N] slot weights the other filters plug in
    mixture: Callable  # (MixtureFilter) -> [8]
    emission: Callable  # (TableFilter) -> [F, U]
    score_rewards: Callable  # (Features, History, mixture[8], profile_emission[8, F, U], profile_log_prior[8]) -> [N]
    log_predictive: Callable  # (weights[N], log_weights[P] before the step, newest Features, increment[P],
    #                             History, mixture, profile_emission) -> []
    update_protocol: Callable  # (ProtocolKeys, Features, slot_weights[N], History, MixtureFilter,
    #                              TableFilter, profile_emission, profile_log_prior) -> ProtocolUpdate


# ----------------------------------------------------------------------------------------------
# Plug-ins: what a filter hands the others.


def map_reward_weights(spec: LearnerSpec, rewards: RewardFilter) -> jax.Array:
    """Baseline, kept for comparison (not the default learner). ``[N]`` one-hot at the MAP particle's slot."""
    return jax.nn.one_hot(rewards.slot[jnp.argmax(rewards.log_weights)], spec.num_slots)


def mean_reward_weights(spec: LearnerSpec, rewards: RewardFilter) -> jax.Array:
    """``[N]`` the posterior weight of each slot."""
    return slot_weights(rewards, spec.num_slots)


def map_mixture(mixtures: MixtureFilter) -> jax.Array:
    """Baseline, kept for comparison (not the default learner). ``[8]`` the MAP mixture particle."""
    return mixtures.mixtures[jnp.argmax(mixtures.log_weights)]


def mean_mixture(mixtures: MixtureFilter) -> jax.Array:
    """``[8]`` the posterior-mean mixture."""
    return jnp.exp(normalize(mixtures.log_weights)) @ mixtures.mixtures


def map_emission(spec: LearnerSpec, tables: TableFilter) -> jax.Array:
    """Baseline, kept for comparison (not the default learner). ``[F, U]`` the MAP table's ``p(g | f)``."""
    best = tables.tables[jnp.argmax(tables.log_weights)]
    return spec.vocabulary.emission_probs(best, spec.epsilon)


def mean_emission(spec: LearnerSpec, tables: TableFilter) -> jax.Array:
    """``[F, U]`` the posterior-mean ``p(g | f)`` over the tables."""
    w = jnp.exp(normalize(tables.log_weights))
    return jnp.einsum("j,jfu->fu", w, spec.vocabulary.emission_probs(tables.tables, spec.epsilon))


# ----------------------------------------------------------------------------------------------
# Scoring the reward slots, and the one-step predictive.


def plugin_reward_scores(spec: LearnerSpec, features: Features, history: History, mixture, profile_emission,
                         profile_log_prior=None):
    """Baseline, kept for comparison (not the default learner). ``[N]``: ``log prod_t sum_k M_k sum_f p_k(f | x_t, a_t, R_s) E_k(f, g_t)`` under the plug-ins
    (the filled steps only, ``history_block`` at a time)."""
    del profile_log_prior  # in the mixture already
    emission = emission_at_steps(profile_emission, history)  # [8, T, F]

    def likelihoods(start, size):  # [N, size]
        emission_steps = jax.lax.dynamic_slice_in_dim(emission, start, size, axis=1)
        return mixture_likelihoods(feature_steps(features, start, size), emission_steps, mixture)

    return filled_log_sum(likelihoods, history, spec.config.history_block, features.p_correct.shape[-1:])


def marginal_reward_scores(spec: LearnerSpec, features: Features, history: History, mixture, profile_emission,
                           profile_log_prior=None):
    """Baseline, kept for comparison (not the default learner). ``[N]``: ``log sum_k pi_k prod_t sum_f p_k(f | x_t, a_t, R_s) E_k(f, g_t)``, each slot's likelihood
    marginalised over the 8 pure profiles (prior ``pi``, ``profile_log_prior[8]``, default uniform), profile k
    with its emission plug-in ``E_k``.

    Unlike ``plugin_reward_scores`` a slot is not judged under the profiles the
    current belief favours: a task that only another profile explains is seen
    as such (else a lock-in: "collect everything, and silence means wrong"
    holds off the empty task a silent-after-correct teacher taught).
    """
    del mixture
    emission = emission_at_steps(profile_emission, history)  # [8, T, F]

    def likelihoods(start, size):  # [size, 8, N]
        emission_steps = jax.lax.dynamic_slice_in_dim(emission, start, size, axis=1)
        return profile_likelihoods_each(feature_steps(features, start, size), emission_steps)

    per_profile = filled_log_sum(likelihoods, history, spec.config.history_block,
                                 (NUM_PROFILES, *features.p_correct.shape[-1:]))
    return jax.nn.logsumexp(per_profile + _log_prior(profile_log_prior)[:, None], axis=0)


def collapsed_reward_scores(spec: LearnerSpec, features: Features, history: History, mixture, profile_emission,
                            profile_log_prior=None):
    """``[N]``: each slot's likelihood marginalised over the 8 pure profiles and, word by word, over what the
    unknown words mean (``birl_jax.learner.collapsed``; the history scheme caches its terms per slot)."""
    del mixture, profile_emission
    return collapsed.collapsed_reward_scores(spec.vocabulary, spec.epsilon, spec.config.history_block,
                                             features, history, _log_prior(profile_log_prior))


def _log_prior(profile_log_prior) -> jax.Array:
    """``[8]`` the normalised log prior over the pure profiles (uniform where None)."""
    if profile_log_prior is None:
        return jnp.full(NUM_PROFILES, -math.log(NUM_PROFILES), jnp.float32)
    return normalize(profile_log_prior)


def joint_reward_scores(spec: LearnerSpec, features: Features, history: History, mixture, profile_emission,
                        profile_log_prior=None):
    """``[N]``: each slot's likelihood marginalised over the 8 profiles (prior ``profile_log_prior``, default
    uniform) and every table (uniform)."""
    del mixture, profile_emission
    joint = joint_log_lik(spec.vocabulary, spec.all_tables, features, history, spec.epsilon)
    joint = joint + _log_prior(profile_log_prior)[:, None]
    return jax.nn.logsumexp(joint, axis=(1, 2)) - math.log(spec.num_tables)


def plugin_log_predictive(weights, log_weights, newest: Features, increment, history: History, mixture,
                          profile_emission):
    """Baseline, kept for comparison (not the default learner). ``log p(g_t | past)`` under the factorised posterior: the reward plug-in ``weights[N]`` (before the step)
    times the newest step's likelihood, from its action models ``newest: Features[1, ..., N]``."""
    del log_weights, increment
    now = History(*(b[None, history.count - 1] for b in history[:3]), jnp.int32(1))
    lik_now = mixture_likelihoods(newest, emission_at_steps(profile_emission, now), mixture)[0]
    return jnp.log(weights @ lik_now)


def joint_log_predictive(weights, log_weights, newest: Features, increment, history: History, mixture,
                         profile_emission):
    """``log p(g_t | past)`` from the particles' marginal scores: ``log sum_i w_i exp(increment_i)``.

    Exact up to the reward particles under ``joint``; under ``marginal`` scoring it is
    ``sum_s w_s sum_k p(k | past, R_s) p(g_t | R_s, k)`` while the emission plug-ins stay put."""
    del weights, newest, history, mixture, profile_emission
    return jax.nn.logsumexp(normalize(log_weights) + increment)


# ----------------------------------------------------------------------------------------------
# The history scheme's update of the mixtures and tables, given the reward slots.


def joint_update(spec: LearnerSpec, keys: ProtocolKeys, features: Features, weights, history: History,
                 mixtures: MixtureFilter, tables: TableFilter, profile_emission,
                 profile_log_prior=None) -> ProtocolUpdate:
    """Exact conditionals of (profile, table) given each slot, averaged over the slots."""
    del keys, profile_emission
    joint = joint_log_lik(spec.vocabulary, spec.all_tables, features, history, spec.epsilon)  # [N, 8, P_g]
    joint = joint + _log_prior(profile_log_prior)[:, None]
    conditional = jnp.nan_to_num(jnp.exp(joint - jax.nn.logsumexp(joint, axis=(1, 2), keepdims=True)))
    posterior = jnp.einsum("n,nkj->kj", weights, conditional)
    mixtures = mixtures._replace(log_weights=jnp.log(posterior.sum(1)))
    tables = tables._replace(log_weights=jnp.log(posterior.sum(0)))
    ess_m, ess_g = effective_sample_size(mixtures.log_weights), effective_sample_size(tables.log_weights)
    emissions = spec.vocabulary.emission_probs(tables.tables, spec.epsilon)  # [P_g, F, U]
    by_profile = posterior / jnp.maximum(posterior.sum(1, keepdims=True), 1e-30)
    profile_emission = jnp.einsum("kj,jfu->kfu", by_profile, emissions)
    zero = jnp.float32(0.0)
    return ProtocolUpdate(mixtures, tables, profile_emission, ess_m, ess_g, zero, zero)


def _move_tables(spec: LearnerSpec, rng_key, tables: TableFilter, score: Callable):
    """Reweight, resample and MH-move the table particles under ``score``: ``(tables, ess, rate)``."""
    resample_key, move_key = jax.random.split(rng_key)
    draw = functools.partial(draw_table_proposal, shape=tables.tables.shape, num_meanings=spec.num_meanings)
    return reweight_resample_move(resample_key, move_key, spec, tables, score, redraw_word, spec.table_moves, draw)


def pairs_update(spec: LearnerSpec, keys: ProtocolKeys, features: Features, weights, history: History,
                 mixtures: MixtureFilter, tables: TableFilter, profile_emission,
                 profile_log_prior=None) -> ProtocolUpdate:
    """Profiles and tables together: each table carries the exact posterior over the 8 profiles
    (prior ``profile_log_prior[8]``, default uniform)."""
    del profile_emission
    log_prior = _log_prior(profile_log_prior)
    vocabulary, epsilon, block = spec.vocabulary, spec.epsilon, spec.config.history_block
    pbar = filled_profile_meaning_average(features, weights, history, block)  # [T, 8, F]
    terms = utterance_log_terms(vocabulary, history, pbar, epsilon, block)  # [U, F, C, 8]

    def table_scores(t):  # [P_g]: the profiles summed out (a short innermost axis: ``short_logsumexp``)
        return short_logsumexp(table_log_lik_from_terms(vocabulary, t, terms) + log_prior, axis=1)

    tables, ess_g, accept_g = _move_tables(spec, keys.tables, tables, table_scores)
    pair = table_log_lik_from_terms(vocabulary, tables.tables, terms)  # [P_g, 8]
    table_marginal = short_logsumexp(pair + log_prior, axis=1)[:, None]  # [P_g, 1]
    log_posterior = normalize(tables.log_weights)[:, None] + pair + log_prior - table_marginal  # [P_g, 8]
    profile_log_weights = jax.nn.logsumexp(log_posterior, axis=0)  # [8]
    mixtures = mixtures._replace(log_weights=profile_log_weights, log_lik=profile_log_weights)
    ess_m = effective_sample_size(mixtures.log_weights)
    # p(table | profile k), normalised over the tables in log space, without the prior's constant log pi_k: a
    # profile whose weight underflowed (or that a known profile rules out) keeps the tables that suit it best.
    # (Dividing the [P_g, 8] posterior by its column sums gave such a profile an all-zero emission, and the
    # marginal scoring of the rewards could then never bring it back.)
    by_profile = jax.nn.softmax(normalize(tables.log_weights)[:, None] + pair - table_marginal, axis=0)
    profile_emission = jnp.einsum("jk,jfu->kfu", by_profile, vocabulary.emission_probs(tables.tables, epsilon))
    return ProtocolUpdate(mixtures, tables, profile_emission, ess_m, ess_g, jnp.float32(0.0), accept_g)


def separate_update(spec: LearnerSpec, plugins: Coupling, keys: ProtocolKeys, features: Features, weights,
                    history: History, mixtures: MixtureFilter, tables: TableFilter, profile_emission,
                    profile_log_prior=None) -> ProtocolUpdate:
    """Baseline, kept for comparison (not the default learner). Separate filters, each under the plug-in (mean or MAP) of the others (``profile_log_prior``: the pure
    prior's weights, default uniform)."""
    config = spec.config
    pbar = filled_profile_meaning_average(features, weights, history, config.history_block)  # [T, 8, F]
    emission = profile_emission[0]
    profile_lik = jnp.einsum("tkf,tf->tk", pbar, emission_at_steps(emission, history))
    valid = valid_steps(history)

    def mixture_scores(m):
        return masked_log_sum(profile_lik @ m.T, valid)

    if config.mixture_prior == "pure":  # the 8 profiles are enumerated: their posterior, exactly
        s = mixture_scores(mixtures.mixtures) + _log_prior(profile_log_prior)
        mixtures = mixtures._replace(log_weights=normalize(s), log_lik=s)
        ess_m, accept_m = effective_sample_size(s), jnp.float32(0.0)
    else:
        mixtures, ess_m, accept_m = reweight_resample_move(
            keys.mixture_resample, keys.mixture_move, spec, mixtures, mixture_scores,
            functools.partial(propose_mixtures, concentration=config.mixture_concentration), config.mixture_moves)
    meanings_q = jnp.einsum("tkf,k->tf", pbar, plugins.mixture(mixtures))
    terms = utterance_log_terms(spec.vocabulary, history, meanings_q, spec.epsilon, config.history_block)
    tables, ess_g, accept_g = _move_tables(spec, keys.tables, tables,
                                           lambda t: table_log_lik_from_terms(spec.vocabulary, t, terms))
    profile_emission = jnp.broadcast_to(plugins.emission(tables), profile_emission.shape)
    return ProtocolUpdate(mixtures, tables, profile_emission, ess_m, ess_g, accept_m, accept_g)


def make_coupling(spec: LearnerSpec) -> Coupling:
    """The coupling ``spec.coupling`` names, with the spec bound."""
    bind = functools.partial
    if spec.coupling == "map":
        plugins = (bind(map_reward_weights, spec), map_mixture, bind(map_emission, spec))
    else:
        plugins = (bind(mean_reward_weights, spec), mean_mixture, bind(mean_emission, spec))
    if spec.coupling == "joint":
        return Coupling(*plugins, bind(joint_reward_scores, spec), joint_log_predictive, bind(joint_update, spec))
    if spec.reward_scoring == "marginal":
        scoring = (bind(marginal_reward_scores, spec), joint_log_predictive)
    elif spec.reward_scoring == "collapsed":
        scoring = (bind(collapsed_reward_scores, spec), joint_log_predictive)
    else:
        scoring = (bind(plugin_reward_scores, spec), plugin_log_predictive)
    partial_coupling = Coupling(*plugins, *scoring, None)
    update = bind(pairs_update, spec) if spec.pairs else bind(separate_update, spec, partial_coupling)
    return partial_coupling._replace(update_protocol=update)
