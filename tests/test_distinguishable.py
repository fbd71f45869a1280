"""Distinguishable meanings: by hand, against a brute force, in the exact posterior, and in a run's metrics.

In a task with nothing to collect every move, stay and release is optimal in
every state, so an action-naming teacher names them alike; swapping two such
meanings in the table leaves every log's likelihood unchanged. The
``heard_distinguishable_*`` metrics leave those words out.
"""


import jax
import jax.numpy as jnp
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from birl_jax.exact import exact_posterior
from birl_jax.language import default_vocabulary
from birl_jax.learner import LearnerConfig, make_learner
from birl_jax.metrics import HEARD_TIMES, distinguishable_meanings, make_truth
from birl_jax.session import simulate_session
from birl_jax.tasks import object_collecting
from birl_jax.teacher import pure_mixture

TABLE_I = {1: ("A", "A"), 2: ("A", "NONE"), 3: ("A", "WRONG"), 4: ("NONE", "A"), 5: ("NONE", "WRONG"),
           6: ("CORRECT", "A"), 7: ("CORRECT", "NONE"), 8: ("CORRECT", "WRONG")}
UP, DOWN, LEFT, RIGHT, STAY, COLLECT, RELEASE, CORRECT, WRONG, NONE = range(10)


def distinguishable_by_hand(mask, support, table, known_counts):
    """Python loops over Table I: f and f' are interchangeable when every profile in ``support`` means them
    with the same probability after every action in every state, with as many known and unknown words
    unless neither is ever meant."""
    num_s, num_a = mask.shape
    num_f = num_a + 3
    fixed = {"CORRECT": num_a, "WRONG": num_a + 1, "NONE": num_a + 2}

    def p(k, x, a, f):
        response = TABLE_I[k][0 if mask[x, a] else 1]
        if response == "A":
            return mask[x, f] / mask[x].sum() if f < num_a else 0.0
        return 1.0 if f == fixed[response] else 0.0

    unknown = np.bincount(table, minlength=num_f)
    out = []
    for f in range(num_f):
        never = all(p(k, x, a, f) == 0 for k in support for x in range(num_s) for a in range(num_a))
        partners = [g for g in range(num_f) if g != f
                    and (never or (known_counts[g] == known_counts[f] and unknown[g] == unknown[f]))
                    and all(p(k, x, a, f) == p(k, x, a, g) for k in support for x in range(num_s)
                            for a in range(num_a))]
        out.append(not partners)
    return np.asarray(out)


def _truth(task, collect, dest, profile, table):
    vocabulary = default_vocabulary(task.action_names, len(table))[0]
    hypothesis = task.hypothesis(jnp.asarray(collect), jnp.asarray(dest))
    return make_truth(task, task.reward(hypothesis), pure_mixture(profile), jnp.asarray(table),
                      known_counts=vocabulary.known_counts)


def test_nothing_to_collect_by_hand():
    """Nothing to collect: collecting a visible object costs 1, everything else is optimal everywhere, so
    under profile 1 only "collect" stands apart (CORRECT, WRONG and NONE are never meant, alike); profile 3
    also means WRONG; profile 5 never names an action (every action name is never meant, alike)."""
    task = object_collecting(size=2, n_classes=1)
    table = np.arange(10)
    expected = {1: {COLLECT}, 3: {COLLECT, WRONG}, 5: {WRONG, NONE}, 8: {CORRECT, WRONG}}
    for profile, meanings in expected.items():
        truth = _truth(task, [False], [0], profile, table)
        assert set(np.nonzero(np.asarray(truth.distinguishable))[0]) == meanings, profile
    # Something to deliver to cell 0 (top left): up and left now stand apart; down, right and stay are never
    # optimal (away from the cell, or waiting), so never named, alike (and alike CORRECT, WRONG, NONE).
    truth = _truth(task, [True], [0], 1, table)
    assert set(np.nonzero(np.asarray(truth.distinguishable))[0]) == {UP, LEFT, COLLECT, RELEASE}


def test_a_partner_needs_as_many_words():
    """Two unknown words meaning up and down: up and down are interchangeable in the flat task, left and right
    too (no unknown word each), but up and left are not (one unknown word against none)."""
    task = object_collecting(size=2, n_classes=1)
    truth = make_truth(task, task.reward(task.hypothesis(jnp.asarray([False]), jnp.asarray([0]))), pure_mixture(1),
                       jnp.asarray([UP, DOWN]))
    meanings = distinguishable_meanings(truth.optimal_mask, truth.mixture, task.query_states, jnp.asarray([UP, DOWN]))
    assert not any(np.asarray(meanings)[[UP, DOWN, LEFT, RIGHT]])
    three_known_ups = np.ones(10, int)
    three_known_ups[UP] = 3
    meanings = distinguishable_meanings(truth.optimal_mask, truth.mixture, task.query_states, jnp.asarray([UP, DOWN]),
                                        three_known_ups)
    assert bool(meanings[UP]) and bool(meanings[DOWN]) and not bool(meanings[LEFT])
    # Never meant (CORRECT, WRONG, NONE under profile 1): alike whatever their counts.
    three_known_ups[CORRECT] = 3
    meanings = distinguishable_meanings(truth.optimal_mask, truth.mixture, task.query_states,
                                        jnp.asarray([UP, DOWN, WRONG]), three_known_ups)
    assert not any(np.asarray(meanings)[[CORRECT, WRONG, NONE]])


