"""Rerun chosen runs of a finished sweep, as they were or with learner options changed, and compare.

    python benchmarks/rerun_runs.py results/full --runs 2:18,35 3:0,43,80,81 --set prior_proposals=0.3
    python benchmarks/rerun_runs.py results/full --runs 2:0-99 3:0-99 --set prior_proposals=0.3 --json

``--runs C:R,R,...`` names condition C (the order of conditions.json) and its
run indices (``A-B`` for a range, both ends included); give several. Each run is rerun alone, with the sweep's own keys
and configuration, its learner changed by ``--set field=value`` (a
``LearnerConfig`` field; the value read as JSON, else as a string). Without
``--set`` the rerun must reproduce the stored metrics bit for bit, and says
so. Prints one line per run: the stored and the rerun final policy loss,
steps to solve (-1: never) and true-profile weight. ``--json`` prints the
records instead.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time

import numpy as np

from birl_jax.experiment import config_from_description, make_runner, run_batch
from birl_jax.report import steps_to_solve
from birl_jax.sweep import read_sweep
from birl_jax.tasks import make_task
from birl_jax.teacher import pure_mixture


def _picked(text: str) -> tuple[int, list[int]]:
    condition, _, runs = text.partition(":")
    try:
        picked = []
        for part in runs.split(","):
            lo, dash, hi = part.partition("-")
            picked += list(range(int(lo), int(hi) + 1)) if dash else [int(part)]
        return int(condition), picked
    except ValueError:
        raise argparse.ArgumentTypeError(f"--runs: {text!r} is not C:R,R,... (integers, or ranges A-B)") from None


def _setting(text: str) -> tuple[str, object]:
    name, sep, value = text.partition("=")
    if not sep:
        raise argparse.ArgumentTypeError(f"--set: {text!r} is not field=value")
    try:
        return name, json.loads(value)
    except ValueError:
        return name, value


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("folder")
    parser.add_argument("--runs", type=_picked, nargs="+", required=True, help="C:R,R,... (condition: runs)")
    parser.add_argument("--set", type=_setting, nargs="*", default=[], help="learner field=value")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    metrics, conditions, config = read_sweep(args.folder)
    task = make_task(config["task"])
    base = config_from_description(task, config["run_config"])
    fields = {f.name for f in dataclasses.fields(base.learner)}
    unknown = [name for name, _ in args.set if name not in fields]
    if unknown:
        parser.error(f"--set: {', '.join(unknown)} not a learner field; allowed: {', '.join(sorted(fields))}")
    try:
        learner = dataclasses.replace(base.learner, **dict(args.set))  # validated by LearnerConfig
    except ValueError as err:
        parser.error(f"--set: {err}")
    first = config["first_run"]
    for c, runs in args.runs:
        if not 0 <= c < len(conditions):
            parser.error(f"--runs: condition {c} is not in 0..{len(conditions) - 1}")
        bad = [r for r in runs if not first <= r < first + config["runs"]]
        if bad:
            parser.error(f"--runs: runs {bad} are not in {first}..{first + config['runs'] - 1}")
    records = []
    runners = {}
    all_identical = True
    for c, runs in args.runs:
        condition = conditions[c]
        strategy = condition["strategy"]
        if strategy not in runners:
            runners[strategy] = make_runner(task, dataclasses.replace(base, learner=learner, strategy=strategy))
        tic = time.perf_counter()
        rows = np.asarray(runs) - first
        rerun = run_batch(runners[strategy], config["seed"], runs, pure_mixture(condition["profile"]))
        seconds = time.perf_counter() - tic
        stored_steps = steps_to_solve(metrics["policy_loss"][c, rows])
        rerun_steps = steps_to_solve(rerun["policy_loss"])
        identical = all(np.array_equal(rerun[name], metrics[name][c, rows], equal_nan=True) for name in metrics)
        all_identical &= identical
        for i, r in enumerate(runs):
            records.append({"condition": c, "profile": condition["profile"], "strategy": strategy, "run": r,
                            "stored": {"policy_loss": float(metrics["policy_loss"][c, rows[i], -1]),
                                       "steps_to_solve": int(stored_steps[i]),
                                       "true_profile_weight": float(metrics["true_profile_weight"][c, rows[i], -1])},
                            "rerun": {"policy_loss": float(rerun["policy_loss"][i, -1]),
                                      "steps_to_solve": int(rerun_steps[i]),
                                      "true_profile_weight": float(rerun["true_profile_weight"][i, -1])}})
        if not args.json:
            print(f"condition {c} (profile {condition['profile']}, {strategy}): {len(runs)} runs in {seconds:.0f} s"
                  + ("; bit-identical to the sweep" if identical else "")
                  + ("" if identical or args.set else "; DIFFERS from the sweep"))
    if args.json:
        print(json.dumps({"set": dict(args.set), "records": records}, allow_nan=False))
    else:
        print(f"learner changes: {dict(args.set) or 'none'}")
        print("| condition | profile | strategy | run | loss: stored / rerun | steps to solve: stored / rerun | "
              "profile weight: stored / rerun |")
        print("|---|---|---|---|---|---|---|")
        for r in records:
            s, n = r["stored"], r["rerun"]
            print(f"| {r['condition']} | {r['profile']} | {r['strategy']} | {r['run']} | {s['policy_loss']:.3f} / "
                  f"{n['policy_loss']:.3f} | {s['steps_to_solve']} / {n['steps_to_solve']} | "
                  f"{s['true_profile_weight']:.3f} / {n['true_profile_weight']:.3f} |")
    return 1 if not args.set and not all_identical else 0


if __name__ == "__main__":
    sys.exit(main())
