"""Weighted particle sets: normalisation, ESS, and four resampling schemes.

A particle set is any pytree of values with a leading particle axis ``[P, ...]``
plus ``log_weights[P]``. Weights live in log space; ``-inf`` is a dead
particle. Every function here is pure and jittable; resampling returns
ancestor indices, so large per-particle arrays are gathered only by whoever
needs them (or, as in the learner, never: it resamples an index map).

Resampling schemes, ``fn(rng_key, log_weights[P], num_samples) -> indices``:
``multinomial``, ``systematic``, ``stratified``, ``residual``. All are
unbiased: the expected number of copies of particle i is ``num_samples * w_i``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp

__all__ = [
    "RESAMPLING_SCHEMES",
    "ParticleSet",
    "conditional_ess",
    "over_positive",
    "effective_sample_size",
    "log_evidence_increment",
    "multinomial",
    "normalize",
    "residual",
    "resample",
    "resample_if_needed",
    "stratified",
    "systematic",
]


class ParticleSet(NamedTuple):
    """A weighted particle set."""

    values: object  # pytree, leaves [P, ...]
    log_weights: jax.Array  # [P] float32, unnormalised


def normalize(log_weights: jax.Array) -> jax.Array:
    """Normalised log-weights; all ``-inf`` (or NaN) weights fall back to uniform."""
    log_weights = jnp.where(jnp.isnan(log_weights), -jnp.inf, log_weights)
    total = jax.nn.logsumexp(log_weights)
    uniform = jnp.full_like(log_weights, -jnp.log(log_weights.shape[0]))
    return jnp.where(jnp.isfinite(total), log_weights - total, uniform)


def _weights(log_weights: jax.Array) -> jax.Array:
    return jnp.exp(normalize(log_weights))


def log_evidence_increment(log_weights: jax.Array, log_likelihood: jax.Array) -> jax.Array:
    """``log sum_i w_i p_i``: the log predictive of an observation under the weighted set."""
    return jax.nn.logsumexp(normalize(log_weights) + log_likelihood)


def effective_sample_size(log_weights: jax.Array) -> jax.Array:
    """``1 / sum_i w_i**2`` of the normalised weights (``P`` for uniform, 1 for one survivor)."""
    w = _weights(log_weights)
    return 1.0 / jnp.sum(w * w)


def conditional_ess(log_weights: jax.Array, increment: jax.Array) -> jax.Array:
    """``(sum_i w_i v_i)**2 / sum_i w_i v_i**2`` in (0, 1], ``v = exp(increment)``, ``w`` the normalised weights
    before it: the fraction of the particle system an incremental reweighting keeps (Zhou, Johansen and Aston
    2016). 1 where every particle's increment is the same, so that the observation told them nothing apart."""
    log_w = normalize(log_weights)
    increment = jnp.where(jnp.isnan(increment), -jnp.inf, increment)
    shift = jnp.max(jnp.where(log_w > -jnp.inf, increment, -jnp.inf))
    shift = jnp.where(jnp.isfinite(shift), shift, 0.0)
    cess = jnp.exp(2 * jax.nn.logsumexp(log_w + increment - shift) - jax.nn.logsumexp(log_w + 2 * (increment - shift)))
    return jnp.where(jnp.isfinite(cess), jnp.minimum(cess, 1.0), 0.0)


POSITIVE_CHUNK = 64  # particles gathered together by ``over_positive``


