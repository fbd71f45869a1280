"""The learner package's pieces, each against an independent computation."""

import dataclasses
import itertools
import logging
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from birl_jax.feedback import NUM_PROFILES, action_model, profile_meaning_probs
from birl_jax.learner import LearnerConfig, StepInfo, make_learner, moves, scoring
from birl_jax.learner import coupling as C
from birl_jax.learner.config import resolve
from birl_jax.learner.state import History, MixtureFilter, TableFilter
from birl_jax.tasks import chain

TASK = chain(5)
CONFIG = LearnerConfig(n_reward=6, reward_moves=3, n_unknown=1, n_tables=5, max_steps=6, table_moves=0)


def _history(rng, vocabulary, steps=6, filled=5):
    return History(jnp.asarray(rng.integers(0, 5, steps), jnp.int32), jnp.asarray(rng.integers(0, 3, steps), jnp.int32),
                   jnp.asarray(rng.integers(0, vocabulary.num_utterances, steps), jnp.int32), jnp.int32(filled))


def _brute_likelihoods(q, history, emissions):
    """``L[s, k, j] = prod_t sum_f p_k(f | x_t, a_t, R_s) E_j(f, g_t)`` over the filled steps, in float64."""
    q, emissions = np.asarray(q, np.float64), np.asarray(emissions, np.float64)
    out = np.ones((q.shape[0], NUM_PROFILES, emissions.shape[0]))
    for t in range(int(history.count)):
        x, a, g = (int(b[t]) for b in history[:3])
        for s in range(q.shape[0]):
            probs = np.asarray(profile_meaning_probs(*action_model(jnp.asarray(q[s, x], jnp.float32), a)))  # [8, F]
            out[s] *= probs @ emissions[:, :, g].T
    return out


# ----------------------------------------------------------------------------------------------
# config


def test_an_invalid_config_cannot_be_made():
    with pytest.raises(ValueError, match=r"LearnerConfig.reward_moves must be None or an integer in \[0, n_reward = 5\]"):
        LearnerConfig(n_reward=5, reward_moves=6)
    with pytest.raises(ValueError, match="LearnerConfig.epsilon must be in \\[0, 1\\], got 1.5"):
        LearnerConfig(epsilon=1.5)
    config = LearnerConfig(n_reward=5)
    with pytest.raises(ValueError, match="LearnerConfig.table_moves must be an integer >= 0, got -1"):
        dataclasses.replace(config, table_moves=-1)
    with pytest.raises(ValueError, match="LearnerConfig.resampling must be one of multinomial"):
        LearnerConfig(resampling="magic")


def test_resolve_picks_the_coupling_and_sizes():
    spec = resolve(TASK, LearnerConfig(n_reward=10, reward_moves=2, n_unknown=2))
    assert (spec.coupling, spec.num_slots, spec.num_tables, spec.num_mixtures) == ("joint", 12, 36, NUM_PROFILES)
    assert spec.all_tables.shape == (36, 2)
    spec = resolve(TASK, LearnerConfig(n_reward=10, n_unknown=2, coupling="mean", n_tables=7))
    assert (spec.coupling, spec.pairs, spec.num_tables, spec.all_tables) == ("mean", True, 7, None)
    spec = resolve(TASK, LearnerConfig(n_reward=10, n_unknown=2, scheme="table2", mixture_prior="dirichlet",
                                       n_mixture=9))
    assert (spec.coupling, spec.pairs, spec.num_mixtures) == ("map", False, 9)
    with pytest.raises(ValueError, match="coupling 'joint' needs scheme 'history'"):
        resolve(TASK, LearnerConfig(scheme="table2", coupling="joint"))


# ----------------------------------------------------------------------------------------------
# state


