"""The KITTI devkit's drift: segments along the GT path, their errors, t_rel and r_rel per
length and per speed, in the devkit's precision (numpy only; see ``pipeline.metrics``)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from pipeline.metrics.common import RAD_TO_DEG, _check_pair, _positions

SEGMENT_LENGTHS_M = (100, 200, 300, 400, 500, 600, 700, 800)
SEGMENT_STEP_FRAMES = 10  # the devkit's step_size: one start per second at 10 Hz
# The devkit turns a segment's frame count into a speed assuming 10 Hz.
FRAME_PERIOD_S = 0.1
# The devkit's per-speed curve: centres 2, 4, ..., 24 m/s, each taking segments within 2 m/s.
SPEED_CENTRES_MPS = tuple(range(2, 25, 2))
SPEED_HALF_WIDTH_MPS = 2.0
PER_100_M = 100.0


# KITTI devkit drift ----------------------------------------------------------------------


def trajectory_distances(poses: np.ndarray) -> np.ndarray:
    """Cumulative path length of (N, 4, 4) poses: (N,) float32, ``dist[0] = 0``.

    float32 and a sequential sum, as the devkit's ``vector<float>``: the last-frame rule
    compares these values, so their rounding decides a segment's last frame at the margin.
    """
    steps = (_positions(poses[:-1]) - _positions(poses[1:])).astype(np.float32)  # (N-1, 3)
    step_lengths = np.sqrt(
        steps[:, 0] * steps[:, 0] + steps[:, 1] * steps[:, 1] + steps[:, 2] * steps[:, 2]
    )
    dist = np.zeros(len(poses), np.float32)
    np.cumsum(step_lengths, out=dist[1:])  # numpy accumulates float32 sequentially
    return dist


def segment_bounds(
    dist: np.ndarray,
    lengths_m: Sequence[float] = SEGMENT_LENGTHS_M,
    step_frames: int = SEGMENT_STEP_FRAMES,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The devkit's segments: every start frame (step ``step_frames``) and every length.

    The last frame is the first i >= first with ``dist[i] > dist[first] + length`` (the
    devkit's ``lastFrameFromSegmentLength``); a segment with no such frame is dropped. dist is
    non-decreasing, so a right-sided binary search over the whole array finds that i.

    Args:
        dist: (N,) float32 from ``trajectory_distances``.

    Returns:
        (S,) first frames, (S,) last frames and (S,) float32 lengths, start-major as the
        devkit lists them.
    """
    firsts = np.arange(0, len(dist), step_frames)
    lengths = np.asarray(lengths_m, np.float32)
    targets = dist[firsts, None] + lengths[None, :]  # (F, L) float32, as the devkit's sum
    lasts = np.searchsorted(dist, targets.ravel(), side="right").reshape(targets.shape)
    exists = lasts < len(dist)
    first_grid = np.broadcast_to(firsts[:, None], targets.shape)
    length_grid = np.broadcast_to(lengths[None, :], targets.shape)
    return first_grid[exists], lasts[exists], length_grid[exists]


@dataclass(frozen=True, slots=True)
class SegmentErrors:
    """Per-segment devkit errors, all (S,): first/last frame, nominal length (m), translation
    error per metre (m/m), rotation error per metre (rad/m) and speed (m/s)."""

    first: np.ndarray
    last: np.ndarray
    length_m: np.ndarray
    t_err: np.ndarray
    r_err: np.ndarray
    speed_mps: np.ndarray

    def __len__(self) -> int:
        return len(self.first)


