"""Finite MDPs in successor-list form and their batched solvers.

A task's dynamics are ``next_state[S, A, K]`` with ``next_prob[S, A, K]``: at
most K successors per (state, action). Rewards are ``R[..., S, A]`` with any
number of leading batch axes (particles, runs).

Layout. Internally the solvers flatten the batch axes into one axis B and keep
it innermost, ``[A, S, B]``: a backup is then, per action, a row gather of the
values ``V[S, B]`` (contiguous rows of B floats) times a per-state probability,
which XLA fuses into one streaming pass over ``R``. Measured on the object
task (``benchmarks/bench_vi.py``), this is several times faster than a
``vmap`` of single-particle code, whose gathers stride across particles.
"""

from __future__ import annotations

from functools import partial, reduce

import jax
import jax.numpy as jnp
import numpy as np

from birl_jax.configs import DEFAULT_TIE_TOL

__all__ = [
    "FiniteMDP",
    "boltzmann_policy",
    "greedy_policy",
    "max_over_actions",
    "optimal_action_mask",
    "policy_evaluation",
    "q_iteration",
    "short_logsumexp",
    "sum_over_actions",
    "value_iteration",
]


@jax.tree_util.register_pytree_node_class
class FiniteMDP:
    """A finite MDP with at most K successors per (state, action).

    Attributes:
      next_state: ``[S, A, K]`` int32, successor state indices.
      next_prob: ``[S, A, K]`` float32, their probabilities (rows sum to 1).
      gamma: scalar float32 discount, ``0 <= gamma < 1``.

    Built from concrete arrays it is validated eagerly; rebuilt by JAX from
    traced leaves (inside ``jit``/``vmap``) it is not.

    With ``share_rows`` the distinct successor distributions are found once
    (``expectation_index[S, A]``, ``row_state[D, K]``, ``row_prob[D, K]``) and a
    backup takes each expectation once: the same values, fewer gathers (1.6x
    faster value iteration on the object task), and the actions that keep every
    state where it is (``stay_actions``, static) read the values with no gather
    at all (5 % faster again). The row count D and those actions then depend on
    the dynamics, so two MDPs of one shape but other structure compile apart;
    without it (the default) only the shapes do.

    ``dtype`` is the float type of the probabilities, the discount and every solver's values (float32; a
    float64 MDP is built and solved under ``jax.enable_x64(True)``: the worlds' optimal sets, whose near-ties
    float32 cannot tell apart).
    """

    def __init__(self, next_state, next_prob, gamma, *, share_rows: bool = False, dtype=jnp.float32):
        next_state = np.asarray(next_state)
        next_prob = np.asarray(next_prob)
        gamma_value = np.asarray(gamma)
        if next_state.ndim != 3:
            raise ValueError(
                f"FiniteMDP.next_state must have shape [S, A, K], got shape {next_state.shape}"
            )
        if next_prob.shape != next_state.shape:
            raise ValueError(
                "FiniteMDP.next_prob must have the shape of next_state "
                f"{next_state.shape}, got {next_prob.shape}"
            )
        if not np.issubdtype(next_state.dtype, np.integer):
            raise ValueError(
                f"FiniteMDP.next_state must hold integers, got dtype {next_state.dtype}"
            )
        num_states = next_state.shape[0]
        if num_states == 0 or next_state.shape[1] == 0 or next_state.shape[2] == 0:
            raise ValueError(
                f"FiniteMDP needs S, A, K >= 1, got next_state shape {next_state.shape}"
            )
        if next_state.min() < 0 or next_state.max() >= num_states:
            bad = np.argwhere((next_state < 0) | (next_state >= num_states))[0]
            raise ValueError(
                f"FiniteMDP.next_state{tuple(int(i) for i in bad)} = "
                f"{int(next_state[tuple(bad)])} is out of range [0, {num_states})"
            )
        if not np.all(np.isfinite(next_prob)) or next_prob.min() < 0:
            raise ValueError("FiniteMDP.next_prob must be finite and non-negative")
        row_sums = next_prob.sum(axis=-1)
        worst = np.unravel_index(np.argmax(np.abs(row_sums - 1.0)), row_sums.shape)
        if abs(row_sums[worst] - 1.0) > 1e-5:
            raise ValueError(
                f"FiniteMDP.next_prob rows must sum to 1 within 1e-5; row (state={worst[0]}, "
                f"action={worst[1]}) sums to {row_sums[worst]:.8g}"
            )
        if gamma_value.shape != () or not (0.0 <= float(gamma_value) < 1.0):
            raise ValueError(f"FiniteMDP.gamma must be a scalar in [0, 1), got {gamma!r}")
        self.next_state = jnp.asarray(next_state, jnp.int32)
        self.next_prob = jnp.asarray(next_prob, dtype)
        self.gamma = jnp.asarray(gamma_value, dtype)
        self.expectation_index = self.row_state = self.row_prob = None
        self.stay_actions: tuple[int, ...] = ()
        if share_rows:
            index, row_state, row_prob = _shared_successor_rows(next_state, np.asarray(self.next_prob))
            self.expectation_index, self.row_state, self.row_prob = (
                jnp.asarray(x) for x in (index, row_state, row_prob))
            self.stay_actions = tuple(a for a in range(index.shape[1])
                                      if np.all(index[:, a] == np.arange(num_states)))

    @property
    def num_states(self) -> int:
        return self.next_state.shape[0]

    @property
    def num_actions(self) -> int:
        return self.next_state.shape[1]

    @property
    def num_successors(self) -> int:
        return self.next_state.shape[2]

    def tree_flatten(self):
        return (self.next_state, self.next_prob, self.gamma, self.expectation_index, self.row_state,
                self.row_prob), self.stay_actions

    @classmethod
    def tree_unflatten(cls, aux, leaves):
        mdp = object.__new__(cls)
        (mdp.next_state, mdp.next_prob, mdp.gamma, mdp.expectation_index, mdp.row_state,
         mdp.row_prob) = leaves
        mdp.stay_actions = aux
        return mdp

    def dense_transitions(self) -> np.ndarray:
        """The transition tensor ``P[S, A, S]`` as NumPy float64 (for tests and small tasks)."""
        next_state = np.asarray(self.next_state)
        next_prob = np.asarray(self.next_prob, np.float64)
        num_states, num_actions, _ = next_state.shape
        dense = np.zeros((num_states, num_actions, num_states))
        s_idx, a_idx = np.meshgrid(np.arange(num_states), np.arange(num_actions), indexing="ij")
        for k in range(next_state.shape[2]):
            np.add.at(dense, (s_idx, a_idx, next_state[:, :, k]), next_prob[:, :, k])
        return dense


