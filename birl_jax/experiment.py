"""Episodes, runs and sweeps: the learner, the teacher and the metrics in one program.

One run is a ``lax.scan`` over steps. A program runs a batch of runs: the
runs axis is sharded across the devices (``shard_map`` over a one-axis mesh
``"runs"``, no communication), and on each device the runs go through in
groups of ``batch_runs`` (``lax.map`` over groups, ``vmap`` inside a group).
Batches are padded to a multiple of ``batch_runs * devices``.

Why groups of a fixed width: XLA's reductions are not bit-identical across
vmap widths (the last float32 bit moves between widths 4 and 8, measured), and
over hundreds of steps a last-bit change can flip a resampling decision. With
the width fixed, a run's numbers are bit-identical whether it runs alone, in a
batch of 1000, in any chunk, or on any number of devices or hosts; only
``batch_runs`` (recorded in the config) changes the last bits.

The key of run r is ``fold_in(key(seed), r)``; it splits into the true
task's, the learner's initial and the steps' keys, and step t uses
``fold_in(steps_key, t)``. The same run index gets the same true task in
every condition (paired comparisons).

Per run: the true hypothesis is drawn from the task's prior; the teacher's
unknown words truly mean ``i mod F`` (``language.default_vocabulary``).
"""

from __future__ import annotations

import dataclasses
import glob
import json
import math
import re
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from birl_jax.acquisition import ACTION_CHOICES, CRITERIA, STRATEGIES, choose_action, choose_query
from birl_jax.feedback import NUM_PROFILES
from birl_jax.language import Vocabulary
from birl_jax.learner import Learner, LearnerConfig, LearnerState, make_learner
from birl_jax.metrics import (
    METRIC_NAMES,
    MetricValues,
    Truth,
    heard_increment,
    initial_metric_values,
    make_truth,
    warm_run_metrics,
)
from birl_jax.options import DEFAULT_EPSILON, option
from birl_jax.teacher import Teacher
from birl_jax.validation import require_choice, require_integer, require_interval, require_positive

__all__ = ["KNOWN", "RunCarry", "RunConfig", "RunContext", "RunSteps", "Runner", "config_from_description",
           "default_batch_runs", "describe",
           "final_belief", "make_run", "make_run_steps", "make_runner", "program_inputs", "resolve_run_config", "run_batch", "run_key",
           "run_local", "run_state_bytes", "true_hypothesis", "true_meaning_table"]


def __getattr__(name: str):
    if name == "particle_posterior":  # moved to birl_jax.replay; importable from here as before
        import warnings

        from birl_jax.replay import particle_posterior

        warnings.warn("birl_jax.experiment.particle_posterior moved to birl_jax.replay.particle_posterior",
                      DeprecationWarning, stacklevel=2)
        return particle_posterior
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


KNOWN = ("profile", "words")


