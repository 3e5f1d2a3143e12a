"""``platoon-experiment sweep``: every combination of the ``--set`` values, each an independent run
of the simulator, on a Dask cluster (``dask.distributed``).

By default the runs go to a local cluster of worker processes on this machine (one thread each:
a run is pure Python and holds the GIL); ``--scheduler ADDRESS`` sends them to an existing
cluster instead, so a sweep that outgrows one machine gets more workers, not other code. The
workers write the run folders themselves, so every worker must see ``--out`` at the same path
(one machine, or a shared file system).

``--set NAME=V1,V2,...`` (repeatable) names any field of the run configuration
(``platoon.sim.config.SimConfig`` and the Structs in it) by one of:

- platoon-sim's option name, from the table both commands share (``platoon.sim.config.OPTIONS``):
  ``headway``, ``duration``, ``loss``, ``latency-ms`` (or ``latency_ms``), ``controller``,
  ``seed``, ``vehicles``, ``scenario``, ``fault``, ... - every option that sets a field, but
  for the flag ``--no-headway-floor`` (sweep its field: ``headway_floor=true,false``); the
  same name sets the same field with the same value as the option does;
- a dotted path (``v2v.stale_after_s``, ``control.upper.wk_radps``) or any unambiguous end of
  one (``upper.wk_radps``, ``stale_after_s``).

A value's text converts as its option's does (``headway``: a finite number), and for a field no
option sets, by msgspec from text as its type says; either way it is checked by the
configuration's own constraints, as in a TOML file (``--set loss=2: expected <= 1.0``). A list
field takes a TOML array (``'v2v.blackouts=[[5, 15]]'``) or one string as a list of one
(``fault=v2v-blackout:5-15``: the run's faults are that one, those of ``--config`` replaced).

What a sweep writes in ``--out``:

- ``runs/<run>/``: one folder per combination, as ``platoon-sim --out`` writes it (summary.json,
  config.toml, timeseries.csv.gz and run.mcap, streamed as the run goes, so a worker's memory
  does not grow with a run's length; platoon.png with ``--figures``, which costs about 2 s a
  run, several times a short run: ``platoon-compare`` draws it from the folder when
  wanted); ``<run>`` names the swept fields and values
  (``control.upper.headway_s=0.6__v2v.loss=0.1``). summary.json is written last and whole, so
  a folder with one holds a finished run: a sweep run again with the same ``--out`` runs only
  the combinations without one (and refuses a folder whose finished run has another
  configuration).
- ``sweep.csv``: one row per run, sorted by the swept values (so two sweeps of the same runs
  give the same bytes). Columns: ``run`` (the folder's name); one per ``--set``, named as given
  (the value as the configuration holds it); then the summary's figures (DESIGN.md), flattened:
  nested objects as dotted names (``v2v.loss_ratio``, ``inputs.rejected``); a list of numbers
  ``X`` as ``X_max`` and ``X_min`` (``amplification_l2_accel_max``); the followers' records as
  ``followers.K_max`` and ``followers.K_min`` for each figure K (``followers.min_gap_m_min``);
  ``events`` as their number and ``events.KIND`` the number of each kind. Left out: ``timing``
  (wall clock, different every run), ``inputs.rejected_by_vehicle`` (it stays in the run
  folders) and a summary column named as a ``--set`` (the same value).
- ``heatmap.png``: ``--metric`` (a numeric column, default ``min_gap_m``) over two swept
  parameters (``--axes X,Y``, default the first two with more than one value); with more swept
  parameters, each cell is the worst case over the others, which the title says. Worst is the
  lowest for gaps, times to collision and string stability (names with ``gap_m``, ``ttc_s``,
  ``string_stable``), the highest otherwise; ``--worst`` overrides it.
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import io
import itertools
import json
import math
import re
import sys
import time
import tomllib
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import msgspec

from platoon.cmdline import Parser
from platoon.config import FieldError, field_paths, get_field, set_fields, to_toml
from platoon.errors import ConfigError, InputError
from platoon.experiments.cluster import add_cluster_arguments, dask_client
from platoon.sim.config import OPTION, OPTIONS, Option, SimConfig, add_options, faults, option_named

if TYPE_CHECKING:
    from platoon.sim.outputs.records import Summary

RUNS = "runs"
SWEEP_CSV = "sweep.csv"
HEATMAP_PNG = "heatmap.png"
# platoon.sim.outputs.artifacts.SUMMARY (not imported here: numpy, matplotlib)
SUMMARY = "summary.json"
CONFIG = "config.toml"
DEFAULT_METRIC = "min_gap_m"
# The option that sets a field (its text converts as the option's does).
OPTION_OF_FIELD = {o.path: o for o in OPTIONS}
# Columns for which the lowest value is the worst case (a margin); for any other, the highest.
LOW_IS_WORST = ("gap_m", "ttc_s", "string_stable")
MAX_RUN_NAME = 200  # a folder name stays well within the 255 bytes file systems allow
Scalar = str | int | float | bool | None


@dataclass(frozen=True)
class Axis:
    """One ``--set``: the name as given, the configuration field, the values (as the
    configuration holds them, in order)."""

    name: str
    path: str
    values: tuple[Any, ...]


@dataclass(frozen=True)
class Combination:
    run: str  # the run folder's name
    params: tuple[Any, ...]  # one per axis
    config: SimConfig


# --- the command line --------------------------------------------------------------------


def add_parser(subparsers: argparse._SubParsersAction[Parser]) -> None:
    p = subparsers.add_parser(
        "sweep",
        help="run every combination of --set values on a Dask cluster",
        description="Run every combination of the --set values (each an independent run of "
        "the simulator) on a Dask cluster: one run folder each, a summary CSV and a heat map.",
    )
    p.add_argument(
        "--set",
        action="append",
        default=[],
        dest="sets",
        metavar="NAME=V1,V2,...",
        help="a run-configuration field and its values (repeatable): one of platoon-sim's "
        "options (headway, loss, latency-ms, burst-len, controller, seed, ...), a dotted path "
        "(v2v.stale_after_s, control.upper.wk_radps) or an unambiguous end of one",
    )
    add_options(p, ("scenario", "vehicles", "duration", "seed"))  # platoon-sim's, for every run
    p.add_argument(
        "--backend",
        default="inproc",
        metavar="{" + ",".join(map(str, OPTION["backend"].choices())) + "}",
        help="inproc (default: each run in its worker) or process (agent processes per run)",
    )
    p.add_argument("--config", type=Path, metavar="TOML", help="a run configuration to start from")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="the sweep's folder")
    p.add_argument(
        "--figures",
        action="store_true",
        help="draw each run's platoon.png too (about 2 s a run; platoon-compare draws one later "
        "from its folder)",
    )
    p.add_argument(
        "--metric",
        default=DEFAULT_METRIC,
        metavar="COLUMN",
        help=f"the heat map's column of sweep.csv (default {DEFAULT_METRIC}; e.g. "
        "amplification_l2_accel_max, followers.max_abs_spacing_error_m_max)",
    )
    p.add_argument(
        "--worst",
        choices=["low", "high"],
        help="which end of --metric is the worst case (default: low for gaps, times to "
        "collision and string stability, high otherwise)",
    )
    p.add_argument(
        "--axes", metavar="X,Y", help="the heat map's two --set names (default: the first two)"
    )
    add_cluster_arguments(p)
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    t0 = time.perf_counter()
    base = base_config(args)
    axes = [parse_axis(base, text) for text in args.sets]
    if not axes:
        raise ConfigError("sweep: give at least one --set NAME=V1,V2,...")
    seen: dict[str, str] = {}
    for axis in axes:
        if axis.path in seen:
            raise ConfigError(f"--set {axis.name}: the same field as --set {seen[axis.path]}")
        seen[axis.path] = axis.name
    plot_axes = heatmap_axes(axes, args.axes)
    if args.workers is not None and args.workers < 1:
        raise ConfigError(f"--workers must be at least 1 (got {args.workers})")
    if args.workers is not None and args.scheduler:
        raise ConfigError("--workers is for the local cluster; not with --scheduler")
    combos = combinations(base, axes)
    out: Path = args.out
    from platoon.sim.outputs.artifacts import prepare_run_folder

    prepare_run_folder(out)
    (out / RUNS).mkdir(exist_ok=True)
    summaries: dict[str, dict[str, Any]] = {}
    for c in combos:
        done = finished_summary(out / RUNS / c.run, c.config)
        if done is not None:
            summaries[c.run] = done
    todo = [c for c in combos if c.run not in summaries]
    failed: dict[str, str] = {}
    if todo:
        try:
            failed = run_on_dask(
                todo, out, summaries, len(combos), args.scheduler, args.workers, args.figures
            )
        except KeyboardInterrupt:  # Ctrl-C, SIGTERM: what finished is kept, in its folder
            n = sum(finished_summary(out / RUNS / c.run, c.config) is not None for c in combos)
            sys.stderr.write(
                f"interrupted: {n} of {len(combos)} runs finished in {out}; "
                "the same command runs the rest\n"
            )
            return 130
    else:
        _say(f"all {len(combos)} runs already finished in {out}")
    rows = [summary_row(axes, c, summaries[c.run]) for c in combos if c.run in summaries]
    write_csv(out / SWEEP_CSV, rows)
    wall_s = time.perf_counter() - t0
    print(
        f"{out / SWEEP_CSV}: {len(rows)} runs ({len(todo) - len(failed)} ran, "
        f"{len(combos) - len(todo)} kept) in {wall_s:.1f} s"
    )
    if failed:
        for name, why in failed.items():
            sys.stderr.write(f"sweep: run {name} failed: {why}\n")
        sys.stderr.write(f"sweep: {len(failed)} runs failed; run the sweep again to retry them\n")
        return 1
    worst_low = args.worst == "low" if args.worst else any(k in args.metric for k in LOW_IS_WORST)
    plot_heatmap(rows, plot_axes, axes, args.metric, worst_low, out / HEATMAP_PNG, base)
    over = " x ".join(a.name for a in plot_axes if a is not None)
    print(f"{out / HEATMAP_PNG}: {args.metric} over {over}")
    return 0


def _say(line: str) -> None:
    sys.stderr.write(f"sweep: {line}\n")
    sys.stderr.flush()


# --- the runs' configurations ------------------------------------------------------------


def base_config(args: argparse.Namespace) -> SimConfig:
    """The configuration every run starts from, built and checked as platoon-sim builds its
    own from the same options."""
    from platoon.sim.main import build_sim_config, sim_parser

    ns = sim_parser().parse_args([])
    ns.scenario, ns.vehicles, ns.duration = args.scenario, args.vehicles, args.duration
    ns.seed, ns.backend, ns.config = args.seed, args.backend, args.config
    return build_sim_config(ns)


def split_values(text: str) -> list[str]:
    """``0.1,0.2`` -> ["0.1", "0.2"]; a comma inside brackets or quotes does not split
    (``[[5, 15]],[]``)."""
    parts: list[str] = []
    depth, quote, start = 0, "", 0
    for i, ch in enumerate(text):
        if quote:
            quote = "" if ch == quote else quote
        elif ch in "\"'":
            quote = ch
        elif ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        elif ch == "," and depth == 0:
            parts.append(text[start:i])
            start = i + 1
    parts.append(text[start:])
    return [p.strip() for p in parts]


def resolve_name(name: str, paths: Sequence[str]) -> str:
    """The configuration field a ``--set`` name means (module docstring)."""
    option = option_named(name)
    if option is not None and option.parse is None:
        field = option.path.rpartition(".")[2]
        raise ConfigError(
            f"--set {name}: platoon-sim's flag, which takes no values; sweep its field "
            f"instead ({field}=true,false)"
        )
    if option is not None:
        return option.path
    if name in paths:
        return name
    matches = [p for p in paths if p.endswith("." + name)]
    if len(matches) == 1:
        return matches[0]
    if matches:
        raise ConfigError(f"--set {name}: ambiguous, one of {', '.join(matches)}")
    groups = sorted({p.split(".")[0] for p in paths if "." in p})
    raise ConfigError(
        f"--set {name}: no such run-configuration field (one of platoon-sim's options such as "
        f"headway, loss, latency-ms, seed, or a dotted path under {', '.join(groups)})"
    )


def _value(text: str, field_type: msgspec.inspect.Type, option: Option | None) -> object:
    """A ``--set`` value as the configuration's conversion takes it: a TOML array or table;
    for a field an option sets, the option's conversion of the text (a repeatable one's as a
    list of one); otherwise the text, or for a list field one string as a list of one."""
    if text[:1] in "[{":
        try:
            return tomllib.loads(f"v = {text}")["v"]
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"not a TOML value ({exc})") from None
    if option is not None and option.parse is not None:
        try:
            value = option.parse(text)
        except (ValueError, argparse.ArgumentTypeError) as exc:
            raise ConfigError(str(exc)) from None
        return [value] if option.repeat else value
    if isinstance(field_type, msgspec.inspect.ListType | msgspec.inspect.TupleType):
        return [text]
    return text


def parse_axis(base: SimConfig, text: str) -> Axis:
    """``--set NAME=V1,V2,...`` -> an Axis whose every value the configuration accepts."""
    name, sep, rest = text.partition("=")
    name = name.strip()
    if not sep or not name or not rest.strip():
        raise ConfigError(f"--set {text!r}: expected NAME=V1,V2,...")
    paths = field_paths(SimConfig)
    path = resolve_name(name, list(paths))
    values: list[Any] = []
    for item in split_values(rest):
        if not item:
            raise ConfigError(f"--set {text!r}: an empty value")
        try:
            value = _value(item, paths[path], OPTION_OF_FIELD.get(path))
            config = set_fields(base, {path: value})
        except FieldError as exc:  # the problem, with the field's path if another's
            why = exc.problem if exc.path.partition("[")[0] == path else str(exc)
            raise ConfigError(f"--set {name}={item}: {why}") from None
        except ConfigError as exc:
            raise ConfigError(f"--set {name}={item}: {exc}") from None
        value = get_field(config, path)
        if value in values:
            raise ConfigError(f"--set {name}: {item} is given twice")
        values.append(value)
    return Axis(name, path, tuple(sorted(values, key=_order)))


def _order(value: object) -> tuple[int, Any]:
    """A total order of the values of one field: numbers by value, anything else by its
    JSON text (deterministic rows, whatever order the values were given in)."""
    if isinstance(value, int | float) and not isinstance(value, bool):
        return (0, value)
    if isinstance(value, bool | str):
        return (1, str(value))
    return (2, json.dumps(msgspec.to_builtins(value)))


def _text(value: object) -> str:
    if isinstance(value, str):
        return value
    return json.dumps(msgspec.to_builtins(value), separators=(",", ":"))


def run_name(axes: Sequence[Axis], params: Sequence[Any]) -> str:
    """The run folder's name: ``path=value`` per axis, joined by ``__``. A value with
    characters a file name should not hold is written safely with a hash of the exact one
    (two values never share a folder)."""
    parts = []
    for axis, value in zip(axes, params, strict=True):
        raw = _text(value)
        safe = re.sub(r"[^A-Za-z0-9._:@+-]", "_", raw)
        if safe != raw:
            safe += "~" + hashlib.sha1(raw.encode()).hexdigest()[:8]
        parts.append(f"{axis.path}={safe}")
    name = "__".join(parts)
    if len(name) > MAX_RUN_NAME:
        name = name[: MAX_RUN_NAME - 13] + "~" + hashlib.sha1(name.encode()).hexdigest()[:12]
    return name


def combinations(base: SimConfig, axes: Sequence[Axis]) -> list[Combination]:
    """Every combination, in sorted order, each checked as platoon-sim checks a run before it
    starts (its faults, its scenario or leader trace)."""
    from platoon.sim.scene.scenarios import make_scenario

    combos = []
    made: set[tuple[str, int, float, str | None, str | None]] = set()
    for params in itertools.product(*(a.values for a in axes)):
        changes = {a.path: msgspec.to_builtins(v) for a, v in zip(axes, params, strict=True)}
        config = set_fields(base, changes)
        faults(config)
        key = (
            config.scenario,
            config.seed,
            config.control.dt_s,
            config.leader_profile,
            config.road,
        )
        if key not in made:
            scenario = make_scenario(*key)
            for warning in scenario.warnings:
                _say(warning)
            made.add(key)
        combos.append(Combination(run_name(axes, params), tuple(params), config))
    return combos


# --- the runs ----------------------------------------------------------------------------


def finished_summary(folder: Path, config: SimConfig) -> dict[str, Any] | None:
    """The summary of a finished run of ``config`` in ``folder``, or None if it has none (never
    run, or stopped before its end). A finished run of another configuration is an
    InputError: a sweep does not overwrite what it did not make."""
    try:
        text = (folder / SUMMARY).read_text()
        summary: dict[str, Any] = json.loads(text)
        held = (folder / CONFIG).read_bytes()
    except (OSError, ValueError):
        return None
    if held != to_toml(config):
        raise InputError(
            f"{folder}: holds a finished run of another configuration than this sweep's "
            "(another --scenario, --vehicles, --duration, ...?); use another --out"
        )
    return summary


def run_one(config: SimConfig, folder: str, figure: bool) -> Summary:
    """One combination, on a worker: the run, its folder (as platoon-sim --out writes it,
    summary.json last and whole; platoon.png if ``figure``), and its summary for the sweep."""
    from platoon.sim.main import simulate
    from platoon.sim.outputs.artifacts import prepare_run_folder, write_run_folder
    from platoon.sim.outputs.metrics import summarize
    from platoon.sim.outputs.step_record import RecordOptions
    from platoon.sim.scene.scenarios import make_scenario

    out = Path(folder)
    prepare_run_folder(out)
    c = config
    scenario = make_scenario(c.scenario, c.seed, c.control.dt_s, c.leader_profile, c.road)
    # Streamed into the folder as platoon-sim --out does (timeseries.csv.gz and run.mcap as
    # the run goes): a worker's memory does not grow with the run's length.
    record = RecordOptions(folder=out, keep_trace=False)
    result = simulate(config, scenario, workdir=out / "agents", record=record)
    summary = summarize(result)
    write_run_folder(out, result, summary, figure=figure)
    return summary


def run_on_dask(
    todo: Sequence[Combination],
    out: Path,
    summaries: dict[str, dict[str, Any]],
    total: int,
    scheduler: str | None,
    workers: int | None,
    figures: bool,
) -> dict[str, str]:
    """Run ``todo`` on the cluster; each finished run's summary goes into ``summaries``. A
    progress bar on a terminal, a line per finished run otherwise. Returns the runs that
    failed, with why."""
    from distributed import as_completed

    from platoon.sim.outputs.records import summary_json

    failed: dict[str, str] = {}
    kept = total - len(todo)
    with dask_client(scheduler, workers) as (client, where):
        _say(f"{total} runs, {kept} already finished in {out}, {len(todo)} to run on {where}")
        if not client.scheduler_info().get("workers"):
            _say("the cluster has no workers yet: waiting for some")
        futures = {
            client.submit(
                run_one, c.config, str((out / RUNS / c.run).resolve()), figures, pure=False
            ): c
            for c in todo
        }
        bar = _bar(total, kept)
        try:
            for future in as_completed(futures):
                c = futures.pop(future)
                try:
                    # the JSON round trip: the same numbers as a kept run's summary.json
                    summaries[c.run] = json.loads(summary_json(future.result()))
                except Exception as exc:  # a run's failure is reported; the others go on
                    failed[c.run] = f"{type(exc).__name__}: {exc}".splitlines()[0]
                done = len(summaries) + len(failed)
                if bar is not None:
                    bar.update(1)
                else:
                    _say(f"{'failed' if c.run in failed else 'ran'} {c.run} ({done}/{total})")
        finally:
            if bar is not None:
                bar.close()
    return failed


def _bar(total: int, kept: int) -> Any:
    if not sys.stderr.isatty():
        return None
    import shutil

    from tqdm import tqdm

    size = shutil.get_terminal_size()  # a terminal that does not tell (a bare pty: 0 x 0): 80
    return tqdm(
        total=total, initial=kept, file=sys.stderr, desc="sweep", unit="run",
        ncols=size.columns, nrows=size.lines,
    )  # fmt: skip


# --- the table and the heat map ----------------------------------------------------------

# Not in sweep.csv: the wall clock (different every run) and the per-vehicle detail.
LEFT_OUT = frozenset({"timing", "inputs.rejected_by_vehicle"})


def _number(v: object) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _extremes(out: dict[str, Scalar], key: str, values: Sequence[Any]) -> None:
    nums = [float(v) for v in values if _number(v)]
    out[f"{key}_max"] = max(nums) if nums else None
    out[f"{key}_min"] = min(nums) if nums else None


def flatten(summary: dict[str, Any]) -> dict[str, Scalar]:
    """The summary's figures as scalar columns (module docstring)."""
    out: dict[str, Scalar] = {}

    def walk(key: str, value: Any) -> None:
        if key in LEFT_OUT:
            return
        if key == "events":
            out["events"] = len(value)
            for kind, n in sorted(Counter(str(e.get("kind")) for e in value).items()):
                out[f"events.{kind}"] = n
        elif isinstance(value, dict):
            for k, v in value.items():
                walk(f"{key}.{k}" if key else str(k), v)
        elif isinstance(value, list):
            if value and all(isinstance(v, dict) for v in value):
                names = dict.fromkeys(k for rec in value for k in rec if k != "index")
                for k in names:
                    _extremes(out, f"{key}.{k}", [rec.get(k) for rec in value])
            elif all(_number(v) for v in value):
                _extremes(out, key, value)
            else:  # text (warnings): how many
                out[f"{key}_count"] = len(value)
        else:
            out[key] = value

    walk("", summary)
    return out


