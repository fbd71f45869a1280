"""A teaching session with unlabelled signals: the task and one decoder per task hypothesis, learned at once.

Each step (one run; runs are vmapped and sharded by ``birl_jax.runner``):

1. The robot acts where it stands: before ``init_steps`` signals, at random; once a hypothesis is identified,
   greedily toward its goal; otherwise by ``planner`` (``planners``: ``random``, ``greedy``, ``epsilon-greedy``
   with ``planner_epsilon``, ``task-uncertainty``, ``signal-uncertainty`` with ``planner_samples`` signals,
   ``signal-and-goal`` with ``planner_goal_weight``).
2. The teacher means something about that action under its target task (``frames``; error rate
   ``teacher_alpha``) and sends a recorded signal of that meaning, drawn without replacement: each
   meaning's recordings in a random order, per run; once a meaning's recordings are all used they are
   reused in the same order (``draws`` counts them; the thesis's dispatcher refills an empty class too).
3. Under each hypothesis ``h`` the signal's meaning probabilities ``W[h] = p(c | h, s, a)`` (the learner's
   ``learner_alpha``) and ``h``'s decoder (``decoder``) give the signal's likelihood, added to ``h``'s
   log-likelihood (the thesis's "filter"), by ``likelihood``:
     - ``model``:    ``log sum_c W[h, c] t_hc(x)`` (the Student-t predictive densities);
     - ``simple``:   ``log sum_c W[h, c] p_h(c | x)`` (the decoder's class posterior; the untempered
       "simple matching");
     - ``matching``: ``log sum_c W[h, c] sum_c' P_h(c | c') p_h(c' | x)``, the decoder's output tempered by its
       confusion matrix ``P_h(true c | predicted c')`` (``simple_vs_matching``). The thesis estimates the
       confusion by 10-fold cross-validation at every step; here it is accumulated prequentially: each
       signal's prediction, made before the signal joins the decoder, is added to ``h``'s confusion counts
       with the labels ``W[h]`` (out-of-sample like cross-validation, one rank-one update per step;
       pseudo-counts ``1 / C`` per cell). ``tempering``: ``thesis`` normalises the counts per column, so
       ``P_h(c | c')`` carries the labels' base rates: under egreedy the robot walks toward the most probable
       goal, whose labels are then mostly "correct", and a decoder that predicts "correct" everywhere makes
       that hypothesis gain on its own (measured on ``s4.npz``: first task right 19/20, then 18 wrong tasks per
       run); ``balanced`` (the default) normalises per row first, ``P(predicted | true)``, then per column:
       the same rule with every meaning equally frequent.
   With ``power_prior`` (feedback frame, EEG) ``log(mean power of the signals labelled incorrect / labelled
   correct)`` under ``h``'s labels is added to its score, recomputed from the statistics at every step (the
   ``bci`` chapter's prior: error potentials are larger; the thesis weighs the powers by the decoder's
   tempered predictions instead).
   Then the signal joins every decoder with weights ``W`` (``labels = "prior"``, the thesis's), with its
   meaning's posterior ``W[h, c] t_hc(x) / sum`` (``"posterior"``: sharper decoders, faster targets, but a
   decoder that learns from its own predictions confirms its mistakes: more wrong tasks on EEG), or as one
   sampled meaning per label particle (``"sampled"``: ``label_particles`` decoders per hypothesis, a
   Rao-Blackwellised particle filter over the signals' meanings; the likelihood is then the particles'
   weighted mixture, each particle weighed by its own, resampled every step, and the meaning drawn from
   ``W[h, c] t_hpc(x)``). One rank-one step of the stacked statistics ``[H, P, C]``. Fractional labels
   (``prior``) count a signal as ``W[h, c]`` of each meaning's data: where a hypothesis has two right
   moves (guidance, a goal off the robot's axis) every signal then widens two meanings' decoders, so a
   wrong hypothesis with one right move there explains the same signals better; sampled meanings are the
   mixture's evidence (``tests/signals/test_decoder.py``: the exact enumeration).
4. Confidence: ``p_h`` by ``confidence_rule``: ``normalized`` (the softmax of the scores) or ``pairwise``
   (``min_h' sigmoid(score_h - score_h')``, the UAI paper's). A hypothesis is identified when its
   ``p_h > confidence``. When the robot stands on the identified goal, the task is counted right or
   wrong, its labels are given to every hypothesis (their statistics, confusions and label agreement
   become its own), the log-likelihoods are reset, and the teacher picks a new target (uniformly among
   the others).

The calibration baseline (``calibration = N``): the first ``N`` steps collect ``N`` labelled signals, 80 %
of them "correct" (``calibration_correct``; guidance: the meanings in turn); a decoder fitted on them
(the same for every hypothesis) is then fixed for the rest of the session, whose likelihoods use it.

Axes: H hypotheses, C meanings, d signal dimensions, T steps.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from birl_jax.configs import CONFIDENCE_RULES, LABELS, LIKELIHOODS, TEMPERINGS, SignalsConfig
from birl_jax.families import SIGNALS
from birl_jax.mdp import q_iteration
from birl_jax.signals import decoder, planners
from birl_jax.signals.datasets import SignalSet
from birl_jax.signals.frames import meaning_probs, num_meanings
from birl_jax.signals.worlds import GAMMA, World

__all__ = ["CONFIDENCE_RULES", "LABELS", "LIKELIHOODS", "TEMPERINGS", "SIGNAL_METRICS",
           "Likelihood", "Planner", "SessionState", "SignalsConfig", "SignalsLearner", "confidence_probs",
           "init_session", "learn_given", "make_likelihood", "make_planner", "make_signals_learner",
           "make_signals_replay", "make_signals_run", "session_bytes"]

SIGNAL_METRICS = SIGNALS.metric_names  # what a run records per step ([steps + 1]; index 0 before any signal)


class SessionState(NamedTuple):
    """One run's session, carried through the steps."""

    state: jax.Array  # [] int32 the robot's state
    target: jax.Array  # [] int32 the teacher's task
    stats: decoder.Stats  # [H, P, C] (P label particles; calibration: [1, 1, C], fixed)
    pooled: decoder.Stats  # [] every signal, unlabelled (the pooled prior's)
    confusion: jax.Array  # [H, C, C] (true, predicted) soft counts (calibration: [1, C, C])
    particle_log_weights: jax.Array  # [H, P] normalised (logsumexp 0; 0 with one particle)
    log_lik: jax.Array  # [H]
    agreement: jax.Array  # [H] summed weight of each past signal's true meaning
    draws: jax.Array  # [C] int32 signals of each meaning sent so far
    history: jax.Array  # [T, d] the signals received
    meanings: jax.Array  # [T] int32 their true meanings (-1: not yet)
    tasks_right: jax.Array  # [] int32
    tasks_wrong: jax.Array  # [] int32


