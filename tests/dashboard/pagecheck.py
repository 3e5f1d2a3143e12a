"""What the Show list asks of the page, live or replayed, in a real headless Chromium."""

from __future__ import annotations

import json
import time
import urllib.parse
import urllib.request
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any


def get_json(url: str) -> Any:
    with urllib.request.urlopen(url, timeout=5.0) as r:
        return json.loads(r.read())


@dataclass
class PageRun:
    """A page opened on the dashboard at ``base``, with every request it made and every
    console message it logged."""

    page: Any
    base: str
    requests: list[str] = field(default_factory=list)
    foreign: list[str] = field(default_factory=list)
    console: list[tuple[str, str]] = field(default_factory=list)


def open_page(browser: Any, base: str) -> PageRun:
    context = browser.new_context(viewport={"width": 1400, "height": 1000})
    page = context.new_page()
    run = PageRun(page, base)
    host = urllib.parse.urlsplit(base).netloc

    def route(r: Any) -> None:
        url = r.request.url
        run.requests.append(url)
        parts = urllib.parse.urlsplit(url)
        if parts.scheme in ("data", "blob") or parts.netloc == host:
            r.continue_()
        else:  # nothing may leave 127.0.0.1 (no CDN, no fonts): kept and refused
            run.foreign.append(url)
            r.abort()

    context.route("**/*", route)
    page.on("websocket", lambda ws: run.requests.append(ws.url))
    page.on("console", lambda m: run.console.append((m.type, m.text)))
    page.on("pageerror", lambda e: run.console.append(("pageerror", str(e))))
    page.goto(base)
    return run


def wait_frames(run: PageRun, vehicles: int, timeout_s: float) -> None:
    """Until the page has drawn a frame with every vehicle and its charts have points."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        rows = run.page.locator("#vehicles tbody tr").count()
        points = run.page.evaluate(
            "window.dashboard && window.dashboard.chartPoints ? window.dashboard.chartPoints() : {}"
        )
        if rows == vehicles and points and min(points.values()) >= 5:
            return
        time.sleep(0.2)
    raise AssertionError(f"the page did not show {vehicles} vehicles with chart points in time")


def page_headways(run: PageRun) -> tuple[int, dict[int, float | None]]:
    got = run.page.evaluate(
        """() => {
          const t = document.getElementById('vehicles');
          const rows = [...t.tBodies[0].rows].map(r => [Number(r.dataset.id),
            r.querySelector('td[data-field=time_headway_s]').dataset.value]);
          return [Number(t.dataset.seq), rows];
        }"""
    )
    seq, rows = got
    return seq, {vid: (float(v) if v != "" else None) for vid, v in rows}


def api_headways(state: dict[str, Any]) -> dict[int, float | None]:
    return {v["id"]: v["time_headway_s"] for v in state["vehicles"]}


def headways_agree(run: PageRun, tries: int = 40) -> list[int]:
    """The page shows the frame /api/state gives (read just before or just after it), with
    the same headways, exactly. Returns the page's lag behind /api/state in frames over the
    tries (a loaded machine's browser may fall behind; never by more than a few)."""
    lags = []
    for _ in range(tries):
        before = get_json(run.base + "api/state")
        seq, shown = page_headways(run)
        after = get_json(run.base + "api/state")
        lags.append(before["seq"] - seq)
        for state in (before, after):
            if state["seq"] == seq:
                assert shown == api_headways(state), (shown, api_headways(state))
                return lags
        time.sleep(0.03)
    raise AssertionError(f"the page's frame never was /api/state's (lags {lags})")


def screenshot(run: PageRun, path: Path) -> Path:
    run.page.screenshot(path=str(path), full_page=True)
    return path