def summary_row(axes: Sequence[Axis], c: Combination, summary: dict[str, Any]) -> dict[str, Scalar]:
    row: dict[str, Scalar] = {"run": c.run}
    for axis, value in zip(axes, c.params, strict=True):
        row[axis.name] = value if isinstance(value, int | float | str) else _text(value)
    for k, v in flatten(summary).items():
        row.setdefault(k, v)
    return row


def _cell(v: Scalar) -> str:
    return "" if v is None else str(v)


def write_csv(path: Path, rows: Sequence[dict[str, Scalar]]) -> None:
    """The rows as CSV, columns in the order they first appear; written whole or not at all."""
    from platoon.sim.outputs.artifacts import write_atomically

    columns = list(dict.fromkeys(k for row in rows for k in row))
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(columns)
    for row in rows:
        w.writerow([_cell(row.get(k)) for k in columns])
    write_atomically(path, buf.getvalue().encode())


def heatmap_axes(axes: Sequence[Axis], spec: str | None) -> tuple[Axis, Axis | None]:
    """The heat map's x and y parameters (--axes, or the first two swept ones)."""
    if spec:
        by_name = {a.name: a for a in axes}
        names = [n.strip() for n in spec.split(",")]
        if len(names) != 2 or names[0] == names[1] or not all(n in by_name for n in names):
            raise ConfigError(
                f"--axes {spec}: expected two different --set names, of {', '.join(by_name)}"
            )
        return by_name[names[0]], by_name[names[1]]
    swept = [a for a in axes if len(a.values) > 1] or list(axes)
    return swept[0], (swept[1] if len(swept) > 1 else None)


