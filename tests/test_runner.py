"""The runner's group width: a power of two of runs whose states fit the device's cache."""

import dataclasses

import jax
import pytest

from birl_jax.experiment import RunConfig
from birl_jax.learner import LearnerConfig, make_learner
from birl_jax.runner import _cache_bytes, default_batch_runs, run_state_bytes
from birl_jax.tasks import chain, object_collecting


@pytest.mark.parametrize("task, n_reward", [(chain(5), 20), (object_collecting(size=3), 50), (object_collecting(), 1000)])
def test_default_batch_runs_fits_the_cache(task, n_reward):
    config = RunConfig(learner=LearnerConfig(n_reward=n_reward, n_tables=16), steps=30)
    state = make_learner(task, dataclasses.replace(config.learner, max_steps=30)).init(jax.random.key(0))
    assert run_state_bytes(task, config) == sum(
        jax.random.key_data(x).nbytes if jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key) else x.nbytes
        for x in jax.tree.leaves(state))
    width, cache = default_batch_runs(task, config), _cache_bytes(jax.devices()[0])
    assert width in (1, 2, 4, 8, 16, 32, 64)
    assert width == 1 or width * run_state_bytes(task, config) <= cache
    assert width == 64 or 2 * width * run_state_bytes(task, config) > cache

