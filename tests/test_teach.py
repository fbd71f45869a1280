"""birl-jax teach: the engine, its log, resume, the JSON API, the terminal and the page in a real browser."""

from __future__ import annotations

import json
import os
import pty
import select
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from teach_helpers import (
    SMALL,
    WRONG_WORD,
    call,
    log_steps,
    open_teach_page,
    optimal_mask,
    profile3_answer,
    start_server,
    wait_ready,
)

from birl_jax.learner import LearnerConfig
from birl_jax.replay import particle_posterior
from birl_jax.session import read_session
from birl_jax.tasks import object_collecting
from birl_jax.teach import AnswerError, StaleAnswer, TeachOptions, TeachSession, teach_vocabulary

TASK = {"name": "object_collecting", "size": 3}
WORDS = ("ba", "ko")


def small_options(**changes) -> TeachOptions:
    return TeachOptions(**{"task": TASK, "words": WORDS, "n_reward": 60, "max_steps": 40, **changes})


@pytest.fixture(scope="module")
def mask():
    task = object_collecting(3)
    return optimal_mask(task, (True, False, True), (2, 0, 6))


def teach(session: TeachSession, mask, steps: int) -> dict:
    """Answer ``steps`` steps as the scripted profile-3 teacher; the last state."""
    state = session.state()
    for _ in range(steps):
        state = session.answer(profile3_answer(mask, state), state["step"])
    return state


def replayed(log_path) -> dict:
    """``birl-jax replay LOG --method particles``'s posterior, with the defaults a taught log records."""
    session = read_session(log_path)
    return particle_posterior(session, LearnerConfig(n_reward=session.teach["n_reward"]), seed=session.teach["seed"])


def assert_same_posterior(beliefs: dict, posterior: dict) -> None:
    np.testing.assert_allclose(beliefs["profiles"], posterior["profiles"], rtol=0, atol=1e-6)
    for word, row in beliefs["meanings"].items():
        np.testing.assert_allclose([row[m] for m in row], [posterior["meanings"][word][m] for m in row], atol=1e-6)
    for label, p in beliefs["tasks"]:
        assert posterior["task"][label] == pytest.approx(p, abs=1e-6)


# --- the engine ------------------------------------------------------------------------------------------------


def test_vocabulary_and_options_name_the_bad_field():
    task = object_collecting(3)
    vocabulary = teach_vocabulary(task, ["ba", "ko"])
    assert vocabulary.unknown_utterances == ("ba", "ko")
    assert "" in vocabulary.utterances and "ok" in vocabulary.utterances and "error" in vocabulary.utterances
    for words, message in ((["ok"], "already a known"), (["ba", "ba"], "already a known"), ([":x"], "':'"),
                           ([""], "non-empty"), ([" ba"], "surrounding")):
        with pytest.raises(ValueError, match=message):
            teach_vocabulary(task, words)
    with pytest.raises(ValueError, match="TeachOptions.strategy.*active, random"):
        small_options(strategy="clever")
    with pytest.raises(ValueError, match="TeachOptions.task: teach supports object_collecting"):
        small_options(task={"name": "grid", "size": 3})
    with pytest.raises(ValueError, match="TeachOptions.n_reward"):
        small_options(n_reward=0)


