"""Moves: reward proposals written into free slots, and one Metropolis-Hastings sweep for any stack.

Reward particles are an index map ``slot[P]`` into ``N = P + reward_moves``
slots, so at least ``reward_moves`` slots are always unreferenced: a move
proposes ``task.mutate`` of the movers' hypotheses (symmetric), solves each
proposal's value iteration, writes it into a free slot and points the mover
at it if accepted. Mixtures and meaning tables are small arrays moved by
``metropolis_sweeps`` with their own proposals.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
from jax.scipy.special import gammaln

from birl_jax.acquisition import query_cache
from birl_jax.feedback import action_model
from birl_jax.learner.config import LearnerSpec
from birl_jax.learner.scoring import filled_history_features
from birl_jax.learner.state import Features, History, RewardFilter
from birl_jax.mdp import value_iteration
from birl_jax.particles import effective_sample_size, resample_if_needed

__all__ = ["metropolis_accept", "metropolis_sweeps", "move_rewards", "propose_mixtures", "propose_tables",
           "record_features", "reweight_resample_move", "solve"]


def solve(spec: LearnerSpec, hypotheses, init_values=None) -> jax.Array:
    """``[N, S, A]`` Q-values of hypotheses ``[N, ...]`` by ``vi_iters`` backups (from ``init_values[N, S]``)."""
    q, _ = value_iteration(spec.task.mdp, spec.task.reward(hypotheses), max_iters=spec.config.vi_iters,
                           init_values=init_values)
    return q


def record_features(spec: LearnerSpec, rewards: RewardFilter, history: History) -> tuple[RewardFilter, Features]:
    """Add the newest history step's action models to every slot's cache.

    Returns:
      ``(rewards, the newest step's Features[N, 1, ...])``: whoever needs the
      newest step's action models takes them from here, not from the slots' Q.
    """
    i = history.count - 1
    named, p_correct = action_model(rewards.q_values[:, history.states[i], :], history.actions[i], spec.config.eta,
                                    spec.config.tie_tol)
    cache = rewards.features
    rewards = rewards._replace(features=Features(cache.named.at[:, i].set(named),
                                                 cache.p_correct.at[:, i].set(p_correct)))
    return rewards, Features(named[:, None], p_correct[:, None])


def metropolis_accept(rng_key, log_target_new, log_target_old, log_proposal_ratio=0.0) -> jax.Array:
    """Accept mask of a Metropolis-Hastings step (NaN-safe: NaN proposals are rejected)."""
    log_alpha = log_target_new - log_target_old + log_proposal_ratio
    u = jax.random.uniform(rng_key, log_target_new.shape)
    return jnp.log(u) < jnp.where(jnp.isnan(log_alpha), -jnp.inf, log_alpha)


def move_rewards(rng_key, spec: LearnerSpec, rewards: RewardFilter, history: History,
                 score: Callable[[Features], jax.Array], *, accept_all: bool = False,
                 allowed: jax.Array | bool = True) -> tuple[RewardFilter, jax.Array]:
    """Move ``reward_moves`` particles: propose, solve, score, accept, write the accepted into free slots.

    Args:
      score: maps the proposals' history features ``[M, T, ...]`` to their log targets ``[M]``.
      accept_all: accept every proposal (the jitter of ``table2``), else Metropolis-Hastings
        against the parents' ``log_lik``.
      allowed: ``[]`` bool, no move at all where False (the history step passes "the newest
        utterance had a finite predictive probability"). Besides its meaning, this makes every
        read of the slot caches earlier in the step lead to their in-place writes here; XLA
        copies a carried cache whole (31 MB of Q at full size) when a read of it does not.

    Returns:
      ``(rewards, acceptance rate)``.
    """
    config, num_moves = spec.config, spec.config.num_reward_moves
    if num_moves == 0:
        return rewards, jnp.float32(0.0)
    pick_key, mutate_key, accept_key = jax.random.split(rng_key, 3)
    movers = jax.random.permutation(pick_key, config.n_reward)[:num_moves]
    parents = rewards.slot[movers]
    proposals = spec.task.mutate(mutate_key, jax.tree.map(lambda x: x[parents], rewards.hypotheses))
    warm = rewards.q_values[parents].max(-1) if config.warm_start else None
    q_new = solve(spec, proposals, warm)
    features_new = filled_history_features(q_new, history, config.eta, config.tie_tol, config.history_block)
    score_new = score(features_new)
    counts = jnp.bincount(rewards.slot, length=spec.num_slots)
    free = jnp.nonzero(counts == 0, size=num_moves, fill_value=0)[0]
    accept = jnp.ones(num_moves, bool) if accept_all else metropolis_accept(
        accept_key, score_new, rewards.log_lik[parents])
    accept = accept & allowed
    written = jnp.where(accept, free, spec.num_slots)  # rejected proposals are dropped, not written

    def write(all_, new):
        return all_.at[written].set(new, mode="drop")

    moved = RewardFilter(
        hypotheses=jax.tree.map(write, rewards.hypotheses, proposals),
        q_values=write(rewards.q_values, q_new),
        features=jax.tree.map(write, rewards.features, features_new),
        queries=jax.tree.map(write, rewards.queries, query_cache(q_new, spec.task.query_states, config.tie_tol)),
        log_lik=write(rewards.log_lik, score_new),
        slot=rewards.slot.at[movers].set(jnp.where(accept, free, parents)),
        log_weights=rewards.log_weights,
    )
    return moved, jnp.mean(accept)


def metropolis_sweeps(rng_key, values: jax.Array, log_lik: jax.Array, propose: Callable, score: Callable,
                      num_sweeps: int) -> tuple[jax.Array, jax.Array, jax.Array]:
    """``num_sweeps`` Metropolis-Hastings sweeps over every particle of a stack at once.

    Args:
      values: ``[P, ...]`` the particles; log_lik ``[P]`` their current log targets.
      propose: ``(key, values) -> (proposals, log q(old | new) - log q(new | old))``.
      score: ``values -> [P]`` log targets.

    Returns:
      ``(values, log_lik, mean acceptance rate)``; 0 when ``num_sweeps`` is 0.
    """
    rate = jnp.float32(0.0)
    for key in jax.random.split(rng_key, num_sweeps) if num_sweeps else ():
        propose_key, accept_key = jax.random.split(key)
        proposal, log_ratio = propose(propose_key, values)
        new = score(proposal)
        accept = metropolis_accept(accept_key, new, log_lik, log_ratio)
        values = jnp.where(accept.reshape(accept.shape + (1,) * (values.ndim - 1)), proposal, values)
        log_lik = jnp.where(accept, new, log_lik)
        rate = rate + jnp.mean(accept) / num_sweeps
    return values, log_lik, rate


def _dirichlet_log_pdf(x, alpha):
    return gammaln(alpha.sum(-1)) - gammaln(alpha).sum(-1) + jnp.sum((alpha - 1) * jnp.log(x), axis=-1)


def propose_mixtures(rng_key, mixtures: jax.Array, concentration: float) -> tuple[jax.Array, jax.Array]:
    """Dirichlet proposal around each mixture ``[P_m, 8]`` and the log ratio ``log q(M|M') - log q(M'|M)``."""

    def alpha(m):
        return concentration * m + 0.05

    proposal = jax.random.dirichlet(rng_key, alpha(mixtures))
    proposal = jnp.maximum(proposal, 1e-30)
    proposal = proposal / proposal.sum(-1, keepdims=True)
    log_ratio = _dirichlet_log_pdf(mixtures, alpha(proposal)) - _dirichlet_log_pdf(proposal, alpha(mixtures))
    return proposal, log_ratio


def propose_tables(rng_key, tables: jax.Array, num_meanings: int) -> tuple[jax.Array, float]:
    """Redraw the meaning of one uniformly chosen word of each table ``[P_g, n_unknown]`` (symmetric: ratio 0)."""
    word_key, meaning_key = jax.random.split(rng_key)
    num, width = tables.shape
    word = jax.random.randint(word_key, (num,), 0, width)
    meaning = jax.random.randint(meaning_key, (num,), 0, num_meanings)
    return jnp.where(jnp.arange(width) == word[:, None], meaning[:, None], tables), 0.0


def reweight_resample_move(resample_key, move_key, spec: LearnerSpec, particles, score: Callable, propose: Callable,
                           num_sweeps: int):
    """One SMC step of a small stack (mixtures or tables) whose target moved to ``score``.

    Reweight each particle by the change of its score, resample on low ESS,
    then ``num_sweeps`` Metropolis-Hastings sweeps under ``score``.

    Args:
      particles: a ``MixtureFilter`` or ``TableFilter`` ``(values[P, ...], log_lik[P], log_weights[P])``.

    Returns:
      ``(particles, ESS before resampling, acceptance rate)``.
    """
    values, log_lik, log_weights = particles
    new_log_lik = score(values)
    log_w = log_weights + new_log_lik - log_lik
    ess = effective_sample_size(log_w)
    ancestors, log_w, _ = resample_if_needed(resample_key, log_w, spec.config.ess_threshold, spec.config.resampling)
    values, log_lik, rate = metropolis_sweeps(move_key, values[ancestors], new_log_lik[ancestors], propose, score,
                                              num_sweeps)
    return type(particles)(values, log_lik, log_w), ess, rate
