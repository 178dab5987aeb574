"""Trajectories on disk and in memory: KITTI 12/13-column and TUM files, checks, chaining.

Conventions (those of ``models.geometry``):

- A trajectory is ``(N, 4, 4) float64`` camera-to-world poses ``T_world_cam``: pose i maps
  points from camera i into the world (first-frame) frame, ``p_world = T_world_i @ p_i``.
  KITTI ``poses/NN.txt`` files hold exactly these, for the left grey camera.
- A relative transform ``T_{i+1}_i`` maps points from camera i into camera i+1; it is what our
  pose net predicts for the ordered pair (i, i+1). ``chain_relative_transforms`` turns the
  N-1 of them into N poses with frame 0 as the origin, ``T_world_{i+1} = T_world_i @ T_i_{i+1}``
  (docs/method.md d.2 step 1, SC-SfMLearner ``test_vo.py``); ``relative_transforms`` is its inverse.

File formats (``read_trajectory`` detects them from the column count, ``FORMATS``):

- ``kitti``: one line per frame, 12 numbers, the row-major top 3x4 of ``T_world_cam``; the line
  number is the frame index, so every frame must be present.
- ``kitti13``: ``index`` + the same 12 numbers (the kitti-odom-eval variant); indices are
  integers, strictly increasing, and frames may be missing.
- ``tum``: ``timestamp tx ty tz qx qy qz qw`` (seconds, metres, Hamilton unit quaternion with
  w last), as evo and the SfMLearner snippet files use. ``#`` comment lines are skipped in
  every format, as are blank lines.

Every reader error is a ``TrajectoryFormatError`` whose message starts ``FILE:LINE:``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from ingest.kitti_gt import read_text

TrajectoryFormat = Literal["kitti", "kitti13", "tum"]
FORMATS: dict[TrajectoryFormat, int] = {"kitti": 12, "kitti13": 13, "tum": 8}
COMMENT_PREFIX = "#"

# Max |R^T R - I| and |det R - 1| accepted as a rotation. KITTI's GT is written with 7
# significant digits (errors ~1e-6) and estimates often with 6 decimals; a real
# non-rigid matrix (a scaled or sheared rotation) is off by far more than 1e-3.
ROTATION_TOLERANCE = 1e-3
# Max |‖q‖ - 1| accepted for a TUM quaternion before it is normalised (same reasoning).
QUATERNION_NORM_TOLERANCE = 1e-3
# SfMLearner's and evo's default for matching timestamps, seconds (half a 10 Hz frame is 0.05).
DEFAULT_MAX_TIME_DIFF_S = 0.01


class TrajectoryFormatError(ValueError):
    """A trajectory file that cannot be read; the message names the file and the line."""


@dataclass(frozen=True, slots=True)
class Trajectory:
    """Camera-to-world poses with what identifies each frame.

    Attributes:
        poses: (N, 4, 4) float64 ``T_world_cam``.
        frame_ids: (N,) int64 frame indices (KITTI files), or None (TUM files).
        timestamps: (N,) float64 seconds (TUM files, or KITTI with a times file), or None.
        name: where it came from, for messages.
    """

    poses: np.ndarray
    frame_ids: np.ndarray | None
    timestamps: np.ndarray | None
    name: str = ""

    def __len__(self) -> int:
        return len(self.poses)

    def with_timestamps(self, timestamps: np.ndarray) -> Trajectory:
        """The same trajectory with (N,) timestamps, e.g. from a KITTI ``times.txt``."""
        timestamps = np.asarray(timestamps, np.float64)
        if timestamps.shape != (len(self),):
            raise ValueError(f"{self.name}: {len(self)} poses but {timestamps.shape[0]} timestamps")
        return Trajectory(self.poses, self.frame_ids, timestamps, self.name)


def _data_lines(text: str) -> tuple[list[int], list[list[str]]]:
    """1-based line numbers and tokens of the non-blank, non-comment lines."""
    numbers, rows = [], []
    for number, line in enumerate(text.splitlines(), start=1):
        tokens = line.split()
        if tokens and not tokens[0].startswith(COMMENT_PREFIX):
            numbers.append(number)
            rows.append(tokens)
    return numbers, rows


def _detect_format(name: str, line: int, num_columns: int) -> TrajectoryFormat:
    for fmt, columns in FORMATS.items():
        if columns == num_columns:
            return fmt
    raise TrajectoryFormatError(
        f"{name}:{line}: {num_columns} numbers on the line; expected 12 (KITTI), "
        "13 (index + KITTI) or 8 (TUM: timestamp tx ty tz qx qy qz qw)"
    )


def _to_floats(name: str, numbers: list[int], rows: list[list[str]], columns: int) -> np.ndarray:
    """(M, columns) float64 of the tokens; names the first line that is not numeric."""
    try:
        return np.array(rows, dtype=np.float64).reshape(len(rows), columns)
    except ValueError:
        for number, tokens in zip(numbers, rows, strict=True):
            for token in tokens:
                try:
                    float(token)
                except ValueError:
                    raise TrajectoryFormatError(
                        f"{name}:{number}: {token!r} is not a number"
                    ) from None
        raise


def _first_bad(mask: np.ndarray) -> int | None:
    """Index of the first True in a (M,) bool array, or None."""
    bad = np.flatnonzero(mask)
    return int(bad[0]) if bad.size else None


def rotation_defects(rotations: np.ndarray) -> np.ndarray:
    """How far each matrix is from a rotation.

    Args:
        rotations: (M, 3, 3).

    Returns:
        (M,) max of ``|R^T R - I|`` and ``|det R - 1|``.
    """
    gram = np.swapaxes(rotations, -1, -2) @ rotations  # (M, 3, 3)
    orthogonality = np.abs(gram - np.eye(3)).max(axis=(-1, -2))
    return np.maximum(orthogonality, np.abs(np.linalg.det(rotations) - 1.0))


def quaternion_to_rotation(quaternions: np.ndarray) -> np.ndarray:
    """Unit Hamilton quaternions ``[qx, qy, qz, qw]`` (..., 4) to rotations (..., 3, 3)."""
    x, y, z, w = np.moveaxis(quaternions, -1, 0)
    rows = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ]
    return np.stack([np.stack(row, axis=-1) for row in rows], axis=-2)  # (..., 3, 3)


def rotation_to_quaternion(rotations: np.ndarray) -> np.ndarray:
    """Rotations (..., 3, 3) to unit quaternions ``[qx, qy, qz, qw]`` (..., 4) with qw >= 0.

    Shepperd's method: each matrix uses the largest of the four ``4 q_i^2`` candidates as the
    divisor, which keeps the division well conditioned for every rotation angle.
    """
    R = np.asarray(rotations, np.float64)
    m00, m11, m22 = R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]
    candidates = np.stack(
        [1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22, 1 + m00 + m11 + m22],
        axis=-1,
    )  # (..., 4): 4 qx^2, 4 qy^2, 4 qz^2, 4 qw^2
    best = candidates.argmax(axis=-1)
    # Off-diagonal sums and differences: 4 qx qy, 4 qx qz, 4 qy qz, 4 qw qx, 4 qw qy, 4 qw qz.
    xy, xz, yz = (
        R[..., 0, 1] + R[..., 1, 0],
        R[..., 0, 2] + R[..., 2, 0],
        R[..., 1, 2] + R[..., 2, 1],
    )
    wx, wy, wz = (
        R[..., 2, 1] - R[..., 1, 2],
        R[..., 0, 2] - R[..., 2, 0],
        R[..., 1, 0] - R[..., 0, 1],
    )
    by_best = np.stack(
        [
            np.stack([candidates[..., 0], xy, xz, wx], axis=-1),
            np.stack([xy, candidates[..., 1], yz, wy], axis=-1),
            np.stack([xz, yz, candidates[..., 2], wz], axis=-1),
            np.stack([wx, wy, wz, candidates[..., 3]], axis=-1),
        ],
        axis=-2,
    )  # (..., 4 choices, 4 components), each row = 4 q_best * q
    rows = np.take_along_axis(by_best, best[..., None, None], axis=-2)[..., 0, :]  # (..., 4)
    q = rows / np.linalg.norm(rows, axis=-1, keepdims=True)
    return np.where(q[..., 3:] < 0, -q, q)


def _poses_from_rows(rows: np.ndarray) -> np.ndarray:
    """(M, 12) row-major 3x4 matrices to (M, 4, 4) homogeneous poses."""
    poses = np.zeros((len(rows), 4, 4))
    poses[:, :3, :] = rows.reshape(-1, 3, 4)
    poses[:, 3, 3] = 1.0
    return poses


def parse_trajectory(
    text: str, *, name: str = "<text>", fmt: TrajectoryFormat | Literal["auto"] = "auto"
) -> Trajectory:
    """Parse a trajectory file's text (see the module docstring for the formats).

    Args:
        text: the file's content.
        name: the file name used in error messages.
        fmt: a format of ``FORMATS``, or ``"auto"`` to detect it from the first line.

    Returns:
        The trajectory; its poses are checked to be finite and rigid.

    Raises:
        TrajectoryFormatError: naming the file and the first offending line.
    """
    numbers, rows = _data_lines(text)
    if not rows:
        raise TrajectoryFormatError(f"{name}:1: no poses in the file")
    if fmt == "auto":
        fmt = _detect_format(name, numbers[0], len(rows[0]))
    columns = FORMATS[fmt]
    for number, tokens in zip(numbers, rows, strict=True):
        if len(tokens) != columns:
            raise TrajectoryFormatError(
                f"{name}:{number}: {len(tokens)} numbers on the line; the {fmt} format has "
                f"{columns}"
            )
    values = _to_floats(name, numbers, rows, columns)  # (M, columns)
    bad = _first_bad(~np.isfinite(values).all(axis=1))
    if bad is not None:
        raise TrajectoryFormatError(f"{name}:{numbers[bad]}: NaN or infinite value")

    frame_ids = timestamps = None
    if fmt == "tum":
        timestamps = values[:, 0]
        bad = _first_bad(np.diff(timestamps) <= 0)
        if bad is not None:
            raise TrajectoryFormatError(
                f"{name}:{numbers[bad + 1]}: timestamp not after the previous line's"
            )
        quaternions = values[:, 4:8]
        norms = np.linalg.norm(quaternions, axis=1)
        bad = _first_bad(np.abs(norms - 1.0) > QUATERNION_NORM_TOLERANCE)
        if bad is not None:
            raise TrajectoryFormatError(
                f"{name}:{numbers[bad]}: quaternion norm {norms[bad]:.6g} is not 1 (not a rotation)"
            )
        poses = np.tile(np.eye(4), (len(values), 1, 1))
        poses[:, :3, :3] = quaternion_to_rotation(quaternions / norms[:, None])
        poses[:, :3, 3] = values[:, 1:4]
    else:
        if fmt == "kitti13":
            index = values[:, 0]
            bad = _first_bad((index != np.round(index)) | (index < 0))
            if bad is not None:
                raise TrajectoryFormatError(
                    f"{name}:{numbers[bad]}: frame index {index[bad]:g} is not a "
                    "non-negative integer"
                )
            bad = _first_bad(np.diff(index) <= 0)
            if bad is not None:
                raise TrajectoryFormatError(
                    f"{name}:{numbers[bad + 1]}: frame index not after the previous line's"
                )
            frame_ids = index.astype(np.int64)
        else:
            frame_ids = np.arange(len(values), dtype=np.int64)
        poses = _poses_from_rows(values[:, -12:])
        defects = rotation_defects(poses[:, :3, :3])
        bad = _first_bad(defects > ROTATION_TOLERANCE)
        if bad is not None:
            raise TrajectoryFormatError(
                f"{name}:{numbers[bad]}: the 3x3 block is not a rotation "
                f"(max |R^T R - I|, |det R - 1| = {defects[bad]:.3g} > {ROTATION_TOLERANCE})"
            )
    return Trajectory(poses, frame_ids, timestamps, name)


def read_trajectory(
    path: str | Path, fmt: TrajectoryFormat | Literal["auto"] = "auto"
) -> Trajectory:
    """Read a KITTI (12 or 13 columns) or TUM trajectory file; see ``parse_trajectory``.

    A name ending in ``.xz`` or ``.gz`` is decompressed first (the shipped ground truth).
    """
    path = Path(path)
    return parse_trajectory(read_text(path), name=str(path), fmt=fmt)


def read_timestamps(path: str | Path) -> np.ndarray:
    """A KITTI ``times.txt``: (N,) float64 seconds, one per line."""
    path = Path(path)
    numbers, rows = _data_lines(read_text(path))
    for number, tokens in zip(numbers, rows, strict=True):
        if len(tokens) != 1:
            raise TrajectoryFormatError(f"{path}:{number}: expected one timestamp per line")
    return _to_floats(str(path), numbers, rows, 1)[:, 0]


def format_kitti(poses: np.ndarray, frame_ids: np.ndarray | None = None) -> str:
    """KITTI text of (N, 4, 4) poses; with (N,) frame_ids, the 13-column variant."""
    rows = poses[:, :3, :].reshape(len(poses), 12)
    lines = (" ".join(repr(float(v)) for v in row) for row in rows)
    if frame_ids is not None:
        lines = (f"{int(i)} {line}" for i, line in zip(frame_ids, lines, strict=True))
    return "".join(line + "\n" for line in lines)


def format_tum(poses: np.ndarray, timestamps: np.ndarray) -> str:
    """TUM text (``timestamp tx ty tz qx qy qz qw``) of (N, 4, 4) poses at (N,) timestamps."""
    quaternions = rotation_to_quaternion(poses[:, :3, :3])  # (N, 4)
    table = np.concatenate([timestamps[:, None], poses[:, :3, 3], quaternions], axis=1)
    return "".join(" ".join(repr(float(v)) for v in row) + "\n" for row in table)


def write_trajectory(
    path: str | Path, trajectory: Trajectory, fmt: TrajectoryFormat = "kitti"
) -> None:
    """Write a trajectory; ``kitti`` needs frames 0..N-1, ``tum`` needs timestamps."""
    if fmt == "tum":
        if trajectory.timestamps is None:
            raise ValueError(f"{trajectory.name}: the TUM format needs timestamps")
        text = format_tum(trajectory.poses, trajectory.timestamps)
    elif fmt == "kitti13":
        ids = trajectory.frame_ids
        text = format_kitti(trajectory.poses, np.arange(len(trajectory)) if ids is None else ids)
    else:
        ids = trajectory.frame_ids
        if ids is not None and not np.array_equal(ids, np.arange(len(trajectory))):
            raise ValueError(
                f"{trajectory.name}: frames are missing; write the kitti13 format instead"
            )
        text = format_kitti(trajectory.poses)
    Path(path).write_text(text)


def chain_relative_transforms(
    T_next_prev: np.ndarray, T_world_first: np.ndarray | None = None
) -> np.ndarray:
    """Chain consecutive relative transforms into camera-to-world poses.

    Args:
        T_next_prev: (N-1, 4, 4) ``T_{i+1}_i`` (maps points from camera i into camera i+1),
            e.g. the pose net's predictions for the pairs (i, i+1).
        T_world_first: (4, 4) pose of frame 0; identity by default (docs/method.md d.2 step 1).

    Returns:
        (N, 4, 4) float64 ``T_world_i``, ``T_world_{i+1} = T_world_i @ inv(T_{i+1}_i)``.
    """
    T_prev_next = np.linalg.inv(np.asarray(T_next_prev, np.float64))  # (N-1, 4, 4)
    poses = np.empty((len(T_prev_next) + 1, 4, 4))
    poses[0] = np.eye(4) if T_world_first is None else T_world_first
    # A running product is inherently sequential; N 4x4 products take milliseconds.
    for i, step in enumerate(T_prev_next):
        poses[i + 1] = poses[i] @ step
    return poses


def relative_transforms(T_world_cam: np.ndarray) -> np.ndarray:
    """The inverse of ``chain_relative_transforms``.

    Args:
        T_world_cam: (N, 4, 4) camera-to-world poses.

    Returns:
        (N-1, 4, 4) ``T_{i+1}_i = inv(T_world_{i+1}) @ T_world_i``.
    """
    return np.linalg.inv(T_world_cam[1:]) @ T_world_cam[:-1]


def _match_by_time(
    reference: np.ndarray, estimate: np.ndarray, max_diff: float
) -> tuple[np.ndarray, np.ndarray]:
    """For (N,) sorted reference times, the (N,) index of the nearest (M,) estimate time and
    a (N,) mask of matches within ``max_diff`` seconds (each estimate used at most once)."""
    right = np.clip(np.searchsorted(estimate, reference), 1, len(estimate) - 1)
    left = right - 1
    if len(estimate) == 1:
        right = left = np.zeros_like(right)
    nearest = np.where(
        np.abs(estimate[left] - reference) <= np.abs(estimate[right] - reference), left, right
    )
    matched = np.abs(estimate[nearest] - reference) <= max_diff
    # Two reference stamps within max_diff of one estimate: keep only the closer one.
    order = np.argsort(np.abs(estimate[nearest] - reference), kind="stable")
    first_use = np.zeros(len(reference), bool)
    _, first = np.unique(np.where(matched, nearest, -1)[order], return_index=True)
    first_use[order[first]] = True
    return nearest, matched & first_use


def match_to_reference(
    reference: Trajectory,
    estimate: Trajectory,
    *,
    max_time_diff: float = DEFAULT_MAX_TIME_DIFF_S,
) -> tuple[np.ndarray, np.ndarray]:
    """Put the estimate's poses on the reference's frames.

    Frames are matched by frame index when both trajectories have one (KITTI files), else by
    nearest timestamp within ``max_time_diff`` (TUM files, or KITTI files given times). Two
    12-column KITTI files must have the same length, as in the devkit, so a truncated file is
    an error rather than a silently shorter evaluation; a partial estimate uses 13 columns.

    Returns:
        (N, 4, 4) estimate poses on the N reference frames (identity where unmatched) and
        (N,) bool mask of the matched frames.
    """
    n = len(reference)
    poses = np.tile(np.eye(4), (n, 1, 1))
    valid = np.zeros(n, bool)
    if reference.frame_ids is not None and estimate.frame_ids is not None:
        ref_ids, est_ids = reference.frame_ids, estimate.frame_ids
        both_full = np.array_equal(ref_ids, np.arange(n)) and np.array_equal(
            est_ids, np.arange(len(estimate))
        )
        if both_full and len(estimate) != n:
            raise ValueError(
                f"{estimate.name} has {len(estimate)} poses but {reference.name} has {n}; "
                "give a partial estimate in the 13-column (index + 12) format"
            )
        position = np.searchsorted(ref_ids, est_ids).clip(max=n - 1)
        known = ref_ids[position] == est_ids
        if not known.all():
            raise ValueError(
                f"{estimate.name}: frame {int(est_ids[~known][0])} is not in {reference.name}"
            )
        poses[position] = estimate.poses
        valid[position] = True
    elif reference.timestamps is not None and estimate.timestamps is not None:
        nearest, valid = _match_by_time(reference.timestamps, estimate.timestamps, max_time_diff)
        poses[valid] = estimate.poses[nearest[valid]]
    else:
        raise ValueError(
            f"cannot match {estimate.name} to {reference.name}: a TUM file is matched by "
            "timestamps, so give the KITTI file's times.txt too"
        )
    if valid.sum() < 2:
        raise ValueError(f"{estimate.name}: fewer than 2 frames match {reference.name}")
    return poses, valid
