"""``jobs/evaluate.py --gt --est``: a trajectory file against ground truth (numpy only).

Three steps: get (GT, estimate, matched frames) poses (``poses_from_files``),
``pipeline.metrics.evaluate_odometry``, then ``write_outputs``; ``evaluate_files`` runs them.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from pipeline.metrics import OdometryReport, evaluate_odometry
from pipeline.metrics import format_metric as _fmt  # short: the table lines below
from pipeline.trajectory import (
    Trajectory,
    TrajectoryFormatError,
    match_to_reference,
    read_timestamps,
    read_trajectory,
)

EXIT_BAD_INPUT = 2  # argparse's status for a bad command line; a bad input file is the same


def _with_times(trajectory: Trajectory, times: Path | None) -> Trajectory:
    """Attach ``--times`` to a KITTI trajectory (TUM files carry their own)."""
    if times is None or trajectory.timestamps is not None:
        return trajectory
    return trajectory.with_timestamps(read_timestamps(times))


def poses_from_files(args: argparse.Namespace) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Read --gt and --est and put the estimate on GT's frames.

    Returns:
        (N, 4, 4) GT poses, (N, 4, 4) estimated poses and (N,) bool matched frames: what
        ``evaluate_odometry`` takes, whatever produced the estimate.
    """
    gt = read_trajectory(args.gt, args.gt_format)
    est = read_trajectory(args.est, args.format)
    if (gt.timestamps is None) != (est.timestamps is None):
        gt, est = _with_times(gt, args.times), _with_times(est, args.times)
    est_poses, valid = match_to_reference(gt, est, max_time_diff=args.max_diff)
    return gt.poses, est_poses, valid


def write_outputs(report: OdometryReport, args: argparse.Namespace) -> None:
    """Print the table; write --json and --plot when asked for."""
    print(format_report(report, str(args.gt), str(args.est)))
    if args.json is not None:
        payload = {"gt": str(args.gt), "est": str(args.est), **report.to_dict()}
        args.json.write_text(json.dumps(payload, indent=2) + "\n")
        print(f"\nmetrics written to {args.json}")
    if args.plot is not None:
        from pipeline.plots import plot_odometry  # matplotlib only when a plot is asked for

        plot_odometry(report, args.plot, title=args.est.name)
        print(f"plot written to {args.plot}")


def format_report(report: OdometryReport, gt_name: str, est_name: str) -> str:
    """The readable table printed by the CLI."""
    d = report.drift
    lines = [
        f"ground truth : {gt_name} ({report.num_frames} frames)",
        f"estimate     : {est_name} ({report.num_matched} of {report.num_frames} frames matched)",
        f"alignment    : {report.alignment.mode} = {report.alignment.description}"
        + ("" if report.alignment.scale is None else f" (scale {report.alignment.scale:.6g})"),
        "",
        f"KITTI devkit : t_rel {_fmt(d.t_rel)} %   r_rel {_fmt(d.r_rel)} deg/100 m   "
        f"({d.segments} segments)",
        "",
        "length (m)  segments  t_rel (%)  r_rel (deg/100 m)",
    ]
    lines += [
        f"{length:>10}  {x.segments:>8}  {_fmt(x.t_rel):>9}  {_fmt(x.r_rel):>17}"
        for length, x in report.per_length.items()
    ]
    lines.append("")
    for snippet in (report.ate5, report.ate3):
        lines.append(
            f"snippet ATE, {snippet.num_frames} frames ({snippet.protocol}): "
            f"{_fmt(snippet.mean, 6)} +- {_fmt(snippet.std, 6)} m ({snippet.snippets} snippets)"
        )
    lines += [
        f"ATE RMSE     : {_fmt(report.ate.rmse)} m after '{report.alignment.mode}', "
        f"{_fmt(report.ate_se3.rmse)} m SE(3), {_fmt(report.ate_sim3.rmse)} m Sim(3) "
        f"(scale {report.sim3_scale:.6g})",
        f"RPE (1 frame): translation rmse {_fmt(report.rpe_trans.rmse)} m, "
        f"mean {_fmt(report.rpe_trans.mean)} m; rotation rmse {_fmt(report.rpe_rot_deg.rmse)} "
        f"deg, mean {_fmt(report.rpe_rot_deg.mean)} deg",
    ]
    return "\n".join(lines)


def evaluate_files(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    """``jobs/evaluate.py`` on --gt and --est: the table, and --json / --plot when asked for."""
    if args.gt is None or args.est is None:
        parser.error("give --gt and --est (trajectory files), or --run with --kitti-odometry")
    try:
        gt, est, valid = poses_from_files(args)
        report = evaluate_odometry(
            gt, est, valid=valid, align=args.align, snippet_protocol=args.snippet_protocol
        )
    except (OSError, TrajectoryFormatError, ValueError) as error:
        print(f"evaluate: error: {error}", file=sys.stderr)
        return EXIT_BAD_INPUT
    write_outputs(report, args)
    return 0
