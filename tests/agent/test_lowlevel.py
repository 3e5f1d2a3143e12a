"""The gain-scheduled PI low-level controller on the simulator's plant."""

import pytest

from platoon.agent.lowlevel import (
    BRAKE,
    LOW_LEVEL_TAU_S,
    THROTTLE,
    LowLevelController,
    LowLevelParams,
)
from platoon.sim.analysis.identification import identify_tau, step_response, summary_tau
from platoon.sim.car.plant import Plant
from platoon.vehicle import FUSION


def test_identified_tau_matches_the_constant_and_is_stable_across_speeds() -> None:
    taus = identify_tau()
    mean, spread = summary_tau(taus)
    assert mean == pytest.approx(LOW_LEVEL_TAU_S, rel=0.03)
    assert spread < 0.10
    for tau in taus.values():
        assert tau == pytest.approx(LOW_LEVEL_TAU_S, rel=0.06)


def test_first_order_model_fits_the_step_response() -> None:
    import numpy as np

    t, a = step_response(15.0, 0.5, LowLevelParams(), FUSION, duration_s=3.0)
    model = 0.5 * (1 - np.exp(-t / LOW_LEVEL_TAU_S))
    # Within 0.03 m/s^2 (6 % of the step) everywhere: the loop is close to first order.
    assert np.max(np.abs(a - model)) < 0.03
    assert a[-1] == pytest.approx(0.5, abs=0.01)  # no steady-state error


def test_integrator_removes_a_road_load_mismatch() -> None:
    """The plant is 15 % heavier than the calibration: the PI still reaches a_des."""
    import msgspec

    heavy = msgspec.structs.replace(FUSION, mass_kg=FUSION.mass_kg * 1.15)
    plant = Plant(heavy, v_mps=15.0)
    ctl = LowLevelController(LowLevelParams(), 0.01)
    for _ in range(3000):
        thr, brk = ctl.step(0.3, plant.accel_mps2, plant.v_mps)
        plant.step(thr, brk, 0.01)
        if plant.v_mps > 25.0:
            break
    assert plant.accel_mps2 == pytest.approx(0.3, abs=0.01)
    assert ctl.integrator_mps2 > 0.0


def test_anti_windup_no_integration_while_saturated() -> None:
    """Ask for more than full throttle can give at 30 m/s for 10 s, then step down: the
    integrator is bounded and the throttle leaves saturation at once."""
    params = LowLevelParams()
    plant = Plant(FUSION, v_mps=30.0)
    ctl = LowLevelController(params, 0.01)
    for _ in range(1000):
        thr, brk = ctl.step(4.0, plant.accel_mps2, plant.v_mps)
        plant.step(thr, brk, 0.01)
    assert thr == 1.0
    assert abs(ctl.integrator_mps2) < 1e-9  # frozen the whole time
    thr, brk = ctl.step(0.0, plant.accel_mps2, plant.v_mps)
    assert thr < 0.5


def test_no_chatter_between_throttle_and_brake() -> None:
    """a_des hovering around the coast deceleration must not toggle the actuators."""
    import math

    plant = Plant(FUSION, v_mps=20.0)
    ctl = LowLevelController(LowLevelParams(), 0.01)
    coast = -0.18  # about the road-load deceleration at 20 m/s
    switches = 0
    last = ctl.actuator
    for k in range(3000):
        a_des = coast + 0.02 * math.sin(2 * math.pi * 0.5 * k * 0.01)
        thr, brk = ctl.step(a_des, plant.accel_mps2, plant.v_mps)
        assert thr == 0.0 or brk == 0.0  # never both
        plant.step(thr, brk, 0.01)
        if ctl.actuator != last:
            switches += 1
            last = ctl.actuator
    assert switches <= 1


def test_hold_brakes_and_outputs_are_in_range() -> None:
    ctl = LowLevelController(LowLevelParams(), 0.01)
    assert ctl.step(0.0, 0.0, 0.0, hold=True) == (0.0, LowLevelParams().hold_brake_mps2)
    assert ctl.actuator == BRAKE
    thr, brk = ctl.step(-20.0, 0.0, 20.0)
    assert thr == 0.0 and brk == FUSION.max_brake_decel_mps2
    ctl.step(5.0, 0.0, 1.0)
    ctl.step(5.0, 0.0, 1.0)
    assert ctl.actuator == THROTTLE
