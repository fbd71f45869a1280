"""A person teaches the learner: one step per answer, each step logged before the learner updates.

``TeachSession`` is the engine both user interfaces drive (``birl_jax.teach.web`` and
``birl_jax.teach.terminal``). It holds the learner's state, the query it is asking
now, and the session log (docs/model.md section 7), and it is safe to call from several
threads: one lock orders the answers, so two answers are never interleaved.

Keys, so that ``birl-jax replay LOG --method particles`` gives the posterior the session
ended with: with ``root = key(seed)``, the learner uses ``init_key, steps_key = split(root)``
and step t ``fold_in(steps_key, t)``, exactly as ``birl_jax.replay`` does; the query and
the robot's action of step t use ``fold_in(fold_in(root, 1), t)``. The header records
the seed and the learner's size (its ``"teach"`` object), which replay takes as defaults.

The learner's step is one jitted function called once per answer (the same kernel
``run`` scans); a resumed session replays its log through that same function, so it
goes on from the very state it was killed in.
"""

from __future__ import annotations

import json
import os
import threading
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from birl_jax.configs import TeachOptions
from birl_jax.experiment import RunConfig, make_ask
from birl_jax.feedback import PROFILE_TABLE, RESPONSES
from birl_jax.language import Vocabulary, default_vocabulary
from birl_jax.learner import make_learner
from birl_jax.replay import hypothesis_marginal
from birl_jax.session import FORMAT, Session, SessionLogError, read_session
from birl_jax.tasks import Task, make_task

__all__ = ["AnswerError", "LoggedSession", "StaleAnswer", "TeachOptions", "TeachSession", "drop_partial_last_line",
           "teach_vocabulary"]

_SAYS = {"A": "names the action", "CORRECT": "'correct'", "WRONG": "'wrong'", "NONE": "silent"}
PROFILE_NAMES = tuple(f"{k}: {_SAYS[RESPONSES[after_correct]]} / {_SAYS[RESPONSES[after_wrong]]}"
                      for k, (after_correct, after_wrong) in enumerate(PROFILE_TABLE, start=1))  # Table I
TOP_TASKS = 5


class AnswerError(ValueError):
    """An answer the session refuses (not in the vocabulary): nothing was recorded."""


class StaleAnswer(RuntimeError):
    """An answer to a step that is no longer current, or after the session ended: nothing was recorded."""


def teach_vocabulary(task: Task, words) -> Vocabulary:
    """The default vocabulary's known utterances (action names, ``ok``, ``error``, silence) and ``words`` unknown."""
    known = [pair for pair in default_vocabulary(task.action_names, 0)[0].pairs()]
    taken = {u for u, _ in known}
    words = list(words)
    for word in words:
        if not isinstance(word, str) or not word.strip() or word != word.strip():
            raise ValueError(f"--words: each word must be a non-empty string without surrounding spaces, got {word!r}")
        if word.startswith(":") or "," in word:
            raise ValueError(f"--words: {word!r} may not start with ':' or hold a comma")
        if word in taken:
            raise ValueError(f"--words: {word!r} is already a known utterance ({', '.join(map(repr, sorted(taken)))})")
        taken.add(word)
    return Vocabulary.from_pairs(known + [(w, None) for w in words], task.action_names)


