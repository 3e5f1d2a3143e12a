"""The platoon's safety model: what it promises, under which assumptions, and the headway that
keeps the promise when one thing fails at the worst moment.

**The promise.** A follower does not collide with the car ahead of it, at any headway the user
asks, while the agent drives (the headway it holds may be wider than asked: ``single_fault_s``
and the string-stable floor, ``platoon.agent.stability``, the larger of the two). A research
run that switches the floor off (``UpperParams.headway_floor``) gives both up, and its summary
says so.

**The assumptions** (after Shalev-Shwartz, Shammah and Shashua 2017, "On a Formal Model of Safe
and Scalable Self-driving Cars", Responsibility-Sensitive Safety, Definition 1):

- the car ahead may brake at its full capability ``b_ahead`` at any moment, with no warning:
  its deceleration steps from whatever it was (the worst case of any jerk);
- at that moment any one of these may happen as well: the radio drops (a blackout, a burst of
  loss), one sensor drops out, a BSM lies, the agent of a car dies. With the radio gone the
  radar still sees the brake; with the radar gone (silent for three scans: a fault, a
  controlled stop) the predecessor's BSMs still tell it, and the controlled stop brakes at
  least as they say; a BSM that lies about braking can only make the car brake early. The
  slower of the two paths sets the response to bound. (A dead agent is not the agent's case:
  its car falls back on the driver and the car's own AEB, which the simulator models.)
- the own car, during its response time ``rho``, keeps accelerating at up to ``a_accel`` (the
  comfort envelope's limit at speed, ISO 15622's 2 m/s^2), then brakes at its capability
  ``b_own``.

**The distance** (RSS's safe longitudinal distance, both cars at speed v when the car ahead
starts braking):

    d(v) = v rho + a_accel rho^2 / 2 + (v + a_accel rho)^2 / (2 b_own) - v^2 / (2 b_ahead)

and the headway that keeps it, with the spacing policy's standstill distance s0 and the room
``margin`` the emergency layer leaves at the end of a stop:

    h_sf(v) = (d(v) + margin - s0) / v

held at the car's highest speed (its set speed), where it is largest for cars of equal braking
(h_sf grows with v as long as s0 > margin). ``rho`` is the car's and its agent's response as one
equivalent dead time (the radar's scan and tracker or the BSM's period and the sensor's
timeout, the control law and its emergency layer, the drive-by-wire command period, the
brake's lag): ``Calibration.brake_response_s``, identified on the car by the smallest headway
that survives a predecessor's full-braking step with either path lost at its onset
(``platoon.sim.analysis.identification``).
"""

from __future__ import annotations

import math

from platoon.agent.params import Calibration, UpperParams


def rss_distance_m(
    v_mps: float, rho_s: float, a_accel_mps2: float, b_own_mps2: float, b_ahead_mps2: float
) -> float:
    """RSS's safe longitudinal distance (module docstring): the gap that a car at v_mps, which
    responds ``rho_s`` late and accelerates at up to a_accel meanwhile, needs so as not to hit a
    car ahead at v_mps that brakes at b_ahead from now on. Never negative."""
    v_resp = v_mps + a_accel_mps2 * rho_s
    d = (
        v_mps * rho_s
        + 0.5 * a_accel_mps2 * rho_s * rho_s
        + v_resp * v_resp / (2.0 * b_own_mps2)
        - v_mps * v_mps / (2.0 * b_ahead_mps2)
    )
    return d if d > 0.0 else 0.0


def single_fault_s(
    calibration: Calibration, params: UpperParams, b_ahead_mps2: float | None = None
) -> float:
    """The smallest time headway that keeps the promise (module docstring) at the car's set
    speed: the own car's response ``Calibration.brake_response_s``, its acceleration limit at
    that speed and its braking capability ``UpperParams.decel_max_mps2``; the car ahead
    brakes at ``b_ahead_mps2`` (default: as the own car, one platoon of one model)."""
    from platoon.agent.controller import accel_limit_mps2  # (compiled; imports params too)

    v = params.set_speed_mps
    b_own = params.decel_max_mps2
    b_ahead = b_own if b_ahead_mps2 is None else b_ahead_mps2
    d = rss_distance_m(v, calibration.brake_response_s, accel_limit_mps2(v, params), b_own, b_ahead)
    h = (d + params.emergency_margin_m - params.standstill_m) / v
    return h if h > 0.0 and math.isfinite(h) else 0.0
