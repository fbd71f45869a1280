"""``teach``: a person teaches the learner, in a web page or the terminal, every step logged first.

The task's family teaches (``families.Commands.teach``): the particle learner with words on the object task,
the signals learner with raw signals on a world task (``--signals live:d=N`` or ``lsl:NAME``)."""

from __future__ import annotations

import os
import sys

from birl_jax.cli.options import (
    Command,
    UsageError,
    given_options,
    positive_int,
    refuse_other_groups,
    resolve,
    seed_int,
    usage_error,
)
from birl_jax.cli.runtime import use_compilation_cache

__all__ = ["new_log_name", "register", "teach_particle", "teach_signals"]


def new_log_name(stem: str) -> str:
    """``STEM.jsonl``, or ``STEM-2.jsonl``, ... if taken (two sessions started in the same second)."""
    name, n = f"{stem}.jsonl", 1
    while os.path.exists(name):
        n += 1
        name = f"{stem}-{n}.jsonl"
    return name


def _session(args):
    """The teaching session the flags start, or the one ``--resume`` continues."""
    import time

    from birl_jax.language import UNKNOWN_WORDS
    from birl_jax.teach import TeachOptions, TeachSession

    words = None if args.words is None else tuple(w.strip() for w in args.words.split(","))
    learner_names = [dest for dest in args.fields if dest not in _TEACH_OWN]
    given = {"task": args.task, "size": args.size, "words": words, "strategy": args.strategy,
             "n_reward": args.n_reward, "max_steps": args.max_steps, "seed": args.seed, "epsilon": args.epsilon,
             "learner": {name: getattr(args, name) for name in learner_names if getattr(args, name) is not None}}
    if args.resume is not None:
        if args.log is not None and os.path.abspath(args.log) != os.path.abspath(args.resume):
            raise UsageError(f"--log: {args.log} is not the file --resume continues ({args.resume}); "
                             "omit --log or name the same file")
        return TeachSession.resume(args.resume, given)
    options = resolve(args)
    learner = {name: options[name] for name in learner_names if options[name] != args.fields[name].default}
    teach_options = TeachOptions(task={"name": options["task"], "size": options["size"]},
                                 words=UNKNOWN_WORDS if words is None else words, strategy=options["strategy"],
                                 n_reward=options["n_reward"], max_steps=options["max_steps"] or TeachOptions.max_steps,
                                 seed=options["seed"],
                                 epsilon=options["epsilon"], learner=learner)
    _check_teach_memory(teach_options)
    log = args.log or new_log_name(time.strftime("session-%Y%m%d-%H%M%S"))
    return TeachSession.start(teach_options, log)


def _check_teach_memory(options) -> None:
    """Refuse, before the log is written, a session whose learner state needs more memory than this machine has
    (``learning.check_memory`` on the session's learner)."""
    from birl_jax.cli.learning import check_memory
    from birl_jax.configs import RunConfig
    from birl_jax.tasks import make_task
    from birl_jax.teach.engine import teach_vocabulary

    task = make_task(options.task)
    learner = options.learner_config(teach_vocabulary(task, options.words))
    check_memory(task, RunConfig(learner=learner, steps=options.max_steps), "--n-reward, --max-steps, --n-tables")


def _serve(session, args, then=None) -> int:
    from birl_jax.teach.terminal import print_summary
    from birl_jax.teach.web import serve

    try:
        result = serve(session, host=args.host, port=args.port, announce=lambda text: print(text, flush=True),
                       then=then)
    except OSError as err:  # a busy port: the new session's header-only log would block the retry
        removed = session.discard()
        raise UsageError(f"{err}{f' (removed {session.log_path}, which held no step)' if removed else ''}") from None
    except KeyboardInterrupt:  # Ctrl-C before the server took over the signal
        result = None
    if result is None and not session.ready:  # Ctrl-C while the learner compiles (in a thread of its own)
        print(f"birl-jax teach: interrupted while the learner compiled; the log {session.log_path} holds no step",
              file=sys.stderr, flush=True)
        sys.stdout.flush()
        os._exit(130)  # not Python's shutdown, which would tear the interpreter down under XLA's compiling thread
    if result is None:  # interrupted (Ctrl-C): every answered step is in the log already
        result = session.done("the server was interrupted")
    if "summary" in result:
        print_summary(result, lambda text="": print(text, flush=True))
    return 0


