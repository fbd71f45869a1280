"""Sweeps of signal sessions through the one sweep loop, ``sweep.run_conditions``: chunks, ``--resume``.

A condition is a ``(planner, calibration, likelihood)`` triple (with ``task`` first when the sweep has several
worlds); the folder layout is ``birl_jax.sweep``'s
(``config.json`` with ``"kind": "signals"`` and its ``conditions``, ``chunks/``, ``metrics.npz`` with
``SIGNAL_METRICS`` ``[conditions, runs, steps + 1]``, ``conditions.json``), so a killed sweep resumes
and a finished one reads back the same way. Each chunk also keeps the runs' logs (``log_states``,
``log_actions``, ``log_signals``: the row of the signal set sent, -1 during calibration) and per-step
``info_meanings``, ``info_best``, ``info_reached``.
"""

from __future__ import annotations

import dataclasses
import itertools
from collections.abc import Callable, Sequence

import numpy as np

from birl_jax.families import SIGNALS
from birl_jax.runner import Runner, runner_of
from birl_jax.signals.datasets import SignalSet
from birl_jax.signals.session import SignalsConfig, make_signals_run
from birl_jax.signals.worlds import World, world_digest
from birl_jax.sweep import ConditionWork, input_digest, run_conditions

__all__ = ["SIGNAL_LOG_NAMES", "make_conditions", "planner_condition", "run_signals_sweep", "signals_runner"]

SIGNAL_LOG_NAMES = SIGNALS.log_names


def make_conditions(planners: Sequence[str], calibrations: Sequence[int], likelihoods: Sequence[str],
                    tasks: Sequence[str] | None = None, signals: Sequence[str] | None = None) -> list[dict]:
    """Every ``(planner, calibration, likelihood)``, planners outermost; with ``signals`` (several signal sets)
    every ``(signals, planner, calibration, likelihood)``, and with ``tasks`` (several worlds) the worlds
    outermost. A planner ``epsilon-greedy:0.5`` is the condition's ``planner`` with its ``planner_epsilon``."""
    rows = [{**planner_condition(p), "calibration": int(c), "likelihood": lik}
            for p, c, lik in itertools.product(planners, calibrations, likelihoods)]
    if signals is not None:
        rows = [{"signals": spec, **row} for spec in signals for row in rows]
    return rows if tasks is None else [{"task": task, **row} for task in tasks for row in rows]


def planner_condition(token: str) -> dict:
    """``{"planner": name}`` of a ``--planners`` entry, with ``planner_epsilon`` for ``epsilon-greedy:E``."""
    name, _, value = token.partition(":")
    if not value:
        return {"planner": name}
    if name != "epsilon-greedy":
        raise ValueError(f"--planners: only epsilon-greedy takes a value (epsilon-greedy:0.5), got {token!r}")
    try:
        epsilon = float(value)
    except ValueError:
        raise ValueError(f"--planners: {token!r}: the epsilon must be a number in [0, 1]") from None
    if not 0.0 <= epsilon <= 1.0:
        raise ValueError(f"--planners: {token!r}: the epsilon must be a number in [0, 1]")
    return {"planner": name, "planner_epsilon": epsilon}


def signals_runner(world: World, data: SignalSet, config: SignalsConfig, devices=None) -> Runner:
    """The runner of ``config``'s sessions, ``config.batch_runs`` vectorised together, sharded over the devices."""
    return runner_of(make_signals_run(world, data, config), config, config.batch_runs, devices)


def run_signals_sweep(world: World | Sequence[World], data: SignalSet | Sequence[SignalSet], config: SignalsConfig,
                      conditions: list[dict],
                      *, runs: int, seed: int, out: str, first_run: int = 0, chunk_runs: int | None = None,
                      resume: bool = False,
                      progress: Callable[[int, int], None] | None = None) -> dict[str, np.ndarray]:
    """Run (or resume) the sweep into ``out``; return its metrics ``[conditions, runs, steps + 1]``. ``world``: one
    world, or several (each condition then names its ``task``); ``data``: one signal set, or several (each
    condition then names its ``signals``).

    Raises ``birl_jax.sweep.SweepError`` before any work if ``out`` holds a sweep and ``resume`` is off, or
    one of another configuration (the differing fields named), or of inputs whose content changed since (the
    identity's ``inputs``: each world's and signal set's ``input_digest``, by spec).
    """
    worlds = {w.spec: w for w in ([world] if isinstance(world, World) else world)}
    sets = {d.spec: d for d in ([data] if isinstance(data, SignalSet) else data)}
    work = [ConditionWork(signals_runner(worlds[condition.get("task", next(iter(worlds)))],
                                         sets[condition.get("signals", next(iter(sets)))],
                                         dataclasses.replace(config, **{k: v for k, v in condition.items()
                                                                        if k != "task"})))
            for condition in conditions]
    inputs = {**{spec: world_digest(w) for spec, w in worlds.items()},
              **{spec: input_digest(d.signals, d.meanings) for spec, d in sets.items()}}
    identity = {"task": ",".join(worlds), "signals": " | ".join(sets), "inputs": inputs, "conditions": conditions,
                "first_run": first_run, "runs": runs, "steps": config.steps, "seed": seed,
                "signals_config": {k: v for k, v in config.describe().items() if k not in conditions[0]}}
    return run_conditions(out, SIGNALS, identity, work, chunk_runs=chunk_runs, resume=resume, progress=progress)
