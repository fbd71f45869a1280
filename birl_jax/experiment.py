"""A run as a pure function: the learner, the simulated teacher and the metrics, step by step.

One run is ``make_run_steps``' start, then a ``lax.scan`` of its step
(``make_run``): per step the robot is asked where to be and what to do
(``acquisition``: the query and the action), the teacher answers, the learner
updates and the metrics are measured. How many runs go at once, on which
devices, and how results come back to the host is ``birl_jax.runner``'s.

The key of run r is ``fold_in(key(seed), r)``; it splits into the true
task's, the learner's initial and the steps' keys, and step t uses
``fold_in(steps_key, t)``. The same run index gets the same true task in
every condition (paired comparisons). A walking strategy (``plan``, ``walk``)
starts the robot at a query state drawn with ``fold_in(steps_key, 2**31 - 1)``,
asks where it stands and moves by the task's dynamics.

Per run: the true hypothesis is drawn from the task's prior; the teacher's
unknown words truly mean ``i mod F`` (``language.default_vocabulary``).
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from birl_jax.acquisition import (
    ACTION_CHOICES,
    CRITERIA,
    STRATEGIES,
    WALKING_STRATEGIES,
    choose_action,
    choose_query,
    move,
    plan_action,
)
from birl_jax.language import Vocabulary
from birl_jax.learner import Learner, LearnerConfig, LearnerState
from birl_jax.learner.config import resolve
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

__all__ = ["KNOWN", "RunCarry", "RunConfig", "RunContext", "RunSteps", "config_from_description", "describe",
           "final_belief", "make_ask", "make_question", "make_run", "make_run_steps", "make_walk",
           "resolve_run_config", "run_key", "start_position", "true_hypothesis", "true_meaning_table",
           "upgrade_description"]

_RUNNER_NAMES = ("Runner", "RunResult", "default_batch_runs", "make_runner", "program_inputs", "run_batch",
                 "run_local", "run_state_bytes")


def __getattr__(name: str):
    """The runner's names, importable from here as before the split (``birl_jax.runner`` is their home)."""
    if name in _RUNNER_NAMES:
        from birl_jax import runner

        return getattr(runner, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


KNOWN = ("profile", "words")


@dataclasses.dataclass(frozen=True)
class RunConfig:
    """Static configuration of a run: the learner, the query strategy, the teacher's noise.

    Attributes:
      learner: the learner's configuration (its ``max_steps`` is set to ``steps``).
      steps: interaction steps per run.
      strategy: ``"active"`` or ``"random"`` query states (teleporting), or ``"plan"`` / ``"walk"`` (walking:
        the MI criterion planned from where the robot stands, or a random walk; ``acquisition``).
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
    position: jax.Array  # [] int32 where a walking robot stands (unused by teleporting strategies)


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


def make_ask(task, learner: Learner, config: RunConfig) -> Callable:
    """The robot's question, shared by ``run``, ``teach`` and ``bench``: ``ask(query_key, action_key, state) ->
    (x, a)``, the query state by ``config.strategy`` (and ``criterion``) and the action there by
    ``config.action_choice``, both from the learner's posterior over reward slots (int32 ``[]`` each)."""
    tie_tol = learner.config.tie_tol

    def ask(query_key, action_key, state):
        weights = learner.slot_weights(state)
        q_values = state.rewards.q_values
        x = choose_query(query_key, config.strategy, task.query_states, q_values, weights,
                         criterion=config.criterion, tie_tol=tie_tol, cache=state.rewards.queries)
        a = choose_action(action_key, config.action_choice, q_values[:, x, :], weights,
                          temperature=config.action_temperature, epsilon=config.action_epsilon)
        return x, a

    return ask


def make_walk(task, learner: Learner, config: RunConfig) -> Callable:
    """The walking robot's action: ``walk(plan_key, random_key, state, position) -> a`` (int32 ``[]``): ``plan``
    plans the actions' information from ``position`` (``acquisition.plan_action``), ``walk`` takes a uniform
    action."""

    def walk(plan_key, random_key, state, position):
        if config.strategy == "walk":
            return jax.random.randint(random_key, (), 0, task.num_actions, jnp.int32)
        return plan_action(plan_key, task.mdp, task.query_states, state.rewards.queries, learner.slot_weights(state),
                           position)

    return walk


def start_position(task, steps_key) -> jax.Array:
    """Where a walking robot starts (int32 ``[]``): a query state drawn with ``fold_in(steps_key, 2**31 - 1)``."""
    pick = jax.random.randint(jax.random.fold_in(steps_key, 2**31 - 1), (), 0, task.query_states.shape[0])
    return task.query_states[pick].astype(jnp.int32)


def make_question(task, learner: Learner, config: RunConfig) -> Callable:
    """A step's question by ``config.strategy``: ``question(query_key, action_key, state, position) -> (x, a,
    position')``; a teleporting robot asks at ``x`` (``make_ask``) and ``position`` is unused, a walking one asks
    where it stands (``make_walk``) and the task's dynamics move it."""
    if config.strategy not in WALKING_STRATEGIES:
        ask = make_ask(task, learner, config)
        return lambda query_key, action_key, state, position: (*ask(query_key, action_key, state), position)
    walk = make_walk(task, learner, config)

    def question(query_key, action_key, state, position):
        a = walk(query_key, action_key, state, position)
        return position, a, move(jax.random.fold_in(action_key, 1), task.mdp, position, a)

    return question


def make_run_steps(task, learner: Learner, config: RunConfig) -> RunSteps:
    """The pieces of one run: draw its truth, then per step query, act, hear the teacher, learn, measure.

    The metrics are ``metrics.warm_run_metrics``: each solve starts from the
    last measured step's values and stops at its tolerance.
    """
    vocabulary = learner.vocabulary
    true_table = jnp.asarray(true_meaning_table(vocabulary))
    true_meanings = vocabulary.full_meanings(true_table)
    tie_tol = learner.config.tie_tol
    question = make_question(task, learner, config)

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
                         jnp.zeros(vocabulary.num_unknown, jnp.int32), start_position(task, steps_key))
        first, values = metrics_of(context, carry)
        return context, carry._replace(metric_values=values), first

    def step(context, carry, t):
        query_key, action_key, teacher_key, learner_key = jax.random.split(jax.random.fold_in(context.steps_key, t), 4)
        x, a, position = question(query_key, action_key, carry.state, carry.position)
        g = context.teacher.respond(teacher_key, x, a)
        state, info = learner.step(learner_key, carry.state, x, a, g)
        due = ((t + 1) % config.metric_every == 0) | (t + 1 == config.steps)
        heard = carry.heard_counts + heard_increment(context.truth, vocabulary.unknown_indices, x, a, g)
        carry = carry._replace(state=state, heard_counts=heard, position=position)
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


