"""Fleet drive sessions: ``<root>/<session>/images/<timestamp_ns>.jpg``, one session per folder.

The layout of raw fleet logs (``ingest.synthetic``'s ``sessions`` writer follows it):

- Frames: JPEG files (``.jpg`` / ``.jpeg``, any case) in ``images/``. Their bytes pass through
  untouched: no pixel is decoded. The headers are walked and the end checked for EOI
  (``inspect_jpeg(search_scans=False)``), so that a file cut short anywhere is rejected here,
  with the file named, rather than as a bad sample later.
- Timestamps: the file name is the capture time in integer **nanoseconds** since the POSIX
  epoch (``1893456000100000000.jpg``); frames are in that order. For a name that is not an
  integer, the ground truth's ``timestamp_ns`` of the image, else None.
- Intrinsics: ``intrinsics.json``: ``fx, fy, cx, cy`` in pixels (or a 3x3 ``K``), plus
  optional ``width, height`` of the images they describe (a frame of another size is
  rejected: its K would be wrong). ``distortion`` is not applied: images are taken as pinhole.
- Ground truth (optional): ``ground_truth.jsonl``, one JSON object per frame with
  ``timestamp_ns``, ``image`` (``images/<name>``; video sessions use ``frame`` instead),
  ``T_world_cam`` (12 row-major numbers of the camera-to-world 3x4) and ``moved`` (the pose
  differs from the previous frame's; null for the first frame). Rows are matched to frames by
  ``image``, else by ``timestamp_ns``.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TypeVar

import numpy as np

from ingest import jpeg
from ingest.records import (
    REASON_BAD_INTRINSICS,
    REASON_EMPTY_FILE,
    REASON_NO_INTRINSICS,
    REASON_NOT_AN_IMAGE,
    REASON_TRUNCATED,
    REASON_UNREADABLE,
    FrameRecord,
    SessionRef,
)
from ingest.sources.common import (
    Intrinsics,
    K_from_values,
    Rejection,
    SourceError,
    chunk_of,
    frame_number,
    has_frame_file,
    no_sessions_error,
    numbered_files,
    pose_from_row,
    read_file_bytes,
    rejected_record,
    require_folder,
    seconds_from_ns,
    subfolders,
    text_lines,
    validated_K,
)

NAME = "sessions"
EXPECTED = "<root>/<session>/images/<timestamp_ns>.jpg with <session>/intrinsics.json"
IMAGES_DIR = "images"
INTRINSICS_FILE = "intrinsics.json"
GROUND_TRUTH_FILE = "ground_truth.jsonl"
JPEG_SUFFIXES = (".jpg", ".jpeg")
INTRINSIC_FIELDS = ("fx", "fy", "cx", "cy")
# The JPEG module's reasons, as manifest reasons; structural damage (bad markers or segments,
# no scan) makes the file unreadable.
JPEG_REASONS = {
    jpeg.REASON_EMPTY: REASON_EMPTY_FILE,
    jpeg.REASON_NOT_JPEG: REASON_NOT_AN_IMAGE,
    jpeg.REASON_TRUNCATED: REASON_TRUNCATED,
}

Value = TypeVar("Value")


@dataclass(frozen=True)
class GroundTruth:
    """One ``ground_truth.jsonl`` row.

    Attributes:
        pose: (4, 4) float64 ``T_world_cam``, None if the row has none.
        moved: moved since the previous frame (None: unknown, or the first frame).
        timestamp_ns: capture time, None if the row has none.
        image: image path relative to the session folder (sessions layout).
        frame: frame number in the video (video layout).
    """

    pose: np.ndarray | None
    moved: bool | None
    timestamp_ns: int | None
    image: str | None
    frame: int | None


def list_sessions(root: str | Path) -> list[SessionRef]:
    """One session per subfolder whose ``images/`` holds a JPEG, named by the folder, sorted."""
    root = require_folder(root, NAME, EXPECTED)
    refs = [
        SessionRef(source=NAME, name=folder.name, location=str(folder))
        for folder in subfolders(root)
        if has_frame_file(folder / IMAGES_DIR, JPEG_SUFFIXES)
    ]
    if not refs:
        raise no_sessions_error(root, NAME, EXPECTED)
    return refs


def _intrinsics_K(data: dict, path: Path) -> np.ndarray:
    """(3, 3) K from ``fx, fy, cx, cy`` or from a ``K`` matrix (unvalidated)."""
    try:
        if all(field in data for field in INTRINSIC_FIELDS):
            return K_from_values(*(float(data[field]) for field in INTRINSIC_FIELDS))
        if "K" in data:
            return np.array(data["K"], dtype=np.float64)
    except (TypeError, ValueError):
        pass
    raise Rejection(
        REASON_BAD_INTRINSICS, f"{path}: needs numbers {', '.join(INTRINSIC_FIELDS)} or a 3x3 K"
    )


def _image_size(data: dict, path: Path) -> tuple[int | None, int | None]:
    """The optional ``width, height`` the intrinsics are for."""
    if "width" not in data and "height" not in data:
        return None, None
    width, height = data.get("width"), data.get("height")
    for value in (width, height):
        if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
            raise Rejection(
                REASON_BAD_INTRINSICS,
                f"{path}: width and height must be positive integers, got {width}, {height}",
            )
    return width, height


def read_intrinsics_json(path: Path) -> Intrinsics:
    """A session's validated intrinsics, or raise the rejection for all its frames."""
    if not path.is_file():
        raise Rejection(REASON_NO_INTRINSICS, f"{path}: missing")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise Rejection(REASON_BAD_INTRINSICS, f"{path}: unreadable: {error}") from None
    if not isinstance(data, dict):
        raise Rejection(REASON_BAD_INTRINSICS, f"{path}: not a JSON object")
    K = validated_K(_intrinsics_K(data, path), str(path))
    width, height = _image_size(data, path)
    return Intrinsics(K=K, source_file=str(path), width=width, height=height)