def _shared_successor_rows(next_state: np.ndarray, next_prob: np.ndarray):
    """The distinct successor distributions of an MDP, so a backup takes each expectation once.

    A deterministic (state, action) (all its probability on its first successor)
    reads ``V[next]`` itself; the stochastic ones share rows: in the object task
    the 4096 (state, move) pairs lead to only 256 distributions (the cell moved
    to, the object held; the visible object is redrawn), so a backup computes 256
    expectations instead of 4096. The sums run over k in the same order as
    ``sum_k p_k V[next_k]`` per pair, so the values are the same.

    Returns:
      ``(expectation_index[S, A] int32, row_state[D, K] int32, row_prob[D, K] float32)``:
      ``E[s, a] = concat(V, sum_k row_prob[:, k] V[row_state[:, k]])[expectation_index[s, a]]``.
    """
    num_states, num_actions, num_succ = next_state.shape
    flat_state = next_state.reshape(-1, num_succ).astype(np.int64)
    flat_prob = next_prob.reshape(-1, num_succ)
    deterministic = (flat_prob[:, 0] == 1.0) & np.all(flat_prob[:, 1:] == 0.0, axis=1)
    stochastic = np.flatnonzero(~deterministic)
    keys = np.concatenate([flat_state[stochastic], flat_prob[stochastic].view(np.int32).astype(np.int64)], axis=1)
    _, first, inverse = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    index = flat_state[:, 0].copy()
    index[stochastic] = num_states + inverse.reshape(-1)
    rows = stochastic[first]
    return (index.reshape(num_states, num_actions).astype(np.int32), flat_state[rows].astype(np.int32),
            flat_prob[rows].astype(np.float32))


