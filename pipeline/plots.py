"""Evaluation plots (matplotlib, Agg canvas; import this module only when plotting).

Figures are built on ``matplotlib.figure.Figure`` with an Agg canvas, never through pyplot,
so plotting changes no global backend state and needs no display.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from pipeline.metrics import OdometryReport

FIGURE_SIZE_IN = (15.0, 5.0)
DPI = 110


def plot_odometry(report: OdometryReport, path: str | Path, title: str = "") -> None:
    """Write a PNG: top-down trajectory (x-z plane, estimate after the report's alignment vs
    GT, both in the first frame) and the per-length t_rel and r_rel bars of the devkit."""
    figure = Figure(figsize=FIGURE_SIZE_IN, dpi=DPI)
    FigureCanvasAgg(figure)
    top_down, t_bars, r_bars = figure.subplots(1, 3, width_ratios=(1.4, 1, 1))

    gt, est = report.gt[:, :3, 3], report.aligned[report.valid, :3, 3]
    # x right, z forward: looking down the camera's -y (up) axis shows the road plan.
    top_down.plot(gt[:, 0], gt[:, 2], color="black", linewidth=1.5, label="ground truth")
    top_down.plot(est[:, 0], est[:, 2], color="tab:red", linewidth=1.0, label="estimate")
    top_down.plot(gt[0, 0], gt[0, 2], "ks", label="start")
    top_down.set(xlabel="x (m)", ylabel="z (m)", title=f"trajectory ({report.alignment.mode})")
    top_down.set_aspect("equal", adjustable="datalim")
    top_down.legend(loc="best")
    top_down.grid(alpha=0.3)

    lengths = list(report.per_length)
    positions = np.arange(len(lengths))
    for axes, key, label, colour in (
        (t_bars, "t_rel", "t_rel (%)", "tab:blue"),
        (r_bars, "r_rel", "r_rel (deg / 100 m)", "tab:orange"),
    ):
        values = [getattr(report.per_length[length], key) for length in lengths]
        axes.bar(positions, np.nan_to_num(values), color=colour)
        axes.set_xticks(positions, [str(length) for length in lengths])
        axes.set(xlabel="segment length (m)", ylabel=label, title=f"{label} per length")
        axes.grid(axis="y", alpha=0.3)
    drift = report.drift
    figure.suptitle(
        f"{title}  t_rel {drift.t_rel:.3f} %  r_rel {drift.r_rel:.3f} deg/100 m  "
        f"({drift.segments} segments)".strip()
    )
    figure.tight_layout()
    figure.savefig(Path(path))
