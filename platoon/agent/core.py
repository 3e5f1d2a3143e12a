"""The agent's logic, free of I/O: perception, the longitudinal stack, command and BSM timing.

Both the agent process (``platoon.agent.main``, which feeds it from a CAN bus and a Zenoh link)
and the in-process simulator (which feeds it the same quantised numbers directly) run this
object; there is no simulator-only copy.

Per control cycle (100 Hz):

1. the own speed and acceleration from the wheel speed and the accelerometer together
   (``estimation.EgoMotion``);
2. the in-lane target (``perception``: the nearest track inside half a lane width straight
   ahead, the paper's fallback without lane lines; the radar/camera issue adds the lanes),
   tracked through an IMM Kalman filter between and across the 20 Hz scans; the gap is its
   range (the radar sits at the front bumper);
3. the predecessor's newest verified BSM, if it is fresh (``stale_after_s``) and it is the
   radar target's: its position and speed, moved on to now, agree with the radar's range and
   range rate (``bsm_match_gap_m``, ``bsm_match_speed_mps``). Only then does CACC use its
   acceleration (and, for the tracker, its speed); otherwise the loop runs as ACC;
4. what the car knows of its predecessor's acceleration, and so the smallest headway it may
   hold (``platoon.agent.stability``): CACC on the BSM's, with the link's delay measured as
   the BSM's age where the loop uses it (``LinkMonitor``), plus the lag of the sender's
   acceleration smoothing; without a usable BSM, degraded CACC
   on the radar tracker's estimate once the track has settled (``DCACC_SETTLE_S``); else ACC.
   The floor (the smallest string-stable headway for that and the car's own ``calibration``,
   times 1 + ``floor_margin``, rounded up to ``FLOOR_STEP_S``) goes to
   the controller, which widens its headway to it when the user's is below
   (``UpperParams.headway_floor``; a research run may switch the floor off);
5. the upper and low-level controllers; whether this cycle sends the drive-by-wire commands
   (every 2nd cycle: 50 Hz, the Dataspeed period) and a BSM (every 1/bsm_hz), which carries the
   filtered speed and acceleration; and, when it changed, the link's report (``LinkReport``:
   the headway held, the measured delay, why the mode is what it is, the TTC layer acting).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Annotated, Literal

import msgspec
from cryptography import x509

from platoon.agent import spacing
from platoon.agent.controller import AheadTerm, emergency_decel_mps2
from platoon.agent.estimation import EgoMotion, SensingParams
from platoon.agent.longitudinal import ControlParams, LongitudinalController
from platoon.agent.membership import Facts, ManeuverParams, Membership, Wish, formation_ahead
from platoon.agent.params import Calibration
from platoon.agent.perception import (
    LANE_HALF_WIDTH_M,
    LANES_HELD,
    LANES_PATH,
    LaneLine,
    LaneModel,
    LateralFilter,
    RadarTrack,
    TargetTracker,
    TrackTable,
    select_in_lane_target,
    select_on_predicted_path,
    select_target,
)
from platoon.agent.plausibility import FAULT_CODES, InputChecks
from platoon.agent.safety import single_fault_s
from platoon.agent.spacing import GapProfile
from platoon.agent.stability import DELAY_STEP_S, HeadwayFloor, held_floor_s
from platoon.config import V2VParams
from platoon.v2v.channel import ChannelParams, emulated_channels, identity_channels
from platoon.v2v.management import Formation
from platoon.v2v.messages import Bsm, ControlMode
from platoon.v2v.neighbours import BsmSender, Heard, NeighbourTable, PmmRadio
from platoon.v2v.pki import Identity
from platoon.v2v.security import Signer, Verifier
from platoon.vehicle import VehicleClass


class AheadVehicle(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """A vehicle beyond the predecessor whose BSMs the look-ahead uses, ``places`` ahead."""

    vehicle_id: int
    places: Annotated[int, msgspec.Meta(ge=2)]


class AgentConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    vehicle_id: int
    platoon: str = "p1"
    predecessor: int | None = None  # None: this vehicle leads (follows the scenario's target)
    # Multi-vehicle look-ahead (platoon.agent.feedforward): the vehicles beyond the predecessor
    # whose BSMs this car listens to, as the platoon's order gives them (the world, or a car's
    # platoon management, says which). Empty: the predecessor only.
    lookahead: list[AheadVehicle] = []
    control: ControlParams = ControlParams()
    # How this car's own loops respond (the low-level loop's lag and dead time, the radar
    # tracker's delay): its smallest string-stable headways are computed from them.
    calibration: Calibration = Calibration()
    bsm_hz: float = 10.0
    stale_after_s: float = 0.5
    command_period_cycles: int = 2  # 50 Hz at 100 Hz control
    lane_half_width_m: float = LANE_HALF_WIDTH_M
    # The camera at the top of the windshield, this far behind the radar at the front bumper
    # (paper eq. 12's dx; a Ford Fusion's windshield top is about 1.9 m behind its bumper).
    camera_dx_m: float = 1.9
    length_m: float = 4.87
    width_m: float = 1.85
    # What its BSMs say of it beside its size (``Bsm.vehicle_class``; its braking capability is
    # ``control.upper.decel_max_mps2``, the most its agent brakes at).
    vehicle_class: VehicleClass = "car"
    # "filtered": the own motion from wheel speed and accelerometer together and the target
    # through a tracking filter (platoon.agent.estimation, .perception), as in a car; "raw":
    # the readings as they come (exact simulated sensors, for analysis).
    estimation: Literal["filtered", "raw"] = "filtered"
    sensing: SensingParams = SensingParams()
    # The platoon protocol (platoon.agent.membership). "fixed": the platoon that
    # ``predecessor`` and ``lookahead`` say, for the whole run, without management messages
    # (the simulator's fixed formations). "formation": the car starts in ``formation`` (front
    # to back, its id ``formation_id``) and takes its predecessor and look-ahead (the nearest
    # ``lookahead_r`` by ``lookahead_topology``) from the newest formation it verified.
    # "free": in no platoon at the start (a car that may ask to join one); it drives on its
    # radar at ``free_speed_mps`` (its driver's set speed; None: the cruise law's).
    membership: Literal["fixed", "formation", "free"] = "fixed"
    # In the protocol: its driver drives this car whatever its place (the simulator's leader,
    # which follows its scenario's profile); the agent negotiates, reports and commands
    # nothing. Without it, a car that heads its formation (at the start, after a split, a
    # handover) drives on its radar as the head (``AgentCore._follow_formation``).
    driven: bool = False
    formation: list[int] = []
    formation_id: int = 0
    lookahead_r: Annotated[int, msgspec.Meta(ge=1)] = 1
    lookahead_topology: Literal["preds", "pred+leader"] = "preds"
    maneuver: ManeuverParams = ManeuverParams()
    free_speed_mps: Annotated[float, msgspec.Meta(gt=0.0)] | None = None
    # The simulator's word that the platoon starts formed and in equilibrium (a car never
    # assumes it): the first verified BSM engages CACC at full feedforward weight.
    formed_start: bool = False
    # The longest silence of the car's own sensors before it is a fault (a controlled stop):
    # the wheel speed and the accelerometer report every 10 ms, the radar scans every 50 ms.
    # The radar's is three scans (a deadline of three periods, as bus deadline monitoring
    # usually sets it): the safety model's response to a brake ahead with the radar lost
    # counts it (platoon.agent.safety), and a longer one would make that response slower than
    # the radio-lost one. The ego sensors' is 20 periods: a real-time simulator on a loaded
    # host stalls for less.
    ego_sensor_timeout_s: Annotated[float, msgspec.Meta(gt=0.0, le=2.0)] = 0.2
    radar_timeout_s: Annotated[float, msgspec.Meta(gt=0.0, le=2.0)] = 0.15
    # A BSM is the radar target's when the gap its position gives and the speed difference
    # agree with the radar's range and range rate within these. Two cars' GNSS errors are
    # mostly common (differential GNSS's basis): about 0.3 m of its own each, 0.42 m for the
    # difference, of which 2.5 m is 6 sigma; a car cutting in sits a car length and a gap
    # (6-7 m) nearer, a car two ahead a whole spacing farther.
    bsm_match_gap_m: float = 2.5
    bsm_match_speed_mps: float = 1.0
    # The V2V relative speed (predecessor's BSM speed, extrapolated by its acceleration, minus
    # the own filtered speed) fused into the tracker's cruising model: both speeds are filtered
    # to about 0.004 m/s; the extrapolation's error grows with the BSM's age.
    v2v_speed_sigma_mps: float = 0.008
    v2v_speed_sigma_per_s: float = 0.05
    # The BSMs' temporary ids drawn from a stream of this seed (a repeatable run: the
    # simulator's) instead of the operating system's randomness (a car's, BsmSender).
    temp_id_seed: int | None = None
    # Also choose, at every scan, the targets of the two baselines (the naive straight window
    # and the yaw-rate path) and report their slots: the simulator scores them against the
    # truth; a car does not pay for them (its report's slots for them say none).
    baselines: bool = False


def bsm_sources(cfg: AgentConfig) -> list[int]:
    """The vehicles whose BSMs this agent needs at the start: its predecessor, then the
    look-ahead's (none for the leader or a free car; ``AgentCore.bsm_sources`` as the
    formation changes). The agent subscribes to exactly these keys."""
    if cfg.membership == "formation":
        ahead = formation_ahead(cfg.formation, cfg.vehicle_id)
        la = lookahead_of(ahead, cfg.lookahead_r, cfg.lookahead_topology)
        return [ahead[0], *(av.vehicle_id for av in la)] if ahead else []
    if cfg.predecessor is None or cfg.membership == "free":
        return []
    return [cfg.predecessor, *(av.vehicle_id for av in cfg.lookahead)]


def bsm_period_cycles(bsm_hz: float, dt_s: float) -> int:
    """Control cycles between two BSMs (and two steps of the platoon protocol)."""
    return max(1, round(1.0 / (bsm_hz * dt_s)))


def lookahead_of(ahead: list[int], r: int, topology: str) -> list[AheadVehicle]:
    """The vehicles beyond the predecessor that a car listens to, from those ahead of it
    (nearest first): the nearest ``r`` ("preds"), or the predecessor and the leader
    ("pred+leader"), each with how many places ahead it is."""
    if r < 2 or len(ahead) < 2:
        return []
    if topology == "pred+leader":
        return [AheadVehicle(ahead[-1], len(ahead))]
    return [AheadVehicle(ahead[j - 1], j) for j in range(2, min(r, len(ahead)) + 1)]


# Why the mode is what it is (the link report's REASON, ``can_io.LINK_REASONS`` names them).
REASON_V2V = 0  # CACC on a fresh BSM of the radar target's
REASON_STALE = 1  # the predecessor's BSMs are stale (or none came)
REASON_GONE = 2  # the predecessor left the platoon's network
REASON_MISMATCH = 3  # its BSMs do not describe the radar target
REASON_NO_TARGET = 4  # no in-lane target
REASON_RADAR_ONLY = 5  # configured as ACC (no V2V in its loop)
REASON_SETTLING = 6  # a new track: its acceleration estimate is not yet worth feeding forward
# What sets the headway held (``can_io.LINK_BOUNDS``): the one asked for, the link's
# string-stable floor, or the safety model's headway (``platoon.agent.safety``).
BOUND_ASKED, BOUND_STABILITY, BOUND_BRAKING = 0, 1, 2

# A joiner by its gap asks its driver to change lane once its spacing error to the car it will
# follow (from that car's BSM) is within ALIGNED_M and their speeds within ALIGNED_MPS (over a
# 4 s lane change the gap then moves by at most 2 m: the opener behind takes the joiner
# without braking hard); a gap ordered counts as filled when a new target is this much nearer
# than the old one (a car came in: half a car length).
ALIGNED_M = 2.0
ALIGNED_MPS = 0.5
FILLED_M = 2.5
# The joiner's gap from two GNSS positions (each noisy by a few decimetres from fix to fix):
# moved on by the speed difference every cycle, and drawn towards the positions' difference
# with this time constant (a complementary filter: the noise is smoothed, the gap's motion is
# not delayed). A BSM up to VIRTUAL_HOLD_S old (moved on to now) still keeps it; older, the
# joiner has no gap.
VIRTUAL_GAP_S = 1.0
VIRTUAL_HOLD_S = 1.0

# A track's acceleration estimate is fed forward (dCACC) once the track is this old: the IMM
# starts with 1 m/s^2 of uncertainty on it and needs about ten scans to settle.
DCACC_SETTLE_S = 0.5
# The BSM age's smoothing (the delay the loop sees): a 10 Hz hold averages out within 1 s,
# bursts of loss over a few seconds.
DELAY_SMOOTHING_S = 2.0


@dataclass(frozen=True, slots=True)
class LinkReport:
    """What the agent knows of its link and does about it (sent when it changes)."""

    headway_s: float  # held
    delay_s: float  # the measured age of the predecessor's acceleration where the loop uses it
    reason: int  # REASON_*
    emergency: bool  # the TTC layer decides the command
    move: int  # the headway held: MOVE_HOLD, MOVE_WIDEN or MOVE_NARROW
    bound: int = 0  # what sets the headway held: BOUND_*


class LinkMonitor:
    """The delay of the predecessor's BSM as the loop uses it: its age at each cycle that uses
    it, smoothed (``DELAY_SMOOTHING_S``). The first age starts it; without BSMs it holds."""

    __slots__ = ("_k", "delay_s")

    def __init__(self, dt_s: float) -> None:
        self._k = 1.0 - math.exp(-dt_s / DELAY_SMOOTHING_S)
        self.delay_s: float | None = None

    def used(self, age_s: float) -> float:
        d = self.delay_s
        self.delay_s = d = age_s if d is None else d + self._k * (age_s - d)
        return d


class LatencyMonitor:
    """The link's latency as the predecessor's BSMs show it (the safety model's L): each new
    one's age as it arrives, less the control cycle that polled it (over a link without
    latency a BSM is read at the cycle after it was sent). It rises with a later one at once
    (the safety model's side) and falls back as ``LinkMonitor`` smooths, over the time
    between the BSMs. Lost messages do not make it older (they are the radio's fault, which
    the radar covers)."""

    __slots__ = ("_gen_s", "latency_s")

    def __init__(self) -> None:
        self._gen_s = math.nan
        self.latency_s: float | None = None

    def heard(self, t_s: float, t_gen_s: float, dt_s: float) -> None:
        prev = self._gen_s
        if t_gen_s == prev:
            return
        self._gen_s = t_gen_s
        age = t_s - t_gen_s - dt_s
        lat = self.latency_s
        if lat is None or age >= lat or not prev < t_gen_s:
            self.latency_s = age
        else:
            self.latency_s = lat + (1.0 - math.exp(-(t_gen_s - prev) / DELAY_SMOOTHING_S)) * (
                age - lat
            )


@dataclass(slots=True)
class CycleOutput:
    throttle: float
    brake_mps2: float
    send_command: bool
    bsm: Bsm | None  # this cycle's BSM, to be signed (``AgentCore.sign``) and sent
    mode: ControlMode | str
    a_des_mps2: float
    gap_m: float | None
    fault: int = 0  # the latched sensor fault's code (plausibility.FAULT_CODES), 0 for none
    # After a radar scan: the slots (-1: none) of the target chosen, and of the two baselines'
    # (the naive window's, the yaw-rate path's; -1 unless ``AgentConfig.baselines``), as the
    # agent reports them on CAN.
    targets: tuple[int, int, int] | None = None
    link: LinkReport | None = None  # when it changed (reported on CAN)
    pmm: list[bytes] | None = None  # this cycle's management messages, signed (the protocol's)


# A target missing from the radar's scans (a rejected frame, a scan lost) is coasted on the
# tracker's prediction this long before it counts as gone.
COAST_S = 0.2


class AgentCore:
    def __init__(
        self,
        cfg: AgentConfig,
        sender: BsmSender,
        table: NeighbourTable,
        pmm: PmmRadio | None = None,
        signer: Signer | None = None,
    ) -> None:
        """``pmm``, ``signer``: the management messages' radio and the signer for them, for a
        car that runs the platoon protocol (``AgentConfig.membership``)."""
        self.cfg = cfg
        self.sender = sender
        self.table = table
        # Who is ahead (the predecessor and the look-ahead's vehicles): the configuration's,
        # or the formation's as it changes; whether the sources changed since the owner last
        # asked (it subscribes to their BSMs: ``bsm_sources``).
        self.predecessor = cfg.predecessor
        self.lookahead = list(cfg.lookahead)
        self.sources_changed = False
        self.members: Membership | None = None
        self.pmm = pmm
        self._pmm_signer = signer
        self.lane_changed = False  # the driver finished the lane change it was asked for
        if cfg.membership != "fixed":
            self._membership(cfg)
        # The car its driver drives, the agent commanding nothing: the fixed platoon's first,
        # or in the protocol the one the configuration says (``AgentConfig.driven``). A car
        # that comes to head a formation otherwise drives on its radar (``_follow_formation``).
        self.leader = self.predecessor is None if cfg.membership == "fixed" else cfg.driven
        self.ctl = LongitudinalController(cfg.control)
        self._dt = cfg.control.dt_s
        self._bsm_period = bsm_period_cycles(cfg.bsm_hz, self._dt)
        raw = cfg.estimation == "raw"
        sens = cfg.sensing
        self.ego = EgoMotion(sens, self._dt, raw=raw)
        self.tracker = TargetTracker(
            self._dt,
            sens.radar_range_sigma_m,
            sens.radar_range_rate_sigma_mps,
            sens.target_jerk_cruise_mps3,
            sens.target_jerk_manoeuvre_mps3,
            sens.accel_noise_sigma_mps2,
            raw=raw,
        )
        self.tracks = TrackTable(sens.radar_scan_period_s, formed=cfg.formed_start)
        self.checks = InputChecks(self._dt, sens.radar_scan_period_s)
        self._scan: list[RadarTrack] | None = None
        self._t_scan = 0.0
        self._t_radar: float | None = None  # the newest scan's time (from the start on)
        self.lanes = LaneModel(2.0 * cfg.lane_half_width_m)
        self.lateral = LateralFilter(sens.radar_scan_period_s)
        self.yaw_rate_radps = 0.0
        self.target_slot: int | None = None
        self._targets: tuple[int, int, int] | None = None
        self._checked_gen_s: float | None = None  # the newest BSM compared with the radar
        self.matched = False  # the predecessor's BSMs are the radar target's
        self._restarts = 0  # the tracker's restarts seen (a new object ends a match)
        # ACC is the radar-only baseline (the paper's): no V2V in its loop or its perception.
        self._cooperative = cfg.control.upper.controller == "cacc"
        self.mode: str = "leader" if self.leader else self.ctl.upper.mode
        up = cfg.control.upper
        self.floor = HeadwayFloor(up.wk_radps, up.tau_ff_s, cfg.calibration)
        # The safety model's headway (platoon.agent.safety): whatever the link, one fault at
        # the worst moment must not collide; held whenever it is above the link's floor. It
        # depends on how hard the car ahead may brake (its BSMs say; until they do, as this
        # car) and on the link's delay: computed once per (capability, 10 ms of delay).
        self.single_fault_s = single_fault_s(
            cfg.calibration, up, None, cfg.control.lowlevel.vehicle
        )
        self._capability: dict[int, float] = {}  # what each sender's BSMs say it brakes at
        self._sf_key: tuple[float | None, int] = (None, 0)
        self._sf_pred: int | None = -1  # the predecessor and the BSM it was last computed for
        self._sf_gen = math.nan
        self._sf_matched = False
        self._sf_cache: dict[tuple[float | None, int], float] = {self._sf_key: self.single_fault_s}
        self.bound = BOUND_ASKED
        # The simulator's formed start: the first floor from a verified BSM is held at once (the
        # world placed the car at it), not widened to.
        self._floor_at_once = cfg.formed_start
        self.link = LinkMonitor(self._dt)
        self.latency = LatencyMonitor()
        self._t_track = 0.0  # when the current track started
        # The BSM's acceleration is the sender's smoothed one (``EgoMotion.a_smooth_mps2``): a
        # first-order lag of accel_smoothing_s, as old again as it is at the frequencies that
        # matter; the predecessor's is taken to be the own (one platoon, one software).
        self._smoothing_s = 0.0 if raw else sens.accel_smoothing_s
        self._reported: tuple[float, int, int, bool, int, int] | None = None  # the last report's
        self._h_raw, self._h_ms = math.nan, math.nan  # the held headway, and to the millisecond
        self._held_floor: dict[float, float] = {}  # floor -> the floor held (rounded up)
        mp = cfg.maneuver
        self._profile = GapProfile(mp.gap_rate_mps, mp.gap_accel_mps2)
        self._v_free: float | None = None  # the set speed, no one to follow (_follow_formation)
        # A joiner's gap from its future predecessor's BSM, filtered (None: it is none now).
        self._vgap_f: float | None = None
        self._vgap_rr = 0.0  # ... and the speed difference it moved on by
        self._front_of: int | None = None  # (``Membership.front_of``)
        self._vgap_k = 1.0 - math.exp(-self._dt / VIRTUAL_GAP_S)
        self._order_void = False  # the gap ordered is filled: a car cut into it (the joiner)
        self._last_gap: float | None = None
        self._reset_profile = False
        if self.members is not None:
            self._follow_formation(started=False)
            self.sources_changed = False

    def start_moving(self, v_mps: float, t_s: float) -> None:
        """Start at speed v_mps (the first reading, or the simulator's start), in equilibrium.
        With ``formed_start`` the simulator says the platoon is formed: the first verified BSM
        of the radar target engages CACC at once (the agent still waits for it)."""
        self.ctl.upper.start_moving(v_mps, 0.0, formed=self.cfg.formed_start)
        self.ego.start(v_mps, 0.0)
        self._t_radar = t_s

    def on_radar(self, t_s: float, tracks: list[RadarTrack]) -> None:
        """A radar scan arrived: the next ``step`` folds it in."""
        self._scan = tracks
        self._t_scan = self._t_radar = t_s

    def on_camera(self, left: LaneLine, right: LaneLine) -> None:
        """A camera frame's two lane lines arrived."""
        self.lanes.update(left, right)

    def on_yaw_rate(self, yaw_rate_radps: float) -> None:
        self.yaw_rate_radps = yaw_rate_radps

    def step(
        self,
        k: int,
        v_mps: float,
        a_mps2: float,
        x_m: float,
        t_s: float | None = None,
        predecessor_present: bool = True,
    ) -> CycleOutput:
        """Control cycle k at time t_s (default k dt: simulated time). ``predecessor_present``:
        False once the predecessor's liveliness token is gone (its BSMs are then stale at once).

        One function on purpose: it runs for every car every 10 ms, where named steps as
        methods cost measurably more (the commit that kept it whole has the number). Its parts,
        in order: the ego readings checked and estimated; then the leader's cycle, a controlled
        stop on a faulty sensor, or the follower's (radio, perception, the BSM verified against
        the radar, look-ahead and dCACC inputs, the headway floor, the controllers); the fault
        latched; the BSM when one is due."""
        t = k * self._dt if t_s is None else t_s
        cfg = self.cfg
        ego = self.ego
        checks = self.checks
        a_mps2 = checks.accel(a_mps2)
        v_mps = checks.speed(v_mps, ego.predicted_speed_mps(a_mps2))
        ego.step(v_mps, a_mps2)
        checks.ego_bias(ego.bias_mps2)
        x_m = checks.position(x_m, ego.v_mps)
        self.lanes.motion(self._dt, ego.v_mps, self.yaw_rate_radps)
        t_radar = self._t_radar
        if t_radar is not None and t - t_radar > cfg.radar_timeout_s and not self.leader:
            checks.silent("radar")  # no scan for longer than its period allows
        if self.leader:
            out = CycleOutput(0.0, 0.0, False, None, "leader", ego.a_smooth_mps2, None)
        elif checks.fault is not None:
            # A sensor that lies persistently or fell silent: the car cannot drive on it; a
            # controlled stop, braking at least as the predecessor's BSM still tells (all the
            # car may have left of the car ahead when its radar dropped out).
            thr, brk = self.ctl.safe_stop(ego.v_mps, ego.a_mps2)
            self.table.poll(t)  # (the radio is heard as ever: the same counts in every backend)
            if self._cooperative and thr == 0.0 and ego.v_mps >= cfg.control.upper.stop_speed_mps:
                told = self._told_braking(t, x_m)
                brk = told if told > brk else brk
            send = k % cfg.command_period_cycles == 0
            out = CycleOutput(thr, brk, send, None, "safe-stop", -brk, None)
            self.mode = "safe-stop"
        else:
            self.table.poll(t)
            pred = self.predecessor
            gap, rr = self._perceive()
            heard = None
            if pred is not None and predecessor_present:
                heard = self.table.fresh(pred, t, cfg.stale_after_s)
            a_pred = None
            near = None
            if gap is None and pred is not None and self.members is not None and self._aligning():
                near = heard or self.table.fresh(pred, t, VIRTUAL_HOLD_S)
            if near is not None:
                # A joiner beside its gap, in the next lane: it keeps its place by the BSM of
                # the car it will follow (no radar target yet; nothing of it in its own lane),
                # the two GNSS positions' difference filtered (``VIRTUAL_GAP_S``), its
                # reference taken from where it is when it starts (``_gap_order``); the
                # feedforward only from a fresh BSM.
                _, v_now, x_now = self._sender_now(near.bsm, t)
                raw_gap = spacing.gap_m(x_now, x_m, near.bsm.length_m)
                rr = v_now - ego.v_mps
                vf = self._vgap_f
                if vf is None:
                    vf, self._reset_profile = raw_gap, True
                else:
                    vf += rr * self._dt
                vf += (raw_gap - vf) * self._vgap_k
                self._vgap_f = gap = vf
                self._vgap_rr = rr
                if heard is not None and self._cooperative:
                    a_pred = heard.bsm.accel_mps2
                self.matched = False
            elif heard is None or gap is None:
                self.matched = False
                self._vgap_f = None
            else:
                self._vgap_f = None
                if heard.t_gen_s != self._checked_gen_s:
                    self._checked_gen_s = heard.t_gen_s
                    self.matched = self._agrees(heard.bsm, t, x_m, gap, rr)
                    if self.matched and self._cooperative:
                        gap, rr = self._fuse(heard.bsm, t)
                if self.matched and self._cooperative:
                    a_pred = heard.bsm.accel_mps2
            ahead: list[AheadTerm] = []
            if a_pred is not None and heard is not None and gap is not None and self.lookahead:
                ahead = self._ahead(heard.bsm, t, x_m, gap)
            a_est = None
            if self._cooperative and gap is not None and t - self._t_track >= DCACC_SETTLE_S:
                a_est = self.tracker.target_accel_mps2
            reason = self._set_floor(t, heard, predecessor_present, gap, a_pred, a_est)
            if self.members is not None:
                self._gap_order(gap, rr)
            thr, brk = self.ctl.step(
                ego.v_mps, ego.a_mps2, gap, rr, a_pred, ego.a_smooth_mps2, ahead, a_est
            )
            up = self.ctl.upper
            mode = "hold" if up.holding else up.mode
            self.mode = up.mode
            send = k % cfg.command_period_cycles == 0
            out = CycleOutput(thr, brk, send, None, mode, up.a_des_mps2, gap)
            out.targets, self._targets = self._targets, None
            out.link = self._link_report(reason)
        if checks.fault is not None:
            out.fault = FAULT_CODES[checks.fault]
        if self.members is not None and k % self._bsm_period == 0:
            out.pmm = self._manage(t, x_m, out.gap_m)
        if k % self._bsm_period == 0:
            bsm_mode: ControlMode = (
                "leader" if self.leader else ("cacc" if self.ctl.upper.mode == "cacc" else "acc")
            )
            out.bsm = self.sender.compose(
                round(t * 1e6), x_m, ego.v_mps, ego.a_smooth_mps2, out.a_des_mps2, bsm_mode,
                out.brake_mps2 > 0.0,
            )  # fmt: skip
        return out

    def _told_braking(self, t_s: float, x_m: float) -> float:
        """The braking (m/s^2, >= 0) the predecessor's fresh BSM asks of a car in a controlled
        stop: its deceleration, and what the TTC layer asks on the gap its position gives
        (``controller.emergency_decel_mps2``), up to the car's capacity; 0 without one."""
        cfg = self.cfg
        if self.predecessor is None:
            return 0.0
        heard = self.table.fresh(self.predecessor, t_s, cfg.stale_after_s)
        if heard is None:
            return 0.0
        bsm = heard.bsm
        _, v_now, x_now = self._sender_now(bsm, t_s)
        up = cfg.control.upper
        v = self.ego.v_mps
        gap = spacing.gap_m(x_now, x_m, bsm.length_m)
        need = emergency_decel_mps2(gap, v_now - v, v, bsm.accel_mps2, up)
        b = -bsm.accel_mps2 if bsm.accel_mps2 < 0.0 else 0.0
        if need is not None and need > b:
            b = need
        return b if b < up.decel_max_mps2 else up.decel_max_mps2

    def _set_floor(
        self,
        t_s: float,
        heard: Heard | None,
        present: bool,
        gap: float | None,
        a_pred: float | None,
        a_est: float | None,
    ) -> int:
        """The smallest headway this cycle's knowledge of the predecessor allows, to the
        controller (module docstring, 4); returns why the mode is what it is (REASON_*)."""
        up = self.cfg.control.upper
        floor = self.floor
        if a_pred is not None:
            assert heard is not None
            delay = self.link.used(t_s - heard.bsm.generation_time_us * 1e-6 + self._dt)
            h, reason = floor.cacc_s(delay + self._smoothing_s), REASON_V2V
        else:
            if not self._cooperative:
                reason = REASON_RADAR_ONLY
            elif gap is None:
                reason = REASON_NO_TARGET
            elif not present:
                reason = REASON_GONE
            elif heard is None:
                reason = REASON_STALE
            elif a_est is None:
                reason = REASON_SETTLING
            else:
                reason = REASON_MISMATCH
            h = floor.dcacc_s() if a_est is not None and up.dcacc else floor.acc_s()
        sf = self.single_fault_s
        if (
            self.predecessor != self._sf_pred
            or self.matched != self._sf_matched
            or (heard is not None and heard.t_gen_s != self._sf_gen)
        ):
            self._sf_matched = self.matched
            sf = self._single_fault(t_s, heard)  # (a new BSM, another predecessor or target)
        bound = BOUND_STABILITY
        if h < sf:
            h, bound = sf, BOUND_BRAKING
        if up.headway_floor:
            held = self._held_floor.get(h)
            if held is None:  # rounded up: a delay estimate that creeps moves it seldom
                held = self._held_floor[h] = held_floor_s(h, up.floor_margin)
                # (a handful of floors a run, one per 10 ms of delay)
            at_once = self._floor_at_once and a_pred is not None
            if at_once:
                self._floor_at_once = False
            self.ctl.upper.set_floor(held, at_once)
            self.bound = bound if held > up.headway_s else BOUND_ASKED
        else:
            self.ctl.upper.set_floor(0.0)
            self.bound = BOUND_ASKED
        return reason

    def _single_fault(self, t_s: float, heard: Heard | None) -> float:
        """The safety model's headway for the car ahead now (``platoon.agent.safety``): its
        braking capability as its BSMs said it last (``heard``: its fresh one, if any), and
        the link's latency as they arrive (``LatencyMonitor``), in 10 ms steps."""
        pred = self.predecessor
        if pred != self._sf_pred:
            self._sf_pred = pred
            self.latency = LatencyMonitor()  # (another car's BSMs, another link)
        if heard is not None:
            self._sf_gen = heard.t_gen_s
            self.latency.heard(t_s, heard.t_gen_s, self._dt)
            cap = heard.bsm.brake_capability_mps2
            if cap is not None and pred is not None:
                self._capability[pred] = cap
        # What the car ahead said of its brakes, while its BSMs are the radar target's; else
        # (none said, or the target is another car: one cut in) as a car's.
        said = self.matched and self._cooperative  # (ACC: radar only)
        b_ahead = self._capability.get(pred) if said and pred is not None else None
        if b_ahead is None:
            b_ahead = self.cfg.control.upper.unknown_brake_mps2
        lat = self.latency.latency_s
        k = 0 if lat is None or lat <= 0.0 else math.ceil(lat / DELAY_STEP_S - 1e-9)
        key = (b_ahead, k)
        if key != self._sf_key:
            self._sf_key = key
            got = self._sf_cache.get(key)
            if got is None:
                cfg = self.cfg
                got = self._sf_cache[key] = single_fault_s(
                    cfg.calibration, cfg.control.upper, b_ahead, cfg.control.lowlevel.vehicle,
                    k * DELAY_STEP_S,
                )  # fmt: skip
            self.single_fault_s = got
        return self.single_fault_s

    def _link_report(self, reason: int) -> LinkReport | None:
        """This cycle's link report if it differs from the last one sent (the headway to 1 ms,
        the delay to 10 ms, as its frame carries them)."""
        up = self.ctl.upper
        h = up.headway_s
        if h != self._h_raw:  # (round to digits costs a float-to-string trip: once a change)
            self._h_raw, self._h_ms = h, round(h, 3)
        d = self.link.delay_s
        key = (
            self._h_ms, 0 if d is None else round(d * 100.0), reason, up.emergency,
            up.headway_move, self.bound,
        )  # fmt: skip
        if key == self._reported:  # (a tuple: cheaper than a record built every cycle)
            return None
        self._reported = key
        return LinkReport(key[0], key[1] / 100.0, reason, key[3], key[4], key[5])

    def _perceive(self) -> tuple[float | None, float]:
        """(gap, range rate) of the in-lane target now, (None, 0) without one."""
        tracker = self.tracker
        a_own = self.ego.a_mps2
        tracker.predict(a_own, self._dt)
        if self._scan is not None:
            jumps = self.tracks.jumps
            confirmed = self.tracks.scan(self._t_scan, self._scan)
            self.checks.radar_scan(self.tracks.jumps - jumps)
            tgt = self._select(confirmed)
            self._scan = None
            if tgt is None:
                if tracker.since_update_s >= COAST_S:
                    tracker.reset()
            else:
                tracker.update(tgt.range_m, tgt.range_rate_mps, a_own)
            if tracker.restarts != self._restarts or not tracker.valid:
                # Another object (or none): whatever matched the old one is checked again.
                if tracker.valid:
                    self.ctl.upper.new_target(tracker.extrapolated()[0], self.ego.v_mps)
                    self._reset_profile = True
                    self._t_track = self._t_scan
                self._restarts = tracker.restarts
                self.matched = False
                self._checked_gen_s = None
        if not tracker.valid:
            return None, 0.0
        return tracker.extrapolated()

    def _select(self, confirmed: list[RadarTrack]) -> RadarTrack | None:
        """The in-lane target of a scan (``perception.select_target``), and the baselines' if
        asked for (``AgentConfig.baselines``)."""
        cfg = self.cfg
        v, yaw = self.ego.v_mps, self.yaw_rate_radps
        lanes = self.lanes
        left, right, travel, turn = lanes.boundaries(yaw, v)
        tgt = select_target(
            confirmed, left, right, cfg.camera_dx_m, self.target_slot, travel, turn,
            unsure=lanes.source in (LANES_HELD, LANES_PATH),
            lateral=self.lateral.scan(confirmed),
        )  # fmt: skip
        naive = path = None
        if cfg.baselines:
            naive = select_in_lane_target(confirmed, cfg.lane_half_width_m)
            path = select_on_predicted_path(confirmed, yaw, v, cfg.lane_half_width_m)
        self.target_slot = None if tgt is None else tgt.slot
        self._targets = (
            -1 if tgt is None else tgt.slot,
            -1 if naive is None else naive.slot,
            -1 if path is None else path.slot,
        )
        return tgt

    def _ahead(self, pred: Bsm, t_s: float, x_m: float, gap_m: float) -> list[AheadTerm]:
        """The far vehicles' terms from their fresh verified BSMs, moved on to now; a vehicle
        not heard (or stale) is left out. The lengths of the vehicles in between come from
        their BSMs where heard, else the own length. A far vehicle that is not beyond the
        predecessor (the sum of its gaps less than the radar's first) is not where the
        platoon's order says it is: left out too."""
        cfg = self.cfg
        heard: list[tuple[AheadVehicle, Bsm]] = []
        for av in self.lookahead:
            got = self.table.fresh(av.vehicle_id, t_s, cfg.stale_after_s)
            if got is not None:
                heard.append((av, got.bsm))
        lengths = {1: pred.length_m}
        for av, bsm in heard:
            lengths[av.places] = bsm.length_m
        terms = []
        for av, bsm in heard:
            _, v_now, x_now = self._sender_now(bsm, t_s)
            j = av.places
            between = sum(lengths.get(k, cfg.length_m) for k in range(1, j + 1))
            dist = x_now - x_m - between
            if dist < gap_m:
                continue
            terms.append(AheadTerm(av.vehicle_id, j, dist, v_now, bsm.accel_mps2))
        return terms

    @staticmethod
    def _sender_now(bsm: Bsm, t_s: float) -> tuple[float, float, float]:
        """(age, speed, position) of the BSM's sender at t_s: moved on by its speed and
        acceleration since the BSM was made (a car stops, it never reverses)."""
        age = t_s - bsm.generation_time_us * 1e-6
        v_now = max(0.0, bsm.speed_mps + bsm.accel_mps2 * age)
        return age, v_now, bsm.x_m + 0.5 * (bsm.speed_mps + v_now) * age

    def _agrees(self, bsm: Bsm, t_s: float, x_m: float, gap_m: float, rr_mps: float) -> bool:
        """Whether the BSM comes from the radar target: the gap its sender's position gives now
        and its speed against the own, compared with the radar's range and range rate."""
        _, v_now, x_now = self._sender_now(bsm, t_s)
        gap_v2v = spacing.gap_m(x_now, x_m, bsm.length_m)
        cfg = self.cfg
        return (
            abs(gap_v2v - gap_m) <= cfg.bsm_match_gap_m
            and abs(v_now - self.ego.v_mps - rr_mps) <= cfg.bsm_match_speed_mps
        )

    def _fuse(self, bsm: Bsm, t_s: float) -> tuple[float, float]:
        """Fold the BSM's relative speed into the tracker; (gap, range rate) after it."""
        age, v_now, _ = self._sender_now(bsm, t_s)
        rr = v_now - self.ego.v_mps
        cfg = self.cfg
        sigma = math.hypot(cfg.v2v_speed_sigma_mps, cfg.v2v_speed_sigma_per_s * age)
        self.tracker.update_range_rate(rr, sigma)
        return self.tracker.extrapolated()

    # -- the platoon protocol ----------------------------------------------------------------
    def _membership(self, cfg: AgentConfig) -> None:
        """The protocol's state from the platoon the car starts in (or none), and who is
        ahead of it there."""
        up = cfg.control.upper
        start = None
        if cfg.membership == "formation":
            start = Formation(cfg.formation_id, 0, list(cfg.formation))
        self.members = m = Membership(
            cfg.vehicle_id, start, cfg.maneuver, up.headway_s, up.standstill_m, cfg.length_m,
            cfg.temp_id_seed,
        )  # fmt: skip
        ahead = m.ahead
        self.predecessor = ahead[0] if ahead else None
        self.lookahead = lookahead_of(ahead, cfg.lookahead_r, cfg.lookahead_topology)

    def wish(self, w: Wish) -> None:
        """The driver asks for a maneuver (its HMI's frame)."""
        if self.members is not None:
            self.members.wish(w)

    @property
    def bsm_sources(self) -> list[int]:
        """The vehicles whose BSMs this car needs now: its predecessor, then the look-ahead's;
        a car joining at the front, the leader it goes in front of."""
        if self.predecessor is None:
            return [] if self._front_of is None else [self._front_of]
        return [self.predecessor, *(av.vehicle_id for av in self.lookahead)]

    def _manage(self, t_s: float, x_m: float, gap_m: float | None) -> list[bytes]:
        """The protocol's step (every BSM period): the management messages heard, what the
        car knows of itself, the formation followed; the messages to send, signed."""
        m, radio, signer = self.members, self.pmm, self._pmm_signer
        assert m is not None and radio is not None and signer is not None
        for sender, msg in radio.poll(t_s):
            m.heard(sender, msg, t_s)
        self._follow_formation()  # (what it knows of itself, of the formation it now holds)
        v = self.ego.v_mps
        up = self.ctl.upper
        facts = Facts(x_m, v, lane_changed=self.lane_changed)
        vg = self._vgap_f
        if vg is not None:  # a joiner by its place: the driver may go once it holds it
            e_v = spacing.spacing_error_m(vg, v, up.headway_s, self.cfg.control.upper.standstill_m)
            facts.aligned = abs(e_v) <= ALIGNED_M and abs(self._vgap_rr) <= ALIGNED_MPS
        elif self._front_of is not None:  # a joiner at the front: once the leader has room
            heard = self.table.fresh(self._front_of, t_s, self.cfg.stale_after_s)
            if heard is not None:
                _, v_l, x_l = self._sender_now(heard.bsm, t_s)
                room = spacing.gap_m(x_m, x_l, self.cfg.length_m)
                need = spacing.desired_gap_m(v_l, up.headway_s, self.cfg.control.upper.standstill_m)
                facts.aligned = room >= need
        if gap_m is not None and not self.leader:
            e = spacing.spacing_error_m(gap_m, v, up.headway_s, self.cfg.control.upper.standstill_m)
            facts.extra_gap_m = facts.spacing_error_m = e
            facts.time_gap_s = spacing.time_gap_s(gap_m, v)
        facts.matched = self.matched and self.predecessor is not None and up.mode == "cacc"
        msgs = m.step(t_s, facts)
        m.events.clear()
        if m.lane_change is None:
            self.lane_changed = False  # (the driver's report consumed)
        self._follow_formation()
        return [signer.sign_pmm(msgs, round(t_s * 1e6))] if msgs else []

    def _follow_formation(self, started: bool = True) -> None:
        """Predecessor and look-ahead from the formation held (a new predecessor is matched
        against the radar again before CACC uses it); the cruise law's set speed: the car's
        as a follower; with no one to follow (in no platoon, or at the head of one) its
        driver's: as configured, or the speed it had when it came to drive on its own."""
        m = self.members
        assert m is not None
        cfg = self.cfg
        ahead = m.ahead
        pred = ahead[0] if ahead else None
        la = lookahead_of(ahead, cfg.lookahead_r, cfg.lookahead_topology)
        if pred != self.predecessor:
            self.matched = False
            self._checked_gen_s = None
            self._reset_profile = True
        front_of = m.front_of
        if pred != self.predecessor or la != self.lookahead or front_of != self._front_of:
            self.predecessor, self.lookahead, self._front_of = pred, la, front_of
            self.sources_changed = True
        v_set = cfg.control.upper.set_speed_mps
        if not ahead:
            if self._v_free is None and (started or cfg.free_speed_mps is not None):
                self._v_free = cfg.free_speed_mps or self.ego.v_mps
            v_set = v_set if self._v_free is None else self._v_free
        else:
            self._v_free = None
        self.ctl.upper.set_speed_mps = v_set

    def _aligning(self) -> bool:
        """Whether this car is a joiner by its gap, not yet in the platoon's lane (its plan's
        open-gap or change-lane phase, before its driver is done)."""
        m = self.members
        assert m is not None
        p = m.plan
        return (
            m.formation is None and p is not None and p.kind == "join"
            and p.vehicle == self.cfg.vehicle_id and p.phase in ("open-gap", "change-lane")
            and not self.lane_changed
        )  # fmt: skip

    def _gap_order(self, gap_m: float | None, rr_mps: float) -> None:
        """The maneuver's room over the policy's gap (``spacing.GapProfile``) into the
        controller: from the room the car has at a new target or predecessor (a shortfall
        only if the cut-in path does not excuse it), towards what the formation orders. A gap
        ordered and filled (a new target nearer by more than ``FILLED_M``: the joiner came in)
        is held no more: the room to the new target closes to the policy's. A car that heads
        its formation and drives (not ``leader``) holds at least the room that makes its gap
        ``ManeuverParams.inter_platoon_headway_s`` to whatever is ahead in its lane: another
        platoon's tail (a split's gap, a merge's approach) or a car."""
        up = self.ctl.upper
        prof = self._profile
        m = self.members
        assert m is not None
        order = m.extra_gap_m
        head = 0.0
        p = m.plan
        if (
            m.leads
            and not self.leader
            and not (p is not None and p.kind == "join" and p.position == 0)
        ):
            # (A car joining in front of it: it will follow that car, at the policy's gap.)
            head = (self.cfg.maneuver.inter_platoon_headway_s - up.headway_s) * self.ego.v_mps
        if order == 0.0:
            self._order_void = False
        if gap_m is None:
            prof.reset(0.0, 0.0)
        else:
            if self._reset_profile:
                self._reset_profile = False
                last = self._last_gap
                if order > 0.0 and last is not None and gap_m < last - FILLED_M:
                    self._order_void = True
                v = self.ego.v_mps
                excess = spacing.spacing_error_m(
                    gap_m, v, up.headway_s, self.cfg.control.upper.standstill_m
                )
                rate = spacing.spacing_error_rate_mps(rr_mps, self.ego.a_smooth_mps2, up.headway_s)
                # A shortfall the cut-in path does not excuse (below its ``relief_min_m``: a
                # joiner that came in a little short) is opened from here too, at the profile's
                # pace: the following law's gains (kP = wk^2) would brake hard on it at once.
                small = -excess <= self.cfg.control.upper.relief_min_m
                if excess > 0.0 or small or self._vgap_f is not None:  # (a joiner: either way)
                    prof.reset(excess, rate)
                else:
                    prof.reset(0.0, 0.0)
            order = 0.0 if self._order_void else order
            prof.step(order if order > head else head, self._dt)
        self._last_gap = gap_m
        up.gap_extra_m, up.gap_extra_rate_mps = prof.extra_m, prof.rate_mps

    def sign(self, bsm: Bsm) -> bytes:
        """A BSM of ``step``'s, signed for the radio (after the cycle's commands are out: the
        signature is the cycle's costliest part and nothing in the loop waits for it)."""
        return self.sender.sign(bsm)

    @property
    def bsm_period_cycles(self) -> int:
        return self._bsm_period

    def safe_stop(self, v_mps: float, a_mps2: float) -> tuple[float, float]:
        return self.ctl.safe_stop(v_mps, a_mps2)


def channel_params(v2: V2VParams) -> ChannelParams:
    """The radio a receiver's links emulate, from the run's V2V settings."""
    return ChannelParams(
        latency_s=v2.latency_ms / 1000.0, jitter_s=v2.jitter_ms / 1000.0, loss=v2.loss,
        burst_len=v2.burst_len, bsm_hz=v2.bsm_hz,
        blackouts=tuple((float(a), float(b)) for a, b in v2.blackouts),
    )  # fmt: skip


def build_agent_core(
    cfg: AgentConfig,
    v2: V2VParams,
    identity: Identity,
    ca: x509.Certificate,
    trusted: list[x509.Certificate],
    seed: int,
) -> AgentCore:
    """An agent core with its signer, verifier and neighbour table: the agent process and the
    in-process simulator both build theirs here. Its radio emulates what ``v2`` asks for
    (latency, jitter, loss, blackouts: each link's random stream keyed on ``seed``); a car's
    settings ask for none, and its radio is the identity. With zero latency both deliver a
    message at the first poll after it was sent, so a run without emulation is the same
    either way."""
    signer = Signer(identity, signing=v2.sign)
    sender = BsmSender(
        signer,
        cfg.vehicle_id,
        cfg.platoon,
        cfg.vehicle_id,
        cfg.length_m,
        cfg.width_m,
        cfg.temp_id_seed,
        vehicle_class=cfg.vehicle_class,
        brake_capability_mps2=min(cfg.control.upper.decel_max_mps2, 20.0),  # (the BSM's range)
    )
    verifier = Verifier(ca, cfg.platoon, trusted, check_signatures=v2.sign)
    radio = channel_params(v2)
    channels = emulated_channels(radio, seed) if radio.emulates else identity_channels
    table = NeighbourTable(verifier, cfg.vehicle_id, channels, v2.bsm_hz)
    if cfg.membership == "fixed":
        return AgentCore(cfg, sender, table)
    # The management messages: their own verifier (counts, replay state), the same links.
    pmm = PmmRadio(Verifier(ca, cfg.platoon, trusted, check_signatures=v2.sign), cfg.vehicle_id,
                   channels)  # fmt: skip
    return AgentCore(cfg, sender, table, pmm, signer)
