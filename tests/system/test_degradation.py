"""Graceful degradation and a headway that never collides (issue 13, items 3 and 4): a V2V
blackout degrades CACC to dCACC on the radar's estimate and recovers, V2V lost as the leader
brakes hard, and a headway asked for below what the link allows is widened to its floor."""

from __future__ import annotations

import math
from typing import Any

import msgspec
import numpy as np
import pytest
from msgspec import UNSET

from platoon.agent.controller import UpperParams
from platoon.agent.estimation import SensingParams
from platoon.agent.params import Calibration
from platoon.agent.safety import single_fault_s
from platoon.agent.stability import FLOOR_STEP_S, HeadwayFloor
from platoon.sim.backends.inproc import run_inproc
from platoon.sim.outputs.metrics import spacing_errors_m, summarize
from platoon.sim.outputs.records import Summary
from platoon.vehicle import FUSION
from tests.conftest import run_summary, sim_config
from tests.oracles import cacc_floor_s

UP = UpperParams()
CAL = Calibration()


def mode_events(s: Summary, vehicle: int) -> list[tuple[float, str, str]]:
    return [
        (e.t_s, e.detail, "" if e.reason is UNSET else e.reason)
        for e in s.events
        if e.kind == "mode" and e.vehicle == vehicle and e.t_s > 1.0
    ]


def test_a_blackout_degrades_to_dcacc_and_recovers() -> None:
    """10 s without V2V (12-22 s) behind the sinusoid, h = 0.6 s: every follower leaves CACC for
    dCACC when the BSMs go stale (0.5 s after the last one; the reason says so) and returns with
    the first BSM after the blackout; no collision, string stable, and in the blackout the
    followers behind the first (the first saturates behind this leader either way) keep their
    spacing errors well below those of falling back to ACC (dCACC switched off)."""
    cfg = sim_config(
        vehicles=6, duration_s=30.0, backend="inproc", scenario="sinusoid",
        faults=["v2v-blackout:12-22"],
    )  # fmt: skip
    worst = []
    for dcacc in (True, False):
        cfg = msgspec.structs.replace(
            cfg, control=msgspec.structs.replace(
                cfg.control, upper=msgspec.structs.replace(cfg.control.upper, dcacc=dcacc)
            ),
        )  # fmt: skip
        r = run_inproc(cfg)
        s = summarize(r)
        assert not s.collision and s.string_stable
        down, up = ("cacc -> dcacc", "dcacc -> cacc") if dcacc else ("cacc -> acc", "acc -> cacc")
        for i in range(1, 6):
            (t0, d0, why0), (t1, d1, why1) = mode_events(s, i)
            assert (d0, why0, d1, why1) == (down, "bsm stale", up, "v2v")
            assert 12.3 <= t0 <= 12.5 and 22.0 <= t1 <= 22.2
        assert r.trace is not None
        e = spacing_errors_m(r.trace, UP.headway_s, UP.standstill_m)
        t = r.trace.t_s
        worst.append(float(np.max(np.abs(e[(t >= 12.0) & (t <= 23.0), 1:]))))
        assert s.headway_held_max_s == UP.headway_s  # dCACC's floor (0.46 s) is below it
    assert worst[0] < 0.8 * worst[1]


@pytest.mark.parametrize("h", [0.2, 0.6])
def test_v2v_lost_as_the_leader_brakes_hard_never_collides(h: float) -> None:
    """The leader brakes at 8 m/s^2 from 100 km/h at 10 s and the radio goes silent at that
    moment (10-20 s): the followers brake on their radar (dCACC) and none collides, also at
    the smallest headway the project accepts (widened to its floor)."""
    s = run_summary(
        vehicles=8, backend="inproc", scenario="braking", headway_s=h,
        faults=["v2v-blackout:10-20"],
    )  # fmt: skip
    assert not s.collision and s.min_gap_m > 1.0
    for i in range(1, 8):
        assert ("cacc -> dcacc", "bsm stale") in [(d, w) for _, d, w in mode_events(s, i)]


