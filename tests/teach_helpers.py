"""What the teach tests share: a scripted teacher, a server started as a subprocess, its URL."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import time
import urllib.error
import urllib.request

import numpy as np

from birl_jax.mdp import optimal_action_mask, value_iteration

# A small session, so that a test compiles quickly: 3 x 3 grid, 60 reward particles, two unknown words.
# test_teach.small_options' session: the servers and terminals started below load the in-process tests' programs
SMALL = ["--size", "3", "--n-reward", "60", "--max-steps", "40", "--words", "ba,ko"]
WRONG_WORD = "ba"  # the scripted teacher says "ba" for WRONG: a word the learner must learn


def optimal_mask(task, collect, dest) -> np.ndarray:
    """``[S, A]`` the optimal actions of the true task (collect flags, delivery cells)."""
    reward = task.reward(task.hypothesis(collect, dest))
    q, _ = value_iteration(task.mdp, reward, max_iters=400)
    return np.asarray(optimal_action_mask(q))


def profile3_answer(mask: np.ndarray, state: dict) -> str:
    """What a profile-3 teacher says to the page's ``state``: an optimal action's name after a correct action
    (the robot's own), ``WRONG_WORD`` after a wrong one."""
    action = state["action"]
    names = ("up", "down", "left", "right", "stay", "collect", "release")
    return action if mask[state["state"], names.index(action)] else WRONG_WORD


def start_server(args, cwd, python: str = sys.executable,
                 env: dict | None = None) -> tuple[subprocess.Popen, str, str]:
    """``birl-jax teach ARGS --port 0`` in the background, by ``python`` in ``env`` (default: this interpreter and
    environment): ``(process, base URL, token)``."""
    process = subprocess.Popen([python, "-m", "birl_jax.cli", "teach", "--port", "0", *args], cwd=cwd,
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                               env=dict(os.environ) if env is None else env)
    line = process.stdout.readline()
    match = re.search(r"(http://[^/\s]+)/\?token=(\S+)", line)
    if match is None:
        process.kill()
        raise AssertionError(f"no URL in the server's first line: {line!r}{process.stdout.read()}")
    return process, match.group(1), match.group(2)


def call(base: str, path: str, token: str | None, body=None, timeout: float = 120.0) -> tuple[int, dict]:
    """One API request: ``(status, JSON)``; ``token`` in the ``X-Token`` header (None: no token)."""
    headers = {"Content-Type": "application/json"}
    if token is not None:
        headers["X-Token"] = token
    data = None if body is None else json.dumps(body).encode()
    request = urllib.request.Request(base + path, data=data, headers=headers, method="GET" if body is None else "POST")
    try:
        with urllib.request.urlopen(request, timeout=timeout) as response:
            return response.status, json.loads(response.read())
    except urllib.error.HTTPError as err:
        return err.code, json.loads(err.read() or b"{}")


def wait_ready(base: str, token: str, timeout: float = 180.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        status, data = call(base, "/api/status", token)
        assert status == 200, data
        if data["ready"]:
            return
        assert data["error"] is None, data["error"]
        time.sleep(0.2)
    raise AssertionError("the server did not get ready")


def log_steps(path) -> list[dict]:
    with open(path, encoding="utf-8") as f:
        lines = [json.loads(line) for line in f if line.strip()]
    return lines[1:]


def person_signal(world, goal: int, state: dict, noise: float = 0.25, seed: int = 0) -> list[float]:
    """What a person with a private code sends after the move in ``state`` (``/api/state``'s): near the pad's
    upper-left ``(-0.6, 0.6)`` for a move their ``goal`` calls good (optimal), near its lower-right for a bad
    one, with noise drawn from ``(seed, step)`` (the same signal for the same step, whoever sends it)."""
    good = bool(world.optimal[goal, state["state"], state["action"]])
    centre = np.array([-0.6, 0.6]) if good else np.array([0.6, -0.6])
    x = centre + noise * np.random.default_rng([seed, state["step"]]).standard_normal(2)
    return [round(float(v), 4) for v in x]


CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync"]  # headless, offline, as root in CI


def launch_chromium(playwright, executable: str):
    """Headless Chromium at ``executable`` (Debian's), with nothing that reaches the network."""
    return playwright.chromium.launch(executable_path=executable, args=CHROMIUM_ARGS)


def open_teach_page(playwright, executable: str, base: str, token: str, viewport: dict):
    """Headless Chromium on a teach server's page, checked refused without the token (403) and served with it:
    ``(browser, page)``."""
    browser = launch_chromium(playwright, executable)
    page = browser.new_page(viewport=viewport)
    assert page.goto(f"{base}/").status == 403  # no token
    assert page.goto(f"{base}/?token={token}").status == 200
    return browser, page
