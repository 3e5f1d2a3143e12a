"""The run summary of DESIGN.md, computed from a trace.

Definitions (DESIGN.md): vehicle 0 leads; gap = rear bumper of i-1 to front bumper of i;
spacing error e_i = gap_i - (standstill + h v_i) (paper eqs. 1-3); time gap = gap_i / v_i counted
only while v_i >= 2 m/s, and its error is the time gap minus the policy's desired time gap
(standstill + h v_i)/v_i, i.e. e_i / v_i (with a standstill distance the time gap itself is
h + standstill/v, not h, so comparing gap/v with h would charge both controllers the same
standstill term); a_i is the measured acceleration of vehicle i over the whole run;
||a||_2 = sqrt(sum a^2 dt). Ride comfort per follower: the RMS acceleration and the RMS jerk
(first difference of the acceleration) over the run.
"""

from __future__ import annotations

import math

import msgspec
import numpy as np
from msgspec import UNSET

from platoon.agent.spacing import (
    TRACE_MIN_CLOSING_MPS,
    spacing_error_m,
    time_gap_errors_s,
    times_to_collision_s,
)
from platoon.sim.config import managed
from platoon.sim.outputs.records import (
    FollowerMetrics,
    InputsSummary,
    PerceptionSummary,
    Summary,
    Timing,
)
from platoon.sim.outputs.result import RunResult, Trace

STRING_STABLE_TOL = 1e-3


def l2_norms(a_mps2: np.ndarray, dt_s: float) -> np.ndarray:
    """Per-column L2 norm sqrt(sum a^2 dt)."""
    return np.asarray(np.sqrt(np.sum(np.square(a_mps2), axis=0) * dt_s))


def spacing_errors_m(trace: Trace, headway_s: float, standstill_m: float) -> np.ndarray:
    """e_i for followers (columns 1..N-1)."""
    return spacing_error_m(trace.gap_m[:, 1:], trace.v_mps[:, 1:], headway_s, standstill_m)


def rms_jerk_mps3(a_mps2: np.ndarray, dt_s: float) -> float:
    """RMS of the jerk, the acceleration's first difference over dt (0 for a single sample)."""
    if a_mps2.size < 2:
        return 0.0
    return float(np.sqrt(np.mean((np.diff(a_mps2) / dt_s) ** 2)))


def _ratio(num: float, den: float) -> float:
    return float(num / den) if den > 0.0 else (0.0 if num == 0.0 else math.inf)


def min_ttc_s(trace: Trace) -> float | None:
    """The least time to collision of any follower with its predecessor (None: never closing)."""
    v = trace.v_mps
    ttc = times_to_collision_s(trace.gap_m[:, 1:], v[:, 1:], v[:, :-1], TRACE_MIN_CLOSING_MPS)
    closing = ~np.isnan(ttc)
    if not closing.any():
        return None
    return float(np.min(ttc[closing]))


def min_gap_m(platoon_min_gap_m: float, perception: list[PerceptionSummary]) -> float:
    """The smallest gap of any follower to its predecessor, or (on a road with lanes, where
    cars change lanes) to whatever was the vehicle ahead in its lane, at the radar's scans."""
    if not perception:
        return platoon_min_gap_m
    ahead = [p.min_gap_ahead_m for p in perception if p.min_gap_ahead_m is not None]
    return float(min(ahead)) if ahead else math.inf


def inputs_summary(by_vehicle: dict[int, dict[str, int]]) -> InputsSummary:
    """The summary's ``inputs``: the sensor input the followers' agents rejected, in total, by
    reason, and by vehicle (only the reasons that happened)."""
    reasons: dict[str, int] = {}
    for counts in by_vehicle.values():
        for k, n in counts.items():
            reasons[k] = reasons.get(k, 0) + n
    return InputsSummary(
        rejected=sum(reasons.values()),
        rejected_by_reason={k: n for k, n in sorted(reasons.items()) if n},
        rejected_by_vehicle={
            str(i): {k: n for k, n in sorted(c.items()) if n}
            for i, c in sorted(by_vehicle.items())
            if any(c.values())
        },
    )


class Motion(msgspec.Struct, frozen=True):
    """The summary's keys that come from the motion (``Summary``'s fields of these names;
    ``min_gap_m`` over the platoon's own gaps)."""

    sim_s: float
    min_gap_m: float
    min_ttc_s: float | None
    string_stable: bool
    amplification_l2_accel: list[float]
    amplification_peak_spacing_error: list[float]
    followers: list[FollowerMetrics]


