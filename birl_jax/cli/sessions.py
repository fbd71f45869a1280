"""``solve``, ``simulate``, ``replay`` and ``fit``: a task alone, then a session log written, read and fitted."""

from __future__ import annotations

import json
import sys

from birl_jax.cli.learning import add_learning_options, run_config
from birl_jax.cli.options import (
    Command,
    UsageError,
    add_task_options,
    config_from,
    non_negative_int,
    output_file,
    parse_list,
    positive_int,
    resolve,
    seed_int,
    seed_of,
    task_from,
    usage_error,
)
from birl_jax.configs import NUM_PROFILES, FitConfig, TeacherConfig
from birl_jax.progress import working

__all__ = ["register", "replay_particle"]


def _hypothesis(task, label):
    try:
        return task.parse_label(label)
    except ValueError as err:
        raise UsageError(f"--hypothesis: {err}") from None


def _cmd_solve(args) -> int:
    import jax
    import numpy as np

    from birl_jax.mdp import greedy_policy, optimal_action_mask, policy_evaluation, value_iteration

    options = resolve(args)
    task = task_from(options)
    if options["hypothesis"] is not None:
        hypothesis = _hypothesis(task, options["hypothesis"])
    else:
        hypothesis = jax.tree.map(lambda x: x[0], task.sample_hypotheses(jax.random.key(seed_of(options)), 1))
    R = task.reward(hypothesis)
    Q, residual = value_iteration(task.mdp, R, max_iters=options["max_iters"], tol=options["tol"])
    V, mask = np.asarray(Q.max(-1)), np.asarray(optimal_action_mask(Q))
    V_greedy = np.asarray(policy_evaluation(task.mdp, R, greedy_policy(Q)))
    print(f"task {task!r}: {task.num_states} states, {task.num_actions} actions")
    print(f"hypothesis: {task.label(hypothesis)}")
    print(f"Bellman residual: {float(residual):.2e}")
    print(f"optimal values: min {V.min():.4f}  mean {V.mean():.4f}  max {V.max():.4f}")
    print(f"greedy policy, evaluated exactly: mean value {V_greedy.mean():.4f} "
          f"(value iteration's error {np.abs(V - V_greedy).max():.1e})")
    print(f"states with tied optimal actions: {int((mask.sum(-1) > 1).sum())}")
    best = np.argsort(-V)[: options["top"]]
    print(f"top {len(best)} states:")
    for s in best:
        parts = " ".join(f"{k}={v}" for k, v in task.decode_state(int(s)).items())
        actions = ",".join(n for n, m in zip(task.action_names, mask[s]) if m)
        print(f"  state {int(s):5d} ({parts}): V={V[s]:.4f} optimal={actions}")
    return 0


def _parse_mixture(text: str):
    import numpy as np

    try:
        weights = np.asarray([float(w) for w in text.split(",")])
    except ValueError:
        raise UsageError(f"--mixture: expected 8 comma-separated weights, got {text!r}") from None
    if weights.shape != (NUM_PROFILES,) or not np.all(np.isfinite(weights)) or np.any(weights < 0) \
            or weights.sum() <= 0:
        raise UsageError(f"--mixture: expected 8 finite non-negative comma-separated weights, got {text!r}")
    return weights / weights.sum()


def _teacher_mixture(options: dict):
    from birl_jax.teacher import pure_mixture

    if options["mixture"] is not None and options["profile"] is not None:
        raise UsageError("--profile and --mixture are exclusive: give one")
    if options["mixture"] is not None:
        return _parse_mixture(options["mixture"])
    return pure_mixture(3 if options["profile"] is None else options["profile"])


def _cmd_simulate(args) -> int:
    options = resolve(args)
    output_file("--out", options["out"])
    teacher = config_from(TeacherConfig, options)
    if options["eta"] is not None and not options["eta"] > 0:
        raise UsageError(f"--eta: must be > 0 (omit it for the hard model), got {options['eta']}")
    task = task_from(options)  # the first use of JAX: the values above are checked without it
    mixture = _teacher_mixture(options)
    import jax

    from birl_jax.language import default_vocabulary
    from birl_jax.session import simulate_session, write_session

    hypothesis = None if options["hypothesis"] is None else _hypothesis(task, options["hypothesis"])
    vocabulary, true_table = default_vocabulary(task.action_names, options["unknown"])
    with working(f"simulate: compiling the teacher and drawing {options['steps']} steps on {task!r}"):
        session = simulate_session(
            task, vocabulary, true_table, mixture, steps=options["steps"], rng_key=jax.random.key(seed_of(options)),
            epsilon=teacher.epsilon, eta=options["eta"], hypothesis=hypothesis, teacher_eta=teacher.eta,
        )
    write_session(options["out"], session)
    print(f"wrote {options['out']}: {session.num_steps} steps on {task!r}, truth {session.truth}")
    return 0


