"""Source adapters: list the sessions of an input root cheaply, read one session's frames.

The ingest job calls::

    refs = list_sessions("kitti-odometry", "/data/kitti/dataset")   # sorted SessionRefs
    for ref in refs:                                                # one task per session
        frames = list(read_session(ref, jpeg_quality=95))           # FrameRecords, time order

``SOURCES`` maps the CLI names to one module per source, each with the same three functions
(``list_sessions(root)``, ``read_session(ref, *, jpeg_quality)``, ``count_frames(ref)``); its
docstring gives the layout, timestamp unit, intrinsics fields and ground truth it reads.

Long sessions are cut into chunks (``chunk_session``): consecutive frame ranges of about
``chunk_frames`` frames, each read and ingested as a unit of its own (its own task, record and
shards), so no task holds more than a chunk in memory and a long drive spreads over workers.
A chunk is treated like a session: dedup starts afresh at its first frame, no snippet spans
two chunks (the two frames at a boundary stay in the shards as contexts only), and the
session-level checks apply per chunk. Chunks are balanced (sizes differ by at most one
frame), so none is shorter than half of ``chunk_frames``. Listing reads folder
names only (no pixels, no per-frame files beyond a directory listing), so a job can fan out
before any heavy work; ``SessionRef`` holds plain strings, so it pickles into a task.

Adapters never drop a frame: an unusable one is a ``FrameRecord`` with ``rejected`` set to a
``REASON_*`` of ``ingest.records`` and a ``detail`` naming the file. Unusable intrinsics
(missing or invalid) are checked once per session and reject every frame of it; a frame of
another size than its intrinsics state is ``mixed_resolution``, unless no frame of the session
has that size (then the intrinsics are wrong: ``invalid_intrinsics`` for all). A root that
is not of the named source, an unknown source, or a corrupt ground-truth file raises
``SourceError`` (a ``ValueError``) naming the path and what was expected.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Protocol

from ingest.records import REASON_BAD_INTRINSICS, REASON_MIXED_RESOLUTION, FrameRecord, SessionRef
from ingest.sources import cityscapes, kitti_odometry, kitti_raw, sessions, video
from ingest.sources.common import SourceError

MIN_JPEG_QUALITY, MAX_JPEG_QUALITY = 1, 100
MIN_CHUNK_FRAMES = 6  # balanced chunks then hold >= 3 frames, one snippet


class SourceAdapter(Protocol):
    """What every module of ``SOURCES`` provides."""

    NAME: str
    EXPECTED: str  # the layout, as named in errors

    def list_sessions(self, root: str | Path) -> list[SessionRef]: ...

    def read_session(self, ref: SessionRef, *, jpeg_quality: int) -> Iterator[FrameRecord]: ...

    def count_frames(self, ref: SessionRef) -> int | None: ...  # None: not cheaply known


SOURCES: dict[str, SourceAdapter] = {
    module.NAME: module for module in (sessions, kitti_odometry, kitti_raw, cityscapes, video)
}


def adapter(source: str) -> SourceAdapter:
    """The adapter of a source name; raises ``SourceError`` listing the known ones."""
    if source not in SOURCES:
        raise SourceError(f"unknown source {source!r}; choose one of {', '.join(sorted(SOURCES))}")
    return SOURCES[source]


def list_sessions(source: str, root: str | Path) -> list[SessionRef]:
    """The sessions of ``source`` under ``root``, sorted by name (names unique in the root).

    Raises:
        SourceError: unknown source, or ``root`` is no folder of that source's layout.
    """
    return adapter(source).list_sessions(root)


def read_session(ref: SessionRef, *, jpeg_quality: int) -> Iterator[FrameRecord]:
    """One session's frames in time order, index from 0, every input frame exactly once.

    Args:
        ref: a session from ``list_sessions``.
        jpeg_quality: 1..100, for frames the adapter encodes (PNG and video sources); JPEG
            sources pass their bytes through and ignore it.

    Raises:
        SourceError: unknown source, or corrupt ground truth in the session.
        ValueError: ``jpeg_quality`` outside 1..100.
    """
    if not MIN_JPEG_QUALITY <= jpeg_quality <= MAX_JPEG_QUALITY:
        raise ValueError(
            f"jpeg_quality must be in {MIN_JPEG_QUALITY}..{MAX_JPEG_QUALITY}, got {jpeg_quality}"
        )
    frames = list(adapter(ref.source).read_session(ref, jpeg_quality=jpeg_quality))
    return iter(intrinsics_size_verdicts(frames))


def intrinsics_size_verdicts(frames: list[FrameRecord]) -> list[FrameRecord]:
    """Frames whose size differs from the one their intrinsics state come back from the
    adapters as ``mixed_resolution``. When no frame of the unit is usable, no frame had the
    stated size: the intrinsics, not the frames, are wrong, so those become
    ``invalid_intrinsics`` (same detail)."""
    if any(frame.rejected is None for frame in frames):
        return frames
    return [
        dataclasses.replace(frame, rejected=REASON_BAD_INTRINSICS)
        if frame.rejected == REASON_MIXED_RESOLUTION
        else frame
        for frame in frames
    ]


def check_chunk_frames(chunk_frames: int) -> None:
    """Raise ``ValueError`` unless ``chunk_frames`` is 0 (off) or at least ``MIN_CHUNK_FRAMES``."""
    if chunk_frames != 0 and chunk_frames < MIN_CHUNK_FRAMES:
        raise ValueError(
            f"chunk_frames must be 0 (off) or >= {MIN_CHUNK_FRAMES}, got {chunk_frames}"
        )


def chunk_session(ref: SessionRef, chunk_frames: int) -> list[SessionRef]:
    """``ref`` as balanced chunks of at most ``chunk_frames`` frames (``[ref]`` when it is no
    longer, when ``chunk_frames`` is 0, or when its adapter cannot count frames cheaply).

    Raises:
        ValueError: ``chunk_frames`` between 1 and ``MIN_CHUNK_FRAMES - 1``.
    """
    check_chunk_frames(chunk_frames)
    if chunk_frames == 0:
        return [ref]
    count = adapter(ref.source).count_frames(ref)
    if count is None or count <= chunk_frames:
        return [ref]
    parts = math.ceil(count / chunk_frames)
    bounds = [i * count // parts for i in range(parts + 1)]  # (parts + 1,) balanced edges
    return [
        dataclasses.replace(ref, chunk=i, start=bounds[i], stop=bounds[i + 1]) for i in range(parts)
    ]


def plan_units(refs: Sequence[SessionRef], chunk_frames: int) -> list[SessionRef]:
    """Every session of ``refs`` whole or as its chunks, in session then chunk order."""
    return [unit for ref in refs for unit in chunk_session(ref, chunk_frames)]


__all__ = [
    "SOURCES",
    "SourceAdapter",
    "SourceError",
    "adapter",
    "check_chunk_frames",
    "chunk_session",
    "list_sessions",
    "plan_units",
    "read_session",
]
