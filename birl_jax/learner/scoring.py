"""Whole-history likelihoods of the particle stacks: the one place the learner scores anything.

These are the batched, history-wide forms of ``birl_jax.likelihood`` (the
documented one-observation reference, which the tests compare them with):

    p(g_t | R, k, E) = sum_f p_k(f | x_t, a_t, R) E(f, g_t)

for reward slots R, profiles k and emission matrices ``E[F, U] = p(g | f, m)``.
Responses are indexed as in ``feedback.RESPONSES`` (name an action, CORRECT,
WRONG, NONE). Invalid history steps (past ``history.count``) count as
probability one.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp

from birl_jax.feedback import (
    NAME_ACTION,
    NUM_PROFILES,
    PROFILE_TABLE,
    SAY_CORRECT,
    SAY_NONE,
    SAY_WRONG,
    action_model,
)
from birl_jax.language import Vocabulary
from birl_jax.learner.state import Features, History

__all__ = [
    "emission_at_steps",
    "feature_steps",
    "filled_history_features",
    "filled_log_sum",
    "filled_profile_meaning_average",
    "filled_steps",
    "history_features",
    "joint_log_lik",
    "masked_log_sum",
    "mixture_likelihoods",
    "profile_likelihoods",
    "profile_likelihoods_each",
    "profile_meaning_average",
    "table_log_lik",
    "valid_steps",
]


def history_features(q_values: jax.Array, history: History, eta, tie_tol: float) -> Features:
    """Action models of every slot at every history step: ``q[N, S, A]`` -> ``Features[N, T, ...]``."""
    q_hist = q_values[:, history.states, :]  # [N, T, A]
    named, p_correct = action_model(q_hist, history.actions[None, :], eta, tie_tol)
    return Features(named, p_correct)


def _responses(features: Features, emission_at_g: jax.Array) -> jax.Array:
    """``p(g_t | response r)`` per slot and step: ``[N, T, 4]``.

    ``emission_at_g[T, F]`` is ``p(g_t | f)`` at each step's heard utterance.
    """
    num_actions = features.named.shape[-1]
    name = jnp.einsum("nta,ta->nt", features.named, emission_at_g[:, :num_actions])
    fixed = jnp.broadcast_to(emission_at_g[None, :, num_actions:], name.shape + (3,))
    return jnp.concatenate([name[..., None], fixed], axis=-1)


def profile_likelihoods(features: Features, emission_at_g: jax.Array) -> jax.Array:
    """``p(g_t | slot, profile k, emission)``: ``emission_at_g[T, F]`` -> ``[N, T, 8]``."""
    responses = _responses(features, emission_at_g)
    p = features.p_correct[..., None]
    return p * responses[..., PROFILE_TABLE[:, 0]] + (1 - p) * responses[..., PROFILE_TABLE[:, 1]]


def profile_likelihoods_each(features: Features, emission_at_g: jax.Array) -> jax.Array:
    """Like ``profile_likelihoods`` with one emission per profile: ``[8, T, F]`` -> ``[N, T, 8]``."""
    responses = jax.vmap(lambda e: _responses(features, e))(emission_at_g)  # [8, N, T, 4]
    profiles = jnp.arange(NUM_PROFILES)
    on_correct = responses[profiles, ..., PROFILE_TABLE[:, 0]]  # [8, N, T]
    on_wrong = responses[profiles, ..., PROFILE_TABLE[:, 1]]
    p = features.p_correct[None]
    return jnp.moveaxis(p * on_correct + (1 - p) * on_wrong, 0, -1)


def mixture_likelihoods(features: Features, emission_at_g: jax.Array, mixture: jax.Array) -> jax.Array:
    """``sum_k M_k p(g_t | slot, profile k, E_k)``: ``emission_at_g[8, T, F]``, ``mixture[8]`` -> ``[N, T]``.

    The same as ``profile_likelihoods_each(...) @ mixture`` without its
    ``[8, N, T, 4]`` stack: the likelihood is linear in the profiles, so the
    mixture is summed into the emissions first. After a correct action the
    profiles that name an action contribute ``named . sum_k M_k E_k[:A]`` and
    the others ``sum_k M_k E_k[f_k]`` (likewise after a wrong one):

        lik = p (named . c_name + c_fixed) + (1 - p) (named . w_name + w_fixed)
    """
    num_actions = features.named.shape[-1]
    weighted = mixture[:, None, None] * emission_at_g  # [8, T, F]

    def parts(column):  # (name part [T, A], fixed part [T]) of the responses in PROFILE_TABLE[:, column]
        responses = PROFILE_TABLE[:, column]
        names = [k for k in range(NUM_PROFILES) if responses[k] == NAME_ACTION]
        fixed = [weighted[k, :, num_actions + responses[k] - 1] for k in range(NUM_PROFILES) if k not in names]
        zeros = jnp.zeros(weighted.shape[1:2])
        return jnp.sum(weighted[jnp.asarray(names), :, :num_actions], axis=0), sum(fixed, zeros)

    (c_name, c_fixed), (w_name, w_fixed) = parts(0), parts(1)
    named = jnp.einsum("nta,tca->ntc", features.named, jnp.stack([c_name, w_name], axis=1))  # [N, T, 2]
    p = features.p_correct
    return p * (named[..., 0] + c_fixed) + (1 - p) * (named[..., 1] + w_fixed)


def profile_meaning_average(features: Features, slot_weights: jax.Array) -> jax.Array:
    """``pbar[t, k, f] = sum_s w_s p_k(f | x_t, a_t, R_s)``: ``[T, 8, F]``."""
    p = features.p_correct  # [N, T]
    named_correct = jnp.einsum("n,nt,nta->ta", slot_weights, p, features.named)
    named_wrong = jnp.einsum("n,nt,nta->ta", slot_weights, 1 - p, features.named)
    p_bar = slot_weights @ p  # [T]
    num_t, num_actions = named_correct.shape

    def answer(response, named, prob):  # [T, F]
        fixed = jnp.zeros((num_t, 3))
        if response == NAME_ACTION:
            return jnp.concatenate([named, fixed], axis=-1)
        column = {SAY_CORRECT: 0, SAY_WRONG: 1, SAY_NONE: 2}[response]
        return jnp.concatenate([jnp.zeros((num_t, num_actions)), fixed.at[:, column].set(prob)], axis=-1)

    rows = [answer(int(c), named_correct, p_bar) + answer(int(w), named_wrong, 1 - p_bar) for c, w in PROFILE_TABLE]
    return jnp.stack(rows, axis=1)


def valid_steps(history: History) -> jax.Array:
    """``[T]`` bool: the filled history steps."""
    return jnp.arange(history.states.shape[0]) < history.count


def masked_log_sum(likelihoods: jax.Array, valid: jax.Array) -> jax.Array:
    """``sum_t log p_t`` over valid steps (last axis T); invalid steps count as probability 1."""
    return jnp.sum(jnp.where(valid, jnp.log(jnp.where(valid, likelihoods, 1.0)), 0.0), axis=-1)


def emission_at_steps(emission: jax.Array, history: History) -> jax.Array:
    """``p(g_t | f)`` for each step: emission ``[..., F, U]`` -> ``[..., T, F]``."""
    return jnp.swapaxes(jnp.take(emission, history.utterances, axis=-1), -1, -2)


def _blocks(history: History, block: int):
    """``(capacity T, block size, number of blocks holding filled steps)``."""
    capacity = history.states.shape[0]
    size = min(block, capacity)
    return capacity, size, (history.count + size - 1) // size


def filled_log_sum(likelihoods: Callable, history: History, block: int, shape) -> jax.Array:
    """``sum_t log p_t`` over the filled steps only, ``block`` steps at a time.

    ``likelihoods(start, size) -> [*shape, size]`` gives steps ``start ..
    start + size - 1``. A loop with a dynamic trip count, ``ceil(count / block)``,
    so the cost follows the filled history, not the capacity; the last block is
    shifted back to fit the buffers, its steps already summed masked out.
    """
    capacity, size, num_blocks = _blocks(history, block)

    def add_block(i, total):
        start = jnp.minimum(i * size, capacity - size)
        steps = start + jnp.arange(size)
        return total + masked_log_sum(likelihoods(start, size), (steps >= i * size) & (steps < history.count))

    return jax.lax.fori_loop(0, num_blocks, add_block, jnp.zeros(shape, jnp.float32))


def filled_steps(values: Callable, history: History, block: int, out, axis: int):
    """``out`` (a pytree of ``[..., T, ...]`` buffers) with its filled steps along ``axis`` set to
    ``values(start, size)``, block by block (whole blocks: the last may also set a few unfilled steps,
    which every score masks out); the blocks past ``history.count`` keep ``out``'s values."""
    capacity, size, num_blocks = _blocks(history, block)

    def set_block(i, buffers):
        start = jnp.minimum(i * size, capacity - size)
        return jax.tree.map(lambda buffer, new: jax.lax.dynamic_update_slice_in_dim(buffer, new, start, axis),
                            buffers, values(start, size))

    return jax.lax.fori_loop(0, num_blocks, set_block, out)


