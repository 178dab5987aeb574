"""Ingest of one session: checks, dedup, snippets, shards and the manifest rows.

Everything a Ray task does for one session, as a pure function of the session's frames and
the options, so it is testable without Ray and reruns give identical output. Every input
frame leaves as exactly one manifest row with its fate:

- ``rejected`` (with a named reason): unusable by itself (adapter), its timestamp goes
  backwards or repeats, its size differs from the session's, its JPEG is broken, or the
  session has fewer than 3 usable frames;
- ``redundant``: the payload-size rule (and, when enabled, the thumbnail check) says nothing
  changed since the last kept frame; the reason column says which rule decided;
- ``kept``: stored in the shards, as the target of a sample (``shard``/``key`` set) or only as
  a context (at the ends of the session or next to a time gap).
"""

from __future__ import annotations

import dataclasses
import hashlib
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from ingest.dedup import DEFAULT_PREFILTER_THRESHOLD, DEFAULT_THUMB_THRESHOLD, dedup, thumbnail
from ingest.images import resize_jpeg
from ingest.jpeg import JpegError, jpeg_payload_size
from ingest.records import (
    REASON_BAD_TIMESTAMP,
    REASON_DUPLICATE_TIMESTAMP,
    REASON_MIXED_RESOLUTION,
    REASON_TOO_FEW_FRAMES,
    FrameRecord,
    unit_name,
)
from ingest.schema import FATE_KEPT, FATE_REDUNDANT, FATE_REJECTED, ShardSample, sample_key
from ingest.shards import (
    DEFAULT_MAX_BYTES_PER_SHARD,
    DEFAULT_MAX_SAMPLES_PER_SHARD,
    ShardInfo,
    write_session_shards,
)
from ingest.snippets import build_snippets

MIN_FRAMES_PER_SESSION = 3  # one (t-1, t, t+1) snippet


@dataclass(frozen=True)
class IngestOptions:
    """How sessions are ingested. The defaults are the job's (its flags default to them)."""

    # Payload-size dedup: relative difference below which a frame may repeat. The default is
    # the pre-filter under the thumbnail check; use DEFAULT_REL_THRESHOLD for the paper's
    # rule alone (thumbnail_check=False).
    rel_threshold: float = DEFAULT_PREFILTER_THRESHOLD
    thumbnail_check: bool = True  # also require an unchanged 1/8 thumbnail (ingest.dedup.dedup)
    thumb_threshold: float = DEFAULT_THUMB_THRESHOLD  # changed-pixel fraction: unchanged below
    max_gap_s: float = 0.5  # no snippet spans a gap longer than this between kept frames
    resize: tuple[int, int] | None = None  # (width, height) to store; None passes JPEGs through
    jpeg_quality: int = 95  # for encoding PNG/video frames and resized frames
    max_samples_per_shard: int = DEFAULT_MAX_SAMPLES_PER_SHARD
    max_bytes_per_shard: int = DEFAULT_MAX_BYTES_PER_SHARD
    val_fraction: float = 0.1  # share of sessions (not frames) in the validation split
    val_sessions: tuple[str, ...] = ()  # sessions always in the validation split (held out)
    # Sessions longer than this are ingested in chunks (ingest.sources.chunk_session); 0: never.
    # 1000 frames = 100 s at 10 Hz, ~400 MB of full-resolution fleet JPEGs in one task.
    chunk_frames: int = 1000
    # Train-split snippets at each of these strides (ingest.snippets; 1 first: the paper's
    # (t-1, t, t+1)); the val split keeps stride 1 for validation's chained trajectories.
    snippet_strides: tuple[int, ...] = (1,)

    def __post_init__(self) -> None:
        strides = self.snippet_strides
        if not strides or strides[0] != 1 or len(set(strides)) != len(strides) or min(strides) < 1:
            raise ValueError(
                f"snippet_strides must start with 1 and hold distinct strides >= 1, got {strides}"
            )


@dataclass(frozen=True)
class SessionResult:
    """What ingesting one session produced."""

    session: str
    split: str
    rows: list[dict[str, Any]]  # manifest rows, one per input frame, in frame order
    shards: list[ShardInfo]
    chunk: int | None = None  # which chunk of the session, None for a whole session

    @property
    def unit(self) -> str:
        return unit_name(self.session, self.chunk)

    def count(self, fate: str) -> int:
        return sum(row["fate"] == fate for row in self.rows)

    @property
    def num_samples(self) -> int:
        return sum(shard.num_samples for shard in self.shards)


