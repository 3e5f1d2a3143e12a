"""The agent's control and sensing parameters: msgspec Structs, read from TOML and validated.

They live apart from the code that runs them (``controller``, ``lowlevel``, ``estimation``,
``longitudinal``, each of which re-exports its own) because those modules are compiled by mypyc
(``platoon/native.py``), and a compiled class loses its keyword arguments (``frozen=True``,
``forbid_unknown_fields=True``), which msgspec needs.
"""

from __future__ import annotations

import sys
from typing import Annotated, Final, Literal

import msgspec

from platoon.vehicle import FUSION, VehicleParams

NonNeg = Annotated[float, msgspec.Meta(ge=0.0)]
Pos = Annotated[float, msgspec.Meta(gt=0.0)]
Weight = Annotated[float, msgspec.Meta(ge=0.0, le=1.0)]

# The simulated Fusion's calibration, identified by ``python -m
# platoon.sim.analysis.identification`` (``Calibration`` says how): ``Calibration``'s defaults. Code
# that drives a car reads the car's ``AgentConfig.calibration``; these name the simulated car's
# numbers for the analyses and tests that study it.
LOW_LEVEL_TAU_S: Final = 0.235
ACTUATOR_TAU_S: Final = 0.243
ACTUATOR_DEAD_TIME_S: Final = 0.0125
TRACKER_DELAY_S: Final = 0.3
BRAKE_RESPONSE_S: Final = 0.43
BRAKE_RESPONSE_LATENCY_S: Final = 0.2
BRAKE_RESPONSE_SLOW_S: Final = 0.55

# A calibration's lag: non-negative and finite (msgspec's ``ge`` rejects nan; the largest float
# as the upper bound rejects inf, which would put nan into the loop's transfer functions).
Lag = Annotated[float, msgspec.Meta(ge=0.0, le=sys.float_info.max)]


