"""Whole sweeps at full size, this tree against another (e.g. a worktree of an old commit), side by side.

Usage::

    git worktree add /tmp/old 23dee14
    python benchmarks/bench_sweep.py --old-tree /tmp/old [--runs 2] [--long 300] [--short 30] \
        [--new-flags "--rejuvenation adaptive" ...]

Runs ``birl-jax sweep --task object_collecting --profiles 3 --strategies active
--runs R --steps N --n-reward 1000 --seed 0 --batch-runs 1`` in a fresh process
for each tree at ``--short`` and ``--long`` steps. The difference of the two wall
times over the ``R * (long - short)`` extra seed-steps is the steady-state rate
(start-up and compilation cancel); the short sweep's wall time bounds the
compilation. Trees alternate (old short, new short, old long, new long) so that
a change in the machine's speed hits both; with ``--repeats`` each is the median of that many sweeps.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def sweep_seconds(tree: Path, steps: int, runs: int, n_reward: int, out: str, extra: Sequence[str] = ()) -> float:
    """Wall seconds of one sweep, run by the package in ``tree`` (``extra``: more sweep flags)."""
    command = [sys.executable, "-m", "birl_jax.cli", "sweep", "--task", "object_collecting", "--profiles", "3",
               "--strategies", "active", "--runs", str(runs), "--steps", str(steps), "--n-reward", str(n_reward),
               "--seed", "0", "--batch-runs", "1", "--out", out, *extra]
    env = {**os.environ, "PYTHONPATH": str(tree), "JAX_ENABLE_COMPILATION_CACHE": "false"}
    start = time.perf_counter()
    subprocess.run(command, cwd=tree, env=env, check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--old-tree", required=True, help="the tree to compare with (a git worktree)")
    parser.add_argument("--runs", type=int, default=2)
    parser.add_argument("--short", type=int, default=30)
    parser.add_argument("--long", type=int, default=300)
    parser.add_argument("--n-reward", type=int, default=1000)
    parser.add_argument("--repeats", type=int, default=1,
                        help="sweeps per tree and length, alternating; the median wall time is used")
    parser.add_argument("--new-flags", action="append", default=None,
                        help="more sweep flags for this tree, e.g. '--rejuvenation adaptive'; repeat it to time "
                             "this tree once per set (each a row 'new FLAGS')")
    args = parser.parse_args()
    flag_sets = args.new_flags or [""]
    trees = {"old": (Path(args.old_tree).resolve(), ())}
    for flags in flag_sets:
        trees[f"new {flags}".strip()] = (ROOT, tuple(flags.split()))
    walls: dict[tuple[str, int], list[float]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for repeat in range(args.repeats):
            for steps in (args.short, args.long):
                for index, (name, (tree, extra)) in enumerate(trees.items()):
                    wall = sweep_seconds(tree, steps, args.runs, args.n_reward,
                                         os.path.join(tmp, f"{index}_{steps}_{repeat}"), extra)
                    walls.setdefault((name, steps), []).append(wall)
                    print(f"{name} tree, {steps} steps: {wall:.1f} s", flush=True)
    seconds = {key: statistics.median(values) for key, values in walls.items()}
    extra_steps = args.runs * (args.long - args.short)
    rate = {name: extra_steps / (seconds[name, args.long] - seconds[name, args.short]) for name in trees}
    print(f"\n| tree | wall s at {args.short} steps | wall s at {args.long} steps | steady seed-steps/s |")
    print("|---|---|---|---|")
    for name in trees:
        print(f"| {name} | {seconds[name, args.short]:.1f} | {seconds[name, args.long]:.1f} | {rate[name]:.2f} |")
    for name in list(trees)[1:]:
        print(f"\n{name}: speed-up (steady state over old): {rate[name] / rate['old']:.2f}x; "
              f"the short sweep (compilation and {args.runs * args.short} seed-steps): "
              f"{seconds[name, args.short] / seconds['old', args.short]:.2f}x the old one's wall time")


if __name__ == "__main__":
    main()
