"""The ``birl-jax`` command line.

Subcommands:

- ``solve``: solve a task for one hypothesis and print its optimal values.
- ``simulate``: write a simulated session log (with its truth).
- ``replay``: the posterior after a logged session (``--method exact`` or ``particles``).
- ``run``: one learning run on a task, printing its metrics every 20 steps.
- ``sweep``: many runs of several conditions, written chunk by chunk to ``DIR``
  (``--resume`` continues a killed one; several devices or hosts share the runs).
- ``merge``: combine sweeps over disjoint run ranges.
- ``summary``: Markdown tables of a sweep's metrics at chosen steps.
- ``plot``: Figure 2 or 3 of the paper from a sweep's folder.
- ``bench``: the engine's jit micro-benchmarks (whole runs, value iteration, the step piece by piece).
- ``fit``: fit the teacher's noise and rationality to a session log.
- ``teach``: a person teaches the learner, in a web page or the terminal, every step logged.

Every option is validated before any JAX work starts; a bad value exits with
status 2 and a message naming the option and what is allowed.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys

from birl_jax.feedback import NUM_PROFILES
from birl_jax.validation import is_integer, require_integer

__all__ = ["main"]


class UsageError(ValueError):
    """A bad command-line value; printed without a traceback."""


def _cmd_solve(args) -> int:
    import jax
    import numpy as np

    from birl_jax.mdp import greedy_policy, optimal_action_mask, policy_evaluation, value_iteration

    task = _task_from_options(vars(args))
    if args.hypothesis is not None:
        try:
            hypothesis = task.parse_label(args.hypothesis)
        except ValueError as err:
            raise UsageError(f"--hypothesis: {err}") from None
    else:
        hypothesis = jax.tree.map(lambda x: x[0], task.sample_hypotheses(jax.random.key(args.seed), 1))
    R = task.reward(hypothesis)
    Q, residual = value_iteration(task.mdp, R, max_iters=args.max_iters, tol=args.tol)
    V = np.asarray(Q.max(-1))
    mask = np.asarray(optimal_action_mask(Q))
    V_greedy = np.asarray(policy_evaluation(task.mdp, R, greedy_policy(Q)))
    print(f"task {task!r}: {task.num_states} states, {task.num_actions} actions")
    print(f"hypothesis: {task.label(hypothesis)}")
    print(f"Bellman residual: {float(residual):.2e}")
    print(f"optimal values: min {V.min():.4f}  mean {V.mean():.4f}  max {V.max():.4f}")
    print(f"greedy policy, evaluated exactly: mean value {V_greedy.mean():.4f} "
          f"(value iteration's error {np.abs(V - V_greedy).max():.1e})")
    print(f"states with tied optimal actions: {int((mask.sum(-1) > 1).sum())}")
    best = np.argsort(-V)[: args.top]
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
    if weights.shape != (NUM_PROFILES,) or np.any(weights < 0) or weights.sum() <= 0:
        raise UsageError(f"--mixture: expected 8 non-negative comma-separated weights, got {text!r}")
    return weights / weights.sum()


def _cmd_simulate(args) -> int:
    import jax

    from birl_jax.language import default_vocabulary
    from birl_jax.session import simulate_session, write_session
    from birl_jax.teacher import pure_mixture

    task = _task_from_options(vars(args))
    if args.mixture is not None and args.profile is not None:
        raise UsageError("--profile and --mixture are exclusive: give one")
    if args.mixture is not None:
        mixture = _parse_mixture(args.mixture)
    else:
        mixture = pure_mixture(3 if args.profile is None else args.profile)
    if not 0.0 <= args.epsilon <= 1.0:
        raise UsageError(f"--epsilon: must be in [0, 1], got {args.epsilon}")
    if args.eta is not None and not args.eta > 0:
        raise UsageError(f"--eta: must be > 0 (omit it for the hard model), got {args.eta}")
    if args.teacher_eta is not None and not args.teacher_eta > 0:
        raise UsageError(f"--teacher-eta: must be > 0 (omit it for the hard teacher), got {args.teacher_eta}")
    hypothesis = None
    if args.hypothesis is not None:
        try:
            hypothesis = task.parse_label(args.hypothesis)
        except ValueError as err:
            raise UsageError(f"--hypothesis: {err}") from None
    vocabulary, true_table = default_vocabulary(task.action_names, args.unknown)
    session = simulate_session(
        task, vocabulary, true_table, mixture, steps=args.steps, rng_key=jax.random.key(args.seed),
        epsilon=args.epsilon, eta=args.eta, hypothesis=hypothesis, teacher_eta=args.teacher_eta,
    )
    write_session(args.out, session)
    print(f"wrote {args.out}: {session.num_steps} steps on {task!r}, truth {session.truth}")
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


def _fit_of(args, session, method: str, params: str, config, seed: int):
    """The fit of a session for ``fit`` and ``replay --fit`` (usage errors named by flag)."""
    from birl_jax.fit import fit_session

    names = _parse_list(params, "params", str)
    try:
        return fit_session(session, params=names, method=method, steps=args.steps, lr=args.lr, tol=args.tol,
                           init_eta=args.init_eta, config=config, refresh=args.refresh, samples=args.samples,
                           seed=seed)
    except ValueError as err:
        raise UsageError(str(err)) from None


def _taught_defaults(args, session) -> tuple[dict, int]:
    """``(learner option defaults, seed)`` of a replay or fit: a log ``birl-jax teach`` wrote records its learner's
    size and seed (the header's ``teach``), so that its replay is the session's own posterior; flags override."""
    taught = session.teach or {}
    defaults = {"n_reward": taught["n_reward"]} if taught else {}
    return defaults, args.seed if args.seed is not None else taught.get("seed", 0)


def _cmd_fit(args) -> int:
    from birl_jax.fit import FIT_METHODS
    from birl_jax.session import SessionLogError, read_session

    if args.method not in FIT_METHODS:
        raise UsageError(f"--method: {args.method!r} is not allowed; allowed: {', '.join(FIT_METHODS)}")
    if args.method == "particles":  # the flags checked first, before the log is read
        _run_config(_resolve(args, {}), 1, mixture_prior=args.mixture_prior or "pure")
    try:
        session = read_session(args.log)
    except SessionLogError as err:
        raise UsageError(str(err)) from None
    defaults, seed = _taught_defaults(args, session)
    config = _run_config(_resolve(args, defaults), 1, mixture_prior=args.mixture_prior or "pure").learner \
        if args.method == "particles" else None
    report = _fit_of(args, session, args.method, args.params, config, seed=seed)
    result = report.as_dict()
    if args.json:
        print(json.dumps(result, allow_nan=False))
        return 0
    print(f"birl-jax fit: {args.log} ({session.num_steps} steps, {args.method}), {report.iterations} iterations")
    for name in ("epsilon", "eta"):
        value = result[name]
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
    return 0


def _cmd_replay(args) -> int:
    import dataclasses

    from birl_jax.exact import exact_posterior
    from birl_jax.session import SessionLogError, read_session

    if args.method not in ("exact", "particles"):
        raise UsageError(f"--method: unknown method {args.method!r}; allowed: exact, particles")
    if args.method == "particles":  # the flags checked first, before the log is read
        _run_config(_resolve(args, {}), 1, mixture_prior=args.mixture_prior or "pure")
    try:
        session = read_session(args.log)
    except SessionLogError as err:
        raise UsageError(str(err)) from None
    defaults, seed = _taught_defaults(args, session)
    if args.method == "particles":
        config = _run_config(_resolve(args, defaults), 1, mixture_prior=args.mixture_prior or "pure")
    fitted = None
    if args.fit:
        report = _fit_of(args, session, args.method, args.fit_params,
                         config.learner if args.method == "particles" else None, seed=seed)
        fitted = report.as_dict()
        session = dataclasses.replace(session, epsilon=report.epsilon, eta=report.eta)
    if args.method == "exact":
        try:
            posterior = exact_posterior(
                session.task, session.vocabulary, session.states, session.actions, session.utterances,
                session.epsilon, session.eta,
            )
        except ValueError as err:
            raise UsageError(str(err)) from None
        result = posterior.as_dict(session.vocabulary)
    else:
        from birl_jax.replay import particle_posterior

        try:
            result = particle_posterior(session, config.learner, seed=seed)
        except ValueError as err:
            raise UsageError(str(err)) from None
    if fitted is not None:
        result["fitted"] = fitted
    if args.json:
        print(json.dumps(result, allow_nan=False))
    else:
        if fitted is not None:
            shown = ", ".join(f"{k} = {fitted[k]:.4g}" for k in fitted["params"])
            print(f"fitted first ({args.method}): {shown}")
        _print_posterior(result, session)
    return 0


def _learning_options() -> list[tuple[str, str, str, type, str]]:
    """``(flag, target, field, type, help)`` of every config field that carries help text.

    Built from the fields' metadata (``birl_jax.learner.config.option``), so a new
    option is one field there. ``target`` is ``"learner"`` (``LearnerConfig``),
    ``"run"`` (``RunConfig``) or ``"both"``: ``--epsilon`` sets the learner's noise
    and the simulated teacher's.
    """
    import dataclasses

    from birl_jax.experiment import RunConfig
    from birl_jax.learner import LearnerConfig

    options = []
    for target, cls in (("learner", LearnerConfig), ("run", RunConfig)):
        for field in dataclasses.fields(cls):
            if "help" in field.metadata:
                kind = "both" if field.name in _SHARED_WITH_TEACHER else target
                options.append((f"--{field.name.replace('_', '-')}", kind, field.name, field.metadata["type"],
                                field.metadata["help"]))
    return options


_SHARED_WITH_TEACHER = {"epsilon": "teacher_epsilon"}  # learner field -> the RunConfig field it also sets
_OTHER_FILE_KEYS = {"task", "size", "n", "n_classes", "profile", "profiles", "strategy", "strategies", "runs",
                    "steps", "seed", "chunk_runs", "first_run", "repeats"}


def _add_learning_options(parser) -> None:
    for flag, _, field, kind, help_text in _learning_options():
        parser.add_argument(flag, dest=field, type=kind, default=None, help=help_text)
    parser.add_argument("--cpu-devices", dest="cpu_devices", type=_positive_int, default=None,
                        help="on CPU, split the cores into this many JAX devices, so that runs go in parallel "
                             "(default: one per core available)")
    parser.add_argument("--config", default=None, help="a TOML file of these options (flags override it)")


def _file_options(path) -> dict:
    import tomllib

    if path is None:
        return {}
    try:
        with open(path, "rb") as f:
            raw = tomllib.load(f)
    except OSError as err:
        raise UsageError(f"--config: cannot read {path}: {err.strerror}") from None
    except tomllib.TOMLDecodeError as err:
        raise UsageError(f"--config: {path} is not valid TOML: {err}") from None
    options = {key.replace("-", "_"): value for key, value in raw.items()}
    allowed = {field for _, _, field, _, _ in _learning_options()} | _OTHER_FILE_KEYS
    unknown = sorted(set(options) - allowed)
    if unknown:
        raise UsageError(f"--config: unknown option(s) {', '.join(unknown)} in {path}; "
                         f"allowed: {', '.join(sorted(allowed))}")
    return options


def _resolve(args, defaults: dict) -> dict:
    """Defaults, then the TOML file, then the flags given on the command line."""
    resolved = dict(defaults)
    resolved.update(_file_options(getattr(args, "config", None)))
    for key, value in vars(args).items():
        if value is not None and key not in ("config", "handler", "command", "resume", "distributed",
                                                  "cpu_devices"):
            resolved[key] = value
    return resolved


def _run_config(options: dict, steps: int, **learner_overrides):
    import dataclasses

    from birl_jax.experiment import RunConfig
    from birl_jax.learner import LearnerConfig

    learner_fields, run_fields = dict(learner_overrides), {}
    for _, target, field, kind, _ in _learning_options():
        if field in options:
            value = options[field]
            if kind is float and is_integer(value):
                value = float(value)
            if target in ("learner", "both"):
                learner_fields[field] = value
            if target == "run":
                run_fields[field] = value
            if target == "both":
                run_fields[_SHARED_WITH_TEACHER[field]] = value
    try:
        learner = dataclasses.replace(LearnerConfig(), **learner_fields)
        config = RunConfig(learner=learner, steps=steps, **run_fields)
    except (ValueError, TypeError) as err:
        message = re.sub(r"(?:LearnerConfig|RunConfig)\.(\w+)", lambda m: "--" + m.group(1).replace("_", "-"),
                         str(err))
        raise UsageError(message) from None
    return config


def _parse_list(text, field: str, kind, allowed=None) -> list:
    items = text if isinstance(text, list) else str(text).split(",")
    try:
        values = [kind(str(item).strip()) for item in items if str(item).strip()]
    except ValueError:
        raise UsageError(f"--{field}: expected a comma-separated list, got {text!r}") from None
    if not values:
        raise UsageError(f"--{field}: expected at least one value")
    if allowed is not None:
        bad = [v for v in values if v not in allowed]
        if bad:
            raise UsageError(f"--{field}: {bad[0]!r} is not allowed; allowed: {', '.join(map(str, allowed))}")
    return values


def _integer(options: dict, field: str, low: int = 1) -> int:
    return require_integer(f"--{field.replace('_', '-')}:", options.get(field), low=low, error=UsageError)


def _task_from_options(options: dict):
    from birl_jax.tasks import TASK_NAMES, make_task

    name = options.get("task")
    if name not in TASK_NAMES:
        raise UsageError(f"--task: unknown task {name!r}; allowed: {', '.join(TASK_NAMES)}")
    spec = {"name": name}
    for field in ("size", "n", "n_classes"):
        if options.get(field) is not None:
            spec[field] = options[field]
    try:
        return make_task(spec)
    except ValueError as err:
        raise UsageError(str(err)) from None


_PRINTED = ("policy_loss", "true_profile_weight", "symbols_correct", "identifiable_symbols_correct",
            "heard_symbols_correct", "heard_symbols")


def _cmd_run(args) -> int:
    import dataclasses
    import time

    from birl_jax.acquisition import STRATEGIES
    from birl_jax.experiment import make_runner, run_batch
    from birl_jax.teacher import pure_mixture

    options = _resolve(args, {"task": "object_collecting", "profile": 3, "strategy": "active", "steps": 200,
                              "seed": 0, "print_every": 20})
    _use_cpu_devices(args.cpu_devices)  # before anything starts JAX (the task's arrays do)
    task = _task_from_options(options)
    if options["profile"] not in range(1, NUM_PROFILES + 1):
        raise UsageError(f"--profile: must be in 1..8, got {options['profile']!r}")
    if options["strategy"] not in STRATEGIES:
        raise UsageError(f"--strategy: {options['strategy']!r} is not allowed; allowed: {', '.join(STRATEGIES)}")
    steps = _integer(options, "steps")
    every = _integer(options, "print_every")
    config = dataclasses.replace(_run_config(options, steps), strategy=options["strategy"])
    start = time.perf_counter()
    runner = make_runner(task, config)
    metrics = run_batch(runner, options["seed"], [0], pure_mixture(options["profile"]))
    elapsed = time.perf_counter() - start
    print(f"birl-jax run: {task!r}, profile {options['profile']}, {options['strategy']} queries, "
          f"{steps} steps, seed {options['seed']} ({elapsed:.1f} s with compilation)")
    print(f"{'step':>5s}  {'policy loss':>11s}  {'true profile weight':>19s}  {'symbols correct':>15s}  "
          f"{'identifiable correct':>20s}  {'heard: correct/heard':>20s}")
    for t in sorted(set(range(0, steps + 1, every)) | {steps}):
        row = [float(metrics[name][0, t]) for name in _PRINTED]
        heard = f"{row[4]:.0f}/{row[5]:.0f}"
        print(f"{t:5d}  {row[0]:11.4f}  {row[1]:19.3f}  {row[2]:15.0f}  {row[3]:20.0f}  {heard:>20s}")
    if args.plot:
        from birl_jax.plotting import plot_run

        plot_run({name: value[0] for name, value in metrics.items()}, args.plot,
                 title=f"{task.name}, profile {options['profile']}, {options['strategy']}")
        print(f"wrote {args.plot}")
    return 0


def _cmd_sweep(args) -> int:
    from birl_jax.acquisition import STRATEGIES

    options = _resolve(args, {"task": "object_collecting", "profiles": "1,2,3,4,5,6,7,8",
                              "strategies": "active,random", "runs": 16, "steps": 200, "seed": 0, "first_run": 0})
    if options.get("out") is None:
        raise UsageError("--out: the output folder is required")
    profiles = _parse_list(options["profiles"], "profiles", int, range(1, NUM_PROFILES + 1))
    strategies = _parse_list(options["strategies"], "strategies", str, STRATEGIES)
    for field, values in (("profiles", profiles), ("strategies", strategies)):
        if len(set(values)) != len(values):
            raise UsageError(f"--{field}: each value at most once, got {options[field]!r}")
    runs, steps = _integer(options, "runs"), _integer(options, "steps")
    chunk = None if options.get("chunk_runs") is None else _integer(options, "chunk_runs")
    for field in ("seed", "first_run"):
        _integer(options, field, low=0)
    config = _run_config(options, steps)
    _use_cpu_devices(args.cpu_devices)
    _start_distributed(args)
    task = _task_from_options(options)

    import jax

    from birl_jax.progress import Progress
    from birl_jax.sweep import SweepError, run_sweep

    try:
        metrics, _ = run_sweep(task, config, profiles, strategies, runs=runs, seed=options["seed"],
                               out=options["out"], first_run=options["first_run"], chunk_runs=chunk,
                               resume=args.resume, progress=Progress(config.steps))
    except SweepError as err:
        raise UsageError(str(err)) from None
    if jax.process_index() == 0:
        shape = next(iter(metrics.values())).shape
        print(f"wrote {options['out']}/metrics.npz ({shape[0]} conditions x {shape[1]} runs x {shape[2]} steps)")
    return 0


def _use_cpu_devices(count: int | None) -> None:
    """Split the CPU into ``count`` JAX devices (default: one per core this process may use), before JAX starts.

    Independent runs then go in parallel, one per core (XLA's own threading
    does little for the learner's many small operations; measured 1.6x on 2
    cores). Results do not depend on it (a run's bits are the same on any number
    of devices). Left alone where ``XLA_FLAGS`` or ``JAX_NUM_CPU_DEVICES`` set
    the count, or where JAX has already started in this process.
    """
    import os

    if "xla_force_host_platform_device_count" in os.environ.get("XLA_FLAGS", "") or \
            "JAX_NUM_CPU_DEVICES" in os.environ:
        return
    import jax

    try:
        jax.config.update("jax_num_cpu_devices", count or len(os.sched_getaffinity(0)))
    except RuntimeError:
        if count is not None and count != jax.local_device_count("cpu"):
            raise UsageError(f"--cpu-devices: JAX has already started in this process with "
                             f"{jax.local_device_count('cpu')} CPU devices") from None


def _cmd_bench(args) -> int:
    import platform

    options = _resolve(args, {"task": "object_collecting", "steps": 300, "runs": 2, "n_reward": 1000,
                              "repeats": 3})
    steps, runs, repeats = (_integer(options, field) for field in ("steps", "runs", "repeats"))
    if steps < 10:
        raise UsageError(f"--steps: must be an integer >= 10 (the profile is taken at 10 filled), got {steps}")
    config = _run_config(options, steps)
    _use_cpu_devices(args.cpu_devices)
    task = _task_from_options(options)

    import jax

    from birl_jax.bench import (
        profile_step,
        read_bandwidth,
        roof_fraction,
        summary_rows,
        value_iteration_rate,
        whole_runs,
    )

    compile_s, rate = whole_runs(task, config, runs)
    backups = value_iteration_rate(task, config.learner.n_reward, repeats=repeats)
    roof = roof_fraction(task, backups, read_bandwidth(repeats))
    filled = sorted({10, steps // 2, steps})
    profile = profile_step(task, config, filled=filled, repeats=repeats)
    result = {"seed_steps_per_s": rate, "compile_s": compile_s, "vi_backups_per_s": backups, "roof_fraction": roof,
              "pieces": profile[steps], "pieces_by_history": {str(c): profile[c] for c in filled},
              "device": str(jax.devices()[0]), "devices": jax.device_count(), "jax": jax.__version__,
              "machine": platform.machine()}
    if args.json:
        print(json.dumps(result, allow_nan=False))
        return 0
    print(f"birl-jax bench: {task!r}, {config.learner.n_reward} reward particles, {runs} runs x {steps} steps, "
          f"on {jax.device_count()} x {jax.devices()[0]} (jax {jax.__version__})")
    print(f"whole runs: compile {compile_s:.1f} s, steady state {rate:.2f} seed-steps/s")
    print(f"value iteration: {backups / 1e9:.2f} G backups/s, {100 * roof:.0f} % of the memory roof")
    print("the step piece by piece (one run; ms per step; pieces overlap, see birl_jax.bench):")
    print("\n".join(summary_rows(profile)))
    return 0


def _start_distributed(args) -> None:
    """``jax.distributed.initialize`` from the flags (or the cluster's environment with --distributed)."""
    explicit = [args.coordinator, args.num_processes, args.process_id]
    if not args.distributed and all(value is None for value in explicit):
        return
    if not args.distributed and any(value is None for value in explicit):
        raise UsageError("--coordinator, --num-processes and --process-id: give all three "
                         "(or --distributed to read them from the cluster's environment)")
    import jax

    jax.distributed.initialize(coordinator_address=args.coordinator, num_processes=args.num_processes,
                               process_id=args.process_id)


def _cmd_summary(args) -> int:
    from birl_jax.report import (
        SUMMARY_METRICS,
        compare_strategies,
        comparison_table,
        markdown_table,
        summarize,
    )
    from birl_jax.sweep import SweepError, read_sweep

    steps = _parse_list(args.steps, "steps", int)
    strategies = None
    if args.compare is not None:
        strategies = tuple(_parse_list(args.compare, "compare", str))
        if len(strategies) != 2:
            raise UsageError(f"--compare: two comma-separated strategies (e.g. active,random), got {args.compare!r}")
    try:
        metrics, conditions, _ = read_sweep(args.dir, with_config=False)
    except SweepError as err:
        raise UsageError(f"DIR: {err}") from None
    try:
        rows = summarize(metrics, conditions, steps)
    except ValueError as err:
        raise UsageError(f"--steps: {err}") from None
    try:
        comparison = None if strategies is None else compare_strategies(metrics, conditions, strategies)
    except ValueError as err:
        raise UsageError(str(err)) from None
    if args.json:
        document = {"conditions": [{**row, "steps_to_solve": list(row["steps_to_solve"])} for row in rows]}
        if comparison is not None:
            document["comparison"] = {"strategies": list(strategies), "rows": comparison}
        print(json.dumps(_finite(document), allow_nan=False))
        return 0
    titles = {"solved": "solved (policy loss < 0.01), fraction of runs [95 % Wilson interval]",
              "steps_to_solve": "steps to solve (the loss stays < 0.01 from then on)"}
    for metric in ("solved", "steps_to_solve", *[name for name in SUMMARY_METRICS if name in metrics]):
        title = titles.get(metric, f"{metric}, mean ± std")
        print(f"{title}\n\n{markdown_table(rows, metric)}\n")
    if comparison is not None:
        print(f"paired comparison of the steps to solve, {strategies[0]} - {strategies[1]} (run r of each condition "
              f"has the same true task; a run never solved counts as {metrics['policy_loss'].shape[2]}): median "
              f"difference with a 95 % percentile-bootstrap interval (10,000 resamples), Wilcoxon signed-rank "
              f"p-value\n\n{comparison_table(comparison, strategies)}\n")
    return 0


def _finite(value):
    """``value`` with NaN and infinite floats as None, dict keys as strings (for ``json.dumps(allow_nan=False)``)."""
    if isinstance(value, dict):
        return {str(k): _finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _cmd_diagnose(args) -> int:
    from birl_jax.diagnose import diagnose_sweep
    from birl_jax.sweep import SweepError

    try:
        records = diagnose_sweep(args.dir, run=args.run, condition=args.condition)
    except SweepError as err:
        raise UsageError(f"DIR: {err}") from None
    except ValueError as err:
        raise UsageError(str(err)) from None
    counts = {verdict: sum(r["verdict"] == verdict for r in records) for verdict in ("inference failure", "ambiguous")}
    if args.json:
        print(json.dumps({"runs": records, "counts": counts}, allow_nan=False))
        return 0
    picked = args.run is not None or args.condition is not None
    print(f"{len(records)} {'picked' if picked else 'unsolved'} run(s): {counts['inference failure']} inference "
          f"failure(s) (the truth scores higher), {counts['ambiguous']} ambiguous (the belief scores at least as high)")
    if records:
        print("\n| condition | profile | strategy | run | loss | truth (task, profile) | log-lik | "
              "belief (task, profile) | log-lik | verdict |\n|---|---|---|---|---|---|---|---|---|---|")
    for r in records:
        truth, belief = r["truth"], r["belief"]
        print(f"| {r['condition']} | {r['profile']} | {r['strategy']} | {r['run']} | {r['policy_loss']:.3f} | "
              f"{truth['task']}, {truth['profile']} | {truth['log_lik']:.1f} | {belief['task']}, {belief['profile']} | "
              f"{belief['log_lik']:.1f} | {r['verdict']} |")
    return 0


def _cmd_merge(args) -> int:
    from birl_jax.sweep import SweepError, merge_sweeps

    try:
        metrics, conditions, config = merge_sweeps(args.dirs, args.out)
    except SweepError as err:
        raise UsageError(str(err)) from None
    shape = next(iter(metrics.values())).shape
    print(f"wrote {args.out}/metrics.npz ({shape[0]} conditions x {shape[1]} runs "
          f"{config.get('first_run', 0)}..{config.get('first_run', 0) + shape[1] - 1} x {shape[2]} steps)")
    return 0


def _cmd_plot(args) -> int:
    from birl_jax.plotting import BANDS, SYMBOL_PANELS, figure_series, plot_figure
    from birl_jax.sweep import SweepError, read_sweep

    for flag, value, allowed in (("--band", args.band, BANDS), ("--symbols", args.symbols, tuple(SYMBOL_PANELS))):
        if value not in allowed:
            raise UsageError(f"{flag}: {value!r} is not allowed; allowed: {', '.join(allowed)}")
    try:
        metrics, conditions, _ = read_sweep(args.dir, with_config=False)
    except SweepError as err:
        raise UsageError(f"DIR: {err}") from None
    profile = conditions[0]["profile"] if args.profile is None else args.profile
    try:  # the symbol counts' upper bound, where the sweep recorded it
        with open(f"{args.dir}/config.json") as f:
            n_unknown = json.load(f)["run_config"]["learner"]["n_unknown"]
    except (OSError, ValueError, KeyError, TypeError):
        n_unknown = None
    try:
        series = figure_series(metrics, conditions, figure=args.figure, profile=profile, strategy=args.strategy,
                               band_kind=args.band, symbols=args.symbols, n_unknown=n_unknown)
    except ValueError as err:
        raise UsageError(str(err)) from None
    runs = next(iter(metrics.values())).shape[1]
    shown = ", ".join(series) if args.figure == 3 else next(iter(series))
    spread = {"clip": "mean ± std, clipped to the metric's range", "std": "mean ± std", "sem": "mean ± s.e.m.",
              "iqr": "median and interquartile range"}[args.band]
    plot_figure(series, args.out, symbols=args.symbols,
                title=f"Figure {args.figure}: profile {profile}, {shown}, {runs} runs ({spread})")
    print(f"wrote {args.out}")
    return 0


_TEACH_DEFAULTS = {"task": "object_collecting", "size": 4, "strategy": "active", "n_reward": 200, "max_steps": 200,
                   "seed": 0}


def _use_compilation_cache() -> None:
    """JAX's persistent compilation cache for ``teach`` (unless ``JAX_COMPILATION_CACHE_DIR`` names one), so
    that a person's second session starts in seconds: ``$XDG_CACHE_HOME/birl_jax/jax`` (``~/.cache``)."""
    import os

    import jax

    if os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    jax.config.update("jax_compilation_cache_dir", os.path.join(base, "birl_jax", "jax"))


def _new_log_name(stem: str) -> str:
    """``STEM.jsonl``, or ``STEM-2.jsonl``, ... if taken (two sessions started in the same second)."""
    import os

    name, n = f"{stem}.jsonl", 1
    while os.path.exists(name):
        n += 1
        name = f"{stem}-{n}.jsonl"
    return name


def _cmd_teach(args) -> int:
    import os
    import time

    from birl_jax.language import UNKNOWN_WORDS
    from birl_jax.session import SessionLogError
    from birl_jax.teach import TeachOptions, TeachSession

    if args.ui not in ("web", "terminal"):
        raise UsageError(f"--ui: {args.ui!r} is not allowed; allowed: web, terminal")
    if not 0 <= args.port <= 65535:
        raise UsageError(f"--port: must be in 0..65535 (0: any free port), got {args.port}")
    words = None if args.words is None else tuple(w.strip() for w in args.words.split(","))
    given = {"task": args.task, "size": args.size, "words": words, "strategy": args.strategy,
             "n_reward": args.n_reward, "max_steps": args.max_steps, "seed": args.seed}
    try:
        if args.resume is not None:
            if args.log is not None and os.path.abspath(args.log) != os.path.abspath(args.resume):
                raise UsageError(f"--log: {args.log} is not the file --resume continues ({args.resume}); "
                                 "omit --log or name the same file")
            session = TeachSession.resume(args.resume, given)
        else:
            options = {name: _TEACH_DEFAULTS[name] if value is None else value
                       for name, value in given.items() if name != "words"}
            task = {"name": options["task"], "size": options["size"]}
            teach_options = TeachOptions(task=task, words=UNKNOWN_WORDS if words is None else words,
                                         strategy=options["strategy"], n_reward=options["n_reward"],
                                         max_steps=options["max_steps"], seed=options["seed"])
            log = args.log or _new_log_name(time.strftime("session-%Y%m%d-%H%M%S"))
            session = TeachSession.start(teach_options, log)
    except (ValueError, FileExistsError, SessionLogError) as err:
        raise UsageError(str(err)) from None
    _use_compilation_cache()
    if args.ui == "terminal":
        from birl_jax.teach.terminal import run_terminal

        return run_terminal(session)
    from birl_jax.teach.terminal import print_summary
    from birl_jax.teach.web import serve

    try:
        result = serve(session, host=args.host, port=args.port, announce=lambda text: print(text, flush=True))
    except OSError as err:
        raise UsageError(str(err)) from None
    if result is None:  # interrupted (Ctrl-C): every answered step is in the log already
        result = session.done("the server was interrupted") if session.ready else {"log": session.log_path}
    if "summary" in result:
        print_summary(result, lambda text="": print(text, flush=True))
    return 0


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {text}")
    return value


def _non_negative_int(text: str) -> int:
    value = int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be an integer >= 0, got {text}")
    return value


def _add_task_options(parser, default) -> None:
    parser.add_argument("--task", default=default, help="chain, grid or object_collecting")
    parser.add_argument("--size", type=_positive_int, default=None, help="grid side (grid, object task)")
    parser.add_argument("--n", type=_positive_int, default=None, help="chain length")
    parser.add_argument("--n-classes", dest="n_classes", type=_positive_int, default=None,
                        help="object classes (object task)")


def _add_solve_command(sub) -> None:
    solve = sub.add_parser("solve", help="solve a task for one hypothesis, print its optimal values")
    _add_task_options(solve, "object_collecting")
    solve.add_argument("--hypothesis", default=None, help="a hypothesis label; default: drawn from the prior")
    solve.add_argument("--seed", type=_non_negative_int, default=0)
    solve.add_argument("--max-iters", dest="max_iters", type=_positive_int, default=2000)
    solve.add_argument("--tol", type=float, default=1e-4)
    solve.add_argument("--top", type=_non_negative_int, default=5)
    solve.set_defaults(handler=_cmd_solve)


def _add_simulate_command(sub) -> None:
    simulate = sub.add_parser("simulate", help="write a simulated session log with its truth")
    _add_task_options(simulate, "chain")
    simulate.add_argument("--profile", type=int, choices=range(1, NUM_PROFILES + 1), default=None,
                          help="a pure teacher of this Table I profile (default 3)")
    simulate.add_argument("--mixture", default=None, help="8 comma-separated profile weights")
    simulate.add_argument("--unknown", type=_non_negative_int, default=2, help="number of unknown words")
    simulate.add_argument("--steps", type=_non_negative_int, default=40)
    simulate.add_argument("--epsilon", type=float, default=0.1, help="perceptual noise in [0, 1]")
    simulate.add_argument("--eta", type=float, default=None,
                          help="the learner's Boltzmann rationality written in the header (default: hard model)")
    simulate.add_argument("--teacher-eta", dest="teacher_eta", type=float, default=None,
                          help="a soft teacher: it judges and names actions with the Boltzmann model of this "
                               "rationality (recorded in the header's truth; default: the hard teacher)")
    simulate.add_argument("--hypothesis", default=None, help="the true hypothesis label (default: drawn)")
    simulate.add_argument("--seed", type=_non_negative_int, default=0)
    simulate.add_argument("--out", required=True, help="the session log to write (JSON Lines)")
    simulate.set_defaults(handler=_cmd_simulate)


def _add_replay_command(sub) -> None:
    replay = sub.add_parser("replay", help="the posterior after a logged session")
    replay.add_argument("log", help="a session log (JSON Lines)")
    replay.add_argument("--method", default="exact", help="exact (enumeration) or particles (the learner)")
    replay.add_argument("--json", action="store_true", help="print one JSON object")
    replay.add_argument("--seed", type=_non_negative_int, default=None,
                        help="the particle learner's seed (default: a taught session's own, else 0)")
    replay.add_argument("--fit", action="store_true",
                        help="fit the teacher's parameters first (as birl-jax fit, by the same method) and replay "
                             "with the fitted values; the JSON then carries fitted")
    replay.add_argument("--fit-params", dest="fit_params", default="epsilon",
                        help="what --fit fits: epsilon, eta or epsilon,eta (default epsilon)")
    _add_fit_options(replay)
    _add_learning_options(replay)
    replay.set_defaults(handler=_cmd_replay)


def _add_fit_options(parser) -> None:
    parser.add_argument("--steps", type=_positive_int, default=200, help="optimiser steps at most (default 200)")
    parser.add_argument("--lr", type=float, default=0.05, help="Adam's learning rate, decayed along a cosine "
                                                               "(default 0.05)")
    parser.add_argument("--tol", type=float, default=None,
                        help="stop below this gradient max-norm (exact, default 1e-4) or move per learner rerun "
                             "(particles, default 1e-3), in the unconstrained space")
    parser.add_argument("--init-eta", dest="init_eta", type=float, default=1.0,
                        help="where eta starts when the log's header has none (default 1)")
    parser.add_argument("--refresh", type=_positive_int, default=20,
                        help="particles: optimiser steps between reruns of the learner (default 20)")
    parser.add_argument("--samples", type=_positive_int, default=512,
                        help="particles: posterior draws per rerun for Fisher's identity (default 512)")


def _add_fit_command(sub) -> None:
    fit = sub.add_parser("fit", help="fit the teacher's noise epsilon and rationality eta to a session log "
                                     "(empirical Bayes: the values that maximise its evidence)")
    fit.add_argument("log", help="a session log (JSON Lines)")
    fit.add_argument("--params", default="epsilon", help="epsilon, eta or epsilon,eta (default epsilon)")
    fit.add_argument("--method", default="exact",
                     help="exact (enumeration, chain/grid/small tasks) or particles (the learner, any task)")
    fit.add_argument("--json", action="store_true", help="print one JSON object")
    fit.add_argument("--seed", type=_non_negative_int, default=None,
                     help="the particle learner's seed (default: a taught session's own, else 0)")
    _add_fit_options(fit)
    _add_learning_options(fit)
    fit.set_defaults(handler=_cmd_fit)


def _add_run_command(sub) -> None:
    run = sub.add_parser("run", help="one learning run; prints its metrics every 20 steps")
    _add_task_options(run, None)
    run.add_argument("--profile", type=int, default=None, help="the teacher's Table I profile, 1..8 (default 3)")
    run.add_argument("--strategy", default=None, help="active (default) or random")
    run.add_argument("--steps", type=int, default=None, help="interaction steps (default 200)")
    run.add_argument("--seed", type=int, default=None)
    run.add_argument("--print-every", dest="print_every", type=int, default=None, help="default 20")
    run.add_argument("--plot", default=None, help="write the three panels to this PNG")
    _add_learning_options(run)
    run.set_defaults(handler=_cmd_run)


def _add_sweep_command(sub) -> None:
    sweep = sub.add_parser("sweep", help="runs x conditions, written to DIR/metrics.npz")
    _add_task_options(sweep, None)
    sweep.add_argument("--profiles", default=None, help="comma-separated profiles 1..8 (default all)")
    sweep.add_argument("--strategies", default=None, help="comma-separated: active,random (default both)")
    sweep.add_argument("--runs", type=int, default=None, help="runs per condition (default 16)")
    sweep.add_argument("--steps", type=int, default=None, help="steps per run (default 200)")
    sweep.add_argument("--seed", type=int, default=None)
    sweep.add_argument("--first-run", dest="first_run", type=int, default=None,
                       help="index of the first run (default 0): runs first-run .. first-run + runs - 1")
    sweep.add_argument("--chunk-runs", dest="chunk_runs", type=int, default=None,
                       help="runs per program and per chunk file (default: >= 16, a multiple of batch-runs x devices)")
    sweep.add_argument("--out", default=None, help="output folder")
    sweep.add_argument("--resume", action="store_true", help="continue the sweep in --out, redoing only missing chunks")
    sweep.add_argument("--distributed", action="store_true",
                       help="one program over several hosts: jax.distributed.initialize() from the cluster's environment")
    sweep.add_argument("--coordinator", default=None, help="HOST:PORT of process 0 (multi-host, with the two below)")
    sweep.add_argument("--num-processes", dest="num_processes", type=_positive_int, default=None)
    sweep.add_argument("--process-id", dest="process_id", type=_non_negative_int, default=None)
    _add_learning_options(sweep)
    sweep.set_defaults(handler=_cmd_sweep)


def _add_plot_command(sub) -> None:
    plot = sub.add_parser("plot", help="the paper's Figure 2 (one condition) or 3 (active vs random) of a sweep")
    plot.add_argument("dir", help="a sweep's output folder")
    plot.add_argument("--out", required=True, help="the PNG to write")
    plot.add_argument("--figure", type=int, choices=(2, 3), default=3)
    plot.add_argument("--profile", type=int, default=None, help="default: the sweep's first profile")
    plot.add_argument("--strategy", default=None, help="Figure 2's strategy (default: the first)")
    plot.add_argument("--band", default="clip",
                      help="the spread over runs: clip (mean ± std clipped to the metric's range, the default), "
                           "std (unclipped), sem (± the standard error of the mean) or iqr (median and quartiles)")
    plot.add_argument("--symbols", default="all",
                      help="the symbols panel: all (correctly assigned symbols, the paper's), heard "
                           "(heard_symbols_correct against heard_symbols) or distinguishable (the same over "
                           "the words whose meaning the true task lets a learner tell apart)")
    plot.set_defaults(handler=_cmd_plot)


def _add_summary_command(sub) -> None:
    summary = sub.add_parser("summary", help="Markdown tables of a sweep's metrics (mean ± std) at chosen steps")
    summary.add_argument("dir", help="a sweep's output folder")
    summary.add_argument("--steps", default="50,100,200", help="comma-separated steps (default 50,100,200)")
    summary.add_argument("--compare", default=None,
                         help="two strategies, e.g. active,random: paired comparison of their steps to solve "
                              "(median difference, 95 %% bootstrap interval, Wilcoxon p), per profile and pooled")
    summary.add_argument("--json", action="store_true",
                         help="print one JSON object: conditions (and comparison with --compare)")
    summary.set_defaults(handler=_cmd_summary)


def _add_diagnose_command(sub) -> None:
    diagnose = sub.add_parser("diagnose", help="unsolved runs of a sweep: lock-in (the truth scores higher than the "
                                               "learner's final belief) or genuinely ambiguous")
    diagnose.add_argument("dir", help="a finished sweep's folder")
    diagnose.add_argument("--run", type=_non_negative_int, default=None, help="only this run (solved or not)")
    diagnose.add_argument("--condition", type=_non_negative_int, default=None,
                          help="only this condition: its index in conditions.json, from 0 (solved or not)")
    diagnose.add_argument("--json", action="store_true", help="print one JSON object: runs and counts")
    diagnose.set_defaults(handler=_cmd_diagnose)


def _add_merge_command(sub) -> None:
    merge = sub.add_parser("merge", help="combine sweeps over disjoint run ranges (their configs must agree)")
    merge.add_argument("dirs", nargs="+", help="finished sweep folders")
    merge.add_argument("--out", required=True, help="the merged sweep's folder")
    merge.set_defaults(handler=_cmd_merge)


def _add_bench_command(sub) -> None:
    bench = sub.add_parser("bench", help="the engine's jit micro-benchmarks: whole runs, value iteration, the step")
    _add_task_options(bench, None)
    bench.add_argument("--runs", type=int, default=None, help="runs of the whole-run timing (default 2)")
    bench.add_argument("--steps", type=int, default=None, help="steps per run (default 300)")
    bench.add_argument("--repeats", type=int, default=None, help="timed calls per measurement (default 3)")
    bench.add_argument("--json", action="store_true", help="print one JSON object")
    _add_learning_options(bench)
    bench.set_defaults(handler=_cmd_bench)


def _add_teach_command(sub) -> None:
    teach = sub.add_parser("teach", help="a person teaches the learner, in a web page or in the terminal; every "
                                          "step is logged (a session log) before the learner updates")
    teach.add_argument("--task", default=None, help="the task (object_collecting)")
    teach.add_argument("--size", type=_positive_int, default=None, help="the grid's side (default 4)")
    teach.add_argument("--words", default=None,
                       help="the unknown words, comma-separated (default: ba,ko,mi,zu,te,ro,ni,fa,pe,lo)")
    teach.add_argument("--strategy", default=None, help="active (default) or random query states")
    teach.add_argument("--n-reward", dest="n_reward", type=_positive_int, default=None,
                       help="reward particles (default 200)")
    teach.add_argument("--max-steps", dest="max_steps", type=_positive_int, default=None,
                       help="the learner's history capacity: the session ends when it is full (default 200)")
    teach.add_argument("--seed", type=_non_negative_int, default=None, help="the session's seed (default 0)")
    teach.add_argument("--log", default=None,
                       help="the session log to write (default session-DATE-TIME.jsonl); never overwritten")
    teach.add_argument("--resume", default=None, metavar="LOG",
                       help="continue the session of this log (its task, words and seed come from its header)")
    teach.add_argument("--ui", default="web", help="web (default) or terminal")
    teach.add_argument("--port", type=int, default=8765, help="the web page's port (default 8765; 0: any free)")
    teach.add_argument("--host", default="127.0.0.1", help="the web page's address (default 127.0.0.1)")
    teach.set_defaults(handler=_cmd_teach)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="birl-jax", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    for add in (_add_solve_command, _add_simulate_command, _add_replay_command, _add_run_command, _add_sweep_command,
                _add_plot_command, _add_summary_command, _add_diagnose_command, _add_merge_command,
                _add_bench_command, _add_fit_command, _add_teach_command):
        add(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.handler(args)
    except UsageError as err:
        print(f"birl-jax {args.command}: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

