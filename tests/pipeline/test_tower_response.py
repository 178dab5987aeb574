"""The tower-response diagnostic: each pose tower's own answer and the truth at each stride,
checked on a straight world whose true motion is known by hand."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from pipeline.benchmarks.probe import World, strides_arg
from pipeline.benchmarks.tower_response import FORWARD, pair_vectors, tower_response
from pipeline.build import build_sfm_model
from pipeline.config import load_config


def straight_world(frames: int = 7, size: int = 64) -> World:
    """A camera driving 1 m a frame along its own +z past a wall 10 m away (random texture)."""
    poses = np.tile(np.eye(4), (frames, 1, 1))
    poses[:, 2, 3] = np.arange(frames, dtype=float)
    rgb = np.random.default_rng(0).integers(0, 256, (frames, size, size, 3), dtype=np.uint8)
    depth = np.full((frames, size, size), 10.0, dtype=np.float32)
    K = np.array([[size, 0, size / 2], [0, size, size / 2], [0, 0, 1]], dtype=np.float32)
    return World(rgb, [], depth, poses, K)


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    return build_sfm_model(load_config("cpu", overrides=["pose_net.fusion=mean"])).eval()


def test_the_truth_is_the_step_times_k_in_the_model_depth_units(model) -> None:
    world = straight_world()
    vectors = pair_vectors(model, world, 2, 2)  # pairs (0, 2), (2, 4), (4, 6)
    assert set(vectors) == {"rgb", "depth", "fused", "truth"}
    assert all(v.shape == (3, 6) for v in vectors.values())
    with torch.no_grad():
        frames = torch.from_numpy(world.frames[[0, 2, 4]]).movedim(-1, -3).float() / 255.0
        depth = model.depth_from_disp(model.depth_net(frames)[0])[:, 0]
    scales = depth.flatten(1).median(dim=1).values / 10.0  # oracle: median(pred) / 10 m
    # T_second_first sees the wall 2 m nearer: -2 m along z, in the model's units; no turn.
    expected = torch.zeros(3, 6)
    expected[:, FORWARD] = -2.0 * scales
    torch.testing.assert_close(vectors["truth"], expected, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(vectors["fused"], 0.5 * (vectors["rgb"] + vectors["depth"]))


def test_tower_response_summarises_each_stream_against_stride_1(model) -> None:
    response = tower_response(model, [straight_world()], (0, 1, 2), every=1)
    assert set(response) == {"rgb", "depth", "fused", "truth"}
    truth = response["truth"]
    assert truth["k=0"]["length"] == pytest.approx(0.0, abs=1e-6)
    assert truth["k=2"]["length_vs_1"] == pytest.approx(2.0, rel=0.05)  # the scale varies a little
    for rows in response.values():
        assert rows["k=1"]["length_vs_1"] == pytest.approx(1.0)
    fused, rgb, depth = (response[s]["k=1"]["forward"] for s in ("fused", "rgb", "depth"))
    assert fused == pytest.approx(0.5 * (rgb + depth), rel=1e-5)


def test_strides_must_be_non_negative_integers() -> None:
    assert strides_arg("0,1,2") == (0, 1, 2)
    for bad in ("1,x", "-1,1", ""):
        with pytest.raises(Exception, match="strides"):
            strides_arg(bad)
