"""What the agent checks of each CAN frame before it believes a signal in it, as a production
ECU does at its bus boundary (the checks of AUTOSAR's end-to-end protection that this DBC's
frames allow):

- **length**: the frame's data length is the DBC's for its id (a frame cut short or padded is
  not the one the DBC describes);
- **range**: each signal the agent uses within what its sensor can report (``LIMITS``: tighter
  than what the DBC's bits can carry);
- **counter**: the ESR track's 1-bit rolling count alternates from one scan to the next in the
  same slot (the simulator toggles it every scan, as the radar does); the simulator's clock
  tick only moves forward (lockstep);
- **sim_clock**: the simulator's clock frames (``can_io.SIM_CLOCK``, ``SIM_PMM``) are believed
  only by an agent that follows them (``clock_frames``: lockstep, which only the simulator's
  signed run configuration can ask for). On any other bus they are some node's frames that no
  car carries: a rogue node must not start, pace or stop the agent with them.

What passes goes on to the checks across time and sensors (``plausibility``,
``perception.TrackTable``), which see what a well-formed lie cannot hide. Rejections are
counted by reason; frames with ids the agent does not read are ignored, not counted.
"""

from __future__ import annotations

from typing import Any

from platoon.agent import can_io
from platoon.agent.protocol import READY_TICK

REASONS = ("length", "range", "counter", "sim_clock")

# Per frame id, per signal: the physical range the sensor can report (SI but SPEED, in km/h).
_RADAR = {
    # The ESR's widest field of view (mid range, +-45 deg; facts.md); its range rate spans
    # +-81.91 m/s in the DBC, a closing speed beyond 70 m/s (250 km/h) is no road's.
    "TRACK_ANGLE": (-45.0, 45.0),
    "TRACK_RANGE_RATE": (-70.0, 70.0),
}
_LANE_A = {"C0": (-5.0, 5.0), "C2": (-0.01, 0.01)}
_LANE_B = {"C1": (-0.5, 0.5)}
LIMITS: dict[int, dict[str, tuple[float, float]]] = {
    # No car of the platoon reaches 300 km/h (the DBC carries up to 655 km/h).
    can_io.STEERING_REPORT: {"SPEED": (0.0, 300.0)},
    # 1.5 g: beyond what tyres can transmit on a road (mu about 1.0-1.2); the DBC carries +-327.
    can_io.ACCEL: {"ACCEL_X": (-15.0, 15.0)},
    **{can_io.RADAR_FIRST + i: _RADAR for i in range(can_io.RADAR_TRACKS)},
    # The own lane's boundary lies within a lane's width of the camera (a 5 m lane, a car at
    # its edge), turns no tighter than a 50 m radius (C2 = 1/(2R)), and heads within 0.5 rad of
    # the car (more would be no lane it drives along).
    # 1 rad/s: a car at 5 m/s on a 5 m radius; faster, the tyres cannot turn it harder (the
    # DBC carries 6.5 rad/s).
    can_io.GYRO: {"GYRO_YAW": (-1.0, 1.0)},
    # The HMI's request: one of the maneuvers and places it has.
    can_io.DRIVER_REQUEST: {
        "KIND": (0, len(can_io.REQUEST_KINDS) - 1),
        "WHERE": (0, len(can_io.REQUEST_WHERE) - 1),
    },
    **{f: _LANE_A for f in (can_io.LANE_LEFT_A, can_io.LANE_RIGHT_A)},
    **{f: _LANE_B for f in (can_io.LANE_LEFT_B, can_io.LANE_RIGHT_B)},
}
LANE_FRAMES = (can_io.LANE_LEFT_A, can_io.LANE_LEFT_B, can_io.LANE_RIGHT_A, can_io.LANE_RIGHT_B)
INPUTS = frozenset(
    [can_io.STEERING_REPORT, can_io.ACCEL, can_io.GNSS, can_io.GYRO, can_io.SIM_CLOCK]
    + [can_io.SIM_PMM, can_io.DRIVER_REQUEST]
    + [can_io.RADAR_FIRST + i for i in range(can_io.RADAR_TRACKS)]
    + list(LANE_FRAMES)
)
_RADAR_END = can_io.RADAR_FIRST + can_io.RADAR_TRACKS
SCAN_FRESH_S = 0.075  # 1.5 scans: a slot's previous frame within it was the previous scan's


class FrameGuard:
    """Decodes the frames the agent reads, or rejects them with a reason (module docstring)."""

    def __init__(self, codec: can_io.Codec, clock_frames: bool = False) -> None:
        """``clock_frames``: the agent follows the simulator's clock frames (lockstep); without
        it they are rejected (reason ``sim_clock``) before they are decoded."""
        self._codec = codec
        self._clock_frames = clock_frames
        db = can_io.layout()
        self._length = {fid: db.get_message_by_frame_id(fid).length for fid in INPUTS}
        self.rejected = dict.fromkeys(REASONS, 0)
        self._tick: int | None = None
        self._count: dict[int, tuple[float, int]] = {}  # slot: (time, rolling count)

    def decode(self, fid: int, data: bytes, t_s: float) -> dict[str, Any] | None:
        """The frame's signals if it is one the agent reads and passes; else None."""
        length = self._length.get(fid)
        if length is None:
            return None
        if fid in (can_io.SIM_CLOCK, can_io.SIM_PMM) and not self._clock_frames:
            return self._reject("sim_clock")
        if len(data) != length:
            return self._reject("length")
        d = self._codec.decode(fid, data)
        if d is None:
            return self._reject("length")
        limits = LIMITS.get(fid)
        if limits is not None:
            for name, (lo, hi) in limits.items():
                if not lo <= d[name] <= hi:
                    return self._reject("range")
        if fid == can_io.SIM_CLOCK:
            tick = int(d["TICK"])
            if tick != READY_TICK:
                if self._tick is not None and tick <= self._tick:
                    return self._reject("counter")
                self._tick = tick
        elif can_io.RADAR_FIRST <= fid < _RADAR_END:
            # The next scan's frame of a slot has the count toggled. (Not judged by arrival
            # time: an agent that stalled reads two scans in one cycle, at one time.)
            count = int(d["TRACK_ROLLING_COUNT"])
            prev = self._count.get(fid)
            if prev is not None and t_s - prev[0] <= SCAN_FRESH_S and prev[1] == count:
                return self._reject("counter")
            self._count[fid] = (t_s, count)
        return d

    def _reject(self, reason: str) -> dict[str, Any] | None:
        self.rejected[reason] += 1
        return None
