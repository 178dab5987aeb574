"""Pose-net diagnostics: does the net measure the motion between its two frames?

The share of its step it predicts for a frame paired with itself (``static_pair_shares``), its
step over two frames against one (``stride2_step_ratios``), the correlation and gain of its
turns and steps against the true ones (``motion_correlations``, ``turn_agreement``) and the
constant straight-ahead step it must beat (``STRAIGHT_AHEAD_STEP``)."""

from __future__ import annotations

import math

import numpy as np

from pipeline.metrics.common import _check_pair, yaw_angle
from pipeline.trajectory import relative_transforms

# The constant straight-ahead baseline's step ``T_{t+1}_t``: one unit along the optical axis
# (points move towards -z). Snippet ATE fits a scale per snippet, so the unit does not matter,
# and this trivial motion prior is strong on driving paths: a model must beat it to count.
STRAIGHT_AHEAD_STEP = np.array(
    [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, -1.0], [0.0, 0.0, 0.0, 1.0]]
)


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
