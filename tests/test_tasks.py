"""The tasks' dynamics, rewards and hypothesis spaces, checked by hand."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy import stats

from birl_jax.mdp import optimal_action_mask, value_iteration
from birl_jax.tasks import GoalHypothesis, ObjectHypothesis, chain, grid, make_task, object_collecting

UP, DOWN, LEFT, RIGHT, STAY, COLLECT, RELEASE = range(7)


def successors(task, state, action):
    """{next_state: probability} of one (state, action), zero-probability slots dropped."""
    out = {}
    for s, p in zip(np.asarray(task.mdp.next_state[state, action]), np.asarray(task.mdp.next_prob[state, action])):
        if p > 0:
            out[int(s)] = out.get(int(s), 0.0) + float(p)
    return out


def test_object_numbering(object_task):
    t = object_task
    assert t.num_states == 1024 and t.num_actions == 7
    assert t.state_index(cell=10, visible=2, held=3) == (10 * 4 + 2) * 4 + 3
    assert t.decode_state((10 * 4 + 2) * 4 + 3) == {"cell": 10, "row": 1, "col": 2, "visible": 2, "held": 3}


def test_object_moves_and_walls(object_task):
    t = object_task
    s = t.state_index(cell=9, visible=1, held=2)  # row 1, col 1
    expected_cells = {UP: 1, DOWN: 17, LEFT: 8, RIGHT: 10}
    for action, cell in expected_cells.items():
        succ = successors(t, s, action)
        assert succ == pytest.approx({t.state_index(cell, v, 2): p for v, p in enumerate([0.7, 0.1, 0.1, 0.1])})
    corner = t.state_index(cell=0, visible=0, held=0)
    assert successors(t, corner, UP) == pytest.approx({t.state_index(0, v, 0): p for v, p in enumerate([0.7, 0.1, 0.1, 0.1])})
    assert set(successors(t, corner, LEFT)) == {t.state_index(0, v, 0) for v in range(4)}
    far = t.state_index(cell=63, visible=0, held=1)
    assert {t.decode_state(s)["cell"] for s in successors(t, far, DOWN)} == {63}
    assert {t.decode_state(s)["cell"] for s in successors(t, far, RIGHT)} == {63}
    assert successors(t, s, STAY) == {s: 1.0}


def test_object_collect_and_release_rules(object_task):
    t = object_task
    visible_free = t.state_index(cell=5, visible=2, held=0)
    assert successors(t, visible_free, COLLECT) == {t.state_index(5, 0, 2): 1.0}
    holding = t.state_index(cell=5, visible=2, held=1)
    assert successors(t, holding, COLLECT) == {holding: 1.0}
    nothing = t.state_index(cell=5, visible=0, held=0)
    assert successors(t, nothing, COLLECT) == {nothing: 1.0}
    assert successors(t, holding, RELEASE) == {t.state_index(5, 2, 0): 1.0}
    assert successors(t, visible_free, RELEASE) == {visible_free: 1.0}


def test_object_redraw_probabilities_sum_to_one():
    t = object_collecting(size=4, n_classes=2, p_obj=(0.2, 0.05))
    probs = np.asarray(t.mdp.next_prob)
    np.testing.assert_allclose(probs.sum(-1), 1.0, atol=1e-6)
    s = t.state_index(cell=5, visible=0, held=0)
    assert successors(t, s, RIGHT) == pytest.approx({t.state_index(6, 0, 0): 0.75, t.state_index(6, 1, 0): 0.2, t.state_index(6, 2, 0): 0.05})


def test_object_rewards_only_where_model_puts_them(object_task):
    t = object_task
    h = t.hypothesis(collect=(True, False, True), dest=(5, 17, 63))
    R = np.asarray(t.reward(h))
    nonzero = {(int(s), int(a)): float(R[s, a]) for s, a in zip(*np.nonzero(R))}
    expected = {}
    for visible in range(4):
        expected[(t.state_index(5, visible, 1), RELEASE)] = 1.0
        expected[(t.state_index(63, visible, 3), RELEASE)] = 1.0
    for cell in range(64):
        expected[(t.state_index(cell, 2, 0), COLLECT)] = -1.0
    assert nonzero == expected


def test_object_reward_is_batched(object_task):
    hyps = object_task.sample_hypotheses(jax.random.key(0), 6)
    R = object_task.reward(jax.tree.map(lambda x: x.reshape((2, 3) + x.shape[1:]), hyps))
    assert R.shape == (2, 3, 1024, 7)
    single = object_task.reward(jax.tree.map(lambda x: x[4], hyps))
    np.testing.assert_array_equal(R[1, 1], single)


def test_object_optimal_behaviour_by_hand(object_task):
    t = object_task
    h = t.hypothesis(collect=(True, False, True), dest=(5, 17, 63))
    Q, _ = value_iteration(t.mdp, t.reward(h), max_iters=1000, tol=1e-5)
    mask = np.asarray(optimal_action_mask(Q))
    assert mask[t.state_index(5, 0, 1)].tolist() == [False] * 6 + [True]  # deliver class 1 here
    assert mask[t.state_index(20, 1, 0), COLLECT]  # a class-1 object to pick up
    assert not mask[t.state_index(20, 2, 0), COLLECT]  # class 2 is not wanted
    holding_3 = mask[t.state_index(62, 0, 3)]  # cell 63 is to the right
    assert holding_3[RIGHT] and holding_3.sum() == 1


def test_chain_optimal_actions_by_hand():
    t = chain(5)
    Q, _ = value_iteration(t.mdp, t.reward(t.hypothesis(goal=3)), max_iters=500, tol=1e-5)
    mask = np.asarray(optimal_action_mask(Q))
    left, right, stay = 0, 1, 2
    assert mask.tolist() == [
        [False, True, False], [False, True, False], [False, True, False],
        [False, False, True], [True, False, False],
    ]
    Q0, _ = value_iteration(t.mdp, t.reward(t.hypothesis(goal=0)), max_iters=500, tol=1e-5)
    mask0 = np.asarray(optimal_action_mask(Q0))
    assert mask0[0, left] and mask0[0, stay] and not mask0[0, right]  # the wall ties left with stay
    assert mask0[4].tolist() == [True, False, False]
    # V(goal) = 1 / (1 - gamma) when staying forever
    np.testing.assert_allclose(Q[3, stay], 10.0, rtol=1e-4)
    np.testing.assert_allclose(Q[2, right], 0.9 * 10.0, rtol=1e-4)


def test_grid_optimal_actions_by_hand():
    t = grid(5)
    Q, _ = value_iteration(t.mdp, t.reward(t.hypothesis(goal=12)), max_iters=500, tol=1e-5)
    mask = np.asarray(optimal_action_mask(Q))
    up, down, left, right, stay = range(5)
    assert mask[12].tolist() == [False, False, False, False, True]
    assert mask[0].tolist() == [False, True, False, True, False]  # diagonal: two shortest paths
    assert mask[2].tolist() == [False, True, False, False, False]
    assert mask[14].tolist() == [False, False, True, False, False]
    assert t.decode_state(13) == {"cell": 13, "row": 2, "col": 3}


@pytest.mark.parametrize("task", [chain(5), grid(4), object_collecting(size=3, n_classes=2)], ids=repr)
def test_sampling_mutation_and_labels(task):
    hyps = task.sample_hypotheses(jax.random.key(1), 64)
    assert jax.tree.leaves(hyps)[0].shape[0] == 64
    moved = task.mutate(jax.random.key(2), hyps)
    assert jax.tree.structure(moved) == jax.tree.structure(hyps)
    for leaf, new in zip(jax.tree.leaves(hyps), jax.tree.leaves(moved)):
        assert leaf.shape == new.shape and leaf.dtype == new.dtype
    for i in range(5):
        one = jax.tree.map(lambda x: x[i], moved)
        again = task.parse_label(task.label(one))
        assert task.label(again) == task.label(one)
    np.testing.assert_array_equal(task.reward(moved).shape, (64, task.num_states, task.num_actions))


def test_object_mutation_changes_exactly_one_component(object_task):
    hyps = object_task.sample_hypotheses(jax.random.key(4), 2000)
    moved = object_task.mutate(jax.random.key(5), hyps)
    changed_collect = np.asarray(hyps.collect != moved.collect).sum(-1)
    changed_dest = np.asarray(hyps.dest != moved.dest).sum(-1)
    assert np.all(changed_collect + changed_dest <= 1)
    assert 0.45 < np.mean(changed_collect) < 0.55  # a flip half the time
    row_step = np.abs(np.asarray(moved.dest // 8 - hyps.dest // 8))
    col_step = np.abs(np.asarray(moved.dest % 8 - hyps.dest % 8))
    local = (row_step + col_step == 1).sum()
    assert local > 0.15 * 2000  # about a quarter of moves go to a neighbour


def exact_object_mutation(collect, dest, size):
    """{(collect flags, delivery cells): probability} of one object-task mutation, enumerated in NumPy: a class
    uniformly; half the time its flag flipped, else its cell moved to a neighbour (walls stay) or redrawn."""
    out, classes = {}, len(collect)

    def add(c, d, p):
        out[tuple(c), tuple(d)] = out.get((tuple(c), tuple(d)), 0.0) + p

    for k in range(classes):
        flipped = list(collect)
        flipped[k] = not flipped[k]
        add(flipped, dest, 0.5 / classes)
        row, col = divmod(dest[k], size)
        for d_row, d_col in ((-1, 0), (1, 0), (0, -1), (0, 1)):
            moved = list(dest)
            moved[k] = min(max(row + d_row, 0), size - 1) * size + min(max(col + d_col, 0), size - 1)
            add(collect, moved, 0.5 / classes * 0.5 / 4)
        for cell in range(size * size):
            moved = list(dest)
            moved[k] = cell
            add(collect, moved, 0.5 / classes * 0.5 / size**2)
    return out


def test_object_mutation_draws_the_enumerated_distribution_and_is_symmetric():
    """40 000 mutations of one hypothesis (a class in a corner) against the exact distribution (a chi-square
    test at 1e-4), and that distribution equal to the reverse moves' (a symmetric proposal)."""
    task, n = object_collecting(size=3, n_classes=2), 40_000
    start = ([True, False], [0, 4])
    hyps = ObjectHypothesis(jnp.tile(jnp.asarray(start[0]), (n, 1)),
                            jnp.tile(jnp.asarray(start[1], jnp.int32), (n, 1)))
    moved = task.mutate(jax.random.key(7), hyps)
    drawn = [(tuple(c), tuple(d))
             for c, d in zip(np.asarray(moved.collect).tolist(), np.asarray(moved.dest).tolist())]
    exact = exact_object_mutation(*start, size=3)
    assert set(drawn) <= set(exact)
    keys = sorted(exact)
    counts = np.asarray([drawn.count(k) for k in keys])
    expected = n * np.asarray([exact[k] for k in keys])
    assert stats.chisquare(counts, expected).pvalue > 1e-4
    for (collect, dest), p in exact.items():
        assert exact_object_mutation(list(collect), list(dest), 3)[tuple(start[0]), tuple(start[1])] == \
            pytest.approx(p)


