"""Reward slots scored with the unknown words' meanings collapsed out, so that no lock-in holds them.

Under the ``marginal`` scoring a slot is judged under the emission the table filter
plugs in; a wrong task and a wrong reading of the words can then hold each other in
place (docs/model.md section 5, failure (a)): at full size, 5 of the first 320 runs of
``results/full`` ended in such a pair ("collect everything, and the synonym of ok
means silence"), 140-520 nats below the truth (docs/results.md). Here the unknown words are
summed out of each slot's likelihood, word by word under their uniform prior:

    p(D | R, k) = prod_{t: g_t known} l_t(k, m(g_t)) * prod_w (1/F) sum_f prod_{t: g_t = w} l_t(k, f)
    l_t(k, f)   = (1 - e) p_k(f | x_t, a_t, R) / c(f) + e / U

and the score is ``log sum_k pi_k p(D | R, k)``. It is the exact marginal over the
tables but for one plug-in: the number of synonyms ``c(f)`` of a meaning, which
couples the words, is replaced by its prior mean of ``1 / c`` (``inverse_synonyms``).
So a slot's score depends on its hypothesis and the history alone: each slot caches
its sufficient statistics (``CollapsedTerms``, the per-word sums of the log terms),
a step adds the newest step's terms to every slot, and only the moved slots are
scored on the whole history. The table and profile filters are unchanged; they now
see a reward posterior no wrong reading of the words holds in place.

It needs epsilon > 0 (``resolve`` refuses it otherwise, and ``auto`` picks
``marginal``): then every utterance has probability at least ``e / U`` under every
slot, profile and table, so no step is ever impossible and dropped
(``state.drop_impossible_step``), which a running sum could not undo.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from scipy.stats import binom

from birl_jax.feedback import NUM_PROFILES
from birl_jax.language import Vocabulary
from birl_jax.learner.scoring import feature_steps, filled_sum, profile_meanings
from birl_jax.learner.state import Features, History
from birl_jax.mdp import short_logsumexp

__all__ = ["CollapsedTerms", "add_step", "empty_terms", "history_terms", "inverse_synonyms", "scores",
           "collapsed_reward_scores", "word_scores"]

_LOG_ZERO = -1e30  # a guard: log terms kept finite inside the sums (only epsilon 0, refused, could reach it)


class CollapsedTerms(NamedTuple):
    """Each slot's sufficient statistics of the collapsed score (slots last)."""

    known: jax.Array  # [8, N] sum over the steps that heard a known word of log l_t(k, m(g_t))
    words: jax.Array  # [W, 8, F, N] per unknown word w and meaning f: sum over the steps that heard w of log l_t(k, f)
    word_scores: Any = None  # [W, 8, N] log (1/F) sum_f exp(words): each word's meaning summed out (``word_scores``),
    #                          kept with ``words`` so that a step recomputes only the rows it changed


def word_scores(words: jax.Array) -> jax.Array:
    """``[..., 8, N]``: ``log (1/F) sum_f exp(words[..., f, :])``, each word's meaning summed out of its terms
    ``[..., 8, F, N]`` (``short_logsumexp``: a proposal's terms are mapped slot by slot, ``moves.by_column``, which
    makes the meaning axis the innermost; reduced there, it was a fifth of a proposal chunk's time outside value
    iteration)."""
    return short_logsumexp(words, axis=-2) - math.log(words.shape[-2])


def _with_word_scores(terms: CollapsedTerms) -> CollapsedTerms:
    return terms._replace(word_scores=word_scores(terms.words))


def inverse_synonyms(vocabulary: Vocabulary) -> tuple[np.ndarray, np.ndarray]:
    """The prior means of ``1 / c(f)``, ``([F] for a known word's step, [F] for an unknown word's)``.

    Under the prior each of the W unknown words means f with probability 1/F. A step
    that heard a known word of meaning f sees ``c = k_f + Binomial(W, 1/F)`` synonyms
    (``k_f`` the known ones); one that heard an unknown word meaning f sees
    ``c = k_f + 1 + Binomial(W - 1, 1/F)``.
    """
    num_f, num_w = vocabulary.num_meanings, vocabulary.num_unknown
    known = np.bincount([f for f in vocabulary.known_meanings if f >= 0], minlength=num_f)

    def mean_inverse(base, draws):
        counts = np.arange(draws + 1)
        return np.sum(binom.pmf(counts, draws, 1 / num_f)[None] / (base[:, None] + counts[None]), axis=1)

    return (mean_inverse(known, num_w).astype(np.float32),
            mean_inverse(known + 1, max(num_w - 1, 0)).astype(np.float32))


def empty_terms(vocabulary: Vocabulary, num_slots: int) -> CollapsedTerms:
    """The terms of an empty history: zeros (the word scores too: ``word_scores`` of zeros, which XLA would
    otherwise fold as a constant at compile time, seconds at full size)."""
    num_w, num_f = vocabulary.num_unknown, vocabulary.num_meanings
    return CollapsedTerms(jnp.zeros((NUM_PROFILES, num_slots)), jnp.zeros((num_w, NUM_PROFILES, num_f, num_slots)),
                          jnp.zeros((num_w, NUM_PROFILES, num_slots)))


def _word_of(vocabulary: Vocabulary) -> jax.Array:
    """``[U]`` each utterance's unknown-word index (its row of ``CollapsedTerms.words``); W for a known one."""
    word_of = np.full(vocabulary.num_utterances, vocabulary.num_unknown)
    word_of[list(vocabulary.unknown_indices)] = np.arange(vocabulary.num_unknown)
    return jnp.asarray(word_of)


