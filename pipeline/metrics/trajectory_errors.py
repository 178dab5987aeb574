"""Trajectory errors: snippet ATE (SfMLearner, monodepth2), Umeyama and snippet alignment,
ATE and RPE as evo (numpy only; conventions in ``pipeline.metrics``)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from pipeline.metrics.common import RAD_TO_DEG, _check_pair, _positions, rotation_angle
from pipeline.trajectory import relative_transforms

SNIPPET_LENGTHS = (5, 3)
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
