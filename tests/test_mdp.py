"""Value iteration and friends against brute-force NumPy solvers."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from birl_jax.mdp import (
    FiniteMDP,
    boltzmann_policy,
    greedy_policy,
    optimal_action_mask,
    policy_evaluation,
    short_logsumexp,
    value_iteration,
)
from tests.conftest import (
    numpy_successor_value_iteration,
    numpy_value_iteration,
    random_mdp_arrays,
)


def _random_mdp(seed, num_states=6, num_actions=3, num_succ=2, gamma=0.9):
    rng = np.random.default_rng(seed)
    next_state, next_prob = random_mdp_arrays(rng, num_states, num_actions, num_succ)
    mdp = FiniteMDP(next_state, next_prob, gamma)
    return mdp, rng


@given(
    seed=st.integers(0, 10_000),
    num_states=st.integers(1, 9),
    num_actions=st.integers(1, 4),
    num_succ=st.integers(1, 3),
    gamma=st.floats(0.0, 0.95),
    soft=st.booleans(),
)
def test_matches_numpy_on_random_mdps(seed, num_states, num_actions, num_succ, gamma, soft):
    mdp, rng = _random_mdp(seed, num_states, num_actions, num_succ, gamma)
    R = rng.normal(size=(num_states, num_actions)).astype(np.float32)
    temperature = 0.5 if soft else None
    # The value scale is max|R| / (1 - gamma) (plus the soft bonus); a residual r leaves an
    # error of at most r * gamma / (1 - gamma), so r = 2e-6 * scale keeps it under 1e-4 * scale
    # while staying reachable in float32 (docs/model.md: absolute tolerances of 1e-6 are not).
    scale = max(1.0, (np.abs(R).max() + (0.5 * np.log(num_actions) if soft else 0.0)) / (1.0 - gamma))
    tol = 2e-6 * scale
    Q, residual = value_iteration(mdp, R, max_iters=5000, tol=tol, temperature=temperature)
    expected = numpy_value_iteration(mdp.dense_transitions(), R, gamma, temperature)
    np.testing.assert_allclose(Q, expected, atol=1e-4 * scale)
    assert float(residual) <= tol


def test_object_task_matches_numpy_for_random_hypotheses(object_task):
    hyps = object_task.sample_hypotheses(jax.random.key(3), 3)
    R = object_task.reward(hyps)
    Q, residual = value_iteration(object_task.mdp, R, max_iters=1000, tol=1e-5)
    mdp = object_task.mdp
    for i in range(3):
        expected = numpy_successor_value_iteration(mdp.next_state, mdp.next_prob, R[i], 0.95)
        scale = max(1.0, np.abs(expected).max())
        np.testing.assert_allclose(Q[i], expected, atol=1e-4 * scale)
    assert np.all(np.asarray(residual) <= 1e-5)


def test_small_object_task_matches_dense_numpy():
    from birl_jax.tasks import object_collecting

    task = object_collecting(size=3, n_classes=2, p_obj=(0.2, 0.3))
    R = task.reward(task.sample_hypotheses(jax.random.key(0), 4))
    Q, _ = value_iteration(task.mdp, R, max_iters=2000, tol=1e-5)
    dense = task.mdp.dense_transitions()
    for i in range(4):
        expected = numpy_value_iteration(dense, np.asarray(R[i]), 0.95)
        np.testing.assert_allclose(Q[i], expected, atol=1e-4 * max(1.0, np.abs(expected).max()))


def test_fixed_iterations_equal_manual_backups():
    mdp, rng = _random_mdp(1)
    R = rng.normal(size=(6, 3))
    dense = mdp.dense_transitions()
    V = np.zeros(6)
    for _ in range(4):
        Q = R + 0.9 * dense @ V
        V_prev, V = V, Q.max(axis=1)
    Q_jax, residual = value_iteration(mdp, R, max_iters=5)
    np.testing.assert_allclose(Q_jax, R + 0.9 * dense @ V, atol=1e-5)
    np.testing.assert_allclose(residual, np.abs((R + 0.9 * dense @ V).max(1) - V).max(), atol=1e-5)
    del V_prev


def test_residual_below_tolerance_and_cap_respected():
    mdp, rng = _random_mdp(2, gamma=0.95)
    R = rng.normal(size=(4, 6, 3))
    _, residual = value_iteration(mdp, R, max_iters=5000, tol=1e-4)
    assert np.all(np.asarray(residual) <= 1e-4)
    _, capped = value_iteration(mdp, R, max_iters=3, tol=1e-9)
    assert np.all(np.asarray(capped) > 1e-4)


def test_soft_values_tend_to_hard_values():
    mdp, rng = _random_mdp(4)
    R = rng.normal(size=(6, 3))
    Q_hard, _ = value_iteration(mdp, R, max_iters=500)
    gaps = []
    for temperature in (1.0, 0.1, 0.01, 0.001):
        Q_soft, _ = value_iteration(mdp, R, max_iters=500, temperature=temperature)
        gaps.append(float(jnp.max(jnp.abs(Q_soft - Q_hard))))
    assert all(a >= b for a, b in zip(gaps, gaps[1:]))
    assert gaps[0] > 0.1 and gaps[-1] < 1e-3


@given(seed=st.integers(0, 1000), soft=st.booleans())
def test_batch_equals_loop(seed, soft):
    mdp, rng = _random_mdp(seed)
    R = rng.normal(size=(2, 3, 6, 3)).astype(np.float32)
    init = rng.normal(size=(3, 6)).astype(np.float32)
    kwargs = dict(max_iters=40, temperature=0.3 if soft else None)
    Q, residual = value_iteration(mdp, R, init_values=init, **kwargs)
    for i in range(2):
        for j in range(3):
            Q_ij, res_ij = value_iteration(mdp, R[i, j], init_values=init[j], **kwargs)
            np.testing.assert_allclose(Q[i, j], Q_ij, rtol=1e-6, atol=1e-6)
            np.testing.assert_allclose(residual[i, j], res_ij, rtol=1e-5, atol=1e-6)


def test_warm_start_from_solution_converges_at_once():
    mdp, rng = _random_mdp(5)
    R = rng.normal(size=(6, 3))
    Q, _ = value_iteration(mdp, R, max_iters=1000, tol=1e-6)
    Q_warm, residual = value_iteration(mdp, R, max_iters=1, init_values=Q.max(-1))
    np.testing.assert_allclose(Q_warm, Q, atol=1e-5)
    assert float(residual) < 1e-5


def test_soft_gradient_matches_finite_differences():
    mdp, rng = _random_mdp(6)
    R = jnp.asarray(rng.normal(size=(6, 3)), jnp.float32)
    weights = jnp.asarray(rng.normal(size=(6, 3)), jnp.float32)

    def objective(rewards):
        Q, _ = value_iteration(mdp, rewards, max_iters=200, temperature=0.5)
        return jnp.sum(Q * weights)

    grad = jax.grad(objective)(R)
    direction = jnp.asarray(rng.normal(size=(6, 3)), jnp.float32)
    h = 1e-2
    fd = (objective(R + h * direction) - objective(R - h * direction)) / (2 * h)
    np.testing.assert_allclose(jnp.sum(grad * direction), fd, rtol=2e-2)


def test_jit_and_no_jit_agree_and_no_recompile():
    mdp, rng = _random_mdp(7)
    solve = jax.jit(lambda m, r: value_iteration(m, r, max_iters=50, tol=1e-4))
    R1 = jnp.asarray(rng.normal(size=(5, 6, 3)), jnp.float32)
    Q_jit, _ = solve(mdp, R1)
    Q_eager, _ = value_iteration(mdp, R1, max_iters=50, tol=1e-4)
    np.testing.assert_allclose(Q_jit, Q_eager, atol=1e-6)
    before = solve._cache_size()
    mdp2, _ = _random_mdp(8)
    solve(mdp2, R1 + 1.0)
    assert solve._cache_size() == before


def test_value_iteration_no_recompile_on_new_values():
    mdp, rng = _random_mdp(9)
    from birl_jax import mdp as mdp_module

    value_iteration(mdp, rng.normal(size=(6, 3)), max_iters=10, tol=1e-3, temperature=0.5)
    before = mdp_module._value_iteration_flat._cache_size()
    value_iteration(mdp, rng.normal(size=(6, 3)), max_iters=10, tol=1e-2, temperature=0.7)
    assert mdp_module._value_iteration_flat._cache_size() == before


def test_masks_and_policies():
    Q = jnp.array([[1.0, 1.0 - 5e-5, 0.5], [0.0, 2.0, 1.0]])
    np.testing.assert_array_equal(optimal_action_mask(Q), [[True, True, False], [False, True, False]])
    np.testing.assert_allclose(greedy_policy(Q), [[0.5, 0.5, 0.0], [0.0, 1.0, 0.0]])
    pi = boltzmann_policy(Q, 2.0)
    np.testing.assert_allclose(pi.sum(-1), 1.0, rtol=1e-6)
    expected = np.exp(2.0 * np.asarray(Q[1])) / np.exp(2.0 * np.asarray(Q[1])).sum()
    np.testing.assert_allclose(pi[1], expected, rtol=1e-5)


@given(seed=st.integers(0, 1000))
def test_policy_evaluation_matches_linear_solve(seed):
    mdp, rng = _random_mdp(seed)
    R = rng.normal(size=(2, 6, 3))
    policy = rng.dirichlet(np.ones(3), size=(2, 6))
    V = policy_evaluation(mdp, R, policy)
    dense = mdp.dense_transitions()
    for i in range(2):
        P_pi = np.einsum("sa,sat->st", policy[i], dense)
        r_pi = (policy[i] * R[i]).sum(1)
        expected = np.linalg.solve(np.eye(6) - 0.9 * P_pi, r_pi)
        np.testing.assert_allclose(V[i], expected, atol=1e-4)


def test_optimal_policy_evaluates_to_optimal_values():
    mdp, rng = _random_mdp(11)
    R = rng.normal(size=(6, 3))
    Q, _ = value_iteration(mdp, R, max_iters=1000, tol=1e-6)
    V = policy_evaluation(mdp, R, greedy_policy(Q))
    np.testing.assert_allclose(V, Q.max(-1), atol=1e-4)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(next_state=np.zeros((2, 2)), next_prob=np.ones((2, 2)), gamma=0.9), "shape \\[S, A, K\\]"),
        (dict(next_state=np.zeros((2, 2, 1)), next_prob=np.ones((2, 2, 2)), gamma=0.9), "next_prob must have the shape"),
        (dict(next_state=np.full((2, 2, 1), 2), next_prob=np.ones((2, 2, 1)), gamma=0.9), "out of range \\[0, 2\\)"),
        (dict(next_state=np.full((2, 2, 1), -1), next_prob=np.ones((2, 2, 1)), gamma=0.9), "out of range"),
        (dict(next_state=np.zeros((2, 2, 1), int), next_prob=np.full((2, 2, 1), 0.5), gamma=0.9), "sum to 1"),
        (dict(next_state=np.zeros((2, 2, 1), int), next_prob=np.ones((2, 2, 1)), gamma=1.0), "gamma"),
        (dict(next_state=np.zeros((2, 2, 1), int), next_prob=np.ones((2, 2, 1)), gamma=-0.1), "gamma"),
        (dict(next_state=np.zeros((2, 2, 1), float), next_prob=np.ones((2, 2, 1)), gamma=0.5), "integers"),
        (dict(next_state=np.zeros((2, 2, 1), int), next_prob=-np.ones((2, 2, 1)), gamma=0.5), "non-negative"),
    ],
)
def test_mdp_validation_errors(kwargs, message):
    with pytest.raises(ValueError, match=message):
        FiniteMDP(**kwargs)


def test_value_iteration_validation_errors():
    mdp, _ = _random_mdp(0)
    with pytest.raises(ValueError, match="max_iters"):
        value_iteration(mdp, np.zeros((6, 3)), max_iters=0)
    with pytest.raises(ValueError, match="R must have shape"):
        value_iteration(mdp, np.zeros((6, 4)), max_iters=5)
    with pytest.raises(ValueError, match="temperature"):
        value_iteration(mdp, np.zeros((6, 3)), max_iters=5, temperature=0.0)
    with pytest.raises(ValueError, match="tol"):
        value_iteration(mdp, np.zeros((6, 3)), max_iters=5, tol=-1.0)
    with pytest.raises(ValueError, match="init_values"):
        value_iteration(mdp, np.zeros((6, 3)), max_iters=5, init_values=np.zeros(5))
    with pytest.raises(ValueError, match="policy_evaluation"):
        policy_evaluation(mdp, np.zeros((6, 3)), np.zeros((6, 2)))


def test_mdp_is_a_pytree_that_vmaps():
    mdp, rng = _random_mdp(12)
    leaves, treedef = jax.tree.flatten(mdp)
    assert len(leaves) == 3
    gammas = jnp.array([0.5, 0.9])
    R = jnp.asarray(rng.normal(size=(6, 3)), jnp.float32)

    def solve(gamma):
        m = jax.tree.unflatten(treedef, [leaves[0], leaves[1], gamma])
        return value_iteration(m, R, max_iters=300)[0]

    batched = jax.vmap(solve)(gammas)
    for i, g in enumerate([0.5, 0.9]):
        expected = numpy_value_iteration(mdp.dense_transitions(), R, g)
        np.testing.assert_allclose(batched[i], expected, atol=1e-4)


@settings(max_examples=15)
@given(seed=st.integers(0, 10_000), soft=st.booleans(), stay=st.booleans())
def test_shared_successor_rows_give_the_same_bits(default_compilation, seed, soft, stay):
    """Rows shared between (state, action) pairs are summed in the same order, and an action that keeps every
    state where it is reads the values themselves: bit-identical values (as a user's programs are compiled)."""
    rng = np.random.default_rng(seed)
    next_state, next_prob = random_mdp_arrays(rng, 7, 3, 3)
    next_state[:3, 1], next_prob[:3, 1] = next_state[4, 2], next_prob[4, 2]  # some shared rows
    next_prob[5, 0] = [1.0, 0.0, 0.0]  # a deterministic pair
    if stay:  # action 2 keeps every state where it is
        next_state[:, 2, 0], next_prob[:, 2] = np.arange(7), [1.0, 0.0, 0.0]
    plain, shared = FiniteMDP(next_state, next_prob, 0.9), FiniteMDP(next_state, next_prob, 0.9, share_rows=True)
    assert shared.row_state.shape[0] < 7 * 3 and plain.row_state is None
    assert shared.stay_actions == ((2,) if stay else ()) and plain.stay_actions == ()
    R = jnp.asarray(rng.normal(size=(4, 7, 3)), jnp.float32)
    temperature = 0.5 if soft else None
    np.testing.assert_array_equal(value_iteration(plain, R, max_iters=30, temperature=temperature)[0],
                                  value_iteration(shared, R, max_iters=30, temperature=temperature)[0])
    policy = greedy_policy(R)
    np.testing.assert_array_equal(policy_evaluation(plain, R, policy, max_iters=30),
                                  policy_evaluation(shared, R, policy, max_iters=30))


def test_object_task_shares_its_move_rows(object_task):
    """The 4096 (state, move) pairs of the 8 x 8 task lead to 256 distributions (cell moved to, object held);
    "stay" keeps every state where it is."""
    assert object_task.mdp.row_state.shape == (256, 4)
    assert object_task.mdp.stay_actions == (object_task.action_names.index("stay"),)
    expected = object_task.mdp.next_state[..., :, None]
    index = np.asarray(object_task.mdp.expectation_index)
    rows = np.asarray(object_task.mdp.row_state)
    for s, a in [(0, 0), (517, 3), (1023, 1), (77, 5), (300, 6)]:
        if index[s, a] < object_task.num_states:
            assert index[s, a] == int(expected[s, a, 0, 0])
        else:
            np.testing.assert_array_equal(rows[index[s, a] - object_task.num_states],
                                          np.asarray(object_task.mdp.next_state[s, a]))


def test_policy_evaluation_to_a_tolerance_and_warm_started():
    mdp, rng = _random_mdp(11, num_states=8)
    R = jnp.asarray(rng.normal(size=(8, 3)), jnp.float32)
    policy = jnp.asarray(rng.dirichlet(np.ones(3), size=8), jnp.float32)
    exact = policy_evaluation(mdp, R, policy, max_iters=2000)
    tol = 1e-5
    approx = policy_evaluation(mdp, R, policy, max_iters=2000, tol=tol)
    assert np.abs(np.asarray(approx - exact)).max() <= tol * 0.9 / (1 - 0.9) + 1e-6
    warm = policy_evaluation(mdp, R, policy, max_iters=1, tol=tol, init_values=exact)  # one sweep suffices
    np.testing.assert_allclose(warm, exact, atol=1e-5)
    with pytest.raises(ValueError, match="policy_evaluation: tol"):
        policy_evaluation(mdp, R, policy, tol=-1.0)
    with pytest.raises(ValueError, match="policy_evaluation: init_values"):
        policy_evaluation(mdp, R, policy, tol=tol, init_values=jnp.zeros(3))


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), axis=st.integers(-3, 2), dead=st.booleans())
def test_short_logsumexp_is_logsumexp(seed, axis, dead):
    """The unrolled log-sum-exp equals ``jax.nn.logsumexp`` to float32 rounding, ``-inf`` everywhere included."""
    rng = np.random.default_rng(seed)
    x = (rng.normal(size=(5, 8, 3)) * 40).astype(np.float32)
    if dead:
        x[1] = -np.inf
        x[:, 2] = -np.inf
    expected = np.asarray(jax.nn.logsumexp(jnp.asarray(x), axis=axis))
    got = np.asarray(short_logsumexp(jnp.asarray(x), axis))
    assert got.shape == expected.shape
    np.testing.assert_array_equal(np.isneginf(got), np.isneginf(expected))
    finite = np.isfinite(expected)
    np.testing.assert_allclose(got[finite], expected[finite], rtol=2e-6, atol=1e-6)


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 10_000), num_states=st.integers(2, 8), num_actions=st.integers(1, 4),
       gamma=st.floats(0.5, 0.97))
def test_a_float64_mdp_solves_in_float64(seed, num_states, num_actions, gamma):
    """A float64 MDP (built and solved under ``enable_x64``) keeps float64 throughout and reaches a tolerance
    float32 cannot, matching NumPy's float64 value iteration to ~1e-10 (the worlds' optimal sets need it)."""
    rng = np.random.default_rng(seed)
    next_state, next_prob = random_mdp_arrays(rng, num_states, num_actions, 2)
    R = rng.normal(size=(3, num_states, num_actions))
    with jax.enable_x64(True):
        mdp = FiniteMDP(next_state, next_prob, gamma, dtype=jnp.float64)
        Q, residual = value_iteration(mdp, R, max_iters=100_000, tol=1e-12)
        assert Q.dtype == jnp.float64 and mdp.gamma.dtype == jnp.float64
        Q, residual, dense = np.asarray(Q), np.asarray(residual), mdp.dense_transitions()
    expected = np.stack([numpy_value_iteration(dense, r, gamma, None) for r in R])
    np.testing.assert_allclose(Q, expected, atol=1e-9 / (1 - gamma))
    assert residual.max() <= 1e-12
