"""A live signals session's learner: the robot's move, then one given signal learned, one call each.

A person (the teach page's pad, ``POST /api/signal``, the terminal) or an acquisition system (an LSL
stream) sends one signal after each move; nobody sends its meaning. ``make_live`` binds the signals learner
of ``birl_jax.signals.session`` into three jitted functions of a run's key, so that a live session, its
resume and its replay all call the same compiled programs (a replay of the log is bit for bit the session):

- ``init(key_data) -> state``: the session before any signal (the robot's first state drawn from the key);
- ``act(state, t, key_data) -> Move``: where the robot goes before signal ``t``, with the beliefs it acts on;
- ``learn(state, s, action, x [d], t, key_data) -> (state, Outcome)``: signal ``t`` about that move, learned.

The keys are a run's: the robot's choice and the learner's update of step ``t`` use the splits of
``fold_in(run_key, t)`` that ``make_signals_run``'s step ``t`` uses, with ``run_key = run_key(seed, 0)``.

Signal sources (``--signals`` of ``teach``): ``live:d=N`` (the page, HTTP, the terminal: ``N`` numbers a
signal) and ``lsl:NAME`` or ``lsl:NAME,d=N`` (the next sample of the LSL stream ``NAME`` after each move;
``d``: its channel count, checked). Axes: H hypotheses, S states, C meanings, d signal dimensions.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from birl_jax.configs import SignalsConfig
from birl_jax.signals.datasets import SignalSet
from birl_jax.signals.frames import meaning_labels, num_meanings
from birl_jax.signals.session import init_session, learn_given, make_signals_learner
from birl_jax.signals.worlds import World

__all__ = ["MAX_DIM", "SOURCES", "Live", "Move", "Outcome", "SignalSource", "SourceError", "goal_posterior",
           "make_live", "move_labels", "parse_source", "placeholder_signals", "replay_live",
           "tasks_done"]

SOURCES = ("live", "lsl")
MAX_DIM = 4096  # features a live signal may have (an EEG epoch's features: a few hundred)


class SourceError(ValueError):
    """A ``--signals`` spec of teach that names no signal source (the message names the allowed forms)."""


class SignalSource(NamedTuple):
    """Where a live session's signals come from: ``kind`` (``live`` or ``lsl``), ``dim`` (None: the LSL
    stream's channel count, read when it is resolved) and ``stream`` (the LSL stream's name)."""

    kind: str
    dim: int | None
    stream: str | None
    spec: str


def parse_source(spec: str) -> SignalSource:
    """The source of ``--signals live:d=N`` or ``lsl:NAME[,d=N]``."""
    usage = "live:d=N (signals from the page, HTTP or the terminal) or lsl:NAME[,d=N] (an LSL stream)"
    if not isinstance(spec, str) or ":" not in spec:
        raise SourceError(f"--signals: teach on a world task takes {usage}, got {spec!r}")
    kind, _, rest = spec.partition(":")
    parts = [part.strip() for part in rest.split(",")]
    if kind not in SOURCES:
        raise SourceError(f"--signals: {kind!r} is not a signal source; allowed: {usage}")
    stream = None
    if kind == "lsl":
        stream, parts = parts[0], parts[1:]
        if not stream or "=" in stream:
            raise SourceError(f"--signals: lsl: needs the stream's name first: lsl:NAME[,d=N], got {spec!r}")
    fields = dict(part.partition("=")[::2] for part in parts if part)
    if set(fields) - {"d"} or any("=" not in part for part in parts if part):
        raise SourceError(f"--signals: {spec!r}: the only option is d=N; forms: {usage}")
    dim = fields.get("d")
    if dim is None and kind == "live":
        raise SourceError(f"--signals: live needs the signals' length: live:d=N (live:d=2 for the page's pad), "
                          f"got {spec!r}")
    if dim is not None and (not dim.isdigit() or not 1 <= int(dim) <= MAX_DIM):
        raise SourceError(f"--signals: d must be an integer in 1..{MAX_DIM}, got {dim!r}")
    return SignalSource(kind, None if dim is None else int(dim), stream, spec)


class Move(NamedTuple):
    """The robot's move before a signal, and what it believed when it chose it."""

    state: jax.Array  # [] int32 where the robot acts from
    action: jax.Array  # [] int32
    posterior: jax.Array  # [H] the hypotheses' probabilities (the softmax of their scores)
    best: jax.Array  # [] int32 the hypothesis it follows
    confidence: jax.Array  # [] the best's probability by the confidence rule
    confident: jax.Array  # [] bool: the best is identified