@given(seed=st.integers(0, 10_000))
def test_goal_mutation_is_symmetric(seed):
    task = grid(3)
    n = 4000
    start = GoalHypothesis(jnp.full((n,), seed % 9, jnp.int32))
    moved = np.asarray(task.mutate(jax.random.key(seed), start).goal)
    forward = np.bincount(moved, minlength=9) / n
    target = int(np.argmax(forward * (np.arange(9) != seed % 9)))
    back = np.asarray(task.mutate(jax.random.key(seed + 1), GoalHypothesis(jnp.full((n,), target, jnp.int32))).goal)
    assert abs(np.mean(back == seed % 9) - forward[target]) < 0.04


def test_all_hypotheses():
    assert np.asarray(chain(4).all_hypotheses().goal).tolist() == [0, 1, 2, 3]
    assert grid(3).all_hypotheses().goal.shape == (9,)
    with pytest.raises(ValueError, match="too many to list"):
        object_collecting().all_hypotheses()
    small = object_collecting(size=2, n_classes=2)
    every = small.all_hypotheses()
    labels = {small.label(jax.tree.map(lambda x, i=i: x[i], every)) for i in range(small.num_hypotheses)}
    assert len(labels) == small.num_hypotheses == 4 * 16
    assert "collect=1,0 dest=3,2" in labels
    assert object_collecting().num_hypotheses == 8 * 64**3


