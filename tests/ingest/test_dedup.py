"""Dedup: the payload rule against the last kept frame, the thumbnail check, the result type.

Golden keep masks come from hand arithmetic on hand-picked sizes; the session test uses a
hand-built drive (a textured street strip seen through a sliding window, with a stop) whose
stopped frames are known by construction.
"""

from __future__ import annotations

import numpy as np
import pytest

from ingest import schema
from ingest.dedup import (
    DECIDED_BOTH_SAME,
    DECIDED_FIRST,
    DECIDED_PAYLOAD_CHANGED,
    DECIDED_PAYLOAD_SAME,
    DECIDED_THUMBNAIL_CHANGED,
    DEFAULT_PREFILTER_THRESHOLD,
    DEFAULT_REL_THRESHOLD,
    DEFAULT_THUMB_THRESHOLD,
    FATE_KEPT,
    FATE_REDUNDANT,
    changed_fraction,
    dedup,
    payload_dedup,
    precision_recall,
    thumbnail,
)
from ingest.jpeg import JpegError, encode_jpeg, jpeg_payload_size

SIZE = 256  # frame side in pixels (32x32 thumbnails)
STEP_PX = 3  # the window slides this far per moving frame
MOVING_BEFORE, STOPPED, MOVING_AFTER = 8, 10, 8
NOISE_STD = 1.0  # sensor noise in grey levels, the synthetic world's default
NUM_WAVES, WAVE_LEVELS = 40, 8.0  # street texture: plane waves and their amplitude


def test_payload_rule_compares_with_the_last_kept_frame() -> None:
    # Threshold 1 %: frame 1 (|0| < 10) and 2 (|4| < 10) repeat frame 0; 3 differs by 11 >= 10
    # and becomes the reference; 4 repeats it; 5 differs by 19 >= 10.11.
    sizes = np.array([1000, 1000, 1004, 1011, 1011, 1030])
    expected = [True, False, False, True, False, True]
    np.testing.assert_array_equal(payload_dedup(sizes, rel_threshold=0.01), expected)
    # A slow creep of 6 bytes a frame: against the previous frame every step is < 10 and all
    # but frame 0 would go; against the last kept one, every second frame stays.
    creep = np.array([1000, 1006, 1012, 1018, 1024])
    np.testing.assert_array_equal(
        payload_dedup(creep, rel_threshold=0.01), [True, False, True, False, True]
    )


def test_threshold_zero_keeps_every_frame_and_edge_lengths() -> None:
    np.testing.assert_array_equal(payload_dedup(np.array([5, 5, 5]), rel_threshold=0.0), [True] * 3)
    assert payload_dedup(np.array([], np.int64), rel_threshold=0.1).shape == (0,)
    np.testing.assert_array_equal(payload_dedup(np.array([7]), rel_threshold=0.1), [True])
    result = dedup(np.array([], np.int64), rel_threshold=0.1)
    assert result.keep.shape == (0,) and result.keep_ratio == 1.0


@pytest.mark.parametrize("threshold", [-0.1, float("nan")])
def test_bad_threshold_is_an_error(threshold: float) -> None:
    with pytest.raises(ValueError, match="rel_threshold"):
        payload_dedup(np.array([1, 2]), rel_threshold=threshold)
    with pytest.raises(ValueError, match="thumb_threshold"):
        dedup(np.array([1, 2]), rel_threshold=0.1, thumb_threshold=threshold)


def test_bad_sizes_are_an_error() -> None:
    with pytest.raises(ValueError, match="1-D"):
        payload_dedup(np.ones((2, 2)), rel_threshold=0.1)
    with pytest.raises(ValueError, match=">= 0"):
        payload_dedup(np.array([10, -1]), rel_threshold=0.1)
    with pytest.raises(ValueError, match="thumbnails"):
        dedup(np.array([1, 2]), [np.zeros((2, 2), np.uint8)], rel_threshold=0.1)


