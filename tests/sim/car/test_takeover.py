"""A dead agent's car: its kit hands it back, its driver brakes after a reaction time, and its
own AEB acts on its radar (``platoon.sim.car.takeover``), against the closed forms and the cited
thresholds."""

from __future__ import annotations

import math

import msgspec
import numpy as np
import pytest

from platoon.sim.backends.inproc import run_inproc
from platoon.sim.car.takeover import (
    AEB_FULL,
    AEB_OFF,
    AEB_PARTIAL,
    AEB_WARNING,
    AebParams,
    DriverParams,
    TakeoverParams,
    aeb_stage,
    driver_brake_mps2,
    stopping_distance_m,
)
from platoon.sim.outputs.metrics import summarize
from platoon.sim.outputs.records import Event
from platoon.sim.outputs.result import RunResult
from platoon.sim.scene.profiles import BrakingLeader
from platoon.sim.scene.scenarios import Scenario
from platoon.sim.world.world import World, agent_config
from platoon.vehicle import FUSION, VehicleParams, road_load_n
from tests.conftest import sim_config

DT = 0.01
V0 = 25.0
KILL_S = 5.0
TAKEOVER = TakeoverParams()
# A car without road load: coasting holds its speed, so its stop is the closed form's alone.
NO_ROAD_LOAD = msgspec.structs.replace(FUSION, drag_area_m2=1e-12, rolling_coeff=0.0)


def killed_behind(
    brake_mps2: float = 8.0, brake_s: float = 1e9, vehicle: VehicleParams = FUSION,
    takeover: TakeoverParams = TAKEOVER, kill_s: float = KILL_S, duration_s: float = 14.0,
) -> RunResult:  # fmt: skip
    """Vehicle 1's agent killed at ``kill_s``, 27 m behind a leader at 25 m/s that brakes at
    ``brake_mps2`` from ``brake_s`` (vehicle 2 follows it at the same headway, 1 s)."""
    leader = BrakingLeader(V0, brake_mps2, brake_s)
    sc = Scenario("takeover", leader, duration_s, V0)
    cfg = sim_config(
        vehicles=3, headway_s=1.0, backend="inproc", faults=[f"kill-agent:1@{kill_s}"],
        vehicle=vehicle, takeover=takeover,
    )  # fmt: skip
    return run_inproc(cfg, scenario=sc)


def events_of(r: RunResult, kind: str) -> list[Event]:
    return [e for e in r.events if e.kind == kind and e.vehicle == 1]


def step(e: Event) -> int:
    return round(e.t_s / DT)


def hand_back_step(r: RunResult) -> int:
    """The kit's time-out: the first step more than 100 ms after the agent's last command
    (the last command tick before the kill)."""
    period = agent_config(r.config, 1).command_period_cycles
    kill = round(KILL_S / DT)
    last = (kill - 1) // period * period
    return last + round(TAKEOVER.kit_timeout_s / DT) + 1