@dataclasses.dataclass(frozen=True)
class RunConfig:
    """Static configuration of a run: the learner, the query strategy, the teacher's noise.

    Attributes:
      learner: the learner's configuration (its ``max_steps`` is set to ``steps``).
      steps: interaction steps per run.
      strategy: ``"active"`` or ``"random"`` query states.
      criterion: the active criterion (``"mi"`` or ``"entropy"``).
      action_choice: ``"boltzmann"``, ``"greedy"`` or ``"epsilon_greedy"``.
      action_temperature: the Boltzmann temperature of the robot's action choice.
      action_epsilon: exploration of ``epsilon_greedy``.
      teacher_epsilon: the simulated teacher's perceptual noise.
      metric_every: compute the metrics every n steps (and at the last); NaN elsewhere.
      batch_runs: runs vectorised together on a device (a ``vmap`` width); ``None``
        picks ``default_batch_runs``. Results depend on it in the last float bits.
      known: what the learner is told of the truth, a baseline that shows what not knowing
        costs: ``"profile"`` (the teacher's pure profile: the prior is one-hot on it) and/or
        ``"words"`` (the unknown words' true meanings: ``learner.known_table``); ``()``
        by default, the paper's learner. A comma-separated string is accepted.
    """

    learner: LearnerConfig = LearnerConfig()
    steps: int = 200
    strategy: str = "active"
    criterion: str = option("mi", "active criterion: mi or entropy", str)
    action_choice: str = option("boltzmann", "boltzmann, greedy or epsilon_greedy", str)
    action_temperature: float = option(10.0, "Boltzmann temperature of the robot's actions", float)
    action_epsilon: float = 0.1
    teacher_epsilon: float = DEFAULT_EPSILON
    metric_every: int = option(1, "compute the metrics every n steps", int)
    batch_runs: int | None = option(None, "runs vectorised together per device", int,
                                    shown="as many as fit a core's cache")
    known: tuple[str, ...] = option((), "what the learner is told: profile, words or profile,words", str,
                                     shown="nothing: the paper's learner")

    def __post_init__(self):
        known = self.known
        if isinstance(known, str):
            known = [part.strip() for part in known.split(",") if part.strip()]
        if isinstance(known, (list, tuple)):
            object.__setattr__(self, "known", tuple(known))
        self.validate()

    def validate(self) -> None:
        """Raise ValueError naming the first bad field and what is allowed."""
        name = "RunConfig.{}".format
        self.learner.validate()
        require_integer(name("steps"), self.steps, low=1)
        require_integer(name("metric_every"), self.metric_every, low=1)
        if self.batch_runs is not None:
            require_integer(name("batch_runs"), self.batch_runs, low=1)
        for field, allowed in (("strategy", STRATEGIES), ("criterion", tuple(CRITERIA)),
                               ("action_choice", ACTION_CHOICES)):
            require_choice(name(field), getattr(self, field), allowed)
        require_interval(name("teacher_epsilon"), self.teacher_epsilon, 0.0, 1.0)
        require_positive(name("action_temperature"), self.action_temperature)
        require_interval(name("action_epsilon"), self.action_epsilon, 0.0, 1.0)
        if not isinstance(self.known, tuple) or any(not isinstance(k, str) for k in self.known):
            raise ValueError(f"RunConfig.known must be a list of names from {', '.join(KNOWN)}, got {self.known!r}")
        for item in self.known:
            require_choice(name("known"), item, KNOWN)
        if len(set(self.known)) != len(self.known):
            raise ValueError(f"RunConfig.known: each of {', '.join(KNOWN)} at most once, got {self.known!r}")
        if "profile" in self.known and self.learner.mixture_prior != "pure":
            raise ValueError("RunConfig.known 'profile' needs the pure mixture prior (--mixture-prior pure), "
                             f"got {self.learner.mixture_prior!r}")


def run_key(seed: int, run_index) -> jax.Array:
    """The key of run ``run_index``: ``fold_in(key(seed), run_index)``."""
    return jax.random.fold_in(jax.random.key(seed), run_index)


def run_state_bytes(task, config: RunConfig) -> int:
    """Bytes of one run's learner state (its working set), from the state's shapes alone."""
    learner = make_learner(task, dataclasses.replace(config.learner, max_steps=config.steps))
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


def default_batch_runs(task, config: RunConfig, device=None) -> int:
    """The largest power of two of runs whose learner states fit the device's cache (1..64 on CPU, ..1024 else).

    It depends on the task, the configuration and the device, never on the number of runs, so a run gives
    the same bits alone and in any sweep. On this project's 2-core CPU (2 MiB L2) the full-size object task
    (39 MB per run at 200 steps, 42 MB at 300) gets 1; ``benchmarks/bench_learner.py`` measured one run
    per program as the fastest there too.
    """
    device = jax.devices()[0] if device is None else device
    per_run = max(run_state_bytes(task, config), 1)
    cap = 64 if device.platform == "cpu" else 1024
    width = 1
    while width * 2 <= cap and width * 2 * per_run <= _cache_bytes(device):
        width *= 2
    return width


@dataclasses.dataclass(frozen=True)
class Runner:
    """A compiled batch of runs: ``program(key_data[R, 2], mixtures[R, 8]) -> (metrics, log, info)``.

    ``R`` must be a multiple of ``multiple = batch_runs * devices``; ``run_batch``
    pads. ``mesh`` is the one-axis device mesh ``("runs",)`` the runs are sharded on.
    """

    program: Callable
    mesh: Mesh
    batch_runs: int
    config: RunConfig

    @property
    def multiple(self) -> int:
        return self.batch_runs * self.mesh.size


class RunContext(NamedTuple):
    """What a run's steps read but never change: its truth, its teacher, its steps' key."""

    truth: Truth
    teacher: Teacher
    steps_key: jax.Array


class RunCarry(NamedTuple):
    """What a run's steps pass on: the learner's state, the metrics' warm start, the words' hearing counts."""

    state: LearnerState
    metric_values: MetricValues
    heard_counts: jax.Array  # [n_unknown] int32, steps each unknown word was heard with its true meaning


