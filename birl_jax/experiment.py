"""Episodes, runs and sweeps: the learner, the teacher and the metrics in one program.

One run is a ``lax.scan`` over steps; runs are a ``vmap`` over run keys, in
chunks. The key of run r is ``fold_in(key(seed), r)``, whatever the batch it
runs in; it splits into the true task's, the learner's initial and the steps'
keys, and step t uses ``fold_in(steps_key, t)``. So a run's numbers do not
depend on its batch, and the same run index gets the same true task in every
condition (paired comparisons).

Per run: the true hypothesis is drawn from the task's prior; the teacher's
unknown words truly mean ``i mod F`` (``language.default_vocabulary``).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from birl_jax.acquisition import ACTION_CHOICES, CRITERIA, STRATEGIES, choose_action, choose_query
from birl_jax.learner import LearnerConfig, make_learner
from birl_jax.metrics import METRIC_NAMES, make_truth, run_metrics
from birl_jax.teacher import Teacher, pure_mixture

__all__ = ["RunConfig", "describe", "make_runner", "run_batch", "run_key", "run_sweep"]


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
    """

    learner: LearnerConfig = LearnerConfig()
    steps: int = 200
    strategy: str = "active"
    criterion: str = "mi"
    action_choice: str = "boltzmann"
    action_temperature: float = 10.0
    action_epsilon: float = 0.1
    teacher_epsilon: float = 0.1
    metric_every: int = 1

    def validate(self) -> None:
        self.learner.validate()
        if isinstance(self.steps, bool) or not isinstance(self.steps, int) or self.steps < 1:
            raise ValueError(f"RunConfig.steps must be an integer >= 1, got {self.steps!r}")
        if isinstance(self.metric_every, bool) or not isinstance(self.metric_every, int) or self.metric_every < 1:
            raise ValueError(f"RunConfig.metric_every must be an integer >= 1, got {self.metric_every!r}")
        for name, allowed in (("strategy", STRATEGIES), ("criterion", tuple(CRITERIA)),
                              ("action_choice", ACTION_CHOICES)):
            if getattr(self, name) not in allowed:
                raise ValueError(f"RunConfig.{name} must be one of {', '.join(allowed)}, got {getattr(self, name)!r}")
        if not 0.0 <= self.teacher_epsilon <= 1.0:
            raise ValueError(f"RunConfig.teacher_epsilon must be in [0, 1], got {self.teacher_epsilon!r}")
        if not self.action_temperature > 0:
            raise ValueError(f"RunConfig.action_temperature must be > 0, got {self.action_temperature!r}")
        if not 0.0 <= self.action_epsilon <= 1.0:
            raise ValueError(f"RunConfig.action_epsilon must be in [0, 1], got {self.action_epsilon!r}")


def run_key(seed: int, run_index) -> jax.Array:
    """The key of run ``run_index``: ``fold_in(key(seed), run_index)``."""
    return jax.random.fold_in(jax.random.key(seed), run_index)


def make_runner(task, config: RunConfig):
    """Build ``run(run_keys[R], mixtures[R, 8]) -> (metrics, log)``, jitted, for a batch of runs.

    Returns:
      a function of the run keys and the teachers' true mixtures, returning a
      dict of metric arrays ``[R, steps + 1]`` (index 0 before any feedback)
      and the interaction log ``(states, actions, utterances)``, each ``[R, steps]``.
    """
    config.validate()
    learner_config = dataclasses.replace(config.learner, max_steps=config.steps)
    learner = make_learner(task, learner_config)
    vocabulary = learner.vocabulary
    true_table = jnp.arange(vocabulary.num_unknown, dtype=jnp.int32) % vocabulary.num_meanings
    true_meanings = vocabulary.full_meanings(true_table)
    tie_tol = learner_config.tie_tol

    def metrics_of(state, truth):
        return run_metrics(task, truth, learner.mean_reward(state, task), learner.mixture_mean(state),
                           learner.meaning_marginals(state), tie_tol=tie_tol)

    def nan_metrics(state, truth):
        del state, truth
        return {name: jnp.float32(jnp.nan) for name in METRIC_NAMES}

    def one_run(key, mixture):
        hypothesis_key, init_key, steps_key = jax.random.split(key, 3)
        hypothesis = jax.tree.map(lambda x: x[0], task.sample_hypotheses(hypothesis_key, 1))
        truth = make_truth(task, task.reward(hypothesis), mixture, true_table, tie_tol=tie_tol)
        teacher = Teacher(truth.optimal_mask, truth.mixture, true_meanings, jnp.float32(config.teacher_epsilon))
        state = learner.init(init_key)
        first = metrics_of(state, truth)

        def body(state, t):
            query_key, action_key, teacher_key, learner_key = jax.random.split(jax.random.fold_in(steps_key, t), 4)
            weights = learner.slot_weights(state)
            q_values = state.rewards.q_values
            x = choose_query(query_key, config.strategy, task.query_states, q_values, weights,
                             criterion=config.criterion, tie_tol=tie_tol)
            a = choose_action(action_key, config.action_choice, q_values[:, x, :], weights,
                              temperature=config.action_temperature, epsilon=config.action_epsilon)
            g = teacher.respond(teacher_key, x, a)
            state, _ = learner.step(learner_key, state, x, a, g)
            due = ((t + 1) % config.metric_every == 0) | (t + 1 == config.steps)
            metrics = jax.lax.cond(due, metrics_of, nan_metrics, state, truth)
            return state, (metrics, (x, a, g))

        _, (metrics, log) = jax.lax.scan(body, state, jnp.arange(config.steps))
        metrics = {name: jnp.concatenate([first[name][None], metrics[name]]) for name in METRIC_NAMES}
        return metrics, log

    return jax.jit(jax.vmap(one_run))


