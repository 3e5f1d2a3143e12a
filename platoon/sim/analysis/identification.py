"""Identify a simulated car's calibration (``platoon.agent.params.Calibration``): how its
low-level loop and its radar tracker respond, as the agent's stability analysis models them.

- The low-level loop as a first-order lag, a/a_des ~ 1/(tau s + 1), from step responses: from
  steady cruising at speed v, a_des steps from 0 to a_step; the measured acceleration is fitted
  by least squares to a_step (1 - exp(-t/tau)) over the first ``window_s`` (scipy's bounded
  scalar minimiser). The feedforward's tau.
- The same loop with a dead time, a/a_des = e^(-delta s)/(tau s + 1), in the frequency domain:
  the followers of a 3-car CACC platoon (exact sensors, fresh 100 Hz BSMs, h = 0.6 s) behind a
  driven leader tracking a multi-sine around ``SPEED_MPS``; each car's a and a_des are fitted
  as sinusoids (``phasors``) and their ratio by least squares on its real and imaginary parts.
  The headway floor's G(s): the dead time is what a step response's first-order fit leaves out.
- The radar tracker's delay: the phase of its estimate of a target accelerating at
  0.5 sin(w t), as a dead time at w.

The plants are the simulator's, the controllers and the tracker the agent's own objects,
calibrated for the vehicle model (``platoon.sim.car.models.agent_control``: the low-level loop's
nominal model, the braking capability), as a car's ECU is for its car.

``python -m platoon.sim.analysis.identification --vehicle-model NAME`` prints the calibration of a
vehicle model (``platoon.vehicle.VEHICLE_MODELS``) as the ``[agent.calibration]`` table of a
car's run configuration (``AgentRunConfig``), or with ``--json`` with the fits it comes from.
"""

from __future__ import annotations

import itertools
import json
import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import msgspec
import numpy as np
from scipy.optimize import least_squares, minimize_scalar

from platoon.agent.estimation import SensingParams
from platoon.agent.lowlevel import LowLevelController, LowLevelParams
from platoon.agent.params import LOW_LEVEL_TAU_S, Calibration
from platoon.agent.perception import TargetTracker
from platoon.agent.stability import DELAY_STEP_S
from platoon.cmdline import Parser, guarded
from platoon.config import V2VParams
from platoon.sim.backends.inproc import run_inproc
from platoon.sim.car.plant import Plant
from platoon.sim.config import SimConfig, car_models
from platoon.sim.scene.profiles import MultiSineLeader, TraceLeader
from platoon.sim.scene.scenarios import Scenario
from platoon.vehicle import (
    VEHICLE_MODELS,
    VehicleParams,
    accel_capability_mps2,
    road_load_n,
    vehicle_model,
)

# The multi-sine leader: its speed and its acceleration per component, at which every limit of
# the followers' loops stays inactive (``platoon.experiments.stability`` checks it in each run).
SPEED_MPS = 25.0
ACCEL_AMP_MPS2 = 0.012
# rad/s: the band of the CACC floor's |Gamma| peak and above, where the dead time's phase shows.
IDENT_W_RADPS = (0.5, 1.0, 1.5, 2.0, 3.0, 4.0, 5.0, 6.0, 8.0, 10.0, 12.5)
IDENT_HEADWAY_S = 0.6
TRACKER_W_RADPS = 2.0  # where dCACC's |Gamma| peaks near its floor
# The printed calibration's resolution: 1 ms of lag and 0.1 ms of dead time each move the CACC
# floor by less than its 2 ms bisection; the tracker's delay in the floor's own steps.
TAU_STEP_S = 0.001
DEAD_TIME_STEP_S = 0.0001


