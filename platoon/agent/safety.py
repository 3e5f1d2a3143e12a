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
  its deceleration steps from whatever it was (the worst case of any jerk). Its BSMs say what
  that is (``Bsm.brake_capability_mps2``, the most its agent brakes at), used while they are
  the radar target's; a car ahead that has not said (no BSM yet, none that says, a car cut in,
  or an ACC that hears none) brakes as a passenger car may (``UpperParams.unknown_brake_mps2``).
  A driver or an AEB that takes over a car brakes up to its tyres' limit, beyond what its
  agent says (the Fusion: 9.5 m/s^2 against 9): as for a dead agent below, the promise is the
  agents';
- at that moment any one of these may happen as well: the radio drops (a blackout, a burst of
  loss), one sensor drops out, a BSM lies, the agent of a car dies. With the radio gone the
  radar still sees the brake; with the radar gone (silent for three scans: a fault, a
  controlled stop) the predecessor's BSMs still tell it, and the controlled stop brakes at
  least as they say; a BSM that lies about braking can only make the car brake early. The
  slower of the two paths sets the response to bound. (A dead agent is not the agent's case:
  its car falls back on the driver and the car's own AEB, which the simulator models.)
- the own car, during its response time ``rho``, keeps accelerating at up to ``a_accel``: the
  comfort envelope's limit at speed (ISO 15622's 2 m/s^2) or what its powertrain can give
  there on a flat road, the smaller (``platoon.vehicle.accel_capability_mps2``: a loaded
  truck gains almost nothing at motorway speed); then it brakes at its capability ``b_own``.

