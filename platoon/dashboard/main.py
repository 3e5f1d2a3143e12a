"""``platoon-dashboard``: the live dashboard of the platoon on the Zenoh network, or
``--replay RUN_DIR`` for a finished run's ``run.mcap``.

    platoon-dashboard [--port 8765] [--host 127.0.0.1] [--token T] [--rate-hz 10|20]
                      [--platoon p1] [--certs DIR] [Zenoh options] [--replay RUN_DIR]
                      [--speed X] [--runs DIR]

Bound to 127.0.0.1 by default. Any other ``--host`` opens it to a network and then needs a
token, ``--token`` or one made here and printed at the start (with the page's address).
Behind the secure router it joins with the ``dashboard`` identity of ``--certs`` (its mTLS
pair ``dashboard.pem``/``.key``), which the router's ACL lets read and nothing else.

Bad input (a run folder that is not there, one without ``run.mcap``, a port in use) ends with
exit status 2 and one line on stderr. SIGTERM or Ctrl-C stops it (exit 0).
"""

from __future__ import annotations

import argparse
import asyncio
import ipaddress
import secrets
import socket
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from platoon.cmdline import Parser, finite, guarded
from platoon.errors import ConfigError, InputError
from platoon.v2v.pki import DASHBOARD_CN
from platoon.v2v.zenoh_io import add_zenoh_arguments, options_from_args, tls_files

if TYPE_CHECKING:
    from platoon.dashboard.app import Source

DEFAULT_PORT = 8765
# Each connection's kernel send buffer (accepted sockets inherit the listener's; Linux doubles
# it): a stalled browser then holds at most this, the transport's 64 kB and one frame, instead
# of the megabytes that autotuning would grow for it. A frame is a few kB at 10-20 Hz.
SEND_BUFFER_BYTES = 32 * 1024


def dashboard_parser() -> argparse.ArgumentParser:
    p = Parser(
        prog="platoon-dashboard",
        description="Serve the platoon's live dashboard (read-only), or replay a recorded run.",
    )
    p.add_argument("--port", type=int, default=DEFAULT_PORT, help=f"default {DEFAULT_PORT}")
    p.add_argument(
        "--host",
        default="127.0.0.1",
        help="address to bind (default 127.0.0.1); any other needs the token",
    )
    p.add_argument("--token", help="the access token (default: made and printed if needed)")
    p.add_argument(
        "--rate-hz", type=float, choices=[10.0, 20.0], default=10.0, help="frame rate (10, 20)"
    )
    p.add_argument("--platoon", default="p1", help="platoon name (default p1)")
    p.add_argument(
        "--certs",
        type=Path,
        metavar="DIR",
        help="platoon-keys folder with dashboard.pem/.key, for tls/ endpoints",
    )
    add_zenoh_arguments(p)
    p.add_argument("--replay", type=Path, metavar="RUN_DIR", help="a run folder with run.mcap")
    p.add_argument("--speed", type=finite, default=1.0, help="replay speed (default 1)")
    p.add_argument(
        "--runs",
        type=Path,
        metavar="DIR",
        help="folder of run folders for GET /api/runs (default: the replay's parent)",
    )
    return p


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def bind(host: str, port: int) -> socket.socket:
    """The listening socket, made here so that a port in use is one clear line (InputError)."""
    if not 0 <= port <= 65535:
        raise InputError(f"--port {port}: not a TCP port")
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, SEND_BUFFER_BYTES)
    try:
        sock.bind((host.strip("[]"), port))
    except OSError as exc:
        sock.close()
        raise InputError(f"cannot listen on {host}:{port} ({exc.strerror or exc})") from None
    sock.listen(128)
    sock.setblocking(False)
    return sock


def run_dashboard(args: argparse.Namespace) -> int:
    token = args.token
    if token is None and not is_loopback(args.host):
        token = secrets.token_urlsafe(24)
    if args.speed <= 0.0:
        raise ConfigError(f"--speed must be > 0 (got {args.speed})")
    source: Source
    if args.replay is not None:
        run_dir: Path = args.replay
        if not run_dir.is_dir():
            raise InputError(f"--replay {run_dir}: no such folder")
        if not (run_dir / "run.mcap").is_file():
            raise InputError(f"--replay {run_dir}: no run.mcap in it (not a platoon-sim --out?)")
        sock = bind(args.host, args.port)
        from platoon.dashboard.replay import ReplaySource

        try:
            source = ReplaySource(run_dir, args.speed)
        except BaseException:
            sock.close()
            raise
        runs_dir = args.runs if args.runs is not None else run_dir.resolve().parent
        kind = "replay"
    else:
        sock = bind(args.host, args.port)
        from platoon.dashboard.live import LiveSource
        from platoon.v2v.zenoh_io import open_session

        endpoints = [*args.zenoh_connect, *args.zenoh_listen]
        tls = None if args.certs is None else tls_files(args.certs, DASHBOARD_CN, endpoints)
        if tls is None and any(e.startswith("tls/") for e in endpoints):
            sock.close()
            raise ConfigError("a tls/ endpoint needs --certs (with dashboard.pem/.key)")
        try:
            session = open_session(options_from_args(args, tls))
        except BaseException:
            sock.close()
            raise
        source = LiveSource(session, args.platoon)
        runs_dir = args.runs
        kind = "live"

    import uvicorn

    from platoon.dashboard.app import create_app

    app = create_app(source, token=token, rate_hz=args.rate_hz, runs_dir=runs_dir, kind=kind)
    port = sock.getsockname()[1]
    shown = f"[{args.host.strip('[]')}]" if ":" in args.host else args.host
    url = f"http://{shown}:{port}/" + ("" if token is None else f"?token={token}")
    sys.stderr.write(f"platoon-dashboard: {kind} on {url}\n")
    if token is not None and args.token is None:
        sys.stderr.write(f"platoon-dashboard: token {token}\n")
    sys.stderr.flush()
    config = uvicorn.Config(app, log_level="warning", lifespan="on", ws="websockets-sansio")
    server = uvicorn.Server(config)
    try:
        asyncio.run(server.serve(sockets=[sock]))
    finally:
        sock.close()
        if kind == "live":
            try:
                session.close()  # type: ignore[no-untyped-call]
            except Exception as exc:  # the page is gone already; say it, do not trace
                sys.stderr.write(f"platoon-dashboard: the Zenoh session did not close ({exc})\n")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    args = dashboard_parser().parse_args(argv)
    return guarded(lambda: run_dashboard(args))


if __name__ == "__main__":
    raise SystemExit(main())
