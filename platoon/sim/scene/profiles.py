"""Leader motion: IDM-driven targets, analytic profiles and replayed speed traces.

Every profile is a kinematic target (the paper's virtual target vehicle): the simulator moves it
exactly as its profile says. ``DrivenLeader`` instead makes the leader one of the platoon's own
cars (the same plant and low-level controller as the followers) driven by a speed-tracking
driver towards a profile (``SimConfig.leader = "driven"``): what a car can do, its power, its
lag and its comfort limits, not what a profile asks. After ``step`` a leader holds the state at
the end of the step and ``accel_mps2``, its true acceleration: the world passes it through the
leader car's accelerometer model (``platoon.sim.car.sensors.CarSensors.accel_mps2``) as it does for
every car, and the leader's agent puts what that sensor reads into its BSM.
"""

from __future__ import annotations

import bisect
import csv
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from platoon.agent.controller import UpperParams, accel_limit_mps2
from platoon.agent.lowlevel import LowLevelController, LowLevelParams
from platoon.errors import InputError
from platoon.sim.car.plant import Plant
from platoon.sim.scene.drivers import IdmParams, idm_accel, speed_tracking_accel
from platoon.vehicle import VehicleParams


class Leader:
    """Base: x_m (front bumper), v_mps, accel_mps2; ``step(t_s, dt_s)`` advances to t + dt."""

    kind = "kinematic"  # the run summary's ``leader``
    x_m: float = 0.0
    v_mps: float = 0.0
    accel_mps2: float = 0.0

    def step(self, t_s: float, dt_s: float) -> None:  # pragma: no cover - interface
        raise NotImplementedError


@dataclass(frozen=True)
class TimedStop:
    """A standing obstacle placed ``ahead_m`` in front of the leader at time ``t_s`` (permanent)."""

    t_s: float
    ahead_m: float


@dataclass(frozen=True)
class RedLight:
    """A stop line at ``x_m`` that turns red when the leader comes within ``visible_m`` of it and
    stays red for ``red_s``; a green light (red_s == 0) is passed without stopping."""

    x_m: float
    red_s: float
    visible_m: float = 100.0


class IdmLeader(Leader):
    """A leader driven by the IDM towards a set-speed schedule, stopping for obstacles.

    The IDM is integrated with the ballistic update (constant acceleration over a step, speed
    floored at zero), as SUMO does for its car-following models.
    """

    def __init__(
        self,
        set_speeds: Sequence[tuple[float, float]],
        stops: Sequence[TimedStop] = (),
        lights: Sequence[RedLight] = (),
        params: IdmParams | None = None,
        speed_changes_at_lights: Sequence[float] = (),
    ) -> None:
        self._speeds = sorted(set_speeds)
        self._stops = sorted(stops, key=lambda s: s.t_s)
        self._lights = sorted(lights, key=lambda light: light.x_m)
        self._light_speeds = list(speed_changes_at_lights)
        self._p = params or IdmParams()
        self._obstacles: list[float] = []  # positions of permanent obstacles
        self._next_stop = 0
        self._next_light = 0
        self._red_until: float | None = None
        self._speed_idx = 0
        self._v0 = self._speeds[0][1]
        self.x_m = 0.0
        self.v_mps = 0.0
        self.accel_mps2 = 0.0

    def _obstacle_gap(self, t_s: float) -> float | None:
        gap: float | None = None
        for x_obs in self._obstacles:
            g = x_obs - self.x_m
            gap = g if gap is None else min(gap, g)
        if self._next_light < len(self._lights):
            light = self._lights[self._next_light]
            if self.x_m > light.x_m:  # passed it: the next light, maybe a new set speed
                if self._next_light < len(self._light_speeds):
                    self._v0 = self._light_speeds[self._next_light]
                self._next_light += 1
                self._red_until = None
            else:
                if self._red_until is None and light.x_m - self.x_m < light.visible_m:
                    self._red_until = t_s + light.red_s
                if self._red_until is not None and t_s < self._red_until:
                    g = light.x_m - self.x_m
                    gap = g if gap is None else min(gap, g)
        return gap

    def step(self, t_s: float, dt_s: float) -> None:
        while (
            self._speed_idx + 1 < len(self._speeds) and self._speeds[self._speed_idx + 1][0] <= t_s
        ):
            self._speed_idx += 1
            self._v0 = self._speeds[self._speed_idx][1]
        while self._next_stop < len(self._stops) and self._stops[self._next_stop].t_s <= t_s:
            self._obstacles.append(self.x_m + self._stops[self._next_stop].ahead_m)
            self._next_stop += 1
        gap = self._obstacle_gap(t_s)
        a = idm_accel(self.v_mps, self._v0, gap, self.v_mps, self._p)
        v1 = self.v_mps + a * dt_s
        if v1 < 0.0:
            # Stops inside the step (ballistic update): x advances to the stopping point.
            self.x_m += -0.5 * self.v_mps * self.v_mps / a if a < 0.0 else 0.0
            self.accel_mps2 = -self.v_mps / dt_s
            self.v_mps = 0.0
            return
        self.x_m += 0.5 * (self.v_mps + v1) * dt_s
        self.accel_mps2 = a
        self.v_mps = v1