def test_history_append_fills_then_overwrites_the_last_step():
    history = History(*(jnp.zeros(3, jnp.int32) for _ in range(3)), jnp.int32(0))
    for t in range(4):
        history = history.append(t + 1, t + 2, t + 3)
    np.testing.assert_array_equal(history.states, [1, 2, 4])  # the 4th step overwrote the 3rd
    np.testing.assert_array_equal(history.utterances, [3, 4, 6])
    assert int(history.count) == 3


# ----------------------------------------------------------------------------------------------
# scoring


def test_joint_log_lik_and_masked_sums_by_brute_force():
    rng = np.random.default_rng(0)
    spec = resolve(TASK, LearnerConfig(n_reward=4, reward_moves=1, n_unknown=1))
    q = jnp.asarray(np.round(rng.normal(size=(5, 5, 3)), 1), jnp.float32)  # rounding makes ties
    history = _history(rng, spec.vocabulary)
    features = scoring.history_features(q, history, None, 1e-4)
    got = np.asarray(scoring.joint_log_lik(spec.vocabulary, spec.all_tables, features, history, 0.1))
    emissions = spec.vocabulary.emission_probs(spec.all_tables, 0.1)  # [P_g, F, U]
    np.testing.assert_allclose(got, np.log(_brute_likelihoods(q, history, emissions)), rtol=1e-5)
    at_steps = np.asarray(scoring.emission_at_steps(emissions, history))  # [P_g, T, F]
    np.testing.assert_array_equal(at_steps[2, 4], np.asarray(emissions)[2, :, int(history.utterances[4])])
    assert float(scoring.masked_log_sum(jnp.asarray([0.5, 0.25, 0.0]), jnp.asarray([True, True, False]))) == \
        pytest.approx(math.log(0.125))


# ----------------------------------------------------------------------------------------------
# coupling


def _filters(rng, spec):
    mixtures = MixtureFilter(jnp.eye(NUM_PROFILES), jnp.zeros(NUM_PROFILES),
                             jnp.asarray(np.log(rng.dirichlet(np.ones(NUM_PROFILES))), jnp.float32))
    tables = TableFilter(jnp.asarray(rng.integers(0, spec.num_meanings, (5, spec.vocabulary.num_unknown)), jnp.int32),
                         jnp.zeros(5), jnp.asarray(np.log(rng.dirichlet(np.ones(5))), jnp.float32))
    return mixtures, tables


def test_plugins_map_and_mean_by_hand():
    rng = np.random.default_rng(1)
    spec = resolve(TASK, dataclasses.replace(CONFIG, coupling="mean"))
    mixtures, tables = _filters(rng, spec)
    w_m, w_g = np.exp(np.asarray(mixtures.log_weights)), np.exp(np.asarray(tables.log_weights))
    np.testing.assert_allclose(C.mean_mixture(mixtures), w_m, rtol=1e-5)
    np.testing.assert_array_equal(C.map_mixture(mixtures), np.eye(NUM_PROFILES)[np.argmax(w_m)])
    emissions = np.asarray(spec.vocabulary.emission_probs(tables.tables, 0.1))
    np.testing.assert_allclose(C.mean_emission(spec, tables), np.einsum("j,jfu->fu", w_g, emissions), rtol=1e-5)
    np.testing.assert_allclose(C.map_emission(spec, tables), emissions[np.argmax(w_g)], rtol=1e-6)
    state = make_learner(TASK, spec.config).init(jax.random.key(0))
    rewards = state.rewards._replace(slot=jnp.asarray([0, 0, 4, 2, 2, 2], jnp.int32),
                                     log_weights=jnp.log(jnp.asarray([0.1, 0.1, 0.3, 0.2, 0.2, 0.1])))
    np.testing.assert_allclose(C.mean_reward_weights(spec, rewards), [0.2, 0, 0.5, 0, 0.3, 0, 0, 0, 0], atol=1e-6)
    np.testing.assert_array_equal(C.map_reward_weights(spec, rewards), np.eye(spec.num_slots)[4])