def _cmd_teach(args) -> int:
    """``birl-jax teach``: the family of ``--task`` (or of the ``--resume`` log's header) teaches."""
    from birl_jax.families import family_of_log, family_of_task

    own = resolve(args)
    args.ui, args.port, args.host = own["ui"], own["port"], own["host"]  # their one defaults (Command)

    if args.ui not in ("web", "terminal"):
        raise UsageError(f"--ui: {args.ui!r} is not allowed; allowed: web, terminal")
    if not 0 <= args.port <= 65535:
        raise UsageError(f"--port: must be in 0..65535 (0: any free port), got {args.port}")
    if args.resume is not None and not os.path.isfile(args.resume):
        raise UsageError(f"--resume: no file {args.resume}")
    family = family_of_log(args.resume) if args.resume is not None else family_of_task(own["task"])
    teach = family.commands().teach
    if teach is None:
        raise UsageError(f"--task {own['task']}: the {family.kind} learner has no teaching session")
    return teach(args)


def teach_particle(args) -> int:
    """``teach`` of the particle learner: words on the object task."""
    from birl_jax.cli.learning import PARTICLE_GROUP
    from birl_jax.session import SessionLogError

    refuse_other_groups(args, PARTICLE_GROUP, f"the particle learner's teaching session (--task "
                                              f"{resolve(args)['task']})")
    try:
        session = _session(args)
    except (ValueError, FileExistsError, SessionLogError) as err:
        raise usage_error(err) from None
    use_compilation_cache()
    if args.ui == "terminal":
        from birl_jax.teach.terminal import run_terminal

        return run_terminal(session)
    return _serve(session, args)


def teach_signals(args) -> int:
    """``teach`` of the signals learner: raw signals on a world task, from the page, HTTP, the terminal or LSL."""
    from birl_jax.cli.learning import SIGNALS_GROUP
    from birl_jax.signals.live import SourceError
    from birl_jax.signals.log import SignalsLogError
    from birl_jax.teach.lsl import FeedError

    where = "the signals learner's teaching session"
    refuse_other_groups(args, SIGNALS_GROUP, f"{where} (--task {args.task or 'of the log'})", {"lsl_scope"})
    try:
        session, feed = _signals_session(args)
    except (ValueError, FileExistsError, SignalsLogError, SourceError, FeedError) as err:
        raise usage_error(err) from None
    use_compilation_cache()
    if args.ui == "terminal":
        from birl_jax.teach.terminal import run_signals_terminal

        return run_signals_terminal(session, feed)
    announce = lambda text: print(text, flush=True)  # noqa: E731
    return _serve(session, args, then=None if feed is None else lambda: feed.run(session, announce))


def _signals_session(args):
    """``(SignalsTeachSession, LslFeed | None)``: the session the flags start, or the one ``--resume`` continues,
    and its LSL stream when its signals come from one (resolved before the log is written)."""
    import time

    from birl_jax.teach.signals import SignalsTeachSession

    options = resolve(args)
    if args.resume is not None:
        if args.log is not None and os.path.abspath(args.log) != os.path.abspath(args.resume):
            raise UsageError(f"--log: {args.log} is not the file --resume continues ({args.resume}); "
                             "omit --log or name the same file")
        given = {dest: getattr(args, dest) for dest in ("task", "seed", "max_steps", *_signal_fields(args))}
        session = SignalsTeachSession.resume(args.resume, given)
        return session, _feed(session.source, options["lsl_scope"])
    world, source, config = _signals_setup(args, options)
    feed = _feed(source, options["lsl_scope"])
    if feed is not None:
        source = source._replace(dim=feed.dim)
    _check_signals_memory(world, source.dim, config)
    log = args.log or new_log_name(time.strftime("session-%Y%m%d-%H%M%S"))
    return SignalsTeachSession.start(world, source, config, options["seed"], log), feed


def _signal_fields(args) -> list[str]:
    """The dests of the signals learner's flags (``SignalsConfig``'s, checked against a resumed log's)."""
    from birl_jax.cli.learning import SIGNALS_GROUP

    return [dest for dest, group in args.groups.items() if group == SIGNALS_GROUP and dest in args.fields]


