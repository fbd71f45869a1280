"""Whole-history likelihoods of the particle stacks: the one place the learner scores anything.

These are the batched, history-wide forms of ``birl_jax.likelihood`` (the
documented one-observation reference, which the tests compare them with):

    p(g_t | R, k, E) = sum_f p_k(f | x_t, a_t, R) E(f, g_t)

for reward slots R, profiles k and emission matrices ``E[F, U] = p(g | f, m)``.
Responses are indexed as in ``feedback.RESPONSES`` (name an action, CORRECT,
WRONG, NONE). Invalid history steps (past ``history.count``) count as
probability one.

Layout: history-wide arrays are time-major with the slots last
(``Features.named[T, A, N]``, likelihoods ``[T, ..., N]``), so a block of
steps is one contiguous slice and the slot axis is the vectorised one.
"""

from __future__ import annotations

import math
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
    "filled_sum",
    "history_features",
    "joint_log_lik",
    "masked_log_sum",
    "max_synonyms",
    "mixture_likelihoods",
    "profile_likelihoods",
    "profile_likelihoods_each",
    "profile_meanings",
    "profile_meaning_average",
    "table_log_lik",
    "table_log_lik_from_terms",
    "utterance_log_terms",
    "valid_steps",
]


def history_features(q_values: jax.Array, history: History, eta, tie_tol: float) -> Features:
    """Action models of every slot at every history step: ``q[N, S, A]`` -> ``Features[T, ..., N]``."""
    q_hist = q_values[:, history.states, :]  # [N, T, A]
    named, p_correct = action_model(q_hist, history.actions[None, :], eta, tie_tol)
    return Features(jnp.transpose(named, (1, 2, 0)), p_correct.T)


def _responses(features: Features, emission_at_g: jax.Array) -> jax.Array:
    """``p(g_t | response r)`` per step and slot: ``[T, 4, N]``.

    ``emission_at_g[T, F]`` is ``p(g_t | f)`` at each step's heard utterance.
    """
    num_actions = features.named.shape[1]
    name = jnp.einsum("tan,ta->tn", features.named, emission_at_g[:, :num_actions])
    fixed = jnp.broadcast_to(emission_at_g[:, num_actions:, None], (name.shape[0], 3, name.shape[1]))
    return jnp.concatenate([name[:, None], fixed], axis=1)


def profile_likelihoods(features: Features, emission_at_g: jax.Array) -> jax.Array:
    """``p(g_t | slot, profile k, emission)``: ``emission_at_g[T, F]`` -> ``[T, 8, N]``."""
    responses = _responses(features, emission_at_g)
    p = features.p_correct[:, None]
    return p * responses[:, PROFILE_TABLE[:, 0]] + (1 - p) * responses[:, PROFILE_TABLE[:, 1]]


def profile_likelihoods_each(features: Features, emission_at_g: jax.Array) -> jax.Array:
    """Like ``profile_likelihoods`` with one emission per profile: ``[8, T, F]`` -> ``[T, 8, N]``."""
    responses = jax.vmap(lambda e: _responses(features, e), out_axes=1)(emission_at_g)  # [T, 8, 4, N]
    profiles = jnp.arange(NUM_PROFILES)
    on_correct = responses[:, profiles, PROFILE_TABLE[:, 0]]  # [T, 8, N]
    on_wrong = responses[:, profiles, PROFILE_TABLE[:, 1]]
    p = features.p_correct[:, None]
    return p * on_correct + (1 - p) * on_wrong


def profile_meanings(features: Features) -> jax.Array:
    """``p_k(f | x_t, a_t, R_s)``, what profile k means at each step under each slot: ``[T, 8, F, N]``."""
    named, p = features.named, features.p_correct[:, None, None]  # [T, A, N], [T, 1, 1, N]
    num_t, _, num = named.shape
    fixed = jnp.broadcast_to(jnp.eye(3, dtype=named.dtype)[None, :, :, None], (num_t, 3, 3, num))
    name = jnp.concatenate([named, jnp.zeros((num_t, 3, num), named.dtype)], axis=1)[:, None]  # [T, 1, F, N]
    responses = jnp.concatenate([name, jnp.pad(fixed, ((0, 0), (0, 0), (named.shape[1], 0), (0, 0)))],
                                axis=1)  # [T, 4, F, N]
    return p * responses[:, PROFILE_TABLE[:, 0]] + (1 - p) * responses[:, PROFILE_TABLE[:, 1]]


