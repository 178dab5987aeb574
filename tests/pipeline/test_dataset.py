"""The shard loader: equal steps per rank from uneven shards, disjoint data, batch contract."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from ingest.schema import ShardSample
from ingest.shards import write_session_shards
from pipeline.dataset import batches_per_epoch, make_train_loader, sample_to_tensors, shard_urls

K = np.array([[60.0, 0, 39.5], [0, 60.0, 29.5], [0, 0, 1]])  # for 80x60 frames


FRAME_STEP, SESSION_STEP = 60, 40  # far apart enough to survive JPEG's colour rounding


def jpeg(session: int, frame: int) -> bytes:
    """A flat frame whose red level encodes its position (t-1, t, t+1) and green its session."""
    image = np.zeros((60, 80, 3), np.uint8)
    image[..., 2] = 30 + FRAME_STEP * frame  # OpenCV is BGR: channel 2 is red
    image[..., 1] = SESSION_STEP * session
    return cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 100])[1].tobytes()


def frame_of(image: torch.Tensor) -> int:
    return round((float(image[0].mean()) * 255 - 30) / FRAME_STEP)


def session_of(image: torch.Tensor) -> int:
    return round(float(image[1].mean()) * 255 / SESSION_STEP)


@pytest.fixture(scope="module")
def shards_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Five sessions of uneven length (shards of 7, 3, 12, 5 and 2 samples) + summary.json."""
    root = tmp_path_factory.mktemp("shards")
    shards = []
    for s, count in enumerate((7, 3, 12, 5, 2)):
        samples = [
            ShardSample(
                session=f"s{s}",
                frame_indices=(t - 1, t, t + 1),
                timestamps_s=(0.1 * t - 0.1, 0.1 * t, 0.1 * t + 0.1),
                jpegs=(jpeg(s, 0), jpeg(s, 1), jpeg(s, 2)),
                width=80,
                height=60,
                K=K,
                source="sessions",
            )
            for t in range(1, count + 1)
        ]
        for info in write_session_shards(samples, root=str(root), split="train", session=f"s{s}"):
            shards.append({"name": info.name, "num_samples": info.num_samples, "split": "train"})
    (root / "summary.json").write_text(json.dumps({"schema_version": 1, "shards": shards}))
    return root


def test_shard_urls_and_epoch_length(shards_root: Path, tmp_path: Path) -> None:
    urls, num_samples = shard_urls(shards_root, "train")
    assert len(urls) == 5 and num_samples == 29
    assert batches_per_epoch(29, world_size=2, batch_size=4) == 3
    with pytest.raises(ValueError, match="cannot fill"):
        batches_per_epoch(3, world_size=2, batch_size=4)
    with pytest.raises(ValueError, match="no 'val' shards"):
        shard_urls(shards_root, "val")
    with pytest.raises(ValueError, match=r"summary\.json does not exist"):
        shard_urls(tmp_path, "train")


def test_sample_decodes_to_network_size_with_scaled_intrinsics(shards_root: Path) -> None:
    urls, _ = shard_urls(shards_root, "train")
    import webdataset as wds

    raw = next(iter(wds.WebDataset(urls[:1], shardshuffle=False)))
    sample = sample_to_tensors(raw, height=30, width=40)
    assert sample["rgb_tgt"].shape == (3, 30, 40) and sample["rgb_ctx"].shape == (2, 3, 30, 40)
    # Contexts are (t-1, t+1) around the target t, in that order.
    positions = [
        frame_of(sample["rgb_ctx"][0]),
        frame_of(sample["rgb_tgt"]),
        frame_of(sample["rgb_ctx"][1]),
    ]
    assert positions == [0, 1, 2]
    # Half the size: f halves, c follows the half-pixel rule (39.5 + 0.5) / 2 - 0.5 = 19.5.
    torch.testing.assert_close(
        sample["K"], torch.tensor([[30.0, 0, 19.5], [0, 30.0, 14.5], [0, 0, 1]])
    )


@pytest.mark.slow
def test_every_rank_takes_the_same_number_of_batches_from_disjoint_shards(
    shards_root: Path,
) -> None:
    urls, num_samples = shard_urls(shards_root, "train")
    batch_size, world = 2, 2
    steps = batches_per_epoch(num_samples, world_size=world, batch_size=batch_size)
    seen: list[set[int]] = []
    for rank in range(world):
        loader = make_train_loader(
            urls,
            rank=rank,
            world_size=world,
            batch_size=batch_size,
            num_batches=steps,
            height=30,
            width=40,
            num_workers=2,
            seed=0,
        )
        ids: set[int] = set()
        for _epoch in range(2):
            batches = list(loader)
            assert len(batches) == steps  # uneven shards, equal steps
            for batch in batches:
                assert batch["rgb_tgt"].shape == (batch_size, 3, 30, 40)
                assert batch["rgb_ctx"].shape == (batch_size, 2, 3, 30, 40)
                assert batch["K"].shape == (batch_size, 3, 3)
                ids.update(session_of(image) for image in batch["rgb_tgt"])
        seen.append(ids)
    # Rank 0 reads sessions 0, 2, 4 and rank 1 sessions 1, 3: no overlap.
    assert seen[0] <= {0, 2, 4} and seen[1] <= {1, 3}
    assert seen[0] and seen[1]


@pytest.mark.slow
def test_loader_is_reproducible_for_a_seed(shards_root: Path) -> None:
    urls, _ = shard_urls(shards_root, "train")

    def first_batches(seed: int) -> list[torch.Tensor]:
        loader = make_train_loader(
            urls,
            rank=0,
            world_size=1,
            batch_size=3,
            num_batches=3,
            height=30,
            width=40,
            num_workers=1,
            seed=seed,
        )
        return [b["rgb_tgt"] for b in loader]

    a, b, c = first_batches(0), first_batches(0), first_batches(1)
    assert all(torch.equal(x, y) for x, y in zip(a, b, strict=True))
    assert not all(torch.equal(x, y) for x, y in zip(a, c, strict=True))


def test_too_few_shards_for_the_ranks_is_an_error(shards_root: Path) -> None:
    urls, _ = shard_urls(shards_root, "train")
    with pytest.raises(ValueError, match="cannot be split over 8 ranks"):
        make_train_loader(
            urls,
            rank=0,
            world_size=8,
            batch_size=1,
            num_batches=1,
            height=30,
            width=40,
            num_workers=0,
            seed=0,
        )
