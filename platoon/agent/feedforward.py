"""The paper's feedforward filter F(s) = (tau s + 1)/(h s + 1) (eq. 4), discretised exactly.

Written as a direct feed-through plus a first-order low-pass,

    F(s) = tau/h + (1 - tau/h) / (h s + 1),

and discretised with a zero-order hold on the input (step invariance): for a piecewise-constant
input, which is what a received BSM value held between messages is, the discrete output equals
the continuous one at every sample. With a = exp(-T/h):

    y_k     = (tau/h) u_k + (1 - tau/h) z_k
    z_(k+1) = a z_k + (1 - a) u_k
"""

from __future__ import annotations

import math


class LeadLagFilter:
    """F(s) = (tau s + 1)/(h s + 1) at sample time dt_s; keeps its one state between calls."""

    __slots__ = ("_a", "_c", "_d", "_z")

    def __init__(self, tau_s: float, headway_s: float, dt_s: float) -> None:
        if tau_s < 0.0 or headway_s <= 0.0 or dt_s <= 0.0:
            raise ValueError("LeadLagFilter needs tau >= 0, h > 0 and dt > 0")
        self._a = math.exp(-dt_s / headway_s)
        self._d = tau_s / headway_s
        self._c = 1.0 - self._d
        self._z = 0.0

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
