"""The BSM-like V2V message and its signed envelope (msgpack on the wire).

``Bsm`` carries SAE J2735 BSM Part I core data in SI units (facts.md, V2V) plus what cooperative
control needs. Every float field has bounds taken from the J2735 value ranges, so NaN and
infinities fail validation at the boundary (a NaN compares false with any bound).

``SignedBsm`` is the IEEE 1609.2-style envelope: a header (version, generation time in
microseconds, the signer's 8-byte certificate digest), the encoded payload, an ECDSA P-256
signature over header and payload, and now and then the signer's full certificate (DER).

Both are frozen and array-like (msgpack arrays, no field names on the wire); one encoder and
one decoder per type are made once and reused.
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

import msgspec

from platoon.vehicle import VehicleClass

BSM_VERSION = 1

MsgCount = Annotated[int, msgspec.Meta(ge=0, le=127)]
U32 = Annotated[int, msgspec.Meta(ge=0, le=0xFFFF_FFFF)]
U16 = Annotated[int, msgspec.Meta(ge=0, le=0xFFFF)]
TimeUs = Annotated[int, msgspec.Meta(ge=0, le=2**62)]
Position = Annotated[float, msgspec.Meta(ge=-1e8, le=1e8)]
Speed = Annotated[float, msgspec.Meta(ge=0.0, le=163.82)]  # J2735 Speed: 0..8190 x 0.02 m/s
Heading = Annotated[float, msgspec.Meta(ge=0.0, le=2 * math.pi)]
Accel = Annotated[float, msgspec.Meta(ge=-20.0, le=20.0)]  # J2735 Acceleration: +-2000 x 0.01
YawRate = Annotated[float, msgspec.Meta(ge=-5.72, le=5.72)]  # +-327.67 deg/s
Length = Annotated[float, msgspec.Meta(ge=0.0, le=40.95)]  # VehicleLength: 0..4095 cm
Width = Annotated[float, msgspec.Meta(ge=0.0, le=10.23)]  # VehicleWidth: 0..1023 cm
ControlMode = Literal["leader", "cacc", "acc", "manual", "safe-stop"]
BrakeCapability = Annotated[float, msgspec.Meta(gt=0.0, le=20.0)]


class Bsm(msgspec.Struct, frozen=True, array_like=True, forbid_unknown_fields=True):
    version: Annotated[int, msgspec.Meta(ge=1, le=255)]
    msg_count: MsgCount  # 0..127, wraps
    temp_id: U32  # J2735 4-byte temporary id
    vehicle_id: U16  # platoon member id; must match the signer's certificate
    generation_time_us: TimeUs
    x_m: Position  # position along the road (local frame, m)
    y_m: Position
    speed_mps: Speed
    heading_rad: Heading
    accel_mps2: Accel  # longitudinal acceleration (measured)
    yaw_rate_radps: YawRate
    brake_applied: bool
    length_m: Length
    width_m: Width
    platoon_id: Annotated[str, msgspec.Meta(max_length=64)]
    platoon_index: Annotated[int, msgspec.Meta(ge=0, le=255)]  # 0 = leader
    commanded_accel_mps2: Accel  # the upper controller's a_des
    control_mode: ControlMode
    # What the platoon needs beyond J2735's VehicleSize: the sender's class (J2735's
    # VehicleClassification, in its broad groups) and the deceleration it may brake at, at
    # most (m/s^2; what a follower must be able to stop behind: ``platoon.agent.safety``).
    # None: not said (a sender of before they were carried): a follower takes it to brake as
    # it does itself.
    vehicle_class: VehicleClass = "car"
    brake_capability_mps2: BrakeCapability | None = None


class SignedBsm(msgspec.Struct, frozen=True, array_like=True, forbid_unknown_fields=True):
    version: Annotated[int, msgspec.Meta(ge=1, le=255)]
    generation_time_us: TimeUs
    signer: Annotated[bytes, msgspec.Meta(min_length=8, max_length=8)]  # HashedId8
    payload: Annotated[bytes, msgspec.Meta(max_length=512)]
    signature: Annotated[bytes, msgspec.Meta(min_length=64, max_length=64)]  # r || s
    certificate: Annotated[bytes, msgspec.Meta(max_length=2048)] | None = None


BSM_ENCODER = msgspec.msgpack.Encoder()
BSM_DECODER = msgspec.msgpack.Decoder(Bsm)
ENVELOPE_DECODER = msgspec.msgpack.Decoder(SignedBsm)


def encode(msg: Bsm | SignedBsm) -> bytes:
    return BSM_ENCODER.encode(msg)


def generation_us(raw: bytes) -> int | None:
    """A signed message's generation time (us), from its envelope's header (None: no
    envelope); nothing is verified."""
    try:
        return ENVELOPE_DECODER.decode(raw).generation_time_us
    except (msgspec.DecodeError, msgspec.ValidationError):
        return None