def test_joint_scores_and_update_by_enumeration():
    rng = np.random.default_rng(2)
    spec = resolve(TASK, LearnerConfig(n_reward=4, reward_moves=1, n_unknown=1))
    q = jnp.asarray(np.round(rng.normal(size=(5, 5, 3)), 1), jnp.float32)
    history = _history(rng, spec.vocabulary)
    features = scoring.history_features(q, history, None, 1e-4)
    lik = _brute_likelihoods(q, history, spec.vocabulary.emission_probs(spec.all_tables, 0.1))  # [N, 8, P_g]
    scores = C.joint_reward_scores(spec, features, history, None, None)
    np.testing.assert_allclose(scores, np.log(lik.mean(axis=(1, 2))), rtol=1e-5)
    weights = rng.dirichlet(np.ones(5))
    state = make_learner(TASK, spec.config).init(jax.random.key(0))
    update = C.joint_update(spec, None, features, jnp.asarray(weights, jnp.float32), history, state.mixtures,
                            state.tables, None)
    posterior = np.einsum("n,nkj->kj", weights, lik / lik.sum(axis=(1, 2), keepdims=True))  # p(k, j | D)
    np.testing.assert_allclose(np.exp(update.mixtures.log_weights), posterior.sum(1), rtol=1e-4)
    np.testing.assert_allclose(np.exp(update.tables.log_weights), posterior.sum(0), rtol=1e-4)


def test_pairs_update_gives_each_profile_its_exact_weight():
    """Under the mean reward plug-in, profile k's weight is sum_j L[j, k] / sum L (uniform table weights)."""
    rng = np.random.default_rng(3)
    spec = resolve(TASK, dataclasses.replace(CONFIG, coupling="mean", ess_threshold=0.0))
    q = jnp.asarray(np.round(rng.normal(size=(spec.num_slots, 5, 3)), 1), jnp.float32)
    history = _history(rng, spec.vocabulary)
    weights = rng.dirichlet(np.ones(spec.num_slots))
    mixtures, tables = _filters(rng, spec)
    tables = tables._replace(log_weights=jnp.full(5, -math.log(5)))
    update = C.pairs_update(spec, C.ProtocolKeys(*jax.random.split(jax.random.key(0), 3)),
                            scoring.history_features(q, history, None, 1e-4), jnp.asarray(weights, jnp.float32),
                            history, mixtures, tables, None)
    emissions = np.asarray(spec.vocabulary.emission_probs(tables.tables, 0.1), np.float64)  # [P_g, F, U]
    lik = np.ones((5, NUM_PROFILES))
    for t in range(int(history.count)):
        x, a, g = (int(b[t]) for b in history[:3])
        pbar = sum(w * np.asarray(profile_meaning_probs(*action_model(q[s, x], a))) for s, w in enumerate(weights))
        lik *= emissions[:, :, g] @ pbar.T  # [P_g, 8]
    np.testing.assert_allclose(np.exp(update.mixtures.log_weights), lik.sum(0) / lik.sum(), rtol=1e-4)
    np.testing.assert_allclose(np.exp(update.tables.log_weights), lik.sum(1) / lik.sum(), rtol=1e-4)


