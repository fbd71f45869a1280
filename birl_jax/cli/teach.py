"""``teach``: a person teaches the learner, in a web page or the terminal, every step logged first."""

from __future__ import annotations

import os
import sys

from birl_jax.cli.options import (
    Command,
    UsageError,
    positive_int,
    resolve,
    seed_int,
    usage_error,
)
from birl_jax.cli.runtime import use_compilation_cache

__all__ = ["new_log_name", "register"]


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
                                 n_reward=options["n_reward"], max_steps=options["max_steps"], seed=options["seed"],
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


def _serve(session, args) -> int:
    from birl_jax.teach.terminal import print_summary
    from birl_jax.teach.web import serve

    try:
        result = serve(session, host=args.host, port=args.port, announce=lambda text: print(text, flush=True))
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
    from birl_jax.session import SessionLogError

    own = resolve(args)
    args.ui, args.port, args.host = own["ui"], own["port"], own["host"]  # their one defaults (Command)

    if args.ui not in ("web", "terminal"):
        raise UsageError(f"--ui: {args.ui!r} is not allowed; allowed: web, terminal")
    if not 0 <= args.port <= 65535:
        raise UsageError(f"--port: must be in 0..65535 (0: any free port), got {args.port}")
    try:
        session = _session(args)
    except (ValueError, FileExistsError, SessionLogError) as err:
        raise usage_error(err) from None
    use_compilation_cache()
    if args.ui == "terminal":
        from birl_jax.teach.terminal import run_terminal

        return run_terminal(session)
    return _serve(session, args)


def register(sub) -> None:
    import dataclasses

    from birl_jax.configs import UNKNOWN_WORDS, LearnerConfig, TeachOptions

    defaults = {field.name: field.default for field in dataclasses.fields(TeachOptions)}
    teach = Command(sub, "teach", "a person teaches the learner, in a web page or in the terminal; every step is "
                                  "logged (a session log) before the learner updates", _cmd_teach)
    teach.add("--task", default="object_collecting", help="the task (object_collecting)")
    teach.add("--size", type=positive_int, default=4, help="the grid's side")
    teach.add("--words", default_text=",".join(UNKNOWN_WORDS), help="the unknown words, comma-separated")
    teach.add("--strategy", default=defaults["strategy"], help="active or random query states")
    teach.add("--max-steps", type=positive_int, default=defaults["max_steps"],
              help="the learner's history capacity: the session ends when it is full")
    teach.add("--seed", type=seed_int, default=defaults["seed"], help="the session's seed")
    teach.add("--log", default_text="session-DATE-TIME.jsonl", help="the session log to write; never overwritten")
    teach.add("--resume", metavar="LOG", in_file=False, default_text="a new session",
              help="continue the session of this log (its task, words and seed come from its header)")
    teach.add("--ui", default="web", in_file=False, help="web or terminal")
    teach.add("--port", type=int, default=8765, in_file=False, help="the web page's port; 0: any free")
    teach.add("--host", default="127.0.0.1", in_file=False, help="the web page's address")
    teach.add_fields(LearnerConfig, defaults={"n_reward": defaults["n_reward"]})  # every learner option


_TEACH_OWN = ("n_reward", "epsilon")  # learner fields that are TeachOptions' own (written to the header as such)
