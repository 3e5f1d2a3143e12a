"""Gain-scheduled PI low-level controller: desired acceleration -> throttle pedal / brake command.

The paper's Fusion has no built-in ACC, so a low-level loop turns the upper controller's desired
acceleration into drive-by-wire commands. Here it is an inverse road-load feedforward plus a PI
on the acceleration error e_a = a_des - a:

    u    = a_des + K_m e_a + I,        dI/dt = k_I e_a       (acceleration units)
    F    = m_eff u + F_road(v)                                (wheel force wanted, N)
    pedal = F / F_max(v)               (throttle mode)
    brake = -F / m_eff                 (brake mode, deceleration command m/s^2)

Scheduling. The pedal-to-force gain of the car changes with speed (traction limit, then power
limit P/v), so the PI's gains in pedal units are K_m m_eff / F_max(v): scheduled on speed through
the vehicle's full-pedal force curve. The proportional gain is also scheduled on the actuator in
use: with an actuator lag tau_a and the feedforward, the loop is
a/a_des = (1 + K)/(tau_a s + 1 + K), so K_m = tau_a / tau_target - 1 places both the throttle
and the brake loops at the same closed-loop lag tau_target. The small integral gain corrects
road-load and mass mismatch; its pole-zero pair (near s = -k_I/(1 + K)) nearly cancels, so the
loop stays close to first order.

At a switch between throttle and brake the actuator being released still acts for a while: its
force decays as R(t) = R0 exp(-t/tau_r). The controller runs a model of both lags (from the
calibration) and has the actuator in use (lag tau_u) cancel that tail: a command c with
c = R + tau_u dR/dt = R (1 - tau_u/tau_r) makes the delivered force equal R(t) exactly, so the
compensation is R_hat (1 - tau_u/tau_r), possible only when tau_u < tau_r (the brake covering
the slower powertrain's tail; the powertrain cannot cover the brake's).

Switching between throttle and brake uses hysteresis on the wanted force: throttle -> brake when
F < -F_band, brake -> throttle when F > +F_band; inside the band the car coasts (no pedal, no
brake) and the integrator is frozen, so the actuators never chatter around F = 0.

Anti-windup: the integrator is clamped, and it does not integrate while the actuator in use is
saturated in the direction of the error, while coasting, or during a standstill hold.

LOW_LEVEL_TAU_S is the identified closed-loop lag, a/a_des ~ 1/(tau s + 1); see its comment in
``platoon/agent/params.py``.
"""

from __future__ import annotations

import math

from platoon.agent.params import LOW_LEVEL_TAU_S as LOW_LEVEL_TAU_S
from platoon.agent.params import LowLevelParams as LowLevelParams
from platoon.vehicle import max_drive_force_n, road_load_n

THROTTLE = 0
BRAKE = 1


class LowLevelController:
    """PI from desired acceleration to (throttle 0..1, brake deceleration m/s^2)."""

    __slots__ = (
        "_band_n",
        "_beta_hat",
        "_cover_brake",
        "_cover_throttle",
        "_dt",
        "_ilim",
        "_k_brake",
        "_k_throttle",
        "_kb",
        "_ki",
        "_kp",
        "_p",
        "_phi_hat",
        "_v_last",
        "actuator",
        "integrator_mps2",
    )

    def __init__(self, params: LowLevelParams, dt_s: float) -> None:
        veh = params.vehicle
        self._p = params
        self._dt = dt_s
        self._k_throttle = veh.powertrain_lag_s / params.tau_target_s - 1.0
        self._k_brake = veh.brake_lag_s / params.tau_target_s - 1.0
        self._ki = params.ki_per_s
        self._ilim = params.integrator_limit_mps2
        self._band_n = params.switch_band_mps2 * veh.equivalent_mass_kg
        self.integrator_mps2 = 0.0
        self.actuator = THROTTLE
        # Exact one-step decay of the calibrated actuator lags, for the residual-force model.
        self._kp = math.exp(-dt_s / veh.powertrain_lag_s)
        self._kb = math.exp(-dt_s / veh.brake_lag_s)
        self._phi_hat = 0.0
        self._v_last = 0.0
        self._beta_hat = 0.0
        tp, tb = veh.powertrain_lag_s, veh.brake_lag_s
        self._cover_throttle = 1.0 - tb / tp if tb < tp else 0.0
        self._cover_brake = 1.0 - tp / tb if tp < tb else 0.0

    def step(
        self, a_des_mps2: float, a_mps2: float, v_mps: float, hold: bool = False
    ) -> tuple[float, float]:
        """One control step; returns (throttle 0..1, brake deceleration command m/s^2).
        Non-finite readings never reach the actuators: the acceleration feedback is then taken
        as met (a = a_des), an unknown speed as the last known one."""
        veh = self._p.vehicle
        if not math.isfinite(a_des_mps2):
            a_des_mps2 = 0.0
        if not math.isfinite(a_mps2):
            a_mps2 = a_des_mps2
        if math.isfinite(v_mps):
            self._v_last = v_mps
        else:
            v_mps = self._v_last
        if hold:
            self.integrator_mps2 = 0.0
            self.actuator = BRAKE
            return self._track(0.0, self._p.hold_brake_mps2)
        err = a_des_mps2 - a_mps2
        road = road_load_n(v_mps, 0.0, veh) if v_mps > 0.0 else 0.0
        m_eff = veh.equivalent_mass_kg
        # The actuator is chosen on the demand (feedforward + integrator), not on the fast
        # feedback term, so measurement noise cannot toggle it.
        demand = m_eff * (a_des_mps2 + self.integrator_mps2) + road
        band = self._band_n
        if self.actuator == THROTTLE and demand < -band:
            self.actuator = BRAKE
        elif self.actuator == BRAKE and demand > band:
            self.actuator = THROTTLE
        gain = self._k_throttle if self.actuator == THROTTLE else self._k_brake
        force = demand + m_eff * gain * err
        integrate = True
        throttle = 0.0
        brake = 0.0
        f_max = max_drive_force_n(v_mps, veh)
        if self.actuator == THROTTLE:
            # Cancel the released actuator's tail (module docstring).
            want = force + self._cover_brake * m_eff * self._beta_hat
            if force <= 0.0 or want <= 0.0:
                integrate = False  # coasting inside the band
            else:
                throttle = want / f_max
                if throttle >= 1.0:
                    throttle = 1.0
                    integrate = err < 0.0
        else:
            want = -force + self._cover_throttle * self._phi_hat * f_max
            if force >= 0.0 or want <= 0.0:
                integrate = False
            else:
                brake = want / m_eff
                if brake >= veh.max_brake_decel_mps2:
                    brake = veh.max_brake_decel_mps2
                    integrate = err > 0.0
        if integrate:
            i = self.integrator_mps2 + self._ki * err * self._dt
            lim = self._ilim
            self.integrator_mps2 = lim if i > lim else (-lim if i < -lim else i)
        return self._track(throttle, brake)

    def _track(self, throttle: float, brake: float) -> tuple[float, float]:
        """Advance the model of the delivered pedal and brake by one step (exact first order)."""
        self._phi_hat = throttle + (self._phi_hat - throttle) * self._kp
        self._beta_hat = brake + (self._beta_hat - brake) * self._kb
        return throttle, brake
