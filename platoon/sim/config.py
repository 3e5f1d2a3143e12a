"""The simulator's run configuration, its faults, and the command line's names for it (typed, read
from TOML, overridden from the command line; the resolved configuration goes into every run
folder as ``config.toml``).

``OPTIONS`` is the one table from command-line names to configuration fields: each row names an
option (``headway``), the :class:`SimConfig` field it sets (``control.upper.headway_s``) and
how its text converts (``finite``: a finite float; ``integer``; ``str``; a flag sets a fixed
value; a repeatable option adds one item to a list field). ``platoon-sim``'s options are made
from it (``add_options``), and so are the sweep's ``--set`` names (``platoon-experiment sweep
--set headway=0.4,0.8``: every row but the flags). A value goes into the configuration through
msgspec's validating conversion (``with_options``), so the Structs' ``msgspec.Meta``
constraints are the only range checks of the command line, as of a TOML file; an error names
the option, msgspec's reason and the value (``--headway: expected > 0.0, got 0.0``).
"""

from __future__ import annotations

import argparse
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Final, Literal

import msgspec

from platoon.agent.longitudinal import ControlParams
from platoon.agent.params import Calibration
from platoon.cmdline import finite, integer
from platoon.config import FieldError, V2VParams, field_paths, get_field, load_toml, set_fields
from platoon.errors import ConfigError
from platoon.sim.car.models import agent_control, calibration_of
from platoon.sim.car.sensors import SensorParams
from platoon.sim.car.takeover import TakeoverParams
from platoon.sim.scene.maneuvers import ManeuverSpec, parse_maneuver
from platoon.vehicle import FUSION, VEHICLE_MODELS, VehicleParams, vehicle_model

if TYPE_CHECKING:
    from platoon.sim.scene.scenarios import Scenario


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
    # --maneuver: "join:ID@T[:POSITION]", "leave:ID@T", "split:ID@T", "merge:ID@T": what a
    # driver asks for (platoon.sim.scene.maneuvers), beside the scenario's own.
    maneuvers: list[str] = []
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
    # Every vehicle's parameters, unless ``vehicle_models`` names the catalogue's.
    vehicle: VehicleParams = FUSION
    # --vehicle-models: models of the catalogue (platoon.vehicle.VEHICLE_MODELS) by name, one
    # for every vehicle or one per vehicle front to back (``vehicle_params``); empty: every
    # vehicle is ``vehicle``.
    vehicle_models: list[str] = []
    # The platoon's wake in the plants' drag (platoon.sim.car.wake); false: every vehicle's
    # drag as alone.
    wake: bool = True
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


def model_names(config: SimConfig, scenario: Scenario | None = None) -> list[str | None]:
    """Each vehicle's model name: ``SimConfig.vehicle_models``, else the scenario's
    (``Scenario.vehicle_models``, unless the configuration has a vehicle table of its own),
    else None for ``SimConfig.vehicle``'s own table ("fusion" if it is the Fusion's); a ConfigError
    naming the problem for an unknown model or a list that is neither one nor one per vehicle."""
    n, names = config.vehicles, config.vehicle_models
    if not names and scenario is not None and scenario.vehicle_models and config.vehicle == FUSION:
        names = scenario.vehicle_models
    if not names:
        return ["fusion" if config.vehicle == FUSION else None] * n
    if len(names) not in (1, n):
        raise ConfigError(
            f"--vehicle-models: {len(names)} models for {n} vehicles (give one for all, or one "
            "per vehicle)"
        )
    for name in names:
        vehicle_model(name)  # (a ConfigError naming the known ones)
    out: list[str | None] = [*names]
    return out * n if len(names) == 1 else out


@dataclass(frozen=True)
class CarModel:
    """One vehicle of the run: its model's name (None: ``SimConfig.vehicle``'s own table), the
    plant's parameters, and what its agent's configuration says of it
    (``platoon.sim.car.models``)."""

    name: str | None
    vehicle: VehicleParams
    calibration: Calibration
    control: ControlParams


def car_models(config: SimConfig, scenario: Scenario | None = None) -> list[CarModel]:
    """Every vehicle's model, front to back (``model_names``, and its ConfigError)."""
    return [_car(name, config) for name in model_names(config, scenario)]


def car_model(config: SimConfig, vehicle_id: int, scenario: Scenario | None = None) -> CarModel:
    """Vehicle ``vehicle_id``'s model alone (``car_models``' item, without the others')."""
    return _car(model_names(config, scenario)[vehicle_id], config)


def _car(name: str | None, config: SimConfig) -> CarModel:
    vehicle = config.vehicle if name is None else vehicle_model(name)
    cal = calibration_of(name)
    return CarModel(name, vehicle, cal, agent_control(config.control, vehicle, cal))


