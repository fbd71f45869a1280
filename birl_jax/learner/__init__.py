"""The learner: three particle filters over rewards, feedback mixtures and meaning tables.

``make_learner(task, config) -> Learner(init, step)`` in the init/step style:
``init(rng_key) -> LearnerState`` and ``step(rng_key, state, x, a, g) ->
(state, StepInfo)``, both pure and jittable, vmappable over runs. Where to
look:

| module | what it holds |
|---|---|
| ``config`` | ``LearnerConfig`` (validated when made) and ``resolve(task, config) -> LearnerSpec`` |
| ``state`` | the NamedTuples: ``History``, ``Features``, the three filters, ``LearnerState``, ``StepInfo`` |
| ``scoring`` | every whole-history likelihood (the batched form of ``birl_jax.likelihood``) |
| ``coupling`` | how a filter sees the other two (``map``, ``mean``, profile-table pairs, ``joint``) |
| ``collapsed`` | the default reward scoring: profiles and words summed out, per-slot terms cached |
| ``reward_scoring`` | the scoring chosen once (``RewardScoring``: the slots' cache, a step's scores, the proposals') |
| ``moves`` | reward-slot moves, one Metropolis-Hastings sweep, the proposals |
| ``prior`` | the initial state |
| ``history``, ``table2`` | each scheme's ``build_kernel(spec, coupling, scoring) -> step`` |

The default learner is the ``history`` scheme, the ``mean`` coupling with
profile-table pairs (``coupling.pairs_update``) and the ``collapsed`` scoring;
``table2``, ``map``, ``plugin``, ``marginal`` and the ``dirichlet`` mixture prior
are baselines kept for comparison (each labelled so where it is defined), and
``joint`` the exact coupling of the small tasks.

**Reward particles live in slots.** The cached Q-values of the reward
particles are the learner's big array (``[N, S, A]``). Particles are an index
map ``slot[P]`` into ``N = P + reward_moves`` slots, so resampling copies only
indices, and a moved particle writes its new hypothesis and Q into a free slot
(at most P slots are referenced, so ``reward_moves`` are always free). No Q is
ever gathered particle by particle. Rejected proposals are written too, into
free slots no particle refers to, and a later proposal of a hypothesis some
slot holds takes its score instead of a new value iteration, features and terms
(``moves.solve_misses``; exact but for float rounding, since a cold-start solve depends on the
hypothesis alone).

**Schemes** (``config.scheme``): ``"history"`` (the default; every filter
re-scored on the whole history at every step, MH moves every step) and
``"table2"`` (the paper's Table II as written). **Couplings**
(``config.coupling``): ``"map"``, ``"mean"``, ``"joint"``; ``"auto"`` picks
``joint`` where the tables can be enumerated (``8 * F**n_unknown`` small),
else ``mean`` (``map`` under ``table2``).

Why the default: docs/model.md section 5 records two failures of the literal
scheme (a self-supporting wrong pair of MAP plug-ins; reward particles
collapsing on a wrong cell and never moving again). The value iteration of a
proposal starts from zero: measured on the object task,
a cold start with 80 backups gives the converged optimal-action sets in all
but 1e-4 of the states, whereas a start from the parent's values breaks
genuine ties and needs about 200 backups for the same (``docs/performance.md``).

The robot's own action carries no information about the task here (the
learner chooses it), so the paper's ``p(A_t | R_t)`` factor is left out.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp

from birl_jax.language import Vocabulary
from birl_jax.learner import history, table2
from birl_jax.learner.config import COUPLINGS, MIXTURE_PRIORS, SCHEMES, LearnerConfig, LearnerSpec, resolve
from birl_jax.learner.coupling import make_coupling, mean_mixture
from birl_jax.learner.prior import init_state
from birl_jax.learner.reward_scoring import make_reward_scoring
from birl_jax.learner.state import (
    Features,
    History,
    LearnerState,
    MixtureFilter,
    RewardFilter,
    StepInfo,
    TableFilter,
    slot_weights,
)
from birl_jax.particles import normalize

__all__ = [
    "COUPLINGS",
    "MIXTURE_PRIORS",
    "SCHEMES",
    "Features",
    "History",
    "Learner",
    "LearnerConfig",
    "LearnerSpec",
    "LearnerState",
    "MixtureFilter",
    "RewardFilter",
    "StepInfo",
    "TableFilter",
    "make_learner",
]


class Learner(NamedTuple):
    """The learner's pure functions and its resolved static configuration."""

    init: Callable  # (rng_key, profiles=None) -> LearnerState; profiles[8] bool: the pure profiles allowed
    step: Callable  # (rng_key, state, x, a, g) -> (LearnerState, StepInfo)
    config: LearnerConfig
    vocabulary: Vocabulary
    coupling: str
    num_slots: int
    spec: LearnerSpec | None = None  # everything static, resolved once (``config.resolve``)

    # Posterior summaries (pure functions of a state).
    def slot_weights(self, state: LearnerState) -> jax.Array:
        """``[N]`` posterior weight of each reward slot (zero where unreferenced)."""
        return slot_weights(state.rewards, self.num_slots)

    def mixture_mean(self, state: LearnerState) -> jax.Array:
        """``[8]`` posterior-mean profile weights."""
        return mean_mixture(state.mixtures)

    def meaning_marginals(self, state: LearnerState) -> jax.Array:
        """``[n_unknown, F]`` posterior probability of each meaning for each unknown word."""
        w = jnp.exp(normalize(state.tables.log_weights))
        one_hot = jax.nn.one_hot(state.tables.tables, self.vocabulary.num_meanings)
        return jnp.einsum("j,jwf->wf", w, one_hot)

    def mean_reward(self, state: LearnerState, task) -> jax.Array:
        """``[S, A]`` posterior-mean reward."""
        return task.mean_reward(state.rewards.hypotheses, self.slot_weights(state))


_KERNELS = {"history": history.build_kernel, "table2": table2.build_kernel}


def make_learner(task, config: LearnerConfig | None = None) -> Learner:
    """Build the learner for a task (the config is validated when made; the spec here, eagerly).

    Example::

        learner = make_learner(chain(5), LearnerConfig(n_reward=100, n_unknown=2))
        state = learner.init(jax.random.key(0))
        state, info = learner.step(jax.random.key(1), state, 2, 1, 0)
    """
    spec = resolve(task, config or LearnerConfig())
    coupling = make_coupling(spec)
    scoring = make_reward_scoring(spec, coupling)
    step = _KERNELS[spec.config.scheme](spec, coupling, scoring)
    return Learner(init=lambda rng_key, profiles=None: init_state(spec, rng_key, profiles, scoring), step=step,
                   config=spec.config,
                   vocabulary=spec.vocabulary, coupling=spec.coupling, num_slots=spec.num_slots, spec=spec)
