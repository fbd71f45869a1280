"""The command a user runs against the program it runs, side by side in one run (issue 42, item 1).

Usage::

    python benchmarks/bench_cli.py [--runs 8] [--short 30] [--long 300] [--repeats 2]

The command: ``birl-jax sweep --task object_collecting --profiles 3 --strategies active --runs R --steps N
--n-reward 1000 --seed 0 --batch-runs 1``, each in a fresh process, at ``--short`` and ``--long`` steps. Its
programs come from a persistent compilation cache warmed by one sweep of each length first, so that the
difference of the two wall times is the ``R * (long - short)`` extra seed-steps and what the command does
around them (chunk writes, transfers, the progress thread), not a compilation's spread. The program:
``bench.whole_runs`` over the same runs and devices (one CPU device per core, as the sweep puts them), at
both lengths, compiled once and then timed (median of ``--repeats`` calls ending in ``block_until_ready``),
its steady rate taken from the same difference. Rounds alternate command and program; the table gives
each round's two rates and their ratio, and the median ratio.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

_PROGRAM = """
import json, sys
from birl_jax.bench import whole_runs
from birl_jax.experiment import RunConfig
from birl_jax.learner import LearnerConfig
from birl_jax.tasks import object_collecting

runs, repeats, *lengths = (int(a) for a in sys.argv[1:])
seconds = {}
for steps in lengths:
    config = RunConfig(steps=steps, batch_runs=1, learner=LearnerConfig(n_reward=1000, max_steps=steps))
    _, rate = whole_runs(object_collecting(8), config, runs, repeats=repeats)
    seconds[steps] = runs * steps / rate
print(json.dumps(seconds))
"""


def _devices() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def command_seconds(runs: int, steps: int, env: dict, out: str) -> float:
    """Wall seconds of one ``birl-jax sweep`` process."""
    start = time.perf_counter()
    subprocess.run([sys.executable, "-m", "birl_jax.cli", "sweep", "--task", "object_collecting", "--profiles", "3",
                    "--strategies", "active", "--runs", str(runs), "--steps", str(steps), "--n-reward", "1000",
                    "--seed", "0", "--batch-runs", "1", "--out", out], cwd=ROOT, env=env, check=True,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - start


def program_seconds(runs: int, lengths: tuple[int, int], repeats: int) -> dict[int, float]:
    """Steady seconds of the sweep's program at each length (compiled apart, in a fresh process)."""
    env = {**os.environ, "JAX_ENABLE_COMPILATION_CACHE": "false", "JAX_PLATFORMS": "cpu",
           "JAX_NUM_CPU_DEVICES": str(_devices())}
    done = subprocess.run([sys.executable, "-c", _PROGRAM, str(runs), str(repeats), *map(str, lengths)], cwd=ROOT,
                          env=env, capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"the program failed:\n{done.stderr[-3000:]}")
    return {int(k): v for k, v in json.loads(done.stdout.strip().splitlines()[-1]).items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=8)
    parser.add_argument("--short", type=int, default=30)
    parser.add_argument("--long", type=int, default=300)
    parser.add_argument("--repeats", type=int, default=2, help="rounds, and timed program calls per length")
    args = parser.parse_args()
    extra = args.runs * (args.long - args.short)
    with tempfile.TemporaryDirectory() as tmp:
        env = {**os.environ, "JAX_COMPILATION_CACHE_DIR": os.path.join(tmp, "cache"),
               "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0", "JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES": "0"}
        for steps in (args.short, args.long):  # warm the cache: the timed sweeps load their programs
            command_seconds(args.runs, steps, env, os.path.join(tmp, f"warm{steps}"))
        print(f"{args.runs} runs, {args.short} and {args.long} steps, {_devices()} CPU devices; steady seed-steps/s "
              f"from the {extra} extra seed-steps\n")
        print("| round | command s (short / long) | command rate | program s (short / long) | program rate | "
              "command / program |\n|---|---|---|---|---|---|")
        ratios = []
        for r in range(args.repeats):
            walls = [command_seconds(args.runs, steps, env, os.path.join(tmp, f"r{r}_{steps}"))
                     for steps in (args.short, args.long)]
            program = program_seconds(args.runs, (args.short, args.long), args.repeats)
            command_rate = extra / (walls[1] - walls[0])
            program_rate = extra / (program[args.long] - program[args.short])
            ratios.append(command_rate / program_rate)
            print(f"| {r + 1} | {walls[0]:.1f} / {walls[1]:.1f} | {command_rate:.1f} | {program[args.short]:.1f} / "
                  f"{program[args.long]:.1f} | {program_rate:.1f} | {ratios[-1]:.2f} |", flush=True)
        print(f"\nmedian command / program: {statistics.median(ratios):.2f}")


if __name__ == "__main__":
    main()
