"""The linearised platoon loop and the smallest string-stable headway for a link: what the agent
needs to know which headway it may hold: one that can never collide.

The loop (``platoon.sim.analysis.frequency`` derives it and checks it against scipy; the symbols are
its module docstring's): the low-level loop G(s) = e^(-delta s)/(tau s + 1), the PD K(s) = kD s +
kP, the spacing policy e = gap - s0 - h v and the feedforward F(s) = (tau_ff s + 1)/(h s + 1) on the
predecessor's acceleration received theta seconds late,

    Gamma(s) = A_i/A_(i-1) = G (K + F e^(-theta s) s^2) / (s^2 + G K (1 + h s)),

with the look-ahead's far terms as ``platoon_responses`` gives them; L2 string stable when
sup_w |Gamma(jw)| <= 1. ACC is the same loop with F = 0.

What theta is for each way the agent can know its predecessor's acceleration:

- CACC: the age of the BSM the loop uses, as the agent measures it (``LinkMonitor``): the
  radio's latency plus the hold between messages (a 10 Hz BSM held for 100 ms is, at the
  frequencies that matter, a delay of half its period), longer under loss;
- degraded CACC (dCACC, Ploeg et al. 2015): the radar tracker's estimate of the target's
  acceleration (``perception.TargetTracker``), which lags the true acceleration by about
  ``Calibration.tracker_delay_s`` in the band where |Gamma| peaks;
- ACC: no feedforward.

``HeadwayFloor`` answers "the smallest string-stable headway for this theta" fast enough for an
agent's start-up and loop (a coarse frequency grid and a bisection to 2 ms, cached per 10 ms of
theta); the simulator's analysis keeps the precise, scipy-refined search. Its G(s) and the
tracker's delay are the car's own (``Calibration``: each car's configuration carries them).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from functools import lru_cache

import numpy as np

from platoon.agent.params import Calibration


@dataclass(frozen=True)
class Loop:
    """The linearised loop of one homogeneous platoon (the module docstring's symbols)."""

    tau_s: float
    wk_radps: float
    headway_s: float
    cacc: bool
    delay_s: float = 0.0
    tau_ff_s: float | None = None
    lookahead: int = 1
    topology: str = "preds"
    w_position: float = 0.9
    w_speed: float = 0.1
    w_accel: float = 0.65
    far_filter_s: float = 0.05
    # A dead time in the low-level loop, G = e^(-delta s)/(tau s + 1): what a first-order fit
    # of a step response leaves out (the 50 Hz commands' hold, the actuators' own lags).
    actuator_delay_s: float = 0.0

    def far_places(self, i: int) -> list[int]:
        """How many places ahead each far vehicle of follower i is (the world's rule)."""
        if not self.cacc or self.lookahead < 2 or i < 2:
            return []
        if self.topology == "pred+leader":
            return [i]
        return list(range(2, min(self.lookahead, i) + 1))


def platoon_responses(w_radps: np.ndarray, loop: Loop, vehicles: int) -> np.ndarray:
    """H_i(jw) = A_i/A_0 for i = 0..vehicles-1 (rows), by the module docstring's recursion."""
    w = np.asarray(w_radps, dtype=float)
    s = 1j * w
    kp, kd = loop.wk_radps**2, loop.wk_radps
    h, th = loop.headway_s, loop.delay_s
    tff = loop.tau_s if loop.tau_ff_s is None else loop.tau_ff_s
    g = np.exp(-loop.actuator_delay_s * s) / (loop.tau_s * s + 1.0)
    e = np.exp(-th * s)
    f = (tff * s + 1.0) / (h * s + 1.0) if loop.cacc else np.zeros_like(s)
    lp = 1.0 / (loop.far_filter_s * s + 1.0)
    px = e * (1.0 / s**2 + th / s + th * th / 2.0)
    pv = e * (1.0 / s + th)
    out = np.empty((vehicles, w.size), dtype=complex)
    out[0] = 1.0
    for i in range(1, vehicles):
        far = loop.far_places(i)
        wx, wv, wa = (loop.w_position, loop.w_speed, loop.w_accel) if far else (0.0, 0.0, 0.0)
        prev = out[i - 1]
        c = kp * (1.0 / s**2 + h / s) + kd * (1.0 / s + h)
        r = kp * (1.0 - wx) * prev / s**2 + kd * (1.0 - wv) * prev / s
        r = r + f * e * (1.0 - wa) * prev
        if far:
            n = len(far)
            inv_j = sum(1.0 / j for j in far) / n
            c = c + kp * wx * (inv_j - 1.0) / s**2 + kd * wv * (inv_j - 1.0) / s
            for j in far:
                hj = out[i - j]
                r = r + (kp * wx * px + kd * wv * pv) * hj / (j * n) + f * e * wa * lp * hj / n
        out[i] = g * r / (1.0 + g * c)
    return out


# A coarse log grid over the band where the loops' |Gamma| peaks (ACC's below 1 rad/s, CACC's
# at 1-6 rad/s): the floor is a safety margin's input, not a research result.
_W_RADPS = np.logspace(-2.0, 1.7, 400)
# The floor's resolution in delay: every delay is rounded up to it (a floor is never that of a
# fresher link than measured), and the floors are cached per step.
DELAY_STEP_S = 0.01
# The floor held is rounded up to this (the held headway moves in steps of it, not with every
# 10 ms of the measured delay).
FLOOR_STEP_S = 0.025


def held_floor_s(floor_s: float, margin: float) -> float:
    """The headway an agent holds for a floor: the floor times 1 + ``margin``, rounded up to
    ``FLOOR_STEP_S`` (the world's formed start places its cars at the same)."""
    steps = math.ceil(floor_s * (1.0 + margin) / FLOOR_STEP_S - 1e-9)
    return round(steps * FLOOR_STEP_S, 9)  # (24 x 0.025 is 0.6000000000000001)


def peak_gain(loop: Loop) -> float:
    """sup |Gamma(jw)| of the predecessor-only loop on the coarse grid."""
    return float(np.max(np.abs(platoon_responses(_W_RADPS, loop, 2)[1])))


def min_headway_s(loop: Loop, lo_s: float = 0.01, hi_s: float = 3.0, tol_s: float = 0.002) -> float:
    """Smallest headway with peak gain <= 1 (the predecessor-only loop is string stable on a
    half-line of headways), by bisection on the coarse grid; ``hi_s`` when none below is."""

    def stable(h: float) -> bool:
        return peak_gain(_with_headway(loop, h)) <= 1.0 + 1e-6

    if stable(lo_s):
        return lo_s
    if not stable(hi_s):
        return hi_s
    while hi_s - lo_s > tol_s:
        mid = 0.5 * (lo_s + hi_s)
        lo_s, hi_s = (lo_s, mid) if stable(mid) else (mid, hi_s)
    return hi_s


@lru_cache(maxsize=1024)
def _floor_s(loop: Loop) -> float:
    """``min_headway_s``, once per loop in a process (the in-process simulator's cars share the
    gains: each would otherwise search the same floors again)."""
    return min_headway_s(loop)


def _with_headway(loop: Loop, h: float) -> Loop:
    return replace(loop, headway_s=h)


class HeadwayFloor:
    """The smallest string-stable headway of one car's loop, per way of knowing the predecessor's
    acceleration (module docstring), for its controller's gains and its calibration (the
    low-level loop's tau and dead time, the tracker's delay); cached per 10 ms of delay. Two
    cars with different calibrations have different loops, so never share a cached floor."""

    __slots__ = ("_acc", "_cache", "_loop", "_tracker_delay_s")

    def __init__(self, wk_radps: float, tau_ff_s: float, calibration: Calibration) -> None:
        self._loop = Loop(
            tau_s=calibration.actuator_tau_s, wk_radps=wk_radps, headway_s=1.0, cacc=True,
            tau_ff_s=tau_ff_s, actuator_delay_s=calibration.actuator_dead_time_s,
        )  # fmt: skip
        self._tracker_delay_s = calibration.tracker_delay_s
        self._cache: dict[int, float] = {}
        self._acc: float | None = None

    def cacc_s(self, delay_s: float) -> float:
        """With the predecessor's acceleration delay_s old (rounded up to 10 ms)."""
        k = max(0, math.ceil(delay_s / DELAY_STEP_S - 1e-9))
        got = self._cache.get(k)
        if got is None:
            got = self._cache[k] = _floor_s(replace(self._loop, delay_s=k * DELAY_STEP_S))
        return got

    def dcacc_s(self) -> float:
        """With the radar tracker's estimate of it."""
        return self.cacc_s(self._tracker_delay_s)

    def acc_s(self) -> float:
        """Without it (ACC)."""
        if self._acc is None:
            self._acc = _floor_s(replace(self._loop, cacc=False))
        return self._acc
