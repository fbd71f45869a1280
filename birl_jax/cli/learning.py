"""``run``, ``sweep`` and ``bench``: the learner on simulated teachers, one run, many, or timed."""

from __future__ import annotations

import json

from birl_jax.cli.options import (
    Command,
    UsageError,
    add_size_options,
    add_task_options,
    config_from,
    integer,
    non_negative_int,
    output_file,
    output_folder,
    parse_list,
    positive_int,
    refuse_other_groups,
    resolve,
    seed_int,
    seed_of,
    sweep_written,
    task_from,
)
from birl_jax.cli.runtime import start_distributed, use_cpu_devices
from birl_jax.configs import (
    NUM_PROFILES,
    QUERIES,
    STRATEGIES,
    WALKING_OF,
    LearnerConfig,
    RunConfig,
    SignalsConfig,
)
from birl_jax.families import family_of_task
from birl_jax.progress import working

__all__ = ["add_learning_options", "register", "run_config", "run_particle", "sweep_particle"]

# The learner's epsilon is also the simulated teacher's (RunConfig.teacher_epsilon): one flag, --epsilon.
_TEACHER_FOLLOWS = {"teacher_epsilon": "epsilon"}


PARTICLE_GROUP = "the particle learner (--task chain, grid or object_collecting)"
SIGNALS_GROUP = "the signals learner (--task gridworld:N, pick_and_place, a world .npz, with --signals)"


# Each family's --help group, and the flags of the other group it reads too: --batch-runs (both learners, by
# design), and a world task's --strategy / --strategies, which it refuses itself with a pointer to --planner.
_FAMILY_GROUPS = {"particle": PARTICLE_GROUP, "signals": SIGNALS_GROUP}
_ALSO_READ = {"signals": {"batch_runs", "strategy", "strategies"}}


def _family_of_flags(args, options: dict):
    """The family ``--task`` names, once no flag of the other family's group was given (its learner would
    ignore it without a word)."""
    family = family_of_task(options.get("task"))
    if family.kind in _FAMILY_GROUPS:  # a family registered elsewhere has no group here: its commands check
        where = f"the {family.kind} learner that --task {options.get('task')} runs"
        refuse_other_groups(args, _FAMILY_GROUPS[family.kind], where, _ALSO_READ.get(family.kind, set()))
    return family


def add_learning_options(command: Command) -> None:
    """A flag per option field of ``LearnerConfig`` and ``RunConfig``, then ``--cpu-devices`` and ``--config``
    (outside any group)."""
    command.add_fields(LearnerConfig)
    command.add_fields(RunConfig)
    command.group(None)
    command.add("--cpu-devices", type=positive_int, in_file=False, default_text="one per core available",
                help="on CPU, split the cores into this many JAX devices, so that runs go in parallel")
    command.parser.add_argument("--config", default=None,
                                help="a TOML file of this command's options, by field name (flags override "
                                     "it) (default: none)")


def run_config(options: dict, steps: int, **run_fields):
    """The ``RunConfig`` of the resolved options, ``steps`` interaction steps (usage errors name the flags)."""
    learner = config_from(LearnerConfig, options)
    follows = {field: getattr(learner, source) for field, source in _TEACHER_FOLLOWS.items()}
    return config_from(RunConfig, options, learner=learner, steps=steps, **follows, **run_fields)


_COLUMNS = (  # (metric, heading, format): what run prints, one column each
    ("policy_loss", "policy loss", "11.4f"),
    ("true_profile_weight", "true profile weight", "19.3f"),
    ("symbols_correct", "words right", "11.0f"),
    ("identifiable_symbols_correct", "expressible right", "17.0f"),
)