def mixture_likelihoods(features: Features, emission_at_g: jax.Array, mixture: jax.Array) -> jax.Array:
    """``sum_k M_k p(g_t | slot, profile k, E_k)``: ``emission_at_g[8, T, F]``, ``mixture[8]`` -> ``[T, N]``.

    The same as ``profile_likelihoods_each(...) @ mixture`` without its
    ``[8, N, T, 4]`` stack: the likelihood is linear in the profiles, so the
    mixture is summed into the emissions first. After a correct action the
    profiles that name an action contribute ``named . sum_k M_k E_k[:A]`` and
    the others ``sum_k M_k E_k[f_k]`` (likewise after a wrong one):

        lik = p (named . c_name + c_fixed) + (1 - p) (named . w_name + w_fixed)
    """
    num_actions = features.named.shape[1]
    weighted = mixture[:, None, None] * emission_at_g  # [8, T, F]

    def parts(column):  # (name part [T, A], fixed part [T]) of the responses in PROFILE_TABLE[:, column]
        responses = PROFILE_TABLE[:, column]
        names = [k for k in range(NUM_PROFILES) if responses[k] == NAME_ACTION]
        fixed = [weighted[k, :, num_actions + responses[k] - 1] for k in range(NUM_PROFILES) if k not in names]
        zeros = jnp.zeros(weighted.shape[1:2])
        return jnp.sum(weighted[jnp.asarray(names), :, :num_actions], axis=0), sum(fixed, zeros)

    (c_name, c_fixed), (w_name, w_fixed) = parts(0), parts(1)
    p = features.p_correct  # [T, N]
    named_c = jnp.einsum("tan,ta->tn", features.named, c_name, precision=jax.lax.Precision.HIGHEST)
    named_w = jnp.einsum("tan,ta->tn", features.named, w_name, precision=jax.lax.Precision.HIGHEST)
    return p * (named_c + c_fixed[:, None]) + (1 - p) * (named_w + w_fixed[:, None])


def profile_meaning_average(features: Features, slot_weights: jax.Array) -> jax.Array:
    """``pbar[t, k, f] = sum_s w_s p_k(f | x_t, a_t, R_s)``: ``[T, 8, F]``."""
    p = features.p_correct  # [T, N]
    num_t, num_actions, _ = features.named.shape
    named_correct = (p[:, None] * features.named) @ slot_weights  # [T, A]
    named_wrong = features.named @ slot_weights - named_correct
    p_bar = p @ slot_weights  # [T]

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
    """``sum_t log p_t`` over valid steps (leading axis T): ``[T, ...]`` -> ``[...]``; invalid steps count as
    probability 1."""
    valid = valid.reshape(valid.shape + (1,) * (likelihoods.ndim - 1))
    return jnp.sum(jnp.where(valid, jnp.log(jnp.where(valid, likelihoods, 1.0)), 0.0), axis=0)


def emission_at_steps(emission: jax.Array, history: History) -> jax.Array:
    """``p(g_t | f)`` for each step: emission ``[..., F, U]`` -> ``[..., T, F]``."""
    return jnp.swapaxes(jnp.take(emission, history.utterances, axis=-1), -1, -2)


def _blocks(history: History, block: int):
    """``(capacity T, block size, number of blocks holding filled steps)``."""
    capacity = history.states.shape[0]
    size = min(block, capacity)
    return capacity, size, (history.count + size - 1) // size