def confidence_probs(scores: jax.Array, rule: str) -> jax.Array:
    """``p_h`` ``[H]`` of the scores ``[H]``: their softmax, or ``sigmoid(score_h - max_{h' != h} score_h')``."""
    if rule == "normalized":
        return jax.nn.softmax(scores)
    top2 = jax.lax.top_k(scores, 2)[0]
    rival = jnp.where(scores >= top2[0], top2[1], top2[0])
    return jax.nn.sigmoid(scores - rival)


def _random_order(key, valid: jax.Array) -> jax.Array:
    """Indices along the last axis of ``valid [..., n]`` (bool), the valid ones first in a random order."""
    return jnp.argsort(jnp.where(valid, jax.random.uniform(key, valid.shape), 2.0), axis=-1)


def _argmax_random(key, values: jax.Array) -> jax.Array:
    """An index of the largest value, uniform among ties."""
    best = values >= values.max()
    return jax.random.choice(key, values.shape[0], p=best / best.sum()).astype(jnp.int32)


def _uniform_among(key, allowed: jax.Array) -> jax.Array:
    """A uniform index among ``allowed [A]`` (bool; all if none is)."""
    allowed = jnp.where(allowed.any(), allowed, True)
    return jax.random.choice(key, allowed.shape[0], p=allowed / allowed.sum())


def _tempering(confusion: jax.Array, kind: str) -> jax.Array:
    """``P_h(true c | predicted c')`` ``[H, C, C]`` from the (true, predicted) counts: ``thesis`` normalises each
    column (the label base rates included), ``balanced`` first each row (``P(predicted | true)``), as if every
    meaning were equally frequent."""
    if kind == "balanced":
        confusion = confusion / confusion.sum(axis=-1, keepdims=True)
    return confusion / confusion.sum(axis=-2, keepdims=True)


def _power_term(stats: decoder.Stats) -> jax.Array:
    """``log(mean power labelled incorrect / labelled correct)`` ``[...]`` of statistics ``[..., C]`` (0 without
    data)."""
    power = (jnp.trace(stats.scatter, axis1=-2, axis2=-1) + stats.count * jnp.sum(stats.mean**2, axis=-1))
    mean = power / jnp.maximum(stats.count, 1e-12)  # [..., C]
    ok = (stats.count > 0).all(axis=-1) & (mean > 0).all(axis=-1)
    return jnp.where(ok, jnp.log(jnp.where(ok, mean[..., 1] / mean[..., 0], 1.0)), 0.0)


def _particle_mean(log_weights: jax.Array, values: jax.Array) -> jax.Array:
    """``values [H, P, ...]`` averaged over the label particles with ``log_weights [H, P]`` -> ``[H, ...]``."""
    weights = jnp.exp(log_weights).reshape(log_weights.shape + (1,) * (values.ndim - 2)).astype(values.dtype)
    return (weights * values).sum(axis=1)


def _calibration_meanings(config: SignalsConfig, count: int) -> np.ndarray:
    """The meanings of the calibration signals: ``round(share N)`` correct then incorrect (guidance: in turn)."""
    if config.frame == "feedback":
        correct = int(round(config.calibration_correct * count))
        return np.asarray([0] * correct + [1] * (count - correct), np.int32)
    return np.arange(count, dtype=np.int32) % num_meanings(config.frame)