def _signals_setup(args, options: dict):
    """``(world, source, SignalsConfig)`` of the flags, each error naming its flag."""
    from birl_jax.cli.options import config_from
    from birl_jax.configs import SignalsConfig
    from birl_jax.signals.live import parse_source
    from birl_jax.signals.worlds import WorldError
    from birl_jax.tasks import parse_task

    if options.get("signals") is None:
        raise UsageError("--signals: teaching on a world task needs the signals' source: live:d=N (the page's pad: "
                         "live:d=2, HTTP, the terminal) or lsl:NAME (an LSL stream)")
    source = parse_source(options["signals"])
    given = {"teacher_alpha", "calibration", "calibration_correct"} & given_options(args)
    if given:
        flag = sorted(given)[0].replace("_", "-")
        raise UsageError(f"--{flag}: an option of the simulated teacher or its calibration; a person teaches "
                         "here (self-calibrating): drop it")
    config = config_from(SignalsConfig, options, steps=options["max_steps"] or SIGNALS_MAX_STEPS, batch_runs=1)
    try:
        world = parse_task(options["task"])
    except WorldError as err:
        raise UsageError(str(err)) from None
    if config.frame == "guidance" and world.num_actions < 4:
        raise UsageError(f"--frame: guidance means one of the world's first 4 actions; {world.spec} has "
                         f"{world.num_actions}")
    return world, source, config


def _feed(source, scope: str):
    """The LSL stream of an ``lsl:`` source (None for ``live``)."""
    if source.kind != "lsl":
        return None
    from birl_jax.teach.lsl import LslFeed, config_text

    config_text(scope)  # an unknown --lsl-scope is named before any stream is looked for
    print(f"birl-jax teach: resolving the LSL stream {source.stream!r} (scope {scope})...", flush=True)
    return LslFeed(source.stream, source.dim, scope)


def _check_signals_memory(world, dim: int, config) -> None:
    """Refuse, before the log is written, a session whose arrays exceed this machine's memory."""
    from birl_jax.cli.signals import check_session
    from birl_jax.signals.live import placeholder_signals

    check_session(world, placeholder_signals(dim, config.frame), config, "--task, --signals, --max-steps")


def register(sub) -> None:
    import dataclasses

    from birl_jax.cli.learning import PARTICLE_GROUP, SIGNALS_GROUP
    from birl_jax.configs import UNKNOWN_WORDS, LearnerConfig, SignalsConfig, TeachOptions

    defaults = {field.name: field.default for field in dataclasses.fields(TeachOptions)}
    teach = Command(sub, "teach", "a person teaches the learner, in a web page or in the terminal: with words "
                                  "(the object task) or with raw signals (a world task, --signals live:d=N or "
                                  "lsl:NAME); every step is logged (a session log) before the learner updates",
                    _cmd_teach)
    teach.add("--task", default="object_collecting",
              help="the task: object_collecting (words), or a world task (gridworld:N, pick_and_place, a world "
                   ".npz) taught with --signals")
    teach.add("--max-steps", type=positive_int, default_text=f"{defaults['max_steps']}; {SIGNALS_MAX_STEPS} on a "
                                                             "world task",
              help="the learner's history capacity: the session ends when it is full")
    teach.add("--seed", type=seed_int, default=defaults["seed"], help="the session's seed")
    teach.add("--log", default_text="session-DATE-TIME.jsonl", help="the session log to write; never overwritten")
    teach.add("--resume", metavar="LOG", in_file=False, default_text="a new session",
              help="continue the session of this log (its task, words and seed come from its header)")
    teach.add("--ui", default="web", in_file=False, help="web or terminal")
    teach.add("--port", type=int, default=8765, in_file=False, help="the web page's port; 0: any free")
    teach.add("--host", default="127.0.0.1", in_file=False, help="the web page's address")
    teach.group(PARTICLE_GROUP)
    teach.add("--size", type=positive_int, default=4, help="the grid's side")
    teach.add("--words", default_text=",".join(UNKNOWN_WORDS), help="the unknown words, comma-separated")
    teach.add("--strategy", default=defaults["strategy"], help="active or random query states")
    teach.add_fields(LearnerConfig, defaults={"n_reward": defaults["n_reward"]})  # every learner option
    teach.group(SIGNALS_GROUP)
    teach.add_fields(SignalsConfig)
    teach.add("--lsl-scope", default="machine", in_file=False,
              help="how far an lsl: source looks for its stream: machine (this machine only, loopback), link, "
                   "site, organization or global (a lab network); LSLAPICFG, if set, is used instead")


SIGNALS_MAX_STEPS = 500  # a world task's session: the signals learner's default history (its runs' steps)


_TEACH_OWN = ("n_reward", "epsilon")  # learner fields that are TeachOptions' own (written to the header as such)