class SinusoidLeader(Leader):
    """v(t) = v_c + A sin(2 pi f (t - t0)) from t0 on (Plexe's canonical test)."""

    def __init__(self, v_center_mps: float, amplitude_mps: float, freq_hz: float, t0_s: float):
        self._vc = v_center_mps
        self._amp = amplitude_mps
        self._w = 2.0 * math.pi * freq_hz
        self._t0 = t0_s
        self.x_m = 0.0
        self.v_mps = v_center_mps
        self.accel_mps2 = 0.0

    def _position(self, t_s: float) -> float:
        tau = max(0.0, t_s - self._t0)
        return self._vc * t_s + self._amp * (1.0 - math.cos(self._w * tau)) / self._w

    def step(self, t_s: float, dt_s: float) -> None:
        t1 = t_s + dt_s
        self.x_m += self._position(t1) - self._position(t_s)
        if t1 <= self._t0:
            self.v_mps, self.accel_mps2 = self._vc, 0.0
            return
        ph = self._w * (t1 - self._t0)
        self.v_mps = self._vc + self._amp * math.sin(ph)
        self.accel_mps2 = self._amp * self._w * math.cos(ph)


class MultiSineLeader(Leader):
    """v(t) = v_c + sum_k (a_k/w_k) (sin(w_k t + phi_k) - sin(phi_k)): a sum of sinusoids of
    acceleration amplitude a_k each (frequency-response experiments: every component is fitted
    apart). Schroeder's phases phi_k = -pi k (k - 1)/K keep the sum's peak low."""

    def __init__(self, v_center_mps: float, accel_amps_mps2: Sequence[float],
                 w_radps: Sequence[float]) -> None:  # fmt: skip
        k = len(w_radps)
        self._vc = v_center_mps
        self._w = np.asarray(w_radps, dtype=float)
        self._amp = np.asarray(accel_amps_mps2, dtype=float) / self._w  # speed amplitudes
        self._phi = -math.pi * np.arange(k) * (np.arange(k) - 1.0) / max(k, 1)
        self._s0 = np.sin(self._phi)
        self.x_m = 0.0
        self.v_mps = v_center_mps
        self.accel_mps2 = float(np.sum(self._amp * self._w * np.cos(self._phi)))

    def _position(self, t_s: float) -> float:
        w, amp, phi = self._w, self._amp, self._phi
        osc = amp * ((np.cos(phi) - np.cos(w * t_s + phi)) / w - t_s * self._s0)
        return self._vc * t_s + float(np.sum(osc))

    def step(self, t_s: float, dt_s: float) -> None:
        t1 = t_s + dt_s
        self.x_m += self._position(t1) - self._position(t_s)
        ph = self._w * t1 + self._phi
        self.v_mps = self._vc + float(np.sum(self._amp * (np.sin(ph) - self._s0)))
        self.accel_mps2 = float(np.sum(self._amp * self._w * np.cos(ph)))


