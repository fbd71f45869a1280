"""The exact posterior: by hand, invariances, concentration, and against the JAX likelihood."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from birl_jax.exact import exact_posterior
from birl_jax.language import all_meaning_tables, default_vocabulary
from birl_jax.likelihood import joint_log_likelihood
from birl_jax.mdp import value_iteration
from birl_jax.session import simulate_session
from birl_jax.tasks import chain, grid, object_collecting
from birl_jax.teacher import pure_mixture


def test_three_state_chain_by_hand():
    """One step: at state 0 the robot goes right and hears "ok".

    Goals 1 and 2 make "right" correct at state 0, goal 0 makes it wrong.
    U = 7 (left right stay ok error "" ba); "ok" is heard with probability
    (1 - e) / c + e / U when CORRECT is meant (c = 2 if ba also means CORRECT,
    else 1) and e / U otherwise. Profiles 6, 7, 8 mean CORRECT after a correct
    action; no profile does after a wrong one.
    """
    task = chain(3)
    vocab, _ = default_vocabulary(task.action_names, 1)
    e, U = 0.1, 7
    weights = {}
    for goal in range(3):
        for profile in range(1, 9):
            for meaning in range(6):  # ba's meaning
                says_correct = goal in (1, 2) and profile in (6, 7, 8)
                count = 2 if meaning == 3 else 1
                weights[goal, profile, meaning] = (1 - e) / count + e / U if says_correct else e / U
    total = sum(weights.values())
    post = exact_posterior(task, vocab, [0], [1], [vocab.index("ok")], e)
    for goal in range(3):
        hand = sum(w for (g, _, _), w in weights.items() if g == goal) / total
        np.testing.assert_allclose(post.task_marginal[goal], hand, rtol=1e-10)
    for profile in range(1, 9):
        hand = sum(w for (_, k, _), w in weights.items() if k == profile) / total
        np.testing.assert_allclose(post.profile_marginal[profile - 1], hand, rtol=1e-10)
    for meaning in range(6):
        hand = sum(w for (_, _, m), w in weights.items() if m == meaning) / total
        np.testing.assert_allclose(post.meaning_marginals[0, meaning], hand, rtol=1e-10)
    np.testing.assert_allclose(post.log_evidence, math.log(total / len(weights)), rtol=1e-10)
    assert post.hypothesis_labels == ("0", "1", "2")


def _simulated(task, profile, n_unknown, steps, seed, epsilon=0.1):
    vocab, table = default_vocabulary(task.action_names, n_unknown)
    return simulate_session(task, vocab, table, pure_mixture(profile), steps=steps,
                            rng_key=jax.random.key(seed), epsilon=epsilon)


def _posterior(session, steps=None, eta=None):
    sl = slice(None) if steps is None else steps
    return exact_posterior(session.task, session.vocabulary, session.states[sl], session.actions[sl],
                           session.utterances[sl], session.epsilon, eta)


def test_invariant_to_the_order_of_observations():
    session = _simulated(chain(5), 3, 2, 30, seed=1)
    post = _posterior(session)
    order = np.random.default_rng(0).permutation(30)
    shuffled = exact_posterior(session.task, session.vocabulary, session.states[order],
                               session.actions[order], session.utterances[order], 0.1)
    np.testing.assert_allclose(shuffled.log_posterior, post.log_posterior, atol=1e-9)
    np.testing.assert_allclose(shuffled.log_evidence, post.log_evidence, rtol=1e-12)


@pytest.mark.parametrize("profile", [1, 3, 5, 8])
def test_concentrates_on_the_truth(profile):
    session = _simulated(grid(3), profile, 1, 200, seed=profile)
    truth = session.truth
    short, long = _posterior(session, slice(0, 10)), _posterior(session)
    goal = int(truth["hypothesis"])
    assert long.task_marginal[goal] > 0.95
    assert long.profile_marginal[profile - 1] > 0.95
    assert long.task_marginal[goal] >= short.task_marginal[goal] - 1e-9
    assert long.profile_marginal[profile - 1] >= short.profile_marginal[profile - 1] - 1e-9


def test_unknown_word_meaning_is_learned_when_expressed():
    # profile 3 on a chain with goal 4: the teacher says "right" or WRONG; word 0 means "left",
    # word 1 means "right", which this teacher uses.
    task = chain(5)
    vocab, table = default_vocabulary(task.action_names, 2)
    session = simulate_session(task, vocab, table, pure_mixture(3), steps=300, rng_key=jax.random.key(7),
                               epsilon=0.1, hypothesis=task.hypothesis(goal=4))
    post = _posterior(session)
    assert post.meaning_marginals[1, vocab.meaning_index("right")] > 0.9


@pytest.mark.parametrize("eta", [None, 2.0])
def test_agrees_with_the_jax_likelihood(eta):
    session = _simulated(chain(4), 2, 2, 25, seed=3)
    post = _posterior(session, eta=eta)
    task, vocab = session.task, session.vocabulary
    Q, _ = value_iteration(task.mdp, task.reward(task.all_hypotheses()), max_iters=2000, tol=1e-5)
    tables = jnp.asarray(all_meaning_tables(2, vocab.num_meanings))
    log_joint = np.zeros((4, 8, tables.shape[0]))
    for x, a, g in zip(session.states, session.actions, session.utterances):
        log_joint += np.asarray(joint_log_likelihood(vocab, Q[:, x], int(a), int(g), jnp.eye(8), tables, 0.1, eta))
    peak = log_joint.max()
    log_evidence = peak + math.log(np.exp(log_joint - peak).sum()) - math.log(log_joint.size)
    np.testing.assert_allclose(log_evidence, post.log_evidence, rtol=1e-4)
    np.testing.assert_allclose(log_joint - log_joint.max(), post.log_posterior - post.log_posterior.max(), atol=1e-2)


def test_tiny_object_task_is_enumerated():
    task = object_collecting(size=2, n_classes=1)
    session = _simulated(task, 3, 1, 40, seed=2)
    post = _posterior(session)
    assert len(post.hypothesis_labels) == 8 and abs(post.task_marginal.sum() - 1) < 1e-9
    truth = post.hypothesis_labels.index(session.truth["hypothesis"])
    assert post.task_marginal[truth] == post.task_marginal.max()


def test_refuses_a_joint_too_large():
    vocab, _ = default_vocabulary(object_collecting().action_names, 10)
    with pytest.raises(ValueError, match="too|over the limit"):
        exact_posterior(object_collecting(), vocab, [0], [0], [0], 0.1)
    vocab, _ = default_vocabulary(grid(5).action_names, 6)
    with pytest.raises(ValueError, match=r"25 hypotheses x 8 profiles x 8\^6 meaning tables = 52,428,800"):
        exact_posterior(grid(5), vocab, [0], [0], [0], 0.1)


def test_impossible_session_is_reported():
    task = chain(3)
    vocab, _ = default_vocabulary(task.action_names, 0)
    # with no noise, "ok" then "error" for the same correct... use a contradiction: every profile
    # and goal is ruled out by saying both "ok" and "error" after the same state and action.
    with pytest.raises(ValueError, match="probability zero"):
        exact_posterior(task, vocab, [1, 1], [2, 2], [vocab.index("ok"), vocab.index("error")], 0.0)
