"""Replaying a logged session through the particle learner: its posterior as the replay JSON.

``birl_jax.exact`` gives the same summary by enumeration (the oracle);
``birl-jax replay LOG --method particles`` prints this one.
"""

from __future__ import annotations

import dataclasses
import json
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from birl_jax.feedback import action_model, profile_meaning_probs
from birl_jax.learner import LearnerConfig, LearnerSpec, make_learner
from birl_jax.stats import probability

__all__ = ["hypothesis_marginal", "particle_posterior", "unexplained_step"]


_PROGRAMS: dict = {}


def replay_scan(learner, key, states, actions, utterances):
    """The learner over a logged session: ``(final state, refused[T])``, ``refused`` marking the steps no
    particle could explain. ``init_key, steps_key = split(key)``; step t uses ``fold_in(steps_key, t)``.
    Traceable (``_replay_program`` and ``fit``'s particle program jit it)."""
    init_key, steps_key = jax.random.split(key)

    def body(state, inputs):
        t, x, a, g = inputs
        state, info = learner.step(jax.random.fold_in(steps_key, t), state, x, a, g)
        return state, (info.impossible | ~jnp.isfinite(info.log_predictive))

    return jax.lax.scan(body, learner.init(init_key), (jnp.arange(states.shape[0]), states, actions, utterances))


def unexplained_step(spec: LearnerSpec, q_values, weights, states, actions, utterances) -> jax.Array:
    """The first step that no reward slot of positive weight explains without noise, with the steps before it,
    under any profile (any mixture under the Dirichlet prior) and any meaning table: ``[]`` int32, -1 if none.

    The learner's model keeps a noise floor (``learner.config.NOISE_FLOOR``), so at epsilon 0 it learns on through
    an answer it cannot yet explain; this is the epsilon-0 verdict on its final particles. ``q_values[N, S, A]``,
    ``weights[N]``; a table explains the session where each word's steps leave it a meaning every one of them
    allows (``possible[N, K, U, F]``, narrowed step by step), so the check needs no table particle.
    """
    vocabulary, config = spec.vocabulary, spec.config
    num_f = vocabulary.num_meanings
    known = np.asarray(vocabulary.known_meanings)
    if config.known_table is not None:
        known[list(vocabulary.unknown_indices)] = config.known_table
    allowed = np.where(known[:, None] >= 0, np.eye(num_f, dtype=bool)[known], True)  # [U, F]
    num_profiles = 8 if config.mixture_prior == "pure" else 1  # a Dirichlet mixture mixes every profile's support

    def step(carry, inputs):
        possible, alive = carry
        x, a, g = inputs
        named, p_correct = action_model(q_values[:, x], a, config.eta, config.tie_tol)
        support = profile_meaning_probs(named, p_correct) > 0  # [N, 8, F]
        support = support if num_profiles == 8 else support.any(axis=1, keepdims=True)
        narrowed = possible[:, :, g] & support
        alive = alive & jnp.any(narrowed, axis=-1)
        return (possible.at[:, :, g].set(narrowed), alive), jnp.any(alive)

    start = (jnp.broadcast_to(jnp.asarray(allowed), (q_values.shape[0], num_profiles, *allowed.shape)),
             jnp.broadcast_to((weights > 0)[:, None], (q_values.shape[0], num_profiles)))
    _, explained = jax.lax.scan(step, start, (states, actions, utterances))
    return jnp.where(jnp.all(explained), -1, jnp.argmin(explained)).astype(jnp.int32)


def _replay_program(task, config: LearnerConfig):
    """``(learner, replay(key, states[T], actions[T], utterances[T]))``, compiled once per task and config
    (so replaying many logs of one length, or one log with many seeds, compiles once)."""
    cache_key = (json.dumps(task.spec, sort_keys=True), config)
    if cache_key not in _PROGRAMS:
        learner = make_learner(task, config)

        @jax.jit
        def replay(key, states, actions, utterances):
            state, refused = replay_scan(learner, key, states, actions, utterances)
            weights = learner.slot_weights(state)
            unexplained = unexplained_step(learner.spec, state.rewards.q_values, weights, states, actions,
                                           utterances) if config.epsilon == 0 else jnp.int32(-1)
            return (weights, state.rewards.hypotheses, learner.mixture_mean(state), learner.meaning_marginals(state),
                    state.log_evidence, refused, unexplained)

        if len(_PROGRAMS) >= 16:
            _PROGRAMS.pop(next(iter(_PROGRAMS)))
        _PROGRAMS[cache_key] = (learner, replay)
    return _PROGRAMS[cache_key]


