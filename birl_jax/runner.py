"""Runs in batches: sharded over devices and hosts, vectorised in groups, brought back to the host.

A ``Runner`` is one compiled program over a batch of runs of ``experiment.make_run``:
the runs axis is sharded across the devices (``shard_map`` over a one-axis mesh
``"runs"``, no communication), and on each device the runs go through in
groups of ``batch_runs`` (``lax.map`` over groups, ``vmap`` inside a group).
Batches are padded to a multiple of ``batch_runs * devices``.

Why groups of a fixed width: XLA's reductions are not bit-identical across
vmap widths (the last float32 bit moves between widths 4 and 8, measured), and
over hundreds of steps a last-bit change can flip a resampling decision. With
the width fixed, a run's numbers are bit-identical whether it runs alone, in a
batch of 1000, in any chunk, or on any number of devices or hosts; only
``batch_runs`` (recorded in the config) changes the last bits.

What a runner needs of a run, so that any learner family (``birl_jax.families``)
runs through it and through ``sweep``, ``--resume``, ``summary`` and ``plot``:
``one_run(key_data[2], inputs) -> (metrics, log, info)``, pure and jittable.
``inputs`` is any pytree of the family's, the same for every run of a batch
(the particle learner's: the teacher's profile mixture ``[8]``; the signals
learner's: ``()``). ``metrics`` is a dict of ``[steps + 1]`` float arrays (the
family's ``metric_names``), ``log`` a tuple of ``[steps]`` arrays and ``info`` a
dict of per-step diagnostics (``[steps, ...]``) and final values.
``make_runner`` builds it from ``experiment.make_run``; ``runner_of`` takes any
such function.
"""

from __future__ import annotations

import dataclasses
import glob
import math
import re
from collections.abc import Callable
from functools import partial
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from birl_jax.experiment import RunConfig, make_run, resolve_run_config, run_key
from birl_jax.learner import Learner, make_learner

__all__ = ["RunResult", "Runner", "default_batch_runs", "make_runner", "program_inputs", "run_batch", "run_local",
           "run_state_bytes", "runner_of"]


def run_state_bytes(task, config: RunConfig, learner: Learner | None = None) -> int:
    """Bytes of one run's learner state (its working set), from the state's shapes alone (``learner``: the
    run's, if built already)."""
    if learner is None:
        learner = make_learner(task, resolve_run_config(task, config).learner)
    shapes = jax.eval_shape(learner.init, jax.random.key(0))
    return int(sum(math.prod(x.shape) * getattr(x.dtype, "itemsize", 8) for x in jax.tree.leaves(shapes)))


def _cache_bytes(device) -> int:
    """What one device's group of runs should fit in: a CPU core's own cache (the largest level below the
    last, shared, one: L2 on most machines; 2 MiB if unknown), or a quarter of an accelerator's memory."""
    if device.platform == "cpu":
        levels: dict[int, int] = {}
        for folder in glob.glob("/sys/devices/system/cpu/cpu0/cache/index*"):
            try:
                with open(f"{folder}/level") as f:
                    level = int(f.read())
                with open(f"{folder}/size") as f:
                    match = re.fullmatch(r"(\d+)([KMG]?)", f.read().strip())
            except (OSError, ValueError):
                continue
            if match:
                size = int(match[1]) * {"": 1, "K": 2**10, "M": 2**20, "G": 2**30}[match[2]]
                levels[level] = max(levels.get(level, 0), size)
        private = [size for level, size in levels.items() if level < max(levels, default=0)]
        return max(private, default=2 * 2**20)
    stats = device.memory_stats() or {}
    return int(stats.get("bytes_limit", 16 * 2**30)) // 4


def default_batch_runs(task, config: RunConfig, device=None, learner: Learner | None = None) -> int:
    """The largest power of two of runs whose learner states fit the device's cache (1..64 on CPU, ..1024 else).

    It depends on the task, the configuration and the device, never on the number of runs, so a run gives
    the same bits alone and in any sweep. On this project's 2-core CPU (2 MiB L2) the full-size object task
    (39 MB per run at 200 steps, 42 MB at 300) gets 1; ``benchmarks/bench_learner.py`` measured one run
    per program as the fastest there too.
    """
    device = jax.devices()[0] if device is None else device
    per_run = max(run_state_bytes(task, config, learner), 1)
    cap = 64 if device.platform == "cpu" else 1024
    width = 1
    while width * 2 <= cap and width * 2 * per_run <= _cache_bytes(device):
        width *= 2
    return width


