"""``run.mcap``: a run's recording, as Foxglove and ``platoon-dashboard --replay`` open it.

The contract, in one place (the dashboard imports it from here):

- MCAP, chunked and zstd-compressed, one chunk per ``CHUNK_S`` of simulated time, flushed to
  the file as soon as it is complete: a run killed with SIGKILL leaves a file that reads up to
  its last complete chunk (``read_recording`` tolerates the missing footer).
- Message encoding ``json``, schema encoding ``jsonschema`` (JSON Schema draft 2020-12).
- ``/veh/<id>/state`` (``platoon.VehicleState``): one message per recorded step and vehicle
  (the rows of ``timeseries.csv.gz``), its fields named as the trace's and the agent's
  telemetry name them (``x_m``, ``v_mps``, ``a_mps2``; recordings made before had
  ``speed_mps`` and ``accel_mps2``, which ``platoon-dashboard --replay`` still reads);
  ``/veh/<id>/bsm`` (``platoon.Bsm``): each BSM vehicle ``<id>`` sent, as a listener of the
  platoon received and verified it (the message's own fields, ``platoon.v2v.messages.Bsm``);
  ``/veh/<id>/pmm`` (``platoon.Pmm``): each bundle of platoon management messages vehicle
  ``<id>`` signed, as the world's observer verified it (``platoon.v2v.management``; each
  message with its ``type``); ``/events`` (``platoon.Event``); ``/run`` (``platoon.Run``): the
  run's settings, once, at t = 0.
- log_time = publish_time = simulated time in ns. Within a chunk the messages are in log-time
  order; across chunks too, except a BSM that reached the world after its chunk was written
  (the process backend's listener), which goes into the next one.
"""

from __future__ import annotations

import json
import struct
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import msgspec
from mcap.exceptions import EndOfFile, McapError
from mcap.reader import NonSeekingReader
from mcap.writer import CompressionType, Writer

from platoon.errors import InputError
from platoon.sim.outputs.records import Event

RECORDING = "run.mcap"
CHUNK_S = 10.0  # simulated seconds per MCAP chunk: what a SIGKILL can lose at most
MESSAGE_ENCODING = "json"
SCHEMA_ENCODING = "jsonschema"
PROFILE = ""  # no ROS profile: plain JSON channels
EVENTS_TOPIC = "/events"
RUN_TOPIC = "/run"
STATE_SCHEMA_NAME = "platoon.VehicleState"
BSM_SCHEMA_NAME = "platoon.Bsm"
EVENT_SCHEMA_NAME = "platoon.Event"
RUN_SCHEMA_NAME = "platoon.Run"
PMM_SCHEMA_NAME = "platoon.Pmm"
_DRAFT = "https://json-schema.org/draft/2020-12/schema"
# The writer's own size trigger is set far above a chunk's worth of messages, so that chunks
# end where the simulated time says (``flush``), not at an arbitrary byte count.
_MCAP_CHUNK_BYTES = 1 << 30


def state_topic(vehicle: int) -> str:
    return f"/veh/{vehicle}/state"


def pmm_topic(vehicle: int) -> str:
    return f"/veh/{vehicle}/pmm"


def bsm_topic(vehicle: int) -> str:
    return f"/veh/{vehicle}/bsm"


def vehicle_of(topic: str) -> int | None:
    """The vehicle id of a ``/veh/<id>/...`` topic, None for any other."""
    parts = topic.split("/")
    if len(parts) == 4 and parts[1] == "veh" and parts[2].isdigit():
        return int(parts[2])
    return None


def _num(description: str, nullable: bool = False) -> dict[str, Any]:
    return {"type": ["number", "null"] if nullable else "number", "description": description}


def _int(description: str, minimum: int | None = 0) -> dict[str, Any]:
    out: dict[str, Any] = {"type": "integer", "description": description}
    if minimum is not None:
        out["minimum"] = minimum
    return out


