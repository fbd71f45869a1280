"""The particle learner against the exact posterior, batch invariance, robustness, learning."""

import dataclasses
from types import SimpleNamespace

import jax
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from birl_jax.exact import exact_posterior
from birl_jax.experiment import RunConfig
from birl_jax.language import default_vocabulary
from birl_jax.learner import LearnerConfig, make_learner
from birl_jax.particles import normalize
from birl_jax.replay import particle_posterior
from birl_jax.runner import make_runner, run_batch
from birl_jax.session import simulate_session
from birl_jax.tasks import chain, grid, object_collecting
from birl_jax.teacher import pure_mixture


def _tv(p, q):
    keys = set(p) | set(q)
    return 0.5 * sum(abs(p.get(k, 0.0) - q.get(k, 0.0)) for k in keys)


def _max_error(exact, approx):
    """The largest total variation over the task, profile and word marginals."""
    errors = [_tv(exact["task"], approx["task"]),
              0.5 * np.abs(np.asarray(exact["profiles"]) - np.asarray(approx["profiles"])).sum()]
    errors += [_tv(exact["meanings"][w], approx["meanings"][w]) for w in exact["meanings"]]
    return max(errors)


SESSIONS = [(chain(5), 3, 2, 30), (grid(3), 5, 1, 30), (grid(3), 1, 1, 15), (chain(5), 8, 2, 20)]


def _session(task, profile, n_unknown, steps, epsilon=0.1):
    vocab, table = default_vocabulary(task.action_names, n_unknown)
    return simulate_session(task, vocab, table, pure_mixture(profile), steps=steps,
                            rng_key=jax.random.key(profile), epsilon=epsilon)


# Every session with a noisy teacher; two of them (one per task) with a noiseless one too, where the learner's
# noise floor stands in for the exact zeros (a noiseless case of every session took 41 s more of the suite).
CASES = [(*session, 0.1) for session in SESSIONS] + [(*SESSIONS[2], 0.0), (*SESSIONS[3], 0.0)]


@pytest.mark.parametrize("task, profile, n_unknown, steps, epsilon", CASES, ids=lambda v: repr(v))
def test_particle_marginals_match_exact(task, profile, n_unknown, steps, epsilon):
    """The particle learner's task, profile and word marginals and its evidence against exact enumeration."""
    session = _session(task, profile, n_unknown, steps, epsilon)
    exact = exact_posterior(task, session.vocabulary, session.states, session.actions, session.utterances,
                            session.epsilon).as_dict(session.vocabulary)
    approx = particle_posterior(session, LearnerConfig(n_reward=2000, reward_moves=200), seed=0)
    assert _max_error(exact, approx) < 0.05
    # the SMC estimate of the evidence carries Monte Carlo error of about 0.1 nats here
    assert approx["log_evidence"] == pytest.approx(exact["log_evidence"], abs=0.3)