@dataclasses.dataclass(frozen=True)
class Runner:
    """A compiled batch of runs: ``program(key_data[R, 2], inputs[R, ...]) -> (metrics, log, info)``.

    ``R`` must be a multiple of ``multiple = batch_runs * devices``; ``run_batch``
    pads. ``mesh`` is the one-axis device mesh ``("runs",)`` the runs are sharded on.
    ``config`` is the family's run configuration (the particle learner's ``RunConfig``,
    the signals learner's ``SignalsConfig``).
    ``learner`` is the runs' learner, built once (None for a run ``runner_of`` was given).
    """

    program: Callable
    mesh: Mesh
    batch_runs: int
    config: Any
    learner: Learner | None = None

    @property
    def multiple(self) -> int:
        return self.batch_runs * self.mesh.size


def _in_groups(one_run: Callable, width: int) -> Callable:
    """``one_run`` over a device's runs: ``lax.map`` over groups of ``width``, ``vmap`` inside a group (none for
    groups of one: a batched loop inside a run, whose trip count depends on the run, would select its whole
    carry at every trip)."""
    def alone(key_data, inputs):
        first = jax.tree.map(lambda x: x[0], (key_data, inputs))
        return jax.tree.map(lambda x: x[None], one_run(*first))

    group_run = jax.vmap(one_run) if width > 1 else alone

    def on_one_device(key_data, inputs):
        groups = key_data.shape[0] // width
        grouped = jax.tree.map(lambda x: x.reshape(groups, width, *x.shape[1:]), (key_data, inputs))
        out = jax.lax.map(lambda group: group_run(*group), grouped)
        return jax.tree.map(lambda x: x.reshape(groups * width, *x.shape[2:]), out)

    return on_one_device


def runner_of(one_run: Callable, config: Any, batch_runs: int, devices=None,
              learner: Learner | None = None) -> Runner:
    """The runner of any pure ``one_run(key_data[2], inputs) -> (metrics, log, info)`` (the module's
    interface), ``batch_runs`` vectorised together, sharded over ``devices`` (default: all, of every process)."""
    mesh = Mesh(np.asarray(jax.devices() if devices is None else devices), ("runs",))
    runs = PartitionSpec("runs")
    program = jax.jit(jax.shard_map(_in_groups(one_run, batch_runs), mesh=mesh, in_specs=(runs, runs),
                                     out_specs=runs, check_vma=False))  # no collectives: each device its own runs
    return Runner(program, mesh, batch_runs, config, learner)


def make_runner(task, config: RunConfig, devices=None, *, learner: Learner | None = None) -> Runner:
    """Build the program of a batch of runs, sharded over ``devices`` (default: all, of every process).

    The learner is built once (or ``learner``, one built for the same resolved config, is reused:
    a sweep's strategies share it) and carried in ``Runner.learner``. ``config.batch_runs=None`` is
    resolved by ``default_batch_runs``; the returned ``Runner.config`` holds the value used. The
    program returns a dict of metric arrays ``[R, steps + 1]`` (index 0 before any feedback), the
    interaction log ``(states, actions, utterances)``, each ``[R, steps]``, and the learner's step
    diagnostics (``StepInfo`` fields -> ``[R, steps]``).
    """
    config = resolve_run_config(task, config)
    if learner is None:
        learner = make_learner(task, config.learner)
    elif learner.config != config.learner:
        raise ValueError("make_runner: the learner given was built for another configuration")
    if config.batch_runs is None:
        config = dataclasses.replace(config, batch_runs=default_batch_runs(task, config, learner=learner))
    return runner_of(make_run(task, learner, config), config, config.batch_runs, devices, learner)


def _global_array(runner: Runner, host: np.ndarray) -> jax.Array:
    """``host`` (the same on every process) as an array sharded on its first axis over the runner's mesh."""
    sharding = NamedSharding(runner.mesh, PartitionSpec("runs"))
    return jax.make_array_from_callback(host.shape, sharding, lambda index: host[index])


