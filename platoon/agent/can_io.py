"""CAN for the agent: the project's DBC (package data), its codec, and buses from a string.

The layout (``platoon/agent/data/platoon.dbc``): drive-by-wire commands and reports after the
Dataspeed kit (0x060 BrakeCmd with a deceleration request, 0x062 ThrottleCmd with the pedal
ratio, both with EN and an incrementing COUNT; 0x065 vehicle speed in km/h, 0x06B acceleration,
0x06C yaw rate), Delphi ESR-like radar tracks 0x500-0x53F (Motorola: range 0.1 m, angle
0.1 deg positive to the right, range rate 0.01 m/s, status 0 none / 1 new / 3 updated /
4 coasted), Mobileye-like lanes 0x766-0x769, a GNSS position, the agent's per-cycle heartbeat
and the simulator's clock. Encoding and decoding go through cantools.

``quantize`` reproduces, in plain arithmetic, what a value becomes after a trip through a
signal (clamped to its range, ``round`` to the raw integer as cantools does, then
raw * scale + offset): the in-process simulator uses it so that it sees exactly the numbers an
agent behind a CAN bus sees (a test holds the two equal).

A bus comes from a string, python-can's interface and channel: ``socketcan:can0`` in a car,
``virtual:vcan0`` in tests, ``platoon-sim:<platoon>/<id>`` for the simulator's transport.
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Callable
from dataclasses import dataclass
from functools import cache
from importlib import resources
from typing import Any

import can
import can.util
import cantools
from cantools.database.can import Database, Message

from platoon.errors import ConfigError

BRAKE_CMD = 0x060
BRAKE_REPORT = 0x061
THROTTLE_CMD = 0x062
THROTTLE_REPORT = 0x063
STEERING_REPORT = 0x065
ACCEL = 0x06B
GYRO = 0x06C
GNSS = 0x0B0
HEARTBEAT = 0x0F0
AGENT_TARGET = 0x0F1
AGENT_LINK = 0x0F2
NO_SLOT = 127  # AgentTarget's "none"
AGENT_MANEUVER = 0x0F3
DRIVER_REQUEST = 0x0A0
SIM_CLOCK = 0x7F0
SIM_PMM = 0x7F1
# DriverRequest's KIND and WHERE, AgentManeuver's LANE_CHANGE.
REQUEST_KINDS = ("", "join", "leave", "split", "merge")
REQUEST_WHERE = ("tail", "front", "before")
LANE_CHANGES = (None, "in", "out")
RADAR_FIRST = 0x500
RADAR_TRACKS = 64
LANE_LEFT_A, LANE_LEFT_B, LANE_RIGHT_A, LANE_RIGHT_B = 0x766, 0x767, 0x768, 0x769

CMD_TYPE_PEDAL = 1
CMD_TYPE_DECEL = 6
TRACK_NONE, TRACK_NEW, TRACK_UPDATED, TRACK_COASTED = 0, 1, 3, 4
MODE_CODES = {"acc": 0, "cacc": 1, "hold": 2, "leader": 3, "safe-stop": 4, "dcacc": 5}
MODE_NAMES = {v: k for k, v in MODE_CODES.items()}
# AgentLink's REASON (``platoon.agent.core``'s REASON_* in this order).
LINK_REASONS = (
    "v2v", "bsm stale", "predecessor gone", "bsm not the radar target's", "no target",
    "radar only", "estimate settling",
)  # fmt: skip
# AgentLink's BOUND: what sets the headway held (``platoon.agent.core``'s BOUND_* in this
# order): the one asked for, the link's string-stable floor, the safety model's (the braking
# of the car ahead after the link's delay, ``platoon.agent.safety``).
LINK_BOUNDS = ("asked", "string-stability", "braking")
KMH_PER_MPS = 3.6


@cache
def layout() -> Database:
    text = resources.files("platoon.agent").joinpath("data/platoon.dbc").read_text()
    db = cantools.database.load_string(text, database_format="dbc")
    assert isinstance(db, Database)
    return db


@dataclass(frozen=True)
class _Quant:
    scale: float
    offset: float
    lo: float
    hi: float


@cache
def _quant(frame_id: int, signal: str) -> _Quant:
    sig = layout().get_message_by_frame_id(frame_id).get_signal_by_name(signal)
    lo = sig.minimum if sig.minimum is not None else float("-inf")
    hi = sig.maximum if sig.maximum is not None else float("inf")
    return _Quant(float(sig.scale), float(sig.offset), float(lo), float(hi))


def quantize(frame_id: int, signal: str, value: float) -> float:
    """``value`` after encoding into and decoding from ``signal`` of frame ``frame_id``."""
    q = _quant(frame_id, signal)
    v = q.lo if value < q.lo else (q.hi if value > q.hi else value)
    return round((v - q.offset) / q.scale) * q.scale + q.offset


def quantizer(frame_id: int, signal: str, unit: float = 1.0) -> Callable[[float], float]:
    """``quantize`` for one signal, looked up once (the in-process simulator's hot path);
    ``unit`` converts the value into the signal's unit and back (km/h for a speed in m/s)."""
    q = _quant(frame_id, signal)
    lo, hi, off, scale = q.lo, q.hi, q.offset, q.scale

    def quantized(value: float) -> float:
        v = value * unit
        v = lo if v < lo else (hi if v > hi else v)
        return (round((v - off) / scale) * scale + off) / unit

    def quantized_si(value: float) -> float:  # unit 1: the same numbers, two operations fewer
        v = lo if value < lo else (hi if value > hi else value)
        return round((v - off) / scale) * scale + off

    return quantized_si if unit == 1.0 else quantized


@dataclass(frozen=True)
class _IntelSignal:
    name: str
    start: int
    mask: int
    length: int
    signed: bool
    scale: float
    offset: float
    lo: float
    hi: float
    integer: bool


def _fast_layout(msg: Message) -> tuple[int, str, list[_IntelSignal]] | None:
    """(length, byte order, signals) if every signal is an integer of one byte order, with
    each signal's least significant bit as a position in the frame read as one integer of that
    byte order; None otherwise (cantools then does the work)."""
    orders = {s.byte_order for s in msg.signals}
    if len(orders) != 1 or any(s.is_float or s.multiplexer_ids for s in msg.signals):
        return None
    order = "little" if orders == {"little_endian"} else "big"
    sigs = []
    for s in msg.signals:
        if order == "little":
            lsb = s.start
        else:  # DBC start bit of a Motorola signal: its MSB, bit (start % 8) of byte start // 8
            lsb = (msg.length - 1 - s.start // 8) * 8 + s.start % 8 - s.length + 1
        lo = s.minimum if s.minimum is not None else -math.inf
        hi = s.maximum if s.maximum is not None else math.inf
        integer = float(s.scale).is_integer() and float(s.offset).is_integer()
        sigs.append(
            _IntelSignal(
                s.name,
                lsb,
                (1 << s.length) - 1,
                s.length,
                s.is_signed,
                s.scale,
                s.offset,
                lo,
                hi,
                integer,
            )
        )
    return msg.length, order, sigs


class Codec:
    """Encode and decode the project's frames, with values clamped to their signals' ranges.

    Frames whose signals are integers of one byte order (all of this DBC's: Intel, and the
    Motorola ESR tracks) go through a packer built from the DBC's signal definitions: the same
    arithmetic as cantools (``round`` to raw, raw * scale + offset) at a fraction of the cost,
    for the simulator's and the agent's hot paths; anything else through cantools.
    tests/agent/test_can_io.py holds the two to each other.
    """

    def __init__(self) -> None:
        self._db = layout()
        self._by_id: dict[int, Message] = {m.frame_id: m for m in self._db.messages}
        self._fast = {
            fid: lay for fid, m in self._by_id.items() if (lay := _fast_layout(m)) is not None
        }

    def encode(self, frame_id: int, values: dict[str, float]) -> bytes:
        fast = self._fast.get(frame_id)
        if fast is not None:
            length, order, sigs = fast
            acc = 0
            for s in sigs:
                v = values.get(s.name, 0)
                v = s.lo if v < s.lo else (s.hi if v > s.hi else v)
                raw = round((v - s.offset) / s.scale)
                acc |= (raw & s.mask) << s.start
            return acc.to_bytes(length, order)  # type: ignore[arg-type]
        return self.encode_slow(frame_id, values)

    @staticmethod
    def _named(
        frame_id: int, fast: tuple[int, str, list[_IntelSignal]], names: tuple[str, ...]
    ) -> tuple[int, str, list[_IntelSignal]]:
        """A fast layout cut down to the named signals, in that order."""
        length, order, sigs = fast
        by_name = {s.name: s for s in sigs}
        unknown = [n for n in names if n not in by_name]
        if unknown:
            raise KeyError(f"frame 0x{frame_id:03X} has no signal {unknown[0]!r}")
        return length, order, [by_name[n] for n in names]

    def packer(self, frame_id: int, *names: str) -> Callable[..., bytes]:
        """A function of the named signals' values, in that order, giving the same bytes as
        ``encode`` with those values and every other signal at 0 (for hot paths that send
        one frame many times: no dict, no loop over the signals left at 0)."""
        fast = self._fast.get(frame_id)
        if fast is None:

            def slow(*values: float) -> bytes:
                return self.encode_slow(frame_id, dict(zip(names, values, strict=True)))

            return slow
        length, order, chosen = self._named(frame_id, fast, names)
        fixed = self.encode(frame_id, {})  # the signals left at 0
        base = int.from_bytes(fixed, order)  # type: ignore[arg-type]
        for sig in chosen:
            base &= ~(sig.mask << sig.start)

        if len(chosen) == 1:  # the common case, without the loop
            (one,) = chosen
            lo, hi, off, scale, mask, start = (
                one.lo, one.hi, one.offset, one.scale, one.mask, one.start
            )  # fmt: skip

            def pack_one(v: float) -> bytes:
                v = lo if v < lo else (hi if v > hi else v)
                raw = base | (round((v - off) / scale) & mask) << start
                return raw.to_bytes(length, order)  # type: ignore[arg-type]

            return pack_one

        def pack(*values: float) -> bytes:
            acc = base
            for sig, v in zip(chosen, values, strict=True):
                v = sig.lo if v < sig.lo else (sig.hi if v > sig.hi else v)
                acc |= (round((v - sig.offset) / sig.scale) & sig.mask) << sig.start
            return acc.to_bytes(length, order)  # type: ignore[arg-type]

        return pack

    def unpacker(self, frame_id: int, *names: str) -> Callable[[bytes], tuple[Any, ...] | None]:
        """A function of a frame's bytes giving the named signals' values, in that order, as
        ``decode`` gives them (None for a frame too short)."""
        fast = self._fast.get(frame_id)
        if fast is None:

            def slow(data: bytes) -> tuple[Any, ...] | None:
                d = self.decode_slow(frame_id, data)
                return None if d is None else tuple(d[n] for n in names)

            return slow
        length, order, sigs = self._named(frame_id, fast, names)
        chosen = [(s.start, s.mask, s.length, s.signed, s.scale, s.offset, s.integer) for s in sigs]

        def unpack(data: bytes) -> tuple[Any, ...] | None:
            if len(data) < length:
                return None
            acc = int.from_bytes(data[:length], order)  # type: ignore[arg-type]
            out = []
            for start, mask, bits, signed, scale, offset, integer in chosen:
                raw = (acc >> start) & mask
                if signed and raw >> (bits - 1):
                    raw -= 1 << bits
                out.append(int(raw * scale + offset) if integer else raw * scale + offset)
            return tuple(out)

        return unpack

    def encode_slow(self, frame_id: int, values: dict[str, float]) -> bytes:
        """Through cantools (every frame; the reference for the fast path)."""
        msg = self._by_id[frame_id]
        clamped = {}
        for sig in msg.signals:
            v = values.get(sig.name, 0)
            if sig.minimum is not None and v < sig.minimum:
                v = sig.minimum
            if sig.maximum is not None and v > sig.maximum:
                v = sig.maximum
            clamped[sig.name] = v
        return bytes(msg.encode(clamped, scaling=True, padding=False, strict=False))

    def decode(self, frame_id: int, data: bytes) -> dict[str, Any] | None:
        fast = self._fast.get(frame_id)
        if fast is not None:
            length, order, sigs = fast
            if len(data) < length:
                return None
            acc = int.from_bytes(data[:length], order)  # type: ignore[arg-type]
            out: dict[str, Any] = {}
            for s in sigs:
                raw = (acc >> s.start) & s.mask
                if s.signed and raw >> (s.length - 1):
                    raw -= 1 << s.length
                out[s.name] = (
                    int(raw * s.scale + s.offset) if s.integer else raw * s.scale + s.offset
                )
            return out
        return self.decode_slow(frame_id, data)

    def decode_slow(self, frame_id: int, data: bytes) -> dict[str, Any] | None:
        msg = self._by_id.get(frame_id)
        if msg is None or len(data) < msg.length:
            return None
        decoded = msg.decode(data, decode_choices=False)
        assert isinstance(decoded, dict)
        return decoded

    def frame(self, frame_id: int, values: dict[str, float], timestamp: float = 0.0) -> can.Message:
        return can.Message(
            arbitration_id=frame_id,
            data=self.encode(frame_id, values),
            is_extended_id=False,
            timestamp=timestamp,
        )


def parse_can_spec(spec: str) -> tuple[str, str]:
    """``interface:channel`` -> (interface, channel); one line naming the problem otherwise."""
    iface, sep, channel = spec.partition(":")
    if not sep or not iface or not channel:
        raise ConfigError(f"--can {spec!r}: expected INTERFACE:CHANNEL, e.g. socketcan:can0")
    return iface, channel


def open_bus(spec: str | None, **kwargs: Any) -> can.BusABC:
    """The bus ``spec`` names (``interface:channel``), or without one the bus python-can's own
    configuration names (``CAN_INTERFACE``/``CAN_CHANNEL``/``CAN_CONFIG``, ``~/.canrc``);
    ``kwargs`` go to the interface, over what that configuration gives it. A bus that cannot be
    opened is a ConfigError in one line (python-can's own retries stay quiet meanwhile)."""
    if spec is None:
        where = "the bus of python-can's configuration"
        try:
            named: dict[str, Any] = dict(can.util.load_config(config=dict(kwargs)))
        except can.CanInterfaceNotImplementedError as exc:
            if os.environ.get("CAN_INTERFACE") or "interface" in can.rc:
                raise ConfigError(f"{where}: {exc}") from None
            named = {}
        if named.get("interface") is None:
            raise ConfigError(
                "no CAN bus: give --can INTERFACE:CHANNEL (socketcan:can0 in a car) or "
                "configure python-can (CAN_INTERFACE and CAN_CHANNEL)"
            )
        return _open(where, kwargs)
    iface, channel = parse_can_spec(spec)
    return _open(f"--can {spec}", {"interface": iface, "channel": channel, **kwargs})


def _open(where: str, kwargs: dict[str, Any]) -> can.BusABC:
    log = logging.getLogger("can")
    level = log.level
    log.setLevel(logging.CRITICAL)
    try:
        return can.Bus(**kwargs)
    except (can.CanError, ImportError, OSError, ValueError, TypeError) as exc:
        raise ConfigError(f"{where}: cannot open the bus ({exc})") from None
    finally:
        log.setLevel(level)


def parse_bus_kwargs(items: list[str]) -> dict[str, Any]:
    """``KEY=VALUE`` items (``--bus-kwargs``, as python-can's own tools take them) -> the
    interface's keyword arguments, each value cast as python-can casts its configuration's."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.isidentifier():
            raise ConfigError(f"--bus-kwargs {item!r}: expected KEY=VALUE, e.g. port=29536")
        out[key] = can.util.cast_from_string(value)
    return out
