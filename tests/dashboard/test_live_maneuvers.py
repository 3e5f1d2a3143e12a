"""The page during a maneuver the agents negotiate (``platoon-sim --scenario join-middle
--dashboard``, 8 agent processes, paced): the formations as the cars say them, each car's
part in the maneuver, and the gap being opened, in a real headless Chromium."""

from __future__ import annotations

import subprocess
import sys
import time
from collections.abc import Callable
from typing import Any

import pytest

from tests.dashboard.conftest import env, free_port, keep_artifact, stop, wait_http
from tests.dashboard.pagecheck import PageRun, open_page, screenshot, wait_frames

VEHICLES = 8


def wait_for(run: PageRun, what: str, ok: Callable[[], bool], timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if ok():
            return
        time.sleep(0.05)
    raise AssertionError(f"the page never showed {what}")


@pytest.mark.realtime
def test_the_page_shows_the_formation_the_maneuver_and_the_gap_being_opened(
    tmp_path: Any, browser: Any
) -> None:
    port = free_port()
    cmd = [
        sys.executable, "-m", "platoon.sim.main", "--vehicles", str(VEHICLES),
        "--duration", "18", "--dashboard", "--dashboard-port", str(port), "--pace", "1.5",
        "--scenario", "join-middle", "--json",
    ]  # fmt: skip
    sim = subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env(), cwd=tmp_path
    )
    base = f"http://127.0.0.1:{port}/"
    try:
        wait_http(base + "api/state", 60.0, sim)
        run = open_page(browser, base)
        wait_frames(run, VEHICLES, 60.0)
        page = run.page

        def formations() -> Any:
            return page.evaluate("window.dashboard.formations()")

        # Before the join: one platoon without 3, and 3 in none.
        wait_for(
            run,
            "the platoon without 3",
            lambda: formations() == [[[0, [0, 1, 2, 4, 5, 6, 7]]], [3]],
            30.0,
        )
        assert "no platoon" in page.locator("#formation").inner_text()
        # The opener's part and its room, in the table and on its gap in the strip.
        cell = page.locator('#vehicles tr[data-id="4"] td[data-field="maneuver"]')
        wait_for(
            run,
            "vehicle 4 opening the gap",
            lambda: cell.inner_text() == "join of 3: open-gap",
            30.0,
        )
        joiner = page.locator('#vehicles tr[data-id="3"] td[data-field="maneuver"]')
        assert joiner.inner_text() == "join: open-gap"
        room = page.locator('#vehicles tr[data-id="4"] td[data-field="gap_extra_m"]')
        wait_for(
            run, "the room opened", lambda: float(room.get_attribute("data-value") or 0) > 5.0, 30.0
        )
        assert page.locator('#strip text.gaplabel.opening[data-id="4"]').count() == 1
        keep_artifact(screenshot(run, tmp_path / "dashboard-join-middle.png"))
        # After it: one platoon, 3 between 2 and 4, nobody with a part any more.
        wait_for(run, "3 in the platoon", lambda: formations() == [[[0, list(range(8))]], []], 40.0)
        errors = [m for m in run.console if m[0] in ("error", "pageerror")]
        assert errors == [] and run.foreign == []
        _, err = sim.communicate(timeout=90)
        assert sim.returncode == 0, err.decode()[-2000:]
    finally:
        stop(sim)
