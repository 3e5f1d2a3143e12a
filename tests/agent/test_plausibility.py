"""What the agent believes of its sensors: each frame checked against the DBC and the sensor's
ranges (``FrameGuard``), readings against time and each other (``InputChecks``), radar tracks
against how objects move (``TrackTable``); a sensor that lies persistently ends in a controlled
stop."""

from __future__ import annotations

import math

import pytest

from platoon.agent import can_io
from platoon.agent.can_guard import FrameGuard
from platoon.agent.perception import RadarTrack, TrackTable
from platoon.agent.plausibility import FAULT_CODES, InputChecks
from platoon.agent.protocol import READY_TICK
from tests.agent.test_core import Drive, core

CODEC = can_io.Codec()
TRACK = can_io.RADAR_FIRST


def track_frame(range_m: float, count: int, angle: float = 0.0, rate: float = 0.0) -> bytes:
    return CODEC.encode(
        TRACK,
        {"TRACK_STATUS": 3, "TRACK_RANGE": range_m, "TRACK_ANGLE": angle,
         "TRACK_RANGE_RATE": rate, "TRACK_ROLLING_COUNT": count},
    )  # fmt: skip


def test_frames_of_the_wrong_length_or_out_of_the_sensors_range_are_rejected() -> None:
    g = FrameGuard(CODEC)
    speed = CODEC.encode(can_io.STEERING_REPORT, {"SPEED": 72.0})
    assert g.decode(can_io.STEERING_REPORT, speed, 0.0) == pytest.approx({"SPEED": 72.0})
    assert g.decode(can_io.STEERING_REPORT, speed[:7], 0.0) is None
    assert g.decode(can_io.STEERING_REPORT, speed + b"\x00", 0.0) is None
    fast = CODEC.encode(can_io.STEERING_REPORT, {"SPEED": 400.0})  # the DBC carries 655 km/h
    assert g.decode(can_io.STEERING_REPORT, fast, 0.0) is None
    hard = CODEC.encode(can_io.ACCEL, {"ACCEL_X": -20.0})
    assert g.decode(can_io.ACCEL, hard, 0.0) is None
    assert g.decode(TRACK, track_frame(30.0, 0, angle=50.0), 0.0) is None  # outside +-45 deg
    assert g.rejected == {"length": 2, "range": 3, "counter": 0, "sim_clock": 0}
    # Ids the agent does not read (its own commands, another node's reports): not its business.
    cmd = CODEC.encode(can_io.BRAKE_CMD, {"PCMD": 1.0})
    assert g.decode(can_io.BRAKE_CMD, cmd[:3], 0.0) is None
    assert sum(g.rejected.values()) == 5


def test_lane_lines_no_lane_could_have_are_rejected() -> None:
    g = FrameGuard(CODEC)
    a = {"LANE_TYPE": 1, "QUALITY": 3, "C0": 1.7, "C2": 0.002, "C3": 0.0}
    assert g.decode(can_io.LANE_LEFT_A, CODEC.encode(can_io.LANE_LEFT_A, a), 0.0) is not None
    far = CODEC.encode(can_io.LANE_RIGHT_A, {**a, "C0": -20.0})  # 20 m from the camera
    tight = CODEC.encode(can_io.LANE_LEFT_A, {**a, "C2": 0.02})  # a 25 m radius
    across = CODEC.encode(can_io.LANE_LEFT_B, {"C1": 1.0, "VIEW_RANGE": 60.0})  # 57 deg off
    assert [g.decode(f, d, 0.0) for f, d in ((can_io.LANE_RIGHT_A, far),
            (can_io.LANE_LEFT_A, tight), (can_io.LANE_LEFT_B, across))] == [None] * 3  # fmt: skip
    assert g.rejected["range"] == 3


def test_a_tracks_rolling_count_toggles_a_scan_apart() -> None:
    g = FrameGuard(CODEC)
    assert g.decode(TRACK, track_frame(30.0, 0), 0.00) is not None
    assert g.decode(TRACK, track_frame(30.0, 0), 0.05) is None  # the count did not toggle
    assert g.decode(TRACK, track_frame(30.0, 1), 0.05) is not None
    assert g.decode(TRACK, track_frame(30.0, 0), 0.05) is not None  # two scans in one cycle
    assert g.decode(TRACK, track_frame(30.0, 0), 0.20) is not None  # after a gap: any count
    assert g.rejected["counter"] == 1


