"""``run`` and ``sweep`` on a world task (``--task gridworld:5``, ``pick_and_place``, a world ``.npz``) with
unlabelled teaching signals (``--signals``); ``summary`` and ``plot`` of their sweeps."""

from __future__ import annotations

import json
import os

from birl_jax.cli.options import UsageError, config_from, integer, parse_list, sweep_written, usage_error
from birl_jax.cli.runtime import start_distributed, use_cpu_devices
from birl_jax.progress import working

SUMMARY_STEPS = (100, 200, 300, 400, 500)  # the steps a signal sweep's summary shows by default (and its last)

__all__ = ["plot_signals_sweep", "replay_signals", "run_signals", "summary_signals", "sweep_signals"]

_COLUMNS = (("tasks_right", "right", "5.0f"), ("tasks_wrong", "wrong", "5.0f"),
            ("decoder_accuracy", "decoder accuracy", "16.3f"), ("labels_right", "labels right", "12.3f"),
            ("target_posterior", "target posterior", "16.3f"), ("confident", "confident", "9.0f"))


def _setup(options: dict, steps: int, strategy_flag: str | None, many_worlds: bool = False):
    """``(world, signal set, SignalsConfig)`` of the resolved options (``many_worlds``: a list of the worlds
    ``--task`` names, comma-separated); every error names its flag.
    ``strategy_flag``: the particle learner's ``--strategy``/``--strategies`` if given, which a world task refuses
    (its robot is driven by ``--planner``)."""
    from birl_jax.signals.datasets import SignalsError, load_signals
    from birl_jax.signals.frames import num_meanings
    from birl_jax.signals.planners import PLANNERS
    from birl_jax.signals.session import SignalsConfig
    from birl_jax.signals.worlds import WorldError
    from birl_jax.tasks import parse_task

    if options.get("signals") is None:
        raise UsageError("--signals: a world task needs the teacher's signals: an .npz with X [n, d] and Y [n] "
                         "(labels 1..C), or synthetic:d=2,quality=0.9-1.0")
    if strategy_flag is not None:
        raise UsageError(f"{strategy_flag}: a world task's robot is driven by --planner (sweep: --planners); "
                         f"allowed: {', '.join(PLANNERS)}")
    batch = options.get("batch_runs")
    config = config_from(SignalsConfig, options, steps=steps, batch_runs=1 if batch is None else batch)
    specs = [part.strip() for part in str(options["task"]).split(",")]
    if len(specs) > 1 and not many_worlds:
        raise UsageError(f"--task: one world here (a sweep takes several, comma-separated), got {options['task']!r}")
    if len(set(specs)) != len(specs):
        raise UsageError(f"--task: each world at most once, got {options['task']!r}")
    try:
        worlds = [parse_task(spec) for spec in specs]
        data = load_signals(options["signals"], num_meanings(config.frame))
    except (WorldError, SignalsError) as err:
        raise UsageError(str(err)) from None
    for world in worlds:
        if config.frame == "guidance" and world.num_actions < 4:
            raise UsageError(f"--frame: guidance means one of the world's first 4 actions; {world.spec} has "
                             f"{world.num_actions}")
        check_session(world, data, config)
    return (worlds if many_worlds else worlds[0]), data, config


def check_session(world, data, config, flags: str = "--task, --signals, --batch-runs") -> None:
    """Refuse a session whose arrays (``session.session_bytes``) exceed this machine's memory, and say in one
    line on stderr which hypotheses' goals some states cannot reach (their robot cannot get there from
    everywhere: the learner tells them apart only where it can)."""
    import sys

    from birl_jax.memory import check_fits
    from birl_jax.signals.session import session_bytes
    from birl_jax.signals.worlds import unreachable_goals

    check_fits(session_bytes(world, data.dim, data.signals.shape[0], config),
               f"{flags}: a session on {world.spec} with {data.dim}-feature signals", UsageError)
    far = unreachable_goals(world)
    if far.size:
        shown = ", ".join(str(int(h)) for h in far[:5]) + (", ..." if far.size > 5 else "")
        print(f"birl-jax: warning: --task {world.spec}: the goals of {far.size} of {world.num_hypotheses} "
              f"hypotheses ({shown}) cannot be reached from every state", file=sys.stderr)


