"""The parser of every command, and ``main``."""

from __future__ import annotations

import argparse
import os
import sys

from birl_jax import __version__
from birl_jax.cli import learning, results, sessions, teach
from birl_jax.cli.options import UsageError

__all__ = ["build_parser", "main"]

DESCRIPTION = """\
Learn a task from a teacher whose feedback protocol and words are unknown (Lopes,
Cederborg, Oudeyer 2011), batched in JAX. birl-jax COMMAND --help shows a command's
options, each with its default."""


class _Parser(argparse.ArgumentParser):
    """argparse's parser, whose refusals are one line (its usage block is ``--help``'s)."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} ({self.prog} --help lists the options)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="birl-jax", description=DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version", version=f"birl-jax {__version__}",
                        help="print the version (the package's one: birl_jax.__version__) and exit")
    parser.add_argument("--debug", action="store_true",
                        help="show the traceback of an unexpected error, and XLA's own log lines (default: one line "
                             "naming the error; the commands say what they compile)")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for family in (sessions, learning, results, teach):
        family.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    # Before JAX is imported: hide XLA's "Very slow compile? ... file a bug" alarms (C++ ERROR lines; JAX has no
    # finer switch), which the commands' own lines replace by saying what is compiling.
    if not args.debug:
        os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "3")
    try:
        return args.handler(args)
    except UsageError as err:
        print(f"birl-jax {args.command}: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"birl-jax {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # the reader left (``| head``): stop quietly, as other command-line tools do
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no second error when Python flushes
        return 141
    except Exception as err:  # anything else that escapes: one line, the traceback behind --debug
        if args.debug:
            raise
        message = str(err).strip().splitlines()[0] if str(err).strip() else ""
        print(f"birl-jax {args.command}: error: {type(err).__name__}{': ' + message if message else ''} "
              f"(birl-jax --debug {args.command} ... shows the traceback)", file=sys.stderr)
        return 1
