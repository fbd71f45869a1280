"""Empirical Bayes for the teacher: epsilon (perceptual noise) and eta (rationality) from a session.

The values that maximise the session's marginal likelihood ``log p(D | epsilon, eta)``,
found by gradient ascent (optax's Adam) on unconstrained parameters,
``logit(epsilon)`` and ``log(eta)``:

- ``exact_log_evidence``: the evidence summed over every task hypothesis, pure
  profile and meaning table (enumerable tasks: chain, grid, small object tasks),
  in JAX, so ``jax.grad`` and ``jax.hessian`` work. ``birl_jax.exact`` is its
  NumPy oracle at fixed values.
- ``fit``: the optimiser loop over any differentiable log evidence; returns the
  fitted parameters and the loss history (as dynamax's ``fit_sgd`` does).
- ``particle_fit``: the object task (too many tasks and tables to enumerate).
  The gradient by Fisher's identity, ``grad log p(D | theta) = E_posterior[grad
  log p(D | R, k, m, theta)]``: the particle learner replays the session at the
  current theta (one compiled program, theta an argument), posterior draws of
  (reward particle, profile, table) are taken from its final marginals, and
  Adam follows the gradient of their mean log-likelihood for ``refresh`` steps
  before the learner is rerun at the new theta (a stochastic EM / gradient loop).
- ``fit_session``: a logged session's fit with its approximate standard errors
  and 95 % intervals from the curvature, in the unconstrained space: the exact
  evidence's ``jax.hessian``, or a central finite difference of the particle
  estimate; the interval mapped back (so it is asymmetric where it should be:
  near 0 for epsilon, on a log scale for eta), the standard error by the delta
  method.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from birl_jax.configs import FitConfig
from birl_jax.exact import DEFAULT_MAX_JOINT, numpy_q_values
from birl_jax.feedback import NUM_PROFILES, action_model, profile_meaning_probs
from birl_jax.language import Vocabulary, all_meaning_tables
from birl_jax.likelihood import observation_log_likelihood
from birl_jax.mdp import DEFAULT_TIE_TOL
from birl_jax.validation import require_choice

__all__ = ["FIT_METHODS", "FIT_PARAMS", "FitConfig", "FitReport", "ParticleFit", "constrain", "exact_log_evidence", "fit",
           "fit_session", "particle_fit", "particle_log_evidence", "unconstrain"]

FIT_PARAMS = ("epsilon", "eta")
FIT_METHODS = ("exact", "particles")
STDERR_SPACE = ("the parameter's own: the delta method from the curvature in the unconstrained space "
                "(logit epsilon, log eta), where the interval is taken and mapped back")
_Z95 = 1.959963984540054  # the two-sided 95 % standard-normal quantile


def unconstrain(params: dict[str, float]) -> dict[str, jax.Array]:
    """``{"epsilon": e, "eta": h}`` -> ``{"epsilon": logit(e), "eta": log(h)}`` (the keys given)."""
    out = {}
    if "epsilon" in params:
        e = jnp.asarray(params["epsilon"], jnp.result_type(float))
        out["epsilon"] = jnp.log(e) - jnp.log1p(-e)
    if "eta" in params:
        out["eta"] = jnp.log(jnp.asarray(params["eta"], jnp.result_type(float)))
    return out


def constrain(raw: dict[str, jax.Array]) -> dict[str, jax.Array]:
    """The inverse of ``unconstrain``: ``sigmoid`` for epsilon, ``exp`` for eta."""
    out = {}
    if "epsilon" in raw:
        out["epsilon"] = jax.nn.sigmoid(raw["epsilon"])
    if "eta" in raw:
        out["eta"] = jnp.exp(raw["eta"])
    return out


def exact_log_evidence(task, vocabulary: Vocabulary, states, actions, utterances, *,
                       tie_tol: float = DEFAULT_TIE_TOL, max_joint: int = DEFAULT_MAX_JOINT) -> Callable:
    """``log p(D | epsilon, eta)`` of a session as a JAX function ``(epsilon, eta=None) -> []``.

    Uniform priors over the task's hypotheses, the 8 pure profiles and the
    ``F ** n_unknown`` meaning tables, as ``birl_jax.exact``:

        log p(D) = logsumexp_{h, k, m} sum_t log sum_f p(g_t | f, m, epsilon) p_k(f | x_t, a_t, R_h, eta)
                   - log(H * 8 * F ** n_unknown)

    ``eta=None`` is the hard model. The task is solved once here (its Q does
    not depend on epsilon or eta); the returned function is jittable and
    differentiable in both arguments. In float64 (``jax_enable_x64``) it matches
    ``birl_jax.exact`` to about 1e-9 relative.

    Raises:
      ValueError: if the hypotheses cannot be listed or the joint is over ``max_joint`` entries.
    """
    num_tables = vocabulary.num_meanings ** vocabulary.num_unknown
    size = task.num_hypotheses * NUM_PROFILES * num_tables
    if size > max_joint:
        raise ValueError(f"exact evidence: the joint has {task.num_hypotheses} hypotheses x 8 profiles x "
                         f"{vocabulary.num_meanings}^{vocabulary.num_unknown} meaning tables = {size:,} entries, "
                         f"over the limit of {max_joint:,}; use --method particles")
    states, actions, utterances = (jnp.asarray(np.asarray(x, np.int32).reshape(-1)) for x in
                                   (states, actions, utterances))
    dtype = jnp.result_type(float)
    q = jnp.asarray(numpy_q_values(task, task.all_hypotheses()), dtype)  # [H, S, A], solved in float64
    q_steps = jnp.swapaxes(q[:, states, :], 0, 1)  # [T, H, A]
    full = vocabulary.full_meanings(jnp.asarray(all_meaning_tables(vocabulary.num_unknown, vocabulary.num_meanings)))
    said = (full[:, None, :] == jnp.arange(vocabulary.num_meanings)[None, :, None]).astype(dtype)  # [M, F, U]
    said_share = said / jnp.sum(said, axis=2, keepdims=True)
    heard_share = jnp.moveaxis(said_share[:, :, utterances], -1, 0)  # [T, M, F]: the share of g_t among f's words
    log_prior = -math.log(size)

    def log_evidence(epsilon, eta=None):
        epsilon = jnp.asarray(epsilon, dtype)
        named, p_correct = action_model(q_steps, actions[:, None], eta, tie_tol)  # [T, H, A], [T, H]
        meanings = profile_meaning_probs(named.astype(dtype), p_correct.astype(dtype))  # [T, H, 8, F]
        emission = (1 - epsilon) * heard_share + epsilon / vocabulary.num_utterances  # [T, M, F]

        def add_step(total, step):
            meaning, heard = step
            return total + jnp.log(jnp.einsum("hkf,mf->hkm", meaning, heard)), None

        total, _ = jax.lax.scan(add_step, jnp.zeros(meanings.shape[1:3] + (num_tables,), dtype), (meanings, emission))
        return jax.scipy.special.logsumexp(total) + log_prior

    return jax.jit(log_evidence)


def fit(log_evidence: Callable[[dict], jax.Array], init: dict[str, float], *, steps: int = 200, lr: float = 0.05,
        tol: float = 1e-4, optimizer=None) -> tuple[dict[str, float], np.ndarray]:
    """Maximise ``log_evidence(params)`` by Adam on the unconstrained parameters (``unconstrain``).

    ``params`` is a dict with ``"epsilon"`` and/or ``"eta"`` (the ones ``init``
    holds). The learning rate decays along a cosine over ``steps``, so the
    last steps settle instead of circling the optimum; the loop stops early
    once the gradient's max-norm in the unconstrained space is below ``tol``.

    Returns:
      ``(fitted params, losses[iterations])``, the loss being ``-log_evidence``
      before each update.
    """
    import optax

    if optimizer is None:
        optimizer = optax.adam(optax.cosine_decay_schedule(lr, max(steps, 1)))

    @jax.jit
    def loss_and_grad(raw):
        return jax.value_and_grad(lambda r: -log_evidence(constrain(r)))(raw)

    @jax.jit
    def update(raw, state, grads):
        updates, state = optimizer.update(grads, state, raw)
        return optax.apply_updates(raw, updates), state

    raw = unconstrain(init)
    state = optimizer.init(raw)
    losses = []
    for _ in range(steps):
        loss, grads = loss_and_grad(raw)
        losses.append(float(loss))
        if max(float(jnp.max(jnp.abs(g))) for g in jax.tree.leaves(grads)) < tol:
            break
        raw, state = update(raw, state, grads)
    return {name: float(value) for name, value in constrain(raw).items()}, np.asarray(losses)


_PROGRAMS: dict = {}


def _particle_program(task, config):
    """``replay(theta, key, states, actions, utterances)``: the particle learner over a session at
    ``theta = {"epsilon": [], "eta": []}`` (``eta`` absent: the config's), compiled once per task and config.

    Returns the final posterior's pieces: slot weights ``[P]``, the slots' Q ``[P, S, A]``, the mean
    mixture ``[8]``, the tables ``[P_g, n_u]`` and their log weights, the collapsed scoring's per-slot terms
    and the profiles' log prior (``(CollapsedTerms, [8])``, or None under another scoring), the log
    evidence ``[]`` (the sum of the one-step predictives) and ``refused [T]`` (steps no particle could
    explain).
    """
    from birl_jax.learner import make_learner
    from birl_jax.replay import replay_scan

    cache_key = (repr(task.spec), config)
    if cache_key not in _PROGRAMS:

        @jax.jit
        def replay(theta, key, states, actions, utterances):
            learner = make_learner(task, dataclasses.replace(config, epsilon=theta["epsilon"],
                                                             eta=theta.get("eta", config.eta)))
            state, refused = replay_scan(learner, key, states, actions, utterances)
            collapsed = None if state.rewards.terms is None else (state.rewards.terms, state.profile_log_prior)
            return (learner.slot_weights(state), state.rewards.q_values, learner.mixture_mean(state),
                    state.tables.tables, state.tables.log_weights, collapsed, state.log_evidence, refused)

        if len(_PROGRAMS) >= 8:
            _PROGRAMS.pop(next(iter(_PROGRAMS)))
        _PROGRAMS[cache_key] = replay
    return _PROGRAMS[cache_key]


def _learner_config(session, config):
    from birl_jax.learner import LearnerConfig

    config = LearnerConfig() if config is None else config
    return dataclasses.replace(config, vocabulary=session.vocabulary, max_steps=max(session.num_steps, 1),
                               epsilon=float(session.epsilon), eta=session.eta)


def _session_arrays(session):
    return [jnp.asarray(np.asarray(a, np.int32)) for a in (session.states, session.actions, session.utterances)]


def _run_filter(session, config, theta: dict, seed: int):
    """The particle posterior at ``theta`` (floats); refuses a session no particle explains."""
    replay = _particle_program(session.task, config)
    theta = {name: jnp.asarray(value, jnp.float32) for name, value in theta.items()}
    out = replay(theta, jax.random.key(seed), *_session_arrays(session))
    refused = np.nonzero(np.asarray(out[-1])[: session.num_steps])[0]
    if refused.size or not np.isfinite(float(out[-2])):
        t = int(refused[0]) + 1 if refused.size else session.num_steps
        raise ValueError(f"particle fit: step {t} of the session has probability zero under every particle "
                         f"at {', '.join(f'{k} = {float(v):.4g}' for k, v in theta.items())}")
    return out[:-1]


def particle_log_evidence(session, theta: dict, *, config=None, seed: int = 0) -> float:
    """The particle learner's estimate of ``log p(D | theta)`` (the sum of its one-step predictives)."""
    return float(_run_filter(session, _learner_config(session, config), theta, seed)[-1])


def _posterior_draws(session, posterior, samples: int, seed: int):
    """``samples`` draws of (slot, profile, table) from the posterior, as the arrays the completed
    log-likelihood reads: Q at the session's states ``[T, n, A]``, one-hot profiles ``[n, 8]`` and tables
    ``[n, n_u]`` (a fixed ``n = samples``, so its gradient compiles once per fit).

    Under the collapsed scoring (the default) the draws are joint: a slot from its weight, then a profile
    from ``p(k | R, D)`` and each word's meaning from ``p(f | R, k, D)``, both read off the slot's collapsed
    terms (``learner.collapsed``). Otherwise from the product of the filters' marginals, which breaks
    their correlation: a profile and a reading of a word that explain the log only together (profile 3
    and ``ba`` = WRONG, against profile 2 and ``ba`` = NONE) are then drawn apart, and the completed
    likelihood explains the mismatched pairs by noise (measured on a 30-step taught log: the fit moved
    epsilon from 0.1 to 0.51 and the evidence down by 6.4 nats; docs/fit.md).
    """
    slot_weights, q_values, mixture, tables, table_log_weights, collapsed, _ = posterior
    rng = np.random.default_rng(seed)

    def draw(p):
        p = np.asarray(p, np.float64)
        return rng.choice(p.size, size=samples, p=p / p.sum())

    def categorical(log_p):  # one draw per row of log_p[n, K] (Gumbel-max)
        return np.argmax(log_p + rng.gumbel(size=log_p.shape), axis=-1)

    slots = draw(slot_weights)
    if collapsed is not None:
        terms, profile_log_prior = collapsed
        known = np.asarray(terms.known, np.float64)[:, slots].T  # [n, 8]
        words = np.moveaxis(np.asarray(terms.words, np.float64)[..., slots], -1, 0)  # [n, W, 8, F]
        log_p_profile = np.asarray(profile_log_prior, np.float64) + known + np.sum(
            np.logaddexp.reduce(words, axis=-1), axis=1)
        profiles = categorical(log_p_profile)
        chosen = categorical(words[np.arange(samples), :, profiles])  # [n, W]
        table_draws = jnp.asarray(chosen, jnp.int32)
    else:
        table_weights = np.exp(np.asarray(table_log_weights, np.float64) - np.max(table_log_weights))
        profiles = draw(mixture)
        table_draws = jnp.asarray(tables)[draw(table_weights)]
    states = _session_arrays(session)[0]
    return (jnp.swapaxes(jnp.asarray(q_values)[slots][:, states, :], 0, 1),
            jax.nn.one_hot(profiles, NUM_PROFILES), table_draws)


def _completed_log_likelihood(session, tie_tol: float) -> Callable:
    """``(theta, draws) -> mean_i log p(D | R_i, k_i, m_i, theta)`` over posterior draws (``_posterior_draws``);
    its gradient at the filter's theta is Fisher's estimate of the evidence's."""
    _, actions, utterances = _session_arrays(session)
    vocabulary = session.vocabulary

    def completed(theta, draws):
        q_steps, mixtures, chosen = draws

        def add_step(total, step):
            q, a, g = step
            return total + observation_log_likelihood(vocabulary, q, a, g, mixtures, chosen, theta["epsilon"],
                                                      theta.get("eta"), tie_tol), None

        total, _ = jax.lax.scan(add_step, jnp.zeros(mixtures.shape[0]), (q_steps, actions, utterances))
        return jnp.mean(total)

    return completed


class ParticleFit(NamedTuple):
    """``particle_fit``'s answer: the fitted theta, the loss before each update (the negative completed
    log-likelihood), the filter's log evidence at each rerun, and the number of filter runs."""

    params: dict[str, float]
    losses: np.ndarray
    log_evidences: np.ndarray
    filter_runs: int


def particle_fit(session, init: dict[str, float], *, fixed: dict | None = None, config=None, steps: int = 200,
                 lr: float = 0.05, refresh: int = 20, samples: int = 512, tol: float = 1e-3,
                 seed: int = 0) -> ParticleFit:
    """Maximise the particle estimate of ``log p(D | theta)`` by Fisher-identity gradients (see the module).

    Every ``refresh`` optimiser steps the learner replays the session at the
    current theta (seed ``seed``, the same each time, so the reruns differ
    only by theta) and ``samples`` posterior draws are taken; the loop stops
    after ``steps`` optimiser steps, or when a rerun moved every unconstrained
    parameter by less than ``tol``. ``fixed`` holds the values not fitted.
    """
    import optax

    fixed = {name: value for name, value in (fixed or {}).items() if value is not None}
    config = _learner_config(session, config)
    if "eta" in init and config.eta is None:
        config = dataclasses.replace(config, eta=float(init["eta"]))  # the soft model, its eta traced
    optimizer = optax.adam(optax.cosine_decay_schedule(lr, max(steps, 1)))
    raw = unconstrain(init)
    state = optimizer.init(raw)

    completed = _completed_log_likelihood(session, config.tie_tol)
    loss_and_grad = jax.jit(jax.value_and_grad(lambda r, draws: -completed({**fixed, **constrain(r)}, draws)))

    @jax.jit
    def update(raw, state, grads):
        updates, state = optimizer.update(grads, state, raw)
        return optax.apply_updates(raw, updates), state

    losses, evidences, done, runs = [], [], 0, 0
    while done < steps:
        theta = {**fixed, **{k: float(v) for k, v in constrain(raw).items()}}
        posterior = _run_filter(session, config, theta, seed)
        runs += 1
        evidences.append(float(posterior[-1]))
        draws = _posterior_draws(session, posterior, samples, seed + runs)
        before = raw
        for _ in range(min(refresh, steps - done)):
            loss, grads = loss_and_grad(raw, draws)
            losses.append(float(loss))
            raw, state = update(raw, state, grads)
            done += 1
        moved = max(float(jnp.max(jnp.abs(raw[k] - before[k]))) for k in raw)
        if moved < tol:
            break
    return ParticleFit({k: float(v) for k, v in constrain(raw).items()}, np.asarray(losses), np.asarray(evidences),
                       runs)


class FitReport(NamedTuple):
    """A session's fit: what ``birl-jax fit --json`` prints (``as_dict``)."""

    params: dict[str, float]  # the fitted ones
    epsilon: float
    eta: float | None  # None: the hard model
    log_evidence_start: float
    log_evidence: float
    stderr: dict[str, float | None]
    interval: dict[str, list[float] | None]
    iterations: int
    losses: np.ndarray
    method: str
    converged: bool = False  # stopped by its tolerance before the step limit (FitConfig.steps)

    @property
    def warnings(self) -> list[str]:
        """What says the fit failed or is suspect: a parameter or the evidence not finite (diverged), an
        evidence lower at the end than at the start, a fitted parameter at the edge of its range."""
        out = []
        values = [self.epsilon, self.log_evidence] + ([] if self.eta is None else [self.eta])
        if not all(map(math.isfinite, values)):
            return [f"the fit diverged (epsilon {self.epsilon:.3g}, eta {self.eta}, log evidence "
                    f"{self.log_evidence:.4g}): the step is too large, try a smaller --lr"]
        if self.log_evidence < self.log_evidence_start - 1e-9:
            out.append(f"the log evidence ended lower than it started ({self.log_evidence:.4f} < "
                       f"{self.log_evidence_start:.4f}): the step is too large, try a smaller --lr")
        if "epsilon" in self.params and not 1e-4 < self.epsilon < 1 - 1e-4:
            out.append(f"epsilon = {self.epsilon:.3g} is at the edge of (0, 1): the log may not inform it")
        if "eta" in self.params and self.eta is not None and not 1e-3 < self.eta < 1e3:
            out.append(f"eta = {self.eta:.3g} is at the edge of its range: the log may not inform it")
        return out

    def as_dict(self) -> dict:
        def finite(x):
            return None if x is None or not math.isfinite(x) else float(x)

        return {"epsilon": finite(self.epsilon), "eta": finite(self.eta),
                "log_evidence": finite(self.log_evidence), "log_evidence_start": finite(self.log_evidence_start),
                "stderr": {k: finite(v) for k, v in self.stderr.items()},
                "interval": {k: None if v is None or not all(map(math.isfinite, v)) else [float(x) for x in v]
                             for k, v in self.interval.items()},
                "iterations": self.iterations, "params": list(self.params), "method": self.method,
                "converged": self.converged, "stderr_space": STDERR_SPACE, "warnings": self.warnings}


def _intervals(raw: dict[str, jax.Array], hessian: np.ndarray):
    """Standard errors and 95 % intervals from the Hessian ``[n, n]`` of ``-log p`` at ``raw`` (unconstrained,
    the names sorted); None where the Hessian is not positive definite."""
    names = sorted(raw)
    stderr, interval = {}, {}
    hessian = np.asarray(hessian, np.float64)
    ok = bool(np.all(np.isfinite(hessian))) and bool(np.all(np.linalg.eigvalsh(hessian) > 0))
    covariance = np.linalg.inv(hessian) if ok else None
    for i, name in enumerate(names):
        if not ok:
            stderr[name], interval[name] = None, None
            continue
        spread, centre = math.sqrt(covariance[i, i]), float(raw[name])
        value, ends = float(constrain({name: centre})[name]), [centre - _Z95 * spread, centre + _Z95 * spread]
        slope = value * (1 - value) if name == "epsilon" else value  # d constrained / d unconstrained
        stderr[name] = spread * slope
        interval[name] = [float(constrain({name: end})[name]) for end in ends]
    return stderr, interval


def _finite_difference_hessian(function: Callable[[dict], float], raw: dict[str, float], step: float) -> np.ndarray:
    """The central finite-difference Hessian of ``function`` (of unconstrained params) at ``raw``."""
    names = sorted(raw)
    centre = function(raw)

    def at(offsets):
        return function({n: raw[n] + offsets.get(n, 0.0) for n in names})

    hessian = np.zeros((len(names), len(names)))
    for i, a in enumerate(names):
        hessian[i, i] = (at({a: step}) - 2 * centre + at({a: -step})) / step**2
        for j in range(i):
            b = names[j]
            mixed = (at({a: step, b: step}) - at({a: step, b: -step}) - at({a: -step, b: step})
                     + at({a: -step, b: -step})) / (4 * step**2)
            hessian[i, j] = hessian[j, i] = mixed
    return hessian


def _check_fit_request(params: tuple, method: str) -> None:
    bad = [p for p in params if p not in FIT_PARAMS]
    if bad or not params or len(set(params)) != len(params):
        raise ValueError(f"--params: a comma-separated subset of {', '.join(FIT_PARAMS)}, each at most once; "
                         f"got {','.join(params) or '(none)'}")
    require_choice("--method", method, FIT_METHODS)


def _exact_fit(session, init: dict, fixed: dict, settings: FitConfig, tie_tol: float):
    """``(fitted, losses, start, end, raw, hessian)`` of the exact evidence."""
    evidence = exact_log_evidence(session.task, session.vocabulary, session.states, session.actions,
                                  session.utterances, tie_tol=tie_tol)

    def log_evidence(p):
        merged = {**fixed, **p}
        return evidence(merged["epsilon"], merged["eta"])

    start_value = float(log_evidence(init))
    fitted, losses = fit(log_evidence, init, steps=settings.steps, lr=settings.lr, tol=settings.tolerance("exact"))
    raw = unconstrain(fitted)
    names = sorted(raw)
    hessian = jax.jit(jax.hessian(lambda v: -log_evidence(constrain(dict(zip(names, v))))))(
        jnp.stack([raw[n] for n in names]))
    return fitted, losses, start_value, float(log_evidence(fitted)), raw, hessian


def _particles_fit(session, init: dict, fixed: dict, settings: FitConfig, config, seed: int):
    """``(fitted, losses, start, end, raw, hessian)`` of the particle estimate."""
    config = _learner_config(session, config)
    if "eta" in init and config.eta is None:
        config = dataclasses.replace(config, eta=float(init["eta"]))
    result = particle_fit(session, init, fixed={k: v for k, v in fixed.items() if k not in init}, config=config,
                          steps=settings.steps, lr=settings.lr, refresh=settings.refresh, samples=settings.samples,
                          tol=settings.tolerance("particles"), seed=seed)
    raw = {k: float(v) for k, v in unconstrain(result.params).items()}

    def negative(r):
        theta = {**{k: v for k, v in fixed.items() if v is not None}, **{k: float(v) for k, v in
                                                                         constrain(r).items()}}
        return -float(_run_filter(session, config, theta, seed)[-1])

    end_value = -negative(raw)
    hessian = _finite_difference_hessian(negative, raw, settings.fd_step)
    return result.params, result.losses, float(result.log_evidences[0]), end_value, raw, hessian


def fit_session(session, *, params: Sequence[str] = ("epsilon",), method: str = "exact",
                settings: FitConfig | None = None, config=None, seed: int = 0, tie_tol: float = DEFAULT_TIE_TOL,
                **fields) -> FitReport:
    """Fit ``params`` (of ``FIT_PARAMS``) of a logged session by maximising its log evidence.

    ``method``: ``"exact"`` (``exact_log_evidence``, the Hessian by ``jax.hessian``)
    or ``"particles"`` (``particle_fit`` with the learner ``config``; the Hessian
    by central differences of step ``settings.fd_step`` in the unconstrained space, the
    learner rerun with the same seed at each point). ``settings``: a ``FitConfig``
    (``fields`` override its fields: ``fit_session(s, steps=50)``). The header's epsilon
    (clipped into [0.001, 0.999]) starts the fit; eta starts at the header's,
    else ``settings.init_eta``. A parameter not fitted stays at the header's value (eta
    None: the hard model). Every argument is checked before any work.
    """
    params = tuple(params)
    _check_fit_request(params, method)
    settings = dataclasses.replace(settings or FitConfig(), **fields)
    fixed = {"epsilon": float(session.epsilon), "eta": session.eta}
    start = {"epsilon": min(max(float(session.epsilon), 1e-3), 1 - 1e-3),
             "eta": float(session.eta) if session.eta is not None else float(settings.init_eta)}
    init = {name: start[name] for name in params}
    if method == "exact":
        fitted, losses, start_value, end_value, raw, hessian = _exact_fit(session, init, fixed, settings, tie_tol)
    else:
        fitted, losses, start_value, end_value, raw, hessian = _particles_fit(session, init, fixed, settings,
                                                                              config, seed)
    stderr, interval = _intervals(raw, np.asarray(hessian))
    merged = {**fixed, **fitted}
    return FitReport(params=fitted, epsilon=float(merged["epsilon"]),
                     eta=None if merged["eta"] is None else float(merged["eta"]),
                     log_evidence_start=start_value, log_evidence=end_value, stderr=stderr, interval=interval,
                     iterations=int(losses.size), losses=losses, method=method,
                     converged=bool(losses.size < settings.steps))
