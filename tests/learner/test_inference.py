"""Inference beyond the plain learner: the marginal scoring, prior proposals, impossible sessions, the --known baselines, the diagnosis."""

import dataclasses
import itertools
import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from birl_jax.diagnose import diagnose_sweep, session_log_likelihood
from birl_jax.exact import exact_posterior
from birl_jax.experiment import RunConfig
from birl_jax.language import default_vocabulary
from birl_jax.learner import LearnerConfig, make_learner
from birl_jax.learner.config import resolve
from birl_jax.learner.coupling import marginal_reward_scores
from birl_jax.learner.moves import propose_rewards
from birl_jax.learner.scoring import history_features
from birl_jax.learner.state import History
from birl_jax.likelihood import observation_log_likelihood
from birl_jax.mdp import value_iteration
from birl_jax.replay import particle_posterior, unexplained_step
from birl_jax.runner import make_runner, run_batch
from birl_jax.session import Session, simulate_session
from birl_jax.tasks import chain
from birl_jax.teacher import pure_mixture


def _tv(p, q):
    keys = set(p) | set(q)
    return 0.5 * sum(abs(p.get(k, 0.0) - q.get(k, 0.0)) for k in keys)


def _history(steps, capacity):
    """A ``History`` of ``[(x, a, g), ...]`` in buffers of ``capacity``."""
    buffers = np.zeros((3, capacity), np.int32)
    buffers[:, : len(steps)] = np.asarray(steps, np.int32).T
    return History(*(jnp.asarray(b) for b in buffers), jnp.int32(len(steps)))


# ---------------------------------------------------------------------------------------------
# The marginal scoring of the reward slots


def test_marginal_reward_scores_equal_the_enumerated_marginal():
    """``log (1/8) sum_k prod_t p(g_t | R, k, table_k)``, by the one-observation likelihood, step by step."""
    task = chain(5)
    vocabulary, _ = default_vocabulary(task.action_names, 2)
    spec = resolve(task, LearnerConfig(n_reward=5, reward_moves=1, coupling="mean", n_unknown=2, max_steps=8,
                                       history_block=3, reward_scoring="marginal"))
    assert spec.reward_scoring == "marginal"
    rng = np.random.default_rng(0)
    steps = [(int(rng.integers(5)), int(rng.integers(3)), int(rng.integers(vocabulary.num_utterances)))
             for _ in range(7)]
    history = _history(steps, 8)
    goals = task.all_hypotheses()
    q, _ = value_iteration(task.mdp, task.reward(goals), max_iters=80)
    tables = rng.integers(0, vocabulary.num_meanings, (8, 2))  # profile k's emission plug-in: table k's
    emission = vocabulary.emission_probs(jnp.asarray(tables), 0.1)  # [8, F, U]
    scores = marginal_reward_scores(spec, history_features(q, history, None, 1e-4), history, None, emission)
    for s in range(5):
        per_profile = [sum(float(observation_log_likelihood(vocabulary, q[s, x], a, g, pure_mixture(k + 1),
                                                            tables[k], 0.1)) for x, a, g in steps)
                       for k in range(8)]
        expected = np.logaddexp.reduce(per_profile) - math.log(8)
        assert float(scores[s]) == pytest.approx(expected, abs=1e-3)


def test_a_profile_whose_weight_underflows_keeps_a_proper_emission():
    """After many steps that rule profile 1 out, its table plug-in is still a distribution (it was all zero)."""
    task = chain(5)
    config = LearnerConfig(n_reward=20, coupling="mean", n_unknown=2, n_tables=16, max_steps=40)
    spec = resolve(task, config)
    learner = make_learner(task, config)
    state = learner.init(jax.random.key(0))
    step = jax.jit(learner.step)
    ok = learner.vocabulary.index("ok")
    for t in range(40):  # "ok" after every action: profiles 6-8 (or noise); profile 1 never says "ok"
        state, _ = step(jax.random.key(t), state, t % 5, t % 3, ok)
    assert float(jnp.exp(state.mixtures.log_weights[0])) < 1e-30
    np.testing.assert_allclose(np.asarray(state.profile_emission.sum(-1)), 1.0, atol=1e-4)
    assert spec.pairs  # the emission comes from ``pairs_update``


# ---------------------------------------------------------------------------------------------
# Prior proposals


