"""Frequency-domain string-stability analysis of the linearised platoon loop (scipy).

With the low-level loop a/a_des = G(s) = 1/(tau s + 1), the PD K(s) = kD s + kP (kP = wK^2,
kD = wK), the spacing policy e = (x_(i-1) - x_i - l) - s0 - h v_i and the feedforward
F(s) = (tau_ff s + 1)/(h s + 1) on the predecessor's acceleration received theta seconds late:

    A_i = G [K (A_(i-1) - A_i)/s^2 - K h A_i/s + F e^(-theta s) A_(i-1)]

    Gamma(s) = A_i/A_(i-1) = G (K + F e^(-theta s) s^2) / (s^2 + G K (1 + h s))

ACC is the same with F = 0. For theta = 0 and tau_ff = tau, Gamma(s) = 1/(h s + 1) exactly.
L2 string stability: sup_w |Gamma(jw)| <= 1 (Ploeg et al., IEEE TCST 2014; facts.md).

Multi-vehicle look-ahead (``platoon.agent.feedforward``'s law, weights w_x, w_v, w_a, the far
low pass L(s) = 1/(tau_L s + 1)): a far vehicle j places ahead is heard through its BSM, theta
old, moved on to now by its speed and acceleration as the agent does, so with E = e^(-theta s)

    X_(i-j) -> E (1/s^2 + theta/s + theta^2/2) A_(i-j) = P_x A_(i-j)
    V_(i-j) -> E (1/s + theta) A_(i-j)               = P_v A_(i-j)

and A_i = G (r_i - c A_i), i.e. A_i = G r_i / (1 + G c), with (means over the far set J_i)

    c   = kP [(1 - w_x)(1/s^2 + h/s) + w_x (mean 1/(j s^2) + h/s)]
        + kD [(1 - w_v)(1/s + h)     + w_v (mean 1/(j s)   + h)]
    r_i = kP [(1 - w_x) A_(i-1)/s^2 + w_x mean P_x A_(i-j)/j]
        + kD [(1 - w_v) A_(i-1)/s   + w_v mean P_v A_(i-j)/j]
        + F E [(1 - w_a) A_(i-1) + w_a mean L A_(i-j)]

With the far set empty this is the predecessor-only loop above. The followers' transfer
functions differ now (vehicle 1 has nobody but the leader ahead), so the recursion is solved
per frequency from H_0 = 1 (H_i = A_i/A_0) and Gamma_i = H_i/H_(i-1); the platoon is string
stable when sup_w |Gamma_i(jw)| <= 1 for every follower i >= 2 (the run summary's definition,
DESIGN.md).
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
from scipy import optimize, signal

# The loop itself lives with the agent, which needs it to know which headway it may hold.
from platoon.agent.stability import Loop, platoon_responses

__all__ = [
    "Loop",
    "acc_low_frequency_min_headway",
    "follower_gammas",
    "gamma_magnitude",
    "min_string_stable_headway",
    "peak_gamma",
    "platoon_min_headway",
    "platoon_peak_gamma",
    "platoon_responses",
    "string_transfer_function",
]  # fmt: skip


def _polys(
    tau_s: float, wk_radps: float, headway_s: float, tau_ff_s: float | None, cacc: bool
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    kp, kd = wk_radps * wk_radps, wk_radps
    g_den = [tau_s, 1.0]
    k = [kd, kp]
    # Denominator of Gamma times (tau s + 1): s^2 (tau s + 1) + K (1 + h s)
    den = np.polyadd(np.polymul([1.0, 0.0, 0.0], g_den), np.polymul(k, [headway_s, 1.0]))
    fb_num = np.asarray(k, dtype=float)  # G K -> K over the common (tau s + 1)
    if cacc:
        tff = tau_s if tau_ff_s is None else tau_ff_s
        # F s^2 = (tff s + 1) s^2 / (h s + 1)
        ff_num = np.polymul([tff, 1.0], [1.0, 0.0, 0.0])
        ff_den = np.asarray([headway_s, 1.0])
    else:
        ff_num = np.asarray([0.0])
        ff_den = np.asarray([1.0])
    return fb_num, ff_num, ff_den, den


def string_transfer_function(
    tau_s: float, wk_radps: float, headway_s: float, cacc: bool, tau_ff_s: float | None = None
) -> signal.TransferFunction:
    """Gamma(s) without V2V delay, as a scipy TransferFunction."""
    fb_num, ff_num, ff_den, den = _polys(tau_s, wk_radps, headway_s, tau_ff_s, cacc)
    num = np.polyadd(np.polymul(fb_num, ff_den), ff_num)
    return signal.TransferFunction(num, np.polymul(den, ff_den))


def gamma_magnitude(
    w_radps: np.ndarray | float,
    tau_s: float,
    wk_radps: float,
    headway_s: float,
    cacc: bool,
    delay_s: float = 0.0,
    tau_ff_s: float | None = None,
) -> np.ndarray:
    """|Gamma(jw)|, with the fed-forward acceleration delayed by delay_s."""
    w = np.atleast_1d(np.asarray(w_radps, dtype=float))
    fb_num, ff_num, ff_den, den = _polys(tau_s, wk_radps, headway_s, tau_ff_s, cacc)
    _, fb = signal.freqs(fb_num, den, worN=w)
    _, ff = signal.freqs(ff_num, np.polymul(den, ff_den), worN=w)
    return np.asarray(np.abs(fb + ff * np.exp(-1j * w * delay_s)))


def peak_gamma(
    tau_s: float,
    wk_radps: float,
    headway_s: float,
    cacc: bool,
    delay_s: float = 0.0,
    tau_ff_s: float | None = None,
) -> tuple[float, float]:
    """(sup_w |Gamma(jw)|, the w where it is reached), on a log grid refined by a bounded search."""
    w = np.logspace(-3, 2, 2000)
    mag = gamma_magnitude(w, tau_s, wk_radps, headway_s, cacc, delay_s, tau_ff_s)
    i = int(np.argmax(mag))
    lo, hi = w[max(i - 1, 0)], w[min(i + 1, w.size - 1)]
    res = optimize.minimize_scalar(
        lambda x: (
            -float(gamma_magnitude(x, tau_s, wk_radps, headway_s, cacc, delay_s, tau_ff_s)[0])
        ),
        bounds=(lo, hi),
        method="bounded",
    )
    if -res.fun > mag[i]:
        return float(-res.fun), float(res.x)
    return float(mag[i]), float(w[i])


def min_string_stable_headway(
    tau_s: float,
    wk_radps: float,
    cacc: bool,
    delay_s: float = 0.0,
    tau_ff_s: float | None = None,
    tol: float = 1e-6,
) -> float:
    """Smallest h with sup |Gamma| <= 1, by bisection (peak > 1 below it, <= 1 above)."""
    lo, hi = 1e-3, 5.0
    if peak_gamma(tau_s, wk_radps, lo, cacc, delay_s, tau_ff_s)[0] <= 1.0 + 1e-9:
        return lo
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        if peak_gamma(tau_s, wk_radps, mid, cacc, delay_s, tau_ff_s)[0] > 1.0 + 1e-9:
            lo = mid
        else:
            hi = mid
    return hi


def acc_low_frequency_min_headway(wk_radps: float) -> float:
    """kP h^2 >= 2 with kP = wK^2: h_min = sqrt(2)/wK (facts.md; exact while tau wK <= 1.21)."""
    return math.sqrt(2.0) / wk_radps


def follower_gammas(w_radps: np.ndarray, loop: Loop, vehicles: int) -> np.ndarray:
    """|Gamma_i(jw)| = |H_i/H_(i-1)| for the followers i = 1..vehicles-1 (rows)."""
    hs = platoon_responses(w_radps, loop, vehicles)
    return np.asarray(np.abs(hs[1:] / hs[:-1]))


def platoon_peak_gamma(loop: Loop, vehicles: int) -> float:
    """max over followers i >= 2 (i = 1 for two vehicles) of sup_w |Gamma_i(jw)|, on a log
    grid of w refined around the peak by a bounded search."""
    w = np.logspace(-3, 2, 1500)
    mags = follower_gammas(w, loop, vehicles)
    rows = mags[1:] if vehicles > 2 else mags
    flat = np.max(rows, axis=0)
    k = int(np.argmax(flat))
    lo, hi = w[max(k - 1, 0)], w[min(k + 1, w.size - 1)]
    res = optimize.minimize_scalar(
        lambda x: (
            -float(
                np.max(
                    follower_gammas(np.array([x]), loop, vehicles)[1:]
                    if vehicles > 2
                    else follower_gammas(np.array([x]), loop, vehicles)
                )
            )
        ),
        bounds=(lo, hi),
        method="bounded",
    )
    return max(float(flat[k]), float(-res.fun))


def platoon_min_headway(
    loop: Loop, vehicles: int, tol_s: float = 1e-4, margin: float = 1e-9, hi_s: float = 1.5
) -> float:
    """Smallest headway with ``platoon_peak_gamma`` <= 1 + margin: the first stable one on a
    0.01 s grid from 0.01 s up (with look-ahead the loop is string unstable again at large
    headways, so the stable set is a window, not a half-line), refined by bisection against
    the unstable grid point below it; hi_s when none up to hi_s is stable."""

    def unstable(h: float) -> bool:
        return platoon_peak_gamma(replace(loop, headway_s=h), vehicles) > 1.0 + margin

    step = 0.01
    lo = step
    if not unstable(lo):
        return lo
    while True:
        hi = lo + step
        if hi > hi_s:
            return hi_s
        if not unstable(hi):
            break
        lo = hi
    while hi - lo > tol_s:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if unstable(mid) else (lo, mid)
    return hi