def _motion(
    n: int,
    sim_s: float,
    norms: np.ndarray,
    peak_e: np.ndarray,
    followers: list[FollowerMetrics],
    min_gap: float,
    min_ttc: float | None,
) -> Motion:
    """The summary's keys that come from the motion, given its per-vehicle reductions."""
    amp_l2 = [_ratio(norms[i], norms[i - 1]) for i in range(1, n)]
    amp_peak = [_ratio(peak_e[i - 1], peak_e[i - 2]) for i in range(2, n)]
    return Motion(
        sim_s=sim_s,
        min_gap_m=min_gap,
        min_ttc_s=min_ttc,
        string_stable=all(r <= 1.0 + STRING_STABLE_TOL for r in amp_l2[1:]),
        amplification_l2_accel=amp_l2,
        amplification_peak_spacing_error=amp_peak,
        followers=followers,
    )


def trace_metrics(tr: Trace, headway_s: float, standstill_m: float, dt: float) -> Motion:
    """The summary's motion keys from a whole trace in memory (the definitions, written as
    array reductions; ``MotionStats`` computes the same from the record's chunks)."""
    n = tr.x_m.shape[1]
    e = spacing_errors_m(tr, headway_s, standstill_m)
    norms = l2_norms(tr.a_mps2, dt)
    peak_e = np.max(np.abs(e), axis=0)
    followers = []
    for i in range(1, n):
        v = tr.v_mps[:, i]
        gap = tr.gap_m[:, i]
        tg_err = time_gap_errors_s(e[:, i - 1], v)
        tg_err = tg_err[np.isfinite(tg_err)]
        followers.append(
            FollowerMetrics(
                index=i,
                rms_spacing_error_m=float(np.sqrt(np.mean(e[:, i - 1] ** 2))),
                max_abs_spacing_error_m=float(peak_e[i - 1]),
                rms_time_gap_error_s=float(np.sqrt(np.mean(tg_err**2))) if tg_err.size else None,
                max_abs_accel_mps2=float(np.max(np.abs(tr.a_mps2[:, i]))),
                min_gap_m=float(np.min(gap)),
                # Ride comfort: what a passenger feels (the whole run).
                rms_accel_mps2=float(np.sqrt(np.mean(tr.a_mps2[:, i] ** 2))),
                rms_jerk_mps3=rms_jerk_mps3(tr.a_mps2[:, i], dt),
            )
        )
    sim_s = float(tr.t_s[-1]) if tr.t_s.size else 0.0
    return _motion(
        n, sim_s, norms, peak_e, followers, float(np.min(tr.gap_m[:, 1:])), min_ttc_s(tr)
    )


