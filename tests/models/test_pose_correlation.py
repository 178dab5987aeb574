"""The correlation RGB tower (an extra arm, not the paper's): its correlation layer against a
direct per-pixel loop, and the tower's shapes, gradients and options."""

from __future__ import annotations

import pytest
import torch

from models.pose_net import (
    CORRELATION_MAX_DISPLACEMENT,
    CorrelationTower,
    PoseNet,
    local_correlation,
    unit_features,
)


def test_local_correlation_matches_a_direct_loop() -> None:
    """Oracle: channel (dy + d)(2d + 1) + (dx + d) at (y, x) is mean_c a[c, y, x] b[c, y + dy,
    x + dx], with b zero outside the map."""
    torch.manual_seed(0)
    a, b, d = torch.randn(2, 3, 5, 6), torch.randn(2, 3, 5, 6), 2
    costs = local_correlation(a, b, d)
    assert costs.shape == (2, 25, 5, 6)
    for dy in range(-d, d + 1):
        for dx in range(-d, d + 1):
            for y in range(5):
                for x in range(6):
                    inside = 0 <= y + dy < 5 and 0 <= x + dx < 6
                    want = (a[:, :, y, x] * b[:, :, y + dy, x + dx]).mean(1) if inside else 0.0
                    got = costs[:, (dy + d) * (2 * d + 1) + (dx + d), y, x]
                    torch.testing.assert_close(got, torch.as_tensor(want).expand(2) + 0 * got)


def test_local_correlation_peaks_at_the_shift_between_the_maps() -> None:
    """b is a shifted by (2, -1): the best-matching displacement at interior pixels is (2, -1)."""
    torch.manual_seed(1)
    a = torch.randn(1, 256, 12, 12)  # many channels: chance matches stay far below
    b = torch.roll(a, shifts=(2, -1), dims=(2, 3))  # b[y + 2, x - 1] = a[y, x]
    costs = local_correlation(a, b, 3)
    best = costs[0, :, 4:8, 4:8].argmax(dim=0)  # (4, 4) displacement indices
    dy, dx = best // 7 - 3, best % 7 - 3
    assert (dy == 2).all() and (dx == -1).all()


def test_correlation_tower_shapes_and_gradients_reach_both_frames() -> None:
    torch.manual_seed(0)
    net = PoseNet(two_stream=True, width_mult=0.5, group_norm=True, group_norm_groups=2,
                  rgb_tower="correlation")  # fmt: skip
    assert isinstance(net.rgb_tower, CorrelationTower)
    costs = (2 * CORRELATION_MAX_DISPLACEMENT + 1) ** 2
    assert net.rgb_tower.layers[0].in_channels == costs + net.rgb_tower.encoder[-3].out_channels
    first = torch.rand(2, 3, 64, 64, requires_grad=True)
    second = torch.rand(2, 3, 64, 64, requires_grad=True)
    depth = torch.rand(2, 2, 1, 64, 64)
    pose = net(first, second, depth[:, 0], depth[:, 1])
    assert pose.shape == (2, 6)
    pose.abs().sum().backward()
    assert first.grad is not None and first.grad.abs().sum() > 0
    assert second.grad is not None and second.grad.abs().sum() > 0
    assert net.input_layers()["rgb"] is net.rgb_tower.encoder[0]


def test_correlation_tower_sees_a_static_pair_differently_from_a_moving_one() -> None:
    """Untrained, it already answers (I, I) and (I, shifted I) differently: the comparison is
    built in (the paper tower on stacked frames must learn it)."""
    torch.manual_seed(0)
    net = PoseNet(two_stream=False, width_mult=0.5, rgb_tower="correlation").eval()
    image = torch.rand(1, 3, 64, 64)
    moved = torch.roll(image, shifts=4, dims=3)
    assert not torch.allclose(net(image, image), net(image, moved))


def test_unknown_rgb_tower_is_refused() -> None:
    with pytest.raises(ValueError, match="rgb_tower"):
        PoseNet(rgb_tower="flownet")  # type: ignore[arg-type]


def test_unit_features_make_the_correlation_a_coefficient() -> None:
    """A map against itself correlates 1 at zero displacement, against its negative -1, and
    every cost lies in [-1, 1], whatever the features' level and scale."""
    torch.manual_seed(2)
    a = 5.0 + 3.0 * torch.rand(2, 8, 6, 6)  # positive and offset, like post-ReLU features
    d, centre = 1, 4  # 3 x 3 displacements, (0, 0) in the middle
    same = local_correlation(unit_features(a), unit_features(a), d)
    opposite = local_correlation(unit_features(a), unit_features(-a), d)
    torch.testing.assert_close(same[:, centre], torch.ones(2, 6, 6), atol=1e-4, rtol=0)
    torch.testing.assert_close(opposite[:, centre], -torch.ones(2, 6, 6), atol=1e-4, rtol=0)
    assert same.abs().max() <= 1 + 1e-4
