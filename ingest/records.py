"""What source adapters produce: sessions to ingest and the frames read from them.

A source adapter (one module per source in ``ingest/sources/``) lists the sessions under an
input root cheaply (so a job can fan out one task per session before reading any pixels) and
then reads one session's frames in time order. Adapters never drop a frame: a frame they cannot
use comes back with ``rejected`` set to a named reason, so the manifest accounts for every
input frame. Session-level checks (mixed resolutions, timestamps, too few frames) happen after
reading, in one place for all sources.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ingest import jpeg

# Named rejection reasons (the manifest's ``reason`` column). Adapters use the frame-level
# ones; the session-level ones are set by the common checks after reading. A broken JPEG is
# rejected with its ``ingest.jpeg.JpegError.reason`` (one vocabulary for all JPEG problems);
# the first three names below are those reasons under the names adapters use.
REASON_EMPTY_FILE = jpeg.REASON_EMPTY
REASON_NOT_AN_IMAGE = jpeg.REASON_NOT_JPEG
REASON_TRUNCATED = jpeg.REASON_TRUNCATED
REASON_UNREADABLE = "unreadable"
REASON_NO_INTRINSICS = "missing_intrinsics"
REASON_BAD_INTRINSICS = "invalid_intrinsics"
REASON_MIXED_RESOLUTION = "mixed_resolution"
REASON_BAD_DEPTH = "invalid_depth"  # a GT depth map that does not decode or fit its image
REASON_BAD_TIMESTAMP = "non_monotonic_timestamp"
REASON_DUPLICATE_TIMESTAMP = "duplicate_timestamp"
REASON_TOO_FEW_FRAMES = "session_too_short"


@dataclass(frozen=True)
class SessionRef:
    """One session (drive, sequence, video) of a source, not yet read.

    Attributes:
        source: the source type (``"sessions"``, ``"kitti-odometry"``, ...).
        name: session name, unique within the input root.
        location: what the adapter needs to read it (a folder or a file path).
        chunk, start, stop: which part of the session (see ``unit``).
    """

    source: str
    name: str
    location: str
    # A chunk of a long session (``ingest.sources.chunk_session``): frames start..stop-1 of
    # it, ingested as a unit of their own. None / 0 / None: the whole session.
    chunk: int | None = None
    start: int = 0
    stop: int | None = None

    @property
    def unit(self) -> str:
        """Name of what one task ingests (``unit_name``)."""
        return unit_name(self.name, self.chunk)


def unit_name(session: str, chunk: int | None) -> str:
    """What one task ingests: the session, or ``<session>.c<chunk>`` (4 digits) for a chunk;
    it names the unit's shards and resume record."""
    return session if chunk is None else f"{session}.c{chunk:04d}"


@dataclass(frozen=True)
class FrameRecord:
    """One input frame, as an adapter read it.

    Attributes:
        source_path: the file the frame came from (``path#frame=N`` for video frames).
        session: session name.
        index: position in the session, time order, from 0.
        timestamp_s: seconds (any epoch, increasing within a session), None if unknown.
        jpeg: the frame's JPEG bytes as stored in shards: untouched for JPEG sources, encoded
            once for PNG and video sources. None when rejected.
        width, height: image size in pixels (None when rejected before it was known).
        K: (3, 3) float64 intrinsics at that size, None if the source gives none.
        pose: (4, 4) float64 ground-truth ``T_world_cam`` when the source has one.
        depth: (H, W) float32 ground-truth z-depth in metres (0 = no value) when available.
        moved: ground-truth "the vehicle moved since the previous frame" (None if unknown).
        rejected: a ``REASON_*`` string, or None for a usable frame.
        detail: human-readable detail of the rejection (the file and the problem).
    """

    source_path: str
    session: str
    index: int
    timestamp_s: float | None
    jpeg: bytes | None
    width: int | None
    height: int | None
    K: np.ndarray | None
    pose: np.ndarray | None = None
    depth: np.ndarray | None = None
    moved: bool | None = None
    rejected: str | None = None
    detail: str | None = None
