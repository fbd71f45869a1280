"""The benchmark tasks of docs/model.md section 2, in its canonical numbering.

A task is static Python configuration (sizes, names) around an MDP pytree and
pure functions over *hypotheses*: pytrees with any leading batch axes that a
task maps to rewards ``R[..., S, A]``.

- ``chain(n)``: states 0..n-1, actions left, right, stay; hypothesis: a goal.
- ``grid(size)``: cells ``row * size + col``, actions up, down, left, right,
  stay; hypothesis: a goal cell.
- ``object_collecting(size, n_classes, p_obj, gamma)``: the paper's task;
  hypothesis: a collect flag and a delivery cell per object class.

All priors are uniform over the hypothesis space, and ``mutate`` is a
symmetric proposal, so a Metropolis-Hastings move accepts with the plain
likelihood ratio.
"""

from __future__ import annotations

import re
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from birl_jax.configs import TASK_NAMES
from birl_jax.mdp import FiniteMDP
from birl_jax.sampling import coin_from_bits, index_from_bits
from birl_jax.validation import require_integer

__all__ = [
    "GoalHypothesis",
    "ObjectHypothesis",
    "Task",
    "TASK_NAMES",
    "chain",
    "grid",
    "make_task",
    "object_collecting",
    "parse_task",
]

_GRID_MOVES = {"up": (-1, 0), "down": (1, 0), "left": (0, -1), "right": (0, 1)}


class GoalHypothesis(NamedTuple):
    """A goal-state task hypothesis (chain, grid)."""

    goal: jax.Array  # [...] int32


class ObjectHypothesis(NamedTuple):
    """An object-collecting task hypothesis."""

    collect: jax.Array  # [..., C] bool: is class k to be collected?
    dest: jax.Array  # [..., C] int32: delivery cell of class k


def _grid_step(cell, direction: str, size: int):
    """Neighbouring cell of ``cell`` on a ``size x size`` grid; walls leave it in place."""
    d_row, d_col = _GRID_MOVES[direction]
    row = jnp.clip(cell // size + d_row, 0, size - 1)
    col = jnp.clip(cell % size + d_col, 0, size - 1)
    return row * size + col


def _random_neighbour(words, cell, size: int, directions: tuple[str, ...]):
    """A neighbouring cell in a direction drawn uniformly from uint32 ``words`` (shaped like ``cell``;
    symmetric, walls stay)."""
    choice = index_from_bits(words, len(directions))
    options = jnp.stack([_grid_step(cell, d, size) for d in directions], axis=-1)
    return jnp.take_along_axis(options, choice[..., None], axis=-1)[..., 0]


def _check_int(name: str, field: str, value, low: int) -> int:
    return require_integer(f"{name}: {field}", value, low=low)


class Task:
    """Base class: an MDP, its action names, its query states and a hypothesis space.

    Attributes:
      name: the task's name in session logs (``"chain"``, ``"grid"``, ...).
      spec: the task's header object in session logs, e.g. ``{"name": "chain", "n": 5}``.
      mdp: the dynamics (a ``FiniteMDP`` pytree).
      action_names: the A action names, in the canonical order.
      query_states: ``[Q]`` int32, the states a learner may be placed in.
    """

    name: str
    spec: dict[str, Any]
    mdp: FiniteMDP
    action_names: tuple[str, ...]
    query_states: jax.Array

    @property
    def num_states(self) -> int:
        return self.mdp.num_states

    @property
    def num_actions(self) -> int:
        return self.mdp.num_actions

    @property
    def num_hypotheses(self) -> int:
        raise NotImplementedError

    def sample_hypotheses(self, rng_key, n: int):
        """``n`` hypotheses from the prior, as a pytree with leading axis ``[n]``."""
        raise NotImplementedError

    def reward(self, hypotheses) -> jax.Array:
        """Rewards of a batch of hypotheses: leading axes ``[...]`` -> ``R[..., S, A]``."""
        raise NotImplementedError

    def mean_reward(self, hypotheses, weights: jax.Array) -> jax.Array:
        """``sum_n w_n R_n``: hypotheses ``[N]``, weights ``[N]`` -> ``[S, A]`` (tasks may do it without ``[N, S, A]``)."""
        return jnp.einsum("n,nsa->sa", weights, self.reward(hypotheses))

    def mutate(self, rng_key, hypotheses):
        """A small random move of each hypothesis (a symmetric proposal)."""
        raise NotImplementedError

    max_listed = 1 << 20  # the largest hypothesis space all_hypotheses lists

    def all_hypotheses(self):
        """Every hypothesis, stacked ``[H]``; raises ValueError where the space is too large."""
        raise ValueError(
            f"task {self.name!r} has {self.num_hypotheses} hypotheses: too many to list"
        )

    def label(self, hypothesis) -> str:
        """A readable label of one (unbatched) hypothesis."""
        raise NotImplementedError

    def parse_label(self, label: str):
        """The hypothesis of a label (inverse of ``label``); ValueError if malformed."""
        raise NotImplementedError

    def decode_state(self, state: int) -> dict[str, int]:
        """The named parts of a canonical state index."""
        raise NotImplementedError

    def check_state(self, state) -> int:
        state = _check_int(self.name, "state", state, 0)
        if state >= self.num_states:
            raise ValueError(f"{self.name}: state {state} is out of range [0, {self.num_states})")
        return state

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self.spec.items() if k != "name")
        return f"{self.name}({args})"