def test_dedup_without_thumbnails_is_the_payload_rule() -> None:
    rng = np.random.default_rng(0)
    sizes = rng.integers(20_000, 20_400, 200)
    for threshold in (0.0, 0.001, 0.005, 0.02):
        result = dedup(sizes, rel_threshold=threshold)
        np.testing.assert_array_equal(result.keep, payload_dedup(sizes, rel_threshold=threshold))
        assert set(result.decisions[1:]) <= {DECIDED_PAYLOAD_CHANGED, DECIDED_PAYLOAD_SAME}
        assert np.isnan(result.thumb_changed).all()


def test_result_records_reference_delta_fates_and_reasons() -> None:
    result = dedup(np.array([1000, 1004, 1100, 1101]), rel_threshold=0.01)
    np.testing.assert_array_equal(result.keep, [True, False, True, False])
    np.testing.assert_array_equal(result.reference, [-1, 0, 0, 2])
    np.testing.assert_allclose(result.rel_delta[1:], [4 / 1000, 100 / 1000, 1 / 1100])
    assert np.isnan(result.rel_delta[0])
    assert result.decisions == (
        DECIDED_FIRST,
        DECIDED_PAYLOAD_SAME,
        DECIDED_PAYLOAD_CHANGED,
        DECIDED_PAYLOAD_SAME,
    )
    assert result.fates == ("kept", "redundant", "kept", "redundant")
    assert result.reasons == (None, DECIDED_PAYLOAD_SAME, None, DECIDED_PAYLOAD_SAME)
    assert result.keep_ratio == 0.5


def test_fates_are_the_manifest_fates() -> None:
    assert (FATE_KEPT, FATE_REDUNDANT) == (schema.FATE_KEPT, schema.FATE_REDUNDANT)


def test_changed_fraction_counts_pixels_beyond_the_level_delta() -> None:
    a = np.zeros((4, 4), np.uint8)
    b = a.copy()
    b[0, :3] = 3  # 3 pixels moved by 3 > 2: changed
    b[1, :2] = 2  # moved by exactly 2: unchanged
    a[2, 0] = 1  # b - a = -1, which uint8 arithmetic would wrap to 255
    a[3, 0] = 250  # moved by 250: changed
    # 4 changed pixels of 16.
    assert changed_fraction(a, b, level_delta=2) == 4 / 16
    assert changed_fraction(b, a, level_delta=2) == 4 / 16
    with pytest.raises(ValueError, match="shape"):
        changed_fraction(a, np.zeros((4, 5), np.uint8))


def test_thumbnail_is_an_eighth_of_the_size_rounded_up() -> None:
    rgb = np.full((60, 100, 3), 128, np.uint8)
    thumb = thumbnail(encode_jpeg(rgb, 90))
    assert thumb.shape == (8, 13) and thumb.dtype == np.uint8  # ceil(60/8), ceil(100/8)
    assert abs(int(thumb[4, 6]) - 128) <= 1
    with pytest.raises(JpegError) as caught:
        thumbnail(b"definitely not an image")
    assert caught.value.reason == "undecodable"


def _street(rng: np.random.Generator) -> np.ndarray:
    """(SIZE, 3 SIZE, 3) uint8 street to slide over: a sum of random plane waves.

    Statistically the same everywhere, like asphalt and facades: sliding over it changes the
    JPEG payload size about as little as sensor noise does, which is the paper rule's
    weakness (docs/ecosystem.md #31).
    """
    ys, xs = np.arange(SIZE)[:, None], np.arange(3 * SIZE)[None, :]
    image = np.zeros((SIZE, 3 * SIZE))
    for _ in range(NUM_WAVES):
        frequency, angle, phase = rng.uniform(0.02, 0.3), *rng.uniform(0, 2 * np.pi, 2)
        image += WAVE_LEVELS * np.sin(frequency * (np.cos(angle) * xs + np.sin(angle) * ys) + phase)
    grey = np.clip(128 + image, 0, 255)
    return np.repeat(grey[..., None], 3, axis=2)