class BrakingLeader(Leader):
    """Cruise at v_c, then from t_brake decelerate at a constant rate to a stop."""

    def __init__(self, v_cruise_mps: float, decel_mps2: float, t_brake_s: float):
        self._decel = decel_mps2
        self._tb = t_brake_s
        self.x_m = 0.0
        self.v_mps = v_cruise_mps
        self.accel_mps2 = 0.0

    def step(self, t_s: float, dt_s: float) -> None:
        v0 = self.v_mps
        if t_s + dt_s <= self._tb or v0 <= 0.0:
            self.x_m += v0 * dt_s
            self.accel_mps2 = 0.0
            return
        t_active = min(dt_s, t_s + dt_s - self._tb)
        self.x_m += v0 * (dt_s - t_active)
        t_stop = v0 / self._decel
        t_move = min(t_active, t_stop)
        self.x_m += v0 * t_move - 0.5 * self._decel * t_move * t_move
        self.v_mps = max(0.0, v0 - self._decel * t_move)
        self.accel_mps2 = -self._decel if self.v_mps > 0.0 else 0.0


class CappedLeader(Leader):
    """A kinematic profile driven by a vehicle that brakes at ``brake_mps2`` at most: it moves
    exactly as the profile while the profile asks no harder braking (the same state, bit for
    bit); where it asks more, it brakes at ``brake_mps2`` until its speed meets the profile's
    (which, braking harder, is below it until then), and moves exactly as the profile again,
    shifted by what it fell behind.
    The world's first vehicle is a car of the run's catalogue (a truck brakes at 5 m/s^2,
    not at a scenario's 8)."""

    def __init__(self, reference: Leader, brake_mps2: float) -> None:
        self.reference = reference
        self.kind = reference.kind
        self._b = brake_mps2
        self._offset = 0.0  # x - reference x while exact
        self._exact = True
        self.x_m, self.v_mps, self.accel_mps2 = reference.x_m, reference.v_mps, 0.0

    def step(self, t_s: float, dt_s: float) -> None:
        ref = self.reference
        ref.step(t_s, dt_s)
        b = self._b
        # (The profile's own braking over the step: a profile that stops at once reports no
        # deceleration at its end.)
        if self._exact and ref.accel_mps2 >= -b and self.v_mps - ref.v_mps <= b * dt_s * 1.000001:
            self.x_m = ref.x_m + self._offset
            self.v_mps, self.accel_mps2 = ref.v_mps, ref.accel_mps2
            return
        self._exact = False
        v0 = self.v_mps
        a = (ref.v_mps - v0) / dt_s  # (to the profile's speed within the step, if it can)
        a = -b if a < -b else a
        v1 = v0 + a * dt_s
        if v1 < 0.0:  # it stops inside the step
            dt_move = v0 / -a if a < 0.0 else 0.0
            self.x_m += 0.5 * v0 * dt_move
            v1, a = 0.0, 0.0
        else:
            self.x_m += 0.5 * (v0 + v1) * dt_s
        self.v_mps, self.accel_mps2 = v1, a
        if abs(v1 - ref.v_mps) < 1e-9 and ref.accel_mps2 >= -b:  # caught up: exact again
            self._exact = True
            self._offset = self.x_m - ref.x_m
            self.v_mps = ref.v_mps


# A recorded speed may dip a little below zero at standstill (GNSS noise: the OpenACC leader
# trace reaches -0.022 m/s). Down to this much it is read as zero; below, it is an error.
SPEED_NOISE_FLOOR_MPS = 0.05

# A hole in a recording (missing or invalid samples) is bridged by the replay's interpolation
# when the valid samples around it are at most this far apart; a longer one is an error. The
# issue's bound: in a second a drive cycle's speed changes little (at most 1.48 m/s in
# epa_udds.csv), so an interpolation across it cannot be far off; over longer holes a car may
# have stopped and gone again.
MAX_FILLED_GAP_S = 1.0

# What a cell of a missing value holds in the CSV writers recordings come from (spreadsheets,
# pandas, R, MATLAB): read case-insensitively. Any other text that is not a number is an error.
_MISSING_MARKERS = frozenset({"", "nan", "-nan", "na", "n/a", "nat", "null", "none"})


