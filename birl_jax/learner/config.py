"""The learner's configuration and the static spec resolved from it and a task.

``LearnerConfig`` (its home is ``birl_jax.configs``, with every option the
command line shows) is validated when it is made, so an invalid config cannot
exist.

``resolve(task, config) -> LearnerSpec`` fixes everything else that is static:
the vocabulary, the coupling ``"auto"`` stands for, and the sizes of the
particle stacks.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp

from birl_jax.configs import COUPLINGS, MIXTURE_PRIORS, REWARD_SCORINGS, SCHEMES, LearnerConfig
from birl_jax.feedback import NUM_PROFILES
from birl_jax.language import Vocabulary, all_meaning_tables, default_vocabulary
from birl_jax.options import option
from birl_jax.validation import is_traced

__all__ = ["COUPLINGS", "MIXTURE_PRIORS", "REWARD_SCORINGS", "SCHEMES", "LearnerConfig", "LearnerSpec", "option", "resolve"]


# The least perceptual noise the learner's model assumes (``LearnerSpec.epsilon``). At epsilon 0 one answer
# that contradicts a hypothesis gives it weight zero, so a particle filter whose particles all disagree with an
# answer has nothing left to reweight or to move from: it froze and dropped the step (a consistent teacher's
# steps too, whenever the particles had not found the explanation yet). Under the floor such a step costs every
# particle the same factor, and the moves go on to hypotheses that explain it. A hypothesis contradicted k times
# weighs about (NOISE_FLOOR / U)^k against one that explains every answer, 6e-5 per contradiction with U = 16
# utterances: the epsilon-0 posterior to that factor (tested against the exact epsilon-0 posterior). 1e-3, not
# smaller, because the noise term epsilon / U must stay far above float32's rounding of the probabilities it is
# added to (about 1e-6: at 1e-6 a rounding to -1e-7 scored possible answers as impossible). ``replay`` still
# refuses, at epsilon 0, a session that no particle explains without noise (``replay.unexplained_step``).
NOISE_FLOOR = 1e-3


@dataclasses.dataclass(frozen=True, eq=False)
class LearnerSpec:
    """Everything static about a learner: its config, task, vocabulary and particle-stack sizes.

    Attributes:
      coupling: the resolved coupling (``"map"``, ``"mean"`` or ``"joint"``).
      reward_scoring: the resolved scoring of the reward slots (``"marginal"``, ``"plugin"``
        or ``"joint"``, the joint coupling's exact marginal).
      pairs: profiles and tables inferred together (pure prior, ``mean`` coupling).
      num_slots: reward slots ``N = P + reward_moves``.
      num_mixtures, num_tables: ``P_m`` (8 under the pure prior) and ``P_g``.
      all_tables: ``[P_g, n_unknown]`` every meaning table where ``joint`` enumerates them, else None.
    """

    config: LearnerConfig
    task: Any
    vocabulary: Vocabulary
    coupling: str
    reward_scoring: str
    num_slots: int
    num_mixtures: int
    num_tables: int
    all_tables: jax.Array | None

    @property
    def epsilon(self):
        """The noise of the learner's model: ``config.epsilon``, floored at ``NOISE_FLOOR`` (see there)."""
        epsilon = self.config.epsilon
        return jnp.maximum(epsilon, NOISE_FLOOR) if is_traced(epsilon) else max(epsilon, NOISE_FLOOR)

    @property
    def pairs(self) -> bool:
        return self.config.mixture_prior == "pure" and self.coupling == "mean"

    @property
    def num_meanings(self) -> int:
        return self.vocabulary.num_meanings

    @property
    def table_moves(self) -> int:
        """MH sweeps over the tables per step: none where the table is known."""
        return 0 if self.config.known_table is not None else self.config.table_moves


def _vocabulary(task, config: LearnerConfig) -> Vocabulary:
    if config.vocabulary is None:
        return default_vocabulary(task.action_names, config.n_unknown)[0]
    if config.vocabulary.meanings[: task.num_actions] != tuple(task.action_names):
        raise ValueError("LearnerConfig.vocabulary was built for other actions than the task's "
                         f"({', '.join(task.action_names)})")
    return config.vocabulary


def _coupling(config: LearnerConfig, joint_size: int) -> str:
    """The coupling ``config.coupling`` resolves to, or ValueError where ``joint`` cannot be had."""
    joint_ok = config.mixture_prior == "pure" and joint_size <= config.max_joint
    coupling = config.coupling
    if coupling == "auto":
        coupling = "map" if config.scheme == "table2" else ("joint" if joint_ok else "mean")
    if coupling == "joint" and config.scheme != "history":
        raise ValueError("LearnerConfig.coupling 'joint' needs scheme 'history'")
    if coupling == "joint" and not joint_ok:
        raise ValueError(
            "LearnerConfig.coupling 'joint' needs mixture_prior 'pure' and "
            f"(n_reward + reward_moves) * 8 * F**n_unknown * max_steps = {joint_size:,} <= "
            f"max_joint = {config.max_joint:,}"
        )
    return coupling


def _reward_scoring(config: LearnerConfig, coupling: str) -> str:
    """The scoring ``config.reward_scoring`` resolves to, or ValueError where it cannot be had."""
    scoring = config.reward_scoring
    if coupling == "joint":
        if scoring != "auto":
            raise ValueError(f"LearnerConfig.reward_scoring {scoring!r} needs a coupling other than 'joint' "
                             "(which scores the rewards by their exact marginal); allowed with 'joint': auto")
        return "joint"
    if scoring in ("marginal", "collapsed") and config.mixture_prior != "pure":
        raise ValueError(f"LearnerConfig.reward_scoring {scoring!r} needs mixture_prior 'pure' "
                         "(it marginalises the 8 pure profiles); allowed with 'dirichlet': auto, plugin")
    if scoring == "collapsed" and config.known_table is not None:
        raise ValueError("LearnerConfig.reward_scoring 'collapsed' marginalises what the unknown words mean, "
                         "so it needs known_table None; allowed with a known table: auto, marginal, plugin")
    if scoring == "collapsed" and config.scheme != "history":
        raise ValueError("LearnerConfig.reward_scoring 'collapsed' needs scheme 'history' (it caches each slot's "
                         "terms step by step); allowed with 'table2': auto, marginal, plugin")
    if scoring == "auto":
        if config.mixture_prior != "pure" or coupling != "mean":
            return "plugin"
        collapsible = config.scheme == "history" and config.known_table is None
        return "collapsed" if collapsible else "marginal"
    return scoring


def resolve(task, config: LearnerConfig) -> LearnerSpec:
    """The static spec of a learner for a task (raises ValueError for combinations that cannot run)."""
    vocabulary = _vocabulary(task, config)
    num_f, num_u = vocabulary.num_meanings, vocabulary.num_unknown
    known = config.known_table
    if known is not None and (len(known) != num_u or not all(isinstance(f, int) and 0 <= f < num_f for f in known)):
        raise ValueError(f"LearnerConfig.known_table must give each of the {num_u} unknown words a meaning index "
                         f"in [0, {num_f}), got {known!r}")
    num_slots = config.n_reward + config.num_reward_moves
    num_all_tables = 1 if known is not None else num_f**num_u
    coupling = _coupling(config, num_slots * NUM_PROFILES * num_all_tables * config.max_steps)
    enumerate_tables = coupling == "joint"
    if known is not None:
        all_tables = jnp.asarray(known, jnp.int32).reshape(1, num_u) if enumerate_tables else None
    else:
        all_tables = jnp.asarray(all_meaning_tables(num_u, num_f)) if enumerate_tables else None
    return LearnerSpec(
        config=config, task=task, vocabulary=vocabulary, coupling=coupling,
        reward_scoring=_reward_scoring(config, coupling), num_slots=num_slots,
        num_mixtures=NUM_PROFILES if config.mixture_prior == "pure" else config.n_mixture,
        num_tables=num_all_tables if enumerate_tables or known is not None else config.n_tables,
        all_tables=all_tables,
    )
