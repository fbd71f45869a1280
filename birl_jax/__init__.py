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

import importlib

# The package's names, imported on first use (PEP 562), so that ``birl-jax --help`` and a refused flag answer
# before JAX is imported.
_HOMES = {
    "FiniteMDP": "birl_jax.mdp", "boltzmann_policy": "birl_jax.mdp", "greedy_policy": "birl_jax.mdp",
    "optimal_action_mask": "birl_jax.mdp", "policy_evaluation": "birl_jax.mdp", "value_iteration": "birl_jax.mdp",
    "Task": "birl_jax.tasks", "chain": "birl_jax.tasks", "grid": "birl_jax.tasks", "make_task": "birl_jax.tasks",
    "object_collecting": "birl_jax.tasks",
}


def __getattr__(name: str):
    if name in _HOMES:
        return getattr(importlib.import_module(_HOMES[name]), name)
    raise AttributeError(f"module 'birl_jax' has no attribute {name!r}")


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
