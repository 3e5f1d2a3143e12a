"""The simulator's CAN transport: a python-can interface that carries a vehicle's frames over Zenoh.

Registered through the ``can.interface`` entry point as ``platoon-sim``, so an agent opens it
like any other bus::

    can.Bus(interface="platoon-sim", channel="p1/3", connect="tcp/127.0.0.1:7447")

and cannot tell it from a car's. Frames from the simulated car to the agent travel under
``platoon/<p>/sim/veh/<id>/can/rx`` (or, for every car at once, ``platoon/<p>/sim/can/rx``: a
list indexed by vehicle id, one Zenoh message per tick for the whole platoon), the agent's
frames under ``.../can/tx``. Each direction batches one control cycle's frames into one
message: the simulator sends a tick's frames at once, and the bus flushes what the agent sent
when the agent's per-cycle heartbeat frame (0x0F0) goes out, or when 64 frames are waiting.
The subscriber callback only hands frames to a queue.

A batch is a msgpack list of runs ``[time_s, [[arbitration_id, data], ...]]``: frames with the
time they were sent on the car's bus, which python-can's ``Message.timestamp`` carries on the
receiving side (what ``can.logger`` records). In lockstep that is the simulated time (tick *
dt): the world stamps each tick's frames with it, an agent's bus stamps what the agent sends
with the time of the frames it last read (the tick it answers); in real time it is the wall
clock (``time.time()``) of the sender. Received frames carry the bus's channel
(``<platoon>/<id>``) as ``Message.channel``, as python-can's interfaces do.

Every bus on a car's channel also receives what that car's agent sends (``agent_frames``), as
every node on a real CAN bus sees every frame: a logger opened on the channel records both
directions (a bus never receives its own frames).

What only a simulated car's bus can do is the plugin's, not the agent's: a bus whose simulator
vanished without its stop frame (its liveliness token gone: killed) fails as a car's bus whose
interface went down, ``recv`` raising ``can.CanOperationError``, so that the agent leaves
through its safe exit instead of waiting for frames forever. The world's process (``platoon-sim``)
spawns its agents with this interface and its options (``lockstep``) on their command line.
"""

from __future__ import annotations

import queue
import time
from collections import deque
from typing import Any

import can
import msgspec
import zenoh

from platoon.agent.can_io import HEARTBEAT, SIM_CLOCK
from platoon.v2v.zenoh_io import ZenohOptions, open_session, process_session

Frame = tuple[int, bytes]  # (arbitration id, data)
Run = tuple[float, list[Frame]]  # frames sent at one time (s)
BATCH_ENCODER = msgspec.msgpack.Encoder()
BATCH_DECODER = msgspec.msgpack.Decoder(list[Run])
# The broadcast's outer list only: each car decodes its own element, not the platoon's.
BROADCAST_DECODER = msgspec.msgpack.Decoder(list[msgspec.Raw])
MAX_BATCH = 64


def can_key(platoon: str, vehicle_id: int | str, direction: str) -> str:
    return f"platoon/{platoon}/sim/veh/{vehicle_id}/can/{direction}"


def broadcast_key(platoon: str) -> str:
    return f"platoon/{platoon}/sim/can/rx"


def encode_batch(t_s: float, frames: list[Frame]) -> bytes:
    """One batch of frames sent at time t_s."""
    return BATCH_ENCODER.encode([(t_s, frames)])


def world_key(platoon: str) -> str:
    """The simulator's liveliness token: while it exists, the world is running."""
    return f"platoon/{platoon}/sim/world"


def parse_channel(channel: object) -> tuple[str, int]:
    text = str(channel)
    platoon, sep, vid = text.rpartition("/")
    if not sep or not platoon or not vid.isdigit():
        raise ValueError(f"platoon-sim channel must be <platoon>/<vehicle id>, got {text!r}")
    return platoon, int(vid)


