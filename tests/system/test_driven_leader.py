"""The driven leader: a platoon car tracking the profile through the same plant and low-level
loop, within the followers' envelope (issue 13 item 6)."""

from __future__ import annotations

import numpy as np
import pytest

from platoon.agent.controller import UpperParams, accel_limit_mps2
from platoon.sim.scene.profiles import DrivenLeader, SinusoidLeader
from platoon.sim.scene.scenarios import sinusoid
from platoon.units import kmh_to_mps
from platoon.vehicle import FUSION
from tests.conftest import run_summary

DT = 0.01


def drive(leader: DrivenLeader, seconds: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    v, a, vref = [], [], []
    for k in range(round(seconds / DT)):
        leader.step(k * DT, DT)
        v.append(leader.v_mps)
        a.append(leader.accel_mps2)
        vref.append(leader.reference.v_mps)
    return np.asarray(v), np.asarray(a), np.asarray(vref)


def test_plexe_sinusoid_is_driven_within_the_comfort_limit() -> None:
    """100 +- 10 km/h at 0.2 Hz asks 3.5 m/s^2 (issue 13); the car accelerates at most at the
    ISO 15622 limit at its speed (2 m/s^2 above 20 m/s), while the kinematic one goes past."""
    ref = sinusoid(0, DT).leader
    v, a, vref = drive(DrivenLeader(ref, FUSION, DT), 30.0)
    assert np.max(a) <= accel_limit_mps2(float(np.min(v)), UpperParams()) + 1e-6
    kinematic = SinusoidLeader(kmh_to_mps(100.0), kmh_to_mps(10.0), 0.2, 5.0)
    ka = []
    for k in range(3000):
        kinematic.step(k * DT, DT)
        ka.append(kinematic.accel_mps2)
    assert max(ka) == pytest.approx(3.49, abs=0.01)
    assert np.max(np.abs(v - vref)) > 0.5  # it cannot keep up, as a car cannot


def test_a_feasible_profile_is_tracked_closely() -> None:
    """+- 1 m/s at 0.05 Hz (0.31 m/s^2): after the start, within 0.05 m/s of the profile."""
    v, _, vref = drive(DrivenLeader(SinusoidLeader(25.0, 1.0, 0.05, 0.0), FUSION, DT), 40.0)
    assert np.max(np.abs(v - vref)[1000:]) < 0.05


def test_summary_says_which_leader() -> None:
    base = dict(vehicles=2, duration_s=2.0, backend="inproc", scenario="sinusoid", sign=False)
    assert run_summary(**base).leader == "kinematic"
    assert run_summary(**base, leader="driven").leader == "driven"
