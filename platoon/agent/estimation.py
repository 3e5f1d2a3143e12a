"""The car's own motion from its wheel speed and its accelerometer together.

Neither sensor alone is good enough for the spacing law: the wheel speed is unbiased but
jittery (0.1 %: 0.02 m/s at 72 km/h; coarse below 1 m/s) and h v enters the spacing error
directly; the accelerometer is smooth to integrate but biased (0.05 m/s^2, and it reads the
grade). A two-state Kalman filter, as an ESC or ACC unit runs, fuses them:

    state     s = [v, b]                      speed (m/s), accelerometer bias (m/s^2)
    predict   v <- v + (a_m - b) dt,  b <- b  (a_m: the accelerometer's reading)
    noise     Q = diag((sigma_a dt)^2, sigma_bw^2 dt)   (accelerometer noise, bias walk)
    measure   z = v + n_v,  R = sigma_v^2     (sigma_v = 0.1 % of v, at least 0.003 m/s;
                                              + the coarse step^2/12 below 1 m/s)

Outputs: ``v_mps`` (the filtered speed), ``a_mps2`` (the bias-corrected acceleration, as fast as
the sensor: for the low-level loop) and ``a_smooth_mps2`` (the same through a first-order
low-pass of ``accel_smoothing_s``: for the spacing law's h a term and the BSM).

``EgoMotion.raw`` passes the readings through untouched (``estimation = "raw"``): for exact
sensors in analysis runs, where a filter could only add lag.
"""

from __future__ import annotations

import math
from math import isfinite

from platoon.agent.params import SensingParams as SensingParams


class EgoMotion:
    """Speed and acceleration of the own car (module docstring). One ``step`` per cycle."""

    __slots__ = (
        "_coarse_below",
        "_coarse_var",
        "_dt",
        "_dt_sq",
        "_lp",
        "_p00",
        "_p01",
        "_p11",
        "_q0",
        "_q1",
        "_r_min",
        "_r_rel",
        "_raw",
        "_two_dt",
        "a_mps2",
        "a_smooth_mps2",
        "bias_mps2",
        "v_mps",
    )

    def __init__(self, params: SensingParams, dt_s: float, raw: bool = False) -> None:
        self._raw = raw
        self._dt = dt_s
        self._two_dt = 2.0 * dt_s  # (the prediction's constants: the same products)
        self._dt_sq = dt_s * dt_s
        self._q0 = (params.accel_noise_sigma_mps2 * dt_s) ** 2
        self._q1 = params.accel_bias_walk_mps2_per_sqrt_s**2 * dt_s
        self._r_min = params.wheel_speed_sigma_min_mps**2
        self._r_rel = params.wheel_speed_sigma_rel**2
        self._coarse_below = params.wheel_speed_coarse_below_mps
        self._coarse_var = self._r_min + params.wheel_speed_coarse_step_mps**2 / 12.0
        tau = params.accel_smoothing_s
        self._lp = 1.0 - math.exp(-dt_s / tau) if tau > 0.0 else 1.0
        self.v_mps = 0.0
        self.bias_mps2 = 0.0
        self.a_mps2 = 0.0
        self.a_smooth_mps2 = 0.0
        self._p00 = 1.0
        self._p01 = 0.0
        self._p11 = params.accel_bias_sigma_mps2**2

    def start(self, v_mps: float, a_mps2: float) -> None:
        """Start from a speed the car is known to have (first reading or the simulator's)."""
        self.v_mps = v_mps
        self.a_mps2 = self.a_smooth_mps2 = a_mps2
        self._p00 = max(self._r_min, self._r_rel * v_mps * v_mps)

    def _reading(self, a_meas_mps2: float) -> float:
        """The accelerometer's reading, or for a missing one the last acceleration's."""
        return a_meas_mps2 if isfinite(a_meas_mps2) else self.a_mps2 + self.bias_mps2

    def predicted_speed_mps(self, a_meas_mps2: float) -> float:
        """The speed this cycle's prediction gives, before the wheel speed is folded in."""
        return self.v_mps + (self._reading(a_meas_mps2) - self.bias_mps2) * self._dt

    def step(self, v_meas_mps: float, a_meas_mps2: float) -> None:
        """One cycle's readings. A non-finite one is skipped (the accelerometer's: the last
        acceleration is used; the wheel speed's: no update), never taken into the state."""
        a_meas_mps2 = self._reading(a_meas_mps2)
        if self._raw:
            if isfinite(v_meas_mps):
                self.v_mps = v_meas_mps
            self.a_mps2 = self.a_smooth_mps2 = a_meas_mps2
            return
        dt = self._dt
        # Predict: v += (a_m - b) dt; P = F P F' + Q with F = [[1, -dt], [0, 1]].
        v = self.predicted_speed_mps(a_meas_mps2)
        p01, p11 = self._p01, self._p11
        p00 = self._p00 - self._two_dt * p01 + self._dt_sq * p11 + self._q0
        p01 = p01 - dt * p11
        p11 = p11 + self._q1
        if isfinite(v_meas_mps):  # update with the wheel speed (none this cycle: no update)
            if v_meas_mps < self._coarse_below:
                r = self._coarse_var
            else:
                r = self._r_rel * v_meas_mps * v_meas_mps
                r = r if r > self._r_min else self._r_min
            s = p00 + r
            k0, k1 = p00 / s, p01 / s
            innov = v_meas_mps - v
            v += k0 * innov
            self.bias_mps2 += k1 * innov
            p11 -= k1 * p01
            p00, p01 = (1.0 - k0) * p00, (1.0 - k0) * p01
        self._p00, self._p01, self._p11 = p00, p01, p11
        self.v_mps = v if v > 0.0 else 0.0
        a = a_meas_mps2 - self.bias_mps2
        self.a_mps2 = a
        self.a_smooth_mps2 += self._lp * (a - self.a_smooth_mps2)
