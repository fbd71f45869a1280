"""The signal model against independent computations: closed-form NIW marginal likelihoods (float64),
batch statistics, hand-worked frames and confidence rules."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.special import multigammaln
from scipy.stats import multivariate_t

from birl_jax.experiment import run_key
from birl_jax.signals import decoder
from birl_jax.signals.datasets import check_signals
from birl_jax.signals.frames import meaning_probs
from birl_jax.signals.session import SignalsConfig, confidence_probs, make_signals_run
from birl_jax.signals.worlds import world_from_arrays


def niw_log_marginal(points: np.ndarray, mean0, kappa0, scale0, nu0) -> float:
    """log p(points) under a Gaussian with a NIW(mean0, kappa0, scale0, nu0) prior, in closed form."""
    n, dim = points.shape
    if n == 0:
        return 0.0
    xbar = points.mean(axis=0)
    scatter = (points - xbar).T @ (points - xbar)
    kappa, nu = kappa0 + n, nu0 + n
    scale = scale0 + scatter + kappa0 * n / kappa * np.outer(xbar - mean0, xbar - mean0)
    return float(-n * dim / 2 * np.log(np.pi) + multigammaln(nu / 2, dim) - multigammaln(nu0 / 2, dim)
                 + nu0 / 2 * np.linalg.slogdet(scale0)[1] - nu / 2 * np.linalg.slogdet(scale)[1]
                 + dim / 2 * (np.log(kappa0) - np.log(kappa)))


def test_absorb_matches_the_batch_statistics():
    rng = np.random.default_rng(0)
    x, w = rng.normal(size=(40, 3)), rng.dirichlet(np.ones(2), size=40)
    stats = decoder.empty_stats((2,), 3)
    for xi, wi in zip(x, w):
        stats = decoder.absorb(stats, jnp.asarray(xi, jnp.float32), jnp.asarray(wi, jnp.float32))
    batch = decoder.fit_stats(jnp.asarray(x, jnp.float32), jnp.asarray(w, jnp.float32))
    for a, b in zip(stats, batch):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-4)
    mean = (w.T @ x) / w.sum(0)[:, None]
    np.testing.assert_allclose(stats.mean, mean, rtol=1e-4)


def test_log_predictive_is_the_student_t_of_the_niw_posterior():
    rng = np.random.default_rng(1)
    dim, x = 3, rng.normal(size=(12, 3))
    with jax.enable_x64(True):
        stats = decoder.fit_stats(jnp.asarray(x), jnp.ones((12, 1)))
        prior = decoder.prior_of("fixed", None, dim, jnp.float64)
        query = rng.normal(size=(5, dim))
        got = np.asarray(decoder.log_predictive(stats, prior, jnp.asarray(query)[None], 0.0))[0]
    n, xbar = 12, x.mean(0)
    kappa, nu = 1 + n, dim + 2 + n
    psi = np.eye(dim) + (x - xbar).T @ (x - xbar) + n / kappa * np.outer(xbar, xbar)
    dof = nu - dim + 1
    want = multivariate_t(loc=n * xbar / kappa, shape=psi * (kappa + 1) / (kappa * dof), df=dof).logpdf(query)
    np.testing.assert_allclose(got, want, rtol=1e-10)
    # the product of the step-by-step predictives is the marginal likelihood
    with jax.enable_x64(True):
        stats, total = decoder.empty_stats((1,), dim, jnp.float64), 0.0
        for xi in x:
            total += float(decoder.log_predictive(stats, prior, jnp.asarray(xi)[None, None], 0.0)[0, 0])
            stats = decoder.absorb(stats, jnp.asarray(xi), jnp.ones(1))
    assert total == pytest.approx(niw_log_marginal(x, np.zeros(dim), 1.0, np.eye(dim), dim + 2.0), abs=1e-9)


def test_shrinkage_moves_the_scale_toward_its_mean_variance():
    stats = decoder.Stats(jnp.asarray([50.0]), jnp.zeros((1, 2)), jnp.asarray([[[200.0, 0.0], [0.0, 2.0]]]))
    prior = decoder.prior_of("fixed", None, 2)
    wide = decoder._predictive(stats, prior, 0.0)[1][0]
    shrunk = decoder._predictive(stats, prior, 0.5)[1][0]
    level = np.trace(wide) / 2
    np.testing.assert_allclose(shrunk, 0.5 * wide + 0.5 * level * np.eye(2), rtol=1e-6)


def test_frames_by_hand():
    optimal = jnp.asarray([[True, False, False, False, False], [False, True, True, False, False],
                           [False, False, False, False, True]])
    np.testing.assert_allclose(meaning_probs("feedback", optimal, 1, 0.1), [[0.1, 0.9], [0.9, 0.1], [0.1, 0.9]])
    guidance = meaning_probs("guidance", optimal, 0, 0.0)
    np.testing.assert_allclose(guidance, [[1, 0, 0, 0], [0, 0.5, 0.5, 0], [0.25] * 4])
    noisy = meaning_probs("guidance", optimal, 0, 0.3)
    np.testing.assert_allclose(noisy[0], [0.7, 0.1, 0.1, 0.1])
    np.testing.assert_allclose(noisy.sum(-1), 1.0, rtol=1e-6)


@given(st.lists(st.floats(-20, 20), min_size=2, max_size=8))
def test_confidence_rules(scores):
    scores = jnp.asarray(scores, jnp.float32)
    np.testing.assert_allclose(confidence_probs(scores, "normalized").sum(), 1.0, rtol=1e-5)
    pairwise = np.asarray(confidence_probs(scores, "pairwise"))
    for h in range(len(scores)):
        others = np.delete(np.asarray(scores), h)
        want = 1 / (1 + np.exp(-(float(scores[h]) - others.max())))
        assert pairwise[h] == pytest.approx(want, abs=1e-5)


def _line_world(num_states: int, goals):
    """A line: actions left, right, stay."""
    s = np.arange(num_states)
    return world_from_arrays(np.stack([np.maximum(s - 1, 0), np.minimum(s + 1, num_states - 1), s], 1),
                             goals=np.asarray(goals))


@settings(max_examples=3, deadline=None)
@given(st.integers(2, 5), st.integers(0, 2**16))
def test_session_posterior_is_the_closed_form_marginal_likelihood(num_hyp, seed):
    """alpha 0, no shrinkage, the fixed prior: the session's posterior over hypotheses is the product of each
    hypothesis's closed-form marginal likelihoods of its labelled signals (float64, 1e-6)."""
    rng = np.random.default_rng(seed)
    world = _line_world(6, rng.choice(6, num_hyp, replace=False))
    signals = np.concatenate([rng.normal(size=(30, 2)), rng.normal(size=(30, 2)) + [2.0, -1.0]])
    data = check_signals(signals, np.repeat([1, 2], 30), 2, "oracle")
    config = SignalsConfig(signals="oracle", likelihood="model", prior="fixed", shrink=0.0, learner_alpha=0.0,
                           teacher_alpha=0.0, init_steps=0, confidence=1.0, planner="random", steps=24)
    with jax.enable_x64(True):
        data = data._replace(signals=signals)  # float64 features
        run = jax.jit(make_signals_run(world, data, config, dtype=jnp.float64))
        _, (states, actions, rows), info = run(jax.random.key_data(run_key(seed, 0)))
        log_lik = np.asarray(info["final_log_lik"])
    states, actions, rows = map(np.asarray, (states, actions, rows))
    want = []
    for h in range(num_hyp):
        correct = world.optimal[h, states, actions]
        want.append(sum(niw_log_marginal(signals[rows[labels]], np.zeros(2), 1.0, np.eye(2), 4.0)
                        for labels in (correct, ~correct)))
    want = np.asarray(want)
    np.testing.assert_allclose(log_lik, want, atol=1e-6, rtol=1e-9)
    posterior = np.exp(log_lik - log_lik.max()) / np.exp(log_lik - log_lik.max()).sum()
    np.testing.assert_allclose(posterior, np.exp(want - want.max()) / np.exp(want - want.max()).sum(), atol=1e-6)


