"""The option homes: every configuration the command line shows, one dataclass each, importing no JAX.

Each dataclass is validated when it is made (``__post_init__``), so an invalid
config cannot exist, and its command-line fields carry their help and parser
(``birl_jax.options.option``): ``birl_jax.cli`` builds its flags from them, so
a new option is one field here. They live together, apart from the code that
runs them, so that ``birl-jax --help`` answers and a bad flag or value is
refused before JAX is imported (a second, not five to forty). Their usual
homes re-export them: ``birl_jax.learner.LearnerConfig``,
``birl_jax.experiment.RunConfig``, ``birl_jax.teacher.TeacherConfig``,
``birl_jax.fit.FitConfig``, ``birl_jax.signals.session.SignalsConfig``,
``birl_jax.teach.TeachOptions``.

The names each field allows are here too; the modules that implement them
take them from here (a test checks that each implementation's table has
exactly these names).
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING, Any

from birl_jax.options import DEFAULT_EPSILON, option, option_fields
from birl_jax.validation import is_traced, require_choice, require_integer, require_interval, require_positive

if TYPE_CHECKING:
    from birl_jax.language import Vocabulary

__all__ = ["ACTION_CHOICES", "CONFIDENCE_RULES", "COUPLINGS", "CRITERIA", "DECODER_PRIORS", "DEFAULT_TIE_TOL",
           "FRAMES", "FRAME_DEFAULTS", "KNOWN", "LABELS", "LEGACY_PLANNERS", "LIKELIHOODS", "MIXTURE_PRIORS",
           "NUM_PROFILES", "PLANNERS", "QUERIES", "REJUVENATIONS", "RESAMPLINGS", "REWARD_SCORINGS", "SCHEMES",
           "STRATEGIES", "TASK_NAMES", "TELEPORT_STRATEGIES", "TEMPERINGS", "UNKNOWN_WORDS", "WALKING_OF",
           "WALKING_STRATEGIES", "FitConfig", "LearnerConfig", "RunConfig", "SignalsConfig", "TeachOptions",
           "TeacherConfig", "frame_default"]

# The paper's Table I has eight profiles (``birl_jax.feedback``).
NUM_PROFILES = 8
# Two Q-values closer than this are tied: both actions are optimal (``birl_jax.mdp``).
DEFAULT_TIE_TOL = 1e-4
# The tasks ``birl_jax.tasks.make_task`` makes.
TASK_NAMES = ("chain", "grid", "object_collecting")
# Neutral names for unknown words, so that a name hints at no meaning (``birl_jax.language``).
UNKNOWN_WORDS = ("ba", "ko", "mi", "zu", "te", "ro", "ni", "fa", "pe", "lo")

# The learner (``birl_jax.learner``; resampling schemes: ``birl_jax.particles.RESAMPLING_SCHEMES``).
SCHEMES = ("history", "table2")
COUPLINGS = ("auto", "map", "mean", "joint")
MIXTURE_PRIORS = ("dirichlet", "pure")
REWARD_SCORINGS = ("auto", "marginal", "collapsed", "plugin")
RESAMPLINGS = ("multinomial", "systematic", "stratified", "residual")
REJUVENATIONS = ("fixed", "adaptive")

# A run (``birl_jax.acquisition``, ``birl_jax.experiment``).
TELEPORT_STRATEGIES = ("active", "random")
WALKING_STRATEGIES = ("plan", "walk")
STRATEGIES = TELEPORT_STRATEGIES + WALKING_STRATEGIES
# --query plan: the walking counterpart of each teleporting strategy.
WALKING_OF = {"active": "plan", "random": "walk"}
QUERIES = ("teleport", "plan")  # --query: the robot placed at each query state, or walking there
CRITERIA = ("mi", "entropy")
ACTION_CHOICES = ("boltzmann", "greedy", "epsilon_greedy")
KNOWN = ("profile", "words")

# Sessions with unlabelled signals (``birl_jax.signals``).
FRAMES = ("feedback", "guidance")
LIKELIHOODS = ("matching", "simple", "model")
CONFIDENCE_RULES = ("normalized", "pairwise")
LABELS = ("prior", "posterior", "sampled")
# A world task's likelihood, labels, confidence and learner error rate when no flag names them, by frame. In the
# feedback frame every hypothesis's labels are equally sharp (0.9 / 0.1), so the frame's probabilities as
# fractional labels favour none; in guidance a goal off the robot's axis has two right moves and a goal on it
# one, and fractional labels favour the sharper, wrong, hypothesis: sampled meanings there (docs/signals.md,
# "Evidence that is right when it says so"). The confidence: at 0.9 96.9 % of the gesture sessions' tasks were
# right, at 0.99 all (EEG: all at 0.9). The learner's error rate: in the feedback frame the matching
# likelihood's confusion already covers the decoder's errors, and 0.05 found 10.8 EEG tasks per session where
# 0.1 found 8.2 (none wrong; 0.02: 3 wrong).
FRAME_DEFAULTS = {"feedback": {"likelihood": "matching", "labels": "prior", "confidence": 0.9, "learner_alpha": 0.05},
                  "guidance": {"likelihood": "simple", "labels": "sampled", "confidence": 0.99, "learner_alpha": 0.1}}
TEMPERINGS = ("balanced", "thesis")
DECODER_PRIORS = ("pooled", "fixed")
PLANNERS = ("random", "greedy", "epsilon-greedy", "task-uncertainty", "signal-uncertainty", "signal-and-goal")
# The first sweeps (results/signals) named the planners by their strategy: what those names mean now.
LEGACY_PLANNERS = {"random": "random", "greedy": "greedy", "egreedy": "epsilon-greedy"}


def frame_default(frame: str, field: str):
    """``FRAME_DEFAULTS``' value of ``field`` in ``frame`` (an unknown frame: the feedback frame's, so that
    validation names the frame, not the field)."""
    return FRAME_DEFAULTS.get(frame, FRAME_DEFAULTS["feedback"])[field]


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
        unknown words mean: ``birl_jax.learner.collapsed``, which a wrong task and a wrong reading of
        the words cannot hold in place: docs/model.md, section 5),
        ``"marginal"`` (over the 8 pure profiles, each with the table filter's emission
        plug-in), ``"plugin"`` (under the posterior-mean mixture and
        emission, kept for comparison), or ``"auto"``: under the pure prior with the ``mean``
        coupling, ``collapsed`` (history scheme, unknown words) or ``marginal``; ``plugin``
        otherwise (``joint`` is exact anyway).
      vocabulary: the utterances; default: the task's default with ``n_unknown`` words.
      known_table: None, or the meanings (indices ``0..F-1``) of the unknown words, given to
        the learner (a baseline that knows the words): the one table, never moved.
      reward_moves: reward particles moved per step (static, so shapes stay fixed);
        default ``max(1, n_reward // 10)``, at most ``n_reward``.
      rejuvenation: how many reward particles move at a step: ``"adaptive"`` (the default:
        ``reward_moves`` in the first ``rejuvenation_warmup`` steps and where the step's
        utterance surprised the particles or reweighted them, down to a quarter where they all
        predicted it alike and well: ``moves.adaptive_movers``) or ``"fixed"`` (``reward_moves``
        every step). On the full-size sweep the
        default's steady rate is about 1.2x the fixed one's, and on the 4 x 4 sweep and runs
        0-9 of the full experiment it learns as fast (docs/performance.md and its history).
      rejuvenation_warmup: under ``"adaptive"``, the number of first steps that make every reward
        move: without it (0) the adaptive count slowed the first steps' exploration, 4.5 points
        fewer runs solved at step 50 on the 4 x 4 sweep.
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
    rejuvenation: str = option("adaptive", "adaptive (every reward move in the warm-up and where a step surprised "
                               "or reweighted the particles, a quarter where they predicted it alike and well) "
                               "or fixed (reward_moves every step)", str)
    rejuvenation_warmup: int = option(100, "first steps that make every reward move (rejuvenation adaptive)", int)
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
        for field in ("mixture_moves", "table_moves", "n_unknown", "rejuvenation_warmup"):
            require_integer(name(field), getattr(self, field), low=0)
        choices = {"scheme": SCHEMES, "coupling": COUPLINGS, "mixture_prior": MIXTURE_PRIORS,
                   "reward_scoring": REWARD_SCORINGS,
                   "resampling": RESAMPLINGS, "rejuvenation": REJUVENATIONS}
        for field, allowed in choices.items():
            require_choice(name(field), getattr(self, field), allowed)
        # epsilon and eta may be traced (``birl_jax.fit`` differentiates the learner's evidence in them):
        # a traced value is checked where it was made, not here
        if not is_traced(self.epsilon):
            require_interval(name("epsilon"), self.epsilon, 0.0, 1.0)
        if self.eta is not None and not is_traced(self.eta) and not self.eta > 0:
            raise ValueError(f"LearnerConfig.eta must be None (hard model) or > 0, got {self.eta!r}")
        require_interval(name("ess_threshold"), self.ess_threshold, 0.0, 1.0)
        require_interval(name("prior_proposals"), self.prior_proposals, 0.0, 1.0)
        if not self.tie_tol >= 0:
            raise ValueError(f"LearnerConfig.tie_tol must be >= 0, got {self.tie_tol!r}")
        require_positive(name("mixture_concentration"), self.mixture_concentration)


@dataclasses.dataclass(frozen=True)
class RunConfig:
    """Static configuration of a run: the learner, the query strategy, the teacher's noise.

    Attributes:
      learner: the learner's configuration (its ``max_steps`` is set to ``steps``).
      steps: interaction steps per run.
      strategy: ``"active"`` or ``"random"`` query states (teleporting), or ``"plan"`` / ``"walk"`` (walking:
        the MI criterion planned from where the robot stands, or a random walk; ``acquisition``).
      criterion: the active criterion (``"mi"`` or ``"entropy"``).
      action_choice: ``"boltzmann"``, ``"greedy"`` or ``"epsilon_greedy"``.
      action_temperature: the Boltzmann temperature of the robot's action choice.
      action_epsilon: exploration of ``epsilon_greedy``.
      teacher_epsilon: the simulated teacher's perceptual noise.
      metric_every: compute the metrics every n steps (and at the last); NaN elsewhere.
      batch_runs: runs vectorised together on a device (a ``vmap`` width); ``None``
        picks ``default_batch_runs``. Results depend on it in the last float bits.
      known: what the learner is told of the truth, a baseline that shows what not knowing
        costs: ``"profile"`` (the teacher's pure profile: the prior is one-hot on it) and/or
        ``"words"`` (the unknown words' true meanings: ``learner.known_table``); ``()``
        by default, the paper's learner. A comma-separated string is accepted.
    """

    learner: LearnerConfig = LearnerConfig()
    steps: int = 200
    strategy: str = "active"
    criterion: str = option("mi", "active criterion: mi or entropy", str)
    action_choice: str = option("boltzmann", "boltzmann, greedy or epsilon_greedy", str)
    action_temperature: float = option(10.0, "Boltzmann temperature of the robot's actions", float)
    action_epsilon: float = 0.1
    teacher_epsilon: float = DEFAULT_EPSILON
    metric_every: int = option(1, "compute the metrics every n steps", int)
    batch_runs: int | None = option(None, "runs vectorised together per device (both learners)", int,
                                    shown="as many as fit a core's cache; a world task: 1")
    known: tuple[str, ...] = option((), "what the learner is told: profile, words or profile,words", str,
                                     shown="nothing: the paper's learner")

    def __post_init__(self):
        known = self.known
        if isinstance(known, str):
            known = [part.strip() for part in known.split(",") if part.strip()]
        if isinstance(known, (list, tuple)):
            object.__setattr__(self, "known", tuple(known))
        self.validate()

    def validate(self) -> None:
        """Raise ValueError naming the first bad field and what is allowed."""
        name = "RunConfig.{}".format
        self.learner.validate()
        require_integer(name("steps"), self.steps, low=1)
        require_integer(name("metric_every"), self.metric_every, low=1)
        if self.batch_runs is not None:
            require_integer(name("batch_runs"), self.batch_runs, low=1)
        for field, allowed in (("strategy", STRATEGIES), ("criterion", CRITERIA),
                               ("action_choice", ACTION_CHOICES)):
            require_choice(name(field), getattr(self, field), allowed)
        require_interval(name("teacher_epsilon"), self.teacher_epsilon, 0.0, 1.0)
        require_positive(name("action_temperature"), self.action_temperature)
        require_interval(name("action_epsilon"), self.action_epsilon, 0.0, 1.0)
        if not isinstance(self.known, tuple) or any(not isinstance(k, str) for k in self.known):
            raise ValueError(f"RunConfig.known must be a list of names from {', '.join(KNOWN)}, got {self.known!r}")
        for item in self.known:
            require_choice(name("known"), item, KNOWN)
        if len(set(self.known)) != len(self.known):
            raise ValueError(f"RunConfig.known: each of {', '.join(KNOWN)} at most once, got {self.known!r}")
        if "profile" in self.known and self.learner.mixture_prior != "pure":
            raise ValueError("RunConfig.known 'profile' needs the pure mixture prior (--mixture-prior pure), "
                             f"got {self.learner.mixture_prior!r}")


@dataclasses.dataclass(frozen=True)
class TeacherConfig:
    """The simulated teacher's parameters (validated when made).

    Attributes:
      epsilon: perceptual noise: the probability that the learner hears a uniformly random utterance.
      eta: None for the hard teacher, else the Boltzmann rationality of a soft one (docs/model.md section 5).
    """

    epsilon: float = option(DEFAULT_EPSILON, "the teacher's perceptual noise, in [0, 1]", float)
    eta: float | None = option(None, "a soft teacher: it judges and names actions with the Boltzmann model of "
                                     "this rationality (none: the hard teacher)", float, flag="--teacher-eta")

    def __post_init__(self):
        require_interval("TeacherConfig.epsilon", self.epsilon, 0.0, 1.0)
        if self.eta is not None and (isinstance(self.eta, bool) or not isinstance(self.eta, (int, float))
                                     or not self.eta > 0):
            raise ValueError(f"TeacherConfig.eta must be None (the hard teacher) or a number > 0, got {self.eta!r}")


@dataclasses.dataclass(frozen=True)
class FitConfig:
    """How a session's fit runs: the optimiser and, for the particle method, its reruns; validated when made.

    Attributes:
      steps: optimiser steps at most (Adam's, not interaction steps).
      lr: Adam's learning rate, decayed along a cosine.
      tol: the stopping tolerance in the unconstrained space: the gradient's max-norm (exact, default 1e-4)
        or the move per learner rerun (particles, default 1e-3); None for the method's default.
      init_eta: where eta starts when the log's header has none.
      refresh: particles: optimiser steps between reruns of the learner.
      samples: particles: posterior draws per rerun for Fisher's identity.
      fd_step: particles: the central finite difference's step for the curvature (unconstrained space).
    """

    steps: int = option(200, "optimiser steps at most (Adam's, not interaction steps)", int,
                        flag="--optimiser-steps", aliases=("--steps",))
    lr: float = option(0.05, "Adam's learning rate, decayed along a cosine", float)
    tol: float | None = option(None, "stop below this gradient max-norm (exact, default 1e-4) or move per learner "
                                     "rerun (particles, default 1e-3), in the unconstrained space", float,
                                shown="the method's")
    init_eta: float = option(1.0, "where eta starts when the log's header has none", float)
    refresh: int = option(20, "particles: optimiser steps between reruns of the learner", int)
    samples: int = option(512, "particles: posterior draws per rerun for Fisher's identity", int)
    fd_step: float = 0.3

    def __post_init__(self):
        name = "FitConfig.{}".format
        for field in ("steps", "refresh", "samples"):
            require_integer(name(field), getattr(self, field), low=1)
        for field in ("lr", "init_eta", "fd_step") + (("tol",) if self.tol is not None else ()):
            require_positive(name(field), _number(name(field), getattr(self, field)))

    def tolerance(self, method: str) -> float:
        """``tol``, or the method's default."""
        return self.tol if self.tol is not None else (1e-4 if method == "exact" else 1e-3)


def _number(label: str, value):
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{label} must be a number, got {value!r}")
    return value


def _on_off(text) -> bool:
    if isinstance(text, bool):
        return text
    if str(text).lower() in ("1", "true", "on", "yes"):
        return True
    if str(text).lower() in ("0", "false", "off", "no"):
        return False
    raise ValueError(f"expected on or off, got {text!r}")


@dataclasses.dataclass(frozen=True)
class SignalsConfig:
    """Static configuration of a session with unlabelled signals (``steps`` and ``batch_runs`` are set by the
    command; the rest are its flags)."""

    signals: str | None = option(None, "the teacher's signals, an .npz with X [n, d] and Y [n] "
                                 "(labels 1..C) or synthetic:d=2,quality=0.9-1.0", str, shown="none")
    frame: str = option("feedback", "the interaction frame, feedback or guidance", str)
    teacher_alpha: float = option(0.0, "the teacher's error rate in the frame", float)
    learner_alpha: float | None = option(None, "the error rate the learner assumes", float,
                                         shown="0.05 in the feedback frame, 0.1 in guidance")
    likelihood: str | None = option(None, "matching (confusion-tempered), simple or model", str,
                                    shown="matching in the feedback frame, simple in guidance")
    shrink: float = option(0.5, "covariance shrinkage lambda of the decoders", float)
    prior: str = option("pooled", "the decoders' NIW prior, pooled or fixed", str)
    confidence: float | None = option(None, "a hypothesis is identified above this probability", float,
                                      shown="0.9 in the feedback frame, 0.99 in guidance")
    confidence_rule: str = option("normalized", "normalized or pairwise (UAI 2014)", str)
    init_steps: int = option(12, "signals collected before any likelihood (random actions)", int)
    calibration: int = option(0, "calibration steps before a fixed decoder (0: self-calibrating)",
                              int)
    calibration_correct: float = option(0.8, "share of correct actions during calibration", float)
    power_prior: bool = option(False, "add the ErrP power prior (feedback frame), on or off", _on_off)
    tempering: str = option("balanced", "the matching likelihood's confusion, balanced or thesis", str)
    labels: str | None = option(None, "the decoders learn each signal with its label probabilities "
                                "before it (prior: the frame's, the thesis's), after it (posterior), or as "
                                "sampled meanings, one per label particle (sampled)", str,
                                shown="prior in the feedback frame, sampled in guidance")
    label_particles: int = option(16, "decoders per hypothesis under --labels sampled, each trained on one "
                                  "sampled assignment of the signals' meanings", int)
    planner: str = option("signal-and-goal", "how the robot chooses where to go: random, greedy, "
                          "epsilon-greedy, task-uncertainty, signal-uncertainty or signal-and-goal", str)
    planner_epsilon: float = option(0.1, "the random actions' share under epsilon-greedy", float)
    planner_samples: int = option(20, "signals sampled from those received for the signal bonus", int)
    planner_goal_weight: float = option(10.0, "signal-and-goal's extra weight of the signal bonus "
                                        "near the probable goals", float)
    steps: int = 500
    batch_runs: int = 1

    def __post_init__(self):
        for field in FRAME_DEFAULTS["feedback"]:
            if getattr(self, field) is None:
                object.__setattr__(self, field, frame_default(self.frame, field))
        self.validate()

    def validate(self) -> None:
        """Raise ValueError naming the first bad field and what is allowed."""
        name = "SignalsConfig.{}".format
        for field, allowed in (("frame", FRAMES), ("likelihood", LIKELIHOODS), ("prior", DECODER_PRIORS),
                               ("confidence_rule", CONFIDENCE_RULES), ("planner", PLANNERS),
                               ("labels", LABELS), ("tempering", TEMPERINGS)):
            require_choice(name(field), getattr(self, field), allowed)
        for field in ("teacher_alpha", "learner_alpha", "shrink", "calibration_correct", "planner_epsilon"):
            require_interval(name(field), getattr(self, field), 0.0, 1.0)
        require_interval(name("confidence"), self.confidence, 0.5, 1.0)
        require_integer(name("steps"), self.steps, low=1)
        require_integer(name("init_steps"), self.init_steps, low=0)
        require_integer(name("planner_samples"), self.planner_samples, low=1)
        require_integer(name("label_particles"), self.label_particles, low=1)
        require_interval(name("planner_goal_weight"), self.planner_goal_weight, 0.0, 1e6)
        require_integer(name("batch_runs"), self.batch_runs, low=1)
        require_integer(name("calibration"), self.calibration, low=0, high=self.steps - 1,
                        bounds=f"in 0..{self.steps - 1} (below --steps)")
        if self.power_prior and self.frame != "feedback":
            raise ValueError("SignalsConfig.power_prior needs the feedback frame (--frame feedback), "
                             f"got {self.frame!r}")

    def describe(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, fields: dict) -> SignalsConfig:
        """The configuration a log header or ``config.json`` describes, the first sweeps' ``strategy`` and
        ``greedy_epsilon`` read as ``planner`` and ``planner_epsilon``."""
        fields = dict(fields)
        if "strategy" in fields:
            strategy = fields.pop("strategy")
            fields.setdefault("planner", LEGACY_PLANNERS.get(strategy, strategy))
        if "greedy_epsilon" in fields:
            fields.setdefault("planner_epsilon", fields.pop("greedy_epsilon"))
        return cls(**fields)


@dataclasses.dataclass(frozen=True)
class TeachOptions:
    """What a teaching session is: the task, the words, the learner's size, the query strategy, the seed.

    Attributes:
      task: the task's spec (``{"name": "object_collecting", "size": 4, ...}``).
      words: the unknown words.
      strategy: ``"active"`` or ``"random"`` query states.
      n_reward: reward particles.
      max_steps: the learner's history capacity: the session ends when it is full.
      seed: the session's seed (see the module docstring).
      epsilon: the learner's perceptual noise, written to the header.
      learner: any other ``LearnerConfig`` options (field -> value), so that every learner option reaches a
        teaching session; written to the header's ``teach`` object where given, so that resume and replay
        build the same learner.
    """

    task: dict
    words: tuple[str, ...]
    strategy: str = "active"
    n_reward: int = 200
    max_steps: int = 200
    seed: int = 0
    epsilon: float = DEFAULT_EPSILON
    learner: dict = dataclasses.field(default_factory=dict)

    def __post_init__(self):
        require_choice("TeachOptions.strategy", self.strategy, TELEPORT_STRATEGIES)
        require_integer("TeachOptions.n_reward", self.n_reward, low=1)
        require_integer("TeachOptions.max_steps", self.max_steps, low=1)
        require_integer("TeachOptions.seed", self.seed, low=0)
        if self.task.get("name") != "object_collecting":
            raise ValueError(f"TeachOptions.task: teach supports object_collecting, got {self.task.get('name')!r}")
        own = {"n_reward", "max_steps", "epsilon", "vocabulary"}
        allowed = sorted({f.name for f in option_fields(LearnerConfig)} - own)
        bad = sorted(set(self.learner) - set(allowed))
        if bad:
            raise ValueError(f"TeachOptions.learner: {', '.join(bad)} not a learner option here; allowed: "
                             f"{', '.join(allowed)}")
        self.learner_config(None)  # the learner's own checks, naming LearnerConfig's fields

    def learner_config(self, vocabulary) -> LearnerConfig:
        """The session's learner: its size, capacity and noise, and ``learner``'s options."""
        return LearnerConfig(n_reward=self.n_reward, vocabulary=vocabulary, max_steps=self.max_steps,
                             epsilon=self.epsilon, **self.learner)

    def header_record(self) -> dict[str, Any]:
        """The header's ``"teach"`` object."""
        record = {"seed": self.seed, "strategy": self.strategy, "n_reward": self.n_reward, "max_steps": self.max_steps}
        return {**record, "learner": dict(self.learner)} if self.learner else record
