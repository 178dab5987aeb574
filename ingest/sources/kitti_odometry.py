"""KITTI odometry: ``<root>/sequences/NN/image_2/000000.png``, one session per sequence.

Conventions of the real benchmark (and of ``ingest.synthetic``'s ``kitti`` layout):

- Frames: ``image_2`` (left colour camera) PNGs, numbered from 0.
- Timestamps: ``sequences/NN/times.txt``, seconds from the start of the sequence, one line per
  frame (line k is frame ``k``). Missing file or unparsable line: timestamp None.
- Intrinsics: ``sequences/NN/calib.txt`` line ``P2`` (3x4 row-major rectified projection);
  K is its first 3x3 block, at the stored image size. The file has no image size.
- Poses (optional: the test sequences 11-21 have none): ``poses/NN.txt``, 12 numbers per line,
  the camera-to-world pose of the *rectified cam0* (left grey camera). ``P2 = K [I | t]``
  maps cam0 points into cam2 (``x2 = x0 + t``, ``t = K^-1 P2[:, 3]``), so the pose of the
  image_2 camera is ``T_world_cam0 @ [I | -t]``; in real KITTI cam2 sits about 6 cm from cam0.
- GT depth (optional, a synthetic extra): ``sequences/NN/depth_2/000000.png``, KITTI depth
  PNGs (metres x 256, 0 = none).
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np

from ingest.records import (
    REASON_BAD_INTRINSICS,
    REASON_NO_INTRINSICS,
    FrameRecord,
    SessionRef,
)
from ingest.sources.common import (
    Intrinsics,
    PlannedFrame,
    Rejection,
    by_number,
    chunk_of,
    finite_or_none,
    frame_number,
    has_frame_file,
    no_sessions_error,
    numbered_files,
    parse_numbers,
    read_key_values,
    read_png_frames,
    read_pose_file,
    require_folder,
    subfolders,
    validated_K,
)

NAME = "kitti-odometry"
EXPECTED = "<root>/sequences/NN/image_2/000000.png (KITTI odometry)"
SEQUENCES_DIR = "sequences"
IMAGE_DIR = "image_2"
DEPTH_DIR = "depth_2"
POSES_DIR = "poses"
CALIB_FILE = "calib.txt"
TIMES_FILE = "times.txt"
CAMERA_KEY = "P2"
PNG_SUFFIXES = (".png",)
PROJECTION_VALUES = 12  # 3x4 row-major


def list_sessions(root: str | Path) -> list[SessionRef]:
    """One session per ``sequences/NN`` with at least one ``image_2`` PNG, sorted by name."""
    root = require_folder(root, NAME, EXPECTED)
    refs = [
        SessionRef(source=NAME, name=folder.name, location=str(folder))
        for folder in subfolders(root / SEQUENCES_DIR)
        if has_frame_file(folder / IMAGE_DIR, PNG_SUFFIXES)
    ]
    if not refs:
        raise no_sessions_error(root, NAME, EXPECTED)
    return refs


def projection_matrix(calib: dict[str, str], key: str, where: Path) -> np.ndarray:
    """(3, 4) float64 projection ``key`` of a KITTI calibration file, or raise a rejection."""
    if key not in calib:
        raise Rejection(REASON_BAD_INTRINSICS, f"{where}: no {key} line")
    try:
        values = parse_numbers(calib[key], PROJECTION_VALUES, f"{where} {key}")
    except ValueError as error:
        raise Rejection(REASON_BAD_INTRINSICS, str(error)) from None
    return values.reshape(3, 4)  # (12,) -> (3, 4) row-major


def camera_from_projection(P: np.ndarray, where: Path) -> tuple[Intrinsics, np.ndarray]:
    """Intrinsics and the (3,) offset ``t = K^-1 P[:, 3]`` of a rectified 3x4 projection."""
    K = validated_K(P[:, :3], str(where))
    return Intrinsics(K=K, source_file=str(where)), np.linalg.solve(K, P[:, 3])


def read_calibration(path: Path) -> tuple[Intrinsics, np.ndarray]:
    """image_2's intrinsics and its offset from cam0 (see the module docstring)."""
    if not path.is_file():
        raise Rejection(REASON_NO_INTRINSICS, f"{path}: missing (needed for {CAMERA_KEY})")
    try:
        calib = read_key_values(path)
    except (OSError, UnicodeDecodeError) as error:
        raise Rejection(REASON_BAD_INTRINSICS, f"{path}: unreadable: {error}") from None
    return camera_from_projection(projection_matrix(calib, CAMERA_KEY, path), path)


def reference_to_camera_pose(T_world_ref: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(4, 4) pose of a rectified camera with ``x_cam = x_ref + t`` given the reference's pose."""
    T_ref_cam = np.eye(4)
    T_ref_cam[:3, 3] = -t
    return T_world_ref @ T_ref_cam  # (4, 4) @ (4, 4)


def read_times(path: Path) -> list[float | None] | None:
    """Seconds per line of a KITTI ``times.txt`` (None for a bad line); None if absent."""
    if not path.is_file():
        return None
    times: list[float | None] = []
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            times.append(finite_or_none(float(line)))
        except ValueError:
            times.append(None)
    return times


def read_session(ref: SessionRef, *, jpeg_quality: int) -> Iterator[FrameRecord]:
    """The sequence's frames in frame order: PNGs encoded once as JPEG, K from ``P2``."""
    folder = Path(ref.location)
    try:
        intrinsics, offset = read_calibration(folder / CALIB_FILE)
        camera: Intrinsics | Rejection = intrinsics
    except Rejection as rejection:
        camera, offset = rejection, np.zeros(3)
    times = read_times(folder / TIMES_FILE)
    poses = read_pose_file(folder.parent.parent / POSES_DIR / f"{folder.name}.txt")
    planned = []
    for path in chunk_of(numbered_files(folder / IMAGE_DIR, PNG_SUFFIXES), ref):
        number = frame_number(path)
        pose_cam0 = by_number(poses, number)
        planned.append(
            PlannedFrame(
                path=path,
                timestamp_s=by_number(times, number),
                pose=None if pose_cam0 is None else reference_to_camera_pose(pose_cam0, offset),
                depth_path=folder / DEPTH_DIR / path.name,
            )
        )
    return read_png_frames(planned, ref, intrinsics=camera, jpeg_quality=jpeg_quality)


def count_frames(ref: SessionRef) -> int:
    """Frames of the sequence (its image files), without reading them."""
    return len(numbered_files(Path(ref.location) / IMAGE_DIR, PNG_SUFFIXES))
