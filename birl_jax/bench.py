"""The engine's jit micro-benchmarks: whole runs, value iteration, and a step stage by stage.

``birl-jax bench`` prints them (``--json`` for one object). Every timed call
is compiled ahead of time (its compile time reported apart), warmed up, and
ends in ``block_until_ready``; times are medians of ``repeats`` calls.

- **Whole runs**: the sweep's own program over ``runs`` runs of ``steps``
  steps: compile seconds, and steady-state seed-steps per second.
- **Value iteration**: backups per second of ``n_reward`` particles, and its
  fraction of the memory roof: ``4 * P * S * (A + 2)`` bytes per backup sweep
  over the bandwidth measured on a working set of the same arrays
  (``working_set_bandwidth``), so that the roof is the bound that applies:
  DRAM's where they spill out of the caches, the cache's where they fit (the
  28 MB of 1000 particles' rewards on the object task do here; a roof measured
  over 256 MiB of DRAM read 0.85 to 1.99).
- **The step stage by stage**, on the state of a real run after each
  ``filled`` count of steps, as the run pays it: inside a loop of the run's own
  step (a stretch of ``STRETCH`` steps timed, divided by its length; the whole
  step's loop also takes the run to each count), the step is cut
  after each of its pieces: the robot's question (``experiment.make_ask``),
  the teacher, each of the learner kernel's own stages
  (``learner.history.Stages``; another scheme's learner is one piece), then
  the metrics; what the cut has computed is folded into the carry, so XLA
  keeps it and nothing is copied that the step does not copy. A piece costs
  the cut after it less the cut before it; their sum (``pieces_sum``) is
  compared with the whole step, timed apart.
"""

from __future__ import annotations

import dataclasses
import functools
import statistics
import time
from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from birl_jax.experiment import RunConfig, make_ask, make_run_steps, run_key
from birl_jax.learner import make_learner
from birl_jax.learner.coupling import ProtocolKeys, make_coupling
from birl_jax.learner.history import make_stages
from birl_jax.learner.reward_scoring import make_reward_scoring
from birl_jax.mdp import value_iteration
from birl_jax.runner import make_runner, program_inputs
from birl_jax.teacher import pure_mixture

__all__ = ["PIECES", "median_seconds", "median_time", "profile_step", "read_bandwidth", "roof_fraction", "summary_rows",
           "value_iteration_rate", "whole_runs", "working_set_bandwidth"]

ASK, TEACHER, METRICS, WHOLE = "ask (query and action)", "teacher", "metrics", "whole step (in the run's scan)"
LEARNER_STAGES = ("record", "reweight", "predict", "move", "protocol", "finish")
PIECES = (ASK, TEACHER, *(f"learner: {name}" for name in LEARNER_STAGES), METRICS, WHOLE)  # METRICS: the rest
STRETCH = 5  # steps of the run's scan timed for the whole step


