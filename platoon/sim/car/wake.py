"""The wake: how much of its isolated aerodynamic drag a vehicle in a platoon has, from the gap to
the vehicle ahead and the gap to the vehicle behind.

The fitted model is Hussein and Rakha's (IEEE Trans. Veh. Technol. 71(2):1199-1208, 2022,
"Vehicle Platooning Impact on Drag Coefficients and Energy/Fuel Saving Implications", its power
fits as the public ``ems0029/dissertation`` repository transcribes them in
``validation_analysis/functions/aero_benefit_hussein.m``; ``shared/reference/facts.md``): per
position, the drag-coefficient ratio

    r(g) = a g^b + c    below g0 (g in m, at least 2 m, as the transcription clamps it), 1 beyond

fitted to heavy trucks in two- and four-truck platoons at equal gaps. A vehicle's ratio from its
own two gaps:

- nothing within reach ahead, a vehicle behind at g_b: the two-truck leader's r_L(g_b) (the
  follower's push on its wake);
- a vehicle ahead at g_f and none behind: the two-truck follower's r_F(g_f) when the vehicle
  ahead leads (nothing ahead of it within reach), else the four-truck trail's r_T(g_f) (the
  deeper wake of two or more ahead);
- vehicles on both sides: the four-truck middle's r_M(g_f), fitted at g_b = g_f, with the push
  from behind moved to the real rear gap, r_M(g_f) r_L(g_b) / r_L(g_f) (equal gaps: r_M
  itself), but never more than with no one behind (a vehicle far behind pushes nothing; the
  third of four, with two ahead, has the trail's r_T where that is less: the fit's "middle"
  is the mean of the second and the third).

"Within reach" is the fits' range: 480 m, the farthest g0. The fits are the trucks'; another
vehicle's gaps are taken in units of the pair's mean length, as multiples of a 16.5 m
tractor-semitrailer's (an assumption: the wake's extent scales with the bodies that make it,
which no fit here covers). Zabat et al.'s scale-model cars (SAE 940421) interact more strongly
within half a car length and more weakly beyond one than this scaling gives them: car savings
are indicative.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Final


@dataclass(frozen=True)
class PowerFit:
    """r(g) = a g^b + c for 2 m <= g < g0 (g below 2 m: as at 2 m); 1 from g0 on."""

    a: float
    b: float
    c: float
    g0_m: float

    def ratio(self, gap_m: float) -> float:
        if gap_m >= self.g0_m:
            return 1.0
        g = gap_m if gap_m > MIN_GAP_M else MIN_GAP_M
        r = self.a * g**self.b + self.c
        return r if r < 1.0 else 1.0


MIN_GAP_M: Final = 2.0
LEADER_2: Final = PowerFit(0.7231, 0.0919, 0.0, 34.0181)
FOLLOWER_2: Final = PowerFit(0.2241, 0.1369, 0.5016, 320.0)
MIDDLE_4: Final = PowerFit(0.1522, 0.2111, 0.5260, 217.27)
TRAIL_4: Final = PowerFit(0.0726, 0.2842, 0.5794, 480.0)
FIT_LENGTH_M: Final = 16.5  # the tractor-semitrailer the gaps of other vehicles are scaled to
REACH_M: Final = max(LEADER_2.g0_m, FOLLOWER_2.g0_m, MIDDLE_4.g0_m, TRAIL_4.g0_m)


def drag_ratio(gap_ahead_m: float, gap_behind_m: float, ahead_led: bool) -> float:
    """The drag-coefficient ratio of a vehicle (module docstring) from its gaps, in the fits'
    metres (``scaled_gap_m``; ``math.inf``: none), and whether the vehicle ahead leads
    (nothing within reach ahead of it)."""
    if gap_ahead_m >= REACH_M:
        return LEADER_2.ratio(gap_behind_m)
    no_one_behind = (FOLLOWER_2 if ahead_led else TRAIL_4).ratio(gap_ahead_m)
    if gap_behind_m >= REACH_M:
        return no_one_behind
    pushed = (
        MIDDLE_4.ratio(gap_ahead_m) * LEADER_2.ratio(gap_behind_m) / LEADER_2.ratio(gap_ahead_m)
    )
    return pushed if pushed < no_one_behind else no_one_behind


def scaled_gap_m(gap_m: float, length_ahead_m: float, length_behind_m: float) -> float:
    """A gap between two vehicles in the fits' metres: as a multiple of their mean length,
    times ``FIT_LENGTH_M`` (a gap that is not one, NaN or negative: none, ``math.inf``)."""
    if not gap_m >= 0.0:
        return math.inf
    return gap_m * FIT_LENGTH_M / (0.5 * (length_ahead_m + length_behind_m))


def drag_ratios(
    gaps_m: list[float], ahead: list[int | None], lengths_m: list[float]
) -> list[float]:
    """Every vehicle's drag ratio: ``ahead[i]`` the vehicle right ahead of vehicle i in its
    lane (None: none), ``gaps_m[i]`` from its rear to vehicle i's front, ``lengths_m`` the
    vehicles'. Vehicle i's gap behind is that of the vehicle that has it ahead (the nearest,
    if two do). (The world's hot path, every radar scan: ``scaled_gap_m`` written out.)"""
    n = len(lengths_m)
    inf = math.inf
    g = [inf] * n
    behind = [inf] * n
    for i in range(n):
        j = ahead[i]
        if j is not None:
            gap = gaps_m[i]
            if gap >= 0.0:
                gi = g[i] = gap * (2.0 * FIT_LENGTH_M) / (lengths_m[j] + lengths_m[i])
                if gi < behind[j]:
                    behind[j] = gi
    out = []
    for i in range(n):
        j = ahead[i]
        out.append(drag_ratio(g[i], behind[i], j is None or g[j] >= REACH_M))
    return out
