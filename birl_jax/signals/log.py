"""A signal session's log: written from a run, read back, replayed through the learner.

The log is JSON Lines. Its first line is the header ``{"format": "birl_jax.signals.session", "version": 1,
"task", "signals", "seed", "run", "config"}`` (``config``: the ``SignalsConfig`` fields); each later line is
one step ``{"t", "state", "action", "signal": [d floats], "meaning", "target"}``, every float exact (JSON's
shortest repr of a float32 widened to float64). Calibration steps are not logged: their signals are the
calibration's, not the learner's to replay.

``replay_log`` reruns the learner over the logged signals with the run's key, so a session's replay ends
where its run ended, bit for bit.
"""

from __future__ import annotations

import dataclasses
import json
from typing import Any, NamedTuple

import numpy as np

from birl_jax.configs import SignalsConfig
from birl_jax.families import SIGNALS
from birl_jax.paths import make_parent

__all__ = ["LOG_FORMAT", "SignalsLog", "SignalsLogError", "read_log", "replay_log", "write_log"]

LOG_FORMAT = SIGNALS.log_format


class SignalsLogError(ValueError):
    """A log that cannot be read or replayed (the message names the file and what is wrong)."""


class SignalsLog(NamedTuple):
    """A read log: its header fields and its steps' arrays (``T`` logged steps)."""

    task: str
    signals_spec: str
    seed: int
    run: int
    config: SignalsConfig
    states: np.ndarray  # [T] int32
    actions: np.ndarray  # [T] int32
    signals: np.ndarray  # [T, d] float32
    meanings: np.ndarray  # [T] int32


def write_log(path: str, world, data, config: SignalsConfig, seed: int, result, run: int = 0) -> None:
    """Write run ``run``'s session (row 0 of ``result``, a ``runner.RunResult`` of the signals learner) to
    ``path``."""
    states, actions, rows = (part[0] for part in result.log)
    header = {"format": LOG_FORMAT, "version": 1, "task": world.spec, "signals": data.spec, "seed": seed, "run": run,
              "config": config.describe()}
    with open(make_parent(path), "x") as f:  # never over a file (the command refused one first)
        f.write(json.dumps(header) + "\n")
        for t in range(len(states)):
            if rows[t] < 0:  # a calibration step
                continue
            f.write(json.dumps({"t": t, "state": int(states[t]), "action": int(actions[t]),
                                "signal": [float(v) for v in data.signals[rows[t]]],
                                "meaning": int(result.info["meanings"][0, t]),
                                "target": int(result.info["target"][0, t])}) + "\n")


def read_log(path: str) -> SignalsLog:
    """The log at ``path``; ``SignalsLogError`` naming the file for a header or a step it cannot read."""
    try:
        with open(path) as f:
            lines = [json.loads(line) for line in f if line.strip()]
    except (OSError, ValueError, RecursionError) as err:
        raise SignalsLogError(f"{path}: not a readable signal session log ({err})") from None
    if not lines or not isinstance(lines[0], dict):
        raise SignalsLogError(f"{path}: not a readable signal session log (no header line)")
    header, steps = lines[0], lines[1:]
    try:
        config = SignalsConfig.from_dict(header["config"])
        task, spec, seed, run = str(header["task"]), str(header["signals"]), int(header["seed"]), \
            int(header.get("run", 0))
    except (KeyError, TypeError, ValueError) as err:
        raise SignalsLogError(f"{path}: not a readable signal session header ({err})") from None
    if not steps:
        raise SignalsLogError(f"{path}: no step to replay")

    def column(name: str, dtype) -> np.ndarray:
        try:
            return np.asarray([step[name] for step in steps], dtype)
        except (KeyError, TypeError, ValueError) as err:
            raise SignalsLogError(f"{path}: a step's {name!r} cannot be read ({err!r})") from None

    return SignalsLog(task, spec, seed, run, config, column("state", np.int32), column("action", np.int32),
                      column("signal", np.float32), column("meaning", np.int32))


def replay_log(log: SignalsLog) -> dict[str, Any]:
    """The learner rerun over a log with its run's key: ``{"steps", "best", "posterior", "log_lik",
    "confidence", "tasks_right", "tasks_wrong", "decoder_accuracy"}`` (``posterior`` and ``log_lik`` ``[H]``
    lists). A calibration session is refused: its calibration signals are not logged."""
    import jax

    from birl_jax.experiment import run_key
    from birl_jax.signals.datasets import SignalSet
    from birl_jax.signals.session import confidence_probs, make_signals_replay
    from birl_jax.tasks import parse_task

    if log.config.calibration:
        raise SignalsLogError("a calibration session (its calibration signals are not logged); replay takes "
                              "self-calibrating sessions")
    world = parse_task(log.task)
    data = SignalSet(log.signals, log.meanings, log.signals_spec)
    replay = make_signals_replay(world, data, dataclasses.replace(log.config, steps=len(log.states)))
    key = jax.random.key_data(run_key(log.seed, log.run))
    state, (metrics, _) = jax.jit(replay)(key, log.states, log.actions, log.signals, log.meanings)
    scores = np.asarray(state.log_lik, np.float64)
    posterior = np.asarray(confidence_probs(state.log_lik, "normalized"), np.float64)
    best = int(np.argmax(scores))
    return {"steps": len(log.states), "best": best, "posterior": posterior.tolist(), "log_lik": scores.tolist(),
            "confidence": float(np.asarray(confidence_probs(state.log_lik, log.config.confidence_rule))[best]),
            "tasks_right": int(state.tasks_right), "tasks_wrong": int(state.tasks_wrong),
            "decoder_accuracy": float(metrics["decoder_accuracy"][-1])}