def _schema(
    name: str,
    title: str,
    props: dict[str, Any],
    extra: bool = False,
    optional: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """``props`` required, ``optional`` not; ``extra``: other properties allowed."""
    return {
        "$schema": _DRAFT,
        "$id": f"urn:platoon:{name}",
        "title": title,
        "type": "object",
        "properties": {**props, **(optional or {})},
        "required": list(props),
        "additionalProperties": extra,
    }


STATE_SCHEMA = _schema(
    STATE_SCHEMA_NAME,
    "One vehicle's state at one simulated step (SI units; vehicle 0 leads)",
    {
        "t_s": _num("simulated time (s)"),
        "vehicle": _int("vehicle id"),
        "index": _int("position in the platoon (0 = leader)"),
        "mode": {
            "type": "string",
            "description": "what the agent reported: leader, cacc, acc, hold, safe-stop, ...",
        },
        "x_m": _num("front-bumper position along the road (m)"),
        "v_mps": _num("speed (m/s)"),
        "a_mps2": _num("measured acceleration (m/s^2)"),
        "a_des_mps2": _num("the upper controller's desired acceleration (m/s^2)"),
        "gap_m": _num("bumper-to-bumper gap to the predecessor (m); null for the leader", True),
        "desired_gap_m": _num("the policy's gap, standstill + h v (m); null for the leader", True),
        "spacing_error_m": _num("gap - desired gap (m); null for the leader", True),
        "time_headway_s": _num(
            "(gap - standstill) / v (s); null for the leader and below 2 m/s", True
        ),
        "ttc_s": _num("time to collision gap / closing speed (s); null if not closing", True),
        "throttle": _num("throttle pedal command held over the step (0..1)"),
        "brake_mps2": _num("brake command held over the step (m/s^2)"),
    },
)

BSM_SCHEMA = _schema(
    BSM_SCHEMA_NAME,
    "A BSM as a listener of the platoon received and verified it (SAE J2735 Part I, SI)",
    {
        "t_s": _num("generation time (s, simulated)"),
        "vehicle": _int("sender's vehicle id (its certificate's)"),
        "msg_count": _int("msgCnt 0..127"),
        "temp_id": _int("J2735 temporary id"),
        "x_m": _num("position along the road (m)"),
        "y_m": _num("lateral position (m)"),
        "speed_mps": _num("speed (m/s)"),
        "heading_rad": _num("heading (rad)"),
        "accel_mps2": _num("measured longitudinal acceleration (m/s^2)"),
        "yaw_rate_radps": _num("yaw rate (rad/s)"),
        "brake_applied": {"type": "boolean"},
        "length_m": _num("vehicle length (m)"),
        "width_m": _num("vehicle width (m)"),
        "platoon_id": {"type": "string"},
        "platoon_index": _int("position in the platoon (0 = leader)"),
        "commanded_accel_mps2": _num("the sender's desired acceleration (m/s^2)"),
        "control_mode": {"type": "string"},
        "vehicle_class": {"type": "string", "description": "J2735's broad vehicle class"},
        "brake_capability_mps2": {
            "type": ["number", "null"],
            "description": "the most the sender brakes at (m/s^2; null: not said)",
        },
        "bytes": _int("size of the signed message on the air (B)"),
        "certificate": {"type": "boolean", "description": "the full certificate rode along"},
    },
)

EVENT_SCHEMA = _schema(
    EVENT_SCHEMA_NAME,
    "Something that happened in the run (the summary's events)",
    {
        "t_s": _num("simulated time (s)"),
        "vehicle": _int("vehicle id, -1 for the run as a whole", minimum=-1),
        "kind": {"type": "string", "description": "mode, target, fault, collision, ..."},
        "detail": {"type": "string"},
    },
    extra=True,  # kinds to come may add their own fields
    optional={  # (platoon.sim.outputs.records.Event)
        "latency_s": _num("target: time since the truth changed to the chosen object (s)", True),
        "ttc_s": _num("aeb: the time to collision its radar read (s)", True),
        "reason": {"type": "string", "description": "mode: why the agent changed mode"},
    },
)

RUN_SCHEMA = _schema(
    RUN_SCHEMA_NAME,
    "The run's settings",
    {
        "scenario": {"type": "string"},
        "controller": {"type": "string", "enum": ["acc", "cacc"]},
        "headway_s": _num("time headway h (s)"),
        "standstill_m": _num("standstill distance of the spacing policy (m)"),
        "vehicles": _int("platoon size including the leader"),
        "latency_ms": _num("V2V one-way latency (ms)"),
        "jitter_ms": _num("V2V jitter (ms)"),
        "loss": _num("V2V loss probability"),
        "bsm_hz": _num("BSM rate (Hz)"),
        "seed": {"type": "integer"},
        "platoon": {"type": "string"},
        "backend": {"type": "string", "enum": ["process", "inproc"]},
        "dt_s": _num("control step (s)"),
        "duration_s": _num("planned simulated duration (s)"),
        "realtime": {"type": "boolean", "description": "on the wall clock (else lockstep)"},
        "pace": {
            "type": ["number", "null"],
            "description": "a lockstep run's simulated time at most pace x wall time (null: as "
            "fast as it goes)",
        },
        "run_id": {
            "type": ["string", "null"],
            "description": "the process backend's run id (a watcher tells runs apart by it)",
        },
    },
)

PMM_SCHEMA: dict[str, Any] = {
    "$schema": _DRAFT,
    "title": PMM_SCHEMA_NAME,
    "description": "one signed bundle of platoon management messages (platoon.v2v.management)",
    "type": "object",
    "properties": {
        "t_s": {"type": "number", "description": "its generation time, simulated (s)"},
        "vehicle": {"type": "integer", "description": "its signer"},
        "messages": {
            "type": "array",
            "items": {
                "type": "object",
                "properties": {"type": {"type": "string"}},
                "required": ["type"],
            },
        },
    },
    "required": ["t_s", "vehicle", "messages"],
}

SCHEMAS: dict[str, dict[str, Any]] = {
    STATE_SCHEMA_NAME: STATE_SCHEMA,
    PMM_SCHEMA_NAME: PMM_SCHEMA,
    BSM_SCHEMA_NAME: BSM_SCHEMA,
    EVENT_SCHEMA_NAME: EVENT_SCHEMA,
    RUN_SCHEMA_NAME: RUN_SCHEMA,
}


class VehicleStateBase(msgspec.Struct, frozen=True):
    """What a recording's state and the dashboard's row (``platoon.dashboard.frame.VehicleRow``)
    both say of one vehicle at one time: SI units, None (null) where a value does not apply
    (the leader's gap; a time headway below 2 m/s; no closing speed)."""

    t_s: float
    vehicle: int
    index: int
    mode: str
    x_m: float
    v_mps: float
    a_mps2: float
    a_des_mps2: float
    gap_m: float | None
    desired_gap_m: float | None
    spacing_error_m: float | None
    time_headway_s: float | None
    ttc_s: float | None


class VehicleState(VehicleStateBase, frozen=True):
    """``platoon.VehicleState`` (NaN is encoded as null, which is what the schema says): the
    shared fields, then the pedal commands."""

    throttle: float
    brake_mps2: float


class RunSettings(msgspec.Struct, frozen=True):
    """``platoon.Run``: the run's settings, the one record of them that the recording, the
    live watchers (``platoon.sim.outputs.watch``) and both backends share (made by
    ``watch.run_settings``). A recording made before ``realtime``, ``pace`` and ``run_id``
    reads with their defaults."""

    scenario: str
    controller: str
    headway_s: float
    standstill_m: float
    vehicles: int
    latency_ms: float
    jitter_ms: float
    loss: float
    bsm_hz: float
    seed: int
    platoon: str
    backend: str
    dt_s: float
    duration_s: float
    realtime: bool = False
    pace: float | None = None
    run_id: str | None = None


_ENCODER = msgspec.json.Encoder()


class RecordingWriter:
    """Writes ``run.mcap`` as the run goes: ``state``, ``bsm`` and ``event`` add messages to
    the chunk in progress, ``flush`` writes it (sorted by log time) and the OS has it; ``close``
    writes the summary section and footer (indexes for seeking)."""

    def __init__(self, path: Path, settings: RunSettings) -> None:
        self.path = path
        self._file: IO[bytes] = open(path, "wb")  # noqa: SIM115 - closed in close()
        self._writer = Writer(
            self._file, chunk_size=_MCAP_CHUNK_BYTES, compression=CompressionType.ZSTD
        )
        self._writer.start(profile=PROFILE, library="platoon")
        self._schema_ids = {
            name: self._writer.register_schema(name, SCHEMA_ENCODING, json.dumps(schema).encode())
            for name, schema in SCHEMAS.items()
        }
        self._channels: dict[str, int] = {}
        n = settings.vehicles
        for i in range(n):
            self._channel(state_topic(i), STATE_SCHEMA_NAME)
            self._channel(bsm_topic(i), BSM_SCHEMA_NAME)
            self._channel(pmm_topic(i), PMM_SCHEMA_NAME)
        self._channel(EVENTS_TOPIC, EVENT_SCHEMA_NAME)
        self._channel(RUN_TOPIC, RUN_SCHEMA_NAME)
        self._state_ids = [self._channels[state_topic(i)] for i in range(n)]
        self._pending: list[tuple[int, int, int, bytes]] = []  # (log ns, seq, channel, data)
        self._seq = 0
        self._add(self._channels[RUN_TOPIC], 0, _ENCODER.encode(settings))
        self.closed = False

    def _channel(self, topic: str, schema: str) -> None:
        self._channels[topic] = self._writer.register_channel(
            topic, MESSAGE_ENCODING, self._schema_ids[schema]
        )

    def _add(self, channel: int, t_ns: int, data: bytes) -> None:
        self._pending.append((t_ns, self._seq, channel, data))
        self._seq += 1

    def states(self, t_ns: Iterable[int], rows: Iterable[list[VehicleState]]) -> None:
        """Steps' states, one list of every vehicle's per step."""
        ids, enc, add = self._state_ids, _ENCODER.encode, self._add
        for t, states in zip(t_ns, rows, strict=True):
            for cid, s in zip(ids, states, strict=True):
                add(cid, t, enc(s))

    def bsm(self, vehicle: int, t_ns: int, fields: dict[str, Any]) -> None:
        self._add(self._channels[bsm_topic(vehicle)], t_ns, _ENCODER.encode(fields))

    def event(self, t_ns: int, event: Event) -> None:
        self._add(self._channels[EVENTS_TOPIC], t_ns, _ENCODER.encode(event))

    def pmm(self, vehicle: int, t_ns: int, fields: dict[str, Any]) -> None:
        self._add(self._channels[pmm_topic(vehicle)], t_ns, _ENCODER.encode(fields))

    def flush(self) -> None:
        """End the chunk: its messages in log-time order, written and handed to the OS."""
        self._pending.sort()
        add = self._writer.add_message
        for t, seq, cid, data in self._pending:
            add(cid, log_time=t, data=data, publish_time=t, sequence=seq)
        self._pending.clear()
        self._writer.flush()  # type: ignore[no-untyped-call]

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        try:
            self.flush()
            self._writer.finish()  # type: ignore[no-untyped-call]
        finally:
            self._file.close()


# -- reading -------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class RecordedMessage:
    topic: str
    schema: str  # the schema's name, e.g. platoon.VehicleState
    log_time_ns: int
    data: dict[str, Any]

    @property
    def t_s(self) -> float:
        return self.log_time_ns * 1e-9


# What a file cut short can end in: the end of the file inside a record, a partial chunk
# that does not decompress or whose lengths run past the end.
_TRUNCATED = (EndOfFile, McapError, struct.error, ValueError, EOFError)


def read_recording(path: Path, topics: Iterable[str] | None = None) -> Iterator[RecordedMessage]:
    """The messages of a ``run.mcap`` in file order (see the module docstring), decoded from
    JSON; ``topics``: only those. A file cut short (a run killed with SIGKILL) reads up to its
    last complete chunk. One pass, streaming: memory does not grow with the file.
    An InputError if ``path`` cannot be opened or is not an MCAP file."""
    wanted = None if topics is None else set(topics)
    try:
        fh = open(path, "rb")  # noqa: SIM115 - closed in the finally below
    except OSError as exc:
        raise InputError(f"{path}: cannot read the recording ({exc.strerror or exc})") from None
    decode = msgspec.json.decode
    try:
        reader = NonSeekingReader(fh)
        it = reader.iter_messages(topics=wanted, log_time_order=False)
        while True:
            try:
                schema, channel, message = next(it)
            except StopIteration:
                return
            except _TRUNCATED as exc:
                if fh.tell() <= 8:
                    raise InputError(f"{path}: not an MCAP recording ({exc})") from None
                return
            yield RecordedMessage(
                channel.topic,
                schema.name if schema is not None else "",
                message.log_time,
                decode(message.data),
            )
    finally:
        fh.close()


def read_settings(path: Path) -> RunSettings:
    """The ``/run`` message of a recording; an InputError if it has none."""
    for msg in read_recording(path, [RUN_TOPIC]):
        return msgspec.convert(msg.data, RunSettings)
    raise InputError(f"{path}: no {RUN_TOPIC} message (not a platoon recording?)")
