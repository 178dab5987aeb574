"""What the source adapters share: errors, frame listing, intrinsics checks, PNG frames, GT files.

Two kinds of trouble, kept apart on purpose:

- ``Rejection``: a frame (or a whole session's intrinsics) is unusable. Adapters turn it into a
  rejected ``FrameRecord`` with a ``REASON_*`` and a detail naming the file, so the manifest
  still accounts for the frame.
- ``SourceError``: the input is not what the source says it is (a root of another layout, an
  unknown source) or a ground-truth file is corrupt. Ground truth is what evaluation trusts,
  so a corrupt pose or depth file stops the session with the file and line instead of quietly
  leaving gaps.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TypeVar

import cv2
import numpy as np

from ingest.jpeg import encode_jpeg
from ingest.records import (
    REASON_BAD_DEPTH,
    REASON_BAD_INTRINSICS,
    REASON_EMPTY_FILE,
    REASON_MIXED_RESOLUTION,
    REASON_NOT_AN_IMAGE,
    REASON_TRUNCATED,
    REASON_UNREADABLE,
    FrameRecord,
    SessionRef,
)
from ingest.schema import decode_depth_png

NS_PER_S = 1_000_000_000
POSE_VALUES = 12  # a 3x4 row-major camera-to-world pose (the KITTI pose-file convention)
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
PNG_END = b"IEND\xaeB`\x82"  # the IEND chunk type and its fixed CRC: the last bytes of a PNG
# RGB straight from the decoder; no EXIF rotation, because K describes the stored pixel grid.
PNG_READ_FLAGS = cv2.IMREAD_COLOR_RGB | cv2.IMREAD_IGNORE_ORIENTATION
K_TOLERANCE = 1e-9  # for the fixed entries of a pinhole K (zeros and the final 1)

Item = TypeVar("Item")


class SourceError(ValueError):
    """The input does not look like the named source, or its ground truth is corrupt."""


class Rejection(Exception):  # noqa: N818 (a verdict carried to the record, not a failure)
    """Why a frame, or every frame of a session, is unusable.

    Attributes:
        reason: a ``REASON_*`` string of ``ingest.records``.
        detail: the file and the problem, for humans.
    """

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail


@dataclass(frozen=True)
class Intrinsics:
    """A session's validated pinhole intrinsics.

    Attributes:
        K: (3, 3) float64, read-only (one array shared by every frame record).
        source_file: the file it was read from (named in rejection details).
        width, height: the image size K belongs to, when the file states one.
    """

    K: np.ndarray
    source_file: str
    width: int | None = None
    height: int | None = None

    def check_size(self, path: str, width: int, height: int) -> None:
        """Raise a ``REASON_MIXED_RESOLUTION`` rejection when K is for another image size.

        ``ingest.sources.read_session`` turns these into ``REASON_BAD_INTRINSICS`` when no
        frame of the session has the stated size (then the intrinsics are wrong, not a frame).
        """
        if self.width is None or self.height is None:
            return
        if (width, height) != (self.width, self.height):
            raise Rejection(
                REASON_MIXED_RESOLUTION,
                f"{path}: image is {width}x{height}, {self.source_file} is for "
                f"{self.width}x{self.height}",
            )


def validated_K(K: np.ndarray, source_file: str) -> np.ndarray:
    """Return a read-only (3, 3) float64 copy of a pinhole K, or raise a rejection.

    Checks: shape, finite entries, positive focal lengths, ``K[1, 0] = K[2, 0] = K[2, 1] = 0``
    and ``K[2, 2] = 1``.
    """
    K = np.array(K, dtype=np.float64)
    if K.shape != (3, 3):
        raise Rejection(REASON_BAD_INTRINSICS, f"{source_file}: K has shape {K.shape}, not 3x3")
    if not np.isfinite(K).all():
        raise Rejection(REASON_BAD_INTRINSICS, f"{source_file}: K has non-finite entries")
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise Rejection(
            REASON_BAD_INTRINSICS,
            f"{source_file}: focal lengths must be positive, got fx={K[0, 0]}, fy={K[1, 1]}",
        )
    fixed = np.array([K[1, 0], K[2, 0], K[2, 1], K[2, 2] - 1.0])
    if np.abs(fixed).max() > K_TOLERANCE:
        raise Rejection(REASON_BAD_INTRINSICS, f"{source_file}: not a pinhole K: {K.tolist()}")
    K.setflags(write=False)
    return K


def K_from_values(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    """(3, 3) float64 pinhole K of focal lengths and principal point in pixels."""
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def parse_numbers(text: str, count: int, where: str) -> np.ndarray:
    """(count,) float64 of whitespace-separated numbers; raises ``ValueError`` naming ``where``."""
    try:
        values = np.array([float(v) for v in text.split()], dtype=np.float64)
    except ValueError:
        raise ValueError(f"{where}: not numbers: {text.strip()[:80]!r}") from None
    if values.shape != (count,):
        raise ValueError(f"{where}: expected {count} numbers, got {values.size}")
    return values


def pose_from_row(values: Sequence[float], where: str) -> np.ndarray:
    """(4, 4) float64 ``T_world_cam`` from 12 row-major numbers of its top 3x4 block.

    Raises:
        SourceError: not 12 finite numbers.
    """
    row = np.asarray(values, dtype=np.float64)
    if row.shape != (POSE_VALUES,) or not np.isfinite(row).all():
        raise SourceError(f"{where}: a pose needs {POSE_VALUES} finite numbers")
    T = np.eye(4)
    T[:3, :4] = row.reshape(3, 4)  # (12,) -> (3, 4) row-major
    return T


def text_lines(path: Path) -> Iterator[tuple[str, str]]:
    """The non-blank lines of a text file with their ``FILE:LINE`` location, for messages."""
    for number, line in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1):
        if line.strip():
            yield f"{path}:{number}", line


def read_pose_file(path: Path) -> list[np.ndarray] | None:
    """KITTI-format poses (one line of 12 numbers per frame) -> (4, 4) each; None if absent.

    Raises:
        SourceError: a line that is not 12 finite numbers (the detail gives file and line).
    """
    if not path.is_file():
        return None
    poses = []
    for where, line in text_lines(path):
        try:
            values = parse_numbers(line, POSE_VALUES, where)
        except ValueError as error:
            raise SourceError(str(error)) from None
        poses.append(pose_from_row(values, where))
    return poses


def read_key_values(path: Path) -> dict[str, str]:
    """``key: value`` lines of a KITTI calibration file (values as text)."""
    pairs = (line.split(":", 1) for line in path.read_text(encoding="utf-8").splitlines())
    return {pair[0].strip(): pair[1].strip() for pair in pairs if len(pair) == 2}


def frame_number(path: Path) -> int | None:
    """The integer a frame file is named by (``000042.png`` -> 42), None if it is not one."""
    stem = path.name.split(".", 1)[0]
    return int(stem) if stem.isdigit() else None


def _is_frame_file(entry: os.DirEntry, suffixes: tuple[str, ...]) -> bool:
    # Hidden files (editor and OS droppings such as ._000001.png) are never frames.
    return (
        not entry.name.startswith(".") and entry.name.lower().endswith(suffixes) and entry.is_file()
    )


def has_frame_file(folder: Path, suffixes: tuple[str, ...]) -> bool:
    """Whether ``folder`` holds at least one frame file (stops at the first one)."""
    try:
        with os.scandir(folder) as entries:
            return any(_is_frame_file(entry, suffixes) for entry in entries)
    except OSError:
        return False


def numbered_files(folder: Path, suffixes: tuple[str, ...]) -> list[Path]:
    """Files of a folder whose name ends with one of ``suffixes`` (any case), in number order.

    Files named by an integer come first in numeric order (``10.png`` after ``9.png``), the
    rest after them by name. Adapters list frames with it: other files are not frames of the
    layout (a calibration file, a README) and are not listed.
    """
    try:
        with os.scandir(folder) as entries:
            paths = [Path(e.path) for e in entries if _is_frame_file(e, suffixes)]
    except OSError:
        return []

    def key(path: Path) -> tuple[bool, int, str]:
        number = frame_number(path)
        return number is None, number if number is not None else 0, path.name

    return sorted(paths, key=key)


def by_number(values: Sequence[Item] | None, number: int | None) -> Item | None:
    """``values[number]`` when both are known and ``number`` is in range, else None."""
    if values is None or number is None or number >= len(values):
        return None
    return values[number]


def subfolders(folder: Path) -> list[Path]:
    """Non-hidden subfolders of ``folder`` sorted by name ([] if it is not a folder)."""
    try:
        with os.scandir(folder) as entries:
            found = [Path(e.path) for e in entries if not e.name.startswith(".") and e.is_dir()]
    except OSError:
        return []
    return sorted(found, key=lambda p: p.name)


def require_folder(root: str | Path, source: str, expected: str) -> Path:
    """``root`` as a Path; raises ``SourceError`` naming the layout when it is no folder."""
    path = Path(root)
    if not path.is_dir():
        raise SourceError(f"{source} root {path} is not a folder; expected {expected}")
    return path


def no_sessions_error(root: Path, source: str, expected: str) -> SourceError:
    """The error for a root in which no session of the source's layout was found."""
    return SourceError(f"{root} does not look like a {source} root: expected {expected}")


