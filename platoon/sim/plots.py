"""Figures like the paper's Figures 3-4: speed, spacing error, time gap and acceleration of every
vehicle against time; several runs overlay (line style per run, colour per vehicle)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only, no screen
import matplotlib.pyplot as plt
import numpy as np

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
