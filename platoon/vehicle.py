"""Vehicle parameters shared by the simulator's plant and the agent's nominal model.

The plant (``platoon.sim.car.plant``) is the car; the agent's low-level controller carries its own
copy of these numbers as a calibration (road-load feedforward, actuator lags), as a real
controller does. Both default to the same D-class sedan: the paper's 2017 Ford Fusion.
Sources are in ``shared/reference/facts.md``, section "Driver and vehicle models".
"""

from __future__ import annotations

import math
from typing import Annotated

import msgspec

from platoon.errors import ConfigError
from platoon.units import G_MPS2

Positive = Annotated[float, msgspec.Meta(gt=0.0)]


class VehicleParams(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Longitudinal parameters of a Ford Fusion-class sedan (SI units)."""

    # Ford Fusion / Lincoln MKZ (CD4 platform): about 1700 kg (MKZ 1736 kg with the Dataspeed kit).
    mass_kg: Positive = 1700.0
    # Equivalent mass of the rotating parts in a high gear (a common 3-5 % in
    # Guzzella & Sciarretta, "Vehicle Propulsion Systems"); enters inertia, not weight.
    rotating_mass_factor: Annotated[float, msgspec.Meta(ge=1.0, le=1.5)] = 1.04
    # 2017 Fusion exterior: 4.87 m long, 1.85 m wide (manufacturer's data).
    length_m: Positive = 4.87
    width_m: Positive = 1.85
    # NREL FASTSim road load for a 2012 Fusion: Cd 0.393 x A 2.12 m^2, Crr 0.007.
    drag_area_m2: Positive = 0.393 * 2.12
    rolling_coeff: Annotated[float, msgspec.Meta(ge=0.0, le=0.05)] = 0.007
    air_density_kgpm3: Positive = 1.2
    # Engine 130 kW (facts.md); wheel power taken equal to it (the drivetrain's loss is small
    # next to the other uncertainties, and the limit only binds above about 17 m/s at full pedal).
    max_power_w: Positive = 130_000.0
    # Traction-limited drive force at full pedal: about 4.4 m/s^2 from rest, the ISO 15622
    # low-speed ACC acceleration (4 m/s^2) with a margin.
    max_drive_force_n: Positive = 7_500.0
    # First-order lags from pedal to wheel force. Plexe/SUMO use 0.5 s for the engine, Ploeg's
    # cars about 0.1 s; a port-injected 2.5 l with a torque-converter automatic sits between.
    powertrain_lag_s: Positive = 0.45
    # Hydraulic brake with the drive-by-wire kit's deceleration command (Dataspeed CMD_TYPE 6).
    brake_lag_s: Positive = 0.30
    # Tyre-limited deceleration on dry asphalt, a little under 1 g.
    max_brake_decel_mps2: Positive = 9.5

    @property
    def equivalent_mass_kg(self) -> float:
        return self.mass_kg * self.rotating_mass_factor

    @property
    def drag_coeff_npm2s2(self) -> float:
        """c in F_aero = c v|v| (N s^2/m^2)."""
        return 0.5 * self.air_density_kgpm3 * self.drag_area_m2


FUSION = VehicleParams()

# The vehicle models the simulator knows by name; a new one is a VehicleParams and a line here.
VEHICLE_MODELS: dict[str, VehicleParams] = {"fusion": FUSION}


def vehicle_model(name: str) -> VehicleParams:
    """The catalogue's model called ``name``; ConfigError naming the known ones otherwise."""
    try:
        return VEHICLE_MODELS[name]
    except KeyError:
        known = ", ".join(sorted(VEHICLE_MODELS))
        raise ConfigError(f"unknown vehicle model {name!r} (known: {known})") from None


def max_drive_force_n(v_mps: float, params: VehicleParams) -> float:
    """Wheel force at full pedal: traction-limited at low speed, power-limited above."""
    speed = abs(v_mps)
    if speed * params.max_drive_force_n <= params.max_power_w:
        return params.max_drive_force_n
    return params.max_power_w / speed


def road_load_n(v_mps: float, grade_rad: float, params: VehicleParams) -> float:
    """Aerodynamic drag + rolling resistance + grade force for a car moving forward (N)."""
    m = params.mass_kg
    if grade_rad == 0.0:  # (the same sums without the trigonometry: cos 0 = 1, sin 0 = 0)
        return params.drag_coeff_npm2s2 * v_mps * abs(v_mps) + params.rolling_coeff * m * G_MPS2
    return (
        params.drag_coeff_npm2s2 * v_mps * abs(v_mps)
        + params.rolling_coeff * m * G_MPS2 * math.cos(grade_rad)
        + m * G_MPS2 * math.sin(grade_rad)
    )
