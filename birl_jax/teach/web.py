"""The web interface of ``birl-jax teach``: one page and a small JSON API, served by Starlette on uvicorn.

Every request needs the session's token, as ``?token=`` or an ``X-Token`` header (403
without it). The API (a contract: scripts drive it too):

- ``GET /api/state`` -> the engine's ``TeachSession.state()`` (waits while the learner compiles);
- ``GET /api/status`` -> ``{"ready": bool, "step": int | null, "done": bool}`` (never waits);
- ``POST /api/answer`` ``{"utterance": "ok", "step": N}`` -> the new state; 400 (an utterance not
  in the vocabulary, a body that is not that object, nothing recorded), 409 (``step`` no longer
  current, or the session over), 413 (a body over 4096 bytes); a client gone mid-body: nothing recorded;
- ``POST /api/done`` -> ``{"log": path, "summary": {...}}``; the server stops ``STOP_DELAY_S`` later.

A session of the signals learner (``teach.signals``) has ``POST /api/signal`` instead of ``/api/answer``:
``{"signal": [d numbers], "step": N}`` -> the new state; 400 (not ``d`` finite numbers, a body that is not
that object), 409 (``step`` no longer current, the session over, or its signals come from an LSL stream),
413 (a body over ``signal_body_bytes(d)``); nothing is recorded on an error.

One session per server; every tab sees it. The engine's lock orders the answers; the
blocking calls run in Starlette's thread pool, so the server stays responsive.
"""

from __future__ import annotations

import contextlib
import hmac
import json
import secrets
import signal
import socket
import threading
from importlib import resources

from starlette.applications import Starlette
from starlette.concurrency import run_in_threadpool
from starlette.requests import ClientDisconnect, Request
from starlette.responses import HTMLResponse, JSONResponse, Response
from starlette.routing import Route

from birl_jax.teach.engine import PROFILE_NAMES, AnswerError, LoggedSession, StaleAnswer, TeachSession
from birl_jax.teach.signals import SignalError, SignalsTeachSession

__all__ = ["is_loopback", "make_app", "new_token", "serve", "signal_body_bytes"]

STOP_DELAY_S = 1.5  # the server stops this long after ``POST /api/done``
MAX_BODY_BYTES = 4096  # an answer is a few dozen bytes
SHOWN_CHARS = 80  # a value the client sent is echoed in an error message at most this long


def new_token() -> str:
    return secrets.token_urlsafe(24)


def _page(name: str) -> str:
    """The page ``name`` of ``birl_jax.teach``, with the style and script both pages share in place."""
    files = resources.files("birl_jax.teach")
    shared = {marker: files.joinpath(part).read_text(encoding="utf-8")
              for marker, part in (("/*__COMMON_CSS__*/", "common.css"), ("__COMMON_JS__", "common.js"))}
    page = files.joinpath(name).read_text(encoding="utf-8")
    for marker, text in shared.items():
        page = page.replace(marker, text)
    return page


def signal_body_bytes(dim: int) -> int:
    """The largest body ``POST /api/signal`` reads for ``dim``-number signals (a number's JSON is at most 24
    characters, and its separator)."""
    return MAX_BODY_BYTES + 26 * dim


def _forbidden() -> Response:
    return JSONResponse({"error": "a valid token is required (?token= or the X-Token header)"}, status_code=403)


def _guarded(token: str):
    """A decorator: the handler answers only a request that carries the token (403 otherwise), on every route."""

    def guard(handler):
        async def guarded(request: Request, *rest) -> Response:
            given = request.query_params.get("token") or request.headers.get("x-token") or ""
            if not hmac.compare_digest(given.encode(), token.encode()):
                return _forbidden()
            return await handler(request, *rest)

        return guarded

    return guard


def _error(message: str, status: int, **extra) -> Response:
    return JSONResponse({"error": message, **extra}, status_code=status)


def _shown(value) -> str:
    """A value the client sent, as an error message shows it: its repr, cut to ``SHOWN_CHARS``."""
    text = repr(value)
    return text if len(text) <= SHOWN_CHARS else f"{text[:SHOWN_CHARS]}... ({len(text)} characters)"


async def _body(request: Request, limit: int = MAX_BODY_BYTES) -> bytes | None:
    """The request's body, or None once it passes ``limit`` bytes (read no further)."""
    declared = request.headers.get("content-length", "")
    if declared.isdigit() and int(declared) > limit:
        return None
    body = b""
    async for chunk in request.stream():
        body += chunk
        if len(body) > limit:
            return None
    return body


