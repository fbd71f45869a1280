"""The progress display of long commands: a sweep's runs and rate, and a long call's "still working"."""

import io
import time

from birl_jax.progress import Progress, format_duration, working


class _Clock:
    def __init__(self):
        self.now = 0.0

    def __call__(self):
        return self.now


def test_progress_plain_lines_at_an_interval():
    stream, clock = io.StringIO(), _Clock()
    progress = Progress(steps=100, stream=stream, interval=30.0, clock=clock)
    progress(10, 40)  # a resumed sweep: 10 runs already done
    for done, now in ((20, 10.0), (30, 40.0), (40, 50.0)):
        clock.now = now
        progress(done, 40)
    lines = stream.getvalue().splitlines()
    assert lines[0] == "resuming: 10/40 runs already done"
    # the steady rate, from the first chunk on (its 10 s held the compilation): 10 runs x 100 steps in 30 s
    assert lines[1] == "30/40 runs  33.3 seed-steps/s  elapsed 40s  left 30s"
    assert lines[2].startswith("40/40 runs  50.0 seed-steps/s  elapsed 50s  left 0s")
    assert len(lines) == 3  # the line at 10 s came before the interval


def test_progress_bar_on_a_terminal():
    class Terminal(io.StringIO):
        def isatty(self):
            return True

    stream, clock = Terminal(), _Clock()
    progress = Progress(steps=10, stream=stream, clock=clock, width=10)
    progress(0, 4)
    clock.now = 2.0
    progress(2, 4)
    clock.now = 4.0
    progress(4, 4)
    assert stream.getvalue() == ("\r[#####.....] 2/4 runs  10.0 seed-steps/s  elapsed 2s  left 2s"
                                 "\r[##########] 4/4 runs  10.0 seed-steps/s  elapsed 4s  left 0s\n")


def test_progress_s_time_left_leaves_the_first_chunk_s_compilation_out():
    stream, clock = io.StringIO(), _Clock()
    progress = Progress(steps=100, stream=stream, interval=0.0, clock=clock)
    progress(0, 100)
    for done, now in ((10, 60.0), (20, 70.0), (30, 80.0)):  # 60 s for the first chunk (compiling), then 10 s each
        clock.now = now
        progress(done, 100)
    lines = stream.getvalue().splitlines()
    assert lines[0] == "10/100 runs  16.7 seed-steps/s  elapsed 1m00s  left 9m00s"  # only the rate so far
    assert lines[2] == "30/100 runs  100.0 seed-steps/s  elapsed 1m20s  left 1m10s"  # 7 chunks of 10 s left


def test_format_duration():
    assert [format_duration(s) for s in (7, 125, 3725)] == ["7s", "2m05s", "1h02m"]


class _Terminal(io.StringIO):
    def isatty(self):
        return True


def test_working_says_what_runs_every_interval_and_stops_with_the_block():
    stream = io.StringIO()
    with working("compiling the run", stream=stream, interval=0.05):
        time.sleep(0.3)
    lines = stream.getvalue().splitlines()
    assert len(lines) >= 2 and all(line.startswith("compiling the run: still working, ") for line in lines)
    time.sleep(0.15)
    assert stream.getvalue().splitlines() == lines  # nothing after the block
    quick = io.StringIO()
    with working("a short call", stream=quick, interval=5.0):
        pass
    assert quick.getvalue() == ""  # a block shorter than the interval says nothing in a log


def test_working_ticks_on_a_terminal_and_closes_its_line():
    stream = _Terminal()
    with working("replaying", stream=stream, tick=0.05):
        time.sleep(0.2)
    text = stream.getvalue()
    assert text.startswith("\rreplaying... ") and text.endswith("\n") and "\rreplaying: " in text
    silent = _Terminal()
    with working("sweep", stream=silent, tick=0.01, on_terminal=False):
        time.sleep(0.05)
    assert silent.getvalue() == ""

