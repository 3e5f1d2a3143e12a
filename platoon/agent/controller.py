"""Upper controller: PD on the spacing error with the predecessor's acceleration fed forward.

    a_fb  = kP e + kD de/dt,        kP = wK^2, kD = wK          (paper, CACC structure)
    a_ff  = F(s) a_pred,            F(s) = (tau s + 1)/(h s + 1)  (eq. 4)
    a_des = a_fb + a_ff             (CACC);   a_des = a_fb   (ACC: the same loop, no feedforward)

e is the spacing error of eqs. (1-3) and de/dt = (v_pred - v_own) - h a_own. With multi-vehicle
look-ahead the vehicles beyond the predecessor add their own spacing errors, speeds and
accelerations (weights and topologies: ``platoon.agent.feedforward``). With the low-level
loop a/a_des = 1/(tau s + 1) the CACC's string transfer function is exactly
Gamma(s) = 1/(h s + 1) (see ``platoon.sim.analysis.frequency``).

Around the control law sit the safety layers:
- a set-speed cruise law a = k_v (v_set - v) bounds the following law from above (the usual
  ACC min-selection) and drives the car when there is no target;
- saturation: acceleration up to the ISO 15622 ACC envelope (4 m/s^2 below 5 m/s falling to
  2 m/s^2 above 20 m/s, the comfort limit); deceleration down to the tyre limit (safety: a
  platoon member must be able to follow a leader's emergency stop);
- a rate limit: jerk up to +5 m/s^3 (ISO 15622 comfort range 2.5-5) but -30 m/s^3 when braking
  harder, so braking is never delayed by the comfort limit;
- standstill: below 0.1 m/s, unless the law asks for more than 0.3 m/s^2, the car holds its
  brake. It starts again only when the law asks for more than 0.3 m/s^2, the gap is at least
  the standstill distance (no creeping into the car ahead), and the car ahead is itself moving
  or the gap is more than ``creep_excess_m`` beyond the standstill distance (a driver leaves a
  metre or two behind a stopped car; a queue's worth of road is closed up). The same threshold
  for entering and leaving the hold, with the speed condition, is the hysteresis that keeps it
  from chattering between brake and throttle at a stop; the rate limiter restarts from zero;
- approach envelope: the car is never faster than the speed from which it can still stop, at
  ``approach_decel_mps2``, at the standstill distance behind the target were the target to keep
  its speed: a <= k_a (sqrt(v_t^2 + 2 b (gap - s0)) - v). The linear law alone, with its
  saturations, drove a car at 3 m/s into a car standing 40 m ahead (it accelerated to 4 m/s^2
  on the large spacing error, then braked too late); in steady following the envelope lies
  far above the law's output;
- low-speed envelope: behind a car that stands (its speed v + range rate below
  ``target_stopped_mps``, and in CACC its BSM says no launch either), below
  2 ``creep_speed_mps``: with more than ``creep_excess_m`` of room beyond the standstill
  distance the car creeps up, at most ``creep_accel_mps2`` and towards at most
  ``creep_speed_mps`` (ISO 22179-style stop and go; drivers judge a creep by its jerk and
  speed, facts.md); with less it comes to rest where it is (at most v / ``creep_stop_s`` of
  deceleration), never a 3 m/s^2 launch to close a metre;
- the feedforward when the predecessor's acceleration is no longer heard (BSMs stale, the
  predecessor gone, or its BSM not the radar target's): its contribution is cut at once when it
  pushes (the car never accelerates on an acceleration it no longer hears) and decays with
  ``ff_decay_s`` when it brakes (it never lets go of a brake it was told about all at once,
  also when the input returns meanwhile); it is never extrapolated. When the input returns,
  the filter restarts in its steady state for that input and its weight fades in over
  ``ff_fade_s`` (bumpless); in a platoon that starts formed (the simulator says so) the first
  input is taken at full weight;
- a new target nearer than the policy's gap (a car that cut in): the gap it has is taken as
  the reference and opened at ``gap_open_rate_mps`` (the spacing error starts from zero, not
  from minus the cut-in's shortfall, which would brake at the tyre limit behind a car that
  is not closing); the derivative term still sees the true relative speed, and the approach
  envelope bounds it as always. Under ``relief_min_m`` of shortfall (a target lost and found
  again at its place) nothing changes;
- degraded CACC (dCACC, Ploeg et al. 2015): without a usable BSM the feedforward takes the
  radar tracker's estimate of the target's acceleration instead (``a_est_mps2``), through the
  same F(s). A switch between the two sources keeps the filter's state and weight: both
  describe the same car's acceleration, F's state is its recent history, and F lets go of it
  as it does in CACC when the predecessor stops pushing (with time constant h). Restarting F
  at every switch, as a loss and a return, or only where the two sources differ much at the
  switch, throws that history away where it matters most: behind a fast leader over a lossy
  link the two differ at most switches, both being late copies of one fast signal, and the
  spacing errors grow down the string;
- the held headway: the headway in use is the user's, or the floor the agent sets
  for its link (``set_floor``: the smallest string-stable headway for what it knows of the
  predecessor, ``platoon.agent.stability``) when that is higher. It moves towards the larger of
  the two so that the desired gap opens or closes at most at ``widen_rate_mps``; it narrows
  again only after the floor has stayed below it for ``narrow_after_s`` (a link that flickers
  keeps the wider headway). As with a cut-in's gap, the change enters the spacing error alone,
  never its rate (a planned dh/dt v in de/dt would step a_des by kD dh/dt v at once: 3.75
  m/s^2 at 1.5 m/s). Slower than a cut-in's gap: every car of the platoon widens at once and
  their transients add up down the string (a faster widening collided in the ``braking``
  scenario's emergency stop). F(s) follows h;
- a time-to-collision emergency layer, last, over everything above: when closing on the target
  (TTC = gap / closing speed below ``ttc_emergency_s``) and the law brakes less than what ends
  the closing ``emergency_margin_m`` short of the target (room = gap - margin, closing speed c,
  target acceleration a_t = -b_t held: b = b_t + c^2 / (2 room) while the target still moves
  when the closing ends, else, the target stopping first, b = v^2 / (2 (room + v_t^2 / (2
  b_t))); behind a car that stands b = v^2 / (2 room)), the car brakes with that, up to
  ``decel_max_mps2`` (the vehicle's
  capacity), with neither the comfort envelope nor the jerk limit in the way. It is never
  switched off (also not in a research run that switches the widening off);
- a non-finite input (a sensor fault upstream) gives the safe output, never NaN: a braking
  command is held, a pushing one released.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from platoon.agent.feedforward import LeadLagFilter, LowPass
from platoon.agent.params import UpperParams as UpperParams
from platoon.agent.spacing import spacing_error_m, spacing_error_rate_mps

CACC = "cacc"
DCACC = "dcacc"  # degraded CACC: the predecessor's acceleration estimated on board
ACC = "acc"
MOVE_HOLD, MOVE_WIDEN, MOVE_NARROW = 0, 1, 2  # what the held headway does (AgentLink's MOVE)
# The far terms (``UpperController._far``): mean e, mean de/dt, mean low-passed a; w_a, w_x, w_v.
FarTerms = tuple[float, float, float, float, float, float]


@dataclass(frozen=True, slots=True)
class AheadTerm:
    """What a vehicle beyond the predecessor says (its BSM, moved on to now).

    places: how many places ahead (2 = the predecessor's predecessor); distance_m: from the own
    front bumper to its rear bumper less the lengths of the vehicles in between, i.e. the sum
    of the j gaps; speed_mps, accel_mps2: its speed and acceleration."""

    vehicle_id: int
    places: int
    distance_m: float
    speed_mps: float
    accel_mps2: float


def accel_limit_mps2(v_mps: float, params: UpperParams) -> float:
    """ISO 15622-shaped upper acceleration limit: linear from 5 m/s to 20 m/s."""
    lo, hi = params.accel_max_low_mps2, params.accel_max_high_mps2
    if v_mps <= 5.0:
        return lo
    if v_mps >= 20.0:
        return hi
    return lo + (hi - lo) * (v_mps - 5.0) / 15.0


def emergency_decel_mps2(
    gap_m: float,
    range_rate_mps: float,
    v_mps: float,
    a_target_mps2: float | None,
    params: UpperParams,
) -> float | None:
    """The TTC layer's braking (module docstring), m/s^2 > 0 up to the vehicle's capacity; None
    when it does not act (not closing, TTC above ``ttc_emergency_s``). A target acceleration
    not known is taken as 0 (the radar's range rate still tells the closing)."""
    closing = -range_rate_mps
    if closing <= 0.0 or gap_m > params.ttc_emergency_s * closing:
        return None
    room = gap_m - params.emergency_margin_m
    if room <= 0.01:
        return params.decel_max_mps2
    a_t = 0.0 if a_target_mps2 is None else a_target_mps2
    v_t = v_mps - closing
    if v_t <= 0.0:  # it stands: stop behind it
        need = v_mps * v_mps / (2.0 * room)
    else:
        need = -a_t + closing * closing / (2.0 * room)  # the closing ends at the margin...
        # ... unless the target stops first (at v_t / b_t, before the closing would end at
        # 2 room / c): then stop behind where it stops.
        if a_t < 0.0 and 2.0 * room / closing > v_t / -a_t:
            need = v_mps * v_mps / (2.0 * (room + v_t * v_t / (-2.0 * a_t)))
    return need if need < params.decel_max_mps2 else params.decel_max_mps2


def pd_accel_mps2(e_m: float, e_rate_mps: float, wk_radps: float) -> float:
    """a_fb = kP e + kD de/dt with kP = wK^2, kD = wK (paper)."""
    return wk_radps * (wk_radps * e_m + e_rate_mps)


def inputs_finite(
    gap_m: float | None,
    range_rate_mps: float,
    v_mps: float,
    a_mps2: float,
    a_pred_mps2: float | None,
    a_est_mps2: float | None,
    ahead: Sequence[AheadTerm],
) -> bool:
    """Whether every input of a step is a finite number (None is an input absent, not a fault):
    the controller's guard against a sensor fault upstream."""
    return (
        math.isfinite(range_rate_mps)
        and math.isfinite(v_mps)
        and math.isfinite(a_mps2)
        and (gap_m is None or math.isfinite(gap_m))
        and (a_pred_mps2 is None or math.isfinite(a_pred_mps2))
        and (a_est_mps2 is None or math.isfinite(a_est_mps2))
        and (
            not ahead
            or all(math.isfinite(t.distance_m + t.speed_mps + t.accel_mps2) for t in ahead)
        )
    )


def feedforward_input(
    a_pred_mps2: float | None,
    far: FarTerms | None,
    a_est_mps2: float | None,
    dcacc: bool,
) -> tuple[float | None, str]:
    """What the feedforward filter takes this step, and from where (CACC or DCACC).

    ``a_pred_mps2``: the predecessor's acceleration from its BSM while it is the radar target
    (None otherwise), blended with the far vehicles' mean low-passed acceleration at their
    weight w_a: (1 - w_a) a_pred + w_a a_far (``far``: ``UpperController._far``). Without it,
    in dCACC, the radar tracker's estimate ``a_est_mps2`` (None: none worth feeding forward)."""
    a_in = a_pred_mps2
    if far is not None and a_in is not None:
        w_a = far[3]
        a_in = (1.0 - w_a) * a_in + w_a * far[2]
    if a_in is None and dcacc and a_est_mps2 is not None:
        return a_est_mps2, DCACC
    return a_in, CACC


def approach_limit_mps2(v_t_mps: float, room_m: float, v_mps: float, params: UpperParams) -> float:
    """The approach envelope: a <= k_a (sqrt(v_t^2 + 2 b room) - v), with v_t the target's
    speed and room the gap beyond the standstill distance, both floored at 0.

    The car is never faster than the speed from which it still stops, at b =
    ``approach_decel_mps2``, at the standstill distance behind a target that keeps its speed:
    the linear law alone accelerates on a large spacing error and brakes too late for a car
    standing far ahead."""
    v_t0 = v_t_mps if v_t_mps > 0.0 else 0.0
    v_safe = math.sqrt(
        v_t0 * v_t0 + 2.0 * params.approach_decel_mps2 * (room_m if room_m > 0.0 else 0.0)
    )
    return params.approach_gain_per_s * (v_safe - v_mps)


def creep_limit_mps2(v_mps: float, leave_it: bool, params: UpperParams) -> float:
    """The low-speed envelope behind a car that stands: with no more than ``creep_excess_m`` of
    room beyond the standstill distance (``leave_it``) the car comes to rest where it is, a =
    -v / ``creep_stop_s``; with more it creeps up, a = k_c (``creep_speed_mps`` - v), at most
    ``creep_accel_mps2`` (stop and go judged by its jerk and speed, not a launch to close a
    metre)."""
    if leave_it:
        return -v_mps / params.creep_stop_s
    creep = params.creep_gain_per_s * (params.creep_speed_mps - v_mps)
    return params.creep_accel_mps2 if creep > params.creep_accel_mps2 else creep


def saturate_mps2(a_mps2: float, v_mps: float, params: UpperParams) -> float:
    """a within [-``decel_max_mps2``, ``accel_limit_mps2``(v)]: the comfort envelope up, the
    tyre limit down (a platoon member must be able to follow a leader's emergency stop)."""
    amax = accel_limit_mps2(v_mps, params)
    if a_mps2 > amax:
        return amax
    if a_mps2 < -params.decel_max_mps2:
        return -params.decel_max_mps2
    return a_mps2


def rate_limit_mps2(a_mps2: float, prev_mps2: float, up_mps2: float, down_mps2: float) -> float:
    """a within [prev - down, prev + up], the jerk limit over one step (``up_mps2``,
    ``down_mps2``: the most the command may rise or fall in a step). Asymmetric in use, so that
    braking is never held back by the comfort limit."""
    if a_mps2 > prev_mps2 + up_mps2:
        return prev_mps2 + up_mps2
    if a_mps2 < prev_mps2 - down_mps2:
        return prev_mps2 - down_mps2
    return a_mps2


class UpperController:
    """CACC / ACC upper controller for one vehicle at a fixed control period dt_s."""

    __slots__ = (
        "_below",
        "_cacc",
        "_dcacc",
        "_decay",
        "_dt",
        "_fade_step",
        "_far_filters",
        "_far_weight",
        "_ff",
        "_ff_out",
        "_floor",
        "_formed",
        "_h",
        "_jdn",
        "_jup",
        "_narrow",
        "_p",
        "_relief",
        "_s0",
        "_tail",
        "_wk",
        "a_des_mps2",
        "emergency",
        "ff_mps2",
        "ff_weight",
        "gap_extra_m",
        "gap_extra_rate_mps",
        "headway_move",
        "holding",
        "mode",
        "set_speed_mps",
    )

    def __init__(self, params: UpperParams, dt_s: float) -> None:
        self._p = params
        self._dt = dt_s
        self._h = params.headway_s  # the headway held (module docstring)
        self._floor = 0.0  # the agent's floor for its link, 0: none
        self._below = 0  # steps the target headway has been below the held one
        self._narrow = round(params.narrow_after_s / dt_s)
        self._s0 = params.standstill_m
        self._wk = params.wk_radps
        self._cacc = params.controller == CACC
        self._dcacc = params.dcacc
        self._ff = LeadLagFilter(params.tau_ff_s, params.headway_s, dt_s)
        self._ff_out = 0.0  # F(s)'s output at the last step with an input
        self._tail = 0.0  # a braking feedforward decaying after its input went
        self._decay = math.exp(-dt_s / params.ff_decay_s)
        self._fade_step = dt_s / params.ff_fade_s
        self._jup = params.jerk_up_mps3 * dt_s
        self._jdn = params.jerk_down_mps3 * dt_s
        self._formed = False
        self._relief = 0.0  # metres of a cut-in's shortfall still excused (module docstring)
        self._far_filters: dict[int, LowPass] = {}  # per far vehicle, while it is heard
        self._far_weight = 0.0  # the far terms' fade-in, 0..1
        self.a_des_mps2 = 0.0
        self.ff_weight = 0.0
        self.ff_mps2 = 0.0  # the feedforward's contribution to this step's a_des
        self.holding = False
        self.emergency = False  # the TTC layer decided this step's command
        self.headway_move = MOVE_HOLD  # what the held headway did this step
        self.mode = ACC
        # A maneuver's room over the policy's gap and its rate (``spacing.GapProfile``: the
        # agent sets them each step while it runs the platoon protocol), and the set speed
        # the cruise law holds (the car's, or its driver's while it is in no platoon).
        self.gap_extra_m = 0.0
        self.gap_extra_rate_mps = 0.0
        self.set_speed_mps = params.set_speed_mps

    @property
    def stop_speed_mps(self) -> float:
        return self._p.stop_speed_mps

    @property
    def headway_s(self) -> float:
        """The headway held now (module docstring)."""
        return self._h

    def set_floor(self, floor_s: float, at_once: bool = False) -> None:
        """The smallest headway the agent's link allows (0: no floor); ``at_once``: held from
        now on, not widened to (the simulator's formed start, which placed the car at it)."""
        self._floor = floor_s
        if at_once:
            h = self._p.headway_s
            self._h = h if h > floor_s else floor_s
            self._ff.set_headway(self._h)

    def _hold_headway(self, v_mps: float) -> None:
        """Move the held headway towards max(user's, floor) (module docstring)."""
        p = self._p
        target = p.headway_s if p.headway_s > self._floor else self._floor
        h = self._h
        self.headway_move = MOVE_HOLD
        if target == h:
            self._below = 0
            return
        if target < h:
            self._below += 1
            if self._below < self._narrow:
                return
            self.headway_move = MOVE_NARROW
        else:
            self._below = 0
            self.headway_move = MOVE_WIDEN
        step = p.widen_rate_mps / (v_mps if v_mps > 5.0 else 5.0) * self._dt
        h = min(target, h + step) if target > h else max(target, h - step)
        self._h = h
        self._ff.set_headway(h)

    def start_moving(self, v_mps: float, a_mps2: float, formed: bool = False) -> None:
        """Initialise at speed v_mps and acceleration a_mps2. ``formed``: the platoon starts
        formed and in equilibrium (the simulator says so): the first feedforward input is taken
        at full weight instead of fading in."""
        self.a_des_mps2 = a_mps2
        self.holding = v_mps < self._p.stop_speed_mps
        self._formed = formed and self._cacc

    def new_target(self, gap_m: float, v_mps: float) -> None:
        """Another object became the target at gap_m: a shortfall against the policy's gap is
        taken as the reference and opened from there (module docstring)."""
        short = -spacing_error_m(gap_m, v_mps, self._h, self._s0)
        self._relief = short if short > self._p.relief_min_m else 0.0

    def _feedforward(self, a_pred_mps2: float | None, source: str = CACC) -> float:
        """This step's feedforward contribution (module docstring); ``source``: CACC for a
        BSM's acceleration, DCACC for the on-board estimate."""
        if not self._cacc:
            return 0.0
        if a_pred_mps2 is not None:
            if self.mode == ACC:  # (re)engaged: the filter starts in its steady state
                self._ff.reset(a_pred_mps2)
                if self._formed:
                    self.ff_weight = 1.0
                self._formed = False
            # (BSM <-> estimate: the filter goes on; module docstring)
            self.mode = source
            self._ff_out = self._ff.step(a_pred_mps2)
            w = self.ff_weight + self._fade_step
            self.ff_weight = w if w < 1.0 else 1.0
            ff = self.ff_weight * self._ff_out
            if self._tail < 0.0:  # a brake it was told about before the gap: still decaying
                self._tail *= self._decay
                if self._tail < ff:
                    return self._tail
            return ff
        if self.mode != ACC:  # just lost: cut a push, let a brake decay
            lost = self.ff_weight * self._ff_out
            self._tail = lost if lost < 0.0 else 0.0
            self.ff_weight = 0.0
            self.mode = ACC
        self._tail *= self._decay
        return self._tail

    def _far(self, ahead: Sequence[AheadTerm], v_mps: float, a_mps2: float) -> FarTerms | None:
        """The far terms' mean spacing error, its rate and the mean low-passed acceleration,
        with the weights (w_a, w_x, w_v) times the fade-in; None without far terms (the
        feedforward module's docstring)."""
        p = self._p
        filters = self._far_filters
        if not ahead:
            filters.clear()
            self._far_weight = 0.0
            return None
        heard = {t.vehicle_id for t in ahead}
        for vid in [v for v in filters if v not in heard]:
            del filters[vid]  # gone: when it returns its filter restarts in steady state
        e_sum = rate_sum = acc_sum = 0.0
        for t in ahead:
            j = t.places
            e_sum += spacing_error_m(t.distance_m / j, v_mps, self._h, self._s0)
            rate_sum += spacing_error_rate_mps((t.speed_mps - v_mps) / j, a_mps2, self._h)
            lp = filters.get(t.vehicle_id)
            if lp is None:
                lp = filters[t.vehicle_id] = LowPass(p.lookahead_filter_s, self._dt)
                lp.reset(t.accel_mps2)
            acc_sum += lp.step(t.accel_mps2)
        n = len(ahead)
        if self._formed:  # a platoon that starts formed: the first far input at full weight
            self._far_weight = 1.0
        w = self._far_weight + self._fade_step
        w = self._far_weight = w if w < 1.0 else 1.0
        return (
            e_sum / n,
            rate_sum / n,
            acc_sum / n,
            w * p.lookahead_accel_weight,
            w * p.lookahead_position_weight,
            w * p.lookahead_speed_weight,
        )

    def step(
        self,
        gap_m: float | None,
        range_rate_mps: float,
        v_mps: float,
        a_mps2: float,
        a_pred_mps2: float | None,
        ahead: Sequence[AheadTerm] = (),
        a_est_mps2: float | None = None,
    ) -> float:
        """Desired acceleration (m/s^2) for this step; ``holding`` says to hold the brake.

        gap_m: bumper-to-bumper distance to the in-lane target, None without a target.
        range_rate_mps: v_pred - v_own. a_pred_mps2: the predecessor's acceleration from V2V,
        None when no fresh, verified message of the radar target's is available (the loop then
        runs as ACC). ``ahead``: the fresh, verified BSMs of the vehicles beyond the predecessor
        that the look-ahead topology names (used only while CACC runs on the predecessor's).
        ``a_est_mps2``: the radar tracker's estimate of the target's acceleration, None while it
        has none worth feeding forward (dCACC uses it when there is no ``a_pred_mps2``).

        The stages, in order (module docstring): the finite-input guard, the held headway, the
        feedforward, the following law bounded by the cruise law, the approach and creep
        limits (``_target_law``; the cruise law alone without a target), saturation, the
        standstill hold, the rate limit, the TTC override.
        """
        p = self._p
        if not inputs_finite(gap_m, range_rate_mps, v_mps, a_mps2, a_pred_mps2, a_est_mps2, ahead):
            return self._safe_output()
        cruise = p.cruise_gain_per_s * (self.set_speed_mps - v_mps)
        self._hold_headway(v_mps)
        # Without a radar target neither its BSM nor its estimate is fed forward.
        a_heard = a_pred_mps2 if gap_m is not None else None
        a_guess = a_est_mps2 if gap_m is not None else None
        far = self._far(ahead if a_heard is not None and self._cacc else (), v_mps, a_mps2)
        a_in, source = feedforward_input(a_heard, far, a_guess, self._dcacc)
        ff = self._feedforward(a_in, source)
        self.ff_mps2 = ff
        leave_it = False  # behind a car that stands, with no more than a metre or two of room
        if gap_m is None:
            raw = cruise
        else:
            raw, leave_it = self._target_law(
                gap_m, range_rate_mps, v_mps, a_mps2, a_pred_mps2, far, ff, cruise
            )
        raw = saturate_mps2(raw, v_mps, p)
        if self._standstill(raw, gap_m, v_mps, leave_it):
            return 0.0
        raw = rate_limit_mps2(raw, self.a_des_mps2, self._jup, self._jdn)
        raw = self._ttc_override(raw, gap_m, range_rate_mps, v_mps, a_pred_mps2, a_est_mps2)
        self.a_des_mps2 = raw
        return raw

    def _safe_output(self) -> float:
        """A step on a non-finite input: never accelerate on garbage. A braking command is held,
        a pushing one dropped as fast as the braking jerk allows."""
        prev = self.a_des_mps2
        self.a_des_mps2 = prev if prev <= 0.0 else max(0.0, prev - self._jdn)
        return self.a_des_mps2

    def _following_accel_mps2(
        self,
        gap_m: float,
        range_rate_mps: float,
        v_mps: float,
        a_mps2: float,
        far: FarTerms | None,
        ff_mps2: float,
    ) -> float:
        """The following law: a = kP e + kD de/dt + a_ff (module docstring, eqs. 1-4).

        e is the spacing error at the held headway plus what is still excused of a cut-in's
        shortfall (which this step opens by ``gap_open_rate_mps`` dt), de/dt the true one: a
        cut-in's gap is taken as the reference, its relative speed is not. A maneuver's room
        (``gap_extra_m``) comes off e, and its rate off de/dt (a reference that moves
        smoothly, tracked). With far terms both
        are blended with the far vehicles' means at their weights w_x, w_v."""
        e = spacing_error_m(gap_m, v_mps, self._h, self._s0) - self.gap_extra_m
        if self._relief > 0.0:
            e += self._relief
            self._relief = max(0.0, self._relief - self._p.gap_open_rate_mps * self._dt)
        e_rate = spacing_error_rate_mps(range_rate_mps, a_mps2, self._h) - self.gap_extra_rate_mps
        if far is not None:
            w_x, w_v = far[4], far[5]
            e = (1.0 - w_x) * e + w_x * far[0]
            e_rate = (1.0 - w_v) * e_rate + w_v * far[1]
        return pd_accel_mps2(e, e_rate, self._wk) + ff_mps2

    def _target_stopped(self, v_t_mps: float, a_pred_mps2: float | None) -> bool:
        """The target stands: its speed v + range rate below ``target_stopped_mps`` and, in
        CACC, its BSM announces no launch (an acceleration above ``start_accel_mps2``)."""
        p = self._p
        return v_t_mps < p.target_stopped_mps and not (
            self.mode == CACC and a_pred_mps2 is not None and a_pred_mps2 > p.start_accel_mps2
        )

    def _target_law(
        self,
        gap_m: float,
        range_rate_mps: float,
        v_mps: float,
        a_mps2: float,
        a_pred_mps2: float | None,
        far: FarTerms | None,
        ff_mps2: float,
        cruise_mps2: float,
    ) -> tuple[float, bool]:
        """Behind a target: the following law, bounded from above by the cruise law (the ACC
        min-selection), by zero below 2 m/s inside the standstill distance (never creep into
        the car ahead), by the approach envelope and, behind a car that stands below 2
        ``creep_speed_mps``, by the creep limit. Returns the acceleration and whether the car
        is to stay where it is (a car that stands, no more than ``creep_excess_m`` of room)."""
        p = self._p
        raw = self._following_accel_mps2(gap_m, range_rate_mps, v_mps, a_mps2, far, ff_mps2)
        if cruise_mps2 < raw:
            raw = cruise_mps2
        if gap_m < self._s0 and raw > 0.0 and v_mps < 2.0:
            raw = 0.0  # never creep into the car ahead
        v_t = v_mps + range_rate_mps
        room = gap_m - self._s0
        approach = approach_limit_mps2(v_t, room, v_mps, p)
        if raw > approach:
            raw = approach
        stopped = self._target_stopped(v_t, a_pred_mps2)
        leave_it = stopped and room <= p.creep_excess_m
        if stopped and v_mps < 2.0 * p.creep_speed_mps:
            creep = creep_limit_mps2(v_mps, leave_it, p)
            if raw > creep:
                raw = creep
        return raw, leave_it

    def _standstill(self, raw: float, gap_m: float | None, v_mps: float, leave_it: bool) -> bool:
        """The standstill hold and its clean start; True while the car holds its brake (this
        step's a_des is 0 and no later stage runs).

        Below ``stop_speed_mps``, unless the law asks for more than ``start_accel_mps2``, the
        car holds. It leaves the hold only when the law asks for more than that, the gap is at
        least the standstill distance and the car is not to stay where it is (``leave_it``);
        the rate limit then restarts from zero. One threshold for entering and leaving, with the
        speed condition, is the hysteresis that keeps it from chattering at a stop."""
        p = self._p
        if self.holding:
            may_start = gap_m is None or (gap_m >= self._s0 and not leave_it)
            self.a_des_mps2 = 0.0
            if raw > p.start_accel_mps2 and may_start:
                self.holding = False
                return False
            return True
        if v_mps < p.stop_speed_mps and raw < p.start_accel_mps2:
            self.holding = True
            self.a_des_mps2 = 0.0
            return True
        return False

    def _ttc_override(
        self,
        raw: float,
        gap_m: float | None,
        range_rate_mps: float,
        v_mps: float,
        a_pred_mps2: float | None,
        a_est_mps2: float | None,
    ) -> float:
        """The time-to-collision layer, last, over every limit above: when the law brakes less
        than ``emergency_decel_mps2`` asks, the car brakes with that (``emergency`` says so),
        past the comfort envelope and the jerk limit. The target's acceleration is its BSM's,
        else the radar tracker's estimate."""
        self.emergency = False
        if gap_m is None:
            return raw
        a_t = a_pred_mps2 if a_pred_mps2 is not None else a_est_mps2
        need = emergency_decel_mps2(gap_m, range_rate_mps, v_mps, a_t, self._p)
        if need is not None and -raw < need:  # the law brakes too little: brake with that
            self.emergency = True
            return -need
        return raw
