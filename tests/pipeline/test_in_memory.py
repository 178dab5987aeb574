"""In-memory triplets: frame order, batching, held-out evaluation."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from pipeline.build import build_sfm_model
from pipeline.config import load_config
from pipeline.in_memory import TripletSet, evaluate_heldout


def numbered_sequence(num_frames: int, size: int = 16) -> tuple[np.ndarray, np.ndarray]:
    """Frames whose pixels all equal their index, so order can be read back."""
    rgb = np.stack([np.full((size, size, 3), k, np.uint8) for k in range(num_frames)])
    depth = np.stack([np.full((size, size), 1.0 + k, np.float32) for k in range(num_frames)])
    return rgb, depth


def test_triplets_are_consecutive_frames_in_offset_order() -> None:
    rgb, depth = numbered_sequence(6)
    data = TripletSet.from_sequence(rgb, depth, np.eye(3))
    assert len(data) == 4  # targets 1..4
    frame = lambda t: round(float(t.flatten()[0]) * 255)  # noqa: E731
    for i in range(4):
        assert frame(data.rgb_tgt[i]) == i + 1
        assert frame(data.rgb_ctx[i, 0]) == i  # offset -1
        assert frame(data.rgb_ctx[i, 1]) == i + 2  # offset +1
        assert float(data.depth_tgt[i, 0, 0]) == 2.0 + i
    both = TripletSet.concat([data, data])
    assert len(both) == 8 and both.K.shape == (8, 3, 3)
    batch = both.sample(5, np.random.default_rng(0))
    assert batch["rgb_tgt"].shape == (5, 3, 16, 16) and batch["rgb_ctx"].shape == (5, 2, 3, 16, 16)
    with pytest.raises(ValueError, match="3 frames"):
        TripletSet.from_sequence(rgb[:2], depth[:2], np.eye(3))


def test_evaluate_heldout_reports_loss_and_depth_error_against_baseline() -> None:
    rng = np.random.default_rng(1)
    rgb = rng.integers(0, 255, (5, 32, 32, 3), dtype=np.uint8)
    depth = rng.uniform(2.0, 30.0, (5, 32, 32)).astype(np.float32)
    K = np.array([[20.0, 0, 15.5], [0, 20.0, 15.5], [0, 0, 1]])
    data = TripletSet.from_sequence(rgb, depth, K)
    cfg = load_config("cpu", overrides=["depth_net.width_mult=0.25", "pose_net.width_mult=0.25"])
    model = build_sfm_model(cfg)
    model.train()
    result = evaluate_heldout(model, data, batch_size=2)
    assert model.training  # restored
    assert set(result) == {"photometric", "abs_rel", "abs_rel_constant"}
    assert result["photometric"] > 0.0
    # Uniform GT g on [2, 30] against the median-scaled constant 16: by hand,
    # E|g - 16| / g = 16 (ln 8 - ln(30 / 16)) / 28 = 0.829 (sampling noise ~1e-2).
    assert abs(result["abs_rel_constant"] - 0.829) < 0.03
    assert torch.isfinite(torch.tensor(result["abs_rel"]))