def read_file_bytes(path: Path) -> bytes:
    """The bytes of a frame file; raises a ``REASON_UNREADABLE`` rejection on an OS error."""
    try:
        return path.read_bytes()
    except OSError as error:
        raise Rejection(REASON_UNREADABLE, f"{path}: cannot read: {error.strerror}") from None


def decode_image_rgb(path: Path) -> np.ndarray:
    """(H, W, 3) uint8 RGB of an image file (PNG sources), or raise a rejection.

    When OpenCV cannot decode the bytes, the reason says why as far as the bytes tell: zero
    bytes, not a PNG signature (another format, or text), a PNG that stops before its IEND
    chunk (truncated), or a complete-looking PNG OpenCV still rejects (unreadable).
    """
    data = read_file_bytes(path)
    if not data:
        raise Rejection(REASON_EMPTY_FILE, f"{path}: zero bytes")
    try:
        image = cv2.imdecode(np.frombuffer(data, np.uint8), PNG_READ_FLAGS)
    except cv2.error:
        image = None
    if image is not None:
        return image
    if not data.startswith(PNG_SIGNATURE):
        raise Rejection(REASON_NOT_AN_IMAGE, f"{path}: not an image (starts with {data[:8]!r})")
    if not data.endswith(PNG_END):
        raise Rejection(REASON_TRUNCATED, f"{path}: PNG of {len(data)} bytes ends before IEND")
    raise Rejection(REASON_UNREADABLE, f"{path}: OpenCV cannot decode this PNG")