@dataclass(frozen=True)
class SpeedProfile:
    """A recorded speed trace as read: its valid samples (time strictly increasing, speed >= 0)
    and what was repaired on the way (``warning``)."""

    t_s: np.ndarray
    v_mps: np.ndarray
    source: str = ""
    filled: int = 0  # missing or invalid samples inside holes the replay interpolates across
    longest_gap_s: float = 0.0  # the longest such hole: time without a valid speed
    repeated: int = 0  # rows with a time stamp already seen, dropped

    def warning(self) -> str | None:
        """One line saying what was repaired, or None for a clean recording."""
        parts = []
        if self.filled:
            parts.append(
                f"filled {self.filled} missing or invalid samples by interpolation "
                f"(longest gap {self.longest_gap_s:.3g} s)"
            )
        if self.repeated:
            parts.append(f"dropped {self.repeated} repeated time stamps (the first kept)")
        return f"leader profile {self.source}: " + "; ".join(parts) if parts else None


def _cell(row: list[str], i: int) -> str:
    return row[i].strip() if i < len(row) else ""


def _number(text: str, where: str) -> float | None:
    """A cell as a finite number, None for a missing value; InputError for anything else."""
    if text.lower() in _MISSING_MARKERS:
        return None
    try:
        x = float(text)
    except ValueError:
        raise InputError(f"{where}: not a number: {text!r}") from None
    if math.isnan(x):
        return None
    if not math.isfinite(x):
        raise InputError(f"{where}: not a finite number: {text!r}")
    return x


# A sample as read: (line, time or None, speed or None); None is a missing or invalid value.
_Sample = tuple[int, float | None, float | None]
# A hole: the lines of the invalid samples in it, the valid time before it and after it.
_Hole = tuple[list[int], float, float]


def read_speed_profile(path: str | Path) -> SpeedProfile:
    """Read a ``time_s,speed_mps`` CSV (more columns allowed) as recordings come.

    Repaired (counted in ``SpeedProfile.warning``, which the command line prints): a missing
    or invalid sample (an empty cell, ``nan``, ``NA``...; a row without a time stamp) inside a
    hole of at most MAX_FILLED_GAP_S without a valid speed (the time between the valid samples
    around it, less the recording's sampling step: its shortest) is dropped, and the replay's
    interpolation fills it; a repeated time stamp is dropped, the first row of a time
    stamp kept (a logger writing a record twice repeats it; one whose first speed is invalid
    gives way to the next valid one). A row with every cell empty is a blank line, skipped.

    Raises InputError naming the problem: missing or unreadable file, wrong header, text that
    is not a number, an infinite value, time going backwards, a negative speed (beyond the
    sensor-noise floor SPEED_NOISE_FLOOR_MPS, which reads as zero), a hole longer than
    MAX_FILLED_GAP_S or one at either end of the trace (nothing to interpolate from), fewer
    than two valid samples.
    """
    p = Path(path)
    samples, repeated = _samples(_csv_rows(p), p)
    t_list, v_list, holes = _valid_samples(samples, p)
    longest = _longest_hole_s(holes, t_list, p)
    filled = sum(len(lines) for lines, _, _ in holes)
    return SpeedProfile(np.asarray(t_list), np.asarray(v_list), str(p), filled, longest, repeated)