class Likelihood(NamedTuple):
    """A signal's likelihood under each hypothesis, by ``config.likelihood`` (chosen once: ``make_likelihood``).

    ``increment(weights [H, C], log_t [H|1, C], class_post [H|1, C], confusion [H|1, C, C]) -> [H]``: the
    log-likelihood from the signal's meaning probabilities, the decoders' log densities and class posteriors;
    ``meanings(class_post [H|1, C, N], confusion) -> [H|1, C, N]``: the decoders' meaning probabilities of
    ``N`` signals as the likelihood reads them (tempered by the confusion for ``matching``).
    """

    increment: Callable
    meanings: Callable


def make_likelihood(config: SignalsConfig) -> Likelihood:
    """The ``Likelihood`` of ``config.likelihood`` (``model``, ``simple`` or ``matching``) and its tempering."""
    def model(weights, log_t, class_post, confusion):
        return jax.nn.logsumexp(jnp.log(weights) + log_t, axis=-1)

    def simple(weights, log_t, class_post, confusion):
        return jnp.log(jnp.sum(weights * class_post, axis=-1) + 1e-300)

    def matching(weights, log_t, class_post, confusion):
        corrected = jnp.einsum("hij,hj->hi", _tempering(confusion, config.tempering), class_post)
        return jnp.log(jnp.sum(weights * corrected, axis=-1) + 1e-300)

    def tempered(class_post, confusion):
        return jnp.einsum("hij,hjn->hin", _tempering(confusion, config.tempering), class_post)

    untempered = lambda class_post, confusion: class_post
    return {"model": Likelihood(model, untempered), "simple": Likelihood(simple, untempered),
            "matching": Likelihood(matching, tempered)}[config.likelihood]


def _absorb(state: SessionState, signal, labels, weights, class_post) -> SessionState:
    """The signal joins every decoder particle with its label weights ``labels [H, P, C]``, each hypothesis's
    confusion counts with ``weights [H, C]`` against its prediction ``class_post [H, C]`` (made before), and the
    pooled statistics."""
    return state._replace(confusion=state.confusion + weights[:, :, None] * class_post[:, None, :],
                          stats=decoder.absorb(state.stats, signal, labels),
                          pooled=decoder.absorb(state.pooled, signal, jnp.ones((), signal.dtype)))


class Labelling(NamedTuple):
    """How the decoders learn a signal, by ``config.labels`` (chosen once: ``make_labelling``).

    ``label(key, weights [H, C], log_t [H, P, C], log_weights [H, P], active) -> (labels [H, P, C], ancestors
    [H, P] | None, log_weights [H, P])``: each particle's label weights of the signal from the frame's ``weights``
    and its decoder's log densities ``log_t``; ``log_weights`` the particles' normalised log weights after the
    signal (``sampled``: the particles resampled from them, ``ancestors`` their indices, then equal weights).
    ``particles``: P.
    """

    label: Callable
    particles: int


def make_labelling(config: SignalsConfig) -> Labelling:
    """The ``Labelling`` of ``config.labels``: ``prior`` (the frame's probabilities, the thesis's), ``posterior``
    (``W[h, c] t_hc(x)`` normalised) or ``sampled`` (a Rao-Blackwellised particle filter over the signals'
    meanings: ``label_particles`` decoders per hypothesis, each trained on one sampled assignment; with a
    calibration, whose fixed decoder learns nothing, one particle)."""
    def prior(key, weights, log_t, log_weights, active):
        return jnp.broadcast_to(weights[:, None, :], weights.shape[:1] + log_t.shape[1:]), None, log_weights

    def posterior(key, weights, log_t, log_weights, active):
        responsibility = jax.nn.softmax(jnp.log(weights)[:, None, :] + log_t, axis=-1)
        return jnp.where(active, responsibility, weights[:, None, :]), None, log_weights

    def sampled(key, weights, log_t, log_weights, active):
        k_resample, k_assign = jax.random.split(key)
        ancestors = _systematic_resample(k_resample, log_weights)
        joint = jnp.log(weights)[:, None, :] + jnp.take_along_axis(log_t, ancestors[..., None], axis=1)
        meanings = jax.random.categorical(k_assign, joint)  # [H, P]
        equal = jnp.full_like(log_weights, -np.log(log_weights.shape[1]))
        return jax.nn.one_hot(meanings, weights.shape[-1], dtype=log_t.dtype), ancestors, equal

    if config.labels == "sampled" and not config.calibration:
        return Labelling(sampled, config.label_particles)
    return Labelling({"prior": prior, "posterior": posterior, "sampled": prior}[config.labels], 1)


def _systematic_resample(key, log_weights: jax.Array) -> jax.Array:
    """Systematic resampling of each row of ``log_weights [H, P]``: ancestor indices ``[H, P]`` int32."""
    num_rows, count = log_weights.shape
    cdf = jnp.cumsum(jax.nn.softmax(log_weights, axis=-1), axis=-1)
    points = (jax.random.uniform(key, (num_rows, 1), cdf.dtype) + jnp.arange(count, dtype=cdf.dtype)) / count
    return jnp.minimum(jax.vmap(jnp.searchsorted)(cdf, points), count - 1).astype(jnp.int32)


