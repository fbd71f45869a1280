"""Vocabularies, meaning tables and the noisy channel p(g | f, m)."""

import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from birl_jax.language import Vocabulary, all_meaning_tables, default_vocabulary

ACTIONS = ("left", "right", "stay")


def test_default_vocabulary_of_the_object_task():
    actions = ("up", "down", "left", "right", "stay", "collect", "release")
    vocab, truth = default_vocabulary(actions)
    assert vocab.utterances[:10] == actions + ("ok", "error", "")
    assert vocab.num_unknown == 10 and vocab.num_utterances == 20
    assert sorted(truth.tolist()) == list(range(10))  # one synonym per meaning
    assert vocab.meanings[-3:] == ("CORRECT", "WRONG", "NONE")
    assert [vocab.meanings[f] for f in vocab.known_meanings[:10]] == list(actions) + ["CORRECT", "WRONG", "NONE"]


def test_emission_by_hand():
    vocab, _ = default_vocabulary(ACTIONS, 2)  # U = 8, F = 6
    table = jnp.array([3, 5])  # ba = CORRECT, ko = NONE
    p = np.asarray(vocab.emission_probs(table, 0.1))
    assert p.shape == (6, 8)
    ok, ba, silence, left = vocab.index("ok"), vocab.index("ba"), vocab.index(""), vocab.index("left")
    np.testing.assert_allclose(p[3, ok], 0.9 / 2 + 0.1 / 8)
    np.testing.assert_allclose(p[3, ba], 0.9 / 2 + 0.1 / 8)
    np.testing.assert_allclose(p[5, silence], 0.9 / 2 + 0.1 / 8)
    np.testing.assert_allclose(p[0, left], 0.9 + 0.1 / 8)
    np.testing.assert_allclose(p[0, ba], 0.1 / 8)


@given(seed=st.integers(0, 10_000), epsilon=st.floats(0.0, 1.0), n_unknown=st.integers(0, 4))
def test_emission_rows_sum_to_one_and_batch_equals_loop(seed, epsilon, n_unknown):
    vocab, _ = default_vocabulary(ACTIONS, n_unknown)
    tables = np.random.default_rng(seed).integers(0, 6, size=(5, n_unknown))
    p = np.asarray(vocab.emission_probs(jnp.asarray(tables), epsilon))
    np.testing.assert_allclose(p.sum(-1), 1.0, atol=1e-5)
    for i in range(5):
        np.testing.assert_allclose(p[i], vocab.emission_probs(jnp.asarray(tables[i]), epsilon), atol=1e-7)


def test_all_meaning_tables():
    tables = all_meaning_tables(2, 3)
    assert tables.shape == (9, 2)
    assert len({tuple(t) for t in tables}) == 9
    assert all_meaning_tables(0, 6).shape == (1, 0)


@pytest.mark.parametrize(
    "pairs, message",
    [
        ([("left", "left"), ("left", "right")], "appears twice"),
        ([("left", "left"), ("right", "right"), ("stay", "stay"), ("ok", "CORRECT"), ("", "NONE")], "none for WRONG"),
        ([("left", "north")], "'north' of 'left' is not one of left, right, stay, CORRECT, WRONG, NONE"),
    ],
)
def test_vocabulary_validation(pairs, message):
    with pytest.raises(ValueError, match=message):
        Vocabulary.from_pairs(pairs, ACTIONS)


def test_vocabulary_lookup_errors():
    vocab, _ = default_vocabulary(ACTIONS, 1)
    with pytest.raises(ValueError, match="not in the vocabulary"):
        vocab.index("hello")
    with pytest.raises(ValueError, match="n_unknown"):
        default_vocabulary(ACTIONS, -1)


def test_known_counts():
    """Known utterances per meaning: one each by default; a second known "yes" makes CORRECT's two."""
    vocabulary, _ = default_vocabulary(("left", "right", "stay"), 2)
    assert vocabulary.known_counts == (1,) * 6
    pairs = [("left", "left"), ("right", "right"), ("stay", "stay"), ("ok", "CORRECT"), ("yes", "CORRECT"),
             ("error", "WRONG"), ("", "NONE"), ("ba", None)]
    assert Vocabulary.from_pairs(pairs, ("left", "right", "stay")).known_counts == (1, 1, 1, 2, 1, 1)
