"""Two-stream pose network (paper section 3.2) and its RGB-only ablation baseline.

Each tower is SfMLearner's pose branch: 7 stride-2 convs (widths 16, 32, 64, 128, 256, 256,
256; kernels 7, 5, 3, ...), ReLU, then a 1x1 prediction conv and a global average pool: the
paper's "8 convolutional layers plus a final average pooling layer". One tower sees the RGB
pair (6 channels), the other the pair of predicted depth maps (2 channels).

The pose net takes exactly two frames, in temporal order ``(first, second)``, and predicts the
pose vector ``[tx, ty, tz, rx, ry, rz]`` of ``T_second_first`` (it maps points of the earlier
camera into the later one). Always feeding temporally ordered pairs means the net learns one
motion direction only (monodepth2); the caller inverts for sources that precede the target.

Decisions the paper leaves open (docs/method.md f.1, f.3), each a constructor argument:
- ``fusion``: ``"mean"`` (default): each tower predicts a full 6-DoF vector, as the paper
  says, and the two are averaged; this keeps the two towers interchangeable and adds no
  parameters. ``"learned"``: a learned softmax weighting of the two vectors (MLF-VO's late
  fusion). ``"concat"``: the towers' last feature maps are concatenated and one shared 1x1
  conv predicts the motion (early-late fusion).
- ``group_norm``: GroupNorm between conv and ReLU (packnet) or none (SfMLearner, default), with
  ``group_norm_groups`` groups per layer (packnet: 16). GroupNorm rescales each sample's
  features to unit variance, group by group, at every layer, so the size of the frames'
  difference, which is the size of the motion, survives only as a ratio to the other channels
  of its group. With 16 groups the first layers of a half-width tower have one channel per
  group and lose it entirely (a static pair's near-zero difference is blown up); fewer groups
  keep the ratios. In the supervised tower probe a tower without it measured the step several
  times sooner than with 2 groups (docs/research-notes.md); it keeps a tower's units alive
  over long runs, which is why the ``cpu`` preset has it. ``depth_group_norm`` sets it for
  the depth tower alone (None: as ``group_norm``): a tower that must keep the amplitude of
  its frames' difference can go without while the other keeps its units alive; without it
  the depth tower of a 6000-step run thinned out until none of its units was left
  (docs/research-notes.md).
- ``pair_input``: what the first conv of each tower sees. ``"frames"`` (default): the two
  frames stacked, ``(x1, x2)``. ``"difference"``: ``(x1, gain * (x2 - x1))``, the first frame
  and the change to the second, amplified by ``difference_gain``. It is an invertible linear
  map of the stacked frames, so the first conv's function class is the same (weights
  ``(a, b)`` on ``(x1, g (x2 - x1))`` are weights ``(a - g b, g b)`` on ``(x1, x2)``). What
  changes is where training starts: the motion's signal (a few pixels of change) is an input
  channel instead of something the conv must first learn to compute by cancelling two large,
  nearly equal appearance terms. In a supervised probe of the tower this is what made it
  compare its frames soonest (docs/research-notes.md).
- ``rgb_tower``: ``"paper"`` (default), the tower above on the stacked pair. ``"correlation"``
  is **not the paper's**: an extra arm with capacity made for comparing frames (FlowNetC's
  correlation layer). A shared encoder (the paper tower's first two convs) maps each frame to
  a feature map at 1/4 resolution, ``local_correlation`` compares the two maps at every
  displacement of up to ``CORRELATION_MAX_DISPLACEMENT`` feature pixels, and the paper
  tower's remaining five convs read the cost volume beside the first frame's features. A
  motion then shows up as which displacement matches, a product of the two frames that the
  paper's tower (convolutions and ReLUs, sums of the inputs) must first learn to build.
  ``pair_input`` applies to the stacked towers only (the paper's RGB tower, the depth tower).
  In the supervised tower probe it did not start comparing sooner than the paper's tower
  and costs 3x its step (docs/research-notes.md).
"""

from __future__ import annotations

import functools
from typing import Literal

import torch
from torch import nn

from models.depth_net import GROUP_NORM_GROUPS, group_norm_layer, init_xavier, scaled_width

TOWER_WIDTHS = (16, 32, 64, 128, 256, 256, 256)
TOWER_KERNELS = (7, 5, 3, 3, 3, 3, 3)
POSE_DOF = 6
RGB_PAIR_CHANNELS = 6
DEPTH_PAIR_CHANNELS = 2