def _print_run(metrics: dict, steps: int, every: int) -> None:
    """The run's metrics every ``every`` steps, with a legend of what each column counts."""
    print("columns:\n"
          "  policy loss          of the greedy policy of the learner's mean reward (below 0.01: solved)\n"
          "  true profile weight  the posterior weight of the teacher's Table I profile\n"
          "  words right          unknown words whose most probable meaning is the true one (at step 0 by\n"
          "                       chance: the prior's random table particles)\n"
          "  expressible right    the same over the words whose true meaning the teacher's profile can say\n"
          "  heard: right/heard   of the unknown words heard 3 times with their true meaning, those right")
    head = "  ".join(f"{heading:>{len(format(0.0, fmt))}s}" for _, heading, fmt in _COLUMNS)
    print(f"{'step':>5s}  {head}  {'heard: right/heard':>18s}")
    for t in sorted(set(range(0, steps + 1, every)) | {steps}):
        row = "  ".join(format(float(metrics[name][0, t]), fmt) for name, _, fmt in _COLUMNS)
        heard = f"{float(metrics['heard_symbols_correct'][0, t]):.0f}/{float(metrics['heard_symbols'][0, t]):.0f}"
        print(f"{t:5d}  {row}  {heard:>18s}")


QUERY_HELP = ("teleport (the robot is placed at each query state) or plan (it walks: acts where it stands and the "
              "task's dynamics move it; active becomes plan, the information of each action planned by value "
              "iteration, random becomes walk, a random walk)")


def _cmd_run(args) -> int:
    """``birl-jax run``: the options resolved and the output paths checked, then the task's family runs it."""
    options = resolve(args)
    options["seed"] = seed_of(options)
    output_file("--plot", args.plot, ".png")
    output_file("--log", args.log)
    family = _family_of_flags(args, options)
    return family.commands().run(args, options)


def run_particle(args, options: dict) -> int:
    """``birl-jax run`` of the particle learner: one run, its metrics every ``--print-every`` steps."""
    if args.log:
        raise UsageError("--log: only a world task's run writes a session log (simulate writes the others')")
    if options["profile"] not in range(1, NUM_PROFILES + 1):
        raise UsageError(f"--profile: must be in 1..8, got {options['profile']!r}")
    if options["strategy"] not in STRATEGIES:
        raise UsageError(f"--strategy: {options['strategy']!r} is not allowed; allowed: {', '.join(STRATEGIES)}")
    options["strategy"] = _walking(options, [options["strategy"]])[0]
    steps, every = integer(options, "steps"), integer(options, "print_every")
    config = run_config(options, steps, strategy=options["strategy"])
    # Every value above is checked without JAX; the device count is set before anything starts JAX (the task's
    # arrays do).
    use_cpu_devices(args.cpu_devices)
    task = task_from(options)
    check_memory(task, config)
    import time

    import numpy as np

    from birl_jax.runner import make_runner, run_batch
    from birl_jax.teacher import pure_mixture

    start = time.perf_counter()
    with working(f"run: compiling and running {steps} steps on {task!r}"):
        result = run_batch(make_runner(task, config), options["seed"], [0], pure_mixture(options["profile"]))
    metrics = result.metrics
    print(f"birl-jax run: {task!r}, profile {options['profile']}, {options['strategy']} queries, "
          f"{steps} steps, seed {options['seed']} ({time.perf_counter() - start:.1f} s with compilation)")
    _print_run(metrics, steps, every)
    impossible = int(np.asarray(result.info["impossible"][0]).sum())
    if impossible:
        print(f"impossible steps: {impossible} of {steps}: no particle could explain them under the learner's "
              f"model (epsilon {config.learner.epsilon:g}), so they were dropped, not learned from")
    if args.plot:
        from birl_jax.plotting import plot_run

        plot_run({name: value[0] for name, value in metrics.items()}, args.plot,
                 title=f"{task.name}, profile {options['profile']}, {options['strategy']}")
        print(f"wrote {args.plot}")
    return 0


def check_memory(task, config, flags: str = "--n-reward, --steps, --n-tables") -> None:
    """Refuse, before any work, a run whose learner state alone (from its shapes: ``runner.run_state_bytes``) needs
    more memory than this machine has, naming the size it would need and the ``flags`` that set it."""
    from birl_jax.memory import check_fits
    from birl_jax.runner import run_state_bytes

    check_fits(run_state_bytes(task, config), f"{flags}: one run's learner state",
               lambda message: UsageError(f"{message}; make them smaller"))


