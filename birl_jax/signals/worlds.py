"""Worlds with an enumerated set of task hypotheses (Grizou, Lopes, Oudeyer 2013-2014).

A ``World`` is a deterministic MDP (``next_state[S, A]``) and ``H`` task hypotheses, each a reward
over states (a goal state, or a reward table of the user's), with their optimal actions
``optimal[H, S, A]`` computed once here by float64 value iteration (discount 0.95, the thesis's).
The teacher's and the learner's policies are uniform over the optimal actions.

Built-in worlds: ``gridworld(n)`` (actions N, S, E, W, no-op; a move into a wall stays put;
state ``s`` is row ``s % n``, column ``s // n``, MATLAB's column-major order) and
``pick_and_place()`` (3 cubes, 4 robot positions, two levels; actions clockwise,
counter-clockwise, grasp, release; the 624 reachable states in the order of the thesis's
``mdp_pick_and_place.m``/``reduce_pick_and_place.m``). ``world_from_arrays`` is the way to bring
your own; ``load_world`` reads it from an ``.npz`` file.
"""

from __future__ import annotations

import itertools
import os
from typing import NamedTuple

import numpy as np

from birl_jax.paths import read_npz

__all__ = ["GAMMA", "GRID_ACTIONS", "PICK_AND_PLACE_ACTIONS", "World", "WorldError", "gridworld", "load_world",
           "check_degenerate", "optimal_actions", "parse_world", "pick_and_place", "q_values", "unreachable_goals",
           "world_bytes", "world_digest", "world_from_arrays", "is_world_spec"]

GAMMA = 0.95
GRID_ACTIONS = ("N", "S", "E", "W", "noop")
PICK_AND_PLACE_ACTIONS = ("clockwise", "counter-clockwise", "grasp", "release")


class WorldError(ValueError):
    """A world the arrays or the name do not make (the message names the field)."""


class World(NamedTuple):
    """``next_state[S, A]`` int32, ``optimal[H, S, A]`` bool, ``goals[H]`` int32 (the state where hypothesis
    h's reward is highest: where the robot goes once it believes h), ``action_names``, a ``spec``
    string (what ``--task`` said) and ``q_values[H, S, A]`` float32, each hypothesis's optimal values."""

    next_state: np.ndarray
    optimal: np.ndarray
    goals: np.ndarray
    action_names: tuple[str, ...]
    spec: str
    q_values: np.ndarray | None = None

    @property
    def num_states(self) -> int:
        return self.next_state.shape[0]

    @property
    def num_actions(self) -> int:
        return self.next_state.shape[1]

    @property
    def num_hypotheses(self) -> int:
        return self.optimal.shape[0]


def optimal_actions(next_state: np.ndarray, rewards: np.ndarray, gamma: float = GAMMA,
                    tol: float = 1e-10) -> np.ndarray:
    """``optimal[H, S, A]``: the actions within ``1e-6`` (relative) of the best Q value, by float64 value
    iteration of ``Q[h, s, a] = R[h, s, a] + gamma max_a' Q[h, next(s, a), a']`` to ``tol``.

    ``rewards`` is ``[H, S]`` (a reward for being in a state, whatever the action) or ``[H, S, A]``.
    Jitted (the 625-hypothesis worlds take about 1.5 s, NumPy took 12 s).
    """
    return _optimal_of(q_values(next_state, rewards, gamma, tol))


def q_values(next_state: np.ndarray, rewards: np.ndarray, gamma: float = GAMMA, tol: float = 1e-10) -> np.ndarray:
    """``Q[H, S, A]`` float64 of ``rewards`` (``[H, S]`` or ``[H, S, A]``), by ``mdp.value_iteration`` in float64
    on the world's deterministic dynamics, until no value moves by more than ``tol``."""
    import jax
    import jax.numpy as jnp

    from birl_jax.mdp import FiniteMDP, value_iteration

    next_state = np.asarray(next_state)
    rewards = np.asarray(rewards, np.float64)
    if rewards.ndim == 2:
        rewards = np.broadcast_to(rewards[:, :, None], (*rewards.shape, next_state.shape[1]))
    with jax.enable_x64(True):
        mdp = FiniteMDP(next_state[:, :, None], np.ones((*next_state.shape, 1)), gamma, dtype=jnp.float64)
        return np.asarray(value_iteration(mdp, rewards, max_iters=100_001, tol=tol)[0])


