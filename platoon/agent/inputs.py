"""The car's frames as the agent reads them: each one, if the guard passes it, folded into the
sensor state, which each control cycle hands to the core.

The state also says when each of the car's own sensors last reported (a frame the guard
passed): the agent starts once they have (``reported``), and one that falls silent for longer
than its period allows (``silent``) is a fault.

Shared by the live agent (``platoon.agent.main``) and the offline replay of a recorded log
(``platoon.agent.offline``), so that a log replayed chooses what the agent chose from it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from platoon.agent import can_io
from platoon.agent.can_guard import FrameGuard
from platoon.agent.core import AgentCore
from platoon.agent.perception import LaneLine, RadarTrack


@dataclass
class Sensors:
    v_mps: float = 0.0
    a_mps2: float = 0.0
    x_m: float = 0.0
    tracks: dict[int, RadarTrack] = field(default_factory=dict)
    scan: bool = False
    yaw_rate_radps: float | None = None  # the newest gyro reading (None: none yet)
    lane_a: dict[int, dict[str, Any]] = field(default_factory=dict)  # part A by side (0 left)
    lanes: tuple[LaneLine, LaneLine] | None = None  # a camera frame's pair, until folded in
    _left: LaneLine | None = None
    # When each sensor's last frame that passed the guard arrived (the agent's clock), by the
    # names of plausibility.FAULT_CODES: wheel-speed, accelerometer, radar.
    seen_s: dict[str, float] = field(default_factory=dict)
    # The driver's HMI requests since the last cycle (DriverRequest's signals), and, lockstep,
    # how many management messages the simulator says each vehicle has sent (SimPmm).
    driver: list[dict[str, Any]] = field(default_factory=list)
    pmm_sent: dict[int, int] = field(default_factory=dict)

    def reported(self, sensors: tuple[str, ...]) -> bool:
        """Whether every one of ``sensors`` has reported at least once."""
        return all(name in self.seen_s for name in sensors)

    def silent(self, t_s: float, timeouts_s: dict[str, float]) -> tuple[str, ...]:
        """The sensors of ``timeouts_s`` (name: the longest silence its period allows) whose
        last frame is older than that at ``t_s``, or that never reported, in its order."""
        seen = self.seen_s
        return tuple(
            name
            for name, after_s in timeouts_s.items()
            if (last := seen.get(name)) is None or t_s - last > after_s
        )

    def hand_to(self, core: AgentCore, t_s: float) -> list[RadarTrack] | None:
        """Give the core what arrived since the last cycle (gyro, camera, a radar scan, which
        the core's next ``step`` folds in); returns the scan's tracks, if one arrived."""
        if self.yaw_rate_radps is not None:
            core.on_yaw_rate(self.yaw_rate_radps)
        if self.lanes is not None:
            core.on_camera(*self.lanes)
            self.lanes = None
        if not self.scan:
            return None
        scan = list(self.tracks.values())
        core.on_radar(t_s, scan)
        self.tracks.clear()
        self.scan = False
        return scan


def decode_frame(
    guard: FrameGuard, s: Sensors, fid: int, data: bytes, clock_s: float
) -> int | None:
    """Fold one frame, if it passes the guard, into the sensor state ``s``; returns the tick of
    a SimClock frame. The guard judges it at ``clock_s``, the agent's clock (its last cycle's
    time)."""
    d = guard.decode(fid, data, clock_s)
    if d is None:
        return None
    if fid == can_io.STEERING_REPORT:
        s.v_mps = d["SPEED"] / can_io.KMH_PER_MPS
        s.seen_s["wheel-speed"] = clock_s
    elif fid == can_io.ACCEL:
        s.a_mps2 = d["ACCEL_X"]
        s.seen_s["accelerometer"] = clock_s
    elif fid == can_io.GNSS:
        s.x_m = d["POS_X"]
    elif can_io.RADAR_FIRST <= fid < can_io.RADAR_FIRST + can_io.RADAR_TRACKS:
        s.tracks[fid] = RadarTrack(
            d["TRACK_RANGE"], d["TRACK_ANGLE"], d["TRACK_RANGE_RATE"], int(d["TRACK_STATUS"]),
            fid - can_io.RADAR_FIRST,
        )  # fmt: skip
        s.scan = True
        s.seen_s["radar"] = clock_s
    elif fid == can_io.GYRO:
        s.yaw_rate_radps = d["GYRO_YAW"]
    elif fid in (can_io.LANE_LEFT_A, can_io.LANE_RIGHT_A):
        s.lane_a[fid] = d
    elif fid in (can_io.LANE_LEFT_B, can_io.LANE_RIGHT_B):
        a = s.lane_a.pop(fid - 1, None)
        if a is not None:  # a line is its A and B parts (the camera sends A first)
            line = LaneLine(a["C0"], d["C1"], a["C2"], a["C3"], int(a["QUALITY"]), d["VIEW_RANGE"])
            if fid == can_io.LANE_LEFT_B:
                s._left = line
            elif s._left is not None:
                s.lanes, s._left = (s._left, line), None
    elif fid == can_io.SIM_CLOCK:
        return int(d["TICK"])
    elif fid == can_io.DRIVER_REQUEST:
        s.driver.append(d)
    elif fid == can_io.SIM_PMM:
        s.pmm_sent[int(d["SENDER"])] = int(d["PMM_SENT"])
    return None
