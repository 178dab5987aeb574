"""Trajectory files (KITTI 12/13 columns, TUM), their checks, matching and chaining."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from ingest import kitti_gt
from pipeline.trajectory import (
    Trajectory,
    TrajectoryFormatError,
    chain_relative_transforms,
    match_to_reference,
    parse_trajectory,
    quaternion_to_rotation,
    read_timestamps,
    read_trajectory,
    relative_transforms,
    rotation_to_quaternion,
    write_trajectory,
)

IDENTITY_ROW = "1 0 0 0 0 1 0 0 0 0 1 0"


def kitti_row(tx: float = 0.0, ty: float = 0.0, tz: float = 0.0) -> str:
    return f"1 0 0 {tx} 0 1 0 {ty} 0 0 1 {tz}"


def yaw(angle: float) -> np.ndarray:
    """(3, 3) rotation about the camera's y axis (KITTI's vertical)."""
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def random_poses(n: int, seed: int = 0) -> np.ndarray:
    """(n, 4, 4) rigid poses from QR-orthonormalised random matrices."""
    rng = np.random.default_rng(seed)
    q, r = np.linalg.qr(rng.normal(size=(n, 3, 3)))
    q *= np.sign(np.diagonal(r, axis1=1, axis2=2))[:, None, :]
    q[np.linalg.det(q) < 0, :, 0] *= -1  # proper rotations only
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, :3, :3] = q
    poses[:, :3, 3] = rng.normal(0, 10, (n, 3))
    return poses


def test_kitti_12_columns_are_row_major_3x4() -> None:
    trajectory = parse_trajectory("1 0 0 1.5 0 1 0 -2 0 0 1 3\n" + IDENTITY_ROW + "\n")
    assert trajectory.poses.shape == (2, 4, 4)
    np.testing.assert_array_equal(trajectory.poses[0, :3, 3], [1.5, -2, 3])
    np.testing.assert_array_equal(trajectory.poses[0, 3], [0, 0, 0, 1])
    np.testing.assert_array_equal(trajectory.frame_ids, [0, 1])
    assert trajectory.timestamps is None


def test_kitti_13_columns_keep_frame_indices_with_gaps() -> None:
    text = f"0 {IDENTITY_ROW}\n3 {kitti_row(tz=3)}\n7 {kitti_row(tz=7)}\n"
    trajectory = parse_trajectory(text)
    np.testing.assert_array_equal(trajectory.frame_ids, [0, 3, 7])
    np.testing.assert_array_equal(trajectory.poses[:, 2, 3], [0, 3, 7])


def test_tum_quaternion_is_xyzw_hamilton() -> None:
    # 90 degrees about z: q = (0, 0, sin 45, cos 45) maps x to y.
    h = math.sqrt(0.5)
    trajectory = parse_trajectory(f"0.5 1 2 3 0 0 {h} {h}\n0.6 0 0 0 0 0 0 1\n")
    np.testing.assert_allclose(trajectory.poses[0, :3, :3] @ [1, 0, 0], [0, 1, 0], atol=1e-12)
    np.testing.assert_array_equal(trajectory.poses[0, :3, 3], [1, 2, 3])
    np.testing.assert_array_equal(trajectory.timestamps, [0.5, 0.6])
    assert trajectory.frame_ids is None


def test_quaternion_round_trip_covers_every_branch() -> None:
    # Random rotations plus half turns about each axis (qw = 0: the non-qw branches).
    rotations = np.concatenate(
        [random_poses(50)[:, :3, :3], np.diag([1.0, -1, -1])[None], np.diag([-1.0, 1, -1])[None]]
    )
    rotations = np.concatenate([rotations, np.diag([-1.0, -1, 1])[None]])
    q = rotation_to_quaternion(rotations)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)
    assert (q[:, 3] >= 0).all()
    np.testing.assert_allclose(quaternion_to_rotation(q), rotations, atol=1e-12)


@pytest.mark.parametrize("fmt", ["kitti", "kitti13", "tum"])
def test_write_then_read_is_exact(tmp_path: Path, fmt: str) -> None:
    poses = random_poses(6)
    trajectory = Trajectory(poses, np.arange(6), np.arange(6) * 0.1 + 0.05, "t")
    write_trajectory(tmp_path / "t.txt", trajectory, fmt)
    back = read_trajectory(tmp_path / "t.txt")  # auto-detected from the column count
    tolerance = 1e-12 if fmt == "tum" else 0.0  # TUM stores a quaternion, not the matrix
    np.testing.assert_allclose(back.poses, poses, atol=tolerance, rtol=0)
    if fmt == "tum":
        np.testing.assert_array_equal(back.timestamps, trajectory.timestamps)
    else:
        np.testing.assert_array_equal(back.frame_ids, np.arange(6))


def test_comments_and_blank_lines_are_skipped_and_lines_still_counted() -> None:
    text = f"# a header\n\n{IDENTITY_ROW}\n1 0 0\n"
    with pytest.raises(TrajectoryFormatError, match=r"^f\.txt:4: 3 numbers"):
        parse_trajectory(text, name="f.txt")


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("", r"^f\.txt:1: no poses"),
        ("1 2 3 4 5\n", r"^f\.txt:1: 5 numbers on the line; expected 12"),
        (f"{IDENTITY_ROW}\n{IDENTITY_ROW} 5\n", r"^f\.txt:2: 13 numbers .* kitti format has 12"),
        (f"{IDENTITY_ROW}\n1 0 0 nan 0 1 0 0 0 0 1 0\n", r"^f\.txt:2: NaN or infinite"),
        (f"{IDENTITY_ROW}\n1 0 0 inf 0 1 0 0 0 0 1 0\n", r"^f\.txt:2: NaN or infinite"),
        (f"{IDENTITY_ROW}\n1 0 0 x 0 1 0 0 0 0 1 0\n", r"^f\.txt:2: 'x' is not a number"),
        # A scaled rotation (2 I) and a reflection are not rigid.
        (f"{IDENTITY_ROW}\n{IDENTITY_ROW}\n2 0 0 0 0 2 0 0 0 0 2 0\n", r"^f\.txt:3: .*rotation"),
        ("-1 0 0 0 0 1 0 0 0 0 1 0\n", r"^f\.txt:1: .*not a rotation"),
        (f"0 {IDENTITY_ROW}\n0 {IDENTITY_ROW}\n", r"^f\.txt:2: frame index not after"),
        (f"0.5 {IDENTITY_ROW}\n", r"^f\.txt:1: frame index 0\.5 is not a non-negative integer"),
        ("0 0 0 0 0 0 0 1\n0 0 0 0 0 0 0 1\n", r"^f\.txt:2: timestamp not after"),
        ("0 0 0 0 0 0 0 2\n", r"^f\.txt:1: quaternion norm 2 is not 1"),
    ],
)  # fmt: skip
def test_bad_files_name_the_file_and_the_line(text: str, message: str) -> None:
    with pytest.raises(TrajectoryFormatError, match=message):
        parse_trajectory(text, name="f.txt")


def test_a_given_format_must_match_the_columns() -> None:
    with pytest.raises(TrajectoryFormatError, match=r"^f\.txt:1: 12 numbers .* tum format has 8"):
        parse_trajectory(IDENTITY_ROW + "\n", name="f.txt", fmt="tum")


def test_chaining_follows_the_pose_net_convention() -> None:
    # Camera 1 is 1 m ahead of camera 0 (z forward): a point at the origin of camera 0 is at
    # z = -1 in camera 1, so T_1_0 has translation (0, 0, -1), and T_world_1 is at z = +1.
    T_1_0 = np.eye(4)
    T_1_0[2, 3] = -1.0
    # Then camera 2 is camera 1 turned by +30 degrees about y: T_2_1 = [yaw(30)^T | 0].
    T_2_1 = np.eye(4)
    T_2_1[:3, :3] = yaw(math.radians(30)).T
    poses = chain_relative_transforms(np.stack([T_1_0, T_2_1]))
    np.testing.assert_allclose(poses[0], np.eye(4))
    np.testing.assert_allclose(poses[1, :3, 3], [0, 0, 1])
    np.testing.assert_allclose(poses[2, :3, :3], yaw(math.radians(30)), atol=1e-15)
    np.testing.assert_allclose(poses[2, :3, 3], [0, 0, 1])


def test_relative_transforms_invert_chaining() -> None:
    poses = random_poses(8)
    steps = relative_transforms(poses)
    np.testing.assert_allclose(chain_relative_transforms(steps, poses[0]), poses, atol=1e-9)
    # T_{i+1}_i maps points of camera i into camera i+1.
    point_cam0 = np.array([1.0, 2.0, 3.0, 1.0])
    world = poses[0] @ point_cam0
    np.testing.assert_allclose(steps[0] @ point_cam0, np.linalg.inv(poses[1]) @ world)


def test_matching_by_frame_index_marks_missing_frames() -> None:
    reference = parse_trajectory("".join(kitti_row(tz=i) + "\n" for i in range(5)), name="gt")
    estimate = parse_trajectory(f"1 {kitti_row(tz=10)}\n4 {kitti_row(tz=40)}\n", name="est")
    poses, valid = match_to_reference(reference, estimate)
    np.testing.assert_array_equal(valid, [False, True, False, False, True])
    np.testing.assert_array_equal(poses[[1, 4], 2, 3], [10, 40])
    np.testing.assert_array_equal(poses[0], np.eye(4))


def test_matching_refuses_a_truncated_12_column_file_and_unknown_frames() -> None:
    reference = parse_trajectory("".join(kitti_row(tz=i) + "\n" for i in range(5)), name="gt")
    with pytest.raises(ValueError, match=r"est has 4 poses but gt has 5; .*13-column"):
        match_to_reference(reference, parse_trajectory((IDENTITY_ROW + "\n") * 4, name="est"))
    unknown = parse_trajectory(f"0 {IDENTITY_ROW}\n9 {IDENTITY_ROW}\n", name="est")
    with pytest.raises(ValueError, match="frame 9 is not in gt"):
        match_to_reference(reference, unknown)


def test_matching_by_timestamp_within_max_diff() -> None:
    reference = parse_trajectory(
        "".join(f"{0.1 * i} 0 0 {i} 0 0 0 1\n" for i in range(5)), name="gt"
    )
    # 0.004 s late matches frame 1; 0.02 s late does not match frame 3 (max diff 0.01 s).
    estimate = parse_trajectory("0.104 0 0 7 0 0 0 1\n0.32 0 0 8 0 0 0 1\n", name="est")
    with pytest.raises(ValueError, match="fewer than 2 frames"):
        match_to_reference(reference, estimate)
    estimate = parse_trajectory("0.0 0 0 6 0 0 0 1\n0.104 0 0 7 0 0 0 1\n0.32 0 0 8 0 0 0 1\n")
    poses, valid = match_to_reference(reference, estimate)
    np.testing.assert_array_equal(valid, [True, True, False, False, False])
    np.testing.assert_array_equal(poses[:2, 2, 3], [6, 7])


def test_tum_against_kitti_needs_times(tmp_path: Path) -> None:
    reference = parse_trajectory(IDENTITY_ROW + "\n" + IDENTITY_ROW + "\n", name="gt")
    estimate = parse_trajectory("0 0 0 0 0 0 0 1\n0.1 0 0 0 0 0 0 1\n", name="est")
    with pytest.raises(ValueError, match=r"give the KITTI file's times\.txt"):
        match_to_reference(reference, estimate)
    (tmp_path / "times.txt").write_text("0.0\n1.000000e-01\n")
    timed = reference.with_timestamps(read_timestamps(tmp_path / "times.txt"))
    _, valid = match_to_reference(timed, estimate)
    assert valid.all()


def test_real_ground_truth_reads_with_its_frame_count() -> None:
    # Frame counts from the data README (00: 4541, 09: 1591).
    for sequence, frames in (("00", 4541), ("09", 1591)):
        trajectory = read_trajectory(kitti_gt.pose_file(sequence))
        assert len(trajectory) == frames
    assert len(read_timestamps(kitti_gt.TIMES_00)) == 4541
