"""The exact joint posterior by enumeration: the oracle for the particle learner.

Over every task hypothesis x the 8 pure profiles x every meaning table, with
uniform priors on each factor, the posterior after steps ``(x_t, a_t, g_t)``:

    p(h, k, m | D) ∝ prod_t sum_f p(g_t | f, m) p_k(f | x_t, a_t, R_h)

Written in NumPy float64, independently of the JAX likelihood code (its own
value iteration, its own reading of Table I), so that each checks the other.
Only for tasks whose hypotheses can be listed (chain, grid) and a few unknown
words: the joint has ``H * 8 * F**n_unknown`` entries.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from birl_jax.feedback import NUM_PROFILES
from birl_jax.language import Vocabulary, all_meaning_tables
from birl_jax.mdp import DEFAULT_TIE_TOL
from birl_jax.stats import probability

__all__ = ["DEFAULT_MAX_JOINT", "ExactPosterior", "exact_posterior", "numpy_q_values"]

DEFAULT_MAX_JOINT = 4_000_000

# Table I, read afresh: what a profile means after a correct / a wrong action.
_TABLE_I = {
    1: ("A", "A"), 2: ("A", "NONE"), 3: ("A", "WRONG"), 4: ("NONE", "A"),
    5: ("NONE", "WRONG"), 6: ("CORRECT", "A"), 7: ("CORRECT", "NONE"), 8: ("CORRECT", "WRONG"),
}


@dataclasses.dataclass(frozen=True)
class ExactPosterior:
    """The enumerated posterior and its marginals.

    Attributes:
      hypothesis_labels: the H hypothesis labels, in the task's order.
      log_posterior: ``[H, 8, T]`` normalised log joint (T = F ** n_unknown tables).
      tables: ``[T, n_unknown]`` the meaning tables, in lexicographic order.
      task_marginal: ``[H]``; profile_marginal: ``[8]``;
      meaning_marginals: ``[n_unknown, F]``.
      log_evidence: ``log p(g_1..n | x, a)`` under the uniform priors.
    """

    hypothesis_labels: tuple[str, ...]
    log_posterior: np.ndarray
    tables: np.ndarray
    task_marginal: np.ndarray
    profile_marginal: np.ndarray
    meaning_marginals: np.ndarray
    log_evidence: float

    def as_dict(self, vocabulary: Vocabulary) -> dict:
        """The replay JSON: ``task``, ``profiles``, ``meanings``, ``log_evidence``."""
        return {
            "task": {label: probability(p) for label, p in zip(self.hypothesis_labels, self.task_marginal)},
            "profiles": [probability(p) for p in self.profile_marginal],
            "meanings": {
                word: {name: probability(p) for name, p in zip(vocabulary.meanings, row)}
                for word, row in zip(vocabulary.unknown_utterances, self.meaning_marginals)
            },
            "log_evidence": float(self.log_evidence),
        }


def numpy_q_values(task, hypotheses, tol: float = 1e-12, max_iters: int = 100_000) -> np.ndarray:
    """Float64 value iteration of every hypothesis: ``Q[H, S, A]``."""
    next_state = np.asarray(task.mdp.next_state)
    next_prob = np.asarray(task.mdp.next_prob, np.float64)
    gamma = float(task.mdp.gamma)
    R = np.asarray(task.reward(hypotheses), np.float64)
    V = np.zeros(R.shape[:-1])
    for _ in range(max_iters):
        Q = R + gamma * np.sum(next_prob * V[..., next_state], axis=-1)
        V_new = Q.max(axis=-1)
        done = np.max(np.abs(V_new - V)) < tol
        V = V_new
        if done:
            break
    return R + gamma * np.sum(next_prob * V[..., next_state], axis=-1)


def _profile_probs(q: np.ndarray, action: int, eta, tie_tol: float) -> np.ndarray:
    """``p_k(f | x, a, R_h)`` for every hypothesis: ``q[H, A]`` -> ``[H, 8, F]``."""
    num_h, num_actions = q.shape
    if eta is None:
        mask = q >= q.max(axis=1, keepdims=True) - tie_tol
        named = mask / mask.sum(axis=1, keepdims=True)
        p_correct = mask[:, action].astype(np.float64)
    else:
        z = np.exp(eta * (q - q.max(axis=1, keepdims=True)))
        named = z / z.sum(axis=1, keepdims=True)
        p_correct = z[:, action]
    fixed = {"CORRECT": num_actions, "WRONG": num_actions + 1, "NONE": num_actions + 2}

    def answer(kind):
        out = np.zeros((num_h, num_actions + 3))
        if kind == "A":
            out[:, :num_actions] = named
        else:
            out[:, fixed[kind]] = 1.0
        return out

    probs = np.zeros((num_h, NUM_PROFILES, num_actions + 3))
    for k, (on_correct, on_wrong) in _TABLE_I.items():
        probs[:, k - 1] = p_correct[:, None] * answer(on_correct) + (1 - p_correct[:, None]) * answer(on_wrong)
    return probs


def _emission_of(vocabulary: Vocabulary, tables: np.ndarray, epsilon: float) -> np.ndarray:
    """``p(g | f, m)`` for every table: ``[T, F, U]`` in float64."""
    meanings = np.tile(np.asarray(vocabulary.known_meanings), (tables.shape[0], 1))
    meanings[:, list(vocabulary.unknown_indices)] = tables
    num_f, num_u = vocabulary.num_meanings, vocabulary.num_utterances
    said = (meanings[:, None, :] == np.arange(num_f)[None, :, None]).astype(np.float64)  # [T, F, U]
    return (1 - epsilon) * said / said.sum(axis=2, keepdims=True) + epsilon / num_u


def _check_joint_size(task, vocabulary: Vocabulary, max_joint: int) -> int:
    """The number of meaning tables, or ValueError where the joint would pass ``max_joint`` entries."""
    num_f = vocabulary.num_meanings
    num_tables = num_f ** vocabulary.num_unknown
    size = task.num_hypotheses * NUM_PROFILES * num_tables
    if size > max_joint:
        raise ValueError(
            f"exact posterior: the joint has {task.num_hypotheses} hypotheses x 8 profiles x "
            f"{num_f}^{vocabulary.num_unknown} meaning tables = {size:,} entries, over the limit "
            f"of {max_joint:,}; use fewer unknown words or a smaller task"
        )
    return num_tables


def exact_posterior(
    task, vocabulary: Vocabulary, states, actions, utterances, epsilon: float, eta=None,
    *, tie_tol: float = DEFAULT_TIE_TOL, max_joint: int = DEFAULT_MAX_JOINT,
) -> ExactPosterior:
    """The exact posterior after a session of ``(state, action, utterance)`` index triples.

    Raises:
      ValueError: if the task's hypotheses cannot be listed, or the joint has
        more than ``max_joint`` entries (checked before any heavy work).
    """
    num_f = vocabulary.num_meanings
    num_tables = _check_joint_size(task, vocabulary, max_joint)
    hypotheses = task.all_hypotheses()
    states, actions, utterances = (np.asarray(x, np.int64).reshape(-1) for x in (states, actions, utterances))
    if not len(states) == len(actions) == len(utterances):
        raise ValueError("exact posterior: states, actions and utterances differ in length")
    Q = numpy_q_values(task, hypotheses)
    tables = all_meaning_tables(vocabulary.num_unknown, num_f)
    emission = _emission_of(vocabulary, tables, float(epsilon))  # [T, F, U]
    log_joint = np.zeros((Q.shape[0], NUM_PROFILES, num_tables))
    with np.errstate(divide="ignore"):
        for x, a, g in zip(states, actions, utterances):
            probs = _profile_probs(Q[:, x, :], int(a), eta, tie_tol)  # [H, 8, F]
            log_joint += np.log(np.einsum("hkf,tf->hkt", probs, emission[:, :, g]))
    log_prior = -math.log(log_joint.size)
    peak = np.max(log_joint)
    if not np.isfinite(peak):
        raise ValueError("exact posterior: the session has probability zero under every "
                         "hypothesis, profile and table (epsilon = 0 with contradicting feedback?)")
    log_evidence = log_prior + peak + math.log(np.sum(np.exp(log_joint - peak)))
    log_posterior = log_joint + log_prior - log_evidence
    joint = np.exp(log_posterior)
    meaning_marginals = np.zeros((vocabulary.num_unknown, num_f))
    table_marginal = joint.sum(axis=(0, 1))
    for j in range(vocabulary.num_unknown):
        meaning_marginals[j] = np.bincount(tables[:, j], weights=table_marginal, minlength=num_f)
    labels = tuple(task.label(type(hypotheses)(*(leaf[i] for leaf in hypotheses))) for i in range(Q.shape[0]))
    return ExactPosterior(
        hypothesis_labels=labels,
        log_posterior=log_posterior,
        tables=tables,
        task_marginal=joint.sum(axis=(1, 2)),
        profile_marginal=joint.sum(axis=(0, 2)),
        meaning_marginals=meaning_marginals,
        log_evidence=float(log_evidence),
    )