def check_outputs(result, spec: str) -> None:
    """Refuse a session whose posterior is not a probability (non-finite log-likelihoods: signals that overflow
    the decoders), naming the signal set, rather than print NaN as a result."""
    import numpy as np

    scores, posterior = np.asarray(result.info["final_log_lik"]), np.asarray(result.metrics["target_posterior"])
    if not np.isfinite(scores).all() or not np.all((posterior >= 0) & (posterior <= 1)):
        raise UsageError(f"--signals: {spec}: the session's posterior is not a probability (non-finite "
                         "log-likelihoods): its signals overflow the decoders; rescale them")


def run_signals(args, options: dict) -> int:
    """``birl-jax run --task gridworld:5 --signals ...``: one session, its metrics every ``--print-every`` steps."""
    import time

    from birl_jax.runner import run_batch
    from birl_jax.signals.sweep import signals_runner

    steps, every = integer(options, "steps"), integer(options, "print_every")
    if args.log is not None and os.path.exists(args.log):
        raise UsageError(f"--log: {args.log} exists; a session log is never overwritten (as teach --log): "
                         "name a new file")
    use_cpu_devices(args.cpu_devices)  # before the world's optimal actions start JAX
    world, data, config = _setup(options, steps, "--strategy" if args.strategy is not None else None)
    start = time.perf_counter()
    with working(f"run: compiling and running {config.steps} steps on {world.spec}"):
        result = run_batch(signals_runner(world, data, config), options["seed"], [0])
    check_outputs(result, data.spec)
    metrics = result.metrics
    print(f"birl-jax run: {world.spec} ({world.num_hypotheses} hypotheses), signals {data.spec} "
          f"({data.signals.shape[0]} x {data.dim}), {config.frame} frame, {config.planner} planner, "
          f"{config.likelihood} likelihood, calibration {config.calibration}, {steps} steps, seed {options['seed']} "
          f"({time.perf_counter() - start:.1f} s with compilation)")
    print("columns: right / wrong = identified targets reached so far; decoder accuracy = the identified (or most "
          "probable) task's decoder on the signals received; labels right = its labels' agreement with the true "
          "meanings; target posterior = the teacher's current target's probability; confident = a task identified")
    print(f"{'step':>5s}  " + "  ".join(f"{heading:>{len(format(0.0, fmt))}s}" for _, heading, fmt in _COLUMNS))
    for t in sorted(set(range(0, steps + 1, every)) | {steps}):
        print(f"{t:5d}  " + "  ".join(format(float(metrics[name][0, t]), fmt) for name, _, fmt in _COLUMNS))
    if args.log:
        from birl_jax.signals.log import write_log

        write_log(args.log, world, data, config, options["seed"], result)
        print(f"wrote {args.log} ({steps} steps, each with its signal vector)")
    if args.plot:
        from birl_jax.signals.report import plot_signals

        condition = {"planner": config.planner, "calibration": config.calibration, "likelihood": config.likelihood}
        plot_signals({name: value[None] for name, value in metrics.items()}, [condition], args.plot, title=f"{world.spec}, {data.spec}, seed {options['seed']}")
        print(f"wrote {args.plot}")
    return 0


def replay_signals(args) -> int:
    """``birl-jax replay LOG`` of a signal session: the learner rerun over the logged signals, with the run's key;
    prints the posterior over hypotheses (``--json``: one object)."""
    import numpy as np

    from birl_jax.signals.datasets import SignalSet
    from birl_jax.signals.log import SignalsLogError, read_log, replay_log
    from birl_jax.signals.worlds import WorldError

    try:
        log = read_log(args.log)
    except SignalsLogError as err:
        raise UsageError(str(err)) from None
    check_session(log.world, SignalSet(log.signals, log.meanings, log.signals_spec), log.config, "LOG")
    try:
        with working(f"replay: compiling and replaying {len(log.states)} steps on {log.task}"):
            result = replay_log(log)
    except (SignalsLogError, WorldError) as err:
        raise UsageError(str(err)) from None
    if args.json:
        print(json.dumps(result, allow_nan=False))
        return 0
    posterior = np.asarray(result["posterior"])
    top = np.argsort(-posterior)[:5]
    done = (f"tasks done (goals reached once identified) {result['tasks'] or 'none'}" if log.teach is not None
            else f"tasks right {result['tasks_right']}, wrong {result['tasks_wrong']}")
    print(f"birl-jax replay: {args.log}: {log.task}, {result['steps']} steps; {done}; most probable hypotheses "
          "(goal state: posterior): " + ", ".join(f"{int(h)}: {posterior[h]:.3f}" for h in top))
    return 0


