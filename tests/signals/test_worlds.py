"""Worlds with enumerated hypotheses: the rebuilt gridworlds and pick-and-place against the thesis's
precomputed policies (``../shared/data/grizou``), and small worlds against brute-force value iteration."""

import os

import numpy as np
import pytest

from birl_jax.cli import main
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


LINE = np.asarray([[0, 1], [0, 2], [1, 2]])  # three states in a row: left, right


@pytest.mark.parametrize("arrays, message", [
    ({"next_state": LINE, "goals": [1]}, "one task hypothesis"),
    ({"next_state": np.arange(3)[:, None], "goals": [0, 2]}, "one action"),
    ({"next_state": LINE, "goals": [2, 2]}, "hypotheses 0 and 1 want the same actions"),
    ({"next_state": LINE, "rewards": np.ones((2, 3))}, "every action is optimal in every state"),
    ({"next_state": LINE, "rewards": np.asarray([["a", "b", "c"], ["c", "b", "a"]])}, "rewards: must hold real"),
    ({"next_state": LINE, "rewards": np.eye(3)[[0, 2]] + 0j}, "rewards: must hold real numbers, got complex"),
    ({"next_state": LINE, "rewards": np.eye(3)[[0, 2]] * 1e31}, "rewards"),
    ({"next_state": LINE, "rewards": np.eye(3)[[0, 2]] * np.nan}, "rewards"),
    ({"next_state": LINE + 0.5, "goals": [0, 2]}, "next_state: must be a non-empty integer"),
    ({"next_state": LINE, "goals": [0, 2], "action_names": ["left"]}, "action_names: must be 2"),
])
def test_bad_world_files_are_refused_in_one_line_before_any_work(tmp_path, capsys, arrays, message):
    """Degenerate worlds (nothing a signal could tell apart) and tables that are not what a world holds."""
    path = tmp_path / "world.npz"
    np.savez(path, **arrays)
    with pytest.raises(worlds.WorldError, match=message):
        worlds.parse_world(str(path))
    assert main(["run", "--task", str(path), "--signals", "synthetic:d=2,quality=0.99-1.0", "--steps", "3"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"--task {path}: " in err[0], err


def test_unreachable_goals_are_found_and_warned_about(tmp_path, capsys):
    """Two rooms, {0, 1} and {2, 3}, no door: each goal is out of reach from the other room."""
    path = tmp_path / "rooms.npz"
    np.savez(path, next_state=np.asarray([[0, 1], [0, 1], [2, 3], [2, 3]]), goals=np.arange(4))
    assert worlds.unreachable_goals(worlds.parse_world(str(path))).tolist() == [0, 1, 2, 3]
    assert worlds.unreachable_goals(worlds.gridworld(3)).size == 0
    assert main(["run", "--task", str(path), "--signals", "synthetic:d=2,quality=0.99-1.0", "--steps", "3"]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"birl-jax: warning: --task {path}: the goals of 4 of 4 hypotheses (0, 1, 2, 3) cannot be "
                   "reached from every state"]


def test_the_built_in_worlds_are_not_degenerate():
    for world in (worlds.gridworld(5), worlds.pick_and_place()):
        worlds.check_degenerate(world)
        assert worlds.unreachable_goals(world).size == 0


@pytest.mark.parametrize("argv, names", [
    (["--task", "gridworld:400", "--signals", "synthetic:d=2"], "--task gridworld:400: the world's values"),
    (["--task", "gridworld:3", "--signals", "synthetic:d=2,n=10000000000"], "--signals: synthetic:d=2,n=10000000000"),
])
def test_a_session_too_large_for_the_machine_is_refused_up_front(capsys, argv, names):
    """Sized from the shapes (thousands of GiB here), refused in seconds instead of found out by the kernel."""
    assert main(["run", *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and names in err[0] and "GiB, more than this machine's" in err[0], err
