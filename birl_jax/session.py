"""Session logs: JSON Lines records of an interaction (docs/model.md section 7).

Line 1 is the header::

    {"format": "birl-session/1", "task": {"name": "chain", "n": 5},
     "vocabulary": [{"utterance": "ok", "meaning": "CORRECT"}, {"utterance": "ba", "meaning": null}],
     "epsilon": 0.1, "eta": null,
     "truth": {"hypothesis": "3", "profile": 3, "meanings": {"ba": "left"}}}

and every further line one step: ``{"state": 12, "action": "left", "utterance": "ba"}``.
Every line is validated; an error names the file, the line and the field.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from typing import Any

import numpy as np

from birl_jax.families import PARTICLE
from birl_jax.feedback import NUM_PROFILES
from birl_jax.language import Vocabulary
from birl_jax.options import DEFAULT_EPSILON
from birl_jax.paths import make_parent
from birl_jax.tasks import Task, make_task
from birl_jax.validation import is_integer

__all__ = ["FORMAT", "Session", "SessionLogError", "read_session", "simulate_session", "write_session"]

FORMAT = PARTICLE.log_format  # "birl-session/1"


class SessionLogError(ValueError):
    """A malformed session log: names the file, the line number and the field."""

    def __init__(self, path, line: int, field: str, message: str):
        self.path, self.line, self.field = str(path), line, field
        super().__init__(f"{path}:{line}: {field}: {message}")


@dataclasses.dataclass(frozen=True, eq=False)
class Session:
    """A logged interaction.

    Attributes:
      task: the task (built from the header's ``task`` object).
      vocabulary: utterances with known or unknown meanings.
      epsilon: perceptual noise; eta: None (hard model) or the Boltzmann rationality.
      states, actions, utterances: ``[T]`` int arrays (canonical state, action
        index, utterance index).
      truth: the header's ``truth`` object, or None.
      teach: the header's ``teach`` object, or None: a session a person taught (``birl-jax teach``)
        records ``{"seed", "strategy", "n_reward", "max_steps"}``, which a replay takes as its defaults.
    """

    task: Task
    vocabulary: Vocabulary
    epsilon: float
    eta: float | None
    states: np.ndarray
    actions: np.ndarray
    utterances: np.ndarray
    truth: dict[str, Any] | None = None
    teach: dict[str, Any] | None = None

    def __post_init__(self):
        for name in ("states", "actions", "utterances"):
            object.__setattr__(self, name, np.asarray(getattr(self, name), np.int64).reshape(-1))

    @property
    def num_steps(self) -> int:
        return len(self.states)

    def header(self) -> dict[str, Any]:
        header = {
            "format": FORMAT,
            "task": dict(self.task.spec),
            "vocabulary": [{"utterance": u, "meaning": m} for u, m in self.vocabulary.pairs()],
            "epsilon": self.epsilon,
            "eta": self.eta,
        }
        if self.truth is not None:
            header["truth"] = self.truth
        if self.teach is not None:
            header["teach"] = self.teach
        return header

    def step_records(self) -> list[dict[str, Any]]:
        names, words = self.task.action_names, self.vocabulary.utterances
        return [
            {"state": int(s), "action": names[a], "utterance": words[g]}
            for s, a, g in zip(self.states, self.actions, self.utterances)
        ]

    def __eq__(self, other) -> bool:
        return (
            isinstance(other, Session)
            and self.header() == other.header()
            and all(np.array_equal(getattr(self, f), getattr(other, f)) for f in ("states", "actions", "utterances"))
        )


def write_session(path, session: Session) -> None:
    """Write a session as JSON Lines, atomically (a temporary file, then a rename)."""
    tmp = f"{make_parent(path)}.tmp{os.getpid()}"
    with open(tmp, "w", encoding="utf-8") as out:
        out.write(json.dumps(session.header(), allow_nan=False) + "\n")
        for record in session.step_records():
            out.write(json.dumps(record, allow_nan=False) + "\n")
    os.replace(tmp, path)


def _require(condition: bool, path, line: int, field: str, message: str) -> None:
    if not condition:
        raise SessionLogError(path, line, field, message)


def _is_number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def _parse_vocabulary(path, entries, task: Task) -> Vocabulary:
    _require(isinstance(entries, list) and entries, path, 1, "vocabulary", "must be a non-empty list")
    pairs = []
    for i, entry in enumerate(entries):
        field = f"vocabulary[{i}]"
        _require(isinstance(entry, dict), path, 1, field, 'must be {"utterance": ..., "meaning": ...}')
        _require(isinstance(entry.get("utterance"), str), path, 1, f"{field}.utterance", "must be a string")
        meaning = entry.get("meaning")
        _require(meaning is None or isinstance(meaning, str), path, 1, f"{field}.meaning",
                 "must be a meaning name or null")
        pairs.append((entry["utterance"], meaning))
    try:
        return Vocabulary.from_pairs(pairs, task.action_names)
    except ValueError as err:
        raise SessionLogError(path, 1, "vocabulary", str(err)) from None


def _check_truth(path, truth, task: Task, vocabulary: Vocabulary) -> None:
    _require(isinstance(truth, dict), path, 1, "truth", "must be an object")
    if "hypothesis" in truth:
        try:
            task.parse_label(truth["hypothesis"])
        except ValueError as err:
            raise SessionLogError(path, 1, "truth.hypothesis", str(err)) from None
    if "profile" in truth:
        profile = truth["profile"]
        _require(is_integer(profile) and 1 <= profile <= NUM_PROFILES,
                 path, 1, "truth.profile", f"must be an integer in 1..8, got {profile!r}")
    if "mixture" in truth:
        mixture = truth["mixture"]
        ok = isinstance(mixture, list) and len(mixture) == NUM_PROFILES and all(_is_number(w) and w >= 0 for w in mixture)
        _require(ok and abs(sum(mixture) - 1) < 1e-6, path, 1, "truth.mixture",
                 "must be 8 non-negative weights summing to 1")
    if "meanings" in truth:
        meanings = truth["meanings"]
        _require(isinstance(meanings, dict), path, 1, "truth.meanings", "must be an object")
        for word, meaning in meanings.items():
            _require(word in vocabulary.unknown_utterances, path, 1, f"truth.meanings.{word}",
                     "is not an unknown utterance of the vocabulary")
            _require(meaning in vocabulary.meanings, path, 1, f"truth.meanings.{word}",
                     f"{meaning!r} is not one of {', '.join(vocabulary.meanings)}")
    if "epsilon" in truth:
        _require(_is_number(truth["epsilon"]) and 0 <= truth["epsilon"] <= 1, path, 1, "truth.epsilon",
                 f"must be a number in [0, 1], got {truth['epsilon']!r}")
    if "eta" in truth:
        _require(truth["eta"] is None or (_is_number(truth["eta"]) and truth["eta"] > 0), path, 1, "truth.eta",
                 f"must be null (a hard teacher) or a number > 0, got {truth['eta']!r}")


TEACH_FIELDS = {"seed": 0, "strategy": None, "n_reward": 1, "max_steps": 1}  # field -> lowest integer (None: a name)


def _check_teach(path, teach) -> None:
    _require(isinstance(teach, dict), path, 1, "teach", "must be an object")
    for field, low in TEACH_FIELDS.items():
        _require(field in teach, path, 1, f"teach.{field}", "is missing")
        value = teach[field]
        if low is None:
            _require(isinstance(value, str), path, 1, f"teach.{field}", f"must be a string, got {value!r}")
        else:
            _require(is_integer(value) and value >= low, path, 1, f"teach.{field}",
                     f"must be an integer >= {low}, got {value!r}")
    if "learner" in teach:  # the learner options the session was taught with, beyond its size
        _require(isinstance(teach["learner"], dict), path, 1, "teach.learner",
                 f"must be an object of learner options, got {teach['learner']!r}")


def _parse_header(path, record) -> tuple[Task, Vocabulary, float, float | None, dict | None, dict | None]:
    _require(isinstance(record, dict), path, 1, "header", "line 1 must be a JSON object")
    _require(record.get("format") == FORMAT, path, 1, "format",
             f"must be {FORMAT!r}, got {record.get('format')!r}")
    _require("task" in record, path, 1, "task", "is missing")
    try:
        task = make_task(record["task"])
    except (ValueError, TypeError) as err:
        raise SessionLogError(path, 1, "task", str(err)) from None
    _require("vocabulary" in record, path, 1, "vocabulary", "is missing")
    vocabulary = _parse_vocabulary(path, record["vocabulary"], task)
    epsilon = record.get("epsilon")
    _require(_is_number(epsilon) and 0 <= epsilon <= 1, path, 1, "epsilon",
             f"must be a number in [0, 1], got {epsilon!r}")
    eta = record.get("eta")
    _require(eta is None or (_is_number(eta) and eta > 0), path, 1, "eta",
             f"must be null (hard model) or a number > 0, got {eta!r}")
    truth = record.get("truth")
    if truth is not None:
        _check_truth(path, truth, task, vocabulary)
    teach = record.get("teach")
    if teach is not None:
        _check_teach(path, teach)
    return task, vocabulary, float(epsilon), None if eta is None else float(eta), truth, teach


def _parse_step(path, line: int, record, task: Task, vocabulary: Vocabulary) -> tuple[int, int, int]:
    _require(isinstance(record, dict), path, line, "step", "must be a JSON object")
    for field in ("state", "action", "utterance"):
        _require(field in record, path, line, field, "is missing")
    state = record["state"]
    _require(is_integer(state), path, line, "state",
             f"must be an integer, got {state!r}")
    _require(0 <= state < task.num_states, path, line, "state",
             f"{state} is out of range [0, {task.num_states})")
    action = record["action"]
    _require(action in task.action_names, path, line, "action",
             f"unknown action {action!r}; allowed: {', '.join(task.action_names)}")
    utterance = record["utterance"]
    _require(isinstance(utterance, str) and utterance in vocabulary.utterances, path, line, "utterance",
             f"unknown utterance {utterance!r}; allowed: {', '.join(map(repr, vocabulary.utterances))}")
    return state, task.action_names.index(action), vocabulary.utterances.index(utterance)


def read_session(path) -> Session:
    """Read and validate a session log; raises ``SessionLogError`` on the first bad line."""
    try:
        with open(path, encoding="utf-8") as f:
            lines = f.read().splitlines()
    except OSError as err:
        raise SessionLogError(path, 0, "file", err.strerror or str(err)) from None
    except UnicodeDecodeError as err:
        with open(path, "rb") as f:
            line = f.read()[:err.start].count(b"\n") + 1
        raise SessionLogError(path, line, "file", f"not UTF-8 text (byte {err.start})") from None
    header = None
    steps = []
    for number, text in enumerate(lines, start=1):
        if not text.strip():
            continue
        try:
            record = json.loads(text)
        except json.JSONDecodeError as err:
            raise SessionLogError(path, number, "json", f"bad JSON: {err.msg} at column {err.colno}") from None
        except RecursionError:
            raise SessionLogError(path, number, "json", "JSON nested too deep") from None
        if header is None:
            _require(number == 1, path, number, "header", "line 1 must be the header")
            header = _parse_header(path, record)
        else:
            steps.append(_parse_step(path, number, record, header[0], header[1]))
    _require(header is not None, path, 1, "header", "the file is empty")
    task, vocabulary, epsilon, eta, truth, teach = header
    arrays = np.asarray(steps, np.int64).reshape(-1, 3).T
    return Session(task, vocabulary, epsilon, eta, arrays[0], arrays[1], arrays[2], truth, teach)


def simulate_session(
    task: Task, vocabulary: Vocabulary, true_table, mixture, *, steps: int, rng_key,
    epsilon: float = DEFAULT_EPSILON, eta: float | None = None, hypothesis=None, teacher_eta: float | None = None,
) -> Session:
    """A session with a simulated teacher: random query states, random robot actions.

    The true hypothesis is drawn from the prior (unless given); step t uses the
    key ``fold_in(step_key, t)``. ``eta`` is the header's (the model a replay
    assumes); ``teacher_eta`` makes the teacher itself soft (``make_teacher``).
    The truth is written into the session, with ``epsilon`` and, for a soft
    teacher, ``eta``.
    """
    import jax

    from birl_jax.teacher import make_teacher

    hypothesis_key, step_key = jax.random.split(rng_key)
    if hypothesis is None:
        hypothesis = jax.tree.map(lambda x: x[0], task.sample_hypotheses(hypothesis_key, 1))
    teacher = make_teacher(task, hypothesis, mixture, vocabulary, true_table, epsilon, eta=teacher_eta)
    query_states = task.query_states

    def one_step(t):
        state_key, action_key, response_key = jax.random.split(jax.random.fold_in(step_key, t), 3)
        state = query_states[jax.random.randint(state_key, (), 0, query_states.shape[0])]
        action = jax.random.randint(action_key, (), 0, task.num_actions)
        return state, action, teacher.respond(response_key, state, action)

    states, actions, utterances = jax.jit(jax.vmap(one_step))(jax.numpy.arange(steps))
    mixture = np.asarray(mixture, np.float64)
    truth: dict[str, Any] = {"hypothesis": task.label(hypothesis)}
    if np.count_nonzero(mixture) == 1:
        truth["profile"] = int(np.argmax(mixture)) + 1
    else:
        truth["mixture"] = [float(w) for w in mixture]
    truth["meanings"] = {
        word: vocabulary.meanings[int(f)] for word, f in zip(vocabulary.unknown_utterances, np.asarray(true_table))
    }
    truth["epsilon"] = float(epsilon)
    if teacher_eta is not None:
        truth["eta"] = float(teacher_eta)
    return Session(task, vocabulary, float(epsilon), eta, np.asarray(states), np.asarray(actions),
                   np.asarray(utterances), truth)
