"""Whether a change moved the signals learner's numbers: record its runs on one tree, compare on another.

Usage (the old tree from ``git worktree add /tmp/old REV``)::

    PYTHONPATH=/tmp/old python benchmarks/signals_identity.py record /tmp/signals_ref.npz
    python benchmarks/signals_identity.py compare /tmp/signals_ref.npz

Two runs of 40 steps on ``gridworld:3`` with synthetic signals, seed 3, in each of eight configurations
(every planner and likelihood, both temperings, posterior labels, the power prior, calibration, the guidance
frame): every metric, log part and diagnostic must be equal bit for bit. ``compare`` exits 1 naming the arrays
that moved.
"""

from __future__ import annotations

import sys

import numpy as np

from birl_jax.configs import SignalsConfig
from birl_jax.runner import run_batch
from birl_jax.signals.datasets import load_signals
from birl_jax.signals.frames import num_meanings
from birl_jax.signals.sweep import signals_runner
from birl_jax.signals.worlds import parse_world

OLD = {"learner_alpha": 0.1}  # the defaults before the frame's: pinned, so that the old cases stay comparable
CASES = {  # the old defaults pinned (planner, learner alpha; guidance's likelihood, labels, confidence), then the new
    "epsilon_greedy": {**OLD, "planner": "epsilon-greedy"},
    "greedy_model": {**OLD, "planner": "greedy", "likelihood": "model"},
    "random_simple_posterior": {**OLD, "planner": "random", "likelihood": "simple", "labels": "posterior"},
    "task_uncertainty_pairwise": {**OLD, "planner": "task-uncertainty", "confidence_rule": "pairwise"},
    "signal_uncertainty_thesis": {**OLD, "planner": "signal-uncertainty", "planner_samples": 5, "tempering": "thesis"},
    "signal_and_goal_power": {**OLD, "planner": "signal-and-goal", "planner_samples": 5, "power_prior": True},
    "calibration": {**OLD, "calibration": 8, "planner": "epsilon-greedy"},
    "guidance": {**OLD, "frame": "guidance", "planner": "signal-uncertainty", "planner_samples": 4,
                 "likelihood": "matching", "labels": "prior", "confidence": 0.9},
    "defaults": {"planner_samples": 5},
    "guidance_defaults": {"frame": "guidance", "planner_samples": 4, "label_particles": 4},
}


def outputs() -> dict[str, np.ndarray]:
    """Every case's metrics, log and diagnostics, by ``case/part/name``."""
    world, out = parse_world("gridworld:3"), {}
    for case, fields in CASES.items():
        try:
            config = SignalsConfig(signals="synthetic:d=2,quality=0.9-1.0", steps=40, batch_runs=1, **fields)
        except TypeError:  # a field this tree does not have (an older tree): that case is not recorded
            print(f"{case}: not in this tree's SignalsConfig, skipped", file=sys.stderr)
            continue
        data = load_signals(config.signals, num_meanings(config.frame))
        # an [8] input: what the runner took before run inputs became any pytree (the signals run ignores it)
        result = run_batch(signals_runner(world, data, config), 3, [0, 1], np.zeros(8))
        out.update({f"{case}/metrics/{k}": v for k, v in result.metrics.items()})
        out.update({f"{case}/log/{i}": v for i, v in enumerate(result.log)})
        out.update({f"{case}/info/{k}": v for k, v in result.info.items()})
    return out


def main(argv: list[str]) -> int:
    if len(argv) != 2 or argv[0] not in ("record", "compare"):
        print(__doc__, file=sys.stderr)
        return 2
    mode, path = argv
    found = outputs()
    if mode == "record":
        np.savez(path, **found)
        print(f"recorded {len(found)} arrays in {path}")
        return 0
    with np.load(path) as stored:
        reference = dict(stored)
    moved = sorted(k for k in reference if k not in found or not np.array_equal(reference[k], found[k], equal_nan=True))
    moved += sorted(k for k in found if k not in reference)
    print(f"{len(reference) - len(moved)} of {len(reference)} arrays equal" + (f"; moved: {', '.join(moved)}"
                                                                               if moved else ""))
    return 1 if moved else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