def _over_particles(fn: Callable, *args, mapped: tuple[bool, ...]):
    """``fn`` over the particle axis (1) of the ``mapped`` arguments, its outputs with that axis at 1; with one
    particle ``fn`` of the arguments without it (no batching: the same arithmetic as before particles)."""
    first = next(arg for arg, m in zip(args, mapped, strict=True) if m)
    if first.shape[1] == 1:
        return jnp.expand_dims(fn(*(arg[:, 0] if m else arg for arg, m in zip(args, mapped, strict=True))), 1)
    return jax.vmap(fn, in_axes=tuple(1 if m else None for m in mapped), out_axes=1)(*args)


def _take_particles(stats: decoder.Stats, ancestors: jax.Array) -> decoder.Stats:
    """The statistics ``[H, P, ...]`` of the particles ``ancestors [H, P]``."""
    return jax.tree.map(lambda x: jnp.take_along_axis(x, ancestors.reshape(ancestors.shape + (1,) * (x.ndim - 2)),
                                                      axis=1), stats)


def _task_done(state: SessionState, best, new_target, *, propagate_decoders: bool) -> SessionState:
    """After an identified target is reached: ``best``'s labels for every hypothesis (its statistics and
    confusion, unless the decoder is a fixed calibration one), the log-likelihoods reset, a new target."""
    done = state._replace(target=new_target, log_lik=jnp.zeros_like(state.log_lik),
                          agreement=jnp.broadcast_to(state.agreement[best], state.agreement.shape))
    if propagate_decoders:
        same = lambda x: jnp.broadcast_to(x[best], x.shape)  # noqa: E731
        done = done._replace(stats=decoder.propagate(state.stats, best), confusion=same(state.confusion),
                             particle_log_weights=same(state.particle_log_weights))
    return done


def _decoder_accuracy(config: SignalsConfig, state: SessionState, best, filled) -> jax.Array:
    """The accuracy of hypothesis ``best``'s decoder (its heaviest particle) on the ``filled`` signals received,
    against their meanings."""
    row = jnp.minimum(best, state.stats.count.shape[0] - 1)
    particle = jnp.argmax(state.particle_log_weights[row])
    stats = jax.tree.map(lambda x: x[row, particle], state.stats)
    prior = decoder.prior_of(config.prior, state.pooled, state.history.shape[1], state.history.dtype)
    log_t = decoder.log_predictive(stats, prior, state.history[None], config.shrink)  # [C, T]
    right = (log_t.argmax(axis=0) == state.meanings) & (jnp.arange(state.history.shape[0]) < filled)
    return right.sum() / jnp.maximum(filled, 1)


def _calibrate(config: SignalsConfig, signals, class_table, class_counts, order, decoders):
    """The calibration baseline's decoder: ``config.calibration`` signals with their true meanings (in the
    dispatcher's order) absorbed one by one into ``decoders = (stats [1, 1, C], pooled, confusion [1, C, C])``;
    returns them and the signals drawn of each meaning ``[C]``."""
    count = class_table.shape[0]
    meanings = jnp.asarray(_calibration_meanings(config, config.calibration))
    rows = []
    for meaning in range(count):  # the draws of each meaning, in the dispatcher's order
        picks = jnp.cumsum(meanings == meaning) - 1
        rows.append(class_table[meaning, order[meaning, picks % class_counts[meaning]]])
    rows = jnp.stack(rows)[meanings, jnp.arange(config.calibration)]

    def absorb_labelled(carry, meaning_and_row):
        stats, pooled, confusion = carry
        meaning, row = meaning_and_row
        x = signals[row]
        weights = jax.nn.one_hot(meaning, count, dtype=x.dtype)[None]  # [1, C]
        prior = decoder.prior_of(config.prior, pooled, x.shape[0], x.dtype)
        log_t = decoder.log_predictive(stats, prior, x[None, None, None], config.shrink)[:, 0, :, 0]  # [1, C]
        predicted = jax.nn.softmax(log_t, -1)
        confusion = confusion + weights[:, :, None] * predicted[:, None, :]
        return (decoder.absorb(stats, x, weights[:, None]), decoder.absorb(pooled, x, jnp.ones((), x.dtype)),
                confusion), None

    decoders, _ = jax.lax.scan(absorb_labelled, decoders, (meanings, rows))
    return decoders, jnp.bincount(meanings, length=count).astype(jnp.int32)


class Planner(NamedTuple):
    """Where the robot goes while no hypothesis is identified, by ``config.planner`` (chosen once:
    ``make_planner``).

    A bonus planner has ``values(tables, state, scores [H], t, key) -> Q [S, A]``, the values of its bonus; the
    others have ``explore(key) -> bool []``, whether to take a random action rather than a greedy one. The
    other field is None.
    """

    values: Callable | None
    explore: Callable | None


