"""The dashboard's tests: a real headless Chromium (Debian's ``chromium``, installed here if it
is missing: Playwright cannot download its own browser on this network), real servers in
their own processes on free loopback ports, real recordings."""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import time
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import msgspec
import pytest

from platoon.sim.backends.inproc import run_inproc
from platoon.sim.outputs.artifacts import trace_series, write_run_folder
from platoon.sim.outputs.metrics import summarize
from platoon.sim.outputs.records import Event
from platoon.sim.outputs.watch import run_settings
from tests.conftest import sim_config
from tests.dashboard.recording import write_run_mcap

REPO = Path(__file__).resolve().parents[2]
ARTIFACTS = REPO / "test-artifacts"


def in_ci() -> bool:
    return os.environ.get("CI", "").lower() in ("1", "true", "yes")


@pytest.fixture(scope="session")
def chromium() -> str:
    """The path of Debian's chromium, installed with apt-get if it is not there."""
    found = shutil.which("chromium")
    if found is None:
        cmd = "apt-get update -q && apt-get install -y -q chromium"
        done = subprocess.run(["sh", "-c", cmd], capture_output=True, text=True, timeout=900)
        found = shutil.which("chromium")
        if found is None:
            tail = (done.stderr or done.stdout).strip().splitlines()[-3:]
            pytest.fail(
                f"chromium is missing and `{cmd}` did not install it (exit {done.returncode}): "
                + " | ".join(tail)
            )
    return found


@pytest.fixture(scope="session")
def browser(chromium: str) -> Iterator[Any]:
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=chromium, args=["--no-sandbox"])
        try:
            yield b
        finally:
            b.close()


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait_http(url: str, timeout_s: float, proc: subprocess.Popen[bytes] | None = None) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"the server exited with {proc.returncode} before serving")
        try:
            with urllib.request.urlopen(url, timeout=1.0):
                return
        except OSError:
            time.sleep(0.1)
    raise AssertionError(f"{url} did not answer within {timeout_s} s")


def stop(proc: subprocess.Popen[bytes]) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def dashboard_cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "platoon.dashboard.main", *args]


def env() -> dict[str, str]:
    """This checkout's code first (the venv has platoon installed from elsewhere)."""
    return {**os.environ, "PYTHONPATH": str(REPO)}


def keep_artifact(path: Path) -> None:
    ARTIFACTS.mkdir(exist_ok=True)
    shutil.copy(path, ARTIFACTS / path.name)


@pytest.fixture(scope="session")
def recorded_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A real 8-vehicle in-process run's folder (summary.json, platoon.png, ...) with its
    run.mcap in the recorder's layout; one event of each kind the page shows is in it."""
    runs = tmp_path_factory.mktemp("runs")
    out = runs / "paper-8"
    cfg = sim_config(vehicles=8, duration_s=12.0, backend="inproc")
    result = run_inproc(cfg)
    summary = summarize(result)
    write_run_folder(out, result, summary)
    up = cfg.control.upper
    series = trace_series(result.trace, up.headway_s, up.standstill_m)
    events = [
        *result.events,
        Event(2.0, 3, "mode", "cacc -> acc"),
        Event(4.0, 3, "mode", "acc -> cacc"),
    ]
    settings = msgspec.to_builtins(run_settings(cfg, result.scenario, "inproc"))
    write_run_mcap(out / "run.mcap", series, settings, events, up.standstill_m)
    return out
