"""A scripted person teaches the signals learner through the real page: clicks on the pad in headless Chromium.

For each ``GOAL:NOISE`` (default ``18:0.25,2:0.4,24:0.5``): ``birl-jax teach --task gridworld:5 --signals
live:d=2`` as a subprocess, then ``--clicks`` clicks of a person whose private code is "upper-left for a move
my goal calls good, lower-right for a bad one", with Gaussian noise of that standard deviation (pad units,
``tests/teach_helpers.person_signal``). Prints, per session, the clicks until the robot first found the goal
(identified it, or reached it once identified), the tasks done, the wrong ones, and the server's median step
(its summary's ``median_step_seconds``: the log's write and fsync, the update, the next move).

    python benchmarks/teach_signals_page.py --clicks 200
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "tests"))
from teach_helpers import call, open_teach_page, person_signal, start_server  # noqa: E402

from birl_jax.signals.worlds import gridworld  # noqa: E402


def session(goal: int, noise: float, clicks: int, chromium: str) -> dict:
    from playwright.sync_api import sync_playwright

    world = gridworld(5)
    with tempfile.TemporaryDirectory() as folder:
        process, base, token = start_server(["--task", "gridworld:5", "--signals", "live:d=2", "--log",
                                             os.path.join(folder, "s.jsonl")], folder)
        try:
            with sync_playwright() as p:
                browser, page = open_teach_page(p, chromium, base, token, {"width": 1500, "height": 720})
                page.wait_for_selector('body[data-step="0"]', timeout=240_000)
                box, first = page.locator("#pad").bounding_box(), None
                for step in range(clicks):
                    state = page.evaluate("() => current")
                    if first is None and (state["identified"] is not None or state["tasks"]):
                        first = (step, state["identified"] if state["identified"] is not None else state["tasks"][0])
                    x, y = np.clip(person_signal(world, goal, state, noise=noise, seed=goal), -0.98, 0.98)
                    page.mouse.click(box["x"] + (x + 1) / 2 * box["width"], box["y"] + (1 - y) / 2 * box["height"])
                    page.wait_for_selector(f'body[data-step="{step + 1}"]', timeout=60_000)
                state = page.evaluate("() => current")
                _, done = call(base, "/api/done", token, {})
                browser.close()
            process.wait(timeout=60)
        finally:
            process.kill()
    return {"goal": goal, "noise": noise, "first_found": first, "tasks": len(state["tasks"]),
            "wrong_tasks": sum(task != goal for task in state["tasks"]),
            "median_step_ms": round(1000 * done["summary"]["median_step_seconds"], 2)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sessions", default="18:0.25,2:0.4,24:0.5", help="GOAL:NOISE, comma-separated")
    parser.add_argument("--clicks", type=int, default=200)
    args = parser.parse_args()
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        raise SystemExit("needs Chromium: apt-get install chromium")
    for item in args.sessions.split(","):
        goal, noise = item.split(":")
        print(json.dumps(session(int(goal), float(noise), args.clicks, chromium)))


if __name__ == "__main__":
    main()
