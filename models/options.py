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
from models.sample_transforms import retargeted_offsets, reversal_permutation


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
    (``models.pressure_terms``; two-stream, fusion "mean" or "learned").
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


def check_options(
    context_offsets: tuple[int, ...],
    augmentation: Augmentation,
    pressures: Pressures,
    *,
    two_stream: bool,
    fusion: str,
) -> None:
    """Raise ValueError for options that ``SfMModel`` cannot train with: a probability
    outside [0, 1], a negative weight, or a pressure that the context offsets or the pose
    net (``two_stream``, ``fusion``) cannot serve."""
    probabilities = {
        "mirror_probability": augmentation.mirror_probability,
        "reversal_probability": pressures.reversal_probability,
        "retarget_probability": pressures.retarget_probability,
        "solo_tower_probability": pressures.solo_tower_probability,
    }
    for name, value in probabilities.items():
        if not 0.0 <= value <= 1.0:
            raise ValueError(f"{name} must be in [0, 1], got {value}")
    if pressures.reversal_probability > 0:
        reversal_permutation(context_offsets)  # raises for one-sided offsets
    if pressures.retarget_probability > 0:
        retargeted_offsets(context_offsets)  # raises for contexts all ahead
    for name in ("static_pair_weight", "static_view_weight"):
        if getattr(pressures, name) < 0:
            raise ValueError(f"{name} must be >= 0, got {getattr(pressures, name)}")
    offsets = context_offsets
    in_time_order = len(offsets) == 2 and offsets[0] < offsets[1]
    if pressures.composition_weight < 0 or (pressures.composition_weight > 0 and not in_time_order):
        raise ValueError(
            "composition_weight must be >= 0, and > 0 needs two context offsets in time "
            f"order; got {pressures.composition_weight} and {offsets}"
        )
    if pressures.solo_tower_probability > 0 and not (two_stream and fusion == "mean"):
        raise ValueError("solo_tower_probability needs the two-stream pose net, fusion 'mean'")
    if pressures.tower_photometric_weight < 0 or (
        pressures.tower_photometric_weight > 0 and not (two_stream and fusion != "concat")
    ):
        raise ValueError(
            "tower_photometric_weight must be >= 0, and > 0 needs the two-stream pose net "
            f"with per-tower predictions (fusion 'mean' or 'learned'); got "
            f"{pressures.tower_photometric_weight}"
        )
    if pressures.rotation_pair_weight < 0 or not pressures.rotation_pair_max_deg > 0:
        raise ValueError(
            f"rotation_pair_weight must be >= 0 and rotation_pair_max_deg > 0, got "
            f"{pressures.rotation_pair_weight} and {pressures.rotation_pair_max_deg}"
        )
