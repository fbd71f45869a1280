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
    WALKING_STRATEGIES,
    choose_action,
    choose_query,
    move,
    plan_action,
)
from birl_jax.configs import KNOWN, RunConfig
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
from birl_jax.teacher import Teacher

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
    dropped; ``learner.rejuvenation`` and ``rejuvenation_warmup``, where missing, those of the code that wrote
    it (``"fixed"``: every move at every step; no warm-up), not today's defaults. Sweeps compare and read stored
    configurations through it, so older sweeps still resume, merge and rerun as they ran."""
    learner = dict(description["learner"])
    if learner.pop("warm_start", False):
        raise ValueError("run_config.learner.warm_start true: warm-started proposals are no longer supported")
    learner.setdefault("rejuvenation", "fixed")
    learner.setdefault("rejuvenation_warmup", 0)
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
