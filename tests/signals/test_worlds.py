"""Worlds with enumerated hypotheses: the rebuilt gridworlds and pick-and-place against the thesis's
precomputed policies (``../shared/data/grizou``), and small worlds against brute-force value iteration."""

import os

import numpy as np
import pytest

from birl_jax.signals import worlds
from tests.conftest import numpy_value_iteration

SHARED = os.path.join(os.path.dirname(__file__), "..", "..", "..", "shared", "data", "grizou")


def _policies(name: str) -> np.ndarray:
    path = os.path.join(SHARED, f"policies_{name}.npz")
    if not os.path.exists(path):
        if os.environ.get("BIRL_JAX_REQUIRE_SHARED"):
            pytest.fail(f"{path} is missing and BIRL_JAX_REQUIRE_SHARED is set (CI has ../shared beside the clone)")
        pytest.skip(f"{path} is absent (a clone without ../shared); the thesis's policies cannot be compared")
    with np.load(path) as data:
        return data["optimal"]


@pytest.mark.parametrize("name, build", [("gridworld5", lambda: worlds.gridworld(5)),
                                         ("gridworld25", lambda: worlds.gridworld(25)),
                                         ("pick_and_place", worlds.pick_and_place)])
def test_rebuilt_worlds_have_the_thesis_optimal_actions(name, build):
    want = _policies(name)
    world = build()
    assert world.optimal.shape == want.shape
    mismatch = np.argwhere(world.optimal != want)
    assert mismatch.size == 0, f"{len(mismatch)} (hypothesis, state, action) differ, first {mismatch[0]}"


def test_small_worlds_match_brute_force_value_iteration():
    rng = np.random.default_rng(3)
    next_state = rng.integers(0, 7, size=(7, 3))
    rewards = rng.normal(size=(4, 7, 3))
    world = worlds.world_from_arrays(next_state, rewards=rewards)
    dense = np.zeros((7, 3, 7))
    dense[np.arange(7)[:, None], np.arange(3)[None], next_state] = 1.0
    for h in range(4):
        q = numpy_value_iteration(dense, rewards[h], worlds.GAMMA)
        np.testing.assert_array_equal(world.optimal[h], q >= q.max(axis=1, keepdims=True) - 1e-6 * np.abs(q).max())


def test_gridworld_moves_and_goals():
    world = worlds.gridworld(3)
    assert world.next_state[0].tolist() == [0, 1, 3, 0, 0]  # N and W into walls, S to row 1, E to column 1
    assert world.goals.tolist() == list(range(9))
    assert world.optimal[4, 4].tolist() == [False, False, False, False, True]  # at the goal: stay
    assert world.optimal[8, 0].tolist() == [False, True, True, False, False]  # from the corner: S or E


@pytest.mark.parametrize("spec, message", [("gridworld:1", "N >= 2"), ("gridworld:x", "N >= 2"),
                                           ("nowhere.npz", "no world file"), ("cube", "is not a world")])
def test_bad_world_specs_are_refused(spec, message):
    with pytest.raises(worlds.WorldError, match=message):
        worlds.parse_world(spec)


def test_a_world_file_round_trips(tmp_path):
    path = tmp_path / "line.npz"
    np.savez(path, next_state=np.asarray([[0, 1], [0, 2], [1, 2]]), goals=np.asarray([0, 2]))
    world = worlds.parse_world(str(path))
    assert world.num_hypotheses == 2 and world.optimal[1, 0].tolist() == [False, True]
    np.savez(path, next_state=np.asarray([[0, 5]]), goals=np.asarray([0]))
    with pytest.raises(worlds.WorldError, match="next_state"):
        worlds.parse_world(str(path))
    np.savez(path, goals=np.asarray([0]))
    with pytest.raises(worlds.WorldError, match="no next_state"):
        worlds.parse_world(str(path))
