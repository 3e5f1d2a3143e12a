"""The simulator's view of the platoon protocol: it hears every management message on the air
(as a listener of the platoon would, verified under the platoon CA), scores the maneuvers by
them and tells their story as ``maneuver`` events. It takes part in nothing: the agents
negotiate (``platoon.agent.membership``), the world only moves the cars.

A maneuver is the request that began it (its id): asked when its request is first heard (or,
for a leader's own leave or split, which it asks of itself, when its plan first is);
rejected by the leader's answer; its plan's phases from the leader's formations; done when a
formation of that platoon no longer carries its plan (and no abort came); aborted by an
``Abort``. A formation counts when its platoon's leader signed it: its first member, or the
first member of the newest formation of that platoon heard before (a handover, a join at the
front). The formation at the end is the newest of every platoon that has not gone into
another (``Formation.successor``).
"""

from __future__ import annotations

import itertools
from collections.abc import Callable

from platoon.sim.outputs.records import ManeuverRecord
from platoon.v2v.management import (
    Abort,
    Answer,
    Formation,
    JoinRequest,
    LeaveRequest,
    MergeRequest,
    Plan,
    Pmm,
    SplitRequest,
)
from platoon.v2v.security import Verifier

_KIND = {JoinRequest: "join", LeaveRequest: "leave", SplitRequest: "split", MergeRequest: "merge"}
# A car behind the one that opens or closes a gap may brake or accelerate this much harder
# than it and the maneuver still count as string stable: the noisy sensors move a car's peak
# by a few hundredths from seed to seed, a tenth of what a rider feels.
MANEUVER_STABLE_TOL_MPS2 = 0.05