class SimCanBus(can.BusABC):
    """python-can bus over the simulator's Zenoh network (interface name ``platoon-sim``)."""

    def __init__(
        self,
        channel: Any,
        can_filters: Any = None,
        connect: str | list[str] | None = None,
        listen: str | list[str] | None = None,
        session: zenoh.Session | None = None,
        lockstep: bool = False,
        agent_frames: bool = True,
        **kwargs: Any,
    ) -> None:
        """``connect``/``listen``: Zenoh endpoints for a session of the bus's own; or ``session``,
        an open session to share; with neither, the process's own session if it has one (an
        agent's V2V session: ``zenoh_io.process_session``), else a default peer.
        ``lockstep``: the simulator may send several ticks at once; the batch is then flushed
        on the heartbeat of the last tick received (no clock frame left to read); what this
        bus sends is stamped with the simulated time of the frames last read.
        ``agent_frames``: also receive what the car's agent sends (False for the agent's own
        bus)."""
        self._lockstep = lockstep
        self.platoon, self.vehicle_id = parse_channel(channel)
        self._channel = str(channel)
        self._now_s = 0.0  # lockstep: the time of the frames last read (none yet: the start)
        connects = [connect] if isinstance(connect, str) else list(connect or [])
        listens = [listen] if isinstance(listen, str) else list(listen or [])
        if session is None and not connects and not listens:
            session = process_session()
        self._own_session = session is None
        self._session = session or open_session(ZenohOptions(connect=connects, listen=listens))
        # One queue item per received batch (one wake-up of the reader per cycle, not per
        # frame); the reader takes frames from ``_pending``.
        self._rx: queue.SimpleQueue[list[can.Message]] = queue.SimpleQueue()
        self._pending: deque[can.Message] = deque()
        self._tx: list[Run] = []
        self._tx_frames = 0
        self._pub = self._session.declare_publisher(
            can_key(self.platoon, self.vehicle_id, "tx"),
            congestion_control=zenoh.CongestionControl.BLOCK,  # a CAN frame is never dropped
            express=True,  # one batch per cycle: send it now
        )
        self._sub = self._session.declare_subscriber(
            can_key(self.platoon, self.vehicle_id, "rx"), self._on_batch
        )
        # The simulator may also send one tick's frames for every car in one message.
        self._sub_all = self._session.declare_subscriber(
            broadcast_key(self.platoon), self._on_broadcast
        )
        # The car's agent's frames (never this bus's own: those are local to its session).
        self._sub_agent = (
            self._session.declare_subscriber(
                can_key(self.platoon, self.vehicle_id, "tx"),
                self._on_batch,
                allowed_origin=zenoh.Locality.REMOTE,
            )
            if agent_frames
            else None
        )
        # The world's liveliness: ``world_gone`` once it has been seen and then vanished (a
        # simulator killed without its stop frame), so that agents do not wait for it forever.
        self.world_seen = False
        self.world_gone = False
        self._world_sub = self._session.liveliness().declare_subscriber(
            world_key(self.platoon), self._on_world, history=True
        )
        self.channel_info = f"platoon-sim {self.platoon}/{self.vehicle_id}"
        super().__init__(channel=channel, can_filters=can_filters, **kwargs)

    def _on_world(self, sample: Any) -> None:
        if sample.kind == zenoh.SampleKind.PUT:
            self.world_seen, self.world_gone = True, False
        elif self.world_seen:
            self.world_gone = True

    def _on_broadcast(self, sample: Any) -> None:
        try:
            per_car = BROADCAST_DECODER.decode(sample.payload.to_bytes())
            if self.vehicle_id >= len(per_car):
                return
            frames = BATCH_DECODER.decode(per_car[self.vehicle_id])
        except (msgspec.DecodeError, msgspec.ValidationError):
            return
        self._hand_over(frames)

    def _on_batch(self, sample: Any) -> None:
        try:
            frames = BATCH_DECODER.decode(sample.payload.to_bytes())
        except (msgspec.DecodeError, msgspec.ValidationError):
            return
        self._hand_over(frames)

    def _hand_over(self, runs: list[Run]) -> None:
        channel = self._channel
        batch = [
            can.Message(
                timestamp=t_s, arbitration_id=arb_id, data=data, is_extended_id=False,
                channel=channel,
            )
            for t_s, frames in runs
            for arb_id, data in frames
        ]  # fmt: skip
        if batch:
            self._rx.put(batch)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Queue a frame for the next flush, stamped with the time it goes out (module
        docstring): lockstep, the frames last read; real time, the wall clock when the batch
        began (a control cycle's frames leave together)."""
        tx = self._tx
        if self._lockstep:
            if not tx or tx[-1][0] != self._now_s:
                tx.append((self._now_s, []))
        elif not tx:
            tx.append((time.time(), []))
        tx[-1][1].append((msg.arbitration_id, bytes(msg.data)))
        self._tx_frames += 1
        if msg.arbitration_id == HEARTBEAT:
            if not (self._lockstep and self._tick_waiting()):
                self.flush_tx_buffer()
        elif self._tx_frames >= MAX_BATCH:
            self.flush_tx_buffer()

    def _tick_waiting(self) -> bool:
        """Lockstep: whether a clock frame is still to be read (the agent has another tick to
        answer before the simulator waits for it). Not merely any frame: frames that are no
        tick's (a node that floods the bus) must not hold the answer back until the simulator
        gives the agent up."""
        pending = self._pending
        while True:
            try:
                pending.extend(self._rx.get_nowait())
            except queue.Empty:
                break
        return any(m.arbitration_id == SIM_CLOCK for m in pending)

    def flush_tx_buffer(self) -> None:
        if self._tx:
            self._pub.put(BATCH_ENCODER.encode(self._tx))
            self._tx = []
            self._tx_frames = 0

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if not self._pending and self.world_gone and self._rx.empty():
            raise can.CanOperationError("the simulator is gone")
        if not self._pending:
            try:
                if timeout is None:
                    batch = self._rx.get()
                elif timeout <= 0:
                    batch = self._rx.get_nowait()
                else:
                    batch = self._rx.get(timeout=timeout)
            except queue.Empty:
                return None, False
            self._pending.extend(batch)
        msg = self._pending.popleft()
        self._now_s = msg.timestamp
        return msg, False

    def shutdown(self) -> None:
        if self._is_shutdown:
            return
        try:
            self.flush_tx_buffer()
            self._sub.undeclare()  # type: ignore[no-untyped-call]
            self._sub_all.undeclare()  # type: ignore[no-untyped-call]
            if self._sub_agent is not None:
                self._sub_agent.undeclare()  # type: ignore[no-untyped-call]
            self._world_sub.undeclare()  # type: ignore[no-untyped-call]
            self._pub.undeclare()  # type: ignore[no-untyped-call]
        finally:
            if self._own_session:
                self._session.close()  # type: ignore[no-untyped-call]
            super().shutdown()