def make_planner(config: SignalsConfig, likelihood: Likelihood) -> Planner:
    """The ``Planner`` of ``config.planner`` (its bonus read through ``likelihood``'s meaning probabilities)."""
    explore = {"random": lambda key: True, "greedy": lambda key: False,
               "epsilon-greedy": lambda key: jax.random.uniform(key) < config.planner_epsilon}
    if config.planner in explore:
        return Planner(None, explore[config.planner])
    bonus = _task_bonus if config.planner == "task-uncertainty" else \
        functools.partial(_signal_bonus, config, likelihood)
    if config.planner == "signal-and-goal":
        bonus = functools.partial(_near_goals, config.planner_goal_weight, bonus)

    def values(tables, state, scores, t, key):
        probs = jax.nn.softmax(scores)
        return q_iteration(bonus(tables, state, probs, t, key).reshape(tables.next_state.shape), tables.next_state,
                           GAMMA)

    return Planner(values, None)


def _task_bonus(tables, state, probs, t, key) -> jax.Array:
    """``task-uncertainty``'s bonus ``[S * A]``: the task entropy an action's meaning would remove."""
    return planners.task_uncertainty(tables.plan, probs)


def _signal_bonus(config: SignalsConfig, likelihood: Likelihood, tables, state, probs, t, key) -> jax.Array:
    """``signal-uncertainty``'s bonus ``[S * A]`` over ``planner_samples`` of the ``t`` signals received so far,
    drawn without replacement (all of them while ``t`` is at most that)."""
    steps = state.history.shape[0]
    order = _random_order(key, jnp.arange(steps) < t)
    picks = order[:min(config.planner_samples, steps)]
    predicted = _predicted_meanings(config, likelihood, state, state.history[picks])
    predicted = jnp.broadcast_to(predicted, (predicted.shape[0], probs.shape[0], predicted.shape[2]))
    return planners.signal_uncertainty(tables.plan, probs, predicted, (picks < t).astype(probs.dtype))


def _near_goals(weight: float, bonus: Callable, tables, state, probs, t, key) -> jax.Array:
    """``signal-and-goal``'s bonus: ``bonus``'s, weighed up near the probable goals (``1 + weight near / max``)."""
    near = planners.goal_proximity(tables.plan, probs)
    shaped = bonus(tables, state, probs, t, key).reshape(near.shape[0], -1)
    return shaped * (1.0 + weight * near / jnp.maximum(near.max(), 1e-30))[:, None]


def _choose_action(planner: Planner, keys, optimal_here, follow, confident, active, q_here):
    """The robot's action ``[]``: greedy toward ``follow`` when identified, else by the ``planner`` (random
    before ``init_steps``); ``keys``: (greedy, random, explore); ``q_here [A]`` a bonus planner's values."""
    k_greedy, k_random, k_explore = keys
    greedy = _uniform_among(k_greedy, optimal_here[follow])
    random_action = jax.random.randint(k_random, (), 0, optimal_here.shape[1], jnp.int32)
    if planner.values is not None:
        planned = planners.best_action(k_explore, q_here)
        return jnp.where(confident, greedy, jnp.where(active, planned, random_action)).astype(jnp.int32)
    explore = (planner.explore(k_explore) | ~active) & ~confident
    return jnp.where(explore, random_action, greedy).astype(jnp.int32)


def _predicted_meanings(config: SignalsConfig, likelihood: Likelihood, state: SessionState, samples) -> jax.Array:
    """Each decoder's meaning probabilities ``[N, H, C]`` of ``samples [N, d]``, as the likelihood reads them
    (averaged over its particles)."""
    dim, dtype = samples.shape[1], samples.dtype
    prior = decoder.prior_of(config.prior, state.pooled, dim, dtype)
    log_t = decoder.log_predictive(state.stats, prior, samples[None, None, None], config.shrink)  # [H|1, P, C, N]
    class_post = _over_particles(likelihood.meanings, jax.nn.softmax(log_t, axis=-2), state.confusion,
                                 mapped=(True, False))
    return jnp.moveaxis(_particle_mean(state.particle_log_weights, class_post), -1, 0)


class _Tables(NamedTuple):
    """A session's constant arrays."""

    next_state: jax.Array  # [S, A] int32
    optimal: jax.Array  # [H, S, A] bool
    goals: jax.Array  # [H] int32
    signals: jax.Array  # [n, d] the signal set
    class_table: jax.Array  # [C, n_max] int32 each meaning's rows (padded)
    class_counts: jax.Array  # [C] int32
    plan: planners.PlanTables | None  # the bonus planners' tables (None for the others)


def _score(config: SignalsConfig, state: SessionState, active) -> jax.Array:
    """The hypotheses' scores ``[H]``: log-likelihoods, plus the power prior where asked."""
    if config.power_prior:
        power = _particle_mean(state.particle_log_weights, _power_term(state.stats))
        return state.log_lik + jnp.where(active, power, 0.0)
    return state.log_lik