def test_error_falls_as_particles_grow():
    session = _session(grid(3), 1, 1, 15)
    exact = exact_posterior(session.task, session.vocabulary, session.states, session.actions,
                            session.utterances, session.epsilon).as_dict(session.vocabulary)

    def mean_error(n):
        config = LearnerConfig(n_reward=n, reward_moves=max(1, n // 4))
        return np.mean([_max_error(exact, particle_posterior(session, config, seed)) for seed in range(3)])

    small, large = mean_error(8), mean_error(1000)
    assert large < small
    assert large < 0.05


def test_mean_coupling_is_close_to_exact():
    session = _session(chain(5), 3, 2, 30)
    exact = exact_posterior(session.task, session.vocabulary, session.states, session.actions,
                            session.utterances, session.epsilon).as_dict(session.vocabulary)
    approx = particle_posterior(session, LearnerConfig(n_reward=300, reward_moves=50, coupling="mean",
                                                       n_tables=64), seed=0)
    assert _tv(exact["task"], approx["task"]) < 0.05
    assert 0.5 * np.abs(np.asarray(exact["profiles"]) - approx["profiles"]).sum() < 0.05


SMALL = RunConfig(learner=LearnerConfig(n_reward=30, reward_moves=8, n_tables=32, n_unknown=3), steps=6)


def test_a_run_in_a_batch_equals_the_run_alone():
    """Bit for bit: runs go through in groups of a fixed width, so neither neighbours nor padding matter.

    (One program shape, so one compilation; several groups per program are checked by the sweep tests.)
    """
    task = object_collecting(size=3, n_classes=2)
    runner = make_runner(task, dataclasses.replace(SMALL, batch_runs=4))
    batch, batch_log, _ = run_batch(runner, 5, np.arange(4), pure_mixture(3))
    alone, alone_log, _ = run_batch(runner, 5, [3], pure_mixture(3))  # padded with copies of itself
    shuffled = run_batch(runner, 5, [2, 3, 0], pure_mixture(3)).metrics
    for name in batch:
        assert batch[name].shape == (4, SMALL.steps + 1)
        np.testing.assert_array_equal(batch[name][3], alone[name][0])
        np.testing.assert_array_equal(batch[name][[2, 3, 0]], shuffled[name])
    for b, a in zip(batch_log, alone_log):
        np.testing.assert_array_equal(b[3], a[0])
    again = run_batch(runner, 5, np.arange(4), pure_mixture(3)).metrics
    for name in batch:
        np.testing.assert_array_equal(batch[name], again[name])


# That each scheme runs on the object task with finite metrics is checked by the bit-identity cases
# (tests/test_bit_identity.py: object4_pairs, object3_dirichlet, object3_table2), on any platform.


@settings(max_examples=8)
@given(
    seed=st.integers(0, 10_000),
    steps=st.lists(st.tuples(st.integers(0, 4), st.integers(0, 2), st.integers(0, 7)), min_size=1, max_size=12),
    epsilon=st.just(0.0),  # the hard case (zero-probability utterances); 0.1 runs in every other test
    scheme=st.sampled_from(["history", "table2"]),
)
def test_no_nan_in_weights_on_adversarial_sessions(seed, steps, epsilon, scheme):
    task = chain(5)
    config = LearnerConfig(n_reward=16, reward_moves=4, n_tables=16, n_unknown=2, max_steps=12,
                           epsilon=epsilon, scheme=scheme, mixture_prior="dirichlet", n_mixture=16)
    learner = _cached_learner(task, config)
    state = learner.init(jax.random.key(seed))
    for t, (x, a, g) in enumerate(steps):
        state, info = learner.step_jit(jax.random.key(t), state, x, a, g)
    for log_w in (state.rewards.log_weights, state.mixtures.log_weights, state.tables.log_weights):
        w = np.exp(np.asarray(normalize(log_w)))
        assert np.all(np.isfinite(w)) and abs(w.sum() - 1) < 1e-4
    assert np.all(np.isfinite(np.asarray(learner.mixture_mean(state))))
    assert np.all(np.isfinite(np.asarray(learner.meaning_marginals(state))))


_LEARNERS = {}


def _cached_learner(task, config):
    """The learner with jitted init/step, built once per config (hypothesis calls the test many times)."""
    if config not in _LEARNERS:
        learner = make_learner(task, config)
        _LEARNERS[config] = SimpleNamespace(init=jax.jit(learner.init), step_jit=jax.jit(learner.step),
                                            mixture_mean=learner.mixture_mean,
                                            meaning_marginals=learner.meaning_marginals)
    return _LEARNERS[config]


def test_config_validation_names_the_field():
    with pytest.raises(ValueError, match="LearnerConfig.scheme must be one of history, table2"):
        make_learner(chain(5), LearnerConfig(scheme="magic"))
    with pytest.raises(ValueError, match="LearnerConfig.n_reward must be an integer >= 1"):
        make_learner(chain(5), LearnerConfig(n_reward=0))
    with pytest.raises(ValueError, match="coupling 'joint' needs mixture_prior 'pure'"):
        make_learner(chain(5), LearnerConfig(coupling="joint", mixture_prior="dirichlet"))
    with pytest.raises(ValueError, match="RunConfig.strategy must be one of active, random"):
        make_runner(chain(5), RunConfig(strategy="clever"))


@pytest.mark.slow
@pytest.mark.parametrize("profile", [3, 5])
def test_learning_happens_on_the_object_task(profile):
    task = object_collecting(size=4)
    config = RunConfig(learner=LearnerConfig(n_reward=200, reward_moves=50), steps=100)
    metrics = run_batch(make_runner(task, config), 0, np.arange(4), pure_mixture(profile)).metrics
    loss = np.asarray(metrics["policy_loss"])
    weight = np.asarray(metrics["true_profile_weight"])
    symbols = np.asarray(metrics["identifiable_symbols_correct"])
    # Most runs learn; a task with nothing to collect (1 draw in 8) under a teacher silent after
    # correct actions can lock into "every action is wrong, silence means wrong" (docs/notes).
    assert np.mean(loss[:, -1] < 0.01) >= 0.5
    assert loss[:, -1].mean() < loss[:, 0].mean()
    assert np.mean(weight[:, -1] > 0.8) >= 0.5 and np.median(weight[:, -1]) > np.median(weight[:, 0])
    assert symbols[:, -1].mean() > symbols[:, 0].mean()
