"""Longitudinal vehicle plant driven by drive-by-wire inputs.

Inputs are what a Dataspeed-style kit takes: throttle pedal 0..1 and a brake deceleration
command in m/s^2 (Dataspeed BrakeCmd CMD_TYPE 6): once the brake lag has passed, the brakes
deliver that deceleration (rotating inertia included), as the kit's own brake loop does.
State: position, speed, and the two lagged actuator states (delivered pedal fraction and
delivered brake deceleration).

    m_eff dv/dt = phi F_max(v) - r c v|v| - sgn(v) (Crr m g cos(th) + m_eff beta) - m g sin(th)
    F_max(v)    = min(F_trac, P_max / |v|)                (traction, then power limited)
    dphi/dt     = (throttle - phi) / tau_pt               (powertrain lag)
    dbeta/dt    = (brake_cmd - beta) / tau_br             (brake lag)

with r the drag-coefficient ratio the vehicles around it leave it (1 alone: the world sets it
from the gaps, ``platoon.sim.car.wake``).

At standstill the brake and rolling resistance act as static friction: the car stays at rest
while |phi F_trac - m g sin(theta)| <= m_eff beta + Crr m g cos(theta), so it never rolls backwards
under brake. The lags are linear and integrated exactly (zero-order-hold inputs); the speed is
integrated with classical RK4 over the control step, which is 2-3 orders of magnitude shorter
than the fastest time constant, with the zero crossing of the speed handled explicitly.
"""

from __future__ import annotations

import math

from platoon.units import G_MPS2
from platoon.vehicle import VehicleParams, max_drive_force_n, road_load_n


def plant_derivative(
    state: tuple[float, float, float, float],
    inputs: tuple[float, float, float],
    params: VehicleParams,
    drag_ratio: float = 1.0,
) -> tuple[float, float, float, float]:
    """d/dt of (x_m, v_mps, phi, beta_mps2) for inputs (throttle, brake_cmd_mps2, grade_rad).

    The pure form of the model in the module docstring, for analysis and tests; :class:`Plant`
    integrates the same equations.
    """
    _x, v, phi, beta = state
    throttle, brake_cmd, grade = inputs
    direction = (
        1.0 if v > 0.0 else (-1.0 if v < 0.0 else breakaway_direction(phi, beta, grade, params))
    )
    accel = (
        wheel_accel_mps2(v, phi, beta, grade, direction, params, drag_ratio) if direction else 0.0
    )
    return (
        v,
        accel,
        (throttle - phi) / params.powertrain_lag_s,
        (brake_cmd - beta) / params.brake_lag_s,
    )


def breakaway_direction(phi: float, beta_mps2: float, grade_rad: float, p: VehicleParams) -> float:
    """At rest: +1 or -1 if the drive (or the grade) overcomes brake and rolling resistance acting
    as static friction, else 0 (the car stays at rest)."""
    m = p.mass_kg
    drive = phi * p.max_drive_force_n - m * G_MPS2 * math.sin(grade_rad)
    hold = p.rolling_coeff * m * G_MPS2 * math.cos(grade_rad) + p.equivalent_mass_kg * beta_mps2
    if abs(drive) <= hold:
        return 0.0
    return 1.0 if drive > 0.0 else -1.0


def wheel_accel_mps2(
    v_mps: float,
    phi: float,
    beta_mps2: float,
    grade_rad: float,
    direction: float,
    params: VehicleParams,
    drag_ratio: float = 1.0,
) -> float:
    """Force balance for a car moving in ``direction`` (+1 forward, -1 backward): brake and
    rolling resistance oppose that direction (Coulomb friction), drag opposes the velocity."""
    m = params.mass_kg
    drive = phi * max_drive_force_n(v_mps, params) - m * G_MPS2 * math.sin(grade_rad)
    resist = (
        params.rolling_coeff * m * G_MPS2 * math.cos(grade_rad)
        + params.equivalent_mass_kg * beta_mps2
    )
    drag = drag_ratio * params.drag_coeff_npm2s2 * v_mps * abs(v_mps)
    return (drive - direction * resist - drag) / params.equivalent_mass_kg


