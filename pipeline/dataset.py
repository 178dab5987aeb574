"""Training batches from ingest's webdataset shards, decoded off the training thread.

Distributed contract (docs/ecosystem.md #10-#15): every rank reads a disjoint share of the shards
(rank r takes shards r, r + world, ...) and resamples it with replacement, so the stream never
runs dry, and ``with_epoch`` cuts it to exactly ``num_batches`` batches per rank per epoch.
All ranks therefore take the same number of steps whatever the shard sizes, which DDP needs
(an uneven count deadlocks the all-reduce until the gloo timeout). The number of batches comes
from ingest's ``summary.json`` (``batches_per_epoch``).

Shards are read from a local folder or an object-store URI (``s3://``, ``gs://``, ...,
through pyarrow's filesystems, configured by the usual environment such as
``AWS_ENDPOINT_URL``): ``open_shard`` replaces webdataset's own opener, which knows no object
stores.

Each DataLoader worker decodes JPEGs with OpenCV (one thread each), resizes to the network
size with ``INTER_AREA`` and scales the intrinsics with ``models.geometry.scale_intrinsics``
(the same half-pixel rule as everywhere else). Samples follow ``ingest.schema``; the batch
follows ``pipeline.batch.Batch``.
"""

from __future__ import annotations

import functools
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pyarrow.fs as pafs
import torch
import webdataset as wds
from webdataset.tariterators import group_by_keys, tar_file_expander

from ingest.schema import CONTEXT_OFFSETS, SCHEMA_VERSION, decode_sample
from models.geometry import scale_intrinsics
from pipeline.batch import Batch

DEFAULT_SHUFFLE_BUFFER = 256
SHUFFLE_INITIAL = 64
LOADER_START_METHOD = "forkserver"
SEED_STRIDE = 1000  # rank * SEED_STRIDE + worker: one independent stream per loader worker
# sample_to_tensors stacks the shard's (prev, next) frames as the contexts, in this order.
assert CONTEXT_OFFSETS == (-1, 1)


def batches_per_epoch(num_samples: int, *, world_size: int, batch_size: int) -> int:
    """Steps per rank per epoch: every sample about once per epoch over all ranks."""
    steps = num_samples // (world_size * batch_size)
    if steps < 1:
        raise ValueError(
            f"{num_samples} samples cannot fill one batch of {batch_size} on each "
            f"of {world_size} ranks"
        )
    return steps


SUMMARY_FILE = "summary.json"


def is_uri(location: str | Path) -> bool:
    """An object-store (or ``file://``) URI rather than a local path."""
    return "://" in str(location)


def join_location(root: str | Path, name: str) -> str:
    """``root/name`` for local folders and URIs alike."""
    return f"{str(root).rstrip('/')}/{name}" if is_uri(root) else str(Path(root) / name)


def open_shard(location: str) -> Any:
    """A readable binary stream of a local file or an object-store URI."""
    if not is_uri(location):
        return open(location, "rb")
    filesystem, path = pafs.FileSystem.from_uri(location)
    return filesystem.open_input_stream(path)


def _exists(location: str) -> bool:
    if not is_uri(location):
        return Path(location).is_file()
    filesystem, path = pafs.FileSystem.from_uri(location)
    return filesystem.get_file_info(path).type == pafs.FileType.File


def read_summary(shards_root: str | Path) -> dict[str, Any]:
    """Ingest's ``summary.json`` of ``shards_root`` (folder or URI), checked against this reader.

    Raises:
        ValueError: no summary (not an ingest output), or one of another schema version (the
            shards would not decode).
    """
    summary_path = join_location(shards_root, SUMMARY_FILE)
    if not _exists(summary_path):
        raise ValueError(
            f"{summary_path} does not exist: is {shards_root} an ingest output folder?"
        )
    with open_shard(summary_path) as stream:
        text = stream.read().decode()
    try:
        summary = json.loads(text)
    except json.JSONDecodeError as error:
        raise ValueError(f"{summary_path} is not valid JSON ({error})") from None
    version = summary.get("schema_version")
    if version != SCHEMA_VERSION:
        raise ValueError(
            f"{summary_path}: shards of sample schema {version}, this code reads "
            f"{SCHEMA_VERSION}; re-run the ingest"
        )
    return summary


