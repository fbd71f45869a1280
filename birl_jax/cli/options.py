"""Flags from config fields, one default per option, TOML layering, and the usage errors they raise.

Every command declares its flags through a ``Command``: a config field
(``birl_jax.options.option``) becomes a flag with the field's help and
default, a command's own option is declared once with ``Command.add``; the
parser's defaults are None so that an option's value is resolved in layers
(``resolve``): its one default, then the ``--config`` TOML file, then the
flags given. The help shows each default.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
from typing import Any

from birl_jax.configs import TASK_NAMES
from birl_jax.options import flag_of, flags_in, option_fields
from birl_jax.validation import require_integer

__all__ = ["MAX_SEED", "Command", "UsageError", "add_size_options", "add_task_options", "config_from", "dest_of", "finite_float", "integer",
           "non_negative_int", "output_file", "output_folder", "parse_list", "positive_int", "resolve", "seed_int", "seed_of", "task_from",
           "usage_error"]

_BOOKKEEPING = ("handler", "command", "defaults", "config", "config_keys", "fields", "overrides", "groups")


class UsageError(ValueError):
    """A bad command-line value; printed without a traceback, exit status 2."""


def usage_error(err: Exception, classes=()) -> UsageError:
    """A library error as a usage error, its ``Class.field`` names written as flags."""
    return UsageError(flags_in(str(err), classes))


def dest_of(field: dataclasses.Field) -> str:
    """The parsed option's name of a config field (its flag's, with underscores)."""
    return flag_of(field)[2:].replace("-", "_")


def _shown(value) -> str:
    if isinstance(value, (list, tuple)):
        return ",".join(map(str, value)) or "none"
    return "none" if value is None else str(value)


def positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {text}")
    return value


MAX_SEED = 2**32 - 1  # JAX's keys hold 32 bits of a seed: a larger one would alias a smaller one


def seed_int(text: str) -> int:
    """A seed flag: an integer in 0..2**32 - 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer in 0..{MAX_SEED}, got {text}") from None
    if not 0 <= value <= MAX_SEED:
        raise argparse.ArgumentTypeError(f"must be an integer in 0..{MAX_SEED} (JAX keys hold 32 bits of a seed), "
                                         f"got {text}")
    return value


def seed_of(options: dict, field: str = "seed") -> int:
    """The resolved seed (a flag or a TOML value) as an integer in 0..2**32 - 1."""
    return require_integer(f"{flag_of(field)}:", options.get(field), low=0, high=MAX_SEED, error=UsageError)


def counted(count: int, noun: str) -> str:
    """``"1 condition"``, ``"2 conditions"``: a count and its noun, plural unless one."""
    return f"{count} {noun}" + ("" if count == 1 else "s")


def sweep_written(out: str, shape: tuple[int, ...], first_run: int | None = None) -> str:
    """What a sweep command prints at its end, of its metrics' ``shape`` ``[conditions, runs, steps + 1]`` (with
    ``first_run``, the runs' range too: ``merge``'s)."""
    runs = f"{counted(shape[0], 'condition')} x {counted(shape[1], 'run')}"
    if first_run is not None:
        runs += f" {first_run}..{first_run + shape[1] - 1}"
    return f"wrote {out}/metrics.npz ({runs} x {shape[2]} steps)"


def _makeable(flag: str, folder: str) -> None:
    """Refuse ``folder`` unless it exists or can be made: its deepest existing ancestor a writable folder."""
    import os

    from birl_jax.paths import nearest_existing

    existing = nearest_existing(folder)
    if not os.path.isdir(existing):
        raise UsageError(f"{flag}: {existing} is a file, so the folder {folder} cannot be made")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise UsageError(f"{flag}: the folder {existing} is not writable")


def output_file(flag: str, path: str | None, suffix: str | None = None) -> str | None:
    """``path`` if a file can be written there: not a folder, its folder existing or makeable (made, with its
    parents, when the file is written), and (with ``suffix``) ending so (a plot library adds ``.png`` to a name
    without it). Checked before any work."""
    import os

    if path is None:
        return None
    if os.path.isdir(path):
        raise UsageError(f"{flag}: {path} is a folder; give a file name" + (f" ending in {suffix}" if suffix else ""))
    _makeable(flag, os.path.dirname(os.path.abspath(path)))
    if suffix is not None and not path.lower().endswith(suffix):
        raise UsageError(f"{flag}: {path} must end in {suffix}")
    return path


