"""The dashboard's web app (FastAPI): the page, the frames over a WebSocket, a small read-only
API.

One asyncio task builds a frame at a fixed rate (absolute deadlines on the event loop's clock)
from the source's snapshot, encodes it once, and offers it to every client's own queue of one
(:class:`LatestQueue`: a newer frame replaces one not yet sent). Each client has its own sender
task, so a slow or stalled browser only ever misses frames: it never delays another client or
the frame task, and what is held for it is one frame.

Endpoints (nothing among them can command a vehicle: the dashboard publishes nothing):

- ``GET /`` the page, ``/static/...`` its files (uPlot vendored, no CDN);
- ``GET /api/state``: the newest frame, vehicle by vehicle (``frame.state_view``);
- ``WS /ws``: the frames as JSON text;
- ``GET /api/runs``: the run folders of ``runs_dir`` (summary and figures), and
  ``GET /api/runs/<name>/<figure>.png``;
- replay only: ``GET /api/replay`` (the playback's state), ``POST /api/replay/play``,
  ``/pause``, ``/speed?x=``, ``/seek?t_s=`` (the playback, not a vehicle).

Access: with a token (a non-loopback ``--host``), every HTTP request needs it (``Authorization:
Bearer <token>``, ``?token=``, or the cookie that a request with a good ``?token=`` sets, so
that the page's own files and WebSocket carry it), else 401; a WebSocket without it is refused
before it is accepted (HTTP 403).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import secrets
import sys
import time
from collections.abc import AsyncIterator, Awaitable, Callable
from pathlib import Path
from typing import Any, Protocol

from fastapi import FastAPI, HTTPException, Request, Response, WebSocket
from fastapi.responses import FileResponse, JSONResponse
from fastapi.staticfiles import StaticFiles
from starlette.websockets import WebSocketDisconnect

from platoon.dashboard.frame import FRAME_ENCODER, Snapshot, build_frame, state_view
from platoon.dashboard.replay import ReplayClock

STATIC = Path(__file__).resolve().parent / "static"
COOKIE = "platoon_dashboard_token"
RATES_HZ = (10.0, 20.0)


class Source(Protocol):
    def snapshot(self) -> Snapshot: ...

    def close(self) -> None: ...


class LatestQueue:
    """A queue of one: ``offer`` replaces a frame not yet taken (latest wins)."""

    def __init__(self) -> None:
        self._queue: asyncio.Queue[str] = asyncio.Queue(maxsize=1)
        self.dropped = 0

    def offer(self, item: str) -> None:
        if self._queue.full():
            self._queue.get_nowait()
            self.dropped += 1
        self._queue.put_nowait(item)

    async def get(self) -> str:
        return await self._queue.get()


class Hub:
    """The frame task and the clients it feeds."""

    def __init__(self, source: Source, rate_hz: float, kind: str) -> None:
        self.source = source
        self.period_s = 1.0 / rate_hz
        self.kind = kind
        self.clients: set[LatestQueue] = set()
        self.frame: dict[str, Any] | None = None
        self.seq = 0
        self.late = 0  # frames started after their deadline had passed by a whole period
        self.errors = 0

    def build(self) -> str:
        self.seq += 1
        snap = self.source.snapshot()
        self.frame = build_frame(snap, self.seq, time.time_ns(), self.kind)
        return FRAME_ENCODER.encode(self.frame).decode()

    async def run(self) -> None:
        loop = asyncio.get_running_loop()
        deadline = loop.time()
        while True:
            try:
                text = self.build()
            except Exception as exc:  # a frame that cannot be built must not end the task
                self.errors += 1
                if self.errors == 1:
                    sys.stderr.write(f"platoon-dashboard: a frame could not be built: {exc!r}\n")
            else:
                for client in list(self.clients):
                    client.offer(text)
            deadline += self.period_s
            delay = deadline - loop.time()
            if delay < -self.period_s:  # far behind (a suspended process): skip, do not burst
                self.late += 1
                deadline = loop.time()
                delay = 0.0
            await asyncio.sleep(max(0.0, delay))


def _token_of(request_headers: Any, query: Any, cookies: dict[str, str]) -> str | None:
    auth = request_headers.get("authorization", "")
    if auth.lower().startswith("bearer "):
        return str(auth[7:].strip())
    if "token" in query:
        return str(query["token"])
    return cookies.get(COOKIE)


def _good(given: str | None, token: str) -> bool:
    return given is not None and secrets.compare_digest(given.encode(), token.encode())


def create_app(
    source: Source,
    *,
    token: str | None = None,
    rate_hz: float = 10.0,
    runs_dir: Path | None = None,
    kind: str = "live",
) -> FastAPI:
    """The app for ``source`` (``live.LiveSource`` or ``replay.ReplaySource``; ``kind`` says
    which). ``token``: required on every request when given."""
    hub = Hub(source, rate_hz, kind)

    @contextlib.asynccontextmanager
    async def lifespan(_app: FastAPI) -> AsyncIterator[None]:
        task = asyncio.create_task(hub.run())
        try:
            yield
        finally:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task
            source.close()

    app = FastAPI(title="platoon dashboard", lifespan=lifespan, docs_url=None, redoc_url=None,
                  openapi_url=None)  # fmt: skip
    app.state.hub = hub
    if token is not None:
        _require_token(app, token)
    _page_routes(app, hub, source, kind)
    _frames_socket(app, hub, token)
    _runs_routes(app, runs_dir)
    replay = getattr(source, "clock", None)
    if replay is not None:
        _replay_routes(app, replay)
    app.mount("/static", StaticFiles(directory=STATIC), name="static")
    return app


def _require_token(app: FastAPI, secret: str) -> None:
    """Every HTTP request carries the token (header, query or cookie) or gets a 401; a page
    opened with ``?token=`` gets it as a cookie for the requests that follow."""

    @app.middleware("http")
    async def require_token(
        request: Request, call_next: Callable[[Request], Awaitable[Response]]
    ) -> Response:
        given = _token_of(request.headers, request.query_params, dict(request.cookies))
        if not _good(given, secret):
            return JSONResponse({"detail": "a token is required"}, status_code=401,
                                headers={"WWW-Authenticate": "Bearer"})  # fmt: skip
        response = await call_next(request)
        if request.query_params.get("token") == secret:
            response.set_cookie(COOKIE, secret, httponly=True, samesite="strict")
        return response


def _page_routes(app: FastAPI, hub: Hub, source: Source, kind: str) -> None:
    """The page, and the newest frame by HTTP (``/api/state``) for a client without a socket."""

    @app.get("/")
    async def index() -> FileResponse:
        return FileResponse(STATIC / "index.html", headers={"Cache-Control": "no-store"})

    @app.get("/api/state")
    async def api_state() -> dict[str, Any]:
        frame = hub.frame or build_frame(source.snapshot(), 0, time.time_ns(), kind)
        return state_view(frame)


def _frames_socket(app: FastAPI, hub: Hub, token: str | None) -> None:
    """``/ws``: the hub's frames as they come, newest only (``LatestQueue``: a slow client
    skips frames, it never holds the hub back). With a token, a socket without it is closed
    before the handshake completes."""

    @app.websocket("/ws")
    async def ws(websocket: WebSocket) -> None:
        if token is not None:
            given = _token_of(websocket.headers, websocket.query_params, websocket.cookies)
            if not _good(given, token):
                await websocket.close(code=1008)  # before accept: the handshake gets a 403
                return
        await websocket.accept()
        queue = LatestQueue()
        if hub.frame is not None:
            queue.offer(FRAME_ENCODER.encode(hub.frame).decode())
        hub.clients.add(queue)

        async def send() -> None:
            while True:
                await websocket.send_text(await queue.get())

        async def receive() -> None:
            while True:
                msg = await websocket.receive()
                if msg["type"] == "websocket.disconnect":
                    return

        tasks = [asyncio.create_task(send()), asyncio.create_task(receive())]
        try:
            await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
        except WebSocketDisconnect:
            pass
        finally:
            hub.clients.discard(queue)
            for t in tasks:
                t.cancel()
            for t in tasks:
                with contextlib.suppress(asyncio.CancelledError, Exception):
                    await t


def _runs_routes(app: FastAPI, runs_dir: Path | None) -> None:
    """The finished runs of ``--runs-dir`` and their figures (only files inside it)."""

    @app.get("/api/runs")
    async def api_runs() -> dict[str, Any]:
        shown = None if runs_dir is None else str(runs_dir)
        return {"runs_dir": shown, "runs": list_runs(runs_dir)}

    @app.get("/api/runs/{name}/{figure}")
    async def run_figure(name: str, figure: str) -> FileResponse:
        if runs_dir is None or not figure.endswith(".png"):
            raise HTTPException(404)
        path = _inside(runs_dir, name, figure)
        if path is None:
            raise HTTPException(404)
        return FileResponse(path, media_type="image/png")


def _replay_routes(app: FastAPI, replay: ReplayClock) -> None:
    """A replay's clock: its status, and play, pause, speed and seek (400 for anything else)."""

    @app.get("/api/replay")
    async def replay_status() -> dict[str, Any]:
        return dict(replay.status())

    @app.post("/api/replay/{action}")
    async def replay_control(action: str, x: float | None = None,
                             t_s: float | None = None) -> dict[str, Any]:  # fmt: skip
        try:
            if action == "play":
                replay.play()
            elif action == "pause":
                replay.pause()
            elif action == "speed" and x is not None:
                replay.set_speed(x)
            elif action == "seek" and t_s is not None:
                replay.seek(t_s)
            else:
                raise HTTPException(400, f"unknown replay action {action!r}")
        except ValueError as exc:
            raise HTTPException(400, str(exc)) from None
        return dict(replay.status())


def _inside(root: Path, *parts: str) -> Path | None:
    """root/parts..., if it is a file inside root (no way out by .. or a link)."""
    path = root.joinpath(*parts).resolve()
    base = root.resolve()
    if base not in path.parents or not path.is_file():
        return None
    return path


def list_runs(runs_dir: Path | None) -> list[dict[str, Any]]:
    """Every folder of ``runs_dir`` with a summary.json: its name, summary, figures' URLs, and
    whether it has a recording."""
    if runs_dir is None or not runs_dir.is_dir():
        return []
    runs = []
    for d in sorted(p for p in runs_dir.iterdir() if p.is_dir()):
        try:
            summary = json.loads((d / "summary.json").read_text())
        except (OSError, ValueError):
            continue
        figures = [f"/api/runs/{d.name}/{f.name}" for f in sorted(d.glob("*.png"))]
        runs.append({"name": d.name, "summary": summary, "figures": figures,
                     "recording": (d / "run.mcap").is_file()})  # fmt: skip
    return runs