def _init(tables: _Tables, config: SignalsConfig, key) -> tuple[SessionState, jax.Array]:
    """The session before any step, and each meaning's dispatch order ``[C, n_max]``."""
    num_hyp, num_states = tables.optimal.shape[:2]
    count, dim, dtype = tables.class_table.shape[0], tables.signals.shape[1], tables.signals.dtype
    steps = config.steps - config.calibration
    k_order, k_state, k_target, _ = jax.random.split(key, 4)  # 4: the streams of results/signals
    valid = jnp.arange(tables.class_table.shape[1])[None, :] < tables.class_counts[:, None]
    order = _random_order(k_order, valid)
    leading = 1 if config.calibration else num_hyp
    particles = make_labelling(config).particles
    stats = decoder.empty_stats((leading, particles, count), dim, dtype)
    pooled = decoder.empty_stats((), dim, dtype)
    confusion = jnp.full((leading, count, count), 1.0 / count, dtype)
    draws = jnp.zeros(count, jnp.int32)
    if config.calibration:
        (stats, pooled, confusion), draws = _calibrate(config, tables.signals, tables.class_table,
                                                       tables.class_counts, order, (stats, pooled, confusion))
    state = SessionState(
        state=jax.random.randint(k_state, (), 0, num_states, jnp.int32),
        target=jax.random.randint(k_target, (), 0, num_hyp, jnp.int32),
        stats=stats, pooled=pooled, confusion=confusion,
        particle_log_weights=jnp.full((leading, particles), -np.log(particles), dtype),
        log_lik=jnp.zeros(num_hyp, dtype), agreement=jnp.zeros(num_hyp, dtype), draws=draws,
        history=jnp.zeros((steps, dim), dtype), meanings=jnp.full(steps, -1, jnp.int32),
        tasks_right=jnp.zeros((), jnp.int32), tasks_wrong=jnp.zeros((), jnp.int32))
    return state, order


class SignalsLearner(NamedTuple):
    """The signals learner of one configuration, its likelihood and planner chosen once and bound into ``step``,
    ``act`` and ``learn`` (``make_signals_learner``).

    ``step(carry, t) -> (carry, (metrics, (state, action, signal row), info))``: one interaction step, the
    robot's action (``act``), the teacher's signal (``dispatch``) and the learner's update (``learn``),
    ``carry = (SessionState, dispatch order [C, n_max], run key)``; ``act(state, t, keys) -> (action, (scores
    [H], probs [H], follow, confident))``: step 1 alone; ``learn(state, s, action, x [d], meaning, t, active, keys) ->
    (state, metrics, info)``: steps 3 and 4 alone, for a signal given (a replayed log's, a person's).
    """

    tables: _Tables
    step: Callable
    learn: Callable
    act: Callable


def make_signals_learner(world: World, data: SignalSet, config: SignalsConfig, dtype=jnp.float32) -> SignalsLearner:
    """The signals learner of ``config`` on ``world`` with the teacher's recordings ``data``."""
    tables = _tables(world, data, config, dtype)
    likelihood = make_likelihood(config)
    planner = make_planner(config, likelihood)
    learn = functools.partial(_learn, tables, config, likelihood, make_labelling(config))
    return SignalsLearner(tables, functools.partial(_step, tables, config, planner, learn), learn,
                          functools.partial(_act, tables, config, planner))


def init_session(learner: SignalsLearner, config: SignalsConfig, run_key) -> tuple[SessionState, jax.Array]:
    """A run's session before any step, and its dispatch order ``[C, n_max]``, from the run's key."""
    return _init(learner.tables, config, jax.random.fold_in(run_key, 2**31 - 1))


def learn_given(learner: SignalsLearner, config: SignalsConfig, run_key, state: SessionState, t, s, action, x,
                meaning) -> tuple[SessionState, dict, dict]:
    """Step ``t`` of a session whose move (``action`` in ``s``) and signal ``x [d]`` are given (a log's, a
    person's), with the keys the run's step ``t`` uses; ``meaning`` the signal's true meaning, -1 where nobody
    knows it (then the metrics that compare with it, ``labels_right`` and ``decoder_accuracy``, mean nothing).
    Returns ``learn``'s ``(state, metrics, info)``."""
    keys = jax.random.split(jax.random.fold_in(run_key, t), 7)
    return learner.learn(state._replace(state=s), s, action, x, meaning, t, t >= config.init_steps,
                         (keys[5], keys[6]))


def _dispatch(tables: _Tables, config: SignalsConfig, state: SessionState, order, s, action, key):
    """Step 2, the teacher: its meaning of ``action`` in ``s`` under its target (``teacher_alpha``), and a recorded
    signal of that meaning, the dispatcher's next of it: ``(meaning, row of the signal set, draws [C])``."""
    count = tables.class_table.shape[0]
    intended = meaning_probs(config.frame, tables.optimal[state.target, s][None], action, config.teacher_alpha)[0]
    meaning = jax.random.choice(key, count, p=intended).astype(jnp.int32)
    position = order[meaning, state.draws[meaning] % tables.class_counts[meaning]]
    return meaning, tables.class_table[meaning, position], state.draws.at[meaning].add(1)


def _act(tables: _Tables, config: SignalsConfig, planner: Planner, state: SessionState, t, keys):
    """Step 1, the robot: its action ``[]`` in ``state.state`` before signal ``t``, and the beliefs it acted on
    ``(scores [H], probs [H], follow [], confident [])``; ``keys``: the step's first four (tie, greedy, random, explore)."""
    k_tie, k_greedy, k_random, k_explore = keys
    active = (config.calibration > 0) | (t >= config.init_steps)
    scores = _score(config, state, active)
    probs = confidence_probs(scores, config.confidence_rule)
    follow = _argmax_random(k_tie, scores)
    confident = probs[follow] > config.confidence
    s = state.state
    q_here = None
    if planner.values is not None:
        q_here = planner.values(tables, state, scores, t, jax.random.fold_in(k_explore, 1))[s]
    action = _choose_action(planner, (k_greedy, k_random, k_explore), tables.optimal[:, s, :], follow, confident,
                            active, q_here)
    return action, (scores, probs, follow, confident)


