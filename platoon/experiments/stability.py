"""``platoon-experiment string-stability``: |Gamma(jw)| measured against the linearised loop.

What it runs (in-process backend, lockstep and deterministic; ``sensors = "ideal"``, exact
readings, so that the loop's own response is measured apart from the sensors' noise; unsigned
BSMs at 100 Hz, which the frequency response does not depend on):

- the leader is a platoon car (``SimConfig.leader = "driven"``) tracking a sum of sinusoids
  around 25 m/s (``MultiSineLeader``), ``ACCEL_AMP_MPS2`` = 0.012 m/s^2 of acceleration per
  component. At that amplitude every limit stays inactive, and each run checks it: no brake
  (the low-level loop stays in throttle mode, no actuator switching; coasting at 25 m/s needs
  about -0.25 m/s^2), the throttle inside (0, 1), |a_des| below the 2 m/s^2 comfort limit, the
  jerk of a_des below the 5 m/s^3 rate limit; the cruise law (0.5 (36 - 25) m/s^2) and the
  approach envelope lie far above the following law;
- per follower i and frequency w_k, |Gamma_i(jw_k)| = |A_i(w_k)/A_(i-1)(w_k)|, from a
  least-squares fit of sin, cos (every component at once) and an offset to each vehicle's
  acceleration after the transient;
- the analysis: ``platoon.sim.analysis.frequency.platoon_responses`` with the implemented gains, the
  feedforward's tau and the look-ahead's weights, the BSM's age theta = latency + one control
  step (a BSM made at step k is used at step k + 1), and the low-level loop as identified in
  the frequency domain, a/a_des = e^(-delta s)/(tau s + 1) with the tau and delta of the model's
  calibration (``--vehicle-model``; ``platoon.sim.car.models``, from
  ``platoon.sim.analysis.identification.identify_lowlevel``: a least-squares
  fit of the followers' a/a_des over 0.5-12.5 rad/s in runs like these; the step-response tau of
  0.235 s without the dead time misses 0.14 rad of phase at 10 rad/s, enough to put CACC's
  h_min at 0 ms 60 % off). Loss is not in the linear model: with ``--loss`` only the
  measurement sees it;
- the smallest string-stable headway: measured (``h_min_measured_s``) by bisection on h with a
  run per step, unstable when any follower i >= 2 (the run summary's definition) amplifies any
  of the frequencies by more than ``TOL``; analytic (``h_min_analytic_s``) from sup_w over the
  same followers (strictly: sup <= 1). The bisection's bracket is checked at both ends before
  it is halved. ``limits_inactive`` in the record covers the runs within 15 % of the measured
  h_min (a string far below it amplifies until some limit acts: its verdict stands).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgspec
import numpy as np

from platoon.agent.controller import UpperParams, accel_limit_mps2
from platoon.cmdline import finite, finite_list
from platoon.config import V2VParams
from platoon.errors import ConfigError
from platoon.sim.analysis.frequency import Loop, follower_gammas, platoon_min_headway
from platoon.sim.analysis.identification import (
    ACCEL_AMP_MPS2,
    SPEED_MPS,
    multisine_durations_s,
    phasors,
)
from platoon.sim.backends.inproc import run_inproc
from platoon.sim.car.models import calibration_of
from platoon.sim.config import SimConfig
from platoon.sim.scene.profiles import MultiSineLeader
from platoon.sim.scene.scenarios import Scenario
from platoon.vehicle import VEHICLE_MODELS, vehicle_model

CONTROL_DT_S = 0.01  # ControlParams().dt_s: the BSM of step k is used at step k + 1
TOL = 1e-3  # a gain above 1 + TOL is an amplification (the run summary's string_stable)
# Frequency grids (rad/s), where each loop's |Gamma| peaks near its smallest stable headway:
# ACC's below 1 rad/s (0.19-0.63 rad/s at 0.95 h_min), CACC's at 2-5 rad/s.
ACC_W_RADPS = (0.15, 0.2, 0.26, 0.33, 0.42, 0.53, 0.67, 0.85, 1.1)
CACC_W_RADPS = (1.0, 1.4, 1.8, 2.2, 2.6, 3.0, 3.5, 4.0, 4.7, 5.5, 6.5, 8.0, 10.0)


@dataclass(frozen=True)
class Setup:
    controller: str = "cacc"
    latency_ms: float = 0.0
    loss: float = 0.0
    lookahead: int = 1
    topology: str = "preds"
    vehicles: int = 5
    seed: int = 0
    w_radps: tuple[float, ...] = ()
    amplitude_mps2: float = ACCEL_AMP_MPS2
    vehicle_model: str = "fusion"  # every car's (the catalogue's: ``platoon.vehicle``)

    @property
    def freqs(self) -> tuple[float, ...]:
        if self.w_radps:
            return self.w_radps
        return ACC_W_RADPS if self.controller == "acc" else CACC_W_RADPS

    @property
    def delay_s(self) -> float:
        return self.latency_ms / 1000.0 + CONTROL_DT_S

    def durations_s(self) -> tuple[float, float]:
        """(settle, fit window) of a run behind the multi-sine of ``freqs``."""
        return multisine_durations_s(self.freqs)

    def loop(self, headway_s: float) -> Loop:
        """The linearised loop of the model's cars: its identified lag and dead time, the
        feedforward's tau its calibration gives (``platoon.sim.car.models``)."""
        up = UpperParams()
        cal = calibration_of(self.vehicle_model)
        return Loop(
            tau_s=cal.actuator_tau_s, actuator_delay_s=cal.actuator_dead_time_s,
            wk_radps=up.wk_radps, headway_s=headway_s,
            cacc=self.controller == "cacc", delay_s=self.delay_s, tau_ff_s=cal.low_level_tau_s,
            lookahead=self.lookahead, topology=self.topology,
            w_position=up.lookahead_position_weight, w_speed=up.lookahead_speed_weight,
            w_accel=up.lookahead_accel_weight, far_filter_s=up.lookahead_filter_s,
        )  # fmt: skip

    def sim_config(self, headway_s: float) -> SimConfig:
        settle, window = self.durations_s()
        cfg = SimConfig(
            vehicles=self.vehicles, duration_s=settle + window, seed=self.seed,
            backend="inproc", sensors="ideal", leader="driven", lookahead=self.lookahead,
            lookahead_topology="pred+leader" if self.topology == "pred+leader" else "preds",
            v2v=V2VParams(bsm_hz=100.0, sign=False, latency_ms=self.latency_ms, loss=self.loss),
            vehicle_models=[self.vehicle_model], wake=False,  # (the loop, not the air)
        )  # fmt: skip
        # A research run: the headway asked for, also below the link's floor (the bisection
        # must see instability); the TTC layer stays on (never acts at these amplitudes).
        up = msgspec.structs.replace(
            cfg.control.upper, controller=self.controller, headway_s=headway_s,
            headway_floor=False,
        )  # fmt: skip
        return msgspec.structs.replace(cfg, control=msgspec.structs.replace(cfg.control, upper=up))


