"""Snippets (t-1, t, t+1) after dedup: kept neighbours only, no long gaps, one session.

Expected index triples are worked out by hand from the listed times and keep masks; times
are multiples of 1/4 s (exact in binary) where a gap sits exactly at the limit.
"""

from __future__ import annotations

import numpy as np
import pytest

from ingest.snippets import build_snippets

DT_S = 0.1  # 10 Hz
MAX_GAP_S = 0.5


def _times(n: int) -> np.ndarray:
    return np.arange(n) * DT_S


def test_all_kept_gives_every_inner_frame_as_a_target() -> None:
    snippets = build_snippets(_times(5), np.ones(5, bool), max_gap_s=MAX_GAP_S)
    np.testing.assert_array_equal(snippets, [[0, 1, 2], [1, 2, 3], [2, 3, 4]])
    assert snippets.dtype == np.int64


def test_neighbours_skip_frames_removed_by_dedup() -> None:
    # Frames 2 and 3 are redundant: 1 and 4 become neighbours (0.3 s apart, within the limit).
    keep = np.array([True, True, False, False, True, True])
    snippets = build_snippets(_times(6), keep, max_gap_s=MAX_GAP_S)
    np.testing.assert_array_equal(snippets, [[0, 1, 4], [1, 4, 5]])
    assert not np.isin(snippets, [2, 3]).any()


def test_no_snippet_spans_a_time_gap() -> None:
    # A 1.3 s logger dropout between frames 2 and 3 splits the session in two runs of 3.
    times = np.array([0.0, 0.1, 0.2, 1.5, 1.6, 1.7])
    snippets = build_snippets(times, np.ones(6, bool), max_gap_s=MAX_GAP_S)
    np.testing.assert_array_equal(snippets, [[0, 1, 2], [3, 4, 5]])


def test_a_long_stop_removed_by_dedup_is_a_gap_too() -> None:
    # Standing from frame 3 to 12 (1 s): dedup keeps frame 3 only, so 3 and 13 are 1 s apart.
    keep = np.ones(16, bool)
    keep[4:13] = False
    snippets = build_snippets(_times(16), keep, max_gap_s=MAX_GAP_S)
    np.testing.assert_array_equal(snippets, [[0, 1, 2], [1, 2, 3], [13, 14, 15]])
    # With a limit above the stop, the snippet bridges it.
    bridged = build_snippets(_times(16), keep, max_gap_s=1.5)
    np.testing.assert_array_equal(bridged[2:4], [[2, 3, 13], [3, 13, 14]])


def test_a_gap_equal_to_the_limit_is_allowed() -> None:
    times = np.array([0.0, 0.25, 0.75, 1.5])  # gaps 0.25, 0.5, 0.75
    snippets = build_snippets(times, np.ones(4, bool), max_gap_s=0.5)
    np.testing.assert_array_equal(snippets, [[0, 1, 2]])


def test_fewer_than_three_kept_frames_give_no_snippet() -> None:
    for keep in ([], [True], [True, False, True], [False, False, False]):
        keep = np.array(keep, bool)
        snippets = build_snippets(_times(len(keep)), keep, max_gap_s=MAX_GAP_S)
        assert snippets.shape == (0, 3) and snippets.dtype == np.int64


def test_unknown_times_count_as_contiguous() -> None:
    times = np.full(4, np.nan)
    snippets = build_snippets(times, np.array([True, False, True, True]), max_gap_s=MAX_GAP_S)
    np.testing.assert_array_equal(snippets, [[0, 2, 3]])


def test_sessions_are_built_one_call_each_and_never_mixed() -> None:
    # Two sessions whose clocks overlap: each call sees one session, so every snippet's indices
    # stay inside it; concatenating sessions instead is caught when time runs backwards.
    first, second = _times(4), _times(3)
    a = build_snippets(first, np.ones(4, bool), max_gap_s=MAX_GAP_S)
    b = build_snippets(second, np.ones(3, bool), max_gap_s=MAX_GAP_S)
    np.testing.assert_array_equal(a, [[0, 1, 2], [1, 2, 3]])
    np.testing.assert_array_equal(b, [[0, 1, 2]])
    with pytest.raises(ValueError, match="decrease"):
        build_snippets(np.concatenate([first, second]), np.ones(7, bool), max_gap_s=MAX_GAP_S)


def test_bad_arguments_are_errors() -> None:
    with pytest.raises(ValueError, match="equal"):
        build_snippets(_times(4), np.ones(3, bool), max_gap_s=MAX_GAP_S)
    with pytest.raises(ValueError, match="max_gap_s"):
        build_snippets(_times(4), np.ones(4, bool), max_gap_s=0.0)


def test_stride_two_takes_the_kept_frames_two_apart() -> None:
    # Kept frames 0, 1, 3, 4, 5, 6 (2 is redundant): stride 2 pairs a target with the kept
    # frames two kept frames away, worked out by hand.
    keep = np.array([True, True, False, True, True, True, True])
    snippets = build_snippets(_times(7), keep, max_gap_s=MAX_GAP_S, stride=2)
    np.testing.assert_array_equal(snippets, [[0, 3, 5], [1, 4, 6]])


def test_stride_two_never_spans_a_gap() -> None:
    times = np.array([0.0, 0.25, 0.5, 0.75, 2.0, 2.25, 2.5, 2.75, 3.0])  # a 1.25 s gap after 3
    snippets = build_snippets(times, np.ones(9, bool), max_gap_s=MAX_GAP_S, stride=2)
    np.testing.assert_array_equal(snippets, [[4, 6, 8]])
    assert build_snippets(times[:4], np.ones(4, bool), max_gap_s=MAX_GAP_S, stride=2).shape == (
        0,
        3,
    )


def test_stride_one_is_the_default_and_strides_below_one_are_refused() -> None:
    keep = np.ones(6, bool)
    np.testing.assert_array_equal(
        build_snippets(_times(6), keep, max_gap_s=MAX_GAP_S, stride=1),
        build_snippets(_times(6), keep, max_gap_s=MAX_GAP_S),
    )
    with pytest.raises(ValueError, match="stride"):
        build_snippets(_times(6), keep, max_gap_s=MAX_GAP_S, stride=0)
