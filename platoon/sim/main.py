"""``platoon-sim`` (run a scenario) and ``platoon-compare`` (overlay run folders).

Each ``*_main(argv)`` parses, builds a typed configuration and calls a ``run``. Any
:class:`~platoon.errors.PlatoonError` and any usage error ends with exit status 2 and one line on
stderr naming the problem.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from platoon.cmdline import Parser, StopOnce, finite, guarded, signals_deferred
from platoon.errors import ConfigError, InputError
from platoon.sim.config import (
    OPTIONS,
    SimConfig,
    add_options,
    car_models,
    faults,
    load_config,
    run_duration_s,
    with_options,
)
from platoon.v2v.zenoh_io import add_zenoh_arguments, options_from_args

if TYPE_CHECKING:
    from platoon.sim.outputs.records import Summary
    from platoon.sim.outputs.result import RunResult
    from platoon.sim.outputs.step_record import RecordOptions
    from platoon.sim.scene.scenarios import Scenario
    from platoon.v2v.zenoh_io import ZenohOptions


def build_sim_config(args: argparse.Namespace) -> SimConfig:
    """The run's configuration: ``--config``'s (or the defaults) with the options of
    ``platoon.sim.config.OPTIONS`` that were given, every value checked by the configuration's
    own constraints; then what no single field says (a known scenario, faults that name
    vehicles of this platoon, options that need the process backend)."""
    from platoon.sim.scene.scenarios import scenario_names

    cfg = load_config(args.config) if args.config else SimConfig()
    config = with_options(cfg, {o.name: getattr(args, o.dest) for o in OPTIONS})
    if args.scenario is not None and config.scenario not in scenario_names():
        known = ", ".join(scenario_names())
        raise ConfigError(f"unknown scenario {config.scenario!r} (known: {known})")
    faults(config)  # a bad one is a usage error before anything runs
    car_models(config)  # (unknown models, or as many as neither one nor the vehicles)
    if config.backend == "inproc" and (args.realtime or args.external_agents or args.certs):
        raise ConfigError("--realtime, --external-agents and --certs need --backend process")
    if config.backend == "inproc" and args.dashboard:
        raise ConfigError("--dashboard needs --backend process (the agents' telemetry is Zenoh)")
    # --pace is the run's, not the configuration's: no Struct holds it.
    if args.pace is not None and args.pace <= 0.0:
        raise ConfigError(f"--pace must be > 0 (got {args.pace})")
    if args.pace is not None and args.realtime:
        raise ConfigError("--pace paces a lockstep run; --realtime runs on the wall clock")
    return config


def sim_parser() -> argparse.ArgumentParser:
    p = Parser(prog="platoon-sim", description="Run a CACC platoon scenario.")
    add_options(p)  # every option that sets a field of the configuration
    p.add_argument(
        "--realtime",
        action="store_true",
        help="pace on the wall clock (process backend); default: lockstep",
    )
    p.add_argument(
        "--external-agents",
        action="store_true",
        help="spawn no agents; wait for N to join (process backend)",
    )
    p.add_argument(
        "--certs",
        type=Path,
        metavar="DIR",
        help="platoon-keys folder (vehicles 0..N-1, sim) to use instead of fresh keys; "
        "tls/ endpoints then use its sim pair",
    )
    add_zenoh_arguments(p)
    p.add_argument("--config", type=Path, metavar="TOML", help="a run configuration file")
    p.add_argument(
        "--out",
        type=Path,
        metavar="DIR",
        help="write summary.json, config.toml, timeseries.csv.gz, run.mcap and platoon.png",
    )
    p.add_argument("--json", action="store_true", help="print the summary as JSON, nothing else")
    g = p.add_argument_group("dashboard")
    g.add_argument(
        "--dashboard",
        action="store_true",
        help="serve the live dashboard while the run goes (process backend; paced to real "
        "time unless --pace or --realtime)",
    )
    g.add_argument(
        "--dashboard-port", type=int, default=8765, metavar="P", help="its port (default 8765)"
    )
    g.add_argument(
        "--pace",
        type=finite,
        metavar="X",
        help="lockstep at most X times real time (default: unpaced; 1 with --dashboard)",
    )
    return p


class DashboardChild:
    """``--dashboard``: ``platoon-dashboard`` as a child process (the simulator never imports
    the dashboard: it is the layer above), joined to the world's Zenoh network with the same
    options, and stopped when the run ends, however it ends (SIGTERM, then SIGKILL)."""

    STOP_S = 5.0

    def __init__(self, args: argparse.Namespace, platoon: str) -> None:
        self.args = args
        self.platoon = platoon
        self.proc: Any = None

    def argv(self, endpoint: str) -> list[str]:
        a = self.args
        argv = [sys.executable, "-m", "platoon.dashboard.main", "--port", str(a.dashboard_port)]
        argv += ["--platoon", self.platoon]
        if a.zenoh_mode == "client":
            argv += ["--zenoh-mode", "client"]
            for e in a.zenoh_connect:
                argv += ["--zenoh-connect", e]
        else:
            argv += ["--zenoh-connect", endpoint]
        if a.zenoh_config is not None:
            argv += ["--zenoh-config", str(a.zenoh_config)]
        if a.certs is not None:
            argv += ["--certs", str(a.certs)]
        if a.out is not None:  # GET /api/runs: this run's folder and those beside it
            argv += ["--runs", str(a.out.resolve().parent)]
        return argv

    def start(self, endpoint: str) -> None:
        import subprocess

        # Its lines go to stderr: with --json, stdout carries the summary and nothing else.
        self.proc = subprocess.Popen(self.argv(endpoint), stdout=sys.stderr)

    def stop(self) -> None:
        import subprocess

        proc = self.proc
        if proc is None or proc.poll() is not None:
            return
        proc.terminate()
        try:
            proc.wait(timeout=self.STOP_S)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def check_port_free(port: int) -> None:
    """--dashboard-port must be free before the run starts (an InputError, one line)."""
    import socket

    if not 0 < port <= 65535:
        raise InputError(f"--dashboard-port {port}: not a TCP port")
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("127.0.0.1", port))
        except OSError as exc:
            raise InputError(
                f"--dashboard-port {port}: cannot listen there ({exc.strerror or exc})"
            ) from None


def _human_summary(s: Summary) -> str:
    impact = s.collision_speed_mps
    lines = [
        f"{s.scenario}: {s.vehicles} vehicles, {s.controller.upper()} "
        f"h={s.headway_s} s,"
        f" {s.sim_s:.1f} s simulated in {s.timing.wall_s:.2f} s ({s.backend})",
        f"collision: {s.collision}"
        + ("" if impact is None else f" at {impact:.2f} m/s")
        + f"   min gap {s.min_gap_m:.2f} m   string stable: "
        f"{s.string_stable}   headway held up to {s.headway_held_max_s:.3f} s",
        "L2 accel amplification: " + " ".join(f"{r:.3f}" for r in s.amplification_l2_accel),
        "follower  rms e (m)  max|e| (m)  rms time-gap err (s)  max|a| (m/s2)  min gap (m)",
    ]
    for f in s.followers:
        tg = f.rms_time_gap_error_s
        lines.append(
            f"{f.index:>8}  {f.rms_spacing_error_m:>9.3f}"
            f"  {f.max_abs_spacing_error_m:>10.3f}"
            f"  {('-' if tg is None else f'{tg:.4f}'):>20}  {f.max_abs_accel_mps2:>13.2f}"
            f"  {f.min_gap_m:>11.2f}"
        )
    return "\n".join(lines)


class Progress:
    """A long run shows it is alive: simulated time and the real-time factor on stderr, while
    stderr is a terminal and the summary is not JSON (tqdm, a well-kept progress bar rather
    than carriage returns by hand); nothing otherwise."""

    def __init__(self, enabled: bool) -> None:
        self._bar: Any = None
        self._enabled = enabled
        self._wall0 = time.perf_counter()

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc: object) -> None:
        if self._bar is not None:
            self._bar.close()

    def update(self, sim_s: float, total_s: float) -> None:
        if not self._enabled:
            return
        if self._bar is None:
            import shutil

            from tqdm import tqdm

            size = shutil.get_terminal_size()
            self._bar = tqdm(
                total=round(total_s, 2), file=sys.stderr, desc="simulated", leave=False,
                bar_format="{desc} {n:.1f}/{total:.1f} s |{bar}|{postfix}",
                # a terminal that does not tell its size (a bare pty: 0 x 0) still gets a bar
                ncols=size.columns, nrows=size.lines,
            )  # fmt: skip
            self._wall0 = time.perf_counter()
        wall = time.perf_counter() - self._wall0
        self._bar.n = round(sim_s, 2)
        self._bar.set_postfix_str(f"{sim_s / wall:.1f}x real time" if wall > 0 else "")


def simulate(
    config: SimConfig,
    scenario: Scenario,
    progress: Callable[[float, float], None] | None = None,
    workdir: Path | None = None,
    zenoh_opts: ZenohOptions | None = None,
    realtime: bool = False,
    external_agents: bool = False,
    certs: Path | None = None,
    pace: float | None = None,
    on_open: Callable[[str], None] | None = None,
    record: RecordOptions | None = None,
) -> RunResult:
    """One run of ``config`` on its backend (platoon-sim's, and each run of a sweep's);
    ``scenario``: the one made from it; ``pace``: a lockstep run kept to that many times real
    time (None: as fast as it goes). The rest is the process backend's (``workdir``: where
    the agents' keys and logs go, None: a temporary folder; ``on_open``: called with the
    endpoint where the dashboard joins, once its Zenoh session is open). ``record``: where
    the record streams (default: the whole trace back in the result, no run folder)."""
    if config.backend == "inproc":
        from platoon.sim.backends.inproc import run_inproc

        return run_inproc(config, scenario=scenario, progress=progress, pace=pace, record=record)
    from platoon.sim.backends.process import run_process

    return run_process(
        config,
        zenoh_opts,
        realtime=realtime,
        external_agents=external_agents,
        workdir=workdir,
        certs=certs,
        progress=progress,
        scenario=scenario,
        pace=pace,
        on_open=on_open,
        record=record,
    )


def run_sim(config: SimConfig, out: Path | None, as_json: bool, args: argparse.Namespace) -> int:
    from platoon.sim.outputs.metrics import summarize
    from platoon.sim.outputs.records import summary_json

    if out is not None:
        from platoon.sim.outputs.artifacts import prepare_run_folder

        prepare_run_folder(out)  # before the run: a folder that cannot be written loses nothing
    # The scenario first, once: a leader trace that cannot be used ends before the run, and
    # what was repaired in one that can is said before it starts.
    from platoon.sim.config import run_scenario

    scenario = run_scenario(config)
    for warning in scenario.warnings:
        sys.stderr.write(f"platoon-sim: {warning}\n")
    from platoon.sim.outputs.step_record import RecordOptions, check_disk

    # The record streams as the run goes (memory stays flat however long it runs): with --out
    # into the run folder (run.mcap, timeseries.csv.gz), without it only into the summary.
    record = RecordOptions(folder=out, keep_trace=False)
    if out is not None:
        duration = run_duration_s(config, scenario)
        check_disk(out, (round(duration / config.control.dt_s) + 1) * config.vehicles)
    pace = args.pace
    dashboard = None
    if args.dashboard:
        check_port_free(args.dashboard_port)
        dashboard = DashboardChild(args, config.platoon)
        if pace is None and not args.realtime:
            pace = 1.0  # a person watches it
    with Progress(enabled=not as_json and sys.stderr.isatty()) as progress:
        try:
            result = simulate(
                config,
                scenario,
                progress=progress.update,
                workdir=None if out is None else out / "agents",
                zenoh_opts=options_from_args(args),
                realtime=args.realtime,
                external_agents=args.external_agents,
                certs=args.certs,
                pace=pace,
                on_open=None if dashboard is None else dashboard.start,
                record=record,
            )
        finally:
            if dashboard is not None:
                with signals_deferred():
                    dashboard.stop()
    with signals_deferred() as signals:  # the run is over: what it made is kept whole
        summary = summarize(result)
        if out is not None:
            from platoon.sim.outputs.artifacts import write_run_folder

            write_run_folder(out, result, summary)
        print(summary_json(summary) if as_json else _human_summary(summary))
        sys.stdout.flush()
    # Everything is kept: from here to the exit a signal could only turn a complete run's
    # status into a kill.
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, signal.SIG_IGN)
    if any(e.kind == "interrupted" for e in summary.events) or signals:
        sys.stderr.write("interrupted: the summary covers the run up to the stop\n")
        return 130
    return 0


def sim_main(argv: Sequence[str] | None = None) -> int:
    args = sim_parser().parse_args(argv)
    # SIGTERM (systemd, a scheduler, kill) ends a run like Ctrl-C: the agents are stopped and
    # the run folder is written up to the last whole tick; signals after the first wait.
    StopOnce().install()
    return guarded(lambda: run_sim(build_sim_config(args), args.out, args.json, args))


def compare_main(argv: Sequence[str] | None = None) -> int:
    p = Parser(
        prog="platoon-compare",
        description="Overlay several run folders (from platoon-sim --out) in one figure.",
    )
    p.add_argument("runs", nargs="+", type=Path, metavar="RUN_DIR")
    p.add_argument("-o", "--output", type=Path, required=True, metavar="PNG")
    p.add_argument("--title", default="")
    args = p.parse_args(argv)

    def run() -> int:
        from platoon.sim.outputs.artifacts import TIMESERIES, read_timeseries
        from platoon.sim.outputs.plots import plot_runs

        runs = []
        for d in args.runs:
            try:
                s = json.loads((d / "summary.json").read_text())
            except FileNotFoundError:
                raise InputError(
                    f"{d}: no summary.json (not a platoon-sim --out folder?)"
                ) from None
            except (OSError, json.JSONDecodeError) as exc:
                raise InputError(f"{d}/summary.json: cannot read it ({exc})") from None
            label = f"{s['controller'].upper()} h={s['headway_s']:g} s"
            runs.append((label, read_timeseries(d / TIMESERIES), float(s["headway_s"])))
            worst = max((f["rms_time_gap_error_s"] or 0.0) for f in s["followers"])
            print(
                f"{d}: {label}, {s['scenario']}, worst rms time-gap error {worst:.4f} s, "
                f"collision {s['collision']}"
            )
        plot_runs(runs, args.output, title=args.title)
        print(f"wrote {args.output}")
        return 0

    return guarded(run)


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(sim_main())
