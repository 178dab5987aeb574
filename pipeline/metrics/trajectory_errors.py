"""Evaluation metrics: KITTI odometry drift, snippet ATE, ATE/RPE, Eigen depth (numpy only).

Conventions:

- Every trajectory argument is ``(N, 4, 4) float64`` camera-to-world poses ``T_world_cam``
  (``pipeline.trajectory``), ground truth (``gt``) and estimate (``est``) on the same N frames.
  ``valid`` is an optional ``(N,) bool`` mask of the frames the estimate has (13-column or
  TUM files may miss frames); a segment, snippet or pair is used only if all its frames are
  valid. Predicted relative transforms ``T_{i+1}_i`` are chained first
  (``pipeline.trajectory.chain_relative_transforms``).
- ``evaluate_odometry`` runs everything in the order of docs/method.md d.2: both trajectories are
  expressed in their first (common) frame, ``P <- P_0^-1 P``; the estimate is aligned by the
  chosen ``ALIGN_MODES`` mode; the devkit drift (t_rel, r_rel) and RPE use the aligned
  estimate. ATE is reported after the chosen alignment and, always, after SE(3) and Sim(3)
  Umeyama alignment (evo ``--align`` / ``--align --correct_scale``). Snippet ATE uses the
  unaligned estimate: its per-snippet scale and first-frame origin make it invariant to any
  global similarity, which is the point of the protocol.

Where each protocol comes from:

- KITTI devkit (``evaluate_odometry.cpp``): segments start every ``SEGMENT_STEP_FRAMES``
  frames, are ``SEGMENT_LENGTHS_M`` long along the GT path, end at the first frame whose GT
  distance exceeds start + length, and their errors are divided by the nominal length; t_rel
  and r_rel pool all (start, length) segments. The devkit computes path distances and the
  per-segment errors in single precision (``float``); we do the same (``_devkit_errors``),
  because the float32 arccos is visibly quantised for small rotations and the reference
  values (the devkit's own output) carry that quantisation. Only the final mean is taken in
  float64 (the devkit sums in float32); that reproduces the README's devkit values to all
  six printed decimals.
- Snippet ATE (SfMLearner ``compute_ate``, docs/method.md d.1): centred n-frame snippets, each
  expressed in its first frame, least-squares scale per snippet, error
  ``sqrt(sum ||s p - g||^2) / n``: the L2 norm divided by n, **not** by sqrt(n) (not an
  RMSE), kept for comparability with the published numbers. ``protocol="monodepth2"`` chains
  ``T_{i+1}_i`` from identity for every start 0..N-2 and so also scores the shorter trailing
  snippets, as monodepth2's ``evaluate_pose.py`` does.
- ATE/RPE as evo: ATE = RMSE of position differences after Umeyama alignment of the
  positions; RPE = per consecutive-frame pair, ``E = (Q_i^-1 Q_{i+1})^-1 (P_i^-1 P_{i+1})``,
  translation norm in metres and rotation angle in degrees, with evo's statistics.
- Eigen depth (docs/method.md d.3, monodepth2 ``evaluate_depth.py``): ``depth_errors``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from pipeline.trajectory import relative_transforms

SEGMENT_LENGTHS_M = (100, 200, 300, 400, 500, 600, 700, 800)
SEGMENT_STEP_FRAMES = 10  # the devkit's step_size: one start per second at 10 Hz
# The devkit turns a segment's frame count into a speed assuming 10 Hz.
FRAME_PERIOD_S = 0.1
# The devkit's per-speed curve: centres 2, 4, ..., 24 m/s, each taking segments within 2 m/s.
SPEED_CENTRES_MPS = tuple(range(2, 25, 2))
SPEED_HALF_WIDTH_MPS = 2.0
RAD_TO_DEG = 180.0 / np.pi
PER_100_M = 100.0

SNIPPET_LENGTHS = (5, 3)
# The constant straight-ahead baseline's step ``T_{t+1}_t``: one unit along the optical axis
# (points move towards -z). Snippet ATE fits a scale per snippet, so the unit does not matter,
# and this trivial motion prior is strong on driving paths: a model must beat it to count.
STRAIGHT_AHEAD_STEP = np.array(
    [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, -1.0], [0.0, 0.0, 0.0, 1.0]]
)
SnippetProtocol = Literal["sfmlearner", "monodepth2"]
SNIPPET_PROTOCOLS: tuple[SnippetProtocol, ...] = ("sfmlearner", "monodepth2")
# Zhan's iterative scaling (docs/method.md d.2) uses 5-frame snippets, as the SfMLearner ATE.
SCALING_SNIPPET_FRAMES = 5

AlignMode = Literal["none", "scale", "se3", "sim3", "snippet5"]
ALIGN_DESCRIPTIONS: dict[AlignMode, str] = {
    "none": "no alignment (as the KITTI devkit)",
    "scale": "global scale, least squares over all positions (s = sum g.p / sum p.p)",
    "se3": "SE(3) Umeyama on positions (rotation + translation)",
    "sim3": "Sim(3) Umeyama on positions (rotation + translation + scale; evo -as, 7dof)",
    "snippet5": "iterative 5-frame snippet scaling: GT scale for every step (Zhan, SfMLearner)",
}
ALIGN_MODES: tuple[AlignMode, ...] = tuple(ALIGN_DESCRIPTIONS)

MIN_DEPTH_M = 1e-3
MAX_DEPTH_M = 80.0
# Garg crop as fractions of the GT image size: rows [top, bottom), cols [left, right).
GARG_CROP_FRACTIONS = (0.40810811, 0.99189189, 0.03594771, 0.96405229)
DELTA_THRESHOLD = 1.25
DEPTH_METRIC_NAMES = ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3")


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


# Below this standard deviation (rad, or step-length units) a series counts as constant: a
# constant step chained into poses and differenced again varies by rounding (~1e-16) only.
CONSTANT_STD = 1e-9


def _correlation(a: np.ndarray, b: np.ndarray) -> float:
    """Pearson correlation of two (M,) series; 0 when either is constant (``CONSTANT_STD``)."""
    if a.std() <= CONSTANT_STD or b.std() <= CONSTANT_STD:
        return 0.0
    return float(np.corrcoef(a, b)[0, 1])


def _gain(a: np.ndarray, b: np.ndarray) -> float:
    """Least-squares slope of ``b`` on ``a`` (M,); 0 when either is constant."""
    if a.std() <= CONSTANT_STD or b.std() <= CONSTANT_STD:
        return 0.0
    return float(np.cov(a, b)[0, 1] / a.var(ddof=1))


def turn_agreement(gt_steps: np.ndarray, est_steps: np.ndarray) -> dict[str, float]:
    """``yaw_corr`` and ``yaw_gain`` of frame-to-frame motions (M, 4, 4) (or rotations
    (M, 3, 3)) against the true ones, as in ``motion_correlations``; M >= 2."""
    gt_yaw, est_yaw = yaw_angle(gt_steps[:, :3, :3]), yaw_angle(est_steps[:, :3, :3])
    return {"yaw_corr": _correlation(gt_yaw, est_yaw), "yaw_gain": _gain(gt_yaw, est_yaw)}


def static_pair_shares(static_steps: np.ndarray, moving_steps: np.ndarray) -> dict[str, float]:
    """How much of its motion a pose net predicts when there is no motion at all.

    ``static_steps`` are the net's answers for pairs of a frame with itself ``(I_t, I_t)``,
    ``moving_steps`` for the true pairs ``(I_t, I_t+1)`` of the same frames. A net that
    measures the motion between its two inputs answers a static pair with about the identity
    (shares near 0); one that reads the motion off the first image alone (where the road
    bends, how fast such a street is driven) answers both alike (shares near 1), and can still
    beat the straight-ahead baseline on snippet ATE, most of all on worlds it trained on.

    Args:
        static_steps, moving_steps: (M, 4, 4) predicted motions, M >= 1.

    Returns:
        ``static_t_share``: mean step length of the static pairs over that of the moving
        ones; ``static_yaw_share``: the same for the absolute per-frame turn. NaN where the
        moving pairs' mean is 0.
    """
    if static_steps.shape != moving_steps.shape or static_steps.ndim != 3 or not len(static_steps):
        raise ValueError(
            f"static and moving motions must be equal (M, 4, 4), M >= 1; got "
            f"{static_steps.shape} and {moving_steps.shape}"
        )

    return {
        "static_t_share": mean_ratio(
            np.linalg.norm(static_steps[:, :3, 3], axis=1),
            np.linalg.norm(moving_steps[:, :3, 3], axis=1),
        ),
        "static_yaw_share": mean_ratio(
            np.abs(yaw_angle(static_steps[:, :3, :3])), np.abs(yaw_angle(moving_steps[:, :3, :3]))
        ),
    }


def stride2_step_ratios(
    T_skip: np.ndarray, T_next_prev: np.ndarray, gt_world_cam: np.ndarray
) -> dict[str, float]:
    """The step a pose net predicts over two frames against its step over one, and the truth.

    A net that measures the motion between its inputs predicts about twice the step for
    ``(I_t, I_t+2)`` as for ``(I_t, I_t+1)`` (exactly the true ratio for a car at constant
    speed); one that reads the step off the first image predicts the same for both: 1.

    Args:
        T_skip: (M, 4, 4) predicted ``T_{t+2}_t`` for t = 0..M-1.
        T_next_prev: (M+1, 4, 4) or longer, predicted ``T_{t+1}_t`` from t = 0.
        gt_world_cam: (M+2, 4, 4) or longer, true ``T_world_cam`` of the frames.

    Returns:
        ``stride2_step_ratio`` (mean two-frame step over mean one-frame step of the same first
        frames) and ``stride2_step_ratio_true`` (the same of the true motion); NaN where the
        one-frame steps' mean is 0.
    """
    M = len(T_skip)
    if M < 1 or len(T_next_prev) < M or len(gt_world_cam) < M + 2:
        raise ValueError(
            f"{M} two-frame motions need at least {M} one-frame motions and {M + 2} poses; got "
            f"{len(T_next_prev)} and {len(gt_world_cam)}"
        )
    centres = gt_world_cam[: M + 2, :3, 3]
    return {
        "stride2_step_ratio": mean_ratio(
            np.linalg.norm(T_skip[:, :3, 3], axis=1),
            np.linalg.norm(T_next_prev[:M, :3, 3], axis=1),
        ),
        "stride2_step_ratio_true": mean_ratio(
            np.linalg.norm(centres[2:] - centres[:-2], axis=1),
            np.linalg.norm(centres[1:-1] - centres[:-2], axis=1),
        ),
    }


def mean_ratio(numerators: np.ndarray, denominators: np.ndarray) -> float:
    """mean(numerators) / mean(denominators), non-negative values (M,); NaN when the
    denominators' mean is 0."""
    denominator = float(np.mean(denominators))
    return float(np.mean(numerators)) / denominator if denominator > 0 else math.nan


