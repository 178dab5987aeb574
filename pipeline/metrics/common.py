"""What the metric modules share: positions of poses, the shape check of a GT/estimate pair,
rotation angles and the table format of a metric (numpy only)."""

from __future__ import annotations

import math

import numpy as np

RAD_TO_DEG = 180.0 / np.pi


def _positions(poses: np.ndarray) -> np.ndarray:
    return poses[..., :3, 3]


def _check_pair(gt: np.ndarray, est: np.ndarray, valid: np.ndarray | None) -> np.ndarray:
    """Shape checks at the public boundary; returns the (N,) valid mask."""
    if gt.ndim != 3 or gt.shape[1:] != (4, 4) or gt.shape != est.shape:
        raise ValueError(f"expected two (N, 4, 4) trajectories, got {gt.shape} and {est.shape}")
    if valid is None:
        return np.ones(len(gt), bool)
    valid = np.asarray(valid, bool)
    if valid.shape != (len(gt),):
        raise ValueError(f"valid must be ({len(gt)},), got {valid.shape}")
    return valid


def rotation_angle(R: np.ndarray) -> np.ndarray:
    """Angle (rad) of rotations (..., 3, 3), accurate at every angle (atan2 of sin and cos)."""
    cos = (np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0
    axis = np.stack(
        [R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]],
        axis=-1,
    )
    return np.arctan2(np.linalg.norm(axis, axis=-1) / 2.0, cos)


def yaw_angle(R: np.ndarray) -> np.ndarray:
    """Angle (rad) of rotations (..., 3, 3) about the camera's y axis (down): the turn angle.

    ``atan2(R[0, 2], R[2, 2])``: the direction the rotated optical axis points to in the x-z
    plane, exact for a pure yaw and the yaw part of a small general rotation.
    """
    return np.arctan2(R[..., 0, 2], R[..., 2, 2])


def format_metric(value: float | None, digits: int = 4) -> str:
    """A metric for a table: ``digits`` decimals, ``-`` where it is undefined (None or NaN)."""
    return "-" if value is None or math.isnan(value) else f"{value:.{digits}f}"