def test_the_lockstep_clock_only_moves_forward() -> None:
    g = FrameGuard(CODEC, clock_frames=True)

    def tick(k: int) -> object:
        return g.decode(can_io.SIM_CLOCK, CODEC.encode(can_io.SIM_CLOCK, {"TICK": k}), 0.0)

    assert tick(5) is not None and tick(6) is not None
    assert tick(6) is None and tick(3) is None
    assert tick(READY_TICK) is not None  # the stop frame, whenever it comes
    assert g.rejected["counter"] == 2


def test_a_clock_frame_is_rejected_by_an_agent_that_does_not_follow_one() -> None:
    """Outside lockstep (a car, a real-time run) the simulator's clock frame is some node's:
    rejected and counted, the stop tick too, whatever its bytes."""
    g = FrameGuard(CODEC)
    for k in (0, 7, READY_TICK):
        assert g.decode(can_io.SIM_CLOCK, CODEC.encode(can_io.SIM_CLOCK, {"TICK": k}), 0.0) is None
    assert g.decode(can_io.SIM_CLOCK, b"\x00", 0.0) is None  # (not even its length is read)
    assert g.rejected == {"length": 0, "range": 0, "counter": 0, "sim_clock": 4}


def test_a_new_object_is_confirmed_by_a_second_scan_and_a_lone_jump_is_not_believed() -> None:
    tt = TrackTable(0.05)
    t = 0.0

    def scan(*tracks: RadarTrack) -> list[float]:
        return [tr.range_m for tr in tt.scan(t, list(tracks))]

    assert scan(RadarTrack(30.0, 0.0, -1.0, 1)) == []  # seen once
    t += 0.05
    assert scan(RadarTrack(29.95, 0.0, -1.0, 3)) == [29.95]  # moved as it should: confirmed
    t += 0.05
    # One scan 8 m off (and a stranger in slot 7, seen once): neither is believed.
    assert scan(RadarTrack(21.9, 0.0, -1.0, 3), RadarTrack(12.0, 0.0, 0.0, 1, slot=7)) == []
    assert tt.jumps == 1
    t += 0.05
    assert scan(RadarTrack(29.85, 0.0, -1.0, 3)) == [29.85]  # the object, as predicted
    t += 0.05
    assert scan(RadarTrack(21.0, 0.0, -1.0, 3)) == []
    t += 0.05
    assert scan(RadarTrack(20.95, 0.0, -1.0, 3)) == [20.95]  # two scans agree: another object
    assert tt.jumps == 3


def test_a_formed_start_takes_the_first_scan_as_it_is() -> None:
    tt = TrackTable(0.05, formed=True)
    assert [tr.range_m for tr in tt.scan(0.0, [RadarTrack(14.0, 0.0, 0.0, 3)])] == [14.0]
    assert tt.scan(0.01, [RadarTrack(9.0, 0.0, 0.0, 1, slot=3)]) == []  # only the first scan
    # A NONE frame (true, or forged on the bus) frees the slot: what comes there next is new,
    # confirmed by two scans however formed the start was ...
    assert tt.scan(0.05, [RadarTrack(0.0, 0.0, 0.0, 0), RadarTrack(0.0, 0.0, 0.0, 0, slot=3)]) == []
    assert tt.scan(0.06, [RadarTrack(24.0, 0.0, -38.0, 1)]) == []
    # ... but the object it said gone, going on as it moved, goes on confirmed (a lone forged
    # NONE does not drop the target).
    tt = TrackTable(0.05, formed=True)
    assert len(tt.scan(0.0, [RadarTrack(14.0, 0.0, 0.0, 3)])) == 1
    assert tt.scan(0.02, [RadarTrack(0.0, 0.0, 0.0, 0)]) == []
    assert [tr.range_m for tr in tt.scan(0.05, [RadarTrack(14.0, 0.0, 0.0, 3)])] == [14.0]
    assert tt.jumps == 0