def motion_correlations(gt: np.ndarray, est: np.ndarray) -> dict[str, float]:
    """Does the estimate follow the motion frame by frame, or predict one constant step?

    A constant step (a pose net whose output ignores its input, or the straight-ahead
    baseline) can score a good snippet ATE, because snippet ATE fits a scale per snippet. So
    beside the errors: the Pearson correlation, over all consecutive frame pairs, of ground
    truth and estimate for the per-frame turn (``yaw_angle`` of ``T_{i+1}_i``) and for the
    step length (``|t|``, scale-free). 1 follows the motion exactly; 0 for a constant.
    And the yaw gain, the least-squares slope of the estimated per-frame turn on the true one
    (1: full turns, 0: none): a net can follow every turn in time (correlation near 1) and
    still turn a tenth as much, which the drift metrics (r_rel) then show.

    Args:
        gt, est: (N, 4, 4) ``T_world_cam`` on the same frames, N >= 2.

    Returns:
        ``{"yaw_corr": ..., "yaw_gain": ..., "step_corr": ...}``.
    """
    _check_pair(gt, est, None)
    if len(gt) < 2:
        raise ValueError(f"need at least 2 frames for frame-to-frame motion, got {len(gt)}")
    gt_steps, est_steps = relative_transforms(gt), relative_transforms(est)  # (N-1, 4, 4)
    return {
        **turn_agreement(gt_steps, est_steps),
        "step_corr": _correlation(
            np.linalg.norm(gt_steps[:, :3, 3], axis=1), np.linalg.norm(est_steps[:, :3, 3], axis=1)
        ),
    }