def over_positive(weights: jax.Array, term: Callable, init):
    """``init + sum_c term(indices_c, weights_c)`` over the entries of positive weight only, ``POSITIVE_CHUNK``
    at a time: ``indices_c [K]`` and ``weights_c [K]`` (0 on padding), ``term`` linear in its weights.

    A loop with a dynamic trip count, as many chunks as the positive entries fill: once resampled, the
    particles refer to a hundred or two of the reward slots (83 to 190 of 1100 after step 20 at full size),
    so a weighted sum over the slots reads their caches only there.
    """
    num = weights.shape[0]
    size = min(POSITIVE_CHUNK, num)
    positive = weights > 0
    order = jnp.nonzero(positive, size=num, fill_value=0)[0]
    count = jnp.sum(positive)

    def add_chunk(c, total):  # the last chunk is shifted back into the buffer; its repeated entries weigh 0
        start = jnp.minimum(c * size, num - size)
        picked = jax.lax.dynamic_slice_in_dim(order, start, size)
        rank = start + jnp.arange(size)
        w = jnp.where((rank >= c * size) & (rank < count), weights[picked], 0.0)
        return jax.tree.map(jnp.add, total, term(picked, w))

    return jax.lax.fori_loop(0, (count + size - 1) // size, add_chunk, init)


def _sorted_search(log_weights: jax.Array, positions: jax.Array) -> jax.Array:
    """Indices i with ``cdf[i-1] <= u < cdf[i]`` for sorted ``positions`` in [0, 1)."""
    cdf = jnp.cumsum(_weights(log_weights))
    cdf = cdf.at[-1].set(jnp.inf)  # rounding never runs past the last particle
    idx = jnp.searchsorted(cdf, positions, side="right")
    return jnp.clip(idx, 0, log_weights.shape[0] - 1).astype(jnp.int32)


def multinomial(rng_key, log_weights: jax.Array, num_samples: int) -> jax.Array:
    """Independent draws from the weights."""
    return jax.random.categorical(rng_key, normalize(log_weights), shape=(num_samples,)).astype(jnp.int32)


def systematic(rng_key, log_weights: jax.Array, num_samples: int) -> jax.Array:
    """One uniform offset, evenly spaced positions ``(u + j) / N``."""
    u = jax.random.uniform(rng_key, ())
    return _sorted_search(log_weights, (u + jnp.arange(num_samples)) / num_samples)


def stratified(rng_key, log_weights: jax.Array, num_samples: int) -> jax.Array:
    """One uniform position in each stratum ``[j / N, (j + 1) / N)``."""
    u = jax.random.uniform(rng_key, (num_samples,))
    return _sorted_search(log_weights, (u + jnp.arange(num_samples)) / num_samples)


def residual(rng_key, log_weights: jax.Array, num_samples: int) -> jax.Array:
    """``floor(N w_i)`` deterministic copies, the remainder drawn multinomially from the residuals."""
    w = _weights(log_weights)
    copies = jnp.floor(num_samples * w).astype(jnp.int32)
    remainder = num_samples * w - copies
    num_left = num_samples - jnp.sum(copies)
    # Deterministic part: particle i fills positions [start_i, start_i + copies_i).
    ends = jnp.cumsum(copies)
    positions = jnp.arange(num_samples)
    deterministic = jnp.searchsorted(ends, positions, side="right").astype(jnp.int32)
    log_rem = jnp.where(remainder > 0, jnp.log(jnp.maximum(remainder, 1e-38)), -jnp.inf)
    drawn = multinomial(rng_key, log_rem, num_samples)
    idx = jnp.where(positions < num_samples - num_left, deterministic, drawn)
    return jnp.clip(idx, 0, log_weights.shape[0] - 1)


RESAMPLING_SCHEMES = {
    "multinomial": multinomial,
    "systematic": systematic,
    "stratified": stratified,
    "residual": residual,
}


def resample(rng_key, log_weights: jax.Array, scheme: str = "systematic", num_samples: int | None = None):
    """Ancestor indices ``[N]`` by the named scheme."""
    if scheme not in RESAMPLING_SCHEMES:
        raise ValueError(f"resampling scheme {scheme!r} is not one of {', '.join(RESAMPLING_SCHEMES)}")
    return RESAMPLING_SCHEMES[scheme](rng_key, log_weights, num_samples or log_weights.shape[0])


def resample_if_needed(rng_key, log_weights: jax.Array, threshold: float, scheme: str = "systematic"):
    """Resample when ``ESS < threshold * P``, without Python control flow.

    Returns:
      ``(ancestors[P], log_weights[P], resampled[])``: identity ancestors and
      the normalised weights when no resampling happens, else the drawn
      ancestors and uniform weights.
    """
    num = log_weights.shape[0]
    do_it = effective_sample_size(log_weights) < threshold * num
    ancestors = jnp.where(do_it, resample(rng_key, log_weights, scheme), jnp.arange(num, dtype=jnp.int32))
    new_log_weights = jnp.where(do_it, jnp.full((num,), -jnp.log(num)), normalize(log_weights))
    return ancestors, new_log_weights, do_it
