"""Moves: reward proposals written into free slots, and one Metropolis-Hastings sweep for any stack.

Reward particles are an index map ``slot[P]`` into ``N = P + reward_moves``
slots, so at least ``reward_moves`` slots are always unreferenced: a move
proposes ``task.mutate`` of the movers' hypotheses (symmetric); a proposal some
slot holds takes that slot's score, the others are solved, featurised, scored
and written into free slots (``solve_misses``); an accepted mover points at its
proposal's slot. ``adaptive_movers`` chooses how many move under
``rejuvenation = "adaptive"``. Mixtures and meaning tables are small arrays
moved by ``metropolis_sweeps`` with their own proposals.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax.scipy.special import gammaln

from birl_jax.acquisition import query_cache
from birl_jax.feedback import action_model
from birl_jax.learner.config import LearnerSpec
from birl_jax.learner.scoring import filled_history_features
from birl_jax.learner.state import Features, History, RewardFilter
from birl_jax.mdp import value_iteration
from birl_jax.particles import (
    conditional_ess,
    effective_sample_size,
    log_evidence_increment,
    resample_if_needed,
)
from birl_jax.sampling import index_from_bits

__all__ = ["ADAPTIVE_FLOOR", "ADAPTIVE_FULL_AT", "ADAPTIVE_SURPRISE", "SOLVE_CHUNK", "Proposed",
           "adaptive_movers", "classify", "draw_movers", "draw_table_proposal", "free_slots",
           "metropolis_accept", "metropolis_sweeps", "move_rewards", "propose_mixtures", "propose_rewards",
           "propose_tables", "record_features", "redraw_word", "reweight_resample_move", "same_hypotheses",
           "solve", "solve_misses", "step_features"]


def solve(spec: LearnerSpec, hypotheses, init_values=None) -> jax.Array:
    """``[N, S, A]`` Q-values of hypotheses ``[N, ...]`` by ``vi_iters`` backups (from ``init_values[N, S]``)."""
    q, _ = value_iteration(spec.task.mdp, spec.task.reward(hypotheses), max_iters=spec.config.vi_iters,
                           init_values=init_values)
    return q


def same_hypotheses(a, b) -> jax.Array:
    """``[M, K]`` bool: hypothesis i of stack ``a[M, ...]`` equals hypothesis j of ``b[K, ...]`` in every leaf."""

    def leaf_equal(x, y):
        x, y = jnp.asarray(x), jnp.asarray(y)
        x, y = x.reshape(x.shape[0], 1, -1), y.reshape(1, y.shape[0], -1)
        return jnp.all(x == y, axis=-1)

    return functools.reduce(jnp.logical_and, jax.tree.leaves(jax.tree.map(leaf_equal, a, b)))


SOLVE_CHUNK = 8  # proposals solved and scored together: value iteration keeps its rate down to 8 columns
ADAPTIVE_FULL_AT = 0.01  # the adaptive rejuvenation moves every mover where a step keeps 99 % of the particles or less,
ADAPTIVE_SURPRISE = 0.25  # or where the particles gave the step's utterance a probability below this,
ADAPTIVE_FLOOR = 4  # and at least a quarter of them


def adaptive_movers(spec: LearnerSpec, log_weights: jax.Array, increment: jax.Array, step) -> jax.Array:
    """``[]`` int32: how many reward particles move at a step under ``rejuvenation = "adaptive"``.

    All ``reward_moves`` where the particles found the step's utterance surprising (their predictive
    probability ``sum_i w_i exp(increment_i)`` below ``ADAPTIVE_SURPRISE``: they are wrong, or the words are
    new); otherwise ``reward_moves * (1 - cess) / ADAPTIVE_FULL_AT``, between ``reward_moves //
    ADAPTIVE_FLOOR`` and ``reward_moves``, where ``cess`` (``particles.conditional_ess`` of the increments
    ``[P]`` under the weights ``[P]`` before the step) is the fraction of the particle system the step kept.
    So a step that told the particles apart, or told them they are wrong, gets every move, and one they all
    predicted alike and well (late in a run) a quarter, which keeps them exploring. The sampler stays valid
    whatever the count: each move is a Metropolis-Hastings kernel that leaves the step's target invariant,
    the movers are drawn independently of their values, and the count is a function of the particle system
    before the moves (and of the step count).

    ``step``: ``[]`` the steps in the history, this one included (``history.count``); while it is at most
    ``rejuvenation_warmup`` every mover moves.
    """
    num_moves = spec.config.num_reward_moves
    lost = 1.0 - conditional_ess(log_weights, increment)
    surprised = log_evidence_increment(log_weights, increment) < math.log(ADAPTIVE_SURPRISE)
    every_move = surprised | (step <= spec.config.rejuvenation_warmup)
    count = jnp.where(every_move, num_moves, jnp.ceil(num_moves * lost / ADAPTIVE_FULL_AT))
    return jnp.clip(count, max(1, num_moves // ADAPTIVE_FLOOR), num_moves).astype(jnp.int32)


class Proposed(NamedTuple):
    """Where each proposal's hypothesis already is (``classify``)."""

    held: jax.Array  # [M] bool, some slot holds the proposal's hypothesis
    slot_of: jax.Array  # [M] int32, that slot (where held)
    first: jax.Array  # [M] int32, the first proposal with the same hypothesis
    new: jax.Array  # [M] bool, to be solved: active, held by no slot, and the first of its hypothesis