class _GoalTask(Task):
    """Tasks whose hypothesis is one goal state with ``R(s, a) = 1`` iff ``s = goal``."""

    _directions: tuple[str, ...]

    @property
    def num_hypotheses(self) -> int:
        return self.num_states

    def sample_hypotheses(self, rng_key, n: int):
        # jax.random's own draws, unlike mutate's: a (seed, run)'s true task (experiment.true_hypothesis) and
        # prior particles stay the ones every earlier result was computed on
        return GoalHypothesis(jax.random.randint(rng_key, (n,), 0, self.num_states))

    def reward(self, hypotheses) -> jax.Array:
        goal = jnp.asarray(hypotheses.goal, jnp.int32)
        at_goal = (jnp.arange(self.num_states) == goal[..., None]).astype(jnp.float32)
        return jnp.broadcast_to(at_goal[..., None], goal.shape + (self.num_states, self.num_actions))

    def mutate(self, rng_key, hypotheses):
        """A neighbour of the goal half the time, else a goal redrawn uniformly (one call of random words)."""
        goal = jnp.asarray(hypotheses.goal, jnp.int32)
        local_words, redraw_words, pick_words = jax.random.bits(rng_key, (3,) + goal.shape)
        local = self._neighbour(local_words, goal)
        redrawn = index_from_bits(redraw_words, self.num_states)
        return GoalHypothesis(jnp.where(coin_from_bits(pick_words), local, redrawn))

    def all_hypotheses(self):
        return GoalHypothesis(jnp.arange(self.num_states, dtype=jnp.int32))

    def hypothesis(self, goal: int) -> GoalHypothesis:
        return GoalHypothesis(jnp.int32(self.check_state(goal)))

    def label(self, hypothesis) -> str:
        return str(int(hypothesis.goal))

    def parse_label(self, label: str):
        if not isinstance(label, str) or not re.fullmatch(r"\d+", label):
            raise ValueError(f"{self.name}: a hypothesis label is a goal state index like '3', "
                             f"got {label!r}")
        return self.hypothesis(int(label))


class _ChainTask(_GoalTask):
    def __init__(self, n: int):
        n = _check_int("chain", "n", n, 2)
        self.name = "chain"
        self.spec = {"name": "chain", "n": n}
        self.action_names = ("left", "right", "stay")
        states = np.arange(n)
        succ = np.stack([np.maximum(states - 1, 0), np.minimum(states + 1, n - 1), states], axis=1)
        self.mdp = FiniteMDP(succ[:, :, None], np.ones((n, 3, 1)), 0.9)
        self.query_states = jnp.arange(n, dtype=jnp.int32)

    def _neighbour(self, words, goal):
        step = jnp.where(coin_from_bits(words), 1, -1)
        return jnp.clip(goal + step, 0, self.num_states - 1)

    def decode_state(self, state: int) -> dict[str, int]:
        return {"position": self.check_state(state)}


