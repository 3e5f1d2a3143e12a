"""Vehicle parameters shared by the simulator's plant and the agent's nominal model, and the
catalogue of the models the simulator knows by name.

The plant (``platoon.sim.car.plant``) is the car; the agent's low-level controller carries its own
copy of these numbers as a calibration (road-load feedforward, actuator lags), as a real
controller does. The default is a D-class sedan, the paper's 2017 Ford Fusion; the catalogue
(``VEHICLE_MODELS``) adds a 40 t tractor-semitrailer and a class 4 box truck. Sources are in
``shared/reference/facts.md``, sections "Driver and vehicle models" and "Trucks and energy";
each number's comment names its own.
"""

from __future__ import annotations

import itertools
import math
from typing import Annotated, Literal

import msgspec

from platoon.errors import ConfigError
from platoon.units import G_MPS2

Positive = Annotated[float, msgspec.Meta(gt=0.0)]
Fraction = Annotated[float, msgspec.Meta(ge=0.0, le=1.0)]
# SAE J2735's broad vehicle classes (``BasicVehicleClass``'s groups), as a BSM names them.
VehicleClass = Literal["car", "light-truck", "heavy-truck", "bus"]
Fuel = Literal["petrol", "diesel"]


class VehicleParams(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """A vehicle's longitudinal parameters (SI units). Defaults: a Ford Fusion-class sedan."""

    vehicle_class: VehicleClass = "car"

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
    # The engine, for the fuel it burns (``platoon.sim.outputs.energy``): its fuel, its maximum
    # power, the drivetrain's efficiency between it and the wheels, the auxiliaries it drives,
    # and its efficiency against the fraction of its maximum power it delivers (a map,
    # interpolated linearly between the breakpoints). The sedan's: FASTSim's 2012 Fusion
    # (130.5 kW, transmission 0.875, auxiliaries 0.7 kW, FASTSim's default spark-ignition map).
    fuel: Fuel = "petrol"
    engine_power_w: Positive = 130_500.0
    drivetrain_efficiency: Annotated[float, msgspec.Meta(gt=0.0, le=1.0)] = 0.875
    auxiliary_power_w: Annotated[float, msgspec.Meta(ge=0.0)] = 700.0
    engine_map_power_fraction: tuple[Fraction, ...] = (
        0.0, 0.005, 0.015, 0.04, 0.06, 0.10, 0.14, 0.20, 0.40, 0.60, 0.80, 1.00,
    )  # fmt: skip
    engine_map_efficiency: tuple[Fraction, ...] = (
        0.10, 0.12, 0.16, 0.22, 0.28, 0.33, 0.35, 0.36, 0.35, 0.34, 0.32, 0.30,
    )  # fmt: skip

    def __post_init__(self) -> None:
        frac, eff = self.engine_map_power_fraction, self.engine_map_efficiency
        if len(frac) < 2 or len(frac) != len(eff):
            raise ValueError("the engine map needs as many efficiencies as breakpoints, 2 or more")
        if any(b <= a for a, b in itertools.pairwise(frac)) or frac[0] != 0.0:
            raise ValueError("the engine map's power fractions must rise from 0")
        if min(eff) <= 0.0:
            raise ValueError("the engine map's efficiencies must be above 0")

    @property
    def equivalent_mass_kg(self) -> float:
        return self.mass_kg * self.rotating_mass_factor

    @property
    def drag_coeff_npm2s2(self) -> float:
        """c in F_aero = c v|v| (N s^2/m^2)."""
        return 0.5 * self.air_density_kgpm3 * self.drag_area_m2


FUSION = VehicleParams()

# A 40 t tractor-semitrailer: the EU's largest (Council Directive 96/53/EC: 40 t on five axles,
# 16.5 m, 2.55 m wide), with the road load, engine and drivetrain of NREL FASTSim's line-haul
# tractor-trailer (Line_Haul_Conv: Cd 0.546 x A 10.4 m^2, Crr 0.0061, 331 kW, transmission 0.97,
# auxiliaries 3.5 kW) at the heavier EU mass.
TRUCK_40T = VehicleParams(
    vehicle_class="heavy-truck",
    mass_kg=40_000.0,
    # The low end of the 3-5 %: a loaded truck's wheels and driveline are a smaller share of it.
    rotating_mass_factor=1.03,
    length_m=16.5,
    width_m=2.55,
    drag_area_m2=0.546 * 10.4,
    rolling_coeff=0.0061,
    # The engine's 331 kW less the drivetrain's 3 % and the auxiliaries' 3.5 kW.
    max_power_w=331_000.0 * 0.97 - 3_500.0,
    # FASTSim's traction limit: tyre friction 0.6 on the drive axles' 80 % of the weight, the
    # load transfer of a 0.46 m centre of gravity on a 2.26 m wheelbase (max_trac 4.196 m/s^2).
    max_drive_force_n=4.196 * 40_000.0,
    # No identified truck value is published (facts.md): Plexe's generic engine lag.
    powertrain_lag_s=0.5,
    # Air brakes: about 0.4 s from the pedal to the full pressure at the chambers.
    brake_lag_s=0.4,
    # UN R13's service braking for N3 (at least 5 m/s^2), which FMVSS 121's 250 ft from 60 mph
    # (4.7 m/s^2 on average, the lag included) agrees with: what a laden truck is sure of.
    max_brake_decel_mps2=5.0,
    fuel="diesel",
    engine_power_w=331_000.0,
    drivetrain_efficiency=0.97,
    auxiliary_power_w=3_500.0,
    # FASTSim's line-haul engine map (facts.md; FASTSim's default Atkinson map, which its
    # Line_Haul_Conv names).
    engine_map_power_fraction=(
        0.0, 0.005, 0.015, 0.04, 0.06, 0.10, 0.14, 0.20, 0.40, 0.60, 0.80, 1.00,
    ),
    engine_map_efficiency=(
        0.10, 0.12, 0.28, 0.35, 0.375, 0.39, 0.40, 0.40, 0.38, 0.37, 0.36, 0.35,
    ),
)  # fmt: skip

# A class 4 box truck (a light truck, EU N2): NREL FASTSim's Class_4_Box_Truck, an Isuzu
# NPR-HD (6,590 kg, Cd 0.6078 x A 8.686 m^2, Crr 0.0127, 212 kW, transmission 0.94,
# auxiliaries 0.5 kW, its own diesel map, traction limit max_trac 2.859 m/s^2).
BOX_TRUCK = VehicleParams(
    vehicle_class="light-truck",
    mass_kg=6_590.0,
    length_m=7.5,  # the NPR-HD with a 16 ft box (the maker's body data: about 7.4-7.6 m)
    width_m=2.4,
    drag_area_m2=0.6078 * 8.686,
    rolling_coeff=0.0127,
    max_power_w=212_000.0 * 0.94 - 500.0,
    max_drive_force_n=2.859 * 6_590.0,
    powertrain_lag_s=0.5,  # (as the big truck's: no published value)
    brake_lag_s=0.3,  # hydraulic brakes, as the sedan's
    max_brake_decel_mps2=5.0,  # UN R13's service braking for N2
    fuel="diesel",
    engine_power_w=212_000.0,
    drivetrain_efficiency=0.94,
    auxiliary_power_w=500.0,
    engine_map_power_fraction=TRUCK_40T.engine_map_power_fraction,
    engine_map_efficiency=(
        0.08, 0.12, 0.18, 0.21, 0.23, 0.28, 0.30, 0.34, 0.39, 0.39, 0.385, 0.37,
    ),
)  # fmt: skip

# The vehicle models the simulator knows by name; a new one is a VehicleParams and a line here
# (and its agent's calibration: ``platoon.sim.car.models``).
VEHICLE_MODELS: dict[str, VehicleParams] = {
    "fusion": FUSION,
    "truck-40t": TRUCK_40T,
    "box-truck": BOX_TRUCK,
}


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


def accel_capability_mps2(v_mps: float, params: VehicleParams) -> float:
    """The most the vehicle can gain at v_mps on a flat road at full pedal (its drive force
    less its road load), never negative."""
    a = (max_drive_force_n(v_mps, params) - road_load_n(v_mps, 0.0, params)) / (
        params.equivalent_mass_kg
    )
    return a if a > 0.0 else 0.0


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
