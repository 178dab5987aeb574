"""Training snippets ``(t-1, t, t+1)`` of one session, built after dedup.

The pose network sees a target frame and its two neighbours (paper section 3). Neighbours are
consecutive *kept* frames, so a snippet over a stop spans the stop instead of repeating a
standing frame, and never spans a time gap longer than ``max_gap_s`` (a dropped-out logger, a
cut in the recording), across which the motion between frames is unknown. One call handles
one session, so no snippet can mix two sessions.
"""

from __future__ import annotations

import numpy as np


def build_snippets(timestamps_s: np.ndarray, keep: np.ndarray, *, max_gap_s: float) -> np.ndarray:
    """(S, 3) int64 frame indices ``(prev, cur, next)`` of every snippet of one session.

    Args:
        timestamps_s: (N,) frame times in seconds, in frame order; NaN where unknown, which
            skips the gap test for the two intervals touching that frame (the frames count as
            contiguous, as for a source without timestamps).
        keep: (N,) bool, the frames left after dedup and rejections.
        max_gap_s: the longest allowed time between a frame and either neighbour (> 0).

    Returns:
        Indices into the session's N frames, one row per kept frame that has a kept frame on
        each side within ``max_gap_s``, in time order; shape (0, 3) when there is none.
    """
    times = np.asarray(timestamps_s, np.float64)
    keep = np.asarray(keep, bool)
    if times.ndim != 1 or times.shape != keep.shape:
        raise ValueError(f"timestamps {times.shape} and keep {keep.shape} must be equal (N,)")
    if not max_gap_s > 0:
        raise ValueError(f"max_gap_s must be > 0, got {max_gap_s}")
    kept = np.flatnonzero(keep)  # (K,) indices of kept frames, time order
    if kept.size < 3:
        return np.zeros((0, 3), np.int64)
    gaps = np.diff(times[kept])  # (K-1,) time from each kept frame to the next kept one
    if np.any(gaps < 0):
        raise ValueError("timestamps of kept frames must not decrease (one session, time order)")
    # NaN > x is False: an unknown time never breaks a snippet.
    joined = ~(gaps > max_gap_s)  # (K-1,) whether kept frames j and j+1 may be neighbours
    centre = joined[:-1] & joined[1:]  # (K-2,) kept frame j+1 has both neighbours
    j = np.flatnonzero(centre)
    return np.stack([kept[j], kept[j + 1], kept[j + 2]], axis=1).astype(np.int64)