class Calibration(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """How the car's own loops respond (seconds), as the agent's analysis models them: the
    numbers that decide the smallest string-stable headway it may hold
    (``platoon.agent.stability.HeadwayFloor``).

    They belong to the car, not to the control law: the same software on a car with a slower
    powertrain or brake, or another radar tracker, has a slower loop and needs a wider floor;
    a car's configuration carries its own, identified on that car (``python -m
    platoon.sim.analysis.identification --vehicle-model NAME`` prints them for a simulated model as
    an ``[agent.calibration]`` table). Defaults: the simulated Fusion's, identified with the
    agent's own low-level controller and tracker.

    - ``actuator_tau_s``, ``actuator_dead_time_s``: the low-level loop a/a_des =
      e^(-delta s)/(tau s + 1) (drive-by-wire commands at 50 Hz, the actuators' lags, the PI),
      fitted in the frequency domain (least squares on the real and imaginary parts of the
      followers' a/a_des behind a multi-sine leader at 25 m/s, 0.5-12.5 rad/s). The dead time
      (the commands' hold, the actuators' own lags) is what a first-order fit leaves out; the
      phase it adds grows with frequency, and without it CACC's smallest headway on a fresh
      link comes out far too small.
    - ``low_level_tau_s``: the same loop as a first-order lag fitted to step responses of a_des
      (+-0.5 m/s^2 from cruising at 5-30 m/s, the first 2 s); the feedforward's tau
      (``UpperParams.tau_ff_s``) defaults to it.
    - ``tracker_delay_s``: how far the radar tracker's estimate of the target's acceleration
      (``perception.TargetTracker``), which degraded CACC feeds forward, lags the true one, as a
      dead time at 2 rad/s (where dCACC's |Gamma| peaks near its smallest stable headway): the
      staler of exact and noisy scans, rounded up to the floor's 10 ms (a floor for a fresher
      estimate than the real one would not be string stable). It is the radar's and the
      tracker's (``SensingParams``), not the vehicle's.
    - ``brake_response_s``: how late the car answers a predecessor's full-braking step when
      one of its two ways of knowing of it is lost at that moment (the radio: the radar alone
      sees it; the radar: the BSMs alone tell it), as one equivalent dead time of the safety
      model's distance (``platoon.agent.safety``): from the smallest headway that survives the
      step at cruising speeds (each h_min + (s0 - margin) / v, the largest over both faults
      and speeds), rounded up to 10 ms. It sets the single-fault floor.
      It is the response over a link without latency; ``brake_response_slow_s`` is the same
      over a link of ``brake_response_latency_s`` (the BSMs' path, which the radar's loss
      leaves, is that much later, and the car's state at the onset differs): the safety model
      interpolates between the two and adds any latency beyond one for one
      (``platoon.agent.safety.response_s``).
    """

    actuator_tau_s: Lag = ACTUATOR_TAU_S
    actuator_dead_time_s: Lag = ACTUATOR_DEAD_TIME_S
    low_level_tau_s: Lag = LOW_LEVEL_TAU_S
    tracker_delay_s: Lag = TRACKER_DELAY_S
    brake_response_s: Lag = BRAKE_RESPONSE_S
    brake_response_latency_s: Annotated[float, msgspec.Meta(gt=0.0, le=10.0)] = (
        BRAKE_RESPONSE_LATENCY_S
    )
    brake_response_slow_s: Lag = BRAKE_RESPONSE_SLOW_S


class SensingParams(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """The agent's calibration of its car's sensors (what the filters assume; the car's own
    numbers, as a production ECU carries them). Defaults: the simulated car's
    (``platoon.sim.car.sensors.SensorParams``), which cites its sources."""

    wheel_speed_sigma_rel: Pos = 0.001
    wheel_speed_sigma_min_mps: Pos = 0.003
    wheel_speed_coarse_below_mps: NonNeg = 1.0
    wheel_speed_coarse_step_mps: NonNeg = 0.1
    accel_noise_sigma_mps2: Pos = 0.03
    # How fast the accelerometer's apparent bias may wander (its drift and the road's grade,
    # which it reads as g sin(theta)): a 1 % grade change over 10 s is 0.03 m/s^2 per sqrt(s).
    accel_bias_walk_mps2_per_sqrt_s: Pos = 0.03
    accel_bias_sigma_mps2: Pos = 0.1  # prior: what a car's bias may be at start
    accel_smoothing_s: NonNeg = 0.1
    radar_scan_period_s: Pos = 0.05  # the ESR's scan
    radar_range_sigma_m: Pos = 0.125
    radar_range_rate_sigma_mps: Pos = 0.06
    # How hard the target may change its acceleration (the tracker's process noise, white jerk
    # of this spectral density, m/s^3 per sqrt(Hz)): cruising, and in a manoeuvre.
    target_jerk_cruise_mps3: Pos = 0.02
    target_jerk_manoeuvre_mps3: Pos = 1.5


class LowLevelParams(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    vehicle: VehicleParams = FUSION
    tau_target_s: Annotated[float, msgspec.Meta(gt=0.0)] = 0.25
    ki_per_s: Annotated[float, msgspec.Meta(ge=0.0)] = 0.2
    integrator_limit_mps2: Annotated[float, msgspec.Meta(ge=0.0)] = 1.5
    switch_band_mps2: Annotated[float, msgspec.Meta(ge=0.0)] = 0.06
    hold_brake_mps2: Annotated[float, msgspec.Meta(gt=0.0)] = 1.5


class UpperParams(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    controller: Literal["acc", "cacc"] = "cacc"
    headway_s: Pos = 0.6
    standstill_m: NonNeg = 2.0
    # wK near the low-level bandwidth 1/tau = 3.8 rad/s (paper): 2.5 rad/s gives kP = 6.25 1/s^2,
    # kD = 2.5 1/s, tau wK = 0.65 (below the 1.21 where the ACC condition kP h^2 >= 2 is exact).
    wk_radps: Pos = 2.5
    # The feedforward's tau: the controller's own parameter (a research knob), whose default is
    # the simulated car's ``Calibration.low_level_tau_s``; a car with another low-level lag sets
    # both.
    tau_ff_s: NonNeg = LOW_LEVEL_TAU_S
    set_speed_mps: Pos = 36.0  # 130 km/h
    cruise_gain_per_s: Pos = 0.5
    accel_max_low_mps2: Pos = 4.0  # ISO 15622 below 5 m/s
    accel_max_high_mps2: Pos = 2.0  # ISO 15622 above 20 m/s
    decel_max_mps2: Pos = 9.0
    jerk_up_mps3: Pos = 5.0
    jerk_down_mps3: Pos = 30.0
    stop_speed_mps: Pos = 0.1
    start_accel_mps2: Pos = 0.3
    ff_fade_s: Pos = 1.0
    ff_decay_s: Pos = 0.2
    # Low-speed envelope behind a stopped car (module docstring).
    target_stopped_mps: Pos = 0.2
    creep_speed_mps: Pos = 1.5  # 5.4 km/h
    creep_accel_mps2: Pos = 1.0
    creep_gain_per_s: Pos = 2.0
    creep_excess_m: NonNeg = 3.0
    creep_stop_s: Pos = 1.0
    # Approach envelope (module docstring): ISO 15622's ACC deceleration is up to 3.5 m/s^2.
    approach_decel_mps2: Pos = 3.0
    approach_gain_per_s: Pos = 2.0
    # A cut-in's gap opened at this rate (module docstring): 11 m of shortfall in about 7 s.
    gap_open_rate_mps: Pos = 1.5
    relief_min_m: NonNeg = 1.0
    # Multi-vehicle look-ahead (platoon.agent.feedforward's docstring): the far vehicles' share
    # of the spacing error, of its rate and of the fed-forward acceleration, and the low pass on
    # a far vehicle's acceleration.
    lookahead_position_weight: Weight = 0.9
    lookahead_speed_weight: Weight = 0.1
    lookahead_accel_weight: Weight = 0.65
    lookahead_filter_s: NonNeg = 0.05
    # Degraded CACC and the held headway (module docstring; the floor: ``platoon.agent.core``).
    # headway_floor False: a research run that studies a headway below the link's floor.
    dcacc: bool = True
    headway_floor: bool = True
    floor_margin: NonNeg = 0.05
    widen_rate_mps: Pos = 1.0
    narrow_after_s: NonNeg = 3.0
    # The time-to-collision emergency layer (module docstring): AEB's full-braking stage acts
    # at a TTC of about 1 s (Euro NCAP's AEB tests); a normal hard stop behind the ``braking``
    # leader reaches 1.03 s at h = 0.6 s, where the law alone suffices.
    ttc_emergency_s: Pos = 1.0
    emergency_margin_m: NonNeg = 0.5
    # How hard a car ahead that has not said (no BSM of it, or none that describes the radar's
    # target: a car cut in) may brake (platoon.agent.safety): a passenger car's, the Fusion's
    # own limit above.
    unknown_brake_mps2: Pos = 9.0


class ControlParams(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    upper: UpperParams = UpperParams()
    lowlevel: LowLevelParams = LowLevelParams()
    dt_s: float = 0.01  # 100 Hz, as the paper's MicroAutoBox loop