class ManeuverLog:
    """``emit(t_s, vehicle, detail)``: a ``maneuver`` event. ``platoons``: the formations at
    the start, each front to back (its id its first member's)."""

    def __init__(
        self,
        verifier: Verifier,
        platoons: list[list[int]],
        emit: Callable[[float, int, str], None],
        record: Callable[[int, float, list[Pmm]], None] | None = None,
    ) -> None:
        """``record(sender, t_s, messages)``: each verified bundle, for the recording."""
        self.verifier = verifier
        self.emit = emit
        self.record = record
        self.formations = {p[0]: Formation(p[0], 0, list(p)) for p in platoons}
        self.records: dict[int, ManeuverRecord] = {}
        self._phase: dict[int, str] = {}  # maneuver -> its plan's phase last heard
        self._done: dict[int, list[int]] = {}  # maneuver -> the cars that opened or closed

    def heard(self, sender: int, raw: bytes, now_s: float, epoch_s: float = 0.0) -> None:
        """A message under ``sender``'s key, heard at ``now_s`` on its clock (which read
        ``epoch_s`` at simulated time 0): its events at simulated time."""
        got = self.verifier.accept_pmm(raw, round(now_s * 1e6))
        if got is None or got[0] != sender:
            return
        t = round(now_s - epoch_s, 4)
        if self.record is not None:
            self.record(sender, t, got[1])
        for msg in got[1]:
            self._message(sender, msg, t)

    def _message(self, sender: int, msg: Pmm, t: float) -> None:
        if isinstance(msg, JoinRequest | LeaveRequest | SplitRequest | MergeRequest):
            if msg.maneuver not in self.records:
                kind = _KIND[type(msg)]
                self.records[msg.maneuver] = ManeuverRecord(kind, msg.vehicle, None, t)
                where = ""
                if isinstance(msg, JoinRequest):
                    where = (
                        f" before {msg.before}" if msg.where == "before" else f" at the {msg.where}"
                    )
                self.emit(t, msg.vehicle, f"{kind}{where} asked of platoon {msg.platoon}")
        elif isinstance(msg, Answer):
            rec = self.records.get(msg.maneuver)
            if rec is not None and not msg.accepted and rec.result == "pending":
                self._end(rec, t, "rejected", msg.reason)
        elif isinstance(msg, Abort):
            rec = self.records.get(msg.maneuver)
            if rec is not None and rec.result == "pending":
                self._end(rec, t, "aborted", msg.reason)
        elif isinstance(msg, Formation):
            self._formation(sender, msg, t)

    def _formation(self, sender: int, f: Formation, t: float) -> None:
        old = self.formations.get(f.platoon)
        if old is not None and (
            f.version <= old.version or sender not in (f.members[0], old.members[0])
        ):
            return
        if (
            old is None
            and sender != f.members[0]
            and not any(sender == o.members[0] for o in self.formations.values())
        ):
            return  # a new platoon (a split's) is signed by a leader heard before
        self.formations[f.platoon] = f
        before = None if old is None else old.plan
        now = f.plan
        if before is not None and (now is None or now.maneuver != before.maneuver):
            rec = self.records.get(before.maneuver)
            if rec is not None and rec.result == "pending":
                self._end(rec, t, "done", "")
                self._done[before.maneuver] = self._behind(before, f)
        if now is not None:
            rec = self.records.get(now.maneuver)
            if rec is None:  # a leader's own leave or split: asked of itself, never on the air
                rec = self.records[now.maneuver] = ManeuverRecord(now.kind, now.vehicle, None, t)
                self.emit(t, now.vehicle, f"{now.kind} asked of platoon {f.platoon}")
            rec.position = now.position
            if self._phase.get(now.maneuver) != now.phase:
                self._phase[now.maneuver] = now.phase
                who = now.vehicle if now.opener is None else now.opener
                gap = f" ({now.gap_m:.1f} m)" if now.phase == "open-gap" else ""
                self.emit(t, who, f"{now.kind} of {now.vehicle}: {now.phase}{gap}")
        if old is None or old.members != f.members:
            self.emit(t, f.members[0], f"platoon {f.platoon}: {f.members}")

    def _end(self, rec: ManeuverRecord, t: float, result: str, reason: str) -> None:
        rec.done_s, rec.result, rec.reason = t, result, reason
        rec.duration_s = round(t - rec.requested_s, 4)
        self.emit(
            t,
            rec.vehicle,
            f"{rec.kind} {result}"
            + (f": {reason}" if reason else "")
            + f" after {rec.duration_s:.2f} s",
        )

    def _behind(self, plan: Plan, f: Formation) -> list[int]:
        """The car that opened or closed a gap for ``plan``, done with formation ``f``, then
        those behind it: the car behind the joiner, the one now where the leaver was, a
        merge's rear head, a split's head (in its new formation)."""
        if plan.kind == "split":
            new = self.formations.get(plan.vehicle)
            return [] if new is None else list(new.members)
        start = plan.position + 1 if plan.kind == "join" else plan.position
        return list(f.members[start:])

    def stability(self, peaks: Callable[[float, float, int], tuple[float, float]]) -> None:
        """Each maneuver done's ``string_stable`` (``ManeuverRecord``), from ``peaks(t0, t1,
        vehicle)``: the vehicle's (highest, lowest) acceleration between t0 and t1."""
        for m, cars in self._done.items():
            rec = self.records[m]
            if len(cars) < 2 or rec.done_s is None:
                continue
            got = [peaks(rec.requested_s, rec.done_s, c) for c in cars]
            tol = MANEUVER_STABLE_TOL_MPS2
            rec.string_stable = all(
                hi <= hi0 + tol and lo >= lo0 - tol
                for (hi0, lo0), (hi, lo) in itertools.pairwise(got)
            )

    def summary(self) -> tuple[list[ManeuverRecord], list[list[int]]]:
        """The maneuvers in the order they were asked, and the platoons at the end."""
        platoons = [list(f.members) for f in self.formations.values() if f.successor is None]
        return list(self.records.values()), platoons


def formation_on_road(platoons: list[list[int]], ahead: list[int | None]) -> bool:
    """Whether every member's predecessor in its formation is ``ahead[member]``, the car
    nearest ahead of it in its lane (a member in another lane, or a stranger between, is
    not)."""
    return all(ahead[b] == a for p in platoons for a, b in itertools.pairwise(p))
