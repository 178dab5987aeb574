"""The street's centreline: the camera path resampled by arclength, smoothed and extended.

Road coordinates ``(s, d)`` are measured along it: arclength s and lateral offset d from the
ego path (+d to the right, along the normal ``(tz, -tx)``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ingest.synthetic.paths import CameraPath

CENTRELINE_STEP_M = 0.5
CENTRELINE_SMOOTHING_M = 1.5  # removes GPS jitter of real trajectories before tangents
# The street continues straight this far past both ends of the layout path.
EXTENSION_M = 300.0
MIN_PATH_LENGTH_M = 1.0  # shorter paths (a standing vehicle) get a straight street ahead


@dataclass(frozen=True, slots=True)
class Centreline:
    """The ego path resampled every 0.5 m of horizontal arclength.

    Attributes:
        s: (M,) arclength in metres, increasing.
        points: (M, 3) camera-height points (x, y, z).
        tangent: (M, 2) unit horizontal direction of travel (tx, tz).
        normal: (M, 2) unit horizontal right-hand normal (tz, -tx).
    """

    s: np.ndarray
    points: np.ndarray
    tangent: np.ndarray
    normal: np.ndarray

    def frame_at(self, s: np.ndarray | float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Interpolate (..., 3) point, (..., 2) tangent and (..., 2) normal at arclength s."""
        s = np.asarray(s, np.float64)
        point = np.stack([np.interp(s, self.s, self.points[:, i]) for i in range(3)], -1)
        tx = np.interp(s, self.s, self.tangent[:, 0])
        tz = np.interp(s, self.s, self.tangent[:, 1])
        norm = np.maximum(np.hypot(tx, tz), 1e-12)
        tangent = np.stack([tx / norm, tz / norm], -1)
        return point, tangent, np.stack([tangent[..., 1], -tangent[..., 0]], -1)


def _resample_polyline(points: np.ndarray, step: float) -> tuple[np.ndarray, np.ndarray]:
    """Resample (M, 3) points every ``step`` metres of horizontal arclength.

    Returns:
        s (K,) and points (K, 3); empty arrays when the path is shorter than one step.
    """
    seg = np.hypot(np.diff(points[:, 0]), np.diff(points[:, 2]))
    keep = np.concatenate([[True], seg > 1e-6])
    points = points[keep]
    s = np.concatenate([[0.0], np.cumsum(seg[seg > 1e-6])])
    if s[-1] < MIN_PATH_LENGTH_M:
        return np.zeros(0), np.zeros((0, 3))
    grid = np.arange(0.0, s[-1] + 1e-9, step)
    return grid, np.stack([np.interp(grid, s, points[:, i]) for i in range(3)], -1)


def _smooth(values: np.ndarray, sigma_samples: float) -> np.ndarray:
    """Gaussian smoothing along axis 0 with edge padding."""
    radius = max(1, int(3 * sigma_samples))
    taps = np.arange(-radius, radius + 1)
    kernel = np.exp(-0.5 * (taps / sigma_samples) ** 2)
    kernel /= kernel.sum()
    padded = np.pad(values, ((radius, radius), (0, 0)), mode="edge")
    return np.stack(
        [np.convolve(padded[:, c], kernel, mode="valid") for c in range(values.shape[1])], -1
    )


def build_centreline(path: CameraPath) -> Centreline:
    """Resample, smooth and extend the path's layout points into the street's centreline."""
    s, points = _resample_polyline(path.layout_points, CENTRELINE_STEP_M)
    if s.size < 2:
        forward = path.poses[0, :3, 2]
        heading = np.array([forward[0], forward[2]])
        heading = (
            heading / max(np.linalg.norm(heading), 1e-9)
            if np.any(heading)
            else np.array([0.0, 1.0])
        )
        s = np.array([0.0, CENTRELINE_STEP_M])
        start = path.poses[0, :3, 3]
        points = np.stack(
            [start, start + CENTRELINE_STEP_M * np.array([heading[0], 0.0, heading[1]])]
        )
    smooth = _smooth(points, CENTRELINE_SMOOTHING_M / CENTRELINE_STEP_M)
    tangent = np.gradient(smooth[:, [0, 2]], axis=0)
    tangent /= np.maximum(np.linalg.norm(tangent, axis=1, keepdims=True), 1e-12)
    num_ext = int(EXTENSION_M / CENTRELINE_STEP_M)
    offsets = np.arange(1, num_ext + 1) * CENTRELINE_STEP_M

    def extend(anchor: np.ndarray, direction: np.ndarray, sign: float) -> np.ndarray:
        xz = anchor[[0, 2]] + sign * offsets[:, None] * direction
        return np.stack([xz[:, 0], np.full(num_ext, anchor[1]), xz[:, 1]], -1)

    before = extend(points[0], tangent[0], -1.0)[::-1]
    after = extend(points[-1], tangent[-1], 1.0)
    all_points = np.concatenate([before, points, after])
    all_tangent = np.concatenate(
        [np.repeat(tangent[:1], num_ext, 0), tangent, np.repeat(tangent[-1:], num_ext, 0)]
    )
    all_s = np.concatenate([s[0] - offsets[::-1], s, s[-1] + offsets])
    normal = np.stack([all_tangent[:, 1], -all_tangent[:, 0]], -1)
    return Centreline(s=all_s, points=all_points, tangent=all_tangent, normal=normal)