@dataclass
class Measured:
    headway_s: float
    gammas: np.ndarray  # (followers, frequencies)
    limits: dict[str, float]
    collision: bool
    wall_s: float

    @property
    def limits_inactive(self) -> bool:
        lim = self.limits
        up = UpperParams()
        return (
            lim["brake_max_mps2"] == 0.0
            and lim["throttle_min"] > 0.0
            and lim["throttle_max"] < 1.0
            and lim["max_abs_a_des_mps2"] < accel_limit_mps2(SPEED_MPS, up)
            and lim["max_jerk_a_des_mps3"] < up.jerk_up_mps3
        )

    def peak(self) -> float:
        """max over followers i >= 2 (i = 1 with two vehicles) and the frequencies."""
        g = self.gammas[1:] if self.gammas.shape[0] > 1 else self.gammas
        return float(np.max(g))


def measure(setup: Setup, headway_s: float) -> Measured:
    """One run behind the multi-sine leader at ``headway_s``; |Gamma_i(jw_k)| per follower."""
    cfg = setup.sim_config(headway_s)
    settle, window = setup.durations_s()
    w = np.asarray(setup.freqs)
    leader = MultiSineLeader(SPEED_MPS, [setup.amplitude_mps2] * w.size, setup.freqs)
    r = run_inproc(cfg, Scenario("multisine", leader, settle + window, SPEED_MPS))
    tr = r.trace
    assert tr is not None  # (run_inproc keeps the trace by default)
    t, a = tr.t_s, tr.a_mps2
    m = t >= settle
    amp = phasors(t[m], a[m], w)  # (frequencies, vehicles)
    gam = np.abs(amp[:, 1:] / amp[:, :-1]).T
    dt = cfg.control.dt_s
    ad = tr.a_des_mps2[:, 1:]
    limits = {
        "brake_max_mps2": float(np.max(tr.brake_mps2[:, 1:])),
        "throttle_min": float(np.min(tr.throttle[1:, 1:])),
        "throttle_max": float(np.max(tr.throttle[1:, 1:])),
        "max_abs_a_des_mps2": float(np.max(np.abs(ad))),
        "max_jerk_a_des_mps3": float(np.max(np.abs(np.diff(ad[1:], axis=0))) / dt),
        "leader_max_abs_accel_mps2": float(np.max(np.abs(a[:, 0]))),
    }
    return Measured(headway_s, gam, limits, r.collision, r.wall_s)