def _to_asb(R: jax.Array) -> tuple[jax.Array, tuple]:
    """``R[..., S, A]`` -> ``[A, S, B]`` with B the flattened batch axes."""
    batch_shape = R.shape[:-2]
    num_states, num_actions = R.shape[-2:]
    flat = R.reshape((-1, num_states, num_actions))
    return jnp.transpose(flat, (2, 1, 0)), batch_shape


def _expectation(prob: jax.Array, state: jax.Array, values: jax.Array) -> jax.Array:
    """``sum_k prob[:, k] V[state[:, k]]`` over successor lists ``[rows, K]``: ``values[S, B]`` -> ``[rows, B]``."""
    total = prob[:, 0, None] * values[state[:, 0]]
    for k in range(1, state.shape[1]):
        total = total + prob[:, k, None] * values[state[:, k]]
    return total


def _expected_next(mdp: FiniteMDP, values: jax.Array) -> list[jax.Array]:
    """``E[V(next(s, a))]`` for every s, a list over actions: ``values[S, B]`` -> ``[S, B]`` each."""
    if mdp.row_state is None:  # per (state, action)
        return [_expectation(mdp.next_prob[:, a], mdp.next_state[:, a], values) for a in range(mdp.num_actions)]
    # the values themselves (deterministic pairs), then each shared row's expectation: [S + D, B]; an action
    # that keeps every state where it is (``stay_actions``, found when the rows are shared) reads the values
    # without a gather (the same values)
    table = jnp.concatenate([values, _expectation(mdp.row_prob, mdp.row_state, values)], axis=0)
    return [values if a in mdp.stay_actions else table[mdp.expectation_index[:, a]]
            for a in range(mdp.num_actions)]


def _q_values(mdp: FiniteMDP, rewards_asb: jax.Array, values: jax.Array) -> list[jax.Array]:
    """One Bellman backup: a list over actions of ``Q_a[S, B]``."""
    return [rewards_asb[a] + mdp.gamma * expected for a, expected in enumerate(_expected_next(mdp, values))]


def _state_values(q_list: list[jax.Array], temperature) -> jax.Array:
    """Hard max (temperature None) or soft ``tau * logsumexp(Q / tau)`` over actions."""
    best = q_list[0]
    for q in q_list[1:]:
        best = jnp.maximum(best, q)
    if temperature is None:
        return best
    best = jax.lax.stop_gradient(best)
    total = sum(jnp.exp((q - best) / temperature) for q in q_list)
    return best + temperature * jnp.log(total)


@partial(jax.jit, static_argnames=("max_iters", "soft", "use_tol"))
def _value_iteration_flat(mdp, rewards_asb, init_values, tol, temperature, *, max_iters, soft, use_tol):
    temperature = temperature if soft else None

    def bellman(values):
        new_values = _state_values(_q_values(mdp, rewards_asb, values), temperature)
        return new_values, jnp.max(jnp.abs(new_values - values), axis=0)

    if use_tol:

        def cond(carry):
            i, _, residual = carry
            return (i < max_iters - 1) & (jnp.max(residual) > tol)

        def body(carry):
            i, values, _ = carry
            values, residual = bellman(values)
            return i + 1, values, residual

        inf = jnp.full(rewards_asb.shape[2], jnp.inf, rewards_asb.dtype)
        _, values, _ = jax.lax.while_loop(cond, body, (0, init_values, inf))
    else:
        values = jax.lax.fori_loop(0, max_iters - 1, lambda _, v: bellman(v)[0], init_values)
    q_list = _q_values(mdp, rewards_asb, values)
    residual = jnp.max(jnp.abs(_state_values(q_list, temperature) - values), axis=0)
    return jnp.stack(q_list, axis=0), residual