def classify(proposals, hypotheses, active: jax.Array | bool = True) -> Proposed:
    """Which proposals ``[M, ...]`` a slot of ``hypotheses[N, ...]`` holds, and which are the distinct misses.

    ``active[M]`` (a prefix of the proposals): only active proposals are new; the first proposal equal to an
    active one is itself active.
    """
    num = jax.tree.leaves(proposals)[0].shape[0]
    in_slot = same_hypotheses(proposals, hypotheses)  # [M, N]
    held, slot_of = jnp.any(in_slot, axis=1), jnp.argmax(in_slot, axis=1)
    first = jnp.argmax(same_hypotheses(proposals, proposals), axis=1)
    return Proposed(held, slot_of, first, active & ~held & (first == jnp.arange(num)))


def by_column(fn: Callable) -> Callable:
    """``fn`` over pytrees with the slots last, mapped slot by slot: a chunk's few slots would be the innermost,
    vectorised axis of every intermediate; mapped, the history's axes are (a third of the time)."""
    def one(column):
        out = fn(jax.tree.map(lambda x: x[..., None], column))
        return jax.tree.map(lambda x: x[..., 0], out)

    return jax.vmap(one, in_axes=-1, out_axes=-1)


def solve_misses(spec: LearnerSpec, proposals, proposed: Proposed, rewards: RewardFilter, history: History,
                 score: Callable, terms: Callable | None, written: jax.Array) -> tuple[RewardFilter, jax.Array]:
    """Solve, featurise and score the new proposals only, ``SOLVE_CHUNK`` at a time, and write them into slots.

    A proposal's Q is a function of its hypothesis alone (the cold-start solve of
    ``vi_iters`` backups, one batch column per hypothesis), and its score a function
    of its Q and the history, so a slot that holds the same hypothesis holds both
    (its features and terms are extended at every step): only the distinct misses
    are computed, in chunks, as many as they fill (a loop with a dynamic trip
    count). Once the posterior concentrates, local proposals keep hitting the same
    neighbours and most of the work goes.

    Args:
      written: ``[M]`` the slot the ``r``-th new proposal (by rank) is written into; ``num_slots``: nowhere.

    Returns:
      ``(rewards with the new proposals written, their scores [M] by rank)``.
    """
    config = spec.config
    num = proposed.new.shape[0]
    size = min(SOLVE_CHUNK, num)
    order = jnp.nonzero(proposed.new, size=num, fill_value=0)[0]  # the new ones' indices, by rank
    hypotheses = jax.tree.map(lambda x: x[order], proposals)

    def chunk(c, carry):  # the last chunk is shifted back into the buffer (a few computed twice, alike)
        rewards, scores = carry
        start = jnp.minimum(c * size, num - size)
        chunk_hypotheses = jax.tree.map(lambda x: jax.lax.dynamic_slice_in_dim(x, start, size), hypotheses)
        q = solve(spec, chunk_hypotheses)
        features = filled_history_features(q, history, config.eta, config.tie_tol, config.history_block)
        new_terms = None if terms is None else by_column(terms)(features)
        new_scores = score(new_terms) if terms is not None else by_column(score)(features)
        slots = jax.lax.dynamic_slice_in_dim(written, start, size)
        rewards = _write_slots(spec, rewards, slots, chunk_hypotheses, q, features, new_terms, new_scores)
        return rewards, jax.lax.dynamic_update_slice_in_dim(scores, new_scores, start, 0)

    # The slot caches are written in place, chunk by chunk. Under ``vmap`` the trip count is batched and the
    # loop selects its whole carry, the caches, at every trip: that is why groups of one run are not vmapped
    # (``runner``), and why wider groups are only those whose states fit the cache (``default_batch_runs``).
    num_chunks = (jnp.sum(proposed.new) + size - 1) // size
    return jax.lax.fori_loop(0, num_chunks, chunk, (rewards, jnp.full(num, -jnp.inf)))