def _optional(row: dict, field: str, kind: type[Value], where: str) -> Value | None:
    """``row[field]`` if present and not null, checked to be a ``kind`` (bool is no int)."""
    value = row.get(field)
    if value is None:
        return None
    if not isinstance(value, kind) or (kind is int and isinstance(value, bool)):
        raise SourceError(f"{where}: {field} must be {kind.__name__} or null, got {value!r}")
    return value


def _ground_truth_row(row: object, where: str) -> GroundTruth:
    if not isinstance(row, dict):
        raise SourceError(f"{where}: not a JSON object")
    values = _optional(row, "T_world_cam", list, where)
    return GroundTruth(
        pose=None if values is None else pose_from_row(values, where),
        moved=_optional(row, "moved", bool, where),
        timestamp_ns=_optional(row, "timestamp_ns", int, where),
        image=_optional(row, "image", str, where),
        frame=_optional(row, "frame", int, where),
    )


def read_ground_truth(path: Path) -> list[GroundTruth]:
    """The rows of a ``ground_truth.jsonl`` ([] if absent).

    Raises:
        SourceError: a line that is not a JSON object of the documented fields (file:line).
    """
    if not path.is_file():
        return []
    rows = []
    for where, line in text_lines(path):
        try:
            row = json.loads(line)
        except json.JSONDecodeError as error:
            raise SourceError(f"{where}: not JSON: {error}") from None
        rows.append(_ground_truth_row(row, where))
    return rows


def _planned_frames(folder: Path) -> list[tuple[int | None, Path, GroundTruth | None]]:
    """(timestamp ns, file, ground truth) of each JPEG in ``images/``, in time order."""
    truth = read_ground_truth(folder / GROUND_TRUTH_FILE)
    by_image = {row.image: row for row in truth if row.image is not None}
    by_time = {row.timestamp_ns: row for row in truth if row.timestamp_ns is not None}
    planned = []
    for path in numbered_files(folder / IMAGES_DIR, JPEG_SUFFIXES):
        name_ns = frame_number(path)
        row = by_image.get(f"{IMAGES_DIR}/{path.name}") or by_time.get(name_ns)
        ns = name_ns if name_ns is not None else row.timestamp_ns if row is not None else None
        planned.append((ns, path, row))
    return sorted(planned, key=lambda p: (p[0] is None, p[0] or 0, p[1].name))


def read_jpeg_frame(
    path: Path,
    *,
    session: str,
    index: int,
    timestamp_s: float | None,
    truth: GroundTruth | None,
    intrinsics: Intrinsics,
) -> FrameRecord:
    """One frame whose file bytes are the stored JPEG; size read from its frame header."""
    try:
        data = read_file_bytes(path)
        try:
            info = jpeg.inspect_jpeg(data, search_scans=False)
        except jpeg.JpegError as error:
            reason = JPEG_REASONS.get(error.reason, REASON_UNREADABLE)
            raise Rejection(reason, f"{path}: {error}") from None
        intrinsics.check_size(str(path), info.width, info.height)
    except Rejection as rejection:
        return rejected_record(
            source_path=str(path),
            session=session,
            index=index,
            timestamp_s=timestamp_s,
            rejection=rejection,
        )
    return FrameRecord(
        source_path=str(path),
        session=session,
        index=index,
        timestamp_s=timestamp_s,
        jpeg=data,
        width=info.width,
        height=info.height,
        K=intrinsics.K,
        pose=truth.pose if truth is not None else None,
        moved=truth.moved if truth is not None else None,
    )


def read_session(ref: SessionRef, *, jpeg_quality: int) -> Iterator[FrameRecord]:
    """The session's frames in timestamp order; ``jpeg_quality`` is unused (pass-through)."""
    del jpeg_quality  # JPEG bytes pass through untouched
    folder = Path(ref.location)
    try:
        camera: Intrinsics | Rejection = read_intrinsics_json(folder / INTRINSICS_FILE)
    except Rejection as rejection:
        camera = rejection
    planned = chunk_of(_planned_frames(folder), ref)
    for index, (ns, path, truth) in enumerate(planned, start=ref.start):
        timestamp_s = seconds_from_ns(ns) if ns is not None else None
        if isinstance(camera, Rejection):
            yield rejected_record(
                source_path=str(path),
                session=ref.name,
                index=index,
                timestamp_s=timestamp_s,
                rejection=camera,
            )
        else:
            yield read_jpeg_frame(
                path,
                session=ref.name,
                index=index,
                timestamp_s=timestamp_s,
                truth=truth,
                intrinsics=camera,
            )


def count_frames(ref: SessionRef) -> int:
    """Frames of the session (its JPEG files), without reading them."""
    return len(numbered_files(Path(ref.location) / IMAGES_DIR, JPEG_SUFFIXES))
