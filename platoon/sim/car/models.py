"""What the simulator hands the agent of each car model: its calibration and its controller's
limits, as a real car's configuration carries its own (``platoon.agent.params``).

A car knows itself from its configuration, never from the simulator's plant. For the simulated
models of the catalogue (``platoon.vehicle.VEHICLE_MODELS``) that configuration is made here:

- ``CALIBRATIONS``: each model's loops as ``python -m platoon.sim.analysis.identification
  --vehicle-model NAME`` identified them (its test identifies them again and holds them to a
  rounding step);
- ``agent_control``: the run's control parameters with the car's own nominal model for the
  low-level loop (its road load, drive force and lags: the PI's gain schedule comes from them),
  its braking capability (the run's deceleration limit, or what its brakes can do if that is
  less) and the feedforward's tau from its calibration.
"""

from __future__ import annotations

from typing import Final

import msgspec

from platoon.agent.longitudinal import ControlParams
from platoon.agent.params import LOW_LEVEL_TAU_S, Calibration
from platoon.vehicle import VehicleParams

CALIBRATIONS: Final[dict[str, Calibration]] = {
    "fusion": Calibration(),  # (its defaults are the Fusion's)
    "truck-40t": Calibration(
        actuator_tau_s=0.243, actuator_dead_time_s=0.0127, low_level_tau_s=0.238,
        tracker_delay_s=0.3, brake_response_s=0.52, brake_response_latency_s=0.2,
        brake_response_slow_s=0.58,
    ),
    "box-truck": Calibration(
        actuator_tau_s=0.244, actuator_dead_time_s=0.0117, low_level_tau_s=0.236,
        tracker_delay_s=0.3, brake_response_s=0.43, brake_response_latency_s=0.2,
        brake_response_slow_s=0.44,
    ),
}  # fmt: skip


def calibration_of(name: str | None) -> Calibration:
    """Model ``name``'s calibration; a vehicle table of the run's own (None) or a model added
    to the catalogue without one gets the Fusion's (what every car had before the catalogue)."""
    if name is None:
        return Calibration()
    return CALIBRATIONS.get(name, Calibration())


def agent_control(
    control: ControlParams, vehicle: VehicleParams, calibration: Calibration
) -> ControlParams:
    """The control parameters of a car of ``vehicle`` with ``calibration`` in a run whose
    configuration says ``control`` (module docstring). The feedforward's tau is the run's if
    it sets one other than the Fusion's default (a study of the knob), else the car's own."""
    up = control.upper
    decel = min(up.decel_max_mps2, vehicle.max_brake_decel_mps2)
    tau_ff = calibration.low_level_tau_s if up.tau_ff_s == LOW_LEVEL_TAU_S else up.tau_ff_s
    if decel == up.decel_max_mps2 and tau_ff == up.tau_ff_s and vehicle == control.lowlevel.vehicle:
        return control  # (the Fusion in a default run: the same object)
    return msgspec.structs.replace(
        control,
        upper=msgspec.structs.replace(up, decel_max_mps2=decel, tau_ff_s=tau_ff),
        lowlevel=msgspec.structs.replace(control.lowlevel, vehicle=vehicle),
    )