def _check_value_iteration_args(mdp: FiniteMDP, R, max_iters, tol, temperature) -> jax.Array:
    """``R`` as float32 ``[..., S, A]``, or ValueError naming the bad argument."""
    if not isinstance(max_iters, int) or max_iters < 1:
        raise ValueError(f"value_iteration: max_iters must be an int >= 1, got {max_iters!r}")
    if tol is not None and not (isinstance(tol, jax.Array) or float(tol) >= 0):
        raise ValueError(f"value_iteration: tol must be None or >= 0, got {tol!r}")
    if temperature is not None and not isinstance(temperature, jax.Array) and not float(temperature) > 0:
        raise ValueError(
            f"value_iteration: temperature must be None (hard max) or > 0, got {temperature!r}"
        )
    R = jnp.asarray(R, mdp.next_prob.dtype)
    expected = (mdp.num_states, mdp.num_actions)
    if R.ndim < 2 or R.shape[-2:] != expected:
        raise ValueError(f"value_iteration: R must have shape [..., S, A] = [..., {expected[0]}, "
                         f"{expected[1]}], got {R.shape}")
    return R


def _initial_values(mdp: FiniteMDP, init_values, batch_shape: tuple, num_batch: int,
                    owner: str = "value_iteration") -> jax.Array:
    """``[S, B]`` starting values: zeros, or ``init_values[..., S]`` broadcast to the batch."""
    dtype = mdp.next_prob.dtype
    if init_values is None:
        return jnp.zeros((mdp.num_states, num_batch), dtype)
    init_values = jnp.asarray(init_values, dtype)
    if init_values.shape[-1:] != (mdp.num_states,):
        raise ValueError(f"{owner}: init_values must have shape [..., S] with S = "
                         f"{mdp.num_states}, got {init_values.shape}")
    values = jnp.broadcast_to(init_values, batch_shape + (mdp.num_states,))
    return values.reshape((num_batch, mdp.num_states)).T


def value_iteration(
    mdp: FiniteMDP,
    R: jax.Array,
    *,
    max_iters: int,
    tol: float | None = None,
    temperature: float | None = None,
    init_values: jax.Array | None = None,
) -> tuple[jax.Array, jax.Array]:
    """Batched value iteration, hard or soft, fixed-count or to a tolerance.

    ``Q = R + gamma * sum_k p_k V[next_k]``; ``V = max_a Q`` (hard) or
    ``V = tau * logsumexp(Q / tau)`` (soft, differentiable with ``jax.grad``
    when ``tol`` is None). ``max_iters`` backups are applied in all (the last
    one gives the returned Q), fewer when the residual drops to ``tol``.

    Args:
      mdp: the dynamics.
      R: ``[..., S, A]`` rewards; leading axes are batch axes.
      max_iters: number of backups (static), the cap when ``tol`` is given.
      tol: stop once ``max |V_new - V| <= tol`` over the whole batch. In
        float32, values of order 10 carry rounding of about 1e-6: use >= 1e-4.
      temperature: None for the hard max, else the soft temperature tau > 0.
      init_values: ``[..., S]`` warm start (broadcast to R's batch), default 0.

    Returns:
      ``(Q[..., S, A], residual[...])``: residual is the max-norm Bellman
      residual ``max_s |V'(s) - V(s)|`` of the values Q was backed up from.
    """
    R = _check_value_iteration_args(mdp, R, max_iters, tol, temperature)
    expected = (mdp.num_states, mdp.num_actions)
    rewards_asb, batch_shape = _to_asb(R)
    values = _initial_values(mdp, init_values, batch_shape, rewards_asb.shape[2])
    Q_asb, residual = _value_iteration_flat(
        mdp,
        rewards_asb,
        values,
        jnp.asarray(0.0 if tol is None else tol, R.dtype),
        jnp.asarray(1.0 if temperature is None else temperature, R.dtype),
        max_iters=max_iters,
        soft=temperature is not None,
        use_tol=tol is not None,
    )
    Q = jnp.transpose(Q_asb, (2, 1, 0)).reshape(batch_shape + expected)
    return Q, residual.reshape(batch_shape)


