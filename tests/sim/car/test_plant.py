"""The plant against closed forms and against a reference integrator."""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from platoon.sim.car.plant import Plant, plant_derivative
from platoon.units import G_MPS2
from platoon.vehicle import FUSION, VehicleParams, max_drive_force_n, road_load_n


def coastdown_speed(v0: float, t: np.ndarray, p: VehicleParams) -> np.ndarray:
    """m_eff dv/dt = -(c v^2 + R), R = Crr m g: separable, v > 0 until the stop time.

    v(t) = sqrt(R/c) tan(atan(v0 sqrt(c/R)) - t sqrt(R c)/m_eff).
    """
    c = p.drag_coeff_npm2s2
    r = p.rolling_coeff * p.mass_kg * G_MPS2
    m = p.equivalent_mass_kg
    arg = math.atan(v0 * math.sqrt(c / r)) - t * math.sqrt(r * c) / m
    return np.where(arg > 0.0, math.sqrt(r / c) * np.tan(np.maximum(arg, 0.0)), 0.0)


def test_coastdown_matches_analytic_solution() -> None:
    p = FUSION
    plant = Plant(p, v_mps=30.0)
    plant.phi = 0.0  # pedal released at t = 0
    dt = 0.01
    ts = np.arange(0, 120.0, dt)
    vs = []
    for _ in ts:
        vs.append(plant.v_mps)
        plant.step(0.0, 0.0, dt)
    ref = coastdown_speed(30.0, ts, p)
    assert np.max(np.abs(np.asarray(vs) - ref)) < 1e-6
    # The initial deceleration by hand: (0.5 1.2 0.833 30^2 + 0.007 1700 9.807) / (1.04 1700)
    assert (vs[0] - vs[1]) / dt == pytest.approx(
        (0.5 * 1.2 * 0.83316 * 900 + 116.7) / 1768, rel=1e-3
    )


def test_rk4_step_agrees_with_scipy_reference() -> None:
    """One full-throttle acceleration from 5 m/s against solve_ivp on plant_derivative."""
    p = FUSION
    plant = Plant(p, v_mps=5.0)
    plant.phi = 0.0
    dt = 0.01
    for _ in range(1000):
        plant.step(1.0, 0.0, dt)
    sol = solve_ivp(
        lambda _t, y: plant_derivative((y[0], y[1], y[2], y[3]), (1.0, 0.0, 0.0), p),
        (0.0, 10.0),
        [0.0, 5.0, 0.0, 0.0],
        rtol=1e-10,
        atol=1e-10,
    )
    assert plant.v_mps == pytest.approx(sol.y[1, -1], abs=1e-5)
    assert plant.x_m == pytest.approx(sol.y[0, -1], abs=1e-4)


def test_top_speed_is_where_power_meets_road_load() -> None:
    p = FUSION
    # Closed form: P / v = c v^2 + R at top speed; solve it with numpy's cubic roots.
    c, r = p.drag_coeff_npm2s2, p.rolling_coeff * p.mass_kg * G_MPS2
    roots = np.roots([c, 0.0, r, -p.max_power_w])
    v_top = float(max(x.real for x in roots if abs(x.imag) < 1e-9))
    plant = Plant(p, v_mps=v_top - 5.0)
    for _ in range(60_000):
        plant.step(1.0, 0.0, 0.01)
    assert plant.v_mps == pytest.approx(v_top, rel=1e-4)
    assert max_drive_force_n(v_top, p) == pytest.approx(road_load_n(v_top, 0.0, p), rel=1e-3)


def test_brake_holds_on_a_grade_and_never_rolls_back() -> None:
    grade = math.atan(0.10)  # 10 % uphill
    plant = Plant(FUSION, v_mps=3.0)
    for _ in range(2000):
        plant.step(0.0, 2.0, 0.01, grade_rad=grade)
        assert plant.v_mps >= 0.0
    assert plant.v_mps == 0.0
    x_stop = plant.x_m
    for _ in range(1000):
        plant.step(0.0, 2.0, 0.01, grade_rad=grade)
    assert plant.x_m == x_stop and plant.accel_mps2 == 0.0
    # Without brake the car rolls back down the hill (the grade beats rolling resistance).
    for _ in range(100):
        plant.step(0.0, 0.0, 0.01, grade_rad=grade)
    assert plant.v_mps < 0.0


def test_braking_stop_distance_matches_kinematics() -> None:
    """Full brake command from 20 m/s: stop distance v^2/(2 a) plus what the lag adds."""
    p = FUSION
    plant = Plant(p, v_mps=20.0)
    plant.phi = 0.0
    x0 = plant.x_m
    for _ in range(1000):
        plant.step(0.0, 8.0, 0.01)
    assert plant.v_mps == 0.0
    dist = plant.x_m - x0
    ideal = 20.0**2 / (2 * 8.0)
    # The brake lag of 0.3 s costs at most v * tau = 6 m; drag and rolling shorten it a little.
    assert ideal < dist < ideal + 20.0 * p.brake_lag_s
