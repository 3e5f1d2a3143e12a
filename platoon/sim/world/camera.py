"""A Mobileye-like camera: the own lane's left and right boundaries as the DBC's lane frames.

Each frame (``CameraParams.period_s``, 20 Hz: within the 15-36 Hz of facts.md) the camera, at
the top of the windshield ``offset_m`` behind the front bumper, sees the boundaries of the lane
its car is in and reports each as the cubic of paper eqs. (10-11),

    y(x) = C0 + C1 x + C2 x^2 + C3 x^3     (camera axes: x forward, y to the left; C2 is the
                                            coefficient, half the curvature)

fitted by least squares to the true boundary at points from ``near_m`` to ``view_range_m``
ahead. Noise per frame (facts.md, "Mobileye-class lane output": C0 good to about +-0.1 m near the
car, C1 to about +-0.002 rad, read as 2 sigma): 0.05 m, 0.001 rad, and an assumed 1e-5 1/m on
C2 and 1e-7 1/m^2 on C3 (about 0.04 m of lateral error at 60 m each). The quality is 3 for a
line seen; where its paint is worn (the scene's ``lane_loss``) the line is withheld: quality 0,
the coefficients 0 and a view range of 0, as the camera sends it.
"""

from __future__ import annotations

import math

import msgspec
import numpy as np

from platoon.agent.perception import LaneLine
from platoon.sim.scene.road import Road
from platoon.sim.world.radar import normals, uniforms

NONE_LINE = LaneLine(0.0, 0.0, 0.0, 0.0, 0, 0.0)


class CameraParams(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    period_s: float = 0.05
    offset_m: float = 1.9  # the camera behind the front bumper (where the radar sits)
    near_m: float = 3.0
    view_range_m: float = 60.0
    samples: int = 12
    c0_sigma_m: float = 0.05
    c1_sigma_rad: float = 0.001
    c2_sigma_per_m: float = 1e-5
    c3_sigma_per_m2: float = 1e-7


class LaneCamera:
    """One car's camera."""

    __slots__ = ("_ahead", "_ahead2", "_fit", "_noisy", "_p", "_seed", "_sigma", "_u", "_vehicle")

    def __init__(self, params: CameraParams, seed: int, vehicle: int, noisy: bool) -> None:
        self._p = params
        self._seed = seed
        self._vehicle = vehicle
        self._noisy = noisy
        self._u = np.linspace(params.near_m, params.view_range_m, params.samples)
        # The fit at fixed distances ahead in the camera's axes: y there (interpolated along
        # the boundary), times the least-squares pseudo-inverse of their Vandermonde matrix.
        self._fit = np.linalg.pinv(np.vander(self._u, 4, increasing=True))
        # Where along the road to sample, a little beyond the grid at both ends.
        self._ahead = np.concatenate([[self._u[0] - 2.0], self._u, [self._u[-1] + 3.0]])
        self._ahead2 = np.concatenate([self._ahead, self._ahead])
        self._sigma = np.asarray(
            [params.c0_sigma_m, params.c1_sigma_rad, params.c2_sigma_per_m, params.c3_sigma_per_m2]
        )[:, None]

    def frame(
        self,
        frame_no: int,
        road: Road,
        s_front_m: float,
        d_m: float,
        heading_rad: float,
        lane_d: tuple[float, float],
        missing: tuple[bool, bool],
    ) -> tuple[LaneLine, LaneLine]:
        """(left, right) of the car at (s_front, d) with heading ``heading_rad``, in the lane
        whose boundaries lie at offsets ``lane_d`` = (left, right)."""
        p = self._p
        s_cam = s_front_m - p.offset_m
        cx, cy, _ = road.pose(s_cam, d_m)
        c, s = math.cos(heading_rad), math.sin(heading_rad)
        k = len(self._ahead)
        # Both boundaries in one go: k points along the road at each one's offset.
        X, Y, _ = road.points(s_cam + self._ahead2, np.repeat(np.asarray(lane_d), k))
        dx, dy = X - cx, Y - cy
        x = c * dx + s * dy
        y = -s * dx + c * dy
        # Sampled along the road, the points lie at distances x a little off the grid (the
        # road turns): y at the grid by interpolation, then the fit, both sides at once.
        grid = np.empty((len(self._u), 2))
        grid[:, 0] = np.interp(self._u, x[:k], y[:k])
        grid[:, 1] = np.interp(self._u, x[k:], y[k:])
        coef = self._fit @ grid  # (C0..C3, side)
        if self._noisy:  # (4 coefficients, 2 sides) standard normals
            u = uniforms((self._seed, self._vehicle, frame_no, 0x4341), np.arange(2), 8)
            coef = coef + self._sigma * normals(u[0::2], u[1::2])
        lines = []
        for side in (0, 1):
            if missing[side]:
                lines.append(NONE_LINE)
                continue
            c0, c1, c2, c3 = coef[:, side].tolist()
            lines.append(LaneLine(c0, c1, c2, c3, 3, p.view_range_m))
        return lines[0], lines[1]
