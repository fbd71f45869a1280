"""The done-when sweep's own program in steady state, this tree against another, side by side.

Usage::

    git worktree add /tmp/old 64835b7
    python benchmarks/bench_steady.py --old-tree /tmp/old [--runs 2] [--steps 300] [--repeats 3] [--rounds 2] \
        [--new-learner '{"rejuvenation": "adaptive"}' ...]

``bench_sweep.py`` times whole ``birl-jax sweep`` processes and takes the
steady rate from the difference of two wall times of 20-35 s, mostly start-up
and compilation, whose spread (several seconds on this shared machine) is the
size of the difference at the faster learners. Here each tree, in a fresh
process of its own (``PYTHONPATH``), compiles the program that sweep runs
(``bench.whole_runs``: ``--runs`` runs of ``--steps`` steps at 1000 reward
particles, profile 3, active queries, ``--batch-runs 1``, one run per CPU device
as the sweep puts them) once, then times ``--repeats`` calls to it, each ending in
``block_until_ready``: the median is the steady state, apart from the
compilation (reported too). Trees alternate, ``--rounds`` times, in the order
A B, then B A, so that a change in the machine's speed hits each; the table
gives every round's rate and their median, and each round's ratio to the old
tree measured beside it with the median of those ratios (this shared machine's
speed has changed by a factor of 2 within minutes, more than the spread of
the ratios).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

_MEASURE = """
import json, sys
from birl_jax.bench import whole_runs
from birl_jax.experiment import RunConfig
from birl_jax.learner import LearnerConfig
from birl_jax.tasks import object_collecting

runs, steps, n_reward, repeats, size = (int(a) for a in sys.argv[1:6])
learner = json.loads(sys.argv[6])
config = RunConfig(steps=steps, batch_runs=1, learner=LearnerConfig(n_reward=n_reward, max_steps=steps, **learner))
compile_s, rate = whole_runs(object_collecting(size), config, runs, repeats=repeats)
print(json.dumps({"compile_s": compile_s, "seed_steps_per_s": rate}))
"""


def measure(tree: Path, runs: int, steps: int, n_reward: int, repeats: int, learner: dict, size: int = 8) -> dict:
    """``{"compile_s", "seed_steps_per_s"}`` of the package in ``tree``, in a fresh process (one CPU device per
    run, no compilation cache)."""
    env = {**os.environ, "PYTHONPATH": str(tree), "JAX_ENABLE_COMPILATION_CACHE": "false",
           "JAX_PLATFORMS": "cpu", "JAX_NUM_CPU_DEVICES": str(runs)}
    done = subprocess.run([sys.executable, "-c", _MEASURE, str(runs), str(steps), str(n_reward), str(repeats),
                           str(size), json.dumps(learner)], cwd=tree, env=env, capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"measuring {tree} with {learner} failed:\n{done.stderr[-3000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--old-tree", required=True, help="the tree to compare with (a git worktree)")
    parser.add_argument("--runs", type=int, default=2)
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--n-reward", type=int, default=1000)
    parser.add_argument("--size", type=int, default=8, help="the object task's side (8: the paper's)")
    parser.add_argument("--repeats", type=int, default=3, help="timed calls per measurement (the median)")
    parser.add_argument("--rounds", type=int, default=2, help="times each tree is measured, alternating")
    parser.add_argument("--new-learner", action="append", default=None,
                        help="LearnerConfig fields for this tree as JSON, e.g. '{\"rejuvenation\": \"adaptive\"}'; "
                             "repeat it to measure this tree once per set (each a row)")
    args = parser.parse_args()
    trees = {"old": (Path(args.old_tree).resolve(), {})}
    for text in args.new_learner or ["{}"]:
        learner = json.loads(text)
        trees[f"new {text}" if learner else "new"] = (ROOT, learner)
    results: dict[str, list[dict]] = {name: [] for name in trees}
    for round_ in range(args.rounds):
        order = list(trees.items())
        for name, (tree, learner) in order if round_ % 2 == 0 else order[::-1]:  # ABBA: a drift hits both
            result = measure(tree, args.runs, args.steps, args.n_reward, args.repeats, learner, args.size)
            results[name].append(result)
            print(f"round {round_ + 1}, {name}: {result['seed_steps_per_s']:.1f} seed-steps/s, "
                  f"compile {result['compile_s']:.1f} s", flush=True)
    old = statistics.median(r["seed_steps_per_s"] for r in results["old"])
    old_compile = statistics.median(r["compile_s"] for r in results["old"])
    print(f"\n{args.runs} runs x {args.steps} steps, {args.n_reward} reward particles, medians of {args.repeats} "
          f"calls; {args.rounds} rounds\n")
    # The machine's speed can change by a factor 2 within minutes (a shared server): each round's ratio to the
    # old tree measured beside it, and their median, are the figures to quote.
    print("| tree | seed-steps/s, each round | median | vs old | vs old, each round | median of the rounds' ratios "
          "| compile s (median) | vs old |")
    print("|---|---|---|---|---|---|---|---|")
    for name, rows in results.items():
        rate = statistics.median(r["seed_steps_per_s"] for r in rows)
        compile_s = statistics.median(r["compile_s"] for r in rows)
        rounds = ", ".join(f"{r['seed_steps_per_s']:.1f}" for r in rows)
        ratios = [r["seed_steps_per_s"] / o["seed_steps_per_s"] for r, o in zip(rows, results["old"], strict=True)]
        print(f"| {name} | {rounds} | {rate:.1f} | {rate / old:.2f}x | {', '.join(f'{x:.2f}' for x in ratios)} | "
              f"{statistics.median(ratios):.2f}x | {compile_s:.1f} | {compile_s / old_compile:.2f}x |")


if __name__ == "__main__":
    main()
