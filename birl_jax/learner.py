"""The learner: three particle filters over rewards, feedback mixtures and meaning tables.

``make_learner(task, config) -> Learner(init, step)`` in the init/step style:
``init(rng_key) -> LearnerState`` and ``step(rng_key, state, state_x, action,
utterance) -> (state, info)``, both pure and jittable, vmappable over runs.

**Reward particles live in slots.** The cached Q-values of the reward
particles are the learner's big array (``[N, S, A]``). Particles are an index
map ``slot[P]`` into ``N = P + reward_moves`` slots, so resampling copies only
indices, and a moved particle writes its new hypothesis and Q into a free slot
(at most P slots are referenced, so ``reward_moves`` are always free). No Q is
ever gathered particle by particle.

**Schemes** (``config.scheme``):

- ``"history"`` (the default): at every step each filter is re-scored on the
  whole history under the current estimate of the other two; the change of a
  particle's score is its incremental weight (SMC with a moving target), the
  ESS triggers resampling, and every step ``reward_moves`` reward particles,
  every mixture particle and every meaning table take a Metropolis-Hastings
  move scored on the whole history. Reward proposals are ``task.mutate``
  (symmetric) with a fresh value iteration for each proposal.
- ``"table2"``: the paper's Table II as written: sample a meaning f_t from
  ``p(f | g_t)`` under the MAP meaning table, update each filter's weights with
  the current observation only, plugging in the MAP of the others, resample
  on low ESS, and jitter (move without accept/reject) resampled particles.

**Coupling** (``config.coupling``), how a filter sees the other two:

- ``"map"``: their maximum-a-posteriori particle (the paper's choice, the
  default of ``table2``).
- ``"mean"``: their posterior mean. The likelihood is linear in the mixture
  and in the emission matrix ``p(g | f, m)``, so at each step this
  marginalises the other filters' particles exactly (the default of
  ``history`` when ``joint`` is not available). Under the pure-profile prior
  (the default) profiles and tables are not split: each table particle
  carries the exact posterior over the 8 profiles given the reward
  posterior, tables are scored by their marginal over profiles, and rewards
  see one mean emission matrix per profile. Plugging the mean mixture into the
  table filter instead is what lets "an unknown word taken as NONE while the
  mixture splits between profiles 2 and 3" support itself (MODEL.md, and seen
  here with the Dirichlet prior).
- ``"joint"``: full marginalisation: the profiles (pure prior) and meaning
  tables are enumerated and weighted exactly given each reward particle, and
  rewards are scored by their marginal likelihood. Exact up to the reward
  particles; available when ``8 * F**n_unknown`` is small. ``"auto"`` picks
  ``joint`` where available, else ``mean`` (``map`` under ``table2``).

Why the default: MODEL.md section 5 records two failures of the literal
scheme (a self-supporting wrong pair of MAP plug-ins; reward particles
collapsing on a wrong cell and never moving again). Re-scoring on the whole
history lets an early mistake of one filter be undone once the others
improve; MH moves at every step keep the reward particles exploring even when
their weights are equal. The value iteration of a proposal starts from zero
(``warm_start=False``): measured on the object task, a cold start with 80
backups gives the converged optimal-action sets in all but 1e-4 of the states,
whereas a start from the parent's values breaks genuine ties and needs about
200 backups for the same (``benchmarks/README.md``).

The robot's own action carries no information about the task here (the
learner chooses it), so the paper's ``p(A_t | R_t)`` factor is left out.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from jax.scipy.special import gammaln

from birl_jax.feedback import NAME_ACTION, PROFILE_TABLE, SAY_CORRECT, SAY_NONE, SAY_WRONG, action_model
from birl_jax.language import Vocabulary, all_meaning_tables, default_vocabulary
from birl_jax.mdp import DEFAULT_TIE_TOL, value_iteration
from birl_jax.particles import RESAMPLING_SCHEMES, effective_sample_size, normalize, resample_if_needed

__all__ = [
    "COUPLINGS",
    "History",
    "Learner",
    "LearnerConfig",
    "LearnerState",
    "MIXTURE_PRIORS",
    "MixtureFilter",
    "RewardFilter",
    "SCHEMES",
    "TableFilter",
    "make_learner",
]

SCHEMES = ("history", "table2")
COUPLINGS = ("auto", "map", "mean", "joint")
MIXTURE_PRIORS = ("dirichlet", "pure")


@dataclasses.dataclass(frozen=True)
class LearnerConfig:
    """Static configuration of the learner (sizes, schemes, tolerances).

    Attributes:
      n_reward: reward particles P.
      n_mixture: mixture particles (Dirichlet prior); the pure prior uses the 8 profiles.
      n_tables: meaning-table particles (unless enumerated by the joint coupling).
      max_steps: history capacity: the number of steps a run may take.
      scheme: ``"history"`` or ``"table2"`` (see the module docstring).
      coupling: ``"auto"``, ``"map"``, ``"mean"`` or ``"joint"``.
      mixture_prior: ``"dirichlet"`` (Dirichlet(1) over the simplex) or ``"pure"``.
      vocabulary: the utterances; default: the task's default with ``n_unknown`` words.
      reward_moves: reward particles moved per step (static, so shapes stay fixed);
        default ``max(1, n_reward // 10)``, at most ``n_reward``.
      mixture_moves, table_moves: MH sweeps per step over all mixture / table particles.
      vi_iters: backups of a proposal's value iteration.
      warm_start: start a proposal's value iteration from its parent's values.
      ess_threshold: resample when ESS < threshold * particles.
      resampling: ``multinomial``, ``systematic``, ``stratified`` or ``residual``.
      epsilon: perceptual noise of the learner's model.
      eta: None for the hard model, else the Boltzmann rationality of the feedback model.
      tie_tol: tolerance of the optimal-action sets.
      mixture_concentration: concentration of the Dirichlet proposal around a mixture.
      max_joint: largest ``N * 8 * tables * max_steps`` for the joint coupling.
    """

    n_reward: int = 1000
    n_mixture: int = 256
    n_tables: int = 256
    max_steps: int = 200
    scheme: str = "history"
    coupling: str = "auto"
    mixture_prior: str = "pure"
    vocabulary: Vocabulary | None = None
    n_unknown: int = 10
    reward_moves: int | None = None
    mixture_moves: int = 2
    table_moves: int = 2
    vi_iters: int = 80
    warm_start: bool = False
    ess_threshold: float = 0.5
    resampling: str = "systematic"
    epsilon: float = 0.1
    eta: float | None = None
    tie_tol: float = DEFAULT_TIE_TOL
    mixture_concentration: float = 50.0
    max_joint: int = 50_000_000

    @property
    def num_reward_moves(self) -> int:
        """The resolved number of reward particles moved per step."""
        return max(1, self.n_reward // 10) if self.reward_moves is None else self.reward_moves

    def validate(self) -> None:
        """Raise ValueError naming the first bad field and what is allowed."""

        def positive_int(name):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"LearnerConfig.{name} must be an integer >= 1, got {value!r}")

        for name in ("n_reward", "n_mixture", "n_tables", "max_steps", "vi_iters", "max_joint"):
            positive_int(name)
        moves = self.reward_moves
        if moves is not None and (isinstance(moves, bool) or not isinstance(moves, int)
                                  or not 0 <= moves <= self.n_reward):
            raise ValueError(f"LearnerConfig.reward_moves must be None or an integer in [0, n_reward = "
                             f"{self.n_reward}], got {moves!r}")
        for name in ("mixture_moves", "table_moves", "n_unknown"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise ValueError(f"LearnerConfig.{name} must be an integer >= 0, got {value!r}")
        choices = {"scheme": SCHEMES, "coupling": COUPLINGS, "mixture_prior": MIXTURE_PRIORS,
                   "resampling": tuple(RESAMPLING_SCHEMES)}
        for name, allowed in choices.items():
            if getattr(self, name) not in allowed:
                raise ValueError(f"LearnerConfig.{name} must be one of {', '.join(allowed)}, "
                                 f"got {getattr(self, name)!r}")
        if not 0.0 <= self.epsilon <= 1.0:
            raise ValueError(f"LearnerConfig.epsilon must be in [0, 1], got {self.epsilon!r}")
        if self.eta is not None and not self.eta > 0:
            raise ValueError(f"LearnerConfig.eta must be None (hard model) or > 0, got {self.eta!r}")
        if not 0.0 <= self.ess_threshold <= 1.0:
            raise ValueError(f"LearnerConfig.ess_threshold must be in [0, 1], got {self.ess_threshold!r}")
        if not self.tie_tol >= 0:
            raise ValueError(f"LearnerConfig.tie_tol must be >= 0, got {self.tie_tol!r}")
        if not self.mixture_concentration > 0:
            raise ValueError("LearnerConfig.mixture_concentration must be > 0, "
                             f"got {self.mixture_concentration!r}")


class History(NamedTuple):
    """The steps seen so far, in fixed-size buffers."""

    states: jax.Array  # [T] int32
    actions: jax.Array  # [T] int32
    utterances: jax.Array  # [T] int32
    count: jax.Array  # [] int32, steps filled


class _Features(NamedTuple):
    """The action model of each slot at each history step (see ``feedback.action_model``)."""

    named: jax.Array  # [N, T, A] distribution of the action named under "A"
    p_correct: jax.Array  # [N, T] probability that the step's action is correct


class RewardFilter(NamedTuple):
    """Reward particles as an index map into slots of hypotheses with cached Q."""

    hypotheses: Any  # pytree, leaves [N, ...]
    q_values: jax.Array  # [N, S, A] float32
    features: _Features  # cached action models at the history steps
    log_lik: jax.Array  # [N] float32, whole-history score under the current coupling
    slot: jax.Array  # [P] int32, each particle's slot
    log_weights: jax.Array  # [P] float32


class MixtureFilter(NamedTuple):
    mixtures: jax.Array  # [P_m, 8] float32
    log_lik: jax.Array  # [P_m] float32
    log_weights: jax.Array  # [P_m] float32


class TableFilter(NamedTuple):
    tables: jax.Array  # [P_g, n_unknown] int32
    log_lik: jax.Array  # [P_g] float32
    log_weights: jax.Array  # [P_g] float32


class LearnerState(NamedTuple):
    rewards: RewardFilter
    mixtures: MixtureFilter
    tables: TableFilter
    history: History
    profile_emission: jax.Array  # [8, F, U] float32, the p(g | f) each profile's scoring plugs in
    log_evidence: jax.Array  # [] float32, running sum of log predictive probabilities


class Learner(NamedTuple):
    """The learner's pure functions and its resolved static configuration."""

    init: Any
    step: Any
    config: LearnerConfig
    vocabulary: Vocabulary
    coupling: str
    num_slots: int

    # Posterior summaries (pure functions of a state).
    def slot_weights(self, state: LearnerState) -> jax.Array:
        """``[N]`` posterior weight of each reward slot (zero where unreferenced)."""
        return _slot_weights(state.rewards, self.num_slots)

    def mixture_mean(self, state: LearnerState) -> jax.Array:
        """``[8]`` posterior-mean profile weights."""
        w = jnp.exp(normalize(state.mixtures.log_weights))
        return w @ state.mixtures.mixtures

    def meaning_marginals(self, state: LearnerState) -> jax.Array:
        """``[n_unknown, F]`` posterior probability of each meaning for each unknown word."""
        w = jnp.exp(normalize(state.tables.log_weights))
        one_hot = jax.nn.one_hot(state.tables.tables, self.vocabulary.num_meanings)
        return jnp.einsum("j,jwf->wf", w, one_hot)

    def mean_reward(self, state: LearnerState, task) -> jax.Array:
        """``[S, A]`` posterior-mean reward."""
        return jnp.einsum("n,nsa->sa", self.slot_weights(state), task.reward(state.rewards.hypotheses))


def _slot_weights(rewards: RewardFilter, num_slots: int) -> jax.Array:
    w = jnp.exp(normalize(rewards.log_weights))
    return jax.ops.segment_sum(w, rewards.slot, num_segments=num_slots)


# ----------------------------------------------------------------------------------------------
# Likelihood pieces over the history. Responses are indexed as in feedback.RESPONSES.


def _history_features(q_values, history: History, eta, tie_tol) -> _Features:
    """Action models of every slot at every history step."""
    q_hist = q_values[:, history.states, :]  # [N, T, A]
    named, p_correct = action_model(q_hist, history.actions[None, :], eta, tie_tol)
    return _Features(named, p_correct)


def _responses(features: _Features, emission_at_g: jax.Array) -> jax.Array:
    """``p(g_t | response r)`` per slot and step: ``[N, T, 4]``.

    ``emission_at_g[T, F]`` is ``p(g_t | f)`` at each step's heard utterance.
    """
    num_actions = features.named.shape[-1]
    name = jnp.einsum("nta,ta->nt", features.named, emission_at_g[:, :num_actions])
    fixed = jnp.broadcast_to(emission_at_g[None, :, num_actions:], name.shape + (3,))
    return jnp.concatenate([name[..., None], fixed], axis=-1)


def _profile_likelihoods(features: _Features, emission_at_g: jax.Array) -> jax.Array:
    """``p(g_t | slot, profile k, emission)``: ``[N, T, 8]``."""
    responses = _responses(features, emission_at_g)
    p = features.p_correct[..., None]
    return p * responses[..., PROFILE_TABLE[:, 0]] + (1 - p) * responses[..., PROFILE_TABLE[:, 1]]


def _profile_likelihoods_each(features: _Features, emission_at_g: jax.Array) -> jax.Array:
    """Like ``_profile_likelihoods`` with one emission per profile: ``[8, T, F]`` -> ``[N, T, 8]``."""
    responses = jax.vmap(lambda e: _responses(features, e))(emission_at_g)  # [8, N, T, 4]
    profiles = jnp.arange(8)
    on_correct = responses[profiles, ..., PROFILE_TABLE[:, 0]]  # [8, N, T]
    on_wrong = responses[profiles, ..., PROFILE_TABLE[:, 1]]
    p = features.p_correct[None]
    return jnp.moveaxis(p * on_correct + (1 - p) * on_wrong, 0, -1)


def _profile_meaning_average(features: _Features, slot_weights: jax.Array) -> jax.Array:
    """``pbar[t, k, f] = sum_s w_s p_k(f | x_t, a_t, R_s)``: ``[T, 8, F]``."""
    p = features.p_correct  # [N, T]
    named_correct = jnp.einsum("n,nt,nta->ta", slot_weights, p, features.named)
    named_wrong = jnp.einsum("n,nt,nta->ta", slot_weights, 1 - p, features.named)
    p_bar = slot_weights @ p  # [T]
    num_t, num_actions = named_correct.shape

    def answer(response, named, prob):  # [T, F]
        fixed = jnp.zeros((num_t, 3))
        if response == NAME_ACTION:
            return jnp.concatenate([named, fixed], axis=-1)
        column = {SAY_CORRECT: 0, SAY_WRONG: 1, SAY_NONE: 2}[response]
        return jnp.concatenate([jnp.zeros((num_t, num_actions)), fixed.at[:, column].set(prob)], axis=-1)

    rows = [answer(int(c), named_correct, p_bar) + answer(int(w), named_wrong, 1 - p_bar) for c, w in PROFILE_TABLE]
    return jnp.stack(rows, axis=1)


def _valid(history: History) -> jax.Array:
    return jnp.arange(history.states.shape[0]) < history.count  # [T]


def _masked_log_sum(likelihoods: jax.Array, valid: jax.Array) -> jax.Array:
    """``sum_t log p_t`` over valid steps (last axis T); invalid steps count as probability 1."""
    return jnp.sum(jnp.where(valid, jnp.log(jnp.where(valid, likelihoods, 1.0)), 0.0), axis=-1)


def _emission_at_steps(emission: jax.Array, history: History) -> jax.Array:
    """``p(g_t | f)`` for each step: emission ``[..., F, U]`` -> ``[..., T, F]``."""
    return jnp.swapaxes(jnp.take(emission, history.utterances, axis=-1), -1, -2)


def _table_log_lik(vocabulary: Vocabulary, tables, history: History, meanings_q, epsilon) -> jax.Array:
    """Whole-history log-likelihood of each table: ``[P_g, ...]``.

    ``p(g_t | m) = (1 - e) q_t(m(g_t)) / |{g : m(g) = m(g_t)}| + e / U`` with
    ``meanings_q[T, ..., F]`` the predictive meaning distribution at each step
    (extra axes, e.g. one per profile, carry through).
    """
    full = vocabulary.full_meanings(tables)  # [P_g, U]
    counts = jnp.sum(jax.nn.one_hot(full, vocabulary.num_meanings), axis=1)  # [P_g, F]
    meaning_of_g = full[:, history.utterances]  # [P_g, T]
    q = jnp.moveaxis(meanings_q, -1, 0)[meaning_of_g, jnp.arange(meaning_of_g.shape[1])[None, :]]  # [P_g, T, ...]
    c = jnp.take_along_axis(counts, meaning_of_g, axis=1)
    c = c.reshape(c.shape + (1,) * (q.ndim - 2))
    lik = (1 - epsilon) * q / c + epsilon / vocabulary.num_utterances
    return _masked_log_sum(jnp.moveaxis(lik, 1, -1), _valid(history))


def _step_info(log_predictive, ess_reward, ess_mixture, ess_tables, resampled_reward, accept_reward,
               accept_mixture, accept_tables) -> dict[str, jax.Array]:
    """The step's diagnostics: the log predictive of the utterance, ESS and MH acceptance per filter."""
    return dict(log_predictive=log_predictive, ess_reward=ess_reward, ess_mixture=ess_mixture,
                ess_tables=ess_tables, resampled_reward=resampled_reward, accept_reward=accept_reward,
                accept_mixture=accept_mixture, accept_tables=accept_tables)


def _dirichlet_log_pdf(x, alpha):
    return gammaln(alpha.sum(-1)) - gammaln(alpha).sum(-1) + jnp.sum((alpha - 1) * jnp.log(x), axis=-1)


def _propose_mixtures(rng_key, mixtures, concentration):
    """Dirichlet proposal around each mixture and the log proposal ratio ``log q(M|M') - log q(M'|M)``."""

    def alpha(m):
        return concentration * m + 0.05

    proposal = jax.random.dirichlet(rng_key, alpha(mixtures))
    proposal = jnp.maximum(proposal, 1e-30)
    proposal = proposal / proposal.sum(-1, keepdims=True)
    log_ratio = _dirichlet_log_pdf(mixtures, alpha(proposal)) - _dirichlet_log_pdf(proposal, alpha(mixtures))
    return proposal, log_ratio


def _propose_tables(rng_key, tables, num_meanings):
    """Redraw the meaning of one uniformly chosen word (a symmetric proposal)."""
    word_key, meaning_key = jax.random.split(rng_key)
    num, width = tables.shape
    word = jax.random.randint(word_key, (num,), 0, width)
    meaning = jax.random.randint(meaning_key, (num,), 0, num_meanings)
    return jnp.where(jnp.arange(width) == word[:, None], meaning[:, None], tables)


def _metropolis(rng_key, log_target_new, log_target_old, log_proposal_ratio=0.0):
    """Accept mask of a Metropolis-Hastings step (NaN-safe: NaN proposals are rejected)."""
    log_alpha = log_target_new - log_target_old + log_proposal_ratio
    u = jax.random.uniform(rng_key, log_target_new.shape)
    return jnp.log(u) < jnp.where(jnp.isnan(log_alpha), -jnp.inf, log_alpha)


# ----------------------------------------------------------------------------------------------


def make_learner(task, config: LearnerConfig | None = None) -> Learner:
    """Build the learner for a task (validates the config eagerly)."""
    config = config or LearnerConfig()
    config.validate()
    if config.vocabulary is not None:
        vocabulary = config.vocabulary
        if vocabulary.meanings[: task.num_actions] != tuple(task.action_names):
            raise ValueError("LearnerConfig.vocabulary was built for other actions than the task's "
                             f"({', '.join(task.action_names)})")
    else:
        vocabulary, _ = default_vocabulary(task.action_names, config.n_unknown)
    num_f, num_u = vocabulary.num_meanings, vocabulary.num_unknown
    num_tables_all = num_f**num_u
    num_slots = config.n_reward + config.num_reward_moves
    joint_size = num_slots * 8 * num_tables_all * config.max_steps
    joint_ok = config.mixture_prior == "pure" and joint_size <= config.max_joint
    coupling = config.coupling
    if coupling == "auto":
        coupling = "map" if config.scheme == "table2" else ("joint" if joint_ok else "mean")
    if coupling == "joint":
        if config.scheme != "history":
            raise ValueError("LearnerConfig.coupling 'joint' needs scheme 'history'")
        if not joint_ok:
            raise ValueError(
                "LearnerConfig.coupling 'joint' needs mixture_prior 'pure' and "
                f"(n_reward + reward_moves) * 8 * F**n_unknown * max_steps = {joint_size:,} <= "
                f"max_joint = {config.max_joint:,}"
            )
    enumerate_tables = coupling == "joint"
    num_tables = num_tables_all if enumerate_tables else config.n_tables
    num_mixtures = 8 if config.mixture_prior == "pure" else config.n_mixture
    eta, tie_tol, epsilon = config.eta, config.tie_tol, config.epsilon
    num_moves = config.num_reward_moves
    all_tables = jnp.asarray(all_meaning_tables(num_u, num_f)) if enumerate_tables else None

    def solve(hypotheses, init_values=None):
        q, _ = value_iteration(task.mdp, task.reward(hypotheses), max_iters=config.vi_iters,
                               init_values=init_values)
        return q

    def emission_matrix(tables_filter: TableFilter) -> jax.Array:
        """The coupling's emission plug-in ``[F, U]``."""
        if coupling == "map":
            best = tables_filter.tables[jnp.argmax(tables_filter.log_weights)]
            return vocabulary.emission_probs(best, epsilon)
        w = jnp.exp(normalize(tables_filter.log_weights))
        return jnp.einsum("j,jfu->fu", w, vocabulary.emission_probs(tables_filter.tables, epsilon))

    def mixture_plugin(mixtures_filter: MixtureFilter) -> jax.Array:
        if coupling == "map":
            return mixtures_filter.mixtures[jnp.argmax(mixtures_filter.log_weights)]
        return jnp.exp(normalize(mixtures_filter.log_weights)) @ mixtures_filter.mixtures

    def reward_plugin(rewards: RewardFilter) -> jax.Array:
        """Slot weights ``[N]``: the posterior, or one-hot at the MAP particle's slot."""
        if coupling == "map":
            return jax.nn.one_hot(rewards.slot[jnp.argmax(rewards.log_weights)], num_slots)
        return _slot_weights(rewards, num_slots)

    def joint_log_lik(features: _Features, history: History) -> jax.Array:
        """``log p(D | slot, profile k, table j)``: ``[N, 8, P_g]``."""
        emission = _emission_at_steps(vocabulary.emission_probs(all_tables, epsilon), history)  # [P_g, T, F]
        lik = jax.vmap(_profile_likelihoods, in_axes=(None, 0), out_axes=-1)(features, emission)  # [N,T,8,P_g]
        return _masked_log_sum(jnp.moveaxis(lik, 1, -1), _valid(history))

    def reward_scores(features: _Features, history: History, mixture, profile_emission) -> jax.Array:
        """Whole-history score of each slot under the coupling: ``[N]``.

        ``log prod_t sum_k M_k sum_f p_k(f | x_t, a_t, R_s) E_k(f, g_t)`` with
        the mixture and per-profile emission plug-ins; exact marginal under ``joint``.
        """
        if coupling == "joint":
            return jax.nn.logsumexp(joint_log_lik(features, history), axis=(1, 2)) - math.log(8 * num_tables)
        lik = _profile_likelihoods_each(features, _emission_at_steps(profile_emission, history)) @ mixture
        return _masked_log_sum(lik, _valid(history))

    pair_mode = config.mixture_prior == "pure" and coupling == "mean"

    def init(rng_key) -> LearnerState:
        reward_key, mixture_key, table_key = jax.random.split(rng_key, 3)
        hypotheses = task.sample_hypotheses(reward_key, num_slots)
        rewards = RewardFilter(
            hypotheses=hypotheses,
            q_values=solve(hypotheses),
            features=_Features(jnp.zeros((num_slots, config.max_steps, task.num_actions)),
                               jnp.zeros((num_slots, config.max_steps))),
            log_lik=jnp.zeros(num_slots),
            slot=jnp.arange(config.n_reward, dtype=jnp.int32),
            log_weights=jnp.full(config.n_reward, -math.log(config.n_reward)),
        )
        if config.mixture_prior == "pure":
            mixtures = jnp.eye(8, dtype=jnp.float32)
        else:
            mixtures = jax.random.dirichlet(mixture_key, jnp.ones(8), (num_mixtures,))
        if enumerate_tables:
            tables = all_tables
        else:
            tables = jax.random.randint(table_key, (num_tables, num_u), 0, num_f)
        history = History(*(jnp.zeros(config.max_steps, jnp.int32) for _ in range(3)), jnp.int32(0))
        return LearnerState(
            rewards=rewards,
            mixtures=MixtureFilter(mixtures, jnp.zeros(num_mixtures), jnp.full(num_mixtures, -math.log(num_mixtures))),
            tables=TableFilter(tables, jnp.zeros(num_tables), jnp.full(num_tables, -math.log(num_tables))),
            history=history,
            profile_emission=jnp.broadcast_to(
                vocabulary.emission_probs(tables, epsilon).mean(0), (8, num_f, vocabulary.num_utterances)),
            log_evidence=jnp.float32(0.0),
        )

    def record(history: History, x, a, g) -> History:
        i = jnp.minimum(history.count, config.max_steps - 1)
        return History(history.states.at[i].set(x), history.actions.at[i].set(a),
                       history.utterances.at[i].set(g), jnp.minimum(history.count + 1, config.max_steps))

    def record_features(rewards: RewardFilter, history: History) -> RewardFilter:
        """Add the newest history step's action models to every slot's cache."""
        i = history.count - 1
        named, p_correct = action_model(rewards.q_values[:, history.states[i], :], history.actions[i], eta, tie_tol)
        cache = rewards.features
        return rewards._replace(features=_Features(cache.named.at[:, i].set(named),
                                                   cache.p_correct.at[:, i].set(p_correct)))

    def move_rewards(rng_key, rewards: RewardFilter, history: History, score_fn,
                     accept_all: bool) -> tuple[RewardFilter, jax.Array]:
        """Move ``num_moves`` particles: propose, solve, score, write into free slots, accept.

        ``score_fn`` maps the proposals' history features to their scores.
        """
        if num_moves == 0:
            return rewards, jnp.float32(0.0)
        pick_key, mutate_key, accept_key = jax.random.split(rng_key, 3)
        movers = jax.random.permutation(pick_key, config.n_reward)[:num_moves]
        parents = rewards.slot[movers]
        proposals = task.mutate(mutate_key, jax.tree.map(lambda x: x[parents], rewards.hypotheses))
        warm = rewards.q_values[parents].max(-1) if config.warm_start else None
        q_new = solve(proposals, warm)
        features_new = _history_features(q_new, history, eta, tie_tol)
        score_new = score_fn(features_new)
        counts = jnp.bincount(rewards.slot, length=num_slots)
        free = jnp.nonzero(counts == 0, size=num_moves, fill_value=0)[0]
        accept = jnp.ones(num_moves, bool) if accept_all else _metropolis(
            accept_key, score_new, rewards.log_lik[parents])
        moved = RewardFilter(
            hypotheses=jax.tree.map(lambda all_, new: all_.at[free].set(new), rewards.hypotheses, proposals),
            q_values=rewards.q_values.at[free].set(q_new),
            features=jax.tree.map(lambda all_, new: all_.at[free].set(new), rewards.features, features_new),
            log_lik=rewards.log_lik.at[free].set(score_new),
            slot=rewards.slot.at[movers].set(jnp.where(accept, free, parents)),
            log_weights=rewards.log_weights,
        )
        return moved, jnp.mean(accept)

    def step_history(rng_key, state: LearnerState, x, a, g):
        keys = jax.random.split(rng_key, 6)
        history = record(state.history, x, a, g)
        mixture = mixture_plugin(state.mixtures)
        profile_emission = state.profile_emission
        rewards = record_features(state.rewards, history)
        features = rewards.features

        # 1. Reward particles: re-score on the whole history, reweight, resample, move.
        scores = reward_scores(features, history, mixture, profile_emission)
        increment = scores[rewards.slot] - rewards.log_lik[rewards.slot]
        log_w = rewards.log_weights + increment
        if coupling == "joint":
            predictive = jax.nn.logsumexp(normalize(rewards.log_weights) + increment)
        else:  # the one-step predictive of g under the factorised posterior
            now = History(*(b[None, history.count - 1] for b in history[:3]), jnp.int32(1))
            feats_now = _history_features(rewards.q_values, now, eta, tie_tol)
            lik_now = _profile_likelihoods_each(feats_now, _emission_at_steps(profile_emission, now))[:, 0] @ mixture
            predictive = jnp.log(reward_plugin(rewards) @ lik_now)
        ess_reward = effective_sample_size(log_w)
        ancestors, log_w, resampled_r = resample_if_needed(keys[0], log_w, config.ess_threshold, config.resampling)
        rewards = rewards._replace(slot=rewards.slot[ancestors], log_weights=log_w, log_lik=scores)

        def score_proposals(features_new):
            return reward_scores(features_new, history, mixture, profile_emission)

        rewards, accept_r = move_rewards(keys[1], rewards, history, score_proposals, accept_all=False)
        features = rewards.features
        slot_w = reward_plugin(rewards)
        valid = _valid(history)
        mixtures, tables = state.mixtures, state.tables
        accept_m = accept_g = jnp.float32(0.0)

        def move_tables(tables, key, score_fn):
            """Reweight, resample and MH-move the table particles under ``score_fn``."""
            s = score_fn(tables.tables)
            log_w = tables.log_weights + s - tables.log_lik
            ess = effective_sample_size(log_w)
            resample_key, move_key = jax.random.split(key)
            anc, log_w, _ = resample_if_needed(resample_key, log_w, config.ess_threshold, config.resampling)
            tables = TableFilter(tables.tables[anc], s[anc], log_w)
            rate = jnp.float32(0.0)
            for k in jax.random.split(move_key, max(config.table_moves, 1))[: config.table_moves]:
                prop_key, acc_key = jax.random.split(k)
                proposal = _propose_tables(prop_key, tables.tables, num_f)
                s_new = score_fn(proposal)
                accept = _metropolis(acc_key, s_new, tables.log_lik)
                tables = tables._replace(tables=jnp.where(accept[:, None], proposal, tables.tables),
                                         log_lik=jnp.where(accept, s_new, tables.log_lik))
                rate = rate + jnp.mean(accept) / config.table_moves
            return tables, ess, rate

        if coupling == "joint":
            # Exact conditionals of (profile, table) given each slot, averaged over the slots.
            joint = joint_log_lik(features, history)  # [N, 8, P_g]
            conditional = jnp.nan_to_num(jnp.exp(joint - jax.nn.logsumexp(joint, axis=(1, 2), keepdims=True)))
            posterior = jnp.einsum("n,nkj->kj", slot_w, conditional)
            mixtures = mixtures._replace(log_weights=jnp.log(posterior.sum(1)))
            tables = tables._replace(log_weights=jnp.log(posterior.sum(0)))
            ess_m, ess_g = effective_sample_size(mixtures.log_weights), effective_sample_size(tables.log_weights)
            emissions = vocabulary.emission_probs(tables.tables, epsilon)  # [P_g, F, U]
            by_profile = posterior / jnp.maximum(posterior.sum(1, keepdims=True), 1e-30)
            profile_emission = jnp.einsum("kj,jfu->kfu", by_profile, emissions)
        elif pair_mode:
            # Profiles and tables together: each table carries the exact posterior over the 8 profiles.
            pbar = _profile_meaning_average(features, slot_w)  # [T, 8, F]

            def table_scores(t):
                return jax.nn.logsumexp(_table_log_lik(vocabulary, t, history, pbar, epsilon), axis=1) - math.log(8)

            tables, ess_g, accept_g = move_tables(tables, keys[4], table_scores)
            pair = _table_log_lik(vocabulary, tables.tables, history, pbar, epsilon)  # [P_g, 8]
            conditional = jnp.exp(pair - jax.nn.logsumexp(pair, axis=1, keepdims=True))
            posterior = jnp.exp(normalize(tables.log_weights))[:, None] * conditional  # [P_g, 8]
            mixtures = mixtures._replace(log_weights=jnp.log(posterior.sum(0)), log_lik=jnp.log(posterior.sum(0)))
            ess_m = effective_sample_size(mixtures.log_weights)
            by_profile = posterior / jnp.maximum(posterior.sum(0, keepdims=True), 1e-30)
            profile_emission = jnp.einsum("jk,jfu->kfu", by_profile, vocabulary.emission_probs(tables.tables, epsilon))
        else:
            # Separate filters, each under the plug-in (mean or MAP) of the others.
            pbar = _profile_meaning_average(features, slot_w)  # [T, 8, F]
            emission = profile_emission[0]
            profile_lik = jnp.einsum("tkf,tf->tk", pbar, _emission_at_steps(emission, history))

            def mixture_scores(m):
                return _masked_log_sum(m @ profile_lik.T, valid)

            s = mixture_scores(mixtures.mixtures)
            if config.mixture_prior == "pure":
                mixtures = mixtures._replace(log_weights=normalize(s), log_lik=s)
                ess_m = effective_sample_size(s)
            else:
                log_w = mixtures.log_weights + s - mixtures.log_lik
                ess_m = effective_sample_size(log_w)
                anc, log_w, _ = resample_if_needed(keys[2], log_w, config.ess_threshold, config.resampling)
                mixtures = MixtureFilter(mixtures.mixtures[anc], s[anc], log_w)
                for key in jax.random.split(keys[3], max(config.mixture_moves, 1))[: config.mixture_moves]:
                    prop_key, acc_key = jax.random.split(key)
                    proposal, log_ratio = _propose_mixtures(prop_key, mixtures.mixtures, config.mixture_concentration)
                    s_new = mixture_scores(proposal)
                    accept = _metropolis(acc_key, s_new, mixtures.log_lik, log_ratio)
                    mixtures = mixtures._replace(
                        mixtures=jnp.where(accept[:, None], proposal, mixtures.mixtures),
                        log_lik=jnp.where(accept, s_new, mixtures.log_lik))
                    accept_m = accept_m + jnp.mean(accept) / config.mixture_moves
            meanings_q = jnp.einsum("tkf,k->tf", pbar, mixture_plugin(mixtures))
            tables, ess_g, accept_g = move_tables(
                tables, keys[4], lambda t: _table_log_lik(vocabulary, t, history, meanings_q, epsilon))
            profile_emission = jnp.broadcast_to(emission_matrix(tables), profile_emission.shape)

        info = _step_info(predictive, ess_reward, ess_m, ess_g, resampled_r, accept_r, accept_m, accept_g)
        new_state = LearnerState(rewards, mixtures, tables, history, profile_emission,
                                 state.log_evidence + predictive)
        return new_state, info

    def step_table2(rng_key, state: LearnerState, x, a, g):
        keys = jax.random.split(rng_key, 8)
        history = record(state.history, x, a, g)
        now = History(jnp.asarray(x)[None], jnp.asarray(a)[None], jnp.asarray(g)[None], jnp.int32(1))
        emission = emission_matrix(state.tables)  # MAP (or mean) table's p(g | f)
        # 4) sample a meaning from p(f | g_t) under the table plug-in (uniform prior over meanings).
        meaning = jax.random.categorical(keys[0], jnp.log(emission[:, g]))
        one_hot = jax.nn.one_hot(meaning, num_f)[None, :]  # "emission" that observed exactly f_t
        rewards = record_features(state.rewards, history)
        feats = _history_features(rewards.q_values, now, eta, tie_tol)
        mixture = mixture_plugin(state.mixtures)
        lik_now = _profile_likelihoods(feats, _emission_at_steps(emission, now))[:, 0] @ mixture
        predictive = jnp.log(reward_plugin(rewards) @ lik_now)
        # 6) reward weights with p(f_t | x, a, R_i, M*).
        f_lik = _profile_likelihoods(feats, one_hot)[:, 0]  # [N, 8]
        log_w = rewards.log_weights + jnp.log(f_lik @ mixture)[rewards.slot]
        ess_reward = effective_sample_size(log_w)
        anc, log_w, resampled_r = resample_if_needed(keys[1], log_w, config.ess_threshold, config.resampling)
        rewards = rewards._replace(slot=rewards.slot[anc], log_weights=log_w)
        jittered, _ = move_rewards(keys[2], rewards, history, lambda f: jnp.zeros(f.p_correct.shape[0]),
                                   accept_all=True)
        rewards = jax.tree.map(lambda new, old: jnp.where(resampled_r, new, old), jittered, rewards)
        # 8-9) mixture weights with the MAP reward.
        best = reward_plugin(rewards)
        feats = _history_features(rewards.q_values, now, eta, tie_tol)
        f_lik_best = best @ _profile_likelihoods(feats, one_hot)[:, 0]  # [8]
        mixtures = state.mixtures
        log_w = mixtures.log_weights + jnp.log(mixtures.mixtures @ f_lik_best)
        ess_m = effective_sample_size(log_w)
        anc, log_w, resampled_m = resample_if_needed(keys[3], log_w, config.ess_threshold, config.resampling)
        jitter, _ = _propose_mixtures(keys[4], mixtures.mixtures[anc], config.mixture_concentration)
        moved = jitter if config.mixture_prior == "dirichlet" else mixtures.mixtures[anc]
        mixtures = mixtures._replace(mixtures=jnp.where(resampled_m, moved, mixtures.mixtures[anc]),
                                     log_weights=log_w)
        # 11) table weights with p(g_t | f_t, m_j).
        tables = state.tables
        log_w = tables.log_weights + jnp.log(vocabulary.emission_probs(tables.tables, epsilon)[:, meaning, g])
        ess_g = effective_sample_size(log_w)
        anc, log_w, resampled_g = resample_if_needed(keys[5], log_w, config.ess_threshold, config.resampling)
        jitter = _propose_tables(keys[6], tables.tables[anc], num_f)
        tables = tables._replace(tables=jnp.where(resampled_g, jitter, tables.tables[anc]), log_weights=log_w)
        zero = jnp.float32(0.0)
        info = _step_info(predictive, ess_reward, ess_m, ess_g, resampled_r, zero, zero, zero)
        new_emission = jnp.broadcast_to(emission_matrix(tables), state.profile_emission.shape)
        return LearnerState(rewards, mixtures, tables, history, new_emission, state.log_evidence + predictive), info

    step = step_history if config.scheme == "history" else step_table2
    return Learner(init=init, step=step, config=config, vocabulary=vocabulary, coupling=coupling,
                   num_slots=num_slots)