class RunSteps(NamedTuple):
    """One run as pure pieces (see ``make_run_steps``).

    ``start(key_data[2], mixture[8]) -> (context, carry, first_metrics)``;
    ``step(context, carry, t) -> (carry, (metrics, (x, a, g), info))``;
    ``metrics(context, carry) -> ({name: []}, MetricValues)``.
    """

    start: Callable
    step: Callable
    metrics: Callable
    learner: Learner
    config: RunConfig


def make_run_steps(task, learner: Learner, config: RunConfig) -> RunSteps:
    """The pieces of one run: draw its truth, then per step query, act, hear the teacher, learn, measure.

    The metrics are ``metrics.warm_run_metrics``: each solve starts from the
    last measured step's values and stops at its tolerance.
    """
    vocabulary = learner.vocabulary
    true_table = jnp.asarray(true_meaning_table(vocabulary))
    true_meanings = vocabulary.full_meanings(true_table)
    tie_tol = learner.config.tie_tol

    def metrics_of(context, carry):
        state = carry.state
        return warm_run_metrics(task, context.truth, learner.mean_reward(state, task), learner.mixture_mean(state),
                                learner.meaning_marginals(state), carry.metric_values,
                                heard_counts=carry.heard_counts, tie_tol=tie_tol)

    def nan_metrics(context, carry):
        del context
        return {name: jnp.float32(jnp.nan) for name in METRIC_NAMES}, carry.metric_values

    def start(key_data, mixture):
        key = jax.random.wrap_key_data(key_data)
        _, init_key, steps_key = jax.random.split(key, 3)
        hypothesis = true_hypothesis(task, key)
        truth = make_truth(task, task.reward(hypothesis), mixture, true_table, known_counts=vocabulary.known_counts,
                           tie_tol=tie_tol)
        teacher = Teacher(truth.optimal_mask, truth.mixture, true_meanings, jnp.float32(config.teacher_epsilon))
        context = RunContext(truth, teacher, steps_key)
        profiles = mixture > 0 if "profile" in config.known else None
        carry = RunCarry(learner.init(init_key, profiles), initial_metric_values(task),
                         jnp.zeros(vocabulary.num_unknown, jnp.int32))
        first, values = metrics_of(context, carry)
        return context, carry._replace(metric_values=values), first

    def step(context, carry, t):
        query_key, action_key, teacher_key, learner_key = jax.random.split(jax.random.fold_in(context.steps_key, t), 4)
        state = carry.state
        weights = learner.slot_weights(state)
        q_values = state.rewards.q_values
        x = choose_query(query_key, config.strategy, task.query_states, q_values, weights,
                         criterion=config.criterion, tie_tol=tie_tol, cache=state.rewards.queries)
        a = choose_action(action_key, config.action_choice, q_values[:, x, :], weights,
                          temperature=config.action_temperature, epsilon=config.action_epsilon)
        g = context.teacher.respond(teacher_key, x, a)
        state, info = learner.step(learner_key, state, x, a, g)
        due = ((t + 1) % config.metric_every == 0) | (t + 1 == config.steps)
        heard = carry.heard_counts + heard_increment(context.truth, vocabulary.unknown_indices, x, a, g)
        carry = carry._replace(state=state, heard_counts=heard)
        metrics, values = jax.lax.cond(due, metrics_of, nan_metrics, context, carry)
        return carry._replace(metric_values=values), (metrics, (x, a, g), info)

    return RunSteps(start, step, metrics_of, learner, config)


def make_run(task, learner: Learner, config: RunConfig) -> Callable:
    """One run as a pure function: ``run(key_data[2], mixture[8]) -> (metrics, log, info)``.

    ``config`` is resolved (``learner.config.max_steps == config.steps``); the
    run is ``make_run_steps``' start, then a ``lax.scan`` of its step.
    ``metrics[name]`` is ``[steps + 1]``, each log part and each ``StepInfo`` field of ``info``
    ``[steps]``; ``info`` also holds the learner's final belief (``final_belief``).
    """
    pieces = make_run_steps(task, learner, config)

    def one_run(key_data, mixture):
        context, carry, first = pieces.start(key_data, mixture)
        carry, (metrics, log, info) = jax.lax.scan(lambda c, t: pieces.step(context, c, t), carry,
                                                   jnp.arange(config.steps))
        metrics = {name: jnp.concatenate([first[name][None], metrics[name]]) for name in METRIC_NAMES}
        return metrics, log, {**info._asdict(), **final_belief(learner, carry.state)}

    return one_run