def feature_steps(features: Features, start, size: int) -> Features:
    """Steps ``start .. start + size - 1`` of the slots' cached features."""
    return jax.tree.map(lambda x: jax.lax.dynamic_slice_in_dim(x, start, size, axis=1), features)


def filled_history_features(q_values: jax.Array, history: History, eta, tie_tol: float, block: int) -> Features:
    """``history_features`` on the filled blocks only (zeros past them): ``[N, T, ...]``."""
    num, capacity, num_actions = q_values.shape[0], history.states.shape[0], q_values.shape[-1]
    zeros = Features(jnp.zeros((num, capacity, num_actions)), jnp.zeros((num, capacity)))
    return filled_steps(lambda start, size: history_features(q_values, history.steps(start, size), eta, tie_tol),
                        history, block, zeros, axis=1)


def filled_profile_meaning_average(features: Features, slot_weights: jax.Array, history: History,
                                   block: int) -> jax.Array:
    """``profile_meaning_average`` on the filled blocks only (zeros past them): ``[T, 8, F]``."""
    capacity, num_actions = features.named.shape[1:]
    zeros = jnp.zeros((capacity, NUM_PROFILES, num_actions + 3))
    return filled_steps(lambda start, size: profile_meaning_average(feature_steps(features, start, size),
                                                                    slot_weights),
                        history, block, zeros, axis=0)


