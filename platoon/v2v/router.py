"""A Zenoh router for hosts without ``zenohd``: mTLS and a per-vehicle access-control list.

With certificates (``platoon-keys init`` output) the router accepts only TLS clients whose
certificate chains to the platoon CA, and its ACL (default deny) lets vehicle k publish only under
``platoon/*/veh/k/**`` (and its agent's side of a simulator's CAN transport,
``platoon/*/sim/veh/k/**``; the simulator, CN ``sim``, writes ``platoon/*/sim/**`` and declares
its liveliness there) and declare only its own liveliness token ``platoon/*/member/k``, while every
platoon member may subscribe to ``platoon/**`` and receive what is published there. The ACL
does not apply to multicast and a denied put is invisible to its publisher (facts.md), so BSMs
stay signed end to end; the ACL is the second wall, not the only one.

The same configuration, as JSON5 for ``zenohd``, is in ``deploy/zenoh/`` (``--print-config``).
``platoon-router`` is ``main``.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from platoon.cmdline import Parser, guarded
from platoon.errors import ConfigError, InputError
from platoon.v2v.pki import SIMULATOR_CN, load_ca, load_vehicle_certs


def vehicle_ids_in(certs: Path) -> list[int]:
    ids = sorted(load_vehicle_certs(certs))
    if not ids:
        raise InputError(f"certificates: no veh-<id>.pem in {certs}")
    return ids


_CONFIG_KEYS = ["platoon/*/sim/config/**"]
_WRITE = ["put", "delete", "liveliness_token", "declare_queryable"]


def _allow(rule_id: str, flows: list[str], messages: list[str], keys: list[str]) -> dict[str, Any]:
    """One rule of zenoh's ACL: allow ``messages`` on ``keys`` in ``flows``."""
    return {"id": rule_id, "permission": "allow", "flows": flows, "messages": messages,
            "key_exprs": keys}  # fmt: skip