def filled_sum(block_total: Callable, history: History, block: int, init):
    """``init`` plus ``block_total(start, size, valid[size])`` over the blocks holding filled steps.

    A loop with a dynamic trip count, ``ceil(count / block)``, so the cost
    follows the filled history, not the capacity; the last block is shifted
    back to fit the buffers, and ``valid`` marks its steps not yet counted
    (and filled).
    """
    capacity, size, num_blocks = _blocks(history, block)

    def add_block(i, total):
        start = jnp.minimum(i * size, capacity - size)
        steps = start + jnp.arange(size)
        valid = (steps >= i * size) & (steps < history.count)
        return jax.tree.map(jnp.add, total, block_total(start, size, valid))

    return jax.lax.fori_loop(0, num_blocks, add_block, init)


def filled_log_sum(likelihoods: Callable, history: History, block: int, shape) -> jax.Array:
    """``sum_t log p_t`` over the filled steps only, ``block`` steps at a time (``filled_sum``).

    ``likelihoods(start, size) -> [size, *shape]`` gives steps ``start ..
    start + size - 1``.
    """
    return filled_sum(lambda start, size, valid: masked_log_sum(likelihoods(start, size), valid), history, block,
                      jnp.zeros(shape, jnp.float32))


def filled_steps(values: Callable, history: History, block: int, out):
    """``out`` (a pytree of ``[T, ...]`` buffers) with its filled steps set to
    ``values(start, size)``, block by block (whole blocks: the last may also set a few unfilled steps,
    which every score masks out); the blocks past ``history.count`` keep ``out``'s values."""
    capacity, size, num_blocks = _blocks(history, block)

    def set_block(i, buffers):
        start = jnp.minimum(i * size, capacity - size)
        return jax.tree.map(lambda buffer, new: jax.lax.dynamic_update_slice_in_dim(buffer, new, start, 0),
                            buffers, values(start, size))

    return jax.lax.fori_loop(0, num_blocks, set_block, out)


def feature_steps(features: Features, start, size: int) -> Features:
    """Steps ``start .. start + size - 1`` of the slots' cached features."""
    return jax.tree.map(lambda x: jax.lax.dynamic_slice_in_dim(x, start, size), features)


def filled_history_features(q_values: jax.Array, history: History, eta, tie_tol: float, block: int) -> Features:
    """``history_features`` on the filled blocks only (zeros past them): ``Features[T, ..., N]``."""
    num, capacity, num_actions = q_values.shape[0], history.states.shape[0], q_values.shape[-1]
    zeros = Features(jnp.zeros((capacity, num_actions, num)), jnp.zeros((capacity, num)))
    return filled_steps(lambda start, size: history_features(q_values, history.steps(start, size), eta, tie_tol),
                        history, block, zeros)


def filled_profile_meaning_average(features: Features, slot_weights: jax.Array, history: History,
                                   block: int) -> jax.Array:
    """``profile_meaning_average`` on the filled blocks only (zeros past them): ``[T, 8, F]``."""
    capacity, num_actions, _ = features.named.shape
    zeros = jnp.zeros((capacity, NUM_PROFILES, num_actions + 3))
    return filled_steps(lambda start, size: profile_meaning_average(feature_steps(features, start, size),
                                                                    slot_weights),
                        history, block, zeros)


def max_synonyms(vocabulary: Vocabulary) -> int:
    """The most utterances any table can give one meaning: its known ones plus every unknown word."""
    known = max(vocabulary.known_meanings.count(f) for f in range(vocabulary.num_meanings))
    return min(known + vocabulary.num_unknown, vocabulary.num_utterances)