def median_time(fn: Callable[[], Any], repeats: int) -> float:
    """Median wall time of ``fn()`` over ``repeats`` calls, each ended with ``block_until_ready`` (``fn`` compiled
    and warmed up already)."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def median_seconds(fn: Callable, *args, repeats: int = 5) -> tuple[float, float]:
    """``(compile seconds, median run seconds)`` of ``jit(fn)(*args)``, compiled ahead of time (``fn`` itself
    where it is jitted already: the very program, e.g. a sweep's, not one that wraps it)."""
    start = time.perf_counter()
    compiled = (fn if hasattr(fn, "lower") else jax.jit(fn)).lower(*args).compile()
    compile_s = time.perf_counter() - start
    jax.block_until_ready(compiled(*args))  # warm-up
    return compile_s, median_time(lambda: compiled(*args), repeats)


def read_bandwidth(repeats: int = 5, size_mib: int = 256) -> float:
    """Bytes per second of a jitted float32 sum over ``size_mib`` MiB."""
    data = jnp.ones((size_mib * 2**20 // 4,), jnp.float32)
    return data.nbytes / median_seconds(jnp.sum, data, repeats=repeats)[1]


def working_set_bandwidth(task, num_particles: int, iters: int = 100, repeats: int = 5) -> float:
    """Bytes per second of value iteration without its successor gathers, on arrays of its shapes: ``iters``
    backups ``V <- max_a (R[a] + gamma V)`` (every successor the state itself), each reading the rewards
    ``[A, S, P]`` and the values ``[S, P]`` and writing new values, in the form ``value_iteration`` computes
    them. The roof of ``roof_fraction``: the same bytes, in whichever memory they fit, at the threads the backups
    use."""
    rewards = jnp.ones((task.num_actions, task.num_states, num_particles), jnp.float32)
    values = jnp.zeros((task.num_states, num_particles), jnp.float32)

    def sweeps(r, v):
        def backup(_, v):
            best = r[0] + 0.95 * v
            for a in range(1, r.shape[0]):
                best = jnp.maximum(best, r[a] + 0.95 * v)
            return best

        return jax.lax.fori_loop(0, iters, backup, v)

    _, seconds = median_seconds(sweeps, rewards, values, repeats=repeats)
    return iters * (rewards.nbytes + 2 * values.nbytes) / seconds


def value_iteration_rate(task, num_particles: int, iters: int = 100, repeats: int = 5) -> float:
    """Backups per second (one backup: one (state, action) of one particle) of ``value_iteration``."""
    hypotheses = task.sample_hypotheses(jax.random.key(0), num_particles)
    rewards = task.reward(hypotheses)
    _, seconds = median_seconds(lambda r: value_iteration(task.mdp, r, max_iters=iters)[0], rewards,
                                repeats=repeats)
    return num_particles * iters * task.num_states * task.num_actions / seconds


def whole_runs(task, config: RunConfig, runs: int, repeats: int = 1, profile: int = 3) -> tuple[float, float]:
    """``(compile seconds, seed-steps per second)`` of the sweep's program over ``runs`` runs."""
    runner = make_runner(task, config)
    inputs, _ = program_inputs(runner, 0, np.arange(runs), pure_mixture(profile))
    compile_s, seconds = median_seconds(runner.program, *inputs, repeats=repeats)
    return compile_s, inputs[0].shape[0] * runner.config.steps / seconds  # padded runs are computed too


def _with(state, **fields):
    """``state`` with some fields replaced, ``log_evidence`` kept dependent on ``depend`` (scalars a prefix
    computed and nothing else reads), so that XLA keeps them."""
    depend = fields.pop("depend", 0.0)
    return state._replace(**fields, log_evidence=state.log_evidence + 0.0 * depend)


def _prefix_step(task, steps, stop: int) -> Callable:
    """The run's step cut after ``stop`` of its pieces (``PIECES`` order), its outputs so far folded into the
    carry (what a later piece would have written stays as it was): ``(context, carry, t) -> carry``."""
    learner, spec = steps.learner, steps.learner.spec
    coupling = make_coupling(spec)
    stages = make_stages(spec, coupling, make_reward_scoring(spec, coupling)) if spec.config.scheme == "history" \
        else None
    ask = make_ask(task, learner, steps.config)

    def step(context, carry, t):
        query_key, action_key, teacher_key, learner_key = jax.random.split(jax.random.fold_in(context.steps_key, t), 4)
        state = carry.state
        x, a = ask(query_key, action_key, state)
        g = context.teacher.respond(teacher_key, x, a)
        if stop <= 2:
            return carry._replace(state=_with(state, depend=x + a if stop == 1 else x + a + g))
        if stages is None:  # another scheme: its learner is one piece
            return carry._replace(state=learner.step(learner_key, state, x, a, g)[0])
        resample_key, move_key, *protocol_keys = jax.random.split(learner_key, 5)
        recorded = stages.record(state, x, a, g)
        reweighted = stages.reweight(resample_key, state, recorded)
        predictive, impossible = stages.predict(state, recorded, reweighted)
        moved = stages.move(move_key, state, recorded, reweighted, jnp.isfinite(predictive) & ~impossible)
        protocol = stages.protocol(ProtocolKeys(*protocol_keys), state, recorded, moved[0])
        new = {3: dict(rewards=recorded.rewards, history=recorded.history),
               4: dict(rewards=reweighted.rewards, history=recorded.history, depend=reweighted.ess),
               5: dict(rewards=reweighted.rewards, history=recorded.history, depend=predictive + impossible),
               6: dict(rewards=moved[0], history=recorded.history, depend=predictive + impossible + moved[1]),
               7: dict(rewards=moved[0], history=recorded.history, mixtures=protocol.mixtures, tables=protocol.tables,
                       profile_emission=protocol.profile_emission, depend=predictive + impossible + moved[1])}
        if stop in new:
            return carry._replace(state=_with(state, **new[stop]))
        return carry._replace(state=stages.finish(state, recorded, reweighted, predictive, impossible, moved,
                                                  protocol)[0])

    return step


def _looped(step: Callable) -> Callable:
    """``jit(advance)``: ``advance(context, carry, start, stop)`` runs ``step(context, carry, t) -> carry`` for
    ``t = start .. stop - 1`` in one loop (dynamic bounds: one program whatever the stretch)."""
    return jax.jit(lambda context, carry, start, stop: jax.lax.fori_loop(
        start, stop, lambda t, c: step(context, c, t), carry))


def _cuts(task, steps) -> dict[str, Callable]:
    """The jitted looped step cut after each piece, by the piece's name (the last: the whole run step)."""
    whole = lambda context, carry, t: steps.step(context, carry, t)[0]  # noqa: E731
    history = steps.learner.spec.config.scheme == "history"
    names = PIECES[:-1] if history else (ASK, TEACHER, "learner step", METRICS)
    cuts = [_prefix_step(task, steps, stop) for stop in range(1, len(names))] + [whole]
    return dict(zip(names, map(_looped, cuts)))


def _piece_seconds(cuts: dict[str, Callable], context, carry, t, repeats: int) -> dict[str, float]:
    """Each piece's cost as the run pays it (a ``STRETCH``-step loop of its step from ``t``): the step cut after
    that piece less the step cut before it, their sum, and the whole step timed apart (the last cut again),
    seconds per step."""
    def seconds(advance):
        jax.block_until_ready(advance(context, carry, t, t + STRETCH))  # compiled on the first count, then warm
        return median_time(lambda: advance(context, carry, t, t + STRETCH), repeats) / STRETCH

    cumulative = [seconds(advance) for advance in cuts.values()]
    pieces = dict(zip(cuts, np.diff([0.0, *cumulative]).tolist()))
    return {**pieces, "pieces_sum": sum(pieces.values()), WHOLE: seconds(list(cuts.values())[-1])}


def profile_step(task, config: RunConfig, filled: Sequence[int] = (10, 150, 300), repeats: int = 5,
                 profile: int = 3) -> dict[int, dict[str, float]]:
    """Seconds per step of each piece of a run's step (``PIECES``), on one run's real state after each
    ``filled`` steps, as the run's scan pays them, with their sum and the whole step timed apart. The
    history capacity is ``max(config.steps, max(filled)) + STRETCH``."""
    capacity = max(config.steps, *filled) + STRETCH
    config = dataclasses.replace(config, steps=capacity,
                                 learner=dataclasses.replace(config.learner, max_steps=capacity))
    steps = make_run_steps(task, make_learner(task, config.learner), config)
    context, carry, _ = jax.jit(steps.start)(jax.random.key_data(run_key(0, 0)), jnp.asarray(pure_mixture(profile)))

    cuts = _cuts(task, steps)  # compiled once, timed at every filled count
    advance = list(cuts.values())[-1]  # the whole step's cut: it also takes the run to each filled count
    out, done = {}, 0
    for count in sorted(filled):
        carry = advance(context, carry, jnp.int32(done), jnp.int32(count))
        done = count
        out[count] = _piece_seconds(cuts, context, carry, jnp.int32(count), repeats)
    return out


def roof_fraction(task, backups_per_s: float, bandwidth: float) -> float:
    """The value-iteration rate as a fraction of the memory roof (rewards read, values read and written) at
    ``bandwidth`` bytes per second (``working_set_bandwidth``)."""
    bytes_per_backup = 4 * (task.num_actions + 2) / task.num_actions
    return backups_per_s * bytes_per_backup / bandwidth


def summary_rows(profile: dict[int, dict[str, float]]) -> list[str]:
    """A Markdown table: one row per piece, milliseconds per step at each filled history."""
    counts = sorted(profile)
    rows = ["| piece | " + " | ".join(f"ms at {c} filled" for c in counts) + " |",
            "|---|" + "---|" * len(counts)]
    names = [name for name in profile[counts[0]] if name not in ("pieces_sum", WHOLE)] + ["pieces_sum", WHOLE]
    for name in names:
        rows.append(f"| {name} | " + " | ".join(f"{1e3 * profile[c][name]:.2f}" for c in counts) + " |")
    rows.append("| pieces_sum / whole step | " + " | ".join(f"{profile[c]['pieces_sum'] / profile[c][WHOLE]:.2f}"
                                                           for c in counts) + " |")
    return rows


# --- the signals learner ------------------------------------------------------------------------------------------

SIGNALS_ACT = "act (the planner's move)"
SIGNALS_LEARN = "learn (likelihood, decoders, confidence)"
SIGNALS_TEACHER = "teacher (the signal's draw) and the rest"
SIGNALS_WHOLE = "whole step (in the run's scan)"
SIGNALS_PIECES = (SIGNALS_ACT, SIGNALS_LEARN, SIGNALS_TEACHER, SIGNALS_WHOLE)
SIGNALS_STRETCH = 20  # steps timed per call (a signals step takes well under a millisecond)


def signals_whole_runs(world, data, config, runs: int, repeats: int = 1) -> tuple[float, float]:
    """``(compile seconds, seed-steps per second)`` of a signals sweep's program (``signals_runner``) over
    ``runs`` runs of ``config.steps`` steps."""
    from birl_jax.signals.sweep import signals_runner

    runner = signals_runner(world, data, config)
    inputs, _ = program_inputs(runner, 0, np.arange(runs))
    compile_s, seconds = median_seconds(runner.program, *inputs, repeats=repeats)
    return compile_s, inputs[0].shape[0] * config.steps / seconds


def profile_signals_step(world, data, config, filled: Sequence[int], repeats: int = 5) -> dict[int, dict[str, float]]:
    """``{filled: {piece: ms per step}}``: one run's step after ``filled`` steps, by piece (``SIGNALS_PIECES``).

    Each piece runs ``SIGNALS_STRETCH`` times in a ``lax.scan`` over the step index (so nothing is hoisted, and the
    dispatch of one call is shared by the stretch), from the state the run reached after ``filled`` steps:
    ``act`` the robot's move, ``learn`` a signal learned (the signal set's first), ``whole`` the run's step
    (move, the teacher's draw, learn); the teacher's piece is the whole step less the other two.
    """
    from birl_jax.signals.session import init_session, make_signals_learner

    learner = make_signals_learner(world, data, config)
    key = run_key(0, 0)
    carry = (*init_session(learner, config, key), key)
    advance = jax.jit(lambda carry, ts: jax.lax.scan(learner.step, carry, ts)[0])
    stretches = {name: jax.jit(lambda carry, ts, piece=piece: jax.lax.scan(piece, carry, ts)[1])
                 for name, piece in _signals_pieces(learner, jnp.asarray(data.signals[0])).items()}
    profile, done = {}, 0
    for count in sorted({min(count, config.steps - config.calibration - SIGNALS_STRETCH) for count in filled}):
        carry = advance(carry, jnp.arange(done, count))
        done, ts = count, jnp.arange(count, count + SIGNALS_STRETCH)
        times = {}
        for name, stretch in stretches.items():
            jax.block_until_ready(stretch(carry, ts))  # compiled once: every count's stretch has one shape
            times[name] = 1000 * median_time(functools.partial(stretch, carry, ts), repeats) / SIGNALS_STRETCH
        times[SIGNALS_TEACHER] = max(times[SIGNALS_WHOLE] - times[SIGNALS_ACT] - times[SIGNALS_LEARN], 0.0)
        profile[count] = {name: times[name] for name in SIGNALS_PIECES}
    return profile


def _signals_pieces(learner, signal: jax.Array) -> dict[str, Callable]:
    """The step's pieces as scan bodies over ``(state, order, run key)`` and the step index."""
    def act(carry, t):
        state, _, key = carry
        action, _ = learner.act(state, t, jax.random.split(jax.random.fold_in(key, t), 7)[:4])
        return carry, action

    def learn(carry, t):
        state, order, key = carry
        keys = jax.random.split(jax.random.fold_in(key, t), 7)
        state, metrics, _ = learner.learn(state, state.state, jnp.int32(0), signal, jnp.int32(0), t, True,
                                          (keys[5], keys[6]))
        return (state, order, key), metrics["confident"]

    return {SIGNALS_ACT: act, SIGNALS_LEARN: learn, SIGNALS_WHOLE: learner.step}
