"""The safety model (``platoon.agent.safety``): RSS's distance against two point masses
integrated step by step, the single-fault floor from the car's numbers, and that floor against
the simulated car: the identified response makes a headway that survives a full-braking step
with the radio lost, and a little less does not."""

from __future__ import annotations

import math

import msgspec
import pytest

from platoon.agent.params import Calibration, UpperParams
from platoon.agent.safety import response_s, rss_distance_m, single_fault_s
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


@pytest.mark.parametrize(
    ("v", "rho", "a_acc", "b_own", "b_ahead"),
    [(36.0, 0.43, 2.0, 9.0, 5.0), (25.0, 0.52, 0.2, 9.0, 5.0)],
)  # fmt: skip
def test_a_car_that_brakes_harder_than_the_one_ahead_is_bound_by_the_weaker(
    v: float, rho: float, a_acc: float, b_own: float, b_ahead: float
) -> None:
    """A car behind a truck: the gap two point masses lose when the own car brakes at its
    full 9 m/s^2 is least at the moment their speeds meet, before either stops, and RSS's
    end-point formula with b_own would miss it; with the weaker of the two brakes it bounds
    that loss (braking at 5 m/s^2 loses more, and no stronger brake loses more than that)."""
    lost_hard = consumed_m(v, rho, a_acc, b_own, b_ahead)
    lost_weak = consumed_m(v, rho, a_acc, b_ahead, b_ahead)
    assert lost_weak >= lost_hard
    assert rss_distance_m(v, rho, a_acc, b_own, b_ahead) == pytest.approx(lost_weak, abs=0.01)


def test_the_response_over_a_slower_link_is_the_identified_pair_and_then_one_for_one() -> None:
    cal = Calibration()
    assert response_s(cal, None) == response_s(cal, 0.0) == cal.brake_response_s
    l1, rho1 = cal.brake_response_latency_s, cal.brake_response_slow_s
    assert response_s(cal, l1) == pytest.approx(rho1)
    assert response_s(cal, l1 / 2) == pytest.approx((cal.brake_response_s + rho1) / 2)
    assert response_s(cal, l1 + 0.3) == pytest.approx(rho1 + 0.3)


def test_a_truck_behind_a_car_holds_the_difference_of_their_stops() -> None:
    """The truck's own numbers (``platoon.sim.car.models``): behind a truck it holds about
    its response; behind a car, which brakes at 9 m/s^2 to its 5, the difference of their
    stopping distances on top, largest at the set speed 36 m/s (v (1/5 - 1/9) / 2 = 0.8 s of
    it per 10 m/s): there the formula by hand, with what the truck gains at 36 m/s. A car
    behind a truck holds less than the truck behind a car by far."""
    from platoon.sim.car.models import CALIBRATIONS
    from platoon.vehicle import FUSION, TRUCK_40T, accel_capability_mps2

    truck_up = msgspec.structs.replace(UpperParams(), decel_max_mps2=5.0)
    cal = CALIBRATIONS["truck-40t"]
    behind_truck = single_fault_s(cal, truck_up, 5.0, TRUCK_40T)
    behind_car = single_fault_s(cal, truck_up, 9.0, TRUCK_40T)
    v, rho = truck_up.set_speed_mps, cal.brake_response_s
    a = accel_capability_mps2(v, TRUCK_40T)
    d = v * rho + a * rho**2 / 2 + (v + a * rho) ** 2 / (2 * 5.0) - v**2 / (2 * 9.0)
    assert behind_car == pytest.approx((d + 0.5 - 2.0) / v, abs=1e-9)
    assert behind_car - behind_truck > 1.4
    assert 0.4 < behind_truck < 0.7
    car_behind_truck = single_fault_s(Calibration(), UpperParams(), 5.0, FUSION)
    assert car_behind_truck < behind_car - 1.0


def test_a_car_that_gains_less_at_speed_holds_less() -> None:
    """The acceleration during the response is what the car can gain there: a truck that
    gains almost nothing at 36 m/s holds less than the comfort limit's 2 m/s^2 would make it."""
    from platoon.sim.car.models import CALIBRATIONS
    from platoon.vehicle import TRUCK_40T, accel_capability_mps2

    truck_up = msgspec.structs.replace(UpperParams(), decel_max_mps2=5.0)
    cal = CALIBRATIONS["truck-40t"]
    assert accel_capability_mps2(36.0, TRUCK_40T) < 0.05
    assert single_fault_s(cal, truck_up, 5.0, TRUCK_40T) < single_fault_s(cal, truck_up, 5.0) - 0.2
