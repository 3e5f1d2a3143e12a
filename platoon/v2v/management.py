"""The platoon management messages (PMM): how the agents negotiate who is in a platoon, in which
order, and how one joins, leaves, splits off or merges (``platoon.agent.membership`` runs the
protocol; this module is its vocabulary).

They travel as BSMs do: msgpack, in the same signed envelope (``platoon.v2v.security``) under
their own version, ``PMM_VERSION``, which the signature covers, so that no management message
is ever taken for a BSM nor a BSM for one; each vehicle publishes on its own key
(``pmm_key``). Unlike BSMs they are not periodic: a message is sent when its sender's state
asks for it and repeated until that state moves on (a request until it is answered, a
report until the formation shows it was heard, the formation itself every
``FORMATION_PERIOD_S`` and at once on a change), so one message lost is one repetition late,
never a maneuver lost (ETSI TR 103 298's platooning messages and CARMA's MobilityOperation
repeat their state the same way).

Every message but the formation names the maneuver it belongs to: an id its initiator draws
(``Maneuver``). The formation is the leader's word: the ordered members, front to back, with a
version that grows with every change, and the maneuver under way, if any, with its phase
(``Plan``). Who may sign a formation is the protocol's rule (``platoon.agent.membership``).
"""

from __future__ import annotations

from typing import Annotated, Literal

import msgspec

from platoon.v2v.messages import Length, Position, Speed, TimeUs

PMM_VERSION = 2

# A management message is sent at most this often while its state stands (a report, a request),
# and the formation at least this often: 5 repetitions a second lose a maneuver step only to
# a blackout, at 2 % of a 10 Hz BSM stream's bandwidth per vehicle and state.
REPEAT_S = 0.2
FORMATION_PERIOD_S = 0.5

VehicleId = Annotated[int, msgspec.Meta(ge=0, le=0xFFFF)]
ManeuverId = Annotated[int, msgspec.Meta(ge=0, le=0xFFFF_FFFF)]
Version = Annotated[int, msgspec.Meta(ge=0, le=0xFFFF_FFFF)]
# At most this many members: CARMA Platform's limit, and the formation's 16 bytes of ids; the
# reasons for the limit are the protocol's (``platoon.agent.membership.MAX_MEMBERS``).
Members = Annotated[list[VehicleId], msgspec.Meta(min_length=1, max_length=16)]
Reason = Annotated[str, msgspec.Meta(max_length=80)]
Gap = Annotated[float, msgspec.Meta(ge=0.0, le=500.0)]

ManeuverKind = Literal["join", "leave", "split", "merge"]
Where = Literal["tail", "front", "before"]
Phase = Literal["open-gap", "change-lane", "close-up", "leave", "split"]
Step = Literal["gap-open", "in-lane", "closed", "out-of-lane"]


class JoinRequest(
    msgspec.Struct, frozen=True, array_like=True, tag="join", forbid_unknown_fields=True
):
    """A car asks the leader to be let in: at the ``tail``, at the ``front`` (it becomes the
    leader), or ``before`` vehicle ``before``; with where it is, how fast it goes and its
    length (the gap it needs)."""

    maneuver: ManeuverId
    vehicle: VehicleId
    platoon: VehicleId  # the formation it asks to join (its id: ``Formation.platoon``)
    where: Where
    before: VehicleId | None
    x_m: Position
    v_mps: Speed
    length_m: Length


class LeaveRequest(
    msgspec.Struct, frozen=True, array_like=True, tag="leave", forbid_unknown_fields=True
):
    """A member tells the leader it leaves (its driver's wish: the leader cannot refuse it,
    only order it; a leader's own leave hands the platoon to the member behind it)."""

    maneuver: ManeuverId
    vehicle: VehicleId
    platoon: VehicleId


class SplitRequest(
    msgspec.Struct, frozen=True, array_like=True, tag="split", forbid_unknown_fields=True
):
    """A member asks that the platoon split in front of it: it leads the rear part."""

    maneuver: ManeuverId
    vehicle: VehicleId
    platoon: VehicleId


