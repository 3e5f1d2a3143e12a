"""The simulator's run configuration and its faults (typed, read from TOML, overridden from the
command line; the resolved configuration goes into every run folder as ``config.toml``)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Literal

import msgspec

from platoon.agent.longitudinal import ControlParams
from platoon.config import V2VParams, load_toml
from platoon.errors import ConfigError
from platoon.sim.car.sensors import SensorParams
from platoon.sim.car.takeover import TakeoverParams
from platoon.vehicle import FUSION, VehicleParams


class SimConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    vehicles: Annotated[int, msgspec.Meta(ge=2, le=1024)] = 8
    scenario: str = "paper-idm"
    leader_profile: str | None = None
    # A road with lanes (a built-in name or a TOML file, platoon.sim.scene.road): the scenario's
    # platoon on it (with the scenario's traffic, if it has a road of its own).
    road: str | None = None
    duration_s: Annotated[float, msgspec.Meta(gt=0.0)] | None = None
    seed: int = 0
    backend: Literal["process", "inproc"] = "process"
    # --fault: "kill-agent:ID@T" (SIGKILL at simulated time T), "v2v-blackout:T0-T1",
    # "radar-dropout:ID@T0-T1" (vehicle ID's radar frames stop in [T0, T1)).
    faults: list[str] = []
    platoon: str = "p1"
    # Multi-vehicle look-ahead (platoon.agent.feedforward): R vehicles ahead, which ones by the
    # topology: "preds" the nearest R, "pred+leader" the predecessor and the leader (R >= 2).
    lookahead: Annotated[int, msgspec.Meta(ge=1)] = 1
    lookahead_topology: Literal["preds", "pred+leader"] = "preds"
    # The leader: "kinematic" moves exactly as the scenario's profile says; "driven" is one of
    # the platoon's cars (same plant and low-level loop) whose driver tracks the profile's speed
    # (platoon.sim.scene.profiles.DrivenLeader).
    leader: Literal["kinematic", "driven"] = "kinematic"
    # What the cars' sensors report (platoon.sim.car.sensors): "noisy" (noise, bias and the DBC's
    # quantisation, as a real car's bus carries them), "can" (quantisation only), "ideal"
    # (in-process only: exact ground truth every step, to study the control law apart from the
    # sensors; the agents then use their measurements as they come, unfiltered).
    sensors: Literal["noisy", "can", "ideal"] = "noisy"
    sensor_model: SensorParams = SensorParams()
    vehicle: VehicleParams = FUSION
    control: ControlParams = ControlParams()
    v2v: V2VParams = V2VParams()
    # What a car does once its drive-by-wire kit has timed out (a dead agent): its driver and
    # its own AEB (platoon.sim.car.takeover, with the sources).
    takeover: TakeoverParams = TakeoverParams()


@dataclass(frozen=True)
class KillFault:
    vehicle: int
    t_s: float


@dataclass(frozen=True)
class RadarDropout:
    """Vehicle ``vehicle``'s radar sends nothing from t0_s until t1_s (a sensor that drops out:
    its frames stop, as a failed or blinded ESR's do)."""

    vehicle: int
    t0_s: float
    t1_s: float

    def silent(self, vehicle: int, t_s: float) -> bool:
        return vehicle == self.vehicle and self.t0_s <= t_s < self.t1_s


@dataclass(frozen=True)
class Faults:
    """``SimConfig.faults`` parsed: agents to kill, radio blackouts, radars that drop out."""

    kills: tuple[KillFault, ...]
    blackouts: tuple[tuple[float, float], ...]
    radar_dropouts: tuple[RadarDropout, ...] = ()


FAULT_SPECS = "kill-agent:ID@T, v2v-blackout:T0-T1 or radar-dropout:ID@T0-T1"


def parse_fault(spec: str, vehicles: int) -> KillFault | RadarDropout | tuple[float, float]:
    """``kill-agent:ID@T`` -> KillFault; ``v2v-blackout:T0-T1`` -> (T0, T1);
    ``radar-dropout:ID@T0-T1`` -> RadarDropout (a follower's: the leader has no target)."""
    kind, _, arg = spec.partition(":")
    try:
        if kind == "radar-dropout":
            vid_s, _, span = arg.partition("@")
            a_s, _, b_s = span.partition("-")
            vid, a, b = int(vid_s), float(a_s), float(b_s)
            if not 0 < vid < vehicles or not 0.0 <= a < b:
                raise ValueError
            return RadarDropout(vid, a, b)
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
        f"--fault {spec!r}: expected kill-agent:ID@T (0 <= ID < {vehicles}), v2v-blackout:T0-T1 "
        f"or radar-dropout:ID@T0-T1 (0 < ID < {vehicles})"
    )


def faults(config: SimConfig) -> Faults:
    kills: list[KillFault] = []
    dropouts: list[RadarDropout] = []
    blackouts = [(float(a), float(b)) for a, b in config.v2v.blackouts]
    for spec in config.faults:
        f = parse_fault(spec, config.vehicles)
        if isinstance(f, KillFault):
            kills.append(f)
        elif isinstance(f, RadarDropout):
            dropouts.append(f)
        elif f not in blackouts:
            blackouts.append(f)
    return Faults(tuple(kills), tuple(sorted(blackouts)), tuple(dropouts))


def radio(config: SimConfig) -> V2VParams:
    """The agents' radio settings: the configuration's, with the faults' blackouts."""
    return msgspec.structs.replace(config.v2v, blackouts=list(faults(config).blackouts))


def load_config(path: str | Path) -> SimConfig:
    return load_toml(path, SimConfig, "config")
