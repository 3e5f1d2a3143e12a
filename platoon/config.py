"""Typed configuration: msgspec Structs read from TOML, written back as TOML, validated.

Each component keeps its own configuration beside it (the agent's ``AgentConfig`` and
``ControlParams``, the simulator's ``SimConfig``); what several layers share lives here: the
radio's settings (``V2VParams``, which agents and the simulator both read) and the
helpers that read, write and change a configuration.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Annotated, TypeVar

import msgspec

from platoon.errors import ConfigError, InputError

S = TypeVar("S", bound=msgspec.Struct)


class V2VParams(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """The radio: its rate, what the simulator emulates per sender -> receiver link
    (``platoon.v2v.channel``: latency, jitter, loss, blackouts), and what a receiver accepts. A
    car's configuration emulates nothing (all zero): its radio is the identity."""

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
    # Radio blackouts (all BSMs lost), [(t0_s, t1_s), ...]; the simulator fills it from
    # --fault v2v-blackout:T0-T1.
    blackouts: list[tuple[float, float]] = []


def load_toml(path: str | Path, type: type[S], what: str) -> S:
    """Read a TOML file into ``type``; InputError or ConfigError naming ``what`` and the file."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise InputError(f"{what} {p}: cannot read it ({exc.strerror})") from None
    return decode_toml(data, type, f"{what} {p}")


def decode_toml(data: bytes, type: type[S], what: str) -> S:
    try:
        return msgspec.toml.decode(data, type=type)
    except (msgspec.ValidationError, msgspec.DecodeError) as exc:
        raise ConfigError(f"{what}: {exc}") from None


def _drop_none(obj: object) -> object:
    if isinstance(obj, dict):
        return {k: _drop_none(v) for k, v in obj.items() if v is not None}
    return obj


def to_toml(config: msgspec.Struct) -> bytes:
    """TOML of the resolved config; unset optional values (None) are left out (TOML has no null)."""
    return msgspec.toml.encode(_drop_none(msgspec.to_builtins(config)))


def replace(config: S, **changes: object) -> S:
    """msgspec.structs.replace, with constraint validation (a Struct's __init__ does not check
    Meta constraints; a round trip through the validator does)."""
    new = msgspec.structs.replace(config, **changes)
    try:
        return msgspec.convert(msgspec.to_builtins(new), type=type(new))
    except msgspec.ValidationError as exc:
        raise ConfigError(str(exc)) from None


def field_paths(type: type[msgspec.Struct]) -> dict[str, msgspec.inspect.Type]:
    """Every leaf field of a Struct type and of the Structs nested in it, by dotted path
    (``"v2v.loss"``, ``"control.upper.headway_s"``), with its type as msgspec sees it."""
    out: dict[str, msgspec.inspect.Type] = {}

    def walk(info: msgspec.inspect.StructType, prefix: str) -> None:
        for f in info.fields:
            if isinstance(f.type, msgspec.inspect.StructType):
                walk(f.type, f"{prefix}{f.name}.")
            else:
                out[prefix + f.name] = f.type

    info = msgspec.inspect.type_info(type)
    assert isinstance(info, msgspec.inspect.StructType)
    walk(info, "")
    return out


def get_field(config: msgspec.Struct, path: str) -> object:
    """The value at a dotted path of ``field_paths``."""
    value: object = config
    for name in path.split("."):
        value = getattr(value, name)
    return value


class FieldError(ConfigError):
    """A value a configuration does not take: the field's dotted path (``"v2v.loss"``; empty
    when msgspec names none) and msgspec's reason, readable (``"expected <= 1.0"``)."""

    def __init__(self, path: str, problem: str) -> None:
        super().__init__(f"{path}: {problem}" if path else problem)
        self.path = path
        self.problem = problem


def field_error(exc: msgspec.ValidationError, type: type[msgspec.Struct]) -> FieldError:
    """msgspec's ``Expected `float` <= 1.0 - at `$.v2v.loss``` as a FieldError ``v2v.loss``,
    ``expected <= 1.0``: the type left out of a range (the value had the type), an unknown
    enum value as the values the field takes (``expected one of acc, cacc``)."""
    body, sep, where = str(exc).rpartition(" - at `$")
    if not sep:
        body, where = str(exc), ""
    path = where.rstrip("`").removeprefix(".")
    field = field_paths(type).get(path.partition("[")[0])
    if body.startswith("Invalid enum value") and isinstance(field, msgspec.inspect.LiteralType):
        problem = "expected one of " + ", ".join(str(v) for v in field.values)
    elif m := re.fullmatch(r"Expected `[^`]+`( [<>]=? .+)", body):
        problem = "expected" + m.group(1)
    else:
        problem = (body[:1].lower() + body[1:]).replace("`", "")
    return FieldError(path, problem)


def set_fields(config: S, changes: dict[str, object]) -> S:
    """``config`` with the fields at dotted paths (``field_paths``) changed, and validated as a
    TOML file is (constraints included); a value may be text (``"0.1"``, ``"true"``), which
    is converted to its field's type (msgspec's ``strict=False``). A :class:`FieldError`
    naming the field if a value does not fit."""
    data = msgspec.to_builtins(config)
    for path, value in changes.items():
        *parents, leaf = path.split(".")
        node = data
        for name in parents:
            node = node[name]
        node[leaf] = value
    try:
        return msgspec.convert(data, type=type(config), strict=False)
    except msgspec.ValidationError as exc:
        raise field_error(exc, type(config)) from None