@pytest.mark.parametrize("vehicle", [NO_ROAD_LOAD, FUSION], ids=["no-road-load", "fusion"])
def test_the_driver_brakes_after_the_reaction_time_and_stops_where_the_closed_form_says(
    vehicle: VehicleParams,
) -> None:
    """Behind a leader that drives on (nothing closes in: no AEB), the car coasts for Green's
    1.5 s from the hand-back, then its brake demand ramps to the tyre limit over Jammes's
    0.7 s: it stops v t_r + v^2/(2 b) + v (T_b/2 + tau) - b (T_b^2/24 + tau^2/2) further on,
    plus v dt/2 (the demand is held over each step: a ramp late by half a step). Without road
    load to that closed form's rounding; with the Fusion's, short of it by at most what the
    road load can take away, c T^2/2 with c its deceleration at v and T the stop's time."""
    r = killed_behind(vehicle=vehicle)
    assert not r.collision and not events_of(r, "aeb")
    handed, braking = events_of(r, "takeover")
    k0 = hand_back_step(r)
    assert step(handed) == k0
    assert step(braking) == k0 + round(1.5 / DT)
    tr = r.trace
    assert tr is not None
    # The brake the car got, step by step, is the driver's demand: 0, the ramp, the tyre limit.
    b = vehicle.max_brake_decel_mps2
    since = (np.arange(k0, tr.t_s.size) - k0) * DT
    demand = [driver_brake_mps2(t, TAKEOVER.driver, b) for t in since]
    np.testing.assert_array_equal(tr.brake_mps2[k0:, 1], demand)
    assert tr.brake_mps2[k0 + round(1.5 / DT) + round(0.35 / DT), 1] == pytest.approx(b / 2)
    assert np.all(tr.throttle[k0:, 1] == 0.0)
    assert tr.v_mps[-1, 1] == 0.0
    v = tr.v_mps[k0, 1]
    t_r, t_b, tau = 1.5, 0.7, vehicle.brake_lag_s
    closed = v * t_r + stopping_distance_m(v, b, t_b, tau) + v * DT / 2
    stopped = tr.x_m[-1, 1] - tr.x_m[k0, 1]
    if vehicle is NO_ROAD_LOAD:
        assert stopped == pytest.approx(closed, abs=0.05)
    else:
        c = road_load_n(v, 0.0, vehicle) / vehicle.equivalent_mass_kg
        t_stop = t_r + v / b + t_b / 2 + tau
        assert closed - c * t_stop**2 / 2 <= stopped <= closed + 0.05
        assert stopped < closed - 0.5  # (the road load is there)


def test_the_aeb_stages_at_its_ttc_thresholds_and_lowers_the_impact_speed() -> None:
    """A dead agent's car at 25 m/s, 27 m behind a leader that brakes at 6 m/s^2, with a
    driver who never reacts: its AEB warns, brakes partially at 4 m/s^2 and fully at the tyre
    limit, each at the first radar scan whose TTC (gap / closing speed, from the trace) is
    within its threshold (2.6, 1.6, 0.6 s). It does not stop short here, but hits at a speed
    well below the one without AEB."""
    never = msgspec.structs.replace(TAKEOVER, driver=DriverParams(reaction_s=100.0))
    off = msgspec.structs.replace(never, aeb=AebParams(enabled=False))
    with_aeb = killed_behind(6.0, KILL_S + 0.05, takeover=never)
    without = killed_behind(6.0, KILL_S + 0.05, takeover=off)
    tr = with_aeb.trace
    assert tr is not None and not events_of(without, "aeb")
    stages = events_of(with_aeb, "aeb")
    assert [e.detail for e in stages] == [
        "warning", "partial braking (4.0 m/s^2)", "full braking (9.5 m/s^2)",
    ]  # fmt: skip
    closing = tr.v_mps[:, 1] - tr.v_mps[:, 0]
    ttc = np.where(closing > 0.0, tr.gap_m[:, 1] / np.where(closing > 0.0, closing, 1.0), math.inf)
    period = round(0.05 / DT)
    for e, threshold in zip(stages, (2.6, 1.6, 0.6), strict=True):
        k = step(e)
        assert k % period == 0  # (at a scan of the radar)
        assert e.ttc_s == pytest.approx(ttc[k], abs=1e-4)
        assert ttc[k] <= threshold < ttc[k - period]
    k_partial, k_full = step(stages[1]), step(stages[2])
    assert np.all(tr.brake_mps2[step(stages[0]) : k_partial, 1] == 0.0)
    assert np.all(tr.brake_mps2[k_partial:k_full, 1] == 4.0)
    assert np.all(tr.brake_mps2[k_full:, 1] == FUSION.max_brake_decel_mps2)
    s, s_off = summarize(with_aeb), summarize(without)
    assert s.collision and s_off.collision
    assert s.collision_speed_mps < 0.8 * s_off.collision_speed_mps
    # The summary's impact speed is the closing speed at the step the bumpers met.
    assert s.collision_speed_mps == closing[-1]