class Outcome(NamedTuple):
    """What a signal did: the most probable hypothesis after it, its confidence, whether the robot reached that
    identified hypothesis's goal (a task done: the session goes on toward the next)."""

    best: jax.Array  # [] int32
    confidence: jax.Array  # []
    reached: jax.Array  # [] bool


class Live(NamedTuple):
    """A live session's jitted programs (``make_live``); see the module docstring."""

    init: Callable
    act: Callable
    learn: Callable


def placeholder_signals(dim: int, frame: str) -> SignalSet:
    """One zero signal per meaning: the learner's dispatch tables, which a live session never reads (no simulated
    teacher sends its signals)."""
    count = num_meanings(frame)
    return SignalSet(np.zeros((count, dim), np.float32), np.arange(count, dtype=np.int32), "live")


def make_live(world: World, dim: int, config: SignalsConfig) -> Live:
    """The jitted ``init``, ``act`` and ``learn`` of a live session on ``world`` with ``dim``-number signals
    (``config.steps``: the most signals it takes)."""
    if config.calibration:
        raise ValueError("SignalsConfig.calibration: a live session is self-calibrating (0); nobody labels its signals")
    learner = make_signals_learner(world, placeholder_signals(dim, config.frame), config)

    def init(key_data):
        return init_session(learner, config, jax.random.wrap_key_data(key_data))[0]

    def act(state, t, key_data):
        keys = jax.random.split(jax.random.fold_in(jax.random.wrap_key_data(key_data), t), 7)
        action, (scores, probs, best, confident) = learner.act(state, t, keys[:4])
        return Move(state.state, action, jax.nn.softmax(scores), best, probs[best], confident)

    def learn(state, s, action, x, t, key_data):
        run_key = jax.random.wrap_key_data(key_data)
        state, _, info = learn_given(learner, config, run_key, state, t, s, action, x, jnp.int32(-1))
        return state, Outcome(info["best"], info["confidence"], info["reached"] != 0)

    init, act, learn = jax.jit(init), jax.jit(act), jax.jit(learn)
    # one dtype for every argument, whoever calls (the session, its resume, a replay): one program each
    return Live(lambda key_data: init(np.asarray(key_data, np.uint32)),
                lambda state, t, key_data: act(state, np.int32(t), np.asarray(key_data, np.uint32)),
                lambda state, s, action, x, t, key_data: learn(state, np.int32(s), np.int32(action),
                                                               np.asarray(x, np.float32), np.int32(t),
                                                               np.asarray(key_data, np.uint32)))


def replay_live(live: Live, key_data, states, actions, signals):
    """A taught session's signals (``states [T]``, ``actions [T]``, ``signals [T, d]``) through ``live.learn``,
    one call each as the session made them: ``(state, outcomes)`` (``T`` ``Outcome``s, on the host)."""
    state = live.init(key_data)
    outcomes = []
    for t, (s, action, x) in enumerate(zip(states, actions, signals)):
        state, outcome = live.learn(state, s, action, x, t, key_data)
        outcomes.append(jax.device_get(outcome))
    return state, outcomes


def tasks_done(world: World, outcomes) -> list[int]:
    """The goals reached once identified, in order, of host ``Outcome``s."""
    return [int(world.goals[int(o.best)]) for o in outcomes if bool(o.reached)]


def goal_posterior(world: World, posterior) -> np.ndarray:
    """``[S]``: the probability that each state is the goal, from the hypotheses' ``posterior [H]``."""
    return np.bincount(np.asarray(world.goals), weights=np.asarray(posterior, np.float64),
                       minlength=world.num_states)


def move_labels(world: World, config: SignalsConfig, hypothesis: int, states, actions) -> np.ndarray:
    """``[T]`` int: the meaning hypothesis ``hypothesis`` gives each move (``states [T]``, ``actions [T]``), its
    most probable under the frame (``frames.meaning_labels``; -1: none, as guidance at the goal)."""
    states, actions = np.asarray(states, np.int64), np.asarray(actions, np.int64)
    return meaning_labels(config.frame, np.asarray(world.optimal[hypothesis])[states], actions)
