"""The kernels' step: its diagnostics, one compilation, its keys."""

import dataclasses
import itertools
import logging

import jax
import numpy as np
import pytest
from support import CONFIG, TASK

from birl_jax.learner import StepInfo, make_learner


@pytest.mark.parametrize("config", [
    dataclasses.replace(CONFIG, n_unknown=2),  # joint
    dataclasses.replace(CONFIG, coupling="mean", table_moves=2),  # pairs
    dataclasses.replace(CONFIG, mixture_prior="dirichlet", n_mixture=6, coupling="mean", table_moves=1),
    dataclasses.replace(CONFIG, scheme="table2", mixture_prior="dirichlet", n_mixture=6),
], ids=["joint", "pairs", "separate", "table2"])
def test_step_returns_its_diagnostics_and_compiles_once(config, caplog):
    learner = make_learner(TASK, config)
    step = jax.jit(learner.step)
    state = learner.init(jax.random.key(0))
    infos = []
    with caplog.at_level(logging.WARNING), jax.log_compiles():
        for t, (x, a, g) in enumerate([(0, 1, 3), (2, 2, 5), (4, 0, 0), (1, 1, 1)]):
            state, info = step(jax.random.key(t), state, x, a, g)
            infos.append(info)
    compiles = [r for r in caplog.records if "Compiling jit(step)" in r.getMessage()]
    assert len(compiles) == 1, [r.getMessage() for r in compiles]
    assert isinstance(infos[0], StepInfo)
    for info in infos:
        assert np.isfinite(float(info.log_predictive)) and float(info.log_predictive) < 0
        assert 1 <= float(info.ess_reward) <= config.n_reward + 1e-3
        for rate in (info.accept_reward, info.accept_mixture, info.accept_tables):
            assert 0 <= float(rate) <= 1
    total = sum(float(info.log_predictive) for info in infos)
    assert float(state.log_evidence) == pytest.approx(total, rel=1e-5)


def test_named_keys_drop_none_the_old_index_keys_used():
    """The kernels split into exactly the keys they use; with JAX's partitionable threefry, split(k, n)[i]
    does not depend on n, which is why naming them changed no bit (tests/test_bit_identity.py)."""
    key = jax.random.key(7)
    for n, m in itertools.product((5, 7), (6, 8)):
        if m > n:
            np.testing.assert_array_equal(jax.random.key_data(jax.random.split(key, m)[:n]),
                                          jax.random.key_data(jax.random.split(key, n)))