def sweep_signals(args, options: dict) -> int:
    """``birl-jax sweep --task gridworld:5 --signals ...``: planners x calibrations x likelihoods, chunked."""
    from birl_jax.progress import Progress
    from birl_jax.signals.planners import PLANNERS
    from birl_jax.signals.session import LIKELIHOODS
    from birl_jax.signals.sweep import make_conditions, run_signals_sweep

    use_cpu_devices(args.cpu_devices)
    start_distributed(args)
    runs, steps = integer(options, "runs"), integer(options, "steps")
    explicit = options.get("strategies") not in (None, "active,random") or args.strategies is not None
    from birl_jax.configs import SignalsConfig, frame_default

    planners = parse_list(options.get("planners") or options.get("planner") or SignalsConfig.planner, "planners", str)
    for token in planners:
        if token.partition(":")[0] not in PLANNERS:
            raise UsageError(f"--planners: {token!r} is not a planner; allowed: {', '.join(PLANNERS)} "
                             "(epsilon-greedy:E sets its epsilon)")
    calibrations = parse_list(options.get("calibrations") or str(options.get("calibration") or 0), "calibrations",
                              int)
    likelihoods = parse_list(options.get("likelihoods") or options.get("likelihood")
                             or frame_default(options.get("frame") or SignalsConfig.frame, "likelihood"),
                             "likelihoods", str, LIKELIHOODS)
    for field, values in (("planners", planners), ("calibrations", calibrations), ("likelihoods", likelihoods)):
        if len(set(values)) != len(values):
            raise UsageError(f"--{field}: each value at most once, got {values}")
    worlds, data, config = _setup({**options, "calibration": max(calibrations)}, steps,
                                  "--strategies" if explicit else None, many_worlds=True)
    sets = _quality_sets(options, data, config.frame)
    try:
        conditions = make_conditions(planners, calibrations, likelihoods,
                                     [w.spec for w in worlds] if len(worlds) > 1 else None,
                                     None if sets is None else [d.spec for d in sets])
    except ValueError as err:
        raise UsageError(str(err)) from None
    try:
        for condition in conditions:  # every condition valid before any work
            type(config)(**{**config.describe(), **{k: v for k, v in condition.items() if k != "task"}})
    except ValueError as err:
        raise usage_error(err, (type(config),)) from None
    chunk = None if options.get("chunk_runs") is None else integer(options, "chunk_runs")
    with working(f"sweep {options['out']}: compiling and running chunks", on_terminal=False):
        metrics = run_signals_sweep(worlds if len(worlds) > 1 else worlds[0], data if sets is None else sets,
                                    config, conditions,
                                    runs=runs, seed=options["seed"], out=options["out"],
                                    first_run=options["first_run"], chunk_runs=chunk, resume=args.resume,
                                    progress=Progress(steps))
    print(sweep_written(options["out"], metrics["tasks_right"].shape))
    return 0


def _quality_sets(options: dict, data, frame: str):
    """``--qualities 0.5-0.55,0.55-0.6``: one synthetic set per quality range, the ``--signals synthetic:...``
    spec with its quality replaced (None without the flag)."""
    from birl_jax.signals.datasets import SignalsError, load_signals, with_quality
    from birl_jax.signals.frames import num_meanings

    if options.get("qualities") is None:
        return None
    if not data.spec.startswith("synthetic"):
        raise UsageError(f"--qualities: needs --signals synthetic:..., got {data.spec!r}")
    ranges = parse_list(options["qualities"], "qualities", str)
    if len(set(ranges)) != len(ranges):
        raise UsageError(f"--qualities: each range at most once, got {ranges}")
    try:
        specs = [with_quality(data.spec, text) for text in ranges]
        return [load_signals(spec, num_meanings(frame)) for spec in specs]
    except SignalsError as err:
        raise UsageError(str(err).replace("--signals", "--qualities", 1)) from None


