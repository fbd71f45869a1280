"""teach on a world task: a person teaches the signals learner with raw signals (the page's pad, HTTP, the
terminal, an LSL stream); every signal logged before the learner learns it; resume and replay bit for bit."""

from __future__ import annotations

import importlib.util
import json
import os
import shutil
import signal
import subprocess
import sys
import threading

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from teach_helpers import call, log_steps, open_teach_page, person_signal, start_server, wait_ready

from birl_jax.configs import SignalsConfig
from birl_jax.signals.live import SourceError, goal_posterior, move_labels, parse_source
from birl_jax.signals.log import read_log, replay_log
from birl_jax.signals.worlds import gridworld
from birl_jax.teach.engine import StaleAnswer
from birl_jax.teach.signals import SignalError, SignalsTeachSession

GOAL = 18  # the person's goal on the 5 x 5 grid: row 3, column 3
WORLD = gridworld(5)
SESSION = ["--task", "gridworld:5", "--signals", "live:d=2", "--frame", "feedback", "--max-steps", "300"]


def new_session(path, max_steps: int = 300, seed: int = 0) -> SignalsTeachSession:
    config = SignalsConfig(signals="live:d=2", frame="feedback", steps=max_steps)
    session = SignalsTeachSession.start(WORLD, parse_source("live:d=2"), config, seed, str(path))
    session.prepare()
    return session


def teach(session: SignalsTeachSession, steps: int, until=None) -> dict:
    """``steps`` signals of the person (fewer once ``until(state)``)."""
    state = session.state()
    for _ in range(steps):
        state = session.signal(person_signal(WORLD, GOAL, state), state["step"])
        if until is not None and until(state):
            break
    return state


def found(state: dict) -> bool:
    """The learner has identified a goal (walking to it), or reached one it had (a task done)."""
    return state["identified"] is not None or bool(state["tasks"])


def first_found(state: dict) -> int | None:
    return state["identified"] if state["identified"] is not None else (state["tasks"] or [None])[0]


@pytest.fixture(scope="module")
def taught(tmp_path_factory):
    """A session taught until the learner found the goal, then 100 signals more."""
    log = tmp_path_factory.mktemp("taught") / "s.jsonl"
    session = new_session(log)
    state = teach(session, 300, until=found)
    first = state["step"], first_found(state)
    state = teach(session, 100)
    return session, state, first, log


def test_the_person_teaches_the_goal_and_the_robot_walks_to_it(taught):
    session, state, (steps, goal), _ = taught
    assert steps < 100 and goal == GOAL
    # it goes on after each task (the log-likelihoods reset, the decoder kept): the same goal again and again
    assert len(state["tasks"]) >= 3 and set(state["tasks"]) == {GOAL}
    assert abs(sum(state["posterior"]) - 1) < 1e-5 and len(state["posterior"]) == WORLD.num_states
    # the move awaiting a signal is the world's from state, and toward the goal once identified
    assert state["next_state"] == int(WORLD.next_state[state["state"], state["action"]])
    assert state["actions"] == list(WORLD.action_names) and state["dim"] == 2
    labels = state["labels"]  # the decoder's view: the person's code, as the best hypothesis labels the moves
    assert len(labels) == len(state["received"]) == state["step"]
    good = np.asarray(state["received"])[np.asarray(labels) == 0]
    assert good[:, 0].mean() < 0 < good[:, 1].mean()  # "correct" is the upper-left, as the person means it


def test_the_log_holds_each_signal_without_truth_and_replays_to_the_session_s_posterior(taught):
    session, state, _, log = taught
    lines = [json.loads(line) for line in open(log, encoding="utf-8")]
    header, steps = lines[0], lines[1:]
    assert header["teach"] == {"source": "live", "dim": 2, "stream": None, "max_steps": 300}
    assert len(steps) == state["step"]
    assert all(set(step) == {"t", "state", "action", "signal", "identified"} for step in steps)  # no truth
    assert [step["t"] for step in steps] == list(range(len(steps)))
    assert {step["identified"] for step in steps} <= {None, GOAL} and steps[0]["identified"] is None
    replayed = replay_log(read_log(str(log)))
    assert replayed["goal_posterior"] == state["posterior"]  # bit for bit
    assert replayed["log_lik"] == np.asarray(session._state.log_lik, np.float64).tolist()
    assert replayed["identified"] == state["identified"] and replayed["tasks"] == state["tasks"]


