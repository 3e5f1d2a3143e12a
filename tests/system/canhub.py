"""A car's CAN bus for tests that is not the simulator's: a socketcand server on loopback.

socketcand (linux-can's daemon) serves a SocketCAN bus over TCP, and python-can's ``socketcand``
interface is its client: a real interface that a real process opens by name
(``--can socketcand:can0 --bus-kwargs host=127.0.0.1 port=P``). This server speaks the
daemon's raw mode to any number of clients and hands every frame one client sends to all the
others, as a CAN bus does (a node never receives its own frames). It stands in for the one
thing a test cannot have here: a car's SocketCAN (no ``vcan`` on this machine).

The protocol (socketcand's README, "raw mode"): the server greets with ``< hi >``; the client
sends ``< open CHANNEL >`` and ``< rawmode >``, each answered ``< ok >``; then the client sends
``< send ID DLC B0 B1 ... >`` (hex) and receives ``< frame ID SECONDS.USEC DATA >``.
"""

from __future__ import annotations

import contextlib
import socket
import threading
import time

# A client's answer to its handshake must arrive alone (python-can's client compares the whole
# read with "< ok >"): frames reach it only this long after its raw mode began.
_SETTLE_S = 0.2


class CanHub:
    """The server (``port``); ``close`` ends it and every connection."""

    def __init__(self) -> None:
        self._server = socket.create_server(("127.0.0.1", 0))
        self.port: int = self._server.getsockname()[1]
        self._lock = threading.Lock()
        self._clients: dict[socket.socket, float] = {}  # raw-mode client: since when
        self.frames = 0  # frames handed on
        self._closed = False
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self) -> None:
        while not self._closed:
            try:
                conn, _ = self._server.accept()
            except OSError:
                return
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            threading.Thread(target=self._serve, args=(conn,), daemon=True).start()

    def _serve(self, conn: socket.socket) -> None:
        buf = ""
        try:
            conn.sendall(b"< hi >")
            while True:
                data = conn.recv(4096)
                if not data:
                    return
                buf += data.decode("ascii")
                while (end := buf.find(">")) >= 0:
                    start = buf.find("<")
                    msg, buf = buf[start + 1 : end].split(), buf[end + 1 :]
                    self._command(conn, msg)
        except OSError:
            return
        finally:
            with self._lock:
                self._clients.pop(conn, None)
            conn.close()

    def _command(self, conn: socket.socket, msg: list[str]) -> None:
        if msg[:1] == ["open"]:
            conn.sendall(b"< ok >")
        elif msg == ["rawmode"]:
            conn.sendall(b"< ok >")
            with self._lock:
                self._clients[conn] = time.monotonic()
        elif msg[:1] == ["send"] and len(msg) >= 3:
            can_id, dlc = msg[1], int(msg[2], 16)
            data = "".join(f"{int(b, 16):02X}" for b in msg[3 : 3 + dlc])
            now = time.time()
            line = f"< frame {can_id} {int(now)}.{int(now % 1 * 1e6):06d} {data} >".encode()
            settled = time.monotonic() - _SETTLE_S
            with self._lock:  # (held while sending: one client's lines never interleave)
                self.frames += 1
                for c, t in self._clients.items():
                    if c is not conn and t <= settled:
                        with contextlib.suppress(OSError):
                            c.sendall(line)

    def close(self) -> None:
        self._closed = True
        self._server.close()
        with self._lock:
            clients = list(self._clients)
        for c in clients:
            with contextlib.suppress(OSError):
                c.shutdown(socket.SHUT_RDWR)

    def __enter__(self) -> CanHub:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