class LoggedSession:
    """What every teaching session shares: its log (written and fsynced before the learner learns a step, never
    replaced under it), its lock (one step at a time, from any thread), and ``prepare`` run once (compile,
    replay a resumed log) while the interfaces already wait on ``wait_ready``.

    A subclass sets ``_resumed`` (None for a new session), implements ``_prepare()``, ``_state_locked()`` and
    ``summary()``, and records its steps with ``_record``.
    """

    page = "teach.html"  # the web page of this kind of session (a file of birl_jax.teach)

    def __init__(self, log_path: str):
        self.log_path = os.path.abspath(log_path)
        self._resumed: Any = None
        self._lock = threading.Lock()
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self.is_done = False
        self.reason = ""
        self.paused: str | None = None  # why no step can come now (a signals session's LSL stream gone)
        self.step = 0
        self.latencies: list[float] = []  # seconds per recorded step (the learner's update and its next move)
        self._log_id: tuple[int, int] | None = None  # the log file's (device, inode) once written or read

    def _create_log(self, header: dict) -> None:
        """Write the new log's header (refused if the file exists: a session log is never overwritten)."""
        os.makedirs(os.path.dirname(self.log_path), exist_ok=True)
        with open(self.log_path, "x", encoding="utf-8") as out:
            out.write(_json_line(header))
            out.flush()
            os.fsync(out.fileno())
        self._log_id = _file_identity(self.log_path)

    def _adopt_log(self) -> None:
        """Take the existing log (a resumed session's) as this session's: its file is the one appended to."""
        self._log_id = _file_identity(self.log_path)

    def discard(self) -> bool:
        """Remove the log of a session that never began (new, no step recorded: its header only), so that a failed
        start leaves nothing to block a retry; whether it was removed."""
        if self._resumed is not None or self.step or not os.path.exists(self.log_path):
            return False
        with open(self.log_path, encoding="utf-8") as f:
            if len(f.read().splitlines()) > 1:
                return False
        os.remove(self.log_path)
        return True

    def prepare(self) -> None:
        """Compile, replay a resumed log, and choose the first move (call once, from any thread)."""
        try:
            self._prepare()
        except BaseException as err:  # the UI reports it (a web page would otherwise wait for ever)
            self._error = err
            raise
        finally:
            self._ready.set()

    def wait_ready(self, timeout: float | None = None) -> bool:
        """Block until ``prepare`` has finished; re-raise its error."""
        ready = self._ready.wait(timeout)
        if self._error is not None:
            raise RuntimeError(f"the learner failed to start: {self._error}") from self._error
        return ready

    @property
    def ready(self) -> bool:
        return self._ready.is_set() and self._error is None

    @property
    def error(self) -> str | None:
        """What stopped ``prepare``, if it failed."""
        return None if self._error is None else str(self._error)

    def _record(self, step: int | None, build) -> dict[str, Any]:
        """One step, under the lock: refused after the end or when ``step`` is not the current one
        (``StaleAnswer``, nothing recorded); else ``build() -> (record, learn)`` (of the step now current), the
        record appended to the log and fsynced, then ``learn()``, which moves the session on. Returns the new
        ``state()``."""
        with self._lock:
            if self.is_done:
                raise StaleAnswer(f"the session has ended ({self.reason}); nothing was recorded")
            if step is not None and step != self.step:
                shown = str(step) if abs(step) < 10**12 else f"{str(step)[:12]}... ({len(str(step))} digits)"
                raise StaleAnswer(f"step {shown} is not the current step ({self.step}): it was answered already; "
                                  "nothing was recorded")
            start = time.perf_counter()
            record, learn = build()
            lost = self._log_lost()
            if lost:  # never start a new, headerless file: the session ends, its steps so far are in the old one
                self.is_done, self.reason = True, lost
                raise StaleAnswer(f"the session has ended ({lost}); nothing was recorded")
            with open(self.log_path, "a", encoding="utf-8") as out:  # logged before the learner updates
                out.write(_json_line(record))
                out.flush()
                os.fsync(out.fileno())
            learn()
            self.latencies.append(time.perf_counter() - start)
            return self._state_locked()

    def _log_lost(self) -> str | None:
        """Why the log can no longer take a step (moved away, deleted or replaced since it was written), or None."""
        now = _file_identity(self.log_path)
        if now is None:
            return f"the log {self.log_path} disappeared"
        if self._log_id is not None and now != self._log_id:
            return f"the log {self.log_path} was replaced by another file"
        return None

    def done(self, reason: str = "the teacher said they were done") -> dict[str, Any]:
        """End the session: ``{"log": path, "summary": {...}}`` (later steps are refused)."""
        self.wait_ready()
        with self._lock:
            if not self.is_done:
                self.is_done, self.reason = True, reason
            return {"log": self.log_path, "summary": self.summary()}

    def state(self) -> dict[str, Any]:
        """The ``GET /api/state`` object (waits for ``prepare``)."""
        self.wait_ready()
        with self._lock:
            return self._state_locked()


