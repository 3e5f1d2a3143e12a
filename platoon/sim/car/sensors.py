"""The simulated car's sensors: true state in, what its CAN bus carries out.

Two steps, kept apart:

1. ``CarSensors`` turns ground truth into what a real sensor reports, in physical units: noise,
   bias, the coarse wheel speed of a tone ring at low speed (``SensorParams``, with sources);
2. the DBC quantises it (``speed_mps``, ``accel_mps2``, ``position_m``, ``radar_track``...):
   the in-process simulator applies ``quantize`` directly, the process backend encodes frames
   that the agent decodes to the same numbers (``quantize`` is exact for a trip through the
   codec; tests hold the two equal).

``sensors = "noisy"`` (the default) applies both, ``"can"`` only the quantisation (noise-free
sensors behind a CAN bus), ``"ideal"`` neither (in-process only: ground truth every step, to
study the control law apart from its sensors).

The noise is a pure function of (seed, vehicle, sensor, step): normals drawn in blocks of
steps from a generator keyed on all four, so both backends, whatever order they read in, give
the agents the same numbers.

Radar: one ESR-like scan every 50 ms with the predecessor as an updated track while it is
within 204.7 m (the track frame's range); the perception issue adds the other objects.
"""

from __future__ import annotations

import math
from typing import Annotated

import msgspec
import numpy as np

from platoon.agent.can_io import (
    ACCEL,
    AGENT_LINK,
    BRAKE_CMD,
    GNSS,
    GYRO,
    HEARTBEAT,
    KMH_PER_MPS,
    LANE_LEFT_A,
    LANE_LEFT_B,
    RADAR_FIRST,
    STEERING_REPORT,
    THROTTLE_CMD,
    TRACK_UPDATED,
    quantizer,
)
from platoon.agent.core import LinkReport
from platoon.agent.perception import LaneLine, RadarTrack
from platoon.units import G_MPS2

RADAR_PERIOD_S = 0.05  # ESR scan period (facts.md)
RADAR_MAX_RANGE_M = 204.7

NonNeg = Annotated[float, msgspec.Meta(ge=0.0)]


