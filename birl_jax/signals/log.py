"""A signal session's log: written from a run, read back, replayed through the learner.

The log is JSON Lines. Its first line is the header ``{"format": "birl_jax.signals.session", "version": 1,
"task", "signals", "seed", "run", "config"}`` (``config``: the ``SignalsConfig`` fields); each later line is
one step ``{"t", "state", "action", "signal": [d floats], "meaning", "target"}``, every float exact (JSON's
shortest repr of a float32 widened to float64). Calibration steps are not logged: their signals are the
calibration's, not the learner's to replay.

A taught session's log (``birl-jax teach --task gridworld:5 --signals live:d=2``) has the same header
without truth plus ``"teach": {"source", "dim", "stream", "max_steps"}``, and one line per signal ``{"t",
"state", "action", "signal", "identified"}``: no meaning and no target (nobody knows them), and the goal the
learner had identified when it made the move (null before it was confident). Each line is written before the
learner learns its signal.

``replay_log`` reruns the learner over the logged signals with the run's key, so a session's replay ends
where its run ended, bit for bit.
"""

from __future__ import annotations

import dataclasses
import json
import math
from typing import Any, NamedTuple

import numpy as np

from birl_jax.configs import SignalsConfig
from birl_jax.families import SIGNALS
from birl_jax.paths import make_parent
from birl_jax.signals.worlds import WorldError, parse_world, world_digest

__all__ = ["LOG_FORMAT", "SignalsLog", "SignalsLogError", "read_log", "replay_log", "taught_header", "taught_step",
           "write_log"]

LOG_FORMAT = SIGNALS.log_format


class SignalsLogError(ValueError):
    """A log that cannot be read or replayed: ``file:line: field: problem`` (line 0: the file itself)."""

    def __init__(self, path, line: int, field: str, problem: str):
        self.path, self.line, self.field = str(path), line, field
        super().__init__(f"{path}:{line}: {field}: {problem}")


class SignalsLog(NamedTuple):
    """A read log: its header fields, its world and its steps' arrays (``T`` logged steps)."""

    task: str
    signals_spec: str
    seed: int
    run: int
    config: SignalsConfig
    states: np.ndarray  # [T] int32
    actions: np.ndarray  # [T] int32
    signals: np.ndarray  # [T, d] float32
    meanings: np.ndarray  # [T] int32
    world: Any = None  # the header's signals.worlds.World (None: parsed when replayed)
    path: str = "LOG"  # the file it was read from
    teach: dict | None = None  # a taught session's header object (its meanings are then -1: unknown)


def write_log(path: str, world, data, config: SignalsConfig, seed: int, result, run: int = 0) -> None:
    """Write run ``run``'s session (row 0 of ``result``, a ``runner.RunResult`` of the signals learner) to
    ``path``."""
    states, actions, rows = (part[0] for part in result.log)
    header = {"format": LOG_FORMAT, "version": 1, "task": world.spec, "signals": data.spec, "seed": seed, "run": run,
              "config": config.describe(), "inputs": {world.spec: world_digest(world)}}
    with open(make_parent(path), "x") as f:  # never over a file (the command refused one first)
        f.write(json.dumps(header) + "\n")
        for t in range(len(states)):
            if rows[t] < 0:  # a calibration step
                continue
            f.write(json.dumps({"t": t, "state": int(states[t]), "action": int(actions[t]),
                                "signal": [float(v) for v in data.signals[rows[t]]],
                                "meaning": int(result.info["meanings"][0, t]),
                                "target": int(result.info["target"][0, t])}) + "\n")


def _records(path: str) -> list[tuple[int, Any]]:
    """``(line number, JSON value)`` of each non-blank line of ``path``; a line that is not JSON is named."""
    try:
        with open(path, "rb") as f:
            raw = f.read().split(b"\n")
    except OSError as err:
        raise SignalsLogError(path, 0, "file", err.strerror or str(err)) from None
    records = []
    for number, line in enumerate(raw, start=1):
        if not line.strip():
            continue
        try:
            records.append((number, json.loads(line.decode("utf-8"))))
        except UnicodeDecodeError as err:
            raise SignalsLogError(path, number, "file", f"not UTF-8 text (byte {err.start} of the line)") from None
        except json.JSONDecodeError as err:
            raise SignalsLogError(path, number, "json", f"bad JSON: {err.msg} at column {err.colno}") from None
        except RecursionError:
            raise SignalsLogError(path, number, "json", "JSON nested too deep") from None
    if not records:
        raise SignalsLogError(path, 1, "header", "the file is empty")
    return records