class TeachSession(LoggedSession):
    """One teaching session: the learner, the current query and the log.

    Construct with ``TeachSession.start(options, log_path)`` (a new log) or
    ``TeachSession.resume(log_path)``; then ``prepare()`` compiles and (on resume)
    replays, ``state()`` is the page's ``/api/state`` object, ``answer(utterance, step)``
    records one step and updates, ``done()`` ends the session.
    """

    def __init__(self, options: TeachOptions, log_path: str, session: Session | None = None):
        super().__init__(log_path)
        self.options = options
        self.task = make_task(options.task)
        # a resumed session speaks its log's vocabulary in the header's order, as replay does
        self.vocabulary = teach_vocabulary(self.task, options.words) if session is None else session.vocabulary
        self._resumed = session
        self.config = options.learner_config(self.vocabulary)
        self.learner = make_learner(self.task, self.config)
        root = jax.random.key(options.seed)
        self._init_key, self._steps_key = jax.random.split(root)
        self._choices_key = jax.random.fold_in(root, 1)
        self._build_programs()

    # --- construction -------------------------------------------------------------------------------------

    @classmethod
    def start(cls, options: TeachOptions, log_path: str) -> TeachSession:
        """A new session; refuses to overwrite an existing file."""
        if os.path.exists(log_path):
            raise FileExistsError(f"--log: {log_path} exists; continue it with --resume {log_path}, or name a new file")
        session = cls(options, log_path)
        header = {
            "format": FORMAT,
            "task": dict(session.task.spec),
            "vocabulary": [{"utterance": u, "meaning": m} for u, m in session.vocabulary.pairs()],
            "epsilon": options.epsilon,
            "eta": None,
            "teach": options.header_record(),
        }
        session._create_log(header)
        return session

    @classmethod
    def resume(cls, log_path: str, given: dict[str, Any] | None = None) -> TeachSession:
        """A session continued from its log. ``given``: the flags given on the command line (name -> value),
        each checked against the header; one that differs is refused, naming it."""
        drop_partial_last_line(log_path)
        session = read_session(log_path)
        options = options_of_log(log_path, session)
        given = dict(given or {})
        learner_given = given.pop("learner", None) or {}  # learner options: the log's, else the defaults
        learner = options.learner_config(None)
        recorded = {"task": options.task["name"], "size": options.task.get("size"), "words": options.words,
                    "strategy": options.strategy, "n_reward": options.n_reward, "max_steps": options.max_steps,
                    "seed": options.seed, "epsilon": options.epsilon,
                    **{name: getattr(learner, name) for name in learner_given}}
        differ = [f"--{name.replace('_', '-')} {_flag_text(value)} (the log has {_flag_text(recorded[name])})"
                  for name, value in {**given, **learner_given}.items()
                  if value is not None and (tuple(value) if name == "words" else value) != recorded[name]]
        if differ:
            raise ValueError(f"--resume {log_path}: these flags differ from the log's header: {'; '.join(differ)}")
        expected = teach_vocabulary(make_task(options.task), options.words)
        if sorted(session.vocabulary.pairs(), key=str) != sorted(expected.pairs(), key=str):
            theirs = ", ".join(f"{u}={m}" for u, m in session.vocabulary.pairs())
            raise ValueError(f"--resume {log_path}: the header's vocabulary ({theirs}) is not teach's for its words; "
                             f"teach's: {', '.join(f'{u}={m}' for u, m in expected.pairs())}")
        if session.num_steps > options.max_steps:
            raise ValueError(f"--resume {log_path}: the log holds {session.num_steps} steps, more than its "
                             f"max_steps {options.max_steps}")
        resumed = cls(options, log_path, session)
        resumed._adopt_log()
        return resumed

    def _build_programs(self) -> None:
        learner, task = self.learner, self.task
        # run's question (RunConfig's criterion and Boltzmann actions), the session's strategy
        ask = make_ask(task, learner, RunConfig(learner=self.config, steps=self.config.max_steps,
                                                strategy=self.options.strategy))

        def propose(key, state):
            query_key, action_key = jax.random.split(key)
            return ask(query_key, action_key, state)

        def beliefs(state):
            weights = learner.slot_weights(state)
            hypotheses = state.rewards.hypotheses
            collect = hypotheses.collect.astype(jnp.float32)  # [N, C]
            cells = jax.nn.one_hot(hypotheses.dest, task.size * task.size)  # [N, C, cells]
            return {"weights": weights, "hypotheses": hypotheses, "p_collect": weights @ collect,
                    "delivery": jnp.einsum("n,nc,ncx->cx", weights, collect, cells),
                    "profiles": learner.mixture_mean(state), "meanings": learner.meaning_marginals(state)}

        self._init = jax.jit(learner.init)
        self._step = jax.jit(learner.step)
        self._propose = jax.jit(propose)
        self._beliefs = jax.jit(beliefs)

    # --- the learner ----------------------------------------------------------------------------------------

    def _prepare(self) -> None:
        self._state = self._init(self._init_key)
        # compile the step now (its result discarded), so that the first answer does not wait for it
        jax.block_until_ready(self._step(self._init_key, self._state, jnp.int32(0), jnp.int32(0), jnp.int32(0)))
        if self._resumed is not None:
            s = self._resumed
            for t in range(s.num_steps):
                self._learn(t, int(s.states[t]), int(s.actions[t]), int(s.utterances[t]))
            self.step = s.num_steps
        self._next_query()

    def _learn(self, t: int, x: int, a: int, g: int) -> None:
        self._state, _ = self._step(jax.random.fold_in(self._steps_key, t), self._state, jnp.int32(x),
                                    jnp.int32(a), jnp.int32(g))

    def _next_query(self) -> None:
        if self.step >= self.options.max_steps:
            self.is_done, self.reason = True, f"the learner's history is full ({self.options.max_steps} steps)"
        x, a = self._propose(jax.random.fold_in(self._choices_key, self.step), self._state)
        self.query = (int(x), int(a))
        self._belief = self._belief_summary(jax.device_get(self._beliefs(self._state)))

    # --- what the interfaces call ------------------------------------------------------------------------------

    def answer(self, utterance: str, step: int | None = None) -> dict[str, Any]:
        """Record the answer to the current step, then update the learner; returns the new ``state()``.

        Raises:
          AnswerError: ``utterance`` is not in the vocabulary (nothing recorded).
          StaleAnswer: ``step`` is not the current step, or the session has ended (nothing recorded).
        """
        self.wait_ready()
        if not isinstance(utterance, str) or utterance not in self.vocabulary.utterances:
            raise AnswerError(f"{utterance!r} is not an utterance of this session; allowed: "
                              f"{', '.join(repr(u) for u in self.vocabulary.utterances)} ('' is silence)")
        if step is not None and (not isinstance(step, int) or isinstance(step, bool)):
            raise AnswerError(f"step must be an integer, got {step!r}")

        def build():
            x, a = self.query
            record = {"state": x, "action": self.task.action_names[a], "utterance": utterance}

            def learn():
                self._learn(self.step, x, a, self.vocabulary.utterances.index(utterance))
                self.step += 1
                self._next_query()

            return record, learn

        return self._record(step, build)

    def _state_locked(self) -> dict[str, Any]:
        x, a = self.query
        decoded = self.task.decode_state(x)
        return {
            "step": self.step,
            "state": x,
            "action": self.task.action_names[a],
            "world": {"robot": [decoded["row"], decoded["col"]], "visible": decoded["visible"] or None,
                      "held": decoded["held"] or None, "size": self.task.size, "n_classes": self.task.n_classes},
            "vocabulary": list(self.vocabulary.utterances),
            "known": {u: m for u, m in self.vocabulary.pairs() if m is not None},
            "beliefs": self.beliefs(),
            "done": self.is_done,
            "reason": self.reason,
            "log": self.log_path,
        }

    def beliefs(self) -> dict[str, Any]:
        """``tasks`` (the top hypotheses, ``[[label, probability], ...]``), ``profiles`` (8 weights), ``meanings``
        (word -> meaning -> probability), and per object class ``collect`` (P(collect)) and ``delivery``
        (``[cells]``: P(collect and deliver to the cell), row-major). Computed once per step."""
        return self._belief

    def _belief_summary(self, b: dict) -> dict[str, Any]:
        marginal = hypothesis_marginal(self.task, b["hypotheses"], b["weights"])
        top = sorted(marginal.items(), key=lambda item: -item[1])[:TOP_TASKS]
        return {
            "tasks": [[label, p] for label, p in top],
            "profiles": [float(p) for p in b["profiles"]],
            "meanings": {word: {name: float(p) for name, p in zip(self.vocabulary.meanings, row)}
                         for word, row in zip(self.vocabulary.unknown_utterances, b["meanings"])},
            "collect": [float(p) for p in b["p_collect"]],
            "delivery": [[float(p) for p in row] for row in b["delivery"]],
        }

    def summary(self) -> dict[str, Any]:
        """The learner's belief now: its most probable task, profile and meanings."""
        beliefs = self.beliefs()
        profiles = beliefs["profiles"]
        best_profile = int(np.argmax(profiles))
        label, p_task = beliefs["tasks"][0] if beliefs["tasks"] else (None, 0.0)
        meanings = {word: max(row.items(), key=lambda item: item[1]) for word, row in beliefs["meanings"].items()}
        return {
            "steps": self.step,
            "task": label,
            "task_probability": p_task,
            "profile": best_profile + 1,
            "profile_weight": profiles[best_profile],
            "meanings": {word: meaning for word, (meaning, _) in meanings.items()},
            "meaning_probabilities": {word: p for word, (_, p) in meanings.items()},
            "reason": self.reason,
            "median_step_seconds": float(np.median(self.latencies)) if self.latencies else None,
        }