def _drive() -> tuple[list[bytes], np.ndarray]:
    """JPEG frames of a drive with a stop, and (N,) bool truth "redundant" (no motion).

    The window moves STEP_PX a frame, stands still for STOPPED frames (fresh sensor noise each
    frame, and a small car crossing the view), then moves on. The first frame of the stop
    still moved since the one before it; the other STOPPED - 1 frames are redundant.
    """
    rng = np.random.default_rng(0)
    street = _street(rng)
    offsets = [STEP_PX * k for k in range(MOVING_BEFORE)]
    offsets += [offsets[-1] + STEP_PX] * STOPPED
    offsets += [offsets[-1] + STEP_PX * (k + 1) for k in range(MOVING_AFTER)]
    frames = []
    for k, x in enumerate(offsets):
        view = street[:, x : x + SIZE].copy()
        car = 10 * k  # a 12x20 px dark car crossing the view, also while the camera stands
        view[200:212, car : car + 20] = 20
        noisy = view + rng.normal(0, NOISE_STD, view.shape)
        frames.append(encode_jpeg(np.clip(np.rint(noisy), 0, 255).astype(np.uint8), 92))
    redundant = np.zeros(len(offsets), bool)
    redundant[MOVING_BEFORE + 1 : MOVING_BEFORE + STOPPED] = True
    return frames, redundant


class _RecordingThumbs:
    """A lazy thumbnail sequence that records which frames dedup asked for."""

    def __init__(self, jpegs: list[bytes]) -> None:
        self.jpegs, self.asked = jpegs, []

    def __len__(self) -> int:
        return len(self.jpegs)

    def __getitem__(self, index: int) -> np.ndarray:
        self.asked.append(index)
        return thumbnail(self.jpegs[index])


def test_thumbnail_check_finds_exactly_the_stop_of_a_known_drive() -> None:
    jpegs, redundant = _drive()
    sizes = np.array([jpeg_payload_size(d) for d in jpegs])
    thumbs = _RecordingThumbs(jpegs)
    result = dedup(
        sizes,
        thumbs,
        rel_threshold=DEFAULT_PREFILTER_THRESHOLD,
        thumb_threshold=DEFAULT_THUMB_THRESHOLD,
    )
    np.testing.assert_array_equal(result.keep, ~redundant)
    assert set(result.reasons) == {None, DECIDED_BOTH_SAME}
    assert DECIDED_THUMBNAIL_CHANGED in result.decisions  # moving frames the payload missed
    # Each thumbnail is decoded at most once per use: candidates plus their references.
    asked = set(thumbs.asked)
    assert asked == {int(k) for k in np.flatnonzero(np.isfinite(result.thumb_changed))} | {
        int(r) for r in result.reference[np.isfinite(result.thumb_changed)]
    }
    # All stopped frames compare against the stop's first frame, the last one kept.
    assert set(result.reference[redundant]) == {MOVING_BEFORE}
    precision, recall, _ = precision_recall(result.keep, redundant)
    assert (precision, recall) == (1.0, 1.0)


def test_payload_rule_alone_confuses_noise_and_motion_on_the_same_drive() -> None:
    # The reason for the thumbnail check: payload sizes of standing noisy frames differ as
    # much as those of moving ones, so no threshold gets the stop right (BENCHMARKS.md).
    jpegs, redundant = _drive()
    sizes = np.array([jpeg_payload_size(d) for d in jpegs])
    for threshold in (DEFAULT_REL_THRESHOLD, 0.001, 0.005, 0.01, 0.02):
        keep = payload_dedup(sizes, rel_threshold=threshold)
        assert not np.array_equal(keep, ~redundant)


def test_frames_the_payload_keeps_are_never_decoded() -> None:
    # Sizes that all differ by 50 %: the payload rule keeps every frame on its own.
    jpegs = [encode_jpeg(np.full((16, 16, 3), 10 * k, np.uint8), 90) for k in range(4)]
    thumbs = _RecordingThumbs(jpegs)
    result = dedup(np.array([100, 150, 225, 338]), thumbs, rel_threshold=0.02)
    assert result.keep.all() and thumbs.asked == []


def test_precision_recall_by_hand() -> None:
    keep = np.array([True, False, False, True, False])
    truth = np.array([False, True, False, True, True])
    # Predicted redundant: frames 1, 2, 4; truly redundant: 1, 3, 4; hits: 1, 4.
    precision, recall, f1 = precision_recall(keep, truth)
    assert (precision, recall) == (2 / 3, 2 / 3)
    assert f1 == pytest.approx(2 / 3)
    assert precision_recall(np.ones(3, bool), np.zeros(3, bool)) == (1.0, 1.0, 1.0)
