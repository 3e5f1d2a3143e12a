"""The agent's floor: the smallest string-stable headway for what it knows of its predecessor
(``platoon.agent.stability``), against the simulator's precise analysis, which is checked in turn
against the closed-form |Gamma(jw)| evaluated apart (``tests.oracles``: the analysis and the
agent share the loop's recursion), and the dCACC estimate's delay identified from the radar
tracker itself (``platoon.sim.analysis.identification``)."""

from __future__ import annotations

import pytest

from platoon.agent.controller import UpperParams
from platoon.agent.feedforward import LeadLagFilter
from platoon.agent.params import TRACKER_DELAY_S, Calibration
from platoon.agent.stability import HeadwayFloor, Loop
from platoon.sim.analysis.frequency import platoon_min_headway
from platoon.sim.analysis.identification import tracker_delay_s
from tests.oracles import acc_floor_s, cacc_floor_s

UP = UpperParams()
DT = 0.01


def precise(delay_s: float, cacc: bool = True, calibration: Calibration | None = None) -> float:
    """The simulator's scipy-refined h_min for the loop of a car with this calibration, and the
    closed form's (both bisect to 0.1 ms: within 0.2 ms of each other)."""
    cal = calibration or Calibration()
    loop = Loop(
        tau_s=cal.actuator_tau_s, wk_radps=UP.wk_radps, headway_s=1.0, cacc=cacc,
        delay_s=delay_s, tau_ff_s=UP.tau_ff_s, actuator_delay_s=cal.actuator_dead_time_s,
    )  # fmt: skip
    h = platoon_min_headway(loop, 3, tol_s=1e-4, hi_s=3.0)
    assert h == pytest.approx(cacc_floor_s(delay_s, cal) if cacc else acc_floor_s(cal), abs=2e-4)
    return h


@pytest.mark.parametrize("delay_s", [0.01, 0.11, 0.21, 0.3])
def test_the_floor_is_the_analysis_h_min_for_the_delay(delay_s: float) -> None:
    """The coarse grid and the 2 ms bisection against the scipy-refined search: within 1 %
    (the README's table: 0.176 s at 0 ms and 0.312 s at 100 ms, with the control step)."""
    floor = HeadwayFloor(UP.wk_radps, UP.tau_ff_s, Calibration())
    assert floor.cacc_s(delay_s) == pytest.approx(precise(delay_s), rel=0.01)
    if delay_s in (0.01, 0.11):
        assert precise(delay_s) == pytest.approx({0.01: 0.176, 0.11: 0.312}[delay_s], abs=5e-4)


def test_the_floor_orders_what_the_car_knows() -> None:
    """CACC on a fresh BSM < dCACC on the radar's estimate < ACC (0.566 s, facts.md); a delay
    rounds up to the next 10 ms (never a floor for a fresher link than measured)."""
    floor = HeadwayFloor(UP.wk_radps, UP.tau_ff_s, Calibration())
    assert floor.acc_s() == pytest.approx(precise(0.0, cacc=False), rel=0.01)
    assert floor.acc_s() == pytest.approx(0.566, abs=0.005)
    assert floor.cacc_s(0.06) < floor.dcacc_s() < floor.acc_s()
    assert floor.cacc_s(0.101) == floor.cacc_s(0.11) > floor.cacc_s(0.1)


# Cars whose low-level loop is slower than the simulated Fusion's: more lag, a longer dead time.
SLOWER = {
    "lag": Calibration(actuator_tau_s=0.35),
    "dead-time": Calibration(actuator_dead_time_s=0.05),
}


@pytest.mark.parametrize("delay_s", [0.01, 0.21])
@pytest.mark.parametrize("name", list(SLOWER))
def test_a_slower_car_gets_the_wider_floor_of_its_own_loop(name: str, delay_s: float) -> None:
    """The floor is that of the configured calibration's loop: the precise search's h_min for it
    within the same 1 %, and wider than the default car's by more than the two floors'
    tolerances together (the default car's floor, found first, is not reused for it)."""
    cal = SLOWER[name]
    default = HeadwayFloor(UP.wk_radps, UP.tau_ff_s, Calibration()).cacc_s(delay_s)
    floor = HeadwayFloor(UP.wk_radps, UP.tau_ff_s, cal).cacc_s(delay_s)
    assert floor == pytest.approx(precise(delay_s, calibration=cal), rel=0.01)
    assert floor > 1.02 * default


def test_the_dcacc_floor_is_the_configured_trackers() -> None:
    """dCACC's floor is CACC's at the calibration's tracker delay: a staler tracker, a wider
    floor, the precise search's within 1 %."""
    cal = Calibration(tracker_delay_s=0.5)
    floor = HeadwayFloor(UP.wk_radps, UP.tau_ff_s, cal)
    default = HeadwayFloor(UP.wk_radps, UP.tau_ff_s, Calibration())
    assert floor.dcacc_s() == floor.cacc_s(0.5)
    assert floor.dcacc_s() == pytest.approx(precise(0.5, calibration=cal), rel=0.01)
    assert floor.dcacc_s() > 1.02 * default.dcacc_s()


@pytest.mark.parametrize("noisy", [False, True])
def test_dcacc_delay_is_the_trackers(noisy: bool) -> None:
    """TRACKER_DELAY_S against the tracker's phase at 2 rad/s (where dCACC's |Gamma|
    peaks near its floor): the constant is no fresher than the tracker, by at most 0.06 s."""
    d = tracker_delay_s(2.0, noisy)
    assert d <= TRACKER_DELAY_S <= d + 0.06


def test_a_new_headway_keeps_a_held_input_steady() -> None:
    """F(s) changes h mid-run (the held headway widens): in steady state for a held input it
    stays there (its state carries over), and its next step is the new h's."""
    f = LeadLagFilter(UP.tau_ff_s, 0.3, DT)
    f.reset(1.5)
    assert f.step(1.5) == pytest.approx(1.5)
    f.set_headway(0.45)
    assert f.step(1.5) == pytest.approx(1.5)
    g = LeadLagFilter(UP.tau_ff_s, 0.45, DT)
    g.reset(1.5)
    assert f.step(0.0) == pytest.approx(g.step(0.0))