# Alignment -------------------------------------------------------------------------------


def express_in_frame(poses: np.ndarray, index: int = 0) -> np.ndarray:
    """(N, 4, 4) poses relative to frame ``index``: ``T_index_i = inv(T_world_index) T_world_i``."""
    return np.linalg.inv(poses[index]) @ poses


# Squared size ratio below which an estimate counts as motionless (least_squares_scale).
MOTIONLESS_RATIO = 1e-20


def least_squares_scale(gt_xyz: np.ndarray, est_xyz: np.ndarray) -> np.ndarray:
    """Scale s minimising ``sum ||s p - g||^2``: ``s = sum g.p / sum p.p``.

    Args:
        gt_xyz, est_xyz: (..., n, 3) positions.

    Returns:
        (...) scales; 0 where the estimate does not move (any s is optimal there).

    "Does not move" is relative: an estimate whose positions are below ``1e-10`` of GT's
    (squared ratio ``MOTIONLESS_RATIO``) is rounding residue (``inv(T) @ T`` leaves ~1e-16),
    and dividing by it would blow that residue up into a fitted estimate: a zero-motion
    baseline would get a free constant offset.
    """
    num = np.sum(gt_xyz * est_xyz, axis=(-1, -2))
    den = np.sum(est_xyz * est_xyz, axis=(-1, -2))
    floor = MOTIONLESS_RATIO * np.sum(gt_xyz * gt_xyz, axis=(-1, -2))
    return np.divide(num, den, out=np.zeros_like(num), where=(den > floor) & (den > 0))


