"""``platoon-experiment falsify``: a search for the worst run, over the leader's behaviour, a
fault, the headway asked and the run's seed, on a Dask cluster.

The search is scipy's ``differential_evolution`` (Storn and Price, J. Global Optim. 11 (1997)
341): a population of parameter vectors in a box, each generation's trial vectors evaluated
together through its ``workers`` map, which here maps over the cluster (``ClusterMap``: a
local cluster of worker processes, or ``--scheduler ADDRESS``, as ``platoon-experiment
sweep``'s runs). ``updating="deferred"`` (a generation's trials are independent, so they run
in parallel), ``polish=False`` (a gradient polish means nothing on a simulator's
piecewise-constant output), ``tol=0`` (the budget ends the search, not the population's
spread). The search is repeatable: its random numbers come from ``--seed``, every run's from
its own searched seed, and a run's result does not depend on the worker it ran on.

The parameter vector (``Space``; bounds in the constants below, each with its reason):

- the leader: it cruises at ``v0_mps`` for ``LEAD_IN_S``, then drives ``--segments`` K
  segments, each of a duration (``segK_s``) and a target acceleration (``segK_accel_mps2``),
  then holds its speed for ``SETTLE_S``. The acceleration moves towards each target at a
  limited jerk: ``brake_jerk_mps3`` (searched) when it falls, ``JERK_UP_MPS3`` when it rises;
  the speed stays within 0 (a car that stops stands until a segment pushes) and
  ``SPEED_MAX_MPS``. ``leader_motion`` renders it at the control step as a ``time_s,speed_mps``
  trace, which each run replays exactly as ``platoon-sim --leader-profile`` does (the same
  file, the same reader);
- a fault: ``fault`` (an integer) picks one of ``--faults`` (default all of ``FAULT_KINDS``):
  none; ``v2v-blackout`` (every link's BSMs lost, the simulator's radio fault: it stands for a
  loss burst too) from ``fault_at`` (a fraction of the leader's active time, lead-in and
  segments: every fault falls where the leader does something) for ``fault_len_s``;
  ``radar-dropout`` of follower ``fault_vehicle`` (vehicle 0, the leader, has no target: its
  follower is taken) from ``fault_at`` for ``fault_len_s``; ``kill-agent`` of vehicle
  ``fault_vehicle`` (an integer; 0 is the leader's agent: its BSMs end, its car drives on) at
  ``fault_at``; a killed follower's car is its driver's and its own AEB's
  (``platoon.sim.car.takeover``), which a headway below about 0.6 s does not save behind a hard
  brake (``--faults none,v2v-blackout,radar-dropout`` searches the agent's own promise). A
  cut-in's moment is not searched: the simulator's cut-in is a scenario of its own on a road
  with lanes, not something that goes with a replayed leader;
- ``headway_s`` asked (fixed by ``--headway``) and the run's ``seed`` (an integer: the sensor
  noise and the radio's random streams; fixed by ``--run-seed``).

Integers are searched as scipy's ``integrality`` does (rounded, each value an equal share of
its range); times are rounded to the control step and the headway to 1 ms, so that the fault
specs and the command line that replay a case say exactly what ran.

The objective: the run's ``min_gap_m`` (default) or ``min_ttc_s`` (``--objective``), minimised.
Both are at most 0 for a collision (gap <= 0 ends a run at that step, so a collision's gap is
between 0 and minus the closing speed times the control step: deeper, on the whole, for a
harder impact); a run in which no one closes in has no time to collision, which counts as +inf.

The budget: ``--budget N`` evaluations, never more. The population is 10 per searched
parameter (Storn and Price's rule of thumb), fewer when the budget would otherwise make less
than ``MIN_GENERATIONS`` generations, at least 5 (scipy's smallest), and where a size down to
three quarters of that divides the budget, the largest such. Trial vectors past the budget in
the last generation are not run and count as +inf, which never replaces a population member
(scipy's own rule for its ``maxfun``).

What ``--out DIR`` gets:

- ``worst_leader.csv``: the worst case's leader, ``time_s,speed_mps``, the file that run read;
- ``worst.json``: its parameters, fault specs (``--fault`` strings), headway, seed, objective
  and the ``platoon-sim`` command line that replays it (``command``, ``argv``), with what that
  replay gave when the search ran it at its end (``replay``: it must reproduce the objective
  exactly; if not, the search says so and ends with status 1);
- ``evaluations.csv``: every evaluation in the order run (``evaluation`` from 1,
  ``generation`` from 0, the initial population), its decoded parameters, its fault specs,
  the objective and the run's wall time on its worker (``wall_s``);
- ``search.png``: the objective per evaluation with the running worst, above the worst case's
  leader speed and acceleration with its fault.

``--json`` prints one object (``summary``): the worst case (as in worst.json, without the
replay), ``evaluations`` used, ``budget``, ``population``, ``generations``,
``first_collision_evaluation`` (null if none) and the search's wall time.
"""