def read_depth_png(path: Path | None, width: int, height: int) -> np.ndarray | None:
    """(H, W) float32 GT depth in metres (0 = none) from a KITTI depth PNG; None if absent.

    Raises:
        Rejection: ``REASON_BAD_DEPTH`` when the file exists but is no 16-bit depth PNG of
            the image's size (that frame is rejected; the session goes on).
    """
    if path is None or not path.is_file():
        return None
    try:
        depth = decode_depth_png(path.read_bytes())
    except ValueError as error:
        raise Rejection(REASON_BAD_DEPTH, f"{path}: {error}") from None
    if depth.shape != (height, width):
        raise Rejection(
            REASON_BAD_DEPTH,
            f"{path}: depth is {depth.shape[1]}x{depth.shape[0]}, the image {width}x{height}",
        )
    return depth


def seconds_from_ns(ns: int) -> float:
    """Seconds of an integer nanosecond count (int / int division rounds correctly)."""
    return ns / NS_PER_S


def finite_or_none(value: float | None) -> float | None:
    """``value`` when it is a finite number, else None."""
    return value if value is not None and math.isfinite(value) else None


@dataclass(frozen=True)
class PlannedFrame:
    """What an adapter knows about a frame before reading its pixels.

    Attributes:
        path: the image file.
        timestamp_s: seconds, None if the layout gives none for it.
        pose: (4, 4) float64 ``T_world_cam`` ground truth, if any.
        depth_path: the frame's KITTI depth PNG, if the layout has a place for one.
    """

    path: Path
    timestamp_s: float | None
    pose: np.ndarray | None = None
    depth_path: Path | None = None


def rejected_record(
    *,
    source_path: str,
    session: str,
    index: int,
    timestamp_s: float | None,
    rejection: Rejection,
    width: int | None = None,
    height: int | None = None,
) -> FrameRecord:
    """The record of a frame an adapter cannot use."""
    return FrameRecord(
        source_path=source_path,
        session=session,
        index=index,
        timestamp_s=timestamp_s,
        jpeg=None,
        width=width,
        height=height,
        K=None,
        rejected=rejection.reason,
        detail=rejection.detail,
    )


def read_png_frame(
    frame: PlannedFrame, *, session: str, index: int, intrinsics: Intrinsics, jpeg_quality: int
) -> FrameRecord:
    """Decode one image, encode it once as JPEG and attach K, pose and GT depth."""
    try:
        rgb = decode_image_rgb(frame.path)
        height, width = rgb.shape[:2]
        intrinsics.check_size(str(frame.path), width, height)
        depth = read_depth_png(frame.depth_path, width, height)
    except Rejection as rejection:
        return rejected_record(
            source_path=str(frame.path),
            session=session,
            index=index,
            timestamp_s=frame.timestamp_s,
            rejection=rejection,
        )
    return FrameRecord(
        source_path=str(frame.path),
        session=session,
        index=index,
        timestamp_s=frame.timestamp_s,
        jpeg=encode_jpeg(rgb, jpeg_quality),
        width=width,
        height=height,
        K=intrinsics.K,
        pose=frame.pose,
        depth=depth,
    )


def read_png_frames(
    frames: Iterable[PlannedFrame],
    ref: SessionRef,
    *,
    intrinsics: Intrinsics | Rejection,
    jpeg_quality: int,
) -> Iterator[FrameRecord]:
    """Records of the frames of session (or chunk) ``ref`` in the given (time) order, index
    from ``ref.start`` (a chunk's position in its session).

    ``intrinsics`` is the session's K, validated once, or the rejection that applies to every
    frame (which are then not decoded at all).
    """
    session = ref.name
    for index, frame in enumerate(frames, start=ref.start):
        if isinstance(intrinsics, Rejection):
            yield rejected_record(
                source_path=str(frame.path),
                session=session,
                index=index,
                timestamp_s=frame.timestamp_s,
                rejection=intrinsics,
            )
        else:
            yield read_png_frame(
                frame,
                session=session,
                index=index,
                intrinsics=intrinsics,
                jpeg_quality=jpeg_quality,
            )


def chunk_of(planned: Sequence[Item], ref: SessionRef) -> Sequence[Item]:
    """The part of a session's planned frames that ``ref`` (maybe a chunk) covers."""
    return planned[ref.start : ref.stop]