def metric_value(row: dict[str, Scalar], metric: str) -> float:
    v = row.get(metric)
    if v is None:
        return math.nan
    if isinstance(v, str):
        raise InputError(f"--metric {metric}: not a number ({v!r} in run {row['run']})")
    return float(v)


def heatmap_grid(
    rows: Sequence[dict[str, Scalar]],
    ax_x: Axis,
    ax_y: Axis | None,
    metric: str,
    worst_low: bool,
) -> Any:
    """``metric`` as a (len(y values), len(x values)) array: each cell the worst case (the
    lowest if ``worst_low``, else the highest) over the runs at that x and y, NaN where no
    run has a value."""
    import numpy as np

    if rows and not any(metric in row for row in rows):
        numeric = [k for k, v in rows[0].items() if _number(v) or isinstance(v, bool)]
        raise InputError(
            f"--metric {metric}: not a column of sweep.csv (the runs are kept; numeric "
            f"columns: {', '.join(numeric)})"
        )
    xs = [_text(v) for v in ax_x.values]
    ys = [_text(v) for v in ax_y.values] if ax_y is not None else [""]
    grid = np.full((len(ys), len(xs)), np.nan)
    for row in rows:
        j = xs.index(_text(row[ax_x.name]))
        i = ys.index(_text(row[ax_y.name])) if ax_y is not None else 0
        v = metric_value(row, metric)
        if math.isnan(v):  # no value (a time to collision where nobody closed in)
            continue
        old = grid[i, j]
        if math.isnan(old) or (v < old if worst_low else v > old):
            grid[i, j] = v
    return grid