@dataclass(frozen=True, slots=True)
class Similarity:
    """``x -> scale * R @ x + t``: R (3, 3), t (3,), scale float."""

    R: np.ndarray
    t: np.ndarray
    scale: float


def umeyama_alignment(src_xyz: np.ndarray, dst_xyz: np.ndarray, with_scale: bool) -> Similarity:
    """Least-squares similarity (or rigid transform) taking src points onto dst points.

    Umeyama (PAMI 1991), as evo's ``umeyama_alignment``: the reflection is excluded, and the
    scale is ``trace(D S) / sigma_src^2``.

    Args:
        src_xyz: (M, 3) estimated positions; dst_xyz: (M, 3) reference positions.
        with_scale: Sim(3) if True, SE(3) otherwise.
    """
    mean_src, mean_dst = src_xyz.mean(axis=0), dst_xyz.mean(axis=0)
    src, dst = src_xyz - mean_src, dst_xyz - mean_dst
    covariance = dst.T @ src / len(src)  # (3, 3)
    U, D, Vt = np.linalg.svd(covariance)
    S = np.ones(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[2] = -1.0
    R = (U * S) @ Vt
    variance_src = np.mean(np.sum(src * src, axis=1))
    scale = 1.0
    if with_scale:
        # An estimate that never moves (a zero-motion baseline) has no scale to fit.
        scale = float(np.sum(D * S) / variance_src) if variance_src > 0 else math.nan
    return Similarity(R, mean_dst - scale * R @ mean_src, scale)


def apply_similarity(poses: np.ndarray, sim: Similarity) -> np.ndarray:
    """Map (N, 4, 4) camera-to-world poses by a similarity of the world frame.

    Positions become ``s R c + t`` and orientations ``R R_i`` (the camera frames stay rigid),
    as evo's ``align`` and kitti-odom-eval's ``7dof`` mode do.
    """
    out = poses.copy()
    out[:, :3, :3] = sim.R @ poses[:, :3, :3]
    out[:, :3, 3] = sim.scale * _positions(poses) @ sim.R.T + sim.t
    return out


def scale_translations(poses: np.ndarray, scale: float | np.ndarray) -> np.ndarray:
    """(N, 4, 4) poses with every position multiplied by ``scale``."""
    out = poses.copy()
    out[:, :3, 3] *= scale
    return out


def snippet_positions(poses: np.ndarray, num_frames: int) -> np.ndarray:
    """Positions of every n-frame window expressed in its first frame.

    Args:
        poses: (N, 4, 4) camera-to-world poses.
        num_frames: n, the snippet length.

    Returns:
        (N-n+1, n, 3): entry [s, k] is the translation of ``inv(T_world_s) T_world_{s+k}``
        (GeoNet's snippet files; window s is centred on frame s + n // 2).
    """
    num_snippets = len(poses) - num_frames + 1
    inverse = np.linalg.inv(poses[:num_snippets])  # (S, 4, 4) T_s_world
    windows = np.lib.stride_tricks.sliding_window_view(_positions(poses), (num_frames, 3))
    windows = windows[:, 0]  # (S, n, 3) world positions of frames s..s+n-1
    # (S, n, 3) @ (S, 3, 3)^T: rotate into frame s, then add the translation of T_s_world.
    return windows @ np.swapaxes(inverse[:, :3, :3], 1, 2) + inverse[:, None, :3, 3]


def snippet_scaled_trajectory(gt: np.ndarray, est: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Iterative 5-frame snippet scaling (Zhan's ``get_sfmlearner_result.py``, docs/method.md d.2).

    For every start k the 5-frame snippets of both trajectories, each in frame k, give a
    least-squares scale s_k; step k -> k+1 of the estimate is multiplied by s_k and chained;
    the last snippet contributes all its remaining steps at its own scale. Chaining
    ``P'_{k+1} = P'_k [R_k^T R_{k+1} | s_k R_k^T (c_{k+1} - c_k)]`` from ``P'_0 = P_0``
    telescopes: orientations stay those of the estimate and positions become
    ``c'_{k+1} = c'_k + s_k (c_{k+1} - c_k)``, a cumulative sum (no sequential matrix loop).

    Zhan's script composes the last snippet's poses, which are relative to the snippet's first
    frame, as if they were single steps; that misplaces the last 3 frames, so we place them
    where the snippet puts them (both readings agree on every other frame).

    Args:
        gt, est: (N, 4, 4) camera-to-world poses, every frame present, N >= 5.

    Returns:
        (N, 4, 4) scaled estimate and (N-4,) per-snippet scales.
    """
    n = SCALING_SNIPPET_FRAMES
    if len(gt) < n:
        raise ValueError(f"snippet scaling needs at least {n} frames, got {len(gt)}")
    scales = least_squares_scale(snippet_positions(gt, n), snippet_positions(est, n))  # (N-4,)
    # Step k uses s_k; the last snippet (start N-5) also scales the steps after its first.
    step_scales = np.concatenate([scales, np.full(n - 2, scales[-1])])  # (N-1,)
    positions = _positions(est)
    steps = np.diff(positions, axis=0) * step_scales[:, None]  # (N-1, 3)
    out = est.copy()
    out[1:, :3, 3] = positions[0] + np.cumsum(steps, axis=0)
    return out, scales


@dataclass(frozen=True, slots=True)
class Alignment:
    """How the estimate was aligned: mode, readable description, global scale (or None)."""

    mode: AlignMode
    description: str
    scale: float | None


def align_trajectory(
    gt: np.ndarray, est: np.ndarray, mode: AlignMode, valid: np.ndarray | None = None
) -> tuple[np.ndarray, Alignment]:
    """Align an estimate to GT for the drift metrics (docs/method.md d.2 step 3).

    Both are expected in their first common frame already (``evaluate_odometry`` does that).
    t_rel / r_rel are unchanged by a rigid map of the world frame, so ``se3`` matters only for
    ATE and the plot; ``sim3`` changes them through its scale alone.

    Args:
        gt, est: (N, 4, 4) camera-to-world poses; valid: (N,) frames the estimate has.
        mode: one of ``ALIGN_MODES``.

    Returns:
        (N, 4, 4) aligned estimate and the ``Alignment`` record.
    """
    valid = _check_pair(gt, est, valid)
    if mode not in ALIGN_DESCRIPTIONS:
        raise ValueError(f"unknown alignment {mode!r}; choose one of {ALIGN_MODES}")
    description = ALIGN_DESCRIPTIONS[mode]
    if mode == "none":
        return est.copy(), Alignment(mode, description, None)
    if mode == "scale":
        scale = float(least_squares_scale(_positions(gt[valid]), _positions(est[valid])))
        return scale_translations(est, scale), Alignment(mode, description, scale)
    if mode in ("se3", "sim3"):
        sim = umeyama_alignment(
            _positions(est[valid]), _positions(gt[valid]), with_scale=mode == "sim3"
        )
        scale = sim.scale if mode == "sim3" else None
        return apply_similarity(est, sim), Alignment(mode, description, scale)
    if mode == "snippet5":
        if not valid.all():
            raise ValueError("snippet5 scaling needs every frame of the estimate")
        scaled, scales = snippet_scaled_trajectory(gt, est)
        description = f"{description}; median snippet scale {np.median(scales):.4g}"
        return scaled, Alignment(mode, description, None)
    raise AssertionError(f"alignment {mode!r} has a description but no implementation")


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


def format_metric(value: float | None, digits: int = 4) -> str:
    """A metric for a table: ``digits`` decimals, ``-`` where it is undefined (None or NaN)."""
    return "-" if value is None or math.isnan(value) else f"{value:.{digits}f}"


# Snippet ATE -----------------------------------------------------------------------------


def snippet_ate_from_positions(
    gt_xyz: np.ndarray, est_xyz: np.ndarray, mask: np.ndarray | None = None
) -> np.ndarray:
    """SfMLearner's ``compute_ate`` for a batch of snippets.

    The estimate is translated onto GT's first position, scaled by the least-squares
    ``s = sum g.p / sum p.p``, and the error is ``sqrt(sum_k ||s p_k - g_k||^2) / n``: divided
    by the number of frames n, not by sqrt(n) (docs/method.md d.1 step 4).

    Args:
        gt_xyz, est_xyz: (S, n, 3) positions of each snippet (usually in its first frame).
        mask: (S, n) bool frames that exist (shorter monodepth2 snippets), or None for all.

    Returns:
        (S,) per-snippet errors, metres.
    """
    weight = np.ones(gt_xyz.shape[:2]) if mask is None else mask.astype(np.float64)
    est_xyz = est_xyz + (gt_xyz[:, :1] - est_xyz[:, :1])
    w = weight[..., None]  # (S, n, 1)
    scale = least_squares_scale(gt_xyz * w, est_xyz * w)  # (S,)
    residual = (scale[:, None, None] * est_xyz - gt_xyz) * w
    return np.sqrt(np.sum(residual**2, axis=(1, 2))) / weight.sum(axis=1)


def _chained_snippet_positions(poses: np.ndarray, num_frames: int) -> tuple[np.ndarray, ...]:
    """monodepth2's ``dump_xyz``: for every start i in 0..N-2, chain ``T_{i+1}_i``,
    ``T_{i+2}_{i+1}``, ... (up to n-1 of them) from identity with ``A <- A T`` and record A's
    translation. Returns (N-1, n, 3) positions and the (N-1, n) mask of existing ones."""
    rel = relative_transforms(poses)  # (N-1, 4, 4) T_{i+1}_i
    num_starts = len(rel)
    padded = np.concatenate([rel, np.tile(np.eye(4), (num_frames - 2, 1, 1))])
    acc = np.tile(np.eye(4), (num_starts, 1, 1))
    positions = [np.zeros((num_starts, 3))]
    for k in range(num_frames - 1):  # n-1 batched products, not a loop over snippets
        acc = acc @ padded[k : k + num_starts]
        positions.append(_positions(acc))
    remaining = num_starts - np.arange(num_starts)  # transforms left after each start
    mask = np.arange(num_frames)[None, :] <= remaining[:, None]
    return np.stack(positions, axis=1), mask


@dataclass(frozen=True, slots=True)
class SnippetATE:
    """Snippet ATE over a sequence: mean and std (np.std, ddof 0, as SfMLearner) in metres,
    per-snippet errors (S,) and the protocol used."""

    mean: float
    std: float
    errors: np.ndarray
    num_frames: int
    protocol: SnippetProtocol

    @property
    def snippets(self) -> int:
        return len(self.errors)


def snippet_ate(
    gt: np.ndarray,
    est: np.ndarray,
    num_frames: int = 5,
    *,
    protocol: SnippetProtocol = "sfmlearner",
    valid: np.ndarray | None = None,
) -> SnippetATE:
    """Snippet ATE of a full trajectory (docs/method.md d.1).

    ``sfmlearner`` (default, parity with the published numbers): the N-n+1 full centred
    snippets, each expressed in its first frame. ``monodepth2``: N-1 chained snippets,
    including the shorter trailing ones.

    Args:
        gt, est: (N, 4, 4) camera-to-world poses; valid: (N,) bool or None.
        num_frames: snippet length n (5 or 3 in the literature).
    """
    valid = _check_pair(gt, est, valid)
    if len(gt) < num_frames:
        raise ValueError(f"{num_frames}-frame snippets need at least {num_frames} frames")
    if protocol == "sfmlearner":
        gt_xyz, est_xyz = snippet_positions(gt, num_frames), snippet_positions(est, num_frames)
        mask = None
        frames = np.arange(len(gt_xyz))[:, None] + np.arange(num_frames)  # (S, n)
        complete = valid[frames].all(axis=1)
    elif protocol == "monodepth2":
        gt_xyz, mask = _chained_snippet_positions(gt, num_frames)
        est_xyz, _ = _chained_snippet_positions(est, num_frames)
        frames = np.minimum(np.arange(len(gt_xyz))[:, None] + np.arange(num_frames), len(gt) - 1)
        complete = (valid[frames] | ~mask).all(axis=1)
    else:
        raise ValueError(
            f"unknown snippet protocol {protocol!r}; choose one of {SNIPPET_PROTOCOLS}"
        )
    errors = snippet_ate_from_positions(
        gt_xyz[complete], est_xyz[complete], None if mask is None else mask[complete]
    )
    return SnippetATE(float(np.mean(errors)), float(np.std(errors)), errors, num_frames, protocol)


# ATE and RPE as evo ----------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class ErrorStats:
    """evo's statistics of a set of errors."""

    rmse: float
    mean: float
    median: float
    std: float
    min: float
    max: float
    sse: float

    @classmethod
    def of(cls, errors: np.ndarray) -> ErrorStats:
        """Statistics of (M,) errors (M >= 1)."""
        return cls(
            rmse=float(np.sqrt(np.mean(errors**2))),
            mean=float(np.mean(errors)),
            median=float(np.median(errors)),
            std=float(np.std(errors)),
            min=float(np.min(errors)),
            max=float(np.max(errors)),
            sse=float(np.sum(errors**2)),
        )


def absolute_trajectory_error(
    gt: np.ndarray, est: np.ndarray, valid: np.ndarray | None = None
) -> ErrorStats:
    """Position errors ``|c_est - c_gt|`` (m) of already aligned trajectories (evo APE,
    translation part) over the valid frames."""
    valid = _check_pair(gt, est, valid)
    return ErrorStats.of(np.linalg.norm(_positions(est[valid]) - _positions(gt[valid]), axis=1))


def ate_umeyama(
    gt: np.ndarray, est: np.ndarray, *, with_scale: bool, valid: np.ndarray | None = None
) -> tuple[ErrorStats, Similarity]:
    """ATE after Umeyama alignment of the positions: evo ``--align`` (SE(3)) or
    ``--align --correct_scale`` (Sim(3)). Returns the error statistics and the alignment."""
    valid = _check_pair(gt, est, valid)
    sim = umeyama_alignment(_positions(est[valid]), _positions(gt[valid]), with_scale)
    return absolute_trajectory_error(gt, apply_similarity(est, sim), valid), sim


def relative_pose_error(
    gt: np.ndarray, est: np.ndarray, valid: np.ndarray | None = None, delta: int = 1
) -> tuple[ErrorStats, ErrorStats]:
    """evo RPE for frame pairs (i, i + delta) both present.

    ``E_i = inv(inv(Q_i) Q_{i+delta}) inv(P_i) P_{i+delta}`` with Q = GT, P = estimate.

    Returns:
        Statistics of the translation norm of E (m) and of its rotation angle (deg).
    """
    valid = _check_pair(gt, est, valid)
    i = np.flatnonzero(valid[:-delta] & valid[delta:])
    if len(i) == 0:
        raise ValueError(f"no frame pair {delta} apart is present in both trajectories")
    rel_gt = np.linalg.inv(gt[i]) @ gt[i + delta]  # (M, 4, 4)
    rel_est = np.linalg.inv(est[i]) @ est[i + delta]
    E = np.linalg.inv(rel_gt) @ rel_est
    translation = np.linalg.norm(_positions(E), axis=1)
    rotation = rotation_angle(E[:, :3, :3]) * RAD_TO_DEG
    return ErrorStats.of(translation), ErrorStats.of(rotation)


# Everything for one sequence -------------------------------------------------------------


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


# Eigen depth -----------------------------------------------------------------------------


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