def _print_posterior(result: dict, session) -> None:
    truth = session.truth or {}
    ranked = sorted(result["task"].items(), key=lambda kv: -kv[1])
    print(f"log evidence: {result['log_evidence']:.4f}  ({session.num_steps} steps)")
    print("task (top 5):" + (f"  truth {truth['hypothesis']}" if "hypothesis" in truth else ""))
    for label, p in ranked[:5]:
        print(f"  {label:>30s}  {p:.4f}")
    true_profile = truth.get("profile")
    print("profiles:" + (f"  truth {true_profile}" if true_profile else ""))
    print("  " + "  ".join(f"{k + 1}:{p:.3f}" for k, p in enumerate(result["profiles"])))
    print("meanings:")
    for word, dist in result["meanings"].items():
        best = max(dist, key=dist.get)
        true = truth.get("meanings", {}).get(word)
        print(f"  {word!r:>8s} -> {best} ({dist[best]:.3f})" + (f"  truth {true}" if true else ""))


def _read_log(args):
    """``(session, options, learner config or None, seed)``: the flags checked first, then the log read; a log
    ``birl-jax teach`` wrote gives its learner's size and seed as defaults (the header's ``teach``)."""
    from birl_jax.session import SessionLogError, read_session

    given = resolve(args)
    method = given["method"]
    if method not in ("exact", "particles"):
        raise UsageError(f"--method: unknown method {method!r}; allowed: exact, particles")
    config_from(FitConfig, given)  # the flags checked before the log is read
    if method == "particles":
        run_config(given, 1)
    try:
        session = read_session(args.log)
    except SessionLogError as err:
        raise UsageError(str(err)) from None
    taught = session.teach or {}
    options = resolve(args, {"n_reward": taught["n_reward"], **taught.get("learner", {})} if taught else {})
    seed = seed_of(options) if options["seed"] is not None else taught.get("seed", 0)
    config = run_config(options, 1).learner if method == "particles" else None
    return session, options, config, seed


def _fit_of(options: dict, session, method: str, params: str, config, seed: int):
    """The fit of a session for ``fit`` and ``replay --fit`` (usage errors named by flag)."""
    from birl_jax.fit import FitConfig, fit_session

    settings = config_from(FitConfig, options)
    try:
        with working(f"fitting {params} to {session.num_steps} steps by the {method} method (compiling first)"):
            return fit_session(session, params=parse_list(params, "params", str), method=method,
                               settings=settings, config=config, seed=seed)
    except ValueError as err:
        raise usage_error(err, (FitConfig,)) from None


def _posterior(session, method: str, config, seed: int) -> dict:
    if method == "exact":
        from birl_jax.exact import exact_posterior

        try:
            with working(f"enumerating the posterior of {session.num_steps} steps"):
                return exact_posterior(session.task, session.vocabulary, session.states, session.actions,
                                       session.utterances, session.epsilon, session.eta).as_dict(session.vocabulary)
        except ValueError as err:
            raise UsageError(str(err)) from None
    from birl_jax.replay import particle_posterior

    try:
        with working(f"replaying {session.num_steps} steps through the particle learner (compiling first)"):
            return particle_posterior(session, config, seed=seed)
    except ValueError as err:
        raise UsageError(str(err)) from None


def _cmd_replay(args) -> int:
    """``birl-jax replay LOG``: the family whose format the log's header names replays it (a format no family
    writes refused here, naming those that are)."""
    from birl_jax.families import family_of_log, log_format, log_formats

    found, known = log_format(args.log), log_formats()
    if isinstance(found, str) and found not in known:
        raise UsageError(f"{args.log}:1: format: {found!r} is no session log's format (allowed: "
                         f"{', '.join(map(repr, known))})")
    return family_of_log(args.log).commands().replay(args)


def replay_particle(args) -> int:
    """``replay`` of a particle session log: the posterior after its steps (exact or particles), ``--fit``."""
    import dataclasses

    session, options, config, seed = _read_log(args)
    method = options["method"]
    fitted = None
    if args.fit:
        report = _fit_of(options, session, method, options["fit_params"], config, seed)
        fitted = report.as_dict()
        session = dataclasses.replace(session, epsilon=report.epsilon, eta=report.eta)
    result = _posterior(session, method, config, seed)
    if not args.all_tasks:
        result["task"] = {label: p for label, p in result["task"].items() if p > 0}
    if fitted is not None:
        result["fitted"] = fitted
    if args.json:
        print(json.dumps(result, allow_nan=False))
        return 0
    if fitted is not None:
        print(f"fitted first ({method}): {', '.join(f'{k} = {fitted[k]:.4g}' for k in fitted['params'])}")
    _print_posterior(result, session)
    return 0