def q_iteration(bonus: jax.Array, next_state: jax.Array, gamma: float, tol: float = 1e-5,
                max_iterations: int = 5000) -> jax.Array:
    """``Q [S, A]`` of the reward ``bonus [S, A]`` on deterministic dynamics ``next_state [S, A]``, by value
    iteration on Q until no value moves by more than ``tol`` times the largest bonus in a backup (then within
    ``gamma tol / (1 - gamma)`` of it, relative to the largest bonus), or ``max_iterations``.

    The signal planners' solver (one bonus, one run); ``value_iteration`` is the batched solver of any
    ``FiniteMDP``, whose stop rule reads V, not Q: the planners' numbers would move with it.

    One backup per loop trip: unrolled backups fuse into a gather of a gather whose cost grows
    exponentially with their number (XLA CPU, measured: 8 unrolled, 300x slower).
    """
    scale = jnp.maximum(jnp.max(jnp.abs(bonus)), 1e-30)

    def backup(carry):
        q, _, count = carry
        new = bonus + gamma * q.max(axis=1)[next_state]
        return new, jnp.max(jnp.abs(new - q)), count + 1

    start = (bonus, jnp.asarray(jnp.inf, bonus.dtype), jnp.zeros((), jnp.int32))
    q, _, _ = jax.lax.while_loop(lambda c: (c[1] > tol * scale) & (c[2] < max_iterations), backup, start)
    return q


def optimal_action_mask(Q: jax.Array, tie_tol: float = DEFAULT_TIE_TOL) -> jax.Array:
    """``A*(s) = {a : Q(s, a) >= max_b Q(s, b) - tie_tol}``: ``Q[..., A]`` -> bool ``[..., A]``."""
    return Q >= max_over_actions(Q)[..., None] - tie_tol


def max_over_actions(x: jax.Array) -> jax.Array:
    """``max`` over the last (action) axis, as a chain of elementwise maxima.

    The action axis is short and innermost; XLA on CPU reduces such an axis
    slowly (measured: 5 ms for ``[100, 1024, 7]``), elementwise maxima of its
    slices fast. The values are the same (a maximum is exact).
    """
    best = x[..., 0]
    for a in range(1, x.shape[-1]):
        best = jnp.maximum(best, x[..., a])
    return best


def sum_over_actions(x: jax.Array) -> jax.Array:
    """``sum`` over the last (action) axis, as a chain of additions (see ``max_over_actions``)."""
    total = x[..., 0]
    for a in range(1, x.shape[-1]):
        total = total + x[..., a]
    return total


def short_logsumexp(x: jax.Array, axis: int) -> jax.Array:
    """``jax.nn.logsumexp(x, axis)`` for a short ``axis``, as chains of elementwise maxima and additions (see
    ``max_over_actions``): XLA on CPU reduces a short axis slowly where it is the innermost one, as it can
    become under ``vmap``. The same arithmetic but for the order of the sum (the last bits)."""
    parts = [jnp.take(x, i, axis=axis) for i in range(x.shape[axis])]
    best = reduce(jnp.maximum, parts)
    best = jax.lax.stop_gradient(jnp.where(jnp.isfinite(best), best, 0.0))
    return jnp.log(reduce(jnp.add, [jnp.exp(part - best) for part in parts])) + best


def boltzmann_policy(Q: jax.Array, eta) -> jax.Array:
    """``softmax(eta * Q)`` over the last axis: ``Q[..., A]`` -> ``[..., A]``."""
    return jax.nn.softmax(eta * Q, axis=-1)


def greedy_policy(Q: jax.Array, tie_tol: float = DEFAULT_TIE_TOL) -> jax.Array:
    """Uniform over the optimal-action set: ``Q[..., A]`` -> ``[..., A]``."""
    mask = optimal_action_mask(Q, tie_tol).astype(Q.dtype)
    return mask / sum_over_actions(mask)[..., None]