def _is_int(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def taught_header(world, source, config: SignalsConfig, seed: int) -> dict:
    """The header of a taught session's log: ``source`` a ``live.SignalSource`` whose ``dim`` is known."""
    return {"format": LOG_FORMAT, "version": 1, "task": world.spec, "signals": source.spec, "seed": seed, "run": 0,
            "config": config.describe(), "inputs": {world.spec: world_digest(world)},
            "teach": {"source": source.kind, "dim": source.dim, "stream": source.stream, "max_steps": config.steps}}


def taught_step(t: int, state: int, action: int, signal, identified: int | None) -> dict:
    """One signal's line of a taught session's log (its floats as float32 widened: exact)."""
    return {"t": t, "state": state, "action": action, "signal": [float(v) for v in np.asarray(signal, np.float32)],
            "identified": identified}


def _teach_record(path: str, number: int, record, config: SignalsConfig) -> dict | None:
    """The header's ``teach`` object (None: a run's log), its fields checked."""
    teach = record.get("teach")
    if teach is None:
        return None
    from birl_jax.signals.live import MAX_DIM, SOURCES

    def require(ok: bool, field: str, problem: str) -> None:
        if not ok:
            raise SignalsLogError(path, number, f"teach.{field}", problem)

    require(isinstance(teach, dict), "teach", "must be a JSON object {source, dim, stream, max_steps}")
    require(teach.get("source") in SOURCES, "source", f"must be one of {', '.join(SOURCES)}, got "
            f"{teach.get('source')!r}")
    require(_is_int(teach.get("dim")) and 1 <= teach["dim"] <= MAX_DIM, "dim",
            f"must be an integer in 1..{MAX_DIM}, got {teach.get('dim')!r}")
    require(teach.get("stream") is None or isinstance(teach["stream"], str), "stream",
            f"must be a string or null, got {teach.get('stream')!r}")
    require(teach.get("max_steps") == config.steps, "max_steps",
            f"must be the config's steps ({config.steps}), got {teach.get('max_steps')!r}")
    require(config.calibration == 0, "source", "a taught session is self-calibrating (config.calibration 0)")
    return teach


def _header(path: str, number: int, record) -> tuple:
    """``(task, signals spec, seed, run, config, world, teach)`` of the header line; each bad field named."""
    def require(ok: bool, field: str, problem: str) -> None:
        if not ok:
            raise SignalsLogError(path, number, field, problem)

    require(number == 1 and isinstance(record, dict), "header", "line 1 must be the header, a JSON object")
    require(record.get("format") == LOG_FORMAT, "format", f"must be {LOG_FORMAT!r}, got {record.get('format')!r}")
    require(record.get("version") == 1, "version", f"must be 1, got {record.get('version')!r}")
    for field in ("task", "signals"):
        require(isinstance(record.get(field), str), field, f"must be a string, got {record.get(field)!r}")
    for field, default in (("seed", None), ("run", 0)):
        value = record.get(field, default)
        require(_is_int(value) and 0 <= value < 2**32, field, f"must be an integer in 0..2**32-1, got {value!r}")
    require(isinstance(record.get("config"), dict), "config", "must be a JSON object of SignalsConfig fields")
    try:
        config = SignalsConfig.from_dict(record["config"])
    except (TypeError, ValueError) as err:
        raise SignalsLogError(path, number, "config", str(err)) from None
    try:
        world = parse_world(record["task"])
    except WorldError as err:
        raise SignalsLogError(path, number, "task", str(err).removeprefix("--task: ")) from None
    inputs = record.get("inputs", {})
    require(isinstance(inputs, dict), "inputs", "must be a JSON object {spec: digest}")
    if inputs and record["task"] not in inputs:
        raise SignalsLogError(path, number, "task", f"{record['task']} is not the world the header's inputs name "
                              f"({', '.join(map(str, inputs))})")
    if record["task"] in inputs and inputs[record["task"]] != world_digest(world):
        raise SignalsLogError(path, number, "task", f"the world {record['task']} is not the one of the session "
                              "(its file changed since the log was written)")
    teach = _teach_record(path, number, record, config)
    return record["task"], record["signals"], record["seed"], record.get("run", 0), config, world, teach


def _step(path: str, number: int, record, world, meanings: int, dim: int | None, truth: bool = True) -> tuple:
    """``(t, state, action, signal, meaning)`` of a step line, each field of its type and in range (``truth``:
    the line has a meaning and a target, as a run's does; a taught session's has neither: meaning -1)."""
    from birl_jax.signals.datasets import MAX_ABS_SIGNAL

    if not isinstance(record, dict):
        raise SignalsLogError(path, number, "step", "must be a JSON object")
    bounds = {"t": None, "state": world.num_states, "action": world.num_actions}
    if truth:
        bounds.update(meaning=meanings, target=world.num_hypotheses)
    for field, bound in bounds.items():
        value = record.get(field)
        if not _is_int(value) or value < 0 or (bound is not None and value >= bound):
            allowed = "an integer >= 0" if bound is None else f"an integer in 0..{bound - 1}"
            raise SignalsLogError(path, number, field, f"must be {allowed}, got {value!r}")
    signal = record.get("signal")
    if not isinstance(signal, list) or not signal or (dim is not None and len(signal) != dim):
        size = f"{dim} numbers (as the first step's)" if dim is not None else "a non-empty list of numbers"
        raise SignalsLogError(path, number, "signal", f"must be {size}, got {str(signal)[:60]}")
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
               and abs(v) <= MAX_ABS_SIGNAL for v in signal):
        raise SignalsLogError(path, number, "signal", f"must hold finite numbers within +-{MAX_ABS_SIGNAL:g}, "
                              f"got {str(signal)[:60]}")
    return record["t"], record["state"], record["action"], signal, record["meaning"] if truth else -1


