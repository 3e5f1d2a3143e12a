"""What the drivers ask for in a run, and when: a maneuver scenario's list, or the command line's
``--maneuver`` specs (``parse_maneuver``). The simulator only hands each wish to the driver's
HMI at its time; the agents negotiate the rest (``platoon.agent.membership``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from platoon.errors import ConfigError

KINDS = ("join", "leave", "split", "merge")


@dataclass(frozen=True)
class ManeuverSpec:
    """Vehicle ``vehicle``'s driver asks for ``kind`` at ``t_s``; a join ``where``: at the
    tail, at the front, or before vehicle ``before``."""

    kind: str
    vehicle: int
    t_s: float
    where: str = "tail"
    before: int | None = None

    def __str__(self) -> str:
        place = ""
        if self.kind == "join":
            place = f":{self.before}" if self.where == "before" else f":{self.where}"
        return f"{self.kind}:{self.vehicle}@{self.t_s:g}{place}"


def parse_maneuver(spec: str) -> ManeuverSpec:
    """``join:ID@T[:POSITION]`` (POSITION ``tail``, the default, ``front``, or a vehicle id K:
    in front of K), ``leave:ID@T``, ``split:ID@T`` (ID leads the rear part), ``merge:ID@T``
    (ID leads the platoon behind); a ConfigError naming what is wrong."""
    kind, sep, rest = spec.partition(":")
    if not sep or kind not in KINDS:
        raise ConfigError(f"maneuver {spec!r}: expected one of {', '.join(KINDS)}, as KIND:ID@T")
    who, at, when = rest.partition("@")
    when, _, position = when.partition(":")
    if not at:
        raise ConfigError(f"maneuver {spec!r}: expected {kind}:ID@T")
    try:
        vehicle, t = int(who), float(when)
    except ValueError:
        raise ConfigError(f"maneuver {spec!r}: ID must be an integer and T a time in s") from None
    if vehicle < 0 or not math.isfinite(t) or t < 0.0:
        raise ConfigError(f"maneuver {spec!r}: ID must be >= 0 and T a time >= 0 s")
    if position and kind != "join":
        raise ConfigError(f"maneuver {spec!r}: only a join takes a position")
    if position in ("", "tail", "front"):
        return ManeuverSpec(kind, vehicle, t, position or "tail")
    try:
        before = int(position)
    except ValueError:
        raise ConfigError(
            f"maneuver {spec!r}: POSITION is tail, front or the id of the vehicle to go before"
        ) from None
    return ManeuverSpec(kind, vehicle, t, "before", before)