def access_control(
    vehicle_ids: list[int], extra_readers: list[str] | None = None
) -> dict[str, Any]:
    """The ACL: default deny; vehicle k writes only its own keys; the platoon reads all.

    An agent asks the world for its run configuration and gets the answer (``join-ask``,
    ``join-hear``), which only the simulator is asked for and answers, signed (``join-answer``,
    ``join-reply``). The simulator (CN "sim") owns the simulated cars' side of the CAN
    transport and its clock; a vehicle writes only its own agent's side of it."""
    readers = [f"veh-{k}" for k in vehicle_ids] + list(extra_readers or [])
    subscribe = ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"]
    rules = [
        _allow("platoon-read", ["ingress", "egress"], subscribe, ["platoon/**"]),
        _allow("platoon-deliver", ["egress"], _WRITE, ["platoon/**"]),
        _allow("join-ask", ["ingress"], ["query"], _CONFIG_KEYS),
        _allow("join-hear", ["egress"], ["reply"], _CONFIG_KEYS),
        _allow("join-answer", ["egress"], ["query"], _CONFIG_KEYS),
        _allow("join-reply", ["ingress"], ["reply"], _CONFIG_KEYS),
        _allow("sim-write", ["ingress"], _WRITE, ["platoon/*/sim/**"]),
    ]
    subjects: list[dict[str, Any]] = [
        {"id": "platoon", "cert_common_names": readers},
        {"id": "sim", "cert_common_names": [SIMULATOR_CN]},
    ]
    policies: list[dict[str, Any]] = [
        {"rules": ["platoon-read", "platoon-deliver", "join-ask", "join-hear"],
         "subjects": ["platoon"]},
        {"rules": ["platoon-read", "platoon-deliver", "join-answer", "join-reply", "sim-write"],
         "subjects": ["sim"]},
    ]  # fmt: skip
    for k in vehicle_ids:
        own = [f"platoon/*/veh/{k}/**", f"platoon/*/sim/veh/{k}/**"]
        rules.append(_allow(f"veh-{k}-write", ["ingress"], ["put", "delete"], own))
        member = [f"platoon/*/member/{k}"]
        rules.append(_allow(f"veh-{k}-member", ["ingress"], ["liveliness_token"], member))
        subjects.append({"id": f"veh-{k}", "cert_common_names": [f"veh-{k}"]})
        policies.append({"rules": [f"veh-{k}-write", f"veh-{k}-member"], "subjects": [f"veh-{k}"]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def router_config(
    certs: Path | None, listen: list[str], cert_dir_in_config: str | None = None
) -> dict[str, Any]:
    """The router's zenoh configuration as a plain dict (JSON5-compatible).

    ``cert_dir_in_config`` writes that folder name into the file instead of ``certs`` (for the
    documented deploy file)."""
    cfg: dict[str, Any] = {
        "mode": "router",
        "listen": {"endpoints": listen},
        "scouting": {"multicast": {"enabled": False}},
    }
    if certs is not None:
        load_ca(certs)  # fail early and clearly if the folder is not a platoon-keys output
        ids = vehicle_ids_in(certs)
        d = cert_dir_in_config or str(certs)
        cfg["transport"] = {
            "link": {
                "protocols": ["tls"],
                "tls": {
                    "root_ca_certificate": f"{d}/ca.pem",
                    "listen_certificate": f"{d}/router.pem",
                    "listen_private_key": f"{d}/router.key",
                    "enable_mtls": True,
                    "verify_name_on_connect": False,
                },
            }
        }
        cfg["access_control"] = access_control(ids, extra_readers=["dashboard"])
    return cfg


def config_json5(cfg: dict[str, Any]) -> str:
    return json.dumps(cfg, indent=2) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    """``platoon-router [--listen E] [--certs DIR | --config FILE] [--print-config]``"""
    p = Parser(
        prog="platoon-router",
        description="Open a Zenoh router (mTLS and per-vehicle ACL with --certs).",
    )
    p.add_argument(
        "--listen",
        action="append",
        default=[],
        metavar="E",
        help="endpoint (repeatable); default tcp/127.0.0.1:7447, tls/... with --certs",
    )
    p.add_argument("--certs", type=Path, metavar="DIR", help="platoon-keys output folder")
    p.add_argument("--config", type=Path, metavar="FILE", help="a zenoh JSON5 config instead")
    p.add_argument(
        "--print-config",
        action="store_true",
        help="print the generated configuration (for zenohd) and exit",
    )
    args = p.parse_args(argv)

    def run() -> int:
        import os
        import signal
        import sys
        import threading

        import zenoh

        from platoon.v2v.zenoh_io import COMPACT_RUNTIME

        # A router carries every link: it keeps Zenoh's own thread pools, also when started
        # from a process of ours that set the one-thread runtime for its agents.
        if os.environ.get("ZENOH_RUNTIME") == COMPACT_RUNTIME:
            del os.environ["ZENOH_RUNTIME"]

        if args.config is not None and args.certs is not None:
            raise ConfigError("--config and --certs exclude each other")
        listen = args.listen or [
            "tls/127.0.0.1:7447" if args.certs is not None else "tcp/127.0.0.1:7447"
        ]
        if args.config is not None:
            try:
                cfg = zenoh.Config.from_file(str(args.config))
            except Exception as exc:
                raise ConfigError(f"zenoh config {args.config}: {exc}") from None
        else:
            text = config_json5(router_config(args.certs, listen))
            if args.print_config:
                sys.stdout.write(text)
                return 0
            cfg = zenoh.Config.from_json5(text)
        stop = threading.Event()
        signal.signal(signal.SIGTERM, lambda *_: stop.set())
        signal.signal(signal.SIGINT, lambda *_: stop.set())
        try:
            session = zenoh.open(cfg)
        except Exception as exc:
            raise ConfigError(f"cannot open the router: {exc}") from None
        try:
            print(f"platoon-router: listening on {', '.join(listen)}", flush=True)
            stop.wait()
        finally:
            session.close()  # type: ignore[no-untyped-call]
        return 0

    return guarded(run)


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
