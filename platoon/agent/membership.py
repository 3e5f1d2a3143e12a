"""One vehicle's part in the platoon protocol: who is in its platoon and in which order, and the
maneuvers that change it (join, leave, split, merge), negotiated among the agents over their
management messages (``platoon.v2v.management``). Free of I/O and of clocks: its owner hands
it the verified messages it heard, its driver's wishes and what the car knows of itself, and
sends what ``step`` returns.

The formation is the leader's word. A car follows the newest formation it has verified:
its predecessor is the member in front of it there, its look-ahead vehicles those further
ahead; it leads when it is first. A formation is taken only if its signer may speak for the
car's platoon:

- the leader of the formation the car holds (a new version of it, the leader handing over
  included: the old leader signs the formation whose first member is the new one, and a
  split: the leader signs the new platoon's first formation, with the car in it);
- the leader of the platoon the held formation names as its ``successor`` (a merge: the rear
  platoon's leader says whose word its members take from now on);
- for a car that belongs to no platoon, a formation's own leader once the car is in it (the
  join it asked for was accepted).

Anything else (signed by a follower, an older or equal version, a platoon the car is not in)
is counted in ``refused`` by reason and changes nothing. A car also keeps the newest
self-signed formation of every platoon it hears (``known``): whom to ask to join or merge.

The leader runs one maneuver at a time; a request while one is under way is rejected as
``busy`` (the requester's driver may ask again: a queue would hold a car at a gap that the
traffic has long closed). A maneuver moves through phases the formation's ``Plan`` carries,
each with a timeout (``ManeuverParams``); a member's report (``Ready``) moves it on. At a
timeout the leader aborts it with the reason, and every car returns to the state before:
the formation without the plan (and without a joiner not yet in the lane). Every message is
repeated while its state stands (``REPEAT_S``; the formation every ``FORMATION_PERIOD_S``),
and answered again when a request comes again, so that loss delays a maneuver and never
loses it.

Phases (what moves each on):

- join at the tail: ``close-up`` (the joiner is the last member; it follows its predecessor
  and closes up) until the joiner reports ``closed``;
- join before vehicle k (the middle): ``open-gap`` (k opens the joiner's length plus the
  policy gap over its own gap) until k reports ``gap-open``; ``change-lane`` (the joiner, by
  the gap, tells its driver to change lane into it) until the joiner reports ``in-lane``;
  then it is a member in front of k, and ``close-up`` (k closes its extra room behind it)
  until k reports ``closed``. A lane change is not undone halfway: a joiner aborted while
  changing lane (the phase's timeout is many lane changes long) finishes it, and is then a
  car ahead of k that is no member, which k's radar takes as a cut-in (the controller's
  cut-in path opens the gap behind it);
- join at the front: ``change-lane`` (the joiner, ahead of the leader in the next lane, with
  room, changes lane) until it reports ``in-lane``; it then leads (the old leader signs the
  formation with the joiner first, as in a handover), ``close-up`` until the old leader
  reports ``closed``;
- leave: the leaver is out of the formation at once (a driver's leave is not refused), with
  ``leave``: it changes lane, the car behind it takes the car ahead of it as its predecessor
  (the radar still sees the leaver until it is out of the lane: no CACC on the new
  predecessor's BSM before the radar agrees), until that car reports ``closed`` (or, the
  leaver having been last, the leaver reports ``out-of-lane``). A leaving leader hands the
  formation to the member behind it;
- split before vehicle k: the leader signs its own platoon's formation without k and those
  behind, and the first formation of the new one (id k, led by k); ``split`` until k, now a
  leader following the platoon ahead with ACC at ``inter_platoon_headway_s``, reports
  ``gap-open``;
- merge: the leader of a platoon behind asks the one ahead; accepted, its members are the
  tail of the front platoon (``close-up`` for the rear leader, now a follower), the rear
  leader names the front platoon as its formation's ``successor``, until it reports
  ``closed``.

Limits, and why:

- ``MAX_MEMBERS`` = 10 (CARMA Platform's): the look-ahead and the string's transients over a
  longer platoon, and a formation that fits one short message;
- a maneuver at a platoon speed of at least ``min_speed_mps`` (lane changes into a gap at
  speed; below it the platoon is a queue) and a joiner within ``join_speed_diff_mps`` of the
  platoon's speed and ``join_distance_m`` of its insertion point (the radar's long range: no
  BSM match, no CACC, farther).
"""