def summary_signals(args, metrics: dict, conditions: list[dict]) -> int:
    """``summary`` of a signal sweep: first targets and right / wrong tasks per N steps, with intervals;
    ``--compare A,B``: two planners' steps to the first target, paired."""
    from birl_jax.report import default_summary_steps
    from birl_jax.signals import report

    last = metrics["tasks_right"].shape[2] - 1
    steps = default_summary_steps(last, SUMMARY_STEPS) if args.steps is None else \
        parse_list(args.steps, "steps", int)
    try:
        rows = report.summarize_signals(metrics, conditions, steps)
    except ValueError as err:
        raise UsageError(f"--steps: {err}") from None
    planners = None if args.compare is None else tuple(parse_list(args.compare, "compare", str))
    try:
        comparison = None if planners is None else report.compare_planners(metrics, conditions, planners)
    except ValueError as err:
        raise UsageError(str(err)) from None
    if args.json:
        document = {"conditions": rows}
        if comparison is not None:
            document["comparison"] = {"planners": list(planners), "rows": comparison}
        print(json.dumps(document, allow_nan=False))
    else:
        print(report.summary_markdown(rows, steps))
        if comparison is not None:
            print(f"\n{report.comparison_markdown(comparison, planners, last + 1)}")
    return 0


def plot_signals_sweep(args, metrics: dict, conditions: list[dict]) -> int:
    """``plot`` of a signal sweep: right and wrong tasks against steps (mean and band), decoder accuracy; a
    ``--qualities`` sweep: its tasks and first-task steps against the signal sets' quality."""
    from birl_jax.signals.report import plot_quality_curve, plot_signals, quality_of

    runs = metrics["tasks_right"].shape[1]
    if getattr(args, "conditions", None) is not None:
        chosen = parse_list(args.conditions, "conditions", int, range(len(conditions)))
        metrics = {name: value[chosen] for name, value in metrics.items()}
        conditions = [conditions[c] for c in chosen]
    if all(quality_of(condition) is not None for condition in conditions):
        plot_quality_curve(metrics, conditions, args.out, title=f"{args.dir}: {runs} runs per point")
    else:
        plot_signals(metrics, conditions, args.out, title=f"{args.dir}: {runs} runs (mean ± std)")
    print(f"wrote {args.out}")
    return 0


def bench_signals(args, options: dict, steps: int, runs: int, repeats: int, filled: list[int]) -> int:
    """``birl-jax bench --family signals``: a signals sweep's program (compile, steady state) and its step by
    piece, beside the particle learner's bench."""
    import platform

    import jax

    from birl_jax.bench import profile_signals_step, signals_whole_runs

    use_cpu_devices(args.cpu_devices)
    world, data, config = _setup(options, steps, None)
    with working(f"bench: compiling and timing {runs} whole signals runs of {steps} steps on {world.spec}"):
        compile_s, rate = signals_whole_runs(world, data, config, runs)
    with working(f"bench: the step's pieces at {', '.join(map(str, filled))} filled steps, {repeats} repeats"):
        profile = profile_signals_step(world, data, config, filled, repeats)
    last = max(profile)
    result = {"family": "signals", "task": world.spec, "signals": data.spec, "planner": config.planner,
              "compile_s": compile_s, "seed_steps_per_s": rate, "pieces": profile[last],
              "pieces_by_history": {str(count): pieces for count, pieces in profile.items()},
              "device": str(jax.devices()[0]), "devices": jax.device_count(), "jax": jax.__version__,
              "machine": platform.machine()}
    if args.json:
        print(json.dumps(result, allow_nan=False))
        return 0
    print(f"birl-jax bench: the signals learner on {world.spec} ({world.num_hypotheses} hypotheses), {data.spec} "
          f"({data.dim}-number signals), {config.planner} planner, {runs} runs x {steps} steps, on "
          f"{jax.device_count()} x {jax.devices()[0]} (jax {jax.__version__})")
    print(f"whole runs: compile {compile_s:.1f} s, steady state {rate:.1f} seed-steps/s")
    names = list(profile[last])
    print("the step piece by piece (one run; ms per step inside a scan of the step; see birl_jax.bench): "
          + "; ".join(f"{name.split(' ')[0]} = {name}" for name in names))
    print(f"  {'filled':>6s}  " + "  ".join(f"{name.split(' ')[0]:>8s}" for name in names))
    for count, pieces in profile.items():
        print(f"  {count:6d}  " + "  ".join(f"{pieces[name]:8.3f}" for name in names))
    return 0