def _optimal_of(q: np.ndarray) -> np.ndarray:
    best = q.max(axis=2, keepdims=True)
    return q >= best - 1e-6 * np.maximum(np.abs(best), 1e-12)


MAX_ABS_REWARD = 1e30  # a reward beyond this overflows its values (up to 1 / (1 - gamma) times it) in float32


def world_bytes(num_hypotheses: int, num_states: int, num_actions: int) -> int:
    """Bytes a world's value iteration holds at once: rewards, two sweeps of Q values and their maxima in float64,
    then the float32 values and the optimal table (about 37 bytes per hypothesis, state and action)."""
    return 37 * num_hypotheses * num_states * num_actions


def _check_world_fits(spec: str, num_hypotheses: int, num_states: int, num_actions: int) -> None:
    """Refuse, before any table is built, a world whose values (``world_bytes``) exceed this machine's memory."""
    from birl_jax.memory import check_fits

    check_fits(world_bytes(num_hypotheses, num_states, num_actions), f"--task {spec}: the world's values "
               f"({num_hypotheses} hypotheses x {num_states} states x {num_actions} actions)", WorldError)


def world_digest(world: World) -> str:
    """The SHA-256 of a world's content (its moves, optimal actions and goals): what a sweep's ``inputs`` and a
    log's header keep, so that a world file changed at the same path is told."""
    from birl_jax.sweep import input_digest

    return input_digest(world.next_state, world.optimal, world.goals)


def _integer_table(name: str, array, ndim: int, shape: str) -> np.ndarray:
    """``array`` as given, refused unless it is an integer array of ``ndim`` dimensions (booleans, floats or text
    are not states)."""
    array = np.asarray(array)
    if array.ndim != ndim or array.dtype.kind not in "iu" or array.size == 0:
        raise WorldError(f"{name}: must be a non-empty integer {shape} array, got {array.dtype} {array.shape}")
    return array


def _reward_tables(rewards, num_states: int, num_actions: int) -> np.ndarray:
    """``rewards`` as float64, refused unless real, finite and within ``MAX_ABS_REWARD``, ``[H, S(, A)]``."""
    rewards = np.asarray(rewards)
    if rewards.dtype.kind not in "iuf":
        raise WorldError(f"rewards: must hold real numbers, got {rewards.dtype}")
    if rewards.ndim not in (2, 3) or rewards.shape[0] == 0 or rewards.shape[1] != num_states or \
            (rewards.ndim == 3 and rewards.shape[2] != num_actions):
        raise WorldError(f"rewards: must be [H, {num_states}] or [H, {num_states}, {num_actions}], got "
                         f"{rewards.shape}")
    rewards = rewards.astype(np.float64)
    if not (np.isfinite(rewards) & (np.abs(rewards) <= MAX_ABS_REWARD)).all():
        raise WorldError(f"rewards: must be finite and within +-{MAX_ABS_REWARD:g} (their values are kept in "
                         "float32)")
    return rewards


def world_from_arrays(next_state, goals=None, rewards=None, *, action_names=None, gamma: float = GAMMA,
                      spec: str = "arrays") -> World:
    """A world from a transition table and a hypothesis set (any, degenerate ones included: ``load_world``,
    the commands' reader, refuses those with ``check_degenerate``).

    Args:
      next_state: ``[S, A]`` ints, the state each action leads to (deterministic worlds).
      goals: ``[H]`` states, one hypothesis per goal (reward 1 in that state, 0 elsewhere); or
      rewards: ``[H, S]`` or ``[H, S, A]`` reward tables, one per hypothesis (exactly one of the two).
      action_names: ``A`` names (default ``a0, a1, ...``).
    """
    next_state = _integer_table("next_state", next_state, 2, "[states, actions]")
    num_states, num_actions = next_state.shape
    if next_state.min() < 0 or next_state.max() >= num_states:
        raise WorldError(f"next_state: every entry must be a state in 0..{num_states - 1}")
    if (goals is None) == (rewards is None):
        raise WorldError("goals, rewards: give exactly one (goal states, or reward tables [H, S] / [H, S, A])")
    if goals is not None:
        goals = _integer_table("goals", goals, 1, "[H]")
        if goals.min() < 0 or goals.max() >= num_states:
            raise WorldError(f"goals: must be states in 0..{num_states - 1}")
    _check_world_fits(spec, len(goals) if goals is not None else np.shape(rewards)[0], num_states, num_actions)
    if goals is not None:
        rewards = np.zeros((goals.size, num_states))
        rewards[np.arange(goals.size), goals] = 1.0
    rewards = _reward_tables(rewards, num_states, num_actions)
    if goals is None:
        goals = (rewards if rewards.ndim == 2 else rewards.max(axis=2)).argmax(axis=1)
    names = tuple(action_names) if action_names is not None else tuple(f"a{a}" for a in range(num_actions))
    if len(names) != num_actions or not all(isinstance(name, str) and name for name in names):
        raise WorldError(f"action_names: must be {num_actions} non-empty names, got {list(map(str, names))[:8]}")
    q = q_values(next_state, rewards, gamma)
    return World(next_state.astype(np.int32), _optimal_of(q), np.asarray(goals, np.int32), names, spec,
                 q.astype(np.float32))


