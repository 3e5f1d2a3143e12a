"""``platoon-dashboard --replay RUN_DIR``: a real run's recording on the same page, with play,
pause, speed and the time slider; ``GET /api/runs``; bad input."""

from __future__ import annotations

import subprocess
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from platoon.dashboard.replay import read_recording
from platoon.sim.outputs.artifacts import TIMESERIES, read_timeseries
from tests.dashboard.conftest import dashboard_cmd, env, free_port, keep_artifact, stop, wait_http
from tests.dashboard.pagecheck import (
    PageRun,
    get_json,
    headways_agree,
    open_page,
    screenshot,
    wait_frames,
)
from tests.dashboard.recording import write_run_mcap


def post(url: str) -> Any:
    req = urllib.request.Request(url, method="POST")
    with urllib.request.urlopen(req, timeout=5.0) as r:
        import json

        return json.loads(r.read())


@pytest.fixture(scope="module")
def replay(recorded_run: Path, browser: Any, tmp_path_factory: pytest.TempPathFactory
           ) -> Iterator[dict[str, Any]]:  # fmt: skip
    port = free_port()
    proc = subprocess.Popen(
        dashboard_cmd("--replay", str(recorded_run), "--port", str(port), "--speed", "2"),
        env=env(), stderr=subprocess.PIPE,
    )  # fmt: skip
    base = f"http://127.0.0.1:{port}/"
    try:
        wait_http(base + "api/state", 30.0, proc)
        run = open_page(browser, base)
        wait_frames(run, 8, 20.0)
        yield {"run": run, "base": base, "dir": recorded_run,
               "tmp": tmp_path_factory.mktemp("replay")}  # fmt: skip
    finally:
        stop(proc)


def test_the_replayed_page_shows_the_recording(replay: dict[str, Any]) -> None:
    run: PageRun = replay["run"]
    assert run.page.locator("#vehicles tbody tr").count() == 8
    assert run.page.locator("#replay").is_visible()  # the controls: only in a replay
    headways_agree(run)
    points = run.page.evaluate("window.dashboard.chartPoints()")
    assert min(points.values()) >= 5
    shot = screenshot(run, replay["tmp"] / "dashboard-replay.png")
    keep_artifact(shot)
    # What the page shows is the recorded time series at the replay's time (8.3 s: every car
    # moves faster than 2 m/s, so every follower has a time headway).
    post(replay["base"] + "api/replay/pause")
    post(replay["base"] + "api/replay/seek?t_s=8.3")
    state = get_json(replay["base"] + "api/state")
    while abs(state["t_s"] - 8.3) > 0.011:  # a frame built before the seek
        state = get_json(replay["base"] + "api/state")
    series = read_timeseries(replay["dir"] / TIMESERIES)
    k = int(np.searchsorted(series["t_s"], state["t_s"] + 1e-9)) - 1
    for v in state["vehicles"][1:]:
        want = series["time_headway_s"][k, v["id"]]
        assert np.isfinite(want)
        assert v["time_headway_s"] == pytest.approx(want, abs=1e-4)  # the CSV's 4 decimals
        # Its predecessor's newest BSM (one every 100 ms in the recording) was this old.
        assert 0.0 <= v["bsm_age_ms"] < 100.0 + 1e-6
    assert [m for m in run.console if m[0] in ("error", "pageerror")] == []
    assert run.foreign == []


@pytest.mark.realtime
def test_pause_speed_and_seek_drive_the_playback(replay: dict[str, Any]) -> None:
    base = replay["base"]
    paused = post(base + "api/replay/pause")
    assert paused["playing"] is False
    import time

    time.sleep(0.3)
    assert get_json(base + "api/replay")["t_s"] == paused["t_s"]
    sought = post(base + "api/replay/seek?t_s=3.0")
    assert sought["t_s"] == 3.0
    post(base + "api/replay/speed?x=10")
    t0 = time.monotonic()
    post(base + "api/replay/play")
    time.sleep(0.5)
    st = post(base + "api/replay/pause")
    wall = time.monotonic() - t0
    assert st["speed"] == 10.0
    assert 3.0 + 10 * 0.4 <= st["t_s"] <= 3.0 + 10 * wall + 0.1, (st, wall)
    # The page follows a seek: its slider and its time.
    post(base + "api/replay/seek?t_s=1.0")
    run: PageRun = replay["run"]
    run.page.wait_for_function("Number(document.getElementById('slider').value) === 1")
    # The event log shows what happened up to the replay's time, newest first.
    assert run.page.locator("#events li").count() == 0
    post(base + "api/replay/seek?t_s=5.0")
    run.page.wait_for_function("document.querySelectorAll('#events li').length === 2")
    shown = run.page.locator("#events li").all_inner_texts()
    assert "acc -> cacc" in shown[0] and "cacc -> acc" in shown[1], shown
    bad = urllib.request.Request(base + "api/replay/speed?x=-1", method="POST")
    with pytest.raises(urllib.error.HTTPError) as err:
        urllib.request.urlopen(bad, timeout=5.0)
    assert err.value.code == 400


