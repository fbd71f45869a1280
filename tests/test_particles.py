"""Weights, ESS and the four resampling schemes: unbiasedness and edge cases."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from birl_jax.particles import (
    RESAMPLING_SCHEMES,
    conditional_ess,
    effective_sample_size,
    log_evidence_increment,
    normalize,
    resample,
    resample_if_needed,
)

SCHEMES = sorted(RESAMPLING_SCHEMES)


@pytest.mark.parametrize("scheme", SCHEMES)
def test_resampling_is_unbiased(scheme):
    weights = np.array([0.5, 0.25, 0.125, 0.0625, 0.0625, 0.0])
    log_w = jnp.log(jnp.asarray(weights))
    num_samples, num_keys = 16, 4000
    keys = jax.random.split(jax.random.key(0), num_keys)
    idx = jax.jit(jax.vmap(lambda k: resample(k, log_w, scheme, num_samples)))(keys)
    counts = jax.vmap(lambda i: jnp.bincount(i, length=6))(idx)
    mean = np.asarray(counts.mean(0))
    # standard error of a mean count is at most sqrt(N w (1 - w) / keys) < 0.032; allow 5 of them.
    np.testing.assert_allclose(mean, num_samples * weights, atol=0.16)
    assert np.all(np.asarray(counts[:, 5]) == 0)  # a zero weight is never drawn


@pytest.mark.parametrize("scheme", SCHEMES)
def test_single_survivor_and_dead_particles(scheme):
    log_w = jnp.array([-jnp.inf, 0.0, -jnp.inf, -jnp.inf])
    idx = resample(jax.random.key(1), log_w, scheme)
    assert np.all(np.asarray(idx) == 1)
    all_dead = jnp.full(4, -jnp.inf)
    idx = resample(jax.random.key(2), all_dead, scheme)
    assert np.all((np.asarray(idx) >= 0) & (np.asarray(idx) < 4))


@pytest.mark.parametrize("scheme", ["systematic", "stratified", "residual"])
def test_low_variance_schemes_keep_deterministic_copies(scheme):
    log_w = jnp.log(jnp.array([0.5, 0.25, 0.25]))
    counts = np.bincount(np.asarray(resample(jax.random.key(3), log_w, scheme, 8)), minlength=3)
    assert counts.tolist() == [4, 2, 2]


@given(log_w=arrays(np.float32, (7,), elements=st.floats(-50, 50, width=32)))
def test_weights_and_ess(log_w):
    w = np.exp(np.asarray(normalize(jnp.asarray(log_w))))
    np.testing.assert_allclose(w.sum(), 1.0, rtol=1e-5)
    ess = float(effective_sample_size(jnp.asarray(log_w)))
    assert 1.0 - 1e-4 <= ess <= 7.0 + 1e-4
    np.testing.assert_allclose(ess, 1.0 / np.sum(w**2), rtol=1e-4)


@settings(max_examples=30)
@given(log_w=arrays(np.float32, (7,), elements=st.floats(-30, 30, width=32)),
       increment=arrays(np.float32, (7,), elements=st.floats(-30, 30, width=32)))
def test_conditional_ess_by_hand(log_w, increment):
    """``(sum w v)^2 / sum w v^2`` in float64, in (0, 1]."""
    w = np.exp(np.asarray(normalize(jnp.asarray(log_w)), np.float64))
    v = np.exp(increment.astype(np.float64) - increment.max())
    expected = np.sum(w * v) ** 2 / np.sum(w * v * v)
    cess = float(conditional_ess(jnp.asarray(log_w), jnp.asarray(increment)))
    assert 0.0 < cess <= 1.0
    np.testing.assert_allclose(cess, expected, rtol=1e-4, atol=1e-6)
    assert float(conditional_ess(jnp.asarray(log_w), jnp.full(7, 3.5))) == pytest.approx(1.0, abs=1e-6)


def test_conditional_ess_counts_dead_particles_as_weight_lost():
    """A dead particle (-inf increment) and a NaN one lose their weight; all dead: 0."""
    half = jnp.asarray([0.0, 0.0, -jnp.inf, jnp.nan])  # two of four equal particles die
    assert float(conditional_ess(jnp.zeros(4), half)) == pytest.approx(0.5, abs=1e-6)
    assert float(conditional_ess(jnp.zeros(4), jnp.full(4, -jnp.inf))) == 0.0


def test_normalize_guards():
    np.testing.assert_allclose(np.exp(normalize(jnp.full(4, -jnp.inf))), 0.25)
    np.testing.assert_allclose(np.exp(normalize(jnp.array([jnp.nan, 0.0]))), [0.0, 1.0])
    assert float(effective_sample_size(jnp.zeros(5))) == pytest.approx(5.0)


def test_log_evidence_increment_by_hand():
    log_w = jnp.log(jnp.array([0.2, 0.8]))
    log_lik = jnp.log(jnp.array([0.5, 0.1]))
    np.testing.assert_allclose(log_evidence_increment(log_w, log_lik), np.log(0.2 * 0.5 + 0.8 * 0.1), rtol=1e-6)


def test_resample_if_needed_without_python_control_flow():
    @jax.jit
    def go(key, log_w):
        return resample_if_needed(key, log_w, 0.5, "systematic")

    even = jnp.zeros(8)
    anc, new_w, did = go(jax.random.key(0), even)
    assert not bool(did) and np.asarray(anc).tolist() == list(range(8))
    skewed = jnp.array([0.0] + [-20.0] * 7)
    anc, new_w, did = go(jax.random.key(0), skewed)
    assert bool(did) and np.all(np.asarray(anc) == 0)
    np.testing.assert_allclose(np.exp(new_w), 1 / 8, rtol=1e-6)


def test_unknown_scheme():
    with pytest.raises(ValueError, match="not one of multinomial, systematic, stratified, residual"):
        resample(jax.random.key(0), jnp.zeros(3), "magic")