def _walking(options: dict, strategies: list[str]) -> list[str]:
    """The strategies ``--query`` asks for: as given (teleport), or each teleporting one's walking counterpart
    (plan: active -> plan, random -> walk)."""
    query = options.get("query") or "teleport"
    if query not in QUERIES:
        raise UsageError(f"--query: {query!r} is not allowed; allowed: {', '.join(QUERIES)}")
    return strategies if query == "teleport" else [WALKING_OF.get(s, s) for s in strategies]


def _sweep_lists(options: dict) -> tuple[list[int], list[str]]:
    profiles = parse_list(options["profiles"], "profiles", int, range(1, NUM_PROFILES + 1))
    strategies = _walking(options, parse_list(options["strategies"], "strategies", str, STRATEGIES))
    for field, values in (("profiles", profiles), ("strategies", strategies)):
        if len(set(values)) != len(values):
            raise UsageError(f"--{field}: each value at most once, got {options[field]!r}")
    return profiles, strategies


def _cmd_sweep(args) -> int:
    """``birl-jax sweep``: the folder, seed and first run checked, then the task's family sweeps."""
    options = resolve(args)
    if options.get("out") is None:
        raise UsageError("--out: the output folder is required")
    output_folder("--out", options["out"])
    options["seed"] = seed_of(options)
    integer(options, "first_run", low=0)
    family = _family_of_flags(args, options)
    try:
        return family.commands().sweep(args, options)
    except ValueError as err:  # a folder that cannot be used as asked, in any family's sweep
        from birl_jax.sweep import SweepError

        if isinstance(err, SweepError):
            raise UsageError(str(err)) from None
        raise


def sweep_particle(args, options: dict) -> int:
    """``birl-jax sweep`` of the particle learner: profiles x strategies, chunked."""
    profiles, strategies = _sweep_lists(options)
    runs, steps = integer(options, "runs"), integer(options, "steps")
    chunk = None if options.get("chunk_runs") is None else integer(options, "chunk_runs")
    config = run_config(options, steps)
    use_cpu_devices(args.cpu_devices)
    start_distributed(args)
    task = task_from(options)
    check_memory(task, config)

    import jax

    from birl_jax.progress import Progress
    from birl_jax.sweep import run_sweep

    with working(f"sweep {options['out']}: compiling and running chunks", on_terminal=False):
        metrics, _ = run_sweep(task, config, profiles, strategies, runs=runs, seed=options["seed"],
                               out=options["out"], first_run=options["first_run"], chunk_runs=chunk,
                               resume=args.resume, progress=Progress(config.steps))
    if jax.process_index() == 0:
        print(sweep_written(options["out"], next(iter(metrics.values())).shape))
        print_impossible(options["out"])
    return 0


def print_impossible(folder: str) -> None:
    """Say how many steps a sweep's learners dropped as impossible, where its chunk files say any were."""
    from birl_jax.sweep import impossible_steps

    count = impossible_steps(folder)
    if count:
        print(f"impossible steps: {count} in all: no particle could explain them under the learner's model, so "
              "they were dropped, not learned from (read_diagnostics(DIR)['info_impossible'] says which)")


def _bench_result(task, config, runs: int, repeats: int, filled: list[int]) -> dict:
    import platform

    import jax

    from birl_jax.bench import (
        profile_step,
        roof_fraction,
        value_iteration_rate,
        whole_runs,
        working_set_bandwidth,
    )

    with working(f"bench: compiling and timing {runs} whole runs of {config.steps} steps"):
        compile_s, rate = whole_runs(task, config, runs)
    with working(f"bench: value iteration and its working set's bandwidth, {repeats} repeats"):
        backups = value_iteration_rate(task, config.learner.n_reward, repeats=repeats)
        bandwidth = working_set_bandwidth(task, config.learner.n_reward, repeats)
        roof = roof_fraction(task, backups, bandwidth)
    with working(f"bench: the step's stages at {', '.join(map(str, filled))} filled steps, {repeats} repeats"):
        profile = profile_step(task, config, filled=filled, repeats=repeats)
    return {"seed_steps_per_s": rate, "compile_s": compile_s, "vi_backups_per_s": backups, "roof_fraction": roof,
            "roof_bytes_per_s": bandwidth,
            "pieces": profile[filled[-1]], "pieces_by_history": {str(c): profile[c] for c in filled},
            "device": str(jax.devices()[0]), "devices": jax.device_count(),
            "jax": jax.__version__, "machine": platform.machine()}