def plot_heatmap(
    rows: Sequence[dict[str, Scalar]],
    plot_axes: tuple[Axis, Axis | None],
    axes: Sequence[Axis],
    metric: str,
    worst_low: bool,
    path: Path,
    base: SimConfig,
) -> None:
    """``heatmap_grid`` drawn: non-finite cells grey, every cell's value written in it, and
    the title says over which parameters the worst case was taken."""
    ax_x, ax_y = plot_axes
    grid = heatmap_grid(rows, ax_x, ax_y, metric, worst_low)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    xs = [_text(v) for v in ax_x.values]
    ys = [_text(v) for v in ax_y.values] if ax_y is not None else [""]
    others = [a.name for a in axes if a is not ax_x and a is not ax_y and len(a.values) > 1]
    finite = np.isfinite(grid)
    fig, ax = plt.subplots(figsize=(1.6 + 1.1 * len(xs), 1.6 + 0.8 * len(ys)))
    cmap = plt.get_cmap("RdYlGn" if worst_low else "RdYlGn_r").copy()
    cmap.set_bad("lightgrey")
    im = ax.imshow(np.ma.masked_invalid(grid), cmap=cmap, origin="lower", aspect="auto")
    for i in range(len(ys)):
        for j in range(len(xs)):
            text = f"{grid[i, j]:.3g}" if finite[i, j] else str(grid[i, j])
            ax.text(j, i, text, ha="center", va="center", fontsize=8)
    ax.set_xticks(range(len(xs)), xs)
    ax.set_xlabel(ax_x.name)
    ax.set_yticks(range(len(ys)), ys)
    ax.set_ylabel(ax_y.name if ax_y is not None else "")
    fig.colorbar(im, ax=ax, label=metric)
    swept = {a.path for a in axes}
    title = f"{metric}: " + ", ".join(
        [base.scenario] * ("scenario" not in swept)
        + [f"{base.vehicles} vehicles"] * ("vehicles" not in swept)
    )
    if others:
        title += f"\nworst case ({'lowest' if worst_low else 'highest'}) over {', '.join(others)}"
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
