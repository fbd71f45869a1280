"""A person teaches the signals learner with raw signals: the robot moves, a signal about the move comes back.

``SignalsTeachSession`` is the signals family's teaching session, driven by the same interfaces as the
particle learner's (``web``, ``terminal``) and by an LSL stream (``lsl``). Each step:

1. the robot has made its move (``action`` from ``state`` to ``next_state``, chosen by the world tasks'
   planner, greedily toward the goal once one is identified) and waits;
2. a signal arrives (``d`` numbers whose meaning nobody gives: the page's pad, ``POST /api/signal``, a line of
   the terminal, the next sample of the stream); it is written to the log and fsynced;
3. the learner learns it (``signals.live``) and the robot makes its next move. When it reaches the goal it
   had identified, that task is done and it goes on toward the next one (the person changes their mind when
   they like), as the offline sessions do.

The log is the signals session log of a taught session (``signals.log``: the header without truth, one line
per signal); ``resume`` replays it through the same programs, and ``birl-jax replay LOG`` gives the
posterior the session ended with, bit for bit.
"""

from __future__ import annotations

import math
import os
from typing import Any

import jax
import numpy as np

from birl_jax.configs import SignalsConfig
from birl_jax.experiment import run_key
from birl_jax.signals.datasets import MAX_ABS_SIGNAL
from birl_jax.signals.frames import MEANING_NAMES
from birl_jax.signals.live import (
    SignalSource,
    goal_posterior,
    make_live,
    move_labels,
    parse_source,
    replay_live,
    tasks_done,
)
from birl_jax.signals.log import SignalsLog, SignalsLogError, read_log, taught_header, taught_step
from birl_jax.signals.worlds import World
from birl_jax.teach.engine import LoggedSession, drop_partial_last_line

__all__ = ["SignalError", "SignalsTeachSession"]

SHOWN_SIGNALS = 500  # the received signals the state shows (the decoder's view), the latest


class SignalError(ValueError):
    """A signal the session refuses (not ``dim`` finite numbers): nothing was recorded."""