def test_the_person_changes_their_mind_and_the_robot_follows(tmp_path):
    """After a first task, the person means another goal with the same code: the learner, its decoder kept,
    finds the new goal."""
    session = new_session(tmp_path / "s.jsonl")  # the module's session shape: its programs compiled once
    state = teach(session, 150, until=lambda state: bool(state["tasks"]))
    assert state["tasks"] == [GOAL]
    other = 2  # row 2, column 0
    for _ in range(300 - state["step"]):
        state = session.signal(person_signal(WORLD, other, state), state["step"])
        if other in state["tasks"]:
            break
    assert other in state["tasks"], state["tasks"]
    after = state["tasks"][1:]  # the goal changed: at most a task or two on the old one before the new
    assert after[-1] == other and after.count(GOAL) <= 2


def test_a_bad_signal_or_a_stale_step_records_nothing(tmp_path):
    session = new_session(tmp_path / "s.jsonl", max_steps=3)
    before = open(session.log_path).read()
    for bad in ([0.1], [0.1, 0.2, 0.3], [0.1, float("nan")], [0.1, float("inf")], "0.1 0.2", None, [True, 0.0],
                [0.1, 1e13], [[0.1], [0.2]]):
        with pytest.raises(SignalError):
            session.signal(bad, 0)
    with pytest.raises(SignalError, match="step must be an integer"):
        session.signal([0.1, 0.2], "0")
    with pytest.raises(StaleAnswer, match="not the current step"):
        session.signal([0.1, 0.2], 1)
    assert open(session.log_path).read() == before and session.step == 0
    for step in range(3):
        state = session.signal([0.1, 0.2], step)
    assert state["done"] and "history is full" in state["reason"]
    with pytest.raises(StaleAnswer, match="has ended"):
        session.signal([0.1, 0.2], 3)
    assert len(log_steps(session.log_path)) == 3


def test_move_labels_are_the_frame_s_meanings_under_a_hypothesis():
    config = SignalsConfig(frame="feedback")
    states, actions = np.array([0, 0, GOAL]), np.array([1, 0, 4])  # S from the corner is good for goal 18; N not
    assert move_labels(WORLD, config, GOAL, states, actions).tolist() == [0, 1, 0]
    guidance = SignalsConfig(frame="guidance")
    # guidance: the move the goal asks for (S, E: two of them, the first shown), none at the goal itself
    assert move_labels(WORLD, guidance, GOAL, states, actions).tolist() == [1, 1, -1]
    assert goal_posterior(WORLD, np.full(25, 0.04)).tolist() == pytest.approx([0.04] * 25)


@pytest.mark.parametrize("spec, message", [
    ("synthetic:d=2", "not a signal source"), ("live", "teach on a world task takes"),
    ("live:", "needs the signals' length"), ("live:d=0", "d must be an integer in 1..4096"),
    ("live:d=two", "d must be an integer"), ("live:d=2,q=1", "the only option is d=N"),
    ("lsl:", "needs the stream's name"), ("lsl:d=3", "needs the stream's name")])
def test_a_bad_signal_source_is_named(spec, message):
    with pytest.raises(SourceError, match=message):
        parse_source(spec)


def test_signal_sources_parse():
    assert parse_source("live:d=2")[:3] == ("live", 2, None)
    assert parse_source("lsl:EEG features")[:3] == ("lsl", None, "EEG features")
    assert parse_source("lsl:eeg,d=34")[:3] == ("lsl", 34, "eeg")


# --- the command: HTTP, errors, SIGKILL and resume -------------------------------------------------------------------