def step_features(spec: LearnerSpec, q_values: jax.Array, state, action) -> Features:
    """The action models of every slot (Q-values ``[N, S, A]``) at one history step: ``Features[1, ..., N]``,
    the row the slots' cache holds for that step."""
    named, p_correct = action_model(q_values[:, state, :], action, spec.config.eta, spec.config.tie_tol)
    return Features(named.T[None], p_correct[None])


def record_features(spec: LearnerSpec, rewards: RewardFilter, history: History) -> tuple[RewardFilter, Features]:
    """Add the newest history step's action models to every slot's cache.

    Returns:
      ``(rewards, the newest step's Features[1, ..., N])``: whoever needs the
      newest step's action models takes them from here, not from the slots' Q.
    """
    i = history.count - 1
    newest = step_features(spec, rewards.q_values, history.states[i], history.actions[i])
    cache = rewards.features
    rewards = rewards._replace(features=Features(cache.named.at[i].set(newest.named[0]),
                                                 cache.p_correct.at[i].set(newest.p_correct[0])))
    return rewards, newest


def metropolis_accept(rng_key, log_target_new, log_target_old, log_proposal_ratio=0.0) -> jax.Array:
    """Accept mask of a Metropolis-Hastings step (NaN-safe: NaN proposals are rejected)."""
    return _accept(jax.random.uniform(rng_key, log_target_new.shape), log_target_new, log_target_old,
                   log_proposal_ratio)


def _accept(uniforms, log_target_new, log_target_old, log_proposal_ratio=0.0) -> jax.Array:
    log_alpha = log_target_new - log_target_old + log_proposal_ratio
    return jnp.log(uniforms) < jnp.where(jnp.isnan(log_alpha), -jnp.inf, log_alpha)


def free_slots(slot: jax.Array, num_slots: int, num: int, offset, reserved: jax.Array | None = None) -> jax.Array:
    """``[num]`` slots that no particle of ``slot[P]`` refers to and ``reserved[N]`` does not mark, the first from
    ``offset`` on (mod ``num_slots``); past the ``num_slots - P - |reserved|`` that exist at least, filled with 0.

    The offset turns round the slots step by step, so a proposal written into a free slot stays there (for
    reuse) for about ``(num_slots - referenced) / num`` steps before it is overwritten.
    """
    offset = jnp.asarray(offset, jnp.int32) % num_slots
    unused = jnp.bincount(slot, length=num_slots) == 0
    if reserved is not None:
        unused = unused & ~reserved
    unused = jnp.roll(unused, -offset)
    return (jnp.nonzero(unused, size=num, fill_value=0)[0] + offset) % num_slots


def propose_rewards(rng_key, spec: LearnerSpec, hypotheses):
    """Proposals for hypotheses ``[M, ...]``: ``task.mutate`` of each, or, with probability
    ``prior_proposals``, a fresh draw from the task's prior.

    Both kernels leave the posterior invariant with the plain likelihood-ratio
    acceptance of ``move_rewards`` because the tasks' priors are uniform over
    their hypotheses (the mutation is symmetric; the prior draw is an
    independence proposal whose ratio cancels the prior), and the choice of
    kernel does not depend on the state. With ``prior_proposals = 0`` the keys
    are used as before the option existed (the same numbers).
    """
    rate = spec.config.prior_proposals
    if rate == 0:
        return spec.task.mutate(rng_key, hypotheses)
    local_key, prior_key, choice_key = jax.random.split(rng_key, 3)
    local = spec.task.mutate(local_key, hypotheses)
    num = jax.tree.leaves(hypotheses)[0].shape[0]
    fresh = spec.task.sample_hypotheses(prior_key, num)
    use_prior = jax.random.bernoulli(choice_key, rate, (num,))
    return jax.tree.map(lambda f, m: jnp.where(use_prior.reshape((num,) + (1,) * (m.ndim - 1)), f.astype(m.dtype), m),
                        fresh, local)


def draw_movers(rng_key, n_reward: int, num_moves: int) -> jax.Array:
    """``[num_moves]`` distinct particle indices, a uniform random ordered subset of ``0..n_reward-1``: the
    particles with the smallest of ``n_reward`` random words (one call; a stable sort, as
    ``jax.random.permutation`` does)."""
    return jnp.argsort(jax.random.bits(rng_key, (n_reward,)))[:num_moves].astype(jnp.int32)