from __future__ import annotations

import random
from collections import Counter
from dataclasses import dataclass
from typing import Annotated

import msgspec

from platoon.v2v.management import (
    FORMATION_PERIOD_S,
    REPEAT_S,
    Abort,
    Answer,
    Formation,
    JoinRequest,
    LeaveRequest,
    ManeuverKind,
    MergeRequest,
    Phase,
    Plan,
    Pmm,
    Ready,
    Request,
    SplitRequest,
    Step,
    Where,
)

MAX_MEMBERS = 10
# A formation a car signed for others is repeated this long after its maneuver is over (10
# copies at FORMATION_PERIOD_S).
LINGER_S = 5.0

Pos = Annotated[float, msgspec.Meta(gt=0.0)]

# Why a request is rejected (``Answer.reason``). A request signed under another CA's
# certificate never gets this far: its verifier drops it (counted), and it is not answered.
REJECT_REASONS = (
    "busy",  # a maneuver is under way
    "full",  # the platoon would have more than MAX_MEMBERS
    "speed",  # the platoon too slow, or the joiner's speed too far from it
    "position",  # the joiner too far from where it would go in, or that place not there
    "not a member",  # a leave or split of a car that is not in the platoon
)
# (A request for a platoon is answered by its leader only; the others let it pass.)
ANSWERS_KEPT = 32  # the leader's answers kept for requests that come again


