"""The SfM model: depth net + pose net + warp + objective for one (t-1, t, t+1) sample.

Data flow (docs/method.md a.1):
1. Depth net on the target at 4 scales; on each context frame at scale 0 only when the pose
   net is two-stream (3 depth passes per sample).
2. Pose net on temporally ordered pairs. For a context after the target,
   ``P(I_t, I_c)`` is ``T_c_t`` = ``T_ctx_tgt`` directly; for one before it, ``P(I_c, I_t)``
   is ``T_t_c`` and is inverted (decided per sample: a re-targeted training sample,
   ``models.sample_transforms.retarget_to_first_frame``, has both contexts ahead). Noise patches
   and colour jitter touch the pose net's (and jitter the depth net's) inputs only; the loss
   compares clean images.
3. Every scale's disparity is upsampled to the input resolution, turned into depth, and used
   to warp the clean context images into the target view with the full-resolution K.
4. ``models.losses.multiscale_loss``, then the terms of any frame-pair pressure that is on
   (``models.pressure_terms``; not the paper's).

Its options are grouped in ``models.options``; the defaults are the paper's model
(``PoseInputs.detach_depth``, open in the paper, is argued there).
"""

from __future__ import annotations

from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import nn

from models.augment import apply_noise_patches_to_pair, color_jitter
from models.depth_net import DispNet, disp_to_inv_depth, normalize_image
from models.geometry import (
    mirror_pose_vec,
    pose_vec_to_transform,
    warp_image,
)
from models.losses import LossTerms, multiscale_loss
from models.options import (
    Augmentation,
    DepthMapping,
    ObjectiveSpec,
    PoseInputs,
    Pressures,
    check_options,
)
from models.pose_net import PoseNet, depth_stream_input
from models.pose_pairs import ctx_from_ordered, ordered_pairs
from models.pressure_terms import PressureBatch, PressureTerms
from models.sample_transforms import (
    mirror_samples,
    retarget_to_first_frame,
    reverse_samples,
    solo_tower_shares,
)


class SfMOutput(NamedTuple):
    """Everything one forward pass produces."""

    loss: LossTerms
    disps: list[torch.Tensor]  # per scale, (B, 1, H_s, W_s) sigmoid disparity of the target
    depth: torch.Tensor  # (B, 1, H, W) target depth at scale 0
    T_ctx_tgt: torch.Tensor  # (B, N, 4, 4) predicted target -> context transforms
    warped: torch.Tensor  # (B, N, 3, H, W) contexts warped with scale-0 depth (for logging)