def move_rewards(rng_key, spec: LearnerSpec, rewards: RewardFilter, history: History,
                 score: Callable[[Features], jax.Array], *, accept_all: bool = False,
                 allowed: jax.Array | bool = True, terms: Callable | None = None, num_movers=None,
                 ) -> tuple[RewardFilter, jax.Array, jax.Array]:
    """Move ``reward_moves`` particles (or ``num_movers`` of them): propose, solve or reuse, score, accept, write.

    Args:
      score: maps the proposals' history features ``Features[T, ..., M]`` to their log targets ``[M]``.
      accept_all: accept every proposal (the jitter of ``table2``), else Metropolis-Hastings
        against the parents' ``log_lik``.
      terms: with a cached scoring (``collapsed``): maps the proposals' features to their terms,
        which are written into ``rewards.terms``; ``score`` then maps those terms to the log targets.
      allowed: ``[]`` bool, no move at all where False (the history step passes "the newest
        utterance had a finite predictive probability"). Besides its meaning, this makes every
        read of the slot caches earlier in the step lead to their in-place writes here; XLA
        copies a carried cache whole (31 MB of Q at full size) when a read of it does not.
      num_movers: ``[]`` int, how many particles move (1 to ``reward_moves``; None: all): the adaptive
        rejuvenation's count. The proposals' buffer keeps ``reward_moves`` entries; the others are not used.

    Returns:
      ``(rewards, acceptance rate, number of value iterations solved)``.
    """
    config, num_moves = spec.config, spec.config.num_reward_moves
    if num_moves == 0:
        return rewards, jnp.float32(0.0), jnp.int32(0)
    pick_key, mutate_key, accept_key = jax.random.split(rng_key, 3)
    movers = draw_movers(pick_key, config.n_reward, num_moves)
    parents = rewards.slot[movers]
    proposals = propose_rewards(mutate_key, spec, jax.tree.map(lambda x: x[parents], rewards.hypotheses))
    num_active = num_moves if num_movers is None else jnp.clip(num_movers, 1, num_moves)
    active = jnp.arange(num_moves) < num_active
    proposed = classify(proposals, rewards.hypotheses, active)
    reserved = jnp.zeros(spec.num_slots, bool).at[proposed.slot_of].max(proposed.held)  # kept for the held ones
    free = free_slots(rewards.slot, spec.num_slots, num_moves, offset=history.count * num_moves, reserved=reserved)
    rank = jnp.cumsum(proposed.new) - 1
    written = jnp.where((jnp.arange(num_moves) < jnp.sum(proposed.new)) & allowed, free, spec.num_slots)  # by rank
    moved, solved = solve_misses(spec, proposals, proposed, rewards, history, score, terms, written)
    # where each proposal's hypothesis lives after the move, and its score: the slot that holds it, or the free
    # slot its first copy was written into (rejected ones too, so that they can be reused)
    target = jnp.where(proposed.held, proposed.slot_of, free[rank[proposed.first]])
    score_new = jnp.where(proposed.held, rewards.log_lik[proposed.slot_of], solved[rank[proposed.first]])
    accept = jnp.ones(num_moves, bool) if accept_all else metropolis_accept(
        accept_key, score_new, rewards.log_lik[parents])
    accept = accept & allowed & active
    moved = moved._replace(slot=rewards.slot.at[movers].set(jnp.where(accept, target, parents)))
    return moved, jnp.sum(accept) / num_active, jnp.sum(proposed.new)


def _write_slots(spec: LearnerSpec, rewards: RewardFilter, written, proposals, q_new, features_new, terms_new,
                 score_new) -> RewardFilter:
    """The slot caches with the proposals written into the slots ``written`` (``[M]``; ``num_slots``: none)."""

    def write(all_, new):  # slots on the leading axis
        return all_.at[written].set(new, mode="drop")

    def write_last(all_, new):  # slots on the last axis (the time-major features)
        return all_.at[..., written].set(new, mode="drop")

    return rewards._replace(
        hypotheses=jax.tree.map(write, rewards.hypotheses, proposals),
        q_values=write(rewards.q_values, q_new),
        features=jax.tree.map(write_last, rewards.features, features_new),
        queries=jax.tree.map(write, rewards.queries, query_cache(q_new, spec.task.query_states, spec.config.tie_tol)),
        log_lik=write(rewards.log_lik, score_new),
        terms=None if terms_new is None else jax.tree.map(write_last, rewards.terms, terms_new),
    )


