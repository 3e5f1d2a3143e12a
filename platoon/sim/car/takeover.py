"""A car whose drive-by-wire kit has timed out: what its driver and its own AEB do.

The kit (Dataspeed, ``shared/reference/facts.md``) disables itself 100 ms after the agent's
last command and leaves the pedals to the driver. From then on the agent commands nothing;
the car has what a production car has and nothing more:

- its driver (``driver_brake_mps2``): no pedal for the reaction time t_r after the hand-back,
  then an emergency brake application whose demand ramps linearly to b over the build-up time
  T_b and is held to the stop. With the plant's first-order brake lag tau on top, a car at v
  (no road load) stops

      s = v^2 / (2 b) + v (T_b / 2 + tau) - b (T_b^2 / 24 + tau^2 / 2)

  after the onset of the demand (the ramp and the lag each delay the deceleration by their
  mean time, T_b/2 and tau; the last term is what the shape of the two gives back), provided
  the car still moves when the deceleration has built up;
- its own AEB (``aeb_stage``): on its own radar (the vehicle truly ahead in its lane, within
  the radar's range; no V2V), the time to collision TTC = gap / closing speed escalates it
  through a forward collision warning, partial braking and full braking at falling TTC
  thresholds; it lets go when TTC is above the warning's threshold again (or nothing closes
  in). It engages only within its speed window, and acts only once the kit has handed back:
  while the agent commands, the agent's own TTC layer is the car's emergency braking, and the
  simulator gives production AEB no say there.

Optionally the kit itself brakes on its time-out (``TakeoverParams.kit_brake_mps2``): a
Dataspeed kit whose watchdog counter is in use can apply the brakes on a watchdog event until
the driver takes control (its ROS driver, dbw_mkz_can ``DbwNode::faultWatchdog``: "Alerting
driver and applying brakes"); at what deceleration is not published, so by default it does
not. The brake the car gets is the largest of the three demands.
"""

from __future__ import annotations

from typing import Annotated

import msgspec

from platoon.units import KMH_PER_MPS

Positive = Annotated[float, msgspec.Meta(gt=0.0)]
NonNeg = Annotated[float, msgspec.Meta(ge=0.0)]

# AEB stages, in the order they escalate.
AEB_OFF, AEB_WARNING, AEB_PARTIAL, AEB_FULL = 0, 1, 2, 3
AEB_STAGE_NAMES = ("off", "warning", "partial braking", "full braking")


