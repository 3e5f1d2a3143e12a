"""V2V over Zenoh on loopback: one-way latency of BSMs between separate processes (prints JSON).

Eight publisher processes send BSMs at 100 Hz (absolute deadlines) to one subscriber process,
peer mode, no emulated latency. Latency is measured from the sender's wall clock just before
it builds (and signs) the message to the receiver's wall clock after it has the message
(and has verified it): same host, same clock. Reported with and without signing, plus the
sign and verify cost per message measured in one process.

    python benchmarks/v2v_latency.py [--seconds 10] [--publishers 8] [--hz 100]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np


def publisher(args: argparse.Namespace) -> None:
    from platoon.v2v.link import bsm_key
    from platoon.v2v.neighbours import BsmSender
    from platoon.v2v.pki import load_identity
    from platoon.v2v.security import Signer
    from platoon.v2v.zenoh_io import ZenohOptions, open_session

    ident = load_identity(Path(args.certs), f"veh-{args.id}")
    sender = BsmSender(Signer(ident, signing=args.sign), args.id, "bench", args.id, 4.87, 1.85)
    session = open_session(ZenohOptions(connect=[args.connect]))
    import zenoh

    pub = session.declare_publisher(
        bsm_key("bench", args.id),
        congestion_control=zenoh.CongestionControl.DROP,
        priority=zenoh.Priority.REAL_TIME,
        express=True,
    )
    time.sleep(1.0)  # let the subscription reach us
    period = 1_000_000_000 // args.hz
    next_ns = time.monotonic_ns()
    end = next_ns + int(args.seconds * 1e9)
    while next_ns < end:
        t_us = time.time_ns() // 1000
        pub.put(sender.sign(sender.compose(t_us, 0.0, 10.0, 0.1, 0.1, "cacc", False)))
        next_ns += period
        delay = next_ns - time.monotonic_ns()
        if delay > 0:
            time.sleep(delay / 1e9)
    pub.undeclare()
    session.close()


def run_case(sign: bool, args: argparse.Namespace, certs: Path) -> dict[str, object]:
    from platoon.v2v.messages import ENVELOPE_DECODER
    from platoon.v2v.pki import load_ca
    from platoon.v2v.security import Verifier
    from platoon.v2v.zenoh_io import ZenohOptions, free_tcp_port, open_session

    port = free_tcp_port()
    session = open_session(ZenohOptions(listen=[f"tcp/127.0.0.1:{port}"]))
    verifier = Verifier(load_ca(certs), "bench", check_signatures=sign)
    lat_transport: list[float] = []
    lat_total: list[float] = []
    lock = threading.Lock()

    def on_sample(sample) -> None:  # type: ignore[no-untyped-def]
        raw = sample.payload.to_bytes()
        t_arr = time.time_ns() / 1000
        env = ENVELOPE_DECODER.decode(raw)
        ok = verifier.accept(raw, int(t_arr))
        t_done = time.time_ns() / 1000
        if ok is not None:
            with lock:
                lat_transport.append(t_arr - env.generation_time_us)
                lat_total.append(t_done - env.generation_time_us)

    sub = session.declare_subscriber("platoon/bench/veh/*/bsm", on_sample)
    procs = [
        subprocess.Popen(
            [
                sys.executable,
                __file__,
                "--role",
                "pub",
                "--id",
                str(i),
                "--connect",
                f"tcp/127.0.0.1:{port}",
                "--certs",
                str(certs),
                "--seconds",
                str(args.seconds),
                "--hz",
                str(args.hz),
            ]
            + ([] if sign else ["--no-sign"])
        )
        for i in range(1, args.publishers + 1)
    ]
    for p in procs:
        p.wait(timeout=args.seconds + 60)
    time.sleep(0.2)
    sub.undeclare()
    session.close()
    tr = np.asarray(lat_transport) / 1000.0
    tot = np.asarray(lat_total) / 1000.0
    expected = args.publishers * args.hz * args.seconds
    return {
        "signing": sign,
        "messages": int(tr.size),
        "expected": int(expected),
        "rejected": verifier.rejected_total,
        "transport_ms_p50": float(np.percentile(tr, 50)),
        "transport_ms_p99": float(np.percentile(tr, 99)),
        "end_to_end_ms_p50": float(np.percentile(tot, 50)),
        "end_to_end_ms_p99": float(np.percentile(tot, 99)),
    }


def crypto_cost(n: int = 5000) -> dict[str, float]:
    from platoon.v2v.messages import BSM_VERSION, Bsm
    from platoon.v2v.pki import make_platoon_pki
    from platoon.v2v.security import Signer, Verifier

    pki = make_platoon_pki("bench", [1])
    signer = Signer(pki.vehicles[1], cert_period_us=10**15)
    verifier = Verifier(pki.ca.cert, "bench", [pki.vehicles[1].cert])
    msgs = [
        Bsm(
            BSM_VERSION,
            k % 128,
            1,
            1,
            10**9 + k * 1000,
            0.0,
            0.0,
            10.0,
            0.0,
            0.1,
            0.0,
            False,
            4.87,
            1.85,
            "bench",
            1,
            0.1,
            "cacc",
        )
        for k in range(n)
    ]
    t0 = time.perf_counter()
    raws = [signer.sign(m) for m in msgs]
    t1 = time.perf_counter()
    ok = sum(verifier.accept(r, 10**9 + k * 1000) is not None for k, r in enumerate(raws))
    t2 = time.perf_counter()
    assert ok == n
    return {
        "sign_us": (t1 - t0) / n * 1e6,
        "verify_us": (t2 - t1) / n * 1e6,
        "sign_plus_verify_us": (t2 - t0) / n * 1e6,
        "signed_bsm_bytes": len(raws[-1]),
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--role", default="main")
    ap.add_argument("--id", type=int, default=1)
    ap.add_argument("--connect", default="")
    ap.add_argument("--certs", default="")
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--hz", type=int, default=100)
    ap.add_argument("--publishers", type=int, default=8)
    ap.add_argument("--no-sign", dest="sign", action="store_false")
    args = ap.parse_args()
    if args.role == "pub":
        publisher(args)
        return
    from platoon.v2v.pki import make_platoon_pki, write_pki

    with tempfile.TemporaryDirectory() as d:
        certs = Path(d)
        write_pki(certs, make_platoon_pki("bench", list(range(1, args.publishers + 1))))
        cases = [run_case(False, args, certs), run_case(True, args, certs)]
    print(
        json.dumps(
            {
                "benchmark": "v2v_latency",
                "mode": "peer",
                "transport": "tcp loopback",
                "publishers": args.publishers,
                "hz": args.hz,
                "seconds": args.seconds,
                "cases": cases,
                "crypto": crypto_cost(),
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