# ----------------------------------------------------------------------------------------------
# moves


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
    spec = resolve(TASK, CONFIG)
    learner = make_learner(TASK, CONFIG)
    state = learner.init(jax.random.key(0))
    history = state.history.append(2, 1, 0)
    rewards, newest = moves.record_features(spec, state.rewards, history)
    np.testing.assert_array_equal(newest.p_correct[0], rewards.features.p_correct[0])
    referenced = set(np.asarray(rewards.slot).tolist())
    score = (lambda f: jnp.full(f.p_correct.shape[-1], 1e9)) if always else (lambda f: jnp.full(f.p_correct.shape[-1],
                                                                                                     -jnp.inf))
    moved, rate, _ = moves.move_rewards(jax.random.key(1), spec, rewards, history, score)
    assert float(rate) == (1.0 if always else 0.0)
    for slot in referenced:  # a slot some particle referred to is never overwritten
        np.testing.assert_array_equal(moved.q_values[slot], rewards.q_values[slot])
    if not always:
        np.testing.assert_array_equal(moved.slot, rewards.slot)
    else:
        assert set(np.asarray(moved.slot).tolist()) != referenced
    for slot in set(np.asarray(moved.slot).tolist()):  # every referenced slot holds its hypothesis, solved,
        hypothesis = jax.tree.map(lambda x, slot=slot: x[slot : slot + 1], moved.hypotheses)  # and its features
        np.testing.assert_allclose(moved.q_values[slot], moves.solve(spec, hypothesis)[0], rtol=1e-6)
        assert float(moved.features.p_correct[0, slot]) == float(action_model(moved.q_values[slot, 2], 1)[1])
        np.testing.assert_array_equal(moved.features.named[0, :, slot], action_model(moved.q_values[slot, 2], 1)[0])


# ----------------------------------------------------------------------------------------------
# the step


@pytest.mark.parametrize("config", [
    dataclasses.replace(CONFIG, n_unknown=2),  # joint
    dataclasses.replace(CONFIG, coupling="mean", table_moves=2),  # pairs
    dataclasses.replace(CONFIG, mixture_prior="dirichlet", n_mixture=6, coupling="mean", table_moves=1),
    dataclasses.replace(CONFIG, scheme="table2", mixture_prior="dirichlet", n_mixture=6),
], ids=["joint", "pairs", "separate", "table2"])
def test_step_returns_its_diagnostics_and_compiles_once(config, caplog):
    learner = make_learner(TASK, config)
    step = jax.jit(learner.step)
    state = learner.init(jax.random.key(0))
    infos = []
    with caplog.at_level(logging.WARNING), jax.log_compiles():
        for t, (x, a, g) in enumerate([(0, 1, 3), (2, 2, 5), (4, 0, 0), (1, 1, 1)]):
            state, info = step(jax.random.key(t), state, x, a, g)
            infos.append(info)
    compiles = [r for r in caplog.records if "Compiling jit(step)" in r.getMessage()]
    assert len(compiles) == 1, [r.getMessage() for r in compiles]
    assert isinstance(infos[0], StepInfo)
    for info in infos:
        assert np.isfinite(float(info.log_predictive)) and float(info.log_predictive) < 0
        assert 1 <= float(info.ess_reward) <= config.n_reward + 1e-3
        for rate in (info.accept_reward, info.accept_mixture, info.accept_tables):
            assert 0 <= float(rate) <= 1
    total = sum(float(info.log_predictive) for info in infos)
    assert float(state.log_evidence) == pytest.approx(total, rel=1e-5)


def test_named_keys_drop_none_the_old_index_keys_used():
    """The kernels split into exactly the keys they use; with JAX's partitionable threefry, split(k, n)[i]
    does not depend on n, which is why naming them changed no bit (tests/test_bit_identity.py)."""
    key = jax.random.key(7)
    for n, m in itertools.product((5, 7), (6, 8)):
        if m > n:
            np.testing.assert_array_equal(jax.random.key_data(jax.random.split(key, m)[:n]),
                                          jax.random.key_data(jax.random.split(key, n)))


@settings(max_examples=10)
@given(seed=st.integers(0, 10_000))
def test_mixture_likelihoods_equal_the_per_profile_sum(seed):
    rng = np.random.default_rng(seed)
    named = jnp.asarray(np.moveaxis(rng.dirichlet(np.ones(3), size=(7, 5)), -1, 1), jnp.float32)  # [T, A, N]
    p_correct = jnp.asarray(rng.integers(0, 2, size=(7, 5)) * rng.random((7, 5)), jnp.float32)
    features = scoring.Features(named, p_correct)
    emission = jnp.asarray(rng.random((NUM_PROFILES, 7, 6)), jnp.float32)
    mixture = jnp.asarray(rng.dirichlet(np.ones(NUM_PROFILES)), jnp.float32)
    expected = jnp.einsum("tkn,k->tn", scoring.profile_likelihoods_each(features, emission), mixture)
    np.testing.assert_allclose(scoring.mixture_likelihoods(features, emission, mixture), expected, rtol=1e-5)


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