def analytic_gammas(setup: Setup, headway_s: float, w_radps: np.ndarray) -> np.ndarray:
    return follower_gammas(np.asarray(w_radps), setup.loop(headway_s), setup.vehicles)


def analytic_min_headway(setup: Setup) -> float:
    """sup_w |Gamma_i(jw)| <= 1 for every follower i >= 2 (facts.md's definition, strict)."""
    return platoon_min_headway(setup.loop(0.6), setup.vehicles, tol_s=1e-4)


@dataclass
class Bisection:
    h_min_s: float
    steps: list[dict[str, Any]] = field(default_factory=list)


def bisect_headway(setup: Setup, lo_s: float, hi_s: float, rel_tol: float = 0.03) -> Bisection:
    """The smallest headway the simulation finds string stable, by bisection in [lo, hi]
    (widened, up to 4 times, until lo is unstable and hi stable); the midpoint of the last
    bracket, whose width is at most rel_tol of it."""
    steps: list[dict[str, Any]] = []

    def unstable(h: float) -> bool:
        meas = measure(setup, h)
        bad = meas.collision or meas.peak() > 1.0 + TOL
        steps.append({
            "headway_s": h, "peak_gamma": meas.peak(), "unstable": bad,
            "limits_inactive": meas.limits_inactive, "wall_s": meas.wall_s,
        })  # fmt: skip
        return bad

    for _ in range(4):
        if unstable(lo_s):
            break
        lo_s /= 1.5
    else:
        return Bisection(lo_s, steps)  # stable down to here: the smallest tried
    for _ in range(4):
        if not unstable(hi_s):
            break
        lo_s, hi_s = hi_s, hi_s * 1.5
    else:
        return Bisection(math.inf, steps)  # unstable everywhere tried
    while hi_s - lo_s > rel_tol * 0.5 * (lo_s + hi_s):
        mid = 0.5 * (lo_s + hi_s)
        lo_s, hi_s = (mid, hi_s) if unstable(mid) else (lo_s, mid)
    return Bisection(0.5 * (lo_s + hi_s), steps)


def experiment(setup: Setup, headways: list[float] | None, rel_tol: float) -> dict[str, Any]:
    """The whole experiment's record (the JSON)."""
    wall0 = time.perf_counter()
    h_ana = analytic_min_headway(setup)
    h_ref = h_ana if math.isfinite(h_ana) and h_ana < 1.5 else 0.6
    if headways is None:
        headways = sorted({round(h_ref * f, 3) for f in (0.8, 1.0, 1.25, 1.6)})
    w = np.asarray(setup.freqs)
    sweeps = []
    for h in headways:
        meas = measure(setup, h)
        ana = analytic_gammas(setup, h, w)
        sweeps.append({
            "headway_s": h,
            "gamma_measured": meas.gammas.tolist(),
            "gamma_analytic": ana.tolist(),
            "peak_measured": meas.peak(),
            "peak_analytic": float(np.max(ana[1:] if ana.shape[0] > 1 else ana)),
            "collision": meas.collision,
            "limits": meas.limits,
            "limits_inactive": meas.limits_inactive,
        })  # fmt: skip
    bis = bisect_headway(setup, 0.7 * h_ref, 1.4 * h_ref, rel_tol)
    h_meas = bis.h_min_s
    return {
        "experiment": "string-stability",
        "controller": setup.controller,
        "latency_ms": setup.latency_ms,
        "loss": setup.loss,
        "lookahead": setup.lookahead,
        "lookahead_topology": setup.topology,
        "vehicles": setup.vehicles,
        "vehicle_model": setup.vehicle_model,
        "leader": "driven",
        "sensors": "ideal",
        "bsm_hz": 100.0,
        "backend": "inproc",
        "speed_mps": SPEED_MPS,
        "accel_amplitude_mps2": setup.amplitude_mps2,
        "delay_s": setup.delay_s,
        "frequencies_radps": [float(x) for x in w],
        "h_min_measured_s": h_meas if math.isfinite(h_meas) else None,
        "h_min_analytic_s": h_ana,
        "h_min_relative_difference": (h_meas - h_ana) / h_ana if math.isfinite(h_meas) else None,
        "bisection": bis.steps,
        "limits_inactive": all(
            s["limits_inactive"]
            for s in [*sweeps, *bis.steps]
            if math.isfinite(h_meas) and abs(s["headway_s"] - h_meas) <= 0.15 * h_meas
        ),
        "sweeps": sweeps,
        "wall_s": time.perf_counter() - wall0,
    }


