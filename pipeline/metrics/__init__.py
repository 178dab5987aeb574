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

from pipeline.metrics.common import (
    RAD_TO_DEG,
    format_metric,
    rotation_angle,
    yaw_angle,
)
from pipeline.metrics.depth import (
    DELTA_THRESHOLD,
    DEPTH_METRIC_NAMES,
    GARG_CROP_FRACTIONS,
    MAX_DEPTH_M,
    MIN_DEPTH_M,
    DepthReport,
    depth_errors,
    eigen_depth_metrics,
    garg_crop_mask,
)
from pipeline.metrics.diagnostics import (
    CONSTANT_STD,
    STRAIGHT_AHEAD_STEP,
    mean_ratio,
    motion_correlations,
    static_pair_shares,
    stride2_step_ratios,
    turn_agreement,
)
from pipeline.metrics.drift import (
    FRAME_PERIOD_S,
    PER_100_M,
    SEGMENT_LENGTHS_M,
    SEGMENT_STEP_FRAMES,
    SPEED_CENTRES_MPS,
    SPEED_HALF_WIDTH_MPS,
    Drift,
    SegmentErrors,
    drift,
    drift_per_length,
    drift_per_speed,
    segment_bounds,
    segment_errors,
    trajectory_distances,
)
from pipeline.metrics.odometry import (
    OdometryReport,
    evaluate_odometry,
)
from pipeline.metrics.trajectory_errors import (
    ALIGN_DESCRIPTIONS,
    ALIGN_MODES,
    MOTIONLESS_RATIO,
    SCALING_SNIPPET_FRAMES,
    SNIPPET_LENGTHS,
    SNIPPET_PROTOCOLS,
    Alignment,
    AlignMode,
    ErrorStats,
    Similarity,
    SnippetATE,
    SnippetProtocol,
    absolute_trajectory_error,
    align_trajectory,
    apply_similarity,
    ate_umeyama,
    express_in_frame,
    least_squares_scale,
    relative_pose_error,
    scale_translations,
    snippet_ate,
    snippet_ate_from_positions,
    snippet_positions,
    snippet_scaled_trajectory,
    umeyama_alignment,
)

__all__ = [
    "ALIGN_DESCRIPTIONS",
    "ALIGN_MODES",
    "CONSTANT_STD",
    "DELTA_THRESHOLD",
    "DEPTH_METRIC_NAMES",
    "FRAME_PERIOD_S",
    "GARG_CROP_FRACTIONS",
    "MAX_DEPTH_M",
    "MIN_DEPTH_M",
    "MOTIONLESS_RATIO",
    "PER_100_M",
    "RAD_TO_DEG",
    "SCALING_SNIPPET_FRAMES",
    "SEGMENT_LENGTHS_M",
    "SEGMENT_STEP_FRAMES",
    "SNIPPET_LENGTHS",
    "SNIPPET_PROTOCOLS",
    "SPEED_CENTRES_MPS",
    "SPEED_HALF_WIDTH_MPS",
    "STRAIGHT_AHEAD_STEP",
    "AlignMode",
    "Alignment",
    "DepthReport",
    "Drift",
    "ErrorStats",
    "OdometryReport",
    "SegmentErrors",
    "Similarity",
    "SnippetATE",
    "SnippetProtocol",
    "absolute_trajectory_error",
    "align_trajectory",
    "apply_similarity",
    "ate_umeyama",
    "depth_errors",
    "drift",
    "drift_per_length",
    "drift_per_speed",
    "eigen_depth_metrics",
    "evaluate_odometry",
    "express_in_frame",
    "format_metric",
    "garg_crop_mask",
    "least_squares_scale",
    "mean_ratio",
    "motion_correlations",
    "relative_pose_error",
    "rotation_angle",
    "scale_translations",
    "segment_bounds",
    "segment_errors",
    "snippet_ate",
    "snippet_ate_from_positions",
    "snippet_positions",
    "snippet_scaled_trajectory",
    "static_pair_shares",
    "stride2_step_ratios",
    "trajectory_distances",
    "turn_agreement",
    "umeyama_alignment",
    "yaw_angle",
]
