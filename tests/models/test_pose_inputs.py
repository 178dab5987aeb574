"""The pose towers' input options: the difference input is the same function class as the
stacked frames, and GroupNorm takes the configured number of groups."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from models.pose_net import PoseNet


@pytest.mark.parametrize("gain", [1.0, 4.0])
def test_difference_input_is_an_invertible_map_of_the_frame_pair(gain: float) -> None:
    """A tower on (x1, g (x2 - x1)) with first-conv weights (a, b) computes what a tower on
    (x1, x2) computes with weights (a - g b, g b): the same function class."""
    torch.manual_seed(0)
    difference = PoseNet(two_stream=True, width_mult=0.5, pair_input="difference",
                         difference_gain=gain).eval()  # fmt: skip
    frames = PoseNet(two_stream=True, width_mult=0.5).eval()
    frames.load_state_dict(difference.state_dict())
    for tower in ("rgb_tower", "depth_tower"):
        conv: nn.Conv2d = getattr(frames, tower).layers[0]
        half = conv.in_channels // 2
        a, b = conv.weight.data[:, :half].clone(), conv.weight.data[:, half:].clone()
        conv.weight.data[:, :half] = a - gain * b
        conv.weight.data[:, half:] = gain * b
    rgb = torch.rand(2, 2, 3, 64, 64) * 2 - 1
    depth = torch.rand(2, 2, 1, 64, 64)
    args = (rgb[:, 0], rgb[:, 1], depth[:, 0], depth[:, 1])
    torch.testing.assert_close(difference(*args), frames(*args), rtol=1e-4, atol=1e-6)
    # And it is not the same net on the same weights: the input map does change the output.
    plain = PoseNet(two_stream=True, width_mult=0.5).eval()
    plain.load_state_dict(difference.state_dict())
    assert not torch.allclose(plain(*args), difference(*args))


@pytest.mark.parametrize(("groups", "expected"), [(16, [8, 16, 16, 16, 16, 16, 16]),
                                                  (2, [2] * 7), (1, [1] * 7)])  # fmt: skip
def test_tower_group_norm_takes_the_configured_groups(groups: int, expected: list[int]) -> None:
    net = PoseNet(two_stream=False, width_mult=0.5, group_norm=True, group_norm_groups=groups)
    norms = [m for m in net.rgb_tower.layers if isinstance(m, nn.GroupNorm)]
    assert [m.num_groups for m in norms] == expected


def test_bad_input_options_are_refused() -> None:
    with pytest.raises(ValueError, match="pair_input"):
        PoseNet(pair_input="sum")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="group_norm_groups"):
        PoseNet(group_norm_groups=0)


@pytest.mark.parametrize(("group_norm", "depth_group_norm", "expected"),
                         [(False, True, (0, 7)), (True, False, (7, 0)), (True, None, (7, 7)),
                          (False, None, (0, 0))])  # fmt: skip
def test_depth_tower_group_norm_is_set_apart_from_the_rgb_tower(
    group_norm: bool, depth_group_norm: bool | None, expected: tuple[int, int]
) -> None:
    net = PoseNet(two_stream=True, width_mult=0.5, group_norm=group_norm,
                  depth_group_norm=depth_group_norm)  # fmt: skip
    assert net.depth_tower is not None
    counts = tuple(sum(isinstance(m, nn.GroupNorm) for m in tower.layers)
                   for tower in (net.rgb_tower, net.depth_tower))  # fmt: skip
    assert counts == expected
