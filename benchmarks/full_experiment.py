"""The full experiment's checks (issue 11), on a finished sweep or on the chunks a running one has written.

    python benchmarks/full_experiment.py results/full [--known results/full/known] [--json]

Prints, per condition and overall, at the last step: the fraction solved with its
Wilson interval; the mean true-profile weight on all tasks and on the tasks with
something to collect (on an empty task every action but collecting is optimal
everywhere, so profiles that differ only after a wrong action are rarely told
apart and the six always-optimal action names cannot be); ``heard_symbols_correct / heard_symbols`` (the ratio of
the sums over runs) on all tasks and on the tasks with something to collect,
and, where the sweep has them, ``heard_distinguishable_symbols_correct /
heard_distinguishable_symbols`` on all tasks; then the same ratios per profile,
pooled over the strategies.
Runs that have a chunk file in every condition are used (``runs_used``), so a
partial sweep reads as a smaller one.
"""

from __future__ import annotations

import argparse
import glob
import json
import os

import jax
import numpy as np

from birl_jax.experiment import run_key, true_hypothesis
from birl_jax.stats import wilson_interval
from birl_jax.sweep import read_partial as sweep_read_partial
from birl_jax.tasks import make_task

NAMES = ("policy_loss", "true_profile_weight", "heard_symbols", "heard_symbols_correct", "symbols_correct")
DISTINGUISHABLE = ("heard_distinguishable_symbols", "heard_distinguishable_symbols_correct")  # where present


def read_partial(folder: str) -> tuple[dict, list[dict], dict, np.ndarray]:
    """``birl_jax.sweep.read_partial`` of the metrics these checks read."""
    return sweep_read_partial(folder, (*NAMES, *DISTINGUISHABLE))


def nonempty_tasks(config: dict, runs: np.ndarray) -> np.ndarray:
    """``[runs]`` bool: the run's true task collects at least one class (object task; True elsewhere)."""
    task = make_task(config["task"])
    if config["task"]["name"] != "object_collecting":
        return np.ones(runs.size, bool)
    return np.asarray([bool(np.any(true_hypothesis(task, run_key(config["seed"], int(r))).collect)) for r in runs],
                      bool)


def _ratios(metrics: dict, chosen: list[int], nonempty: np.ndarray) -> dict:
    """The heard ratios (sums over the runs of the conditions ``chosen``) at the last step."""
    heard, correct = (metrics[name][chosen, :, -1] for name in ("heard_symbols", "heard_symbols_correct"))
    out = {"heard_ratio": float(correct.sum() / max(heard.sum(), 1)),
           "heard_ratio_nonempty": float(correct[:, nonempty].sum() / max(heard[:, nonempty].sum(), 1))}
    if all(name in metrics for name in DISTINGUISHABLE):
        distinct, distinct_correct = (metrics[name][chosen, :, -1] for name in DISTINGUISHABLE)
        out["distinguishable_ratio"] = float(distinct_correct.sum() / max(distinct.sum(), 1))
    return out


def checks(folder: str) -> dict:
    metrics, conditions, config, runs = read_partial(folder)
    if runs.size == 0:
        raise SystemExit(f"{folder}: no run has a chunk file in every condition yet")
    nonempty = nonempty_tasks(config, runs)
    last = -1
    rows = []
    for c, condition in enumerate(conditions):
        solved = metrics["policy_loss"][c, :, last] < 0.01
        weight = metrics["true_profile_weight"][c, :, last]
        heard, correct = metrics["heard_symbols"][c, :, last], metrics["heard_symbols_correct"][c, :, last]
        rows.append({**condition, "runs": int(runs.size), "solved": float(solved.mean()) if runs.size else None,
                     "solved_interval": list(wilson_interval(int(solved.sum()), runs.size)) if runs.size else None,
                     "profile_weight": float(weight.mean()), "profile_weight_nonempty": float(weight[nonempty].mean()),
                     **_ratios(metrics, [c], nonempty),
                     "heard": float(heard.mean()), "heard_correct": float(correct.mean())})
    profiles = [{"profile": p, **_ratios(metrics, [c for c, d in enumerate(conditions) if d["profile"] == p],
                                         nonempty)} for p in config["profiles"]]
    solved_all = metrics["policy_loss"][:, :, last] < 0.01
    weights = metrics["true_profile_weight"][:, :, last]
    return {"folder": folder, "runs_used": int(runs.size), "nonempty_runs": int(nonempty.sum()), "conditions": rows,
            "profiles": profiles,
            "solved": float(solved_all.mean()), "solved_interval": list(wilson_interval(int(solved_all.sum()),
                                                                                        solved_all.size)),
            "profile_weight_nonempty": float(weights[:, nonempty].mean()),
            "seconds": chunk_seconds(folder)}


def chunk_seconds(folder: str) -> float:
    """The sweep's compute time: the sum of its chunks' seconds (``config.json``'s ``chunk_seconds`` once the
    chunks are gone, where recorded; else the chunks on disk)."""
    paths = glob.glob(os.path.join(folder, "chunks", "*.npz"))
    if paths:
        return sum(float(np.load(p)["seconds"]) for p in paths)
    with open(os.path.join(folder, "config.json")) as f:
        return float(json.load(f).get("chunk_seconds", float("nan")))


def markdown(result: dict) -> str:
    lines = [f"{result['folder']}: {result['runs_used']} runs per condition ({result['nonempty_runs']} with something "
             f"to collect); solved at the last step {result['solved']:.4f} [{result['solved_interval'][0]:.4f}, "
             f"{result['solved_interval'][1]:.4f}]; mean true-profile weight on the tasks with something to collect "
             f"{result['profile_weight_nonempty']:.4f}; {result['seconds'] / 3600:.2f} h of chunk time", "",
             "| profile | strategy | solved [95 %] | profile weight (all / with something to collect) | "
             "heard correct / heard (all / with something to collect) | distinguishable: correct / heard |",
             "|---|---|---|---|---|---|"]

    def distinguishable(r):
        return f"{r['distinguishable_ratio']:.3f}" if "distinguishable_ratio" in r else "-"

    for r in result["conditions"]:
        lines.append(f"| {r['profile']} | {r['strategy']} | {r['solved']:.3f} [{r['solved_interval'][0]:.3f}, "
                     f"{r['solved_interval'][1]:.3f}] | {r['profile_weight']:.3f} / {r['profile_weight_nonempty']:.3f} | "
                     f"{r['heard_ratio']:.3f} / {r['heard_ratio_nonempty']:.3f} | {distinguishable(r)} |")
    lines += ["", "| profile (both strategies) | heard correct / heard (all / with something to collect) | "
              "distinguishable: correct / heard |", "|---|---|---|"]
    for r in result["profiles"]:
        lines.append(f"| {r['profile']} | {r['heard_ratio']:.3f} / {r['heard_ratio_nonempty']:.3f} | "
                     f"{distinguishable(r)} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folder")
    parser.add_argument("--known", default=None, help="the known-protocol baseline's folder")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    jax.config.update("jax_platforms", "cpu")
    results = [checks(args.folder)] + ([checks(args.known)] if args.known and os.path.isdir(args.known) else [])
    if args.json:
        print(json.dumps(results, allow_nan=False))
    else:
        print("\n\n".join(markdown(r) for r in results))


if __name__ == "__main__":
    main()
