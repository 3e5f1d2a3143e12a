"""Leader motion: IDM-driven targets, analytic profiles and replayed speed traces.

Every leader is a kinematic target (the paper's virtual target vehicle): the simulator moves it
exactly as its profile says. After ``step`` it holds the state at the end of the step and
``accel_mps2``, the acceleration the car itself would report (its accelerometer, or for a
replayed trace a causal estimate from its own speed) and broadcast in its BSM.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy import signal

from platoon.errors import InputError
from platoon.sim.drivers import IdmParams, idm_accel


class Leader:
    """Base: x_m (front bumper), v_mps, accel_mps2; ``step(t_s, dt_s)`` advances to t + dt."""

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


# A recorded speed may dip a little below zero at standstill (GNSS noise: the OpenACC leader
# trace reaches -0.022 m/s). Down to this much it is read as zero; below, it is an error.
SPEED_NOISE_FLOOR_MPS = 0.05


def read_speed_profile(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Read a ``time_s,speed_mps`` CSV (more columns allowed) and check it.

    Raises InputError naming the problem: missing or unreadable file, no data rows, a value
    that is not a finite number, time not strictly increasing, a negative speed (beyond the
    sensor-noise floor SPEED_NOISE_FLOOR_MPS, which reads as zero).
    """
    p = Path(path)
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
    t_list: list[float] = []
    v_list: list[float] = []
    for line_no, row in enumerate(rows[1:], start=2):
        if not row or all(not c.strip() for c in row):
            continue
        if len(row) < 2:
            raise InputError(f"leader profile {p}, line {line_no}: expected time_s,speed_mps")
        try:
            t, v = float(row[0]), float(row[1])
        except ValueError:
            raise InputError(
                f"leader profile {p}, line {line_no}: not a number: {row[0]!r},{row[1]!r}"
            ) from None
        if not (math.isfinite(t) and math.isfinite(v)):
            raise InputError(f"leader profile {p}, line {line_no}: not a finite number")
        if v < -SPEED_NOISE_FLOOR_MPS:
            raise InputError(f"leader profile {p}, line {line_no}: negative speed {v} m/s")
        v = max(v, 0.0)
        if t_list and t <= t_list[-1]:
            raise InputError(
                f"leader profile {p}, line {line_no}: time {t} s does not increase "
                f"(previous {t_list[-1]} s)"
            )
        t_list.append(t)
        v_list.append(v)
    if len(t_list) < 2:
        raise InputError(f"leader profile {p}: needs at least two data rows")
    return np.asarray(t_list), np.asarray(v_list)


class CausalAccelEstimator:
    """Acceleration from sampled speed as a car estimates it: backward difference through a
    2nd-order Butterworth low-pass (1.5 Hz), no look-ahead. Its group delay is about 0.15 s."""

    __slots__ = ("_a", "_b", "_dt", "_v_prev", "_z1", "_z2")

    def __init__(self, dt_s: float, cutoff_hz: float = 1.5) -> None:
        b, a = signal.butter(2, cutoff_hz, fs=1.0 / dt_s)
        self._b = [float(x) for x in b]
        self._a = [float(x) for x in a]
        self._dt = dt_s
        self._v_prev: float | None = None
        self._z1 = 0.0
        self._z2 = 0.0

    def step(self, v_mps: float) -> float:
        if self._v_prev is None:
            self._v_prev = v_mps
        d = (v_mps - self._v_prev) / self._dt
        self._v_prev = v_mps
        b0, b1, b2 = self._b
        _, a1, a2 = self._a
        # Direct form II transposed.
        y = b0 * d + self._z1
        self._z1 = b1 * d - a1 * y + self._z2
        self._z2 = b2 * d - a2 * y
        return y


class TraceLeader(Leader):
    """Replays a recorded speed trace (linear interpolation between samples, position its exact
    integral); after the last sample the last speed is held. The reported acceleration is a
    causal estimate from the leader's own speed (``CausalAccelEstimator``)."""

    def __init__(self, t_s: np.ndarray, v_mps: np.ndarray, dt_s: float) -> None:
        t = np.asarray(t_s, dtype=float) - float(t_s[0])
        v = np.asarray(v_mps, dtype=float)
        self._t = t.tolist()
        self._v = v.tolist()
        self._slope = [*(np.diff(v) / np.diff(t)).tolist(), 0.0]
        self._x = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(t))]).tolist()
        self._k = 0
        self._est = CausalAccelEstimator(dt_s)
        self.duration_s = float(t[-1])
        self.x_m = 0.0
        self.v_mps = float(v[0])
        self.true_accel_mps2 = 0.0
        self._est.step(self.v_mps)
        self.accel_mps2 = 0.0

    def _state(self, t: float) -> tuple[float, float, float]:
        ts = self._t
        k = self._k
        while k + 1 < len(ts) and ts[k + 1] <= t:
            k += 1
        self._k = k
        tau = t - ts[k]
        s = self._slope[k]
        return self._x[k] + self._v[k] * tau + 0.5 * s * tau * tau, self._v[k] + s * tau, s

    def step(self, t_s: float, dt_s: float) -> None:
        self.x_m, self.v_mps, self.true_accel_mps2 = self._state(t_s + dt_s)
        self.accel_mps2 = self._est.step(self.v_mps)