def check_degenerate(world: World) -> None:
    """Refuse, in one line, a world whose hypotheses no teacher's signal can tell apart: a single hypothesis or
    action, a hypothesis under which every action is optimal everywhere (its rewards identical across states),
    or two hypotheses with the same optimal actions everywhere (duplicate goals, identical rewards)."""
    where = f"--task {world.spec}:"
    if world.num_hypotheses < 2:
        raise WorldError(f"{where} one task hypothesis: there is nothing to learn (give at least 2 goals)")
    if world.num_actions < 2:
        raise WorldError(f"{where} one action: every hypothesis wants it, no signal can tell them apart")
    flat = np.flatnonzero(world.optimal.all(axis=(1, 2)))
    if flat.size:
        raise WorldError(f"{where} under hypothesis {int(flat[0])} every action is optimal in every state (its "
                         "rewards do not differ between states): no signal can tell it from the others")
    rows = world.optimal.reshape(world.num_hypotheses, -1)
    _, first, inverse = np.unique(rows, axis=0, return_index=True, return_inverse=True)
    representative = first[inverse.reshape(-1)]  # [H]: the first hypothesis with the same optimal table
    twins = np.flatnonzero(representative != np.arange(world.num_hypotheses))
    if twins.size:
        twin = int(twins[0])
        raise WorldError(f"{where} hypotheses {int(representative[twin])} and {twin} want the same "
                         "actions in every state (duplicate goals or identical rewards): no signal can tell "
                         "them apart")


def unreachable_goals(world: World) -> np.ndarray:
    """The hypotheses ``[k]`` whose goal some state cannot reach (there, every action is optimal under them)."""
    reach = world.goals[None, :] == np.arange(world.num_states)[:, None]  # reach[s, h]: goal h reachable from s
    while True:
        grown = reach | reach[world.next_state].any(axis=1)  # [S, A, H] -> [S, H]
        if (grown == reach).all():
            return np.flatnonzero(~reach.all(axis=0))
        reach = grown


def grid_next_state(n: int) -> np.ndarray:
    """``[n * n, 5]``: N, S, E, W, no-op on an ``n x n`` grid (state = row + n * column; walls stop).

    The particle learner's grid (``tasks.grid``: cell ``row * n + column``; up, down, left, right, stay) in the
    thesis's column order and action order: one grid, two labellings (its discount is the world's).
    """
    from birl_jax.tasks import grid

    cells = np.asarray(grid(n).mdp.next_state)[:, :, 0]  # [cell, (up, down, left, right, stay)]
    state = np.arange(n * n)
    relabel = (state % n) * n + state // n  # thesis state -> grid cell, and back (a transpose: its own inverse)
    return relabel[cells[relabel][:, [0, 1, 3, 2, 4]]]


def gridworld(n: int) -> World:
    """The ``n x n`` gridworld, one hypothesis per goal state (hypothesis h: reach state h)."""
    if not isinstance(n, (int, np.integer)) or n < 2:
        raise WorldError(f"gridworld: the size must be an integer >= 2, got {n!r}")
    _check_world_fits(f"gridworld:{n}", n * n, n * n, len(GRID_ACTIONS))  # before its moves are built too
    return world_from_arrays(grid_next_state(n), goals=np.arange(n * n), action_names=GRID_ACTIONS,
                             spec=f"gridworld:{n}")


