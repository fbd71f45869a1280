"""Sweeps that survive: conditions x runs in chunks, each written as it finishes; resume, merge.

A sweep runs every (profile, strategy) condition over runs
``first_run .. first_run + runs - 1``. Its folder holds:

- ``config.json``: the resolved configuration, written before any work. Its
  ``identity`` fields (everything that changes a number) are what ``resume``
  and ``merge`` compare.
- ``chunks/c{condition:03d}_r{lo:06d}-{hi:06d}.npz``: the metrics of runs
  ``lo .. hi - 1`` of one condition (``[runs, steps + 1]`` each), their
  interaction logs (``log_states``, ``log_actions``, ``log_utterances``) and
  the learner's step diagnostics (``info_`` + each ``StepInfo`` field, e.g.
  ``info_ess_reward``), each ``[runs, steps]``; each file written atomically (a
  temporary file, then a rename) as soon as it is computed, so a sweep killed
  at any moment loses at most the chunks in flight. ``read_diagnostics``
  assembles the logs and diagnostics, so a lock-in can be studied without a rerun.
- ``.lock``: held (``fcntl.flock``) by the sweep writing the folder, with its process id and host; a second
  writer is refused naming them, and a lock left by a process that died is taken over (said on stderr).
- ``metrics.npz`` (one array ``[conditions, runs, steps + 1]`` per metric) and
  ``conditions.json``, assembled from the chunk files at the end, so a resumed
  sweep and an uninterrupted one write the same bytes.

Work goes chunk by chunk, all conditions of a run range before the next range,
so a partial sweep covers every condition. On several processes
(``jax.distributed``) every chunk is one program over the devices of all
hosts; each process writes the rows its devices computed.
"""

from __future__ import annotations

import contextlib
import dataclasses
import fcntl
import hashlib
import json
import os
import re
import socket
import sys
import time
import zipfile
from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import jax
import numpy as np

from birl_jax.experiment import RunConfig, describe, upgrade_description
from birl_jax.families import PARTICLE, Family, FamilyError, family_of_config, family_of_sweep
from birl_jax.learner import Learner, StepInfo
from birl_jax.metrics import METRIC_NAMES
from birl_jax.paths import read_npz
from birl_jax.runner import Runner, make_runner, run_local
from birl_jax.teacher import pure_mixture

__all__ = ["ConditionWork", "LOG_NAMES", "SweepError", "check_sweep", "differing_fields", "input_digest",
           "merge_sweeps", "read_chunks", "read_diagnostics", "read_partial", "read_sweep", "run_conditions",
           "run_sweep", "sweep_conditions", "sweep_identity", "write_metrics"]

LOG_NAMES = PARTICLE.log_names

# config.json keys that describe the machine or the invocation, not the numbers.
_NOT_IDENTITY = ("chunk_runs", "versions", "device", "devices", "processes", "wall_time_s", "resumed",
                "merged_from")
_FINAL = "info_final_"  # the chunk arrays of a run's final belief ([runs, ...], not per step)
_CHUNK = re.compile(r"c(\d{3})_r(\d{6})-(\d{6})\.npz")
LOCK_NAME = ".lock"


class SweepError(ValueError):
    """A sweep folder that cannot be used as asked (its message names the fields or files)."""


def sweep_conditions(config: dict[str, Any]) -> list[dict]:
    """The conditions a sweep's ``config.json`` lists (a particle sweep written before they were listed: its
    profiles x strategies, profiles outermost)."""
    if "conditions" in config:
        return config["conditions"]
    known = list(config["run_config"].get("known", []))
    return [{"profile": p, "strategy": s, "known": known} for p in config["profiles"] for s in config["strategies"]]


def sweep_identity(config: dict[str, Any]) -> dict[str, Any]:
    """The fields of a sweep's ``config.json`` that determine its numbers, in today's form: its ``run_config``
    upgraded (``experiment.upgrade_description``), and the ``kind`` and ``conditions`` of a particle sweep
    written before sweeps recorded them."""
    identity = {key: value for key, value in config.items() if key not in _NOT_IDENTITY}
    if "kind" not in identity and "profiles" in identity:
        identity = {"kind": "particle", **identity}
    if "conditions" not in identity and "profiles" in identity and "run_config" in identity:
        identity["conditions"] = sweep_conditions(identity)
    if "run_config" in identity:
        try:
            identity["run_config"] = upgrade_description(identity["run_config"])
        except ValueError as err:
            raise SweepError(str(err)) from None
    return identity