def test_prior_proposals_zero_are_the_mutation_and_one_the_prior():
    task = chain(7)
    base = LearnerConfig(n_reward=8, n_unknown=1)
    hypotheses = jax.tree.map(lambda x: jnp.repeat(x[:1], 4000, axis=0), task.all_hypotheses())  # all at goal 0
    key = jax.random.key(3)
    none = propose_rewards(key, resolve(task, dataclasses.replace(base, prior_proposals=0.0)), hypotheses)
    np.testing.assert_array_equal(np.asarray(none.goal), np.asarray(task.mutate(key, hypotheses).goal))
    every = propose_rewards(key, resolve(task, dataclasses.replace(base, prior_proposals=1.0)), hypotheses)
    counts = np.bincount(np.asarray(every.goal), minlength=7)
    np.testing.assert_allclose(counts / 4000, 1 / 7, atol=0.03)  # uniform: the chain's prior
    half = propose_rewards(key, resolve(task, dataclasses.replace(base, prior_proposals=0.5)), hypotheses)
    far = np.mean(np.asarray(half.goal) >= 2)  # the chain's mutation: a neighbour or (half the time) a redraw
    assert far == pytest.approx(0.5 * 5 / 7 + 0.5 * 0.5 * 5 / 7, abs=0.04)


def test_config_validation_of_the_new_fields():
    with pytest.raises(ValueError, match="LearnerConfig.prior_proposals"):
        LearnerConfig(prior_proposals=1.5)
    with pytest.raises(ValueError, match="LearnerConfig.reward_scoring must be one of auto, marginal, collapsed, plugin"):
        LearnerConfig(reward_scoring="exact")
    with pytest.raises(ValueError, match="needs mixture_prior 'pure'"):
        resolve(chain(5), LearnerConfig(reward_scoring="marginal", mixture_prior="dirichlet"))
    with pytest.raises(ValueError, match="allowed with 'joint': auto"):
        resolve(chain(5), LearnerConfig(reward_scoring="plugin", coupling="joint", n_unknown=1))
    with pytest.raises(ValueError, match="known_table must give each of the 2 unknown words"):
        resolve(chain(5), LearnerConfig(n_unknown=2, known_table=(0,)))
    with pytest.raises(ValueError, match="RunConfig.known must be one of profile, words"):
        RunConfig(known=("task",))
    with pytest.raises(ValueError, match="needs the pure mixture prior"):
        RunConfig(learner=LearnerConfig(mixture_prior="dirichlet"), known="profile")
    assert RunConfig(known="profile, words").known == ("profile", "words")


SESSIONS = [(chain(5), 3, 2, 30)]  # one of the particle tests' sessions (test_learner.py runs the others)


def _session(task, profile, n_unknown, steps, key=None):
    vocab, table = default_vocabulary(task.action_names, n_unknown)
    return simulate_session(task, vocab, table, pure_mixture(profile), steps=steps,
                            rng_key=jax.random.key(profile if key is None else key))


def _exact(session):
    return exact_posterior(session.task, session.vocabulary, session.states, session.actions, session.utterances,
                           session.epsilon)


@pytest.mark.parametrize("task, profile, n_unknown, steps", SESSIONS, ids=lambda v: repr(v))
def test_new_moves_are_no_worse_against_exact(task, profile, n_unknown, steps):
    """The mean coupling with marginal scoring and prior proposals against the plug-in scoring without them
    (the scheme before issue 10), on the sessions the particle tests use: task and profile TV."""
    session = _session(task, profile, n_unknown, steps)
    exact = _exact(session).as_dict(session.vocabulary)
    base = LearnerConfig(n_reward=300, reward_moves=50, coupling="mean", n_tables=64)

    def error(config):
        out = [particle_posterior(session, config, seed) for seed in range(2)]  # one compilation per config
        return np.mean([max(_tv(exact["task"], o["task"]),
                            0.5 * np.abs(np.asarray(exact["profiles"]) - o["profiles"]).sum()) for o in out])

    new = error(base)
    old = error(dataclasses.replace(base, reward_scoring="plugin", prior_proposals=0.0))
    assert new < 0.05
    assert new <= old + 0.02


# ---------------------------------------------------------------------------------------------
# Sessions no teacher could produce


def _contradicting_session(epsilon):
    task = chain(5)
    vocab, _ = default_vocabulary(task.action_names, 1)
    g = [vocab.index(u) for u in ("ok", "error", "right")]
    return Session(task, vocab, epsilon, None, states=[2, 2, 2], actions=[0, 0, 0], utterances=g)