class ManeuverParams(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """The protocol's limits and timeouts (module docstring: the limits and why). A phase's
    timeout is from its start (the leader's clock); a request unanswered after ``answer_s``
    is given up (its driver may ask again)."""

    # A gap opened or closed moves at most this fast against the policy's, its rate changing
    # by at most this much a second (``spacing.GapProfile``): the opener's and the closer's
    # acceleration against their predecessor's stays within it, far inside the comfort limits.
    gap_rate_mps: Pos = 8.0
    gap_accel_mps2: Pos = 1.0
    min_speed_mps: Pos = 8.0
    join_speed_diff_mps: Pos = 6.0
    join_distance_m: Pos = 200.0
    inter_platoon_headway_s: Pos = 2.0
    answer_s: Pos = 5.0
    open_gap_s: Pos = 20.0
    change_lane_s: Pos = 30.0
    close_up_s: Pos = 40.0
    leave_s: Pos = 30.0
    split_s: Pos = 30.0

    def timeout_s(self, phase: Phase) -> float:
        return {
            "open-gap": self.open_gap_s, "change-lane": self.change_lane_s,
            "close-up": self.close_up_s, "leave": self.leave_s, "split": self.split_s,
        }[phase]  # fmt: skip


DEFAULT_PARAMS = ManeuverParams()


@dataclass(frozen=True, slots=True)
class Wish:
    """What the driver asks for (its HMI): ``join`` (``where``: tail, front, or before
    ``before``), ``leave``, ``split`` (in front of this car) or ``merge`` (this car's platoon
    into the one ahead). ``platoon``: the formation to join or merge into (None: the one
    heard most recently)."""

    kind: ManeuverKind
    where: Where = "tail"
    before: int | None = None
    platoon: int | None = None


@dataclass(slots=True)
class Facts:
    """What the car knows of itself at a step (its owner's perception and controller):
    position and speed; the room it holds beyond its policy gap (None: no target); whether
    its radar target is its formation predecessor with the BSM agreeing, and its spacing
    error then; whether a joiner is by its gap (``aligned``: its owner judges it from the
    BSMs); whether its driver has finished the lane change asked for; its time gap to the
    vehicle ahead (None: none)."""

    x_m: float
    v_mps: float
    extra_gap_m: float | None = None
    matched: bool = False
    spacing_error_m: float | None = None
    aligned: bool = False
    lane_changed: bool = False
    time_gap_s: float | None = None


# How close the spacing error must be for a gap to count as closed, and the opened room to its
# order for it to count as open.
CLOSED_M = 1.0
OPEN_TOLERANCE_M = 1.0


@dataclass(slots=True)
class _Pending:
    """A request this car made and awaits an answer to."""

    msg: Request
    t0_s: float
    last_s: float = -1e9


@dataclass(slots=True)
class _Also:
    """A formation this car signs for others while a maneuver of platoon ``watch`` is under
    way: a split's new platoon, a handover by a leader that leaves, a merged platoon's last
    word (its ``successor``)."""

    watch: int
    maneuver: int
    formation: Formation
    until_s: float | None = None  # once the maneuver is over: repeated up to then


class Membership:
    """One vehicle's protocol state (module docstring). ``formation``: the one it starts in
    (None: a free car). ``headway_s``, ``standstill_m``, ``length_m``: the platoon's spacing
    policy and a car's length, for the room a joiner needs and where a platoon's members are.
    ``seed``: the maneuver ids' stream (None: the system's randomness)."""

    def __init__(
        self,
        vehicle_id: int,
        formation: Formation | None,
        params: ManeuverParams = DEFAULT_PARAMS,
        headway_s: float = 0.6,
        standstill_m: float = 2.0,
        length_m: float = 4.87,
        seed: int | None = None,
    ) -> None:
        self.vehicle_id = vehicle_id
        self.params = params
        self.headway_s = headway_s
        self.standstill_m = standstill_m
        self.length_m = length_m
        self._ids = random.Random(None if seed is None else (seed << 16) ^ vehicle_id)
        self.formation = formation
        self.known: dict[int, Formation] = {}  # the newest self-signed formation per platoon
        if formation is not None:
            self.known[formation.platoon] = formation
        self.refused: Counter[str] = Counter()
        self.events: list[tuple[float, str]] = []  # (t, what changed), drained by the owner
        self.lane_change: str | None = None  # "in" / "out": the driver is asked to change lane
        self._wishes: list[Wish] = []
        self._pending: _Pending | None = None
        self._watch: int | None = None  # a platoon whose plan concerns this car, not held
        self._ready: tuple[int, Step] | None = None  # the report standing: (maneuver, step)
        self._ready_last_s = -1e9
        self._answers: dict[int, Answer] = {}  # the leader's, by maneuver (resent on a retry)
        self._sent_formation_s = -1e9
        self._also: list[_Also] = []
        self._out: list[Pmm] = []  # sent at the next step, once
        self._x = self._v = 0.0

    # -- what the owner reads ------------------------------------------------------------
    @property
    def leads(self) -> bool:
        f = self.formation
        return f is not None and f.members[0] == self.vehicle_id

    @property
    def plan(self) -> Plan | None:
        """The maneuver under way that concerns this car: its platoon's, or that of the
        platoon it is joining, leaving or splitting from (naming it)."""
        f = self.formation
        if f is not None and f.plan is not None:
            return f.plan
        if self._watch is not None:
            w = self.known.get(self._watch)
            if w is not None and w.plan is not None and w.plan.vehicle == self.vehicle_id:
                return w.plan
        return None

    @property
    def part(self) -> str | None:
        """This car's part in the maneuver under way, as a person reads it ("join:
        change-lane" for the joiner, "join of 3: open-gap" for the car that opens the gap, a
        lane change its driver is asked for); None: it has none."""
        p = self.plan
        me = self.vehicle_id
        text = None
        if p is not None and p.vehicle == me:
            text = f"{p.kind}: {p.phase}"
        elif p is not None and p.opener == me:
            text = f"{p.kind} of {p.vehicle}: {p.phase}"
        if self.lane_change is not None:
            lane = f"changing lane {self.lane_change}"
            text = lane if text is None else f"{text}, {lane}"
        return text

    @property
    def front_of(self) -> int | None:
        """For a car joining at the front, changing lane: the leader it will go in front of
        (whose BSM tells it when it has the room); else None."""
        p = self.plan
        if (
            self.formation is None and p is not None and p.kind == "join" and p.position == 0
            and p.vehicle == self.vehicle_id and p.phase == "change-lane"
            and self._watch is not None
        ):  # fmt: skip
            return self.known[self._watch].members[0]
        return None

    @property
    def ahead(self) -> list[int]:
        """The members in front of this car, nearest first (its predecessor first); for a
        joiner by its gap, those in front of the place it takes."""
        f = self.formation
        me = self.vehicle_id
        if f is not None and me in f.members:
            return formation_ahead(f.members, me)
        p = self.plan
        if p is not None and p.kind == "join" and self._watch is not None:
            return self.known[self._watch].members[: p.position][::-1]
        return []

    @property
    def predecessor(self) -> int | None:
        a = self.ahead
        return a[0] if a else None

    @property
    def extra_gap_m(self) -> float:
        """The room over its policy gap the formation orders this car to hold: the joiner's,
        while it opens the gap for one (open-gap, change-lane); 0 otherwise."""
        p = self.plan
        if p is None or p.opener != self.vehicle_id or p.phase not in ("open-gap", "change-lane"):
            return 0.0
        return p.gap_m

    # -- inputs --------------------------------------------------------------------------
    def wish(self, w: Wish) -> None:
        """The driver asks for a maneuver (sent at the next ``step``)."""
        self._wishes.append(w)

    def heard(self, sender: int, msg: Pmm, t_s: float) -> None:
        """A verified management message from vehicle ``sender`` (its certificate's)."""
        if isinstance(msg, Formation):
            self._formation(sender, msg, t_s)
        elif isinstance(msg, Answer):
            self._answer(sender, msg, t_s)
        elif msg.vehicle != sender:  # a request, report or abort in another's name
            self.refused["impersonation"] += 1
        elif isinstance(msg, Abort):
            self._abort_heard(sender, msg, t_s)
        elif self.leads:
            self._lead_heard(msg, t_s)

    # -- formations ----------------------------------------------------------------------
    def _formation(self, sender: int, f: Formation, t_s: float) -> None:
        if sender == f.members[0]:
            old = self.known.get(f.platoon)
            if old is None or f.version > old.version:
                self.known[f.platoon] = f
        held = self.formation
        me = self.vehicle_id
        if held is not None and f.platoon == held.platoon:
            if f == held:
                return  # a repetition
            if f.version <= held.version:
                self.refused["old version"] += 1
                return
            ok = sender == held.members[0]
        elif me not in f.members:
            return  # another platoon's (known, if its own leader signed it)
        elif held is not None and held.successor == f.platoon:
            ok = sender == f.members[0]  # a merge: the front platoon's leader
        elif held is not None:  # a split's new platoon, from the leader; a merge, from the front
            ok = sender in (held.members[0], self._leader_of(self._watch))
        else:  # this car's join accepted
            ok = sender in (f.members[0], self._leader_of(self._watch))
        if not ok:
            self.refused["not from the leader"] += 1
            return
        self._adopt(f, t_s)

    def _leader_of(self, platoon: int | None) -> int | None:
        k = None if platoon is None else self.known.get(platoon)
        return None if k is None else k.members[0]

    def _adopt(self, f: Formation, t_s: float) -> None:
        old = self.formation
        me = self.vehicle_id
        if me not in f.members:  # out of it: a leave (or a join aborted)
            self.formation = None
            if old is not None and me in old.members:
                self._event(t_s, f"left platoon {f.platoon}")
                self._watch = f.platoon
                if f.plan is not None and f.plan.vehicle == me and f.plan.phase == "leave":
                    self.lane_change = "out"
            return
        self.formation = f
        k = self.known.get(f.platoon)
        if k is None or f.version > k.version:
            self.known[f.platoon] = f
        if self._watch == f.platoon:
            self._watch = None
        if old is None or old.members != f.members or old.platoon != f.platoon:
            self._event(t_s, f"formation {f.platoon} v{f.version}: {f.members}")
            if f.members[0] == me and (
                old is None or old.members[0] != me or old.platoon != f.platoon
            ):
                self._event(t_s, f"leads platoon {f.platoon}")
                self._sent_formation_s = -1e9
        merged = old is not None and old.platoon != f.platoon and old.members[0] == me
        if merged and f.members[0] != me and self.plan is not None:
            assert old is not None  # a merge: the rear leader says whose word counts now
            also = msgspec.structs.replace(old, version=old.version + 1, successor=f.platoon)
            self._also.append(_Also(f.platoon, self.plan.maneuver, also))
        p = self.plan
        if self._ready is not None and (p is None or p.maneuver != self._ready[0]):
            self._ready = None  # the leader has moved on

    # -- requests and answers ----------------------------------------------------------
    def _answer(self, sender: int, a: Answer, t_s: float) -> None:
        pend = self._pending
        if pend is None or a.maneuver != pend.msg.maneuver or a.vehicle != self.vehicle_id:
            return
        if sender != self._leader_of(pend.msg.platoon):
            self.refused["not from the leader"] += 1
            return
        self._pending = None
        if not a.accepted and isinstance(pend.msg, JoinRequest | MergeRequest):
            self._watch = None
        what = "accepted" if a.accepted else f"rejected: {a.reason}"
        self._event(t_s, f"{_kind(pend.msg)} {a.maneuver} {what}")

    def _request(self, w: Wish, t_s: float) -> Request | None:
        me = self.vehicle_id
        mid = self._ids.getrandbits(32)
        held = self.formation
        if w.kind in ("join", "merge"):
            exclude = None if held is None else held.platoon
            pid = w.platoon if w.platoon is not None else self._heard_platoon(exclude)
            if pid is None:
                self._event(t_s, f"{w.kind}: no platoon heard")
                return None
            if w.kind == "join":
                return JoinRequest(
                    mid,
                    me,
                    pid,
                    w.where,
                    w.before,
                    self._x,
                    self._v,
                    self.length_m,
                )
            if held is None or held.members[0] != me:
                self._event(t_s, "merge: this car leads no platoon")
                return None
            return MergeRequest(mid, me, pid, list(held.members), self._x, self._v)
        if held is None:
            self._event(t_s, f"{w.kind}: not in a platoon")
            return None
        if w.kind == "leave":
            return LeaveRequest(mid, me, held.platoon)
        if w.kind == "split":
            return SplitRequest(mid, me, held.platoon)
        raise ValueError(f"no such maneuver: {w.kind}")

    def _heard_platoon(self, exclude: int | None) -> int | None:
        """The platoon heard most recently other than ``exclude`` (a car hears few)."""
        ids = [pid for pid in self.known if pid != exclude]
        return ids[-1] if ids else None

    # -- the leader's side ---------------------------------------------------------------
    def _lead_heard(self, msg: Pmm, t_s: float) -> None:
        f = self.formation
        assert f is not None
        if isinstance(msg, Ready):
            if f.plan is not None and msg.maneuver == f.plan.maneuver:
                self._advance(f, f.plan, msg, t_s)
            return
        assert isinstance(msg, JoinRequest | LeaveRequest | SplitRequest | MergeRequest)
        if msg.platoon != f.platoon:
            return
        old = self._answers.get(msg.maneuver)
        if old is not None:  # a retry: the same answer again
            self._out.append(old)
            return
        reason = self._judge(f, msg)
        ans = Answer(msg.maneuver, msg.vehicle, reason is None, reason or "")
        self._answers[msg.maneuver] = ans
        if len(self._answers) > ANSWERS_KEPT:
            del self._answers[next(iter(self._answers))]
        self._out.append(ans)
        what = f"{_kind(msg)} {msg.maneuver} by {msg.vehicle}"
        if reason is not None:
            self._event(t_s, f"{what} rejected: {reason}")
            return
        self._event(t_s, f"{what} accepted")
        self._begin(f, msg, t_s)

    def _spacing_m(self) -> float:
        """One member's share of the platoon's length at the leader's speed."""
        return self.length_m + self.standstill_m + self.headway_s * self._v

    def _judge(self, f: Formation, msg: Request) -> str | None:
        """Why the request cannot be taken (REJECT_REASONS), None if it can."""
        prm = self.params
        if f.plan is not None:
            return "busy"
        members = f.members
        if isinstance(msg, LeaveRequest | SplitRequest):
            if msg.vehicle not in members:
                return "not a member"
            return (
                "position" if isinstance(msg, SplitRequest) and msg.vehicle == members[0] else None
            )
        n_new = 1 if isinstance(msg, JoinRequest) else len(msg.members)
        if len(members) + n_new > MAX_MEMBERS:
            return "full"
        if self._v < prm.min_speed_mps or abs(msg.v_mps - self._v) > prm.join_speed_diff_mps:
            return "speed"
        if isinstance(msg, MergeRequest):
            place = len(members)
        elif msg.vehicle in members:
            return "position"
        elif msg.where == "front":
            place = -1
        elif msg.where == "tail":
            place = len(members)
        elif msg.before is None or msg.before not in members[1:]:
            return "position"
        else:
            place = members.index(msg.before)
        x_place = self._x - place * self._spacing_m()
        if abs(msg.x_m - x_place) > prm.join_distance_m:
            return "position"
        return None

    def _begin(self, f: Formation, msg: Request, t_s: float) -> None:
        us = round(t_s * 1e6)
        members = list(f.members)
        new = msgspec.structs.replace
        if isinstance(msg, LeaveRequest):
            i = members.index(msg.vehicle)
            plan = Plan(msg.maneuver, "leave", msg.vehicle, i, "leave", since_us=us)
            rest = Formation(
                f.platoon, f.version + 1, [m for m in members if m != msg.vehicle], plan
            )
            self._publish(rest, t_s)
        elif isinstance(msg, SplitRequest):
            k = members.index(msg.vehicle)
            plan = Plan(msg.maneuver, "split", msg.vehicle, k, "split", since_us=us)
            self._also.append(
                _Also(f.platoon, msg.maneuver, Formation(msg.vehicle, 1, members[k:]))
            )
            self._publish(Formation(f.platoon, f.version + 1, members[:k], plan), t_s)
        elif isinstance(msg, MergeRequest):
            plan = Plan(msg.maneuver, "merge", msg.vehicle, len(members), "close-up", since_us=us)
            self._publish(
                Formation(f.platoon, f.version + 1, members + list(msg.members), plan), t_s
            )
        elif msg.where == "tail":
            plan = Plan(msg.maneuver, "join", msg.vehicle, len(members), "close-up", since_us=us)
            self._publish(Formation(f.platoon, f.version + 1, [*members, msg.vehicle], plan), t_s)
        elif msg.where == "front":
            plan = Plan(msg.maneuver, "join", msg.vehicle, 0, "change-lane", since_us=us)
            self._publish(new(f, version=f.version + 1, plan=plan), t_s)
        else:
            assert msg.before is not None
            gap = msg.length_m + self.standstill_m + self.headway_s * self._v
            plan = Plan(
                msg.maneuver, "join", msg.vehicle, members.index(msg.before), "open-gap",
                opener=msg.before, gap_m=round(gap, 2), since_us=us,
            )  # fmt: skip
            self._publish(new(f, version=f.version + 1, plan=plan), t_s)

    def _advance(self, f: Formation, p: Plan, r: Ready, t_s: float) -> None:
        """A member's report moves the maneuver on (module docstring: phases)."""
        us = round(t_s * 1e6)
        members = list(f.members)
        new = msgspec.structs.replace
        if p.phase == "open-gap" and r.step == "gap-open" and r.vehicle == p.opener:
            self._publish(
                new(f, version=f.version + 1, plan=new(p, phase="change-lane", since_us=us)), t_s
            )
        elif p.phase == "change-lane" and r.step == "in-lane" and r.vehicle == p.vehicle:
            members.insert(p.position, p.vehicle)
            closer = members[p.position + 1]  # the opener, or (at the front) the old leader
            plan = new(p, phase="close-up", opener=closer, since_us=us)
            self._publish(Formation(f.platoon, f.version + 1, members, plan), t_s)
        elif p.phase == "close-up" and r.step == "closed" and r.vehicle == _closer(p):
            self._done(f, p, t_s)
        elif p.phase == "leave":
            behind = members[p.position] if 0 < p.position < len(members) else None
            if (r.step == "closed" and r.vehicle == behind) or (
                behind is None and r.step == "out-of-lane" and r.vehicle == p.vehicle
            ):
                self._done(f, p, t_s)
        elif p.phase == "split" and r.step == "gap-open" and r.vehicle == p.vehicle:
            self._done(f, p, t_s)

    def _done(self, f: Formation, p: Plan, t_s: float) -> None:
        self._event(t_s, f"{p.kind} {p.maneuver} done")
        self._publish(msgspec.structs.replace(f, version=f.version + 1, plan=None), t_s)

    def abort(self, reason: str, t_s: float) -> None:
        """End the maneuver under way undone (the leader): every car back to its state
        before it (a joiner not yet in the lane is no member; a leaver stays out)."""
        f = self.formation
        assert f is not None and f.plan is not None and self.leads
        p = f.plan
        keep = [
            m
            for m in f.members
            if not (p.kind == "join" and p.phase != "close-up" and m == p.vehicle)
        ]
        self._out.append(Abort(p.maneuver, self.vehicle_id, reason[:80]))
        self._event(t_s, f"{p.kind} {p.maneuver} aborted: {reason}")
        self._publish(Formation(f.platoon, f.version + 1, keep, None), t_s)

    def give_up(self, reason: str, t_s: float) -> None:
        """This car cannot go on with the maneuver that concerns it (its driver took over, a
        fault): it tells the leader, which aborts it (the leader itself aborts at once)."""
        p = self.plan
        if p is None:
            return
        if self.leads and self.formation is not None and self.formation.plan is p:
            self.abort(reason, t_s)
        else:
            self._out.append(Abort(p.maneuver, self.vehicle_id, reason[:80]))
            self._event(t_s, f"{p.kind} {p.maneuver}: gives up ({reason})")

    def _abort_heard(self, sender: int, a: Abort, t_s: float) -> None:
        p = self.plan
        if p is None or p.maneuver != a.maneuver:
            return
        if self.leads and sender != self.vehicle_id:
            self.abort(f"{a.reason} (vehicle {sender})", t_s)
        else:
            self._event(t_s, f"{p.kind} {a.maneuver} aborted by {sender}: {a.reason}")

    def _publish(self, f: Formation, t_s: float) -> None:
        self.known[f.platoon] = f
        self._sent_formation_s = -1e9  # at once
        self._adopt(f, t_s)
        if not self.leads and f.plan is not None and not any(a.formation == f for a in self._also):
            # A handover: the new leader publishes from now on, and this car repeats its word.
            self._also.append(_Also(f.platoon, f.plan.maneuver, f))

    # -- the step ------------------------------------------------------------------------
    def step(self, t_s: float, facts: Facts) -> list[Pmm]:
        """What to send at ``t_s``, given what the car knows of itself now."""
        self._x, self._v = facts.x_m, max(0.0, facts.v_mps)
        self._requests(t_s)
        self._own_part(t_s, facts)
        if self.leads:
            f = self.formation
            assert f is not None
            if f.plan is not None and t_s - f.plan.since_us * 1e-6 > self.params.timeout_s(
                f.plan.phase
            ):
                self.abort(f"timeout in {f.plan.phase}", t_s)
        out, self._out = self._out, []
        ready = self._ready
        if ready is not None and t_s - self._ready_last_s >= REPEAT_S - 1e-9:
            self._ready_last_s = t_s
            r = Ready(ready[0], self.vehicle_id, ready[1])
            out.append(r)
            if self.leads and self.formation is not None and self.formation.plan is not None:
                self._lead_heard(r, t_s)  # (its own report: the leader is a party to it)
                out.extend(self._out)
                self._out = []
        if t_s - self._sent_formation_s >= FORMATION_PERIOD_S - 1e-9:
            self._sent_formation_s = t_s
            if self.leads:
                out.append(self.formation)  # type: ignore[arg-type]
            self._also = [a for a in self._also if self._still(a, t_s)]
            out.extend(a.formation for a in self._also)
        return out

    def _still(self, a: _Also, t_s: float) -> bool:
        """Whether a formation signed for others is still to be repeated: while its maneuver
        is under way, and ``LINGER_S`` after (a car that missed every copy so far is left
        with a formation whose leader no longer speaks for it)."""
        k = self.known.get(a.watch)
        if k is not None and k.plan is not None and k.plan.maneuver == a.maneuver:
            a.until_s = None
            return True
        if a.until_s is None:
            a.until_s = t_s + LINGER_S
        return t_s < a.until_s

    def _requests(self, t_s: float) -> None:
        """The driver's wishes become requests; a pending one is repeated, or given up."""
        while self._wishes:
            w = self._wishes.pop(0)
            if self._pending is not None:
                self._event(t_s, f"{w.kind}: a request is pending")
                continue
            req = self._request(w, t_s)
            if req is not None:
                self._pending = _Pending(req, t_s)
                if isinstance(req, JoinRequest | MergeRequest):
                    self._watch = req.platoon  # (its plan may come before the answer does)
        pend = self._pending
        if pend is None:
            return
        p = self.plan
        if p is not None and p.maneuver == pend.msg.maneuver:
            self._pending = None  # accepted: the plan says so (its answer was lost)
        elif t_s - pend.t0_s > self.params.answer_s:
            self._event(t_s, f"{_kind(pend.msg)} {pend.msg.maneuver}: no answer")
            self._pending = None
            if isinstance(pend.msg, JoinRequest | MergeRequest):
                self._watch = None
        elif t_s - pend.last_s >= REPEAT_S - 1e-9:
            pend.last_s = t_s
            if (
                self.leads
                and self.formation is not None
                and pend.msg.platoon == self.formation.platoon
            ):
                self._lead_heard(pend.msg, t_s)  # a leader asks itself (its own leave, a split)
                self._answer(self.vehicle_id, self._answers[pend.msg.maneuver], t_s)
            else:
                self._out.append(pend.msg)

    def _own_part(self, t_s: float, facts: Facts) -> None:
        """This car's part of the phase under way: what it reports (``Ready``) and what it
        asks of its driver (``lane_change``)."""
        me = self.vehicle_id
        p = self.plan
        if p is None:
            if self.lane_change is not None and facts.lane_changed:
                self.lane_change = None
            return
        step: Step | None = None
        e = facts.spacing_error_m
        closed = facts.matched and e is not None and abs(e) <= CLOSED_M
        if p.phase == "open-gap" and p.opener == me:
            if facts.extra_gap_m is not None and facts.extra_gap_m >= p.gap_m - OPEN_TOLERANCE_M:
                step = "gap-open"
        elif p.phase == "change-lane" and p.vehicle == me:
            if self.lane_change is None and facts.aligned:
                self.lane_change = "in"
                self._event(t_s, f"join {p.maneuver}: changing lane")
            if self.lane_change == "in" and facts.lane_changed:
                step = "in-lane"
        elif p.phase == "close-up" and _closer(p) == me:
            step = "closed" if closed else None
        elif p.phase == "leave" and p.vehicle == me:
            if facts.lane_changed:
                step = "out-of-lane"
        elif p.phase == "leave" and self.formation is not None and not self.leads:
            f = self.formation
            if 0 < p.position < len(f.members) and f.members[p.position] == me and closed:
                step = "closed"
        elif p.phase == "split" and p.vehicle == me and self.leads:
            h = self.params.inter_platoon_headway_s
            if facts.time_gap_s is not None and facts.time_gap_s >= h - 0.1:
                step = "gap-open"
        if p.phase != "change-lane" and self.lane_change == "in" and facts.lane_changed:
            self.lane_change = None
        if step is not None and self._ready != (p.maneuver, step):
            self._ready = (p.maneuver, step)
            self._ready_last_s = -1e9
            self._event(t_s, f"{p.kind} {p.maneuver}: {step}")

    def _event(self, t_s: float, what: str) -> None:
        self.events.append((t_s, what))


def formation_ahead(members: list[int], vehicle_id: int) -> list[int]:
    """The members in front of ``vehicle_id``, nearest first."""
    return members[: members.index(vehicle_id)][::-1] if vehicle_id in members else []


def _closer(p: Plan) -> int:
    """Who reports a close-up done: the car behind the insertion (a middle or front join:
    the plan's opener), else the joiner or the rear platoon's leader itself."""
    return p.opener if p.opener is not None else p.vehicle


def _kind(msg: Request) -> str:
    return type(msg).__name__.removesuffix("Request").lower()