def _local_rows(array: jax.Array) -> tuple[np.ndarray, np.ndarray]:
    """The rows of a runs-sharded array held by this process: ``(row positions, values)``."""
    shards = sorted(array.addressable_shards, key=lambda shard: shard.index[0].start or 0)
    rows = np.concatenate([np.arange(array.shape[0])[shard.index[0]] for shard in shards])
    return rows, np.concatenate([np.asarray(shard.data) for shard in shards])


def program_inputs(runner: Runner, seed: int, run_indices, inputs=()) -> tuple[tuple[jax.Array, Any], int]:
    """``((key_data[R', 2], inputs[R', ...]), R)``: the runner program's arguments for the given runs.

    ``inputs`` (any pytree, the same for every run: the particle learner's profile mixture ``[8]``)
    is broadcast over the runs. The batch is padded to ``R'``, a multiple of ``runner.multiple``, with
    copies of its last run; every array is sharded over the runner's mesh.
    """
    run_indices = np.asarray(run_indices, np.int32).reshape(-1)
    count = run_indices.shape[0]
    padded = -(-count // runner.multiple) * runner.multiple
    indices = np.concatenate([run_indices, np.full(padded - count, run_indices[-1], np.int32)])
    key_data = np.asarray(jax.random.key_data(jax.vmap(lambda r: run_key(seed, r))(jnp.asarray(indices))))
    per_run = jax.tree.map(lambda leaf: np.broadcast_to(np.asarray(leaf), (padded, *np.shape(leaf))), inputs)
    return (_global_array(runner, key_data), jax.tree.map(partial(_global_array, runner), per_run)), count


def run_local(runner: Runner, seed: int, run_indices, inputs=(), *, with_info: bool = False):
    """The runs of a batch that this process's devices compute: ``(rows, metrics, log[, info])``.

    ``rows`` are positions in ``run_indices`` (all of them on one process);
    ``metrics[name]`` is ``[len(rows), steps + 1]``, each log part and (with
    ``with_info``) each ``info[name]`` (``StepInfo`` fields) ``[len(rows), steps]``,
    in the order of ``rows``. The batch is padded to ``runner.multiple`` runs;
    padding rows are dropped.
    """
    arguments, count = program_inputs(runner, seed, run_indices, inputs)
    metrics, log, info = runner.program(*arguments)
    rows, _ = _local_rows(log[0])
    real = rows < count

    def local(array):
        return _local_rows(array)[1][real]

    out = (rows[real], {name: local(value) for name, value in metrics.items()}, tuple(local(part) for part in log))
    return (*out, {name: local(value) for name, value in info.items()}) if with_info else out


def _missing(dtype) -> bool | int | float:
    """The value of a step diagnostic in rows another process computes: False, -1 or NaN by dtype."""
    if np.issubdtype(dtype, np.bool_):
        return False
    return -1 if np.issubdtype(dtype, np.integer) else np.nan


class RunResult(NamedTuple):
    """What ``run_batch`` returns, each array's first axis the runs asked for.

    ``metrics[name]``: ``[R, steps + 1]`` (index 0 before any feedback); ``log``: ``(states, actions,
    utterances)``, each ``[R, steps]``; ``info[name]``: the learner's ``StepInfo`` fields ``[R, steps]``
    and its final belief (``experiment.final_belief``).
    """

    metrics: dict[str, np.ndarray]
    log: tuple[np.ndarray, np.ndarray, np.ndarray]
    info: dict[str, np.ndarray]


def run_batch(runner: Runner, seed: int, run_indices, inputs=()) -> RunResult:
    """The given run indices with the family's run ``inputs`` (the particle learner's: one teacher mixture
    ``[8]``), as one ``RunResult``.

    On several processes, the rows another process computed are NaN (log:
    -1, diagnostics False, -1 or NaN by dtype); ``run_local`` returns only
    this process's rows.
    """
    count = np.asarray(run_indices).size
    rows, metrics, log, info = run_local(runner, seed, run_indices, inputs, with_info=True)

    def full(values, fill):
        out = np.full((count, *values.shape[1:]), fill, values.dtype)
        out[rows] = values
        return out

    return RunResult({name: full(value, np.nan) for name, value in metrics.items()},
                     tuple(full(part, -1) for part in log),
                     {name: full(value, _missing(value.dtype)) for name, value in info.items()})