def _cmd_bench(args) -> int:
    options = resolve(args)
    steps, runs, repeats = (integer(options, field) for field in ("steps", "runs", "repeats"))
    if steps < 10:
        raise UsageError(f"--steps: must be an integer >= 10 (the profile is taken at 10 filled), got {steps}")
    filled = sorted(set(parse_list(options["filled"], "filled", int))) if options["filled"] is not None \
        else sorted({10, steps // 2, steps})
    if filled[0] < 1:
        raise UsageError(f"--filled: each count must be an integer >= 1, got {filled[0]}")
    if _bench_family(args, options) == "signals":
        from birl_jax.cli.signals import bench_signals

        return bench_signals(args, options, steps, runs, repeats, filled)
    config = run_config(options, steps)
    use_cpu_devices(args.cpu_devices)
    task = task_from(options)

    import jax

    from birl_jax.bench import summary_rows

    result = _bench_result(task, config, runs, repeats, filled)
    if args.json:
        print(json.dumps(result, allow_nan=False))
        return 0
    print(f"birl-jax bench: {task!r}, {config.learner.n_reward} reward particles, {runs} runs x {steps} steps, "
          f"on {jax.device_count()} x {jax.devices()[0]} (jax {jax.__version__})")
    print(f"whole runs: compile {result['compile_s']:.1f} s, steady state {result['seed_steps_per_s']:.2f} "
          "seed-steps/s")
    print(f"value iteration: {result['vi_backups_per_s'] / 1e9:.2f} G backups/s, "
          f"{100 * result['roof_fraction']:.0f} % of the memory roof")
    print("the step stage by stage (one run; ms per step inside the run's scan: the step cut after a stage less "
          "the step cut before it; the whole step timed apart; see birl_jax.bench):")
    print("\n".join(summary_rows({int(c): pieces for c, pieces in result["pieces_by_history"].items()})))
    return 0


def _register_run(sub) -> None:
    run = Command(sub, "run", "one learning run; prints its metrics every --print-every steps", _cmd_run)
    add_task_options(run, sizes=False)
    run.add("--steps", type=int, default=200, help="interaction steps")
    run.add("--seed", type=seed_int, default=0, help="the run's seed (run 0 of a sweep with this seed)")
    run.add("--print-every", type=int, default=20, help="print the metrics every this many steps")
    run.add("--plot", in_file=False, default_text="no plot", help="write the three panels to this PNG")
    run.add("--log", in_file=False, default_text="none",
            help="a world task's session log (JSON Lines, each step's signal vector; birl-jax replay reads it)")
    run.group(PARTICLE_GROUP)
    add_size_options(run)
    run.add("--profile", type=int, default=3, help="the teacher's Table I profile, 1..8")
    run.add("--strategy", default="active", help="query states: active or random, or walking: plan or walk (a world "
            "task: see --planner)")
    run.add("--query", default="teleport", help=QUERY_HELP)
    add_learning_options(run)
    _add_signal_options(run)


def _register_sweep(sub) -> None:
    sweep = Command(sub, "sweep", "runs x conditions, written chunk by chunk to --out (metrics.npz at the end)",
                    _cmd_sweep)
    add_task_options(sweep, sizes=False)
    sweep.add("--runs", type=int, default=16, help="runs per condition")
    sweep.add("--steps", type=int, default=200, help="interaction steps per run")
    sweep.add("--seed", type=seed_int, default=0, help="the sweep's seed: run r's key is fold_in(key(seed), r)")
    sweep.add("--first-run", type=int, default=0,
              help="index of the first run: runs first-run .. first-run + runs - 1")
    sweep.add("--chunk-runs", type=int, default_text=">= 16, a multiple of batch-runs x devices",
              help="runs per program and per chunk file")
    sweep.add("--out", in_file=False, default_text="none: required", help="the sweep's output folder")
    sweep.flag("--resume", help="continue the sweep in --out, redoing only missing chunks")
    sweep.flag("--distributed",
               help="one program over several hosts: jax.distributed.initialize() from the cluster's environment")
    sweep.add("--coordinator", in_file=False, default_text="none: one host",
              help="HOST:PORT of process 0 (multi-host, with the two below)")
    sweep.add("--num-processes", type=positive_int, in_file=False, default_text="none: one host",
              help="the number of processes (multi-host)")
    sweep.add("--process-id", type=non_negative_int, in_file=False, default_text="none: one host",
              help="this process's index, 0 .. num-processes - 1 (multi-host)")
    sweep.group(PARTICLE_GROUP)
    add_size_options(sweep)
    sweep.add("--profiles", default="1,2,3,4,5,6,7,8", help="comma-separated Table I profiles 1..8")
    sweep.add("--strategies", default="active,random", help="comma-separated query strategies: active, random, "
              "plan, walk (a world task: see --planners)")
    sweep.add("--query", default="teleport", help=QUERY_HELP)
    add_learning_options(sweep)
    _add_signal_options(sweep)
    sweep.add("--calibrations", default_text="--calibration's value",
              help="comma-separated calibration lengths, one condition each (0: self-calibrating)")
    sweep.add("--planners", default_text="--planner's value",
              help="comma-separated planners (random, greedy, epsilon-greedy, task-uncertainty, "
                   "signal-uncertainty, signal-and-goal), one condition each")
    sweep.add("--likelihoods", default_text="--likelihood's value",
              help="comma-separated likelihoods (matching, simple, model), one condition each")
    sweep.add("--qualities", default_text="none: --signals' own",
              help="comma-separated quality ranges LOW-HIGH of a synthetic --signals, one condition each "
                   "(the thesis's curve: 0.5-0.55,0.55-0.6,...,0.95-1.0)")


def _add_signal_options(command: Command) -> None:
    """The flags of a world task's sessions (``SignalsConfig``), in their own ``--help`` group."""
    command.group(SIGNALS_GROUP)
    command.add_fields(SignalsConfig)


BENCH_FAMILIES = ("particle", "signals")
SIGNALS_BENCH_DEFAULTS = {"task": "gridworld:5", "signals": "synthetic:d=2,quality=0.9-1.0"}  # bench --family signals


def _bench_family(args, options: dict) -> str:
    """The family ``bench`` times: ``--family``, else the ``--task``'s; ``--family signals`` alone times the
    signals learner on ``SIGNALS_BENCH_DEFAULTS`` (its task and signals where not given)."""
    family = options.get("family")
    if family is not None and family not in BENCH_FAMILIES:
        raise UsageError(f"--family: {family!r} is not allowed; allowed: {', '.join(BENCH_FAMILIES)}")
    if family == "signals":
        for name, value in SIGNALS_BENCH_DEFAULTS.items():
            if getattr(args, name) is None:
                options[name] = value
    found = _family_of_flags(args, options).kind
    if family is not None and found != family:
        raise UsageError(f"--family {family}: --task {options['task']} is the {found} learner's task")
    return found


def _register_bench(sub) -> None:
    bench = Command(sub, "bench", "the engine's jit micro-benchmarks: whole runs, value iteration, the step",
                    _cmd_bench)
    add_task_options(bench, sizes=False)
    bench.add("--runs", type=int, default=2, help="runs of the whole-run timing")
    bench.add("--steps", type=int, default=300, help="steps per run (at least 10)")
    bench.add("--repeats", type=int, default=3, help="timed calls per measurement")
    bench.add("--filled", default_text="10, steps / 2 and steps",
              help="comma-separated history lengths at which the step is profiled stage by stage")
    bench.add("--family", in_file=False, default_text="the --task's",
              help="whose learner to time: particle, or signals (on gridworld:5 with synthetic 0.9-1.0 signals "
                   "unless --task and --signals say otherwise)")
    bench.flag("--json", help="print one JSON object")
    bench.group(PARTICLE_GROUP)
    add_size_options(bench)
    add_learning_options(bench)
    _add_signal_options(bench)


def register(sub) -> None:
    _register_run(sub)
    _register_sweep(sub)
    _register_bench(sub)
