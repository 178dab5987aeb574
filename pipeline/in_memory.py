"""In-memory (t-1, t, t+1) samples of rendered sequences, for the demo and for tests.

Training at scale reads webdataset shards; this is the small-data path that needs no files.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from models.sfm import SfMModel
from pipeline.batch import Batch
from pipeline.metrics import eigen_depth_metrics


@dataclass(frozen=True)
class TripletSet:
    """Consecutive-frame samples: target k with contexts k-1 and k+1 of the same sequence.

    Attributes:
        rgb_tgt: (S, 3, H, W) float32 in [0, 1].
        rgb_ctx: (S, 2, 3, H, W), offsets (-1, +1).
        K: (S, 3, 3).
        depth_tgt: (S, H, W) ground-truth z-depth of the targets, 0 = no value.
    """

    rgb_tgt: torch.Tensor
    rgb_ctx: torch.Tensor
    K: torch.Tensor
    depth_tgt: torch.Tensor

    @classmethod
    def from_sequence(cls, rgb: np.ndarray, depth: np.ndarray, K: np.ndarray) -> TripletSet:
        """Build every full triplet of one sequence (frames 1..F-2 as targets).

        Args:
            rgb: (F, H, W, 3) uint8 frames in time order.
            depth: (F, H, W) float32 z-depth, 0 = no value.
            K: (3, 3) intrinsics of the frames.
        """
        if len(rgb) < 3:
            raise ValueError(f"a triplet needs 3 frames, the sequence has {len(rgb)}")
        frames = torch.from_numpy(rgb).permute(0, 3, 1, 2).float() / 255.0  # (F, 3, H, W)
        depth_t = torch.from_numpy(depth)  # (F, H, W)
        targets = torch.arange(1, len(rgb) - 1)
        return cls(
            rgb_tgt=frames[targets],
            rgb_ctx=torch.stack([frames[targets - 1], frames[targets + 1]], dim=1),
            K=torch.as_tensor(K, dtype=torch.float32).expand(len(targets), 3, 3).clone(),
            depth_tgt=depth_t[targets],
        )

    @classmethod
    def concat(cls, sets: Sequence[TripletSet]) -> TripletSet:
        return cls(
            *(
                torch.cat([getattr(s, name) for s in sets])
                for name in ("rgb_tgt", "rgb_ctx", "K", "depth_tgt")
            )
        )

    def __len__(self) -> int:
        return len(self.rgb_tgt)

    def batch(self, indices: torch.Tensor | np.ndarray) -> Batch:
        index = torch.as_tensor(indices, dtype=torch.long)
        return Batch(rgb_tgt=self.rgb_tgt[index], rgb_ctx=self.rgb_ctx[index], K=self.K[index])

    def sample(self, batch_size: int, rng: np.random.Generator) -> Batch:
        """A random batch of distinct samples."""
        return self.batch(rng.choice(len(self), size=min(batch_size, len(self)), replace=False))


@torch.no_grad()
def evaluate_heldout(model: SfMModel, data: TripletSet, *, batch_size: int = 8) -> dict[str, float]:
    """Photometric loss and median-scaled depth abs rel of ``model`` on ``data`` (eval mode).

    ``abs_rel_constant`` is the same metric for a constant prediction, the baseline any
    learned depth must beat.
    """
    was_training = model.training
    model.eval()
    photometric, predictions = [], []
    for start in range(0, len(data), batch_size):
        batch = data.batch(np.arange(start, min(start + batch_size, len(data))))
        out = model(batch["rgb_tgt"], batch["rgb_ctx"], batch["K"])
        photometric.append(float(out.loss.photometric) * len(batch["rgb_tgt"]))
        predictions.append(out.depth[:, 0])
    model.train(was_training)
    predicted = list(torch.cat(predictions).numpy())
    gt = list(data.depth_tgt.numpy())
    constant = [np.ones_like(p) for p in predicted]
    # Full synthetic frames: the Garg crop is a KITTI-LiDAR convention, not used here.
    learned = eigen_depth_metrics(gt, predicted, garg_crop=False).metrics
    baseline = eigen_depth_metrics(gt, constant, garg_crop=False).metrics
    return {
        "photometric": sum(photometric) / len(data),
        "abs_rel": learned["abs_rel"],
        "abs_rel_constant": baseline["abs_rel"],
    }
