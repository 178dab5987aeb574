"""DispNet depth network (paper appendix A; SfMLearner ``disp_net`` / Pinard ``DispNetS``).

Encoder: 7 stages, each a stride-2 conv then a stride-1 conv of the same width, ReLU, no
normalisation; widths 32, 64, 128, 256, 512, 512, 512; kernels 7, 5, then 3.
Decoder: 7 stages from coarse to fine, each a 3x3 stride-2 transposed conv ("upconv"),
concatenation with the encoder skip (and the upsampled coarser disparity for the three finest
stages), then a 3x3 "iconv". Disparity heads (3x3 conv + sigmoid) after iconv4, 3, 2, 1 give
4 scales: 1/8, 1/4, 1/2 and full resolution. Each disparity is upsampled x2 and concatenated
into the next decoder stage (paper section 3.1).

Any input size works: stride-2 convs give ``ceil(s / 2)``, so every upsampled map is at least
as large as its skip and is cropped to it (top-left, the alignment of stride-2 sampling). This
is what lets 320x320 (320 -> ... -> 5 -> 3) and KITTI sizes such as 375x1242 run unchanged.

The heads output the raw sigmoid ``disp`` in (0, 1); ``disp_to_depth`` turns it into depth.
"""

from __future__ import annotations

import math
from typing import Literal

import torch
import torch.nn.functional as F
from torch import nn

ENCODER_WIDTHS = (32, 64, 128, 256, 512, 512, 512)
ENCODER_KERNELS = (7, 5, 3, 3, 3, 3, 3)
DECODER_WIDTHS = (512, 512, 256, 128, 64, 32, 16)  # decoder stage 7 (coarsest) .. stage 1
NUM_SCALES = 4  # disparity outputs of decoder stages 4, 3, 2, 1
MIN_CHANNELS = 4
GROUP_NORM_GROUPS = 16  # packnet's GroupNorm(16, C)

DispMapping = Literal["minmax", "sfmlearner"]

# SfMLearner's mapping disp = DISP_SCALE * sigmoid + DISP_OFFSET keeps depth in (~0.1, 100).
SFMLEARNER_DISP_SCALE = 10.0
SFMLEARNER_DISP_OFFSET = 0.01

# Network inputs are normalised to [-1, 1] (SfMLearner, Pinard); losses see [0, 1] images.
INPUT_MEAN = 0.5
INPUT_STD = 0.5


def scaled_width(width: int, width_mult: float) -> int:
    """Channel count of a layer under a width multiplier (at least ``MIN_CHANNELS``)."""
    return max(MIN_CHANNELS, round(width * width_mult))


def normalize_image(image: torch.Tensor) -> torch.Tensor:
    """Map a [0, 1] image to the networks' [-1, 1] input range."""
    return (image - INPUT_MEAN) / INPUT_STD


def disp_to_inv_depth(
    disp: torch.Tensor, *, mapping: DispMapping, min_depth: float, max_depth: float
) -> torch.Tensor:
    """Map the sigmoid output to inverse depth.

    ``minmax`` (monodepth2): ``1/max_depth + (1/min_depth - 1/max_depth) * disp``, so depth
    lies in ``[min_depth, max_depth]``. ``sfmlearner``: ``10 * disp + 0.01`` (depth in
    ~(0.1, 100)); ``min_depth``/``max_depth`` are then unused.

    Args:
        disp: (B, 1, H, W) sigmoid output in (0, 1).

    Returns:
        (B, 1, H, W) inverse depth.
    """
    if mapping == "minmax":
        min_inv, max_inv = 1.0 / max_depth, 1.0 / min_depth
        return min_inv + (max_inv - min_inv) * disp
    if mapping == "sfmlearner":
        return SFMLEARNER_DISP_SCALE * disp + SFMLEARNER_DISP_OFFSET
    raise ValueError(f"unknown disparity mapping {mapping!r}; use 'minmax' or 'sfmlearner'")


def disp_to_depth(
    disp: torch.Tensor, *, mapping: DispMapping, min_depth: float, max_depth: float
) -> torch.Tensor:
    """Convert the sigmoid output (B, 1, H, W) to z-depth (B, 1, H, W) in network units."""
    return 1.0 / disp_to_inv_depth(disp, mapping=mapping, min_depth=min_depth, max_depth=max_depth)


def crop_like(x: torch.Tensor, reference: torch.Tensor) -> torch.Tensor:
    """Crop (B, C, h, w) to the spatial size of ``reference`` (top-left aligned)."""
    return x[..., : reference.shape[-2], : reference.shape[-1]]


def group_norm_layer(channels: int, groups: int = GROUP_NORM_GROUPS) -> nn.GroupNorm:
    """GroupNorm with ``groups`` groups (fewer when they do not divide ``channels``)."""
    return nn.GroupNorm(math.gcd(groups, channels), channels)


