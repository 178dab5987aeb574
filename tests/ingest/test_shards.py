"""Shard sample schema and writer: write, read back with plain webdataset, determinism."""

from __future__ import annotations

import io
import json
from pathlib import Path

import cv2
import numpy as np
import pyarrow as pa
import pytest
import webdataset as wds

from ingest.schema import (
    FATES,
    MANIFEST_SCHEMA,
    SCHEMA_VERSION,
    ShardSample,
    decode_depth_png,
    decode_sample,
    encode_depth_png,
    encode_sample,
    sample_key,
)
from ingest.shards import shard_name, write_session_shards


def jpeg(value: int, size: tuple[int, int] = (24, 32)) -> bytes:
    image = np.full((*size, 3), value, np.uint8)
    image[::4] = 255 - value  # some structure, so the JPEG is not trivial
    return cv2.imencode(".jpg", image)[1].tobytes()


def make_samples(session: str, count: int, *, with_gt: bool) -> list[ShardSample]:
    K = np.array([[20.0, 0, 15.5], [0, 21.0, 11.5], [0, 0, 1]])
    samples = []
    for t in range(1, count + 1):
        poses = np.stack([np.eye(4)] * 3)
        poses[:, 2, 3] = [t - 1, t, t + 1]
        depth = np.linspace(0.0, 90.0, 24 * 32, dtype=np.float32).reshape(24, 32)
        samples.append(
            ShardSample(
                session=session,
                frame_indices=(t - 1, t, t + 1),
                timestamps_s=(0.1 * (t - 1), 0.1 * t, 0.1 * (t + 1)),
                jpegs=(jpeg(t - 1), jpeg(t), jpeg(t + 1)),
                width=32,
                height=24,
                K=K,
                source="sessions",
                poses=poses if with_gt else None,
                depth=depth if with_gt else None,
            )
        )
    return samples


def test_sample_keys_have_no_dots_and_sort_by_frame() -> None:
    assert sample_key("2011_09_26.drive 1", 7) == "2011_09_26-drive-1__00000007"
    assert sample_key("s", 9) < sample_key("s", 10)
    with pytest.raises(ValueError, match=">= 0"):
        sample_key("s", -1)


def test_round_trip_through_plain_webdataset(tmp_path: Path) -> None:
    samples = make_samples("drive.a", 5, with_gt=True)
    infos = write_session_shards(
        samples, root=str(tmp_path), split="train", session="drive.a", max_samples=2
    )
    assert [i.name for i in infos] == [shard_name("train", "drive.a", p) for p in range(3)]
    assert [i.num_samples for i in infos] == [2, 2, 1]
    assert not list(tmp_path.rglob("*.tmp"))

    # Plain webdataset, no project code: decode() turns jpg/npy/json/png into arrays.
    urls = [str(tmp_path / i.name) for i in infos]
    read = list(wds.WebDataset(urls, shardshuffle=False).decode("rgb8"))
    assert [r["__key__"] for r in read] == [s.key for s in samples]
    first = read[0]
    assert first["cur.jpg"].shape == (24, 32, 3)
    np.testing.assert_array_equal(first["intrinsics.npy"], samples[0].K)
    assert first["meta.json"]["schema_version"] == SCHEMA_VERSION
    assert first["meta.json"]["frame_indices"] == [0, 1, 2]
    assert first["poses.npy"].shape == (3, 4, 4)

    # The project decoder restores the sample exactly (JPEG bytes untouched).
    raw = next(iter(wds.WebDataset(urls[:1], shardshuffle=False)))
    members = {k: v for k, v in raw.items() if not k.startswith("__")}
    restored = decode_sample(members)
    assert restored.jpegs == samples[0].jpegs
    assert restored.frame_indices == (0, 1, 2) and restored.session == "drive.a"
    np.testing.assert_array_equal(restored.poses, samples[0].poses)
    # Depth survives at the PNG's 1/256 m resolution.
    assert np.abs(restored.depth - samples[0].depth).max() <= 0.5 / 256 + 1e-6


def test_same_samples_give_the_same_bytes(tmp_path: Path) -> None:
    samples = make_samples("s", 3, with_gt=False)
    a = write_session_shards(samples, root=str(tmp_path / "a"), split="val", session="s")
    b = write_session_shards(samples, root=f"file://{tmp_path / 'b'}", split="val", session="s")
    assert a[0].digest == b[0].digest
    assert (tmp_path / "a" / a[0].name).read_bytes() == (tmp_path / "b" / b[0].name).read_bytes()
    assert a[0].num_bytes == (tmp_path / "a" / a[0].name).stat().st_size


def test_depth_png_uses_the_kitti_convention() -> None:
    depth = np.array([[0.0, 1.0, 12.5, 300.0]], np.float32)
    png = encode_depth_png(depth)
    raw = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_UNCHANGED)
    assert raw.dtype == np.uint16
    assert raw.tolist() == [[0, 256, 3200, 65535]]  # metres x 256, capped at 2^16 - 1
    np.testing.assert_allclose(decode_depth_png(png), [[0.0, 1.0, 12.5, 65535 / 256]])


def test_bad_samples_are_refused() -> None:
    sample = make_samples("s", 1, with_gt=False)[0]
    with pytest.raises(ValueError, match="3x3"):
        encode_sample(ShardSample(**{**sample.__dict__, "K": np.eye(4)}))
    members = {k: v for k, v in encode_sample(sample).items() if k != "__key__"}
    meta = json.loads(members["meta.json"])
    meta["schema_version"] = SCHEMA_VERSION + 1
    members["meta.json"] = json.dumps(meta).encode()
    with pytest.raises(ValueError, match="schema version"):
        decode_sample(members)


def test_manifest_schema_fields() -> None:
    names = MANIFEST_SCHEMA.names
    for required in (
        "source_path",
        "session",
        "index",
        "timestamp_s",
        "payload_bytes",
        "fate",
        "reason",
        "detail",
        "shard",
        "key",
    ):
        assert required in names
    table = pa.table(
        {
            "source_path": ["a.jpg"],
            "session": ["s"],
            "index": [0],
            "timestamp_s": [0.0],
            "payload_bytes": [100],
            "fate": [FATES[0]],
            "reason": [None],
            "detail": [None],
            "split": ["train"],
            "shard": [None],
            "key": [None],
        },
        schema=MANIFEST_SCHEMA,
    )
    assert table.num_rows == 1
    assert table.schema.metadata[b"schema_version"] == str(SCHEMA_VERSION).encode()


def test_shards_are_byte_for_byte_what_webdataset_tarwriter_writes(tmp_path: Path) -> None:
    samples = make_samples("drive.a", 4, with_gt=True)
    long_session = "x" * 95  # member names past ustar's 100 bytes take tarfile's own path
    samples += make_samples(long_session, 1, with_gt=False)
    written = write_session_shards(samples, root=str(tmp_path), split="train", session="s")
    reference = tmp_path / "reference.tar"
    with reference.open("wb") as stream:
        writer = wds.TarWriter(stream, mtime=0, user="twostream", group="twostream")
        for sample in samples:
            writer.write(encode_sample(sample))
        writer.close()
    assert (tmp_path / written[0].name).read_bytes() == reference.read_bytes()


def test_npy_members_are_what_np_save_writes() -> None:
    sample = make_samples("s", 1, with_gt=True)[0]
    encoded = encode_sample(sample)
    for member, array in (("intrinsics.npy", sample.K), ("poses.npy", sample.poses)):
        buffer = io.BytesIO()
        np.save(buffer, np.asarray(array, np.float64), allow_pickle=False)
        assert encoded[member] == buffer.getvalue()
