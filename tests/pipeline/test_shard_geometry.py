"""The data path keeps geometry intact: synthetic KITTI-layout frames -> ingest (with a resize)
-> shards -> the loader's network-size images and scaled intrinsics. Warping each context into
the target with the renderer's exact depth and the shards' exact poses, through the training
warp (``models.geometry.warp_image``), must explain the target far better than no motion: any
error in K scaling, pose convention or context order shows up here."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from ingest.run import ingest_sequential
from ingest.session import IngestOptions
from ingest.synthetic import SynthConfig, write_dataset
from models.geometry import warp_image
from pipeline.dataset import make_val_loader, shard_urls

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def shards(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("shard_geometry")
    write_dataset(
        SynthConfig(num_sequences=1, num_frames=8, width=160, height=120, seed=9, num_movers=0),
        "kitti",
        root / "src",
    )
    # Stored at 128x96, read at 96x64: K is scaled twice, with different factors per axis.
    options = IngestOptions(resize=(128, 96), val_fraction=0.0, val_sessions=("00",))
    ingest_sequential("kitti-odometry", root / "src", str(root / "shards"), options)
    return root / "shards"


def _masked_l1(a: torch.Tensor, b: torch.Tensor, valid: torch.Tensor) -> float:
    return float(((a - b).abs().mean(1, keepdim=True) * valid).sum() / valid.sum())


def test_exact_depth_and_poses_explain_the_target(shards: Path) -> None:
    urls, _ = shard_urls(shards, "val")
    height, width = 64, 96
    batches = make_val_loader(urls, batch_size=8, height=height, width=width, max_samples=6)
    checked = 0
    for batch in batches:
        for i in range(len(batch["rgb_tgt"])):
            poses, depth = batch["poses"][i], batch["depth_gt"][i]
            assert poses is not None and depth is not None
            # GT depth is at the stored size; bring it to the network size (nearest: no mixing).
            depth_t = torch.from_numpy(depth)[None, None]
            depth_t = torch.nn.functional.interpolate(depth_t, size=(height, width), mode="nearest")
            valid = (depth_t > 0).float()
            depth_t = torch.where(depth_t > 0, depth_t, torch.full_like(depth_t, 1e3))
            target, K = batch["rgb_tgt"][i : i + 1], batch["K"][i : i + 1]
            for context, member in ((0, 0), (1, 2)):  # rgb_ctx order is (t-1, t+1)
                T_ctx_tgt = np.linalg.inv(poses[member]) @ poses[1]
                source = batch["rgb_ctx"][i : i + 1, context]
                warped, _ = warp_image(
                    source, depth_t, torch.from_numpy(T_ctx_tgt).float()[None], K,
                    padding_mode="border",
                )  # fmt: skip
                exact, still = _masked_l1(warped, target, valid), _masked_l1(source, target, valid)
                assert exact < 0.7 * still, (i, context, exact, still)
            checked += 1
    assert checked == 6