def _activated(layer: nn.Module, out_ch: int, norm: bool) -> nn.Sequential:
    """``layer``, GroupNorm when ``norm``, ReLU. Without the norm the Sequential's indices (and
    so the state_dict keys) are those of the plain conv + ReLU of earlier checkpoints."""
    parts = [layer, group_norm_layer(out_ch)] if norm else [layer]
    return nn.Sequential(*parts, nn.ReLU(inplace=True))


def _conv_relu(in_ch: int, out_ch: int, kernel: int, stride: int, norm: bool) -> nn.Sequential:
    conv = nn.Conv2d(in_ch, out_ch, kernel, stride=stride, padding=(kernel - 1) // 2)
    return _activated(conv, out_ch, norm)


def _upconv_relu(in_ch: int, out_ch: int, norm: bool) -> nn.Sequential:
    # kernel 3, padding 1, output_padding 1 doubles the size exactly (Pinard).
    upconv = nn.ConvTranspose2d(in_ch, out_ch, 3, stride=2, padding=1, output_padding=1)
    return _activated(upconv, out_ch, norm)


def init_xavier(module: nn.Module) -> None:
    """Xavier-uniform weights and zero biases on every conv (SfMLearner, Pinard, packnet)."""
    for m in module.modules():
        if isinstance(m, nn.Conv2d | nn.ConvTranspose2d):
            nn.init.xavier_uniform_(m.weight)
            if m.bias is not None:
                nn.init.zeros_(m.bias)


class DispNet(nn.Module):
    """DispNet encoder-decoder predicting sigmoid disparity at 4 scales.

    Args:
        width_mult: multiplies every channel count (1.0 = the paper's network).
        group_norm: GroupNorm between every conv and its ReLU (not in the disparity heads);
            the paper's DispNet has none.
    """

    def __init__(self, *, width_mult: float = 1.0, group_norm: bool = False) -> None:
        super().__init__()
        enc = [scaled_width(w, width_mult) for w in ENCODER_WIDTHS]
        dec = [scaled_width(w, width_mult) for w in DECODER_WIDTHS]  # stage 7 .. stage 1

        self.encoder = nn.ModuleList()
        in_ch = 3
        for width, kernel in zip(enc, ENCODER_KERNELS, strict=True):
            self.encoder.append(
                nn.Sequential(
                    _conv_relu(in_ch, width, kernel, 2, group_norm),
                    _conv_relu(width, width, kernel, 1, group_norm),
                )
            )
            in_ch = width

        # Decoder stage i (7..1) concatenates upconv_i with encoder stage i-1 (none for
        # stage 1) and, for stages 3, 2, 1, the upsampled disparity of the coarser stage.
        self.upconvs = nn.ModuleList()
        self.iconvs = nn.ModuleList()
        in_ch = enc[-1]
        for index, width in enumerate(dec):
            stage = len(dec) - index  # 7, 6, ..., 1
            skip_ch = enc[stage - 2] if stage >= 2 else 0
            disp_ch = 1 if stage <= 3 else 0
            self.upconvs.append(_upconv_relu(in_ch, width, group_norm))
            self.iconvs.append(_conv_relu(width + skip_ch + disp_ch, width, 3, 1, group_norm))
            in_ch = width

        # Heads after iconv4, iconv3, iconv2, iconv1, i.e. decoder indices 3, 4, 5, 6.
        self.disp_heads = nn.ModuleList(
            nn.Conv2d(dec[len(dec) - s - 1], 1, 3, padding=1) for s in reversed(range(NUM_SCALES))
        )
        init_xavier(self)

    def input_layers(self) -> dict[str, nn.Module]:
        """The first encoder conv ("image"): no gradient reaches it only when the output no
        longer depends on the image at all (every sigmoid saturated; skips bypass the rest)."""
        return {"image": self.encoder[0][0][0]}

    def forward(self, image: torch.Tensor) -> list[torch.Tensor]:
        """Predict disparity.

        Args:
            image: (B, 3, H, W) in [0, 1].

        Returns:
            ``NUM_SCALES`` sigmoid disparities, finest first: scale s is
            (B, 1, ~H / 2**s, ~W / 2**s); scale 0 is exactly (B, 1, H, W).
        """
        x = normalize_image(image)
        skips = []
        for stage in self.encoder:
            x = stage(x)
            skips.append(x)  # skips[i] is encoder stage i + 1

        disps_coarse_to_fine: list[torch.Tensor] = []
        for index, (upconv, iconv) in enumerate(zip(self.upconvs, self.iconvs, strict=True)):
            stage = len(self.upconvs) - index
            reference = skips[stage - 2] if stage >= 2 else image
            parts = [crop_like(upconv(x), reference)]
            if stage >= 2:
                parts.append(reference)
            if stage <= 3:
                up = F.interpolate(
                    disps_coarse_to_fine[-1], scale_factor=2.0, mode="bilinear", align_corners=False
                )
                parts.append(crop_like(up, reference))
            x = iconv(torch.cat(parts, dim=1))
            if stage <= NUM_SCALES:
                head = self.disp_heads[NUM_SCALES - stage]
                disps_coarse_to_fine.append(torch.sigmoid(head(x)))
        return disps_coarse_to_fine[::-1]