def differing_fields(a: Any, b: Any, prefix: str = "") -> list[str]:
    """Dotted paths where two JSON-like values differ, e.g. ``["run_config.learner.n_reward"]``."""
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for key in sorted(set(a) | set(b)):
            path = f"{prefix}.{key}" if prefix else key
            if key not in a or key not in b:
                out.append(path)
            else:
                out.extend(differing_fields(a[key], b[key], path))
        return out
    return [] if a == b else [prefix or "(value)"]


def input_digest(*arrays: np.ndarray) -> str:
    """The SHA-256 of arrays' contents (dtype, shape and bytes): an input file named by what it holds, so that a
    sweep's ``inputs`` (``{spec: digest}``) tell on ``--resume`` a file changed at the same path."""
    digest = hashlib.sha256()
    for array in arrays:
        array = np.ascontiguousarray(array)
        digest.update(f"{array.dtype.str}{array.shape}".encode())
        digest.update(array.tobytes())
    return digest.hexdigest()


def _changed_inputs(stored: dict, identity: dict) -> list[str]:
    """The inputs (specs) whose digest differs between a stored sweep and this one (both must list them)."""
    before, now = stored.get("inputs"), identity.get("inputs")
    if not isinstance(before, dict) or not isinstance(now, dict):
        return []
    return [spec for spec in now if spec in before and before[spec] != now[spec]]


def _describe_difference(stored: dict, new: dict, fields: list[str]) -> str:
    def value(config, path):
        for part in path.split("."):
            if not isinstance(config, dict) or part not in config:
                return "(absent)"
            config = config[part]
        text = json.dumps(config)
        return text if len(text) <= 80 else text[:77] + "..."

    shown = "; ".join(f"{path}: {value(stored, path)} there, {value(new, path)} here" for path in fields[:4])
    return shown + (f"; and {len(fields) - 4} more fields" if len(fields) > 4 else "")


def _atomic_write(path: str, write: Callable, binary: bool = False) -> None:
    """Write through a temporary file in the same folder, fsync, then rename over ``path``."""
    tmp = f"{path}.tmp{os.getpid()}"
    with open(tmp, "wb" if binary else "w") as f:
        write(f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _sync(name: str) -> None:
    """A barrier over all processes (nothing on one process)."""
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        multihost_utils.sync_global_devices(name)


def _chunk_path(out: str, condition: int, lo: int, hi: int) -> str:
    return os.path.join(out, "chunks", f"c{condition:03d}_r{lo:06d}-{hi:06d}.npz")


def _readable_chunk(path: str) -> bool:
    """Whether a chunk file opens, every array of it loads (a truncated file, or one holding an object array,
    does not) and it holds its run indices."""
    try:
        with np.load(path, allow_pickle=False) as chunk:
            loaded = [chunk[name] for name in chunk.files]
            return chunk["run_indices"].ndim == 1 and chunk["condition"].ndim == 0 and all(
                array.dtype.kind in "biuf" for array in loaded)
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):
        return False


def _finished_runs(out: str) -> dict[int, set[int]]:
    """Run indices of each condition that have a readable chunk file (a damaged one is set aside as
    ``NAME.damaged``, kept, and its runs redone)."""
    done: dict[int, set[int]] = {}
    folder = os.path.join(out, "chunks")
    for name in sorted(os.listdir(folder)) if os.path.isdir(folder) else []:
        match = _CHUNK.fullmatch(name)
        if match:
            if not _readable_chunk(os.path.join(folder, name)):
                if jax.process_index() == 0:
                    os.replace(os.path.join(folder, name), os.path.join(folder, f"{name}.damaged"))
                    print(f"birl-jax sweep: {os.path.join(folder, name)} is damaged (it cannot be read): kept as "
                          f"{name}.damaged, its runs redone", file=sys.stderr)
                continue
            condition, lo, hi = map(int, match.groups())
            done.setdefault(condition, set()).update(range(lo, hi))
    return done


def _contiguous(rows: np.ndarray) -> list[tuple[int, int]]:
    """Sorted positions as ``[(lo, hi), ...]`` half-open ranges."""
    ranges = []
    for row in np.sort(rows):
        if ranges and ranges[-1][1] == row:
            ranges[-1][1] = row + 1
        else:
            ranges.append([int(row), int(row) + 1])
    return [tuple(r) for r in ranges]


