"""Learner families: one record each, one registry, one lookup.

A family is a learner with its teacher and its task notion: the particle learner of Lopes et al. (2011) on
``chain``, ``grid`` and ``object_collecting`` tasks, and the signals learner of Grizou et al. (2013-2014) on
worlds (``gridworld:N``, ``pick_and_place``, a world ``.npz``) with unlabelled teaching signals. Everything a
command needs to know about a family is its ``Family`` record: which ``--task`` specs are its own, the
``kind`` its sweeps write in ``config.json``, the ``format`` its session logs write in their header, the
names of its metrics and log arrays, and its side of each command (``Commands``). ``family_of`` reads what
both families write, so no command guesses a family from anything else; a third family is one ``register``.

This module imports no JAX: the commands look a family up before they start it.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from typing import NamedTuple

__all__ = ["Commands", "DEFAULT_KIND", "Family", "FamilyError", "PARTICLE", "SIGNALS", "all_families",
           "family_named", "family_of", "family_of_config", "family_of_log", "family_of_sweep", "family_of_task",
           "log_formats", "register", "unregister"]

_INF = float("inf")
DEFAULT_KIND = "particle"  # a task no other family claims, and a sweep written before sweeps named their kind


class FamilyError(ValueError):
    """A family that no registered one is (the message names the input and the known families)."""


class Commands(NamedTuple):
    """A family's side of the commands, each returning the exit status.

    ``run(args, options)`` and ``sweep(args, options)`` take the parsed arguments and the resolved options
    (``cli.options.resolve``; the seed resolved, the output paths checked); ``summary(args, metrics,
    conditions)`` and ``plot(args, metrics, conditions)`` a sweep's read files (metrics ``[conditions, runs,
    steps + 1]``); ``replay(args)`` a session log (``args.log``); ``rerun(args)`` and ``diagnose(args)`` a
    sweep's folder (``args.dir``), None where the family has none (the command says so in one line).
    """

    run: Callable[..., int]
    sweep: Callable[..., int]
    summary: Callable[..., int]
    plot: Callable[..., int]
    replay: Callable[..., int]
    rerun: Callable[..., int] | None = None
    diagnose: Callable[..., int] | None = None
    teach: Callable[..., int] | None = None


class Family(NamedTuple):
    """One learner family.

    Attributes:
      kind: the ``kind`` its sweeps write in ``config.json``.
      owns_task: whether a ``--task`` spec names one of its tasks.
      log_format: the ``format`` of its session logs' first line (None: it writes none).
      metric_names: its runs' metrics (``[steps + 1]`` each; a sweep's ``metrics.npz``).
      log_names: the chunk files' names of its runs' log parts (``[steps]`` each).
      commands: its ``Commands``, imported when first asked for (they import JAX).
      metric_bounds: ``(name, low, high, nan_allowed)`` of the metrics whose values have bounds: what a sweep's
        reader checks (a damaged ``metrics.npz`` is named, not tabulated).
      condition_keys: the fields every condition of its sweeps' ``conditions.json`` has (a folder whose files
        come from two families is named).
    """

    kind: str
    owns_task: Callable[[str], bool]
    log_format: str | None
    metric_names: tuple[str, ...]
    log_names: tuple[str, ...]
    commands: Callable[[], Commands]
    metric_bounds: tuple[tuple[str, float, float, bool], ...] = ()
    condition_keys: tuple[str, ...] = ()


def _particle_commands() -> Commands:
    from birl_jax.cli import learning, results, sessions, teach

    return Commands(learning.run_particle, learning.sweep_particle, results.summary_particle, results.plot_particle,
                    sessions.replay_particle, results.rerun_particle, results.diagnose_particle, teach.teach_particle)


def _signals_commands() -> Commands:
    from birl_jax.cli import signals, teach

    return Commands(signals.run_signals, signals.sweep_signals, signals.summary_signals, signals.plot_signals_sweep,
                    signals.replay_signals, teach=teach.teach_signals)


def _is_world_spec(spec: str) -> bool:
    from birl_jax.signals.worlds import is_world_spec

    return is_world_spec(spec)


PARTICLE = Family(
    kind="particle",
    owns_task=lambda spec: True,  # the default: its task parser names the tasks it knows
    log_format="birl-session/1",
    metric_names=("policy_loss", "wrong_action_fraction", "true_profile_weight", "mixture_tv", "symbols_correct",
                  "identifiable_symbols_correct", "heard_symbols", "heard_symbols_correct",
                  "heard_distinguishable_symbols", "heard_distinguishable_symbols_correct"),
    log_names=("log_states", "log_actions", "log_utterances"),
    commands=_particle_commands,
    metric_bounds=(("policy_loss", -1e-3, _INF, True),  # NaN: a step --metric-every does not measure
                   *((name, 0.0, 1.0, True) for name in ("wrong_action_fraction", "true_profile_weight",
                                                         "mixture_tv")),
                   *((name, 0.0, _INF, True) for name in (
                       "symbols_correct", "identifiable_symbols_correct", "heard_symbols", "heard_symbols_correct",
                       "heard_distinguishable_symbols", "heard_distinguishable_symbols_correct"))),
    condition_keys=("profile", "strategy"))

SIGNALS = Family(
    kind="signals",
    owns_task=_is_world_spec,
    log_format="birl_jax.signals.session",
    metric_names=("tasks_right", "tasks_wrong", "decoder_accuracy", "labels_right", "target_posterior", "confident"),
    log_names=("log_states", "log_actions", "log_signals"),
    commands=_signals_commands,
    metric_bounds=(("tasks_right", 0.0, _INF, False), ("tasks_wrong", 0.0, _INF, False),
                   *((name, 0.0, 1.0, True) for name in ("decoder_accuracy", "labels_right")),  # NaN: no signal yet
                   ("target_posterior", 0.0, 1.0, False), ("confident", 0.0, 1.0, False)),
    condition_keys=("calibration", "likelihood"))  # the planner: "planner" ("strategy" in older sweeps)

_REGISTRY: dict[str, Family] = {PARTICLE.kind: PARTICLE, SIGNALS.kind: SIGNALS}


def register(family: Family) -> Family:
    """Add a family (refused if its ``kind`` or ``log_format`` is taken); returns it."""
    if family.kind in _REGISTRY:
        raise FamilyError(f"kind: a family {family.kind!r} is registered already")
    if family.log_format is not None and any(f.log_format == family.log_format for f in _REGISTRY.values()):
        raise FamilyError(f"log_format: {family.log_format!r} is another family's")
    _REGISTRY[family.kind] = family
    return family


def unregister(kind: str) -> None:
    """Remove a family added by ``register`` (the two built-in ones stay)."""
    if kind in (PARTICLE.kind, SIGNALS.kind):
        raise FamilyError(f"kind: {kind!r} is built in")
    _REGISTRY.pop(kind, None)


def family_named(kind: str) -> Family:
    """The family of a ``kind``."""
    try:
        return _REGISTRY[kind]
    except KeyError:
        raise FamilyError(f"kind: {kind!r} is not a learner family; known: {', '.join(_REGISTRY)}") from None


def family_of_task(spec: str | None) -> Family:
    """The family whose tasks ``spec`` names: the first other family that claims it, else the particle
    learner's (whose parser names the tasks it knows)."""
    for family in _REGISTRY.values():
        if family.kind != DEFAULT_KIND and isinstance(spec, str) and family.owns_task(spec):
            return family
    return _REGISTRY[DEFAULT_KIND]