def test_labels(object_task):
    h = object_task.hypothesis(collect=(True, False, True), dest=(5, 17, 63))
    assert object_task.label(h) == "collect=1,0,1 dest=5,17,63"
    assert chain(5).label(chain(5).hypothesis(goal=3)) == "3"


@pytest.mark.parametrize(
    "call, message",
    [
        (lambda: chain(1), "chain: n must be an integer >= 2"),
        (lambda: grid(0), "grid: size"),
        (lambda: object_collecting(p_obj=0.5), "p_obj"),
        (lambda: object_collecting(n_classes=0), "n_classes"),
        (lambda: object_collecting(gamma=1.0), "gamma"),
        (lambda: make_task({"name": "maze"}), "unknown task name 'maze'; allowed: chain, grid, object_collecting"),
        (lambda: make_task({"name": "chain", "size": 3}), "unknown parameter"),
        (lambda: chain(5).hypothesis(goal=7), "out of range"),
        (lambda: chain(5).parse_label("x"), "goal state index"),
        (lambda: object_collecting().parse_label("collect=1"), "collect=1,0,1 dest=5,17,63"),
        (lambda: object_collecting().hypothesis(collect=(1, 0), dest=(1, 2)), "3 entries"),
        (lambda: object_collecting().hypothesis(collect=(1, 0, 1), dest=(1, 2, 64)), "dest cells"),
    ],
)
def test_task_validation_errors(call, message):
    with pytest.raises(ValueError, match=message.replace("(", "\\(").replace(")", "\\)")):
        call()


