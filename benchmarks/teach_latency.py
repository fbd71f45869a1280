"""How long a person waits in ``birl-jax teach``: the start (compilation) and each answer, through the real server.

Starts ``birl-jax teach --port 0`` as a subprocess, answers ``--steps`` steps through
``POST /api/answer`` as a profile-3 teacher would (an optimal action's name after a
correct action, the unknown word ``ba`` for WRONG), and times each request end to end
(the log written and fsynced, the learner's step, the next query and the beliefs, the
JSON). With ``--screenshot PNG`` it then opens the page in headless Chromium and saves
it (the README's figure).

    python benchmarks/teach_latency.py --steps 30 --json
    python benchmarks/teach_latency.py --steps 12 --screenshot docs/figures/teach.png
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "tests"))
from teach_helpers import call, optimal_mask, profile3_answer, start_server, wait_ready  # noqa: E402

from birl_jax.tasks import object_collecting  # noqa: E402


def screenshot(base: str, token: str, path: str) -> None:
    from playwright.sync_api import sync_playwright

    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        raise SystemExit("--screenshot needs Chromium: apt-get install chromium")
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=chromium, args=[
            "--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update"])
        page = browser.new_page(viewport={"width": 1320, "height": 860})
        page.goto(f"{base}/?token={token}")
        page.wait_for_function("document.getElementById('status').textContent === 'your turn'", timeout=240_000)
        page.screenshot(path=path, full_page=True)
        browser.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=30)
    parser.add_argument("--size", type=int, default=4)
    parser.add_argument("--n-reward", type=int, default=200)
    parser.add_argument("--strategy", default="active")
    parser.add_argument("--screenshot", default=None)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    task = object_collecting(args.size)
    cells = args.size * args.size
    mask = optimal_mask(task, (True, False, True), (cells - 1, 0, args.size))  # collect 1 and 3, ignore 2
    with tempfile.TemporaryDirectory() as folder:
        log = os.path.join(folder, "session.jsonl")
        start = time.perf_counter()
        process, base, token = start_server(["--size", str(args.size), "--n-reward", str(args.n_reward),
                                             "--strategy", args.strategy, "--log", log], folder)
        try:
            wait_ready(base, token)
            ready_s = time.perf_counter() - start
            _, state = call(base, "/api/state", token)
            latencies = []
            for _ in range(args.steps):
                utterance = profile3_answer(mask, state)
                t0 = time.perf_counter()
                status, state = call(base, "/api/answer", token, {"utterance": utterance, "step": state["step"]})
                latencies.append(time.perf_counter() - t0)
                assert status == 200, state
            if args.screenshot:
                screenshot(base, token, args.screenshot)
            _, ended = call(base, "/api/done", token, {})
        finally:
            process.wait(timeout=60) if process.poll() is None else None
            process.kill()
    ms = np.asarray(latencies) * 1000
    result = {"size": args.size, "n_reward": args.n_reward, "steps": args.steps, "ready_s": round(ready_s, 2),
              "answer_ms_median": round(float(np.median(ms)), 1), "answer_ms_p90": round(float(np.percentile(ms, 90)), 1),
              "answer_ms_max": round(float(ms.max()), 1), "summary": ended["summary"]}
    if args.json:
        print(json.dumps(result))
    else:
        print(f"{args.size} x {args.size}, {args.n_reward} particles: ready after {ready_s:.1f} s (start and "
              f"compilation); per answer median {result['answer_ms_median']} ms, 90th percentile "
              f"{result['answer_ms_p90']} ms, max {result['answer_ms_max']} ms over {args.steps} steps")
        print(f"after {args.steps} steps: profile {ended['summary']['profile']} "
              f"({ended['summary']['profile_weight']:.3f}), task {ended['summary']['task']} "
              f"({ended['summary']['task_probability']:.3f}), meanings {ended['summary']['meanings']}")


if __name__ == "__main__":
    main()