def _block_terms(vocabulary: Vocabulary, epsilon, features: Features, utterances, valid) -> CollapsedTerms:
    """The terms of a block of steps, without their word scores (sums over steps, which those are not):
    ``Features[B, ..., N]``, ``utterances[B]``, ``valid[B]`` bool."""
    num_u, num_w = vocabulary.num_utterances, vocabulary.num_unknown
    known_meanings = np.asarray(vocabulary.known_meanings)
    inverse_known, inverse_unknown = (jnp.asarray(a) for a in inverse_synonyms(vocabulary))
    meanings = profile_meanings(features)  # [B, 8, F, N]
    word = _word_of(vocabulary)[utterances]
    is_known = valid & (word == num_w)
    meaning = jnp.asarray(np.maximum(known_meanings, 0))[utterances]  # [B]
    at_known = jnp.take_along_axis(meanings, meaning[:, None, None, None], axis=2)[:, :, 0]  # [B, 8, N]
    known_lik = (1 - epsilon) * at_known * inverse_known[meaning][:, None, None] + epsilon / num_u
    known = jnp.sum(jnp.where(is_known[:, None, None], jnp.log(known_lik), 0.0), axis=0)
    word_lik = (1 - epsilon) * meanings * inverse_unknown[None, None, :, None] + epsilon / num_u
    log_lik = jnp.maximum(jnp.log(word_lik), _LOG_ZERO)  # finite: no 0 * -inf in the product below
    heard = jax.nn.one_hot(jnp.where(valid & ~is_known, word, num_w), num_w, dtype=jnp.float32).T  # [W, B]
    words = jnp.matmul(heard, log_lik.reshape(log_lik.shape[0], -1), precision=jax.lax.Precision.HIGHEST)
    return CollapsedTerms(jnp.maximum(known, _LOG_ZERO), words.reshape(num_w, *log_lik.shape[1:]))


def history_terms(vocabulary: Vocabulary, epsilon, features: Features, history: History, block: int) -> CollapsedTerms:
    """The terms of the whole filled history, ``block`` steps at a time: ``Features[T, ..., N]``."""
    def block_terms(start, size, valid):
        utterances = jax.lax.dynamic_slice_in_dim(history.utterances, start, size)
        return _block_terms(vocabulary, epsilon, feature_steps(features, start, size), utterances, valid)

    empty = empty_terms(vocabulary, features.p_correct.shape[-1])._replace(word_scores=None)
    return _with_word_scores(filled_sum(block_terms, history, block, empty))


class _StepTerms(NamedTuple):
    """One step's terms: its known-word part, and the row of the unknown word it heard."""

    known: jax.Array  # [8, N], zero where the step heard an unknown word
    row: jax.Array  # [] int32, that word's index (0 where it heard a known one)
    words: jax.Array  # [8, F, N], zero where it heard a known word


def _step_terms(vocabulary: Vocabulary, epsilon, features: Features, utterance, valid) -> _StepTerms:
    """The terms of one step: ``Features[1, ..., N]``, its utterance, ``valid`` [] bool."""
    word = _word_of(vocabulary)[utterance]
    terms = _block_terms(vocabulary, epsilon, features, utterance[None], valid[None])
    row = jnp.minimum(word, vocabulary.num_unknown - 1)
    return _StepTerms(terms.known, row, jnp.where(word < vocabulary.num_unknown, terms.words[row], 0.0))


def _apply(terms: CollapsedTerms, added: _StepTerms, removed: _StepTerms) -> CollapsedTerms:
    """``terms`` plus one step's and less another's: both unknown words' rows updated in place by one
    scatter (in that order where they are the same row), then their word scores."""
    known = terms.known + added.known - removed.known
    if terms.words.shape[0] == 0:  # no unknown words
        return terms._replace(known=known)
    rows = jnp.stack([added.row, removed.row])
    words = terms.words.at[rows].add(jnp.stack([added.words, -removed.words]))
    return CollapsedTerms(known, words, terms.word_scores.at[rows].set(word_scores(words[rows])))


def add_step(vocabulary: Vocabulary, epsilon, terms: CollapsedTerms, newest: Features, history: History,
             before: History, replaced: Features) -> CollapsedTerms:
    """``terms`` with the newest step of ``history`` added (``newest: Features[1, ..., N]``).

    Where the history was full (``before.count`` at capacity, so the append overwrote
    its last step), that step's terms (``replaced: Features[1, ..., N]``, its features
    before the step) are taken out.
    """
    last = before.states.shape[0] - 1
    added = _step_terms(vocabulary, epsilon, newest, history.utterances[history.count - 1], jnp.bool_(True))
    removed = _step_terms(vocabulary, epsilon, replaced, before.utterances[last], before.count == last + 1)
    return _apply(terms, added, removed)


def scores(terms: CollapsedTerms, profile_log_prior) -> jax.Array:
    """``[N]``: ``log sum_k pi_k p(D | R_s, k)`` from the slots' terms (``profile_log_prior[8]``, normalised)."""
    words = jnp.sum(terms.word_scores, axis=0)  # [8, N]
    total = jax.nn.logsumexp(terms.known + words + profile_log_prior[:, None], axis=0)
    return jnp.where(total > _LOG_ZERO / 2, total, -jnp.inf)


def collapsed_reward_scores(vocabulary: Vocabulary, epsilon, block: int, features: Features, history: History,
                            profile_log_prior) -> jax.Array:
    """``[N]``: the collapsed score of every slot, from scratch on the whole history."""
    return scores(history_terms(vocabulary, epsilon, features, history, block), profile_log_prior)