def _check_order(path: str, numbers: list[int], steps: list[tuple], world, first_t: int) -> None:
    """Steps in order, none missing or repeated, each move one the world makes from the logged state."""
    for i, (number, (t, state, *_)) in enumerate(zip(numbers, steps)):
        expected = first_t if i == 0 else steps[i - 1][0] + 1
        if t != expected:
            problem = "repeated" if i and t <= steps[i - 1][0] else "missing"
            raise SignalsLogError(path, number, "t", f"must be {expected} (steps in order, one per line), got {t}: "
                                  f"a step {problem} or out of order")
        if i:
            before, action = steps[i - 1][1], steps[i - 1][2]
            moved_to = int(world.next_state[before, action])
            if state != moved_to:
                raise SignalsLogError(path, number, "state", f"{state} is not where action {action} leads from "
                                      f"state {before} (line {numbers[i - 1]}): {moved_to} in {world.spec}")


def read_log(path: str, allow_empty: bool = False) -> SignalsLog:
    """The log at ``path``, every line validated against its header's world: ``SignalsLogError`` names the first
    bad one (``file:line: field: problem``). ``allow_empty``: a taught session's log of its header alone (a
    session that received no signal yet, to resume) is read, with no steps."""
    from birl_jax.signals.frames import num_meanings

    records = _records(path)
    task, spec, seed, run, config, world, teach = _header(path, *records[0])
    if len(records) == 1 and not (allow_empty and teach is not None):
        raise SignalsLogError(path, records[0][0] + 1, "step", "no step to replay")
    if teach is not None and len(records) - 1 > config.steps:
        raise SignalsLogError(path, records[-1][0], "t", f"the log holds {len(records) - 1} signals, more than its "
                              f"max_steps {config.steps}")
    steps, dim = [], None if teach is None else teach["dim"]
    for number, record in records[1:]:
        steps.append(_step(path, number, record, world, num_meanings(config.frame), dim, truth=teach is None))
        dim = len(steps[-1][3])
    numbers = [number for number, _ in records[1:]]
    _check_order(path, numbers, steps, world, config.calibration)
    if not steps:
        empty = np.zeros(0, np.int32)
        return SignalsLog(task, spec, seed, run, config, empty, empty, np.zeros((0, dim), np.float32), empty, world,
                          str(path), teach)
    _, states, actions, signals, meanings = zip(*steps)
    return SignalsLog(task, spec, seed, run, config, np.asarray(states, np.int32), np.asarray(actions, np.int32),
                      np.asarray(signals, np.float32), np.asarray(meanings, np.int32), world, str(path), teach)