# Keeps the initial predicted motion near identity, which stabilises early training
# (SfMLearner; monodepth2 #260: it only matters early on).
POSE_OUTPUT_SCALE = 0.01

# The correlation tower compares its frames' 1/4-resolution features at up to this many
# feature pixels each way (16 input pixels): the largest flows at 128x128 are about 10-20 px.
CORRELATION_MAX_DISPLACEMENT = 4
# Paper-tower layers that make the correlation tower's shared per-frame encoder.
CORRELATION_ENCODER_LAYERS = 2

Fusion = Literal["mean", "learned", "concat"]
PairInput = Literal["frames", "difference"]
RgbTower = Literal["paper", "correlation"]


def _tower_layers(
    in_channels: int, first: int, last: int, *, width_mult: float, group_norm: bool,
    group_norm_groups: int,
) -> tuple[nn.Sequential, int]:  # fmt: skip
    """The paper tower's stride-2 conv (+ GroupNorm) + ReLU layers ``first..last-1`` and
    their output channels."""
    layers: list[nn.Module] = []
    in_ch = in_channels
    for width, kernel in zip(TOWER_WIDTHS[first:last], TOWER_KERNELS[first:last], strict=True):
        out_ch = scaled_width(width, width_mult)
        layers.append(nn.Conv2d(in_ch, out_ch, kernel, stride=2, padding=(kernel - 1) // 2))
        if group_norm:
            layers.append(group_norm_layer(out_ch, group_norm_groups))
        layers.append(nn.ReLU(inplace=True))
        in_ch = out_ch
    return nn.Sequential(*layers), in_ch


def stacked_pair(first: torch.Tensor, second: torch.Tensor, pair_input: PairInput,
                 difference_gain: float) -> torch.Tensor:  # fmt: skip
    """A stacked tower's input (B, 2C, H, W) from two frames (B, C, H, W): ``pair_input``."""
    if pair_input == "difference":
        second = difference_gain * (second - first)
    return torch.cat([first, second], dim=1)


class PoseTower(nn.Module):
    """7 stride-2 convs on the stacked pair (``stacked_pair``); returns the (B, C, h, w)
    feature map before the prediction conv."""

    def __init__(
        self,
        in_channels: int,
        *,
        width_mult: float,
        group_norm: bool,
        group_norm_groups: int = GROUP_NORM_GROUPS,
        pair_input: PairInput = "frames",
        difference_gain: float = 1.0,
    ) -> None:
        super().__init__()
        self.layers, self.out_channels = _tower_layers(
            in_channels, 0, len(TOWER_WIDTHS), width_mult=width_mult, group_norm=group_norm,
            group_norm_groups=group_norm_groups,
        )  # fmt: skip
        self.pair_input: PairInput = pair_input
        self.difference_gain = difference_gain

    @property
    def input_layer(self) -> nn.Module:
        return self.layers[0]

    def forward(self, first: torch.Tensor, second: torch.Tensor) -> torch.Tensor:
        """(B, C/2, H, W) frames -> (B, C, h, w) feature map before the prediction conv."""
        return self.layers(stacked_pair(first, second, self.pair_input, self.difference_gain))


def local_correlation(a: torch.Tensor, b: torch.Tensor, max_displacement: int) -> torch.Tensor:
    """FlowNetC's correlation: how well ``a`` at each pixel matches ``b`` displaced from it.

    Computed as all pixel pairs' products by one batched matrix product, then the band of
    displacements gathered from it: on a CPU this is several times faster than shifting and
    multiplying the maps once per displacement (memory-bound), at O((h w)^2) memory per
    sample (4 MiB for the 32x32 maps of a 128x128 input).

    Args:
        a, b: (B, C, h, w) feature maps.
        max_displacement: d, the largest displacement in pixels along each axis.

    Returns:
        (B, (2d+1)^2, h, w): channel ``(dy + d) * (2d + 1) + (dx + d)`` is the channel mean of
        ``a[:, :, y, x] * b[:, :, y + dy, x + dx]``, 0 where that falls outside ``b``.
    """
    B, C, h, w = a.shape
    products = torch.bmm(a.flatten(2).transpose(1, 2), b.flatten(2)) / C  # (B, hw, hw)
    index, inside = _displacement_band(h, w, max_displacement, a.device)  # (hw, D)
    costs = products.gather(2, index.expand(B, -1, -1)) * inside.to(a.dtype)  # (B, hw, D)
    return costs.transpose(1, 2).reshape(B, index.shape[1], h, w)


@functools.lru_cache(maxsize=8)
def _displacement_band(h: int, w: int, d: int, device: torch.device
                       ) -> tuple[torch.Tensor, torch.Tensor]:  # fmt: skip
    """For each pixel of an h x w map (row-major) and each displacement (dy, dx) with
    |dy|, |dx| <= d (dy-major), the flat index of the displaced pixel (0 where it is outside)
    and whether it is inside: two (h w, (2d+1)^2) tensors."""
    steps = torch.arange(-d, d + 1)
    dy, dx = torch.meshgrid(steps, steps, indexing="ij")
    y, x = torch.meshgrid(torch.arange(h), torch.arange(w), indexing="ij")
    ty = y.reshape(-1, 1) + dy.reshape(1, -1)
    tx = x.reshape(-1, 1) + dx.reshape(1, -1)
    inside = (ty >= 0) & (ty < h) & (tx >= 0) & (tx < w)
    index = torch.where(inside, ty * w + tx, torch.zeros_like(ty))
    return index.to(device), inside.to(device)


def unit_features(x: torch.Tensor, eps: float = 1e-5) -> torch.Tensor:
    """(B, C, h, w) features centred and scaled to unit RMS over the channels at each pixel,
    so that ``local_correlation`` of two such maps is a correlation coefficient in [-1, 1]:
    a match peaks whatever the features' overall level (post-ReLU features are all positive,
    and their raw products grow with brightness rather than with the match)."""
    centred = x - x.mean(dim=1, keepdim=True)
    return centred / centred.pow(2).mean(dim=1, keepdim=True).add(eps).sqrt()


class CorrelationTower(nn.Module):
    """The extra arm's RGB tower (module docstring, ``rgb_tower``): a shared per-frame
    encoder, ``local_correlation`` of the two feature maps, then the paper tower's last
    convs on the cost volume and the first frame's features."""

    def __init__(self, *, width_mult: float, group_norm: bool,
                 group_norm_groups: int = GROUP_NORM_GROUPS) -> None:  # fmt: skip
        super().__init__()
        norm = {"width_mult": width_mult, "group_norm": group_norm,
                "group_norm_groups": group_norm_groups}  # fmt: skip
        split = CORRELATION_ENCODER_LAYERS
        self.encoder, features = _tower_layers(3, 0, split, **norm)
        costs = (2 * CORRELATION_MAX_DISPLACEMENT + 1) ** 2
        self.layers, self.out_channels = _tower_layers(
            costs + features, split, len(TOWER_WIDTHS), **norm
        )

    @property
    def input_layer(self) -> nn.Module:
        return self.encoder[0]

    def forward(self, first: torch.Tensor, second: torch.Tensor) -> torch.Tensor:
        """(B, 3, H, W) frames -> (B, C, h, w) feature map before the prediction conv."""
        a, b = self.encoder(first), self.encoder(second)
        costs = local_correlation(unit_features(a), unit_features(b), CORRELATION_MAX_DISPLACEMENT)
        return self.layers(torch.cat([costs, a], dim=1))


def _predict(head: nn.Conv2d, features: torch.Tensor) -> torch.Tensor:
    """1x1 prediction conv, global average pool and output scaling: (B, C, h, w) -> (B, 6)."""
    return POSE_OUTPUT_SCALE * head(features).mean(dim=(2, 3))


class PoseNet(nn.Module):
    """Pairwise pose regressor with an RGB tower and, when two-stream, a depth tower.

    Args:
        two_stream: add the depth tower (the paper's method); False is the RGB-only baseline.
        fusion: how the towers' outputs are fused (module docstring).
        width_mult: channel multiplier for both towers.
        group_norm: GroupNorm in the towers.
        depth_group_norm: GroupNorm in the depth tower; None: as ``group_norm``.
        group_norm_groups: groups of each GroupNorm (module docstring).
        pair_input: ``"frames"`` or ``"difference"`` (module docstring).
        difference_gain: the factor on ``x2 - x1`` for ``"difference"``.
        rgb_tower: ``"paper"`` or ``"correlation"`` (not the paper's; module docstring).
    """

    def __init__(
        self,
        *,
        two_stream: bool = True,
        fusion: Fusion = "mean",
        width_mult: float = 1.0,
        group_norm: bool = False,
        depth_group_norm: bool | None = None,
        group_norm_groups: int = GROUP_NORM_GROUPS,
        pair_input: PairInput = "frames",
        difference_gain: float = 1.0,
        rgb_tower: RgbTower = "paper",
    ) -> None:
        super().__init__()
        if fusion not in ("mean", "learned", "concat"):
            raise ValueError(f"unknown fusion {fusion!r}; use 'mean', 'learned' or 'concat'")
        if pair_input not in ("frames", "difference"):
            raise ValueError(f"unknown pair_input {pair_input!r}; use 'frames' or 'difference'")
        if rgb_tower not in ("paper", "correlation"):
            raise ValueError(f"unknown rgb_tower {rgb_tower!r}; use 'paper' or 'correlation'")
        if group_norm_groups < 1 or difference_gain <= 0:
            raise ValueError("group_norm_groups must be >= 1 and difference_gain > 0")
        self.two_stream = two_stream
        self.fusion = fusion
        norm = {"group_norm": group_norm, "group_norm_groups": group_norm_groups}
        pair = {"pair_input": pair_input, "difference_gain": difference_gain}
        self.rgb_tower: PoseTower | CorrelationTower = (
            PoseTower(RGB_PAIR_CHANNELS, width_mult=width_mult, **norm, **pair)
            if rgb_tower == "paper"
            else CorrelationTower(width_mult=width_mult, **norm)
        )
        feat = self.rgb_tower.out_channels
        depth_norm = {**norm, "group_norm": group_norm if depth_group_norm is None
                      else depth_group_norm}  # fmt: skip
        self.depth_tower = (
            PoseTower(DEPTH_PAIR_CHANNELS, width_mult=width_mult, **depth_norm, **pair)
            if two_stream
            else None
        )
        if two_stream and fusion == "concat":
            self.rgb_head = nn.Conv2d(2 * feat, POSE_DOF, 1)
            self.depth_head = None
        else:
            self.rgb_head = nn.Conv2d(feat, POSE_DOF, 1)
            self.depth_head = nn.Conv2d(feat, POSE_DOF, 1) if two_stream else None
        # Equal weights at init; softmax keeps them positive and summing to one.
        self.fusion_logits = (
            nn.Parameter(torch.zeros(2)) if two_stream and fusion == "learned" else None
        )
        init_xavier(self)

    def input_layers(self) -> dict[str, nn.Module]:
        """The first conv of each stream ("rgb", and "depth" when two-stream).

        A tower has no skip connections, so a stream's output depends on its input exactly
        when some gradient reaches this layer: all-zero gradient here means a layer further
        in has every ReLU off for every sample (a "dead" tower whose output is a constant).
        """
        layers: dict[str, nn.Module] = {"rgb": self.rgb_tower.input_layer}
        if self.depth_tower is not None:
            layers["depth"] = self.depth_tower.input_layer
        return layers

    def forward(
        self,
        rgb_first: torch.Tensor,
        rgb_second: torch.Tensor,
        depth_first: torch.Tensor | None = None,
        depth_second: torch.Tensor | None = None,
        rgb_share: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Predict the motion between two temporally ordered frames.

        Args:
            rgb_first, rgb_second: (B, 3, H, W) network-normalised images.
            depth_first, depth_second: (B, 1, H, W) depth-stream inputs (two-stream only).
            rgb_share: (B,) the RGB tower's share of each sample's answer, the depth tower's
                the rest, instead of the fusion's 0.5 (``fusion="mean"`` only): 1 or 0 makes
                one tower answer alone (training, ``models.options.Pressures``).

        Returns:
            (B, 6) pose vector of ``T_second_first``, ``[tx, ty, tz, rx, ry, rz]``.
        """
        if rgb_share is not None and not (self.depth_tower is not None and self.fusion == "mean"):
            raise ValueError("rgb_share needs the two-stream pose net with fusion 'mean'")
        if self.depth_tower is not None and self.fusion == "concat":
            rgb = self.rgb_tower(rgb_first, rgb_second)
            depth = self._depth_features(depth_first, depth_second)
            return _predict(self.rgb_head, torch.cat([rgb, depth], dim=1))
        towers = self.tower_predictions(rgb_first, rgb_second, depth_first, depth_second)
        if rgb_share is None:
            return self.fuse(towers)
        share = rgb_share.to(towers["rgb"].dtype)[:, None]  # (B, 1)
        return share * towers["rgb"] + (1.0 - share) * towers["depth"]

    def fuse(self, towers: dict[str, torch.Tensor]) -> torch.Tensor:
        """The fused (B, 6) answer from the towers' own (``tower_predictions``), as
        ``forward`` gives it: the RGB tower's alone when RGB-only, else the mean or the
        learned weighting (not for ``fusion="concat"``, which fuses features)."""
        if "depth" not in towers:
            return towers["rgb"]
        if self.fusion == "learned":
            assert self.fusion_logits is not None
            weights = torch.softmax(self.fusion_logits, dim=0)  # (2,)
            return weights[0] * towers["rgb"] + weights[1] * towers["depth"]
        if self.fusion != "mean":
            raise ValueError(f"fusion {self.fusion!r} has no per-tower answers to fuse")
        return 0.5 * (towers["rgb"] + towers["depth"])

    def tower_predictions(
        self,
        rgb_first: torch.Tensor,
        rgb_second: torch.Tensor,
        depth_first: torch.Tensor | None = None,
        depth_second: torch.Tensor | None = None,
    ) -> dict[str, torch.Tensor]:
        """Each tower's own (B, 6) pose vector before the fusion ("rgb", and "depth" when
        two-stream; arguments as ``forward``), so that a diagnostic can ask which stream
        carries the motion. ``fusion="concat"`` has no per-tower prediction."""
        if self.depth_tower is not None and self.fusion == "concat":
            raise ValueError("fusion 'concat' predicts from both towers' features at once")
        towers = {"rgb": _predict(self.rgb_head, self.rgb_tower(rgb_first, rgb_second))}
        if self.depth_tower is not None:
            towers["depth"] = self.depth_tower_prediction(depth_first, depth_second)
        return towers

    def depth_tower_prediction(
        self, depth_first: torch.Tensor | None, depth_second: torch.Tensor | None
    ) -> torch.Tensor:
        """The depth tower's own (B, 6) pose vector from the (B, 1, H, W) depth-stream inputs
        (``fusion`` "mean" or "learned")."""
        if self.depth_head is None:
            raise ValueError("the depth tower has its own prediction only when two-stream, "
                             "with fusion 'mean' or 'learned'")  # fmt: skip
        return _predict(self.depth_head, self._depth_features(depth_first, depth_second))

    def _depth_features(
        self, depth_first: torch.Tensor | None, depth_second: torch.Tensor | None
    ) -> torch.Tensor:
        assert self.depth_tower is not None
        if depth_first is None or depth_second is None:
            raise ValueError("the two-stream pose net needs depth for both frames")
        return self.depth_tower(depth_first, depth_second)


DepthInput = Literal["normalized_inv_depth", "sigmoid", "capped_depth"]


def depth_stream_input(
    disp: torch.Tensor, *, representation: DepthInput, inv_depth: torch.Tensor, depth_cap: float
) -> torch.Tensor:
    """Build the depth tower's input from the depth net's scale-0 prediction (docs/method.md a.3.2).

    ``normalized_inv_depth`` (default): inverse depth divided by its per-image mean. It is
    scale-free, so the pose net sees geometry rather than the depth net's arbitrary monocular
    scale, and it is the quantity the smoothness loss regularises. ``sigmoid``: the raw
    disparity output (MLF-VO). ``capped_depth``: depth clipped at ``depth_cap`` and divided by
    it, in [0, 1].

    Args:
        disp: (B, 1, H, W) sigmoid disparity.
        representation: one of the three above.
        inv_depth: (B, 1, H, W) inverse depth mapped from ``disp``.
        depth_cap: cap in network depth units (``capped_depth`` only).

    Returns:
        (B, 1, H, W) depth-stream input.
    """
    if representation == "normalized_inv_depth":
        return inv_depth / inv_depth.mean(dim=(2, 3), keepdim=True)
    if representation == "sigmoid":
        return disp
    if representation == "capped_depth":
        return (1.0 / inv_depth).clamp(max=depth_cap) / depth_cap
    raise ValueError(f"unknown depth representation {representation!r}")