def test_api_runs_lists_the_folder_with_summaries_and_figures(replay: dict[str, Any]) -> None:
    runs = get_json(replay["base"] + "api/runs")["runs"]
    assert [r["name"] for r in runs] == [replay["dir"].name]
    (r,) = runs
    assert r["summary"]["vehicles"] == 8 and r["recording"] is True
    assert r["figures"] == [f"/api/runs/{replay['dir'].name}/platoon.png"]
    with urllib.request.urlopen(replay["base"] + r["figures"][0].lstrip("/"), timeout=5) as f:
        assert f.read(8) == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(urllib.error.HTTPError):
        urllib.request.urlopen(replay["base"] + "api/runs/..%2F..%2Fetc/passwd.png", timeout=5)


def test_a_recording_cut_short_reads_up_to_its_last_chunk(recorded_run: Path,
                                                          tmp_path: Path) -> None:  # fmt: skip
    whole = read_recording(recorded_run / "run.mcap")
    assert not whole.truncated
    assert {v: tr.t_s.size for v, tr in whole.tracks.items()} == dict.fromkeys(range(8), 1201)
    cut = tmp_path / "run.mcap"
    data = (recorded_run / "run.mcap").read_bytes()
    cut.write_bytes(data[: len(data) // 2])  # as SIGKILL leaves a file: no footer, a torn chunk
    part = read_recording(cut)
    assert part.truncated and 0.0 < part.t1_s < whole.t1_s


def test_a_recording_with_the_older_names_replays_the_same(recorded_run: Path,
                                                          tmp_path: Path) -> None:  # fmt: skip
    """A recording made before the state took the trace's names (``speed_mps``, ``accel_mps2``:
    deprecated) reads as one with ``v_mps`` and ``a_mps2``: the same speeds and accelerations,
    not NaN."""
    series = read_timeseries(recorded_run / TIMESERIES)
    run = {"headway_s": 0.6}
    write_run_mcap(tmp_path / "new.mcap", series, run, [], 2.0)
    write_run_mcap(tmp_path / "old.mcap", series, run, [], 2.0, legacy=True)
    new, old = read_recording(tmp_path / "new.mcap"), read_recording(tmp_path / "old.mcap")
    for vid, tr in new.tracks.items():
        for name in ("v_mps", "a_mps2"):
            assert np.isfinite(tr.columns[name]).all(), (vid, name)
            np.testing.assert_array_equal(old.tracks[vid].columns[name], tr.columns[name])


@pytest.mark.parametrize(
    ("make", "expected"),
    [
        (lambda d: d / "missing", "no such folder"),
        (lambda d: d, "no run.mcap in it"),
    ],
)
def test_bad_input_is_exit_2_and_one_line(tmp_path: Path, make: Any, expected: str) -> None:
    done = subprocess.run(
        dashboard_cmd("--replay", str(make(tmp_path)), "--port", str(free_port())),
        env=env(), capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert done.returncode == 2
    assert len(done.stderr.strip().splitlines()) == 1 and expected in done.stderr


def test_a_port_in_use_is_exit_2_and_one_line(recorded_run: Path) -> None:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen(1)
        port = s.getsockname()[1]
        done = subprocess.run(
            dashboard_cmd("--replay", str(recorded_run), "--port", str(port)),
            env=env(), capture_output=True, text=True, timeout=60,
        )  # fmt: skip
    assert done.returncode == 2
    assert done.stderr.strip().splitlines() == [
        f"error: cannot listen on 127.0.0.1:{port} (Address already in use)"
    ]


def test_the_page_reconnects_by_itself_when_the_server_comes_back(
    recorded_run: Path, browser: Any
) -> None:
    port = free_port()
    cmd = dashboard_cmd("--replay", str(recorded_run), "--port", str(port))
    base = f"http://127.0.0.1:{port}/"
    first = subprocess.Popen(cmd, env=env(), stderr=subprocess.DEVNULL)
    second = None
    try:
        wait_http(base + "api/state", 30.0, first)
        run = open_page(browser, base)
        wait_frames(run, 8, 20.0)
        stop(first)
        run.page.wait_for_function("document.getElementById('conn').textContent === 'reconnecting'")
        frames = run.page.evaluate("window.dashboard.frames")
        second = subprocess.Popen(cmd, env=env(), stderr=subprocess.DEVNULL)
        wait_http(base + "api/state", 30.0, second)
        run.page.wait_for_function(f"window.dashboard.frames > {frames} + 5", timeout=20_000)
        assert run.page.locator("#conn").inner_text() == "replay"
        # What the page logged is the lost connection's, nothing else.
        errors = [m[1] for m in run.console if m[0] in ("error", "pageerror")]
        assert all("WebSocket connection" in e for e in errors), errors
    finally:
        stop(first)
        if second is not None:
            stop(second)
