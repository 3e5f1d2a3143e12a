"""The discrete F(s) = (tau s + 1)/(h s + 1) against scipy's continuous and ZOH discrete forms."""

import numpy as np
import pytest
from scipy import signal

from platoon.agent.feedforward import LeadLagFilter


@pytest.mark.parametrize(("tau", "h"), [(0.235, 0.6), (0.235, 1.0), (0.5, 0.3)])
def test_step_response_equals_continuous_at_samples(tau: float, h: float) -> None:
    dt = 0.01
    f = LeadLagFilter(tau, h, dt)
    n = 500
    y = np.array([f.step(1.0) for _ in range(n)])
    t = np.arange(n) * dt
    _, y_cont = signal.step(signal.TransferFunction([tau, 1.0], [h, 1.0]), T=t)
    # Step invariance of the zero-order-hold discretisation: equal at every sample.
    assert np.max(np.abs(y - y_cont)) < 1e-9
    assert y[0] == pytest.approx(tau / h)


def test_coefficients_match_scipy_cont2discrete() -> None:
    tau, h, dt = 0.235, 0.6, 0.01
    num, den = LeadLagFilter(tau, h, dt).coefficients
    bd, ad, _ = signal.cont2discrete(([tau, 1.0], [h, 1.0]), dt, method="zoh")
    assert np.allclose(np.ravel(bd), num, atol=1e-12)
    assert np.allclose(ad, den, atol=1e-12)


def test_frequency_response_close_to_continuous() -> None:
    tau, h, dt = 0.235, 0.6, 0.01
    num, den = LeadLagFilter(tau, h, dt).coefficients
    w = np.array([0.1, 1.0, 2.0, 5.0])
    _, hd = signal.freqz(num, den, worN=w * dt)
    _, hc = signal.freqs([tau, 1.0], [h, 1.0], worN=w)
    # The ZOH equivalent is exact for held inputs; for smooth ones its error grows with w dt:
    # under 0.1 % in magnitude up to 1 rad/s, 0.5 % at 2 rad/s, 1 % at 5 rad/s.
    rel = np.abs(np.abs(hd) - np.abs(hc)) / np.abs(hc)
    assert np.all(rel[:2] < 1e-3)
    assert rel[2] < 5e-3
    assert rel[3] < 1e-2


def test_state_is_kept_between_calls_and_reset_is_steady_state() -> None:
    f = LeadLagFilter(0.235, 0.6, 0.01)
    f.reset(2.0)
    assert f.step(2.0) == pytest.approx(2.0)
    a = [f.step(0.0) for _ in range(3)]
    assert a[0] > a[1] > a[2] > 0.0  # decays from the kept state, not from zero
