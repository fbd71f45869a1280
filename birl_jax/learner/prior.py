"""The learner's initial state: every filter drawn from its prior, the history empty."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from birl_jax.acquisition import query_cache
from birl_jax.feedback import NUM_PROFILES
from birl_jax.learner.config import LearnerSpec
from birl_jax.learner.coupling import make_coupling
from birl_jax.learner.moves import solve
from birl_jax.learner.reward_scoring import RewardScoring, make_reward_scoring
from birl_jax.learner.state import Features, History, LearnerState, MixtureFilter, RewardFilter, TableFilter

__all__ = ["init_state"]


def init_state(spec: LearnerSpec, rng_key, profiles=None, scoring: RewardScoring | None = None) -> LearnerState:
    """Reward slots drawn from the task's prior (and solved), mixtures and tables from theirs.

    ``profiles``: ``[8]`` bool, the pure profiles the prior allows (the truth, for a learner told
    the protocol); None allows all 8 (uniform). Only under the pure prior. A known meaning table
    (``config.known_table``) is the one table particle. ``scoring``: the learner's
    (``reward_scoring.make_reward_scoring``; built here if None), whose cache the slots start with.

    The pure prior's mixtures are the 8 one-hot profiles; the joint coupling's
    tables are every table. All weights are uniform, and every leaf has the
    dtype a step returns (no weak types), so a jitted step compiles once.
    """
    config, vocabulary = spec.config, spec.vocabulary
    scoring = make_reward_scoring(spec, make_coupling(spec)) if scoring is None else scoring
    reward_key, mixture_key, table_key = jax.random.split(rng_key, 3)
    rewards = _initial_rewards(spec, reward_key, scoring)
    profile_log_prior = _profile_log_prior(config, profiles)
    if config.mixture_prior == "pure":
        mixtures = jnp.eye(NUM_PROFILES, dtype=jnp.float32)
    else:
        mixtures = jax.random.dirichlet(mixture_key, jnp.ones(NUM_PROFILES), (spec.num_mixtures,))
    tables = _initial_tables(spec, table_key)
    num_m, num_g = spec.num_mixtures, spec.num_tables
    return LearnerState(
        rewards=rewards,
        mixtures=MixtureFilter(mixtures, jnp.zeros(num_m), profile_log_prior if config.mixture_prior == "pure"
                               else jnp.full(num_m, -math.log(num_m), jnp.float32)),
        tables=TableFilter(tables, jnp.zeros(num_g), jnp.full(num_g, -math.log(num_g), jnp.float32)),
        history=History(*(jnp.zeros(config.max_steps, jnp.int32) for _ in range(3)), jnp.int32(0)),
        profile_emission=jnp.broadcast_to(vocabulary.emission_probs(tables, spec.epsilon).mean(0),
                                          (NUM_PROFILES, spec.num_meanings, vocabulary.num_utterances)),
        log_evidence=jnp.float32(0.0),
        profile_log_prior=profile_log_prior,
    )


def _initial_rewards(spec: LearnerSpec, rng_key, scoring: RewardScoring) -> RewardFilter:
    """``N`` slots drawn from the task's prior and solved; each particle in its own slot, uniformly weighted."""
    config, task = spec.config, spec.task
    hypotheses = task.sample_hypotheses(rng_key, spec.num_slots)
    q_values = solve(spec, hypotheses)
    return RewardFilter(
        hypotheses=hypotheses,
        q_values=q_values,
        features=Features(jnp.zeros((config.max_steps, task.num_actions, spec.num_slots)),
                          jnp.zeros((config.max_steps, spec.num_slots))),
        queries=query_cache(q_values, task.query_states, config.tie_tol),
        log_lik=jnp.zeros(spec.num_slots),
        slot=jnp.arange(config.n_reward, dtype=jnp.int32),
        log_weights=jnp.full(config.n_reward, -math.log(config.n_reward), jnp.float32),
        terms=scoring.empty_terms(),
    )


def _profile_log_prior(config, profiles) -> jax.Array:
    """``[8]`` the normalised log prior of the pure profiles: uniform, or over the allowed ``profiles``."""
    if profiles is not None and config.mixture_prior != "pure":
        raise ValueError("a known profile (init's profiles) needs LearnerConfig.mixture_prior 'pure', "
                         f"got {config.mixture_prior!r}")
    if profiles is None:
        return jnp.full(NUM_PROFILES, -math.log(NUM_PROFILES), jnp.float32)
    allowed = jnp.asarray(profiles, bool).reshape(NUM_PROFILES)
    return jnp.where(allowed, 0.0, -jnp.inf) - jnp.log(jnp.sum(allowed).astype(jnp.float32))


def _initial_tables(spec: LearnerSpec, rng_key) -> jax.Array:
    """``[P_g, n_unknown]`` the meaning-table particles: every table (joint), the known one, or drawn."""
    config, vocabulary = spec.config, spec.vocabulary
    if spec.all_tables is not None:
        return spec.all_tables
    if config.known_table is not None:
        return jnp.asarray(config.known_table, jnp.int32).reshape(1, vocabulary.num_unknown)
    return jax.random.randint(rng_key, (spec.num_tables, vocabulary.num_unknown), 0, spec.num_meanings)