def metropolis_sweeps(rng_key, values: jax.Array, log_lik: jax.Array, propose: Callable, score: Callable,
                      num_sweeps: int, draw: Callable | None = None) -> tuple[jax.Array, jax.Array, jax.Array]:
    """``num_sweeps`` Metropolis-Hastings sweeps over every particle of a stack at once.

    Args:
      values: ``[P, ...]`` the particles; log_lik ``[P]`` their current log targets.
      propose: ``(key, values) -> (proposals, log q(old | new) - log q(new | old))``; with ``draw``,
        ``(draw(key), values) -> ...``.
      score: ``values -> [P]`` log targets.
      draw: ``key -> the random numbers of one sweep's proposal`` (they must not depend on the values).
        Every sweep's numbers are drawn at once before the loop, as are the acceptance uniforms: the same
        numbers as drawn sweep by sweep (``vmap`` over the sweeps' keys), in a few random-number calls
        instead of several per sweep (each a loop of small ops on CPU). Without it, the key itself.

    Returns:
      ``(values, log_lik, mean acceptance rate)``; 0 when ``num_sweeps`` is 0.
    """
    if num_sweeps == 0:
        return values, log_lik, jnp.float32(0.0)
    propose_keys, accept_keys = jax.random.split(rng_key, (2, num_sweeps))
    draws = propose_keys if draw is None else jax.vmap(draw)(propose_keys)
    uniforms = jax.vmap(lambda key: jax.random.uniform(key, log_lik.shape))(accept_keys)

    def sweep(carry, drawn):  # a loop, not unrolled: the program compiles one sweep whatever num_sweeps is
        values, log_lik, rate = carry
        numbers, u = drawn
        proposal, log_ratio = propose(numbers, values)
        new = score(proposal)
        accept = _accept(u, new, log_lik, log_ratio)
        values = jnp.where(accept.reshape(accept.shape + (1,) * (values.ndim - 1)), proposal, values)
        log_lik = jnp.where(accept, new, log_lik)
        return (values, log_lik, rate + jnp.mean(accept) / num_sweeps), None

    (values, log_lik, rate), _ = jax.lax.scan(sweep, (values, log_lik, jnp.float32(0.0)), (draws, uniforms))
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
    return redraw_word(draw_table_proposal(rng_key, tables.shape, num_meanings), tables)


def draw_table_proposal(rng_key, shape: tuple[int, int], num_meanings: int) -> tuple[jax.Array, jax.Array]:
    """The random numbers of ``propose_tables`` for tables of ``shape``: ``(word [P_g], meaning [P_g])``, from
    one call of random words."""
    num, width = shape
    word_words, meaning_words = jax.random.bits(rng_key, (2, num))
    return index_from_bits(word_words, width), index_from_bits(meaning_words, num_meanings)


def redraw_word(drawn: tuple[jax.Array, jax.Array], tables: jax.Array) -> tuple[jax.Array, float]:
    """``propose_tables`` from its random numbers ``drawn = (word, meaning)``, each ``[P_g]``."""
    word, meaning = drawn
    return jnp.where(jnp.arange(tables.shape[1]) == word[:, None], meaning[:, None], tables), 0.0


def reweight_resample_move(resample_key, move_key, spec: LearnerSpec, particles, score: Callable, propose: Callable,
                           num_sweeps: int, draw: Callable | None = None):
    """One SMC step of a small stack (mixtures or tables) whose target moved to ``score``.

    Reweight each particle by the change of its score, resample on low ESS,
    then ``num_sweeps`` Metropolis-Hastings sweeps under ``score``.

    Args:
      particles: a ``MixtureFilter`` or ``TableFilter`` ``(values[P, ...], log_lik[P], log_weights[P])``.
      propose: the sweeps' proposal; draw: its random numbers drawn at once, or None (``metropolis_sweeps``).

    Returns:
      ``(particles, ESS before resampling, acceptance rate)``.
    """
    values, log_lik, log_weights = particles
    new_log_lik = score(values)
    log_w = log_weights + new_log_lik - log_lik
    ess = effective_sample_size(log_w)
    ancestors, log_w, _ = resample_if_needed(resample_key, log_w, spec.config.ess_threshold, spec.config.resampling)
    values, log_lik, rate = metropolis_sweeps(move_key, values[ancestors], new_log_lik[ancestors], propose, score,
                                              num_sweeps, draw)
    return type(particles)(values, log_lik, log_w), ess, rate
