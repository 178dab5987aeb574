"""The shard sample format and the manifest schema: defined here once, versioned.

Writer (``ingest.shards``) and reader (``pipeline``'s data loader) both import this module,
and a write-then-read test pins it. Bump ``SCHEMA_VERSION`` for any change a reader would
notice; readers refuse samples of another version.

Shard sample (one webdataset sample per training snippet ``(t-1, t, t+1)``)
--------------------------------------------------------------------------
A sample is self-contained (it carries all three frames), so shuffling, resampling and
splitting shards across ranks can never separate a target from its contexts; the price is
storing each kept frame in up to three samples. Members of sample ``KEY``:

- ``KEY.prev.jpg``, ``KEY.cur.jpg``, ``KEY.next.jpg``: JPEG bytes of frames t-1, t, t+1 as
  stored (passed through untouched from JPEG sources, encoded once otherwise).
- ``KEY.intrinsics.npy``: (3, 3) float64 pinhole K at the stored resolution.
- ``KEY.meta.json``: ``schema_version``, ``session``, ``frame_indices`` (t-1, t, t+1 in the
  session's frame numbering), ``timestamps_s``, ``width``, ``height``, ``source``.
- optional ``KEY.poses.npy``: (3, 4, 4) float64 ground-truth ``T_world_cam`` of the three
  frames (sources with ground truth only).
- optional ``KEY.depth.png``: ground-truth z-depth of frame t as a 16-bit PNG in the KITTI
  depth-benchmark convention (metres x 256, 0 = no value).

``KEY`` is ``f"{session}__{t:08d}"`` with every character outside ``[A-Za-z0-9_-]`` of the
session name replaced by ``-`` (webdataset splits member names at the first dot); a snippet
whose contexts are ``k > 1`` kept frames away (``ingest.snippets``) appends ``__k<k>``. The plain
``webdataset.WebDataset`` reads these shards with no project code (``.decode()`` handles
``.jpg``, ``.npy``, ``.json`` and ``.png``).
"""

from __future__ import annotations

import functools
import io
import json
import re
from dataclasses import dataclass
from typing import Any

import numpy as np
import pyarrow as pa

SCHEMA_VERSION = 1

CONTEXT_OFFSETS = (-1, 1)  # the contexts of every sample, relative to the target
FRAME_MEMBERS = ("prev.jpg", "cur.jpg", "next.jpg")  # frames t-1, t, t+1
INTRINSICS_MEMBER = "intrinsics.npy"
META_MEMBER = "meta.json"
POSES_MEMBER = "poses.npy"
DEPTH_MEMBER = "depth.png"

# KITTI depth-benchmark encoding of GT depth PNGs.
DEPTH_PNG_SCALE = 256.0
DEPTH_PNG_MAX_M = (2**16 - 1) / DEPTH_PNG_SCALE

_KEY_UNSAFE = re.compile(r"[^A-Za-z0-9_-]")

# Fates of an input frame in the manifest.
FATE_KEPT = "kept"
FATE_REDUNDANT = "redundant"
FATE_REJECTED = "rejected"
FATES = (FATE_KEPT, FATE_REDUNDANT, FATE_REJECTED)


def sample_key(session: str, frame_index: int, stride: int = 1) -> str:
    """The webdataset key of the sample whose target is ``frame_index`` of ``session``, with
    its contexts ``stride`` kept frames away (``__k<stride>`` appended for strides above 1)."""
    if frame_index < 0:
        raise ValueError(f"frame index must be >= 0, got {frame_index}")
    suffix = "" if stride == 1 else f"__k{stride}"
    return f"{_KEY_UNSAFE.sub('-', session)}__{frame_index:08d}{suffix}"


@dataclass(frozen=True)
class ShardSample:
    """One training snippet as stored in a shard.

    Attributes:
        session: session (drive, sequence) name.
        frame_indices: (t-1, t, t+1) positions in the session's frame numbering.
        timestamps_s: the three frames' timestamps in seconds.
        jpegs: the three frames' JPEG bytes, in the same order.
        width, height: stored image size in pixels (all three frames).
        K: (3, 3) float64 intrinsics at the stored size.
        source: the source type the frames came from (e.g. ``"sessions"``).
        poses: optional (3, 4, 4) float64 ``T_world_cam`` of the three frames.
        depth: optional (H, W) float32 z-depth of frame t in metres, 0 = no value.
    """

    session: str
    frame_indices: tuple[int, int, int]
    timestamps_s: tuple[float, float, float]
    jpegs: tuple[bytes, bytes, bytes]
    width: int
    height: int
    K: np.ndarray
    source: str
    poses: np.ndarray | None = None
    depth: np.ndarray | None = None
    stride: int = 1  # the contexts are this many kept frames away (ingest.snippets)

    @property
    def key(self) -> str:
        return sample_key(self.session, self.frame_indices[1], self.stride)


