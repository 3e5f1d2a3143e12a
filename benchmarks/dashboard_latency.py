"""Agent telemetry to browser: latency from the agent's stamp (its wall clock as it sends the
``state`` message) through the server's frame stamp to the page's receive time, in a real
headless Chromium (Debian's chromium), for an 8-vehicle process-backend run paced to real
time. Prints JSON.

A Python WebSocket client beside each page measures the same path without the browser
(``python_client``), which tells the browser's share apart on a loaded machine.

Two dashboards watch the same run at once, one at 10 Hz and one at 20 Hz frames, so the two
rates are measured under the same load. Each agent message is counted once, in the first frame
that carries it (later frames repeat it until a newer one arrives). Same host, same clock:
Python's time.time_ns and the page's performance.timeOrigin + performance.now().

    python benchmarks/dashboard_latency.py [--seconds 30] [--vehicles 8]
"""

from __future__ import annotations

import argparse
import json
import shutil
import threading
import time
from typing import Any

import numpy as np
from dashboard_common import free_port, start_dashboard, start_run, stop, wait_vehicles


def latencies(received: list[list[Any]]) -> dict[str, list[float]]:
    """From the page's [seq, server stamp ns, receive ms, agent stamps ns] per frame."""
    seen: set[float] = set()
    total, to_frame, to_page = [], [], []
    for _seq, frame_ns, recv_ms, agents in received:
        for stamp in agents:
            if not stamp or stamp in seen:
                continue
            seen.add(stamp)
            total.append(recv_ms - stamp / 1e6)
            to_frame.append((frame_ns - stamp) / 1e6)
            to_page.append(recv_ms - frame_ns / 1e6)
    return {"agent_to_page_ms": total, "agent_to_frame_ms": to_frame, "frame_to_page_ms": to_page}


class PyClient(threading.Thread):
    """Reads the frames as the page does; records [seq, server stamp, receive ms, agents]."""

    def __init__(self, port: int) -> None:
        super().__init__(daemon=True)
        self.port = port
        self.received: list[list[Any]] = []
        self.running = True

    def run(self) -> None:
        from websockets.sync.client import connect

        with connect(f"ws://127.0.0.1:{self.port}/ws") as ws:
            while self.running:
                text = ws.recv(timeout=10)
                now_ms = time.time_ns() / 1e6
                f = json.loads(text)
                self.received.append([f["seq"], f["stamp_ns"], now_ms, f["agent_stamp_ns"]])


def stats(x: list[float]) -> dict[str, float | int]:
    a = np.asarray(x)
    return {
        "n": int(a.size), "p50": round(float(np.percentile(a, 50)), 2),
        "p95": round(float(np.percentile(a, 95)), 2), "p99": round(float(np.percentile(a, 99)), 2),
        "max": round(float(a.max()), 2),
    }  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seconds", type=float, default=30.0, help="measured wall time")
    ap.add_argument("--vehicles", type=int, default=8)
    ap.add_argument(
        "--rates", default="10,20", help="frame rates, one dashboard and page each (10,20)"
    )
    args = ap.parse_args()
    from playwright.sync_api import sync_playwright

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    run = start_run(args.vehicles, args.seconds + 40.0, 1.0, endpoint)
    ports = {float(r): free_port() for r in args.rates.split(",")}
    time.sleep(1.0)
    dashboards = {rate: start_dashboard(endpoint, port, rate) for rate, port in ports.items()}
    out: dict[str, Any] = {"vehicles": args.vehicles, "seconds": args.seconds, "pace": 1.0}
    try:
        for port in ports.values():
            wait_vehicles(port, args.vehicles, 120.0)
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=shutil.which("chromium"),
                                        args=["--no-sandbox"])  # fmt: skip
            pages = {}
            for rate, port in ports.items():
                page = browser.new_page(viewport={"width": 1400, "height": 1000})
                page.goto(f"http://127.0.0.1:{port}/")
                pages[rate] = page
            clients = {rate: PyClient(port) for rate, port in ports.items()}
            for c in clients.values():
                c.start()
            time.sleep(2.0)  # warm-up: the pages' first frames and charts
            for rate, page in pages.items():
                page.evaluate("window.dashboard.received.length = 0")
                page.evaluate("window.dashboard.drawMs.length = 0")
                clients[rate].received.clear()
            time.sleep(args.seconds)
            for rate, page in pages.items():
                got = latencies(page.evaluate("window.dashboard.received"))
                py = latencies(list(clients[rate].received))
                clients[rate].running = False
                out[f"{rate:g}_hz"] = {
                    "page": {k: stats(v) for k, v in got.items()},
                    "page_draw_ms": stats(page.evaluate("window.dashboard.drawMs")),
                    "python_client": {k: stats(v) for k, v in py.items()},
                }
            browser.close()
    finally:
        for d in dashboards.values():
            stop(d)
        stop(run)
    out["goal"] = "agent_to_page_ms p95 <= 150 at 10 Hz"
    out["load_average_1min"] = round(__import__("os").getloadavg()[0], 2)
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
