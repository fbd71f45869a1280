"""Signals from a Lab Streaming Layer stream (``--signals lsl:NAME``), and a marker stream of the robot's moves.

After each move the session publishes one marker on the stream ``birl-jax-moves`` (type ``Markers``, one
string channel: ``{"step", "state", "action", "next_state"}`` as JSON), so that an acquisition system can
epoch its recording on it, and takes the next sample of the stream ``NAME`` (one signal: its channels are
the signal's numbers). Samples that arrived before the marker are dropped: a signal is about the move it
follows. A stream that sends nothing for ``PAUSE_AFTER_S`` pauses the session with a message (nothing is
lost: the session waits, and goes on with the next sample when the stream comes back).

LSL finds streams by multicast on the local network by default. Here, unless the user points ``LSLAPICFG``
at a configuration of their own, the session writes one with ``ResolveScope = machine``, IPv6 off and
``KnownPeers = {127.0.0.1}``, so that resolving never leaves this machine; ``--lsl-scope link`` (or ``site``,
``organization``, ``global``) widens it for a lab network. pylsl is an optional extra:
``pip install -e ".[lsl]"``.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Callable

from birl_jax.teach.engine import StaleAnswer
from birl_jax.teach.signals import SignalError, SignalsTeachSession

__all__ = ["MARKER_STREAM", "PAUSE_AFTER_S", "SCOPES", "FeedError", "LslFeed", "configure", "config_text"]

MARKER_STREAM = "birl-jax-moves"
SCOPES = ("machine", "link", "site", "organization", "global")
PAUSE_AFTER_S = 5.0  # no sample for this long: the session says it is paused
POLL_S = 0.25  # how long one wait for a sample lasts (the session's end is noticed this often)


class FeedError(RuntimeError):
    """An LSL stream that cannot feed the session (not found, another channel count, no pylsl)."""


def config_text(scope: str) -> str:
    """The liblsl configuration of ``scope``: ``machine`` resolves on this machine only (loopback peers)."""
    if scope not in SCOPES:
        raise ValueError(f"--lsl-scope: {scope!r} is not allowed; allowed: {', '.join(SCOPES)}")
    if scope == "machine":
        return "[ports]\nIPv6 = disable\n\n[multicast]\nResolveScope = machine\n\n[lab]\nKnownPeers = {127.0.0.1}\n"
    return f"[multicast]\nResolveScope = {scope}\n"


def configure(scope: str) -> str:
    """Point liblsl at a configuration of ``scope`` before pylsl loads it, unless ``LSLAPICFG`` names the user's
    own: returns the file liblsl reads."""
    text = config_text(scope)
    if os.environ.get("LSLAPICFG"):
        return os.environ["LSLAPICFG"]
    path = os.path.join(tempfile.mkdtemp(prefix="birl-jax-lsl-"), "lsl_api.cfg")
    with open(path, "w", encoding="utf-8") as f:
        f.write(text)
    os.environ["LSLAPICFG"] = path
    return path


def _pylsl():
    try:
        import pylsl
    except ImportError:
        raise FeedError('--signals lsl:...: needs pylsl, the optional extra: pip install -e ".[lsl]"') from None
    return pylsl


class LslFeed:
    """The stream ``name`` resolved (within ``timeout`` seconds) and opened, and the marker stream published.

    ``dim``: the channel count the session expects (a resumed log's), None to take the stream's;
    ``pause_after``: the seconds without a sample after which the session says it is paused.
    """

    def __init__(self, name: str, dim: int | None = None, scope: str = "machine", timeout: float = 10.0,
                 pause_after: float = PAUSE_AFTER_S):
        self.config_file = configure(scope)
        pylsl = _pylsl()
        self.name, self.scope, self.pause_after = name, scope, pause_after
        found = pylsl.resolve_byprop("name", name, 1, timeout)
        if not found:
            where = "on this machine (--lsl-scope machine)" if scope == "machine" else f"in scope {scope}"
            raise FeedError(f"--signals lsl:{name}: no LSL stream named {name!r} found {where} within {timeout:g} s")
        info = found[0]
        self.dim = info.channel_count()
        if dim is not None and self.dim != dim:
            raise FeedError(f"--signals lsl:{name}: the stream has {self.dim} channels; the session takes {dim}")
        self._inlet = pylsl.StreamInlet(info, max_buflen=60, recover=True)
        self._inlet.open_stream(timeout)
        markers = pylsl.StreamInfo(MARKER_STREAM, "Markers", 1, pylsl.IRREGULAR_RATE, "string",
                                   f"birl-jax-moves-{os.getpid()}")
        self._markers = pylsl.StreamOutlet(markers)
        self._first = True

    def run(self, session: SignalsTeachSession, announce: Callable[[str], None] = print,
            on_step: Callable[[dict], None] | None = None) -> None:
        """Feed ``session`` until it ends: a marker per move, then the stream's next sample as its signal
        (``on_step(state)`` after each one learned: the terminal draws it)."""
        while not session.is_done:
            state = session.state()
            if state["done"]:
                break
            self._inlet.flush()
            self._publish(state)
            sample = self._next_sample(session, announce)
            if sample is None:
                break
            try:
                state = session.signal(list(sample), state["step"])
            except SignalError as err:  # a sample the session refuses (a NaN channel): the next one is taken
                announce(f"birl-jax teach: lsl:{self.name}: sample for step {state['step']} refused: {err}")
            except StaleAnswer:
                if session.is_done:
                    break
            else:
                if on_step is not None:
                    on_step(state)

    def _publish(self, state: dict) -> None:
        if self._first:  # the acquisition system's marker inlet may still be connecting
            self._markers.wait_for_consumers(2.0)
            self._first = False
        marker = {"step": state["step"], "state": state["state"], "action": state["action"],
                  "next_state": state["next_state"]}
        self._markers.push_sample([json.dumps(marker)])

    def _next_sample(self, session: SignalsTeachSession, announce) -> list[float] | None:
        """The stream's next sample, waiting (paused after ``pause_after`` s) until one comes or the session ends."""
        waited = 0.0
        while not session.is_done:
            sample, _ = self._inlet.pull_sample(timeout=POLL_S)
            if sample is not None:
                if session.paused:
                    session.paused = None
                    announce(f"birl-jax teach: lsl:{self.name}: the stream is back; going on")
                return sample
            waited += POLL_S
            if waited >= self.pause_after and not session.paused:
                session.paused = (f"no sample from the LSL stream {self.name!r} for {waited:.0f} s; the session "
                                  "waits for it (nothing is lost)")
                announce(f"birl-jax teach: paused: {session.paused}")
        return None
