"""Upper controller: PD on the spacing error with the predecessor's acceleration fed forward.

    a_fb  = kP e + kD de/dt,        kP = wK^2, kD = wK          (paper, CACC structure)
    a_ff  = F(s) a_pred,            F(s) = (tau s + 1)/(h s + 1)  (eq. 4)
    a_des = a_fb + a_ff             (CACC);   a_des = a_fb   (ACC: the same loop, no feedforward)

e is the spacing error of eqs. (1-3) and de/dt = (v_pred - v_own) - h a_own. With the low-level
loop a/a_des = 1/(tau s + 1) the CACC's string transfer function is exactly
Gamma(s) = 1/(h s + 1) (see ``platoon.sim.analysis``).

Around the control law sit the safety layers:
- a set-speed cruise law a = k_v (v_set - v) bounds the following law from above (the usual
  ACC min-selection) and drives the car when there is no target;
- saturation: acceleration up to the ISO 15622 ACC envelope (4 m/s^2 below 5 m/s falling to
  2 m/s^2 above 20 m/s, the comfort limit); deceleration down to the tyre limit (safety: a
  platoon member must be able to follow a leader's emergency stop);
- a rate limit: jerk up to +5 m/s^3 (ISO 15622 comfort range 2.5-5) but -30 m/s^3 when braking
  harder, so braking is never delayed by the comfort limit;
- standstill: below 0.1 m/s, unless the law asks for more than 0.3 m/s^2, the car holds its
  brake; it starts again only when the law asks for more than 0.3 m/s^2 and the gap is at least
  the standstill distance (no creeping into the car ahead). The same threshold for entering and
  leaving the hold, with the speed condition, is the hysteresis that keeps it from chattering
  between brake and throttle at a stop; the rate limiter restarts from zero (a clean start);
- mode change CACC <-> ACC (predecessor's acceleration unavailable) fades the feedforward out or
  in over ``ff_fade_s`` rather than stepping it (bumpless).
"""

from __future__ import annotations

from typing import Annotated, Literal

import msgspec

from platoon.agent.feedforward import LeadLagFilter
from platoon.agent.lowlevel import LOW_LEVEL_TAU_S
from platoon.agent.spacing import spacing_error_m, spacing_error_rate_mps

Pos = Annotated[float, msgspec.Meta(gt=0.0)]
NonNeg = Annotated[float, msgspec.Meta(ge=0.0)]

CACC = "cacc"
ACC = "acc"


