"""The vehicle catalogue against its sources: each model's road load as its plant delivers it,
the platoon's drag model against the fit's published values and shape, and the fuel a truck
burns alone against FASTSim's and HBEFA3's numbers (``shared/reference/facts.md``, "Trucks and
energy")."""

from __future__ import annotations

import math

import msgspec
import numpy as np
import pytest

from platoon.agent.lowlevel import LowLevelController, LowLevelParams
from platoon.sim.car import wake
from platoon.sim.car.plant import Plant
from platoon.sim.outputs.energy import DENSITY_KG_PER_L, EnergyMeter
from platoon.units import G_MPS2
from platoon.vehicle import BOX_TRUCK, FUSION, TRUCK_40T, VEHICLE_MODELS, VehicleParams

# Each model's source numbers (facts.md): (Cd x A m^2, Crr, mass kg).
SOURCES = {
    "fusion": (0.393 * 2.12, 0.007, 1700.0),
    "truck-40t": (0.546 * 10.4, 0.0061, 40_000.0),
    "box-truck": (0.6078 * 8.686, 0.0127, 6_590.0),
}


def test_the_catalogue_names_its_models() -> None:
    assert list(VEHICLE_MODELS) == ["fusion", "truck-40t", "box-truck"]
    assert VEHICLE_MODELS["fusion"] is FUSION and VEHICLE_MODELS["truck-40t"] is TRUCK_40T
    assert TRUCK_40T.vehicle_class == "heavy-truck" and BOX_TRUCK.vehicle_class == "light-truck"
    # Air brakes lag 0.4 s; the trucks' service braking is R13's 5 m/s^2.
    assert TRUCK_40T.brake_lag_s == 0.4 and TRUCK_40T.max_brake_decel_mps2 == 5.0


def cruise_power_w(params: VehicleParams, v_mps: float, seconds: float = 30.0) -> float:
    """What the plant's powertrain delivers at the wheels (pedal x full-pedal force x v) while
    the agent's low-level loop holds it at v_mps (a_des = 0) on a flat road."""
    plant = Plant(params, v_mps=v_mps)
    ctl = LowLevelController(LowLevelParams(vehicle=params), 0.01)
    for _ in range(round(seconds / 0.01)):
        thr, brk = ctl.step(0.0, plant.accel_mps2, plant.v_mps)
        plant.step(thr, brk, 0.01)
    assert abs(plant.v_mps - v_mps) < 0.05
    f_max = min(params.max_drive_force_n, params.max_power_w / plant.v_mps)
    return plant.phi * f_max * plant.v_mps


@pytest.mark.parametrize("name", list(SOURCES))
def test_each_models_road_load_at_25_mps_is_its_sources(name: str) -> None:
    """The power at 25 m/s on the flat, held by the low-level loop in the plant, against
    0.5 rho CdA v^3 + Crr m g v from the source's own numbers: within 5 %."""
    cda, crr, mass = SOURCES[name]
    v = 25.0
    source = 0.5 * 1.2 * cda * v**3 + crr * mass * G_MPS2 * v
    assert cruise_power_w(VEHICLE_MODELS[name], v) == pytest.approx(source, rel=0.05)


def test_the_line_haul_truck_at_its_fastsim_mass_is_the_101_kw_of_facts() -> None:
    """facts.md's check: FASTSim's line-haul truck (31,978 kg) at 25 m/s needs about 101 kW
    (2,130 N of air drag, 1,914 N of rolling)."""
    fastsim = msgspec.structs.replace(TRUCK_40T, mass_kg=31_978.0)
    assert cruise_power_w(fastsim, 25.0) == pytest.approx(101e3, rel=0.05)


# -- the wake ------------------------------------------------------------------------------
def test_the_fits_give_the_published_ratios_at_10_m() -> None:
    """facts.md, at 10 m: 2-truck leader 0.894, follower 0.809; 4-truck middle 0.773, trail
    0.719; and 1 from each fit's g0 on (where it meets 1 within 0.5 %)."""
    assert wake.LEADER_2.ratio(10.0) == pytest.approx(0.894, abs=5e-4)
    assert wake.FOLLOWER_2.ratio(10.0) == pytest.approx(0.809, abs=5e-4)
    assert wake.MIDDLE_4.ratio(10.0) == pytest.approx(0.773, abs=5e-4)
    assert wake.TRAIL_4.ratio(10.0) == pytest.approx(0.719, abs=5e-4)
    for fit in (wake.LEADER_2, wake.FOLLOWER_2, wake.MIDDLE_4, wake.TRAIL_4):
        assert fit.ratio(fit.g0_m) == 1.0
        assert fit.a * fit.g0_m**fit.b + fit.c == pytest.approx(1.0, abs=0.005)
        assert fit.ratio(1.0) == fit.ratio(2.0)  # (clamped at 2 m, as the transcription)