# pick-and-place: state (grasp, robot, cube 1, cube 2, cube 3) with grasp 0/1, robot 0..3, and a cube at a lower
# position 0..3, an upper one 4..7 (on top of position p - 4) or 8 (held); MATLAB's column-major linear index.
_M, _HELD = 4, 8
_DIMS = (2, _M, 2 * _M + 1, 2 * _M + 1, 2 * _M + 1)


def _possible(grasp: int, cubes: tuple[int, int, int]) -> bool:
    if len(set(cubes)) != 3:
        return False
    if any(_M <= c < _HELD and (c - _M) not in cubes for c in cubes):
        return False  # an upper cube needs one under it
    return (_HELD in cubes) == (grasp == 1)


def _pick_and_place_step(grasp: int, robot: int, cubes: tuple[int, int, int], action: int):
    cubes = list(cubes)
    if action == 0:
        return grasp, min(robot + 1, _M - 1), tuple(cubes)
    if action == 1:
        return grasp, max(robot - 1, 0), tuple(cubes)
    if action == 2:  # grasp the top cube at the robot's position
        if grasp == 0 and robot in cubes:
            top = robot + _M if robot + _M in cubes else robot
            cubes[cubes.index(top)] = _HELD
            return 1, robot, tuple(cubes)
        return grasp, robot, tuple(cubes)
    if grasp == 1 and robot + _M not in cubes:  # release on the floor or on top of one cube
        cubes[cubes.index(_HELD)] = robot + _M if robot in cubes else robot
        return 0, robot, tuple(cubes)
    return grasp, robot, tuple(cubes)


def pick_and_place() -> World:
    """The thesis's pick-and-place world: 624 reachable states, one hypothesis per target state."""
    def index(grasp, robot, cubes):
        return int(np.ravel_multi_index((grasp, robot, *cubes), _DIMS, order="F"))

    states = sorted((index(g, r, c), (g, r, c)) for g, r in itertools.product(range(2), range(_M))
                    for c in itertools.product(range(2 * _M + 1), repeat=3) if _possible(g, c))
    position = {linear: i for i, (linear, _) in enumerate(states)}
    next_state = np.array([[position[index(*_pick_and_place_step(*state, a))] for a in range(4)]
                           for _, state in states])
    return world_from_arrays(next_state, goals=np.arange(len(states)), action_names=PICK_AND_PLACE_ACTIONS,
                             spec="pick_and_place")


def load_world(path: str) -> World:
    """A world from an ``.npz`` file: ``next_state [S, A]`` and ``goals [H]`` or ``rewards [H, S(, A)]``
    (optional ``action_names``); a degenerate one refused."""
    try:
        arrays = read_npz(path)
    except (OSError, ValueError) as err:
        raise WorldError(f"--task: cannot read the world file {path}: {err}") from None
    if "next_state" not in arrays:
        raise WorldError(f"--task: {path} has no next_state array (it holds {', '.join(arrays) or 'nothing'})")
    names = arrays.get("action_names")
    try:
        world = world_from_arrays(arrays["next_state"], arrays.get("goals"), arrays.get("rewards"),
                                  action_names=None if names is None else [str(x) for x in names], spec=path)
        check_degenerate(world)
        return world
    except WorldError as err:
        raise WorldError(str(err) if str(err).startswith("--task") else f"--task {path}: {err}") from None


def is_world_spec(spec: str | None) -> bool:
    """Whether ``--task`` names worlds of this module (``gridworld:N``, ``pick_and_place``, a ``.npz`` file, or a
    comma-separated list of them: a sweep's worlds)."""
    if not isinstance(spec, str):
        return False
    return all(part.startswith("gridworld:") or part == "pick_and_place" or part.endswith(".npz")
               for part in (p.strip() for p in spec.split(",")))


def parse_world(spec: str) -> World:
    """The world ``--task`` names: ``gridworld:N``, ``pick_and_place`` or a world ``.npz`` file."""
    if spec.startswith("gridworld:"):
        size = spec.split(":", 1)[1]
        if not size.isdigit() or int(size) < 2:
            raise WorldError(f"--task: gridworld:N needs an integer N >= 2, got {spec!r}")
        return gridworld(int(size))
    if spec == "pick_and_place":
        return pick_and_place()
    if spec.endswith(".npz"):
        if not os.path.isfile(spec):
            raise WorldError(f"--task: no world file {spec}")
        return load_world(spec)
    raise WorldError(f"--task: {spec!r} is not a world; allowed: gridworld:N, pick_and_place, a world .npz file")