def _machine() -> dict[str, Any]:
    import birl_jax

    return {
        "versions": {"birl_jax": birl_jax.__version__, "jax": jax.__version__, "numpy": np.__version__},
        "device": str(jax.devices()[0]),
        "devices": jax.device_count(),
        "processes": jax.process_count(),
    }


def resolved_learner(learner: Learner | None) -> dict[str, str]:
    """What the learner's ``auto`` settings resolved to (part of a sweep's identity: a version that resolves
    them otherwise computes other numbers, and its chunks must not be mixed with these on ``--resume``);
    nothing for a runner of another learner family (``runner.runner_of``)."""
    if learner is None or learner.spec is None:
        return {}
    return {"coupling": learner.spec.coupling, "reward_scoring": learner.spec.reward_scoring}


def strategy_runners(task, config: RunConfig, strategies: Sequence[str]) -> dict[str, Runner]:
    """One runner per query strategy, sharing one learner (resolved and built once)."""
    runners: dict[str, Runner] = {}
    for strategy in strategies:
        learner = next(iter(runners.values())).learner if runners else None
        runners[strategy] = make_runner(task, dataclasses.replace(config, strategy=strategy), learner=learner)
    return runners


def run_sweep(task, config: RunConfig, profiles: Sequence[int], strategies: Sequence[str], *, runs: int,
              seed: int, out: str, first_run: int = 0, chunk_runs: int | None = None, resume: bool = False,
              progress: Callable[[int, int], None] | None = None,
              make_runners: Callable = None) -> tuple[dict[str, np.ndarray], list[dict]]:
    """Run (or resume) a sweep of the particle learner into the folder ``out``; return its ``(metrics, conditions)``.

    Args:
      config: the run configuration; ``config.strategy`` is replaced per condition,
        ``config.batch_runs=None`` is resolved (and recorded) here.
      chunk_runs: runs per program and per chunk file; default: the stored
        value on resume, else ``runner.multiple * ceil(16 / runner.multiple)``.
      resume: continue the sweep already in ``out`` (redo only missing chunks);
        without it a folder that holds a sweep is refused.
      progress: ``progress(runs_done, runs_total)``, called on process 0 after every chunk.
      make_runners: ``(task, config, strategies) -> {strategy: Runner}``; default ``strategy_runners``.

    Raises:
      SweepError: before any work, if ``out`` holds a sweep and ``resume`` is
        off, or holds a sweep with another identity (the differing fields named).
    """
    conditions = [{"profile": int(p), "strategy": s, "known": list(config.known)} for p in profiles
                  for s in strategies]
    runners = (make_runners or strategy_runners)(task, config, strategies)
    first = next(iter(runners.values()))
    config = dataclasses.replace(first.config, strategy=config.strategy)
    identity = {"task": task.spec, "profiles": [int(p) for p in profiles],
                "strategies": list(strategies), "conditions": conditions, "first_run": first_run, "runs": runs,
                "steps": config.steps, "seed": seed, "run_config": describe(config),
                "resolved": resolved_learner(first.learner)}
    work = [ConditionWork(runners[c["strategy"]], pure_mixture(c["profile"])) for c in conditions]
    metrics = run_conditions(out, PARTICLE, identity, work, chunk_runs=chunk_runs, resume=resume, progress=progress)
    return metrics, conditions


class ConditionWork(NamedTuple):
    """One condition of a sweep: its runner and its run inputs (any pytree of its family's, ``runner.run_batch``)."""

    runner: Runner
    inputs: Any = ()


def run_conditions(out: str, family: Family, identity: dict[str, Any], work: Sequence[ConditionWork], *,
                   chunk_runs: int | None = None, resume: bool = False,
                   progress: Callable[[int, int], None] | None = None) -> dict[str, np.ndarray]:
    """Run (or resume) the runs of every condition into ``out`` in chunks; return the family's metrics
    ``[conditions, runs, steps + 1]`` (its ``metric_names``). The one sweep loop of every learner family.

    ``family``: the runs' learner family (``families``): its metric and log names name the chunks' arrays,
    its ``kind`` is written in ``config.json``. ``identity``: what makes the numbers, stored in ``config.json``
    and compared on ``--resume``; it holds the ``conditions`` (one per ``work`` entry), ``first_run``, ``runs``,
    ``steps`` and ``seed``. Each chunk file keeps a condition's metrics, its log (the family's ``log_names``)
    and its diagnostics (``info_`` + each ``info`` field).

    Raises:
      SweepError: before any work, if ``out`` holds a sweep and ``resume`` is off, or one of another identity,
        or another sweep is writing it.
    """
    with _writer_lock(out):
        return _run_conditions(out, family, {"kind": family.kind, **identity}, work, chunk_runs, resume, progress)