class MotionStats:
    """The summary's motion keys, accumulated chunk by chunk as the record streams (sums of
    squares, counts, maxima and minima per vehicle; the last row of a chunk for the jerk across
    its boundary): memory does not grow with the run. Equal to ``trace_metrics`` of the whole
    trace up to the rounding of sums taken in another order."""

    def __init__(self, n: int, headway_s: float, standstill_m: float, dt: float) -> None:
        self.n, self.headway_s, self.standstill_m, self.dt = n, headway_s, standstill_m, dt
        f = n - 1
        self.rows = 0
        self.t_last = 0.0
        self.sum_a2 = np.zeros(n)  # every vehicle: the L2 norms include the leader
        self.sum_e2 = np.zeros(f)
        self.peak_e = np.zeros(f)
        self.sum_tg2 = np.zeros(f)
        self.count_tg = np.zeros(f, dtype=np.int64)
        self.peak_a = np.zeros(f)
        self.min_gap = np.full(f, np.inf)
        self.sum_jerk2 = np.zeros(f)
        self.a_last: np.ndarray | None = None
        self.min_ttc: float | None = None

    def add(self, tr: Trace) -> None:
        """The next rows of the record, in order."""
        rows = tr.t_s.size
        if rows == 0:
            return
        self.rows += rows
        self.t_last = float(tr.t_s[-1])
        a = tr.a_mps2
        self.sum_a2 += np.sum(np.square(a), axis=0)
        e = spacing_errors_m(tr, self.headway_s, self.standstill_m)
        self.sum_e2 += np.sum(e**2, axis=0)
        np.maximum(self.peak_e, np.max(np.abs(e), axis=0), out=self.peak_e)
        tg = time_gap_errors_s(e, tr.v_mps[:, 1:])
        ok = np.isfinite(tg)
        self.sum_tg2 += np.sum(np.where(ok, tg, 0.0) ** 2, axis=0)
        self.count_tg += np.sum(ok, axis=0)
        np.maximum(self.peak_a, np.max(np.abs(a[:, 1:]), axis=0), out=self.peak_a)
        np.minimum(self.min_gap, np.min(tr.gap_m[:, 1:], axis=0), out=self.min_gap)
        af = a[:, 1:] if self.a_last is None else np.vstack([self.a_last, a[:, 1:]])
        if af.shape[0] >= 2:
            self.sum_jerk2 += np.sum((np.diff(af, axis=0) / self.dt) ** 2, axis=0)
        self.a_last = a[-1:, 1:].copy()
        ttc = min_ttc_s(tr)
        if ttc is not None and (self.min_ttc is None or ttc < self.min_ttc):
            self.min_ttc = ttc

    def metrics(self) -> Motion:
        rows, n, dt = self.rows, self.n, self.dt
        norms = np.sqrt(self.sum_a2 * dt)
        followers = []
        for i in range(1, n):
            j = i - 1
            count_tg = int(self.count_tg[j])
            followers.append(
                FollowerMetrics(
                    index=i,
                    rms_spacing_error_m=float(np.sqrt(self.sum_e2[j] / rows)),
                    max_abs_spacing_error_m=float(self.peak_e[j]),
                    rms_time_gap_error_s=(
                        float(np.sqrt(self.sum_tg2[j] / count_tg)) if count_tg else None
                    ),
                    max_abs_accel_mps2=float(self.peak_a[j]),
                    min_gap_m=float(self.min_gap[j]),
                    rms_accel_mps2=float(np.sqrt(self.sum_a2[i] / rows)),
                    rms_jerk_mps3=(
                        float(np.sqrt(self.sum_jerk2[j] / (rows - 1))) if rows >= 2 else 0.0
                    ),
                )
            )
        return _motion(
            n, self.t_last, norms, self.peak_e, followers, float(np.min(self.min_gap)),
            self.min_ttc,
        )  # fmt: skip


def summarize(result: RunResult) -> Summary:
    """The run summary (DESIGN.md) of a finished run."""
    cfg = result.config
    up = cfg.control.upper
    n = cfg.vehicles
    motion = result.stats.metrics()
    sim_s = motion.sim_s
    wall = result.wall_s
    timing = result.timing
    return Summary(
        scenario=result.scenario.name,
        leader=cfg.leader,
        controller=up.controller,
        headway_s=up.headway_s,
        vehicles=n,
        backend=cfg.backend,
        seed=cfg.seed,
        sim_s=sim_s,
        collision=result.collision,
        collision_speed_mps=result.collision_speed_mps,
        min_gap_m=min_gap_m(motion.min_gap_m, result.perception),
        min_ttc_s=motion.min_ttc_s,
        # In the protocol's runs the string changes: its maneuvers' stability (the ratios by
        # index compare cars that need not follow each other).
        string_stable=(
            all(m.string_stable is not False for m in result.maneuvers)
            if managed(cfg, result.scenario)
            else motion.string_stable
        ),
        amplification_l2_accel=motion.amplification_l2_accel,
        amplification_peak_spacing_error=motion.amplification_peak_spacing_error,
        followers=motion.followers,
        v2v=result.v2v,
        inputs=inputs_summary(result.inputs_rejected),
        perception=result.perception,
        links=result.links,
        headway_held_max_s=max(
            (lk.headway_held_s.max for lk in result.links), default=up.headway_s
        ),
        # What a research run without the floor no longer promises (platoon.agent.safety).
        promises_given_up=[] if up.headway_floor else ["string-stable", "single-fault"],
        timing=Timing(
            wall_s=wall,
            realtime_factor=sim_s / wall if wall > 0 else None,
            vehicle_steps_per_s=(result.steps + 1) * n / wall if wall > 0 else None,
            deadline_miss_ratio=timing.get("deadline_miss_ratio"),  # None: lockstep
            loop_jitter_ms_p99=timing.get("loop_jitter_ms_p99"),
        ),
        events=result.events,
        scenario_events=dict(result.scenario.events),
        maneuvers=result.maneuvers,
        formation=result.formation or [list(range(n))],
        energy=result.energy,
        formation_on_road=UNSET if result.formation_on_road is None else result.formation_on_road,
        leader_profile=UNSET if cfg.leader_profile is None else cfg.leader_profile,
        # What was repaired in a recorded trace, kept with the run.
        warnings=list(result.scenario.warnings) if result.scenario.warnings else UNSET,
    )
