"""Add the ``heard_distinguishable_*`` metrics to a sweep written before they existed (results/full).

    git checkout e423310 -- results/full/chunks   # the sweep's chunk files, kept in history
    python benchmarks/heard_distinguishable.py results/full
    git rm -r --cached -q results/full/chunks && rm -r results/full/chunks

The two metrics are ``heard_symbols`` and ``heard_symbols_correct`` restricted
to the words whose true meaning is distinguishable under the run's truth
(``metrics.distinguishable_meanings``). They come exactly, without guessing:

1. From the logged ``(x, a, g)`` and the truths, which words each run heard at
   least 3 times with their true meaning (``diagnose.heard_from_logs``); their
   count must equal the stored ``heard_symbols`` at every step of every run.
2. A run that never heard a word that is not distinguishable (hearing only
   grows, so: none at its last step) has ``heard_distinguishable_symbols`` =
   ``heard_symbols`` and ``..._correct`` = ``heard_symbols_correct`` at every step.
3. Every other run is run again alone, with the sweep's own configuration and
   key. Its stored metrics must come back bit-identical, and the new ones are
   taken from it. A baseline that knows the words needs no rerun: each word's
   most probable meaning is its true one.

``metrics.npz`` is then rewritten (atomically) with the two new arrays added,
every other array unchanged; ``conditions.json`` and ``config.json`` are not touched. Prints what it checked and how long it took.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time

import numpy as np

from birl_jax.diagnose import heard_from_logs
from birl_jax.experiment import config_from_description, make_runner, run_batch
from birl_jax.sweep import read_sweep, write_metrics
from birl_jax.tasks import make_task
from birl_jax.teacher import pure_mixture

NEW = ("heard_distinguishable_symbols", "heard_distinguishable_symbols_correct")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("folder", help="a finished sweep with its chunks/ folder")
    args = parser.parse_args(argv)
    start = time.perf_counter()
    metrics, conditions, config = read_sweep(args.folder)
    if all(name in metrics for name in NEW):
        print(f"{args.folder}: already has {', '.join(NEW)}")
        return 0
    derived = heard_from_logs(args.folder)
    heard, distinguishable = derived["heard"], derived["distinguishable"]
    counted = heard.sum(-1).astype(np.float32)
    if not np.array_equal(counted, metrics["heard_symbols"]):
        raise SystemExit("the hearing counts recomputed from the logs differ from heard_symbols; stopping")
    print(f"heard_symbols recomputed from the logs: equal at all {counted.size:,} (condition, run, step) entries")

    distinct_heard = (heard & distinguishable[:, :, None, :]).sum(-1).astype(np.float32)
    indistinct = (heard[:, :, -1] & ~distinguishable).any(-1)  # [C, R]
    new = {NEW[0]: distinct_heard, NEW[1]: metrics["heard_symbols_correct"].copy()}
    known_words = "words" in config["run_config"]["known"]
    if known_words:
        if not np.array_equal(metrics["heard_symbols_correct"], metrics["heard_symbols"]):
            raise SystemExit("a known-words sweep with a heard word not read correctly; stopping")
        new[NEW[1]] = distinct_heard.copy()
    print(f"runs that heard a word that is not distinguishable: {int(indistinct.sum())} of {indistinct.size} "
          f"(per condition: {indistinct.sum(1).tolist()})")

    if not known_words and indistinct.any():
        task = make_task(config["task"])
        base = config_from_description(task, config["run_config"])
        first = config["first_run"]
        for strategy in sorted({conditions[c]["strategy"] for c in np.nonzero(indistinct.any(1))[0]}):
            runner = make_runner(task, dataclasses.replace(base, strategy=strategy))
            for c, condition in enumerate(conditions):
                rows = np.nonzero(indistinct[c])[0]
                if condition["strategy"] != strategy or rows.size == 0:
                    continue
                tic = time.perf_counter()
                rerun = run_batch(runner, config["seed"], first + rows, pure_mixture(condition["profile"]))
                differing = [name for name in metrics
                             if not np.array_equal(rerun[name], metrics[name][c, rows], equal_nan=True)]
                if differing:
                    raise SystemExit(f"condition {c}: the rerun differs from the sweep in {', '.join(differing)}")
                for name in NEW:
                    new[name][c, rows] = rerun[name]
                print(f"condition {c} (profile {condition['profile']}, {strategy}): {rows.size} runs rerun in "
                      f"{time.perf_counter() - tic:.0f} s, every stored metric bit-identical")
    write_metrics(args.folder, {**metrics, **new})
    print(f"wrote {os.path.join(args.folder, 'metrics.npz')} with {', '.join(NEW)} "
          f"({time.perf_counter() - start:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
