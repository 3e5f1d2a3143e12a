"""The never-collide grid as regression: sinusoid, braking and urban x headway asked 0.2, 0.3,
0.4, 0.6, 1.0 s x V2V latency 0, 100, 200 ms (8 vehicles, seed 0, in-process, the floor on).
No run collides, each holds the larger of the headway asked and the single-fault floor
(0.525 s), and each keeps the minimum gap it had when the floor was made, less 0.2 m."""

from __future__ import annotations

import pytest

from tests.conftest import run_summary

LATENCIES_MS = (0.0, 100.0, 200.0)
# (scenario, headway asked) -> the minimum gap (m) at each latency, measured at the commit that
# made the single-fault floor.
MIN_GAP_M: dict[tuple[str, float], tuple[float, float, float]] = {
    ("sinusoid", 0.2): (7.52, 7.52, 7.51),
    ("sinusoid", 0.3): (10.31, 10.31, 10.3),
    ("sinusoid", 0.4): (13.09, 13.08, 13.08),
    ("sinusoid", 0.6): (17.37, 17.38, 17.39),
    ("sinusoid", 1.0): (28.06, 28.06, 28.06),
    ("braking", 0.2): (2.05, 2.27, 2.68),
    ("braking", 0.3): (2.05, 2.34, 2.71),
    ("braking", 0.4): (2.05, 2.32, 2.67),
    ("braking", 0.6): (2.06, 2.06, 2.07),
    ("braking", 1.0): (2.29, 2.33, 2.34),
    ("urban", 0.2): (2.0, 2.0, 2.0),
    ("urban", 0.3): (2.0, 2.0, 2.0),
    ("urban", 0.4): (2.0, 2.0, 2.0),
    ("urban", 0.6): (2.0, 2.0, 2.0),
    ("urban", 1.0): (2.0, 2.0, 2.0),
}


@pytest.mark.parametrize(("scenario", "headway"), sorted(MIN_GAP_M))
def test_no_run_of_the_grid_collides(scenario: str, headway: float) -> None:
    for latency, kept in zip(LATENCIES_MS, MIN_GAP_M[scenario, headway], strict=True):
        s = run_summary(
            vehicles=8, backend="inproc", scenario=scenario, headway_s=headway,
            latency_ms=latency,
        )  # fmt: skip
        where = f"{scenario} h = {headway} s at {latency:g} ms"
        assert not s.collision, where
        assert s.headway_held_max_s == pytest.approx(max(headway, 0.525), abs=0.01), where
        assert s.min_gap_m >= kept - 0.2, where
