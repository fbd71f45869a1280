"""The engine's jit micro-benchmarks: whole runs, value iteration, and a step stage by stage.

``birl-jax bench`` prints them (``--json`` for one object). Every timed call
is compiled ahead of time (its compile time reported apart), warmed up, and
ends in ``block_until_ready``; times are medians of ``repeats`` calls.

- **Whole runs**: the sweep's own program over ``runs`` runs of ``steps``
  steps: compile seconds, and steady-state seed-steps per second.
- **Value iteration**: backups per second of ``n_reward`` particles, and its
  fraction of the memory roof (``4 * P * S * (A + 2)`` bytes per backup sweep
  over the measured read bandwidth).
- **The step stage by stage**, on the state of a real run after each
  ``filled`` count of steps: the robot's question (``experiment.make_ask``),
  the teacher, each of the learner kernel's own stages
  (``learner.history.Stages``: the ``history`` scheme; other schemes are one
  ``learner step``), and the metrics, each jitted alone on the inputs the
  stages before it produced, its input buffers donated (fresh copies made
  outside the timer), so a stage costs what it costs inside the step, not a
  copy of the state; and the **whole step** as a run pays it, inside the
  run's own scan (a stretch of steps timed, divided by its length). The
  stages' sum is compared with it (``pieces_sum``).
"""

from __future__ import annotations

import dataclasses
import statistics
import time
import warnings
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
           "value_iteration_rate", "whole_runs"]

ASK, TEACHER, METRICS, WHOLE = "ask (query and action)", "teacher", "metrics", "whole step (in the run's scan)"
LEARNER_STAGES = ("record", "reweight", "predict", "move", "protocol", "finish")
PIECES = (ASK, TEACHER, *(f"learner: {name}" for name in LEARNER_STAGES), METRICS, WHOLE)
STRETCH = 5  # steps of the run's scan timed for the whole step


def _fresh(tree):
    """New buffers holding the same values (keys included), for a call that donates its arguments."""
    def copy(x):
        if isinstance(x, jax.Array) and jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key):
            return jax.random.wrap_key_data(jnp.copy(jax.random.key_data(x)))
        return jnp.copy(x) if isinstance(x, jax.Array) else x

    return jax.block_until_ready(jax.tree.map(copy, tree))


def median_time(fn: Callable[[], Any], repeats: int) -> float:
    """Median wall time of ``fn()`` over ``repeats`` calls, each ended with ``block_until_ready`` (``fn`` compiled
    and warmed up already)."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def median_seconds(fn: Callable, *args, repeats: int = 5, donate: bool = False) -> tuple[float, float]:
    """``(compile seconds, median run seconds)`` of ``jit(fn)(*args)``, compiled ahead of time; with ``donate``
    the arguments' buffers are donated, each call on fresh copies made outside the timer."""
    start = time.perf_counter()
    jitted = jax.jit(fn, donate_argnums=tuple(range(len(args))) if donate else ())
    with warnings.catch_warnings():  # the buffers an output cannot reuse are only copied, as they would be
        warnings.filterwarnings("ignore", "Some donated buffers were not usable")
        compiled = jitted.lower(*args).compile()
    compile_s = time.perf_counter() - start
    jax.block_until_ready(compiled(*(_fresh(args) if donate else args)))  # warm-up
    if not donate:
        return compile_s, median_time(lambda: compiled(*args), repeats)
    times = []
    for _ in range(repeats):
        call_args = _fresh(args)
        start = time.perf_counter()
        jax.block_until_ready(compiled(*call_args))
        times.append(time.perf_counter() - start)
    return compile_s, statistics.median(times)


