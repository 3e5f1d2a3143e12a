"""The energy every vehicle of a run spends: at the wheels, and the fuel its engine burns for it
(the summary's ``energy``), in the platoon and alone on the same motion.

At each step (a chunk of the record's steps at a time), from the vehicle's speed v, acceleration
a, the road's grade theta and its drag ratio r (``platoon.sim.car.wake``), the force at the
wheels its motion needs,

    F = m_eff a + r c v|v| + Crr m g cos(theta) + m g sin(theta)        (v > 0),

its positive part is what the powertrain delivers (a negative one is the brakes' or the
coasting's: the engine then drives only the auxiliaries). The engine's power is P_e = F v /
eta_dt + P_aux, its fuel rate P_e / (eta(P_e / P_max) LHV), with the model's engine map eta
(``VehicleParams.engine_map_*``: NREL FASTSim's maps) and the fuel's lower heating value. A
power-based model like this one sees the wake; SUMO's HBEFA3 and PlaFoSim's emission models
(speed and acceleration only) do not. "Alone" is the same motion with r = 1: the vehicle on the
same speed trace without the platoon, the experiment's reference
(``platoon-experiment energy``).

Sources (``shared/reference/facts.md``, "Trucks and energy"): diesel 39.9 MJ/kg (the FASTSim
truck check's) at 0.836 kg/l, petrol 35.6 MJ/kg (FASTSim's 9.8947 kWh/kg) at 0.742 kg/l (HBEFA3's
densities, SUMO's ``HelpersHBEFA3``).
"""

from __future__ import annotations

from typing import Final

import msgspec
import numpy as np

from platoon.units import G_MPS2
from platoon.vehicle import Fuel, VehicleParams

LHV_J_PER_KG: Final[dict[Fuel, float]] = {"diesel": 39.9e6, "petrol": 9.8947 * 3.6e6}
DENSITY_KG_PER_L: Final[dict[Fuel, float]] = {"diesel": 0.836, "petrol": 0.742}
_LUT_POINTS = 2000  # the fuel rate's table over the engine's power (linear between points)


class VehicleEnergy(msgspec.Struct, frozen=True):
    """One vehicle's energy over the run, per 100 km it drove (None: it drove under 1 m), and
    its drag ratio's mean over the time it moved; ``*_alone``: the same motion without the
    platoon's wake."""

    vehicle: int
    model: str
    distance_m: float
    fuel_l_per_100km: float | None
    wheel_kwh_per_100km: float | None
    drag_ratio_mean: float
    fuel_alone_l_per_100km: float | None
    wheel_alone_kwh_per_100km: float | None


def fuel_rate_table(params: VehicleParams) -> np.ndarray:
    """Fuel (kg/s) at engine powers 0, P_max / N, ..., P_max (``_LUT_POINTS`` + 1 points)."""
    f = np.linspace(0.0, 1.0, _LUT_POINTS + 1)
    eta = np.interp(f, params.engine_map_power_fraction, params.engine_map_efficiency)
    return f * params.engine_power_w / (eta * LHV_J_PER_KG[params.fuel])


class EnergyMeter:
    """Each vehicle's energy as the run goes (``add_chunk``: a block of steps at a time, from
    the record's writer), and the summary's records."""

    def __init__(self, vehicles: list[VehicleParams], names: list[str], dt_s: float) -> None:
        self._p = vehicles
        self._names = names
        self._dt = dt_s
        n = len(vehicles)
        self._lut = [fuel_rate_table(p) for p in vehicles]
        self._m_eff = np.array([p.equivalent_mass_kg for p in vehicles])
        self._c = np.array([p.drag_coeff_npm2s2 for p in vehicles])
        self._roll = np.array([p.rolling_coeff * p.mass_kg * G_MPS2 for p in vehicles])
        self._weight = np.array([p.mass_kg * G_MPS2 for p in vehicles])
        self.distance_m = np.zeros(n)
        self.wheel_j = np.zeros(n)
        self.fuel_kg = np.zeros(n)
        self.wheel_alone_j = np.zeros(n)
        self.fuel_alone_kg = np.zeros(n)
        self._ratio_sum = np.zeros(n)
        self._moving = np.zeros(n, dtype=np.int64)

    def _fuel_kg(self, i: int, wheel_w: np.ndarray) -> float:
        """Vehicle i's fuel over steps whose wheels took ``wheel_w`` (W, >= 0) each."""
        p = self._p[i]
        engine = wheel_w / p.drivetrain_efficiency + p.auxiliary_power_w
        x = engine * (_LUT_POINTS / p.engine_power_w)
        lut = self._lut[i]
        rate = np.interp(x, np.arange(_LUT_POINTS + 1), lut)
        beyond = x > _LUT_POINTS  # (beyond the map: at its last efficiency)
        rate[beyond] = lut[-1] * x[beyond] / _LUT_POINTS
        return float(rate.sum()) * self._dt

    def add_chunk(
        self, v_mps: np.ndarray, a_mps2: np.ndarray, grade_rad: np.ndarray, ratio: np.ndarray
    ) -> None:
        """Steps of every vehicle (rows: steps, columns: vehicles) at speed v, acceleration
        a, on grade theta, drag ratio r (module docstring)."""
        if v_mps.size == 0:
            return
        moving = v_mps > 0.0
        rest = (
            self._m_eff * a_mps2 + self._roll * np.cos(grade_rad) + self._weight * np.sin(grade_rad)
        )
        drag = self._c * v_mps * v_mps
        f = np.where(moving, rest + ratio * drag, 0.0)
        f_alone = np.where(moving, rest + drag, 0.0)
        w = np.maximum(f, 0.0) * v_mps
        w_alone = np.maximum(f_alone, 0.0) * v_mps
        dt = self._dt
        self.distance_m += np.where(moving, v_mps, 0.0).sum(axis=0) * dt
        self.wheel_j += w.sum(axis=0) * dt
        self.wheel_alone_j += w_alone.sum(axis=0) * dt
        self._ratio_sum += np.where(moving, ratio, 0.0).sum(axis=0)
        self._moving += moving.sum(axis=0)
        for i in range(len(self._p)):
            self.fuel_kg[i] += self._fuel_kg(i, w[:, i])
            self.fuel_alone_kg[i] += self._fuel_kg(i, w_alone[:, i])

    def summary(self) -> list[VehicleEnergy]:
        out = []
        for i, p in enumerate(self._p):
            d = float(self.distance_m[i])
            per = 1e5 / d if d >= 1.0 else None
            dens = DENSITY_KG_PER_L[p.fuel]

            def per100(x: float, scale: float, per: float | None = per) -> float | None:
                return None if per is None else float(x) * per * scale

            moving = int(self._moving[i])
            out.append(VehicleEnergy(
                vehicle=i, model=self._names[i], distance_m=d,
                fuel_l_per_100km=per100(self.fuel_kg[i], 1.0 / dens),
                wheel_kwh_per_100km=per100(self.wheel_j[i], 1.0 / 3.6e6),
                drag_ratio_mean=float(self._ratio_sum[i]) / moving if moving else 1.0,
                fuel_alone_l_per_100km=per100(self.fuel_alone_kg[i], 1.0 / dens),
                wheel_alone_kwh_per_100km=per100(self.wheel_alone_j[i], 1.0 / 3.6e6),
            ))  # fmt: skip
        return out