async def _answer(session: TeachSession, request: Request) -> Response:
    """``POST /api/answer``: ``{"utterance": "...", "step": N}`` recorded, then learned from. A body over
    ``MAX_BODY_BYTES`` is 413; one that is not that object (bad JSON, nesting or numbers past Python's limits,
    a ``step`` that is not an integer, an ``utterance`` that is not a string) is 400, its values cut short."""
    usage = '{"utterance": "...", "step": N} ("" is silence)'
    try:
        raw = await _body(request)
    except ClientDisconnect:  # the client went away mid-body: nothing recorded, nobody to answer
        return Response(status_code=400)
    if raw is None:
        return _error(f"the body is larger than {MAX_BODY_BYTES} bytes; an answer is {usage}", 413)
    try:
        body = json.loads(raw)
    except (ValueError, UnicodeDecodeError, RecursionError):  # bad JSON, too deep, or a number too long
        return _error(f"the body must be JSON: {usage}", 400)
    if not isinstance(body, dict) or "utterance" not in body:
        return _error(f"the body must be {usage}", 400)
    step, utterance = body.get("step"), body["utterance"]
    if step is not None and (isinstance(step, bool) or not isinstance(step, int)):
        return _error(f"step must be an integer, got {_shown(step)}", 400)
    if not isinstance(utterance, str) or len(utterance) > SHOWN_CHARS:
        return _error(f"{_shown(utterance)} is not an utterance of this session", 400,
                      allowed=list(session.vocabulary.utterances))
    try:
        return JSONResponse(await run_in_threadpool(session.answer, body["utterance"], body.get("step")))
    except AnswerError as err:
        return JSONResponse({"error": str(err), "allowed": list(session.vocabulary.utterances)}, status_code=400)
    except StaleAnswer as err:
        return _error(str(err), 409, step=session.step)


async def _signal(session: SignalsTeachSession, request: Request) -> Response:
    """``POST /api/signal``: ``{"signal": [d numbers], "step": N}`` recorded, then learned from (see the module
    docstring for the errors)."""
    usage = f'{{"signal": [{session.dim} numbers], "step": N}}'
    if session.source.kind != "live":
        return _error(f"this session's signals come from the LSL stream {session.source.stream!r}; "
                      "POST /api/signal is for --signals live:d=N sessions", 409, step=session.step)
    limit = signal_body_bytes(session.dim)
    try:
        raw = await _body(request, limit)
    except ClientDisconnect:
        return Response(status_code=400)
    if raw is None:
        return _error(f"the body is larger than {limit} bytes; a signal is {usage}", 413)
    try:
        body = json.loads(raw)
    except (ValueError, UnicodeDecodeError, RecursionError):
        return _error(f"the body must be JSON: {usage}", 400)
    if not isinstance(body, dict) or "signal" not in body:
        return _error(f"the body must be {usage}", 400)
    try:
        return JSONResponse(await run_in_threadpool(session.signal, body["signal"], body.get("step")))
    except SignalError as err:
        return _error(str(err), 400)
    except StaleAnswer as err:
        return _error(str(err), 409, step=session.step)


def make_app(session: LoggedSession, token: str, on_done=None) -> Starlette:
    """The ASGI app of one session (a ``TeachSession``'s answers or a ``SignalsTeachSession``'s signals).
    ``on_done(result)`` is called after ``POST /api/done`` answers."""
    page = _page(session.page).replace("__PROFILE_NAMES__", json.dumps(list(PROFILE_NAMES)))
    guarded = _guarded(token)

    async def index(request: Request) -> Response:
        return HTMLResponse(page, headers={"Cache-Control": "no-store"})

    async def status(request: Request) -> Response:
        ready = session.ready
        return JSONResponse({"ready": ready, "step": session.step if ready else None, "done": session.is_done,
                             "error": session.error, "paused": session.paused})

    async def state(request: Request) -> Response:
        try:
            return JSONResponse(await run_in_threadpool(session.state))
        except RuntimeError as err:
            return JSONResponse({"error": str(err)}, status_code=500)

    async def done(request: Request) -> Response:
        result = await run_in_threadpool(session.done)
        if on_done is not None:
            on_done(result)
        return JSONResponse(result)

    async def on_404(request: Request, exc) -> Response:
        return JSONResponse({"error": f"no such page: {request.url.path}"}, status_code=404)

    async def on_405(request: Request, exc) -> Response:
        return JSONResponse({"error": f"{request.method} is not allowed on {request.url.path}"}, status_code=405)

    post, handler = ("/api/signal", _signal) if isinstance(session, SignalsTeachSession) else ("/api/answer", _answer)
    routes = [Route("/", guarded(index)), Route("/api/status", guarded(status)), Route("/api/state", guarded(state)),
              Route(post, guarded(lambda request: handler(session, request)), methods=["POST"]),
              Route("/api/done", guarded(done), methods=["POST"])]
    return Starlette(routes=routes, exception_handlers={404: guarded(on_404), 405: guarded(on_405)})


