"""The moves: Metropolis-Hastings sweeps, the proposals, reward moves into free slots, the reuse of solved proposals."""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from support import CONFIG, TASK

from birl_jax.feedback import NUM_PROFILES, action_model
from birl_jax.learner import LearnerConfig, make_learner, moves, scoring
from birl_jax.learner.config import resolve
from birl_jax.tasks import chain


def test_metropolis_sweeps_keep_their_target():
    """Started at the target, MH sweeps stay there (many chains at once; TV of the histogram)."""
    target = np.asarray([0.5, 0.3, 0.15, 0.05])
    log_target = jnp.log(jnp.asarray(target, jnp.float32))
    start = jax.random.categorical(jax.random.key(0), log_target, shape=(40_000,))[:, None].astype(jnp.int32)

    def score(tables):
        return log_target[tables[:, 0]]

    values, log_lik, rate = moves.metropolis_sweeps(
        jax.random.key(1), start, score(start), lambda k, v: moves.propose_tables(k, v, 4), score, 3)
    histogram = np.bincount(np.asarray(values[:, 0]), minlength=4) / values.shape[0]
    assert 0.5 * np.abs(histogram - target).sum() < 0.01
    np.testing.assert_array_equal(log_lik, score(values))
    assert 0 < float(rate) < 1
    same, _, zero = moves.metropolis_sweeps(jax.random.key(1), start, score(start), None, score, 0)
    assert float(zero) == 0.0 and same is start


@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 1000))
def test_sweeps_drawn_at_once_give_the_numbers_drawn_sweep_by_sweep(seed):
    """With ``draw``, every sweep's proposal and acceptance numbers are drawn before the loop: the same
    chains, bit for bit, as the sweeps that draw them one by one (the keyed path, ``draw=None``). One shape
    (3 sweeps of 64 tables of 3 words), so that the examples share their compiled programs."""
    num_sweeps, width = 3, 3
    key, start_key = jax.random.split(jax.random.key(seed))
    start = jax.random.randint(start_key, (64, width), 0, 5)
    weights = jnp.arange(1, width + 1, dtype=jnp.float32)

    def score(tables):
        return -0.3 * jnp.sum(tables * weights, axis=1)

    keyed = moves.metropolis_sweeps(key, start, score(start), lambda k, v: moves.propose_tables(k, v, 5), score,
                                    num_sweeps)
    drawn = moves.metropolis_sweeps(key, start, score(start), moves.redraw_word, score, num_sweeps,
                                    draw=lambda k: moves.draw_table_proposal(k, start.shape, 5))
    for a, b in zip(keyed, drawn, strict=True):
        np.testing.assert_array_equal(a, b)


def test_metropolis_accept_rejects_nan_and_takes_better():
    new = jnp.asarray([jnp.nan, 0.0, -jnp.inf, 5.0])
    accept = moves.metropolis_accept(jax.random.key(0), new, jnp.zeros(4))
    np.testing.assert_array_equal(accept, [False, True, False, True])


@settings(max_examples=10)
@given(seed=st.integers(0, 1000), concentration=st.floats(1.0, 100.0))
def test_mixture_proposal_ratio_is_the_dirichlet_density_ratio(seed, concentration):
    rng = np.random.default_rng(seed)
    mixtures = jnp.asarray(rng.dirichlet(np.ones(NUM_PROFILES), size=3), jnp.float32)
    proposal, log_ratio = moves.propose_mixtures(jax.random.key(seed), mixtures, concentration)

    def log_pdf(x, alpha):
        return math.lgamma(alpha.sum()) - sum(math.lgamma(a) for a in alpha) + float(np.sum((alpha - 1) * np.log(x)))

    np.testing.assert_allclose(np.asarray(proposal).sum(-1), 1.0, rtol=1e-5)
    for m, p, r in zip(np.asarray(mixtures, np.float64), np.asarray(proposal, np.float64), np.asarray(log_ratio)):
        expected = log_pdf(m, concentration * p + 0.05) - log_pdf(p, concentration * m + 0.05)
        assert r == pytest.approx(expected, rel=2e-3, abs=2e-2)


def test_table_proposal_changes_at_most_one_word():
    tables = jnp.asarray(np.random.default_rng(0).integers(0, 6, (500, 4)), jnp.int32)
    proposal, log_ratio = moves.propose_tables(jax.random.key(0), tables, 6)
    assert log_ratio == 0.0
    changed = np.asarray(proposal != tables).sum(1)
    assert changed.max() == 1 and 0.7 < np.mean(changed == 1) < 0.9  # the redrawn meaning is new 5 times in 6


