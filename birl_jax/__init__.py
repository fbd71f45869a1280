"""birl_jax: batched Bayesian inverse RL from a teacher of unknown protocol and words.

A JAX implementation of Lopes, Cederborg and Oudeyer (2011), "Simultaneous
Acquisition of Task and Feedback Models". See ``shared/spec/MODEL.md``.

Axis letters used in shapes throughout the package:

- ``R`` runs, ``P`` particles, ``S`` states, ``A`` actions, ``K`` successors,
  ``U`` utterances, ``F`` meanings (``A + 3``), ``T`` steps, ``H`` hypotheses.
  ``...`` is any number of leading batch axes.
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