def test_particle_replay_refuses_an_impossible_session():
    with pytest.raises(ValueError, match=r"particle posterior: step 2 .* probability zero under every particle"):
        particle_posterior(_contradicting_session(0.0), LearnerConfig(n_reward=50))


@settings(max_examples=12, deadline=None)
@given(steps=st.lists(st.tuples(st.integers(0, 4), st.integers(0, 2), st.integers(0, 6)), min_size=5, max_size=5),
       epsilon=st.sampled_from([0.0, 0.1]))
def test_replay_is_finite_or_refused(steps, epsilon):
    """Either method: a finite distribution and evidence, or a refusal; the particles refuse whatever the exact
    method refuses (nothing can be finite where every hypothesis gives probability zero)."""
    task = chain(5)
    vocab, _ = default_vocabulary(task.action_names, 1)
    x, a, g = (list(v) for v in zip(*steps))
    session = Session(task, vocab, epsilon, None, states=x, actions=a, utterances=g)
    results = {}
    for method in ("exact", "particles"):
        try:
            if method == "exact":
                out = _exact(session).as_dict(vocab)
            else:
                out = particle_posterior(session, LearnerConfig(n_reward=40, n_unknown=1), seed=0)
        except ValueError as err:
            assert "probability zero" in str(err) and "\n" not in str(err)
            results[method] = None
            continue
        text = json.dumps(out, allow_nan=False)  # no NaN, no Infinity
        assert math.isfinite(out["log_evidence"])
        assert sum(out["task"].values()) == pytest.approx(1.0, abs=1e-4)
        assert sum(out["profiles"]) == pytest.approx(1.0, abs=1e-4)
        results[method] = text
    if epsilon > 0:
        assert results["exact"] is not None and results["particles"] is not None
    if results["exact"] is None:
        assert results["particles"] is None


def test_a_noiseless_learner_taught_by_a_noisy_teacher_drops_nothing_and_carries_no_nan():
    """A learner told epsilon = 0, a teacher at 0.5: the noise floor explains the contradictions as noise."""
    config = RunConfig(learner=LearnerConfig(n_reward=16, reward_moves=4, n_tables=16, n_unknown=1, epsilon=0.0),
                       steps=15, teacher_epsilon=0.5, batch_runs=1)  # one run a group: batching is not what is tested
    metrics, _, info = run_batch(make_runner(chain(5), config), 0, [0, 1], pure_mixture(3))
    assert not info["impossible"].any()
    for name, value in metrics.items():
        assert np.all(np.isfinite(value)), name
    assert np.all(np.isfinite(info["log_predictive"]))


def test_a_noiseless_teacher_is_learned():
    """epsilon 0, learner and teacher, every profile: no step dropped, every run solved (before the noise floor the
    particles froze at the first answer none of them explained: 199 of 200 steps dropped on the chain)."""
    config = RunConfig(learner=LearnerConfig(n_reward=100, reward_moves=10, epsilon=0.0), steps=30,
                       teacher_epsilon=0.0, batch_runs=1)  # the two runs alone (the default groups 4 here)
    runner = make_runner(chain(5), config)
    for profile in range(1, 9):
        metrics, _, info = run_batch(runner, 0, [0, 1], pure_mixture(profile))
        assert not info["impossible"].any(), profile
        assert np.all(metrics["policy_loss"][:, -1] < 0.01), profile


def _brute_unexplained(session, pure: bool):
    """The first step no hypothesis explains without noise with the steps before it, under any pure profile (or,
    ``pure`` False, any interior mixture) and any table, by the likelihood itself on every (hypothesis, mixture,
    table) at once; -1."""
    task, vocab = session.task, session.vocabulary
    q, _ = value_iteration(task.mdp, task.reward(task.all_hypotheses()), max_iters=80)
    mixtures = np.stack([pure_mixture(k) for k in range(1, 9)]) if pure else np.full((1, 8), 1 / 8)
    tables = np.asarray(list(itertools.product(range(vocab.num_meanings), repeat=vocab.num_unknown)))
    possible = np.ones((q.shape[0], len(mixtures), len(tables)), bool)  # [H, M, T]: every step so far explained
    for t in range(session.num_steps):
        log_lik = observation_log_likelihood(vocab, q[:, None, None, session.states[t]], session.actions[t],
                                             session.utterances[t], mixtures[None, :, None],
                                             tables[None, None], 0.0)
        possible &= np.asarray(log_lik) > -np.inf
        if not possible.any():
            return t
    return -1