class SfMModel(PressureTerms, nn.Module):
    """Owns both networks and computes the self-supervised objective.

    Args:
        depth_net: DispNet.
        pose_net: PoseNet (two-stream or RGB-only).
        context_offsets: frame offset of each context relative to the target, e.g. (-1, 1).
        depth: sigmoid -> depth mapping.
        pose_inputs: the depth tower's input representation and whether it is detached.
        objective: the photometric objective's weights and switches.
        augmentation: training-time augmentation (None fields: off).
        pressures: experimental frame-pair pressures (all off by default).
        (Each group None: its defaults.)
    """

    def __init__(
        self,
        depth_net: DispNet,
        pose_net: PoseNet,
        *,
        context_offsets: tuple[int, ...] = (-1, 1),
        depth: DepthMapping | None = None,
        pose_inputs: PoseInputs | None = None,
        objective: ObjectiveSpec | None = None,
        augmentation: Augmentation | None = None,
        pressures: Pressures | None = None,
    ) -> None:
        super().__init__()
        if any(offset == 0 for offset in context_offsets):
            raise ValueError(f"context offsets must be non-zero, got {context_offsets}")
        self.depth_net = depth_net
        self.pose_net = pose_net
        self.context_offsets = tuple(context_offsets)
        # None: the paper's defaults of each group (models.options).
        self.depth = depth or DepthMapping()
        self.pose_inputs = pose_inputs or PoseInputs()
        self.objective_spec = objective or ObjectiveSpec()
        self.augmentation = augmentation = augmentation or Augmentation()
        self.pressures = pressures = pressures or Pressures()
        check_options(
            self.context_offsets, augmentation, pressures,
            two_stream=pose_net.two_stream, fusion=pose_net.fusion,
        )  # fmt: skip

    def inv_depth(self, disp: torch.Tensor) -> torch.Tensor:
        """Sigmoid disparity (B, 1, H, W) -> inverse depth in network units."""
        return disp_to_inv_depth(
            disp,
            mapping=self.depth.mapping,
            min_depth=self.depth.min_depth,
            max_depth=self.depth.max_depth,
        )

    def depth_from_disp(self, disp: torch.Tensor) -> torch.Tensor:
        """Sigmoid disparity (B, 1, H, W) -> depth in network units."""
        return 1.0 / self.inv_depth(disp)

    def predict_depth(self, image: torch.Tensor) -> torch.Tensor:
        """Scale-0 depth (B, 1, H, W) of images (B, 3, H, W) in [0, 1]."""
        return self.depth_from_disp(self.depth_net(image)[0])

    def depth_stream(self, disp: torch.Tensor | None) -> torch.Tensor | None:
        """The depth tower's input (B, 1, H, W) from a scale-0 sigmoid disparity, or None
        for RGB-only (``disp`` None)."""
        if disp is None:
            return None
        if self.pose_inputs.detach_depth:
            disp = disp.detach()
        return depth_stream_input(
            disp,
            representation=self.pose_inputs.representation,
            inv_depth=self.inv_depth(disp),
            depth_cap=self.pose_inputs.depth_cap,
        )

    def predict_pose(
        self,
        rgb_first: torch.Tensor,
        rgb_second: torch.Tensor,
        disp_first: torch.Tensor | None = None,
        disp_second: torch.Tensor | None = None,
        generator: torch.Generator | None = None,
        *,
        mirror_average: bool = False,
    ) -> torch.Tensor:
        """``T_second_first`` (B, 4, 4) for temporally ordered frames (B, 3, H, W) in [0, 1].

        ``mirror_average`` (inference): average the pose vector with the prediction for the
        left-right mirrored pair (images and disparities flipped), mirrored back. The true
        motion of the mirrored pair is exactly the mirrored motion, so a net free of left-right
        preferences answers the same both ways, and one that learned a turn or sideways
        preference from the streets it saw (right-hand traffic, parking on the right) has it
        cancelled. Best with ``augment.mirror_probability > 0`` in training, which puts
        mirrored streets in distribution. Costs a second pose-net pass.
        """
        pose_vec = self._pose_vec(rgb_first, rgb_second, disp_first, disp_second, generator)
        if mirror_average:
            flipped = [None if x is None else x.flip(-1) for x in (disp_first, disp_second)]
            mirrored = self._pose_vec(rgb_first.flip(-1), rgb_second.flip(-1), *flipped, generator)
            pose_vec = 0.5 * (pose_vec + mirror_pose_vec(mirrored))
        return pose_vec_to_transform(pose_vec)

    def predict_static_pose(
        self,
        rgb: torch.Tensor,
        disp: torch.Tensor | None = None,
        *,
        mirror_average: bool = False,
    ) -> torch.Tensor:
        """(B, 4, 4) the motion predicted for each frame (B, 3, H, W) paired with itself.

        The truth is the identity: a pose net that measures the motion between its inputs
        answers about that, one that reads the motion off the first image answers as for a
        true pair (``pipeline.metrics.static_pair_shares``). ``disp``: the frames' scale-0
        sigmoid disparities (two-stream; computed here when None, ``pose_disparity``).
        """
        disp = self.pose_disparity(rgb, disp)
        return self.predict_pose(rgb, rgb, disp, disp, mirror_average=mirror_average)

    def pose_disparity(
        self, rgb: torch.Tensor, disp: torch.Tensor | None = None
    ) -> torch.Tensor | None:
        """The scale-0 sigmoid disparity (B, 1, H, W) ``predict_pose`` takes for frames
        (B, 3, H, W): ``disp`` when given, else the depth net's; None for an RGB-only net."""
        if not self.pose_net.two_stream:
            return None
        return disp if disp is not None else self.depth_net(rgb)[0]

    @property
    def has_tower_predictions(self) -> bool:
        """Whether ``tower_pose_vecs`` applies: two towers, each with its own prediction."""
        return self.pose_net.two_stream and self.pose_net.fusion != "concat"

    def tower_pose_vecs(
        self,
        rgb_first: torch.Tensor,
        rgb_second: torch.Tensor,
        disp_first: torch.Tensor | None,
        disp_second: torch.Tensor | None,
        generator: torch.Generator | None = None,
    ) -> dict[str, torch.Tensor]:
        """Each pose tower's own (B, 6) pose vector of ``T_second_first`` before the fusion
        (``PoseNet.tower_predictions``), arguments as ``predict_pose`` (noise patches drawn
        with ``generator`` in training)."""
        inputs = self.pose_net_inputs(rgb_first, rgb_second, disp_first, disp_second, generator)
        return self.pose_net.tower_predictions(*inputs)

    def _pose_vec(
        self,
        rgb_first: torch.Tensor,
        rgb_second: torch.Tensor,
        disp_first: torch.Tensor | None,
        disp_second: torch.Tensor | None,
        generator: torch.Generator | None,
    ) -> torch.Tensor:
        """(B, 6) pose-net output for one ordered pair (see ``predict_pose``)."""
        inputs = self.pose_net_inputs(rgb_first, rgb_second, disp_first, disp_second, generator)
        probability = self.pressures.solo_tower_probability if self.training else 0.0
        share = None
        if probability > 0:
            share = solo_tower_shares(inputs[0].shape[0], probability, generator, inputs[0].device)
        return self.pose_net(*inputs, rgb_share=share)

    def pose_net_inputs(
        self,
        rgb_first: torch.Tensor,
        rgb_second: torch.Tensor,
        disp_first: torch.Tensor | None,
        disp_second: torch.Tensor | None,
        generator: torch.Generator | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None, torch.Tensor | None]:
        """The pose net's four inputs for one ordered pair (arguments as ``predict_pose``): the
        normalised images and the depth representations (None for RGB-only), with noise
        patches in training."""
        first = (rgb_first, self.depth_stream(disp_first))
        second = (rgb_second, self.depth_stream(disp_second))
        if self.training and self.augmentation.noise_patches is not None:
            first, second = apply_noise_patches_to_pair(
                first, second, self.augmentation.noise_patches, generator=generator
            )
        (rgb_a, depth_a), (rgb_b, depth_b) = first, second
        return normalize_image(rgb_a), normalize_image(rgb_b), depth_a, depth_b

    def forward(
        self,
        rgb_tgt: torch.Tensor,
        rgb_ctx: torch.Tensor,
        K: torch.Tensor,
        *,
        generator: torch.Generator | None = None,
    ) -> SfMOutput:
        """Run the whole objective on one batch.

        Args:
            rgb_tgt: (B, 3, H, W) target frame in [0, 1].
            rgb_ctx: (B, N, 3, H, W) context frames in ``context_offsets`` order.
            K: (B, 3, 3) intrinsics at this resolution.
            generator: RNG for augmentation and the auto-mask tie-break.

        Returns:
            ``SfMOutput``.
        """
        N = rgb_ctx.shape[1]
        if len(self.context_offsets) != N:
            raise ValueError(f"expected {len(self.context_offsets)} context frames, got {N}")
        if self.training and self.augmentation.mirror_probability > 0:
            # No draw at probability 0, so runs without mirroring keep their random streams.
            rgb_tgt, rgb_ctx, K, _ = mirror_samples(
                rgb_tgt, rgb_ctx, K, self.augmentation.mirror_probability, generator=generator
            )
        if self.training and self.pressures.reversal_probability > 0:
            rgb_ctx, _ = reverse_samples(
                rgb_ctx,
                self.context_offsets,
                self.pressures.reversal_probability,
                generator=generator,
            )
        offsets, retargeted = None, None
        if self.training and self.pressures.retarget_probability > 0:
            rgb_tgt, rgb_ctx, offsets, retargeted = retarget_to_first_frame(
                rgb_tgt,
                rgb_ctx,
                self.context_offsets,
                self.pressures.retarget_probability,
                generator=generator,
            )
        net_tgt, net_ctx = self.network_inputs(rgb_tgt, rgb_ctx, generator)
        disps, T_ctx_tgt, ctx_disps = self.predict_geometry(net_tgt, net_ctx, generator, offsets)
        # A re-targeted sample's contexts both lie ahead of its target, the far one two
        # frames away: under the per-pixel minimum the near one would win nearly everywhere
        # and the far pair's pose would get almost no gradient, least of all where it is
        # wrong, so those samples average their sources (occlusion is no reason for the
        # minimum there: both contexts see the scene from the same side).
        loss, depth, warped = self.objective(
            rgb_tgt, rgb_ctx, K, disps, T_ctx_tgt, generator, average_sources=retargeted
        )
        if self.training:
            batch = PressureBatch(
                rgb_tgt, rgb_ctx, K, net_tgt, net_ctx, disps[0], ctx_disps, T_ctx_tgt,
                self._offsets(offsets, net_ctx), retargeted, generator,
            )  # fmt: skip
            loss = self.add_pressure_terms(loss, batch)
        return SfMOutput(loss, disps, depth, T_ctx_tgt, warped)

    def network_inputs(
        self, rgb_tgt: torch.Tensor, rgb_ctx: torch.Tensor, generator: torch.Generator | None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Colour-jittered copies (training only) of target (B, 3, H, W) and contexts."""
        if not (self.training and self.augmentation.color_jitter is not None):
            return rgb_tgt, rgb_ctx
        frames = color_jitter(
            torch.cat([rgb_tgt.unsqueeze(1), rgb_ctx], dim=1),
            self.augmentation.color_jitter,
            generator=generator,
        )  # (B, 1+N, 3, H, W)
        return frames[:, 0], frames[:, 1:]

    def predict_geometry(
        self,
        net_tgt: torch.Tensor,
        net_ctx: torch.Tensor,
        generator: torch.Generator | None,
        offsets: torch.Tensor | None = None,
    ) -> tuple[list[torch.Tensor], torch.Tensor, list[torch.Tensor | None]]:
        """Both networks: target disparities per scale, (B, N, 4, 4) ``T_ctx_tgt`` and each
        context's (B, 1, H, W) scale-0 disparity (None unless the pose net is two-stream).

        ``offsets``: (B, N) per-sample context offsets where they differ between samples
        (re-targeted samples); None: ``context_offsets`` for every sample. The sign of an
        offset decides the temporal order of the pose pair and whether its output is inverted.
        """
        B, N, C, H, W = net_ctx.shape
        offsets = self._offsets(offsets, net_ctx)
        disps = self.depth_net(net_tgt)  # per scale (B, 1, H_s, W_s)
        ctx_disps: list[torch.Tensor | None] = [None] * N
        if self.pose_net.two_stream:
            with torch.set_grad_enabled(
                torch.is_grad_enabled() and not self.pose_inputs.detach_depth
            ):
                flat = self.depth_net(net_ctx.reshape(B * N, C, H, W))[0]  # (B*N, 1, H, W)
            ctx_disps = list(flat.reshape(B, N, 1, H, W).unbind(dim=1))

        transforms = [
            ctx_from_ordered(after, self.predict_pose(*pair, generator))
            for after, pair in ordered_pairs(net_tgt, net_ctx, disps[0], ctx_disps, offsets)
        ]
        return disps, torch.stack(transforms, dim=1), ctx_disps

    def _offsets(self, offsets: torch.Tensor | None, net_ctx: torch.Tensor) -> torch.Tensor:
        """(B, N) per-sample context offsets: ``offsets``, or ``context_offsets`` for all."""
        if offsets is not None:
            return offsets
        B, N = net_ctx.shape[:2]
        return torch.tensor(self.context_offsets, device=net_ctx.device).expand(B, N)

    def objective(
        self,
        rgb_tgt: torch.Tensor,
        rgb_ctx: torch.Tensor,
        K: torch.Tensor,
        disps: list[torch.Tensor],
        T_ctx_tgt: torch.Tensor,
        generator: torch.Generator | None = None,
        *,
        average_sources: torch.Tensor | None = None,
    ) -> tuple[LossTerms, torch.Tensor, torch.Tensor]:
        """Warp the clean contexts with every scale's depth and evaluate the loss.

        ``average_sources``: (B,) bool, samples whose loss averages the sources instead of
        the configured per-pixel minimum (``models.losses.multiscale_loss``).

        Returns:
            The loss terms, the (B, 1, H, W) scale-0 depth and the (B, N, 3, H, W) contexts
            warped with it.
        """
        H, W = rgb_tgt.shape[-2:]
        inv_depths, warped, valid = [], [], []
        for disp in disps:
            disp_full = F.interpolate(disp, size=(H, W), mode="bilinear", align_corners=False)
            inv_depth = self.inv_depth(disp_full)  # (B, 1, H, W)
            inv_depths.append(inv_depth)
            warped_s, valid_s = self.warp_contexts(rgb_ctx, 1.0 / inv_depth, T_ctx_tgt, K)
            warped.append(warped_s)
            valid.append(valid_s)
        loss = multiscale_loss(
            rgb_tgt,
            rgb_ctx,
            warped,
            inv_depths,
            ssim_weight=self.objective_spec.ssim_weight,
            smoothness_weight=self.objective_spec.smoothness_weight,
            automask=self.objective_spec.automask,
            min_over_sources=self.objective_spec.min_over_sources,
            average_sources=average_sources,
            valid=valid,
            generator=generator,
        )
        return loss, 1.0 / inv_depths[0], warped[0]

    def warp_contexts(
        self,
        rgb_ctx: torch.Tensor,
        depth_tgt: torch.Tensor,
        T_ctx_tgt: torch.Tensor,
        K: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Warp all N contexts (B, N, 3, H, W) into the target with one batched call; also
        (B, N, H, W) bool, where each warp lands inside its context (``warp_image``)."""
        B, N, C, H, W = rgb_ctx.shape
        warped, valid = warp_image(
            rgb_ctx.reshape(B * N, C, H, W),
            depth_tgt.repeat_interleave(N, dim=0),  # (B*N, 1, H, W), sample-major like ctx
            T_ctx_tgt.reshape(B * N, 4, 4),
            K.repeat_interleave(N, dim=0),
            padding_mode=self.objective_spec.padding_mode,
        )
        return warped.reshape(B, N, C, H, W), valid.reshape(B, N, H, W)
