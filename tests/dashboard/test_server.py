"""The server on its own: stalled WebSocket clients cost a normal one nothing and the server's
memory stays flat while they stall; off loopback, nothing is served without the token."""

from __future__ import annotations

import base64
import json
import os
import re
import socket
import subprocess
import time
import urllib.error
import urllib.request
from collections.abc import Iterator
from pathlib import Path

import psutil
import pytest
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

from tests.dashboard.conftest import dashboard_cmd, env, free_port, stop, wait_http

RATE_HZ = 20.0


def count_frames(url: str, seconds: float) -> tuple[int, float]:
    """Frames a reading client gets in ``seconds``, and the longest gap between two."""
    with connect(url, open_timeout=10) as ws:
        ws.recv(timeout=5)
        n, gap, last = 0, 0.0, time.monotonic()
        end = last + seconds
        while time.monotonic() < end:
            ws.recv(timeout=5)
            now = time.monotonic()
            n, gap, last = n + 1, max(gap, now - last), now
    return n, gap


def stalled_client(port: int) -> socket.socket:
    """A WebSocket client that completes the handshake and then never reads (a frozen tab):
    a small receive buffer, so that the server's sends back up soon."""
    s = socket.socket()
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    s.connect(("127.0.0.1", port))
    key = base64.b64encode(os.urandom(16)).decode()
    s.sendall(
        (
            f"GET /ws HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\n"
            f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n"
        ).encode()
    )
    head = b""
    while b"\r\n\r\n" not in head:
        head += s.recv(1)
    assert head.startswith(b"HTTP/1.1 101"), head
    return s


@pytest.fixture(scope="module")
def server(recorded_run: Path) -> Iterator[tuple[subprocess.Popen[bytes], int]]:
    port = free_port()
    proc = subprocess.Popen(
        dashboard_cmd("--replay", str(recorded_run), "--port", str(port),
                      "--rate-hz", str(RATE_HZ), "--speed", "0.5"),
        env=env(), stderr=subprocess.PIPE,
    )  # fmt: skip
    try:
        wait_http(f"http://127.0.0.1:{port}/api/state", 30.0, proc)
        yield proc, port
    finally:
        stop(proc)


@pytest.mark.realtime
def test_five_stalled_clients_do_not_slow_a_normal_one_nor_grow_memory(
    server: tuple[subprocess.Popen[bytes], int],
) -> None:
    proc, port = server
    url = f"ws://127.0.0.1:{port}/ws"
    window_s = 2.0
    alone, _ = count_frames(url, window_s)
    assert alone >= 0.5 * RATE_HZ * window_s  # the frame task runs at its rate
    stalled = [stalled_client(port) for _ in range(5)]
    try:
        rss = psutil.Process(proc.pid)
        # Their sends back up: the kernel's buffer for each (platoon.dashboard.main's
        # SEND_BUFFER_BYTES, doubled) and the transport's 64 kB fill at ~45 kB/s: 2.5 s, and
        # more on a loaded machine.
        time.sleep(4.0)
        before = rss.memory_info().rss
        beside, gap = count_frames(url, window_s)
        time.sleep(2.0)
        grown = rss.memory_info().rss - before
        # Measured against the same client alone, in the same minute. A server that waited on
        # a stalled client would deliver nothing once their buffers are full (a 5 s timeout
        # here); half the rate leaves room for a loaded machine's scheduling, not for that.
        assert beside >= 0.5 * alone, (beside, alone)
        assert gap < 1.0, gap
        # Queues that grew would hold every frame since (one string shared by the five):
        # ~90 kB/s, 350 kB over these 4 s; flat is a few kB.
        assert grown < 160 * 1024, grown
    finally:
        for s in stalled:
            s.close()


@pytest.fixture(scope="module")
def open_server(recorded_run: Path) -> Iterator[tuple[int, str]]:
    """Bound to every address (0.0.0.0) with no --token: it makes one and prints it."""
    port = free_port()
    proc = subprocess.Popen(
        dashboard_cmd("--replay", str(recorded_run), "--host", "0.0.0.0", "--port", str(port)),
        env=env(), stderr=subprocess.PIPE,
    )  # fmt: skip
    try:
        assert proc.stderr is not None
        token = None
        deadline = time.monotonic() + 30
        while token is None and time.monotonic() < deadline:
            line = proc.stderr.readline().decode()
            m = re.search(r"token (\S+)$", line.strip())
            token = m.group(1) if m else None
        assert token, "platoon-dashboard printed no token"
        wait_http_status(f"http://127.0.0.1:{port}/api/state", 401)
        yield port, token
    finally:
        stop(proc)


def wait_http_status(url: str, status: int) -> None:
    for _ in range(100):
        try:
            urllib.request.urlopen(url, timeout=1)
        except urllib.error.HTTPError as exc:
            if exc.code == status:
                return
        except OSError:
            pass
        time.sleep(0.1)
    raise AssertionError(f"{url} never answered {status}")


def status_of(url: str, headers: dict[str, str] | None = None) -> int:
    try:
        with urllib.request.urlopen(urllib.request.Request(url, headers=headers or {}), timeout=5):
            return 200
    except urllib.error.HTTPError as exc:
        return exc.code


def test_off_loopback_without_the_token_401_and_the_websocket_refused(
    open_server: tuple[int, str],
) -> None:
    port, token = open_server
    base = f"http://127.0.0.1:{port}"
    for path in ("/", "/api/state", "/api/runs", "/static/app.js", "/api/replay"):
        assert status_of(base + path) == 401, path
        assert status_of(base + path, {"Authorization": "Bearer wrong"}) == 401, path
    with pytest.raises(InvalidStatus) as refused:
        connect(f"ws://127.0.0.1:{port}/ws", open_timeout=10).close()
    assert refused.value.response.status_code == 403
    # With it: the API, the page (whose files and WebSocket carry the cookie it sets) and the
    # frames.
    assert status_of(base + "/api/state", {"Authorization": f"Bearer {token}"}) == 200
    with urllib.request.urlopen(f"{base}/?token={token}", timeout=5) as r:
        assert "platoon_dashboard_token=" in r.headers["set-cookie"]
    with connect(f"ws://127.0.0.1:{port}/ws?token={token}", open_timeout=10) as ws:
        assert json.loads(ws.recv(timeout=5))["type"] == "frame"
