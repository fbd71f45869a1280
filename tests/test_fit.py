"""Fitting epsilon and eta: the JAX evidence against the NumPy oracle, its gradient, the optimiser, the CLI."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from birl_jax.cli import main
from birl_jax.exact import exact_posterior
from birl_jax.fit import constrain, exact_log_evidence, fit, fit_session, particle_log_evidence, unconstrain
from birl_jax.language import default_vocabulary
from birl_jax.learner import LearnerConfig
from birl_jax.likelihood import utterance_distribution
from birl_jax.mdp import value_iteration
from birl_jax.session import read_session, simulate_session, write_session
from birl_jax.tasks import chain, grid
from birl_jax.teacher import make_teacher, pure_mixture


def _session(task, steps=30, epsilon=0.2, profile=3, teacher_eta=None, seed=0, unknown=2):
    vocabulary, table = default_vocabulary(task.action_names, unknown)
    return simulate_session(task, vocabulary, table, pure_mixture(profile), steps=steps,
                            rng_key=jax.random.key(seed), epsilon=epsilon, teacher_eta=teacher_eta)


def _oracle(session, epsilon, eta=None):
    return exact_posterior(session.task, session.vocabulary, session.states, session.actions, session.utterances,
                           epsilon, eta).log_evidence


@pytest.mark.parametrize("task, eta", [(chain(5), None), (grid(3), 4.0)])
def test_evidence_against_the_numpy_oracle(task, eta):
    session = _session(task, teacher_eta=eta)
    with jax.enable_x64(True):
        evidence = exact_log_evidence(task, session.vocabulary, session.states, session.actions, session.utterances)
        for epsilon in (0.05, 0.2, 0.6):
            np.testing.assert_allclose(float(evidence(epsilon, eta)), _oracle(session, epsilon, eta), rtol=1e-6)
    evidence = exact_log_evidence(task, session.vocabulary, session.states, session.actions, session.utterances)
    assert evidence(0.2, eta).dtype == jnp.float32
    np.testing.assert_allclose(float(evidence(0.2, eta)), _oracle(session, 0.2, eta), rtol=1e-4)


def test_gradient_against_finite_differences():
    session = _session(chain(5), teacher_eta=2.0)
    with jax.enable_x64(True):
        evidence = exact_log_evidence(session.task, session.vocabulary, session.states, session.actions,
                                      session.utterances)
        grad = jax.grad(evidence, argnums=(0, 1))(0.15, 2.0)
        h = 1e-6
        by_difference = ((float(evidence(0.15 + h, 2.0)) - float(evidence(0.15 - h, 2.0))) / (2 * h),
                         (float(evidence(0.15, 2.0 + h)) - float(evidence(0.15, 2.0 - h))) / (2 * h))
        np.testing.assert_allclose([float(g) for g in grad], by_difference, rtol=1e-5)


def test_constrain_inverts_unconstrain():
    params = {"epsilon": 0.07, "eta": 3.5}
    back = constrain(unconstrain(params))
    assert back.keys() == params.keys()
    np.testing.assert_allclose([float(back[k]) for k in params], list(params.values()), rtol=1e-6)


def test_optimiser_finds_the_maximum_of_a_known_curve():
    """A smooth evidence with its maximum at epsilon = 0.23, eta = 4 (a sum of Bernoulli and Poisson-like
    log-likelihoods): Adam on the unconstrained parameters lands on it, and the losses fall."""
    def log_evidence(p):
        e, h = p["epsilon"], p["eta"]
        return 23 * jnp.log(e) + 77 * jnp.log1p(-e) + 40 * jnp.log(h) - 10 * h

    fitted, losses = fit(log_evidence, {"epsilon": 0.5, "eta": 1.0}, steps=600, lr=0.1, tol=1e-6)
    assert fitted["epsilon"] == pytest.approx(0.23, abs=1e-3) and fitted["eta"] == pytest.approx(4.0, rel=1e-3)
    assert losses[-1] < losses[0]


def test_exact_fit_matches_a_grid_search_and_brackets_it():
    """On a 300-step log the fitted epsilon is the maximum of the oracle's evidence over a fine grid, and
    the interval from the curvature contains it, asymmetric as a logit interval is."""
    session = _session(chain(5), steps=200, epsilon=0.1, seed=1)
    report = fit_session(session)
    grid_values = np.linspace(0.05, 0.25, 41)
    best = grid_values[np.argmax([_oracle(session, e) for e in grid_values])]
    assert report.epsilon == pytest.approx(best, abs=5e-3)  # the grid's spacing
    low, high = report.interval["epsilon"]
    assert low < report.epsilon < high and high - report.epsilon > report.epsilon - low
    assert report.log_evidence >= report.log_evidence_start
    assert report.eta is None and report.stderr["epsilon"] > 0


def test_soft_teacher_frequencies_match_the_boltzmann_model():
    task = grid(3)
    goal = task.hypothesis(goal=8)
    vocabulary, table = default_vocabulary(task.action_names, 2)
    for eta in (0.5, 3.0):
        teacher = make_teacher(task, goal, pure_mixture(3), vocabulary, table, 0.1, eta=eta)
        q, _ = value_iteration(task.mdp, task.reward(goal), max_iters=5000, tol=1e-5)
        keys = jax.random.split(jax.random.key(7), 10_000)
        heard = jax.jit(jax.vmap(lambda t, k: jnp.stack([t.respond(k, 0, 1), t.respond(k, 0, 0)]), (None, 0)))(
            teacher, keys)
        for column, action in enumerate((1, 0)):
            frequencies = np.bincount(np.asarray(heard[:, column]), minlength=vocabulary.num_utterances) / keys.shape[0]
            model = np.asarray(utterance_distribution(vocabulary, q[0], action, pure_mixture(3), jnp.asarray(table),
                                                      0.1, eta))
            assert 0.5 * np.abs(frequencies - model).sum() < 0.04  # 10k draws over 8 outcomes: ~0.013 expected
    with pytest.raises(ValueError, match="eta must be None"):
        make_teacher(task, goal, pure_mixture(3), vocabulary, table, 0.1, eta=-1.0)


def test_particle_fit_agrees_with_the_exact_fit():
    """Fisher's identity through the particle learner on a short chain log gives the exact fit's epsilon."""
    session = _session(chain(5), steps=60, epsilon=0.2, seed=2)
    exact = fit_session(session)
    particles = fit_session(session, method="particles", config=LearnerConfig(n_reward=20, n_tables=16),
                            steps=60, refresh=30)
    assert particles.epsilon == pytest.approx(exact.epsilon, abs=0.02)
    assert particles.method == "particles" and particles.iterations == 60
    low, high = particles.interval["epsilon"]
    assert low < particles.epsilon < high
    # The particle estimate of the evidence itself (the same compiled replay) against the exact one.
    evidence = exact_log_evidence(session.task, session.vocabulary, session.states, session.actions,
                                  session.utterances)
    for epsilon in (0.1, 0.3):
        estimate = particle_log_evidence(session, {"epsilon": epsilon}, config=LearnerConfig(n_reward=20, n_tables=16))
        assert estimate == pytest.approx(float(evidence(epsilon)), abs=1.0)


def test_particle_draws_keep_the_profile_and_the_words_together():
    """A teacher who names correct actions and says only the unknown "ba" after wrong ones: profile 3 with
    ba = WRONG and profile 2 with ba = NONE explain the log equally. The fit's posterior draws must keep
    each profile with its reading (drawn apart, the mismatched pairs pull epsilon up: docs/fit.md)."""
    from birl_jax.fit import _learner_config, _posterior_draws, _run_filter
    from birl_jax.mdp import optimal_action_mask
    from birl_jax.session import Session
    from birl_jax.tasks import object_collecting

    task = object_collecting(3)
    vocabulary, _ = default_vocabulary(task.action_names, 2)
    q, _ = value_iteration(task.mdp, task.reward(task.hypothesis((True, False, True), (2, 0, 6))), max_iters=400)
    mask = np.asarray(optimal_action_mask(q))
    rng = np.random.default_rng(0)
    states, actions = rng.integers(0, task.num_states, 40), rng.integers(0, task.num_actions, 40)
    utterances = [vocabulary.index(task.action_names[a] if mask[x, a] else "ba") for x, a in zip(states, actions)]
    session = Session(task, vocabulary, 0.1, None, states, actions, utterances)
    config = _learner_config(session, LearnerConfig(n_reward=60, coupling="mean", reward_scoring="collapsed"))
    posterior = _run_filter(session, config, {"epsilon": 0.1}, seed=0)
    _, profiles, tables = _posterior_draws(session, posterior, 2000, seed=1)
    profile = np.argmax(np.asarray(profiles), axis=1) + 1
    ba = np.asarray(tables)[:, 0]
    wrong, none = vocabulary.meaning_index("WRONG"), vocabulary.meaning_index("NONE")
    assert 0.1 < np.mean(profile == 3) < 0.9 and 0.1 < np.mean(profile == 2) < 0.9  # the posterior is split ...
    assert np.mean(ba[profile == 3] == wrong) > 0.95  # ... and each profile keeps its own reading of "ba"
    assert np.mean(ba[profile == 2] == none) > 0.95


def test_fit_and_replay_commands(tmp_path, capsys):
    log = tmp_path / "soft.jsonl"
    write_session(log, _session(chain(5), steps=40, epsilon=0.1, teacher_eta=2.0, seed=3))
    header = json.loads(log.read_text().splitlines()[0])
    assert header["truth"]["eta"] == 2.0 and header["truth"]["epsilon"] == 0.1 and header["eta"] is None
    assert main(["fit", str(log), "--params", "epsilon,eta", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) >= {"epsilon", "eta", "log_evidence", "stderr", "interval", "iterations"}
    assert out["eta"] > 0 and set(out["interval"]) == {"epsilon", "eta"}
    assert out["interval"]["eta"][0] < out["eta"] < out["interval"]["eta"][1]
    assert main(["fit", str(log)]) == 0
    text = capsys.readouterr().out
    assert "eta: the hard model" in text and "log evidence:" in text
    assert main(["replay", str(log), "--fit", "--json"]) == 0
    replayed = json.loads(capsys.readouterr().out)
    assert replayed["fitted"]["params"] == ["epsilon"] and "task" in replayed
    assert read_session(log).eta is None


@pytest.mark.parametrize("argv, message", [
    (["--params", "epsilon,noise"], "--params: a comma-separated subset of epsilon, eta"),
    (["--params", "epsilon,epsilon"], "each at most once"),
    (["--method", "sampling"], "--method: 'sampling' is not allowed; allowed: exact, particles"),
    (["--lr", "-1"], "--lr must be > 0, got -1.0"),
    (["--tol", "0"], "--tol must be > 0, got 0.0"),
    (["--init-eta", "0"], "--init-eta must be > 0, got 0.0"),
])
def test_bad_fit_flags_are_named(tmp_path, capsys, argv, message):
    log = tmp_path / "log.jsonl"
    write_session(log, _session(chain(5), steps=5))
    assert main(["fit", str(log), *argv]) == 2
    assert message in capsys.readouterr().err


def test_exact_fit_refuses_a_task_it_cannot_enumerate(tmp_path, capsys):
    from birl_jax.tasks import object_collecting

    log = tmp_path / "object.jsonl"
    write_session(log, _session(object_collecting(size=3, n_classes=2), steps=5, unknown=10))
    assert main(["fit", str(log)]) == 2
    assert "use --method particles" in capsys.readouterr().err


def test_a_failed_fit_says_so(tmp_path, capsys):
    """An evidence lower at the end than at the start, and a parameter at its range's edge, are warnings
    (on stderr, and a warnings list in the JSON); a sound fit has none."""
    import json

    from birl_jax.cli import main

    log = tmp_path / "s.jsonl"
    assert main(["simulate", "--task", "chain", "--steps", "30", "--out", str(log)]) == 0
    capsys.readouterr()
    assert main(["fit", str(log), "--lr", "50", "--json"]) == 0
    captured = capsys.readouterr()
    warnings = json.loads(captured.out)["warnings"]
    assert any("ended lower than it started" in w for w in warnings) and "warning:" in captured.err
    assert main(["fit", str(log), "--lr", "1000", "--json"]) == 0  # diverged: said, and NaN is null in the JSON
    captured = capsys.readouterr()
    document = json.loads(captured.out)
    assert document["warnings"][0].startswith("the fit diverged") and document["epsilon"] is None
    assert main(["fit", str(log), "--lr", "1000"]) == 0
    assert "epsilon: nan" in capsys.readouterr().out
    assert main(["fit", str(log), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["warnings"] == []
