"""Training snippets ``(t-k, t, t+k)`` of one session, built after dedup.

The pose network sees a target frame and its two neighbours (paper section 3). Neighbours are
*kept* frames ``k`` kept frames away (the stride; the paper's snippets have ``k = 1``), so a
snippet over a stop spans the stop instead of repeating a standing frame, and never spans a
time gap longer than ``max_gap_s`` between two kept frames (a dropped-out logger, a cut in the
recording), across which the motion between frames is unknown. One call handles one session,
so no snippet can mix two sessions.

Snippets at more than one stride (``ingest.session.IngestOptions.snippet_strides``) make the
first image of a pose pair come with steps of different lengths, so that only the second
image tells which: a pose net can then no longer read the step off one image.
"""

from __future__ import annotations

import numpy as np


def build_snippets(
    timestamps_s: np.ndarray, keep: np.ndarray, *, max_gap_s: float, stride: int = 1
) -> np.ndarray:
    """(S, 3) int64 frame indices ``(prev, cur, next)`` of every snippet of one session.

    Args:
        timestamps_s: (N,) frame times in seconds, in frame order; NaN where unknown, which
            skips the gap test for the two intervals touching that frame (the frames count as
            contiguous, as for a source without timestamps).
        keep: (N,) bool, the frames left after dedup and rejections.
        max_gap_s: the longest allowed time between two consecutive kept frames of the
            snippet's span (> 0).
        stride: the neighbours are the kept frames ``stride`` kept frames before and after.

    Returns:
        Indices into the session's N frames, one row per kept frame that has a kept frame
        ``stride`` kept frames away on each side with no gap above ``max_gap_s`` in between,
        in time order; shape (0, 3) when there is none.
    """
    times = np.asarray(timestamps_s, np.float64)
    keep = np.asarray(keep, bool)
    if times.ndim != 1 or times.shape != keep.shape:
        raise ValueError(f"timestamps {times.shape} and keep {keep.shape} must be equal (N,)")
    if not max_gap_s > 0:
        raise ValueError(f"max_gap_s must be > 0, got {max_gap_s}")
    if stride < 1:
        raise ValueError(f"stride must be >= 1, got {stride}")
    kept = np.flatnonzero(keep)  # (K,) indices of kept frames, time order
    if kept.size < 2 * stride + 1:
        return np.zeros((0, 3), np.int64)
    gaps = np.diff(times[kept])  # (K-1,) time from each kept frame to the next kept one
    if np.any(gaps < 0):
        raise ValueError("timestamps of kept frames must not decrease (one session, time order)")
    # NaN > x is False: an unknown time never breaks a snippet.
    broken = (gaps > max_gap_s).astype(np.int64)  # (K-1,) 1 where kept frames j, j+1 split
    # Snippet starting at kept frame j spans the 2 * stride intervals j .. j + 2 stride - 1.
    breaks = np.concatenate([[0], np.cumsum(broken)])  # (K,) breaks before kept frame j
    span = 2 * stride
    j = np.flatnonzero(breaks[span:] - breaks[:-span] == 0)  # (S,) unbroken spans
    return np.stack([kept[j], kept[j + stride], kept[j + span]], axis=1).astype(np.int64)