def hypothesis_marginal(task, hypotheses, weights) -> dict[str, float]:
    """``{label: probability}`` of the slots' hypotheses (leaves ``[N, ...]``) under their weights ``[N]``, the
    slots that share a hypothesis summed; only labels of positive weight."""
    hypotheses, weights = jax.device_get((hypotheses, weights))  # one transfer, then NumPy rows
    kept = np.nonzero(np.asarray(weights) > 0)[0]
    rows = np.concatenate([np.asarray(x)[kept].reshape(kept.size, -1).astype(np.int64)
                           for x in jax.tree.leaves(hypotheses)], axis=1)
    _, first, which = np.unique(rows, axis=0, return_index=True, return_inverse=True)  # each hypothesis labelled once
    totals = np.bincount(which.reshape(-1), weights=np.asarray(weights, np.float64)[kept], minlength=first.size)
    marginal: dict[str, float] = {}
    for j, i in enumerate(kept[first]):
        label = task.label(jax.tree.map(lambda x, i=i: x[i], hypotheses))
        marginal[label] = marginal.get(label, 0.0) + float(totals[j])
    return marginal


def particle_posterior(session, config: LearnerConfig, seed: int = 0) -> dict[str, Any]:
    """The particle learner's posterior after a logged session, as the replay JSON.

    The learner uses the log's vocabulary, epsilon and eta; with
    ``init_key, steps_key = split(key(seed))``, step t uses ``fold_in(steps_key, t)``. Keys: ``task`` (hypothesis label -> probability),
    ``profiles`` (posterior-mean weight of each Table I profile), ``meanings``
    (unknown utterance -> meaning -> probability), ``log_evidence`` (the sum of
    the learner's one-step predictive log-probabilities).

    Raises:
      ValueError: a step has probability zero under every particle (epsilon = 0 with contradicting feedback,
        ``unexplained_step``): no finite posterior exists, and the message names the step.
    """
    task, vocabulary = session.task, session.vocabulary
    steps = max(session.num_steps, 1)
    config = dataclasses.replace(config, vocabulary=vocabulary, epsilon=session.epsilon, eta=session.eta,
                                 max_steps=steps)
    learner, replay = _replay_program(task, config)
    arrays = [jnp.asarray(a, jnp.int32) for a in (session.states, session.actions, session.utterances)]
    weights, hypotheses, mixture, meanings, log_evidence, refused, unexplained = replay(jax.random.key(seed), *arrays)
    refused = np.nonzero(np.asarray(refused)[: session.num_steps] | (np.arange(session.num_steps) == unexplained))[0]
    if refused.size or not np.isfinite(float(log_evidence)):
        t = int(refused[0]) if refused.size else session.num_steps - 1
        utterance = vocabulary.utterances[int(session.utterances[t])]
        raise ValueError(
            f"particle posterior: step {t + 1} of the session (state {int(session.states[t])}, action "
            f"{task.action_names[int(session.actions[t])]}, utterance {utterance!r}) has probability zero under "
            "every particle of the learner (epsilon = 0 with contradicting feedback?)")
    task_marginal: dict[str, float] = {}
    if task.num_hypotheses <= 10_000:  # list every hypothesis, as the exact method does
        every = task.all_hypotheses()
        for i in range(task.num_hypotheses):
            task_marginal[task.label(jax.tree.map(lambda x, i=i: x[i], every))] = 0.0
    for label, p in hypothesis_marginal(task, hypotheses, weights).items():
        task_marginal[label] = probability(task_marginal.get(label, 0.0) + p)
    return {
        "task": task_marginal,
        "profiles": [probability(p) for p in np.asarray(mixture)],
        "meanings": {
            word: {name: probability(p) for name, p in zip(vocabulary.meanings, row)}
            for word, row in zip(vocabulary.unknown_utterances, np.asarray(meanings))
        },
        "log_evidence": float(log_evidence),
    }