from __future__ import annotations

import argparse
import csv
import functools
import io
import json
import math
import shlex
import sys
import tempfile
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Final

import numpy as np

from platoon.cmdline import Parser, finite
from platoon.errors import ConfigError
from platoon.experiments.cluster import add_cluster_arguments, dask_client

if TYPE_CHECKING:
    from distributed import Client

    from platoon.sim.outputs.records import Summary

# A parameter vector, as scipy hands it over or as a list.
Vector = np.ndarray | Sequence[float]

# --- the box ----------------------------------------------------------------------------
# The leader starts cruising between 54 and 119 km/h (an arterial road to a motorway).
V0_MPS: Final = (15.0, 33.0)
# Target accelerations within the Fusion's capability: up to ISO 15622's ACC limit above
# 20 m/s, 2 m/s^2 (the car can do more at low speed, 4.4 m/s^2 from rest; kept to one limit
# for simplicity), down to 9 m/s^2 (the controllers' decel_max_mps2, under the tyre limit of
# 9.5 m/s^2 in VehicleParams).
ACCEL_MPS2: Final = (-9.0, 2.0)
# The jerk of a falling acceleration (braking onset): from a little under a hard human brake
# application (UN R157's reference driver brakes at 1.2 g/s, 11.8 m/s^3, and its AEB at
# 1.44 g/s, as the criticality-metrics catalogue's longitudinal-jerk page gives them) up to
# what the car's brakes can do (a step to 9 m/s^2 through the Fusion's 0.30 s first-order brake
# lag starts at 9 / 0.3 = 30 m/s^3, which is also the followers' own braking jerk limit).
BRAKE_JERK_MPS3: Final = (10.0, 30.0)
# A rising acceleration (a brake let go, the throttle) at ISO 15622's upper comfort jerk: it
# opens gaps, so how fast it comes matters less to the followers.
JERK_UP_MPS3: Final = 5.0
# A segment: short enough to alternate within a follower's response (about a second), long
# enough for one to stop the fastest start at 9 m/s^2 (3.7 s) or to climb 16 m/s at 2 m/s^2.
SEGMENT_S: Final = (0.5, 8.0)
# The followers' set speed (UpperParams.set_speed_mps, 130 km/h): a faster leader only drives
# away from them.
SPEED_MAX_MPS: Final = 36.0
# A formed platoon meets the first segment, not its start-up.
LEAD_IN_S: Final = 2.0
# After the last segment the leader holds its speed while the string answers: a follower's
# response lasts a few of Gamma(s) = 1/(h s + 1)'s time constants and the low-level lag, under
# a second each at h <= 1 s; 10 s leaves room for eight cars behind one another.
SETTLE_S: Final = 10.0
# A blackout from the time a BSM goes stale (V2VParams.stale_after_s), shorter is not noticed,
# to longer than any segment, so that one can cover a whole manoeuvre.
BLACKOUT_S: Final = (0.5, 20.0)
HEADWAY_S: Final = (0.2, 1.0)
# The run seeds searched: more than any budget visits.
SEED_MAX: Final = 9999

FAULT_KINDS: Final = ("none", "v2v-blackout", "radar-dropout", "kill-agent")
OBJECTIVES: Final = ("min_gap_m", "min_ttc_s")
DEFAULT_BUDGET: Final = 200
DEFAULT_SEGMENTS: Final = 4
MIN_POPULATION: Final = 5  # scipy's smallest (its 'best2bin' strategy needs five)
MIN_GENERATIONS: Final = 4
PER_PARAMETER: Final = 10  # population per searched parameter (Storn and Price)
HEADWAY_DECIMALS: Final = 3  # 1 ms