@settings(max_examples=8, deadline=None)
@given(steps=st.lists(st.tuples(st.integers(0, 2), st.integers(0, 2), st.integers(0, 6)), min_size=1, max_size=4),
       pure=st.booleans())
def test_unexplained_step_equals_the_enumeration(steps, pure):
    """``unexplained_step`` on every hypothesis of a 3-state chain, against the likelihood over every profile (or
    mixture) and table."""
    task = chain(3)
    vocab, _ = default_vocabulary(task.action_names, 1)
    x, a, g = (np.asarray(v, np.int32) for v in zip(*steps))
    session = Session(task, vocab, 0.0, None, states=x, actions=a, utterances=g)
    spec = resolve(task, LearnerConfig(n_reward=3, n_unknown=1, epsilon=0.0,
                                       mixture_prior="pure" if pure else "dirichlet"))
    q, _ = value_iteration(task.mdp, task.reward(task.all_hypotheses()), max_iters=80)
    found = unexplained_step(spec, q, jnp.ones(q.shape[0]), jnp.asarray(x), jnp.asarray(a), jnp.asarray(g))
    assert int(found) == _brute_unexplained(session, pure)


# ---------------------------------------------------------------------------------------------
# Learners that know more


def _conditional(posterior, profile=None, table=None):
    """The exact task marginal given the profile and/or the table."""
    log_p = posterior.log_posterior.copy()  # [H, 8, T]
    if profile is not None:
        log_p[:, np.arange(8) != profile - 1, :] = -np.inf
    if table is not None:
        log_p[:, :, ~np.all(posterior.tables == np.asarray(table), axis=1)] = -np.inf
    p = np.exp(log_p - np.logaddexp.reduce(log_p, axis=None))
    return p.sum(axis=(1, 2)), p.sum(axis=(0, 2))


@pytest.mark.parametrize("known, coupling", [(("profile",), "mean"), (("words",), "auto"), (("profile", "words"), "auto")])
def test_known_learners_match_the_exact_conditional(known, coupling):
    """``auto`` is the joint coupling here; ``mean`` the profile-table pairs with the marginal scoring. The
    particle marginals averaged over four learner seeds (one seed's Monte Carlo error on this even split of two
    goals reaches 0.065 in total variation: 0.002-0.065 over eight seeds)."""
    task, profile = chain(5), 5
    vocab, table = default_vocabulary(task.action_names, 2)
    session = _session(task, profile, 2, 25, key=11)
    posterior = _exact(session)
    task_given, profiles_given = _conditional(posterior, profile if "profile" in known else None,
                                              table if "words" in known else None)
    config = LearnerConfig(n_reward=300, reward_moves=60, n_unknown=2, max_steps=25, coupling=coupling,
                           known_table=tuple(int(f) for f in table) if "words" in known else None)
    learner = make_learner(task, config)
    profiles = jnp.asarray(pure_mixture(profile) > 0) if "profile" in known else None
    step = jax.jit(learner.step)
    approx, mixtures = [], []
    for seed in range(0, 4000, 1000):
        state = learner.init(jax.random.key(seed), profiles)
        for t in range(session.num_steps):
            state, _ = step(jax.random.key(seed + t + 1), state, int(session.states[t]), int(session.actions[t]),
                            int(session.utterances[t]))
        assert np.all(np.isfinite(np.asarray(state.profile_emission)))
        weights = np.asarray(learner.slot_weights(state))
        approx.append(np.bincount(np.asarray(state.rewards.hypotheses.goal), weights=weights, minlength=5))
        mixtures.append(np.asarray(learner.mixture_mean(state)))
        if "profile" in known:
            assert mixtures[-1][profile - 1] == pytest.approx(1.0)
        if "words" in known:
            np.testing.assert_allclose(np.asarray(learner.meaning_marginals(state)),
                                       np.eye(vocab.num_meanings)[table], atol=1e-6)
    assert 0.5 * np.abs(np.mean(approx, axis=0) - task_given).sum() < 0.05
    if "profile" not in known:
        assert 0.5 * np.abs(np.mean(mixtures, axis=0) - profiles_given).sum() < 0.05


# ---------------------------------------------------------------------------------------------
# The diagnosis


