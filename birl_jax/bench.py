"""The engine's jit micro-benchmarks: whole runs, value iteration, and a step piece by piece.

``birl-jax bench`` prints them (``--json`` for one object). Every timed call
is compiled ahead of time (its compile time reported apart), warmed up, and
ends in ``block_until_ready``; times are medians of ``repeats`` calls.

- **Whole runs**: the sweep's own program over ``runs`` runs of ``steps``
  steps: compile seconds, and steady-state seed-steps per second.
- **Value iteration**: backups per second of ``n_reward`` particles, and its
  fraction of the memory roof (``4 * P * S * (A + 2)`` bytes per backup sweep
  over the measured read bandwidth).
- **The step piece by piece** (the ``history`` scheme), on the state of a real
  run after ``filled`` steps: each piece the step runs, jitted alone on that
  state, and the whole step (metrics included). The pieces overlap a little
  with what XLA fuses in the whole step, so their sum is a guide, not a
  decomposition.
"""

from __future__ import annotations

import dataclasses
import statistics
import time
from collections.abc import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from birl_jax.acquisition import choose_action, choose_query
from birl_jax.experiment import RunConfig, make_run_steps, run_key
from birl_jax.learner import make_learner
from birl_jax.learner.config import resolve
from birl_jax.learner.coupling import ProtocolKeys, make_coupling
from birl_jax.learner.history import reweight_rewards
from birl_jax.learner.moves import move_rewards, propose_rewards, record_features, solve_or_reuse
from birl_jax.learner.scoring import filled_history_features
from birl_jax.mdp import value_iteration
from birl_jax.runner import make_runner, program_inputs
from birl_jax.teacher import pure_mixture

__all__ = ["PIECES", "median_seconds", "profile_step", "read_bandwidth", "roof_fraction", "summary_rows",
           "value_iteration_rate", "whole_runs"]

PIECES = ("active criterion", "robot action", "teacher", "slot re-scoring and resampling",
          "proposal value iterations", "proposal scoring", "reward moves (all)", "table and profile update",
          "metrics", "whole step")


def median_seconds(fn: Callable, *args, repeats: int = 5) -> tuple[float, float]:
    """``(compile seconds, median run seconds)`` of ``jit(fn)(*args)``, compiled ahead of time."""
    start = time.perf_counter()
    compiled = jax.jit(fn).lower(*args).compile()
    compile_s = time.perf_counter() - start
    jax.block_until_ready(compiled(*args))  # warm-up
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(compiled(*args))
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


def _pieces(task, steps):
    """Each piece of a run's step as a function of ``(context, carry, t)``, as the ``history`` kernel runs it."""
    learner = steps.learner
    spec = resolve(task, learner.config)
    coupling = make_coupling(spec)
    config, tie_tol, steps_config = spec.config, spec.config.tie_tol, steps.config

    def keys(context, t):
        return jax.random.split(jax.random.fold_in(context.steps_key, t), 4)

    def query(context, state, t):
        return choose_query(keys(context, t)[0], steps_config.strategy, task.query_states, state.rewards.q_values,
                            learner.slot_weights(state), criterion=steps_config.criterion, tie_tol=tie_tol,
                            cache=state.rewards.queries)

    def action(context, state, t):
        q_at_x = state.rewards.q_values[:, t % task.num_states, :]
        return choose_action(keys(context, t)[1], steps_config.action_choice, q_at_x, learner.slot_weights(state),
                             temperature=steps_config.action_temperature)

    def teacher(context, state, t):
        return context.teacher.respond(keys(context, t)[2], t % task.num_states, 0)

    def rescored(context, state, t):
        history = state.history.append(t % task.num_states, 0, 0)
        rewards, _ = record_features(spec, state.rewards, history)
        mixture = coupling.mixture(state.mixtures)
        return history, mixture, *reweight_rewards(keys(context, t)[3], spec, coupling, rewards, history,
                                                   mixture, state.profile_emission, state.profile_log_prior)

    def proposals(context, state, t):
        parents = state.rewards.slot[: config.num_reward_moves]
        hypotheses = jax.tree.map(lambda x: x[parents], state.rewards.hypotheses)
        return propose_rewards(keys(context, t)[3], spec, hypotheses)

    def proposal_scores(context, state, t):  # on slots' Q of the same shape as the proposals' Q
        q_new = state.rewards.q_values[: config.num_reward_moves]
        features = filled_history_features(q_new, state.history, config.eta, tie_tol, config.history_block)
        return coupling.score_rewards(features, state.history, coupling.mixture(state.mixtures),
                                      state.profile_emission, state.profile_log_prior)

    def moves(context, state, t):
        mixture = coupling.mixture(state.mixtures)
        return move_rewards(keys(context, t)[3], spec, state.rewards, state.history,
                            lambda f: coupling.score_rewards(f, state.history, mixture, state.profile_emission,
                                                             state.profile_log_prior))

    def protocol(context, state, t):
        return coupling.update_protocol(ProtocolKeys(*jax.random.split(keys(context, t)[3], 3)),
                                        state.rewards.features, coupling.reward_weights(state.rewards),
                                        state.history, state.mixtures, state.tables, state.profile_emission,
                                        state.profile_log_prior)

    def on_state(fn):
        return lambda context, carry, t: fn(context, carry.state, t)

    learner_pieces = (query, action, teacher, lambda c, s, t: rescored(c, s, t)[2:],
                      lambda c, s, t: solve_or_reuse(spec, proposals(c, s, t), s.rewards), proposal_scores, moves,
                      protocol)
    return dict(zip(PIECES, (*map(on_state, learner_pieces), lambda c, carry, t: steps.metrics(c, carry),
                             steps.step)))


def profile_step(task, config: RunConfig, filled: Sequence[int] = (10, 150, 300), repeats: int = 5,
                 profile: int = 3) -> dict[int, dict[str, float]]:
    """Seconds per call of each piece of a step, on one run's real state after each ``filled`` steps.

    ``config.steps`` must be at least ``max(filled)`` (it sets the history capacity).
    """
    config = dataclasses.replace(config, learner=dataclasses.replace(config.learner, max_steps=config.steps))
    steps = make_run_steps(task, make_learner(task, config.learner), config)
    pieces = _pieces(task, steps)
    context, carry, _ = jax.jit(steps.start)(jax.random.key_data(run_key(0, 0)), jnp.asarray(pure_mixture(profile)))

    @jax.jit
    def advance(context, carry, start, stop):  # dynamic bounds: one compilation for every stretch
        return jax.lax.fori_loop(start, stop, lambda t, c: steps.step(context, c, t)[0], carry)

    out, done = {}, 0
    for count in sorted(filled):
        before = advance(context, carry, done, count - 1)
        carry = advance(context, before, count - 1, count)
        done = count
        t = jnp.int32(count)
        out[count] = {name: median_seconds(fn, context, carry, t, repeats=repeats)[1] for name, fn in pieces.items()}
        # the metrics start from the previous step's values, as in a run (not from this state's own answer)
        out[count]["metrics"] = median_seconds(pieces["metrics"], context,
                                               carry._replace(metric_values=before.metric_values), t,
                                               repeats=repeats)[1]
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
    for name in PIECES:
        rows.append(f"| {name} | " + " | ".join(f"{1e3 * profile[c][name]:.2f}" for c in counts) + " |")
    return rows
