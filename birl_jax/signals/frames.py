"""Interaction frames: what the teacher means after a robot action, under each task hypothesis.

- ``feedback`` (C = 2): meaning 1 "correct" if the action is optimal for the hypothesis, else meaning 2
  "incorrect" (``lfui``'s ``Discrete_mdp_feedback_frame``).
- ``guidance`` (C = 4): the action the robot should take in the state it acted from, uniform over the
  optimal ones among the world's first four actions (the gridworld's N, S, E, W, the order of the
  thesis's guidance frame); where only the no-op is optimal (the goal) the teacher has nothing to
  indicate and the four are equally likely (``Discrete_mdp_guidance_frame`` gives the no-op a meaning of
  its own; the shared gesture set has none).

A frame's error rate ``alpha`` moves that much probability to the other meanings, evenly:
``p' = (1 - alpha) p + alpha (1 - p) / (C - 1)``. The teacher's rate and the learner's assumed one are
separate options (the thesis: teacher 0, the errors are in the recorded signals; learner 0.1).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from birl_jax.configs import FRAMES

__all__ = ["FRAMES", "MEANING_NAMES", "meaning_labels", "meaning_probs", "num_meanings"]

MEANING_NAMES = {"feedback": ("correct", "incorrect"), "guidance": ("up (N)", "down (S)", "right (E)", "left (W)")}


def num_meanings(frame: str) -> int:
    """C: 2 for feedback, 4 for guidance."""
    return len(MEANING_NAMES[frame])


def meaning_probs(frame: str, optimal_here: jax.Array, action, alpha) -> jax.Array:
    """``p(meaning | hypothesis, state, action)`` ``[H, C]`` from ``optimal_here [H, A]`` (the state's optimal
    actions under each hypothesis), the action taken and the frame's error rate ``alpha``."""
    if frame == "feedback":
        correct = optimal_here[:, action].astype(jnp.result_type(float))
        probs = jnp.stack([correct, 1.0 - correct], axis=-1)
    elif frame == "guidance":
        moves = optimal_here[:, :4].astype(jnp.result_type(float))
        total = moves.sum(axis=-1, keepdims=True)
        probs = jnp.where(total > 0, moves / jnp.maximum(total, 1.0), 0.25)
    else:
        raise ValueError(f"frame must be one of {', '.join(FRAMES)}, got {frame!r}")
    count = probs.shape[-1]
    return (1.0 - alpha) * probs + alpha * (1.0 - probs) / (count - 1)


def meaning_labels(frame: str, optimal_rows: np.ndarray, actions: np.ndarray) -> np.ndarray:
    """``[T]`` int: the most probable meaning of each move under one hypothesis (NumPy, for display), from
    ``optimal_rows [T, A]`` (its optimal actions in each move's state) and ``actions [T]``: ``meaning_probs``'s
    argmax, -1 where its meanings are all equally likely (guidance at the goal)."""
    optimal_rows = np.asarray(optimal_rows, bool)
    if frame == "feedback":
        return np.where(optimal_rows[np.arange(len(actions)), actions], 0, 1)
    moves = optimal_rows[:, :4]
    return np.where(moves.any(axis=1) & ~moves.all(axis=1), moves.argmax(axis=1), -1)