**The distance** (RSS's safe longitudinal distance, both cars at speed v when the car ahead
starts braking). The car ahead stops in v^2 / (2 b_ahead). The own car runs on for ``rho``,
gaining up to ``a_accel``, to v + a_accel rho, and then brakes at b = min(b_own, b_ahead)
(braking harder than the car ahead only puts it further back at every moment, so the weaker of
the two is the bound), stopping in (v + a_accel rho)^2 / (2 b). With b <= b_ahead its speed stays
above that of the car ahead until it stops (their difference, (a_accel + b_ahead) rho at the end
of the response, only grows while both move), so the gap shrinks until it stands: the two stopping
points decide (RSS's Lemma 2). It does not reach the car ahead if the gap is at least

    d(v) = v rho + a_accel rho^2 / 2 + (v + a_accel rho)^2 / (2 b) - v^2 / (2 b_ahead)

With b_own < b_ahead (a truck behind a car) the last two terms leave v^2 (1/b_own - 1/b_ahead)
/ 2, which grows with the square of the speed: a truck that brakes at 5 m/s^2 behind a car that
brakes at 9 needs 58 m more at 36 m/s. The headway that keeps it, with the spacing policy's
standstill distance s0 and the room ``margin`` the emergency layer leaves at the end of a stop:

    h_sf(v) = (d(v) + margin - s0) / v

held at the speed where it is largest, up to the car's highest (its set speed): with a constant
a_accel h_sf grows with v as long as s0 > margin (and the braking difference's term grows with
v), but what the powertrain can gain falls with speed, so it is taken over the speeds from
``LOW_SPEED_MPS`` to the set speed, every ``SPEED_STEP_MPS``. (Below ISO 15622's 5 m/s a time
headway is not what keeps a car apart: the standstill distance and the agent's low-speed
envelope are, and h_sf grows without bound there once d(0) exceeds s0 - margin.) ``rho`` is the
car's and its agent's response as one equivalent dead time (the radar's scan and tracker or the
BSM's period and the sensor's timeout, the control law and its emergency layer, the
drive-by-wire command period, the brake's lag): ``Calibration.brake_response_s``, identified on
the car by the smallest headway that survives a predecessor's full-braking step with either path
lost at its onset (``platoon.sim.analysis.identification``), over a link without latency, and
again over one of ``brake_response_latency_s`` L1 (``brake_response_slow_s``): the BSMs' path,
the one left with the radar gone, is later on a slower link. Over a link of latency L

    rho(L) = rho_0 + (rho_1 - rho_0) L / L1          for L <= L1
    rho(L) = rho_1 + (L - L1)                        beyond (the BSM's delay passes through)

with L the latency the car measures (``latency_s``: the predecessor's BSMs' age as they
arrive, less the control cycle that polls them): the headway that lets the car stop behind its
predecessor when that brakes at its full capability after the link's delay.

**Which order a platoon prefers.** Weakest brakes first. Behind a vehicle that brakes less hard
than it can itself, a car holds about what it would behind its own kind (it need brake no
harder than the one ahead: b is the weaker), while a vehicle behind one that brakes harder holds
the difference of their stopping distances on top, about two seconds at motorway speed for a
truck behind a car. So trucks lead and cars follow, as ENSEMBLE sets each truck's gap by its
braking capability.
"""

from __future__ import annotations

import math

from platoon.agent.params import Calibration, UpperParams
from platoon.vehicle import VehicleParams, accel_capability_mps2

SPEED_STEP_MPS = 1.0  # the speeds the headway is held at, up to the set speed (its docstring)
LOW_SPEED_MPS = 5.0


def rss_distance_m(
    v_mps: float, rho_s: float, a_accel_mps2: float, b_own_mps2: float, b_ahead_mps2: float
) -> float:
    """RSS's safe longitudinal distance (module docstring): the gap that a car at v_mps, which
    responds ``rho_s`` late and accelerates at up to a_accel meanwhile, then brakes at b_own,
    needs so as not to hit a car ahead at v_mps that brakes at b_ahead from now on. Never
    negative."""
    v_resp = v_mps + a_accel_mps2 * rho_s
    b = b_own_mps2 if b_own_mps2 < b_ahead_mps2 else b_ahead_mps2
    d = (
        v_mps * rho_s
        + 0.5 * a_accel_mps2 * rho_s * rho_s
        + v_resp * v_resp / (2.0 * b)
        - v_mps * v_mps / (2.0 * b_ahead_mps2)
    )
    return d if d > 0.0 else 0.0


def response_s(calibration: Calibration, latency_s: float | None) -> float:
    """rho(L) (module docstring) over a link of latency_s (None or <= 0: none measured)."""
    rho0 = calibration.brake_response_s
    if latency_s is None or latency_s <= 0.0:
        return rho0
    l1, rho1 = calibration.brake_response_latency_s, calibration.brake_response_slow_s
    if latency_s <= l1:
        return rho0 + (rho1 - rho0) * latency_s / l1
    return rho1 + (latency_s - l1)


def single_fault_s(
    calibration: Calibration,
    params: UpperParams,
    b_ahead_mps2: float | None = None,
    vehicle: VehicleParams | None = None,
    latency_s: float | None = None,
) -> float:
    """The smallest time headway that keeps the promise (module docstring) at every speed up
    to the car's set speed: the own car's response ``response_s`` (over a link of
    ``latency_s``), its acceleration at each speed (the comfort limit, and with ``vehicle`` its
    nominal model's capability) and its braking capability ``UpperParams.decel_max_mps2``; the
    car ahead brakes at ``b_ahead_mps2`` (default: as the own car)."""
    from platoon.agent.controller import accel_limit_mps2  # (compiled; imports params too)

    top = params.set_speed_mps
    b_own = params.decel_max_mps2
    b_ahead = b_own if b_ahead_mps2 is None else b_ahead_mps2
    rho = response_s(calibration, latency_s)
    first = math.ceil(LOW_SPEED_MPS / SPEED_STEP_MPS)
    speeds = [SPEED_STEP_MPS * k for k in range(first, math.ceil(top / SPEED_STEP_MPS))] + [top]
    worst = 0.0
    for v in speeds:
        a_accel = accel_limit_mps2(v, params)
        if vehicle is not None:
            a_accel = min(a_accel, accel_capability_mps2(v, vehicle))
        d = rss_distance_m(v, rho, a_accel, b_own, b_ahead)
        h = (d + params.emergency_margin_m - params.standstill_m) / v
        if h > worst and math.isfinite(h):
            worst = h
    return worst
