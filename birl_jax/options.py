"""Config fields that are also command-line options: one home for an option's name, default, help and type.

A field made with ``option(default, help, type)`` is shown on the command
line as ``--name-with-dashes`` (``flag_of``) with that help and its default
(``birl_jax.cli.options`` renders them). Its check lives in its dataclass's
``validate``, which names it ``Class.field`` (``birl_jax.validation``'s
wording); the CLI turns those names into flags with ``flags_in``, one function.
"""

from __future__ import annotations

import dataclasses
import re
from typing import Any

__all__ = ["DEFAULT_EPSILON", "flag_of", "flags_in", "option", "option_fields"]

# The paper's perceptual noise: the teacher's and (by default) the learner's.
DEFAULT_EPSILON = 0.1


def option(default, help: str, type: Any = None, flag: str | None = None, shown: str | None = None,
           aliases: tuple[str, ...] = ()) -> Any:
    """A config field shown on the command line with this help text (``flag`` overrides ``flag_of``; ``shown``
    is how the help states the default, where the value itself would not say it; ``aliases``: other flags
    that set it, kept for compatibility)."""
    return dataclasses.field(default=default, metadata={"help": help, "type": type, "flag": flag, "shown": shown,
                                                        "aliases": tuple(aliases)})


def option_fields(cls) -> list[dataclasses.Field]:
    """The fields of a config dataclass that are command-line options."""
    return [field for field in dataclasses.fields(cls) if "help" in field.metadata]


def flag_of(field: str | dataclasses.Field) -> str:
    """The flag of a field: ``n_reward`` -> ``--n-reward`` (or the field's own ``flag``)."""
    if isinstance(field, dataclasses.Field):
        if field.metadata.get("flag"):
            return field.metadata["flag"]
        field = field.name
    return "--" + field.replace("_", "-")


_FIELD_NAME = re.compile(r"\b([A-Z]\w*Config|TeachOptions)\.(\w+)")


def flags_in(message: str, classes=()) -> str:
    """A library message with its ``Class.field`` names as flags (``LearnerConfig.n_reward`` -> ``--n-reward``)."""
    known = {cls.__name__: {f.name: flag_of(f) for f in dataclasses.fields(cls)} for cls in classes}

    def replace(match):
        return known.get(match[1], {}).get(match[2]) or flag_of(match[2])

    return _FIELD_NAME.sub(replace, message)