@pytest.mark.parametrize("always", [True, False])
def test_reward_moves_write_only_free_slots(always):
    """New proposals go into free slots only; a proposal some slot holds is scored by that slot's cache, so
    under a score that rejects every new proposal a particle can only move to a slot that held its hypothesis."""
    spec = resolve(TASK, CONFIG)
    learner = make_learner(TASK, CONFIG)
    state = learner.init(jax.random.key(0))
    history = state.history.append(2, 1, 0)
    rewards, newest = moves.record_features(spec, state.rewards, history)
    np.testing.assert_array_equal(newest.p_correct[0], rewards.features.p_correct[0])
    referenced = set(np.asarray(rewards.slot).tolist())
    score = (lambda f: jnp.full(f.p_correct.shape[-1], 1e9)) if always else (lambda f: jnp.full(f.p_correct.shape[-1],
                                                                                                     -jnp.inf))
    moved, rate, solved = moves.move_rewards(jax.random.key(1), spec, rewards, history, score)
    assert int(solved) > 0
    written = {s for s in range(spec.num_slots) if not np.array_equal(moved.q_values[s], rewards.q_values[s])}
    assert written and not written & referenced  # a slot some particle referred to is never overwritten
    if always:
        assert float(rate) == 1.0 and set(np.asarray(moved.slot).tolist()) != referenced
    else:
        assert float(rate) < 1.0 and not written & set(np.asarray(moved.slot).tolist())
    for slot in set(np.asarray(moved.slot).tolist()):  # every referenced slot holds its hypothesis, solved,
        hypothesis = jax.tree.map(lambda x, slot=slot: x[slot : slot + 1], moved.hypotheses)  # and its features
        np.testing.assert_allclose(moved.q_values[slot], moves.solve(spec, hypothesis)[0], rtol=1e-6)
        assert float(moved.features.p_correct[0, slot]) == float(action_model(moved.q_values[slot, 2], 1)[1])
        np.testing.assert_array_equal(moved.features.named[0, :, slot], action_model(moved.q_values[slot, 2], 1)[0])


def test_only_the_adaptive_count_of_movers_moves():
    """With ``num_movers = k`` only the first k proposals can be accepted or written; the rate is over k."""
    spec = resolve(TASK, dataclasses.replace(CONFIG, n_reward=6, reward_moves=6))
    state = make_learner(TASK, spec.config).init(jax.random.key(0))
    history = state.history.append(2, 1, 0)
    rewards, _ = moves.record_features(spec, state.rewards, history)
    always = lambda f: jnp.full(f.p_correct.shape[-1], 1e9)  # noqa: E731
    full, full_rate, full_solved = moves.move_rewards(jax.random.key(1), spec, rewards, history, always)
    two, rate, solved = moves.move_rewards(jax.random.key(1), spec, rewards, history, always, num_movers=2)
    assert float(full_rate) == float(rate) == 1.0 and int(solved) <= min(2, int(full_solved))
    movers = np.asarray(moves.draw_movers(jax.random.split(jax.random.key(1), 3)[0], 6, 6))
    np.testing.assert_array_equal(two.slot[movers[:2]], full.slot[movers[:2]])  # the same first two moves
    np.testing.assert_array_equal(two.slot[movers[2:]], rewards.slot[movers[2:]])  # the others stay


def test_adaptive_movers_follow_what_the_step_told_the_particles():
    """A quarter of ``reward_moves`` where the increments are equal and the utterance was likely (e^-1 > 1/4),
    all of them where it was surprising (e^-3) or once the step keeps 99 % of the particle system or less,
    proportionally between; all of them in the first ``rejuvenation_warmup`` steps."""
    spec = resolve(TASK, dataclasses.replace(CONFIG, n_reward=6, reward_moves=4, rejuvenation_warmup=5))
    from birl_jax.particles import conditional_ess

    count = jax.jit(lambda increment, step: moves.adaptive_movers(spec, jnp.zeros(6), increment, step))
    cases = [([0.0] * 6, 1), ([0.0, 0, 0, 0, 0, -1e-3], 1), ([0.0, 0, 0, 0, 0, -0.5], 4),
             ([0.0, -9, -9, -9, -9, -9], 4), ([-3.0] * 6, 4), ([-1.0] * 6, 1)]
    for increment, expected in cases:
        increment = jnp.asarray(increment)
        lost = 1 - float(conditional_ess(jnp.zeros(6), increment))
        surprised = np.log(np.mean(np.exp(np.asarray(increment, np.float64)))) < math.log(moves.ADAPTIVE_SURPRISE)
        rule = 4 if surprised else min(4, max(1, math.ceil(4 * lost / moves.ADAPTIVE_FULL_AT)))
        assert int(count(increment, 6)) == expected == rule, increment
        assert int(count(increment, 1)) == int(count(increment, 5)) == 4, increment  # the warm-up: every move


def test_query_cache_follows_the_slots_a_move_writes():
    """The cached criterion inputs always equal those computed afresh from each slot's Q."""
    from birl_jax.acquisition import query_cache

    learner = make_learner(TASK, dataclasses.replace(CONFIG, coupling="mean", table_moves=1))
    step = jax.jit(learner.step)
    state = learner.init(jax.random.key(3))
    accepted = 0.0
    for t, (x, a, g) in enumerate([(0, 1, 3), (2, 2, 5), (4, 0, 0), (1, 1, 1), (3, 0, 2)]):
        state, info = step(jax.random.key(t), state, x, a, g)
        accepted += float(info.accept_reward)
    assert accepted > 0  # some moves were accepted: slots were written
    fresh = query_cache(state.rewards.q_values, TASK.query_states, CONFIG.tie_tol)
    np.testing.assert_array_equal(state.rewards.queries.policies, fresh.policies)
    np.testing.assert_array_equal(state.rewards.queries.entropies, fresh.entropies)


