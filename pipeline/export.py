"""Export trained networks for deployment as ``torch.export`` programs (``.pt2``).

Two self-contained programs, each with a dynamic batch dimension at the training image size:

- ``depth.pt2``: ``image (B, 3, H, W) in [0, 1] -> depth (B, 1, H, W)`` (network units; the
  monocular scale is arbitrary).
- ``pose.pt2``: ``(rgb_first, rgb_second) (B, 3, H, W) in [0, 1] -> T_second_first (B, 4, 4)``,
  the motion between two temporally ordered frames in the project's convention
  (``models/geometry.py``). A two-stream model runs its depth net inside the program, so the
  caller passes images only.

``torch.export`` (not TorchScript or ONNX): it is what runs here without extra packages, and
the programs load with ``torch.export.load`` in any process with the same torch.
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import nn

from models.sfm import SfMModel

DEPTH_PROGRAM = "depth.pt2"
POSE_PROGRAM = "pose.pt2"
MIN_EXPORT_BATCH = 1  # the programs accept any batch >= 1
# The example batch must not be 1: torch.export would specialise a size-1 dimension to 1.
EXAMPLE_BATCH = 2


class DepthPredictor(nn.Module):
    """Scale-0 depth of a batch of images (inference, no augmentation)."""

    def __init__(self, model: SfMModel) -> None:
        super().__init__()
        self.model = model

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        return self.model.predict_depth(image)


class PosePredictor(nn.Module):
    """``T_second_first`` of two temporally ordered frames (inference, no augmentation)."""

    def __init__(self, model: SfMModel) -> None:
        super().__init__()
        self.model = model

    def forward(self, rgb_first: torch.Tensor, rgb_second: torch.Tensor) -> torch.Tensor:
        disp_first = disp_second = None
        if self.model.pose_net.two_stream:
            disp_first = self.model.depth_net(rgb_first)[0]
            disp_second = self.model.depth_net(rgb_second)[0]
        return self.model.predict_pose(rgb_first, rgb_second, disp_first, disp_second)


def export_models(model: SfMModel, height: int, width: int, out_dir: str | Path) -> dict[str, Path]:
    """Export the depth and pose programs of ``model`` for ``height`` x ``width`` images.

    Returns:
        ``{"depth": path, "pose": path}``.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    was_training = model.training
    model.eval()
    batch = torch.export.Dim("batch", min=MIN_EXPORT_BATCH)
    example = torch.rand(EXAMPLE_BATCH, 3, height, width)
    try:
        depth = torch.export.export(
            DepthPredictor(model), (example,), dynamic_shapes={"image": {0: batch}}
        )
        pose = torch.export.export(
            PosePredictor(model),
            (example, example.flip(-1)),
            dynamic_shapes={"rgb_first": {0: batch}, "rgb_second": {0: batch}},
        )
    finally:
        model.train(was_training)
    paths = {"depth": out / DEPTH_PROGRAM, "pose": out / POSE_PROGRAM}
    torch.export.save(depth, paths["depth"])
    torch.export.save(pose, paths["pose"])
    return paths


def load_program(path: str | Path) -> nn.Module:
    """Load an exported program as a callable module."""
    return torch.export.load(Path(path)).module()