class SensorParams(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Sensor errors (``shared/reference/facts.md``, "Sensors: noise and limits"). A
    datasheet's "accuracy +-X" is read as a 2-sigma (95 %) bound: sigma = X / 2."""

    # Delphi ESR 2.5: mid-range beam (1-60 m) range accuracy +-0.25 m, long range +-0.5 m;
    # range rate +-0.12 m/s; angle +-1.0 deg mid range, +-0.5 deg long range.
    radar_mid_range_m: NonNeg = 60.0
    radar_range_sigma_mid_m: NonNeg = 0.125
    radar_range_sigma_long_m: NonNeg = 0.25
    radar_range_rate_sigma_mps: NonNeg = 0.06
    radar_angle_sigma_mid_deg: NonNeg = 0.5
    radar_angle_sigma_long_deg: NonNeg = 0.25
    # Longitudinal MEMS accelerometer (airbag/ESC grade): white noise 0.01-0.05 m/s^2 at
    # 100 Hz (the middle taken), bias of order 0.05 m/s^2 (one draw per car, held for the run);
    # it also reads the grade, g sin(theta).
    accel_noise_sigma_mps2: NonNeg = 0.03
    accel_bias_sigma_mps2: NonNeg = 0.05
    # Vehicle speed from the wheels' tone rings (the kit's 0x065 report, 0.01 km/h steps).
    # Edge-timing jitter, relative: an assumed 0.1 % (0.02 m/s at 72 km/h), and at least the
    # report's resolution (0.003 m/s). Below 1 m/s too few edges arrive per report: the speed
    # moves in 0.1 m/s steps and reads 0 below half a step (facts.md: "coarse below about
    # 1 m/s").
    wheel_speed_sigma_rel: NonNeg = 0.001
    wheel_speed_sigma_min_mps: NonNeg = 0.003
    wheel_speed_coarse_below_mps: NonNeg = 1.0
    wheel_speed_coarse_step_mps: NonNeg = 0.1
    # GNSS (no RTK): most of a receiver's error (satellite orbits and clocks, the atmosphere)
    # is common to receivers a few hundred metres apart (what differential GNSS exploits):
    # 1.5 m shared by every car of the run, 0.3 m of its own per car (multipath, receiver),
    # both held for the run, plus 0.1 m of noise per fix.
    gnss_common_sigma_m: NonNeg = 1.5
    gnss_bias_sigma_m: NonNeg = 0.3
    gnss_noise_sigma_m: NonNeg = 0.1


_BLOCK_BITS = 10
_BLOCK = 1 << _BLOCK_BITS  # steps of normals drawn at once (1024)
_IN_BLOCK = _BLOCK - 1
# Stream ids (the third element of a generator's key).
_SPEED, _ACCEL, _GNSS, _RANGE, _RATE, _ANGLE, _BIAS = range(7)
_COMMON = 0xFFFF_FFFF  # the "vehicle" of errors every car shares


class NoiseStream:
    """Standard normals n(k), k = 0, 1, ..., a pure function of (seed, vehicle, stream, k)."""

    __slots__ = ("_block", "_key", "_values")

    def __init__(self, seed: int, vehicle: int, stream: int) -> None:
        self._key = (seed & 0xFFFF_FFFF, vehicle, stream)
        self._block = -1
        self._values: list[float] = []

    def __call__(self, k: int) -> float:
        block = k >> _BLOCK_BITS  # divmod(k, 1024) for any int, without a call per reading
        if block != self._block:
            rng = np.random.default_rng([*self._key, block])
            self._values = rng.standard_normal(_BLOCK).tolist()
            self._block = block
        return self._values[k & _IN_BLOCK]

    def block(self, k: int) -> list[float]:
        """The block of normals that holds n(k): n(k) is ``block(k)[k & 1023]``."""
        self(k)
        return self._values


class CarSensors:
    """What one car's sensors report at step k (physical units, before the DBC)."""

    __slots__ = (
        "_accel",
        "_accel_bias",
        "_angle",
        "_block",
        "_coarse_below",
        "_coarse_step",
        "_gnss",
        "_gnss_bias",
        "_n_accel",
        "_n_angle",
        "_n_gnss",
        "_n_range",
        "_n_rate",
        "_n_speed",
        "_noisy",
        "_p",
        "_radar_block",
        "_range",
        "_rate",
        "_sigma_a",
        "_sigma_min",
        "_sigma_rel",
        "_sigma_x",
        "_speed",
    )

    def __init__(self, params: SensorParams, seed: int, vehicle: int, noisy: bool) -> None:
        self._p = params
        self._noisy = noisy
        self._speed = NoiseStream(seed, vehicle, _SPEED)
        self._accel = NoiseStream(seed, vehicle, _ACCEL)
        self._gnss = NoiseStream(seed, vehicle, _GNSS)
        self._range = NoiseStream(seed, vehicle, _RANGE)
        self._rate = NoiseStream(seed, vehicle, _RATE)
        self._angle = NoiseStream(seed, vehicle, _ANGLE)
        bias = NoiseStream(seed, vehicle, _BIAS)
        common = NoiseStream(seed, _COMMON, _BIAS)  # the same stream for every car
        self._accel_bias = params.accel_bias_sigma_mps2 * bias(0) if noisy else 0.0
        self._gnss_bias = (
            params.gnss_bias_sigma_m * bias(1) + params.gnss_common_sigma_m * common(0)
            if noisy
            else 0.0
        )
        # ``read``'s copies: the parameters, and the current block of each stream's normals.
        self._sigma_rel = params.wheel_speed_sigma_rel
        self._sigma_min = params.wheel_speed_sigma_min_mps
        self._coarse_below = params.wheel_speed_coarse_below_mps
        self._coarse_step = params.wheel_speed_coarse_step_mps
        self._sigma_a = params.accel_noise_sigma_mps2
        self._sigma_x = params.gnss_noise_sigma_m
        self._block = -1
        self._n_speed: list[float] = []
        self._n_accel: list[float] = []
        self._n_gnss: list[float] = []
        self._radar_block = -1  # (``radar``'s, likewise)
        self._n_range: list[float] = []
        self._n_angle: list[float] = []
        self._n_rate: list[float] = []

    @property
    def accel_bias_mps2(self) -> float:
        return self._accel_bias

    def read(
        self, k: int, v_mps: float, a_mps2: float, grade_rad: float, x_m: float
    ) -> tuple[float, float, float]:
        """(``speed_mps``, ``accel_mps2``, ``position_m``) at step k in one call, the same
        numbers (the world reads all three of every car at every step)."""
        if not self._noisy:
            return v_mps, a_mps2, x_m
        j = k & _IN_BLOCK
        if k >> _BLOCK_BITS != self._block:
            self._block = k >> _BLOCK_BITS
            self._n_speed = self._speed.block(k)
            self._n_accel = self._accel.block(k)
            self._n_gnss = self._gnss.block(k)
        sigma = self._sigma_rel * abs(v_mps)
        if sigma < self._sigma_min:
            sigma = self._sigma_min
        v = v_mps + sigma * self._n_speed[j]
        if v < self._coarse_below:
            step = self._coarse_step
            v = round(v / step) * step if v > 0.5 * step else 0.0
        grade = G_MPS2 * math.sin(grade_rad) if grade_rad else 0.0
        return (
            v if v > 0.0 else 0.0,
            a_mps2 + grade + self._accel_bias + self._sigma_a * self._n_accel[j],
            x_m + self._gnss_bias + self._sigma_x * self._n_gnss[j],
        )

    def speed_mps(self, k: int, v_mps: float) -> float:
        if not self._noisy:
            return v_mps
        p = self._p
        sigma = p.wheel_speed_sigma_rel * abs(v_mps)
        if sigma < p.wheel_speed_sigma_min_mps:
            sigma = p.wheel_speed_sigma_min_mps
        v = v_mps + sigma * self._speed(k)
        if v < p.wheel_speed_coarse_below_mps:
            step = p.wheel_speed_coarse_step_mps
            v = round(v / step) * step if v > 0.5 * step else 0.0
        return v if v > 0.0 else 0.0

    def accel_mps2(self, k: int, a_mps2: float, grade_rad: float = 0.0) -> float:
        if not self._noisy:
            return a_mps2
        p = self._p
        grade = G_MPS2 * math.sin(grade_rad) if grade_rad else 0.0
        return a_mps2 + grade + self._accel_bias + p.accel_noise_sigma_mps2 * self._accel(k)

    def position_m(self, k: int, x_m: float) -> float:
        if not self._noisy:
            return x_m
        return x_m + self._gnss_bias + self._p.gnss_noise_sigma_m * self._gnss(k)

    def radar(self, k: int, gap_m: float, range_rate_mps: float) -> RadarTrack | None:
        """The predecessor as one radar track (straight ahead on a straight road), or None out
        of range."""
        if not 0.0 <= gap_m <= RADAR_MAX_RANGE_M:
            return None
        if not self._noisy:
            return RadarTrack(gap_m, 0.0, range_rate_mps, TRACK_UPDATED)
        p = self._p
        j = k & _IN_BLOCK
        if k >> _BLOCK_BITS != self._radar_block:
            self._radar_block = k >> _BLOCK_BITS
            self._n_range = self._range.block(k)
            self._n_angle = self._angle.block(k)
            self._n_rate = self._rate.block(k)
        mid = gap_m <= p.radar_mid_range_m
        r = (
            gap_m
            + (p.radar_range_sigma_mid_m if mid else p.radar_range_sigma_long_m) * self._n_range[j]
        )
        angle = (
            p.radar_angle_sigma_mid_deg if mid else p.radar_angle_sigma_long_deg
        ) * self._n_angle[j]
        rate = range_rate_mps + p.radar_range_rate_sigma_mps * self._n_rate[j]
        return RadarTrack(max(r, 0.0), angle, rate, TRACK_UPDATED)


# -- the DBC's quantisation: what a value reads as after a trip through its frame -----------
speed_mps = quantizer(STEERING_REPORT, "SPEED", KMH_PER_MPS)
accel_mps2 = quantizer(ACCEL, "ACCEL_X")
position_m = quantizer(GNSS, "POS_X")
throttle_cmd = quantizer(THROTTLE_CMD, "PCMD")
brake_cmd = quantizer(BRAKE_CMD, "PCMD")
a_des_report = quantizer(HEARTBEAT, "A_DES")
_link_headway = quantizer(AGENT_LINK, "HEADWAY")
_link_delay = quantizer(AGENT_LINK, "DELAY")


def link_report(rep: LinkReport) -> LinkReport:
    """An agent's link report as its AgentLink frame carries it."""
    return LinkReport(
        _link_headway(rep.headway_s), _link_delay(rep.delay_s), rep.reason, rep.emergency,
        rep.move, rep.bound,
    )  # fmt: skip


_range = quantizer(RADAR_FIRST, "TRACK_RANGE")
_angle = quantizer(RADAR_FIRST, "TRACK_ANGLE")
_rate = quantizer(RADAR_FIRST, "TRACK_RANGE_RATE")
_racc = quantizer(RADAR_FIRST, "TRACK_RANGE_ACCEL")
yaw_rate = quantizer(GYRO, "GYRO_YAW")
_c0 = quantizer(LANE_LEFT_A, "C0")
_c1 = quantizer(LANE_LEFT_B, "C1")
_c2 = quantizer(LANE_LEFT_A, "C2")
_c3 = quantizer(LANE_LEFT_A, "C3")
_view = quantizer(LANE_LEFT_B, "VIEW_RANGE")


def radar_track(track: RadarTrack | None) -> RadarTrack | None:
    if track is None:
        return None
    return RadarTrack(
        _range(track.range_m), _angle(track.angle_deg), _rate(track.range_rate_mps), track.status,
        track.slot, _racc(track.range_accel_mps2),
    )  # fmt: skip


def lane_line(line: LaneLine) -> LaneLine:
    """A lane line after a trip through the camera's frames (left and right share a layout)."""
    return LaneLine(
        _c0(line.c0), _c1(line.c1), _c2(line.c2), _c3(line.c3), line.quality,
        _view(line.view_range_m),
    )  # fmt: skip