def test_a_session_logs_each_step_before_learning_and_replays_to_its_posterior(tmp_path, mask):
    log = tmp_path / "s.jsonl"
    session = TeachSession.start(small_options(), str(log))
    header = json.loads(log.read_text().splitlines()[0])
    assert header["format"] == "birl-session/1" and "truth" not in header
    assert header["teach"] == {"seed": 0, "strategy": "active", "n_reward": 60, "max_steps": 40}
    with pytest.raises(FileExistsError, match="--resume"):
        TeachSession.start(small_options(), str(log))
    session.prepare()
    first = session.state()
    assert first["step"] == 0 and first["done"] is False
    assert set(first) >= {"step", "state", "action", "world", "vocabulary", "beliefs", "done"}
    assert set(first["world"]) >= {"robot", "visible", "held"}
    np.testing.assert_allclose(first["beliefs"]["profiles"], np.full(8, 0.125), atol=1e-6)
    # the log gets the step the moment it is answered, before the learner's update returns
    seen_in_log = []
    original = session._learn
    session._learn = lambda *a: (seen_in_log.append(len(log_steps(log))), original(*a))[1]
    state = teach(session, mask, 12)
    assert seen_in_log == list(range(1, 13))
    assert state["step"] == 12
    steps = log_steps(log)
    assert len(steps) == 12 and all(set(s) == {"state", "action", "utterance"} for s in steps)
    assert state["beliefs"]["profiles"][2] > 0.125  # profile 3 gains
    assert_same_posterior(state["beliefs"], replayed(log))
    ended = session.done()
    assert ended["log"] == str(log) and ended["summary"]["steps"] == 12
    assert ended["summary"]["profile"] in range(1, 9) and set(ended["summary"]["meanings"]) == set(WORDS)
    with pytest.raises(StaleAnswer, match="ended"):
        session.answer("ok")