def test_free_slots_are_unreferenced_distinct_and_turn_round():
    slot = jnp.asarray([0, 0, 3, 5, 5, 7], jnp.int32)  # slots 1, 2, 4, 6, 8, 9 are free
    np.testing.assert_array_equal(moves.free_slots(slot, 10, 3, offset=0), [1, 2, 4])
    np.testing.assert_array_equal(moves.free_slots(slot, 10, 3, offset=5), [6, 8, 9])
    np.testing.assert_array_equal(moves.free_slots(slot, 10, 4, offset=27), [8, 9, 1, 2])


def test_solve_misses_gives_each_new_proposal_its_own_solve_and_score():
    """Proposals held by a slot are not solved, repeated proposals share one solve, and each distinct miss is
    solved, featurised, scored and written into its slot: the same as solving every proposal afresh."""
    spec = resolve(TASK, dataclasses.replace(CONFIG, n_reward=6, reward_moves=6))
    state = make_learner(TASK, spec.config).init(jax.random.key(0))
    slots = type(state.rewards.hypotheses)(jnp.asarray([0, 1, 2] * 4, jnp.int32))  # goals 3 and 4 held by no slot
    rewards = state.rewards._replace(hypotheses=slots, q_values=moves.solve(spec, slots))
    history = state.history.append(2, 1, 0).append(4, 0, 3)
    goals = [2, 3, 2, 3, 0, 4, 4]
    proposals = type(slots)(jnp.asarray(goals, jnp.int32))
    proposed = moves.classify(proposals, slots, active=jnp.arange(7) < 6)  # the last one inactive
    np.testing.assert_array_equal(proposed.held, [True, False, True, False, True, False, False])
    np.testing.assert_array_equal(proposed.first, [0, 1, 0, 1, 4, 5, 5])
    np.testing.assert_array_equal(proposed.new, [False, True, False, False, False, True, False])
    np.testing.assert_array_equal(np.asarray(slots.goal)[np.asarray(proposed.slot_of)[[0, 4]]], [2, 0])

    def score(features):  # any function of the features, slot by slot
        return jnp.sum(features.p_correct * jnp.arange(1, 1 + features.p_correct.shape[0])[:, None], axis=0)

    written = jnp.asarray([9, 10, 12, 12, 12, 12, 12])  # by rank: goal 3 into slot 9, goal 4 into 10; 12 = none
    moved, scores = moves.solve_misses(spec, proposals, proposed, rewards, history, score, None, written)
    fresh_q = moves.solve(spec, type(slots)(jnp.asarray([3, 4], jnp.int32)))
    np.testing.assert_allclose(moved.q_values[jnp.asarray([9, 10])], fresh_q, rtol=1e-6, atol=1e-6)
    np.testing.assert_array_equal(np.asarray(moved.hypotheses.goal)[[9, 10]], [3, 4])
    fresh = scoring.filled_history_features(fresh_q, history, CONFIG.eta, CONFIG.tie_tol, 2)
    np.testing.assert_allclose(scores[:2], score(fresh), rtol=1e-6)
    np.testing.assert_allclose(moved.log_lik[jnp.asarray([9, 10])], score(fresh), rtol=1e-6)
    np.testing.assert_allclose(moved.features.p_correct[:2][:, jnp.asarray([9, 10])], fresh.p_correct[:2], rtol=1e-6)
    untouched = np.setdiff1d(np.arange(spec.num_slots), [9, 10])
    np.testing.assert_array_equal(moved.q_values[untouched], rewards.q_values[untouched])


def test_a_run_solves_only_proposals_no_slot_holds():
    """StepInfo.solved_reward counts the solves: on a chain of 6 goals at most 6 distinct hypotheses a step, and
    far fewer than the 10 proposals a step once the slots hold (nearly) every goal."""
    task = chain(6)
    config = LearnerConfig(n_reward=40, reward_moves=10, n_unknown=1, max_steps=60)
    learner = make_learner(task, config)
    step = jax.jit(learner.step)
    state = learner.init(jax.random.key(0))
    solved = []
    for t in range(60):  # the robot goes right, a profile-3 teacher names "right" (goal 5)
        state, info = step(jax.random.key(t), state, t % 5, 1, 1)
        solved.append(int(info.solved_reward))
    assert all(0 <= s <= 6 for s in solved)
    assert sum(solved) < 60 * 10 / 4


def test_same_hypotheses_compares_every_leaf_exactly():
    from birl_jax.tasks import ObjectHypothesis

    a = ObjectHypothesis(jnp.asarray([[True, False], [True, False], [False, False]]), jnp.asarray([[3, 1], [3, 2], [3, 1]]))
    b = ObjectHypothesis(jnp.asarray([[True, False], [False, False]]), jnp.asarray([[3, 1], [3, 1]]))
    np.testing.assert_array_equal(moves.same_hypotheses(a, b), [[True, False], [False, False], [False, True]])