def options_of_log(path, session: Session) -> TeachOptions:
    """A teaching session's options, from its log (the header's task, unknown words, epsilon and ``"teach"``)."""
    teach = session.teach
    if teach is None:
        raise SessionLogError(path, 1, "teach", "is missing: this log was not written by birl-jax teach")
    try:
        return TeachOptions(task=dict(session.task.spec), words=tuple(session.vocabulary.unknown_utterances),
                            strategy=teach["strategy"], n_reward=teach["n_reward"], max_steps=teach["max_steps"],
                            seed=teach["seed"], epsilon=session.epsilon, learner=dict(teach.get("learner", {})))
    except ValueError as err:
        raise SessionLogError(path, 1, "teach", str(err).replace("TeachOptions.", "teach.")) from None


def _file_identity(path) -> tuple[int, int] | None:
    """``(device, inode)`` of ``path``, or None if it does not exist."""
    try:
        info = os.stat(path)
    except FileNotFoundError:
        return None
    return info.st_dev, info.st_ino


def _json_line(record) -> str:
    return json.dumps(record, allow_nan=False) + "\n"


def _flag_text(value) -> str:
    return ",".join(value) if isinstance(value, (list, tuple)) else str(value)


def drop_partial_last_line(path) -> None:
    """A session killed while writing a step leaves a last line without its newline and cut short: that step
    was never learned from (the log is written first), so it is dropped. A whole last line that only lacks its
    newline (a file edited by hand) gets it back instead."""
    try:
        with open(path, "rb+") as f:
            data = f.read()
            if not data or data.endswith(b"\n"):
                return
            start = data.rfind(b"\n") + 1
            try:
                json.loads(data[start:])
            except ValueError:
                f.truncate(start)
            else:
                f.write(b"\n")
    except OSError as err:
        raise SessionLogError(path, 0, "file", err.strerror or str(err)) from None

