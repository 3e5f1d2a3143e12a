"""Typed run configuration (msgspec Structs), read from TOML and overridden from the command line.

The resolved configuration is written into every run folder as ``config.toml``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Literal

import msgspec

from platoon.agent.longitudinal import ControlParams
from platoon.errors import ConfigError, InputError
from platoon.vehicle import FUSION, VehicleParams


class V2VParams(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """The emulated radio, per sender -> receiver link (``platoon.v2v.channel``)."""

    bsm_hz: Annotated[float, msgspec.Meta(gt=0.0, le=100.0)] = 10.0
    latency_ms: Annotated[float, msgspec.Meta(ge=0.0)] = 0.0
    jitter_ms: Annotated[float, msgspec.Meta(ge=0.0)] = 0.0
    loss: Annotated[float, msgspec.Meta(ge=0.0, le=1.0)] = 0.0
    burst_len: Annotated[float, msgspec.Meta(ge=1.0)] = 1.0
    # A predecessor whose newest BSM is older than this is "stale": the loop runs as ACC.
    stale_after_s: Annotated[float, msgspec.Meta(gt=0.0)] = 0.5
    # In-process runs only: skip the ECDSA signatures (not the codec, the channel or the other
    # checks) for large parameter sweeps. Agents always sign.
    sign: bool = True
    # Radio blackouts (all BSMs lost), [(t0_s, t1_s), ...]; --fault v2v-blackout:T0-T1.
    blackouts: list[tuple[float, float]] = []


class SimConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    vehicles: Annotated[int, msgspec.Meta(ge=2, le=1024)] = 8
    scenario: str = "paper-idm"
    leader_profile: str | None = None
    duration_s: Annotated[float, msgspec.Meta(gt=0.0)] | None = None
    seed: int = 0
    backend: Literal["process", "inproc"] = "process"
    # --fault: "kill-agent:ID@T" (SIGKILL at simulated time T), "v2v-blackout:T0-T1".
    faults: list[str] = []
    platoon: str = "p1"
    lookahead: Annotated[int, msgspec.Meta(ge=1)] = 1
    # In-process runs only: "can" gives the agents exactly what their CAN bus would carry
    # (DBC-quantised signals, a radar scan every 50 ms), as the process backend does; "ideal"
    # gives exact ground truth every step, to study the control law apart from the sensors.
    sensors: Literal["can", "ideal"] = "can"
    vehicle: VehicleParams = FUSION
    control: ControlParams = ControlParams()
    v2v: V2VParams = V2VParams()


@dataclass(frozen=True)
class KillFault:
    vehicle: int
    t_s: float


def parse_fault(spec: str, vehicles: int) -> KillFault | tuple[float, float]:
    """``kill-agent:ID@T`` -> KillFault; ``v2v-blackout:T0-T1`` -> (T0, T1)."""
    kind, _, arg = spec.partition(":")
    try:
        if kind == "kill-agent":
            vid_s, _, t_s = arg.partition("@")
            vid, t = int(vid_s), float(t_s)
            if not 0 <= vid < vehicles or not t >= 0.0:
                raise ValueError
            return KillFault(vid, t)
        if kind == "v2v-blackout":
            a_s, _, b_s = arg.partition("-")
            a, b = float(a_s), float(b_s)
            if not 0.0 <= a < b:
                raise ValueError
            return (a, b)
    except ValueError:
        pass
    raise ConfigError(
        f"--fault {spec!r}: expected kill-agent:ID@T (0 <= ID < {vehicles}) or v2v-blackout:T0-T1"
    )


def kills(config: SimConfig) -> list[KillFault]:
    return [f for s in config.faults if isinstance(f := parse_fault(s, config.vehicles), KillFault)]


def load_config(path: str | Path) -> SimConfig:
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise InputError(f"config {p}: cannot read it ({exc.strerror})") from None
    try:
        return msgspec.toml.decode(data, type=SimConfig)
    except (msgspec.ValidationError, msgspec.DecodeError) as exc:
        raise ConfigError(f"config {p}: {exc}") from None


def _drop_none(obj: object) -> object:
    if isinstance(obj, dict):
        return {k: _drop_none(v) for k, v in obj.items() if v is not None}
    return obj


def to_toml(config: msgspec.Struct) -> bytes:
    """TOML of the resolved config; unset optional values (None) are left out (TOML has no null)."""
    return msgspec.toml.encode(_drop_none(msgspec.to_builtins(config)))


def replace(config: msgspec.Struct, **changes: object) -> msgspec.Struct:
    """msgspec.structs.replace, with constraint validation (a Struct's __init__ does not check
    Meta constraints; a round trip through the validator does)."""
    new = msgspec.structs.replace(config, **changes)
    try:
        return msgspec.convert(msgspec.to_builtins(new), type=type(new))
    except msgspec.ValidationError as exc:
        raise ConfigError(str(exc)) from None
