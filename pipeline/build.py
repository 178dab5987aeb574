"""Map the config tree onto model constructors (the only config-aware model code).

``models/`` stays config-agnostic (its constructors take plain arguments), so these
functions live here rather than in ``models/__init__.py``, which must not import pipeline.
"""

from __future__ import annotations

import functools
import math
from typing import TypeVar

import torch

from models.augment import ColorJitterSpec, NoisePatchSpec
from models.depth_net import DispNet
from models.options import Augmentation, DepthMapping, ObjectiveSpec, PoseInputs, Pressures
from models.pose_net import PoseNet
from models.sfm import SfMModel
from pipeline.config import ColorJitterConfig, NoisePatchConfig, TrainConfig

Spec = TypeVar("Spec", NoisePatchSpec, ColorJitterSpec)


def build_depth_net(cfg: TrainConfig) -> DispNet:
    return DispNet(width_mult=cfg.depth_net.width_mult, group_norm=cfg.depth_net.group_norm)


def build_pose_net(cfg: TrainConfig) -> PoseNet:
    pose = cfg.pose_net
    return PoseNet(
        two_stream=pose.two_stream,
        fusion=pose.fusion,
        width_mult=pose.width_mult,
        group_norm=pose.group_norm,
        depth_group_norm=pose.depth_group_norm,
        group_norm_groups=pose.group_norm_groups,
        pair_input=pose.pair_input,
        difference_gain=pose.difference_gain,
        rgb_tower=pose.rgb_tower,
    )


def augmentation_spec(
    cfg: NoisePatchConfig | ColorJitterConfig, spec_type: type[Spec]
) -> Spec | None:
    """The models/ spec of an augmentation section, None when it is disabled.

    Spec fields and config fields share their names, so the spec takes exactly the fields it
    declares; a config field without a spec counterpart (``enabled``) stays here.
    """
    if not cfg.enabled:
        return None
    return spec_type(**{name: getattr(cfg, name) for name in spec_type._fields})


def build_sfm_model(cfg: TrainConfig) -> SfMModel:
    """Depth net, pose net, objective and augmentation as one module (DDP wraps this)."""
    depth, pose, loss = cfg.depth_net, cfg.pose_net, cfg.loss
    return SfMModel(
        build_depth_net(cfg),
        build_pose_net(cfg),
        context_offsets=cfg.data.context_offsets,
        depth=DepthMapping(depth.disp_mapping, depth.min_depth, depth.max_depth),
        pose_inputs=PoseInputs(pose.depth_input, pose.depth_cap, pose.detach_depth),
        objective=ObjectiveSpec(
            ssim_weight=loss.ssim_weight,
            smoothness_weight=loss.smoothness_weight,
            automask=loss.automask,
            min_over_sources=loss.min_over_sources,
            padding_mode=loss.padding_mode,
        ),
        augmentation=Augmentation(
            noise_patches=augmentation_spec(cfg.augment.noise_patches, NoisePatchSpec),
            color_jitter=augmentation_spec(cfg.augment.color_jitter, ColorJitterSpec),
            mirror_probability=cfg.augment.mirror_probability,
        ),
        pressures=Pressures(
            reversal_probability=cfg.augment.reversal_probability,
            retarget_probability=cfg.augment.retarget_probability,
            static_pair_weight=loss.static_pair_weight,
            rotation_pair_weight=loss.rotation_pair_weight,
            rotation_pair_max_deg=loss.rotation_pair_max_deg,
            composition_weight=loss.composition_weight,
            composition_rotation=loss.composition_rotation,
            static_view_weight=loss.static_view_weight,
            solo_tower_probability=cfg.pose_net.solo_tower_probability,
            tower_photometric_weight=loss.tower_photometric_weight,
        ),
    )


def build_optimizer(cfg: TrainConfig, model: SfMModel) -> torch.optim.Adam:
    """Adam with one parameter group per network and its own learning rate (paper 4.2)."""
    optim = cfg.optim
    return torch.optim.Adam(
        [
            {"params": model.depth_net.parameters(), "lr": optim.lr_depth, "name": "depth_net"},
            {"params": model.pose_net.parameters(), "lr": optim.lr_pose, "name": "pose_net"},
        ],
        betas=optim.betas,
        weight_decay=optim.weight_decay,
    )


def lr_factor(
    step: int, *, steps_per_epoch: int, step_epochs: float, gamma: float, warmup_steps: int
) -> float:
    """Learning-rate multiplier after ``step`` optimiser steps.

    ``gamma`` per ``step_epochs`` finished epochs (the paper's StepLR; a fractional
    ``step_epochs`` decays within an epoch, every ``step_epochs * steps_per_epoch`` steps),
    times a linear warm-up ``(step + 1) / warmup_steps`` over the first ``warmup_steps`` steps
    (so the first step is taken at ``lr / warmup_steps``, never at 0).
    """
    decay = gamma ** math.floor(step / (steps_per_epoch * step_epochs))
    warmup = min(1.0, (step + 1) / warmup_steps) if warmup_steps > 0 else 1.0
    return decay * warmup


def build_scheduler(
    cfg: TrainConfig, optimizer: torch.optim.Optimizer, steps_per_epoch: int
) -> torch.optim.lr_scheduler.LambdaLR:
    """Both learning rates on ``lr_factor``'s schedule; step it after every optimiser step.

    One per-step scheduler (not a per-epoch StepLR) so that a warm-up measured in steps and
    the epoch-wise halving compose, and a resumed run lands on the same rate at the same step.
    """
    optim = cfg.optim
    if steps_per_epoch < 1:
        raise ValueError(f"steps_per_epoch must be at least 1, got {steps_per_epoch}")
    schedule = functools.partial(
        lr_factor,
        steps_per_epoch=steps_per_epoch,
        step_epochs=optim.lr_step_epochs,
        gamma=optim.lr_gamma,
        warmup_steps=optim.warmup_steps,
    )
    return torch.optim.lr_scheduler.LambdaLR(optimizer, schedule)
