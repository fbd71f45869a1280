"""Table I profiles, the action models, and the meaning distributions."""

import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from birl_jax.feedback import action_model, meaning_distribution, meaning_names, profile_meaning_probs

ACTIONS = ("up", "down", "left", "right", "stay")
F = len(ACTIONS) + 3
CORRECT, WRONG, NONE = 5, 6, 7
# Table I as the paper prints it.
TABLE_I = {1: ("A", "A"), 2: ("A", "0"), 3: ("A", "W"), 4: ("0", "A"), 5: ("0", "W"),
           6: ("O", "A"), 7: ("O", "0"), 8: ("O", "W")}


def expected_meanings(response, optimal):
    out = np.zeros(F)
    if response == "A":
        out[list(optimal)] = 1.0 / len(optimal)
    else:
        out[{"O": CORRECT, "W": WRONG, "0": NONE}[response]] = 1.0
    return out


@pytest.mark.parametrize("profile", range(1, 9))
def test_profiles_follow_table_one_with_ties(profile):
    Q = jnp.array([1.0, 1.0, 0.5, 0.2, 0.9])  # up and down tied optimal
    for action, is_correct in [(0, True), (1, True), (2, False), (4, False)]:
        named, p_correct = action_model(Q, action)
        assert float(p_correct) == float(is_correct)
        probs = np.asarray(profile_meaning_probs(named, p_correct))
        response = TABLE_I[profile][0 if is_correct else 1]
        np.testing.assert_allclose(probs[profile - 1], expected_meanings(response, {0, 1}), atol=1e-7)


def test_silence_is_informative_exactly_where_the_table_says():
    Q = jnp.array([1.0, 0.0, 0.0, 0.0, 0.0])
    after_correct = np.asarray(profile_meaning_probs(*action_model(Q, 0)))[:, NONE]
    after_wrong = np.asarray(profile_meaning_probs(*action_model(Q, 3)))[:, NONE]
    informative = {k + 1 for k in range(8) if after_correct[k] != after_wrong[k]}
    assert informative == {2, 4, 5, 7}


def test_soft_action_model_by_hand():
    Q = jnp.array([1.0, 0.5, 0.0, 0.0, 0.0])
    named, p_correct = action_model(Q, 1, eta=2.0)
    z = np.exp(2.0 * np.array([1.0, 0.5, 0, 0, 0]))
    np.testing.assert_allclose(named, z / z.sum(), rtol=1e-6)
    np.testing.assert_allclose(p_correct, np.exp(2.0 * (0.5 - 1.0)), rtol=1e-6)
    _, p_best = action_model(Q, 0, eta=2.0)
    assert float(p_best) == 1.0


def test_meaning_names():
    assert meaning_names(ACTIONS) == ACTIONS + ("CORRECT", "WRONG", "NONE")


@given(
    q=arrays(np.float32, (3, 5), elements=st.floats(-5, 5, width=32)),
    mixture=arrays(np.float64, (3, 8), elements=st.floats(0.01, 1.0)),
    action=st.integers(0, 4),
    eta=st.one_of(st.none(), st.floats(0.1, 20.0)),
)
def test_meaning_distributions_are_distributions(q, mixture, action, eta):
    mixture = mixture / mixture.sum(-1, keepdims=True)
    probs = profile_meaning_probs(*action_model(jnp.asarray(q), action, eta))
    assert probs.shape == (3, 8, F)
    np.testing.assert_allclose(probs.sum(-1), 1.0, atol=1e-5)
    meanings = meaning_distribution(jnp.asarray(mixture, jnp.float32), probs)
    np.testing.assert_allclose(meanings.sum(-1), 1.0, atol=1e-5)
    assert np.all(np.asarray(meanings) >= 0)


def test_batched_over_rewards_and_mixtures():
    rng = np.random.default_rng(0)
    Q = jnp.asarray(rng.normal(size=(4, 5)), jnp.float32)
    M = jnp.asarray(rng.dirichlet(np.ones(8), size=6), jnp.float32)
    probs = profile_meaning_probs(*action_model(Q, 2))  # [4, 8, F]
    table = meaning_distribution(M[None, :, :], probs[:, None])  # [4, 6, F]
    for i in range(4):
        for j in range(6):
            one = meaning_distribution(M[j], profile_meaning_probs(*action_model(Q[i], 2)))
            np.testing.assert_allclose(table[i, j], one, atol=1e-6)