def plot(record: dict[str, Any], out: Path) -> None:
    """gamma.png: max over followers i >= 2 of |Gamma_i(jw)| against w, for each headway
    (measured: markers, analytic: lines), with the 0 dB line; amplification.png: sup_w
    |Gamma_i| against the follower index i."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    setup = setup_of(record)
    w = np.asarray(record["frequencies_radps"])
    wf = np.logspace(math.log10(w[0] / 2), math.log10(w[-1] * 2), 300)
    cmap = plt.get_cmap("viridis")
    title = (
        f"{record['controller'].upper()}, {record['latency_ms']:g} ms, loss {record['loss']:g}, "
        f"look-ahead {record['lookahead']} ({record['lookahead_topology']})"
    )
    fig, ax = plt.subplots(figsize=(8, 5))
    n_sw = max(1, len(record["sweeps"]) - 1)
    for j, sw in enumerate(record["sweeps"]):
        c = cmap(j / n_sw)
        meas = np.asarray(sw["gamma_measured"])
        ana = analytic_gammas(setup, sw["headway_s"], wf)
        sel_m = meas[1:] if meas.shape[0] > 1 else meas
        sel_a = ana[1:] if ana.shape[0] > 1 else ana
        ax.semilogx(wf, 20 * np.log10(np.max(sel_a, axis=0)), color=c,
                    label=f"h = {sw['headway_s']:g} s (analytic)")  # fmt: skip
        ax.semilogx(w, 20 * np.log10(np.max(sel_m, axis=0)), "o", color=c,
                    label=f"h = {sw['headway_s']:g} s (measured)")  # fmt: skip
    ax.axhline(0.0, color="k", lw=0.8)
    ax.set_xlabel("w (rad/s)")
    ax.set_ylabel("max_i>=2 |Gamma_i(jw)| (dB)")
    ax.set_title(title)
    ax.legend(fontsize=7)
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "gamma.png", dpi=110)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(8, 5))
    for j, sw in enumerate(record["sweeps"]):
        c = cmap(j / n_sw)
        meas = np.asarray(sw["gamma_measured"])
        ana = analytic_gammas(setup, sw["headway_s"], wf)
        idx = np.arange(1, meas.shape[0] + 1)
        ax.plot(
            idx, np.max(ana, axis=1), "-", color=c, label=f"h = {sw['headway_s']:g} s (analytic)"
        )
        ax.plot(
            idx, np.max(meas, axis=1), "o", color=c, label=f"h = {sw['headway_s']:g} s (measured)"
        )
    ax.axhline(1.0, color="k", lw=0.8)
    ax.set_xlabel("follower index i")
    ax.set_ylabel("sup_w |Gamma_i(jw)| = peak |A_i/A_(i-1)|")
    ax.set_title(title)
    ax.legend(fontsize=7)
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "amplification.png", dpi=110)
    plt.close(fig)


def setup_of(record: dict[str, Any]) -> Setup:
    return Setup(
        controller=record["controller"], latency_ms=record["latency_ms"], loss=record["loss"],
        lookahead=record["lookahead"], topology=record["lookahead_topology"],
        vehicles=record["vehicles"], w_radps=tuple(record["frequencies_radps"]),
        amplitude_mps2=record["accel_amplitude_mps2"],
        vehicle_model=record.get("vehicle_model", "fusion"),
    )  # fmt: skip


# -- the command line ----------------------------------------------------------------------
def add_parser(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "string-stability",
        help="|Gamma(jw)| measured against the linearised loop; h_min by bisection",
        description=__doc__.split("\n\n")[0] if __doc__ else None,
    )
    p.add_argument("--controller", choices=["acc", "cacc"], default="cacc")
    p.add_argument("--latency-ms", type=finite, default=0.0, help="V2V latency (default 0)")
    p.add_argument("--loss", type=finite, default=0.0, help="V2V loss probability 0..1")
    p.add_argument("--lookahead", type=int, default=1, metavar="R", help="vehicles ahead heard")
    p.add_argument("--lookahead-topology", choices=["preds", "pred+leader"], default="preds")
    p.add_argument("--vehicles", type=int, default=5, help="platoon size (default 5)")
    p.add_argument(
        "--vehicle-model", default="fusion", metavar="NAME",
        help=f"every car's model: {', '.join(VEHICLE_MODELS)} (default fusion)",
    )  # fmt: skip
    p.add_argument(
        "--headways",
        type=finite_list,
        metavar="H1,H2,...",
        help="headways of the frequency sweeps (default: around the analytic h_min)",
    )
    p.add_argument(
        "--frequencies",
        type=finite_list,
        metavar="W1,W2,...",
        help="rad/s (default: a grid where the controller's |Gamma| peaks)",
    )
    p.add_argument(
        "--amplitude",
        type=finite,
        default=ACCEL_AMP_MPS2,
        metavar="A",
        help="the leader's acceleration per component, m/s^2 (default 0.012)",
    )
    p.add_argument(
        "--tolerance",
        type=finite,
        default=0.03,
        help="the bisection's final bracket, relative to h (default 0.03)",
    )
    p.add_argument("--json", action="store_true", help="print the record as JSON, nothing else")
    p.add_argument("--out", type=Path, metavar="DIR",
                   help="write stability.json, gamma.png and amplification.png")  # fmt: skip
    p.set_defaults(run=run)


def setup_from_args(args: argparse.Namespace) -> Setup:
    if not 0.0 <= args.loss <= 1.0:
        raise ConfigError(f"--loss must be within 0..1 (got {args.loss})")
    if args.latency_ms < 0.0:
        raise ConfigError(f"--latency-ms must be >= 0 (got {args.latency_ms})")
    if args.lookahead < 1:
        raise ConfigError(f"--lookahead must be at least 1 (got {args.lookahead})")
    if args.vehicles < 3:
        raise ConfigError(f"--vehicles must be at least 3 (got {args.vehicles})")
    if not 0.0 < args.amplitude <= 0.1:
        raise ConfigError(f"--amplitude must be within (0, 0.1] m/s^2 (got {args.amplitude})")
    if not 0.0 < args.tolerance < 1.0:
        raise ConfigError(f"--tolerance must be within (0, 1) (got {args.tolerance})")
    for name in ("headways", "frequencies"):
        values = getattr(args, name)
        if values is not None and min(values) <= 0.0:
            raise ConfigError(f"--{name} must all be > 0 (got {min(values):g})")
    w = tuple(sorted(args.frequencies)) if args.frequencies else ()
    vehicle_model(args.vehicle_model)  # (a ConfigError naming the known ones)
    return Setup(
        controller=args.controller, latency_ms=args.latency_ms, loss=args.loss,
        lookahead=args.lookahead, topology=args.lookahead_topology, vehicles=args.vehicles,
        w_radps=w, amplitude_mps2=args.amplitude, vehicle_model=args.vehicle_model,
    )  # fmt: skip


def run(args: argparse.Namespace) -> int:
    setup = setup_from_args(args)
    out: Path | None = args.out
    if out is not None:
        try:
            out.mkdir(parents=True, exist_ok=True)
            (out / ".write-test").write_bytes(b"")
            (out / ".write-test").unlink()
        except OSError as exc:
            raise ConfigError(f"--out {out}: cannot write there ({exc.strerror})") from None
    record = experiment(setup, args.headways, args.tolerance)
    text = json.dumps(record, indent=None if args.json else 2)
    if out is not None:
        (out / "stability.json").write_text(text + "\n")
        plot(record, out)
    if args.json:
        print(text)
    else:
        hm = record["h_min_measured_s"]
        print(
            f"{setup.controller.upper()} {setup.latency_ms:g} ms, look-ahead {setup.lookahead}: "
            f"h_min measured {hm if hm is None else round(hm, 3)} s, "
            f"analytic {record['h_min_analytic_s']:.3f} s "
            f"({record['wall_s']:.0f} s)"
        )
    sys.stdout.flush()
    return 0