def final_belief(learner: Learner, state: LearnerState) -> dict[str, jax.Array]:
    """The learner's maximum-a-posteriori belief, what ``birl-jax diagnose`` scores against the truth.

    ``final_task_<field>``: each leaf of the hypothesis of the heaviest slot;
    ``final_profile``: ``[]`` int32 1..8, the heaviest profile of the posterior-mean mixture;
    ``final_table``: ``[n_unknown]`` int32, the heaviest meaning-table particle.
    """
    weights = learner.slot_weights(state)
    hypothesis = jax.tree.map(lambda x: x[jnp.argmax(weights)], state.rewards.hypotheses)
    out = {f"final_task_{field}": value for field, value in hypothesis._asdict().items()}
    out["final_profile"] = (jnp.argmax(learner.mixture_mean(state)) + 1).astype(jnp.int32)
    out["final_table"] = state.tables.tables[jnp.argmax(state.tables.log_weights)].astype(jnp.int32)
    return out


def _in_groups(one_run: Callable, width: int) -> Callable:
    """``one_run`` over a device's runs: ``lax.map`` over groups of ``width``, ``vmap`` inside a group."""

    def on_one_device(key_data, mixtures):
        groups = key_data.shape[0] // width
        grouped = jax.tree.map(lambda x: x.reshape(groups, width, *x.shape[1:]), (key_data, mixtures))
        out = jax.lax.map(lambda group: jax.vmap(one_run)(*group), grouped)
        return jax.tree.map(lambda x: x.reshape(groups * width, *x.shape[2:]), out)

    return on_one_device


def resolve_run_config(task, config: RunConfig) -> RunConfig:
    """The learner's capacity set to ``steps``, and under ``known`` words the true table given to it."""
    learner = dataclasses.replace(config.learner, max_steps=config.steps)
    if "words" in config.known and learner.known_table is None:
        vocabulary = make_learner(task, learner).vocabulary
        learner = dataclasses.replace(learner, known_table=tuple(int(f) for f in true_meaning_table(vocabulary)))
    return dataclasses.replace(config, learner=learner)


def true_hypothesis(task, key):
    """The true task hypothesis of the run with key ``key`` (``run_key``): drawn from the task's prior."""
    hypothesis_key = jax.random.split(key, 3)[0]
    return jax.tree.map(lambda x: x[0], task.sample_hypotheses(hypothesis_key, 1))


def true_meaning_table(vocabulary) -> np.ndarray:
    """``[n_unknown]`` the simulated teacher's meanings of the unknown words: word i means ``i mod F``."""
    return np.arange(vocabulary.num_unknown, dtype=np.int32) % vocabulary.num_meanings


def make_runner(task, config: RunConfig, devices=None) -> Runner:
    """Build the program of a batch of runs, sharded over ``devices`` (default: all, of every process).

    ``config.batch_runs=None`` is resolved by ``default_batch_runs``; the
    returned ``Runner.config`` holds the value used. The program returns a dict
    of metric arrays ``[R, steps + 1]`` (index 0 before any feedback), the
    interaction log ``(states, actions, utterances)``, each ``[R, steps]``, and
    the learner's step diagnostics (``StepInfo`` fields -> ``[R, steps]``).
    """
    config = resolve_run_config(task, config)
    if config.batch_runs is None:
        config = dataclasses.replace(config, batch_runs=default_batch_runs(task, config))
    one_run = make_run(task, make_learner(task, config.learner), config)
    mesh = Mesh(np.asarray(jax.devices() if devices is None else devices), ("runs",))
    runs = PartitionSpec("runs")
    program = jax.jit(jax.shard_map(_in_groups(one_run, config.batch_runs), mesh=mesh, in_specs=(runs, runs),
                                     out_specs=runs, check_vma=False))  # no collectives: each device its own runs
    return Runner(program, mesh, config.batch_runs, config)


def describe(config: RunConfig) -> dict[str, Any]:
    """A JSON-ready dict of a run configuration (the vocabulary by its utterances; tuples as lists, as
    ``config.json`` reads back, so a stored configuration compares equal to a described one)."""
    out = dataclasses.asdict(config)
    vocabulary = config.learner.vocabulary
    out["learner"]["vocabulary"] = None if vocabulary is None else [list(p) for p in vocabulary.pairs()]
    return json.loads(json.dumps(out))


