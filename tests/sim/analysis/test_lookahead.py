"""The linearised loop with look-ahead (platoon.sim.analysis.frequency.platoon_responses) against
scipy's transfer functions built another way, against the predecessor-only closed form, and against
a short simulation of the agents."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy import signal

from platoon.agent.controller import UpperParams
from platoon.agent.lowlevel import LOW_LEVEL_TAU_S
from platoon.experiments.stability import Setup, measure
from platoon.sim.analysis.frequency import Loop, follower_gammas, gamma_magnitude, platoon_responses

UP = UpperParams()
WK = UP.wk_radps
W = np.logspace(-2, 1.5, 200)


def lookahead_loop(h: float, delay_s: float = 0.0, lookahead: int = 2, **kw: object) -> Loop:
    return Loop(
        tau_s=LOW_LEVEL_TAU_S, wk_radps=WK, headway_s=h, cacc=True, delay_s=delay_s,
        lookahead=lookahead, w_position=UP.lookahead_position_weight,
        w_speed=UP.lookahead_speed_weight, w_accel=UP.lookahead_accel_weight,
        far_filter_s=UP.lookahead_filter_s, **kw,  # type: ignore[arg-type]
    )  # fmt: skip


def test_predecessor_only_is_the_closed_form_for_every_follower() -> None:
    """R = 1: Gamma_i = Gamma(s) of the module docstring for each i, with delay."""
    for h, d in ((0.6, 0.0), (0.3, 0.11)):
        g = follower_gammas(W, lookahead_loop(h, d, lookahead=1), 6)
        ref = gamma_magnitude(W, LOW_LEVEL_TAU_S, WK, h, True, d)
        assert np.allclose(g, ref[None, :], rtol=1e-9)


def _tf(num: list[float] | np.ndarray, den: list[float] | np.ndarray) -> tuple[np.ndarray, ...]:
    return (np.atleast_1d(np.asarray(num, float)), np.atleast_1d(np.asarray(den, float)))


def test_vehicle_two_with_r2_equals_scipy_rational_transfer_function() -> None:
    """No delay: A_2/A_0 is rational. Built here from polynomials (scipy.signal.freqs) by the
    law in platoon.agent.feedforward's docstring; the recursion evaluates it per frequency."""
    h, tau, wx, wv, wa, tl = 0.4, LOW_LEVEL_TAU_S, 0.9, 0.1, 0.65, 0.05
    kp, kd = WK * WK, WK
    pm, pa = np.polymul, np.polyadd
    # A_1/A_0 = Gamma (module docstring), a polynomial ratio n1/d1.
    fb = [kd, kp]
    den = pa(pm([1.0, 0.0, 0.0], [tau, 1.0]), pm(fb, [h, 1.0]))
    n1 = pa(pm(fb, [h, 1.0]), pm([tau, 1.0], [1.0, 0.0, 0.0]))
    d1 = pm(den, [h, 1.0])
    # Vehicle 2, times s^2 (tau s + 1): A_2 [s^2 (tau s + 1) + C] = R1 A_1 + R0 A_0, with
    # C = kP((1-wx) + wx/2) + kD s((1-wv) + wv/2) + (kP + kD s) h s,
    # R1 = kP(1-wx) + kD(1-wv) s + F(1-wa) s^2, R0 = kP wx/2 + kD wv/2 s + F wa L s^2.
    c = pa([kd * ((1 - wv) + wv / 2), kp * ((1 - wx) + wx / 2)], pm([kd, kp], [h, 0.0]))
    lhs = pa(pm([1.0, 0.0, 0.0], [tau, 1.0]), c)
    # F = (tau s + 1)/(h s + 1), L = 1/(tl s + 1): common denominator (h s + 1)(tl s + 1).
    q = pm([h, 1.0], [tl, 1.0])
    r1 = pa(pm([kd * (1 - wv), kp * (1 - wx)], q), pm(pm([tau, 1.0], [tl, 1.0]), [1 - wa, 0, 0]))
    r0 = pa(pm([kd * wv / 2, kp * wx / 2], q), pm([tau, 1.0], [wa, 0.0, 0.0]))
    # A_2/A_0 = (r1 n1/d1 + r0) / (lhs q)
    num = pa(pm(r1, n1), pm(r0, d1))
    dd = pm(pm(lhs, q), d1)
    _, h2 = signal.freqs(num, dd, worN=W)
    _, h1 = signal.freqs(n1, d1, worN=W)
    got = platoon_responses(W, lookahead_loop(h), 3)
    assert np.allclose(got[1], h1, rtol=1e-9)
    assert np.allclose(got[2], h2, rtol=1e-9)
    # ... and it is not the predecessor-only response (the far terms matter).
    assert np.max(np.abs(np.abs(got[2] / got[1]) - np.abs(h1))) > 0.02


def test_steady_state_gain_is_one_for_every_topology() -> None:
    """A constant time gap: Gamma_i(0) = 1 whatever the weights (the far terms agree then)."""
    for topology in ("preds", "pred+leader"):
        for r in (2, 3):
            loop = lookahead_loop(0.5, 0.1, lookahead=r, topology=topology)
            g = follower_gammas(np.array([1e-4]), loop, 6)
            assert np.allclose(g, 1.0, atol=1e-3)


@pytest.fixture(scope="module")
def measured_r2() -> tuple[Setup, np.ndarray]:
    setup = Setup("cacc", latency_ms=100.0, lookahead=2, vehicles=4, w_radps=(1.4, 2.6, 4.0))
    return setup, measure(setup, 0.25).gammas


def test_simulated_lookahead_gains_match_the_analysis(measured_r2) -> None:  # type: ignore[no-untyped-def]
    """The agents' look-ahead in simulation against the analysis: within 6 % per follower and
    frequency (measured: under 4 %; the first-order model of the low-level loop misses about
    15 ms of its phase at 2-4 rad/s). The predecessor-only analysis is further off for the
    followers with two vehicles ahead: the test sees whether the far terms act."""
    setup, meas = measured_r2
    w = np.asarray(setup.freqs)
    ana = follower_gammas(w, setup.loop(0.25), setup.vehicles)
    assert meas == pytest.approx(ana, rel=0.06)
    pred_only = follower_gammas(w, replace(setup.loop(0.25), lookahead=1), setup.vehicles)
    assert np.max(np.abs(meas[1:] - pred_only[1:]) / pred_only[1:]) > 0.08