class UpperParams(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    controller: Literal["acc", "cacc"] = "cacc"
    headway_s: Pos = 0.6
    standstill_m: NonNeg = 2.0
    # wK near the low-level bandwidth 1/tau = 3.8 rad/s (paper): 2.5 rad/s gives kP = 6.25 1/s^2,
    # kD = 2.5 1/s, tau wK = 0.65 (below the 1.21 where the ACC condition kP h^2 >= 2 is exact).
    wk_radps: Pos = 2.5
    tau_ff_s: NonNeg = LOW_LEVEL_TAU_S
    set_speed_mps: Pos = 36.0  # 130 km/h
    cruise_gain_per_s: Pos = 0.5
    accel_max_low_mps2: Pos = 4.0  # ISO 15622 below 5 m/s
    accel_max_high_mps2: Pos = 2.0  # ISO 15622 above 20 m/s
    decel_max_mps2: Pos = 9.0
    jerk_up_mps3: Pos = 5.0
    jerk_down_mps3: Pos = 30.0
    stop_speed_mps: Pos = 0.1
    start_accel_mps2: Pos = 0.3
    ff_fade_s: Pos = 1.0


def accel_limit_mps2(v_mps: float, params: UpperParams) -> float:
    """ISO 15622-shaped upper acceleration limit: linear from 5 m/s to 20 m/s."""
    lo, hi = params.accel_max_low_mps2, params.accel_max_high_mps2
    if v_mps <= 5.0:
        return lo
    if v_mps >= 20.0:
        return hi
    return lo + (hi - lo) * (v_mps - 5.0) / 15.0


def pd_accel_mps2(e_m: float, e_rate_mps: float, wk_radps: float) -> float:
    """a_fb = kP e + kD de/dt with kP = wK^2, kD = wK (paper)."""
    return wk_radps * (wk_radps * e_m + e_rate_mps)


class UpperController:
    """CACC / ACC upper controller for one vehicle at a fixed control period dt_s."""

    __slots__ = (
        "_cacc",
        "_dt",
        "_fade_step",
        "_ff",
        "_h",
        "_jdn",
        "_jup",
        "_last_pred",
        "_p",
        "_s0",
        "_wk",
        "a_des_mps2",
        "ff_weight",
        "holding",
        "mode",
    )

    def __init__(self, params: UpperParams, dt_s: float) -> None:
        self._p = params
        self._dt = dt_s
        self._h = params.headway_s
        self._s0 = params.standstill_m
        self._wk = params.wk_radps
        self._cacc = params.controller == CACC
        self._ff = LeadLagFilter(params.tau_ff_s, params.headway_s, dt_s)
        self._last_pred = 0.0
        self._fade_step = dt_s / params.ff_fade_s
        self._jup = params.jerk_up_mps3 * dt_s
        self._jdn = params.jerk_down_mps3 * dt_s
        self.a_des_mps2 = 0.0
        self.ff_weight = 1.0 if self._cacc else 0.0
        self.holding = False
        self.mode = CACC if self._cacc else ACC

    @property
    def stop_speed_mps(self) -> float:
        return self._p.stop_speed_mps

    def start_moving(self, v_mps: float, a_mps2: float) -> None:
        """Initialise for a platoon already in equilibrium motion (simulation start)."""
        self.a_des_mps2 = a_mps2
        self.holding = v_mps < self._p.stop_speed_mps
        self._ff.reset(a_mps2)
        self._last_pred = a_mps2

    def step(
        self,
        gap_m: float | None,
        range_rate_mps: float,
        v_mps: float,
        a_mps2: float,
        a_pred_mps2: float | None,
    ) -> float:
        """Desired acceleration (m/s^2) for this step; ``holding`` says to hold the brake.

        gap_m: bumper-to-bumper distance to the in-lane target, None without a target.
        range_rate_mps: v_pred - v_own. a_pred_mps2: the predecessor's acceleration from V2V,
        None when no fresh message is available (the loop then runs as ACC).
        """
        p = self._p
        wk = self._wk
        cruise = p.cruise_gain_per_s * (p.set_speed_mps - v_mps)
        if gap_m is None:
            raw = cruise
        else:
            e = spacing_error_m(gap_m, v_mps, self._h, self._s0)
            e_rate = spacing_error_rate_mps(range_rate_mps, a_mps2, self._h)
            raw = pd_accel_mps2(e, e_rate, wk)
            # Feedforward. Without a fresh value the filter keeps running on the last one received
            # while its weight fades to zero (ACC); a fresh value fades it back in (CACC).
            if a_pred_mps2 is not None:
                self._last_pred = a_pred_mps2
                self.mode = CACC if self._cacc else ACC
            else:
                self.mode = ACC
            if self._cacc:
                ff = self._ff.step(self._last_pred)
                w = self.ff_weight
                if self.mode == CACC:
                    self.ff_weight = w + self._fade_step if w + self._fade_step < 1.0 else 1.0
                else:
                    self.ff_weight = w - self._fade_step if w > self._fade_step else 0.0
                raw += self.ff_weight * ff
            if cruise < raw:
                raw = cruise
            if gap_m < self._s0 and raw > 0.0 and v_mps < 2.0:
                raw = 0.0  # never creep into the car ahead
        # Saturation: comfort envelope up, tyre limit down.
        amax = accel_limit_mps2(v_mps, p)
        if raw > amax:
            raw = amax
        elif raw < -p.decel_max_mps2:
            raw = -p.decel_max_mps2
        # Standstill hold and clean start.
        if self.holding:
            if raw > p.start_accel_mps2 and (gap_m is None or gap_m >= self._s0):
                self.holding = False
                self.a_des_mps2 = 0.0
            else:
                self.a_des_mps2 = 0.0
                return 0.0
        elif v_mps < p.stop_speed_mps and raw < p.start_accel_mps2:
            self.holding = True
            self.a_des_mps2 = 0.0
            return 0.0
        # Rate limit (jerk), asymmetric so that braking is never held back.
        prev = self.a_des_mps2
        if raw > prev + self._jup:
            raw = prev + self._jup
        elif raw < prev - self._jdn:
            raw = prev - self._jdn
        self.a_des_mps2 = raw
        return raw