class DriverParams(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """The driver the kit hands the car back to."""

    # Green, "How long does it take to stop?", Transportation Human Factors 2(3), 2000:
    # perception-brake time about 0.7-0.75 s when the signal is expected, 1.25 s for an
    # unexpected but common one (a lead car's brake lights), 1.5 s for a surprise. The driver
    # of a CACC car watches the road but expects the automation to brake; the kit drops out
    # without a warning, so the car ahead braking, and the own car not, is a surprise. Studies
    # of silent ACC failures find brake reactions slower still than under plain cruise control
    # (Bianchi Piccinini et al., Human Factors 62(7), 2020), so 1.5 s is on the driver's side.
    # Counted from the hand-back.
    reaction_s: NonNeg = 1.5
    # From the foot's first touch of the pedal to its peak force: 704 +- 70 ms after driving
    # with cruise control or ACC (Jammes et al., "Emergency braking is affected by the use of
    # cruise control", Traffic Injury Prevention 18(6), 2017). The demand ramps over it.
    buildup_s: NonNeg = 0.7
    # The emergency brake's deceleration; None: the car's tyre limit. Brake assist turns a
    # fast stab at the pedal into the greatest deceleration the tyres allow, and every new car
    # in the EU has had it since 24 February 2011 (Regulation (EC) 78/2009; UN R139 for the
    # system's approval).
    decel_mps2: Positive | None = None


class AebParams(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """The car's own AEB, staged after a production system: Mercedes-Benz PRE-SAFE Brake
    (Mercedes-Benz TechCenter, "PRE-SAFE Brake"; Euro NCAP Advanced reward 2010). Euro NCAP's
    AEB Car-to-Car protocol scores what a system achieves, not how it stages, hence a
    production system's published staging."""

    enabled: bool = True
    # What its radar sees: the Delphi ESR's long range (facts.md).
    range_m: Positive = 174.0
    # It engages between 30 and 200 km/h (Euro NCAP's 2010 reward); once engaged it stays
    # until the threat is over, at whatever speed.
    min_speed_mps: NonNeg = 30.0 / KMH_PER_MPS
    max_speed_mps: Positive = 200.0 / KMH_PER_MPS
    # About 2.6 s before the computed impact: visual and acoustic warning.
    warning_ttc_s: Positive = 2.6
    # About 1.6 s before: autonomous partial braking up to 0.4 g, "around 4 m/s^2 or approx.
    # 40 % of the maximum braking force".
    partial_ttc_s: Positive = 1.6
    partial_decel_mps2: NonNeg = 4.0
    # About 0.6 s before: autonomous emergency (full) braking; None: the car's tyre limit.
    full_ttc_s: Positive = 0.6
    full_decel_mps2: Positive | None = None

    def __post_init__(self) -> None:
        if not self.full_ttc_s <= self.partial_ttc_s <= self.warning_ttc_s:
            raise ValueError(
                "AEB thresholds: expected full_ttc_s <= partial_ttc_s <= warning_ttc_s"
            )
        if self.min_speed_mps > self.max_speed_mps:
            raise ValueError("AEB speed window: expected min_speed_mps <= max_speed_mps")


class TakeoverParams(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """What the car does once its drive-by-wire kit has timed out."""

    # The kit disables itself after 100 ms without a command (facts.md).
    kit_timeout_s: Positive = 0.1
    # The kit's own brake on its time-out (a watchdog event): none by default (module
    # docstring).
    kit_brake_mps2: NonNeg = 0.0
    driver: DriverParams = DriverParams()
    aeb: AebParams = AebParams()


def driver_brake_mps2(t_s: float, p: DriverParams, tyre_limit_mps2: float) -> float:
    """The driver's brake demand t_s after the hand-back (m/s^2): 0 before t_r, then
    b (t - t_r) / T_b up to b, then b."""
    b = tyre_limit_mps2 if p.decel_mps2 is None else p.decel_mps2
    t = t_s - p.reaction_s
    if t < 0.0:
        return 0.0
    if t < p.buildup_s:
        return b * t / p.buildup_s
    return b


def aeb_stage(stage: int, ttc: float, speed_mps: float, p: AebParams) -> int:
    """The AEB's stage after a scan that reads ``ttc`` at the car's ``speed_mps``, from
    ``stage``: the deepest stage whose threshold TTC has reached, never less than the current
    one while TTC stays within the warning's threshold; off above it. From off it engages only
    inside its speed window."""
    if not p.enabled or ttc > p.warning_ttc_s:
        return AEB_OFF
    if stage == AEB_OFF and not p.min_speed_mps <= speed_mps <= p.max_speed_mps:
        return AEB_OFF
    want = (
        AEB_FULL if ttc <= p.full_ttc_s else AEB_PARTIAL if ttc <= p.partial_ttc_s else AEB_WARNING
    )
    return max(stage, want)


def aeb_brake_mps2(stage: int, p: AebParams, tyre_limit_mps2: float) -> float:
    """The AEB's brake demand at ``stage`` (m/s^2)."""
    if stage == AEB_FULL:
        return tyre_limit_mps2 if p.full_decel_mps2 is None else p.full_decel_mps2
    if stage == AEB_PARTIAL:
        return p.partial_decel_mps2
    return 0.0


def stopping_distance_m(
    v_mps: float, decel_mps2: float, buildup_s: float, brake_lag_s: float
) -> float:
    """From the onset of a demand that ramps to ``decel_mps2`` over ``buildup_s`` through a
    first-order brake lag ``brake_lag_s``, the distance a car at ``v_mps`` needs to stop (no
    road load; the formula in the module docstring)."""
    b, T, tau = decel_mps2, buildup_s, brake_lag_s
    return v_mps**2 / (2.0 * b) + v_mps * (T / 2.0 + tau) - b * (T**2 / 24.0 + tau**2 / 2.0)


class Takeover:
    """One car after its kit handed it back at step ``k0``: what the driver does, and the
    AEB's stage (state that is inherent: when it happened, and where the AEB stands)."""

    __slots__ = ("_full", "driver_braking", "k0", "p", "stage")

    def __init__(self, k0: int, params: TakeoverParams, tyre_limit_mps2: float) -> None:
        self.k0 = k0
        self.p = params
        self._full = tyre_limit_mps2
        self.stage = AEB_OFF
        self.driver_braking = False

    def scan(self, ttc: float, speed_mps: float) -> bool:
        """A scan of the car's radar: the AEB's new stage; True when it changed."""
        new = aeb_stage(self.stage, ttc, speed_mps, self.p.aeb)
        changed = new != self.stage
        self.stage = new
        return changed

    def brake_mps2(self, since_s: float) -> float:
        """The brake the car gets ``since_s`` after the hand-back: the largest demand of the
        kit's own, the driver's and the AEB's."""
        p = self.p
        driver = driver_brake_mps2(since_s, p.driver, self._full)
        aeb = aeb_brake_mps2(self.stage, p.aeb, self._full)
        return max(p.kit_brake_mps2, driver, aeb)
