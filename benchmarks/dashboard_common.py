"""What the dashboard benchmarks share: a paced 8-vehicle process-backend run on a known
loopback endpoint, and platoon-dashboard processes joined to it (as ``--dashboard`` starts
one, but with the benchmark's choice of frame rate)."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(REPO)}


def start_run(
    vehicles: int, duration_s: float, pace: float, endpoint: str
) -> subprocess.Popen[bytes]:
    """platoon-sim, lockstep paced at ``pace`` x real time, its world listening on endpoint."""
    cmd = [
        sys.executable, "-m", "platoon.sim.main", "--vehicles", str(vehicles),
        "--scenario", "sinusoid", "--duration", str(duration_s), "--pace", str(pace),
        "--zenoh-listen", endpoint, "--json",
    ]  # fmt: skip
    return subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env())


def start_dashboard(endpoint: str, port: int, rate_hz: float) -> subprocess.Popen[bytes]:
    cmd = [
        sys.executable, "-m", "platoon.dashboard.main", "--port", str(port),
        "--zenoh-connect", endpoint, "--rate-hz", str(rate_hz),
    ]  # fmt: skip
    return subprocess.Popen(cmd, stderr=subprocess.DEVNULL, env=env())


def wait_vehicles(port: int, vehicles: int, timeout_s: float) -> None:
    """Until the dashboard's /api/state has every vehicle."""
    import json

    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            with urllib.request.urlopen(f"http://127.0.0.1:{port}/api/state", timeout=2) as r:
                if len(json.loads(r.read())["vehicles"]) == vehicles:
                    return
        except OSError:
            pass
        time.sleep(0.2)
    raise SystemExit(f"the dashboard on port {port} did not show {vehicles} vehicles in time")


def stop(proc: subprocess.Popen[bytes]) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