def three_trucks(gap_m: float) -> list[float]:
    lengths = [TRUCK_40T.length_m] * 3
    return wake.drag_ratios([math.nan, gap_m, gap_m], [None, 0, 1], lengths)


@pytest.mark.parametrize("gap_m", [5.0, 10.0, 20.0, 50.0])
def test_three_trucks_have_the_fits_positions(gap_m: float) -> None:
    """The leader the two-truck leader's, the middle the four-truck middle's (equal gaps), the
    trailing truck the four-truck trail's; the leader saves least, the trailing truck more
    than the leader at every gap."""
    lead, mid, trail = three_trucks(gap_m)
    assert lead == wake.LEADER_2.ratio(gap_m)
    assert mid == pytest.approx(wake.MIDDLE_4.ratio(gap_m))
    assert trail == wake.TRAIL_4.ratio(gap_m)
    assert lead > mid and lead > trail


def test_alone_is_one_and_a_pair_is_the_two_truck_fits() -> None:
    assert wake.drag_ratios([math.nan], [None], [16.5]) == [1.0]
    lead, follow = wake.drag_ratios([math.nan, 10.0], [None, 0], [16.5, 16.5])
    assert (lead, follow) == (wake.LEADER_2.ratio(10.0), wake.FOLLOWER_2.ratio(10.0))
    far = wake.drag_ratios([math.nan, 500.0], [None, 0], [16.5, 16.5])
    assert far == [1.0, 1.0]


def test_a_cars_gap_counts_in_car_lengths() -> None:
    """Two Fusions 4.87 m apart (one car length) are as two trucks one truck length apart."""
    cars = wake.drag_ratios([math.nan, FUSION.length_m], [None, 0], [FUSION.length_m] * 2)
    trucks = wake.drag_ratios([math.nan, 16.5], [None, 0], [16.5, 16.5])
    assert cars == pytest.approx(trucks)


# -- fuel ----------------------------------------------------------------------------------
def steady_fuel_l_per_100km(params: VehicleParams, v_mps: float) -> float:
    meter = EnergyMeter([params], ["x"], 0.01)
    steps = np.ones((1000, 1))
    meter.add_chunk(v_mps * steps, 0.0 * steps, 0.0 * steps, steps)
    (e,) = meter.summary()
    assert e.fuel_l_per_100km is not None
    return e.fuel_l_per_100km


def hbefa3_hdv_l_per_100km(v_mps: float) -> float:
    """SUMO's HBEFA3 HDV_D_EU6 fuel at constant speed (facts.md): (c0 + c3 v) / 3.6 mg/s."""
    mg_per_s = (7400.0 + 594.2 * v_mps) / 3.6
    return mg_per_s * 1e-6 / DENSITY_KG_PER_L["diesel"] * 1e5 / v_mps


def test_a_truck_alone_at_90_kmh_burns_what_its_sources_say() -> None:
    """At FASTSim's 31,978 kg the FASTSim map gives 33.3 l/100 km: within facts.md's 30-33
    and within 15 % of HBEFA3's 29.6 (which knows no mass); the 40 t truck burns more, in
    proportion to its greater rolling resistance."""
    v = 25.0
    fastsim = msgspec.structs.replace(TRUCK_40T, mass_kg=31_978.0)
    ours = steady_fuel_l_per_100km(fastsim, v)
    assert 30.0 <= ours <= 34.0
    assert ours == pytest.approx(hbefa3_hdv_l_per_100km(v), rel=0.15)
    heavy = steady_fuel_l_per_100km(TRUCK_40T, v)
    assert heavy > ours * 1.08


def test_the_fuel_is_the_engine_maps() -> None:
    """The steady fuel by hand: the wheels' power through the drivetrain plus the auxiliaries,
    over the map's efficiency at that fraction of the engine's power, over the heating value."""
    from platoon.sim.outputs.energy import LHV_J_PER_KG

    v, p = 25.0, TRUCK_40T
    wheel = (0.5 * 1.2 * p.drag_area_m2 * v**2 + p.rolling_coeff * p.mass_kg * G_MPS2) * v
    engine = wheel / p.drivetrain_efficiency + p.auxiliary_power_w
    frac = engine / p.engine_power_w
    assert 0.2 < frac < 0.4  # (between the map's points 0.2 and 0.4)
    eta = 0.40 + (0.38 - 0.40) * (frac - 0.2) / 0.2
    kg_per_s = engine / (eta * LHV_J_PER_KG["diesel"])
    by_hand = kg_per_s / 0.836 * 1e5 / v
    assert steady_fuel_l_per_100km(p, v) == pytest.approx(by_hand, rel=1e-3)
