"""Eigen depth metrics (docs/method.md d.3, monodepth2 ``evaluate_depth.py``): the Garg crop,
per-image ``depth_errors`` and their mean over images (numpy only)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

MIN_DEPTH_M = 1e-3
MAX_DEPTH_M = 80.0
# Garg crop as fractions of the GT image size: rows [top, bottom), cols [left, right).
GARG_CROP_FRACTIONS = (0.40810811, 0.99189189, 0.03594771, 0.96405229)
DELTA_THRESHOLD = 1.25
DEPTH_METRIC_NAMES = ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3")


def garg_crop_mask(height: int, width: int) -> np.ndarray:
    """(H, W) bool Garg crop: rows [0.408 H, 0.992 H), cols [0.036 W, 0.964 W), floored as
    monodepth2's ``astype(np.int32)`` (rows 153-370, cols 44-1196 for 375x1242)."""
    top, bottom, left, right = (
        int(f * size)
        for f, size in zip(GARG_CROP_FRACTIONS, (height, height, width, width), strict=True)
    )
    mask = np.zeros((height, width), bool)
    mask[top:bottom, left:right] = True
    return mask


def depth_errors(
    gt: np.ndarray,
    pred: np.ndarray,
    *,
    min_depth: float = MIN_DEPTH_M,
    max_depth: float = MAX_DEPTH_M,
    garg_crop: bool = True,
    median_scaling: bool = True,
) -> tuple[dict[str, float], float]:
    """Eigen's depth errors of one image (docs/method.md d.3, monodepth2 ``compute_errors``).

    Valid pixels: ``min_depth < gt < max_depth`` (GT 0 = no value) inside the Garg crop. The
    prediction is median-scaled on them (``median(gt) / median(pred)``), then clamped to
    ``[min_depth, max_depth]``.

    Args:
        gt: (H, W) GT depth in metres (synthetic GT or projected LiDAR), 0 where unknown.
        pred: (H, W) predicted depth, already resized to the GT's size.

    Returns:
        The ``DEPTH_METRIC_NAMES`` errors and the median scale ratio used (1 without scaling).
    """
    gt, pred = np.asarray(gt, np.float64), np.asarray(pred, np.float64)
    if gt.ndim != 2 or gt.shape != pred.shape:
        raise ValueError(
            f"expected (H, W) GT and prediction of one size, got {gt.shape}, {pred.shape}"
        )
    mask = (gt > min_depth) & (gt < max_depth)
    if garg_crop:
        mask &= garg_crop_mask(*gt.shape)
    if not mask.any():
        raise ValueError("no valid GT depth pixel in the image")
    g, p = gt[mask], pred[mask]
    ratio = float(np.median(g) / np.median(p)) if median_scaling else 1.0
    p = np.clip(p * ratio, min_depth, max_depth)
    thresh = np.maximum(g / p, p / g)
    errors = {
        "abs_rel": float(np.mean(np.abs(g - p) / g)),
        "sq_rel": float(np.mean((g - p) ** 2 / g)),
        "rmse": float(np.sqrt(np.mean((g - p) ** 2))),
        "rmse_log": float(np.sqrt(np.mean((np.log(g) - np.log(p)) ** 2))),
        "a1": float(np.mean(thresh < DELTA_THRESHOLD)),
        "a2": float(np.mean(thresh < DELTA_THRESHOLD**2)),
        "a3": float(np.mean(thresh < DELTA_THRESHOLD**3)),
    }
    return errors, ratio


@dataclass(frozen=True, slots=True)
class DepthReport:
    """Per-image errors averaged over images (Eigen), with monodepth2's median-ratio stats."""

    metrics: dict[str, float]
    per_image: dict[str, np.ndarray]
    ratio_mean: float
    ratio_std: float
    num_images: int


def eigen_depth_metrics(
    gts: Sequence[np.ndarray],
    preds: Sequence[np.ndarray],
    *,
    min_depth: float = MIN_DEPTH_M,
    max_depth: float = MAX_DEPTH_M,
    garg_crop: bool = True,
    median_scaling: bool = True,
) -> DepthReport:
    """``depth_errors`` of every (H_i, W_i) GT / prediction pair, then the mean over images.

    ``max_depth=50`` gives the 50 m cap variant; the options are those of ``depth_errors``.
    """
    if len(gts) != len(preds) or not gts:
        raise ValueError(f"need as many predictions as GT maps (>0), got {len(preds)}, {len(gts)}")
    rows, ratios = [], []
    for index, (gt, pred) in enumerate(zip(gts, preds, strict=True)):
        try:
            errors, ratio = depth_errors(
                gt,
                pred,
                min_depth=min_depth,
                max_depth=max_depth,
                garg_crop=garg_crop,
                median_scaling=median_scaling,
            )
        except ValueError as error:
            raise ValueError(f"image {index}: {error}") from None
        rows.append(errors)
        ratios.append(ratio)
    per_image = {name: np.array([row[name] for row in rows]) for name in DEPTH_METRIC_NAMES}
    return DepthReport(
        metrics={name: float(values.mean()) for name, values in per_image.items()},
        per_image=per_image,
        ratio_mean=float(np.mean(ratios)),
        ratio_std=float(np.std(ratios)),
        num_images=len(rows),
    )