def managed(config: SimConfig, scenario: Scenario) -> bool:
    """Whether the agents manage their platoons (the platoon protocol): the scenario starts
    them in platoons of its own (``Scenario.platoons``), or ``--maneuver`` asks for one."""
    return scenario.platoons is not None or bool(config.maneuvers)


def maneuvers(config: SimConfig, scenario: Scenario) -> list[ManeuverSpec]:
    """The drivers' wishes of the run, in time order: the scenario's and ``--maneuver``'s
    (each naming a vehicle of this platoon, or a ConfigError)."""
    specs = [*scenario.maneuvers, *(parse_maneuver(m) for m in config.maneuvers)]
    for m in specs:
        if m.vehicle >= config.vehicles or (m.before is not None and m.before >= config.vehicles):
            raise ConfigError(f"maneuver {m}: the platoon's vehicles are 0-{config.vehicles - 1}")
    return sorted(specs, key=lambda m: m.t_s)


def run_scenario(config: SimConfig) -> Scenario:
    """The run's scenario, as its configuration names it."""
    from platoon.sim.scene.scenarios import make_scenario

    return make_scenario(
        config.scenario, config.seed, config.control.dt_s, config.leader_profile, config.road,
        config.vehicles,
    )  # fmt: skip


def radio(config: SimConfig) -> V2VParams:
    """The agents' radio settings: the configuration's, with the faults' blackouts."""
    return msgspec.structs.replace(config.v2v, blackouts=list(faults(config).blackouts))


def load_config(path: str | Path) -> SimConfig:
    return load_toml(path, SimConfig, "config")


def run_duration_s(config: SimConfig, scenario: Scenario) -> float:
    """The run's planned simulated duration: the configuration's, else the scenario's."""
    return config.duration_s if config.duration_s is not None else scenario.duration_s


# --- the command line's names for the configuration (module docstring) --------------------


@dataclass(frozen=True)
class Option:
    """A command-line option that sets one field of :class:`SimConfig`: platoon-sim's
    ``--NAME`` and, unless it is a flag, the sweep's ``--set NAME=...``."""

    name: str  # without the dashes: "headway"
    path: str  # the field's dotted path: "control.upper.headway_s"
    # How its text converts, before msgspec checks the value; None: a flag (no text), which
    # sets ``flag``.
    parse: Callable[[str], object] | None
    help: str = ""
    metavar: str | None = None
    flag: object = None
    repeat: bool = False  # repeatable: each use adds one item to the list field
    group: str | None = None  # the title of its group in --help

    @property
    def dest(self) -> str:
        return self.name.replace("-", "_")

    def choices(self) -> tuple[object, ...]:
        """The values its field takes, if they are a fixed few (a Literal), else ()."""
        field = field_paths(SimConfig)[self.path]
        return tuple(field.values) if isinstance(field, msgspec.inspect.LiteralType) else ()


def _path(text: str) -> str:
    """A file name, as pathlib writes it (``./a//b.csv`` -> ``a/b.csv``)."""
    return str(Path(text))


def _names(text: str) -> list[str]:
    """``a,b,c`` -> ["a", "b", "c"] (the names themselves checked where they are used)."""
    names = [t.strip() for t in text.split(",")]
    if not all(names):
        raise argparse.ArgumentTypeError(f"an empty name in {text!r}")
    return names


