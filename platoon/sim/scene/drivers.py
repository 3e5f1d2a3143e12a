"""Driver models. The Intelligent Driver Model (paper eqs. 5-7; Treiber, Hennecke, Helbing 2000).

    dv/dt = a (1 - (v/v0)^delta - (s*(v, dv)/s)^2)                          (6)
    s*    = s0 + v T + v dv / (2 sqrt(a b)),   dv = v - v_lead             (7)

Parameters after facts.md: delta = 4, s0 = 2 m, T = 1.0 s, a = 1.0 m/s^2, b = 1.5 m/s^2.

A speed-tracking driver (the driven leader, ``platoon.sim.scene.profiles.DrivenLeader``), as Plexe's
leader tracks its profile with a car of the platoon's model:

    a_cmd = a_ref + k_v (v_ref - v)

limited as a car's driver assistance limits it (the followers' envelope, ``UpperParams``).
"""

from __future__ import annotations

import math
from typing import Annotated

import msgspec

Pos = Annotated[float, msgspec.Meta(gt=0.0)]


class IdmParams(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    accel_mps2: Pos = 1.0
    decel_mps2: Pos = 1.5
    time_gap_s: Pos = 1.0
    min_gap_m: Annotated[float, msgspec.Meta(ge=0.0)] = 2.0
    delta: Pos = 4.0


def idm_desired_gap_m(v_mps: float, dv_mps: float, p: IdmParams) -> float:
    """Eq. (7), with the usual floor at zero for a fast-receding leader."""
    s_star = (
        p.min_gap_m
        + v_mps * p.time_gap_s
        + v_mps * dv_mps / (2.0 * math.sqrt(p.accel_mps2 * p.decel_mps2))
    )
    return s_star if s_star > 0.0 else 0.0


def idm_accel(
    v_mps: float, v0_mps: float, gap_m: float | None, dv_mps: float, p: IdmParams
) -> float:
    """Eq. (6). gap_m is None on a free road."""
    free = 1.0 - math.pow(v_mps / v0_mps, p.delta)
    if gap_m is None:
        return p.accel_mps2 * free
    s_star = idm_desired_gap_m(v_mps, dv_mps, p)
    return p.accel_mps2 * (free - (s_star / max(gap_m, 1e-3)) * (s_star / max(gap_m, 1e-3)))


def idm_equilibrium_gap_m(v_mps: float, v0_mps: float, p: IdmParams) -> float:
    """Gap at which eq. (6) gives zero acceleration behind a leader at the same speed v < v0.

    From 0 = 1 - (v/v0)^delta - ((s0 + v T)/s)^2:  s_e = (s0 + v T) / sqrt(1 - (v/v0)^delta).
    """
    return (p.min_gap_m + v_mps * p.time_gap_s) / math.sqrt(1.0 - math.pow(v_mps / v0_mps, p.delta))


def speed_tracking_accel(
    v_mps: float, v_ref_mps: float, a_ref_mps2: float, gain_per_s: float
) -> float:
    """a_cmd = a_ref + k_v (v_ref - v): the reference's acceleration fed forward, the speed
    error fed back."""
    return a_ref_mps2 + gain_per_s * (v_ref_mps - v_mps)
