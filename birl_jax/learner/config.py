"""The learner's configuration and the static spec resolved from it and a task.

``LearnerConfig`` is validated when it is made (``__post_init__``), so an
invalid config cannot exist. Fields shown on the command line carry their
help text in ``metadata["help"]`` (and their parser in ``metadata["type"]``;
``birl_jax.options.option``): ``birl_jax.cli`` builds its flags from them, so a
new option is one field here.

``resolve(task, config) -> LearnerSpec`` fixes everything else that is static:
the vocabulary, the coupling ``"auto"`` stands for, and the sizes of the
particle stacks.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp

from birl_jax.feedback import NUM_PROFILES
from birl_jax.language import Vocabulary, all_meaning_tables, default_vocabulary
from birl_jax.mdp import DEFAULT_TIE_TOL
from birl_jax.options import DEFAULT_EPSILON, option
from birl_jax.particles import RESAMPLING_SCHEMES
from birl_jax.validation import require_choice, require_integer, require_interval, require_positive

__all__ = ["COUPLINGS", "MIXTURE_PRIORS", "REWARD_SCORINGS", "SCHEMES", "LearnerConfig", "LearnerSpec", "option", "resolve"]

SCHEMES = ("history", "table2")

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
COUPLINGS = ("auto", "map", "mean", "joint")
MIXTURE_PRIORS = ("dirichlet", "pure")
REWARD_SCORINGS = ("auto", "marginal", "collapsed", "plugin")


@dataclasses.dataclass(frozen=True)
class LearnerConfig:
    """Static configuration of the learner (sizes, schemes, tolerances); validated when made.

    Attributes:
      n_reward: reward particles P.
      n_mixture: mixture particles (Dirichlet prior); the pure prior uses the 8 profiles.
      n_tables: meaning-table particles (unless enumerated by the joint coupling).
      max_steps: history capacity: the number of steps a run may take.
      scheme: ``"history"`` or ``"table2"`` (see ``birl_jax.learner``).
      coupling: ``"auto"``, ``"map"``, ``"mean"`` or ``"joint"``.
      mixture_prior: ``"dirichlet"`` (Dirichlet(1) over the simplex) or ``"pure"``.
      reward_scoring: how a reward slot is scored on the history: ``"collapsed"`` (its
        likelihood marginalised over the 8 pure profiles and, word by word, over what the
        unknown words mean: ``birl_jax.learner.collapsed``, the fix of issue 11's lock-in),
        ``"marginal"`` (over the 8 pure profiles, each with the table filter's emission
        plug-in: issue 10's scoring), ``"plugin"`` (under the posterior-mean mixture and
        emission, kept for comparison), or ``"auto"``: under the pure prior with the ``mean``
        coupling, ``collapsed`` (history scheme, unknown words) or ``marginal``; ``plugin``
        otherwise (``joint`` is exact anyway).
      vocabulary: the utterances; default: the task's default with ``n_unknown`` words.
      known_table: None, or the meanings (indices ``0..F-1``) of the unknown words, given to
        the learner (a baseline that knows the words): the one table, never moved.
      reward_moves: reward particles moved per step (static, so shapes stay fixed);
        default ``max(1, n_reward // 10)``, at most ``n_reward``.
      prior_proposals: the fraction of reward proposals drawn afresh from the task's
        prior (an independence Metropolis-Hastings move: it crosses between modes that
        no chain of local mutations connects) instead of ``task.mutate``; 0 for local
        moves only.
      mixture_moves, table_moves: MH sweeps per step over all mixture / table particles (8 over
        the tables: with 2, a word read wrongly can hold a wrong task in place, measured on the
        4 x 4 sweep; docs/results.md).
      vi_iters: backups of a proposal's value iteration.
      ess_threshold: resample when ESS < threshold * particles.
      resampling: ``multinomial``, ``systematic``, ``stratified`` or ``residual``.
      epsilon: perceptual noise of the learner's model.
      eta: None for the hard model, else the Boltzmann rationality of the feedback model.
      tie_tol: tolerance of the optimal-action sets.
      mixture_concentration: concentration of the Dirichlet proposal around a mixture.
      max_joint: largest ``N * 8 * tables * max_steps`` for the joint coupling.
      history_block: the history is scored in blocks of this many steps, only the filled
        ones (a loop with a dynamic trip count), so a step's cost follows the filled
        history, not the capacity ``max_steps``.
    """

    n_reward: int = option(1000, "reward particles", int)
    n_mixture: int = option(256, "mixture particles (Dirichlet prior)", int)
    n_tables: int = option(256, "meaning-table particles", int)
    max_steps: int = 200
    scheme: str = option("history", "history or table2 (the paper's Table II)", str)
    coupling: str = option("auto", "auto, map, mean or joint", str)
    mixture_prior: str = option("pure", "pure (the 8 profiles) or dirichlet (mixtures)", str)
    reward_scoring: str = option("auto", "auto, collapsed (over profiles and words), marginal (over profiles) or plugin", str)
    vocabulary: Vocabulary | None = None
    n_unknown: int = option(10, "unknown words in the default vocabulary", int)
    known_table: tuple[int, ...] | None = None
    reward_moves: int | None = option(None, "reward particles moved per step", int, shown="n_reward // 10, at least 1")
    prior_proposals: float = option(0.1, "fraction of reward proposals drawn from the prior (0: local only)",
                                    float)
    mixture_moves: int = option(2, "MH sweeps over the mixtures per step", int)
    table_moves: int = option(8, "MH sweeps over the tables per step", int)
    vi_iters: int = option(80, "backups per proposal's value iteration", int)
    ess_threshold: float = option(0.5, "resample when ESS < threshold * particles", float)
    resampling: str = option("systematic", "multinomial, systematic, stratified or residual", str)
    epsilon: float = option(DEFAULT_EPSILON, "perceptual noise (the learner's model, and a simulated teacher's)",
                            float)
    eta: float | None = None
    tie_tol: float = DEFAULT_TIE_TOL
    mixture_concentration: float = 50.0
    max_joint: int = 50_000_000
    history_block: int = option(32, "history steps scored per block: a step's cost follows the filled history", int)

    def __post_init__(self):
        self.validate()

    @property
    def num_reward_moves(self) -> int:
        """The resolved number of reward particles moved per step."""
        return max(1, self.n_reward // 10) if self.reward_moves is None else self.reward_moves

    def validate(self) -> None:
        """Raise ValueError naming the first bad field and what is allowed."""
        name = "LearnerConfig.{}".format
        for field in ("n_reward", "n_mixture", "n_tables", "max_steps", "vi_iters", "max_joint", "history_block"):
            require_integer(name(field), getattr(self, field), low=1)
        require_integer(name("reward_moves"), self.reward_moves, 0, self.n_reward, none_ok=True,
                        bounds=f"in [0, n_reward = {self.n_reward}]")
        for field in ("mixture_moves", "table_moves", "n_unknown"):
            require_integer(name(field), getattr(self, field), low=0)
        choices = {"scheme": SCHEMES, "coupling": COUPLINGS, "mixture_prior": MIXTURE_PRIORS,
                   "reward_scoring": REWARD_SCORINGS,
                   "resampling": tuple(RESAMPLING_SCHEMES)}
        for field, allowed in choices.items():
            require_choice(name(field), getattr(self, field), allowed)
        # epsilon and eta may be traced (``birl_jax.fit`` differentiates the learner's evidence in them):
        # a traced value is checked where it was made, not here
        if not isinstance(self.epsilon, jax.core.Tracer):
            require_interval(name("epsilon"), self.epsilon, 0.0, 1.0)
        if self.eta is not None and not isinstance(self.eta, jax.core.Tracer) and not self.eta > 0:
            raise ValueError(f"LearnerConfig.eta must be None (hard model) or > 0, got {self.eta!r}")
        require_interval(name("ess_threshold"), self.ess_threshold, 0.0, 1.0)
        require_interval(name("prior_proposals"), self.prior_proposals, 0.0, 1.0)
        if not self.tie_tol >= 0:
            raise ValueError(f"LearnerConfig.tie_tol must be >= 0, got {self.tie_tol!r}")
        require_positive(name("mixture_concentration"), self.mixture_concentration)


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
        return jnp.maximum(self.config.epsilon, NOISE_FLOOR) if isinstance(self.config.epsilon, jax.core.Tracer) \
            else max(self.config.epsilon, NOISE_FLOOR)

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