# -- step responses: the first-order tau ---------------------------------------------------
def step_response(
    v_mps: float,
    a_step_mps2: float,
    params: LowLevelParams,
    plant_params: VehicleParams,
    dt_s: float = 0.01,
    duration_s: float = 4.0,
) -> tuple[np.ndarray, np.ndarray]:
    """(t, a) after a_des steps 0 -> a_step at t = 0, from steady cruising at v_mps."""
    plant = Plant(plant_params, v_mps=v_mps)
    ctl = LowLevelController(params, dt_s)
    # Settle at a_des = 0 first, so the integrator and the actuator mode are in steady state.
    for _ in range(round(5.0 / dt_s)):
        thr, brk = ctl.step(0.0, plant.accel_mps2, plant.v_mps)
        plant.step(thr, brk, dt_s)
    n = round(duration_s / dt_s)
    t = np.arange(n + 1) * dt_s
    a = np.empty(n + 1)
    a[0] = plant.accel_mps2
    for k in range(n):
        thr, brk = ctl.step(a_step_mps2, plant.accel_mps2, plant.v_mps)
        plant.step(thr, brk, dt_s)
        a[k + 1] = plant.accel_mps2
    return t, a


def fit_first_order_tau(t: np.ndarray, a: np.ndarray, a_step: float) -> float:
    """tau minimising sum (a - a_step (1 - exp(-t/tau)))^2."""

    def cost(tau: float) -> float:
        model = a_step * (1.0 - np.exp(-t / tau))
        return float(np.sum((a - model) ** 2))

    res = minimize_scalar(cost, bounds=(0.01, 3.0), method="bounded", options={"xatol": 1e-5})
    return float(res.x)


def linear_step_mps2(
    step_mps2: float, v_mps: float, params: LowLevelParams, plant_params: VehicleParams
) -> float:
    """A step of a_des from cruising at v_mps that the loop follows linearly: up, at most half
    what the car can gain there (a loaded truck gains 0.12 m/s^2 at most at 30 m/s); down, at
    least 2.5 switching bands past the coasting deceleration (a step that ends inside the
    throttle-brake band coasts instead of tracking). The Fusion's +-0.5 m/s^2 are both."""
    if step_mps2 >= 0.0:
        return min(step_mps2, 0.5 * accel_capability_mps2(v_mps, plant_params))
    coast = road_load_n(v_mps, 0.0, plant_params) / plant_params.equivalent_mass_kg
    return -max(-step_mps2, coast + 2.5 * params.switch_band_mps2)


def identify_tau(
    params: LowLevelParams | None = None,
    plant_params: VehicleParams | None = None,
    speeds_mps: tuple[float, ...] = (5.0, 10.0, 20.0, 30.0),
    steps_mps2: tuple[float, ...] = (0.5, -0.5),
    window_s: float = 2.0,
    dt_s: float = 0.01,
) -> dict[tuple[float, float], float]:
    """Identified tau for every (speed, step) pair (each step as ``linear_step_mps2`` makes
    it for the car)."""
    params = params or LowLevelParams()
    plant_params = plant_params or params.vehicle
    out: dict[tuple[float, float], float] = {}
    for v in speeds_mps:
        for step in steps_mps2:
            a_step = linear_step_mps2(step, v, params, plant_params)
            t, a = step_response(v, a_step, params, plant_params, dt_s, window_s)
            out[(v, step)] = fit_first_order_tau(t, a, a_step)
    return out


def summary_tau(taus: dict[tuple[float, float], float]) -> tuple[float, float]:
    """(mean, relative spread (max - min)/mean) of identified taus."""
    values = list(taus.values())
    mean = sum(values) / len(values)
    return mean, (max(values) - min(values)) / mean if mean > 0 else math.inf


# -- the multi-sine: tau and dead time in the frequency domain -----------------------------
def multisine_durations_s(w_radps: Sequence[float]) -> tuple[float, float]:
    """(settle, fit window) of a multi-sine run: the slowest component's transient out, then a
    window that holds several of its periods and separates the nearest two frequencies."""
    w = sorted(w_radps)
    period = 2.0 * math.pi / w[0]
    gap = min((b - a for a, b in itertools.pairwise(w)), default=w[0])
    settle = max(15.0, 1.5 * period)
    window = max(20.0, 2.0 * period, 2.0 * math.pi / gap)
    return settle, window


