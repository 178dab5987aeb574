"""DispNet and the pose net: shapes at the paper's and KITTI-like sizes, ranges, modes."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from models.depth_net import DispNet, disp_to_depth, disp_to_inv_depth
from models.pose_net import POSE_OUTPUT_SCALE, PoseNet, depth_stream_input

GOLDEN = Path(__file__).resolve().parents[1] / "golden"


@pytest.mark.parametrize(("height", "width"), [(320, 320), (375, 1242)])
def test_dispnet_scales_at_paper_and_kitti_sizes(height: int, width: int) -> None:
    # 320 is not a multiple of 128 and 375 is odd: the decoder must crop, not crash.
    net = DispNet(width_mult=0.25)
    with torch.no_grad():
        disps = net(torch.rand(1, 3, height, width))
    assert len(disps) == 4
    expected = [(height, width)]
    for _ in range(3):
        h, w = expected[-1]
        expected.append(((h + 1) // 2, (w + 1) // 2))  # stride-2 convs give ceil(s / 2)
    assert [tuple(d.shape[-2:]) for d in disps] == expected
    for disp in disps:
        assert disp.shape[:2] == (1, 1)
        assert float(disp.min()) > 0.0 and float(disp.max()) < 1.0


def test_dispnet_parameter_count_matches_the_spec_table() -> None:
    # Count written out from docs/method.md a.2 (not from our code): encoder stages conv(k, in, w)
    # + conv(k, w, w); decoder upconv 3x3 + iconv 3x3 over [upconv, skip, upsampled disp];
    # 3x3 heads on iconv4..1. A wrong width, kernel or skip shows up here.
    def conv(k: int, cin: int, cout: int) -> int:
        return k * k * cin * cout + cout

    enc = [32, 64, 128, 256, 512, 512, 512]
    kernels = [7, 5, 3, 3, 3, 3, 3]
    total, cin = 0, 3
    for width, k in zip(enc, kernels, strict=True):
        total += conv(k, cin, width) + conv(k, width, width)
        cin = width
    dec = [512, 512, 256, 128, 64, 32, 16]
    skips = [512, 512, 256, 128, 64, 32, 0]  # enc6b .. enc1b, none for stage 1
    disp_in = [0, 0, 0, 0, 1, 1, 1]  # stages 3, 2, 1 get the upsampled disparity
    for width, skip, extra in zip(dec, skips, disp_in, strict=True):
        total += conv(3, cin, width) + conv(3, width + skip + extra, width)
        cin = width
    total += sum(conv(3, w, 1) for w in (128, 64, 32, 16))
    assert sum(p.numel() for p in DispNet().parameters()) == total


def test_width_multiplier_shrinks_network() -> None:
    full = sum(p.numel() for p in DispNet(width_mult=1.0).parameters())
    half = sum(p.numel() for p in DispNet(width_mult=0.5).parameters())
    assert 0.2 < half / full < 0.3  # channels halve, conv weights quarter


def test_dispnet_group_norm_sits_between_every_conv_and_its_relu() -> None:
    plain, normed = DispNet(width_mult=0.25), DispNet(width_mult=0.25, group_norm=True)
    convs = (torch.nn.Conv2d, torch.nn.ConvTranspose2d)
    for net, expected in ((plain, 0), (normed, 1)):
        blocks = [m for m in net.modules() if isinstance(m, torch.nn.Sequential)
                  and isinstance(m[0], convs) and isinstance(m[-1], torch.nn.ReLU)]  # fmt: skip
        assert len(blocks) == 2 * 7 + 2 * 7  # encoder conv pairs, decoder upconvs and iconvs
        for block in blocks:
            norms = [m for m in block if isinstance(m, torch.nn.GroupNorm)]
            assert len(norms) == expected
            assert all(n.num_channels == block[0].out_channels for n in norms)
    # The plain net's parameter names are those of every checkpoint written before the option.
    assert set(plain.state_dict()) <= set(normed.state_dict())
    with torch.no_grad():
        disps = normed(torch.rand(2, 3, 64, 64))
    assert [tuple(d.shape) for d in disps] == [(2, 1, 64 // 2**s, 64 // 2**s) for s in range(4)]


def test_disp_to_depth_mappings() -> None:
    disp = torch.tensor([0.0, 0.5, 1.0]).view(1, 1, 1, 3)
    depth = disp_to_depth(disp, mapping="minmax", min_depth=0.1, max_depth=100.0)
    torch.testing.assert_close(depth[0, 0, 0, [0, 2]], torch.tensor([100.0, 0.1]))
    inv = disp_to_inv_depth(disp, mapping="sfmlearner", min_depth=0.1, max_depth=100.0)
    torch.testing.assert_close(inv.flatten(), torch.tensor([0.01, 5.01, 10.01]))


@pytest.mark.parametrize("two_stream", [True, False])
@pytest.mark.parametrize("fusion", ["mean", "learned", "concat"])
@pytest.mark.parametrize(("height", "width"), [(320, 320), (375, 1242)])
def test_pose_net_output_shape_and_scale(
    two_stream: bool, fusion: str, height: int, width: int
) -> None:
    net = PoseNet(two_stream=two_stream, fusion=fusion, width_mult=0.25)
    rgb = torch.rand(2, 3, height, width) * 2 - 1
    depth = torch.rand(2, 1, height, width) if two_stream else None
    with torch.no_grad():
        pose = net(rgb, rgb.flip(-1), depth, depth)
    assert pose.shape == (2, 6)
    # The 0.01 output scale keeps initial motion small (tower activations are O(1)).
    assert float(pose.abs().max()) < 50 * POSE_OUTPUT_SCALE


def test_two_stream_pose_net_uses_the_depth_stream() -> None:
    net = PoseNet(two_stream=True, width_mult=0.25)
    rgb = torch.rand(1, 3, 64, 64)
    depth_a, depth_b = torch.rand(1, 1, 64, 64), torch.rand(1, 1, 64, 64)
    with torch.no_grad():
        first = net(rgb, rgb, depth_a, depth_b)
        second = net(rgb, rgb, depth_b, depth_a)
    assert not torch.allclose(first, second)
    with pytest.raises(ValueError, match="needs depth"):
        net(rgb, rgb)


def test_rgb_only_pose_net_has_no_depth_tower() -> None:
    net = PoseNet(two_stream=False, width_mult=0.25)
    assert net.depth_tower is None
    names = {name.split(".")[0] for name, _ in net.named_parameters()}
    assert names == {"rgb_tower", "rgb_head"}


def test_tower_predictions_are_what_the_fusion_combines() -> None:
    rgb_a, rgb_b = torch.rand(2, 3, 64, 64), torch.rand(2, 3, 64, 64)
    depth_a, depth_b = torch.rand(2, 1, 64, 64), torch.rand(2, 1, 64, 64)
    torch.manual_seed(0)
    mean = PoseNet(two_stream=True, fusion="mean", width_mult=0.25)
    learned = PoseNet(two_stream=True, fusion="learned", width_mult=0.25)
    assert learned.fusion_logits is not None
    with torch.no_grad():
        learned.fusion_logits.copy_(torch.tensor([1.0, -1.0]))
        towers = mean.tower_predictions(rgb_a, rgb_b, depth_a, depth_b)
        assert set(towers) == {"rgb", "depth"}
        assert not torch.allclose(towers["rgb"], towers["depth"])
        # Oracle: the mean of the two towers' own vectors, and a softmax weighting of them.
        fused = mean(rgb_a, rgb_b, depth_a, depth_b)
        torch.testing.assert_close(fused, 0.5 * (towers["rgb"] + towers["depth"]))
        own = learned.tower_predictions(rgb_a, rgb_b, depth_a, depth_b)
        w = torch.softmax(torch.tensor([1.0, -1.0]), dim=0)
        torch.testing.assert_close(
            learned(rgb_a, rgb_b, depth_a, depth_b), w[0] * own["rgb"] + w[1] * own["depth"]
        )
        rgb_only = PoseNet(two_stream=False, width_mult=0.25)
        alone = rgb_only.tower_predictions(rgb_a, rgb_b)
        assert set(alone) == {"rgb"}
        torch.testing.assert_close(rgb_only(rgb_a, rgb_b), alone["rgb"])
        # ``fuse`` of the towers' own answers is the forward pass, for every fusion with them.
        for net, own_towers in ((mean, towers), (learned, own), (rgb_only, alone)):
            torch.testing.assert_close(net.fuse(own_towers), net(rgb_a, rgb_b, depth_a, depth_b)
                                       if net.two_stream else net(rgb_a, rgb_b))  # fmt: skip
    concat = PoseNet(two_stream=True, fusion="concat", width_mult=0.25)
    with pytest.raises(ValueError, match="concat"):
        concat.tower_predictions(rgb_a, rgb_b, depth_a, depth_b)
    with pytest.raises(ValueError, match="concat"):
        concat.fuse(towers)


def test_pose_tower_is_eight_convolutions() -> None:
    # Paper section 3.2: "8 convolutional layers plus a final average pooling layer".
    net = PoseNet(two_stream=True, fusion="mean")
    for tower, head in ((net.rgb_tower, net.rgb_head), (net.depth_tower, net.depth_head)):
        convs = [m for m in tower.modules() if isinstance(m, torch.nn.Conv2d)]
        assert len(convs) + 1 == 8
        assert all(c.stride == (2, 2) for c in convs)
        assert head.kernel_size == (1, 1)


def test_depth_stream_representations() -> None:
    disp = torch.rand(2, 1, 8, 8)
    inv_depth = disp_to_inv_depth(disp, mapping="minmax", min_depth=0.1, max_depth=100.0)
    normalized = depth_stream_input(
        disp, representation="normalized_inv_depth", inv_depth=inv_depth, depth_cap=80.0
    )
    torch.testing.assert_close(normalized.mean(dim=(2, 3)), torch.ones(2, 1))
    # Scale-free: multiplying inverse depth (the monocular scale) changes nothing.
    torch.testing.assert_close(
        depth_stream_input(
            disp, representation="normalized_inv_depth", inv_depth=3.0 * inv_depth, depth_cap=80.0
        ),
        normalized,
    )
    capped = depth_stream_input(
        disp, representation="capped_depth", inv_depth=inv_depth, depth_cap=80.0
    )
    assert float(capped.min()) >= 0.0 and float(capped.max()) <= 1.0
    raw = depth_stream_input(disp, representation="sigmoid", inv_depth=inv_depth, depth_cap=80.0)
    assert torch.equal(raw, disp)


def test_state_dict_keys_match_golden_snapshot() -> None:
    # Checkpoints must keep loading after refactors: the key names are pinned.
    # Regenerate tests/golden/state_dict_keys.json only for a deliberate format change.
    keys = {
        "depth_net": sorted(DispNet(width_mult=0.25).state_dict()),
        "pose_net_two_stream_mean": sorted(PoseNet(width_mult=0.25).state_dict()),
    }
    assert keys == json.loads((GOLDEN / "state_dict_keys.json").read_text())