def family_of_sweep(folder: str) -> Family:
    """The family of a sweep folder: its ``config.json``'s ``kind`` (a sweep written before sweeps named it,
    or a folder of ``metrics.npz`` alone: the particle learner's)."""
    try:
        with open(os.path.join(folder, "config.json")) as f:
            config = json.load(f)
    except FileNotFoundError:  # a folder of metrics.npz alone: the family whose metrics it holds
        return _family_of_metrics(os.path.join(folder, "metrics.npz"))
    except (OSError, ValueError) as err:
        raise FamilyError(f"{folder}: config.json cannot be read ({err})") from None
    return family_of_config(config, folder)


def family_of_config(config: dict, where: str = "config.json") -> Family:
    """The family of a sweep's read ``config.json``: its ``kind`` (none: a particle sweep written before sweeps
    named it)."""
    kind = config.get("kind", DEFAULT_KIND) if isinstance(config, dict) else None
    if not isinstance(kind, str):
        raise FamilyError(f"{where}: config.json's kind must be a string, got {kind!r}")
    return family_named(kind)


def _family_of_metrics(path: str) -> Family:
    """The family whose every metric a ``metrics.npz`` holds (the particle learner's if none or several)."""
    import zipfile

    try:
        with zipfile.ZipFile(path) as archive:
            held = {name.removesuffix(".npy") for name in archive.namelist()}
    except (OSError, zipfile.BadZipFile):
        return _REGISTRY[DEFAULT_KIND]
    found = [family for family in _REGISTRY.values() if set(family.metric_names) <= held]
    return found[0] if len(found) == 1 else _REGISTRY[DEFAULT_KIND]


def log_format(path: str) -> str | None:
    """The ``format`` of a session log's first line (None if it has none or is not a JSON Lines file)."""
    try:
        with open(path, "rb") as f:
            first = f.readline(1 << 20)
        header = json.loads(first)
    except (OSError, ValueError, RecursionError):
        return None
    return header.get("format") if isinstance(header, dict) else None


def all_families() -> list[Family]:
    """The registered families, in registration order."""
    return list(_REGISTRY.values())


def log_formats() -> list[str]:
    """The ``format`` each registered family's session logs write (in registration order)."""
    return [family.log_format for family in all_families() if family.log_format is not None]


def family_of_log(path: str) -> Family:
    """The family of a session log: the family whose ``log_format`` its header names (a file with no
    readable header, or another format: the particle learner's, whose reader says what is wrong with it)."""
    return _family_of_format(log_format(path))


def _family_of_format(found: str | None) -> Family:
    matches = [family for family in _REGISTRY.values() if found is not None and family.log_format == found]
    return matches[0] if matches else _REGISTRY[DEFAULT_KIND]


def family_of(source: str | None) -> Family:
    """The family of a sweep folder, a session log or a ``--task`` spec, in that order of reading ``source``."""
    if isinstance(source, str) and os.path.isdir(source):
        return family_of_sweep(source)
    found = log_format(source) if isinstance(source, str) and os.path.isfile(source) else None
    return _family_of_format(found) if found is not None else family_of_task(source)