def config_from_description(task, description: dict[str, Any]) -> RunConfig:
    """The ``RunConfig`` that ``describe`` wrote (a sweep's ``config.json`` ``run_config``): its inverse."""
    learner = dict(description["learner"])
    if learner["vocabulary"] is not None:
        learner["vocabulary"] = Vocabulary.from_pairs([tuple(p) for p in learner["vocabulary"]], task.action_names)
    if learner["known_table"] is not None:
        learner["known_table"] = tuple(learner["known_table"])
    fields = {k: v for k, v in description.items() if k != "learner"}
    fields["known"] = tuple(fields["known"])
    return RunConfig(learner=LearnerConfig(**learner), **fields)


def _global_array(runner: Runner, host: np.ndarray) -> jax.Array:
    """``host`` (the same on every process) as an array sharded on its first axis over the runner's mesh."""
    sharding = NamedSharding(runner.mesh, PartitionSpec("runs"))
    return jax.make_array_from_callback(host.shape, sharding, lambda index: host[index])


def _local_rows(array: jax.Array) -> tuple[np.ndarray, np.ndarray]:
    """The rows of a runs-sharded array held by this process: ``(row positions, values)``."""
    shards = sorted(array.addressable_shards, key=lambda shard: shard.index[0].start or 0)
    rows = np.concatenate([np.arange(array.shape[0])[shard.index[0]] for shard in shards])
    return rows, np.concatenate([np.asarray(shard.data) for shard in shards])


def program_inputs(runner: Runner, seed: int, run_indices, mixture) -> tuple[tuple[jax.Array, jax.Array], int]:
    """``((key_data[R', 2], mixtures[R', 8]), R)``: the runner program's arguments for the given runs.

    The batch is padded to ``R'``, a multiple of ``runner.multiple``, with
    copies of its last run; both arrays are sharded over the runner's mesh.
    """
    run_indices = np.asarray(run_indices, np.int32).reshape(-1)
    count = run_indices.shape[0]
    padded = -(-count // runner.multiple) * runner.multiple
    indices = np.concatenate([run_indices, np.full(padded - count, run_indices[-1], np.int32)])
    key_data = np.asarray(jax.random.key_data(jax.vmap(lambda r: run_key(seed, r))(jnp.asarray(indices))))
    mixtures = np.broadcast_to(np.asarray(mixture, np.float32), (count, NUM_PROFILES))
    mixtures = np.concatenate([mixtures, np.broadcast_to(mixtures[-1:], (padded - count, NUM_PROFILES))])
    return (_global_array(runner, key_data), _global_array(runner, mixtures)), count


def run_local(runner: Runner, seed: int, run_indices, mixture, *, with_info: bool = False):
    """The runs of a batch that this process's devices compute: ``(rows, metrics, log[, info])``.

    ``rows`` are positions in ``run_indices`` (all of them on one process);
    ``metrics[name]`` is ``[len(rows), steps + 1]``, each log part and (with
    ``with_info``) each ``info[name]`` (``StepInfo`` fields) ``[len(rows), steps]``,
    in the order of ``rows``. The batch is padded to ``runner.multiple`` runs;
    padding rows are dropped.
    """
    inputs, count = program_inputs(runner, seed, run_indices, mixture)
    metrics, log, info = runner.program(*inputs)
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


def run_batch(runner: Runner, seed: int, run_indices, mixture, *, with_log: bool = False, with_info: bool = False):
    """Metrics ``[R, steps + 1]`` of the given run indices under one teacher mixture (``[8]`` or ``[R, 8]``).

    On several processes, the rows another process computed are NaN (log:
    -1); ``run_local`` returns only this process's rows. With ``with_log``
    and/or ``with_info``, returns ``(metrics, log)``, ``(metrics, info)`` or
    ``(metrics, log, info)``: ``log`` the ``(states, actions, utterances)``
    and ``info`` the learner's ``StepInfo`` fields, each ``[R, steps]``.
    """
    count = np.asarray(run_indices).size
    rows, metrics, log, info = run_local(runner, seed, run_indices, mixture, with_info=True)

    def full(values, fill):
        out = np.full((count, *values.shape[1:]), fill, values.dtype)
        out[rows] = values
        return out

    metrics = {name: full(value, np.nan) for name, value in metrics.items()}
    extra = (tuple(full(part, -1) for part in log),) if with_log else ()
    extra += ({name: full(value, _missing(value.dtype)) for name, value in info.items()},) if with_info else ()
    return (metrics, *extra) if extra else metrics