def utterance_log_terms(vocabulary: Vocabulary, history: History, meanings_q, epsilon,
                        block: int | None = None) -> jax.Array:
    """What every table's score is made of, summed over the history once: ``[U, F, C, ...]``.

    ``terms[u, f, c] = sum_{t : g_t = u} log((1 - e) q_t(f) / c + e / U)`` over
    the filled steps, for every meaning f and synonym count ``c = 1 .. C``
    (``max_synonyms``), with ``meanings_q[T, ..., F]`` the predictive meaning
    distribution at each step (extra axes carry through). A table m then
    scores ``sum_u terms[u, m(u), |{g : m(g) = m(u)}|]`` (``table_log_lik``):
    the history is read once per step, not once per table and proposal.

    The sums over the steps that heard u are matrix products with the steps'
    one-hot utterances, of the finite logs and of the count of zero
    probabilities apart (a cell with a zero is ``-inf``, exactly as a sum of
    logs would give, without ``0 * -inf``).
    """
    inverse_synonyms = 1.0 / jnp.arange(1, max_synonyms(vocabulary) + 1, dtype=jnp.float32)  # [C]
    num_utterances = vocabulary.num_utterances
    cell_shape = (*meanings_q.shape[1:], inverse_synonyms.shape[0])  # (..., F, C): no transposes per step

    def block_sums(start, size, valid):  # (sum of finite logs, count of zeros): [U, prod(cell_shape)] each
        q = jax.lax.dynamic_slice_in_dim(meanings_q, start, size)  # [size, ..., F]
        lik = ((1 - epsilon) * q[..., None] * inverse_synonyms + epsilon / num_utterances).reshape(size, -1)
        counted = valid[:, None] & (lik > 0)
        logs = jnp.where(counted, jnp.log(jnp.where(counted, lik, 1.0)), 0.0)
        zeros = (valid[:, None] & ~(lik > 0)).astype(jnp.float32)
        heard = jax.nn.one_hot(jax.lax.dynamic_slice_in_dim(history.utterances, start, size), num_utterances,
                               dtype=jnp.float32).T  # [U, size]
        return (jnp.matmul(heard, logs, precision=jax.lax.Precision.HIGHEST),
                jnp.matmul(heard, zeros, precision=jax.lax.Precision.HIGHEST))

    if block is None:
        log_sum, zero_count = block_sums(0, history.states.shape[0], valid_steps(history))
    else:
        zeros = jnp.zeros((num_utterances, math.prod(cell_shape)), jnp.float32)
        log_sum, zero_count = filled_sum(block_sums, history, block, (zeros, zeros))
    terms = jnp.where(zero_count > 0, -jnp.inf, log_sum).reshape(num_utterances, *cell_shape)  # [U, ..., F, C]
    return jnp.moveaxis(terms, (-2, -1), (1, 2))


def table_log_lik_from_terms(vocabulary: Vocabulary, tables, terms: jax.Array) -> jax.Array:
    """Whole-history log-likelihood of each table ``[P_g, n_unknown]`` from ``utterance_log_terms``: ``[P_g, ...]``."""
    full = vocabulary.full_meanings(tables)  # [P_g, U]
    counts = jnp.sum(jax.nn.one_hot(full, vocabulary.num_meanings, dtype=jnp.int32), axis=1)  # [P_g, F]
    synonyms = jnp.take_along_axis(counts, full, axis=1)  # [P_g, U]
    return jnp.sum(terms[jnp.arange(vocabulary.num_utterances), full, synonyms - 1], axis=1)


def table_log_lik(vocabulary: Vocabulary, tables, history: History, meanings_q, epsilon,
                  block: int | None = None) -> jax.Array:
    """Whole-history log-likelihood of each table: ``[P_g, ...]``.

    ``p(g_t | m) = (1 - e) q_t(m(g_t)) / |{g : m(g) = m(g_t)}| + e / U`` with
    ``meanings_q[T, ..., F]`` the predictive meaning distribution at each step
    (extra axes, e.g. one per profile, carry through). With ``block``, only the
    filled steps are scored, block by block. Scoring many table stacks on one
    history: ``utterance_log_terms`` once, then ``table_log_lik_from_terms``.
    """
    return table_log_lik_from_terms(vocabulary, tables,
                                    utterance_log_terms(vocabulary, history, meanings_q, epsilon, block))


def joint_log_lik(vocabulary: Vocabulary, tables: jax.Array, features: Features, history: History,
                  epsilon) -> jax.Array:
    """``log p(D | slot, profile k, table j)`` for every slot, profile and table: ``[N, 8, P_g]``."""
    emission = emission_at_steps(vocabulary.emission_probs(tables, epsilon), history)  # [P_g, T, F]
    lik = jax.vmap(profile_likelihoods, in_axes=(None, 0), out_axes=-1)(features, emission)  # [T, 8, N, P_g]
    return jnp.moveaxis(masked_log_sum(lik, valid_steps(history)), 1, 0)