@pytest.mark.parametrize("flags, message", [
    (["--task", "gridworld:5"], "--signals: teaching on a world task needs the signals' source"),
    (["--task", "gridworld:5", "--signals", "synthetic:d=2,quality=0.9-1.0"], "not a signal source"),
    (["--task", "gridworld:5", "--signals", "live:d=2", "--words", "ba"], "--words: an option of the particle"),
    (["--task", "gridworld:5", "--signals", "live:d=2", "--calibration", "10"], "--calibration: an option of the "
                                                                               "simulated teacher"),
    (["--signals", "live:d=2"], "--signals: an option of the signals learner"),
    (["--task", "gridworld:5", "--signals", "lsl:x", "--lsl-scope", "planet"], "--lsl-scope: 'planet' is not allowed"),
    (["--task", "gridworld:0", "--signals", "live:d=2"], "gridworld"),
])
def test_the_command_names_a_bad_flag_before_any_work(tmp_path, capsys, flags, message):
    from birl_jax.cli.main import main

    assert main(["teach", *flags, "--log", str(tmp_path / "s.jsonl")]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "s.jsonl").exists()


def test_http_signals_sigkill_and_resume_equal_an_uninterrupted_session(tmp_path):
    log = tmp_path / "s.jsonl"
    process, base, token = start_server([*SESSION, "--log", str(log)], tmp_path)
    try:
        wait_ready(base, token)
        assert call(base, "/api/state", None)[0] == 403
        status, state = call(base, "/api/state", token)
        assert status == 200 and state["step"] == 0
        for bad, code in (({"signal": [0.1]}, 400), ({"signal": [0.1, "x"]}, 400), ({"sig": [0, 0]}, 400),
                          ([0.1, 0.2], 400), ({"signal": [0.1, 0.2], "step": 5}, 409),
                          ({"signal": [0.1, 0.2], "step": 0.5}, 400)):
            assert call(base, "/api/signal", token, bad)[0] == code, bad
        assert call(base, "/api/signal", None, {"signal": [0.1, 0.2], "step": 0})[0] == 403
        for _ in range(30):
            status, state = call(base, "/api/signal", token, {"signal": person_signal(WORLD, GOAL, state),
                                                              "step": state["step"]})
            assert status == 200, state
        assert state["step"] == 30 and len(log_steps(log)) == 30  # nothing recorded from the bad requests
    finally:
        process.send_signal(signal.SIGKILL)
        process.wait(timeout=60)
    process, base, token = start_server(["--resume", str(log)], tmp_path)
    try:
        wait_ready(base, token)
        status, state = call(base, "/api/state", token)
        assert state["step"] == 30
        for _ in range(30):
            status, state = call(base, "/api/signal", token, {"signal": person_signal(WORLD, GOAL, state),
                                                              "step": state["step"]})
        call(base, "/api/done", token, {})
        assert process.wait(timeout=60) == 0
    finally:
        process.kill()
    uninterrupted = new_session(tmp_path / "u.jsonl")
    expected = teach(uninterrupted, 60)
    assert state["posterior"] == expected["posterior"] and state["action"] == expected["action"]
    assert open(log).read().splitlines()[1:] == open(tmp_path / "u.jsonl").read().splitlines()[1:]
    result = subprocess.run([sys.executable, "-m", "birl_jax.cli", "replay", str(log), "--json"],
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    assert json.loads(result.stdout)["goal_posterior"] == expected["posterior"]


def test_resume_refuses_a_differing_flag(tmp_path, capsys):
    from birl_jax.cli.main import main

    log = tmp_path / "s.jsonl"
    new_session(log, max_steps=300)
    assert main(["teach", "--resume", str(log), "--frame", "guidance"]) == 2
    assert "--frame guidance (the log has feedback)" in capsys.readouterr().err


def test_the_terminal_reads_one_signal_a_line(tmp_path):
    import io

    from birl_jax.teach.terminal import run_signals_terminal

    config = SignalsConfig(signals="live:d=2", frame="feedback", steps=300)
    session = SignalsTeachSession.start(WORLD, parse_source("live:d=2"), config, 0, str(tmp_path / "s.jsonl"))
    out = io.StringIO()
    lines = io.StringIO("0.5 -0.5\nnot numbers\n0.1, 0.2, 0.3\n-0.4,0.6\n:done\n")
    assert run_signals_terminal(session, stdin=lines, stdout=out) == 0
    shown = out.getvalue()
    assert "not recorded: numbers only" in shown and "not recorded: signal must be a list of 2" in shown
    assert [step["signal"] for step in log_steps(session.log_path)] == [[0.5, -0.5],
                                                                        [-0.4000000059604645, 0.6000000238418579]]
    assert "session over after 2 signals" in shown and "R" in shown  # the grid, the robot drawn


# --- the page, in a real browser -------------------------------------------------------------------------------------

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
if CHROMIUM is None and os.environ.get("BIRL_JAX_REQUIRE_BROWSER"):
    raise RuntimeError("BIRL_JAX_REQUIRE_BROWSER is set but no chromium is installed")


@pytest.mark.skipif(CHROMIUM is None, reason="no Chromium here: `apt-get install chromium` (as .ci/run does)")
def test_a_person_teaches_through_the_page_s_pad(tmp_path):
    from playwright.sync_api import sync_playwright

    log = tmp_path / "s.jsonl"
    process, base, token = start_server([*SESSION, "--log", str(log)], tmp_path)
    try:
        with sync_playwright() as p:
            browser, page = open_teach_page(p, CHROMIUM, base, token, {"width": 1500, "height": 720})
            page.wait_for_selector('body[data-step="0"]', timeout=240_000)
            box = page.locator("#pad").bounding_box()
            for step in range(300):
                state = page.evaluate("() => current")
                if found(state):
                    break
                x, y = np.clip(person_signal(WORLD, GOAL, state), -0.98, 0.98)  # on the pad
                page.mouse.click(box["x"] + (x + 1) / 2 * box["width"], box["y"] + (1 - y) / 2 * box["height"])
                page.wait_for_selector(f'body[data-step="{step + 1}"]', timeout=60_000)
            assert first_found(state) == GOAL, state["posterior"]
            for step in range(state["step"], state["step"] + 100):  # on until it believes in the goal again
                state = page.evaluate("() => current")
                if max(state["posterior"]) > 0.6:
                    break
                x, y = np.clip(person_signal(WORLD, GOAL, state), -0.98, 0.98)
                page.mouse.click(box["x"] + (x + 1) / 2 * box["width"], box["y"] + (1 - y) / 2 * box["height"])
                page.wait_for_selector(f'body[data-step="{step + 1}"]', timeout=60_000)
            assert int(np.argmax(state["posterior"])) == GOAL and len(state["tasks"]) >= 1
            assert page.locator("#identified").count() == (state["identified"] is not None)  # outlined once sure
            assert page.locator("#robot").count() == 1
            assert page.locator("#pad circle").count() == state["step"]
            page.screenshot(path=str(tmp_path / "page.png"), full_page=True)
            if os.environ.get("BIRL_JAX_FIGURES"):  # the docs' figure: BIRL_JAX_FIGURES=docs/figures pytest -k pad
                shutil.copy(tmp_path / "page.png", os.path.join(os.environ["BIRL_JAX_FIGURES"], "teach_signals.png"))
            page.click("#done")
            browser.close()
        assert process.wait(timeout=60) == 0
    finally:
        process.kill()
    steps = log_steps(log)
    assert len(steps) == state["step"]
    signals = np.asarray([step["signal"] for step in steps])  # the clicks' coordinates, scaled to the pad
    assert np.abs(signals).max() <= 1.0 and signals[:, 0].std() > 0.3


# --- an LSL stream: a simulated subject, on this machine only ---------------------------------------------------------

HAS_PYLSL = importlib.util.find_spec("pylsl") is not None
if not HAS_PYLSL and os.environ.get("BIRL_JAX_REQUIRE_LSL"):  # .ci/run sets it: there, a missing pylsl fails
    raise RuntimeError('BIRL_JAX_REQUIRE_LSL is set but pylsl is not installed: pip install -e ".[lsl]"')
EEG = os.path.join(os.path.dirname(__file__), "..", "..", "shared", "data", "grizou", "s4.npz")


def _recordings() -> tuple[np.ndarray, dict]:
    """``s4.npz``'s signals and, per meaning (0 correct, 1 incorrect), its rows in a fixed random order."""
    if not os.path.exists(EEG):
        if os.environ.get("BIRL_JAX_REQUIRE_SHARED"):
            pytest.fail(f"{EEG} is missing and BIRL_JAX_REQUIRE_SHARED is set (CI has ../shared beside the clone)")
        pytest.skip(f"{EEG} is missing (../shared beside the clone)")
    data = np.load(EEG)
    rng = np.random.default_rng(0)
    order = {meaning: iter(np.tile(rng.permutation(np.flatnonzero(data["Y"] == meaning + 1)), 3))
             for meaning in (0, 1)}
    return data["X"].astype(np.float32), order


@pytest.mark.skipif(not HAS_PYLSL, reason='no pylsl here: pip install -e ".[lsl]" (as .ci/run does)')
def test_an_lsl_subject_teaches_and_the_marker_stream_carries_one_marker_a_move(tmp_path):
    from birl_jax.teach import lsl

    users = os.environ.get("LSLAPICFG")
    config_file = lsl.configure("machine")  # before pylsl loads its library: resolve on this machine only
    import pylsl

    if users is None:
        assert "ResolveScope = machine" in open(config_file).read()

    signals, rows = _recordings()
    name = f"birl-jax-test-eeg-{os.getpid()}"
    outlet = pylsl.StreamOutlet(pylsl.StreamInfo(name, "EEG", signals.shape[1], pylsl.IRREGULAR_RATE, "float32",
                                                 name))
    feed = lsl.LslFeed(name, None, "machine", timeout=10, pause_after=0.5)
    assert feed.dim == signals.shape[1]
    source = parse_source(f"lsl:{name}")._replace(dim=feed.dim)
    config = SignalsConfig(signals=source.spec, frame="feedback", steps=500)
    session = SignalsTeachSession.start(WORLD, source, config, 0, str(tmp_path / "s.jsonl"))
    moves, stop, answering = [], threading.Event(), threading.Event()
    answering.set()
    inlet = pylsl.StreamInlet(pylsl.resolve_byprop("name", lsl.MARKER_STREAM, 1, 10)[0])
    inlet.open_stream(10)

    def subject():  # answers each move with the next recording of what its goal makes of it
        while not stop.is_set():
            if not answering.wait(0.1):
                continue
            marker, _ = inlet.pull_sample(timeout=0.2)
            if marker is not None:
                moves.append(json.loads(marker[0]))
                meaning = 0 if WORLD.optimal[GOAL, moves[-1]["state"], moves[-1]["action"]] else 1
                outlet.push_sample(signals[next(rows[meaning])])

    threading.Thread(target=subject, daemon=True).start()
    session.prepare()
    messages: list[str] = []
    runner = threading.Thread(target=feed.run, args=(session, messages.append), daemon=True)
    runner.start()
    while runner.is_alive() and not found(session.state()) and session.step < 400:
        runner.join(0.1)
    answering.clear()  # the subject stops sending: the session pauses, says so, and loses nothing
    while runner.is_alive() and session.paused is None:
        runner.join(0.1)
    paused_at = session.step
    answering.set()
    while runner.is_alive() and session.step < paused_at + 5:
        runner.join(0.1)
    assert session.paused is None and any("paused: no sample" in m for m in messages)
    assert any("the stream is back" in m for m in messages)
    session.done()  # the feed stops at its next step; the state and the log are then final
    runner.join(10)
    stop.set()
    state = session.state()
    assert first_found(state) == GOAL, (state["step"], messages)
    logged = log_steps(session.log_path)
    assert len(logged) == state["step"]
    # one marker a move, in order, each the move its signal is about
    assert [m["step"] for m in moves[:len(logged)]] == list(range(len(logged)))
    assert [(m["state"], m["action"]) for m in moves[:len(logged)]] == [(s["state"], s["action"]) for s in logged]
    assert len(moves) <= len(logged) + 1  # at most the move awaiting a signal beyond them


@settings(max_examples=60, deadline=None)
@given(st.sampled_from(["feedback", "guidance"]), st.integers(0, 2**32 - 1))
def test_meaning_labels_are_meaning_probs_argmax(frame, seed):
    """``frames.meaning_labels`` (NumPy, for the page) against ``meaning_probs`` row by row."""
    from birl_jax.signals.frames import meaning_labels, meaning_probs

    rng = np.random.default_rng(seed)
    rows, actions = rng.random((6, 5)) < 0.4, rng.integers(0, 5, 6)
    expected = []
    for row, action in zip(rows, actions):
        probs = np.asarray(meaning_probs(frame, row[None], int(action), 0.0))[0]
        expected.append(int(probs.argmax()) if np.ptp(probs) > 0 else -1)
    assert meaning_labels(frame, rows, actions).tolist() == expected
