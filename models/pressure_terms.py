"""The frame-pair pressures' loss terms (``models.options.Pressures``; not the paper's).

``PressureTerms`` is a part of ``SfMModel`` kept apart from the paper's objective: each method
scores one pressure on a training batch with the model's own networks, and
``add_pressure_terms`` adds each weighted term that is switched on to the loss, in a fixed
order, so that a run's random draws do not depend on which other pressures are on.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

import torch

from models.geometry import (
    invert_transform,
    pose_vec_to_transform,
    transform_to_pose_vec,
    warp_image,
)
from models.losses import LossTerms, multiscale_loss
from models.pair_terms import (
    composition_error,
    rotation_pair_error,
    static_pair_share,
    static_view_error,
)
from models.pose_pairs import ctx_from_ordered, ordered_pairs
from models.sample_transforms import rotation_pairs

if TYPE_CHECKING:
    from models.sfm import SfMModel


class PressureBatch(NamedTuple):
    """One training batch as the pressures see it, after the sample transforms."""

    rgb_tgt: torch.Tensor  # (B, 3, H, W) clean target (the loss compares clean images)
    rgb_ctx: torch.Tensor  # (B, N, 3, H, W) clean contexts
    K: torch.Tensor  # (B, 3, 3)
    net_tgt: torch.Tensor  # (B, 3, H, W) the networks' (jittered) target
    net_ctx: torch.Tensor  # (B, N, 3, H, W) the networks' contexts
    disp: torch.Tensor  # (B, 1, H, W) the target's scale-0 sigmoid disparity
    ctx_disps: list[torch.Tensor | None]  # each context's, None unless two-stream
    T_ctx_tgt: torch.Tensor  # (B, N, 4, 4) the predicted (fused) motions
    offsets: torch.Tensor  # (B, N) each sample's context offsets
    retargeted: torch.Tensor | None  # (B,) bool, samples that average their sources
    generator: torch.Generator | None


class PressureTerms:
    """The pressures' terms, as methods of ``SfMModel``."""

    def add_pressure_terms(self: SfMModel, loss: LossTerms, batch: PressureBatch) -> LossTerms:
        """``loss`` with each pressure whose weight is > 0 added to the total, weighted, and
        logged under its own name (before its weight)."""
        pressures = self.pressures
        terms = {  # the order of the random draws
            "static_pair": (pressures.static_pair_weight, self.static_pair_loss),
            "static_view": (pressures.static_view_weight, self.static_view_loss),
            "rotation_pair": (pressures.rotation_pair_weight, self.rotation_pair_loss),
            "composition": (pressures.composition_weight, self.composition_loss),
            "tower_photometric": (pressures.tower_photometric_weight, self.tower_photometric_loss),
        }
        for name, (weight, term) in terms.items():
            if weight > 0:
                error = term(batch)
                loss = loss._replace(total=loss.total + weight * error, **{name: error})
        return loss

    def static_pair_loss(self: SfMModel, batch: PressureBatch) -> torch.Tensor:
        """``static_pair_share`` of the target paired with itself (noise patches drawn for it as
        for any pair): a net that reads the motion off the first image answers it like the
        true pairs."""
        b = batch
        static_vec = self._pose_vec(b.net_tgt, b.net_tgt, b.disp, b.disp, b.generator)
        moving_vec = transform_to_pose_vec(b.T_ctx_tgt.flatten(0, 1))  # (B*N, 6)
        return static_pair_share(static_vec, moving_vec)

    def static_view_loss(self: SfMModel, batch: PressureBatch) -> torch.Tensor:
        """``static_view_error``: the clean targets warped onto themselves with their scale-0
        depth and the motion the pose net predicts for the target paired with itself.
        The depth is not detached: the term is unchanged when every step and the depth are
        scaled together, so its gradient has no part along that free scale; on the pose net
        alone it would pull the scale down (docs/method.md a.7)."""
        b = batch
        vec = self._pose_vec(b.net_tgt, b.net_tgt, b.disp, b.disp, b.generator)
        warped, valid = warp_image(
            b.rgb_tgt, self.depth_from_disp(b.disp), pose_vec_to_transform(vec), b.K,
            padding_mode=self.objective_spec.padding_mode,
        )  # fmt: skip
        return static_view_error(
            warped, b.rgb_tgt, valid, ssim_weight=self.objective_spec.ssim_weight
        )

    def rotation_pair_loss(self: SfMModel, batch: PressureBatch) -> torch.Tensor:
        """``rotation_pair_error`` of the pose net on the targets (network inputs) paired with
        their views from the camera turned by a random yaw; their scale-0 disparity is turned
        alike for the depth tower."""
        b = batch
        pairs, disps = rotation_pairs(
            b.net_tgt,
            b.K,
            self.pressures.rotation_pair_max_yaw,
            extra=b.disp if self.pose_net.two_stream else None,
            generator=b.generator,
        )
        first_disp, second_disp = (None, None) if disps is None else disps.unbind(dim=1)
        predicted = self._pose_vec(pairs.first, pairs.second, first_disp, second_disp, b.generator)
        return rotation_pair_error(predicted, transform_to_pose_vec(pairs.T_second_first))

    def composition_loss(self: SfMModel, batch: PressureBatch) -> torch.Tensor:
        """``composition_error`` of the contexts' own pair (c0, c1), in time order for plain,
        reversed and re-targeted samples alike, against its two motions through the target
        composed."""
        b = batch
        predicted = self._pose_vec(b.net_ctx[:, 0], b.net_ctx[:, 1], *b.ctx_disps, b.generator)
        composed = b.T_ctx_tgt[:, 1] @ invert_transform(b.T_ctx_tgt[:, 0])  # T_c1_c0
        return composition_error(
            predicted,
            transform_to_pose_vec(composed),
            include_rotation=self.pressures.composition_rotation,
        )

    def tower_photometric_loss(self: SfMModel, batch: PressureBatch) -> torch.Tensor:
        """The mean over the pose towers of the photometric loss of each tower's own motion
        (``PoseNet.tower_predictions``), at scale 0, with the target's depth detached.

        Under the fused loss alone both towers get the same gradient, that of their mean, and
        once the RGB tower measures the motion the depth tower is left to answer a constant.
        Here each tower must make the whole warp itself. The depth is detached because a
        tower's wrong answer would otherwise teach the depth net wrong geometry.
        """
        b = batch
        towers: dict[str, list[torch.Tensor]] = {}
        for after, pair in ordered_pairs(b.net_tgt, b.net_ctx, b.disp, b.ctx_disps, b.offsets):
            for name, vec in self.tower_pose_vecs(*pair, b.generator).items():
                towers.setdefault(name, []).append(
                    ctx_from_ordered(after, pose_vec_to_transform(vec))
                )
        inv_depth = self.inv_depth(b.disp.detach())
        errors = []
        for transforms in towers.values():
            T_ctx_tgt = torch.stack(transforms, dim=1)  # (B, N, 4, 4)
            warped, valid = self.warp_contexts(b.rgb_ctx, 1.0 / inv_depth, T_ctx_tgt, b.K)
            terms = multiscale_loss(
                b.rgb_tgt, b.rgb_ctx, [warped], [inv_depth],
                ssim_weight=self.objective_spec.ssim_weight,
                smoothness_weight=0.0,
                automask=self.objective_spec.automask,
                min_over_sources=self.objective_spec.min_over_sources,
                average_sources=b.retargeted, valid=[valid], generator=b.generator,
            )  # fmt: skip
            errors.append(terms.photometric)
        return torch.stack(errors).mean()