def assign_split(session: str, val_fraction: float, val_sessions: tuple[str, ...] = ()) -> str:
    """Deterministic split of a whole session: the same name always lands in the same split.

    Sessions named in ``val_sessions`` are always "val" (a chosen held-out set, e.g. test
    drives); the others hash into "val" with probability ``val_fraction``.
    """
    if session in val_sessions:
        return "val"
    digest = hashlib.sha256(session.encode()).digest()
    position = int.from_bytes(digest[:8], "big") / 2**64  # uniform in [0, 1)
    return "val" if position < val_fraction else "train"


def _reject(frame: FrameRecord, reason: str, detail: str) -> FrameRecord:
    return dataclasses.replace(frame, rejected=reason, detail=detail, jpeg=None)


def check_frames(
    frames: Sequence[FrameRecord], *, decode_thumbnails: bool = False
) -> tuple[list[FrameRecord], np.ndarray, dict[int, np.ndarray]]:
    """Session-level checks: JPEG integrity, timestamps, resolution, session length.

    With ``decode_thumbnails`` every usable frame is also decoded at 1/8 scale (for the
    thumbnail dedup check), which rejects JPEGs that parse but do not decode.

    Returns:
        The frames with rejections applied, the (F,) int64 JPEG payload sizes (-1 where
        rejected), and the (h, w) uint8 thumbnails of the usable frames by position.
    """
    checked: list[FrameRecord] = []
    sizes = np.full(len(frames), -1, np.int64)
    thumbnails: dict[int, np.ndarray] = {}
    last_time: float | None = None
    reference_size: tuple[int | None, int | None] | None = None
    for i, frame in enumerate(frames):
        if frame.rejected is None:
            try:
                sizes[i] = jpeg_payload_size(frame.jpeg or b"")
                if decode_thumbnails:
                    thumbnails[i] = thumbnail(frame.jpeg or b"")
            except JpegError as error:
                frame = _reject(frame, error.reason, f"{frame.source_path}: {error}")
        if frame.rejected is None and frame.timestamp_s is not None and last_time is not None:
            if frame.timestamp_s == last_time:
                frame = _reject(
                    frame,
                    REASON_DUPLICATE_TIMESTAMP,
                    f"{frame.source_path}: timestamp {frame.timestamp_s} repeats",
                )
            elif frame.timestamp_s < last_time:
                frame = _reject(
                    frame,
                    REASON_BAD_TIMESTAMP,
                    f"{frame.source_path}: timestamp {frame.timestamp_s} < "
                    f"{last_time} of an earlier frame",
                )
        if frame.rejected is None:
            size = (frame.width, frame.height)
            if reference_size is None:
                reference_size = size
            elif size != reference_size:
                frame = _reject(
                    frame,
                    REASON_MIXED_RESOLUTION,
                    f"{frame.source_path}: {size[0]}x{size[1]}, the session is "
                    f"{reference_size[0]}x{reference_size[1]}",
                )
        if frame.rejected is None:
            last_time = frame.timestamp_s
        else:
            sizes[i] = -1
            thumbnails.pop(i, None)
        checked.append(frame)
    usable = [i for i, f in enumerate(checked) if f.rejected is None]
    if len(usable) < MIN_FRAMES_PER_SESSION:
        for i in usable:
            checked[i] = _reject(
                checked[i],
                REASON_TOO_FEW_FRAMES,
                f"session {checked[i].session} has {len(usable)} usable frames in "
                f"frames {checked[0].index}-{checked[-1].index}, a snippet needs "
                f"{MIN_FRAMES_PER_SESSION}",
            )
            sizes[i] = -1
            thumbnails.pop(i, None)
    return checked, sizes, thumbnails


def _stored_frame(
    frame: FrameRecord, options: IngestOptions
) -> tuple[bytes, np.ndarray, int, int, np.ndarray | None]:
    """JPEG, K, width, height and GT depth of a kept frame as the shards store it."""
    assert frame.jpeg is not None and frame.K is not None
    depth = frame.depth
    if options.resize is None:
        return frame.jpeg, frame.K, int(frame.width or 0), int(frame.height or 0), depth
    width, height = options.resize
    jpeg, K = resize_jpeg(frame.jpeg, frame.K, (width, height), quality=options.jpeg_quality)
    if depth is not None:
        # Nearest neighbour: interpolating across depth edges would invent depths.
        depth = cv2.resize(depth, (width, height), interpolation=cv2.INTER_NEAREST)
    return jpeg, K, width, height, depth


