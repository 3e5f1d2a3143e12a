"""What an agent and a simulated world agree on: the run configuration, the lockstep clock, and
the Zenoh keys of the agent's telemetry and its end-of-run report.

Lockstep (``lockstep = true`` in the run configuration the simulator signs): the world sends each
car's CAN frames for a tick closed by its ``SimClock`` frame (``can_io.SIM_CLOCK``, signal
``TICK``); the agent runs one control cycle per clock frame and closes it with its heartbeat
(``can_io.HEARTBEAT``) carrying the same tick. Before the start the agent sends heartbeats with
``READY_TICK`` until the first clock frame arrives; a clock frame with ``READY_TICK`` ends the
run. The safe exit's heartbeats carry ``SAFE_STOP_TICK``.

A world publishes each vehicle's run configuration under ``config_key`` (a Zenoh queryable,
signed with the simulator's certificate: ``platoon.agent.runconfig``).
"""

from __future__ import annotations

import msgspec

from platoon.agent.core import AgentConfig
from platoon.config import V2VParams
from platoon.histogram import MsHistogram
from platoon.v2v.neighbours import LinkStats

READY_TICK = 0xFFFF_FFFF
SAFE_STOP_TICK = READY_TICK - 1


class AgentRunConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    agent: AgentConfig
    v2v: V2VParams = V2VParams()
    seed: int = 0
    # The simulator run this configuration belongs to: the agent's report carries it, so a
    # world counts only its own agents' reports (another run may share the router and name).
    run_id: str = ""
    # Follow the world's clock frames (a simulated run in lockstep) instead of the wall clock.
    lockstep: bool = False


# A fixed-rate loop's jitter (ms: how late each cycle woke after its deadline), as the
# agent's report names it: a bounded histogram (platoon.histogram).
LoopJitter = MsHistogram


class AgentReport(msgspec.Struct, frozen=True):
    """An agent's end-of-run report (JSON under ``report_key``, and ``--report FILE``). Its
    size does not grow with the time the agent ran: what it measured per cycle or per message
    (the loop's jitter, the V2V latencies) it carries as histograms."""

    vehicle: int
    run_id: str
    cycles: int
    bsm_published: int
    bsm_received_raw: int
    lockstep_bsm_waits_timed_out: int
    v2v: LinkStats
    deadline_misses: int
    loop_jitter_ms_p99: float | None
    loop_jitter_ms: LoopJitter  # every cycle's, as a bounded histogram (real time; lockstep: none)
    # Sensor input the agent did not believe, by reason (can_guard.REASONS: frames;
    # plausibility: readings against time and each other).
    inputs_rejected: dict[str, int] = {}


class Telemetry(msgspec.Struct, frozen=True, omit_defaults=False):
    """An agent's telemetry (JSON under ``state_key``, 20 Hz while somebody subscribes): what
    a dashboard shows of a car that only its agent knows. SI units; ``t_s`` is the agent's
    clock (simulated time in lockstep), ``stamp_ns`` the wall clock (Unix ns) when it was
    sent, for latency measurements. The first eleven fields are the original message's."""

    t_s: float
    vehicle: int
    v_mps: float
    a_mps2: float
    x_m: float
    a_des_mps2: float
    gap_m: float | None
    mode: str
    throttle: float
    brake_mps2: float
    members: list[int]
    stamp_ns: int = 0
    index: int | None = None  # place in the platoon (0 leads)
    headway_s: float | None = None  # the time headway the controller uses (None: the leader)
    desired_gap_m: float | None = None  # spacing.desired_gap_m at the own speed
    spacing_error_m: float | None = None  # spacing.spacing_error_m of the perceived gap
    time_headway_s: float | None = None  # (gap - standstill) / v, None below 2 m/s
    bsm_age_ms: float | None = None  # age of the predecessor's newest verified BSM
    v2v_loss_ratio: float | None = None  # the radio's lost / sent so far
    v2v_rejected: dict[str, int] = {}  # V2V thrown away, by reason (screen and verifier)
    # The platoon protocol (``platoon.agent.membership``; None in a fixed platoon): the
    # formation the car is in (its id; None: in none), the car it follows now, its part in
    # the maneuver under way ("join: change-lane", "join of 3: open-gap", ...) and the room it
    # holds over the policy's gap (a gap being opened or closed, m).
    platoon: int | None = None
    predecessor: int | None = None
    maneuver: str | None = None
    gap_extra_m: float = 0.0


TELEMETRY_ENCODER = msgspec.json.Encoder()
TELEMETRY_DECODER = msgspec.json.Decoder(Telemetry)

REPORT_ENCODER = msgspec.json.Encoder()
REPORT_DECODER = msgspec.json.Decoder(AgentReport)


def state_key(platoon: str, vid: int | str) -> str:
    """The agent's telemetry (JSON, 20 Hz while somebody subscribes): the dashboard reads it."""
    return f"platoon/{platoon}/veh/{vid}/state"


def report_key(platoon: str, vid: int | str) -> str:
    """The agent's end-of-run report (JSON), published once as it exits: a simulator on
    another host gets it here."""
    return f"platoon/{platoon}/veh/{vid}/report"


def config_key(platoon: str, vid: int | str) -> str:
    """The world's queryable for vehicle ``vid``'s run configuration."""
    return f"platoon/{platoon}/sim/config/{vid}"
