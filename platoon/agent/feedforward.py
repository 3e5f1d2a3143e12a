"""The paper's feedforward filter F(s) = (tau s + 1)/(h s + 1) (eq. 4), discretised exactly.

Written as a direct feed-through plus a first-order low-pass,

    F(s) = tau/h + (1 - tau/h) / (h s + 1),

and discretised with a zero-order hold on the input (step invariance): for a piecewise-constant
input, which is what a received BSM value held between messages is, the discrete output equals
the continuous one at every sample. With a = exp(-T/h):

    y_k     = (tau/h) u_k + (1 - tau/h) z_k
    z_(k+1) = a z_k + (1 - a) u_k

Multi-vehicle look-ahead (issue 13). Vehicle i hears the BSMs of the vehicles its topology
names (``AgentConfig.lookahead``: the world says which, and how many places ahead each is):

- ``pred`` (R = 1, the default and the paper's): the predecessor only;
- ``R predecessors`` (``--lookahead R``): the predecessor and the vehicles 2..R places ahead;
- ``pred+leader`` (``--lookahead-topology pred+leader``): the predecessor and the leader.

The vehicles beyond the predecessor ("far" terms, j places ahead, their BSM position and speed
moved on to now by the BSM's age as ``AgentCore`` does for the predecessor) enter the loop as

    e_j      = (x_(i-j) - x_i - sum of the lengths of i-1..i-j - j s0)/j - h v_i
    de_j/dt  = (v_(i-j) - v_i)/j - h a_i
    e_fb     = (1 - w_x) e_1 + w_x mean_j e_j          (the spacing error per vehicle, j ahead)
    de_fb/dt = (1 - w_v) de_1/dt + w_v mean_j de_j/dt
    u_ff     = (1 - w_a) a_(i-1) + w_a mean_j L(s) a_(i-j),   L(s) = 1/(tau_L s + 1)
    a_des    = kP e_fb + kD de_fb/dt + F(s) u_ff

(e_j is the average spacing error over the j gaps up to vehicle i-j; all terms equal the
predecessor's ones in steady following.) The weights (``UpperParams.lookahead_*``): w_x = 0.9,
w_v = 0.1, w_a = 0.65, tau_L = 0.05 s, chosen by minimising the analytic smallest string-stable
headway of ``platoon.sim.analysis.frequency.platoon_responses`` at 100 ms V2V latency with R = 2
(with the low-level loop as ``platoon-experiment string-stability`` models it: 0.31 s with the
predecessor only, 0.23 s so). The same weights do worse elsewhere: R = 3 and pred+leader are
above R = 1, and at large headways (about 1.5 s at 100 ms) the loop with look-ahead is string
unstable again; they are parameters, not a general optimum. The far terms act only while CACC
does (a fresh verified BSM of the radar target's predecessor); a far vehicle whose BSM is stale
or missing drops its terms (the others share its weight), never the controller; the far weight
fades in over ``ff_fade_s`` when the first far term appears and is cut when the last goes (the
rate limiter keeps the step in a_des within the jerk limits).
"""

from __future__ import annotations

import math


class LeadLagFilter:
    """F(s) = (tau s + 1)/(h s + 1) at sample time dt_s; keeps its one state between calls."""

    __slots__ = ("_a", "_c", "_d", "_dt", "_tau", "_z")

    def __init__(self, tau_s: float, headway_s: float, dt_s: float) -> None:
        if tau_s < 0.0 or headway_s <= 0.0 or dt_s <= 0.0:
            raise ValueError("LeadLagFilter needs tau >= 0, h > 0 and dt > 0")
        self._tau, self._dt = tau_s, dt_s
        self._z = 0.0
        self.set_headway(headway_s)

    def set_headway(self, headway_s: float) -> None:
        """Another h from the next step on; the state (the low-pass's output) carries over, so
        a held input gives the same output before and after."""
        self._a = math.exp(-self._dt / headway_s)
        self._d = self._tau / headway_s
        self._c = 1.0 - self._d

    def reset(self, u: float = 0.0) -> None:
        """Put the filter in steady state for a constant input u (output u)."""
        self._z = u

    def step(self, u: float) -> float:
        z = self._z
        y = self._d * u + self._c * z
        self._z = self._a * z + (1.0 - self._a) * u
        return y

    @property
    def coefficients(self) -> tuple[list[float], list[float]]:
        """(numerator, denominator) in powers of z^-1, for comparison with scipy."""
        a, d, c = self._a, self._d, self._c
        # Y/U = d + c (1 - a) z^-1 / (1 - a z^-1)
        return [d, c * (1.0 - a) - d * a], [1.0, -a]


class LowPass:
    """L(s) = 1/(tau s + 1) at sample time dt_s, zero-order hold on the input (exact for a held
    input): y_k = z_k, z_(k+1) = a z_k + (1 - a) u_k with a = exp(-dt/tau); tau = 0 passes the
    input through."""

    __slots__ = ("_a", "_z")

    def __init__(self, tau_s: float, dt_s: float) -> None:
        if tau_s < 0.0 or dt_s <= 0.0:
            raise ValueError("LowPass needs tau >= 0 and dt > 0")
        self._a = math.exp(-dt_s / tau_s) if tau_s > 0.0 else 0.0
        self._z = 0.0

    def reset(self, u: float = 0.0) -> None:
        self._z = u

    def step(self, u: float) -> float:
        if self._a == 0.0:
            return u
        y = self._z
        self._z = self._a * y + (1.0 - self._a) * u
        return y