def test_the_aeb_stage_escalates_holds_and_lets_go() -> None:
    """The stage is the deepest threshold TTC has reached, kept while TTC stays within the
    warning's threshold, off above it; from off it engages only between 30 and 200 km/h."""
    p = AebParams()
    fast = 20.0
    assert aeb_stage(AEB_OFF, 3.0, fast, p) == AEB_OFF
    assert aeb_stage(AEB_OFF, 2.5, fast, p) == AEB_WARNING
    assert aeb_stage(AEB_OFF, 1.5, fast, p) == AEB_PARTIAL
    assert aeb_stage(AEB_OFF, 0.5, fast, p) == AEB_FULL  # (straight to full)
    assert aeb_stage(AEB_FULL, 2.0, fast, p) == AEB_FULL  # (no easing off while threatened)
    assert aeb_stage(AEB_FULL, 2.61, fast, p) == AEB_OFF
    assert aeb_stage(AEB_PARTIAL, math.inf, fast, p) == AEB_OFF  # (nothing closes in)
    slow = 29.0 / 3.6
    assert aeb_stage(AEB_OFF, 0.5, slow, p) == AEB_OFF
    assert aeb_stage(AEB_PARTIAL, 0.5, slow, p) == AEB_FULL  # (engaged: on to the stop)
    assert aeb_stage(AEB_OFF, 0.5, 201.0 / 3.6, p) == AEB_OFF
    assert aeb_stage(AEB_OFF, 0.5, fast, AebParams(enabled=False)) == AEB_OFF
    with pytest.raises(ValueError, match="thresholds"):
        AebParams(partial_ttc_s=3.0)


def test_a_timed_out_kit_stays_disabled() -> None:
    """A kit that timed out is disabled until the driver re-enables it: a command that comes
    afterwards moves nothing."""
    cfg = sim_config(vehicles=3)
    world = World(cfg, Scenario("cruise", BrakingLeader(V0, 8.0, 1e9), 1.0, V0))
    k = world.kit_timeout_steps + 1
    world.command(1, 0, 0.2, 0.0)
    world.command(2, k - 1, 0.2, 0.0)
    world.sense(k)  # vehicle 1's last command was 110 ms ago, vehicle 2's 10 ms
    assert list(world.takeovers) == [1]
    assert (world.cmd_thr[1], world.cmd_brk[1]) == (0.0, 0.0)  # (the driver has not reacted)
    world.command(1, k, 0.5, 2.0)
    world.command(2, k, 0.5, 2.0)
    assert (world.cmd_thr[1], world.cmd_brk[1]) == (0.0, 0.0)
    assert (world.cmd_thr[2], world.cmd_brk[2]) == (0.5, 2.0)
    assert [e.kind for e in world.events] == ["takeover"]


def test_the_aeb_sees_only_as_far_as_its_radar() -> None:
    """The AEB's object is the vehicle ahead within the radar's range (174 m), not beyond."""
    cfg = sim_config(vehicles=2)
    world = World(cfg, Scenario("cruise", BrakingLeader(V0, 8.0, 1e9), 1.0, V0))
    world.v[:] = [10.0, 30.0]
    for gap, seen in ((173.0, True), (175.0, False)):
        world.x[:] = [0.0, -gap - world.lengths[0]]
        assert world._aeb_ttc(1) == (pytest.approx(gap / 20.0) if seen else math.inf)


def test_the_kits_own_watchdog_brake_acts_from_the_hand_back() -> None:
    """``kit_brake_mps2``: the kit's own brake on its time-out, from the hand-back on, under
    the driver's once it is larger."""
    kit = msgspec.structs.replace(TAKEOVER, kit_brake_mps2=3.0)
    r = killed_behind(takeover=kit)
    tr = r.trace
    assert tr is not None
    k0 = hand_back_step(r)
    assert tr.brake_mps2[k0 - 1, 1] != 3.0
    ramp_at_3 = k0 + round((1.5 + 0.7 * 3.0 / FUSION.max_brake_decel_mps2) / DT)
    assert np.all(tr.brake_mps2[k0:ramp_at_3, 1] == 3.0)
    assert tr.brake_mps2[ramp_at_3 + 1, 1] > 3.0
