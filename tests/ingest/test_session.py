"""One session through checks, dedup, snippets and shards: every frame accounted for."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import cv2
import numpy as np
import pyarrow.parquet as pq
import pytest
import webdataset as wds

from ingest.manifest import (
    load_session_record,
    save_session_record,
    write_manifest_and_summary,
)
from ingest.records import (
    REASON_BAD_TIMESTAMP,
    REASON_DUPLICATE_TIMESTAMP,
    REASON_MIXED_RESOLUTION,
    REASON_TOO_FEW_FRAMES,
    REASON_TRUNCATED,
    REASON_UNREADABLE,
    FrameRecord,
)
from ingest.session import IngestOptions, assign_split, check_frames, ingest_session

K = np.array([[40.0, 0, 31.5], [0, 40.0, 23.5], [0, 0, 1]])
OPTIONS = IngestOptions(
    rel_threshold=0.01,
    thumbnail_check=False,
    thumb_threshold=0.075,
    max_gap_s=0.5,
    resize=None,
    jpeg_quality=95,
    max_samples_per_shard=3,
    max_bytes_per_shard=1 << 30,
    val_fraction=0.0,
)


def textured(seed: int, size: tuple[int, int] = (48, 64)) -> bytes:
    """A JPEG whose payload size grows with ``seed`` (more noise, more entropy-coded bytes)."""
    rng = np.random.default_rng(seed)
    noise = rng.normal(0.0, 4.0 + 6.0 * seed, (*size, 3))
    image = np.clip(128 + noise, 0, 255).astype(np.uint8)
    return cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 90])[1].tobytes()


def frame(
    index: int,
    jpeg: bytes | None,
    *,
    t: float | None = None,
    size=(64, 48),
    rejected: str | None = None,
) -> FrameRecord:
    return FrameRecord(
        source_path=f"s/{index:04d}.jpg",
        session="drive-1",
        index=index,
        timestamp_s=0.1 * index if t is None else t,
        jpeg=jpeg,
        width=size[0],
        height=size[1],
        K=K,
        rejected=rejected,
    )


def test_session_checks_name_every_problem() -> None:
    frames = [
        frame(0, textured(0)),
        frame(1, textured(1), t=0.1),
        frame(2, textured(2), t=0.1),  # repeats the timestamp of frame 1
        frame(3, textured(3), t=0.05),  # goes back in time
        frame(4, textured(4, (24, 32)), size=(32, 24)),  # another resolution
        frame(5, textured(5)[:300]),  # truncated JPEG
        frame(6, None, rejected=REASON_UNREADABLE),  # the adapter already rejected it
        frame(7, textured(7)),
    ]
    checked, sizes, _ = check_frames(frames)
    reasons = [f.rejected for f in checked]
    assert reasons == [
        None,
        None,
        REASON_DUPLICATE_TIMESTAMP,
        REASON_BAD_TIMESTAMP,
        REASON_MIXED_RESOLUTION,
        REASON_TRUNCATED,
        REASON_UNREADABLE,
        None,
    ]
    assert all((s > 0) == (r is None) for s, r in zip(sizes, reasons, strict=True))
    assert all(f.jpeg is None for f in checked if f.rejected)  # nothing corrupt goes on
    assert "s/0002.jpg" in checked[2].detail and "s/0005.jpg" in checked[5].detail


def test_too_short_session_is_rejected_whole() -> None:
    checked, sizes, _ = check_frames([frame(0, textured(0)), frame(1, textured(1))])
    assert [f.rejected for f in checked] == [REASON_TOO_FEW_FRAMES] * 2
    assert (sizes == -1).all()


def test_stops_are_redundant_and_every_frame_gets_one_row(tmp_path: Path) -> None:
    # Frames 3-6 repeat frame 3 exactly (a standing car logged by a duplicating camera).
    seeds = [0, 1, 2, 3, 3, 3, 3, 4, 5, 6]
    frames = [frame(i, textured(s)) for i, s in enumerate(seeds)]
    result = ingest_session(frames, source="sessions", root=str(tmp_path), options=OPTIONS)
    fates = [row["fate"] for row in result.rows]
    assert fates == ["kept"] * 4 + ["redundant"] * 3 + ["kept"] * 3
    assert [row["index"] for row in result.rows] == list(range(10))
    # Snippets over kept frames 0,1,2,3,7,8,9 (times 0..0.9; the 0.4 s hole is < max gap):
    targets = [row["index"] for row in result.rows if row["key"] is not None]
    assert targets == [1, 2, 3, 7, 8]
    assert [s.num_samples for s in result.shards] == [3, 2]
    urls = [str(tmp_path / s.name) for s in result.shards]
    samples = list(wds.WebDataset(urls, shardshuffle=False))
    assert [json.loads(s["meta.json"])["frame_indices"] for s in samples] == [
        [0, 1, 2],
        [1, 2, 3],
        [2, 3, 7],
        [3, 7, 8],
        [7, 8, 9],
    ]
    assert samples[0]["cur.jpg"] == frames[1].jpeg  # passed through untouched
    for row in result.rows:
        if row["key"] is not None:
            assert row["shard"] in {s.name for s in result.shards}


def test_resize_stores_the_requested_size_with_scaled_intrinsics(tmp_path: Path) -> None:
    frames = [frame(i, textured(i)) for i in range(4)]
    options = dataclasses.replace(OPTIONS, resize=(32, 32))
    result = ingest_session(frames, source="sessions", root=str(tmp_path), options=options)
    sample = next(
        iter(
            wds.WebDataset([str(tmp_path / result.shards[0].name)], shardshuffle=False).decode(
                "rgb8"
            )
        )
    )
    assert sample["cur.jpg"].shape == (32, 32, 3)
    K_stored = sample["intrinsics.npy"]
    np.testing.assert_allclose([K_stored[0, 0], K_stored[1, 1]], [40.0 * 32 / 64, 40.0 * 32 / 48])
    np.testing.assert_allclose(
        K_stored[:2, 2], [(31.5 + 0.5) * 32 / 64 - 0.5, (23.5 + 0.5) * 32 / 48 - 0.5]
    )


def test_manifest_and_summary_account_for_every_frame(tmp_path: Path) -> None:
    frames = [frame(i, textured(i % 5)) for i in range(8)]
    frames[4] = frame(4, b"not a jpeg")
    result = ingest_session(frames, source="sessions", root=str(tmp_path), options=OPTIONS)
    save_session_record(str(tmp_path), result)
    record = load_session_record(str(tmp_path), "drive-1")
    assert record is not None and load_session_record(str(tmp_path), "other") is None
    summary = write_manifest_and_summary(str(tmp_path), [record], {"threshold": 0.01})
    table = pq.read_table(tmp_path / "manifest.parquet")
    assert table.num_rows == 8
    assert table.column("index").to_pylist() == list(range(8))
    assert table.column("fate").to_pylist()[4] == "rejected"
    assert table.column("reason").to_pylist()[4] == "not_jpeg"
    assert summary["frames"] == 8 and summary["rejected"] == 1
    assert summary["kept"] + summary["redundant"] + summary["rejected"] == 8
    assert summary["samples"] == sum(s["num_samples"] for s in summary["shards"])
    assert json.loads((tmp_path / "summary.json").read_text())["digest"] == summary["digest"]


def test_split_is_by_whole_session_and_deterministic() -> None:
    names = [f"session-{i}" for i in range(200)]
    splits = [assign_split(n, 0.25) for n in names]
    assert splits == [assign_split(n, 0.25) for n in names]
    assert 0.15 < splits.count("val") / len(names) < 0.35
    assert all(assign_split(n, 0.0) == "train" for n in names)
    assert assign_split(names[0], 0.0, val_sessions=(names[0],)) == "val"


def test_thumbnail_check_finds_a_noisy_stop_and_records_the_rule(tmp_path: Path) -> None:
    # A scene panning right, standing still for frames 3-6 with fresh sensor noise each
    # frame: payload sizes wobble at every frame, the 1/8 thumbnails only while moving.
    rng = np.random.default_rng(0)
    scene = cv2.GaussianBlur(rng.integers(0, 255, (48, 200, 3), dtype=np.uint8), (0, 0), 3)
    offsets = [0, 6, 12, 18, 18, 18, 18, 24, 30, 36]
    frames = []
    for i, x in enumerate(offsets):
        noisy = np.clip(scene[:, x : x + 64] + rng.normal(0, 1.0, (48, 64, 3)), 0, 255)
        data = cv2.imencode(".jpg", noisy.astype(np.uint8), [cv2.IMWRITE_JPEG_QUALITY, 92])[1]
        frames.append(frame(i, data.tobytes()))
    options = dataclasses.replace(OPTIONS, thumbnail_check=True, rel_threshold=0.02)
    result = ingest_session(frames, source="sessions", root=str(tmp_path), options=options)
    fates = [row["fate"] for row in result.rows]
    assert fates == ["kept"] * 4 + ["redundant"] * 3 + ["kept"] * 3
    assert {row["reason"] for row in result.rows if row["fate"] == "redundant"} == {
        "payload_and_thumbnail_unchanged"
    }
    assert all(row["reason"] is None for row in result.rows if row["fate"] == "kept")


def test_snippet_strides_add_train_samples_two_kept_frames_apart(tmp_path: Path) -> None:
    # The same session as above: kept frames 0, 1, 2, 3, 7, 8, 9.
    seeds = [0, 1, 2, 3, 3, 3, 3, 4, 5, 6]
    frames = [frame(i, textured(s)) for i, s in enumerate(seeds)]
    options = dataclasses.replace(OPTIONS, snippet_strides=(1, 2), max_samples_per_shard=100)
    result = ingest_session(frames, source="sessions", root=str(tmp_path), options=options)
    (shard,) = result.shards
    samples = list(wds.WebDataset([str(tmp_path / shard.name)], shardshuffle=False))
    indices = [json.loads(s["meta.json"])["frame_indices"] for s in samples]
    # Stride 1 as before, then stride 2 over the kept frames, by hand.
    assert indices == [[0, 1, 2], [1, 2, 3], [2, 3, 7], [3, 7, 8], [7, 8, 9],
                       [0, 2, 7], [1, 3, 8], [2, 7, 9]]  # fmt: skip
    assert [s["__key__"] for s in samples][5:] == [
        "drive-1__00000002__k2", "drive-1__00000003__k2", "drive-1__00000007__k2"]  # fmt: skip
    # A frame's manifest row names its stride-1 sample.
    assert {row["key"] for row in result.rows if row["key"]} == {s["__key__"] for s in samples[:5]}
    # The val split keeps stride 1 (validation chains consecutive frames).
    val = ingest_session(frames, source="sessions", root=str(tmp_path / "val"),
                         options=dataclasses.replace(options, val_fraction=1.0))  # fmt: skip
    assert val.split == "val" and val.num_samples == 5


def test_snippet_strides_must_start_with_one() -> None:
    for strides in ((), (2,), (1, 1), (1, 0)):
        with pytest.raises(ValueError, match="snippet_strides"):
            IngestOptions(snippet_strides=strides)
