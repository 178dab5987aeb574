"""Odometry and depth metrics against hand arithmetic and the official devkit's numbers.

Golden values come only from hand arithmetic (derived in the comments) or from
``ingest/kitti_gt/README.md``, which lists the official KITTI devkit's output
(``evaluate_odometry.cpp``, unmodified) and the published snippet / Sim(3) ATE of the
``example_metric`` trajectories.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from ingest import kitti_gt
from pipeline.metrics import (
    SEGMENT_LENGTHS_M,
    absolute_trajectory_error,
    align_trajectory,
    ate_umeyama,
    depth_errors,
    eigen_depth_metrics,
    evaluate_odometry,
    garg_crop_mask,
    motion_correlations,
    relative_pose_error,
    segment_bounds,
    segment_errors,
    snippet_ate,
    snippet_ate_from_positions,
    snippet_positions,
    static_pair_shares,
    stride2_step_ratios,
    trajectory_distances,
    umeyama_alignment,
    yaw_angle,
)
from pipeline.trajectory import chain_relative_transforms, read_trajectory, relative_transforms

RAD_TO_DEG = 180 / math.pi


def straight_line(num_frames: int, step_m: float) -> np.ndarray:
    """(N, 4, 4) camera driving straight along z, ``step_m`` per frame, no rotation."""
    poses = np.tile(np.eye(4), (num_frames, 1, 1))
    poses[:, 2, 3] = step_m * np.arange(num_frames)
    return poses


def yaw(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def with_similarity(poses: np.ndarray, R: np.ndarray, t: np.ndarray, scale: float) -> np.ndarray:
    """Hand-built similarity of the world frame: positions s R c + t, orientations R R_i."""
    out = poses.copy()
    out[:, :3, :3] = R @ poses[:, :3, :3]
    out[:, :3, 3] = scale * poses[:, :3, 3] @ R.T + t
    return out


def load(sequence: str) -> tuple[np.ndarray, np.ndarray]:
    gt = read_trajectory(kitti_gt.pose_file(sequence)).poses
    est = read_trajectory(kitti_gt.example_estimate_file(sequence)).poses
    return gt, est


# KITTI devkit drift -----------------------------------------------------------------------


def test_last_frame_is_the_first_beyond_the_length() -> None:
    # 1 m steps: dist[i] = i exactly. A 100 m segment from f ends at the first i with
    # i > f + 100, i.e. f + 101; it exists while f + 101 <= 149, so f = 0, 10, 20, 30, 40.
    # No 200 m segment fits in 149 m.
    first, last, length = segment_bounds(trajectory_distances(straight_line(150, 1.0)))
    np.testing.assert_array_equal(first, [0, 10, 20, 30, 40])
    np.testing.assert_array_equal(last, [101, 111, 121, 131, 141])
    np.testing.assert_array_equal(length, 100)


def test_devkit_speed_counts_both_end_frames() -> None:
    # speed = len / (0.1 * (last - first + 1)) = 100 / (0.1 * 102).
    gt = straight_line(150, 1.0)
    segments = segment_errors(gt, gt)
    np.testing.assert_allclose(segments.speed_mps, 100 / 10.2, rtol=1e-6)


@pytest.mark.parametrize("k_percent", [1.0, 5.0])
def test_k_percent_scale_error_gives_k_percent_t_rel(k_percent: float) -> None:
    # Straight line, 0.125 m steps (exact in float32, so the devkit's distances are exact):
    # every segment of nominal length L ends L + 0.125 m after its start. The estimate's
    # translations are (1 + k) times GT's, so E = [I | -k (chord)] and
    # t_err = k (L + 0.125) / L; rotations agree exactly, so r_err = 0.
    step = 0.125
    gt = straight_line(7000, step)  # 874.875 m: every length up to 800 m fits
    est = gt.copy()
    est[:, :3, 3] *= 1 + k_percent / 100
    report = evaluate_odometry(gt, est)
    for length in SEGMENT_LENGTHS_M:
        np.testing.assert_allclose(
            report.per_length[length].t_rel, k_percent * (length + step) / length, rtol=1e-6
        )
        assert report.per_length[length].r_rel == 0.0
    assert k_percent < report.drift.t_rel <= k_percent * (1 + step / 100) * (1 + 1e-6)
    assert report.drift.r_rel == 0.0


def test_rotation_drift_gives_its_r_rel() -> None:
    # The estimate yaws by w per frame on a straight line. A segment of nominal length L spans
    # L / 0.125 + 1 frames, so its rotation error is w (8 L + 1) rad: r_err = w (8 L + 1) / L.
    # w = 1e-4 keeps the angles >= 0.08 rad, where the devkit's float32 arccos is good to 1e-5.
    w = 1e-4
    gt = straight_line(7000, 0.125)
    est = gt.copy()
    est[:, :3, :3] = np.stack([yaw(w * i) for i in range(len(gt))])
    report = evaluate_odometry(gt, est)
    for length in SEGMENT_LENGTHS_M:
        expected = 100 * RAD_TO_DEG * w * (8 * length + 1) / length
        np.testing.assert_allclose(report.per_length[length].r_rel, expected, rtol=1e-4)


@pytest.mark.parametrize(("sequence", "segments"), [("00", 3283), ("09", 958), ("10", 464)])
def test_ground_truth_against_itself(sequence: str, segments: int) -> None:
    # Segment counts from the data README (devkit output).
    gt = read_trajectory(kitti_gt.pose_file(sequence)).poses
    report = evaluate_odometry(gt, gt)
    assert report.drift.segments == segments
    assert sum(d.segments for d in report.per_length.values()) == segments
    assert report.drift.t_rel < 1e-9 and report.drift.r_rel == 0.0
    assert report.ate5.mean < 1e-9 and report.ate3.mean < 1e-9
    assert report.ate_sim3.rmse < 1e-9 and report.rpe_trans.max < 1e-9


# README: official devkit t_rel (%) / r_rel (deg/100 m) / segments; published snippet ATE
# mean / std (5 and 3 frames, 5-frame snippet count); evo Sim(3) ATE RMSE (m).
EXAMPLE_METRIC = {
    "09": (2.606843, 0.287709, 958, 0.014165, 0.007670, 0.009925, 0.006032, 1587, 10.729500),
    "10": (2.293174, 0.369345, 464, 0.011965, 0.008603, 0.008267, 0.006754, 1197, 3.356235),
}


@pytest.mark.parametrize("sequence", sorted(EXAMPLE_METRIC))
def test_example_metric_reproduces_the_devkit(sequence: str) -> None:
    t_rel, r_rel, segments, m5, s5, m3, s3, snippets5, sim3 = EXAMPLE_METRIC[sequence]
    report = evaluate_odometry(*load(sequence))
    # 1e-4 relative: the README prints 6 decimals; the devkit sums in float32.
    assert report.drift.t_rel == pytest.approx(t_rel, rel=1e-4)
    assert report.drift.r_rel == pytest.approx(r_rel, rel=1e-4)
    assert report.drift.segments == segments
    assert report.ate5.snippets == snippets5 and report.ate3.snippets == snippets5 + 2
    for value, expected in ((report.ate5.mean, m5), (report.ate5.std, s5)):
        assert value == pytest.approx(expected, abs=1e-5)
    for value, expected in ((report.ate3.mean, m3), (report.ate3.std, s3)):
        assert value == pytest.approx(expected, abs=1e-5)
    assert report.ate_sim3.rmse == pytest.approx(sim3, rel=1e-5)


def test_missing_frames_skip_their_segments() -> None:
    # 1 m steps, 150 frames: segments (0, 101), (10, 111), ... (40, 141). Without frame 111
    # and frame 30 the segments starting at 10 and 30 go.
    gt = straight_line(150, 1.0)
    valid = np.ones(150, bool)
    valid[[111, 30]] = False
    np.testing.assert_array_equal(segment_errors(gt, gt, valid).first, [0, 20, 40])


# Alignment ---------------------------------------------------------------------------------


def test_global_scale_alignment_recovers_the_scale() -> None:
    gt = read_trajectory(kitti_gt.pose_file("10")).poses
    est = gt.copy()
    est[:, :3, 3] *= 0.37
    report = evaluate_odometry(gt, est, align="scale")
    assert report.alignment.mode == "scale"
    assert report.alignment.scale == pytest.approx(1 / 0.37, rel=1e-12)
    assert report.drift.t_rel < 1e-9 and report.ate.rmse < 1e-9


@pytest.mark.parametrize("mode", ["sim3", "se3"])
def test_umeyama_alignment_undoes_a_similarity(mode: str) -> None:
    gt = read_trajectory(kitti_gt.pose_file("10")).poses
    scale = 2.5 if mode == "sim3" else 1.0
    est = with_similarity(gt, yaw(0.7), np.array([3.0, -1.0, 8.0]), scale)
    report = evaluate_odometry(gt, est, align=mode)
    assert report.drift.t_rel < 1e-9 and report.ate.rmse < 1e-9
    assert report.sim3_scale == pytest.approx(1 / scale, rel=1e-12)
    if mode == "se3":
        assert report.ate_se3.rmse < 1e-9


def test_umeyama_returns_the_hand_built_similarity() -> None:
    rng = np.random.default_rng(0)
    src = rng.normal(size=(20, 3))
    Rz90 = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])  # 90 degrees about z
    dst = 2.5 * src @ Rz90.T + np.array([1.0, 2.0, 3.0])
    sim = umeyama_alignment(src, dst, with_scale=True)
    np.testing.assert_allclose(sim.R, Rz90, atol=1e-12)
    np.testing.assert_allclose(sim.t, [1, 2, 3], atol=1e-12)
    assert sim.scale == pytest.approx(2.5, rel=1e-12)
    assert umeyama_alignment(src, src @ Rz90.T, with_scale=False).scale == 1.0


def test_snippet_scaling_by_hand() -> None:
    # GT z = 0..5 (1 m steps); estimate z = 0, 2, 4, 6, 8, 9. Snippet 0 (frames 0-4):
    # s0 = (2 + 8 + 18 + 32) / (4 + 16 + 36 + 64) = 1/2. Snippet 1 (frames 1-5, from frame 1:
    # GT 0..4, est 0, 2, 4, 6, 7): s1 = (2 + 8 + 18 + 28) / (4 + 16 + 36 + 49) = 8/15.
    # Step 0 -> 1 takes s0 (2 * 1/2 = 1); snippet 1 is the last, so steps 1 -> 5 take s1:
    # 16/15, 16/15, 16/15, then 8/15.
    gt = straight_line(6, 1.0)
    est = gt.copy()
    est[:, 2, 3] = [0, 2, 4, 6, 8, 9]
    scaled, alignment = align_trajectory(gt, est, "snippet5")
    expected = [0, 1, 1 + 16 / 15, 1 + 32 / 15, 1 + 48 / 15, 1 + 56 / 15]
    np.testing.assert_allclose(scaled[:, 2, 3], expected, rtol=1e-12)
    np.testing.assert_array_equal(scaled[:, :3, :3], est[:, :3, :3])
    assert alignment.mode == "snippet5" and "snippet" in alignment.description


def test_snippet_scaling_undoes_a_constant_step_scale() -> None:
    # Every step scaled by c: every snippet's least-squares scale is exactly 1/c.
    gt = read_trajectory(kitti_gt.pose_file("10")).poses
    est = gt.copy()
    est[:, :3, 3] *= 0.2
    report = evaluate_odometry(gt, est, align="snippet5")
    assert report.drift.t_rel < 1e-9 and report.ate.rmse < 1e-9


# Snippet ATE -------------------------------------------------------------------------------


def test_snippet_ate_divides_the_norm_by_n_not_sqrt_n() -> None:
    # GT (0,0,0), (1,0,0), (2,0,0); estimate (0,0,0), (1,0,0), (1,1,0), moved by (5,5,5)
    # (undone by the first-frame offset). s = (1 + 2) / (1 + 2) = 1; the residual is
    # (0, 0, (-1, 1)), so the error is sqrt(2) / 3 (an RMSE would be sqrt(2) / sqrt(3)).
    gt = np.array([[[0.0, 0, 0], [1, 0, 0], [2, 0, 0]]])
    est = np.array([[[0.0, 0, 0], [1, 0, 0], [1, 1, 0]]]) + 5.0
    np.testing.assert_allclose(snippet_ate_from_positions(gt, est), [math.sqrt(2) / 3])


def test_short_snippets_divide_by_their_own_length() -> None:
    # Two frames exist: GT (1,0,0) and estimate (0,1,0) are orthogonal, so s = 0 and the
    # error is |g| / 2 = 0.5. The third (masked) frame must not count.
    gt = np.array([[[0.0, 0, 0], [1, 0, 0], [9, 9, 9]]])
    est = np.array([[[0.0, 0, 0], [0, 1, 0], [7, 7, 7]]])
    mask = np.array([[True, True, False]])
    np.testing.assert_allclose(snippet_ate_from_positions(gt, est, mask), [0.5])


def test_snippet_counts_per_protocol() -> None:
    # 09 has 1591 frames: N - 4 = 1587 five-frame and N - 2 = 1589 three-frame centred
    # snippets (docs/method.md d.1); monodepth2 starts one at every frame 0..N-2: 1590.
    gt = read_trajectory(kitti_gt.pose_file("09")).poses
    assert snippet_ate(gt, gt, 5).snippets == 1587
    assert snippet_ate(gt, gt, 3).snippets == 1589
    assert snippet_ate(gt, gt, 5, protocol="monodepth2").snippets == 1590
    assert snippet_ate(gt, gt, 5, protocol="monodepth2").mean < 1e-12


def test_snippet_ate_ignores_global_similarity() -> None:
    gt, est = load("10")
    moved = with_similarity(est, yaw(-1.2), np.array([10.0, 0.0, -4.0]), 3.0)
    for protocol in ("sfmlearner", "monodepth2"):
        a = snippet_ate(gt, est, 5, protocol=protocol)
        b = snippet_ate(gt, moved, 5, protocol=protocol)
        np.testing.assert_allclose(b.errors, a.errors, rtol=1e-6, atol=1e-12)


def test_protocols_agree_on_full_snippets_without_rotation() -> None:
    # Without rotation monodepth2's chained positions are the sfmlearner ones negated
    # (sum of c_j - c_{j+1}); negating GT and estimate leaves s and the error norm unchanged.
    rng = np.random.default_rng(0)
    gt = straight_line(30, 1.0)
    est = gt.copy()
    est[:, :3, 3] += rng.normal(0, 0.1, (30, 3))
    sfm = snippet_ate(gt, est, 5).errors
    md2 = snippet_ate(gt, est, 5, protocol="monodepth2").errors
    np.testing.assert_allclose(md2[: len(sfm)], sfm, rtol=1e-12)
    assert len(md2) == len(sfm) + 3  # the trailing 4-, 3- and 2-frame snippets


def test_snippets_with_a_missing_frame_are_dropped() -> None:
    # Frame 7 is in the 5-frame windows starting at 3..7: 5 of the N - 4 = 16 go.
    gt = straight_line(20, 1.0)
    valid = np.ones(20, bool)
    valid[7] = False
    assert snippet_ate(gt, gt, 5, valid=valid).snippets == 11


# ATE and RPE -------------------------------------------------------------------------------


def test_ate_of_a_constant_offset() -> None:
    gt = straight_line(10, 1.0)
    est = gt.copy()
    est[:, 0, 3] += 1.0  # every position 1 m off
    stats = absolute_trajectory_error(gt, est)
    assert (stats.rmse, stats.mean, stats.std, stats.sse) == pytest.approx((1, 1, 0, 10))
    aligned, _ = ate_umeyama(gt, est, with_scale=False)
    assert aligned.rmse < 1e-12


def test_rpe_translation_by_hand() -> None:
    # Step 3 -> 4 is 1.5 m instead of 1 m: E_3 = [I | (0, 0, -1)] [I | (0, 0, 1.5)] has
    # translation 0.5 m, the other 9 pairs 0. rmse = sqrt(0.25 / 10), mean 0.05.
    gt = straight_line(11, 1.0)
    est = gt.copy()
    est[4:, 2, 3] += 0.5
    translation, rotation = relative_pose_error(gt, est)
    assert translation.rmse == pytest.approx(0.5 / math.sqrt(10))
    assert (translation.mean, translation.max, translation.sse) == pytest.approx((0.05, 0.5, 0.25))
    assert rotation.max < 1e-12


def test_rpe_rotation_by_hand() -> None:
    # Frame 5 turned by 0.01 rad in place: pairs (4, 5) and (5, 6) each err by 0.01 rad.
    gt = straight_line(11, 1.0)
    est = gt.copy()
    est[5, :3, :3] = yaw(0.01)
    _, rotation = relative_pose_error(gt, est)
    assert rotation.max == pytest.approx(0.01 * RAD_TO_DEG, rel=1e-9)
    assert rotation.rmse == pytest.approx(0.01 * RAD_TO_DEG * math.sqrt(2 / 10), rel=1e-9)


# Eigen depth -------------------------------------------------------------------------------


def test_garg_crop_for_kitti_size() -> None:
    # floor(0.40810811 * 375) = 153, floor(0.99189189 * 375) = 371 (exclusive),
    # floor(0.03594771 * 1242) = 44, floor(0.96405229 * 1242) = 1197 (exclusive).
    mask = garg_crop_mask(375, 1242)
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    assert (rows[0], rows[-1], cols[0], cols[-1]) == (153, 370, 44, 1196)
    assert mask.sum() == (371 - 153) * (1197 - 44)


def test_depth_errors_by_hand() -> None:
    # Valid GT 1, 2, 4, 10 (the 0 is "no value"), prediction 1.2, 2, 2.8, 5 (no scaling).
    # ratios max(g/p, p/g): 1.2, 1, 1.4286, 2 -> a1 = 2/4, a2 (< 1.5625) = 3/4,
    # a3 (< 1.953) = 3/4. abs rel = (0.2 + 0 + 1.2/4 + 5/10) / 4 = 0.25;
    # sq rel = (0.04 + 0 + 1.44/4 + 25/10) / 4 = 0.725; rmse = sqrt((0.04 + 1.44 + 25) / 4).
    gt = np.array([[1.0, 2.0, 4.0, 10.0, 0.0]])
    pred = np.array([[1.2, 2.0, 2.8, 5.0, 7.0]])
    errors, ratio = depth_errors(gt, pred, garg_crop=False, median_scaling=False)
    expected_log = math.sqrt(
        (math.log(1 / 1.2) ** 2 + math.log(4 / 2.8) ** 2 + math.log(2) ** 2) / 4
    )
    assert errors == pytest.approx(
        {
            "abs_rel": 0.25,
            "sq_rel": 0.725,
            "rmse": math.sqrt(26.48 / 4),
            "rmse_log": expected_log,
            "a1": 0.5,
            "a2": 0.75,
            "a3": 0.75,
        }
    )
    assert ratio == 1.0


def test_median_scaling_and_caps() -> None:
    # A prediction at half the GT is rescaled by median(gt) / median(pred) = 2 exactly.
    gt = np.array([[1.0, 2.0, 4.0, 90.0, 1e-3]])  # 90 m and 1e-3 m are outside (1e-3, 80)
    errors, ratio = depth_errors(gt, gt / 2, garg_crop=False)
    assert ratio == 2.0
    assert errors["abs_rel"] == 0.0 and errors["a1"] == 1.0
    # After scaling, a prediction beyond 80 m is clamped to 80: GT 40, pred 200 * 1 -> 80.
    errors, _ = depth_errors(
        np.array([[40.0, 40.0, 40.0]]), np.array([[40.0, 40.0, 200.0]]), garg_crop=False
    )
    assert errors["abs_rel"] == pytest.approx((40 / 40) / 3)


def test_depth_metrics_average_per_image() -> None:
    # Image 1: one pixel, abs rel |1 - 2| / 1 = 1; image 2: exact, 0. Mean over images 0.5
    # (pooling the 4 pixels would give 0.25).
    gts = [np.array([[1.0]]), np.array([[1.0, 2.0, 3.0]])]
    preds = [np.array([[2.0]]), np.array([[1.0, 2.0, 3.0]])]
    report = eigen_depth_metrics(gts, preds, garg_crop=False, median_scaling=False)
    assert report.metrics["abs_rel"] == pytest.approx(0.5)
    assert report.num_images == 2
    with pytest.raises(ValueError, match="image 1: no valid GT depth"):
        eigen_depth_metrics([gts[0], np.zeros((1, 3))], preds, garg_crop=False)


def test_unknown_modes_are_errors() -> None:
    gt = straight_line(10, 1.0)
    with pytest.raises(ValueError, match="unknown alignment 'umeyama'"):
        align_trajectory(gt, gt, "umeyama")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="unknown snippet protocol 'geonet'"):
        snippet_ate(gt, gt, 5, protocol="geonet")  # type: ignore[arg-type]


def test_zero_motion_scores_the_gt_path_length_not_a_fitted_offset() -> None:
    # A motionless estimate has no scale to fit: every snippet's error is |g| / n. Rounding
    # residue of inv(T) @ T (~1e-16) must not be scaled up into a constant offset that
    # fits GT (it made the zero-motion baseline look 20-40 % better than it is).
    gt = read_trajectory(kitti_gt.pose_file("09")).poses[:200]
    zero = np.tile(np.eye(4), (len(gt), 1, 1))
    positions = snippet_positions(gt, 5)  # (S, 5, 3) in each snippet's first frame
    expected = np.sqrt(np.sum(positions**2, axis=(1, 2))) / 5
    np.testing.assert_allclose(snippet_ate(gt, zero, 5).errors, expected, rtol=1e-12)


# Does the estimate follow the motion -------------------------------------------------------


def test_yaw_angle_is_the_turn_about_the_camera_y_axis() -> None:
    assert yaw_angle(yaw(0.3)) == pytest.approx(0.3)
    assert yaw_angle(np.stack([yaw(-0.2), yaw(1.0)])) == pytest.approx([-0.2, 1.0])


def test_static_pair_shares_tell_a_motion_reader_from_an_image_reader() -> None:
    moving = relative_transforms(read_trajectory(kitti_gt.pose_file("09")).poses[:300])
    identity = np.tile(np.eye(4), (len(moving), 1, 1))
    # A net that measures motion answers a frame paired with itself with the identity ...
    assert static_pair_shares(identity, moving) == {"static_t_share": 0.0, "static_yaw_share": 0.0}
    # ... one that reads the motion off the first image answers it as the true pair.
    assert static_pair_shares(moving, moving) == pytest.approx(
        {"static_t_share": 1.0, "static_yaw_share": 1.0}
    )
    half = moving.copy()
    half[:, :3, 3] *= 0.5
    assert static_pair_shares(half, moving)["static_t_share"] == pytest.approx(0.5)
    assert math.isnan(static_pair_shares(identity, identity)["static_t_share"])
    with pytest.raises(ValueError, match="equal"):
        static_pair_shares(identity[:-1], moving)


def test_motion_correlations_tell_a_motion_follower_from_a_constant_step() -> None:
    gt = read_trajectory(kitti_gt.pose_file("09")).poses[:600]  # turns, speed changes
    steps = relative_transforms(gt)  # (599, 4, 4) T_{i+1}_i
    follows = {"yaw_corr": 1.0, "yaw_gain": 1.0, "step_corr": 1.0}
    assert motion_correlations(gt, gt) == pytest.approx(follows)
    # Scale-free: a monocular estimate at a third of the metric scale follows it exactly.
    small = steps.copy()
    small[:, :3, 3] /= 3.0
    assert motion_correlations(gt, chain_relative_transforms(small)) == pytest.approx(follows)
    # One constant step (a dead pose net, the straight-ahead baseline): no correlation at all.
    constant = chain_relative_transforms(np.repeat(steps[:1], len(steps), axis=0))
    assert motion_correlations(gt, constant) == {"yaw_corr": 0.0, "yaw_gain": 0.0, "step_corr": 0.0}
    # A tenth of every turn, on time: perfectly correlated, gain 0.1 (the drift shows it).
    damped = steps.copy()
    yaws = yaw_angle(steps[:, :3, :3])
    removed = np.stack([yaw(0.1 * a) @ yaw(-a) for a in yaws])  # keep 10 % of each turn
    damped[:, :3, :3] = removed @ steps[:, :3, :3]
    scores = motion_correlations(gt, chain_relative_transforms(damped))
    assert scores["yaw_corr"] > 0.99
    assert scores["yaw_gain"] == pytest.approx(0.1, abs=0.01)
    # Turning the wrong way (a sign error in the rotation convention) shows as -1.
    mirrored = steps.copy()
    mirrored[:, :3, :3] = np.transpose(steps[:, :3, :3], (0, 2, 1))
    assert motion_correlations(gt, chain_relative_transforms(mirrored))["yaw_corr"] < -0.99
    with pytest.raises(ValueError, match="at least 2 frames"):
        motion_correlations(gt[:1], gt[:1])


def test_stride2_step_ratios_tell_a_motion_reader_from_an_image_reader() -> None:
    gt = read_trajectory(kitti_gt.pose_file("09")).poses[:300]
    moving = relative_transforms(gt)  # (299, 4, 4) true T_{t+1}_t
    skip = np.linalg.inv(gt[2:]) @ gt[:-2]  # (298, 4, 4) true T_{t+2}_t
    measured = stride2_step_ratios(skip, moving, gt)
    # The truth is about 2 (the car barely changes speed in 0.2 s) and a net that measures
    # the motion matches it; one that reads the step off the first image predicts 1.
    assert measured["stride2_step_ratio"] == pytest.approx(measured["stride2_step_ratio_true"])
    assert 1.9 < measured["stride2_step_ratio_true"] < 2.01
    assert stride2_step_ratios(moving[:-1], moving, gt)["stride2_step_ratio"] == pytest.approx(1.0)
    with pytest.raises(ValueError, match="298 two-frame motions need at least 298 one-frame"):
        stride2_step_ratios(skip, moving, gt[:299])