def test_make_task_from_log_header():
    t = make_task({"name": "object_collecting", "size": 4, "n_classes": 2, "p_obj": 0.1})
    assert t.num_states == 16 * 9
    assert make_task(t.spec).spec == t.spec
    assert make_task("chain").spec == {"name": "chain", "n": 5}


def test_one_parser_for_every_task_and_world():
    from birl_jax.signals.worlds import World, WorldError
    from birl_jax.tasks import parse_task

    assert parse_task("chain", n=4).mdp.num_states == 4
    assert parse_task("object_collecting", size=3, n_classes=2).spec["size"] == 3
    world = parse_task("gridworld:3")
    assert isinstance(world, World) and world.num_states == 9 and world.spec == "gridworld:3"
    assert parse_task("pick_and_place").num_states == 624
    with pytest.raises(ValueError, match="a world takes no size"):
        parse_task("gridworld:3", size=4)
    with pytest.raises(WorldError, match="gridworld:N needs an integer N >= 2"):
        parse_task("gridworld:x")
    with pytest.raises(ValueError, match="unknown task name 'nonesuch'; allowed: chain, grid, object_collecting"):
        parse_task("nonesuch")


def test_the_thesis_gridworld_is_the_grid_relabelled():
    """``gridworld:N`` is ``grid(N)`` with states in column order and actions N, S, E, W, no-op."""
    from birl_jax.signals.worlds import gridworld

    n = 4
    grid_next = np.asarray(grid(n).mdp.next_state)[:, :, 0]
    world = gridworld(n)
    for state in range(n * n):
        row, col = state % n, state // n
        for action, grid_action in enumerate((0, 1, 3, 2, 4)):  # N=up, S=down, E=right, W=left, no-op=stay
            cell = grid_next[row * n + col, grid_action]
            assert world.next_state[state, action] == (cell // n) + n * (cell % n)
