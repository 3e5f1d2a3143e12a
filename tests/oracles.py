"""Closed forms the tests check the code against, written here apart from the code under test.

The string transfer function of the predecessor-only CACC loop (``platoon.sim.analysis.frequency``'s
docstring; Ploeg et al., IEEE TCST 2014): the low-level loop G = e^(-delta s)/(tau s + 1) (the
car's identified one, ``Calibration``), the PD K = kD s + kP with kP = wK^2, kD = wK (the paper's
choice), the feedforward F = (tau_ff s + 1)/(h s + 1) (paper eq. 4) on the predecessor's
acceleration theta seconds old:

    Gamma(s) = A_i/A_(i-1) = G (K + F e^(-theta s) s^2) / (s^2 + G K (1 + h s)).

Evaluated directly from that expression (numpy's complex arithmetic), not from the agent's
recursion over the platoon (``platoon.agent.stability.platoon_responses``), which is what it
checks: both model the same loop, so they agree to rounding where the model is right, and a
wrong term in either shows.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from scipy import optimize

from platoon.agent.params import Calibration, UpperParams

CAL = Calibration()
UP = UpperParams()


def gamma_abs(
    w_radps: np.ndarray, headway_s: float, delay_s: float, cal: Calibration = CAL, cacc: bool = True
) -> np.ndarray:
    """|Gamma(jw)| of the module docstring for a car of calibration ``cal`` (default: the
    simulated Fusion's) and the controller's default gains; ACC (``cacc`` False) is F = 0."""
    tau, delta = cal.actuator_tau_s, cal.actuator_dead_time_s
    wk, tau_ff = UP.wk_radps, UP.tau_ff_s
    s = 1j * np.asarray(w_radps, dtype=float)
    g = np.exp(-delta * s) / (tau * s + 1.0)
    k = wk * s + wk * wk
    f = (tau_ff * s + 1.0) / (headway_s * s + 1.0) if cacc else 0.0 * s
    e = np.exp(-delay_s * s)
    return np.asarray(np.abs(g * (k + f * e * s * s) / (s * s + g * k * (1.0 + headway_s * s))))


def gamma_peak(
    headway_s: float, delay_s: float, cal: Calibration = CAL, cacc: bool = True
) -> float:
    """sup_w |Gamma(jw)| on a log grid over 0.01-100 rad/s, refined by a bounded search
    around the grid's largest value."""
    w = np.logspace(-2.0, 2.0, 4000)
    m = gamma_abs(w, headway_s, delay_s, cal, cacc)
    i = int(np.argmax(m))
    res = optimize.minimize_scalar(
        lambda x: -float(gamma_abs(np.array([x]), headway_s, delay_s, cal, cacc)[0]),
        bounds=(w[max(i - 1, 0)], w[min(i + 1, w.size - 1)]),
        method="bounded",
    )
    return max(float(m[i]), -float(res.fun))


def smallest_headway_s(
    peak: Callable[[float], float], limit: float, lo_s: float = 0.05, hi_s: float = 2.0
) -> float:
    """The smallest headway h with peak(h) <= limit, by bisection to 0.1 ms: peak falls with h
    across the limit once (the predecessor-only loop amplifies below its floor, not above)."""
    assert peak(lo_s) > limit >= peak(hi_s)
    while hi_s - lo_s > 1e-4:
        mid = 0.5 * (lo_s + hi_s)
        lo_s, hi_s = (mid, hi_s) if peak(mid) > limit else (lo_s, mid)
    return hi_s


def cacc_floor_s(delay_s: float, cal: Calibration = CAL) -> float:
    """The smallest string-stable headway, sup_w |Gamma(jw)| <= 1, at the BSM delay delay_s."""
    return smallest_headway_s(lambda h: gamma_peak(h, delay_s, cal), 1.0 + 1e-9)


def acc_floor_s(cal: Calibration = CAL) -> float:
    """ACC's (no feedforward)."""
    return smallest_headway_s(lambda h: gamma_peak(h, 0.0, cal, cacc=False), 1.0 + 1e-9)