def _csv_rows(p: Path) -> list[list[str]]:
    """The CSV's data rows, after a header that starts with time_s,speed_mps; InputError for a
    missing or unreadable file, an empty one or another header."""
    try:
        text = p.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise InputError(f"leader profile {p}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"leader profile {p}: cannot read it ({exc})") from None
    rows = list(csv.reader(text.splitlines()))
    if not rows:
        raise InputError(f"leader profile {p}: the file is empty")
    header = [h.strip() for h in rows[0]]
    if len(header) < 2 or header[0] != "time_s" or header[1] != "speed_mps":
        raise InputError(f"leader profile {p}: the header must start with time_s,speed_mps")
    return rows[1:]


def _samples(rows: list[list[str]], p: Path) -> tuple[list[_Sample], int]:
    """One sample per time stamp, in order, and how many repeated time stamps were dropped.

    Blank rows are skipped; of a repeated time stamp the first row is kept, unless its speed
    is invalid and a later one's is valid (a logger writing a record twice). A speed down to
    -SPEED_NOISE_FLOOR_MPS reads as 0. InputError for text that is not a number, an infinite
    value, a negative speed below the floor, time going backwards."""
    samples: list[_Sample] = []
    last_t: float | None = None  # the latest time stamp seen ...
    last_i = -1  # ... and its sample's index
    repeated = 0
    for line_no, row in enumerate(rows, start=2):
        if all(not c.strip() for c in row):
            continue
        where = f"leader profile {p}, line {line_no}"
        t = _number(_cell(row, 0), where)
        v = _number(_cell(row, 1), where)
        if v is not None:
            if v < -SPEED_NOISE_FLOOR_MPS:
                raise InputError(f"{where}: negative speed {v} m/s")
            v = max(v, 0.0)
        if t is not None and last_t is not None:
            if t < last_t:
                raise InputError(f"{where}: time {t} s goes backwards (previous {last_t} s)")
            if t == last_t:
                repeated += 1
                line_prev, _, v_prev = samples[last_i]
                if v_prev is None and v is not None:
                    samples[last_i] = (line_prev, t, v)
                continue
        if t is not None:
            last_t, last_i = t, len(samples)
        samples.append((line_no, t, v))
    return samples, repeated


def _valid_samples(samples: list[_Sample], p: Path) -> tuple[list[float], list[float], list[_Hole]]:
    """The valid samples' times and speeds, and the holes between them (runs of samples
    without a time or a speed). InputError for a hole at either end of the trace (nothing to
    interpolate from) and for fewer than two valid samples."""
    t_list: list[float] = []
    v_list: list[float] = []
    holes: list[_Hole] = []
    hole: list[int] = []  # lines of the invalid samples since the last valid one
    for line_no, t, v in samples:
        if t is None or v is None:
            hole.append(line_no)
            continue
        if hole:
            if not t_list:
                raise InputError(
                    f"leader profile {p}, line {hole[0]}: no valid sample before it to "
                    "interpolate from"
                )
            holes.append((hole, t_list[-1], t))
            hole = []
        t_list.append(t)
        v_list.append(v)
    if hole:
        raise InputError(
            f"leader profile {p}, line {hole[0]}: no valid sample after it to interpolate from"
        )
    if len(t_list) < 2:
        raise InputError(f"leader profile {p}: needs at least two valid data rows")
    return t_list, v_list, holes


def _longest_hole_s(holes: list[_Hole], t_list: list[float], p: Path) -> float:
    """The longest time without a valid speed in a hole the replay interpolates across (0 for
    none); InputError for one longer than MAX_FILLED_GAP_S.

    A hole's length is the time without a valid speed beyond the recording's own sampling (its
    shortest step): one missing sample of a 1 Hz drive cycle is 1 s missing, not 2."""
    step = float(np.min(np.diff(t_list)))
    longest = 0.0
    for lines, t0, t1 in holes:
        missing = t1 - t0 - step
        # (decimal time stamps: 2.2 - 1.2 is 1.0000000000000002 s, a gap of 1 s)
        if missing > MAX_FILLED_GAP_S + 1e-9:
            raise InputError(
                f"leader profile {p}, lines {lines[0]}-{lines[-1]}: no valid speed for "
                f"{missing:.3g} s (from {t0} to {t1} s); up to {MAX_FILLED_GAP_S:g} s is filled"
            )
        longest = max(longest, missing)
    return longest


class TraceLeader(Leader):
    """Replays a recorded speed trace as a smooth motion through its samples.

    The speed is the trace's shape-preserving piecewise-cubic Hermite interpolant (PCHIP:
    scipy's ``PchipInterpolator``, slopes after Fritsch and Butland, SIAM J. Sci. Stat. Comput.
    5 (1984) 300), the position its exact integral and the acceleration its exact derivative,
    which the world passes through the leader's accelerometer model as for any car. Why PCHIP:
    it passes through every sample (a 10 Hz recording replays exactly at its samples), it stays
    within the two samples of each interval (never below zero, no overshoot at a stop), and its
    derivative is continuous, so a 1 Hz drive cycle no longer jumps in acceleration every
    second as the piecewise-linear replay did (its jerk still jumps at the samples: at most
    5.9 m/s^3 on the EPA UDDS, rms 0.48). An interpolating cubic spline (continuous jerk)
    overshoots at starts from standstill: on the UDDS it is below zero for 118 s in all, Akima's
    for 4 s, PCHIP's never; a smoothing spline would not keep the samples.

    On sample interval k (tau = t - t_k): v = c0 tau^3 + c1 tau^2 + c2 tau + c3,
    a = dv/dtau, x = x_k + integral of v. After the last sample the last speed is held.
    """

    def __init__(self, t_s: np.ndarray, v_mps: np.ndarray) -> None:
        t = np.asarray(t_s, dtype=float) - float(t_s[0])
        v = np.asarray(v_mps, dtype=float)
        # (imported here: scipy.interpolate costs every other run 0.5-1 s of start-up)
        from scipy.interpolate import PchipInterpolator

        c = PchipInterpolator(t, v).c  # (4, intervals): local coefficients, highest first
        h = np.diff(t)
        # Position at each sample: the exact integral of the cubic over the intervals before.
        x_int = c[0] * h**4 / 4.0 + c[1] * h**3 / 3.0 + c[2] * h**2 / 2.0 + c[3] * h
        self._t = t.tolist()
        self._x = np.concatenate([[0.0], np.cumsum(x_int)]).tolist()
        # The held last speed is one more "interval": v = v_end, a = 0.
        self._c = [
            [*c[0].tolist(), 0.0],
            [*c[1].tolist(), 0.0],
            [*c[2].tolist(), 0.0],
            [*c[3].tolist(), float(v[-1])],
        ]
        self.duration_s = float(t[-1])
        self.x_m = 0.0
        self.v_mps = float(v[0])
        self.accel_mps2 = float(c[2][0])

    def state(self, t_s: float) -> tuple[float, float, float]:
        """(position, speed, acceleration) at t_s from the first sample (t_s >= 0)."""
        k = bisect.bisect_right(self._t, t_s) - 1
        k = min(max(k, 0), len(self._t) - 1)
        tau = t_s - self._t[k]
        c = self._c
        c0, c1, c2, c3 = c[0][k], c[1][k], c[2][k], c[3][k]
        x = self._x[k] + tau * (c3 + tau * (c2 / 2.0 + tau * (c1 / 3.0 + tau * c0 / 4.0)))
        v = c3 + tau * (c2 + tau * (c1 + tau * c0))
        a = c2 + tau * (2.0 * c1 + tau * 3.0 * c0)
        return x, v, a

    def step(self, t_s: float, dt_s: float) -> None:
        self.x_m, self.v_mps, self.accel_mps2 = self.state(t_s + dt_s)


class DrivenLeader(Leader):
    """A platoon car (``Plant`` of ``vehicle``, the agents' low-level PI) whose driver tracks
    ``reference``'s speed: a_cmd = a_ref + k_v (v_ref - v) (``speed_tracking_accel``), within
    the followers' envelope (``UpperParams``: up to the ISO 15622 acceleration limit, down to
    the tyre limit, jerk +5 / -30 m/s^3). The reference is stepped as it would move alone."""

    kind = "driven"

    def __init__(
        self,
        reference: Leader,
        vehicle: VehicleParams,
        dt_s: float,
        gain_per_s: float = 1.0,
        limits: UpperParams | None = None,
    ) -> None:
        self.reference = reference
        self.plant = Plant(vehicle, x_m=reference.x_m, v_mps=reference.v_mps)
        self._low = LowLevelController(LowLevelParams(vehicle=vehicle), dt_s)
        self._gain = gain_per_s
        self._limits = limits or UpperParams()
        self._a_cmd = 0.0
        self.x_m, self.v_mps, self.accel_mps2 = reference.x_m, reference.v_mps, 0.0

    def step(self, t_s: float, dt_s: float) -> None:
        ref, plant, lim = self.reference, self.plant, self._limits
        ref.step(t_s, dt_s)
        a = speed_tracking_accel(plant.v_mps, ref.v_mps, ref.accel_mps2, self._gain)
        a = min(a, accel_limit_mps2(plant.v_mps, lim))
        a = max(a, -lim.decel_max_mps2)
        prev = self._a_cmd
        a = min(a, prev + lim.jerk_up_mps3 * dt_s)
        a = max(a, prev - lim.jerk_down_mps3 * dt_s)
        self._a_cmd = a
        hold = plant.v_mps < lim.stop_speed_mps and ref.v_mps < lim.stop_speed_mps
        thr, brk = self._low.step(a, plant.accel_mps2, plant.v_mps, hold)
        plant.step(thr, brk, dt_s)
        self.x_m, self.v_mps, self.accel_mps2 = plant.x_m, plant.v_mps, plant.accel_mps2
