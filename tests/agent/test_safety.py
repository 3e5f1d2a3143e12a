"""The safety model (``platoon.agent.safety``): RSS's distance against two point masses
integrated step by step, the single-fault floor from the car's numbers, and that floor against
the simulated car: the identified response makes a headway that survives a full-braking step
with the radio lost, and a little less does not."""

from __future__ import annotations

import math

import pytest

from platoon.agent.params import Calibration, UpperParams
from platoon.agent.safety import rss_distance_m, single_fault_s
from platoon.sim.analysis.identification import survives_full_brake


def consumed_m(v: float, rho: float, a_acc: float, b_own: float, b_ahead: float) -> float:
    """The gap two point masses lose: the car ahead brakes at b_ahead from t = 0, the own car
    accelerates at a_acc for rho, then brakes at b_own; both to a stop (dt = 0.1 ms)."""
    dt = 1e-4
    vf = va = v
    lost = worst = 0.0
    t = 0.0
    while vf > 0.0 or va > 0.0:
        af = a_acc if t < rho else -b_own
        vf_next, va_next = max(0.0, vf + af * dt), max(0.0, va - b_ahead * dt)
        lost += 0.5 * ((vf - va) + (vf_next - va_next)) * dt
        worst = max(worst, lost)
        vf, va, t = vf_next, va_next, t + dt
    return worst


@pytest.mark.parametrize(
    ("v", "rho", "a_acc", "b_own", "b_ahead"),
    [(30.0, 0.43, 0.0, 9.0, 9.0), (36.0, 0.43, 2.0, 9.0, 9.0), (20.0, 0.5, 1.0, 6.0, 9.0),
     (25.0, 0.3, 0.0, 5.0, 8.0)],
)  # fmt: skip
def test_rss_distance_is_the_gap_two_point_masses_lose(
    v: float, rho: float, a_acc: float, b_own: float, b_ahead: float
) -> None:
    """Where the own car brakes no harder than the car ahead the gap is least when it stops,
    and RSS's closed form is that loss (to the integration's 1 cm)."""
    assert rss_distance_m(v, rho, a_acc, b_own, b_ahead) == pytest.approx(
        consumed_m(v, rho, a_acc, b_own, b_ahead), abs=0.01
    )


def test_the_single_fault_floor_from_the_cars_numbers() -> None:
    """At the set speed, with the comfort limit's 2 m/s^2 during the response (closed form)."""
    up, cal = UpperParams(), Calibration()
    v, rho, a = up.set_speed_mps, cal.brake_response_s, up.accel_max_high_mps2
    b = up.decel_max_mps2
    d = v * rho + a * rho**2 / 2 + (v + a * rho) ** 2 / (2 * b) - v**2 / (2 * b)
    assert single_fault_s(cal, up) == pytest.approx((d + up.emergency_margin_m - 2.0) / v)
    # A slower car (its response 0.1 s longer) or a weaker brake behind a stronger one needs more.
    slower = Calibration(brake_response_s=cal.brake_response_s + 0.1)
    assert single_fault_s(slower, up) > single_fault_s(cal, up) + 0.09
    assert single_fault_s(cal, up, b_ahead_mps2=10.0) > single_fault_s(cal, up) + 0.1


@pytest.mark.parametrize("lost", ["radio", "radar"])
def test_the_identified_response_is_the_simulated_cars(lost: str) -> None:
    """At 33 m/s in equilibrium (no acceleration at the onset) the model's headway, from the
    default calibration, survives the full-braking step with the radio or the radar lost at
    its onset, and 0.05 s less collides: the identified response is the car's, to the
    bisection's resolution, on either path."""
    up, cal = UpperParams(), Calibration()
    v = 33.0
    h = cal.brake_response_s - (up.standstill_m - up.emergency_margin_m) / v
    assert math.isfinite(h) and 0.3 < h < 0.5
    assert survives_full_brake(v, h, lost=lost)
    assert not survives_full_brake(v, h - 0.05, lost=lost)
