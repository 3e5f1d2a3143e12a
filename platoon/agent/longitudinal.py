"""The agent's longitudinal stack: upper controller (PD + feedforward) into the low-level PI.

This is the object the in-process simulator steps and the agent process runs: one code path.
"""

from __future__ import annotations

from collections.abc import Sequence

from platoon.agent.controller import AheadTerm, UpperController
from platoon.agent.lowlevel import LowLevelController
from platoon.agent.params import ControlParams as ControlParams

SAFE_STOP_DECEL_MPS2 = 3.0  # controlled braking when the agent leaves (not an emergency stop)


class LongitudinalController:
    """Measurements in, drive-by-wire commands (throttle 0..1, brake m/s^2) out."""

    __slots__ = ("lowlevel", "upper")

    def __init__(self, params: ControlParams) -> None:
        self.upper = UpperController(params.upper, params.dt_s)
        self.lowlevel = LowLevelController(params.lowlevel, params.dt_s)

    def step(
        self,
        v_mps: float,
        a_mps2: float,
        gap_m: float | None,
        range_rate_mps: float,
        a_pred_mps2: float | None,
        a_smooth_mps2: float | None = None,
        ahead: Sequence[AheadTerm] = (),
        a_est_mps2: float | None = None,
    ) -> tuple[float, float]:
        """``a_mps2``: the own acceleration as fast as it is measured (the low-level loop's
        feedback); ``a_smooth_mps2``: the same smoothed, for the spacing law's h a term
        (default: ``a_mps2``)."""
        upper = self.upper
        a_up = a_mps2 if a_smooth_mps2 is None else a_smooth_mps2
        a_des = upper.step(gap_m, range_rate_mps, v_mps, a_up, a_pred_mps2, ahead, a_est_mps2)
        return self.lowlevel.step(a_des, a_mps2, v_mps, upper.holding)

    def safe_stop(
        self, v_mps: float, a_mps2: float, decel_mps2: float = SAFE_STOP_DECEL_MPS2
    ) -> tuple[float, float]:
        """Command for a safe exit: throttle released, controlled braking (then hold)."""
        if v_mps < self.upper.stop_speed_mps:
            return self.lowlevel.step(0.0, a_mps2, v_mps, hold=True)
        return 0.0, decel_mps2
