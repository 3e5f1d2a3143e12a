"""Zenoh sessions for the project: one place that turns options into a zenoh.Config.

Defaults follow DESIGN.md: peer mode on loopback, multicast scouting off (tests and CI use
explicit ``tcp/127.0.0.1:<port>`` endpoints), a peer with no ``--zenoh-listen`` listens on an
ephemeral loopback port so that gossip can mesh the peers; client of routers when
``--zenoh-connect`` names them with ``mode="client"``; TLS with mutual authentication when
given certificate files.

Threads: Zenoh runs its own thread pools (two threads each for rx, tx, accept, net and app by
default); on a small machine running many agents their wake-ups and work stealing cost more
than the work. ``open_session`` therefore runs all of Zenoh's work on one thread
(``COMPACT_RUNTIME``: less CPU and faster lockstep rounds with many agents on few cores; the
commit that chose it has the numbers). A ``ZENOH_RUNTIME`` in the environment wins;
``platoon-router``, which carries many links, keeps Zenoh's pools.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from platoon.errors import ConfigError

LOOPBACK_ANY = "tcp/127.0.0.1:0"
# Zenoh's runtime configuration (RON): one worker thread, every other pool handed over to it.
COMPACT_RUNTIME = (
    "(app: (worker_threads: 1), acc: (handover: app), rx: (handover: app),"
    " tx: (handover: app), net: (handover: app))"
)


@dataclass(frozen=True)
class TlsFiles:
    ca: Path
    cert: Path
    key: Path


@dataclass(frozen=True)
class ZenohOptions:
    mode: str = "peer"
    connect: list[str] = field(default_factory=list)
    listen: list[str] = field(default_factory=list)
    config_file: Path | None = None
    tls: TlsFiles | None = None
    multicast: bool = False


def add_zenoh_arguments(parser: argparse.ArgumentParser) -> None:
    g = parser.add_argument_group("Zenoh (V2V transport)")
    g.add_argument(
        "--zenoh-connect",
        action="append",
        default=[],
        metavar="E",
        help="endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)",
    )
    g.add_argument(
        "--zenoh-listen",
        action="append",
        default=[],
        metavar="E",
        help="endpoint to listen on (repeatable)",
    )
    g.add_argument(
        "--zenoh-config",
        type=Path,
        metavar="FILE",
        help="a zenoh JSON5 configuration; the options above override it",
    )
    g.add_argument(
        "--zenoh-mode",
        choices=["peer", "client"],
        default="peer",
        help="peer (default) or client of the routers in --zenoh-connect",
    )


def tls_files(certs: Path, stem: str, endpoints: list[str]) -> TlsFiles | None:
    """This identity's mTLS files from a platoon-keys folder, if any endpoint is ``tls/``."""
    if not any(e.startswith("tls/") for e in endpoints):
        return None
    files = TlsFiles(certs / "ca.pem", certs / f"{stem}.pem", certs / f"{stem}.key")
    for f in (files.ca, files.cert, files.key):
        if not f.is_file():
            raise ConfigError(f"a tls/ endpoint needs {f} (platoon-keys init output)")
    return files


def options_from_args(args: argparse.Namespace, tls: TlsFiles | None = None) -> ZenohOptions:
    return ZenohOptions(
        mode=args.zenoh_mode,
        connect=list(args.zenoh_connect),
        listen=list(args.zenoh_listen),
        config_file=args.zenoh_config,
        tls=tls,
    )


def free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def make_config(opts: ZenohOptions) -> zenoh.Config:
    if opts.config_file is not None:
        try:
            cfg = zenoh.Config.from_file(str(opts.config_file))
        except Exception as exc:  # zenoh raises its own ZError with the parser's message
            raise ConfigError(f"zenoh config {opts.config_file}: {exc}") from None
    else:
        cfg = zenoh.Config()
    try:
        cfg.insert_json5("mode", json.dumps(opts.mode))
        if opts.config_file is None or not opts.multicast:
            cfg.insert_json5("scouting/multicast/enabled", json.dumps(opts.multicast))
        if opts.connect:
            cfg.insert_json5("connect/endpoints", json.dumps(opts.connect))
        if opts.listen:
            cfg.insert_json5("listen/endpoints", json.dumps(opts.listen))
        elif opts.config_file is None and opts.mode == "peer":
            # A peer listens on an ephemeral loopback port, so that peers which learn of it by
            # gossip can connect to it directly (multicast scouting is off).
            cfg.insert_json5("listen/endpoints", json.dumps([LOOPBACK_ANY]))
        if opts.tls is not None:
            cfg.insert_json5(
                "transport/link/tls",
                json.dumps(
                    {
                        "root_ca_certificate": str(opts.tls.ca),
                        "listen_certificate": str(opts.tls.cert),
                        "listen_private_key": str(opts.tls.key),
                        "connect_certificate": str(opts.tls.cert),
                        "connect_private_key": str(opts.tls.key),
                        "enable_mtls": True,
                        "verify_name_on_connect": False,
                    }
                ),
            )
    except Exception as exc:
        raise ConfigError(f"zenoh options: {exc}") from None
    return cfg


def open_session(opts: ZenohOptions) -> zenoh.Session:
    """Open a session; a bad endpoint or config is a ConfigError (one line for the user)."""
    cfg = make_config(opts)
    # Read once, when this process's first session starts Zenoh's runtime; processes started
    # from this one (the simulator's agents) inherit it.
    os.environ.setdefault("ZENOH_RUNTIME", COMPACT_RUNTIME)
    try:
        session = zenoh.open(cfg)
    except Exception as exc:
        raise ConfigError(f"cannot open a zenoh session: {exc}") from None
    _opened.append(session)
    return session


_opened: list[zenoh.Session] = []  # this process's sessions, in the order opened


def process_session() -> zenoh.Session | None:
    """The first session this process opened that is still open, or None: a transport over
    Zenoh that is given no endpoints of its own (the simulator's CAN bus in an agent) rides on
    it instead of starting a second runtime and a second set of connections."""
    _opened[:] = [s for s in _opened if not s.is_closed()]
    return _opened[0] if _opened else None
