"""The linearised loop's |Gamma(jw)| (scipy) against closed forms and against the simulator."""

import math

import msgspec
import numpy as np
import pytest
from scipy import signal

from platoon.agent.controller import UpperParams
from platoon.agent.lowlevel import LOW_LEVEL_TAU_S
from platoon.config import V2VParams
from platoon.sim.analysis.frequency import (
    acc_low_frequency_min_headway,
    gamma_magnitude,
    min_string_stable_headway,
    peak_gamma,
    string_transfer_function,
)
from platoon.sim.backends.inproc import run_inproc
from platoon.sim.config import SimConfig
from platoon.sim.scene.profiles import SinusoidLeader
from platoon.sim.scene.scenarios import Scenario

WK = UpperParams().wk_radps
DT = 0.01


def test_ideal_cacc_is_first_order_low_pass() -> None:
    """tau_ff = tau and no delay: Gamma(s) = 1/(h s + 1) exactly (facts.md)."""
    w = np.logspace(-2, 2, 50)
    for h in (0.3, 0.6, 1.0):
        tf = string_transfer_function(LOW_LEVEL_TAU_S, WK, h, cacc=True)
        _, resp = signal.freqresp(tf, w)
        assert np.allclose(np.abs(resp), 1.0 / np.sqrt(1.0 + (w * h) ** 2), rtol=1e-9)


def test_facts_examples() -> None:
    """facts.md: tau 0.5 s, wK 1 rad/s: ACC peak 1.053 at h = 1.0 s, 1.258 at 0.6 s; wK = 2:
    h_min 0.71 s; CACC tau 0.2 s, wK 2.5: h_min 0.20 / 0.27 / 0.32 s at 50 / 100 / 150 ms."""
    assert peak_gamma(0.5, 1.0, 1.0, cacc=False)[0] == pytest.approx(1.053, abs=5e-4)
    assert peak_gamma(0.5, 1.0, 0.6, cacc=False)[0] == pytest.approx(1.258, abs=5e-4)
    assert min_string_stable_headway(0.5, 2.0, cacc=False) == pytest.approx(0.71, abs=5e-3)
    for delay, h in ((0.05, 0.20), (0.10, 0.27), (0.15, 0.32)):
        assert min_string_stable_headway(0.2, 2.5, True, delay) == pytest.approx(h, abs=6e-3)


def test_acc_min_headway_is_sqrt2_over_wk() -> None:
    assert LOW_LEVEL_TAU_S * WK <= 1.21  # where the low-frequency condition is exact
    h_min = min_string_stable_headway(LOW_LEVEL_TAU_S, WK, cacc=False)
    assert h_min == pytest.approx(acc_low_frequency_min_headway(WK), rel=1e-4)


def simulated_gain(controller: str, h: float, w: float, accel_amp: float = 0.05) -> float:
    """Steady-state |A_1/A_0| of a 2-vehicle run behind a sinusoidal leader at w rad/s, by a
    least-squares fit of sin, cos and offset at w after the transient."""
    period = 2 * math.pi / w
    settle = max(30.0, 3 * period)
    duration = settle + 8 * period
    # Unsigned BSMs: the frequency response does not depend on ECDSA, and it saves 90 % here.
    # Exact sensors: |Gamma| is a property of the control law; CAN quantisation (0.1 m radar range)
    # would swamp the small linear-range amplitudes used here.
    cfg = SimConfig(
        vehicles=2, duration_s=duration, sensors="ideal", v2v=V2VParams(bsm_hz=100.0, sign=False)
    )
    # A research run: the headway asked for, also below the floor its link allows.
    up = msgspec.structs.replace(
        cfg.control.upper, controller=controller, headway_s=h, headway_floor=False
    )
    cfg = msgspec.structs.replace(cfg, control=msgspec.structs.replace(cfg.control, upper=up))
    # About 15 m/s with a small amplitude: the loop stays linear (throttle mode, no limits).
    leader = SinusoidLeader(15.0, accel_amp / w, w / (2 * math.pi), 0.0)
    r = run_inproc(cfg, Scenario("sine", leader, duration, 15.0))
    t, a = r.trace.t_s, r.trace.a_mps2
    m = t >= settle
    basis = np.column_stack([np.sin(w * t[m]), np.cos(w * t[m]), np.ones(m.sum())])
    amps = []
    for i in (0, 1):
        c, *_ = np.linalg.lstsq(basis, a[m, i], rcond=None)
        amps.append(math.hypot(c[0], c[1]))
    return amps[1] / amps[0]


@pytest.mark.parametrize("controller", ["acc", "cacc"])
@pytest.mark.parametrize("w", [0.3, 1.0, 2.0])
def test_simulated_amplification_matches_analysis(controller: str, w: float) -> None:
    """Within 5 % (measured: under 2 %), with the implemented gains, the identified tau and the
    one-step V2V delay of a 100 Hz BSM."""
    h = 0.6
    sim = simulated_gain(controller, h, w)
    ana = gamma_magnitude(w, LOW_LEVEL_TAU_S, WK, h, controller == "cacc", delay_s=DT)[0]
    assert sim == pytest.approx(ana, rel=0.05)


def test_acc_headway_where_string_stability_is_lost_matches_analysis() -> None:
    """Bisection on h with the simulator: unstable where a sinusoidal leader at one of a few low
    frequencies is amplified. Compare with the analysis on the same frequencies and with sup_w."""
    ws = (0.2, 0.35, 0.6)

    def sim_unstable(h: float) -> bool:
        return any(simulated_gain("acc", h, w) > 1.0 for w in ws)

    def ana_unstable(h: float) -> bool:
        return bool(np.max(gamma_magnitude(np.array(ws), LOW_LEVEL_TAU_S, WK, h, False, DT)) > 1)

    # A bracket of 0.12 s around sqrt(2)/wK = 0.566 s, halved 4 times: 0.0075 s, under the
    # 0.01 s tolerance (the ends are checked, so the bracket cannot hide a wrong answer).
    def bisect(unstable, lo: float = 0.50, hi: float = 0.62) -> float:
        assert unstable(lo) and not unstable(hi)
        for _ in range(4):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if unstable(mid) else (lo, mid)
        return 0.5 * (lo + hi)

    h_sim = bisect(sim_unstable)
    h_ana = bisect(ana_unstable)
    assert h_sim == pytest.approx(h_ana, abs=0.01)
    # ... and both sit just under the sup_w bound sqrt(2)/wK = 0.566 s.
    assert h_sim == pytest.approx(min_string_stable_headway(LOW_LEVEL_TAU_S, WK, False), abs=0.03)