V2V_GROUP: Final = "V2V radio emulation (per sender -> receiver link)"
OPTIONS: Final[tuple[Option, ...]] = (
    Option("vehicles", "vehicles", integer,
           help="platoon size including the leader (default 8)"),
    Option("scenario", "scenario", str,
           help="paper-idm (default), urban, sinusoid, braking; on roads with lanes and "
           "traffic: curve, lane-loss, cut-in, cut-out; maneuvers the agents negotiate: "
           "join-tail, join-middle, join-front, leave-middle, leave-leader, split, merge"),
    Option("leader-profile", "leader_profile", _path, metavar="CSV",
           help="replay a time_s,speed_mps trace as the leader (replaces the scenario)"),
    Option("road", "road", str, metavar="NAME|TOML",
           help="a road with lanes: s-curves, straight (three lanes) or a road file "
           "(platoon/sim/scene/road.py says its format); default: the scenario's"),
    Option("controller", "control.upper.controller", str,
           help="default cacc"),
    Option("headway", "control.upper.headway_s", finite, metavar="S",
           help="time headway h (default 0.6 s)"),
    Option("no-headway-floor", "control.upper.headway_floor", None, flag=False,
           help="research: hold the headway asked for even below the smallest string-stable "
           "one for the link (by default the agents widen to it); the TTC emergency layer "
           "stays on"),
    Option("lookahead", "lookahead", integer, metavar="R",
           help="vehicles ahead each car listens to (default 1: the predecessor only)"),
    Option("lookahead-topology", "lookahead_topology", str,
           help="with --lookahead R >= 2: the nearest R (preds, default) or predecessor and "
           "leader"),
    Option("leader", "leader", str,
           help="kinematic (default: exactly the profile) or driven (a platoon car tracking "
           "it)"),
    Option("duration", "duration_s", finite, metavar="S",
           help="default: the scenario's"),
    Option("seed", "seed", integer,
           help="random seed (default 0)"),
    Option("backend", "backend", str,
           help="process (default: one agent process per vehicle) or inproc"),
    Option("fault", "faults", str, metavar="SPEC", repeat=True,
           help=f"{FAULT_SPECS} (repeatable)"),
    Option("maneuver", "maneuvers", str, metavar="SPEC", repeat=True,
           help="join:ID@T[:tail|front|K] (K: in front of vehicle K), leave:ID@T, split:ID@T, "
           "merge:ID@T: vehicle ID's driver asks for it at T (repeatable)"),
    Option("platoon", "platoon", str,
           help="platoon name (default p1)"),
    Option("no-wake", "wake", None, flag=False,
           help="every vehicle's drag as alone (by default the platoon's wake lowers it: "
           "platoon.sim.car.wake)"),
    Option("vehicle-models", "vehicle_models", _names, metavar="M[,M...]",
           help="the vehicles' models, one for all or one per vehicle front to back: "
           f"{', '.join(VEHICLE_MODELS)} (default: the first)"),
    Option("latency-ms", "v2v.latency_ms", finite, group=V2V_GROUP,
           help="base one-way latency (default 0)"),
    Option("jitter-ms", "v2v.jitter_ms", finite, group=V2V_GROUP,
           help="uniform jitter +- around the latency"),
    Option("loss", "v2v.loss", finite, group=V2V_GROUP,
           help="message loss probability 0..1"),
    Option("burst-len", "v2v.burst_len", finite, group=V2V_GROUP,
           help="mean loss burst length in messages (Gilbert-Elliott); 1 = independent"),
    Option("bsm-hz", "v2v.bsm_hz", finite, group=V2V_GROUP,
           help="BSM rate (default 10 Hz)"),
)  # fmt: skip
OPTION: Final = {o.name: o for o in OPTIONS}


def option_named(name: str) -> Option | None:
    """The row of ``OPTIONS`` a name means: platoon-sim's (``latency-ms``), or written with
    underscores as a field is (``latency_ms``)."""
    return OPTION.get(name.replace("_", "-"))


def add_options(parser: argparse.ArgumentParser, names: Iterable[str] | None = None) -> None:
    """``OPTIONS`` (or the rows ``names``) as ``parser``'s options: ``--NAME``, each absent
    one None (a repeatable one []), so that :func:`with_options` changes only what was given."""
    groups: dict[str, argparse._ArgumentGroup] = {}
    rows = OPTIONS if names is None else tuple(OPTION[n] for n in names)
    for o in rows:
        where: argparse._ActionsContainer = parser
        if o.group is not None:
            if o.group not in groups:
                groups[o.group] = parser.add_argument_group(o.group)
            where = groups[o.group]
        if o.parse is None:
            where.add_argument(f"--{o.name}", action="store_const", const=o.flag, help=o.help)
            continue
        choices = o.choices()
        metavar = o.metavar or ("{" + ",".join(map(str, choices)) + "}" if choices else None)
        if o.repeat:
            where.add_argument(
                f"--{o.name}", type=o.parse, action="append", default=[], metavar=metavar,
                help=o.help,
            )  # fmt: skip
        else:
            where.add_argument(f"--{o.name}", type=o.parse, metavar=metavar, help=o.help)


def _shown(value: object) -> str:
    return repr(value) if isinstance(value, str) else str(value)


def with_options(config: SimConfig, values: Mapping[str, object]) -> SimConfig:
    """``config`` with the options ``values`` (by name; each as its ``parse`` made it, a list of
    them for a repeatable one, which adds to the field's list; None or [] changes nothing),
    validated as a TOML file is. A ConfigError naming the option, the problem and the value
    otherwise (``--loss: expected <= 1.0, got 1.5``)."""
    changes: dict[str, object] = {}
    given: dict[str, tuple[Option, object]] = {}
    for name, value in values.items():
        o = OPTION[name]
        if value is None or (o.repeat and not value):
            continue
        if o.repeat:
            assert isinstance(value, list)
            current = get_field(config, o.path)
            assert isinstance(current, list)
            value = [*current, *value]
        changes[o.path] = value
        given[o.path] = (o, value)
    try:
        return set_fields(config, changes)
    except FieldError as exc:
        path = exc.path.partition("[")[0]  # faults[0]: the list's field
        if path not in given:
            raise
        o, value = given[path]
        raise ConfigError(f"--{o.name}: {exc.problem}, got {_shown(value)}") from None
