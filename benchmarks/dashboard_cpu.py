"""The dashboard server's CPU with 8 vehicles at 10 Hz frames and three WebSocket clients, as a
share of one core (psutil's CPU times of the server process over each window). Prints JSON.

An 8-vehicle process-backend run paced to real time feeds one platoon-dashboard (10 Hz).
Windows alternate, interleaved: no client, then three clients reading every frame (Python
WebSocket clients, so that the browsers' own CPU is not on this small machine's two cores),
``--rounds`` times; the median and spread of each, and their ratio, are reported.

    python benchmarks/dashboard_cpu.py [--window 5] [--rounds 3]
"""

from __future__ import annotations

import argparse
import json
import statistics
import threading
import time

import psutil
from dashboard_common import free_port, start_dashboard, start_run, stop, wait_vehicles


class Reader(threading.Thread):
    def __init__(self, port: int) -> None:
        super().__init__(daemon=True)
        self.port = port
        self.frames = 0
        self.running = True

    def run(self) -> None:
        from websockets.sync.client import connect

        with connect(f"ws://127.0.0.1:{self.port}/ws") as ws:
            while self.running:
                json.loads(ws.recv(timeout=10))
                self.frames += 1


def cpu_share(proc: psutil.Process, seconds: float) -> float:
    t0 = proc.cpu_times()
    w0 = time.monotonic()
    time.sleep(seconds)
    t1 = proc.cpu_times()
    used = (t1.user - t0.user) + (t1.system - t0.system)
    return used / (time.monotonic() - w0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--window", type=float, default=5.0)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--vehicles", type=int, default=8)
    args = ap.parse_args()
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    total = 2 * args.window * args.rounds + 60.0
    run = start_run(args.vehicles, total, 1.0, endpoint)
    port = free_port()
    time.sleep(1.0)
    dash = start_dashboard(endpoint, port, 10.0)
    idle: list[float] = []
    busy: list[float] = []
    frames = []
    try:
        wait_vehicles(port, args.vehicles, 120.0)
        proc = psutil.Process(dash.pid)
        time.sleep(2.0)
        for _ in range(args.rounds):
            idle.append(cpu_share(proc, args.window))
            readers = [Reader(port) for _ in range(3)]
            for r in readers:
                r.start()
            time.sleep(0.5)
            start = [r.frames for r in readers]
            busy.append(cpu_share(proc, args.window))
            frames.append([r.frames - s for r, s in zip(readers, start, strict=True)])
            for r in readers:
                r.running = False
            for r in readers:
                r.join(timeout=5)
    finally:
        stop(dash)
        stop(run)

    def summary(x: list[float]) -> dict[str, float]:
        return {"median_pct": round(100 * statistics.median(x), 2),
                "min_pct": round(100 * min(x), 2), "max_pct": round(100 * max(x), 2)}  # fmt: skip

    print(json.dumps({
        "vehicles": args.vehicles, "frame_hz": 10.0, "window_s": args.window,
        "rounds": args.rounds, "cpu_no_client": summary(idle), "cpu_3_clients": summary(busy),
        "ratio_3_clients_to_none": round(statistics.median(busy) / statistics.median(idle), 3),
        "frames_per_client_per_window": frames,
        "goal": "cpu_3_clients median <= 10 % of one core",
    }, indent=2))  # fmt: skip


if __name__ == "__main__":
    main()