def shard_urls(shards_root: str | Path, split: str) -> tuple[list[str], int]:
    """Shard locations of a split and its sample count, from ingest's ``summary.json``."""
    summary = read_summary(shards_root)
    shards = [s for s in summary["shards"] if s["split"] == split and s["num_samples"] > 0]
    if not shards:
        raise ValueError(
            f"{shards_root} has no '{split}' shards (summary.json lists "
            f"{sorted({s['split'] for s in summary['shards']})})"
        )
    urls = [join_location(shards_root, s["name"]) for s in shards]
    missing = [url for url in urls if not _exists(url)]
    if missing:
        raise ValueError(
            f"{shards_root}: summary.json lists shards that do not exist: {missing[:5]}"
        )
    return urls, sum(s["num_samples"] for s in shards)


def has_split(shards_root: str | Path, split: str) -> bool:
    """Whether ingest wrote any non-empty shard of ``split``."""
    summary = read_summary(shards_root)
    return any(s["split"] == split and s["num_samples"] > 0 for s in summary["shards"])


def _shard_samples(src: Any, handler: Any = wds.reraise_exception) -> Any:
    """webdataset's ``tarfile_to_samples`` with ``open_shard`` as the opener."""
    streams = ({**shard, "stream": open_shard(shard["url"])} for shard in src)
    return group_by_keys(tar_file_expander(streams, handler=handler), handler=handler)


shard_to_samples = wds.pipelinefilter(_shard_samples)


def bgr_to_network(image: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """(H, W, 3) uint8 BGR -> float32 RGB in [0, 1] at ``size = (width, height)``.

    Area averaging when shrinking, bilinear when enlarging: the one way frames reach the
    networks, in training and in inference.
    """
    if (image.shape[1], image.shape[0]) != size:
        shrinking = size[0] * size[1] < image.shape[0] * image.shape[1]
        image = cv2.resize(
            image, size, interpolation=cv2.INTER_AREA if shrinking else cv2.INTER_LINEAR
        )
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB).astype(np.float32) / 255.0


def decode_rgb(data: bytes, size: tuple[int, int]) -> np.ndarray:
    """JPEG bytes -> (H, W, 3) float32 RGB in [0, 1] at ``size = (width, height)``."""
    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if image is None:
        raise ValueError("a shard frame does not decode as JPEG")
    return bgr_to_network(image, size)


def sample_to_tensors(
    sample: dict[str, Any], *, height: int, width: int, with_truth: bool = False
) -> dict[str, Any]:
    """One raw webdataset sample -> network-size tensors.

    Returns:
        ``rgb_tgt`` (3, H, W), ``rgb_ctx`` (2, 3, H, W) in ``CONTEXT_OFFSETS`` order, ``K``
        (3, 3) float32 at (H, W), and ``key``. With ``with_truth`` also ``session``,
        ``frame_indices`` (t-1, t, t+1), ``poses`` ((3, 4, 4) float64 ``T_world_cam`` or
        None) and ``depth_gt`` ((H_stored, W_stored) float32 metres, 0 = none, or None).
    """
    members = {k: v for k, v in sample.items() if not k.startswith("__")}
    stored = decode_sample(members)
    frames = [
        torch.from_numpy(decode_rgb(j, (width, height))).permute(2, 0, 1) for j in stored.jpegs
    ]  # prev, cur, next: each (3, H, W)
    K = scale_intrinsics(
        torch.as_tensor(stored.K, dtype=torch.float64), width / stored.width, height / stored.height
    ).float()
    tensors = {
        "rgb_tgt": frames[1],
        "rgb_ctx": torch.stack([frames[0], frames[2]]),
        "K": K,
        "key": sample["__key__"],
    }
    if with_truth:
        tensors |= {
            "session": stored.session,
            "frame_indices": stored.frame_indices,
            "poses": stored.poses,
            "depth_gt": stored.depth,
        }
    return tensors