class MergeRequest(
    msgspec.Struct, frozen=True, array_like=True, tag="merge", forbid_unknown_fields=True
):
    """The leader of a platoon behind asks the leader of the one ahead to take its members
    in at the tail, in their order."""

    maneuver: ManeuverId
    vehicle: VehicleId  # the rear platoon's leader
    platoon: VehicleId  # the formation it asks to join
    members: Members  # the rear platoon, front to back (its leader first)
    x_m: Position
    v_mps: Speed


class Answer(
    msgspec.Struct, frozen=True, array_like=True, tag="answer", forbid_unknown_fields=True
):
    """The leader's answer to a request: accepted (the plan follows in the formation) or
    rejected with a reason (``membership.REJECT_REASONS``)."""

    maneuver: ManeuverId
    vehicle: VehicleId  # the requester
    accepted: bool
    reason: Reason = ""


class Ready(msgspec.Struct, frozen=True, array_like=True, tag="ready", forbid_unknown_fields=True):
    """A member reports that its part of the phase is done: its gap is open, it is in the
    platoon's lane behind its new predecessor, its gap is closed, it is out of the lane."""

    maneuver: ManeuverId
    vehicle: VehicleId
    step: Step


class Abort(msgspec.Struct, frozen=True, array_like=True, tag="abort", forbid_unknown_fields=True):
    """A maneuver ends undone: from the leader (a timeout, a member gone) or from a member
    that cannot go on (its driver took over, a fault); every car returns to its state before."""

    maneuver: ManeuverId
    vehicle: VehicleId  # who aborts
    reason: Reason


class Plan(msgspec.Struct, frozen=True, array_like=True, forbid_unknown_fields=True):
    """The maneuver under way, as the formation carries it: its phase, the vehicle it is
    about, the place that vehicle takes (its index in the formation once done), the car that
    opens a gap (``opener``, None if none) and the room it opens (``gap_m``: over its policy
    gap), and when the phase began (the leader's clock, us)."""

    maneuver: ManeuverId
    kind: ManeuverKind
    vehicle: VehicleId
    position: Annotated[int, msgspec.Meta(ge=0, le=16)]
    phase: Phase
    opener: VehicleId | None = None
    gap_m: Gap = 0.0
    since_us: TimeUs = 0


class Formation(
    msgspec.Struct, frozen=True, array_like=True, tag="formation", forbid_unknown_fields=True
):
    """A platoon as its leader (``members[0]``) declares it: the members front to back, with a
    version that grows with every change. ``plan``: the maneuver under way. ``successor``: set
    once this platoon has gone into another (a merge: the formation id its members follow
    from now on), whose leader then speaks for them."""

    platoon: VehicleId  # the formation's id (several platoons share one CA and network)
    version: Version
    members: Members
    plan: Plan | None = None
    successor: VehicleId | None = None


Pmm = JoinRequest | LeaveRequest | SplitRequest | MergeRequest | Answer | Ready | Abort | Formation
REQUESTS = (JoinRequest, LeaveRequest, SplitRequest, MergeRequest)
Request = JoinRequest | LeaveRequest | SplitRequest | MergeRequest

# What one vehicle says at one instant goes in one signed message: a bundle of up to this many
# (its answers, reports and formations of that step; each signer's generation times grow).
Bundle = Annotated[list[Pmm], msgspec.Meta(min_length=1, max_length=16)]
PMM_ENCODER = msgspec.msgpack.Encoder()
PMM_DECODER = msgspec.msgpack.Decoder(Bundle)


def pmm_key(platoon: str, vehicle_id: int | str) -> str:
    """The Zenoh key a vehicle's management messages go out on (every agent of the platoon
    listens to ``pmm_key(platoon, "*")``)."""
    return f"platoon/{platoon}/veh/{vehicle_id}/pmm"


def encode_pmm(msgs: list[Pmm]) -> bytes:
    return PMM_ENCODER.encode(msgs)