@settings(max_examples=12, deadline=None)
@given(size=st.sampled_from([2, 3]), n_classes=st.sampled_from([1, 2]), data=st.data())
def test_against_the_brute_force(size, n_classes, data):
    task = object_collecting(size=size, n_classes=n_classes)
    collect = data.draw(st.lists(st.booleans(), min_size=n_classes, max_size=n_classes))
    dest = data.draw(st.lists(st.integers(0, size * size - 1), min_size=n_classes, max_size=n_classes))
    support = data.draw(st.sets(st.integers(1, 8), min_size=1, max_size=3))
    table = np.asarray(data.draw(st.lists(st.integers(0, 9), min_size=0, max_size=4)), np.int64)
    known = np.asarray(data.draw(st.lists(st.integers(1, 2), min_size=10, max_size=10)))
    reward = task.reward(task.hypothesis(jnp.asarray(collect), jnp.asarray(dest)))
    mixture = np.zeros(8, np.float32)
    mixture[[k - 1 for k in support]] = 1 / len(support)
    truth = make_truth(task, reward, mixture, jnp.asarray(table, jnp.int32))
    got = distinguishable_meanings(truth.optimal_mask, jnp.asarray(mixture), task.query_states,
                                   jnp.asarray(table, jnp.int32), known)
    np.testing.assert_array_equal(np.asarray(got),
                                  distinguishable_by_hand(np.asarray(truth.optimal_mask), support, table, known))


def _swap_table_index(tables, a, b):
    rows = {tuple(t): i for i, t in enumerate(tables.tolist())}
    return rows[(a, b)], rows[(b, a)]


def test_the_exact_posterior_cannot_tell_interchangeable_words_apart():
    """The independent NumPy oracle, two unknown words (ba = up, ko = down). With nothing to collect, the true
    table and its swap (ba = down, ko = up) have the same likelihood under every flat hypothesis and profile
    (to float64 rounding), so the same posterior: here they share almost all of it, and each word's most
    probable meaning is a coin toss. With something to collect the swap costs nats, and the words are learnt."""
    task = object_collecting(size=3, n_classes=1)
    vocabulary, table = default_vocabulary(task.action_names, 2)
    assert table.tolist() == [UP, DOWN]
    flat = ~np.asarray(task.all_hypotheses().collect[:, 0])  # dest does not matter: all nine alike
    for collect in ([False], [True]):
        hypothesis = task.hypothesis(jnp.asarray(collect), jnp.asarray([4]))  # the centre: every move counts
        # 400 steps: the swapped pair's share is 0.994-1.0 over eight sessions (0.55-1.0 at 200 steps, where
        # some sessions leave other tables mass)
        session = simulate_session(task, vocabulary, table, pure_mixture(1), steps=400,
                                   rng_key=jax.random.key(5), hypothesis=hypothesis)
        post = exact_posterior(task, vocabulary, session.states, session.actions, session.utterances, 0.1)
        true_index = post.hypothesis_labels.index(task.label(hypothesis))
        i, j = _swap_table_index(post.tables, UP, DOWN)
        distinguishable = np.asarray(_truth(task, collect, [4], 1, table).distinguishable)
        if not collect[0]:
            assert not distinguishable.any()
            np.testing.assert_allclose(post.log_posterior[flat][:, :, i], post.log_posterior[flat][:, :, j],
                                       atol=1e-9)
            table_marginal = np.exp(post.log_posterior).sum(axis=(0, 1))
            np.testing.assert_allclose(table_marginal[i], table_marginal[j], rtol=1e-6)
            assert table_marginal[i] + table_marginal[j] > 0.95
            np.testing.assert_allclose(post.meaning_marginals[0, UP], post.meaning_marginals[0, DOWN], atol=0.01)
        else:
            assert distinguishable.all()
            assert post.log_posterior[true_index, 0, i] - post.log_posterior[true_index, 0, j] > 5
            assert post.meaning_marginals[0, UP] > 0.9 and post.meaning_marginals[1, DOWN] > 0.9


def test_run_metrics_count_the_distinguishable_hearings_by_hand():
    """A run on a task with nothing to collect, profile 1: the six always-optimal actions' words are heard but
    not distinguishable; ``heard_distinguishable_symbols`` counts the heard words the brute force calls
    distinguishable, ``..._correct`` those of them whose most probable meaning is the true one."""
    from birl_jax.experiment import RunConfig, make_run_steps, run_key, true_hypothesis

    task = object_collecting(size=2, n_classes=1)
    config = RunConfig(learner=LearnerConfig(n_reward=20, n_tables=16, n_unknown=10, max_steps=40), steps=40)
    pieces = make_run_steps(task, make_learner(task, config.learner), config)
    run = next(r for r in range(50) if not bool(true_hypothesis(task, run_key(0, r)).collect[0]))
    context, carry, _ = jax.jit(pieces.start)(jax.random.key_data(run_key(0, run)), pure_mixture(1))
    truth = context.truth
    by_hand = distinguishable_by_hand(np.asarray(truth.optimal_mask), [1], np.arange(10), np.ones(10, int))
    np.testing.assert_array_equal(np.asarray(truth.distinguishable), by_hand[np.asarray(truth.table)])
    step = jax.jit(pieces.step)
    heard_words = set()
    for t in range(config.steps):
        carry, (metrics, _, _) = step(context, carry, t)
        heard = np.asarray(carry.heard_counts) >= HEARD_TIMES
        correct = np.argmax(np.asarray(pieces.learner.meaning_marginals(carry.state)), -1) == np.asarray(truth.table)
        assert float(metrics["heard_distinguishable_symbols"]) == np.sum(heard & by_hand), t
        assert float(metrics["heard_distinguishable_symbols_correct"]) == np.sum(heard & by_hand & correct), t
        assert float(metrics["heard_symbols"]) == np.sum(heard), t
        heard_words |= set(np.nonzero(heard)[0])
    assert heard_words - {COLLECT}  # words that are heard but cannot be told apart came up
