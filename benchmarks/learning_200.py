"""The learning check at 200 reward particles: today's learner against a reference commit's, seed by seed.

The full-size object task (8 x 8, 3 classes), profiles 1, 3, 5, 8 x active / random queries, 8 runs per
condition, 200 steps, 200 reward particles: each seed is one ``birl-jax sweep`` per learner; a run is solved
when its policy loss at step 200 is below 0.01. ``--bin`` names the learners' ``birl-jax`` executables
(``NAME=PATH``; the reference's from a checkout of its commit in its own virtual environment:
``git worktree add /tmp/ref 64835b7 && python -m venv /tmp/refenv && /tmp/refenv/bin/pip install -e /tmp/ref``).
Sweeps already in ``--out`` are kept (the comparison resumes); ``--json`` writes the solved counts.

    python benchmarks/learning_200.py --bin today=.venv/bin/birl-jax --bin 64835b7=/tmp/refenv/bin/birl-jax \\
        --seeds 5,6,7,8,9,10,11,12 --out /tmp/learning_200 --json results/learning_200.json
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess

import numpy as np

SWEEP = ["sweep", "--task", "object_collecting", "--size", "8", "--profiles", "1,3,5,8", "--strategies",
         "active,random", "--runs", "8", "--steps", "200", "--n-reward", "200"]
SOLVED = 0.01  # policy loss below this at the last step: solved


def solved_counts(folder: str) -> dict[str, int]:
    """``{"P-strategy": solved runs}`` of one sweep folder, at its last step."""
    loss = np.load(os.path.join(folder, "metrics.npz"))["policy_loss"]  # [conditions, runs, steps + 1]
    with open(os.path.join(folder, "conditions.json")) as f:
        conditions = json.load(f)
    return {f"{c['profile']}-{c['strategy']}": int((row[:, -1] < SOLVED).sum()) for c, row in zip(conditions, loss)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--bin", action="append", required=True, help="NAME=PATH of a birl-jax executable")
    parser.add_argument("--seeds", default="5,6,7,8")
    parser.add_argument("--out", required=True)
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    learners = dict(item.split("=", 1) for item in args.bin)
    seeds = [int(s) for s in args.seeds.split(",")]
    counts: dict[str, dict[int, dict[str, int]]] = {name: {} for name in learners}
    for seed in seeds:
        for name, path in learners.items():
            folder = os.path.join(args.out, f"{name}-{seed}")
            if not os.path.exists(os.path.join(folder, "metrics.npz")):
                subprocess.run([path, *SWEEP, "--seed", str(seed), "--out", folder], check=True,
                               stdout=subprocess.DEVNULL)
            counts[name][seed] = solved_counts(folder)
    summary = {}
    for name, by_seed in counts.items():
        solved = sum(sum(c.values()) for c in by_seed.values())
        total = 64 * len(by_seed)
        p = solved / total
        summary[name] = {"solved": solved, "runs": total, "fraction": p, "stderr": math.sqrt(p * (1 - p) / total),
                         "by_seed": {str(seed): sum(c.values()) for seed, c in by_seed.items()},
                         "by_condition": {key: sum(c[key] for c in by_seed.values()) for key in next(iter(
                             by_seed.values()))}}
        print(f"{name}: {solved}/{total} solved = {p:.3f} +- {summary[name]['stderr']:.3f}; by seed "
              f"{summary[name]['by_seed']}; by condition {summary[name]['by_condition']}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"sweep": SWEEP, "seeds": seeds, "learners": summary}, f, indent=1)


if __name__ == "__main__":
    main()
