"""The draws made from random words (``birl_jax.sampling``): against NumPy and exact frequencies."""

import jax
import jax.numpy as jnp
import numpy as np
from hypothesis import given
from hypothesis import strategies as st
from scipy import stats

from birl_jax.sampling import categorical_from_uniform, coin_from_bits, index_from_bits, uniform_choice

WORDS = st.lists(st.integers(0, 2**32 - 1), min_size=1, max_size=40).map(lambda w: np.asarray(w, np.uint32))


@given(words=WORDS, n=st.integers(1, 2**31))
def test_indices_and_coins_are_the_words_remainders_and_top_bits(words, n):
    np.testing.assert_array_equal(index_from_bits(jnp.asarray(words), n), (words % np.uint64(n)).astype(np.int32))
    np.testing.assert_array_equal(coin_from_bits(jnp.asarray(words)), words >= 2**31)


def test_indices_from_random_words_are_uniform():
    """A chi-square test at 1e-4 on 60 000 draws of each n (a power of two and not)."""
    words = jax.random.bits(jax.random.key(0), (60_000,))
    for n in (8, 10, 1000):
        counts = np.bincount(np.asarray(index_from_bits(words, n)), minlength=n)
        assert stats.chisquare(counts).pvalue > 1e-4, n


@given(weights=st.lists(st.sampled_from([0.0, 0.0, 0.1, 0.5, 1.0, 3.0, 1e-6]), min_size=1, max_size=12)
       .filter(lambda w: sum(w) > 0))
def test_the_inverse_cdf_gives_each_entry_its_share_of_the_unit_interval(weights):
    """On a grid of 4096 uniforms (and the largest float below one), each index is drawn for its share of the
    interval (up to one grid point at each end of its stretch); an entry of weight zero never."""
    weights = np.asarray(weights, np.float32)
    grid = np.concatenate([(np.arange(4096) + 0.5) / 4096, [0.0, np.nextafter(np.float32(1), np.float32(0))]])
    drawn = np.asarray(jax.vmap(categorical_from_uniform, (0, None))(jnp.asarray(grid, jnp.float32), weights))
    assert np.all(weights[drawn] > 0)
    counts = np.bincount(drawn[:4096], minlength=len(weights))
    np.testing.assert_allclose(counts, 4096 * weights / weights.sum(), atol=2.01)


def test_uniform_choice_is_uniform_among_the_allowed_entries_and_never_elsewhere():
    allowed = jnp.asarray([True, False, True, True, False, False, True, False])
    words = jax.random.bits(jax.random.key(1), (40_000, 8))
    drawn = np.asarray(jax.vmap(uniform_choice, (0, None))(words, allowed))
    assert np.all(np.asarray(allowed)[drawn])
    counts = np.bincount(drawn, minlength=8)[np.asarray(allowed)]
    assert stats.chisquare(counts).pvalue > 1e-4
    assert int(uniform_choice(words[0], jnp.zeros(8, bool))) == 0  # nothing allowed: the first entry
    top = jnp.full(8, 2**32 - 1, jnp.uint32)  # the largest words do not wrap round
    assert int(uniform_choice(top, allowed)) == 0 and int(uniform_choice(top, ~allowed)) == 1