@functools.cache
def _npy_header(shape: tuple[int, ...], dtype: str) -> bytes:
    """What ``np.save`` writes before the data of a C-ordered array (NPY format 1.0)."""
    buffer = io.BytesIO()
    np.lib.format.write_array_header_1_0(
        buffer, {"descr": dtype, "fortran_order": False, "shape": shape}
    )
    return buffer.getvalue()


def _npy_bytes(array: np.ndarray) -> bytes:
    """``np.save`` output of a float64 array (its header cached per shape: np.save itself
    costs ~50 us, a quarter of a pass-through sample)."""
    array = np.ascontiguousarray(array, dtype="<f8")
    return _npy_header(array.shape, "<f8") + array.tobytes()


def encode_depth_png(depth_m: np.ndarray) -> bytes:
    """(H, W) metres -> 16-bit PNG bytes, metres x 256 rounded, 0 = no value, capped at 255.99 m."""
    import cv2  # ingest-side only; the reader decodes PNGs with whatever it likes

    scaled = np.round(np.clip(depth_m, 0.0, DEPTH_PNG_MAX_M) * DEPTH_PNG_SCALE)
    ok, encoded = cv2.imencode(".png", scaled.astype(np.uint16))
    if not ok:
        raise ValueError("could not encode the depth map as PNG")
    return encoded.tobytes()


def decode_depth_png(data: bytes) -> np.ndarray:
    """16-bit PNG bytes -> (H, W) float32 metres, 0 = no value."""
    import cv2

    raw = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if raw is None or raw.dtype != np.uint16 or raw.ndim != 2:
        raise ValueError("not a 16-bit single-channel depth PNG")
    return raw.astype(np.float32) / DEPTH_PNG_SCALE


def encode_sample(sample: ShardSample) -> dict[str, Any]:
    """The webdataset dict (``__key__`` + member bytes) of one sample."""
    K = np.asarray(sample.K, dtype=np.float64)
    if K.shape != (3, 3):
        raise ValueError(f"{sample.key}: intrinsics must be 3x3, got {K.shape}")
    meta = {
        "schema_version": SCHEMA_VERSION,
        "session": sample.session,
        "frame_indices": list(sample.frame_indices),
        "timestamps_s": list(sample.timestamps_s),
        "width": sample.width,
        "height": sample.height,
        "source": sample.source,
    }
    encoded: dict[str, Any] = {"__key__": sample.key}
    for member, jpeg in zip(FRAME_MEMBERS, sample.jpegs, strict=True):
        encoded[member] = bytes(jpeg)
    encoded[INTRINSICS_MEMBER] = _npy_bytes(K)
    encoded[META_MEMBER] = json.dumps(meta, sort_keys=True).encode()
    if sample.poses is not None:
        poses = np.asarray(sample.poses, dtype=np.float64)
        if poses.shape != (3, 4, 4):
            raise ValueError(f"{sample.key}: poses must be (3, 4, 4), got {poses.shape}")
        encoded[POSES_MEMBER] = _npy_bytes(poses)
    if sample.depth is not None:
        encoded[DEPTH_MEMBER] = encode_depth_png(sample.depth)
    return encoded


def decode_sample(members: dict[str, bytes]) -> ShardSample:
    """Inverse of ``encode_sample`` for raw member bytes (keys without the sample key)."""
    meta = json.loads(members[META_MEMBER])
    version = meta.get("schema_version")
    if version != SCHEMA_VERSION:
        raise ValueError(f"sample schema version {version}, this reader knows {SCHEMA_VERSION}")
    poses = members.get(POSES_MEMBER)
    depth = members.get(DEPTH_MEMBER)
    return ShardSample(
        session=meta["session"],
        frame_indices=tuple(meta["frame_indices"]),
        timestamps_s=tuple(meta["timestamps_s"]),
        jpegs=tuple(members[m] for m in FRAME_MEMBERS),
        width=meta["width"],
        height=meta["height"],
        K=np.load(io.BytesIO(members[INTRINSICS_MEMBER]), allow_pickle=False),
        source=meta["source"],
        poses=None if poses is None else np.load(io.BytesIO(poses), allow_pickle=False),
        depth=None if depth is None else decode_depth_png(depth),
    )


# One row per input frame: every frame the source listed appears exactly once.
MANIFEST_SCHEMA = pa.schema(
    [
        pa.field("source_path", pa.string(), nullable=False),
        pa.field("session", pa.string(), nullable=False),
        pa.field("index", pa.int64(), nullable=False),  # position in the session, time order
        pa.field("timestamp_s", pa.float64()),
        pa.field("payload_bytes", pa.int64()),  # JPEG entropy-coded size; null if unreadable
        pa.field("fate", pa.string(), nullable=False),  # one of FATES
        pa.field("reason", pa.string()),  # why rejected, or which dedup rule; null when kept
        pa.field("detail", pa.string()),  # a rejection's file and problem, in words
        pa.field("split", pa.string()),  # "train" / "val"; null for rejected sessions
        pa.field("shard", pa.string()),  # shard holding the sample whose target is this frame
        pa.field("key", pa.string()),  # that sample's key; null if the frame is context only
    ],
    metadata={"schema_version": str(SCHEMA_VERSION)},
)
