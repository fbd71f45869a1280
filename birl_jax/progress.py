"""Progress of long commands: a bar or a ticking line on a terminal, plain periodic lines elsewhere (logs, CI).

``Progress`` counts a sweep's finished runs; ``working(what)`` says what a single long call (a compilation, one
run's scan, a replay, a fit) is doing while it runs, since such a call cannot count its own steps without a
callback inside the compiled program.
"""

from __future__ import annotations

import contextlib
import sys
import threading
import time
from typing import TextIO

__all__ = ["Progress", "format_duration", "working"]


def format_duration(seconds: float) -> str:
    """``3725 -> "1h02m"``, ``125 -> "2m05s"``, ``7 -> "7s"``."""
    seconds = max(int(round(seconds)), 0)
    hours, rest = divmod(seconds, 3600)
    minutes, secs = divmod(rest, 60)
    if hours:
        return f"{hours}h{minutes:02d}m"
    return f"{minutes}m{secs:02d}s" if minutes else f"{secs}s"


class Progress:
    """``progress(runs_done, runs_total)`` as runs finish; rates count only this invocation's runs.

    The rate, and the time left from it, is the steady one: from the first finished chunk on, so that the
    first chunk's compilation does not inflate the estimate (before a second chunk, the rate so far).
    On a terminal the line is redrawn in place (``\\r``); otherwise a plain line
    is printed at most every ``interval`` seconds, and always at the end.
    """

    def __init__(self, steps: int, stream: TextIO | None = None, interval: float = 30.0, clock=time.monotonic,
                 width: int = 30):
        self.steps, self.interval, self.clock, self.width = steps, interval, clock, width
        self.stream = sys.stderr if stream is None else stream
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.start_time = self.start_runs = self.last_print = self.first_chunk = None

    def line(self, done: int, total: int) -> str:
        now = self.clock()
        elapsed = now - self.start_time
        since, runs_then = self.first_chunk if self.first_chunk is not None else (self.start_time, self.start_runs)
        if done == runs_then or now <= since:  # no chunk after the first yet: the rate so far
            since, runs_then = self.start_time, self.start_runs
        new, span = done - runs_then, now - since
        rate = new * self.steps / span if new and span > 0 else 0.0
        left = (total - done) * self.steps / rate if rate else float("nan")
        eta = format_duration(left) if rate else "?"
        filled = self.width * done // max(total, 1)
        bar = f"[{'#' * filled}{'.' * (self.width - filled)}] " if self.tty else ""
        return (f"{bar}{done}/{total} runs  {rate:.1f} seed-steps/s  elapsed {format_duration(elapsed)}  "
                f"left {eta}")

    def __call__(self, done: int, total: int) -> None:
        now = self.clock()
        if self.start_time is None:
            self.start_time, self.start_runs, self.last_print = now, done, now
            if done:
                print(f"resuming: {done}/{total} runs already done", file=self.stream, flush=True)
            return
        finished = done >= total
        if self.first_chunk is None and done > self.start_runs:
            self.first_chunk = (now, done)
        if self.tty:
            print("\r" + self.line(done, total), end="\n" if finished else "", file=self.stream, flush=True)
        elif finished or now - self.last_print >= self.interval:
            print(self.line(done, total), file=self.stream, flush=True)
            self.last_print = now


@contextlib.contextmanager
def working(what: str, stream: TextIO | None = None, interval: float = 30.0, tick: float = 1.0,
            on_terminal: bool = True):
    """Say what the block is doing while it runs: on a terminal a line redrawn every ``tick`` seconds
    (``what... 12s``) and closed when it ends (``what: 14s``); elsewhere a line every ``interval`` seconds
    (``what: still working, 1m00s``), none for a block that ends sooner. From a thread, so that a compilation or a
    compiled call, which release the interpreter, are no slower. ``on_terminal`` False: silent on a terminal
    (where a ``Progress`` bar already says it), the periodic lines elsewhere.
    """
    stream = sys.stderr if stream is None else stream
    tty = bool(getattr(stream, "isatty", lambda: False)())
    if tty and not on_terminal:
        yield
        return
    start, stop = time.monotonic(), threading.Event()
    width = len(what) + 12  # the ticking line's, so that the closing line covers it

    def say() -> None:
        while not stop.wait(tick if tty else interval):
            elapsed = format_duration(time.monotonic() - start)
            if tty:
                print(f"\r{what}... {elapsed}".ljust(width), end="", file=stream, flush=True)
            else:
                print(f"{what}: still working, {elapsed}", file=stream, flush=True)

    thread = threading.Thread(target=say, daemon=True)
    thread.start()
    try:
        yield
    finally:
        stop.set()
        thread.join()
        if tty:
            print(f"\r{what}: {format_duration(time.monotonic() - start)}".ljust(width), file=stream, flush=True)
