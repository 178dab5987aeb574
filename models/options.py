"""The named options of ``SfMModel``, in groups: the paper's model is its defaults.

Each group is a small immutable record, as ``NoisePatchSpec`` is for the patches:
``DepthMapping`` (sigmoid disparity to depth), ``PoseInputs`` (what the depth tower sees),
``ObjectiveSpec`` (the photometric objective), ``Augmentation`` (of the networks' inputs and
of whole samples) and ``Pressures``: frame-pair pressures that are not in the paper, tried to
make the pose net compare its two frames (docs/research-notes.md, "What each pressure did");
all off by default, and none is used by the recorded configurations.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from models.augment import ColorJitterSpec, NoisePatchSpec
from models.depth_net import DispMapping
from models.pose_net import DepthInput


class DepthMapping(NamedTuple):
    """Sigmoid disparity -> depth (``models.depth_net.disp_to_inv_depth``)."""

    mapping: DispMapping = "minmax"
    min_depth: float = 0.1
    max_depth: float = 100.0


class PoseInputs(NamedTuple):
    """The depth tower's input (``models.pose_net.depth_stream_input``).

    ``detach_depth`` (docs/method.md f.2): True feeds the depth tower a detached depth, so the
    depth net learns only from what the warp says about geometry and cannot be shaped into a
    side channel for the pose net; it also lets the context-frame depth passes run without an
    autograd graph. False trains both through the depth tower too.
    """

    representation: DepthInput = "normalized_inv_depth"
    depth_cap: float = 80.0
    detach_depth: bool = True


class ObjectiveSpec(NamedTuple):
    """The self-supervised objective (``models.losses.multiscale_loss``)."""

    ssim_weight: float = 0.85
    smoothness_weight: float = 0.1
    automask: bool = True  # compete with the identity errors of the unwarped sources
    min_over_sources: bool = True  # per-pixel minimum over sources (False: their average)
    padding_mode: str = "border"  # grid_sample padding of the warp


class Augmentation(NamedTuple):
    """Training-time augmentation: of the networks' inputs, and the whole-sample mirror."""

    noise_patches: NoisePatchSpec | None = None  # pose-net inputs only
    color_jitter: ColorJitterSpec | None = None  # network inputs only
    mirror_probability: float = 0.0  # frames and intrinsics mirrored together (0: no draw)


class Pressures(NamedTuple):
    """Experimental frame-pair pressures on the pose net (not in the paper; 0: off, no draw).

    ``reversal_probability``: play a sample backwards
    (``models.sample_transforms.reverse_samples``; needs symmetric context offsets).
    ``retarget_probability``: make a sample's earliest frame its target
    (``models.sample_transforms.retarget_to_first_frame``: contexts one and two frames ahead,
    the loss averaged over them). ``static_pair_weight``: the motion predicted for a target
    paired with itself, whose truth is the identity (``models.pair_terms.static_pair_share``).
    ``rotation_pair_weight``: each target paired with its view from the camera turned by a
    random yaw up to ``rotation_pair_max_deg`` (``models.sample_transforms.rotation_pairs``).
    ``composition_weight``: the motion predicted between the two contexts against the
    composition of the two predicted through the target (``models.pair_terms.composition_error``;
    needs two contexts in time order; ``composition_rotation``: with its rotation part).
    ``static_view_weight``: the target warped onto itself
    with its depth and the motion predicted for it paired with itself, scored photometrically
    (``models.pair_terms.static_view_error``). ``solo_tower_probability``: that share of the
    training pairs is answered by one tower alone, the RGB or the depth tower with equal
    chance, instead of by their mean (two-stream, ``fusion="mean"``): each tower must then
    predict the whole motion itself, so the one that learns more slowly is not left to answer
    a constant beside the other (docs/research-notes.md). ``tower_photometric_weight``: the
    photometric loss of each tower's own motion, with the depth detached
    (``SfMModel.tower_photometric_loss``; two-stream, fusion "mean" or "learned").
    """

    reversal_probability: float = 0.0
    retarget_probability: float = 0.0
    static_pair_weight: float = 0.0
    rotation_pair_weight: float = 0.0
    rotation_pair_max_deg: float = 3.0
    composition_weight: float = 0.0
    composition_rotation: bool = True
    static_view_weight: float = 0.0
    solo_tower_probability: float = 0.0
    tower_photometric_weight: float = 0.0

    @property
    def rotation_pair_max_yaw(self) -> float:
        return math.radians(self.rotation_pair_max_deg)
