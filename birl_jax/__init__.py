"""birl_jax: batched Bayesian inverse RL from a teacher of unknown protocol and words.

A JAX implementation of Lopes, Cederborg and Oudeyer (2011), "Simultaneous
Acquisition of Task and Feedback Models". See ``docs/model.md`` (the model in the repository).

Axis letters used in shapes throughout the package:

- ``R`` runs, ``S`` states, ``A`` actions, ``K`` successors, ``U`` utterances,
  ``F`` meanings (``A + 3``), ``T`` steps (a history's capacity), ``H`` hypotheses.
- ``P`` reward particles; ``N`` reward slots (``P + reward_moves``: particles
  are an index map into slots holding hypotheses and their cached Q);
  ``P_m`` mixture particles (8 under the pure-profile prior); ``P_g``
  meaning-table particles; ``Q`` a task's query states; ``8`` the profiles of
  Table I (``feedback.NUM_PROFILES``).
- ``...`` is any number of leading batch axes.
"""

from birl_jax.mdp import (
    FiniteMDP,
    boltzmann_policy,
    greedy_policy,
    optimal_action_mask,
    policy_evaluation,
    value_iteration,
)
from birl_jax.tasks import Task, chain, grid, make_task, object_collecting

__version__ = "0.1.0"

__all__ = [
    "FiniteMDP",
    "Task",
    "__version__",
    "boltzmann_policy",
    "chain",
    "greedy_policy",
    "grid",
    "make_task",
    "object_collecting",
    "optimal_action_mask",
    "policy_evaluation",
    "value_iteration",
]
