"""Dropping redundant frames of a session: the paper's JPEG payload-size rule, plus a check.

The paper (CoRL 2019, section 4) filters "redundant sequential images by simply thresholding
on the difference of JPEG payload size". Per session, in time order, a frame is redundant when
its payload size differs from that of the last *kept* frame by less than a relative threshold
(comparing to the previous frame instead would let a slow creep drop every frame of it).

Payload size alone is a weak motion signal under sensor noise (BENCHMARKS.md, section
``dedup``): sizes of standing frames wander by up to ~1 % and those of moving frames often
change less. The optional second check looks at a 1/8-scale greyscale thumbnail (decoded from
the DC coefficients only, ~0.25 ms a frame at 320x320) and counts the fraction of its pixels
that changed by more than ``THUMB_LEVEL_DELTA`` grey levels since the last kept frame. A
counted fraction ignores sensor noise (averaged down 64x in a DC term) and most of a few cars
moving in front of a standing vehicle (a local change), which inflate a mean absolute
difference; ego-motion changes most of the image.

Combined rule (``dedup`` with thumbnails): a frame is redundant only when BOTH the payload
rule (at a loose pre-filter threshold) and the thumbnail rule say so. The thumbnail can only
turn a payload "redundant" into "kept", so the combined rule drops a subset of what the paper's
rule drops at the same threshold; frames whose size clearly changed are kept undecoded.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from ingest.jpeg import REASON_UNDECODABLE, JpegError

# Defaults, chosen from the calibration sweep in BENCHMARKS.md (``jobs/benchmark.py dedup``;
# 320x320 synthetic sessions at the default sensor noise). Calibrate per camera when in doubt.
DEFAULT_REL_THRESHOLD = 0.003  # paper rule alone: best F1 of "redundant" on the sweep
DEFAULT_PREFILTER_THRESHOLD = 0.02  # payload pre-filter under the thumbnail check: keeps recall
THUMB_LEVEL_DELTA = 2  # a thumbnail pixel changed when it moved by more than this many levels
DEFAULT_THUMB_THRESHOLD = 0.075  # redundant when fewer than this fraction of pixels changed

# A frame's fate, equal to ingest.schema.FATE_KEPT / FATE_REDUNDANT (a test pins it).
FATE_KEPT = "kept"
FATE_REDUNDANT = "redundant"
# Why: what decided each frame (the manifest stores the redundant ones' as its reason).
DECIDED_FIRST = "first_frame"
DECIDED_PAYLOAD_CHANGED = "payload_changed"
DECIDED_THUMBNAIL_CHANGED = "thumbnail_changed"
DECIDED_PAYLOAD_SAME = "payload_unchanged"
DECIDED_BOTH_SAME = "payload_and_thumbnail_unchanged"
KEPT_DECISIONS = frozenset({DECIDED_FIRST, DECIDED_PAYLOAD_CHANGED, DECIDED_THUMBNAIL_CHANGED})


@dataclass(frozen=True)
class DedupResult:
    """Per-frame outcome of deduplicating one session of N frames.

    Attributes:
        keep: (N,) bool, True for kept frames; frame 0 is always kept.
        reference: (N,) int64 index of the kept frame each frame was compared to (-1 for 0).
        rel_delta: (N,) float64 ``|size - size_ref| / max(size_ref, 1)`` (NaN for frame 0).
        thumb_changed: (N,) float64 changed-pixel fraction of the thumbnail against the
            reference (NaN where it was not computed: frame 0, no thumbnails, or a frame the
            payload rule already kept).
        decisions: (N,) ``DECIDED_*`` strings, what decided each frame.
    """

    keep: np.ndarray
    reference: np.ndarray
    rel_delta: np.ndarray
    thumb_changed: np.ndarray
    decisions: tuple[str, ...]

    @property
    def fates(self) -> tuple[str, ...]:
        """(N,) ``"kept"`` or ``"redundant"`` (the manifest's fate column)."""
        return tuple(FATE_KEPT if k else FATE_REDUNDANT for k in self.keep)

    @property
    def reasons(self) -> tuple[str | None, ...]:
        """(N,) the decision of redundant frames, None for kept ones (the manifest's reason)."""
        return tuple(None if d in KEPT_DECISIONS else d for d in self.decisions)

    @property
    def keep_ratio(self) -> float:
        """Kept frames / all frames (1.0 for an empty session)."""
        return float(self.keep.mean()) if self.keep.size else 1.0


def _check_sizes(sizes: np.ndarray) -> np.ndarray:
    sizes = np.asarray(sizes)
    if sizes.ndim != 1:
        raise ValueError(f"sizes must be 1-D (one per frame), got shape {sizes.shape}")
    if sizes.size and sizes.min() < 0:
        raise ValueError("payload sizes must be >= 0")
    return sizes.astype(np.float64)


def _check_threshold(name: str, value: float) -> None:
    if not value >= 0:  # also rejects NaN
        raise ValueError(f"{name} must be >= 0, got {value}")


def payload_dedup(sizes: np.ndarray, *, rel_threshold: float) -> np.ndarray:
    """The paper's rule: (N,) bool keep mask from (N,) JPEG payload sizes in time order.

    Frame 0 is kept; frame k is redundant when ``|s_k - s_ref| < rel_threshold * s_ref``,
    ``ref`` being the last kept frame. ``rel_threshold = 0`` keeps every frame.
    """
    _check_threshold("rel_threshold", rel_threshold)
    values = _check_sizes(sizes).tolist()  # a Python loop over floats beats numpy scalars
    keep = [True] * len(values)
    if not values:
        return np.zeros(0, bool)
    ref = values[0]
    for k in range(1, len(values)):
        size = values[k]
        if abs(size - ref) < rel_threshold * ref:
            keep[k] = False
        else:
            ref = size
    return np.array(keep, bool)


def thumbnail(data: bytes) -> np.ndarray:
    """(ceil(H/8), ceil(W/8)) uint8 greyscale thumbnail of JPEG bytes, decoded at 1/8 scale.

    libjpeg's DCT scaling keeps only each 8x8 block's DC term at this scale, so it skips the
    inverse DCT: the cost is mostly entropy decoding.

    Raises:
        JpegError: ``undecodable`` when OpenCV cannot decode the bytes.
    """
    # Ignoring EXIF orientation skips parsing it, and every frame of a session is alike anyway.
    flags = cv2.IMREAD_REDUCED_GRAYSCALE_8 | cv2.IMREAD_IGNORE_ORIENTATION
    thumb = cv2.imdecode(np.frombuffer(data, np.uint8), flags)
    if thumb is None:
        raise JpegError(REASON_UNDECODABLE, "OpenCV could not decode the JPEG")
    return thumb


def changed_fraction(
    a: np.ndarray, b: np.ndarray, *, level_delta: int = THUMB_LEVEL_DELTA
) -> float:
    """Fraction of pixels of two (h, w) uint8 thumbnails differing by more than ``level_delta``."""
    if a.shape != b.shape:
        raise ValueError(f"thumbnails differ in shape: {a.shape} vs {b.shape}")
    diff = np.abs(a.astype(np.int16) - b.astype(np.int16))  # int16: uint8 would wrap
    return float(np.count_nonzero(diff > level_delta)) / diff.size


def dedup(
    sizes: np.ndarray,
    thumbnails: Sequence[np.ndarray] | None = None,
    *,
    rel_threshold: float,
    thumb_threshold: float = DEFAULT_THUMB_THRESHOLD,
    level_delta: int = THUMB_LEVEL_DELTA,
) -> DedupResult:
    """Deduplicate one session: the payload rule alone, or payload AND thumbnail.

    Args:
        sizes: (N,) JPEG payload sizes in time order (``ingest.jpeg.jpeg_payload_size``).
        thumbnails: None for the paper's rule alone; else N (h, w) uint8 thumbnails
            (``thumbnail``). Only the frames the payload rule calls redundant and their
            reference frames are indexed, so a lazy sequence decodes no more than those.
        rel_threshold: payload rule threshold; ``DEFAULT_REL_THRESHOLD`` alone,
            ``DEFAULT_PREFILTER_THRESHOLD`` under the thumbnail check.
        thumb_threshold: a candidate is redundant when its changed-pixel fraction against the
            last kept frame is below this.
        level_delta: grey levels a thumbnail pixel must move by to count as changed.

    Returns:
        The per-frame result; ``keep`` equals ``payload_dedup`` when ``thumbnails`` is None.
    """
    _check_threshold("rel_threshold", rel_threshold)
    _check_threshold("thumb_threshold", thumb_threshold)
    if level_delta < 0:
        raise ValueError(f"level_delta must be >= 0, got {level_delta}")
    values = _check_sizes(sizes).tolist()
    n = len(values)
    if thumbnails is not None and len(thumbnails) != n:
        raise ValueError(f"{len(thumbnails)} thumbnails for {n} frames")
    keep = np.ones(n, bool)
    reference = np.full(n, -1, np.int64)
    rel_delta = np.full(n, np.nan)
    thumb_changed = np.full(n, np.nan)
    decisions = [DECIDED_FIRST] * n
    ref = 0
    ref_thumb: np.ndarray | None = None  # thumbnail of frame ref, fetched when first needed
    for k in range(1, n):
        reference[k] = ref
        ref_size = values[ref]
        delta = abs(values[k] - ref_size)
        rel_delta[k] = delta / max(ref_size, 1.0)
        current: np.ndarray | None = None
        if not delta < rel_threshold * ref_size:  # the test of payload_dedup, bit for bit
            decision = DECIDED_PAYLOAD_CHANGED
        elif thumbnails is None:
            decision = DECIDED_PAYLOAD_SAME
        else:
            if ref_thumb is None:
                ref_thumb = thumbnails[ref]
            current = thumbnails[k]
            thumb_changed[k] = changed_fraction(current, ref_thumb, level_delta=level_delta)
            changed = thumb_changed[k] >= thumb_threshold
            decision = DECIDED_THUMBNAIL_CHANGED if changed else DECIDED_BOTH_SAME
        decisions[k] = decision
        if decision in KEPT_DECISIONS:
            ref, ref_thumb = k, current
        else:
            keep[k] = False
    return DedupResult(keep, reference, rel_delta, thumb_changed, tuple(decisions))


def precision_recall(keep: np.ndarray, redundant: np.ndarray) -> tuple[float, float, float]:
    """(precision, recall, F1) of "redundant" (= not kept) against ground truth.

    Args:
        keep: (N,) bool keep mask.
        redundant: (N,) bool ground truth "redundant" (e.g. the vehicle did not move).
            Precision is 1.0 when nothing is predicted redundant, recall 1.0 when nothing is.
    """
    predicted = ~np.asarray(keep, bool)
    truth = np.asarray(redundant, bool)
    hits = int(np.count_nonzero(predicted & truth))
    precision = hits / max(int(predicted.sum()), 1) if predicted.any() else 1.0
    recall = hits / max(int(truth.sum()), 1) if truth.any() else 1.0
    f1 = 2 * precision * recall / (precision + recall) if precision + recall else 0.0
    return precision, recall, f1
