"""What the simulated car puts on its CAN bus, as the numbers an agent decodes from it.

The in-process simulator hands these to the agent's core directly; the process backend encodes
the same physical values into frames (``platoon.sim.world``), and the agent decodes them to the
same numbers (``quantize`` is exact for a trip through the codec). Radar: one ESR-like scan
every 50 ms with the predecessor as an updated track, while it is within 204.7 m.
"""

from __future__ import annotations

from platoon.agent.can_io import (
    ACCEL,
    BRAKE_CMD,
    GNSS,
    HEARTBEAT,
    KMH_PER_MPS,
    RADAR_FIRST,
    STEERING_REPORT,
    THROTTLE_CMD,
    TRACK_UPDATED,
    quantize,
)
from platoon.agent.perception import RadarTrack

RADAR_PERIOD_S = 0.05  # ESR scan period (facts.md)
RADAR_MAX_RANGE_M = 204.7


def speed_mps(v: float) -> float:
    return quantize(STEERING_REPORT, "SPEED", v * KMH_PER_MPS) / KMH_PER_MPS


def accel_mps2(a: float) -> float:
    return quantize(ACCEL, "ACCEL_X", a)


def position_m(x: float) -> float:
    return quantize(GNSS, "POS_X", x)


def radar_track(gap_m: float, range_rate_mps: float) -> RadarTrack | None:
    if not 0.0 <= gap_m <= RADAR_MAX_RANGE_M:
        return None
    return RadarTrack(
        quantize(RADAR_FIRST, "TRACK_RANGE", gap_m),
        quantize(RADAR_FIRST, "TRACK_ANGLE", 0.0),
        quantize(RADAR_FIRST, "TRACK_RANGE_RATE", range_rate_mps),
        TRACK_UPDATED,
    )


def throttle_cmd(throttle: float) -> float:
    return quantize(THROTTLE_CMD, "PCMD", throttle)


def brake_cmd(decel_mps2: float) -> float:
    return quantize(BRAKE_CMD, "PCMD", decel_mps2)


def a_des_report(a: float) -> float:
    return quantize(HEARTBEAT, "A_DES", a)
