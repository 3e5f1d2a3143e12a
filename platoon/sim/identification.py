"""Identify the low-level closed loop a/a_des ~ 1/(tau s + 1) from step responses.

From steady cruising at speed v, a_des steps from 0 to a_step; the measured acceleration is
fitted by least squares to a_step (1 - exp(-t/tau)) over the first ``window_s`` (scipy's bounded
scalar minimiser). The plant is the simulator's; the controller is the agent's own object.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import minimize_scalar

from platoon.agent.lowlevel import LowLevelController, LowLevelParams
from platoon.sim.plant import Plant
from platoon.vehicle import VehicleParams


def step_response(
    v_mps: float,
    a_step_mps2: float,
    params: LowLevelParams,
    plant_params: VehicleParams,
    dt_s: float = 0.01,
    duration_s: float = 4.0,
) -> tuple[np.ndarray, np.ndarray]:
    """(t, a) after a_des steps 0 -> a_step at t = 0, from steady cruising at v_mps."""
    plant = Plant(plant_params, v_mps=v_mps)
    ctl = LowLevelController(params, dt_s)
    # Settle at a_des = 0 first, so the integrator and the actuator mode are in steady state.
    for _ in range(round(5.0 / dt_s)):
        thr, brk = ctl.step(0.0, plant.accel_mps2, plant.v_mps)
        plant.step(thr, brk, dt_s)
    n = round(duration_s / dt_s)
    t = np.arange(n + 1) * dt_s
    a = np.empty(n + 1)
    a[0] = plant.accel_mps2
    for k in range(n):
        thr, brk = ctl.step(a_step_mps2, plant.accel_mps2, plant.v_mps)
        plant.step(thr, brk, dt_s)
        a[k + 1] = plant.accel_mps2
    return t, a


def fit_first_order_tau(t: np.ndarray, a: np.ndarray, a_step: float) -> float:
    """tau minimising sum (a - a_step (1 - exp(-t/tau)))^2."""

    def cost(tau: float) -> float:
        model = a_step * (1.0 - np.exp(-t / tau))
        return float(np.sum((a - model) ** 2))

    res = minimize_scalar(cost, bounds=(0.01, 3.0), method="bounded", options={"xatol": 1e-5})
    return float(res.x)


def identify_tau(
    params: LowLevelParams | None = None,
    plant_params: VehicleParams | None = None,
    speeds_mps: tuple[float, ...] = (5.0, 10.0, 20.0, 30.0),
    steps_mps2: tuple[float, ...] = (0.5, -0.5),
    window_s: float = 2.0,
    dt_s: float = 0.01,
) -> dict[tuple[float, float], float]:
    """Identified tau for every (speed, step) pair."""
    params = params or LowLevelParams()
    plant_params = plant_params or params.vehicle
    out: dict[tuple[float, float], float] = {}
    for v in speeds_mps:
        for a_step in steps_mps2:
            t, a = step_response(v, a_step, params, plant_params, dt_s, window_s)
            out[(v, a_step)] = fit_first_order_tau(t, a, a_step)
    return out


def summary_tau(taus: dict[tuple[float, float], float]) -> tuple[float, float]:
    """(mean, relative spread (max - min)/mean) of identified taus."""
    values = list(taus.values())
    mean = sum(values) / len(values)
    return mean, (max(values) - min(values)) / mean if mean > 0 else math.inf


if __name__ == "__main__":  # pragma: no cover - a report for developers
    taus = identify_tau()
    for (v, s), tau in taus.items():
        print(f"v = {v:5.1f} m/s  step {s:+.1f} m/s^2  tau = {tau:.4f} s")
    mean, spread = summary_tau(taus)
    print(f"mean tau = {mean:.4f} s, spread {spread:.1%}")