def is_loopback(host: str) -> bool:
    """Whether ``host`` is this machine only (``localhost``, ``127.x``, ``::1``)."""
    import ipaddress

    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def serve(session: LoggedSession, host: str = "127.0.0.1", port: int = 8765, token: str | None = None,
          announce=print, then=None) -> dict | None:
    """Serve the session until ``POST /api/done`` (or Ctrl-C); returns the done result (None if interrupted).

    The learner compiles in a background thread while the page is already served, which then runs ``then()``
    if given (an LSL stream's reader). ``port=0`` picks a free port; the URL printed (``announce``) carries the
    token.
    """
    import uvicorn

    token = token or new_token()
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind((host, port))
    except OSError as err:
        sock.close()
        raise OSError(f"--port {port}: cannot listen on {host}:{port}: {err.strerror}") from None
    sock.listen(64)
    actual = sock.getsockname()[1]
    shown_host = f"[{host}]" if family == socket.AF_INET6 else host
    result: dict = {}
    server: uvicorn.Server | None = None

    def on_done(done_result):
        result.update(done_result)
        if server is not None:  # a moment for the other tabs to see the session end, then stop
            threading.Timer(STOP_DELAY_S, lambda: setattr(server, "should_exit", True)).start()

    class Server(uvicorn.Server):  # its signals are caught by ``_stopping_on_signals``, not by uvicorn
        @contextlib.contextmanager
        def capture_signals(self):
            yield

    app = make_app(session, token, on_done)
    server = Server(uvicorn.Config(app, log_level="warning", lifespan="off"))
    with _stopping_on_signals(server):
        if not is_loopback(host):
            announce(f"birl-jax teach: warning: --host {host} listens beyond this machine; the page and its token "
                     "travel in clear (plain HTTP): anyone on the network path can read the token and answer. Use "
                     "it on a network you trust, or keep the default 127.0.0.1 and forward the port over SSH")
        announce(f"birl-jax teach: open http://{shown_host}:{actual}/?token={token}")
        announce(f"birl-jax teach: logging to {session.log_path}; compiling the learner...")
        threading.Thread(target=_prepare_quietly, args=(session, announce, then), daemon=True).start()
        try:
            server.run(sockets=[sock])
        finally:
            sock.close()
    return result or None


@contextlib.contextmanager
def _stopping_on_signals(server):
    """SIGINT and SIGTERM stop ``server`` as uvicorn's own handling does (the second at once), from here on, not
    from when its event loop runs: a Ctrl-C in between (the URL printed, the loop starting) once left the server
    serving, under load (asyncio's own SIGINT handler is set up there). Once it has stopped, each signal caught
    has its usual effect (a SIGINT raises ``KeyboardInterrupt``)."""
    caught: list[int] = []

    def on_signal(signum, frame):
        caught.append(signum)
        server.force_exit = server.should_exit
        server.should_exit = True

    handled = (signal.SIGINT, signal.SIGTERM) if threading.current_thread() is threading.main_thread() else ()
    previous = {signum: signal.signal(signum, on_signal) for signum in handled}
    try:
        yield
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
    for signum in reversed(caught):
        signal.raise_signal(signum)


def _prepare_quietly(session: LoggedSession, announce, then=None) -> None:
    try:
        session.prepare()
    except BaseException as err:  # noqa: BLE001 (the page shows it through /api/state)
        announce(f"birl-jax teach: the learner failed to start: {err}")
        return
    announce(f"birl-jax teach: ready (step {session.step})")
    if then is not None:
        then()