def phasors(t_s: np.ndarray, y: np.ndarray, w_radps: Sequence[float] | np.ndarray) -> np.ndarray:
    """The complex amplitude c_k of each frequency in y(t) ~ sum_k Im(c_k e^(j w_k t)) + offset
    (least squares on every component at once); y may hold one signal per column."""
    w = np.asarray(w_radps, dtype=float)
    basis = np.column_stack([np.sin(np.outer(t_s, w)), np.cos(np.outer(t_s, w)), np.ones(t_s.size)])
    c, *_ = np.linalg.lstsq(basis, y, rcond=None)
    return np.asarray(c[: w.size] + 1j * c[w.size : 2 * w.size])


def lowlevel_run_config(name: str, w_radps: Sequence[float]) -> SimConfig:
    """The multi-sine run that identifies model ``name``'s low-level loop (the module
    docstring); its cars' low-level controllers are calibrated for the model
    (``platoon.sim.car.models.agent_control``)."""
    settle, window = multisine_durations_s(w_radps)
    cfg = SimConfig(
        vehicles=3, duration_s=settle + window, backend="inproc", sensors="ideal",
        leader="driven", vehicle_models=[name], v2v=V2VParams(bsm_hz=100.0, sign=False),
        wake=False,  # (the car's own loop, not the platoon's air)
    )  # fmt: skip
    # The headway held as asked (no floor: the loop is measured, not protected).
    up = msgspec.structs.replace(
        cfg.control.upper, controller="cacc", headway_s=IDENT_HEADWAY_S, headway_floor=False
    )
    return msgspec.structs.replace(cfg, control=msgspec.structs.replace(cfg.control, upper=up))


def identify_lowlevel(
    name: str = "fusion", w_radps: tuple[float, ...] = IDENT_W_RADPS
) -> list[tuple[float, float]]:
    """(tau, delta) of a/a_des = e^(-delta s)/(tau s + 1) per follower, fitted (least squares,
    real and imaginary parts) to the followers' a/a_des behind the multi-sine leader."""
    cfg = lowlevel_run_config(name, w_radps)
    settle, window = multisine_durations_s(w_radps)
    w = np.asarray(w_radps)
    leader = MultiSineLeader(SPEED_MPS, [ACCEL_AMP_MPS2] * w.size, w_radps)
    tr = run_inproc(cfg, Scenario("multisine", leader, settle + window, SPEED_MPS)).trace
    assert tr is not None  # (run_inproc keeps the trace by default)
    m = tr.t_s >= settle
    out = []
    for i in range(1, cfg.vehicles):
        g = phasors(tr.t_s[m], tr.a_mps2[m, i], w) / phasors(tr.t_s[m], tr.a_des_mps2[m, i], w)

        def residual(p: np.ndarray, g: np.ndarray = g) -> np.ndarray:
            model = np.exp(-1j * w * p[1]) / (1j * w * p[0] + 1.0)
            return np.concatenate([(model - g).real, (model - g).imag])

        fit = least_squares(residual, [LOW_LEVEL_TAU_S, 0.0])
        out.append((float(fit.x[0]), float(fit.x[1])))
    return out