def output_folder(flag: str, path: str) -> str:
    """``path`` if a folder can be used or made there (with its parents, when the command writes): not a file,
    no file in the way, its deepest existing ancestor writable."""
    import os

    if os.path.exists(path) and not os.path.isdir(path):
        raise UsageError(f"{flag}: {path} is a file, not a folder")
    _makeable(flag, os.path.abspath(path))
    return path


def finite_float(text: str) -> float:
    """A float flag: a finite number (NaN and infinities are refused before any work)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number, got {text}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be a finite number, got {text}")
    return value


def non_negative_int(text: str) -> int:
    value = int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be an integer >= 0, got {text}")
    return value


def _dest_of(flags: tuple[str, ...]) -> str:
    """argparse's destination of an option named ``flags``: ``--n-reward`` -> ``n_reward``."""
    return flags[0].lstrip("-").replace("-", "_")


class Command:
    """One subcommand's parser, with each option's default recorded once (``defaults``) and shown in its help."""

    def __init__(self, sub, name: str, help: str, handler):
        self.parser = sub.add_parser(name, help=help, description=help)
        self._target = self.parser  # where ``add`` puts an option: the parser, or the group ``group`` opened
        self.defaults: dict[str, Any] = {}
        self.config_keys: set[str] = set()  # the options a --config file may set
        self.fields: dict[str, dataclasses.Field] = {}  # the options that are config fields, by dest
        self.overrides: dict[str, Any] = {}  # this command's own defaults of config fields, by dest
        self.groups: dict[str, str | None] = {}  # each option's --help group (None: shared), by dest
        self._title: str | None = None
        self.parser.set_defaults(handler=handler, defaults=self.defaults, config_keys=self.config_keys,
                                 fields=self.fields, overrides=self.overrides, groups=self.groups)

    def add(self, *flags: str, default=None, help: str, type=str, dest: str | None = None, in_file: bool = True,
            default_text: str | None = None, **kwargs) -> None:
        """A command option: argparse sees default None; ``default`` is its one default (``resolve``)."""
        dest = dest or _dest_of(flags)
        type = finite_float if type is float else type  # every float option finite, in one place
        self.defaults[dest] = default
        self.groups[dest] = self._title
        if in_file:
            self.config_keys.add(dest)
        shown = default_text if default_text is not None else _shown(default)
        suffix = "(required)" if kwargs.get("required") else f"(default: {shown})"
        self._target.add_argument(*flags, dest=dest, type=type, default=None, help=f"{help} {suffix}", **kwargs)

    def group(self, title: str | None, description: str | None = None) -> None:
        """Put the options added from now on under ``title`` in ``--help`` (None: back to the ungrouped ones)."""
        self._target = self.parser if title is None else self.parser.add_argument_group(title, description)
        self._title = title

    def add_fields(self, cls, *, defaults: dict | None = None) -> None:
        """A flag per option field of the config dataclass ``cls`` (``defaults``: this command's own)."""
        for field in option_fields(cls):
            default = (defaults or {}).get(field.name, field.default)
            self.fields[dest_of(field)] = field
            if field.name in (defaults or {}):
                self.overrides[dest_of(field)] = default
            self.add(flag_of(field), *field.metadata.get("aliases", ()), default=default,
                     help=field.metadata["help"], type=field.metadata["type"], dest=dest_of(field),
                     default_text=field.metadata.get("shown"))

    def flag(self, *flags: str, help: str) -> None:
        """A switch (off by default)."""
        self.groups[_dest_of(flags)] = self._title
        self._target.add_argument(*flags, action="store_true", help=help)


def _file_options(path, allowed: set[str]) -> dict:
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
    for key, value in options.items():
        if isinstance(value, float) and not math.isfinite(value):
            raise UsageError(f"--config: {path}: {key} must be a finite number, got {value}")
    unknown = sorted(set(options) - allowed)
    if unknown:
        raise UsageError(f"--config: unknown option(s) {', '.join(unknown)} in {path}; "
                         f"allowed: {', '.join(sorted(allowed))}")
    return options


