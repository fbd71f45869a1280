"""Rerun chosen runs of a finished sweep, as they were or with learner fields changed, and compare.

Each run is rerun with the sweep's own keys and configuration (``config.json``),
its learner changed by ``settings`` (``LearnerConfig`` fields). Unchanged, a
rerun must give the stored metrics bit for bit (``birl-jax rerun`` exits 1
where it does not); changed, it shows what the change does to those runs.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np

from birl_jax.sweep import SweepError, read_sweep

__all__ = ["Rerun", "rerun_sweep_runs"]


class Rerun(NamedTuple):
    """One condition's reruns: a record per run, whether all came back bit-identical, and the seconds taken."""

    condition: int
    records: list[dict[str, Any]]
    identical: bool
    seconds: float


def _learner(base, settings: dict):
    fields = {f.name for f in dataclasses.fields(base.learner)}
    unknown = [name for name in settings if name not in fields]
    if unknown:
        raise SweepError(f"--set: {', '.join(unknown)} not a learner field; allowed: {', '.join(sorted(fields))}")
    try:
        return dataclasses.replace(base.learner, **settings)  # validated by LearnerConfig
    except (ValueError, TypeError) as err:
        raise SweepError(f"--set: {err}") from None


def _check_picks(picks: Sequence[tuple[int, Sequence[int]]], conditions: list, config: dict) -> None:
    first = config.get("first_run", 0)
    for c, runs in picks:
        if not 0 <= c < len(conditions):
            raise SweepError(f"--runs: condition {c} is not in 0..{len(conditions) - 1}")
        bad = [r for r in runs if not first <= r < first + config["runs"]]
        if bad:
            raise SweepError(f"--runs: runs {bad} are not in {first}..{first + config['runs'] - 1}")


def _summary(metrics: dict, row, solved) -> dict[str, float | int]:
    return {"policy_loss": float(metrics["policy_loss"][row, -1]), "steps_to_solve": int(solved),
            "true_profile_weight": float(metrics["true_profile_weight"][row, -1])}


def rerun_sweep_runs(folder: str, picks: Sequence[tuple[int, Sequence[int]]], settings: dict | None = None):
    """Rerun ``picks`` (``(condition index, run indices)`` pairs) of the sweep in ``folder``; yields a ``Rerun``
    per pair, every argument checked before any work (``SweepError`` names the flag)."""
    from birl_jax.experiment import config_from_description
    from birl_jax.report import steps_to_solve
    from birl_jax.runner import make_runner, run_batch
    from birl_jax.tasks import make_task
    from birl_jax.teacher import pure_mixture

    metrics, conditions, config = read_sweep(folder)
    task = make_task(config["task"])
    base = config_from_description(task, config["run_config"])
    learner = _learner(base, dict(settings or {}))
    _check_picks(picks, conditions, config)
    runners = {}
    for c, runs in picks:
        condition, tic = conditions[c], time.perf_counter()
        strategy, rows = condition["strategy"], np.asarray(runs) - config.get("first_run", 0)
        if strategy not in runners:
            shared = next(iter(runners.values())).learner if runners else None
            runners[strategy] = make_runner(task, dataclasses.replace(base, learner=learner, strategy=strategy),
                                            learner=shared)
        rerun = run_batch(runners[strategy], config["seed"], runs, pure_mixture(condition["profile"])).metrics
        stored = {name: metrics[name][c, rows] for name in metrics}
        identical = all(np.array_equal(rerun[name], stored[name], equal_nan=True) for name in metrics)
        before, after = steps_to_solve(stored["policy_loss"]), steps_to_solve(rerun["policy_loss"])
        records = [{"condition": c, "profile": condition["profile"], "strategy": strategy, "run": int(r),
                    "stored": _summary(stored, i, before[i]), "rerun": _summary(rerun, i, after[i])}
                   for i, r in enumerate(runs)]
        yield Rerun(c, records, identical, time.perf_counter() - tic)