def replay_log(log: SignalsLog) -> dict[str, Any]:
    """The learner rerun over a log with its run's key: ``{"steps", "best", "posterior", "log_lik",
    "confidence", "tasks_right", "tasks_wrong", "decoder_accuracy"}`` (``posterior`` and ``log_lik`` ``[H]``
    lists). A calibration session is refused: its calibration signals are not logged."""
    import jax

    from birl_jax.experiment import run_key
    from birl_jax.signals.datasets import SignalSet
    from birl_jax.signals.session import confidence_probs, make_signals_replay
    from birl_jax.tasks import parse_task

    if log.teach is not None:
        return _replay_taught(log)
    if log.config.calibration:
        raise SignalsLogError(log.path, 1, "config.calibration", "a calibration session (its calibration signals are "
                              "not logged); replay takes self-calibrating sessions")
    world = log.world if log.world is not None else parse_task(log.task)
    data = SignalSet(log.signals, log.meanings, log.signals_spec)
    replay = make_signals_replay(world, data, dataclasses.replace(log.config, steps=len(log.states)))
    key = jax.random.key_data(run_key(log.seed, log.run))
    state, (metrics, _) = jax.jit(replay)(key, log.states, log.actions, log.signals, log.meanings)
    scores = np.asarray(state.log_lik, np.float64)
    if not np.isfinite(scores).all():
        raise SignalsLogError(log.path, 0, "signal", f"the replayed log-likelihoods are not finite (hypothesis "
                              f"{int(np.flatnonzero(~np.isfinite(scores))[0])}): the logged signals overflow "
                              "the decoders")
    posterior = np.asarray(confidence_probs(state.log_lik, "normalized"), np.float64)
    best = int(np.argmax(scores))
    return {"steps": len(log.states), "best": best, "posterior": posterior.tolist(), "log_lik": scores.tolist(),
            "confidence": float(np.asarray(confidence_probs(state.log_lik, log.config.confidence_rule))[best]),
            "tasks_right": int(state.tasks_right), "tasks_wrong": int(state.tasks_wrong),
            "decoder_accuracy": float(metrics["decoder_accuracy"][-1])}


def _replay_taught(log: SignalsLog) -> dict[str, Any]:
    """A taught session's replay through the session's own programs (``live.replay_live``): the posterior it
    ended with, bit for bit, and the goals it identified and reached (``tasks``)."""
    import jax

    from birl_jax.experiment import run_key
    from birl_jax.signals.live import goal_posterior, make_live, replay_live, tasks_done

    live = make_live(log.world, log.teach["dim"], log.config)
    key_data = jax.random.key_data(run_key(log.seed, log.run))
    state, outcomes = replay_live(live, key_data, log.states, log.actions, log.signals)
    scores = np.asarray(state.log_lik, np.float64)
    if not np.isfinite(scores).all():
        raise SignalsLogError(log.path, 0, "signal", "the replayed log-likelihoods are not finite: the logged "
                              "signals overflow the decoders")
    move = jax.device_get(live.act(state, len(log.states), key_data))  # the beliefs the session showed last
    posterior = np.asarray(move.posterior, np.float64)
    goals = np.asarray(log.world.goals)
    return {"steps": len(log.states), "best": int(move.best), "posterior": posterior.tolist(),
            "log_lik": scores.tolist(), "confidence": float(move.confidence),
            "identified": int(goals[move.best]) if bool(move.confident) else None,
            "goal_posterior": goal_posterior(log.world, posterior).tolist(),
            "tasks": tasks_done(log.world, outcomes)}