def _devkit_errors(E: np.ndarray, lengths: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The devkit's ``translationError`` / ``rotationError`` over length, in its precision.

    Args:
        E: (S, 4, 4) float64 error poses; lengths: (S,) float32.

    Returns:
        (S,) float32 translation and rotation errors divided by the length.
    """
    t = E[:, :3, 3].astype(np.float32)
    t_err = np.sqrt(t[:, 0] * t[:, 0] + t[:, 1] * t[:, 1] + t[:, 2] * t[:, 2])
    diag = np.diagonal(E[:, :3, :3], axis1=1, axis2=2).astype(np.float32)  # (S, 3)
    trace = diag[:, 0] + diag[:, 1] + diag[:, 2]  # float32 sum, then "- 1.0" in double
    d = (0.5 * (trace.astype(np.float64) - 1.0)).astype(np.float32)
    r_err = np.arccos(np.clip(d, np.float32(-1.0), np.float32(1.0)))
    return t_err / lengths, r_err / lengths


def segment_errors(
    gt: np.ndarray, est: np.ndarray, valid: np.ndarray | None = None
) -> SegmentErrors:
    """KITTI devkit segment errors (``calcSequenceErrors``).

    For each segment, ``E = inv(inv(P_f) P_l) inv(G_f) G_l``; ``t_err = |trans(E)| / len``,
    ``r_err = arccos(clamp((tr(R_E) - 1) / 2)) / len``, ``speed = len / (0.1 (l - f + 1))``.
    Segments are found on the GT path; with a ``valid`` mask, a segment whose first or last
    frame the estimate lacks is skipped (kitti-odom-eval's rule).

    Args:
        gt, est: (N, 4, 4) camera-to-world poses; valid: (N,) bool or None.
    """
    valid = _check_pair(gt, est, valid)
    first, last, length = segment_bounds(trajectory_distances(gt))
    keep = valid[first] & valid[last]
    first, last, length = first[keep], last[keep], length[keep]
    delta_gt = np.linalg.inv(gt[first]) @ gt[last]  # (S, 4, 4)
    delta_est = np.linalg.inv(est[first]) @ est[last]
    E = np.linalg.inv(delta_est) @ delta_gt
    t_err, r_err = _devkit_errors(E, length)
    speed = (length / (FRAME_PERIOD_S * (last - first + 1))).astype(np.float32)
    return SegmentErrors(first, last, length, t_err, r_err, speed)


@dataclass(frozen=True, slots=True)
class Drift:
    """t_rel (%) and r_rel (deg/100 m) of a group of segments."""

    t_rel: float
    r_rel: float
    segments: int


def drift(t_err: np.ndarray, r_err: np.ndarray) -> Drift:
    """Mean of per-segment errors (pooled, as the devkit), in % and deg/100 m; NaN if empty."""
    if len(t_err) == 0:
        return Drift(float("nan"), float("nan"), 0)
    t_rel = PER_100_M * float(np.mean(t_err, dtype=np.float64))
    r_rel = PER_100_M * RAD_TO_DEG * float(np.mean(r_err, dtype=np.float64))
    return Drift(t_rel, r_rel, len(t_err))


def drift_per_length(segments: SegmentErrors) -> dict[int, Drift]:
    """Drift of the segments of each nominal length in ``SEGMENT_LENGTHS_M`` (the devkit's
    ``tl``/``rl`` plot data). Every length is returned with its segment count; the devkit's
    plot files leave out points with fewer than 3 segments, which a reader can do from it."""
    return {
        length: drift(segments.t_err[mask], segments.r_err[mask])
        for length in SEGMENT_LENGTHS_M
        for mask in [segments.length_m == length]
    }


def drift_per_speed(segments: SegmentErrors) -> dict[int, Drift]:
    """Drift per speed bin (devkit ``ts``/``rs`` plots): centres ``SPEED_CENTRES_MPS``, each
    with the segments within ``SPEED_HALF_WIDTH_MPS`` (the bins overlap, as in the devkit)."""
    return {
        centre: drift(segments.t_err[mask], segments.r_err[mask])
        for centre in SPEED_CENTRES_MPS
        for mask in [np.abs(segments.speed_mps - centre) < SPEED_HALF_WIDTH_MPS]
    }