@contextlib.contextmanager
def _writer_lock(out: str):
    """``out`` held by this sweep while it writes (process 0 holds ``out/.lock`` for all of a multi-process
    sweep): a second writer is refused naming the holder; a lock whose holder died (the kernel released it, its
    note stayed) is taken over, said."""
    if jax.process_index() != 0:
        yield
        return
    os.makedirs(out, exist_ok=True)
    with open(os.path.join(out, LOCK_NAME), "a+") as handle:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            handle.seek(0)
            holder = handle.read().strip() or "a process that has just started"
            raise SweepError(f"--out: {out} is being written by another sweep ({holder}); wait for it to end, "
                             "or choose another folder") from None
        handle.seek(0)
        previous = handle.read().strip()
        if previous:
            print(f"birl-jax sweep: {out} was held by a sweep that did not end ({previous}): taken over",
                  file=sys.stderr)
        handle.truncate(0)
        handle.write(f"pid {os.getpid()} on {socket.gethostname()}, since {time.strftime('%Y-%m-%d %H:%M:%S')}")
        handle.flush()
        try:
            yield
        finally:
            handle.truncate(0)  # ended: no note for the next writer (the kernel releases the lock on close)
            handle.flush()


def _run_conditions(out: str, family: Family, identity: dict[str, Any], work: Sequence[ConditionWork],
                    chunk_runs: int | None, resume: bool, progress: Callable[[int, int], None] | None):
    """``run_conditions``' work, with the folder held."""
    first_run, runs = identity["first_run"], identity["runs"]
    stored, chunk_runs = _check_folder(out, identity, resume, chunk_runs, work[0].runner.multiple)
    document = {**identity, "chunk_runs": chunk_runs, **_machine()}
    start_time = time.perf_counter()
    _prepare_folder(out, document if stored is None else None)
    pending = _pending_chunks(out, len(work), first_run, runs, chunk_runs)
    total = runs * len(work)
    finished = total - sum(hi - lo for _, lo, hi in pending)
    _report(progress, finished, total)
    last_use = {id(work[c].runner): i for i, (c, _, _) in enumerate(pending)}  # conditions may share a runner
    for i, (c, lo, hi) in enumerate(pending):
        chunk_start = time.perf_counter()
        rows, metrics, log, info = run_local(work[c].runner, identity["seed"], np.arange(lo, hi), work[c].inputs,
                                             with_info=True)
        per_run = {**metrics, **dict(zip(family.log_names, log)), **{f"info_{k}": v for k, v in info.items()}}
        _write_chunks(out, c, lo, rows, per_run, time.perf_counter() - chunk_start)
        if i == last_use[id(work[c].runner)] and hasattr(work[c].runner.program, "clear_cache"):
            work[c].runner.program.clear_cache()  # its programs are done: free their code (a 40-condition
            # sweep, 77 programs alive, ran out of LLVM's code memory: "Unable to allocate section memory")
        finished += hi - lo
        _report(progress, finished, total)
    _sync("birl_jax.sweep.computed")
    result = read_chunks(out, len(work), first_run, runs, identity["steps"], family.metric_names)
    if jax.process_index() == 0:
        _write_sweep(out, result, identity["conditions"],
                     {**document, "wall_time_s": round(time.perf_counter() - start_time, 1),
                      "resumed": stored is not None})
    _sync("birl_jax.sweep.written")
    return result


def _report(progress: Callable[[int, int], None] | None, finished: int, total: int) -> None:
    """``progress(finished, total)`` on process 0, if asked for."""
    if progress is not None and jax.process_index() == 0:
        progress(finished, total)


def _holds_results(out: str) -> bool:
    """Whether a sweep folder holds a chunk file (readable or set aside as damaged) or its ``metrics.npz``."""
    folder = os.path.join(out, "chunks")
    chunks = os.listdir(folder) if os.path.isdir(folder) else []
    return os.path.exists(os.path.join(out, "metrics.npz")) or any(
        _CHUNK.fullmatch(name.removesuffix(".damaged")) for name in chunks)


