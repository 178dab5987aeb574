"""KITTI raw: ``<root>/<date>/<date>_drive_XXXX_sync/image_02/data/*.png``, one session per drive.

Conventions of the real raw recordings (and of ``ingest.synthetic``'s ``kitti-raw`` layout):

- Frames: ``image_02/data`` (left colour camera, rectified ``*_sync`` drives only) PNGs named
  by a 10-digit frame number. ``root`` is the folder of the date folders, or one date folder.
- Timestamps: ``image_02/timestamps.txt``, one ``YYYY-MM-DD HH:MM:SS.nnnnnnnnn`` line per frame
  (nanosecond digits, more than ``datetime`` keeps): read as seconds since the POSIX epoch
  taking the wall-clock time as UTC (KITTI logged local time; only differences matter).
- Intrinsics: ``<date>/calib_cam_to_cam.txt`` line ``P_rect_02`` (3x4 rectified projection),
  K its first 3x3 block; ``S_rect_02`` (width height), when present, must be the image size.
- Poses (optional; real drives have OXTS GPS/IMU instead, not read here): ``poses.txt`` in the
  drive folder, KITTI pose lines of the image_02 camera (the synthetic writer's extra).
- GT depth (optional): ``proj_depth/groundtruth/image_02/<frame>.png`` in the drive folder,
  where the KITTI depth benchmark puts it (copy or link its annotated drives there); the
  benchmark has no depth for the first and last 5 frames, which then have none.
"""

from __future__ import annotations

from collections.abc import Iterator
from datetime import UTC, datetime
from pathlib import Path

from ingest.records import (
    REASON_BAD_INTRINSICS,
    REASON_NO_INTRINSICS,
    FrameRecord,
    SessionRef,
)
from ingest.sources.common import (
    NS_PER_S,
    Intrinsics,
    PlannedFrame,
    Rejection,
    by_number,
    chunk_of,
    frame_number,
    has_frame_file,
    no_sessions_error,
    numbered_files,
    parse_numbers,
    read_key_values,
    read_png_frames,
    read_pose_file,
    require_folder,
    seconds_from_ns,
    subfolders,
)
from ingest.sources.kitti_odometry import camera_from_projection, projection_matrix

NAME = "kitti-raw"
EXPECTED = "<root>/<date>/<date>_drive_XXXX_sync/image_02/data/0000000000.png (KITTI raw)"
DRIVE_SUFFIX = "_sync"
IMAGE_DIR = Path("image_02") / "data"
TIMESTAMPS_FILE = Path("image_02") / "timestamps.txt"
DEPTH_DIR = Path("proj_depth") / "groundtruth" / "image_02"
POSES_FILE = "poses.txt"
CALIB_FILE = "calib_cam_to_cam.txt"
CAMERA_KEY = "P_rect_02"
SIZE_KEY = "S_rect_02"
PNG_SUFFIXES = (".png",)
TIME_FORMAT = "%Y-%m-%d %H:%M:%S"
FRACTION_DIGITS = 9  # KITTI writes nanoseconds


def _drives_in(date_folder: Path) -> list[Path]:
    return [
        drive
        for drive in subfolders(date_folder)
        if drive.name.endswith(DRIVE_SUFFIX) and has_frame_file(drive / IMAGE_DIR, PNG_SUFFIXES)
    ]


def list_sessions(root: str | Path) -> list[SessionRef]:
    """One session per ``*_sync`` drive with image_02 PNGs, named by the drive folder, sorted."""
    root = require_folder(root, NAME, EXPECTED)
    drives = _drives_in(root)  # root is one date folder
    if not drives:
        drives = [drive for date in subfolders(root) for drive in _drives_in(date)]
    if not drives:
        raise no_sessions_error(root, NAME, EXPECTED)
    refs = [SessionRef(source=NAME, name=drive.name, location=str(drive)) for drive in drives]
    return sorted(refs, key=lambda ref: ref.name)


def parse_timestamp(line: str) -> float | None:
    """Seconds of a ``YYYY-MM-DD HH:MM:SS.nnnnnnnnn`` line (as UTC), None if it is not one."""
    whole, _, fraction = line.strip().partition(".")
    digits = fraction[:FRACTION_DIGITS].ljust(FRACTION_DIGITS, "0")
    if not digits.isdigit():
        return None
    try:
        start = datetime.strptime(whole, TIME_FORMAT).replace(tzinfo=UTC)
    except ValueError:
        return None
    # Integer nanoseconds, then one division: the float nearest the exact time (adding a
    # float fraction to 1.3e9 s would round twice).
    return seconds_from_ns(int(start.timestamp()) * NS_PER_S + int(digits))


def read_timestamps(path: Path) -> list[float | None] | None:
    """Seconds per line of an image_02 ``timestamps.txt``; None if the file is absent."""
    if not path.is_file():
        return None
    return [parse_timestamp(line) for line in path.read_text(encoding="utf-8").splitlines()]


def read_calibration(path: Path) -> Intrinsics:
    """image_02's rectified intrinsics (and image size) from ``calib_cam_to_cam.txt``."""
    if not path.is_file():
        raise Rejection(REASON_NO_INTRINSICS, f"{path}: missing (needed for {CAMERA_KEY})")
    try:
        calib = read_key_values(path)
    except (OSError, UnicodeDecodeError) as error:
        raise Rejection(REASON_BAD_INTRINSICS, f"{path}: unreadable: {error}") from None
    intrinsics, _ = camera_from_projection(projection_matrix(calib, CAMERA_KEY, path), path)
    if SIZE_KEY not in calib:
        return intrinsics
    try:
        width, height = parse_numbers(calib[SIZE_KEY], 2, f"{path} {SIZE_KEY}")
    except ValueError as error:
        raise Rejection(REASON_BAD_INTRINSICS, str(error)) from None
    return Intrinsics(K=intrinsics.K, source_file=str(path), width=int(width), height=int(height))


def read_session(ref: SessionRef, *, jpeg_quality: int) -> Iterator[FrameRecord]:
    """The drive's frames in frame order: PNGs encoded once as JPEG, K from ``P_rect_02``."""
    drive = Path(ref.location)
    try:
        camera: Intrinsics | Rejection = read_calibration(drive.parent / CALIB_FILE)
    except Rejection as rejection:
        camera = rejection
    times = read_timestamps(drive / TIMESTAMPS_FILE)
    poses = read_pose_file(drive / POSES_FILE)
    planned = [
        PlannedFrame(
            path=path,
            timestamp_s=by_number(times, frame_number(path)),
            pose=by_number(poses, frame_number(path)),
            depth_path=drive / DEPTH_DIR / path.name,
        )
        for path in chunk_of(numbered_files(drive / IMAGE_DIR, PNG_SUFFIXES), ref)
    ]
    return read_png_frames(planned, ref, intrinsics=camera, jpeg_quality=jpeg_quality)


def count_frames(ref: SessionRef) -> int:
    """Frames of the drive (its image files), without reading them."""
    return len(numbered_files(Path(ref.location) / IMAGE_DIR, PNG_SUFFIXES))