# -- the radar tracker's delay -------------------------------------------------------------
def tracker_delay_s(
    w_radps: float, noisy: bool, sensing: SensingParams | None = None, seed: int = 0,
    dt_s: float = 0.01,
) -> float:  # fmt: skip
    """The phase of the tracker's target-acceleration estimate against a target accelerating
    at 0.5 sin(w t) behind a car at constant speed, scanned every ``radar_scan_period_s`` (range
    and range rate quantised to 0.1 m and 0.01 m/s, as the DBC's radar frame carries them; with
    ``noisy`` also the radar's noise), as a delay (s): its steady state, the run's second half."""
    s = sensing or SensingParams()
    rng = np.random.default_rng(seed)
    tr = TargetTracker(
        dt_s, s.radar_range_sigma_m, s.radar_range_rate_sigma_mps, s.target_jerk_cruise_mps3,
        s.target_jerk_manoeuvre_mps3, s.accel_noise_sigma_mps2,
    )  # fmt: skip
    scan_every = round(s.radar_scan_period_s / dt_s)
    amp = 0.5
    n = round(max(40.0, 16.0 * math.pi / w_radps) / dt_s)
    est = np.empty(n)
    for k in range(n):
        t = k * dt_s
        r = 20.0 - amp / w_radps**2 * math.sin(w_radps * t) + amp / w_radps * t
        rd = amp / w_radps * (1.0 - math.cos(w_radps * t))
        tr.predict(0.0, dt_s)
        if k % scan_every == 0:
            if noisy:
                r += rng.normal(0.0, s.radar_range_sigma_m)
                rd += rng.normal(0.0, s.radar_range_rate_sigma_mps)
            tr.update(round(r, 1), round(rd, 2), 0.0)
        got = tr.target_accel_mps2
        assert got is not None
        est[k] = got
    ts = np.arange(n)[n // 2 :] * dt_s
    fit, *_ = np.linalg.lstsq(
        np.column_stack([np.sin(w_radps * ts), np.cos(w_radps * ts)]), est[n // 2 :], rcond=None
    )
    return -math.atan2(fit[1], fit[0]) / w_radps


# -- the calibration -----------------------------------------------------------------------
# The brake response (``Calibration.brake_response_s``, ``brake_response_slow_s``): a
# predecessor cruising at these speeds steps to the car's full braking, the radio or the radar
# lost at that moment, over a link without latency and one of ``BRAKE_LATENCY_S``; the smallest
# headway that survives it, bisected to ``BRAKE_BISECT_STEPS`` halvings of [0.1, 1.0] s (under
# 10 ms).
BRAKE_SPEEDS_MPS = (20.0, 33.0)
BRAKE_ONSET_S = 10.0
BRAKE_BISECT_STEPS = 7
BRAKE_LATENCY_S = 0.2
BRAKE_FAULTS = ("radio", "radar")


def brake_run_config(name: str, headway_s: float) -> tuple[SimConfig, float]:
    """A two-car run of model ``name`` whose follower holds ``headway_s`` (its floor off: the
    headway itself is tried), and the deceleration its predecessor steps to: the car's full
    braking (its agent's capability, ``platoon.sim.car.models.agent_control``)."""
    base = SimConfig(vehicles=2, vehicle_models=[name], wake=False)
    up = msgspec.structs.replace(base.control.upper, headway_s=headway_s, headway_floor=False)
    cfg = msgspec.structs.replace(base, control=msgspec.structs.replace(base.control, upper=up))
    return cfg, car_models(cfg)[1].control.upper.decel_max_mps2


def survives_full_brake(
    v_mps: float,
    headway_s: float,
    name: str = "fusion",
    seed: int = 3,
    lost: str = "radio",
    latency_s: float = 0.0,
) -> bool:
    """Whether a follower of model ``name`` at ``headway_s`` keeps off a kinematic leader that
    cruises at v_mps and steps to the follower's full braking at ``BRAKE_ONSET_S``, with
    ``lost`` from that moment on: the radio blacked out (its radar alone sees the brake) or its
    radar dropped out (the BSMs, ``latency_s`` late, alone tell it)."""
    cfg, b = brake_run_config(name, headway_s)
    t = np.arange(0.0, BRAKE_ONSET_S + v_mps / b + 5.0, 0.01)
    v = np.where(t < BRAKE_ONSET_S, v_mps, np.maximum(0.0, v_mps - b * (t - BRAKE_ONSET_S)))
    end = float(t[-1])
    cfg = msgspec.structs.replace(
        cfg, seed=seed, duration_s=end,
        v2v=msgspec.structs.replace(cfg.v2v, latency_ms=latency_s * 1e3),
        faults=[
            f"v2v-blackout:{BRAKE_ONSET_S:g}-{end:g}" if lost == "radio"
            else f"radar-dropout:1@{BRAKE_ONSET_S:g}-{end:g}"
        ],
    )  # fmt: skip
    scenario = Scenario("full-brake", TraceLeader(t, v), end, v_mps)
    return not run_inproc(cfg, scenario).collision


def brake_response_s(
    name: str = "fusion", latency_s: float = 0.0
) -> dict[tuple[str, float], float]:
    """Per single fault (``BRAKE_FAULTS``) and cruising speed, the equivalent response time the
    smallest surviving headway gives: rho = h_min + (s0 - margin) / v (``platoon.agent.safety``:
    equal braking, no acceleration at the onset)."""
    up = SimConfig().control.upper
    out = {}
    for lost in BRAKE_FAULTS:
        for v in BRAKE_SPEEDS_MPS:
            lo, hi = 0.1, 1.0
            for _ in range(BRAKE_BISECT_STEPS):
                mid = 0.5 * (lo + hi)
                if survives_full_brake(v, mid, name, lost=lost, latency_s=latency_s):
                    hi = mid
                else:
                    lo = mid
            out[lost, v] = hi + (up.standstill_m - up.emergency_margin_m) / v
    return out


def _round_up(x: float, step: float) -> float:
    return round(math.ceil(x / step - 1e-9) * step, 9)


@dataclass(frozen=True)
class Identified:
    """The fits for one vehicle model, and the calibration they give."""

    vehicle_model: str
    lowlevel: tuple[tuple[float, float], ...]  # (tau, dead time) per follower, s
    step_taus: dict[tuple[float, float], float]  # (speed m/s, step m/s^2) -> tau, s
    tracker_delays_s: tuple[float, float]  # exact scans, noisy scans
    # (what the fault took: radio or radar, cruising speed m/s) -> equivalent response, s,
    # over a link without latency and over one of BRAKE_LATENCY_S
    brake_responses_s: dict[tuple[str, float], float]
    slow_brake_responses_s: dict[tuple[str, float], float]

    def calibration(self) -> Calibration:
        """The followers' mean lag and dead time and the staler tracker delay, each rounded up
        to its resolution (a floor from a slower loop than measured is wider, never narrower);
        the step-response tau's mean to the nearest millisecond (the feedforward's: no margin)."""
        n = len(self.lowlevel)
        return Calibration(
            actuator_tau_s=_round_up(sum(t for t, _ in self.lowlevel) / n, TAU_STEP_S),
            actuator_dead_time_s=_round_up(sum(d for _, d in self.lowlevel) / n, DEAD_TIME_STEP_S),
            low_level_tau_s=round(summary_tau(self.step_taus)[0], 3),
            tracker_delay_s=_round_up(max(self.tracker_delays_s), DELAY_STEP_S),
            brake_response_s=_round_up(max(self.brake_responses_s.values()), DELAY_STEP_S),
            brake_response_latency_s=BRAKE_LATENCY_S,
            brake_response_slow_s=_round_up(
                max(self.slow_brake_responses_s.values()), DELAY_STEP_S
            ),
        )  # fmt: skip


def identify(name: str) -> Identified:
    """Identify the vehicle model ``name`` (ConfigError if the catalogue has none of that name)."""
    vehicle = vehicle_model(name)
    params = msgspec.structs.replace(LowLevelParams(), vehicle=vehicle)
    return Identified(
        vehicle_model=name,
        lowlevel=tuple(identify_lowlevel(name)),
        step_taus=identify_tau(params, vehicle),
        # The tracker's and the radar's (the agent's SensingParams), the same for every model.
        tracker_delays_s=(
            tracker_delay_s(TRACKER_W_RADPS, noisy=False),
            tracker_delay_s(TRACKER_W_RADPS, noisy=True),
        ),
        brake_responses_s=brake_response_s(name),
        slow_brake_responses_s=brake_response_s(name, BRAKE_LATENCY_S),
    )


def calibration_toml(ident: Identified) -> str:
    """The ``[agent.calibration]`` table, with comments that say where each value comes from."""
    cal = ident.calibration()
    taus = ", ".join(f"{t:.4f}" for t, _ in ident.lowlevel)
    deads = ", ".join(f"{d * 1e3:.2f}" for _, d in ident.lowlevel)
    mean, spread = summary_tau(ident.step_taus)
    exact, noisy = ident.tracker_delays_s
    speeds = [v for v, _ in ident.step_taus]
    name = ident.vehicle_model
    lines = [
        f"# The simulated {name}'s calibration (python -m platoon.sim.analysis.identification",
        f"# --vehicle-model {name}), for the [agent] table of its cars' run configuration.",
        "# actuator_*: a/a_des = e^(-delta s)/(tau s + 1) behind a multi-sine at "
        f"{SPEED_MPS:g} m/s,",
        f"#   per follower: tau {taus} s, delta {deads} ms (the mean, rounded up);",
        f"# low_level_tau_s: step responses at {min(speeds):g}-{max(speeds):g} m/s, tau "
        f"{mean:.4f} s mean (spread {spread:.1%});",
        f"# tracker_delay_s: the radar tracker's at {TRACKER_W_RADPS:g} rad/s, the same for every",
        f"#   vehicle model: {exact:.3f} s (exact scans), {noisy:.3f} s (noisy scans) (the staler,",
        f"#   rounded up to {DELAY_STEP_S * 1e3:g} ms);",
        "# brake_response_s: a full-braking step ahead, the radio or the radar lost at its",
        "#   onset: "
        + ", ".join(
            f"{lost} {v:g} m/s {r:.3f} s" for (lost, v), r in ident.brake_responses_s.items()
        ),
        f"#   (the largest, rounded up to {DELAY_STEP_S * 1e3:g} ms); brake_response_slow_s: the "
        f"same over a link of {BRAKE_LATENCY_S * 1e3:g} ms:",
        "#   "
        + ", ".join(
            f"{lost} {v:g} m/s {r:.3f} s" for (lost, v), r in ident.slow_brake_responses_s.items()
        ),
    ]
    table = msgspec.toml.encode({"agent": {"calibration": msgspec.to_builtins(cal)}})
    return "\n".join(lines) + "\n" + table.decode()


def identified_json(ident: Identified) -> dict[str, Any]:
    return {
        "vehicle_model": ident.vehicle_model,
        "calibration": msgspec.to_builtins(ident.calibration()),
        "lowlevel": [{"tau_s": t, "dead_time_s": d} for t, d in ident.lowlevel],
        "step_taus": [
            {"speed_mps": v, "step_mps2": a, "tau_s": tau}
            for (v, a), tau in ident.step_taus.items()
        ],
        "tracker_delay_s": {"exact": ident.tracker_delays_s[0], "noisy": ident.tracker_delays_s[1]},
        "brake_response_s": [
            {"lost": lost, "speed_mps": v, "response_s": r}
            for (lost, v), r in ident.brake_responses_s.items()
        ],
        "brake_response_slow_s": [
            {"lost": lost, "speed_mps": v, "latency_s": BRAKE_LATENCY_S, "response_s": r}
            for (lost, v), r in ident.slow_brake_responses_s.items()
        ],
    }


def parser() -> Parser:
    p = Parser(
        prog="python -m platoon.sim.analysis.identification",
        description="Identify a simulated vehicle model's calibration; print it as the "
        "[agent.calibration] table of a car's run configuration.",
    )
    p.add_argument(
        "--vehicle-model",
        default="fusion",
        metavar="NAME",
        help=f"one of {', '.join(sorted(VEHICLE_MODELS))} (default fusion)",
    )
    p.add_argument("--json", action="store_true", help="the calibration and its fits as JSON")
    return p


def run(name: str, as_json: bool) -> int:
    ident = identify(name)
    if as_json:
        print(json.dumps(identified_json(ident)))
    else:
        sys.stdout.write(calibration_toml(ident))
    sys.stdout.flush()
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    args = parser().parse_args(argv)
    return guarded(lambda: run(args.vehicle_model, args.json))


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
