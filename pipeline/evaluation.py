"""Evaluate a trained model on sequences with ground truth, as the paper's Tables 2 and 3.

A sequence arrives as ``EvalFrame``s (JPEG bytes, GT pose, optional GT depth, timestamp; the
job reads them with ingest's source adapters, so PNG sources are JPEG-encoded once, as in the
training shards). They are decoded at the network size, and the pose net predicts every
consecutive pair (``pipeline.inference.predict_sequence``). The
chained trajectory is scored by ``pipeline.metrics.evaluate_odometry`` three times, with the
alignments the paper's numbers need: none (snippet ATE aligns per snippet by itself), the
iterative 5-frame snippet scaling (docs/method.md d.2) and one global scale. Frames with GT depth
also get Eigen's depth metrics on the predicted depth (median scaled).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field

import numpy as np

from models.sfm import SfMModel
from pipeline.config import TrainConfig
from pipeline.dataset import decode_rgb
from pipeline.inference import predict_sequence
from pipeline.metrics import (
    DEPTH_METRIC_NAMES,
    OdometryReport,
    depth_errors,
    evaluate_odometry,
    format_metric,
    motion_correlations,
    static_pair_shares,
    stride2_step_ratios,
)
from pipeline.trajectory import chain_relative_transforms
from pipeline.validation import resize_depth

ALIGNMENTS = {"ate": "none", "snippet": "snippet5", "scale": "scale"}
DepthCrop = str  # "garg" (KITTI LiDAR convention) or "none"


@dataclass(frozen=True)
class EvalFrame:
    """One frame of a sequence with its ground truth."""

    jpeg: bytes
    pose: np.ndarray  # (4, 4) T_world_cam
    timestamp_s: float | None = None
    depth: np.ndarray | None = None  # (H, W) metres, 0 = no value


@dataclass
class SequenceEvaluation:
    """Everything measured on one sequence."""

    name: str
    reports: dict[str, OdometryReport]  # keyed like ALIGNMENTS
    est: np.ndarray  # (N, 4, 4) chained prediction, first frame at the origin
    gt: np.ndarray  # (N, 4, 4)
    timestamps: np.ndarray  # (N,) seconds (frame index / 10 Hz when the source has none)
    frames_per_s: float
    depth: dict[str, float] = field(default_factory=dict)  # mean Eigen metrics, if GT depth
    depth_images: int = 0
    depth_samples: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = field(default_factory=list)
    static_shares: dict[str, float] = field(default_factory=dict)  # metrics.static_pair_shares
    stride_ratios: dict[str, float] = field(default_factory=dict)  # metrics.stride2_step_ratios

    def metrics(self) -> dict[str, float]:
        """Flat metric dict (the JSON/mlflow view)."""
        ate, snippet, scale = (self.reports[k] for k in ("ate", "snippet", "scale"))
        values = {
            "ate5_mean": ate.ate5.mean,
            "ate5_std": ate.ate5.std,
            "ate3_mean": ate.ate3.mean,
            "ate3_std": ate.ate3.std,
            "t_rel_snippet": snippet.drift.t_rel,
            "r_rel_snippet": snippet.drift.r_rel,
            "t_rel_scale": scale.drift.t_rel,
            "r_rel_scale": scale.drift.r_rel,
            "segments": float(scale.drift.segments),
            "ate_sim3_rmse": ate.ate_sim3.rmse,
            "pose_fps": self.frames_per_s,
            "frames": float(len(self.gt)),
        }
        values |= motion_correlations(self.gt, self.est)
        values |= self.static_shares
        values |= self.stride_ratios
        values |= {f"depth_{name}": value for name, value in self.depth.items()}
        return values


def evaluate_sequence(
    model: SfMModel,
    cfg: TrainConfig,
    name: str,
    sequence: Iterable[EvalFrame],
    *,
    batch_size: int,
    depth_crop: DepthCrop = "garg",
    depth_samples: int = 3,
    on_progress: Callable[[int], None] | None = None,
    mirror_average: bool = False,
    static_pairs: bool = False,
    stride_pairs: bool = False,
) -> SequenceEvaluation:
    """Predict and score one sequence (see the module docstring); ``static_pairs`` adds
    ``static_t_share`` / ``static_yaw_share`` (``metrics.static_pair_shares``),
    ``stride_pairs`` ``stride2_step_ratio`` and its ``_true`` (``metrics.stride2_step_ratios``;
    a sequence of 3 frames or more)."""
    size = (cfg.data.width, cfg.data.height)
    poses: list[np.ndarray] = []
    stamps: list[float | None] = []
    pending_depth: dict[int, np.ndarray] = {}
    rows: list[dict[str, float]] = []
    samples: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
    images: dict[int, np.ndarray] = {}

    def frames() -> Iterator[np.ndarray]:
        for index, record in enumerate(sequence):
            poses.append(record.pose)
            stamps.append(record.timestamp_s)
            image = decode_rgb(record.jpeg, size)
            if record.depth is not None:
                pending_depth[index] = record.depth
                if len(samples) + len(images) < depth_samples:
                    images[index] = image
            yield image

    def on_depth(index: int, predicted: np.ndarray) -> None:
        gt = pending_depth.pop(index, None)
        if gt is None:
            return
        errors, _ = depth_errors(
            gt, resize_depth(predicted, gt.shape), garg_crop=depth_crop == "garg"
        )
        rows.append(errors)
        if index in images:
            samples.append((images.pop(index), predicted, gt))

    prediction = predict_sequence(
        model,
        frames(),
        batch_size=batch_size,
        on_depth=on_depth,
        on_progress=on_progress,
        mirror_average=mirror_average,
        static_pairs=static_pairs,
        stride_pairs=stride_pairs,
    )
    result = score_trajectory(
        name, np.stack(poses), prediction.T_next_prev, stamps, frames_per_s=prediction.frames_per_s
    )
    if rows:
        result.depth = mean_depth_metrics(rows)
        result.depth_images = len(rows)
    result.depth_samples = samples
    if prediction.T_static is not None:
        result.static_shares = static_pair_shares(prediction.T_static, prediction.T_next_prev)
    if prediction.T_skip is not None and len(prediction.T_skip):
        result.stride_ratios = stride2_step_ratios(
            prediction.T_skip, prediction.T_next_prev, np.stack(poses)
        )
    return result


def mean_depth_metrics(rows: Sequence[dict[str, float]]) -> dict[str, float]:
    """Eigen's protocol: per-image metrics, averaged over images."""
    return {name: float(np.mean([row[name] for row in rows])) for name in DEPTH_METRIC_NAMES}