def describe(config: RunConfig) -> dict[str, Any]:
    """A JSON-ready dict of a run configuration (the vocabulary by its utterances)."""
    out = dataclasses.asdict(config)
    vocabulary = config.learner.vocabulary
    out["learner"]["vocabulary"] = None if vocabulary is None else [list(p) for p in vocabulary.pairs()]
    return out


def run_batch(runner, seed: int, run_indices, mixture) -> dict[str, np.ndarray]:
    """Metrics ``[R, steps + 1]`` of the given run indices under one teacher mixture."""
    run_indices = jnp.asarray(run_indices, jnp.int32)
    keys = jax.vmap(lambda r: run_key(seed, r))(run_indices)
    mixtures = jnp.broadcast_to(jnp.asarray(mixture, jnp.float32), (run_indices.shape[0], 8))
    metrics, _ = runner(keys, mixtures)
    return {name: np.asarray(value) for name, value in metrics.items()}


def run_sweep(task, config: RunConfig, profiles, strategies, *, runs: int, seed: int, chunk_runs: int = 8,
              progress=None) -> tuple[dict[str, np.ndarray], list[dict[str, Any]]]:
    """Every (profile, strategy) condition over runs ``0..runs-1``, in chunks of runs.

    Returns:
      ``(metrics, conditions)``: one array ``[conditions, runs, steps + 1]`` per
      metric, and one dict per condition (profile, strategy).
    """
    conditions = [{"profile": int(p), "strategy": s} for p in profiles for s in strategies]
    out = {name: np.full((len(conditions), runs, config.steps + 1), np.nan, np.float32) for name in METRIC_NAMES}
    runners = {s: make_runner(task, dataclasses.replace(config, strategy=s)) for s in strategies}
    for c, condition in enumerate(conditions):
        for start in range(0, runs, chunk_runs):
            indices = np.arange(start, min(start + chunk_runs, runs))
            chunk = run_batch(runners[condition["strategy"]], seed, indices, pure_mixture(condition["profile"]))
            for name in METRIC_NAMES:
                out[name][c, indices] = chunk[name]
            if progress is not None:
                progress(c, indices)
    return out, conditions


def particle_posterior(session, config: LearnerConfig, seed: int = 0) -> dict[str, Any]:
    """The particle learner's posterior after a logged session, as the replay JSON.

    The learner uses the log's vocabulary, epsilon and eta; with
    ``init_key, steps_key = split(key(seed))``, step t uses ``fold_in(steps_key, t)``. Keys: ``task`` (hypothesis label -> probability),
    ``profiles`` (posterior-mean weight of each Table I profile), ``meanings``
    (unknown utterance -> meaning -> probability), ``log_evidence`` (the sum of
    the learner's one-step predictive log-probabilities).
    """
    task, vocabulary = session.task, session.vocabulary
    steps = max(session.num_steps, 1)
    config = dataclasses.replace(config, vocabulary=vocabulary, epsilon=session.epsilon, eta=session.eta,
                                 max_steps=steps)
    learner = make_learner(task, config)
    init_key, steps_key = jax.random.split(jax.random.key(seed))

    @jax.jit
    def replay(states, actions, utterances):
        state = learner.init(init_key)

        def body(state, inputs):
            t, x, a, g = inputs
            state, _ = learner.step(jax.random.fold_in(steps_key, t), state, x, a, g)
            return state, None

        xs = (jnp.arange(states.shape[0]), states, actions, utterances)
        state, _ = jax.lax.scan(body, state, xs)
        return (learner.slot_weights(state), state.rewards.hypotheses, learner.mixture_mean(state),
                learner.meaning_marginals(state), state.log_evidence)

    arrays = [jnp.asarray(a, jnp.int32) for a in (session.states, session.actions, session.utterances)]
    weights, hypotheses, mixture, meanings, log_evidence = replay(*arrays)
    weights = np.asarray(weights, np.float64)
    task_marginal: dict[str, float] = {}
    if task.num_hypotheses <= 10_000:  # list every hypothesis, as the exact method does
        every = task.all_hypotheses()
        for i in range(task.num_hypotheses):
            task_marginal[task.label(jax.tree.map(lambda x, i=i: x[i], every))] = 0.0
    for i in np.nonzero(weights > 0)[0]:
        label = task.label(jax.tree.map(lambda x, i=i: x[i], hypotheses))
        task_marginal[label] = task_marginal.get(label, 0.0) + float(weights[i])
    return {
        "task": task_marginal,
        "profiles": [float(p) for p in np.asarray(mixture)],
        "meanings": {
            word: {name: float(p) for name, p in zip(vocabulary.meanings, row)}
            for word, row in zip(vocabulary.unknown_utterances, np.asarray(meanings))
        },
        "log_evidence": float(log_evidence),
    }