def _mixture_log_marginal(signals, weights) -> float:
    """log sum over every assignment of meanings of prod_t W[t, c_t] times each meaning's closed-form NIW
    marginal likelihood of its signals (``signals [T, d]``, ``weights [T, C]``): exact enumeration."""
    count, num = weights.shape[1], signals.shape[0]
    terms = []
    for assignment in np.ndindex(*(count,) * num):
        assignment = np.asarray(assignment)
        terms.append(np.log(weights[np.arange(num), assignment]).sum()
                     + sum(niw_log_marginal(signals[assignment == c], np.zeros(signals.shape[1]), 1.0,
                                            np.eye(signals.shape[1]), signals.shape[1] + 2.0) for c in range(count)))
    return float(np.logaddexp.reduce(terms))


def test_sampled_labels_estimate_the_mixture_marginal_likelihood():
    """``labels sampled`` (a particle filter over the signals' meanings): with many particles each hypothesis's
    log-likelihood is its exact mixture marginal likelihood, enumerated over all 2^T assignments (the frame's
    noisy labels W, the closed-form NIW marginals; float64); ``prior`` labels are not (their fractional counts
    stand in for the mixture)."""
    rng = np.random.default_rng(3)
    world = _line_world(4, [0, 3])
    signals = np.concatenate([rng.normal(size=(20, 2)), rng.normal(size=(20, 2)) + [2.5, 0.0]])
    data = check_signals(signals, np.repeat([1, 2], 20), 2, "oracle")
    steps, alpha = 7, 0.25
    base = dict(signals="oracle", likelihood="model", prior="fixed", shrink=0.0, learner_alpha=alpha,
                teacher_alpha=0.0, init_steps=0, confidence=1.0, planner="random", steps=steps)
    results = {}
    with jax.enable_x64(True):
        data = data._replace(signals=signals)
        for labels, particles in (("sampled", 4096), ("prior", 16)):
            config = SignalsConfig(labels=labels, label_particles=particles, **base)
            run = jax.jit(make_signals_run(world, data, config, dtype=jnp.float64))
            _, (states, actions, rows), info = run(jax.random.key_data(run_key(7, 0)))
            results[labels] = np.asarray(info["final_log_lik"])
    states, actions, rows = map(np.asarray, (states, actions, rows))
    want = []
    for h in range(2):
        correct = world.optimal[h, states, actions]
        weights = np.where(correct[:, None], [1 - alpha, alpha], [alpha, 1 - alpha])
        want.append(_mixture_log_marginal(signals[rows], weights))
    np.testing.assert_allclose(results["sampled"], want, atol=0.05)
    assert np.abs(results["prior"] - want).max() > 0.2  # the fractional counts are another number