def read_bandwidth(repeats: int = 5, size_mib: int = 256) -> float:
    """Bytes per second of a jitted float32 sum over ``size_mib`` MiB."""
    data = jnp.ones((size_mib * 2**20 // 4,), jnp.float32)
    return data.nbytes / median_seconds(jnp.sum, data, repeats=repeats)[1]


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


def _stage_inputs(task, steps, context, carry, t) -> dict[str, tuple[Callable, tuple]]:
    """Each piece of step ``t`` as ``(function, its real inputs)``, the inputs made by the pieces before it."""
    learner, config = steps.learner, steps.config
    query_key, action_key, teacher_key, learner_key = jax.random.split(jax.random.fold_in(context.steps_key, t), 4)
    state = carry.state
    ask = make_ask(task, learner, config)
    x, a = jax.jit(ask)(query_key, action_key, state)
    g = jax.jit(context.teacher.respond)(teacher_key, x, a)
    pieces = {ASK: (ask, (query_key, action_key, state)), TEACHER: (context.teacher.respond, (teacher_key, x, a))}
    spec = learner.spec
    if spec.config.scheme != "history":
        pieces["learner step"] = (learner.step, (learner_key, state, x, a, g))
        return pieces
    coupling = make_coupling(spec)
    stages = make_stages(spec, coupling, make_reward_scoring(spec, coupling))
    resample_key, move_key, *protocol_keys = jax.random.split(learner_key, 5)
    recorded = jax.jit(stages.record)(state, x, a, g)
    reweighted = jax.jit(stages.reweight)(resample_key, state, recorded)
    predictive, impossible = jax.jit(stages.predict)(state, recorded, reweighted)
    allowed = jnp.isfinite(predictive) & ~impossible
    moved = jax.jit(stages.move)(move_key, state, recorded, reweighted.rewards, allowed)
    keys = ProtocolKeys(*protocol_keys)
    protocol = jax.jit(stages.protocol)(keys, state, recorded, moved[0])
    inputs = {"record": (state, x, a, g), "reweight": (resample_key, state, recorded),
              "predict": (state, recorded, reweighted), "move": (move_key, state, recorded, reweighted.rewards, allowed),
              "protocol": (keys, state, recorded, moved[0]),
              "finish": (state, recorded, reweighted, predictive, impossible, moved, protocol)}
    return {**pieces, **{f"learner: {name}": (getattr(stages, name), inputs[name]) for name in LEARNER_STAGES}}


def _scan_step_seconds(steps, context, carry, t, repeats: int) -> float:
    """Seconds per step inside the run's own scan: ``STRETCH`` steps from ``t`` timed, divided."""
    @jax.jit
    def advance(context, carry, times):
        return jax.lax.scan(lambda c, s: (steps.step(context, c, s)[0], None), carry, times)[0]

    times = jnp.arange(STRETCH, dtype=jnp.int32) + t
    return median_seconds(advance, context, carry, times, repeats=repeats)[1] / STRETCH


def profile_step(task, config: RunConfig, filled: Sequence[int] = (10, 150, 300), repeats: int = 5,
                 profile: int = 3) -> dict[int, dict[str, float]]:
    """Seconds per call of each piece of a step (``PIECES``), on one run's real state after each ``filled``
    steps, and ``pieces_sum`` (the pieces but the whole step). The history capacity is
    ``max(config.steps, max(filled)) + STRETCH``."""
    capacity = max(config.steps, *filled) + STRETCH
    config = dataclasses.replace(config, steps=capacity,
                                 learner=dataclasses.replace(config.learner, max_steps=capacity))
    steps = make_run_steps(task, make_learner(task, config.learner), config)
    context, carry, _ = jax.jit(steps.start)(jax.random.key_data(run_key(0, 0)), jnp.asarray(pure_mixture(profile)))

    @jax.jit
    def advance(context, carry, start, stop):  # dynamic bounds: one compilation for every stretch
        return jax.lax.fori_loop(start, stop, lambda t, c: steps.step(context, c, t)[0], carry)

    out, done = {}, 0
    for count in sorted(filled):
        carry = advance(context, carry, done, count)
        done, t = count, jnp.int32(count)
        times = {name: median_seconds(fn, *args, repeats=repeats, donate=True)[1]
                 for name, (fn, args) in _stage_inputs(task, steps, context, carry, t).items()}
        times[METRICS] = median_seconds(steps.metrics, context, carry, repeats=repeats)[1]
        times["pieces_sum"] = sum(times.values())
        times[WHOLE] = _scan_step_seconds(steps, context, carry, t, repeats)
        out[count] = times
    return out


def roof_fraction(task, backups_per_s: float, bandwidth: float) -> float:
    """The value-iteration rate as a fraction of the memory roof (rewards read, values read and written)."""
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