def test_a_headway_below_the_links_floor_is_widened_and_a_research_run_keeps_it() -> None:
    """h = 0.2 s at 200 ms latency: the agents measure the BSMs' age (200 ms + half the 10 Hz
    period + a control step), add the sender's acceleration smoothing, and hold 1.05 x the
    larger of the smallest string-stable headway for that (0.462 s) and the single-fault
    headway over that link (0.678 s, ``platoon.agent.safety``), rounded up to 25 ms (0.725 s),
    with ``headway`` events; no collision.
    With the floor switched off (a research run) they hold 0.2 s, and the platoon, string
    unstable there, collides: the floor is what keeps it apart."""
    kw: dict[str, Any] = dict(
        vehicles=8, duration_s=15.0, backend="inproc", scenario="sinusoid", headway_s=0.2,
        latency_ms=200,
    )  # fmt: skip
    s = run_summary(**kw)
    delay = 0.2 + 0.05 + 0.01 + SensingParams().accel_smoothing_s  # 0.36 s
    # The string-stable floor at that delay, by bisection on sup_w |Gamma(jw)| <= 1 from the
    # closed form (``tests.oracles``): 0.462 s. The agent's own (``HeadwayFloor``: a coarse
    # grid, a bisection to 2 ms, rounding up) agrees within its 2 ms and its grid's miss of
    # the peak.
    h_cacc = cacc_floor_s(delay)
    assert h_cacc == pytest.approx(0.462, abs=0.001)
    assert HeadwayFloor(UP.wk_radps, UP.tau_ff_s, CAL).cacc_s(delay) == pytest.approx(
        h_cacc, abs=0.003
    )
    # The single-fault headway (``platoon.agent.safety``'s RSS distance) written out. Over a
    # 200 ms link the car responds rho = 0.55 s late (``Calibration.brake_response_slow_s``,
    # identified at 200 ms). The worst speed up to the set speed is 7 m/s, where ISO 15622's
    # low-speed limit lets it gain a = 4 - 2 (7 - 5) / 15 = 3.733 m/s^2 meanwhile (the Fusion
    # can: 4.16 m/s^2 there), then it brakes at b = 9 m/s^2 as the car ahead does; s0 = 2 m, the
    # emergency margin 0.5 m:
    #   d = v rho + a rho^2 / 2 + (v + a rho)^2 / (2 b) - v^2 / (2 b)
    #     = 3.85 + 0.5646 + 9.053^2 / 18 - 49 / 18 = 6.246 m
    #   h_sf = (d + 0.5 - s0) / v = 4.746 / 7 = 0.678 s
    v, rho, b = 7.0, CAL.brake_response_slow_s, UP.decel_max_mps2
    a = UP.accel_max_low_mps2 - 2.0 * (v - 5.0) / 15.0
    assert (rho, b, UP.accel_max_high_mps2) == (0.55, 9.0, 2.0)
    assert (UP.standstill_m, UP.emergency_margin_m) == (2.0, 0.5)
    d = v * rho + a * rho**2 / 2 + (v + a * rho) ** 2 / (2 * b) - v**2 / (2 * b)
    h_sf = (d + UP.emergency_margin_m - UP.standstill_m) / v
    assert h_sf == pytest.approx(0.678, abs=1e-3)
    assert single_fault_s(CAL, UP, None, FUSION, 0.2) == pytest.approx(h_sf, abs=1e-9)
    # The larger, with the 5 % margin (0.712 s), rounded up to the agent's 25 ms: 0.725 s.
    floor = math.ceil(max(h_cacc, h_sf) * (1.0 + UP.floor_margin) / FLOOR_STEP_S) * FLOOR_STEP_S
    assert floor == pytest.approx(0.725)
    assert not s.collision
    for lk in s.links:
        # (the agent holds the rounded floor itself, a multiple of 25 ms)
        assert lk.headway_held_s.max == pytest.approx(floor, abs=1e-9)
        assert lk.headway_held_s.min == 0.2
    widen = [e for e in s.events if e.kind == "headway"]
    assert {e.vehicle for e in widen} == set(range(1, 8))
    research = run_summary(**kw, headway_floor=False)
    assert research.headway_held_max_s == 0.2 and research.collision