def table_log_lik(vocabulary: Vocabulary, tables, history: History, meanings_q, epsilon,
                  block: int | None = None) -> jax.Array:
    """Whole-history log-likelihood of each table: ``[P_g, ...]``.

    ``p(g_t | m) = (1 - e) q_t(m(g_t)) / |{g : m(g) = m(g_t)}| + e / U`` with
    ``meanings_q[T, ..., F]`` the predictive meaning distribution at each step
    (extra axes, e.g. one per profile, carry through). With ``block``, only the
    filled steps are scored, block by block (``filled_log_sum``).
    """
    full = vocabulary.full_meanings(tables)  # [P_g, U]
    counts = jnp.sum(jax.nn.one_hot(full, vocabulary.num_meanings), axis=1)  # [P_g, F]

    def likelihoods(start, size):  # [P_g, ..., size]
        meaning_of_g = full[:, jax.lax.dynamic_slice_in_dim(history.utterances, start, size)]  # [P_g, size]
        q_steps = jnp.moveaxis(jax.lax.dynamic_slice_in_dim(meanings_q, start, size), -1, 0)  # [F, size, ...]
        q = q_steps[meaning_of_g, jnp.arange(size)[None, :]]  # [P_g, size, ...]
        c = jnp.take_along_axis(counts, meaning_of_g, axis=1)
        c = c.reshape(c.shape + (1,) * (q.ndim - 2))
        lik = (1 - epsilon) * q / c + epsilon / vocabulary.num_utterances
        return jnp.moveaxis(lik, 1, -1)

    if block is None:
        return masked_log_sum(likelihoods(0, history.states.shape[0]), valid_steps(history))
    return filled_log_sum(likelihoods, history, block, (full.shape[0], *meanings_q.shape[1:-1]))


def joint_log_lik(vocabulary: Vocabulary, tables: jax.Array, features: Features, history: History,
                  epsilon) -> jax.Array:
    """``log p(D | slot, profile k, table j)`` for every slot, profile and table: ``[N, 8, P_g]``."""
    emission = emission_at_steps(vocabulary.emission_probs(tables, epsilon), history)  # [P_g, T, F]
    lik = jax.vmap(profile_likelihoods, in_axes=(None, 0), out_axes=-1)(features, emission)  # [N, T, 8, P_g]
    return masked_log_sum(jnp.moveaxis(lik, 1, -1), valid_steps(history))