def test_readings_that_leap_are_rejected_and_a_real_step_passes_a_cycle_late() -> None:
    c = InputChecks(0.01, 0.05)
    assert c.speed(20.0, 20.0) == 20.0
    assert math.isnan(c.speed(31.0, 20.01))  # 11 m/s in 10 ms
    assert c.speed(20.02, 20.02) == 20.02
    assert c.accel(-0.5) == -0.5
    assert math.isnan(c.accel(9.0))
    assert c.accel(-0.4) == -0.4
    assert math.isnan(c.accel(4.0))  # a real step ...
    assert c.accel(4.05) == 4.05  # ... agrees with itself the next cycle
    assert c.position(100.0, 20.0) == 100.0
    assert c.position(3000.0, 20.0) == pytest.approx(100.2)  # a GNSS fix 2.9 km away: predicted
    assert c.position(100.4, 20.0) == 100.4
    assert c.position(109.0, 20.0) == pytest.approx(100.6)  # a re-acquired fix 8.6 m off ...
    assert c.position(109.2, 20.0) == 109.2  # ... that stays: taken
    assert c.rejected == {"speed_jump": 1, "accel_jump": 2, "position_jump": 2, "track_jump": 0}
    assert c.fault is None


def test_a_car_that_stops_ends_its_deceleration_at_once() -> None:
    c = InputChecks(0.01, 0.05)
    c.speed(0.3, 0.3)
    assert c.accel(-2.9) == -2.9
    assert c.accel(0.0) == 0.0  # wheels stopped: the -2.9 m/s^2 ends in one cycle
    assert c.rejected["accel_jump"] == 0


@pytest.mark.parametrize("sensor", ["wheel-speed", "accelerometer", "radar"])
def test_a_sensor_that_lies_persistently_latches_its_fault(sensor: str) -> None:
    c = InputChecks(0.01, 0.05)
    for k in range(200):  # 2 s, two readings in three wild (and never like each other)
        bad = k % 3 != 0
        wild = 15.0 if k % 2 else -15.0
        if sensor == "wheel-speed":
            c.speed(20.0 + (wild if bad else 0.0), 20.0)
        elif sensor == "accelerometer":
            c.accel(wild / 2.0 if bad else 0.0)
        elif k % 5 == 0:
            c.radar_scan(1 if bad else 0)
    assert c.fault == sensor


def test_a_wheel_speed_the_accelerometer_cannot_explain_is_an_ego_motion_fault() -> None:
    c = InputChecks(0.01, 0.05)
    c.ego_bias(0.3)
    assert c.fault is None
    c.ego_bias(1.2)  # a 12 % grade, or one of the two sensors lies
    assert c.fault == "ego-motion"


def test_a_faulted_agent_brings_its_car_to_a_controlled_stop() -> None:
    """Wheel speeds that leap in two cycles of three: the fault latches and the car brakes at
    the safe-stop deceleration, saying so in every cycle's output."""
    d = Drive(core(1, formed_start=True))
    d.run(0.5)
    f = d.follower
    outs = []
    for k in range(d.k, d.k + 100):
        v = 20.0 + ((15.0 if k % 2 else -15.0) if k % 3 else 0.0)
        if k % 5 == 0:  # the radar goes on reporting the car ahead (14 m)
            f.on_radar(k * 0.01, [RadarTrack(14.0, 0.0, 0.0, can_io.TRACK_UPDATED)])
        outs.append(f.step(k, v, 0.0, 20.0 * k * 0.01 - 4.87 - 14.0))
    assert f.checks.fault == "wheel-speed"
    last = outs[-1]
    assert last.mode == "safe-stop" and last.fault == FAULT_CODES["wheel-speed"]
    assert last.throttle == 0.0 and last.brake_mps2 == pytest.approx(3.0)
    assert outs[0].fault == 0


def test_a_radar_silent_for_three_scans_is_a_fault() -> None:
    """No scan for more than ``radar_timeout_s`` (three 50 ms scans) after the last one: the
    fault radar-silent, a controlled stop; up to it, nothing (the tracker coasts)."""
    d = Drive(core(1, formed_start=True))
    d.run(0.5)
    f = d.follower
    t_last = f._t_radar
    assert t_last is not None
    k0 = d.k
    for k in range(k0, k0 + 30):
        out = f.step(k, 20.0, 0.0, 20.0 * k * 0.01 - 4.87 - 14.0)
        silent = k * 0.01 - t_last > f.cfg.radar_timeout_s + 1e-9
        assert (f.checks.fault == "radar-silent") == silent, k
    assert out.mode == "safe-stop" and out.fault == FAULT_CODES["radar-silent"]