WORST_CSV = "worst_leader.csv"
WORST_JSON = "worst.json"
EVALUATIONS_CSV = "evaluations.csv"
SEARCH_PNG = "search.png"


# --- the parameter vector ----------------------------------------------------------------


@dataclass(frozen=True)
class Dim:
    """One searched parameter: its name, bounds (inclusive) and whether it is an integer."""

    name: str
    lo: float
    hi: float
    integer: bool = False


@dataclass(frozen=True)
class Case:
    """A decoded parameter vector: one run."""

    v0_mps: float
    brake_jerk_mps3: float
    segments: tuple[tuple[float, float], ...]  # (duration_s, target accel_mps2)
    faults: tuple[str, ...]  # --fault specs
    headway_s: float
    seed: int

    def leader(self) -> dict[str, Any]:
        return {
            "v0_mps": self.v0_mps,
            "brake_jerk_mps3": self.brake_jerk_mps3,
            "segments": [{"duration_s": d, "accel_mps2": a} for d, a in self.segments],
        }


def _on_step(t_s: float, dt_s: float) -> float:
    return round(round(t_s / dt_s) * dt_s, 9)


@dataclass(frozen=True)
class Space:
    """The box the search moves in, and how a vector in it becomes a run (module docstring).
    ``headway_s`` / ``run_seed``: fixed (not searched) when given."""

    vehicles: int = 8
    segments: int = DEFAULT_SEGMENTS
    fault_kinds: tuple[str, ...] = FAULT_KINDS
    headway_s: float | None = None
    run_seed: int | None = None
    headway_floor: bool = True
    dt_s: float = 0.01

    @property
    def dims(self) -> list[Dim]:
        d = [Dim("v0_mps", *V0_MPS), Dim("brake_jerk_mps3", *BRAKE_JERK_MPS3)]
        for k in range(1, self.segments + 1):
            d += [Dim(f"seg{k}_s", *SEGMENT_S), Dim(f"seg{k}_accel_mps2", *ACCEL_MPS2)]
        kinds = self.fault_kinds
        if len(kinds) > 1:
            d.append(Dim("fault", 0, len(kinds) - 1, integer=True))
        if kinds != ("none",):
            d.append(Dim("fault_at", 0.0, 1.0))
        if "v2v-blackout" in kinds or "radar-dropout" in kinds:
            d.append(Dim("fault_len_s", *BLACKOUT_S))
        if "kill-agent" in kinds or "radar-dropout" in kinds:
            d.append(Dim("fault_vehicle", 0, self.vehicles - 1, integer=True))
        if self.headway_s is None:
            d.append(Dim("headway_s", *HEADWAY_S))
        if self.run_seed is None:
            d.append(Dim("seed", 0, SEED_MAX, integer=True))
        return d

    def values(self, x: Vector) -> dict[str, float]:
        """The vector by parameter name (integers rounded as scipy rounds them)."""
        dims = self.dims
        if len(x) != len(dims):
            raise ValueError(f"expected {len(dims)} parameters, got {len(x)}")
        return {
            d.name: float(round(v)) if d.integer else float(v)
            for d, v in zip(dims, list(x), strict=True)
        }

    def case(self, x: Vector) -> Case:
        p = self.values(x)
        dt = self.dt_s
        segments = tuple(
            (max(dt, _on_step(p[f"seg{k}_s"], dt)), p[f"seg{k}_accel_mps2"])
            for k in range(1, self.segments + 1)
        )
        kinds = self.fault_kinds
        kind = kinds[int(p["fault"])] if len(kinds) > 1 else kinds[0]
        faults: tuple[str, ...] = ()
        if kind != "none":
            active_s = LEAD_IN_S + sum(d for d, _ in segments)
            t0 = _on_step(p["fault_at"] * active_s, dt)
            if kind == "v2v-blackout":
                t1 = _on_step(t0 + p["fault_len_s"], dt)
                faults = (f"v2v-blackout:{t0:.10g}-{t1:.10g}",)
            elif kind == "radar-dropout":
                t1 = _on_step(t0 + p["fault_len_s"], dt)
                vid = max(1, int(p["fault_vehicle"]))
                faults = (f"radar-dropout:{vid}@{t0:.10g}-{t1:.10g}",)
            else:
                faults = (f"kill-agent:{int(p['fault_vehicle'])}@{t0:.10g}",)
        headway = self.headway_s
        if headway is None:
            headway = round(p["headway_s"], HEADWAY_DECIMALS)
        seed = self.run_seed if self.run_seed is not None else int(p["seed"])
        return Case(p["v0_mps"], p["brake_jerk_mps3"], segments, faults, headway, seed)

    def sim_args(self, case: Case, leader_csv: str | Path) -> list[str]:
        """platoon-sim's options that run ``case`` with its leader in ``leader_csv``."""
        args = ["--backend", "inproc", "--vehicles", str(self.vehicles)]
        args += ["--leader-profile", str(leader_csv)]
        args += ["--headway", repr(case.headway_s), "--seed", str(case.seed)]
        if not self.headway_floor:
            args.append("--no-headway-floor")
        for spec in case.faults:
            args += ["--fault", spec]
        return args


