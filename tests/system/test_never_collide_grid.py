"""The never-collide grid as regression: sinusoid, braking and urban x headway asked 0.2, 0.3,
0.4, 0.6, 1.0 s x V2V latency 0, 100, 200 ms (8 vehicles, seed 0, in-process, the floor on).
No run collides, each holds the larger of the headway asked and the single-fault floor over its
link (0.525, 0.625 and 0.725 s at 0, 100 and 200 ms: ``platoon.agent.safety``), and each keeps
the minimum gap it had when the floor was made, less 0.2 m."""

from __future__ import annotations

import pytest

from tests.conftest import run_summary

LATENCIES_MS = (0.0, 100.0, 200.0)
SINGLE_FAULT_HELD_S = (0.525, 0.625, 0.725)
# (scenario, headway asked) -> the minimum gap (m) at each latency, measured at the commit that
# made the single-fault floor follow the link's latency (the platoon formed at the floor).
MIN_GAP_M: dict[tuple[str, float], tuple[float, float, float]] = {
    ("sinusoid", 0.2): (15.39, 17.37, 20.7),
    ("sinusoid", 0.3): (15.39, 17.37, 20.7),
    ("sinusoid", 0.4): (15.39, 17.37, 20.7),
    ("sinusoid", 0.6): (17.37, 17.37, 20.7),
    ("sinusoid", 1.0): (28.05, 28.06, 28.06),
    ("braking", 0.2): (2.06, 2.09, 2.17),
    ("braking", 0.3): (2.06, 2.09, 2.17),
    ("braking", 0.4): (2.06, 2.09, 2.17),
    ("braking", 0.6): (2.06, 2.09, 2.17),
    ("braking", 1.0): (2.33, 2.34, 2.35),
    ("urban", 0.2): (2.0, 2.0, 2.0),
    ("urban", 0.3): (2.0, 2.0, 2.0),
    ("urban", 0.4): (2.0, 2.0, 2.0),
    ("urban", 0.6): (2.0, 2.0, 2.0),
    ("urban", 1.0): (2.0, 2.0, 2.0),
}


@pytest.mark.parametrize(("scenario", "headway"), sorted(MIN_GAP_M))
def test_no_run_of_the_grid_collides(scenario: str, headway: float) -> None:
    grid = zip(LATENCIES_MS, SINGLE_FAULT_HELD_S, MIN_GAP_M[scenario, headway], strict=True)
    for latency, floor, kept in grid:
        s = run_summary(
            vehicles=8, backend="inproc", scenario=scenario, headway_s=headway,
            latency_ms=latency,
        )  # fmt: skip
        where = f"{scenario} h = {headway} s at {latency:g} ms"
        assert not s.collision, where
        assert s.headway_held_max_s == pytest.approx(max(headway, floor), abs=0.01), where
        assert s.min_gap_m >= kept - 0.2, where
