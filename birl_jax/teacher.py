"""A simulated teacher: a true task, a profile mixture, true word meanings, noise.

By default the teacher answers with the hard model (docs/model.md section 3): draw
a profile from M; the robot's action is correct when it is in ``A*(x, R_true)``;
"A" names an optimal action uniformly; the meaning is then said with a
uniformly chosen utterance of that meaning, and with probability epsilon the
learner hears a uniformly random utterance instead. A teacher given its own
rationality eta (``make_teacher(..., eta=ETA)``, ``simulate --teacher-eta``)
judges and names with the Boltzmann model of docs/model.md section 5 instead: the
action counts as correct with probability ``exp(eta (Q(x, a) - max_b Q(x, b)))``
and the action named is drawn from ``softmax(eta Q(x, :))``.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from birl_jax.configs import TeacherConfig
from birl_jax.feedback import NAME_ACTION, NUM_PROFILES, PROFILE_TABLE, SAY_CORRECT, SAY_WRONG
from birl_jax.language import Vocabulary
from birl_jax.mdp import DEFAULT_TIE_TOL, optimal_action_mask, value_iteration
from birl_jax.options import DEFAULT_EPSILON
from birl_jax.sampling import categorical_from_uniform
from birl_jax.validation import require_integer

__all__ = ["Teacher", "TeacherConfig", "make_teacher", "pure_mixture"]


def pure_mixture(profile: int) -> np.ndarray:
    """The one-hot mixture of profile ``1..8`` (Table I numbering)."""
    require_integer("profile", profile, 1, NUM_PROFILES)
    return np.eye(NUM_PROFILES, dtype=np.float32)[profile - 1]


class Teacher(NamedTuple):
    """The teacher's parameters: a pytree, vmappable over runs."""

    optimal_mask: jax.Array  # [S, A] bool, A*(s, R_true)
    mixture: jax.Array  # [8] float32, profile weights
    utterance_meanings: jax.Array  # [U] int32, the true meaning of every utterance
    epsilon: jax.Array  # [] float32, perceptual noise
    q_values: jax.Array | None = None  # [S, A] float32, the true task's Q (the soft teacher's judge)
    eta: jax.Array | None = None  # [] float32, the soft teacher's rationality; None: the hard teacher

    def respond(self, rng_key, state, action) -> jax.Array:
        """The utterance index the learner hears after ``action`` in ``state`` (int32 ``[]``).

        Every draw (profile, named action, utterance, noise, the random utterance, the soft judge) is made
        from one call of six uniforms.
        """
        u = jax.random.uniform(rng_key, (6,))
        if self.eta is None:
            mask = self.optimal_mask[state]
            correct = mask[action]
            name_weights = mask.astype(jnp.float32)
        else:
            q = self.q_values[state]
            correct = u[5] < jnp.exp(self.eta * (q[action] - jnp.max(q)))
            name_weights = jax.nn.softmax(self.eta * q)
        num_actions = self.optimal_mask.shape[-1]
        profile = categorical_from_uniform(u[0], self.mixture)
        response = jnp.asarray(PROFILE_TABLE)[profile, jnp.where(correct, 0, 1)]
        named = categorical_from_uniform(u[1], name_weights)
        meaning = jnp.select(
            [response == NAME_ACTION, response == SAY_CORRECT, response == SAY_WRONG],
            [named, num_actions, num_actions + 1],
            num_actions + 2,
        )
        said = categorical_from_uniform(u[2], (self.utterance_meanings == meaning).astype(jnp.float32))
        heard = categorical_from_uniform(u[3], jnp.ones(self.utterance_meanings.shape, jnp.float32))
        return jnp.where(u[4] < self.epsilon, heard, said).astype(jnp.int32)


def make_teacher(
    task, hypothesis, mixture, vocabulary: Vocabulary, true_table, epsilon: float = DEFAULT_EPSILON,
    *, eta: float | None = None, max_iters: int = 5000, tol: float = 1e-5, tie_tol: float = DEFAULT_TIE_TOL,
) -> Teacher:
    """A teacher for one true hypothesis (solves its task once).

    Args:
      hypothesis: one (unbatched) task hypothesis.
      mixture: ``[8]`` profile weights (see ``pure_mixture``).
      true_table: ``[n_unknown]`` the true meanings of the unknown words.
      eta: None for the hard teacher, else its Boltzmann rationality ``> 0``.
    """
    mixture = np.asarray(mixture, np.float32)
    if mixture.shape != (NUM_PROFILES,) or np.any(mixture < 0) or abs(mixture.sum() - 1) > 1e-5:
        raise ValueError(f"teacher: mixture must be 8 non-negative weights summing to 1, got {mixture}")
    TeacherConfig(float(epsilon), eta)  # the checks
    Q, _ = value_iteration(task.mdp, task.reward(hypothesis), max_iters=max_iters, tol=tol)
    return Teacher(
        optimal_mask=optimal_action_mask(Q, tie_tol),
        mixture=jnp.asarray(mixture),
        utterance_meanings=vocabulary.full_meanings(jnp.asarray(true_table)),
        epsilon=jnp.float32(epsilon),
        q_values=None if eta is None else Q,
        eta=None if eta is None else jnp.float32(eta),
    )
