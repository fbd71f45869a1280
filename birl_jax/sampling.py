"""Draws made from one call of random words: indices, coins, and categorical and uniform choices.

On CPU every threefry call is a loop of small ops, and its code is compiled at
every call site; a step's dozens of small draws cost more in calls than in
numbers. Here one ``jax.random.bits`` (or ``uniform``) call gives all the words
a piece needs, and these pure functions turn words into the draws:

- ``index_from_bits(words, n)``: uniform on ``0..n-1`` as ``words % n``; each
  value's probability is within ``1 / 2**32`` of ``1 / n`` (exact when ``n`` is
  a power of two).
- ``coin_from_bits(words)``: a fair coin, the top bit (exact).
- ``categorical_from_uniform(u, weights)``: inverse CDF sampling from
  unnormalised weights; never an entry of weight zero.
- ``uniform_choice(words, allowed)``: a uniform choice among the allowed entries
  (the one with the largest word, so one word per entry).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

__all__ = ["categorical_from_uniform", "coin_from_bits", "index_from_bits", "uniform_choice"]


def index_from_bits(words: jax.Array, n) -> jax.Array:
    """``[...]`` int32 uniform on ``0..n-1`` from uint32 ``words [...]`` (``n`` at most ``2**31``, static or
    traced)."""
    return (words % jnp.asarray(n, jnp.uint32)).astype(jnp.int32)


def coin_from_bits(words: jax.Array) -> jax.Array:
    """``[...]`` bool, True with probability exactly 1/2, from uint32 ``words [...]``."""
    return (words >> 31).astype(bool)


def categorical_from_uniform(u: jax.Array, weights: jax.Array) -> jax.Array:
    """An index ``[]`` int32 drawn with probability ``weights[i] / sum(weights)``, from a uniform ``u`` in
    [0, 1).

    ``weights [K]`` are non-negative with a positive sum. The index is the first
    whose cumulative weight exceeds ``u * sum``; rounding at the top end falls on
    the last positive entry, so an entry of weight zero is never drawn.
    """
    cdf = jnp.cumsum(weights)
    index = jnp.sum(cdf <= u * cdf[-1])
    last_positive = weights.shape[0] - 1 - jnp.argmax(weights[::-1] > 0)
    return jnp.minimum(index, last_positive).astype(jnp.int32)


def uniform_choice(words: jax.Array, allowed: jax.Array) -> jax.Array:
    """An index ``[]`` int32 uniform among the True entries of ``allowed [K]``, from uint32 ``words [K]``.

    The allowed entry with the largest of its top 31 bits; two allowed entries
    tie with probability below ``K**2 / 2**32`` (then the first is taken). With
    no entry allowed, 0.
    """
    return jnp.argmax(jnp.where(allowed, (words >> 1) + 1, 0)).astype(jnp.int32)