def test_bad_and_stale_answers_record_nothing(tmp_path):
    log = tmp_path / "s.jsonl"
    session = TeachSession.start(small_options(), str(log))
    session.prepare()
    before = log.read_text()
    with pytest.raises(AnswerError, match=r"'nope' is not an utterance.*'ok'.*'ba'"):
        session.answer("nope")
    with pytest.raises(StaleAnswer, match="step 3 is not the current step"):
        session.answer("ok", step=3)
    assert log.read_text() == before and session.step == 0
    # two answers to one step at once: one is recorded, the other refused, never interleaved
    outcomes = []

    def answer():
        try:
            outcomes.append(session.answer("ok", step=0)["step"])
        except StaleAnswer:
            outcomes.append("stale")

    threads = [threading.Thread(target=answer) for _ in range(2)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert sorted(outcomes, key=str) == [1, "stale"] and len(log_steps(log)) == 1


def test_resume_goes_on_from_the_very_state(tmp_path, mask):
    whole, cut = tmp_path / "whole.jsonl", tmp_path / "cut.jsonl"
    a = TeachSession.start(small_options(seed=3), str(whole))
    a.prepare()
    full = teach(a, mask, 8)
    # a session killed after 5 steps (and halfway through writing a sixth) ...
    lines = whole.read_text().splitlines(keepends=True)
    cut.write_text("".join(lines[:6]) + lines[6][:10])
    b = TeachSession.resume(str(cut))
    b.prepare()
    state = b.state()
    assert state["step"] == 5 and len(log_steps(cut)) == 5
    # ... asks what the uninterrupted one asked, and ends where it ended
    sixth = json.loads(lines[6])
    assert (state["state"], state["action"]) == (sixth["state"], sixth["action"])
    state = teach(b, mask, 3)
    assert state["beliefs"] == full["beliefs"] and state["state"] == full["state"]
    assert log_steps(cut) == log_steps(whole)
    # a whole last line that only lost its newline is kept
    cut.write_text("".join(lines[:6]).rstrip("\n"))
    assert TeachSession.resume(str(cut))._resumed.num_steps == 5 and cut.read_text().endswith("}\n")
    with pytest.raises(ValueError, match=r"--seed 4 \(the log has 3\).*--words ba \(the log has ba,ko\)"):
        TeachSession.resume(str(cut), {"seed": 4, "words": ("ba",), "size": 3, "strategy": None})


def test_learner_options_reach_the_session_its_log_and_its_resume(tmp_path):
    """Every learner option reaches a teaching session (TeachOptions.learner): it is written to the header's
    teach object, read back for resume and replay, and a differing one given on resume is refused."""
    from birl_jax.session import read_session

    log = tmp_path / "l.jsonl"
    session = TeachSession.start(small_options(learner={"prior_proposals": 0.3, "table_moves": 2}), str(log))
    assert session.config.prior_proposals == 0.3 and session.config.table_moves == 2
    assert read_session(log).teach["learner"] == {"prior_proposals": 0.3, "table_moves": 2}
    resumed = TeachSession.resume(str(log), {"learner": {"table_moves": 2, "prior_proposals": None}})
    assert resumed.options.learner == {"prior_proposals": 0.3, "table_moves": 2}
    with pytest.raises(ValueError, match=r"--table-moves 3 \(the log has 2\)"):
        TeachSession.resume(str(log), {"learner": {"table_moves": 3}})
    with pytest.raises(ValueError, match=r"--vi-iters 7 \(the log has 80\)"):  # the default, not in the log
        TeachSession.resume(str(log), {"learner": {"vi_iters": 7}})
    with pytest.raises(ValueError, match="TeachOptions.learner: n_particles not a learner option here"):
        small_options(learner={"n_particles": 3})
    with pytest.raises(ValueError, match="LearnerConfig.prior_proposals must be in"):
        small_options(learner={"prior_proposals": 2.0})
    assert "learner" not in small_options().header_record()  # a default session's header is as before


# --- the JSON API, in process ------------------------------------------------------------------------------------


def test_api_contract_token_and_errors(tmp_path):
    from starlette.testclient import TestClient

    from birl_jax.teach.web import make_app

    session = TeachSession.start(small_options(), str(tmp_path / "s.jsonl"))
    session.prepare()
    done = []
    client = TestClient(make_app(session, "secret", on_done=done.append))
    for method, path in (("get", "/"), ("get", "/api/state"), ("get", "/api/status"), ("post", "/api/answer"),
                         ("post", "/api/done"), ("get", "/nowhere")):
        for url in (path, path + "?token=wrong"):
            refused = getattr(client, method)(url)
            assert refused.status_code == 403 and "token" in refused.json()["error"]
    # the HTTP probes of issue 27 beyond the token: each a 4xx with one JSON error naming the problem
    for method, path, status, message in (("get", "/nowhere", 404, "no such page: /nowhere"),
                                          ("get", "/api/answer", 405, "GET is not allowed on /api/answer"),
                                          ("delete", "/api/state", 405, "DELETE is not allowed"),
                                          ("put", "/api/done", 405, "PUT is not allowed")):
        response = getattr(client, method)(path, headers={"X-Token": "secret"})
        assert response.status_code == status and message in response.json()["error"], (path, response.text)
    assert "birl-jax teach" in client.get("/?token=secret").text
    state = client.get("/api/state", headers={"X-Token": "secret"}).json()
    assert isinstance(state["step"], int) and isinstance(state["state"], int) and state["action"] in (
        "up", "down", "left", "right", "stay", "collect", "release")
    assert len(state["world"]["robot"]) == 2 and len(state["beliefs"]["profiles"]) == 8
    assert all(isinstance(label, str) and 0 <= p <= 1 for label, p in state["beliefs"]["tasks"])
    assert set(state["beliefs"]["meanings"]) == set(WORDS)
    for row in state["beliefs"]["meanings"].values():
        assert sum(row.values()) == pytest.approx(1, abs=1e-5)
    bad = client.post("/api/answer?token=secret", json={"utterance": "hello"})
    assert bad.status_code == 400 and "'hello'" in bad.json()["error"] and "'ok'" in bad.json()["error"]
    assert client.post("/api/answer?token=secret", content=b"not json").status_code == 400
    ok = client.post("/api/answer?token=secret", json={"utterance": "", "step": 0})
    assert ok.status_code == 200 and ok.json()["step"] == 1
    stale = client.post("/api/answer?token=secret", json={"utterance": "ok", "step": 0})
    assert stale.status_code == 409 and len(log_steps(tmp_path / "s.jsonl")) == 1
    assert client.post("/api/answer?token=secret", json={"utterance": WRONG_WORD}).json()["step"] == 2
    # bodies that are not an answer: 413 past the cap, 400 for the rest, values cut short, nothing recorded
    huge = client.post("/api/answer?token=secret", json={"utterance": "x" * 50_000})
    assert huge.status_code == 413 and "4096 bytes" in huge.json()["error"]
    for body, status, message in ((b'{"utterance": "ok", "step": ' + b"9" * 5000 + b"}", 413, "4096 bytes"),
                                  (b'{"utterance": "ok", "step": ' + b"9" * 4000 + b"}", 409, "is not the current"),
                                  (b'{"utterance": "ok", "step": 1e99999}', 400, "step must be an integer, got inf"),
                                  (b"[" * 2000 + b"]" * 2000, 400, "must be JSON"),
                                  (b'{"utterance": "ok", "step": "two"}', 400, "step must be an integer, got 'two'"),
                                  (b'{"utterance": "ok", "step": 1.5}', 400, "step must be an integer"),
                                  (b'{"utterance": ["ok"]}', 400, "is not an utterance"),
                                  (json.dumps({"utterance": "y" * 2000}).encode(), 400, "(2002 characters)")):
        response = client.post("/api/answer?token=secret", content=body)
        assert response.status_code == status and message in response.json()["error"], (body[:40], response.text)
        assert len(response.text) < 1000
    assert len(log_steps(tmp_path / "s.jsonl")) == 2
    ended = client.post("/api/done", headers={"X-Token": "secret"}).json()
    assert ended["log"] == str(tmp_path / "s.jsonl") and ended["summary"]["steps"] == 2 and done
    assert client.post("/api/answer?token=secret", json={"utterance": "ok"}).status_code == 409


# --- the server as a process: killed, resumed ------------------------------------------------------------------------


def test_killed_server_leaves_its_steps_and_resumes_with_the_next(tmp_path, mask):
    log = tmp_path / "s.jsonl"
    process, base, token = start_server([*SMALL, "--log", str(log)], tmp_path)
    try:
        assert call(base, "/api/state", None)[0] == 403
        wait_ready(base, token)
        _, state = call(base, "/api/state", token)
        for _ in range(5):
            status, state = call(base, "/api/answer", token, {"utterance": profile3_answer(mask, state),
                                                               "step": state["step"]})
            assert status == 200
    finally:
        process.send_signal(signal.SIGKILL)
        process.wait()
    assert len(log_steps(log)) == 5
    process, base, token = start_server(["--resume", str(log), "--size", "3"], tmp_path)
    try:
        wait_ready(base, token)
        status, state = call(base, "/api/state", token)
        assert status == 200 and state["step"] == 5
        status, state = call(base, "/api/answer", token, {"utterance": "ok", "step": 5})
        assert status == 200 and state["step"] == 6
        status, ended = call(base, "/api/done", token, {})
        assert status == 200 and ended["summary"]["steps"] == 6
        assert process.wait(timeout=60) == 0
    finally:
        process.kill()
    assert len(log_steps(log)) == 6
    # the replay command, with the defaults the header records (n_reward, seed), gives the session's posterior
    result = subprocess.run([sys.executable, "-m", "birl_jax.cli", "replay", str(log), "--method", "particles",
                             "--json"], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    assert_same_posterior(state["beliefs"], json.loads(result.stdout))


def test_resume_refuses_differing_flags_and_another_log(tmp_path):
    log = tmp_path / "s.jsonl"
    TeachSession.start(small_options(), str(log))
    for extra, message in ((["--seed", "1"], "--seed 1 (the log has 0)"), (["--size", "4"], "--size 4 (the log has 3)"),
                           (["--log", str(tmp_path / "other.jsonl")], "is not the file --resume continues")):
        result = subprocess.run([sys.executable, "-m", "birl_jax.cli", "teach", "--resume", str(log), *extra],
                                capture_output=True, text=True, timeout=120)
        assert result.returncode == 2 and message in result.stderr, result.stderr
    result = subprocess.run([sys.executable, "-m", "birl_jax.cli", "teach", "--ui", "tv", "--log", str(log)],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 2 and "--ui: 'tv' is not allowed; allowed: web, terminal" in result.stderr
    result = subprocess.run([sys.executable, "-m", "birl_jax.cli", "teach", "--log", str(log)],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 2 and "exists; continue it with --resume" in result.stderr


# --- the terminal --------------------------------------------------------------------------------------------------


def test_terminal_through_a_pipe(tmp_path):
    log = tmp_path / "s.jsonl"
    answers = "ok\n\nnonsense\nba\nleft\n"  # an invalid line in the middle: refused, nothing recorded
    result = subprocess.run([sys.executable, "-m", "birl_jax.cli", "teach", "--ui", "terminal", *SMALL, "--log",
                             str(log)], input=answers, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    assert "not recorded: 'nonsense' is not an utterance" in result.stdout and "'ok'" in result.stdout
    assert "session over after 4 steps" in result.stdout and str(log) in result.stdout
    assert [s["utterance"] for s in log_steps(log)] == ["ok", "", "ba", "left"]
    assert "feedback profile" in result.stdout and "+----+----+----+" in result.stdout
    # each prompt's line ends with the answer read from the pipe, so the next step's text starts a line
    prompts = [line for line in result.stdout.splitlines() if line.startswith("answer ") and "> " in line[:12]]
    assert prompts[:5] == ["answer 1> ok", "answer 2> ", "answer 3> nonsense", "answer 3> ba", "answer 4> left"]


def _read_until(fd, text: str, timeout: float = 240.0) -> str:
    seen, deadline = b"", time.monotonic() + timeout
    while text.encode() not in seen:
        ready, _, _ = select.select([fd], [], [], max(0.0, deadline - time.monotonic()))
        if not ready:
            raise AssertionError(f"timed out waiting for {text!r}; the screen so far:\n{seen.decode(errors='replace')}")
        try:
            chunk = os.read(fd, 4096)
        except OSError:  # the child closed the terminal
            break
        if not chunk:
            break
        seen += chunk
    return seen.decode(errors="replace")


def test_terminal_in_a_pseudo_terminal(tmp_path):
    log = tmp_path / "s.jsonl"
    leader, follower = pty.openpty()
    process = subprocess.Popen([sys.executable, "-m", "birl_jax.cli", "teach", "--ui", "terminal", *SMALL,
                                "--log", str(log)], stdin=follower, stdout=follower, stderr=follower, close_fds=True)
    os.close(follower)
    try:
        screen = _read_until(leader, "answer 1> ")
        assert "\x1b[2J" in screen and "feedback profile" in screen  # a terminal: the screen is redrawn
        os.write(leader, b"error\n")
        _read_until(leader, "answer 2> ")
        os.write(leader, b"what?\n")
        assert "not recorded" in _read_until(leader, "answer 2> ")
        os.write(leader, b"\n")
        _read_until(leader, "answer 3> ")
        os.write(leader, b":done\n")
        assert "session over after 2 steps" in _read_until(leader, "the log:")
        assert process.wait(timeout=60) == 0
    finally:
        process.kill()
        os.close(leader)
    assert [s["utterance"] for s in log_steps(log)] == ["error", ""]


# --- the page, in a real browser ---------------------------------------------------------------------------------------

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
if CHROMIUM is None and os.environ.get("BIRL_JAX_REQUIRE_BROWSER"):  # .ci/run sets it: there, a missing browser fails
    raise RuntimeError("BIRL_JAX_REQUIRE_BROWSER is set but no chromium is installed")
needs_browser = pytest.mark.skipif(
    CHROMIUM is None, reason="no Chromium here: `apt-get install chromium` (as .ci/run does) to run the browser tests")


@needs_browser
def test_the_page_in_headless_chromium(tmp_path, mask):
    from matplotlib.image import imread
    from playwright.sync_api import sync_playwright

    log = tmp_path / "s.jsonl"
    process, base, token = start_server([*SMALL, "--log", str(log)], tmp_path)
    try:
        with sync_playwright() as p:
            browser, page = open_teach_page(p, CHROMIUM, base, token, {"width": 1280, "height": 900})
            page.wait_for_function("document.getElementById('status').textContent === 'your turn'", timeout=240_000)
            first = page.evaluate("() => current.beliefs.profiles")
            for step in range(20):
                state = page.evaluate("() => current")
                assert state["step"] == step
                utterance = profile3_answer(mask, state)
                page.click(f'#answers button[data-utterance="{utterance}"]')
                page.wait_for_selector(f'body[data-step="{step + 1}"]', timeout=60_000)
            state = page.evaluate("() => current")
            assert state["beliefs"]["profiles"] != first  # the beliefs moved with the answers ...
            assert page.locator('#profiles tr[data-profile="3"] td').nth(1).inner_text() == (
                f"{state['beliefs']['profiles'][2]:.3f}")  # ... and the page shows them
            assert len(page.locator("#meanings tr[data-word]").all()) == 2
            shot = tmp_path / "page.png"
            page.screenshot(path=str(shot), full_page=True)
            pixels = imread(str(shot))[..., :3]
            assert pixels.std() > 0.05 and len(np.unique(pixels.reshape(-1, 3), axis=0)) > 50  # not blank
            page.click("#done")
            page.wait_for_function("document.getElementById('summary').textContent.includes('Session over')")
            browser.close()
        assert process.wait(timeout=60) == 0
    finally:
        process.kill()
    assert len(log_steps(log)) == 20
    assert_same_posterior(state["beliefs"], replayed(log))


def test_default_log_names_never_collide(tmp_path, monkeypatch):
    from birl_jax.cli.teach import new_log_name as _new_log_name

    monkeypatch.chdir(tmp_path)
    assert _new_log_name("session-x") == "session-x.jsonl"
    (tmp_path / "session-x.jsonl").write_text("")
    (tmp_path / "session-x-2.jsonl").write_text("")
    assert _new_log_name("session-x") == "session-x-3.jsonl"


def test_a_resumed_session_reads_its_log_s_vocabulary_in_the_header_s_order(tmp_path, mask):
    log, shuffled = tmp_path / "s.jsonl", tmp_path / "shuffled.jsonl"
    a = TeachSession.start(small_options(seed=2), str(log))
    a.prepare()
    teach(a, mask, 6)
    lines = log.read_text().splitlines(keepends=True)
    header = json.loads(lines[0])
    header["vocabulary"] = header["vocabulary"][::-1]  # the same words and meanings, in another order
    shuffled.write_text(json.dumps(header) + "\n" + "".join(lines[1:]))
    b = TeachSession.resume(str(shuffled))
    b.prepare()
    assert b.state()["step"] == 6
    assert_same_posterior(b.state()["beliefs"], replayed(shuffled))  # "ok" is still "ok"
    state = teach(b, mask, 2)  # and it goes on, logged by utterance
    assert state["step"] == 8 and [s["utterance"] for s in log_steps(shuffled)[:6]] == \
        [s["utterance"] for s in log_steps(log)]
    header["vocabulary"][0]["meaning"] = "WRONG" if header["vocabulary"][0]["meaning"] != "WRONG" else "CORRECT"
    shuffled.write_text(json.dumps(header) + "\n" + "".join(lines[1:]))
    with pytest.raises(ValueError, match="the header's vocabulary .* is not teach's"):
        TeachSession.resume(str(shuffled))


def test_a_host_beyond_this_machine_is_warned_about():
    from birl_jax.teach.web import is_loopback

    assert is_loopback("127.0.0.1") and is_loopback("localhost") and is_loopback("::1") and is_loopback("127.0.0.2")
    assert not is_loopback("0.0.0.0") and not is_loopback("192.168.1.4") and not is_loopback("example.org")


def test_a_busy_port_leaves_no_log_to_block_the_retry(tmp_path, capsys):
    import socket

    from birl_jax.cli import main

    busy = socket.socket()
    busy.bind(("127.0.0.1", 0))
    busy.listen(1)
    log = tmp_path / "s.jsonl"
    try:
        port = busy.getsockname()[1]
        assert main(["teach", *SMALL, "--log", str(log), "--port", str(port)]) == 2
    finally:
        busy.close()
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"--port {port}: cannot listen" in err[0] and "which held no step" in err[0]
    assert not log.exists()


def test_the_terminal_grid_draws_what_the_robot_holds_and_explains_task_labels():
    from birl_jax.teach.terminal import render

    beliefs = {"tasks": [["collect=1,0 dest=8,3", 0.5]], "collect": [0.5, 0.5], "delivery": [[0.1] * 9] * 2,
               "profiles": [0.125] * 8, "meanings": {"ba": {"CORRECT": 0.6, "WRONG": 0.4}}}
    state = {"step": 0, "action": "left", "world": {"size": 3, "robot": [1, 2], "visible": None, "held": 2},
             "beliefs": beliefs}
    screen = render(state)
    assert "|  . |  . |R< b|" in screen and "holds object 2 (the letter 'b' beside R)" in screen
    assert "most probable tasks (collect=1,0 dest=" in screen  # the example has the task's 2 classes
    assert "delivered to cell dest[k] = row x 3 + column" in screen
    state["world"].update(visible=1)
    screen = render(state)
    assert "|  . |  . |R<1b|" in screen and "sees object 1 (its number beside R)" in screen  # both drawn
    beliefs.update(collect=[0.5] * 3, delivery=[[0.1] * 9] * 3)
    assert "most probable tasks (collect=1,0,1 dest=" in render(state)
    page = (Path(__file__).resolve().parents[1] / "birl_jax" / "teach" / "teach.html").read_text()
    assert 'id="task-legend"' in page and "cell = row &times; size + column" in page


@pytest.mark.parametrize("how", ["moved", "replaced"])
def test_a_log_moved_or_replaced_mid_session_ends_it_without_a_new_file(tmp_path, mask, how):
    log = tmp_path / "s.jsonl"
    session = TeachSession.start(small_options(), str(log))
    session.prepare()
    state = teach(session, mask, 2)
    kept = log.read_text()
    os.rename(log, tmp_path / "elsewhere.jsonl")
    if how == "replaced":
        log.write_text("someone else's file\n")
    with pytest.raises(StaleAnswer, match="disappeared" if how == "moved" else "was replaced by another file"):
        session.answer(profile3_answer(mask, state), state["step"])
    assert (tmp_path / "elsewhere.jsonl").read_text() == kept  # the steps so far, untouched
    assert log.exists() == (how == "replaced") and (how == "moved" or log.read_text() == "someone else's file\n")
    assert session.is_done and session.step == 2


def test_ctrl_c_while_the_learner_compiles_ends_cleanly(tmp_path):
    log = tmp_path / "s.jsonl"
    process, _, _ = start_server([*SMALL, "--log", str(log)], tmp_path)
    try:
        process.send_signal(signal.SIGINT)  # at once: the learner has only started compiling
        out = process.communicate(timeout=60)[0]  # (once, under load, the server went on serving)
    finally:
        process.kill()
    assert "Segmentation" not in out and "Abort" not in out and "Traceback" not in out, out
    if process.returncode == 130:  # interrupted while compiling (the usual case)
        assert "interrupted while the learner compiled" in out and log_steps(log) == []
    else:  # the compilation was already cached and done: an interrupted session, ended normally
        assert process.returncode == 0, out
    assert json.loads(log.read_text().splitlines()[0])["format"] == "birl-session/1"


def test_a_client_gone_mid_body_records_nothing_and_raises_nothing():
    """The ASGI server says ``http.disconnect`` before the body's end: the answer handler returns quietly
    (Starlette's ClientDisconnect once reached the server's log as a traceback) and the session is not asked."""
    import asyncio

    from starlette.requests import Request

    from birl_jax.teach.web import _answer

    messages = [{"type": "http.request", "body": b'{"utterance": "o', "more_body": True}, {"type": "http.disconnect"}]

    async def receive():
        return messages.pop(0)

    scope = {"type": "http", "method": "POST", "path": "/api/answer", "headers": [(b"content-length", b"40")],
             "query_string": b""}
    response = asyncio.run(_answer(None, Request(scope, receive)))  # None: a session would fail if asked
    assert response.status_code == 400 and messages == []
