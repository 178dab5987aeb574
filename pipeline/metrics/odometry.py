"""Every odometry metric of one sequence: ``evaluate_odometry`` and its ``OdometryReport``."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from pipeline.metrics.common import _check_pair
from pipeline.metrics.drift import (
    Drift,
    SegmentErrors,
    drift,
    drift_per_length,
    drift_per_speed,
    segment_errors,
)
from pipeline.metrics.trajectory_errors import (
    SNIPPET_LENGTHS,
    Alignment,
    AlignMode,
    ErrorStats,
    SnippetATE,
    SnippetProtocol,
    absolute_trajectory_error,
    align_trajectory,
    ate_umeyama,
    express_in_frame,
    relative_pose_error,
    snippet_ate,
)


@dataclass(frozen=True, slots=True)
class OdometryReport:
    """Every odometry metric of one sequence; ``to_dict`` is the JSON form.

    ``gt`` and ``aligned`` are the (N, 4, 4) trajectories the drift was computed on (both in
    the first common frame), kept for plots.
    """

    alignment: Alignment
    drift: Drift
    per_length: dict[int, Drift]
    per_speed: dict[int, Drift]
    segments: SegmentErrors
    ate5: SnippetATE
    ate3: SnippetATE
    ate: ErrorStats
    ate_se3: ErrorStats
    ate_sim3: ErrorStats
    sim3_scale: float
    rpe_trans: ErrorStats
    rpe_rot_deg: ErrorStats
    num_frames: int
    num_matched: int
    gt: np.ndarray
    aligned: np.ndarray
    valid: np.ndarray

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary (NaN becomes None)."""

        def number(value: float) -> float | None:
            return None if np.isnan(value) else value

        def curve(drifts: dict[int, Drift], key: str) -> list[dict[str, Any]]:
            return [
                {key: k, "t_rel": number(d.t_rel), "r_rel": number(d.r_rel), "segments": d.segments}
                for k, d in drifts.items()
            ]

        out: dict[str, Any] = {
            "alignment": {
                "mode": self.alignment.mode,
                "description": self.alignment.description,
                "scale": self.alignment.scale,
            },
            "t_rel": number(self.drift.t_rel),
            "r_rel": number(self.drift.r_rel),
            "segments": self.drift.segments,
            "per_length": curve(self.per_length, "length_m"),
            "per_speed": curve(self.per_speed, "speed_mps"),
            "snippet_protocol": self.ate5.protocol,
        }
        for snippet in (self.ate5, self.ate3):
            key = f"ate{snippet.num_frames}"
            out[f"{key}_mean"] = snippet.mean
            out[f"{key}_std"] = snippet.std
            out[f"{key}_snippets"] = snippet.snippets
        out |= {
            "ate_rmse": self.ate.rmse,
            "ate_se3_rmse": self.ate_se3.rmse,
            "ate_sim3_rmse": self.ate_sim3.rmse,
            "ate_sim3_scale": self.sim3_scale,
            "rpe_trans_m": _stats_dict(self.rpe_trans),
            "rpe_rot_deg": _stats_dict(self.rpe_rot_deg),
            "frames": self.num_frames,
            "frames_matched": self.num_matched,
        }
        return out


def _stats_dict(stats: ErrorStats) -> dict[str, float]:
    return {name: getattr(stats, name) for name in ErrorStats.__slots__}


def evaluate_odometry(
    gt: np.ndarray,
    est: np.ndarray,
    *,
    valid: np.ndarray | None = None,
    align: AlignMode = "none",
    snippet_protocol: SnippetProtocol = "sfmlearner",
) -> OdometryReport:
    """Every odometry metric of one sequence (see the module docstring for the order).

    Args:
        gt: (N, 4, 4) GT camera-to-world poses, every frame.
        est: (N, 4, 4) estimated camera-to-world poses on the same frames (e.g. chained pose-net
            predictions, or ``pipeline.trajectory.match_to_reference`` of a file).
        valid: (N,) bool frames the estimate has, or None for all.
        align: one of ``ALIGN_MODES``, applied before t_rel / r_rel, ATE and RPE.
        snippet_protocol: one of ``SNIPPET_PROTOCOLS`` for the 5- and 3-frame snippet ATE.
    """
    valid = _check_pair(gt, est, valid)
    first = int(np.flatnonzero(valid)[0]) if valid.any() else 0
    if valid.sum() < 2:
        raise ValueError("the estimate needs at least 2 frames")
    gt0, est0 = express_in_frame(gt, first), express_in_frame(est, first)
    aligned, alignment = align_trajectory(gt0, est0, align, valid)
    segments = segment_errors(gt0, aligned, valid)
    ate_se3, _ = ate_umeyama(gt0, est0, with_scale=False, valid=valid)
    ate_sim3, sim3 = ate_umeyama(gt0, est0, with_scale=True, valid=valid)
    rpe_trans, rpe_rot = relative_pose_error(gt0, aligned, valid)
    ate5, ate3 = (
        snippet_ate(gt0, est0, n, protocol=snippet_protocol, valid=valid) for n in SNIPPET_LENGTHS
    )
    return OdometryReport(
        alignment=alignment,
        drift=drift(segments.t_err, segments.r_err),
        per_length=drift_per_length(segments),
        per_speed=drift_per_speed(segments),
        segments=segments,
        ate5=ate5,
        ate3=ate3,
        ate=absolute_trajectory_error(gt0, aligned, valid),
        ate_se3=ate_se3,
        ate_sim3=ate_sim3,
        sim3_scale=sim3.scale,
        rpe_trans=rpe_trans,
        rpe_rot_deg=rpe_rot,
        num_frames=len(gt),
        num_matched=int(valid.sum()),
        gt=gt0,
        aligned=aligned,
        valid=valid,
    )