# --- the leader --------------------------------------------------------------------------


def leader_motion(case: Case, dt_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The leader's time, speed and acceleration at every control step (module docstring).

    The acceleration is held over each step (so the speed at the samples is exact); it moves
    towards the segment's target by at most brake_jerk dt when it falls and JERK_UP dt when it
    rises. It stops pushing when the speed could no longer end the push (falling at the brake
    jerk) within SPEED_MAX_MPS, and a speed that would go below zero stops the car there."""
    targets: list[float] = [0.0] * round(LEAD_IN_S / dt_s)
    for duration, accel in case.segments:
        targets += [accel] * round(duration / dt_s)
    targets += [0.0] * round(SETTLE_S / dt_s)
    down, up = case.brake_jerk_mps3 * dt_s, JERK_UP_MPS3 * dt_s
    v, a = case.v0_mps, 0.0
    speeds, accels = [v], [a]
    for target in targets:
        if target > 0.0 and v + a * a / (2.0 * case.brake_jerk_mps3) >= SPEED_MAX_MPS:
            target = 0.0
        if target < 0.0 and v <= 0.0:
            target = 0.0  # standing: the brakes hold
        a = max(target, a - down) if target < a else min(target, a + up)
        v += a * dt_s
        if v <= 0.0:
            v, a = 0.0, 0.0
        elif v > SPEED_MAX_MPS:
            v, a = SPEED_MAX_MPS, 0.0
        speeds.append(v)
        accels.append(a)
    t = np.round(np.arange(len(speeds)) * dt_s, 9)
    return t, np.asarray(speeds), np.asarray(accels)


def leader_csv(case: Case, dt_s: float) -> str:
    """The leader as platoon-sim's ``--leader-profile`` reads it (speeds to 1 um/s)."""
    t, v, _ = leader_motion(case, dt_s)
    lines = ["time_s,speed_mps"]
    lines += [f"{ti:g},{vi:.6f}" for ti, vi in zip(t.tolist(), v.tolist(), strict=True)]
    return "\n".join(lines) + "\n"


# --- one evaluation ----------------------------------------------------------------------


def run_case(space: Space, case: Case) -> Summary:
    """The run summary of ``case``, run as platoon-sim runs ``space.sim_args(case, ...)`` in
    process: the same options, the same leader file (a temporary one), the same scenario,
    simulation and summary."""
    with tempfile.TemporaryDirectory(prefix="falsify-") as tmp:
        path = Path(tmp) / WORST_CSV
        path.write_text(leader_csv(case, space.dt_s))
        return run_sim_args(space.sim_args(case, path))


def run_sim_args(sim_args: Sequence[str]) -> Summary:
    """The summary of platoon-sim's run of ``sim_args`` (its options), without a run folder:
    ``run_sim``'s configuration, scenario, simulation and summary."""
    from platoon.sim.config import run_scenario
    from platoon.sim.main import build_sim_config, sim_parser, simulate
    from platoon.sim.outputs.metrics import summarize
    from platoon.sim.outputs.step_record import RecordOptions

    c = build_sim_config(sim_parser().parse_args(list(sim_args)))
    scenario = run_scenario(c)
    result = simulate(c, scenario, record=RecordOptions(folder=None, keep_trace=False))
    return summarize(result)


def objective_value(summary: Summary, objective: str) -> float:
    """The summary's field ``objective`` (one of OBJECTIVES); a TTC never defined is inf."""
    value = getattr(summary, objective)
    return math.inf if value is None else float(value)


@dataclass(frozen=True)
class Objective:
    """What the search minimises: ``objective`` of the run of the vector's case."""

    space: Space
    objective: str = "min_gap_m"

    def __call__(self, x: np.ndarray) -> float:
        return objective_value(run_case(self.space, self.space.case(x)), self.objective)


def _timed(func: Callable[[np.ndarray], float], x: np.ndarray) -> tuple[float, float]:
    """``func(x)`` on a worker, with its wall time there."""
    t0 = time.perf_counter()
    value = func(x)
    return value, time.perf_counter() - t0


@dataclass
class Evaluation:
    evaluation: int  # from 1, in the order run
    generation: int  # 0: the initial population
    x: np.ndarray
    value: float
    wall_s: float


@dataclass
class ClusterMap:
    """``differential_evolution``'s ``workers``: ``func`` mapped over the Dask cluster, results
    in the iterable's order; at most ``budget`` evaluations in all (past it, +inf without a
    run). Every evaluation is kept in ``evaluations``; ``on_generation`` hears of each map."""

    client: Client
    budget: int
    on_generation: Callable[[ClusterMap], None] | None = None
    evaluations: list[Evaluation] = field(default_factory=list)
    generations: int = 0

    def __call__(self, func: Callable[[np.ndarray], float], iterable: Iterable[Any]) -> list[float]:
        xs = [np.asarray(x, dtype=float) for x in iterable]
        n = max(0, min(len(xs), self.budget - len(self.evaluations)))
        futures = self.client.map(functools.partial(_timed, func), xs[:n], pure=False)
        results: list[tuple[float, float]] = self.client.gather(futures)
        for x, (value, wall) in zip(xs, results, strict=False):
            self.evaluations.append(
                Evaluation(len(self.evaluations) + 1, self.generations, x, value, wall)
            )
        self.generations += 1
        if self.on_generation is not None:
            self.on_generation(self)
        return [value for value, _ in results] + [math.inf] * (len(xs) - n)


def population_plan(budget: int, parameters: int) -> tuple[int, int]:
    """(population, generations) for ``budget`` evaluations of ``parameters`` searched ones
    (module docstring); population x generations >= budget, the last generation cut short
    when it is more."""
    if budget < MIN_POPULATION:
        raise ConfigError(f"--budget must be at least {MIN_POPULATION} evaluations (got {budget})")
    target = max(MIN_POPULATION, min(PER_PARAMETER * parameters, budget // MIN_GENERATIONS))
    size = target
    for s in range(target, max(MIN_POPULATION, math.ceil(0.75 * target)) - 1, -1):
        if budget % s == 0:
            size = s
            break
    return size, math.ceil(budget / size)


def initial_population(dims: Sequence[Dim], size: int, rng: np.random.Generator) -> np.ndarray:
    """A Latin hypercube of ``size`` vectors in the box (scipy's default initialisation, but
    of any size); an integer parameter takes each of its values with an equal share."""
    from scipy.stats import qmc

    u = np.asarray(qmc.LatinHypercube(d=len(dims), rng=rng).random(size), dtype=float)
    pop = np.empty_like(u)
    for j, d in enumerate(dims):
        if d.integer:
            pop[:, j] = np.minimum(np.floor(d.lo + u[:, j] * (d.hi - d.lo + 1)), d.hi)
        else:
            pop[:, j] = d.lo + u[:, j] * (d.hi - d.lo)
    return pop


@dataclass
class Search:
    """A finished search: its space, every evaluation, and the plan it followed."""

    space: Space
    objective: str
    evaluations: list[Evaluation]
    budget: int
    population: int
    generations: int
    wall_s: float
    seed: int

    @property
    def worst(self) -> Evaluation:
        return min(self.evaluations, key=lambda e: e.value)  # the first of equals

    def first_collision(self) -> int | None:
        return next((e.evaluation for e in self.evaluations if e.value <= 0.0), None)


def search(
    space: Space,
    objective: str,
    budget: int,
    client: Client,
    seed: int = 0,
    on_generation: Callable[[ClusterMap], None] | None = None,
) -> Search:
    """Differential evolution over ``space`` within ``budget`` evaluations on ``client``'s
    cluster (module docstring)."""
    from scipy.optimize import differential_evolution

    dims = space.dims
    size, generations = population_plan(budget, len(dims))
    rng = np.random.default_rng([seed, 0x46414C53])  # "FALS": the search's own stream
    cmap = ClusterMap(client, budget, on_generation)
    t0 = time.perf_counter()
    differential_evolution(
        Objective(space, objective),
        [(d.lo, d.hi) for d in dims],
        maxiter=generations - 1,
        init=initial_population(dims, size, rng),
        tol=0.0,
        atol=0.0,
        polish=False,
        updating="deferred",
        workers=cmap,
        integrality=[d.integer for d in dims],
        rng=rng,
    )
    wall = time.perf_counter() - t0
    return Search(space, objective, cmap.evaluations, budget, size, cmap.generations, wall, seed)


# --- the command line --------------------------------------------------------------------


def add_parser(subparsers: argparse._SubParsersAction[Parser]) -> None:
    p = subparsers.add_parser(
        "falsify",
        help="search for the worst run (leader, fault, headway, seed) on a Dask cluster",
        description="Search for the run with the smallest gap (or time to collision) over "
        "the leader's jerk-limited acceleration segments, a fault, the headway asked and "
        "the run's seed, with differential evolution on a Dask cluster.",
    )
    p.add_argument(
        "--budget",
        type=int,
        default=DEFAULT_BUDGET,
        metavar="N",
        help=f"evaluations (runs), never more (default {DEFAULT_BUDGET})",
    )
    p.add_argument(
        "--vehicles", type=int, default=8, help="platoon size including the leader (default 8)"
    )
    p.add_argument(
        "--segments",
        type=int,
        default=DEFAULT_SEGMENTS,
        metavar="K",
        help=f"the leader's acceleration segments (default {DEFAULT_SEGMENTS})",
    )
    p.add_argument(
        "--headway", type=finite, metavar="S", help="fix the headway asked (default: searched)"
    )
    p.add_argument(
        "--no-headway-floor",
        action="store_true",
        help="research: the agents hold the headway asked even below their link's floor",
    )
    p.add_argument(
        "--faults",
        default=",".join(FAULT_KINDS),
        metavar="KIND,...",
        help=f"the fault kinds searched, of {', '.join(FAULT_KINDS)} (default all)",
    )
    p.add_argument(
        "--objective",
        choices=OBJECTIVES,
        default=OBJECTIVES[0],
        help="what is minimised (default min_gap_m)",
    )
    p.add_argument("--seed", type=int, default=0, help="the search's random seed (default 0)")
    p.add_argument(
        "--run-seed", type=int, metavar="S", help="fix the runs' seed (default: searched)"
    )
    add_cluster_arguments(p)
    p.add_argument("--json", action="store_true", help="print the result as JSON, nothing else")
    p.add_argument(
        "--out",
        type=Path,
        metavar="DIR",
        help="write worst_leader.csv, worst.json, evaluations.csv and search.png",
    )
    p.set_defaults(run=run)


def _say(line: str) -> None:
    sys.stderr.write(f"falsify: {line}\n")
    sys.stderr.flush()


def space_from_args(args: argparse.Namespace) -> Space:
    """The search's space, every option checked before anything runs (a ConfigError naming the
    problem otherwise)."""
    from platoon.sim.main import build_sim_config, sim_parser

    if not 1 <= args.segments <= 20:
        raise ConfigError(f"--segments must be within 1..20 (got {args.segments})")
    kinds = tuple(k.strip() for k in args.faults.split(","))
    for k in kinds:
        if k not in FAULT_KINDS:
            raise ConfigError(
                f"--faults: unknown fault kind {k!r} (known: {', '.join(FAULT_KINDS)})"
            )
    if len(set(kinds)) != len(kinds):
        raise ConfigError(f"--faults {args.faults}: a kind named twice")
    if args.workers is not None and args.workers < 1:
        raise ConfigError(f"--workers must be at least 1 (got {args.workers})")
    if args.workers is not None and args.scheduler:
        raise ConfigError("--workers is for the local cluster; not with --scheduler")
    if args.run_seed is not None and args.run_seed < 0:
        raise ConfigError(f"--run-seed must be >= 0 (got {args.run_seed})")
    # platoon-sim's own checks of the options every run shares (--vehicles, --headway).
    base = ["--backend", "inproc", "--vehicles", str(args.vehicles)]
    if args.headway is not None:
        base += ["--headway", repr(args.headway)]
    config = build_sim_config(sim_parser().parse_args(base))
    space = Space(
        vehicles=config.vehicles,
        segments=args.segments,
        fault_kinds=kinds,
        headway_s=args.headway,
        run_seed=args.run_seed,
        headway_floor=not args.no_headway_floor,
        dt_s=config.control.dt_s,
    )
    population_plan(args.budget, len(space.dims))  # a budget too small for a population
    return space


def run(args: argparse.Namespace) -> int:
    space = space_from_args(args)
    out: Path | None = args.out
    if out is not None:
        from platoon.sim.outputs.artifacts import prepare_run_folder

        prepare_run_folder(out)
    size, generations = population_plan(args.budget, len(space.dims))

    def progress(cmap: ClusterMap) -> None:
        best = min(e.value for e in cmap.evaluations)
        _say(
            f"generation {cmap.generations}/{generations}: {len(cmap.evaluations)}/"
            f"{args.budget} evaluations, worst {args.objective} {best:.3f}"
        )

    with dask_client(args.scheduler, args.workers) as (client, where):
        _say(
            f"{args.budget} evaluations ({generations} generation{'s' * (generations > 1)} "
            f"of {size}, "
            f"{len(space.dims)} parameters) on {where}"
        )
        result = search(space, args.objective, args.budget, client, args.seed, progress)
    summary = result_summary(result)
    status = 0
    if out is not None:
        status = write_out(out, result, summary)
    if args.json:
        print(json.dumps(summary))
    else:
        w = summary["worst"]
        print(
            f"worst {args.objective} {w[args.objective]:.3f} (collision: {w['collision']}) at "
            f"evaluation {w['evaluation']} of {result.evaluations[-1].evaluation} in "
            f"{result.wall_s:.1f} s; first collision at evaluation "
            f"{summary['first_collision_evaluation'] or 'none'}"
        )
        faults = " ".join(w["faults"]) or "none"
        print(f"faults: {faults}; headway {w['headway_s']} s; seed {w['seed']}")
        if out is not None:
            print(f"replay: {json.loads((out / WORST_JSON).read_text())['command']}")
    return status


# --- the results -------------------------------------------------------------------------


def case_record(space: Space, e: Evaluation, objective: str) -> dict[str, Any]:
    case = space.case(e.x)
    return {
        "evaluation": e.evaluation,
        objective: e.value,
        "collision": e.value <= 0.0,
        "parameters": space.values(e.x),
        "leader": case.leader(),
        "faults": list(case.faults),
        "headway_s": case.headway_s,
        "seed": case.seed,
    }


def result_summary(result: Search) -> dict[str, Any]:
    space = result.space
    return {
        "objective": result.objective,
        "worst": case_record(space, result.worst, result.objective),
        "evaluations": len(result.evaluations),
        "budget": result.budget,
        "population": result.population,
        "generations": result.generations,
        "first_collision_evaluation": result.first_collision(),
        "vehicles": space.vehicles,
        "segments": space.segments,
        "fault_kinds": list(space.fault_kinds),
        "headway_floor": space.headway_floor,
        "search_seed": result.seed,
        "wall_s": result.wall_s,
    }


def write_out(out: Path, result: Search, summary: dict[str, Any]) -> int:
    """``--out``'s files (module docstring); the worst case replayed from them. 1 if the
    replay does not give the search's value exactly, else 0."""
    from platoon.sim.outputs.artifacts import write_atomically

    space = result.space
    worst = result.worst
    case = space.case(worst.x)
    leader = (out / WORST_CSV).resolve()
    write_atomically(leader, leader_csv(case, space.dt_s).encode())
    argv = ["platoon-sim", *space.sim_args(case, leader)]
    replay = run_sim_args(argv[1:])
    value = objective_value(replay, result.objective)
    record = dict(summary["worst"])
    record.update(
        vehicles=space.vehicles,
        headway_floor=space.headway_floor,
        command=shlex.join(argv),
        argv=argv,
        replay={
            "min_gap_m": replay.min_gap_m,
            "min_ttc_s": replay.min_ttc_s,
            "collision": replay.collision,
            "reproduced": value == worst.value,
        },
    )
    write_atomically(out / WORST_JSON, (json.dumps(record, indent=2) + "\n").encode())
    write_evaluations(out / EVALUATIONS_CSV, result)
    plot_search(out / SEARCH_PNG, result)
    if value != worst.value:
        _say(
            f"the replay of the worst case gave {result.objective} {value!r}, the search "
            f"{worst.value!r}: not reproduced"
        )
        return 1
    return 0


def write_evaluations(path: Path, result: Search) -> None:
    from platoon.sim.outputs.artifacts import write_atomically

    space = result.space
    names = [d.name for d in space.dims]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["evaluation", "generation", *names, "faults", result.objective, "wall_s"])
    for e in result.evaluations:
        values = space.values(e.x)
        cells = [
            space.fault_kinds[int(values[n])] if n == "fault" else _num(values[n]) for n in names
        ]
        faults = " ".join(space.case(e.x).faults)
        w.writerow([e.evaluation, e.generation, *cells, faults, repr(e.value), repr(e.wall_s)])
    write_atomically(path, buf.getvalue().encode())


def _num(v: float) -> str:
    return str(int(v)) if v.is_integer() and abs(v) < 1e15 else repr(v)


def plot_search(path: Path, result: Search) -> None:
    """The objective per evaluation (collisions red) with the running worst and the generations'
    boundaries; below, the worst case's leader with its fault."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    space, objective = result.space, result.objective
    evs = result.evaluations
    n = np.array([e.evaluation for e in evs])
    f = np.array([e.value for e in evs])
    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(8.0, 7.0))
    ok = np.isfinite(f)
    hit = ok & (f <= 0.0)
    ax.scatter(n[ok & ~hit], f[ok & ~hit], s=9, color="tab:blue", label="evaluation")
    ax.scatter(n[hit], f[hit], s=14, color="tab:red", label="collision")
    ax.step(n, np.minimum.accumulate(np.where(ok, f, np.inf)), where="post", color="black",
            label="worst so far")  # fmt: skip
    for g in range(1, result.generations):
        ax.axvline(g * result.population + 0.5, color="0.85", lw=0.8, zorder=0)
    ax.axhline(0.0, color="tab:red", lw=0.8, ls="--")
    ax.set_xlabel("evaluation")
    ax.set_ylabel(objective)
    floor = "on" if space.headway_floor else "off"
    ax.set_title(
        f"falsify: {space.vehicles} vehicles, headway floor {floor}, {len(evs)} evaluations "
        f"({result.generations} generations of {result.population})",
        fontsize=9,
    )
    ax.legend(fontsize=8)
    worst = result.worst
    case = space.case(worst.x)
    t, v, a = leader_motion(case, space.dt_s)
    ax2.plot(t, v * 3.6, color="tab:blue")
    ax2.set_xlabel("time (s)")
    ax2.set_ylabel("leader speed (km/h)", color="tab:blue")
    ax3 = ax2.twinx()
    ax3.plot(t, a, color="tab:orange", lw=0.9)
    ax3.set_ylabel("leader acceleration (m/s$^2$)", color="tab:orange")
    from platoon.sim.config import KillFault, RadarDropout, parse_fault

    for spec in case.faults:
        fault = parse_fault(spec, space.vehicles)
        if isinstance(fault, KillFault):
            ax2.axvline(fault.t_s, color="tab:red", lw=1.0)
        elif isinstance(fault, RadarDropout):
            ax2.axvspan(fault.t0_s, fault.t1_s, color="tab:purple", alpha=0.15)
        else:
            ax2.axvspan(fault[0], fault[1], color="tab:red", alpha=0.15)
    ax2.set_title(
        f"worst case (evaluation {worst.evaluation}): {objective} {worst.value:.3f}, "
        f"h = {case.headway_s} s, seed {case.seed}, {' '.join(case.faults) or 'no fault'}",
        fontsize=9,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
