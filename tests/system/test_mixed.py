"""Mixed platoons: each car of its own model, knowing the car ahead from its BSMs (class, length,
braking capability) and holding what its braking needs behind it; the scenarios of trucks, of a
mix, and the first vehicle's emergency stop at its full capability in every pair the catalogue
makes."""

from __future__ import annotations

import itertools
import json
import subprocess
import sys
from pathlib import Path

import pytest

from platoon.sim.outputs.records import Summary
from platoon.vehicle import VEHICLE_MODELS
from tests.conftest import run_summary

MODELS = list(VEHICLE_MODELS)


@pytest.mark.parametrize(("ahead", "behind"), list(itertools.product(MODELS, MODELS)))
def test_every_pair_survives_the_first_vehicles_emergency_stop(ahead: str, behind: str) -> None:
    """Two vehicles at 90 km/h, the first braking at its full capability at 10 s (9 m/s^2 for
    the Fusion, 5 for a truck), at the default headway and at the smallest the floor allows
    (0.1 s asked: the agent holds its floor): no collision, the follower keeps at least the
    emergency layer's margin, and where it cannot brake as hard as the vehicle ahead the
    braking bound is what it held."""
    for headway in (0.6, 0.1):
        s = run_summary(
            vehicles=2, backend="inproc", scenario="emergency-stop", headway_s=headway,
            vehicle_models=[ahead, behind],
        )  # fmt: skip
        where = f"{behind} behind {ahead} at {headway} s"
        assert not s.collision and s.min_gap_m > 0.5, (where, s.min_gap_m)
        (link,) = s.links
        weaker = VEHICLE_MODELS[behind].max_brake_decel_mps2 < min(
            9.0, VEHICLE_MODELS[ahead].max_brake_decel_mps2
        )
        if weaker:
            # (from its predecessor's first BSM on, 10 ms into the run: it says how it brakes)
            assert link.bound == "braking" and link.headway_held_s.mean > 1.9, (where, link)


def models_of(s: Summary) -> list[str]:
    return [e.model for e in s.energy]


def test_the_mixed_scenario_puts_the_trucks_first_and_stays_string_stable() -> None:
    """Two trucks and six cars (the order the safety model prefers): string stable through
    the slowing and the speeding up; the first car holds what its braking behind a truck needs
    (0.675 s: it need brake no harder than the truck, from a higher speed than the truck's
    own), the second truck and the other cars the asked 0.6 s (their own bound: 0.525 s)."""
    s = run_summary(vehicles=8, backend="inproc", scenario="mixed")
    assert models_of(s) == ["truck-40t"] * 2 + ["fusion"] * 6
    assert not s.collision and s.string_stable
    held = [lk.headway_held_s.max for lk in s.links]
    assert held == pytest.approx([0.6, 0.675, 0.6, 0.6, 0.6, 0.6, 0.6])
    assert [lk.bound for lk in s.links] == ["asked", "braking"] + ["asked"] * 5


def test_a_truck_behind_a_car_holds_two_seconds_and_says_why() -> None:
    """The braking scenario (8 m/s^2 from 100 km/h) with a truck third: it holds about 2.2 s
    behind the car ahead (the braking bound), keeps off it, and the car behind it holds the
    asked headway."""
    s = run_summary(
        vehicles=4, backend="inproc", scenario="braking",
        vehicle_models=["fusion", "fusion", "truck-40t", "fusion"],
    )  # fmt: skip
    assert not s.collision
    links = {lk.vehicle: lk for lk in s.links}
    assert links[2].bound == "braking" and links[2].headway_held_s.max > 2.0
    assert links[1].bound == "asked" and links[3].bound == "braking"  # (a car behind a truck)
    assert links[3].headway_held_s.max < 0.7


def test_a_truck_platoon_on_grades_saves_fuel_behind_its_leader() -> None:
    """Three trucks at 85 km/h on the motorway with 2 % grades: no collision; every truck's
    fuel against driving alone on the same motion: the followers save, the leader least."""
    s = run_summary(vehicles=3, backend="inproc", scenario="truck-platoon")
    assert models_of(s) == ["truck-40t"] * 3 and not s.collision
    saving = []
    for e in s.energy:
        assert e.fuel_l_per_100km is not None and e.fuel_alone_l_per_100km is not None
        saving.append(1.0 - e.fuel_l_per_100km / e.fuel_alone_l_per_100km)
    assert saving[1] > saving[0] > 0.0 and saving[2] > saving[0]
    # The grades: the same trucks burn more than on the flat (the climbs, and braking down).
    flat = run_summary(vehicles=3, backend="inproc", scenario="truck-platoon", road="straight")
    assert s.energy[0].fuel_alone_l_per_100km > 1.1 * flat.energy[0].fuel_alone_l_per_100km


COMMAND = [sys.executable, "-m", "platoon.sim.main"]


@pytest.mark.parametrize(
    ("models", "expected"),
    [
        ("no-such-truck", "'no-such-truck'"),
        ("fusion,fusion,fusion", "3 models for 8 vehicles"),
        ("fusion,,truck-40t", "an empty name"),
    ],
)
def test_a_bad_vehicle_model_exits_2_with_one_line(models: str, expected: str) -> None:
    r = subprocess.run(
        [*COMMAND, "--backend", "inproc", "--vehicle-models", models, "--duration", "1"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert r.returncode == 2 and r.stdout == ""
    assert r.stderr.count("\n") == 1 and "Traceback" not in r.stderr
    assert expected in r.stderr


ENERGY = [sys.executable, "-m", "platoon.experiments.main", "energy"]


def test_the_energy_experiment_prints_each_positions_saving(tmp_path: Path) -> None:
    """Three trucks at 85 km/h, gaps 10 and 50 m (20 s runs): each position's saving against
    driving alone; the trailing truck saves more than the leader at both gaps, and everyone
    saves more at 10 m than at 50; ``--out`` writes the table and the figure."""
    r = subprocess.run(
        [*ENERGY, "--vehicle-models", "truck-40t,truck-40t,truck-40t", "--speed-kmh", "85",
         "--gaps-m", "10,50", "--duration", "20", "--json", "--out", str(tmp_path)],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    rec = json.loads(r.stdout)
    assert rec["vehicle_models"] == ["truck-40t"] * 3
    near, far = rec["rows"]
    assert (near["gap_m"], far["gap_m"]) == (10.0, 50.0)
    for row in (near, far):
        lead, _, trail = row["savings_pct"]
        assert 0.0 <= lead < trail  # (the leader's fit is 1 beyond 34 m: no push at 50 m)
    assert all(a > b for a, b in zip(near["savings_pct"], far["savings_pct"], strict=True))
    assert (tmp_path / "energy.csv").read_text().count("\n") == 1 + 2 * 3
    assert (tmp_path / "energy.png").stat().st_size > 10_000


def test_the_energy_experiment_refuses_a_gap_inside_the_standstill_distance() -> None:
    r = subprocess.run(
        [*ENERGY, "--vehicle-models", "truck-40t,truck-40t", "--gaps-m", "1.5"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "1.5 m" in r.stderr
