"""``platoon-sim --dashboard``: an 8-vehicle process-backend run, paced, watched by a real
headless Chromium on the dashboard the simulator starts (and stops at the end)."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.dashboard.conftest import env, free_port, keep_artifact, stop, wait_http
from tests.dashboard.pagecheck import (
    PageRun,
    get_json,
    headways_agree,
    open_page,
    screenshot,
    wait_frames,
)

VEHICLES = 8
DURATION_S = 20.0  # paced at twice real time: about 10 s of watching after the agents joined


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory, browser: Any) -> Iterator[dict[str, Any]]:
    tmp = tmp_path_factory.mktemp("live")
    port = free_port()
    cmd = [
        sys.executable, "-m", "platoon.sim.main", "--vehicles", str(VEHICLES),
        "--duration", str(DURATION_S), "--dashboard", "--dashboard-port", str(port),
        "--pace", "2", "--scenario", "sinusoid", "--json", "--out", str(tmp / "run"),
    ]  # fmt: skip
    sim = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env(), cwd=tmp)
    base = f"http://127.0.0.1:{port}/"
    try:
        wait_http(base + "api/state", 60.0, sim)
        run = open_page(browser, base)
        wait_frames(run, VEHICLES, 60.0)
        yield {"sim": sim, "run": run, "base": base, "tmp": tmp, "port": port}
    finally:
        try:
            sim.wait(timeout=90)
        except subprocess.TimeoutExpired:
            stop(sim)


@pytest.mark.realtime
def test_the_page_shows_every_vehicle_with_the_api_headways(live: dict[str, Any]) -> None:
    run: PageRun = live["run"]
    state = get_json(live["base"] + "api/state")
    assert [v["id"] for v in state["vehicles"]] == list(range(VEHICLES))
    assert run.page.locator("#vehicles tbody tr").count() == VEHICLES
    assert run.page.locator("#strip g.veh").count() == VEHICLES
    headways_agree(run)
    # Followers cruising at 100 km/h (the sinusoid's start) have headways near the policy's.
    followers = [v for v in get_json(live["base"] + "api/state")["vehicles"] if v["index"] > 0]
    assert all(v["time_headway_s"] is not None for v in followers)
    assert all(abs(v["time_headway_s"] - 0.6) < 0.1 for v in followers), followers


@pytest.mark.realtime
def test_the_state_carries_what_only_the_agents_know(live: dict[str, Any]) -> None:
    state = get_json(live["base"] + "api/state")
    assert state["run"]["vehicles"] == VEHICLES and state["run"]["backend"] == "process"
    assert state["run"]["headway_s"] == 0.6
    for v in state["vehicles"][1:]:
        # A BSM every 100 ms in lockstep: the newest is at most about one period old.
        assert v["bsm_age_ms"] is not None and 0.0 <= v["bsm_age_ms"] <= 150.0, v
        assert v["v2v_loss_ratio"] == 0.0, v
        assert v["desired_gap_m"] == pytest.approx(2.0 + 0.6 * v["v_mps"], abs=1e-9)
        assert v["mode"] == "cacc"
    # --out tmp/run: GET /api/runs lists tmp's run folders (this one's is written at its end).
    assert get_json(live["base"] + "api/runs")["runs_dir"] == str(live["tmp"].resolve())


@pytest.mark.realtime
def test_charts_have_points_no_console_errors_nothing_leaves_loopback(
    live: dict[str, Any],
) -> None:
    run: PageRun = live["run"]
    points = run.page.evaluate("window.dashboard.chartPoints()")
    assert set(points) == {"speed", "error", "headway", "accel"} and min(points.values()) >= 5
    # While the run goes (after it the page says, rightly, that the server went away).
    assert live["sim"].poll() is None
    errors = [m for m in run.console if m[0] in ("error", "pageerror")]
    shot = screenshot(run, live["tmp"] / "dashboard-live.png")
    keep_artifact(shot)
    assert shot.stat().st_size > 10_000
    assert errors == []
    assert run.foreign == []
    assert any(u.startswith(f"ws://127.0.0.1:{live['port']}/ws") for u in run.requests)
    assert all("127.0.0.1" in u for u in run.requests if not u.startswith("data:"))


@pytest.mark.realtime
def test_the_run_ends_whole_and_takes_its_dashboard_with_it(live: dict[str, Any]) -> None:
    sim: subprocess.Popen[bytes] = live["sim"]
    out, err = sim.communicate(timeout=90)
    assert sim.returncode == 0, err.decode()[-2000:]
    assert b'"collision": false' in out
    # The dashboard was stopped with the run: its port is free again.
    import socket

    with socket.socket() as s:
        assert s.connect_ex(("127.0.0.1", live["port"])) != 0
    assert Path(live["tmp"] / "run" / "summary.json").is_file()


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (["--dashboard", "--backend", "inproc"], "--dashboard needs --backend process"),
        (["--pace", "0"], "--pace must be > 0"),
        (["--pace", "2", "--realtime"], "--pace paces a lockstep run"),
        (["--dashboard", "--dashboard-port", "70000"], "--dashboard-port 70000: not a TCP port"),
        (["--dashboard", "--dashboard-port", "{busy}"], "cannot listen there"),
    ],
)
def test_bad_dashboard_options_exit_2_with_one_line(
    args: list[str], expected: str, capsys: pytest.CaptureFixture[str]
) -> None:
    import signal
    import socket

    from platoon.sim.main import sim_main

    handlers = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen(1)
        argv = [a.replace("{busy}", str(busy.getsockname()[1])) for a in args]
        try:
            code = sim_main(["--vehicles", "2", "--duration", "1", *argv])
        finally:
            for s, h in handlers.items():
                signal.signal(s, h)
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1 and expected in err, err
