"""Figures like the paper's Figures 3-4: speed, spacing error, time gap and acceleration of every
vehicle against time; several runs overlay (line style per run, colour per vehicle)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # files only, no screen
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.patches import Rectangle

from platoon.units import KMH_PER_MPS

STYLES = ["-", "--", ":", "-."]


def plot_runs(
    runs: Sequence[tuple[str, dict[str, np.ndarray], float]], path: Path, title: str = ""
) -> None:
    """runs: (label, series from ``trace_series``/``read_timeseries``, headway_s)."""
    fig, axes = plt.subplots(4, 1, figsize=(10, 11), sharex=True)
    cmap = plt.get_cmap("viridis")
    for r, (label, s, headway) in enumerate(runs):
        style = STYLES[r % len(STYLES)]
        t = s["t_s"]
        n = s["v_mps"].shape[1]
        for i in range(n):
            color = "black" if i == 0 else cmap((i - 1) / max(1, n - 2))
            name = (
                f"{label}: {'leader' if i == 0 else f'veh {i}'}" if (i in (0, 1, n - 1)) else None
            )
            axes[0].plot(t, s["v_mps"][:, i] * KMH_PER_MPS, style, color=color, lw=1, label=name)
            axes[3].plot(t, s["a_mps2"][:, i], style, color=color, lw=1)
            if i > 0:
                axes[1].plot(t, s["spacing_error_m"][:, i], style, color=color, lw=1)
                axes[2].plot(t, s["time_headway_s"][:, i], style, color=color, lw=1)
        axes[2].axhline(headway, color="red", lw=0.8, ls=style)
    axes[0].set_ylabel("speed (km/h)")
    axes[1].set_ylabel("spacing error (m)")
    axes[2].set_ylabel("time headway (gap - s0)/v (s)")
    axes[3].set_ylabel("acceleration (m/s$^2$)")
    axes[3].set_xlabel("time (s)")
    tg = np.concatenate([s["time_headway_s"][:, 1:].ravel() for _, s, _ in runs])
    tg = tg[np.isfinite(tg)]
    if tg.size:
        lo, hi = np.percentile(tg, [0.5, 99.5])
        axes[2].set_ylim(max(0.0, lo - 0.1), hi + 0.1)
    for ax in axes:
        ax.grid(True, alpha=0.3)
    axes[0].legend(fontsize=7, ncol=2, loc="best")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_birdseye(data: dict[str, Any], path: Path, title: str = "") -> None:
    """Three panels: the road from above (lane lines, the platoon every 0.5 s in blue, the
    traffic in grey); a moment in road coordinates (arc length and lateral offset, the cars as
    boxes, a line from each follower to its chosen target), at the first target switch or
    half-way; and, like the paper's Figure 10, the chosen target's lateral offset from the lane's
    centre against the lane's boundaries over time, for the follower whose target changed most
    (follower 1 if none did)."""
    fig, (top, mid, bottom) = plt.subplots(3, 1, figsize=(10, 13), height_ratios=[2, 1, 1])
    for xs, ys in data["lanes"]:
        top.plot(xs, ys, color="0.6", lw=0.8)
    n = data["platoon"]
    frames = data["frames"]
    for f in frames:
        top.scatter(f["x"][n:], f["y"][n:], s=3, color="0.3", alpha=0.35, lw=0)
        top.scatter(f["x"][:n], f["y"][:n], s=4, color="tab:blue", alpha=0.5, lw=0)
    xs_all = [x for xs, _ in data["lanes"] for x in xs]
    ys_all = [y for _, ys in data["lanes"] for y in ys]
    if max(ys_all) - min(ys_all) > 0.05 * (max(xs_all) - min(xs_all)):
        top.set_aspect("equal", adjustable="datalim")  # a curved road: its true shape
    top.set_xlabel("X (m)")
    top.set_ylabel("Y (m)")
    top.set_title("from above: the platoon (blue) and the traffic (grey) every 0.5 s")
    # The moment: the first frame at or after the first switch of any follower's target.
    first = None
    for f_no in range(1, len(frames)):
        before = frames[f_no - 1]["chosen"]
        if -1 not in before[1:] and frames[f_no]["chosen"] != before:
            first = f_no
            break
    f = frames[first if first is not None else len(frames) // 2]
    s_ref = f["s"][0]
    cmap = plt.get_cmap("viridis")
    for d in data["lanes_d"]:
        mid.axhline(d, color="0.6", lw=0.8)
    for j, (s, d, obj) in enumerate(zip(f["s"], f["d"], f["ids"], strict=True)):
        colour = "tab:blue" if j < n else "0.4"
        mid.add_patch(Rectangle((s - s_ref - 4.8, d - 0.9), 4.8, 1.8, color=colour,
                                    alpha=0.8))  # fmt: skip
        mid.annotate(str(obj if j < n else obj % 1000), (s - s_ref - 2.4, d), fontsize=6,
                     ha="center", va="center", color="white")  # fmt: skip
    for i in range(1, n):
        c = f["chosen"][i]
        if isinstance(c, int) and c in f["ids"]:
            j = f["ids"].index(c)
            mid.annotate(
                "",
                (f["s"][j] - s_ref - 4.8, f["d"][j]),
                (f["s"][i] - s_ref, f["d"][i]),
                arrowprops={"arrowstyle": "->", "color": cmap((i - 1) / max(1, n - 2))},
            )
    mid.set_xlim(min(f["s"][:n]) - s_ref - 30.0, 40.0)
    mid.set_ylim(min(data["lanes_d"]) - 1.0, max(data["lanes_d"]) + 1.0)
    mid.set_xlabel("arc length from the leader's front (m)")
    mid.set_ylabel("lateral offset (m)")
    mid.set_title(f"at t = {f['t_s']:.1f} s: arrows from each follower to its chosen target")
    lat = data["lateral"]
    counts = [len({round(r[1]) for r in rows}) for rows in lat]
    i = max(range(1, n), key=lambda k: (counts[k], -k)) if n > 1 else 1
    rows = np.asarray(lat[i]) if lat[i] else np.zeros((0, 2))
    half = 0.5 * data["lane_width_m"]
    if rows.size:
        bottom.plot(rows[:, 0], rows[:, 1], ".", ms=2, label=f"follower {i}'s chosen target")
    bottom.axhline(half, color="red", lw=0.8, label="its lane's boundaries")
    bottom.axhline(-half, color="red", lw=0.8)
    bottom.set_ylim(-2.5 * half, 2.5 * half)
    bottom.set_xlabel("time (s)")
    bottom.set_ylabel("lateral offset from lane centre (m)")
    bottom.legend(fontsize=8)
    bottom.grid(True, alpha=0.3)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