class SignalsTeachSession(LoggedSession):
    """One teaching session of the signals learner: the robot's move, the log, the learner.

    Construct with ``start(world, source, config, seed, log_path)`` or ``resume(log_path)``; then ``prepare()``
    compiles and (on resume) replays, ``state()`` is the ``/api/state`` object, ``signal(values, step)``
    records one signal and moves on, ``done()`` ends the session.
    """

    page = "teach_signals.html"

    def __init__(self, world: World, source: SignalSource, config: SignalsConfig, seed: int, log_path: str,
                 resumed: SignalsLog | None = None):
        super().__init__(log_path)
        if source.dim is None:
            raise ValueError("--signals: the signals' length is not known yet (an LSL stream's is read when it "
                             "is resolved)")
        self.world, self.source, self.config, self.seed = world, source, config, seed
        self._resumed = resumed
        self.tasks: list[int] = []  # the goals reached once identified, in order
        self._moves: list[tuple[int, int]] = []  # (state, action) of each recorded signal
        self._signals: list[np.ndarray] = []
        self._key = np.asarray(jax.random.key_data(run_key(seed, 0)))  # run 0's, as replay_log reads it

    @property
    def dim(self) -> int:
        return self.source.dim

    @property
    def max_steps(self) -> int:
        return self.config.steps

    @classmethod
    def start(cls, world: World, source: SignalSource, config: SignalsConfig, seed: int,
              log_path: str) -> SignalsTeachSession:
        """A new session; refuses to overwrite an existing file."""
        if os.path.exists(log_path):
            raise FileExistsError(f"--log: {log_path} exists; continue it with --resume {log_path}, or name a new file")
        session = cls(world, source, config, seed, log_path)
        session._create_log(taught_header(world, source, config, seed))
        return session

    @classmethod
    def resume(cls, log_path: str, given: dict[str, Any] | None = None) -> SignalsTeachSession:
        """A session continued from its log. ``given``: flags given on the command line (name -> value), each
        checked against the header; one that differs is refused, naming it."""
        drop_partial_last_line(log_path)
        log = read_log(log_path, allow_empty=True)
        if log.teach is None:
            raise SignalsLogError(log_path, 1, "teach", "is missing: this log was written by run --log, not by "
                                  "birl-jax teach; replay it with birl-jax replay")
        source = parse_source(log.signals_spec)._replace(dim=log.teach["dim"])
        recorded = {"task": log.task, "signals": log.signals_spec, "seed": log.seed, "max_steps": log.config.steps,
                    **log.config.describe()}
        differ = [f"--{name.replace('_', '-')} {value} (the log has {recorded[name]})"
                  for name, value in (given or {}).items()
                  if value is not None and name in recorded and value != recorded[name]]
        if differ:
            raise ValueError(f"--resume {log_path}: these flags differ from the log's header: {'; '.join(differ)}")
        resumed = cls(log.world, source, log.config, log.seed, log_path, log)
        resumed._adopt_log()
        return resumed

    # --- the learner --------------------------------------------------------------------------------------------

    def _prepare(self) -> None:
        self._live = make_live(self.world, self.dim, self.config)
        log = self._resumed
        logged = (log.states, log.actions, log.signals) if log is not None else ([], [], np.zeros((0, self.dim)))
        self._state, outcomes = replay_live(self._live, self._key, *logged)  # a new session: init alone
        # compile the update now (its result discarded), so that the first signal does not wait for it
        jax.block_until_ready(self._live.learn(self._state, 0, 0, np.zeros(self.dim), 0, self._key))
        self.tasks = tasks_done(self.world, outcomes)
        self._moves = [(int(s), int(a)) for s, a in zip(logged[0], logged[1])]
        self._signals = [np.asarray(x, np.float32) for x in logged[2]]
        self.step = len(self._moves)
        self._next_move()

    def _learn(self, s: int, action: int, x: np.ndarray) -> None:
        self._state, outcome = self._live.learn(self._state, s, action, x, self.step, self._key)
        self.tasks += tasks_done(self.world, [jax.device_get(outcome)])
        self._moves.append((s, action))
        self._signals.append(x)
        self.step += 1

    def _next_move(self) -> None:
        if self.step >= self.max_steps:
            self.is_done, self.reason = True, f"the learner's history is full ({self.max_steps} signals)"
        self._move = jax.device_get(self._live.act(self._state, self.step, self._key))  # one transfer a move
        self._from, self._action = int(self._move.state), int(self._move.action)

    # --- what the interfaces call -------------------------------------------------------------------------------

    def check_signal(self, values) -> np.ndarray:
        """``values`` as a float32 signal, or ``SignalError`` naming what is wrong (nothing is recorded)."""
        if not isinstance(values, (list, tuple, np.ndarray)) or len(values) != self.dim:
            shown = f"{len(values)} values" if isinstance(values, (list, tuple, np.ndarray)) else repr(values)[:40]
            raise SignalError(f"signal must be a list of {self.dim} numbers (--signals {self.source.spec}), got "
                              f"{shown}")
        if not all(isinstance(v, (int, float, np.floating, np.integer)) and not isinstance(v, bool)
                   and math.isfinite(v) and abs(v) <= MAX_ABS_SIGNAL for v in values):
            raise SignalError(f"signal must hold {self.dim} finite numbers within +-{MAX_ABS_SIGNAL:g}, got "
                              f"{str(list(values))[:80]}")
        return np.asarray(values, np.float32)

    def signal(self, values, step: int | None = None) -> dict[str, Any]:
        """Record the signal about the move awaiting one, then learn it; returns the new ``state()``.

        Raises:
          SignalError: ``values`` is not ``dim`` finite numbers, or ``step`` not an integer (nothing recorded).
          StaleAnswer: ``step`` is not the current step, or the session has ended (nothing recorded).
        """
        self.wait_ready()
        if step is not None and (not isinstance(step, int) or isinstance(step, bool)):
            raise SignalError(f"step must be an integer, got {step!r}")
        x = self.check_signal(values)

        def build():
            s, action = self._from, self._action
            record = taught_step(self.step, s, action, x, self._identified())

            def learn():
                self._learn(s, action, x)
                self._next_move()

            return record, learn

        return self._record(step, build)

    def _labelling(self) -> int:
        """The hypothesis whose labels the decoder's view shows: the most probable; while several tie for it (the
        log-likelihoods just reset after a task), the last task's."""
        posterior = np.asarray(self._move.posterior)
        if self.tasks and np.sum(posterior == posterior.max()) > 1:
            return int(np.flatnonzero(np.asarray(self.world.goals) == self.tasks[-1])[0])
        return int(self._move.best)

    def _goal(self, hypothesis) -> int:
        return int(self.world.goals[int(hypothesis)])

    def _identified(self) -> int | None:
        return self._goal(self._move.best) if bool(self._move.confident) else None

    def _state_locked(self) -> dict[str, Any]:
        move, world, labelling = self._move, self.world, self._labelling()
        shown = slice(max(0, self.step - SHOWN_SIGNALS), self.step)
        states, actions = np.asarray(self._moves[shown], np.int64).reshape(-1, 2).T
        received = np.asarray(self._signals[shown], np.float32).reshape(-1, self.dim)
        return {
            "step": self.step, "state": self._from, "action": self._action, "actions": list(world.action_names),
            "next_state": int(world.next_state[self._from, self._action]), "identified": self._identified(),
            "posterior": goal_posterior(world, move.posterior).tolist(), "tasks": list(self.tasks),
            "dim": self.dim, "confidence": float(move.confidence), "best": self._goal(move.best),
            "grid": _grid_size(world), "max_steps": self.max_steps, "frame": self.config.frame,
            "meanings": list(MEANING_NAMES[self.config.frame]),
            "received": received[:, :2].tolist(),
            "labels": move_labels(world, self.config, labelling, states, actions).tolist(),
            "labelled_by": self._goal(labelling),
            "source": self.source.kind, "stream": self.source.stream, "paused": self.paused,
            "done": self.is_done, "reason": self.reason, "log": self.log_path,
        }

    def summary(self) -> dict[str, Any]:
        """What the learner believes now: its most probable goal and confidence, the tasks it did."""
        move = self._move
        return {"steps": self.step, "goal": self._goal(move.best),
                "confidence": float(move.confidence), "identified": self._identified(), "tasks": list(self.tasks),
                "reason": self.reason,
                "median_step_seconds": float(np.median(self.latencies)) if self.latencies else None}


def _grid_size(world: World) -> int | None:
    """The side of a ``gridworld:N`` world (the page draws it as a grid), else None."""
    spec = world.spec
    return int(spec.split(":")[1]) if spec.startswith("gridworld:") else None