def score_trajectory(
    name: str,
    gt: np.ndarray,
    T_next_prev: np.ndarray,
    timestamps: Sequence[float | None] | None = None,
    *,
    frames_per_s: float = math.nan,
) -> SequenceEvaluation:
    """Every odometry number of chained motions ``T_next_prev`` (N-1, 4, 4) against ``gt``.

    The same scoring for a model's predictions and for baselines (zero motion, a constant
    straight-ahead step), so they are compared by one piece of code.
    """
    est = chain_relative_transforms(T_next_prev)
    reports = {key: evaluate_odometry(gt, est, align=mode) for key, mode in ALIGNMENTS.items()}
    stamps = timestamps if timestamps is not None else [None] * len(gt)
    return SequenceEvaluation(
        name=name,
        reports=reports,
        est=est,
        gt=gt,
        timestamps=np.array(
            [i / 10.0 if t is None else t for i, t in enumerate(stamps)], dtype=np.float64
        ),
        frames_per_s=frames_per_s,
    )


def format_table(results: Sequence[SequenceEvaluation]) -> str:
    """Rows of the paper's Table 2 (snippet ATE) and Table 3 (drift), one column per sequence."""
    width = 20
    header = f"{'':<34}" + "".join(f"{'Seq. ' + r.name:>{width}}" for r in results)
    rows = [
        (
            "ATE 5 frames (m)",
            lambda m: f"{format_metric(m['ate5_mean'])} +- {format_metric(m['ate5_std'])}",
        ),
        (
            "ATE 3 frames (m)",
            lambda m: f"{format_metric(m['ate3_mean'])} +- {format_metric(m['ate3_std'])}",
        ),
        ("t_rel (%), 5-frame snippet scaling", lambda m: format_metric(m["t_rel_snippet"], 2)),
        ("r_rel (deg/100 m), snippet scaling", lambda m: format_metric(m["r_rel_snippet"], 2)),
        ("t_rel (%), global scale", lambda m: format_metric(m["t_rel_scale"], 2)),
        ("r_rel (deg/100 m), global scale", lambda m: format_metric(m["r_rel_scale"], 2)),
        ("segments (100-800 m)", lambda m: f"{int(m['segments'])}"),
        ("ATE RMSE Sim(3) (m)", lambda m: format_metric(m["ate_sim3_rmse"], 3)),
        ("pose inference (frames/s)", lambda m: format_metric(m["pose_fps"], 1)),
    ]
    if any(r.depth for r in results):
        rows += [
            ("depth abs rel", lambda m: format_metric(m.get("depth_abs_rel", math.nan))),
            ("depth delta < 1.25", lambda m: format_metric(m.get("depth_a1", math.nan))),
        ]
    if any(r.static_shares for r in results):
        rows += [
            ("static share, step", lambda m: format_metric(m["static_t_share"], 2)),
            ("static share, turn", lambda m: format_metric(m["static_yaw_share"], 2)),
        ]
    if any(r.stride_ratios for r in results):
        rows.append(
            (
                "stride-2 step ratio (true)",
                lambda m: (
                    f"{format_metric(m.get('stride2_step_ratio', math.nan), 2)} "
                    f"({format_metric(m.get('stride2_step_ratio_true', math.nan), 2)})"
                ),
            )
        )
    metrics = [r.metrics() for r in results]
    lines = [header]
    for label, cell in rows:
        lines.append(f"{label:<34}" + "".join(f"{cell(m):>{width}}" for m in metrics))
    return "\n".join(lines)