def test_session_log_likelihood_by_hand():
    """Chain 5, goal 4, profile 6 (CORRECT after a correct action, an action name after a wrong one)."""
    task = chain(5)
    vocab, _ = default_vocabulary(task.action_names, 1)
    u, eps = vocab.num_utterances, 0.1
    ok, right = vocab.index("ok"), vocab.index("right")
    # step 1: right at 1 is correct -> "ok" (its only synonym: the unknown word means left);
    # step 2: left at 1 is wrong -> the name of the one optimal action, "right"
    p1 = (1 - eps) + eps / u
    p2 = (1 - eps) + eps / u
    got = session_log_likelihood(task, vocab, [1, 1], [1, 0], [ok, right], task.hypothesis(4), pure_mixture(6),
                                 [0], eps)
    assert got == pytest.approx(math.log(p1) + math.log(p2), abs=1e-5)
    # the word means "right" too: "right" has two synonyms, so half its mass goes to the word
    halved = session_log_likelihood(task, vocab, [1, 1], [1, 0], [ok, right], task.hypothesis(4),
                                    pure_mixture(6), [1], eps)
    assert halved == pytest.approx(math.log(p1) + math.log((1 - eps) / 2 + eps / u), abs=1e-5)


def _edit_chunk(folder, **arrays):
    import glob

    (path,) = glob.glob(str(folder / "chunks" / "*.npz"))
    with np.load(path) as chunk:
        data = dict(chunk)
    data.update(arrays)
    np.savez(path, **data)


def test_diagnosis_tells_a_lock_in_from_an_ambiguity(tmp_path):
    from birl_jax.experiment import run_key, true_hypothesis
    from birl_jax.sweep import run_sweep

    task = chain(5)
    config = RunConfig(learner=LearnerConfig(n_reward=20, reward_moves=4, n_unknown=1), steps=12,
                       known=("profile", "words"), batch_runs=1)  # the diagnosis of a baseline that knows the protocol
    out = tmp_path / "s"
    run_sweep(task, config, [3], ["active"], runs=1, seed=0, out=str(out))
    # --known is recorded, and a resumed sweep of it compares equal to the stored configuration
    conditions = json.loads((out / "conditions.json").read_text())
    stored = json.loads((out / "config.json").read_text())
    assert conditions == [{"profile": 3, "strategy": "active", "known": ["profile", "words"]}]
    assert stored["run_config"]["known"] == ["profile", "words"]
    assert stored["run_config"]["learner"]["known_table"] == [0]
    run_sweep(task, config, [3], ["active"], runs=1, seed=0, out=str(out), resume=True)
    truth = int(true_hypothesis(task, run_key(0, 0)).goal)
    wrong = (truth + 2) % 5
    # A belief in another goal on this very session: the truth scores higher, a lock-in.
    _edit_chunk(out, info_final_task_goal=np.array([wrong], np.int32), info_final_profile=np.array([3], np.int32))
    (record,) = diagnose_sweep(str(out), run=0)
    assert record["verdict"] == "inference failure"
    assert record["truth"]["log_lik"] > record["belief"]["log_lik"]
    assert record["truth"]["task"] == str(truth) and record["belief"]["task"] == str(wrong)
    # The same belief on a session its teacher produced (the utterances replaced): the belief scores higher.
    with np.load(next((out / "chunks").glob("*.npz"))) as chunk:
        states, actions = chunk["log_states"][0], chunk["log_actions"][0]
    vocab, _ = default_vocabulary(task.action_names, 1)
    q, _ = value_iteration(task.mdp, task.reward(jax.tree.map(lambda x: x[None], task.hypothesis(wrong))),
                           max_iters=200)
    q = np.asarray(q[0])
    optimal = q >= q.max(-1, keepdims=True) - 1e-4
    best = q.argmax(-1)  # profile 3: name an optimal action after a correct one, "error" after a wrong one
    named = np.array([vocab.index(task.action_names[best[x]]) if optimal[x, a] else vocab.index("error")
                      for x, a in zip(states, actions)], np.int32)
    _edit_chunk(out, log_utterances=named[None])
    (record,) = diagnose_sweep(str(out), run=0)
    assert record["belief"]["log_lik"] >= record["truth"]["log_lik"]
    assert record["verdict"] == "ambiguous"
    with pytest.raises(ValueError, match="--run must be in 0..0"):
        diagnose_sweep(str(out), run=3)