def resolve_run_config(task, config: RunConfig) -> RunConfig:
    """The learner's capacity set to ``steps``, and under ``known`` words the true table given to it."""
    learner = dataclasses.replace(config.learner, max_steps=config.steps)
    if "words" in config.known and learner.known_table is None:
        vocabulary = resolve(task, learner).vocabulary
        learner = dataclasses.replace(learner, known_table=tuple(int(f) for f in true_meaning_table(vocabulary)))
    return dataclasses.replace(config, learner=learner)


def true_hypothesis(task, key):
    """The true task hypothesis of the run with key ``key`` (``run_key``): drawn from the task's prior."""
    hypothesis_key = jax.random.split(key, 3)[0]
    return jax.tree.map(lambda x: x[0], task.sample_hypotheses(hypothesis_key, 1))


def true_meaning_table(vocabulary) -> np.ndarray:
    """``[n_unknown]`` the simulated teacher's meanings of the unknown words: word i means ``i mod F``."""
    return np.arange(vocabulary.num_unknown, dtype=np.int32) % vocabulary.num_meanings


def describe(config: RunConfig) -> dict[str, Any]:
    """A JSON-ready dict of a run configuration (the vocabulary by its utterances; tuples as lists, as
    ``config.json`` reads back, so a stored configuration compares equal to a described one)."""
    out = dataclasses.asdict(config)
    vocabulary = config.learner.vocabulary
    out["learner"]["vocabulary"] = None if vocabulary is None else [list(p) for p in vocabulary.pairs()]
    return json.loads(json.dumps(out))


def upgrade_description(description: dict[str, Any]) -> dict[str, Any]:
    """A stored ``run_config`` in today's form: ``learner.warm_start`` (always false, a field since removed)
    dropped. Sweeps compare and read stored configurations through it, so older sweeps still resume and merge."""
    learner = dict(description["learner"])
    if learner.pop("warm_start", False):
        raise ValueError("run_config.learner.warm_start true: warm-started proposals are no longer supported")
    return {**description, "learner": learner}


def config_from_description(task, description: dict[str, Any]) -> RunConfig:
    """The ``RunConfig`` that ``describe`` wrote (a sweep's ``config.json`` ``run_config``): its inverse."""
    description = upgrade_description(description)
    learner = dict(description["learner"])
    if learner["vocabulary"] is not None:
        learner["vocabulary"] = Vocabulary.from_pairs([tuple(p) for p in learner["vocabulary"]], task.action_names)
    if learner["known_table"] is not None:
        learner["known_table"] = tuple(learner["known_table"])
    fields = {k: v for k, v in description.items() if k != "learner"}
    fields["known"] = tuple(fields["known"])
    return RunConfig(learner=LearnerConfig(**learner), **fields)
