"""Video sessions: ``<root>/<session>/video.mp4`` (any one video file), one session per folder.

The same folder layout as ``sessions`` with one video file instead of ``images/``:

- Frames: decoded in stream order with ``cv2.VideoCapture`` (FFmpeg), converted to RGB and
  encoded once with ``encode_jpeg``; ``source_path`` is ``<video>#frame=<n>``. A video OpenCV
  cannot open, or that yields no frame, is one rejected record (index 0, ``REASON_UNREADABLE``)
  so the manifest still lists it. When the ground truth lists frames beyond the last decoded
  one, each of them is a ``REASON_TRUNCATED`` record (a video cut short).
- Timestamps: the ground truth's ``timestamp_ns`` of frame n, else ``n / fps`` of the
  container, else None.
- Intrinsics and ground truth: ``intrinsics.json`` and ``ground_truth.jsonl`` as in
  ``sessions``, rows matched to frames by ``frame`` (0-based).
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np

from ingest.jpeg import encode_jpeg
from ingest.records import REASON_TRUNCATED, REASON_UNREADABLE, FrameRecord, SessionRef
from ingest.sources.common import (
    Intrinsics,
    Rejection,
    SourceError,
    no_sessions_error,
    numbered_files,
    rejected_record,
    require_folder,
    seconds_from_ns,
    subfolders,
)
from ingest.sources.sessions import (
    GROUND_TRUTH_FILE,
    INTRINSICS_FILE,
    GroundTruth,
    read_ground_truth,
    read_intrinsics_json,
)

NAME = "video"
EXPECTED = "<root>/<session>/video.mp4 (one video file per folder) with intrinsics.json"
VIDEO_SUFFIXES = (".mp4", ".m4v", ".mov", ".avi", ".mkv")


def list_sessions(root: str | Path) -> list[SessionRef]:
    """One session per subfolder holding a video file, named by the folder, sorted.

    Raises:
        SourceError: a folder with several videos (whose ground truth would be ambiguous), or
            no session at all.
    """
    root = require_folder(root, NAME, EXPECTED)
    refs = []
    for folder in subfolders(root):
        videos = numbered_files(folder, VIDEO_SUFFIXES)
        if len(videos) > 1:
            names = ", ".join(v.name for v in videos)
            raise SourceError(f"{folder}: one video per session folder expected, found {names}")
        if videos:
            refs.append(SessionRef(source=NAME, name=folder.name, location=str(videos[0])))
    if not refs:
        raise no_sessions_error(root, NAME, EXPECTED)
    return refs


def _decoded_frames(capture: cv2.VideoCapture) -> Iterator[np.ndarray]:
    """(H, W, 3) uint8 RGB frames until the stream ends or stops decoding."""
    while True:
        try:
            ok, bgr = capture.read()
        except cv2.error:
            return  # a corrupt packet ends the stream; later GT frames become truncated
        if not ok or bgr is None or bgr.ndim != 3:
            return
        yield cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def _timestamp(n: int, truth: GroundTruth | None, fps: float) -> float | None:
    if truth is not None and truth.timestamp_ns is not None:
        return seconds_from_ns(truth.timestamp_ns)
    return n / fps if math.isfinite(fps) and fps > 0 else None


def _frame_record(
    rgb: np.ndarray,
    *,
    source_path: str,
    session: str,
    index: int,
    timestamp_s: float | None,
    truth: GroundTruth | None,
    camera: Intrinsics | Rejection,
    jpeg_quality: int,
) -> FrameRecord:
    """The record of decoded frame ``index``: JPEG-encoded, or rejected for its intrinsics."""
    height, width = rgb.shape[:2]
    try:
        if isinstance(camera, Rejection):
            raise camera
        camera.check_size(source_path, width, height)
    except Rejection as rejection:
        return rejected_record(
            source_path=source_path,
            session=session,
            index=index,
            timestamp_s=timestamp_s,
            rejection=rejection,
        )
    return FrameRecord(
        source_path=source_path,
        session=session,
        index=index,
        timestamp_s=timestamp_s,
        jpeg=encode_jpeg(rgb, jpeg_quality),
        width=width,
        height=height,
        K=camera.K,
        pose=truth.pose if truth is not None else None,
        moved=truth.moved if truth is not None else None,
    )


def _unreadable(path: Path, session: str, problem: str) -> FrameRecord:
    return rejected_record(
        source_path=str(path),
        session=session,
        index=0,
        timestamp_s=None,
        rejection=Rejection(REASON_UNREADABLE, f"{path}: {problem}"),
    )


def read_session(ref: SessionRef, *, jpeg_quality: int) -> Iterator[FrameRecord]:
    """The video's frames in stream order (see the module docstring for the rejections)."""
    if ref.chunk is not None:
        raise ValueError(f"{ref.location}: videos are read whole (count_frames is None)")
    path = Path(ref.location)
    try:
        camera: Intrinsics | Rejection = read_intrinsics_json(path.parent / INTRINSICS_FILE)
    except Rejection as rejection:
        camera = rejection
    truth = {
        row.frame: row
        for row in read_ground_truth(path.parent / GROUND_TRUTH_FILE)
        if row.frame is not None
    }
    capture = cv2.VideoCapture(str(path))
    try:
        if not capture.isOpened():
            yield _unreadable(path, ref.name, "OpenCV cannot open this video")
            return
        fps = capture.get(cv2.CAP_PROP_FPS)
        decoded = 0
        for n, rgb in enumerate(_decoded_frames(capture)):
            yield _frame_record(
                rgb,
                source_path=f"{path}#frame={n}",
                session=ref.name,
                index=n,
                timestamp_s=_timestamp(n, truth.get(n), fps),
                truth=truth.get(n),
                camera=camera,
                jpeg_quality=jpeg_quality,
            )
            decoded = n + 1
        if decoded == 0:
            yield _unreadable(path, ref.name, "the video has no decodable frame")
            return
        for index, n in enumerate(sorted(f for f in truth if f >= decoded), start=decoded):
            yield rejected_record(
                source_path=f"{path}#frame={n}",
                session=ref.name,
                index=index,
                timestamp_s=_timestamp(n, truth[n], fps),
                rejection=Rejection(
                    REASON_TRUNCATED,
                    f"{path}: frame {n} is in {GROUND_TRUTH_FILE}, the video ends after "
                    f"{decoded} frames",
                ),
            )
    finally:
        capture.release()


def count_frames(ref: SessionRef) -> None:
    """None: a video's frame count is known only by decoding it (containers' counts are
    estimates), and a chunk could only start by decoding every frame before it, so a video
    is one unit however long."""
    del ref
    return None