def _print_fit(report, session, log: str, method: str) -> None:
    result = report.as_dict()
    print(f"birl-jax fit: {log} ({session.num_steps} steps, {method}), {report.iterations} iterations"
          + ("" if report.converged else " (the step limit: not converged)"))
    for name in ("epsilon", "eta"):
        value = getattr(report, name)  # NaN where the fit diverged (None in the JSON)
        if value is None:
            print(f"  {name}: the hard model")
            continue
        fitted = name in report.params
        interval, stderr = result["interval"].get(name), result["stderr"].get(name)
        detail = "" if not fitted else (f"  95 % [{interval[0]:.4g}, {interval[1]:.4g}], stderr {stderr:.3g}"
                                        if interval else "  (curvature not positive: no interval)")
        truth = (session.truth or {}).get(name)
        print(f"  {name}: {value:.4g}" + ("" if fitted else " (the log's, not fitted)") + detail
              + (f"  truth {truth:g}" if truth is not None else ""))
    print(f"  log evidence: {report.log_evidence_start:.4f} at the start, {report.log_evidence:.4f} at the end")


def _cmd_fit(args) -> int:
    from birl_jax.fit import FIT_METHODS

    method = resolve(args)["method"]
    if method not in FIT_METHODS:
        raise UsageError(f"--method: {method!r} is not allowed; allowed: {', '.join(FIT_METHODS)}")
    session, options, config, seed = _read_log(args)
    report = _fit_of(options, session, method, options["params"], config, seed)
    for warning in report.warnings:
        print(f"birl-jax fit: warning: {warning}", file=sys.stderr)
    if args.json:
        print(json.dumps(report.as_dict(), allow_nan=False))
        return 0
    _print_fit(report, session, args.log, method)
    return 0


def _register_solve(sub) -> None:
    solve = Command(sub, "solve", "solve a task for one hypothesis, print its optimal values", _cmd_solve)
    add_task_options(solve)
    solve.add("--hypothesis", default_text="drawn from the prior", help="a hypothesis label")
    solve.add("--seed", type=seed_int, default=0, help="the seed of the hypothesis drawn")
    solve.add("--max-iters", type=positive_int, default=2000, help="value iteration's backups at most")
    solve.add("--tol", type=float, default=1e-4, help="value iteration's Bellman-residual tolerance")
    solve.add("--top", type=non_negative_int, default=5, help="states printed, by value")


def _register_simulate(sub) -> None:

    simulate = Command(sub, "simulate", "write a simulated session log with its truth", _cmd_simulate)
    add_task_options(simulate, default="chain")
    simulate.add("--profile", type=int, choices=range(1, NUM_PROFILES + 1), default_text="3",
                 help="a pure teacher of this Table I profile")
    simulate.add("--mixture", default_text="none: a pure profile", help="8 comma-separated profile weights")
    simulate.add("--unknown", type=non_negative_int, default=2, help="number of unknown words")
    simulate.add("--steps", type=non_negative_int, default=40, help="interaction steps")
    simulate.add_fields(TeacherConfig)
    simulate.add("--eta", type=float, default_text="none: the hard model",
                 help="the learner's Boltzmann rationality, written in the header")
    simulate.add("--hypothesis", default_text="drawn from the prior", help="the true hypothesis label")
    simulate.add("--seed", type=seed_int, default=0, help="the session's seed")
    simulate.add("--out", required=True, in_file=False,
                 help="the session log to write (JSON Lines)")


def _add_log_options(command: Command) -> None:

    command.parser.add_argument("log", help="a session log (JSON Lines)")
    command.flag("--json", help="print one JSON object")
    command.add("--seed", type=seed_int, default_text="a taught session's own, else 0",
                help="the particle learner's seed")
    command.add_fields(FitConfig)
    add_learning_options(command)


def _register_replay(sub) -> None:
    replay = Command(sub, "replay", "the posterior after a logged session", _cmd_replay)
    replay.add("--method", default="exact", help="exact (enumeration) or particles (the learner)")
    replay.flag("--fit", help="fit the teacher's parameters first (as birl-jax fit, by the same method) and "
                              "replay with the fitted values; the JSON then carries fitted")
    replay.add("--fit-params", default="epsilon", help="what --fit fits: epsilon, eta or epsilon,eta")
    replay.flag("--all-tasks", help="list every task hypothesis, not only those with weight")
    _add_log_options(replay)


def _register_fit(sub) -> None:
    fit = Command(sub, "fit", "fit the teacher's noise epsilon and rationality eta to a session log "
                              "(empirical Bayes: the values that maximise its evidence)", _cmd_fit)
    fit.add("--params", default="epsilon", help="epsilon, eta or epsilon,eta")
    fit.add("--method", default="exact",
            help="exact (enumeration, chain/grid/small tasks) or particles (the learner, any task)")
    _add_log_options(fit)


def register(sub) -> None:
    _register_solve(sub)
    _register_simulate(sub)
    _register_replay(sub)
    _register_fit(sub)