def _step(tables: _Tables, config: SignalsConfig, planner: Planner, learn: Callable, carry, t):
    """One interaction step: the robot acts, the teacher sends a recorded signal, the learner learns it."""
    state, order, run_key = carry
    keys = jax.random.split(jax.random.fold_in(run_key, t), 7)
    active = (config.calibration > 0) | (t >= config.init_steps)
    s = state.state
    action, _ = _act(tables, config, planner, state, t, keys[:4])
    # 2. the teacher's meaning and a recorded signal of it; 3 and 4, the learner's
    meaning, row, draws = _dispatch(tables, config, state, order, s, action, keys[4])
    state, metrics, info = learn(state._replace(draws=draws), s, action, tables.signals[row], meaning, t, active,
                                 (keys[5], keys[6]))
    return (state, order, run_key), (metrics, (s, action, row), info)


def _take_in(config: SignalsConfig, likelihood: Likelihood, labelling: Labelling, state: SessionState, x, weights,
             meaning, t, active, key) -> SessionState:
    """Step 3: every hypothesis's likelihood of the signal ``x [d]`` (its meaning probabilities ``weights [H,
    C]``), added to its log-likelihood once ``active``; then its decoder particles learn it."""
    prior = decoder.prior_of(config.prior, state.pooled, x.shape[0], x.dtype)
    log_t = decoder.log_predictive(state.stats, prior, x[None, None, None, None], config.shrink)[..., 0]  # [H|1, P, C]
    class_post = jax.nn.softmax(log_t, axis=-1)
    per_particle = _over_particles(likelihood.increment, weights, log_t, class_post, state.confusion,
                                   mapped=(False, True, True, False))  # [H, P]
    log_weights = state.particle_log_weights
    if labelling.particles == 1:
        increment = per_particle[:, 0]
    else:  # the particles' mixture: sum_p w_p exp(increment_p)
        increment = jax.nn.logsumexp(log_weights + per_particle, axis=1)
        log_weights = log_weights + per_particle - increment[:, None]
    log_lik = state.log_lik + jnp.where(active, increment, 0.0)
    labels, ancestors, log_weights = labelling.label(key, weights, log_t, log_weights, active)
    predicted = _particle_mean(state.particle_log_weights, class_post)  # [H|1, C] before the signal
    if ancestors is not None:
        state = state._replace(stats=_take_particles(state.stats, ancestors))
    label_mean = _particle_mean(log_weights, labels)  # [H, C]
    if not config.calibration:
        state = _absorb(state, x, labels, label_mean, predicted)
    return state._replace(
        log_lik=log_lik, agreement=state.agreement + label_mean[:, meaning], particle_log_weights=log_weights,
        history=state.history.at[t].set(x), meanings=state.meanings.at[t].set(meaning))


def _learn(tables: _Tables, config: SignalsConfig, likelihood: Likelihood, labelling: Labelling,
           state: SessionState, s, action, x, meaning, t, active, keys):
    """Steps 3 and 4: the signal ``x`` [d] of the teacher's ``meaning`` after ``action`` in ``s``, learned; returns
    the state, the step's metrics and its info."""
    k_tie2, k_target = keys
    num_hyp = tables.optimal.shape[0]
    calibrating = config.calibration > 0
    weights = meaning_probs(config.frame, tables.optimal[:, s, :], action, config.learner_alpha).astype(x.dtype)
    state = _take_in(config, likelihood, labelling, state, x, weights, meaning, t, active,
                     jax.random.fold_in(k_target, 1))

    # 4. confidence, and a target reached
    scores = _score(config, state, active)
    probs = confidence_probs(scores, config.confidence_rule)
    best = _argmax_random(k_tie2, scores)
    confident = probs[best] > config.confidence
    moved_to = tables.next_state[s, action]
    reached = confident & (moved_to == tables.goals[best])
    target_before = state.target
    right = reached & (best == target_before)
    target_posterior = jax.nn.softmax(scores)[state.target]
    accuracy = _decoder_accuracy(config, state, best, t + 1)
    labels_right = state.agreement[best] / (t + 1)
    new_target = (state.target + 1 + jax.random.randint(k_target, (), 0, max(num_hyp - 1, 1), jnp.int32)) % num_hyp
    switched = _task_done(state, best, new_target, propagate_decoders=not calibrating)
    state = jax.tree.map(lambda a, b: jnp.where(reached, a, b), switched, state)
    state = state._replace(state=moved_to, tasks_right=state.tasks_right + right,
                           tasks_wrong=state.tasks_wrong + (reached & ~right))
    metrics = {"tasks_right": state.tasks_right, "tasks_wrong": state.tasks_wrong,
               "decoder_accuracy": accuracy, "labels_right": labels_right,
               "target_posterior": target_posterior, "confident": confident}
    info = {"meanings": meaning, "best": best, "confidence": probs[best],
            "reached": jnp.where(reached, jnp.where(right, 1, -1), 0), "target": target_before}
    return state, metrics, info


