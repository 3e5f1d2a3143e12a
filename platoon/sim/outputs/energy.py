"""The energy every vehicle of a run spends: at the wheels, and the fuel its engine burns for it
(the summary's ``energy``), in the platoon and alone on the same motion.

At each step, from the vehicle's speed v, acceleration a, the road's grade theta and its drag
ratio r (``platoon.sim.car.wake``), the force at the wheels its motion needs,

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

import math
from typing import Final

import msgspec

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


def fuel_rate_table(params: VehicleParams) -> list[float]:
    """Fuel (kg/s) at engine powers 0, P_max / N, ..., P_max (``_LUT_POINTS`` + 1 points)."""
    frac, eff = params.engine_map_power_fraction, params.engine_map_efficiency
    lhv = LHV_J_PER_KG[params.fuel]
    out = []
    j = 0
    for k in range(_LUT_POINTS + 1):
        f = k / _LUT_POINTS
        while j + 2 < len(frac) and f > frac[j + 1]:
            j += 1
        if f >= frac[-1]:
            eta = eff[-1]
        else:
            eta = eff[j] + (eff[j + 1] - eff[j]) * (f - frac[j]) / (frac[j + 1] - frac[j])
        out.append(f * params.engine_power_w / (eta * lhv))
    return out


class EnergyMeter:
    """Each vehicle's energy as the run goes (``add`` every step), and the summary's records."""

    def __init__(self, vehicles: list[VehicleParams], names: list[str], dt_s: float) -> None:
        self._p = vehicles
        self._names = names
        self._dt = dt_s
        n = len(vehicles)
        self._lut = [fuel_rate_table(p) for p in vehicles]
        self.distance_m = [0.0] * n
        self.wheel_j = [0.0] * n
        self.fuel_kg = [0.0] * n
        self.wheel_alone_j = [0.0] * n
        self.fuel_alone_kg = [0.0] * n
        self._ratio_sum = [0.0] * n
        self._moving = [0] * n
        # Per vehicle: m_eff, c, Crr m g, m g, 1 / eta_dt, P_aux, points per watt, table's last
        self._k = [
            (
                p.equivalent_mass_kg, p.drag_coeff_npm2s2, p.rolling_coeff * p.mass_kg * G_MPS2,
                p.mass_kg * G_MPS2, 1.0 / p.drivetrain_efficiency, p.auxiliary_power_w,
                _LUT_POINTS / p.engine_power_w,
            )
            for p in vehicles
        ]  # fmt: skip

    def _fuel(self, i: int, wheel_w: float) -> float:
        """The fuel rate (kg/s) of vehicle i's engine delivering ``wheel_w`` at the wheels."""
        _, _, _, _, inv_eta, aux, per_w = self._k[i]
        lut = self._lut[i]
        x = ((wheel_w * inv_eta if wheel_w > 0.0 else 0.0) + aux) * per_w
        if x >= _LUT_POINTS:
            return lut[-1] * x / _LUT_POINTS  # (beyond the map: at its last efficiency)
        k = int(x)
        return lut[k] + (lut[k + 1] - lut[k]) * (x - k)

    def add(self, i: int, v_mps: float, a_mps2: float, grade_rad: float, ratio: float) -> None:
        """Vehicle i over one step at speed v, acceleration a, on grade theta, drag ratio r."""
        dt = self._dt
        if v_mps > 0.0:
            m_eff, c, roll, weight, _, _, _ = self._k[i]
            if grade_rad == 0.0:
                rest = m_eff * a_mps2 + roll
            else:
                rest = m_eff * a_mps2 + roll * math.cos(grade_rad) + weight * math.sin(grade_rad)
            drag = c * v_mps * v_mps
            f = rest + ratio * drag
            f_alone = rest + drag
            self.distance_m[i] += v_mps * dt
            self._ratio_sum[i] += ratio
            self._moving[i] += 1
        else:
            f = f_alone = 0.0
        w = f * v_mps if f > 0.0 else 0.0
        w_alone = f_alone * v_mps if f_alone > 0.0 else 0.0
        self.wheel_j[i] += w * dt
        self.wheel_alone_j[i] += w_alone * dt
        self.fuel_kg[i] += self._fuel(i, w) * dt
        self.fuel_alone_kg[i] += self._fuel(i, w_alone) * dt

    def summary(self) -> list[VehicleEnergy]:
        out = []
        for i, p in enumerate(self._p):
            d = self.distance_m[i]
            per = 1e5 / d if d >= 1.0 else None
            dens = DENSITY_KG_PER_L[p.fuel]

            def per100(x: float, scale: float, per: float | None = per) -> float | None:
                return None if per is None else x * per * scale

            moving = self._moving[i]
            out.append(VehicleEnergy(
                vehicle=i, model=self._names[i], distance_m=d,
                fuel_l_per_100km=per100(self.fuel_kg[i], 1.0 / dens),
                wheel_kwh_per_100km=per100(self.wheel_j[i], 1.0 / 3.6e6),
                drag_ratio_mean=self._ratio_sum[i] / moving if moving else 1.0,
                fuel_alone_l_per_100km=per100(self.fuel_alone_kg[i], 1.0 / dens),
                wheel_alone_kwh_per_100km=per100(self.wheel_alone_j[i], 1.0 / 3.6e6),
            ))  # fmt: skip
        return out