class Plant:
    """One vehicle's longitudinal state, stepped with zero-order-hold inputs.

    ``accel_mps2`` is what the car's accelerometer reports (Dataspeed 0x06B): the acceleration
    at the end of the last step. ``step`` evaluates the same force balance as
    ``wheel_accel_mps2`` with the constants hoisted out of the RK4 stages (it is the simulator's
    hot path); tests/sim/car/test_plant.py holds the two to a reference integrator.
    """

    __slots__ = (
        "_c_drag",
        "_eb_coef",
        "_eb_h",
        "_ep_coef",
        "_ep_h",
        "_f_trac",
        "_h_dt",
        "_m",
        "_m_eff",
        "_max_brake",
        "_p",
        "_p_max",
        "_roll",
        "accel_mps2",
        "beta_mps2",
        "drag_ratio",
        "phi",
        "v_mps",
        "x_m",
    )  # fmt: skip

    def __init__(self, params: VehicleParams, x_m: float = 0.0, v_mps: float = 0.0) -> None:
        self._p = params
        self.x_m = x_m
        self.v_mps = v_mps
        # Start in equilibrium at the given speed on a flat road: the pedal that holds it.
        if v_mps > 0.0:
            self.phi = min(1.0, road_load_n(v_mps, 0.0, params) / max_drive_force_n(v_mps, params))
        else:
            self.phi = 0.0
        self.beta_mps2 = 0.0
        self.accel_mps2 = 0.0
        self.drag_ratio = 1.0  # (module docstring: r)
        self._m = params.mass_kg
        self._m_eff = params.equivalent_mass_kg
        self._c_drag = params.drag_coeff_npm2s2
        self._f_trac = params.max_drive_force_n
        self._p_max = params.max_power_w
        self._roll = params.rolling_coeff * params.mass_kg * G_MPS2
        self._ep_coef = -0.5 / params.powertrain_lag_s
        self._eb_coef = -0.5 / params.brake_lag_s
        self._max_brake = params.max_brake_decel_mps2
        # The lags' half-step factors for the last dt (the control step never changes in a
        # run: two exp() a step saved; the same numbers).
        self._h_dt = math.nan
        self._ep_h = self._eb_h = 1.0

    def step(self, throttle: float, brake_mps2: float, dt_s: float, grade_rad: float = 0.0) -> None:
        """Advance by dt_s holding throttle (0..1) and brake command (m/s^2 >= 0) constant."""
        throttle = 0.0 if throttle < 0.0 else (1.0 if throttle > 1.0 else throttle)
        max_brake = self._max_brake
        brake = 0.0 if brake_mps2 < 0.0 else (max_brake if brake_mps2 > max_brake else brake_mps2)
        phi0, beta0 = self.phi, self.beta_mps2
        # Exact solution of the linear lags at t, t + dt/2, t + dt.
        if dt_s != self._h_dt:
            self._h_dt = dt_s
            self._ep_h = math.exp(self._ep_coef * dt_s)
            self._eb_h = math.exp(self._eb_coef * dt_s)
        ep_h, eb_h = self._ep_h, self._eb_h
        phi_h = throttle + (phi0 - throttle) * ep_h
        beta_h = brake + (beta0 - brake) * eb_h
        phi1 = throttle + (phi_h - throttle) * ep_h
        beta1 = brake + (beta_h - brake) * eb_h
        v0 = self.v_mps
        if grade_rad == 0.0:
            grade_force, roll = 0.0, self._roll
        else:
            grade_force = self._m * G_MPS2 * math.sin(grade_rad)
            roll = self._roll * math.cos(grade_rad)
        if v0 > 0.0:
            d = 1.0
        elif v0 < 0.0:
            d = -1.0
        else:
            # At rest: it moves off only if the drive beats static friction by the end of the step
            # (the lags are monotonic over a step, so the end state decides).
            d = breakaway_direction(phi1, beta1, grade_rad, self._p)
            if d == 0.0:
                self.phi, self.beta_mps2, self.accel_mps2 = phi1, beta1, 0.0
                return
        m_eff, f_trac, p_max = self._m_eff, self._f_trac, self._p_max
        c = self._c_drag * self.drag_ratio
        # RK4 with the friction direction fixed over the step (no sign flips inside the stages).
        # Each stage is the force balance (phi F_max(v) - grade - d (roll + m_eff beta)
        # - c v|v|) / m_eff written out: a call per stage cost more than the sums.
        res0 = d * (roll + m_eff * beta0)
        res_h = d * (roll + m_eff * beta_h)
        res1 = d * (roll + m_eff * beta1)
        v, speed = v0, (v0 if v0 >= 0.0 else -v0)
        f_max = f_trac if speed * f_trac <= p_max else p_max / speed
        k1 = (phi0 * f_max - grade_force - res0 - c * v * speed) / m_eff
        v = v0 + 0.5 * dt_s * k1
        speed = v if v >= 0.0 else -v
        f_max = f_trac if speed * f_trac <= p_max else p_max / speed
        k2 = (phi_h * f_max - grade_force - res_h - c * v * speed) / m_eff
        v = v0 + 0.5 * dt_s * k2
        speed = v if v >= 0.0 else -v
        f_max = f_trac if speed * f_trac <= p_max else p_max / speed
        k3 = (phi_h * f_max - grade_force - res_h - c * v * speed) / m_eff
        v = v0 + dt_s * k3
        speed = v if v >= 0.0 else -v
        f_max = f_trac if speed * f_trac <= p_max else p_max / speed
        k4 = (phi1 * f_max - grade_force - res1 - c * v * speed) / m_eff
        v1 = v0 + dt_s * (k1 + 2.0 * k2 + 2.0 * k3 + k4) / 6.0
        if d * v1 < 0.0 or (v0 == 0.0 and d * v1 <= 0.0):
            # The speed reached zero inside the step: the car stops there, at the time found by
            # linear interpolation of v; static friction decides next step if it moves off again.
            if v0 != 0.0:
                self.x_m += 0.5 * v0 * (dt_s * v0 / (v0 - v1))
            self.v_mps = 0.0
            self.phi, self.beta_mps2, self.accel_mps2 = phi1, beta1, 0.0
            return
        self.x_m += dt_s * (v0 + dt_s * (k1 + k2 + k3) / 6.0)
        self.v_mps = v1
        self.phi = phi1
        self.beta_mps2 = beta1
        speed = v1 if v1 >= 0.0 else -v1
        f_max = f_trac if speed * f_trac <= p_max else p_max / speed
        self.accel_mps2 = (phi1 * f_max - grade_force - res1 - c * v1 * speed) / m_eff