def _tables(world: World, data: SignalSet, config: SignalsConfig, dtype) -> _Tables:
    """A session's constant arrays (the planner's tables only for a bonus planner)."""
    class_table, class_counts = (jnp.asarray(a) for a in data.class_indices(num_meanings(config.frame)))
    plan = None
    if config.planner in planners.BONUS_PLANNERS:  # what make_planner's values read
        plan = planners.plan_tables(config.frame, world.optimal, config.learner_alpha,
                                    world.q_values if config.planner == "signal-and-goal" else None, dtype, GAMMA)
    return _Tables(jnp.asarray(world.next_state), jnp.asarray(world.optimal), jnp.asarray(world.goals),
                   jnp.asarray(data.signals, dtype), class_table, class_counts, plan)


def session_bytes(world: World, dim: int, num_signals: int, config: SignalsConfig) -> int:
    """Bytes a session program holds at once, from the shapes alone: the world's tables and the signal set
    (shared), and per run (``batch_runs`` at a time) its decoders ``[H, P, C]`` (count, mean ``[d]``, scatter
    ``[d, d]``) three times over (before, after, the predictive's factors), the received signals and, for a bonus
    planner, its sampled signals' meaning probabilities over the states and actions."""
    count, particles = num_meanings(config.frame), make_labelling(config).particles
    num_hyp, num_states, num_actions = world.optimal.shape
    bonus = config.planner in planners.BONUS_PLANNERS
    shared = num_hyp * num_states * num_actions * (1 + 4) + num_signals * dim * 4
    if bonus:
        shared += num_hyp * num_states * num_actions * (count + count * (count + 1) // 2) * 4
    leading = 1 if config.calibration else num_hyp
    per_run = 3 * leading * particles * count * (1 + dim + dim * dim) * 4 + config.steps * dim * 4
    if bonus:
        per_run += config.planner_samples * (num_hyp * count + num_states * num_actions) * 4 * 2
    return int(shared + config.batch_runs * per_run)


def make_signals_run(world: World, data: SignalSet, config: SignalsConfig, dtype=jnp.float32):
    """``one_run(key_data [2], inputs=()) -> (metrics, log, info)`` for ``runner.runner_of`` (no run inputs).

    ``metrics[name]`` ``[steps + 1]`` for ``SIGNAL_METRICS``; ``log = (states, actions, signal_rows)`` ``[steps]``
    (``signal_rows``: the row of ``data`` sent, -1 during calibration); ``info``: ``meanings``, ``best`` (the most
    probable hypothesis after the step), ``reached`` (+1 right, -1 wrong, 0), ``target`` (the teacher's, before
    the step's switch) ``[steps]`` and ``final_log_lik`` ``[H]``.
    """
    learner = make_signals_learner(world, data, config, dtype)
    num_hyp, pad = world.num_hypotheses, config.calibration

    def one_run(key_data, inputs=()):
        del inputs
        run_key = jax.random.wrap_key_data(key_data)
        state, order = init_session(learner, config, run_key)
        (state, _, _), (metrics, log, info) = jax.lax.scan(learner.step, (state, order, run_key),
                                                           jnp.arange(config.steps - pad))
        start = {"tasks_right": 0, "tasks_wrong": 0, "decoder_accuracy": jnp.nan, "labels_right": jnp.nan,
                 "target_posterior": 1.0 / num_hyp, "confident": 0}
        metrics = {name: jnp.concatenate([jnp.full(1 + pad, start[name], jnp.float32),
                                          metrics[name].astype(jnp.float32)]) for name in SIGNAL_METRICS}
        if pad:  # during calibration the robot stands still and sends labelled signals
            log = tuple(jnp.concatenate([jnp.full(pad, -1, part.dtype), part]) for part in log)
            info = {name: jnp.concatenate([jnp.full(pad, -1 if name != "reached" else 0, value.dtype), value])
                    for name, value in info.items()}
        info["final_log_lik"] = state.log_lik
        return metrics, log, info

    return one_run


def make_signals_replay(world: World, data: SignalSet, config: SignalsConfig, dtype=jnp.float32):
    """``replay(key_data [2], states [T], actions [T], signals [T, d], meanings [T]) -> (state, (metrics,
    info))``: the learner over a logged session with the run's key (the robot's moves and the teacher's
    signals given, not drawn): its final ``SessionState`` and the per-step ``metrics`` and ``info`` of
    ``make_signals_run``'s run (``[T]`` each)."""
    learner = make_signals_learner(world, data, config, dtype)

    def replay(key_data, states, actions, logged_signals, meanings):
        run_key = jax.random.wrap_key_data(key_data)
        state, _ = init_session(learner, config, run_key)

        def one(state, inputs):
            state, metrics, info = learn_given(learner, config, run_key, state, *inputs)
            return state, (metrics, info)

        steps = jnp.arange(states.shape[0])
        return jax.lax.scan(one, state, (steps, states, actions, jnp.asarray(logged_signals, dtype), meanings))

    return replay