def _check_folder(out: str, identity: dict, resume: bool, chunk_runs: int | None, multiple: int):
    """``(stored config or None, chunk_runs)``; refuses a sweep folder without ``resume`` or of another identity.

    A folder with a ``config.json`` but no chunk file and no ``metrics.npz`` is a start that failed before its
    first chunk (a crash while compiling, say): it holds nothing to keep, so the retry starts afresh."""
    config_path = os.path.join(out, "config.json")
    stored = None
    if os.path.exists(config_path) and not _holds_results(out):
        print(f"birl-jax sweep: {out} holds a config.json but no chunk yet (a start that failed): starting afresh",
              file=sys.stderr)
    elif os.path.exists(config_path):
        with open(config_path) as f:
            stored = json.load(f)
        if not resume:
            raise SweepError(f"--out: {out} already holds a sweep (config.json); pass --resume to continue it, "
                             "or choose another folder")
        changed = _changed_inputs(stored, identity)
        if changed:
            raise SweepError(f"--resume: {', '.join(changed)} changed since the sweep in {out} began (its content's "
                             "SHA-256 differs): its runs would mix two inputs; sweep into another folder")
        fields = differing_fields(sweep_identity(stored), identity)
        if fields:
            raise SweepError(f"--resume: the sweep in {out} has another configuration: "
                             f"{_describe_difference(stored, identity, fields)}")
        if chunk_runs is not None and chunk_runs != stored.get("chunk_runs"):
            raise SweepError(f"--resume: chunk_runs: {stored.get('chunk_runs')} there, {chunk_runs} here "
                             "(leave --chunk-runs out to use the stored value)")
        chunk_runs = stored.get("chunk_runs")
    if chunk_runs is None:
        chunk_runs = multiple * -(-16 // multiple)
    return stored, chunk_runs


def _prepare_folder(out: str, document: dict | None) -> None:
    """Make ``out/chunks``, drop torn temporary files, write ``config.json`` (when ``document``), on process 0."""
    _sync("birl_jax.sweep.checked")  # every process has read the folder before process 0 writes to it
    if jax.process_index() == 0:
        os.makedirs(os.path.join(out, "chunks"), exist_ok=True)
        for name in os.listdir(os.path.join(out, "chunks")):
            if ".tmp" in name:  # a write cut short by a kill
                os.remove(os.path.join(out, "chunks", name))
        if document is not None:
            _atomic_write(os.path.join(out, "config.json"), lambda f: json.dump(document, f, indent=1, allow_nan=False))
    _sync("birl_jax.sweep.start")


def _pending_chunks(out: str, num_conditions: int, first_run: int, runs: int, chunk_runs: int):
    """The ``(condition, lo, hi)`` chunks without a file, run range by run range, the same on every process."""
    done = _finished_runs(out)
    ranges = [(lo, min(lo + chunk_runs, first_run + runs)) for lo in range(first_run, first_run + runs, chunk_runs)]
    work = [(c, lo, hi) for lo, hi in ranges for c in range(num_conditions)]
    pending = [(c, lo, hi) for c, lo, hi in work if not set(range(lo, hi)) <= done.get(c, set())]
    if jax.process_count() > 1:  # every process must run the same programs in the same order
        from jax.experimental import multihost_utils

        multihost_utils.assert_equal(np.asarray([len(pending), sum(lo for _, lo, _ in pending)]),
                                     "processes see different finished chunks in the shared folder")
    _sync("birl_jax.sweep.planned")
    return pending


def _write_chunks(out: str, condition: int, lo: int, rows: np.ndarray, per_run: dict, seconds: float) -> None:
    """One chunk file per contiguous range of the rows this process computed (``rows`` relative to ``lo``)."""
    for a, b in _contiguous(rows):
        arrays = {name: value[(rows >= a) & (rows < b)] for name, value in per_run.items()}
        arrays.update(run_indices=np.arange(lo + a, lo + b), condition=np.int32(condition),
                      seconds=np.float64(seconds))
        _atomic_write(_chunk_path(out, condition, lo + a, lo + b), lambda f, arrays=arrays: np.savez(f, **arrays),
                      binary=True)


def write_metrics(out: str, metrics: dict[str, np.ndarray]) -> None:
    """A sweep's ``metrics.npz``, written atomically."""
    # Compressed: the full experiment's metrics are 15 MB raw, about 1.5 MB deflated, and are committed with the docs.
    _atomic_write(os.path.join(out, "metrics.npz"), lambda f: np.savez_compressed(f, **metrics), binary=True)


def _write_sweep(out: str, metrics: dict[str, np.ndarray], conditions: list[dict], config: dict) -> None:
    """A finished sweep's three files, each written atomically."""
    write_metrics(out, metrics)
    _atomic_write(os.path.join(out, "conditions.json"), lambda f: json.dump(conditions, f, indent=1, allow_nan=False))
    _atomic_write(os.path.join(out, "config.json"), lambda f: json.dump(config, f, indent=1, allow_nan=False))


def read_chunks(out: str, num_conditions: int, first_run: int, runs: int, steps: int,
                names: Sequence[str] = METRIC_NAMES) -> dict[str, np.ndarray]:
    """Assemble the chunk files of a sweep into ``[conditions, runs, width]`` arrays, one per name.

    ``width`` is ``steps + 1`` for the metrics, ``steps`` for the logs and diagnostics; the final
    beliefs (``info_final_*``) keep their own trailing shape.
    """
    result: dict[str, np.ndarray] = {}
    filled = np.zeros((num_conditions, runs), bool)
    folder = os.path.join(out, "chunks")
    for name in sorted(os.listdir(folder)):
        match = _CHUNK.fullmatch(name)
        if not match:
            continue
        if not _readable_chunk(os.path.join(folder, name)):
            raise SweepError(f"{out}: chunk {name} is damaged (it cannot be read); rerun with --resume to redo it")
        with np.load(os.path.join(folder, name)) as chunk:
            c = int(chunk["condition"])
            rows = chunk["run_indices"] - first_run
            keep = (rows >= 0) & (rows < runs)
            missing = [key for key in names if key not in chunk.files]
            if missing:
                raise SweepError(f"{out}: chunk {name} has no {', '.join(missing)} (written by an older version)")
            for key in names:
                value = chunk[key]
                if not key.startswith(_FINAL) and value.shape[1] not in (steps, steps + 1):
                    raise SweepError(f"{out}: chunk {name} holds {value.shape[1]} steps of {key}, not {steps}")
                if key not in result:
                    fill = np.nan if np.issubdtype(value.dtype, np.floating) else 0
                    result[key] = np.full((num_conditions, runs, *value.shape[1:]), fill, value.dtype)
                result[key][c, rows[keep]] = value[keep]
            filled[c, rows[keep]] = True
    if not filled.all():
        c, r = np.argwhere(~filled)[0]
        raise SweepError(f"{out}: {int((~filled).sum())} (condition, run) pairs have no chunk file, "
                         f"e.g. condition {c} run {first_run + r}; rerun with --resume")
    return result


def read_diagnostics(folder: str, names: Sequence[str] | None = None) -> dict[str, np.ndarray]:
    """A sweep's interaction logs and learner diagnostics from its chunk files, each ``[conditions, runs, steps]``.

    Keys (``names``, default all): ``log_states``, ``log_actions``, ``log_utterances``, ``info_`` + each
    ``StepInfo`` field (``info_log_predictive``, ``info_ess_reward``, ...), and the learner's
    final belief (``info_final_profile`` ``[conditions, runs]``, ``info_final_table`` and
    ``info_final_task_<field>`` ``[conditions, runs, ...]``; ``experiment.final_belief``).
    """
    try:
        with open(os.path.join(folder, "config.json")) as f:
            config = json.load(f)
    except (OSError, ValueError) as err:
        raise SweepError(f"cannot read a sweep in {folder}: {err}") from None
    num_conditions = len(sweep_conditions(config))
    chunks = sorted(name for name in os.listdir(os.path.join(folder, "chunks")) if _CHUNK.fullmatch(name)) \
        if os.path.isdir(os.path.join(folder, "chunks")) else []
    if names is not None:
        return read_chunks(folder, num_conditions, config["first_run"], config["runs"], config["steps"], names)
    names = (*LOG_NAMES, *(f"info_{name}" for name in StepInfo._fields))
    if chunks:
        with np.load(os.path.join(folder, "chunks", chunks[0])) as chunk:
            names += tuple(key for key in chunk.files if key.startswith(_FINAL))
    return read_chunks(folder, num_conditions, config["first_run"], config["runs"], config["steps"], names)


def impossible_steps(folder: str) -> int | None:
    """How many steps a sweep's learners dropped as impossible (``StepInfo.impossible``), from its chunk files;
    None where they cannot say (a merged or copied sweep may hold only ``metrics.npz``)."""
    chunks = os.path.join(folder, "chunks")
    if not os.path.isdir(chunks) or not any(_CHUNK.fullmatch(name) for name in os.listdir(chunks)):
        return None  # no chunk file (a folder of metrics.npz alone, or a hand-made one)
    try:
        return int(read_diagnostics(folder, ("info_impossible",))["info_impossible"].sum())
    except SweepError:  # a damaged or older chunk: the count is unknown (``--resume`` names and redoes it)
        return None


def read_partial(folder: str, names: Sequence[str] | None = None) -> tuple[dict[str, np.ndarray], list[dict],
                                                                           dict, np.ndarray]:
    """``(metrics [conditions, runs, steps + 1], conditions, config, run indices)`` of a sweep, finished or not:
    its ``metrics.npz`` once assembled, else its chunk files, keeping the runs that have one in every condition
    (so a running sweep reads as a smaller one) and the ``names`` every chunk holds (default: its family's
    ``metric_names``)."""
    if os.path.exists(os.path.join(folder, "metrics.npz")):  # finished: its own files
        metrics, conditions, config = read_sweep(folder)
        first = config.get("first_run", 0)
        return metrics, conditions, config, np.arange(first, first + next(iter(metrics.values())).shape[1])
    try:
        with open(os.path.join(folder, "config.json")) as f:
            config = json.load(f)
        conditions = sweep_conditions(config)
        if names is None:
            names = family_of_config(config, folder).metric_names
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise SweepError(f"cannot read a sweep in {folder}: not a finished sweep, nor a running one ({err!r})") \
            from None
    by_condition: list[dict[int, dict]] = [{} for _ in conditions]
    for name in sorted(os.listdir(os.path.join(folder, "chunks"))) if os.path.isdir(os.path.join(folder, "chunks")) \
            else []:
        if _CHUNK.fullmatch(name) and _readable_chunk(os.path.join(folder, "chunks", name)):  # one being written: not yet
            with np.load(os.path.join(folder, "chunks", name)) as chunk:
                held = [key for key in names if key in chunk.files]
                for i, run in enumerate(chunk["run_indices"]):
                    by_condition[int(chunk["condition"])][int(run)] = {key: chunk[key][i] for key in held}
    runs = sorted(set.intersection(*(set(d) for d in by_condition))) if by_condition else []
    if not runs:
        return {}, conditions, config, np.zeros(0, np.int64)
    present = set.intersection(*(set(d[r]) for d in by_condition for r in runs))  # an older chunk lacks some
    metrics = {key: np.stack([np.stack([d[r][key] for r in runs]) for d in by_condition]) for key in sorted(present)}
    return metrics, conditions, config, np.asarray(runs, np.int64)


def _read_json(path: str):
    with open(path, "rb") as f:
        return json.load(f)


def read_sweep(folder: str, with_config: bool = True) -> tuple[dict[str, np.ndarray], list[dict], dict | None]:
    """A finished sweep's ``(metrics, conditions, config)``; ``config`` is None without ``with_config``."""
    def read(name, load):
        try:
            return load(os.path.join(folder, name))
        except (OSError, ValueError) as err:
            raise SweepError(f"cannot read a sweep in {folder}: not a finished sweep, or {name} is damaged "
                             f"({err})") from None

    metrics = read("metrics.npz", read_npz)
    conditions = read("conditions.json", _read_json)
    config = read("config.json", _read_json) if with_config or os.path.exists(os.path.join(folder, "config.json")) \
        else None
    check_sweep(metrics, conditions, folder, config)
    return metrics, conditions, config if with_config else None


def check_sweep(metrics: dict[str, np.ndarray], conditions, folder: str, config: dict | None) -> None:
    """Refuse, in one line naming the file and the array, a sweep whose files disagree (``conditions.json`` and
    ``metrics.npz`` of different sweeps or families) or whose ``metrics.npz`` is not one real ``[conditions,
    runs, steps + 1]`` table within its family's bounds (``Family.metric_bounds``): a damaged or mixed folder is
    named, never tabulated as a result."""
    try:
        family = family_of_config(config, folder) if config is not None else family_of_sweep(folder)
    except FamilyError as err:
        raise SweepError(str(err)) from None
    counts = {name: value.shape[0] if value.ndim else 0 for name, value in metrics.items()}
    if not isinstance(conditions, list) or any(count != len(conditions) for count in counts.values()):
        listed = (f"{len(conditions)} condition" + ("" if len(conditions) == 1 else "s")) if isinstance(conditions, list) \
            else "no list of conditions"
        raise SweepError(f"{folder}: conditions.json lists {listed} but metrics.npz holds "
                         f"{', '.join(map(str, sorted(set(counts.values()))))}: the files disagree")
    foreign = sorted(set(metrics) - set(family.metric_names))
    if foreign or not metrics:
        def some(names) -> str:
            return ", ".join(names[:3]) + (f" and {len(names) - 3} more" if len(names) > 3 else "")

        raise SweepError(f"{folder}: metrics.npz holds {some(foreign) or 'no array'}, not a {family.kind} sweep's "
                         f"metrics ({some(family.metric_names)}; config.json's kind): the files disagree")
    for i, condition in enumerate(conditions):
        lacking = [key for key in family.condition_keys if not isinstance(condition, dict) or key not in condition]
        if lacking:
            raise SweepError(f"{folder}: conditions.json's condition {i} has no {', '.join(lacking)}, as every "
                             f"{family.kind} sweep's has: the files disagree")
    _check_metric_values(metrics, folder, family)


def _check_metric_values(metrics: dict[str, np.ndarray], folder: str, family) -> None:
    shapes = {value.shape for value in metrics.values()}
    if len(shapes) > 1 or any(len(shape) != 3 for shape in shapes):
        raise SweepError(f"{folder}: metrics.npz's arrays must share one [conditions, runs, steps + 1] shape, got "
                         + ", ".join(f"{name} {value.shape}" for name, value in sorted(metrics.items())))
    for name, low, high, nan_allowed in family.metric_bounds:
        value = metrics.get(name)
        if value is None:
            continue
        if value.dtype.kind not in "iuf":
            raise SweepError(f"{folder}: metrics.npz: {name} must hold real numbers, got {value.dtype}")
        value = value.astype(np.float64)
        outside = np.isinf(value) | (~np.isnan(value) & ((value < low - 1e-5) | (value > high + 1e-5)))
        if not nan_allowed:
            outside |= np.isnan(value)
        if outside.any():
            where = tuple(int(i) for i in np.argwhere(outside)[0])
            raise SweepError(f"{folder}: metrics.npz: {name}{list(where)} is {float(value[where])!r}, outside its "
                             f"bounds {low:g}..{high:g}{' (or NaN)' if nan_allowed else ''}: the file is damaged")


def merge_sweeps(folders: Sequence[str], out: str) -> tuple[dict[str, np.ndarray], list[dict], dict[str, Any]]:
    """Combine finished sweeps over disjoint, adjacent run ranges into one sweep in ``out``.

    Their configurations must agree except for ``first_run`` and ``runs``; the
    result is what one sweep over the union of the ranges writes.
    """
    if len(folders) < 2:
        raise SweepError("merge: give at least two sweep folders")
    if any(os.path.abspath(out) == os.path.abspath(folder) for folder in folders):
        raise SweepError(f"--out: {out} is one of the sweeps merged; write the merge to a new folder")
    held = [name for name in ("config.json", "metrics.npz") if os.path.exists(os.path.join(out, name))]
    if held:
        raise SweepError(f"--out: {out} already holds a sweep ({', '.join(held)}); write the merge to a new folder")
    sweeps = sorted((read_sweep(folder) + (folder,) for folder in folders), key=lambda s: s[2].get("first_run", 0))
    reference = sweeps[0]

    def without_range(config):
        return {k: v for k, v in sweep_identity(config).items() if k not in ("first_run", "runs")}

    for _, _, config, folder in sweeps[1:]:
        kinds = [family_of_config(c, f).kind for c, f in ((config, folder), (reference[2], reference[3]))]
        if kinds[0] != kinds[1]:
            raise SweepError(f"merge: {folder} is a {kinds[0]} sweep, {reference[3]} a {kinds[1]} one: only sweeps "
                             "of one family merge")
        fields = differing_fields(without_range(reference[2]), without_range(config))
        if fields:
            raise SweepError(f"merge: {folder} and {reference[3]} have different configurations: "
                             f"{_describe_difference(reference[2], config, fields)}")
    expected = reference[2].get("first_run", 0)
    for _, _, config, folder in sweeps:
        first = config.get("first_run", 0)
        if first != expected:
            kind = "overlap" if first < expected else "leave a gap"
            raise SweepError(f"merge: run ranges {kind}: {folder} starts at run {first}, expected {expected}")
        expected = first + config["runs"]
    metrics = {name: np.concatenate([s[0][name] for s in sweeps], axis=1) for name in reference[0]}  # any family's
    config = {**reference[2], "runs": expected - reference[2].get("first_run", 0),
              "merged_from": [s[3] for s in sweeps]}
    config.pop("wall_time_s", None)
    os.makedirs(out, exist_ok=True)
    _write_sweep(out, metrics, reference[1], config)
    return metrics, reference[1], config
