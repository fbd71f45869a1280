"""The learner's configuration and state: validated configs, the resolved spec, the history."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from support import TASK

from birl_jax.feedback import NUM_PROFILES
from birl_jax.learner import LearnerConfig
from birl_jax.learner.config import resolve
from birl_jax.learner.state import History
from birl_jax.tasks import chain


def test_an_invalid_config_cannot_be_made():
    with pytest.raises(ValueError, match=r"LearnerConfig.reward_moves must be None or an integer in \[0, n_reward = 5\]"):
        LearnerConfig(n_reward=5, reward_moves=6)
    with pytest.raises(ValueError, match="LearnerConfig.epsilon must be in \\[0, 1\\], got 1.5"):
        LearnerConfig(epsilon=1.5)
    config = LearnerConfig(n_reward=5)
    with pytest.raises(ValueError, match="LearnerConfig.table_moves must be an integer >= 0, got -1"):
        dataclasses.replace(config, table_moves=-1)
    with pytest.raises(ValueError, match="LearnerConfig.resampling must be one of multinomial"):
        LearnerConfig(resampling="magic")


def test_resolve_picks_the_coupling_and_sizes():
    spec = resolve(TASK, LearnerConfig(n_reward=10, reward_moves=2, n_unknown=2))
    assert (spec.coupling, spec.num_slots, spec.num_tables, spec.num_mixtures) == ("joint", 12, 36, NUM_PROFILES)
    assert spec.all_tables.shape == (36, 2)
    spec = resolve(TASK, LearnerConfig(n_reward=10, n_unknown=2, coupling="mean", n_tables=7))
    assert (spec.coupling, spec.pairs, spec.num_tables, spec.all_tables) == ("mean", True, 7, None)
    spec = resolve(TASK, LearnerConfig(n_reward=10, n_unknown=2, scheme="table2", mixture_prior="dirichlet",
                                       n_mixture=9))
    assert (spec.coupling, spec.pairs, spec.num_mixtures) == ("map", False, 9)
    with pytest.raises(ValueError, match="coupling 'joint' needs scheme 'history'"):
        resolve(TASK, LearnerConfig(scheme="table2", coupling="joint"))


def test_history_append_fills_then_overwrites_the_last_step():
    history = History(*(jnp.zeros(3, jnp.int32) for _ in range(3)), jnp.int32(0))
    for t in range(4):
        history = history.append(t + 1, t + 2, t + 3)
    np.testing.assert_array_equal(history.states, [1, 2, 4])  # the 4th step overwrote the 3rd
    np.testing.assert_array_equal(history.utterances, [3, 4, 6])
    assert int(history.count) == 3


def test_the_model_noise_is_floored_only_below_the_floor():
    """``LearnerSpec.epsilon``: the config's epsilon, or NOISE_FLOOR below it; traced too (``fit`` differentiates)."""
    from birl_jax.learner.config import NOISE_FLOOR

    assert resolve(chain(5), LearnerConfig(epsilon=0.0)).epsilon == NOISE_FLOOR == 1e-3
    assert resolve(chain(5), LearnerConfig(epsilon=0.1)).epsilon == 0.1
    floored = jax.jit(lambda e: resolve(chain(5), LearnerConfig(epsilon=e)).epsilon)
    assert float(floored(0.0)) == pytest.approx(1e-3) and float(floored(0.2)) == pytest.approx(0.2)