def collate(samples: Sequence[dict[str, Any]]) -> Batch:
    return Batch(
        rgb_tgt=torch.stack([s["rgb_tgt"] for s in samples]),
        rgb_ctx=torch.stack([s["rgb_ctx"] for s in samples]),
        K=torch.stack([s["K"] for s in samples]),
    )


def collate_with_truth(samples: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """A ``Batch`` plus the per-sample truth lists (validation; sizes may differ)."""
    batch: dict[str, Any] = dict(collate(samples))
    for name in ("key", "session", "frame_indices", "poses", "depth_gt"):
        batch[name] = [s[name] for s in samples]
    return batch


def make_val_loader(
    urls: Sequence[str], *, batch_size: int, height: int, width: int, max_samples: int
) -> wds.DataPipeline:
    """An exact, ordered pass over the first ``max_samples`` samples of ``urls``.

    No resampling and no shuffling (docs/ecosystem.md #11: never resample an evaluation), decoded in
    the calling process: validation runs on rank 0 only and reads few samples. Batches follow
    ``collate_with_truth``; the last one may be short.
    """
    return wds.DataPipeline(
        wds.SimpleShardList(list(urls)),
        shard_to_samples(),
        wds.slice(max_samples),
        wds.map(functools.partial(sample_to_tensors, height=height, width=width, with_truth=True)),
        wds.batched(batch_size, collation_fn=collate_with_truth, partial=True),
    )


def _worker_seed(rank: int) -> int:
    info = torch.utils.data.get_worker_info()
    return rank * SEED_STRIDE + (info.id if info is not None else 0)


def _init_worker(_: int) -> None:
    cv2.setNumThreads(1)  # the loader's parallelism is its worker processes


def make_train_loader(
    urls: Sequence[str],
    *,
    rank: int,
    world_size: int,
    batch_size: int,
    num_batches: int,
    height: int,
    width: int,
    num_workers: int,
    seed: int,
    shuffle_buffer: int = DEFAULT_SHUFFLE_BUFFER,
) -> wds.WebLoader:
    """An endless, seeded loader yielding exactly ``num_batches`` ``Batch``es per epoch.

    Raises:
        ValueError: fewer shards than ranks (a rank would have nothing to read).
    """
    if len(urls) < world_size:
        raise ValueError(
            f"{len(urls)} shards cannot be split over {world_size} ranks; ingest "
            "with smaller shards (--shard-samples) or use fewer workers"
        )
    own = list(urls[rank::world_size])
    pipeline = wds.DataPipeline(
        wds.ResampledShards(
            own, seed=seed, deterministic=True, worker_seed=functools.partial(_worker_seed, rank)
        ),
        shard_to_samples(),
        wds.shuffle(shuffle_buffer, initial=min(SHUFFLE_INITIAL, shuffle_buffer), seed=seed),
        wds.map(functools.partial(sample_to_tensors, height=height, width=width)),
        wds.batched(batch_size, collation_fn=collate, partial=False),
    )
    loader = wds.WebLoader(
        pipeline,
        batch_size=None,
        num_workers=num_workers,
        worker_init_fn=_init_worker if num_workers else None,
        persistent_workers=num_workers > 0,
        # Forking a process that already runs thread pools (torch, OpenCV, an in-process Ray)
        # can deadlock the child; forkserver children start from a clean process.
        multiprocessing_context=LOADER_START_METHOD if num_workers else None,
    )
    return loader.with_epoch(num_batches)