@pytest.mark.parametrize("count, capacity, block", [(0, 6, 4), (1, 6, 4), (5, 6, 4), (6, 6, 4), (6, 6, 32), (9, 10, 3)])
def test_blocked_scoring_equals_the_whole_history(count, capacity, block):
    """Only the filled blocks are scored; the last block is shifted back into the buffers and its repeated
    steps are masked out: the same sums as scoring the whole history at once."""
    rng = np.random.default_rng(count + 10 * capacity + 100 * block)
    spec = resolve(TASK, LearnerConfig(n_reward=4, reward_moves=1, n_unknown=1))
    q = jnp.asarray(np.round(rng.normal(size=(5, 5, 3)), 1), jnp.float32)
    history = _history(rng, spec.vocabulary, steps=capacity, filled=count)
    features = scoring.history_features(q, history, None, 1e-4)
    filled = scoring.filled_history_features(q, history, None, 1e-4, block)
    valid = np.arange(capacity) < count
    np.testing.assert_array_equal(np.asarray(filled.named)[valid], np.asarray(features.named)[valid])
    np.testing.assert_array_equal(np.asarray(filled.p_correct)[valid], np.asarray(features.p_correct)[valid])
    weights = jnp.asarray(rng.dirichlet(np.ones(5)), jnp.float32)
    pbar = scoring.profile_meaning_average(features, weights)
    np.testing.assert_allclose(np.asarray(scoring.filled_profile_meaning_average(features, weights, history, block))[valid],
                               np.asarray(pbar)[valid], rtol=1e-6)
    tables = jnp.asarray(rng.integers(0, 6, (4, 1)), jnp.int32)
    np.testing.assert_allclose(scoring.table_log_lik(spec.vocabulary, tables, history, pbar, 0.1, block),
                               scoring.table_log_lik(spec.vocabulary, tables, history, pbar, 0.1), rtol=1e-5, atol=1e-6)
    emission = scoring.emission_at_steps(jnp.broadcast_to(spec.vocabulary.emission_probs(tables[0], 0.1),
                                                          (NUM_PROFILES, 6, spec.vocabulary.num_utterances)), history)
    mixture = jnp.asarray(rng.dirichlet(np.ones(NUM_PROFILES)), jnp.float32)
    blocked = C.plugin_reward_scores(dataclasses.replace(spec, config=dataclasses.replace(spec.config,
                                                                                          history_block=block)),
                                     features, history, mixture, spec.vocabulary.emission_probs(tables, 0.1)[0][None]
                                     .repeat(NUM_PROFILES, 0))
    whole = scoring.masked_log_sum(scoring.mixture_likelihoods(features, emission, mixture), jnp.asarray(valid))
    np.testing.assert_allclose(blocked, whole, rtol=1e-5, atol=1e-6)


# ----------------------------------------------------------------------------------------------
# The table scores from per-utterance terms, and the reuse of solved proposals


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 10_000), epsilon=st.sampled_from([0.0, 0.1]), extra_synonyms=st.integers(0, 2),
       block=st.sampled_from([None, 2, 5]))