def ingest_session(
    frames: Sequence[FrameRecord],
    *,
    source: str,
    root: str,
    options: IngestOptions,
    chunk: int | None = None,
) -> SessionResult:
    """Check, dedup, snippet and shard one session's frames (time order, one session), or
    those of one ``chunk`` of it (see ``ingest.sources``: a chunk is ingested as a session)."""
    if not frames:
        raise ValueError("a session needs at least one frame record")
    session = frames[0].session
    split = assign_split(session, options.val_fraction, options.val_sessions)
    checked, sizes, thumbnails = check_frames(frames, decode_thumbnails=options.thumbnail_check)
    usable = np.flatnonzero(sizes >= 0)
    keep = np.zeros(len(checked), bool)
    dedup_reasons: dict[int, str | None] = {}
    if len(usable):
        decided = dedup(
            sizes[usable],
            [thumbnails[i] for i in usable] if options.thumbnail_check else None,
            rel_threshold=options.rel_threshold,
            thumb_threshold=options.thumb_threshold,
        )
        keep[usable] = decided.keep
        dedup_reasons = dict(zip(usable.tolist(), decided.reasons, strict=True))
    times = np.array([f.timestamp_s if f.timestamp_s is not None else np.nan for f in checked])
    # Every stride in the train split; validation chains consecutive frames, so val keeps 1.
    strides = options.snippet_strides if split == "train" else (1,)
    snippets = [  # (stride, (S, 3) indices)
        (stride, build_snippets(times, keep, max_gap_s=options.max_gap_s, stride=stride))
        for stride in strides
    ]

    stored: dict[int, tuple[bytes, np.ndarray, int, int, np.ndarray | None]] = {}

    def frame_data(i: int) -> tuple[bytes, np.ndarray, int, int, np.ndarray | None]:
        if i not in stored:  # each kept frame is stored in up to 3 samples; resize it once
            stored[i] = _stored_frame(checked[i], options)
        return stored[i]

    def samples():
        for stride, rows in snippets:
            yield from stride_samples(stride, rows)

    def stride_samples(stride: int, rows: np.ndarray):
        for prev, cur, nxt in rows:
            parts = [frame_data(int(i)) for i in (prev, cur, nxt)]
            poses = [checked[int(i)].pose for i in (prev, cur, nxt)]
            yield ShardSample(
                session=session,
                frame_indices=tuple(checked[int(i)].index for i in (prev, cur, nxt)),
                timestamps_s=tuple(float(times[int(i)]) for i in (prev, cur, nxt)),
                jpegs=tuple(p[0] for p in parts),
                width=parts[1][2],
                height=parts[1][3],
                K=parts[1][1],
                source=source,
                poses=np.stack(poses) if all(p is not None for p in poses) else None,
                depth=parts[1][4],
                stride=stride,
            )

    shards = write_session_shards(
        samples(),
        root=root,
        split=split,
        session=unit_name(session, chunk),
        max_samples=options.max_samples_per_shard,
        max_bytes=options.max_bytes_per_shard,
    )
    where = {key: shard.name for shard in shards for key in shard.keys}
    # A frame's manifest row names its stride-1 sample (the paper's snippet; the first).
    targets = {
        int(cur): sample_key(session, checked[int(cur)].index) for _, cur, _ in snippets[0][1]
    }
    rows = []
    for i, frame in enumerate(checked):
        fate = (
            FATE_REJECTED
            if frame.rejected is not None
            else FATE_KEPT
            if keep[i]
            else FATE_REDUNDANT
        )
        key = targets.get(i)
        rows.append(
            {
                "source_path": frame.source_path,
                "session": session,
                "index": frame.index,
                "timestamp_s": frame.timestamp_s,
                "payload_bytes": int(sizes[i]) if sizes[i] >= 0 else None,
                "fate": fate,
                "reason": frame.rejected if fate == FATE_REJECTED else dedup_reasons.get(i),
                "detail": frame.detail if fate == FATE_REJECTED else None,
                "split": split,
                "shard": where.get(key) if key else None,
                "key": key,
            }
        )
    return SessionResult(session=session, split=split, rows=rows, shards=shards, chunk=chunk)