class _GridTask(_GoalTask):
    def __init__(self, size: int):
        size = _check_int("grid", "size", size, 2)
        self.name = "grid"
        self.spec = {"name": "grid", "size": size}
        self.size = size
        self.action_names = ("up", "down", "left", "right", "stay")
        cells = np.arange(size * size)
        succ = [np.asarray(_grid_step(cells, d, size)) for d in ("up", "down", "left", "right")]
        succ = np.stack(succ + [cells], axis=1)
        self.mdp = FiniteMDP(succ[:, :, None], np.ones((size * size, 5, 1)), 0.9)
        self.query_states = jnp.arange(size * size, dtype=jnp.int32)

    def _neighbour(self, words, goal):
        return _random_neighbour(words, goal, self.size, tuple(_GRID_MOVES))

    def decode_state(self, state: int) -> dict[str, int]:
        state = self.check_state(state)
        return {"cell": state, "row": state // self.size, "col": state % self.size}


class _ObjectCollectingTask(Task):
    """The paper's object-collecting task (docs/model.md section 2)."""

    def __init__(self, size: int, n_classes: int, p_obj, gamma: float):
        size = _check_int("object_collecting", "size", size, 2)
        n_classes = _check_int("object_collecting", "n_classes", n_classes, 1)
        p = np.broadcast_to(np.asarray(p_obj, np.float64), (n_classes,)) if np.ndim(p_obj) == 0 \
            else np.asarray(p_obj, np.float64)
        if p.shape != (n_classes,) or np.any(p < 0) or p.sum() > 1 + 1e-9:
            raise ValueError(
                "object_collecting: p_obj must be a probability or one per class "
                f"({n_classes}) with p_obj >= 0 and sum(p_obj) <= 1, got {p_obj!r}"
            )
        if not (0.0 <= float(gamma) < 1.0):
            raise ValueError(f"object_collecting: gamma must be in [0, 1), got {gamma!r}")
        self.name = "object_collecting"
        p_spec = float(p[0]) if np.ndim(p_obj) == 0 else [float(x) for x in p]
        self.spec = {"name": "object_collecting", "size": size, "n_classes": n_classes,
                     "p_obj": p_spec}
        if float(gamma) != 0.95:
            self.spec["gamma"] = float(gamma)
        self.size, self.n_classes, self.p_obj = size, n_classes, p
        self.action_names = ("up", "down", "left", "right", "stay", "collect", "release")
        c1 = n_classes + 1
        states = np.arange(size * size * c1 * c1)
        cell, visible, held = states // (c1 * c1), (states // c1) % c1, states % c1
        self._cell, self._visible, self._held = cell, visible, held
        num_states, num_succ = len(states), c1
        next_state = np.repeat(states[:, None, None], 7, axis=1).repeat(num_succ, axis=2)
        next_prob = np.zeros((num_states, 7, num_succ))
        redraw = np.concatenate([[1.0 - p.sum()], p])  # visible none, class 1..C
        for a, direction in enumerate(("up", "down", "left", "right")):
            new_cell = np.asarray(_grid_step(cell, direction, size))
            for v in range(c1):
                next_state[:, a, v] = self.state_index(new_cell, v, held)
                next_prob[:, a, v] = redraw[v]
        next_prob[:, 4, 0] = 1.0  # stay
        can_collect = (visible > 0) & (held == 0)
        next_state[:, 5, 0] = np.where(can_collect, self.state_index(cell, 0, visible), states)
        next_prob[:, 5, 0] = 1.0
        next_state[:, 6, 0] = np.where(held > 0, self.state_index(cell, visible, 0), states)
        next_prob[:, 6, 0] = 1.0
        self.mdp = FiniteMDP(next_state, next_prob, float(gamma), share_rows=True)
        self.query_states = jnp.arange(num_states, dtype=jnp.int32)

    def state_index(self, cell, visible, held):
        """Canonical index ``(cell * (C + 1) + visible) * (C + 1) + held``."""
        c1 = self.n_classes + 1
        return (cell * c1 + visible) * c1 + held

    @property
    def num_hypotheses(self) -> int:
        return 2**self.n_classes * (self.size * self.size) ** self.n_classes

    def sample_hypotheses(self, rng_key, n: int):
        # jax.random's own draws, as the goal tasks' (their comment says why)
        collect_key, dest_key = jax.random.split(rng_key)
        shape = (n, self.n_classes)
        return ObjectHypothesis(
            jax.random.bernoulli(collect_key, 0.5, shape),
            jax.random.randint(dest_key, shape, 0, self.size * self.size),
        )

    def reward(self, hypotheses) -> jax.Array:
        collect = jnp.asarray(hypotheses.collect, bool)[..., None, :]  # [..., 1, C]
        dest = jnp.asarray(hypotheses.dest, jnp.int32)[..., None, :]
        classes = jnp.arange(1, self.n_classes + 1)
        cell, visible, held = (jnp.asarray(x)[:, None] for x in (self._cell, self._visible, self._held))
        delivered = (held == classes) & collect & (cell == dest)  # [..., S, C]
        wrongly_collected = (visible == classes) & (held == 0) & ~collect
        release = jnp.sum(delivered, axis=-1).astype(jnp.float32)
        collect_penalty = -jnp.sum(wrongly_collected, axis=-1).astype(jnp.float32)
        zeros = jnp.zeros_like(release)
        return jnp.stack([zeros] * 5 + [collect_penalty, release], axis=-1)

    def mean_reward(self, hypotheses, weights: jax.Array) -> jax.Array:
        """``sum_n w_n R_n`` from the weighted marginals ``P(collect_k, dest_k = c)`` and ``P(not collect_k)``.

        The reward is linear in the indicators ``[collect_k and dest_k = c]`` and
        ``[not collect_k]``, so their weighted means give the mean reward without
        the ``[N, S, A]`` rewards of every hypothesis (31 MB at full size).
        """
        collect = jnp.asarray(hypotheses.collect, jnp.float32)  # [N, C]
        cells = jax.nn.one_hot(jnp.asarray(hypotheses.dest, jnp.int32), self.size * self.size)  # [N, C, cells]
        deliver = jnp.einsum("n,nc,ncx->cx", weights, collect, cells)  # P(collect_k, dest_k = x)
        keep_away = weights @ (1.0 - collect)  # [C], P(not collect_k)
        cell, visible, held = (jnp.asarray(x) for x in (self._cell, self._visible, self._held))
        classes = jnp.arange(self.n_classes)
        release = jnp.sum(jnp.where(held[:, None] == classes + 1, deliver[:, cell].T, 0.0), axis=-1)
        penalty = -jnp.sum(jnp.where((visible[:, None] == classes + 1) & (held[:, None] == 0), keep_away, 0.0),
                           axis=-1)
        zeros = jnp.zeros_like(release)
        return jnp.stack([zeros] * 5 + [penalty, release], axis=-1)

    def mutate(self, rng_key, hypotheses):
        """Flip one collect flag (half the time) or move one delivery cell.

        A moved cell goes to a neighbouring cell half the time and is redrawn
        uniformly otherwise. Symmetric, as docs/model.md section 5 records.
        Every draw comes from one call of random words, five per class.
        """
        collect = jnp.asarray(hypotheses.collect, bool)
        dest = jnp.asarray(hypotheses.dest, jnp.int32)
        which_words, flip_words, local_words, neighbour_words, cell_words = jax.random.bits(
            rng_key, (5,) + dest.shape)  # the first three use one class's words
        chosen = jax.nn.one_hot(index_from_bits(which_words[..., 0], self.n_classes), self.n_classes, dtype=bool)
        flip = coin_from_bits(flip_words[..., :1])
        moved = jnp.where(
            coin_from_bits(local_words[..., :1]),
            _random_neighbour(neighbour_words, dest, self.size, tuple(_GRID_MOVES)),
            index_from_bits(cell_words, self.size * self.size),
        )
        new_collect = jnp.where(chosen & flip, ~collect, collect)
        new_dest = jnp.where(chosen & ~flip, moved, dest)
        return ObjectHypothesis(new_collect, new_dest)

    def all_hypotheses(self):
        """Every (collect flags, delivery cells) pair, ``[2**C * cells**C]``, for small tasks only."""
        if self.num_hypotheses > self.max_listed:
            return super().all_hypotheses()
        cells, classes = self.size * self.size, self.n_classes
        grid_ = np.indices((2,) * classes + (cells,) * classes).reshape(2 * classes, -1).T
        return ObjectHypothesis(jnp.asarray(grid_[:, :classes] == 1), jnp.asarray(grid_[:, classes:], jnp.int32))

    def hypothesis(self, collect, dest) -> ObjectHypothesis:
        """One hypothesis from plain values, e.g. ``collect=(True, False, True), dest=(5, 17, 63)``."""
        collect = tuple(bool(c) for c in collect)
        dest = tuple(int(d) for d in dest)
        cells = self.size * self.size
        if len(collect) != self.n_classes or len(dest) != self.n_classes:
            raise ValueError(f"object_collecting: collect and dest need {self.n_classes} entries "
                             f"each, got {len(collect)} and {len(dest)}")
        if any(not 0 <= d < cells for d in dest):
            raise ValueError(f"object_collecting: dest cells must be in [0, {cells}), got {dest}")
        return ObjectHypothesis(jnp.asarray(collect, bool), jnp.asarray(dest, jnp.int32))

    def label(self, hypothesis) -> str:
        collect = ",".join(str(int(c)) for c in np.asarray(hypothesis.collect))
        dest = ",".join(str(int(d)) for d in np.asarray(hypothesis.dest))
        return f"collect={collect} dest={dest}"

    def parse_label(self, label: str):
        match = re.fullmatch(r"collect=([01](?:,[01])*) dest=(\d+(?:,\d+)*)", str(label))
        if match is None:
            raise ValueError("object_collecting: a hypothesis label looks like "
                             f"'collect=1,0,1 dest=5,17,63', got {label!r}")
        collect = [c == "1" for c in match.group(1).split(",")]
        dest = [int(d) for d in match.group(2).split(",")]
        return self.hypothesis(collect, dest)

    def decode_state(self, state: int) -> dict[str, int]:
        state = self.check_state(state)
        cell = int(self._cell[state])
        return {"cell": cell, "row": cell // self.size, "col": cell % self.size,
                "visible": int(self._visible[state]), "held": int(self._held[state])}


def chain(n: int = 5) -> Task:
    """A chain of ``n`` states; actions left, right, stay; one goal; gamma 0.9."""
    return _ChainTask(n)


def grid(size: int = 5) -> Task:
    """A ``size x size`` grid; actions up, down, left, right, stay; one goal cell; gamma 0.9."""
    return _GridTask(size)


def object_collecting(size: int = 8, n_classes: int = 3, p_obj=0.1, gamma: float = 0.95) -> Task:
    """The paper's object-collecting task: ``size**2 * (n_classes + 1)**2`` states, 7 actions."""
    return _ObjectCollectingTask(size, n_classes, p_obj, gamma)


_FACTORIES = {"chain": chain, "grid": grid, "object_collecting": object_collecting}  # TASK_NAMES, in order


def parse_task(spec: str, **params):
    """The one parser of ``--task``: a particle task (``chain``, ``grid``, ``object_collecting``, with ``params``
    such as ``size``, ``n``, ``n_classes``: a ``Task``) or a world with enumerated task hypotheses
    (``gridworld:N``, ``pick_and_place``, a world ``.npz``: a ``signals.worlds.World``, which takes no
    ``params``). ValueError names what is wrong (``signals.worlds.WorldError`` for a world)."""
    from birl_jax.signals.worlds import is_world_spec, parse_world

    if is_world_spec(spec):
        if params:
            raise ValueError(f"--task {spec}: a world takes no {', '.join(sorted(params))} (its spec says its size)")
        return parse_world(spec)
    return make_task({"name": spec, **params})


def make_task(spec: dict[str, Any] | str) -> Task:
    """A task from its name or its session-log header object, e.g. ``{"name": "chain", "n": 5}``."""
    if isinstance(spec, str):
        spec = {"name": spec}
    if not isinstance(spec, dict) or "name" not in spec:
        raise ValueError(f"task: expected an object with a 'name' field, got {spec!r}")
    name = spec["name"]
    if name not in _FACTORIES:
        raise ValueError(f"task: unknown task name {name!r}; allowed: {', '.join(TASK_NAMES)}")
    factory = _FACTORIES[name]
    params = {k: v for k, v in spec.items() if k != "name"}
    allowed = factory.__code__.co_varnames[: factory.__code__.co_argcount]
    unknown = sorted(set(params) - set(allowed))
    if unknown:
        raise ValueError(f"task {name!r}: unknown parameter(s) {', '.join(unknown)}; "
                         f"allowed: {', '.join(allowed)}")
    return factory(**params)
