"""Exported depth and pose programs give the eager model's outputs, for any batch size."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from pipeline.build import build_sfm_model
from pipeline.config import load_config
from pipeline.export import export_models, load_program


@pytest.mark.slow
@pytest.mark.parametrize("two_stream", [True, False])
def test_exported_programs_match_eager(tmp_path: Path, two_stream: bool) -> None:
    cfg = load_config(
        "cpu",
        overrides=[
            "depth_net.width_mult=0.25",
            "pose_net.width_mult=0.25",
            f"pose_net.two_stream={str(two_stream).lower()}",
        ],
    )
    model = build_sfm_model(cfg)
    model.train()  # export must not depend on (or change) the mode it is called in
    paths = export_models(model, 48, 64, tmp_path)
    assert model.training
    depth_program, pose_program = load_program(paths["depth"]), load_program(paths["pose"])
    model.eval()
    for batch in (1, 3):
        first, second = torch.rand(batch, 3, 48, 64), torch.rand(batch, 3, 48, 64)
        with torch.no_grad():
            eager_depth = model.predict_depth(first)
            disps = (
                (model.depth_net(first)[0], model.depth_net(second)[0])
                if two_stream
                else (None, None)
            )
            eager_pose = model.predict_pose(first, second, *disps)
            torch.testing.assert_close(depth_program(first), eager_depth, atol=1e-5, rtol=1e-5)
            exported_pose = pose_program(first, second)
        assert exported_pose.shape == (batch, 4, 4)
        torch.testing.assert_close(exported_pose, eager_pose, atol=1e-6, rtol=1e-5)
    # A rigid transform comes out.
    R = exported_pose[:, :3, :3]
    torch.testing.assert_close(
        R @ R.transpose(1, 2), torch.eye(3).expand(3, 3, 3), atol=1e-5, rtol=0
    )
