"""Perception: from the radar's tracks to the in-lane target the controller follows.

Today the in-lane test is the paper's fallback for a road whose lane lines are not visible: the
nearest track (longitudinally) whose lateral offset is inside half a lane width straight ahead
(eqs. 8-9: x = r cos(theta), y = r sin(theta), the radar at the front bumper). The perception
issue adds the camera's lane boundaries (eqs. 10-16) here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

LANE_HALF_WIDTH_M = 1.75  # a 3.5 m lane


@dataclass(slots=True)
class RadarTrack:
    range_m: float
    angle_deg: float  # positive to the right (ESR convention)
    range_rate_mps: float
    status: int


def select_in_lane_target(tracks: list[RadarTrack], lane_half_width_m: float) -> RadarTrack | None:
    """Nearest track (longitudinally) with |lateral offset| < half a lane width (eqs. 8-9)."""
    best: RadarTrack | None = None
    best_x = math.inf
    for tr in tracks:
        if tr.status == 0:
            continue
        a = math.radians(tr.angle_deg)
        x = tr.range_m * math.cos(a)
        y = tr.range_m * math.sin(a)
        if abs(y) < lane_half_width_m and x < best_x:
            best, best_x = tr, x
    return best
