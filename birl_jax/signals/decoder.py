"""One Gaussian decoder per task hypothesis: stacked sufficient statistics and their Student-t predictives.

Under hypothesis ``h`` each past signal carries the labels the frame gives it (soft weights ``W[h, c]``,
the frame's meaning probabilities). The decoder of ``h`` models the signals of meaning ``c`` as a Gaussian
with unknown mean and covariance under a normal-inverse-Wishart prior ``NIW(m0, kappa0, Psi0, nu0)``; its
posterior predictive is a multivariate Student-t (UAI 2014, Grizou et al.):

    t_{nu_n - d + 1}(m_n, Psi_n (kappa_n + 1) / (kappa_n (nu_n - d + 1)))
    kappa_n = kappa0 + n,  nu_n = nu0 + n,  m_n = (kappa0 m0 + n xbar) / kappa_n,
    Psi_n = Psi0 + M2 + kappa0 n / kappa_n (xbar - m0)(xbar - m0)^T

with ``n``, ``xbar``, ``M2`` the weighted count, mean and scatter of the signals labelled ``c`` under ``h``.
The predictive's scale is then shrunk toward its mean variance, ``(1 - lambda) S + lambda tr(S) / d I``
(``lambda = 0.5`` by default, the thesis's covariance shrinkage; ``0`` leaves the exact conjugate
predictive, whose product over a session is the closed-form marginal likelihood: the oracle test).

The statistics of every hypothesis and meaning live in stacked arrays (``Stats``: ``[H, C]``,
``[H, C, d]``, ``[H, C, d, d]``) updated by one weighted rank-one (Welford) step per signal.

Priors: ``"pooled"`` (the default) centres the NIW on the label-free mean and covariance of all the
signals seen so far, the same for every hypothesis (so it favours none, and needs no scale from the
user: EEG amplitudes and swipe features differ by orders of magnitude); ``"fixed"`` is
``NIW(0, 1, I, d + 2)`` (the float64 oracle's).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from birl_jax.configs import DECODER_PRIORS

__all__ = ["PRIORS", "Prior", "Stats", "absorb", "cholesky", "empty_stats", "fit_stats",
           "forward_solve", "log_predictive", "prior_of", "propagate"]

PRIORS = DECODER_PRIORS
KAPPA0 = 1.0


class Stats(NamedTuple):
    """Weighted Welford statistics, one per leading index (hypothesis, meaning)."""

    count: jax.Array  # [..., C] summed label weights
    mean: jax.Array  # [..., C, d]
    scatter: jax.Array  # [..., C, d, d] sum of w (x - mean)(x - mean)^T


class Prior(NamedTuple):
    """``NIW(mean, kappa, scale, nu)``."""

    mean: jax.Array  # [d]
    kappa: jax.Array  # []
    scale: jax.Array  # [d, d]
    nu: jax.Array  # []


def empty_stats(shape: tuple[int, ...], dim: int, dtype=jnp.float32) -> Stats:
    """Statistics of no signal, ``shape`` leading axes (e.g. ``(H, C)``)."""
    return Stats(jnp.zeros(shape, dtype), jnp.zeros((*shape, dim), dtype), jnp.zeros((*shape, dim, dim), dtype))


def absorb(stats: Stats, signal: jax.Array, weights: jax.Array) -> Stats:
    """The statistics with ``signal`` [d] added with weight ``weights`` (shaped like ``stats.count``)."""
    count = stats.count + weights
    delta = signal - stats.mean
    step = jnp.where(count > 0, weights / jnp.where(count > 0, count, 1.0), 0.0)
    mean = stats.mean + step[..., None] * delta
    scatter = stats.scatter + weights[..., None, None] * delta[..., :, None] * (signal - mean)[..., None, :]
    return Stats(count, mean, scatter)


def fit_stats(signals: jax.Array, weights: jax.Array) -> Stats:
    """The statistics of a batch at once: ``signals [N, d]``, label weights ``[N, C]`` -> ``Stats`` ``[C]``
    (what ``absorb`` reaches signal by signal)."""
    count = weights.sum(axis=0)
    mean = (weights.T @ signals) / jnp.where(count > 0, count, 1.0)[:, None]
    centred = signals[None, :, :] - mean[:, None, :]  # [C, N, d]
    scatter = jnp.einsum("nc,cni,cnj->cij", weights, centred, centred)
    return Stats(count, mean, scatter)


def propagate(stats: Stats, source: jax.Array) -> Stats:
    """Every hypothesis's statistics replaced by hypothesis ``source``'s (its labels given to all)."""
    return jax.tree.map(lambda x: jnp.broadcast_to(x[source], x.shape), stats)


def prior_of(kind: str, pooled: Stats, dim: int, dtype=jnp.float32) -> Prior:
    """The NIW prior: ``"fixed"`` ``NIW(0, 1, I, d + 2)``, or ``"pooled"``: centred on ``pooled`` (one label-free
    class: ``count []``, ``mean [d]``, ``scatter [d, d]``), scale its covariance (plus a 1e-6 relative jitter)."""
    nu = jnp.asarray(dim + 2.0, dtype)
    eye = jnp.eye(dim, dtype=dtype)
    if kind == "fixed":
        return Prior(jnp.zeros(dim, dtype), jnp.asarray(KAPPA0, dtype), eye, nu)
    cov = pooled.scatter / jnp.maximum(pooled.count, 1.0)
    level = jnp.trace(cov) / dim
    scale = cov + (1e-6 * level + 1e-12) * eye
    return Prior(pooled.mean, jnp.asarray(KAPPA0, dtype), scale * (nu - dim - 1.0), nu)


def _predictive(stats: Stats, prior: Prior, shrink: float):
    """Location ``[..., d]``, scale ``[..., d, d]`` (shrunk) and degrees of freedom ``[...]`` of the predictives."""
    dim = stats.mean.shape[-1]
    n = stats.count
    kappa, nu = prior.kappa + n, prior.nu + n
    location = (prior.kappa * prior.mean + n[..., None] * stats.mean) / kappa[..., None]
    offset = stats.mean - prior.mean
    psi = prior.scale + stats.scatter + (prior.kappa * n / kappa)[..., None, None] * offset[..., :, None] \
        * offset[..., None, :]
    dof = nu - dim + 1.0
    scale = psi * ((kappa + 1.0) / (kappa * dof))[..., None, None]
    if shrink:
        level = jnp.trace(scale, axis1=-2, axis2=-1) / dim
        scale = (1.0 - shrink) * scale + shrink * level[..., None, None] * jnp.eye(dim, dtype=scale.dtype)
    return location, scale, dof


def cholesky(matrices: jax.Array) -> jax.Array:
    """The lower Cholesky factors of ``matrices [..., d, d]`` (positive definite), column by column in plain XLA.

    Not ``jnp.linalg.cholesky``: on CPU its batched LAPACK call deadlocks when several JAX devices run it at
    once (jax 0.10, two host devices: measured), and a sweep runs on one device per core.
    """
    dim = matrices.shape[-1]
    rows = jnp.arange(dim)

    def column(j, factor):
        left = jnp.einsum("...ik,...k->...i", factor, jax.lax.dynamic_index_in_dim(factor, j, -2, keepdims=False))
        residual = jax.lax.dynamic_index_in_dim(matrices, j, -1, keepdims=False) - left  # [..., d]
        pivot = jnp.sqrt(jax.lax.dynamic_index_in_dim(residual, j, -1, keepdims=True))
        values = jnp.where(rows > j, residual / pivot, jnp.where(rows == j, pivot, 0.0))
        return jax.lax.dynamic_update_index_in_dim(factor, values[..., None], j, -1)

    return jax.lax.fori_loop(0, dim, column, jnp.zeros_like(matrices))


def forward_solve(factor: jax.Array, values: jax.Array) -> jax.Array:
    """``y`` with ``factor y = values``: ``factor [..., d, d]`` lower triangular, ``values [..., d, N]``."""
    dim = factor.shape[-1]

    def row(i, solved):
        lower = jax.lax.dynamic_index_in_dim(factor, i, -2, keepdims=False)  # [..., d]
        partial = jnp.einsum("...k,...kn->...n", lower, solved)
        diagonal = jax.lax.dynamic_index_in_dim(lower, i, -1, keepdims=True)
        target = jax.lax.dynamic_index_in_dim(values, i, -2, keepdims=False)
        return jax.lax.dynamic_update_index_in_dim(solved, ((target - partial) / diagonal)[..., None, :], i, -2)

    return jax.lax.fori_loop(0, dim, row, jnp.zeros(jnp.broadcast_shapes(factor.shape[:-2], values.shape[:-2])
                                                      + values.shape[-2:], values.dtype))


def log_predictive(stats: Stats, prior: Prior, signals: jax.Array, shrink: float) -> jax.Array:
    """``log t(signals)`` under each decoder: ``signals [..., N, d]`` (broadcast against the stats' leading
    axes) -> ``[..., N]``; one Cholesky factor per decoder."""
    location, scale, dof = _predictive(stats, prior, shrink)
    dim = location.shape[-1]
    chol = cholesky(scale)  # [..., d, d]
    centred = signals - location[..., None, :]  # [..., N, d]
    solved = forward_solve(chol, jnp.swapaxes(centred, -1, -2))  # [..., d, N]
    maha = jnp.sum(solved**2, axis=-2)  # [..., N]
    log_det = jnp.sum(jnp.log(jnp.diagonal(chol, axis1=-2, axis2=-1)), axis=-1)  # [...]
    dof = dof[..., None]
    return (jax.scipy.special.gammaln((dof + dim) / 2) - jax.scipy.special.gammaln(dof / 2)
            - dim / 2 * jnp.log(dof * jnp.pi) - log_det[..., None] - (dof + dim) / 2 * jnp.log1p(maha / dof))
