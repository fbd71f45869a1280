"""How long a person waits in ``birl-jax teach --signals live:d=2``: the start and each signal's round trip.

Starts ``birl-jax teach --task TASK --signals live:d=2 --port 0`` as a subprocess, posts ``--steps`` signals
of a person with a private code (near (-0.6, 0.6) after a move their goal calls good, near (0.6, -0.6) after
a bad one; ``tests/teach_helpers.person_signal``) through ``POST /api/signal``, and times each request end
to end: the line written and fsynced, the learner's update, the robot's next move (its planner), the state's
JSON. Reports the median and the 95th percentile, per world.

    python benchmarks/teach_signals_latency.py --steps 200 --json
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "tests"))
from teach_helpers import call, person_signal, start_server, wait_ready  # noqa: E402

from birl_jax.signals.worlds import parse_world  # noqa: E402


def measure(task: str, steps: int, goal: int) -> dict:
    """One server on ``task``: its start and ``steps`` signals' round trips (ms)."""
    world = parse_world(task)
    with tempfile.TemporaryDirectory() as folder:
        log = os.path.join(folder, "session.jsonl")
        start = time.perf_counter()
        process, base, token = start_server(["--task", task, "--signals", "live:d=2", "--log", log], folder)
        try:
            wait_ready(base, token)
            ready_s = time.perf_counter() - start
            _, state = call(base, "/api/state", token)
            latencies = []
            for _ in range(steps):
                body = {"signal": person_signal(world, goal, state), "step": state["step"]}
                t0 = time.perf_counter()
                status, state = call(base, "/api/signal", token, body)
                latencies.append(time.perf_counter() - t0)
                assert status == 200, state
            _, ended = call(base, "/api/done", token, {})
            process.wait(timeout=60)
        finally:
            process.kill()
    ms = np.asarray(latencies) * 1000
    return {"task": task, "steps": steps, "ready_s": round(ready_s, 2),
            "signal_ms_median": round(float(np.median(ms)), 2), "signal_ms_p95": round(float(np.percentile(ms, 95)), 2),
            "signal_ms_max": round(float(ms.max()), 2), "tasks_done": len(ended["summary"]["tasks"])}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--tasks", default="gridworld:5,pick_and_place")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    results = [measure(task, args.steps, goal=18 if task.startswith("gridworld") else 7)
               for task in args.tasks.split(",")]
    if args.json:
        print(json.dumps(results))
        return
    for r in results:
        print(f"{r['task']}: ready after {r['ready_s']:.1f} s; per signal median {r['signal_ms_median']} ms, 95th "
              f"percentile {r['signal_ms_p95']} ms, max {r['signal_ms_max']} ms over {r['steps']} signals; "
              f"{r['tasks_done']} tasks done")


if __name__ == "__main__":
    main()