@partial(jax.jit, static_argnames=("max_iters", "use_tol", "stop_on_stall"))
def _evaluate_flat(mdp, rewards_asb, policy_asb, init_values, tol, *, max_iters, use_tol, stop_on_stall):
    reward_pi = jnp.sum(rewards_asb * policy_asb, axis=0)  # [S, B]

    def backup(values):
        expected = sum(policy_asb[a] * e for a, e in enumerate(_expected_next(mdp, values)))
        return reward_pi + mdp.gamma * expected

    if not use_tol:
        return jax.lax.fori_loop(0, max_iters, lambda _, values: backup(values), init_values)

    def cond(carry):
        i, _, residual, previous = carry
        going = (i < max_iters) & (residual > tol)
        return going & (residual < previous) if stop_on_stall else going

    def body(carry):
        i, values, residual, _ = carry
        new_values = backup(values)
        return i + 1, new_values, jnp.max(jnp.abs(new_values - values)), residual

    start = (0, init_values, jnp.float32(jnp.finfo(jnp.float32).max), jnp.float32(jnp.inf))
    return jax.lax.while_loop(cond, body, start)[1]


def policy_evaluation(mdp: FiniteMDP, R: jax.Array, policy: jax.Array, *, max_iters: int = 1000,
                      tol: float | None = None, init_values: jax.Array | None = None, stop_on_stall: bool = False):
    """Values of a given (stochastic) policy, by fixed-point sweeps.

    ``V = sum_a pi(a|s) (R(s, a) + gamma * sum_k p_k V[next_k])``. The error
    after n sweeps is at most ``gamma**n * max|R| / (1 - gamma)``: the default
    1000 sweeps leave about 1e-21 at gamma = 0.95. With ``tol``, the sweeps stop
    once ``max |V_new - V| <= tol`` (at most ``max_iters``), leaving an error of
    at most ``tol * gamma / (1 - gamma)``; ``init_values`` warm-starts them.
    ``stop_on_stall`` also stops them once the residual stops shrinking: the
    sweeps contract by gamma until float32 rounding is all that is left, so
    this reaches what 1000 sweeps reach, in as many sweeps as that takes.

    Args:
      R: ``[..., S, A]`` rewards.
      policy: ``[..., S, A]`` action probabilities (broadcast against R).
      init_values: ``[..., S]`` the starting values (broadcast to the batch), default 0.

    Returns:
      ``V[..., S]``.
    """
    if not isinstance(max_iters, int) or max_iters < 1:
        raise ValueError(f"policy_evaluation: max_iters must be an int >= 1, got {max_iters!r}")
    if tol is not None and not (isinstance(tol, jax.Array) or float(tol) >= 0):
        raise ValueError(f"policy_evaluation: tol must be None or >= 0, got {tol!r}")
    R = jnp.asarray(R, jnp.float32)
    policy = jnp.asarray(policy, jnp.float32)
    expected = (mdp.num_states, mdp.num_actions)
    if R.shape[-2:] != expected or policy.shape[-2:] != expected:
        raise ValueError(f"policy_evaluation: R and policy must have shape [..., {expected[0]}, "
                         f"{expected[1]}], got {R.shape} and {policy.shape}")
    shape = jnp.broadcast_shapes(R.shape, policy.shape)
    rewards_asb, batch_shape = _to_asb(jnp.broadcast_to(R, shape))
    policy_asb, _ = _to_asb(jnp.broadcast_to(policy, shape))
    values = _initial_values(mdp, init_values, batch_shape, rewards_asb.shape[2], "policy_evaluation")
    values = _evaluate_flat(mdp, rewards_asb, policy_asb, values, jnp.float32(0.0 if tol is None else tol),
                            max_iters=max_iters, use_tol=tol is not None, stop_on_stall=stop_on_stall)
    return values.T.reshape(batch_shape + (mdp.num_states,))