def given_options(args) -> set[str]:
    """The options (dests) a user gave: on the command line or in the ``--config`` file."""
    on_line = {key for key, value in vars(args).items()
               if key not in _BOOKKEEPING and value is not None and value is not False}  # 0 is given, False not
    return on_line | set(_file_options(getattr(args, "config", None), args.config_keys))


def refuse_other_groups(args, own: str, where: str, allowed: set[str] = frozenset()) -> None:
    """Refuse, in one line, a given option of another ``--help`` group than ``own`` (shared ones, group None,
    and ``allowed`` pass): a flag the command's learner would silently ignore. ``where``: why ``own`` applies."""
    for dest in sorted(given_options(args) - set(allowed)):
        group = args.groups.get(dest)
        if group is not None and group != own:
            raise UsageError(f"--{dest.replace('_', '-')}: an option of {group}, not used by {where}; drop it")


def resolve(args, defaults: dict | None = None) -> dict:
    """An option's value in layers: its default (or ``defaults``: a taught log's), the TOML file, the flags."""
    resolved = {**args.defaults, **(defaults or {})}
    resolved.update(_file_options(getattr(args, "config", None), args.config_keys))
    for key, value in vars(args).items():
        if value is not None and key not in _BOOKKEEPING:
            resolved[key] = value
    return resolved


def config_from(cls, options: dict, **fields):
    """``cls`` from the resolved options that are its option fields (plus ``fields``); usage errors by flag."""
    from birl_jax.validation import is_integer

    values = dict(fields)
    for field in option_fields(cls):
        if dest_of(field) in options and field.name not in fields:
            value = options[dest_of(field)]
            values[field.name] = float(value) if field.metadata["type"] is float and is_integer(value) else value
    try:
        return cls(**values)
    except (ValueError, TypeError) as err:
        raise usage_error(err, (cls,)) from None


def parse_list(text, field: str, kind, allowed=None) -> list:
    """A comma-separated list (or a TOML list) of ``kind``, each in ``allowed``."""
    items = text if isinstance(text, list) else str(text).split(",")
    try:
        values = [kind(str(item).strip()) for item in items if str(item).strip()]
    except ValueError:
        raise UsageError(f"{flag_of(field)}: expected a comma-separated list, got {text!r}") from None
    if not values:
        raise UsageError(f"{flag_of(field)}: expected at least one value")
    if allowed is not None:
        bad = [v for v in values if v not in allowed]
        if bad:
            raise UsageError(f"{flag_of(field)}: {bad[0]!r} is not allowed; allowed: {', '.join(map(str, allowed))}")
    return values


def integer(options: dict, field: str, low: int = 1) -> int:
    """The resolved option ``field`` as an integer ``>= low``."""
    return require_integer(f"{flag_of(field)}:", options.get(field), low=low, error=UsageError)


def add_task_options(command: Command, default: str | None = "object_collecting", sizes: bool = True) -> None:
    """``--task`` and (``sizes``) its size flags (``add_size_options``)."""
    command.add("--task", default=default, help=f"the task: {', '.join(TASK_NAMES)}, or (run, sweep) a world with "
                "enumerated task hypotheses: gridworld:N, pick_and_place or a world .npz (with --signals)")
    if sizes:
        add_size_options(command)


def add_size_options(command: Command) -> None:
    """The particle learner's task sizes: ``--size``, ``--n``, ``--n-classes``."""
    command.add("--size", type=positive_int, help="grid side (grid, object task)", default_text="the task's")
    command.add("--n", type=positive_int, help="chain length (chain)", default_text="the task's")
    command.add("--n-classes", type=positive_int, help="object classes (object task)", default_text="the task's")


def task_from(options: dict):
    """The task the resolved options name."""
    name = options.get("task")
    if name not in TASK_NAMES:
        raise UsageError(f"--task: unknown task {name!r}; allowed: {', '.join(TASK_NAMES)}")
    from birl_jax.tasks import parse_task

    sizes = {field: options[field] for field in ("size", "n", "n_classes") if options.get(field) is not None}
    try:
        return parse_task(name, **sizes)
    except ValueError as err:
        raise UsageError(str(err)) from None