def test_table_scores_from_utterance_terms_equal_the_per_step_sum(seed, epsilon, extra_synonyms, block):
    """``sum_u terms[u, m(u), c]`` is ``sum_t log p(g_t | m)`` step by step (float64 by hand), for vocabularies
    with several known synonyms of a meaning, and ``-inf`` (never NaN) where some step has probability 0."""
    from birl_jax.language import Vocabulary

    rng = np.random.default_rng(seed)
    actions = ("left", "right", "stay")
    pairs = [(a, a) for a in actions] + [("ok", "CORRECT"), ("error", "WRONG"), ("", "NONE")]
    pairs += [(f"syn{i}", "CORRECT") for i in range(extra_synonyms)] + [("ba", None), ("ko", None)]
    vocab = Vocabulary.from_pairs(pairs, actions)
    steps = 7
    q = rng.dirichlet(np.ones(vocab.num_meanings), size=(steps, 3))  # [T, 3 extra, F]
    q[(rng.random(q.shape) < 0.3) & (q < q.max(-1, keepdims=True))] = 0.0  # with epsilon 0 some tables are impossible
    q /= q.sum(-1, keepdims=True)  # a predictive distribution over meanings at each step
    history = History(jnp.zeros(steps, jnp.int32), jnp.zeros(steps, jnp.int32),
                      jnp.asarray(rng.integers(0, vocab.num_utterances, steps), jnp.int32), jnp.int32(6))
    tables = jnp.asarray(rng.integers(0, vocab.num_meanings, (9, 2)), jnp.int32)
    got = np.asarray(scoring.table_log_lik(vocab, tables, history, jnp.asarray(q, jnp.float32), epsilon, block))
    assert not np.any(np.isnan(got))
    for j in range(tables.shape[0]):
        emission = np.asarray(vocab.emission_probs(tables[j], epsilon), np.float64)  # [F, U]
        with np.errstate(divide="ignore"):
            hand = sum(np.log(q[t] @ emission[:, int(history.utterances[t])]) for t in range(6))  # [3]
        np.testing.assert_allclose(got[j], hand, rtol=1e-5, atol=1e-5)
    assert scoring.max_synonyms(vocab) == 1 + extra_synonyms + 2


def test_free_slots_are_unreferenced_distinct_and_turn_round():
    slot = jnp.asarray([0, 0, 3, 5, 5, 7], jnp.int32)  # slots 1, 2, 4, 6, 8, 9 are free
    np.testing.assert_array_equal(moves.free_slots(slot, 10, 3, offset=0), [1, 2, 4])
    np.testing.assert_array_equal(moves.free_slots(slot, 10, 3, offset=5), [6, 8, 9])
    np.testing.assert_array_equal(moves.free_slots(slot, 10, 4, offset=27), [8, 9, 1, 2])


def test_solve_or_reuse_gives_each_proposal_its_own_solve():
    """Proposals held by a slot take its Q, repeated proposals share one solve, and only the distinct misses
    are solved: the same Q as solving every proposal afresh."""
    spec = resolve(TASK, dataclasses.replace(CONFIG, n_reward=6, reward_moves=6))
    state = make_learner(TASK, spec.config).init(jax.random.key(0))
    slots = type(state.rewards.hypotheses)(jnp.asarray([0, 1, 2] * 4, jnp.int32))  # goals 3 and 4 held by no slot
    rewards = state.rewards._replace(hypotheses=slots, q_values=moves.solve(spec, slots))
    goals = [2, 3, 2, 3, 0, 4]
    proposals = type(slots)(jnp.asarray(goals, jnp.int32))
    solutions = moves.solve_or_reuse(spec, proposals, rewards, chunks=3)
    np.testing.assert_allclose(solutions.q_values, moves.solve(spec, proposals), rtol=1e-6, atol=1e-6)
    np.testing.assert_array_equal(solutions.held, [True, False, True, False, True, False])
    np.testing.assert_array_equal(solutions.first, [0, 1, 0, 1, 4, 5])
    np.testing.assert_array_equal(solutions.new, [False, True, False, False, False, True])
    np.testing.assert_array_equal(np.asarray(slots.goal)[np.asarray(solutions.slot_of)[[0, 4]]], [2, 0])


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
