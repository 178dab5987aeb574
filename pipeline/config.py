"""The one config tree: frozen, slotted, keyword-only dataclasses with annotated defaults.

Defaults live only here (each field says what it means and where its value comes from). Two
presets build on them: ``paper`` (exactly the paper's training setup) and ``cpu`` (small
enough to learn on 2 CPU cores). Experiments override presets with a TOML file and
``--set section.key=value``; the loader is strict: an unknown key is an error that lists the
valid keys, and values are type-checked.

Constructors in ``models/`` never see this tree; ``pipeline.build`` maps it onto them.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import types
import typing
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

_FROZEN = {"frozen": True, "slots": True, "kw_only": True}

# SSIM's 3x3 reflection-padded statistics need at least 3 pixels per side.
MIN_IMAGE_SIDE = 3


@dataclass(**_FROZEN)
class DataConfig:
    height: int = 320  # network input height (paper section 4.2: 320x320)
    width: int = 320  # network input width
    context_offsets: tuple[int, ...] = (-1, 1)  # source frames relative to the target


@dataclass(**_FROZEN)
class DepthNetConfig:
    width_mult: float = 1.0  # channel multiplier; 1.0 is the paper's DispNet
    group_norm: bool = False  # GroupNorm after every conv (packnet) or none (the paper's DispNet)
    disp_mapping: Literal["minmax", "sfmlearner"] = "minmax"  # sigmoid -> depth, docs/method.md a.2
    min_depth: float = 0.1  # monodepth2's range; bounds depth for the minmax mapping
    max_depth: float = 100.0


@dataclass(**_FROZEN)
class PoseNetConfig:
    two_stream: bool = True  # RGB + depth towers (paper); False is the RGB-only ablation
    fusion: Literal["mean", "learned", "concat"] = "mean"  # open in the paper, see pose_net
    depth_input: Literal["normalized_inv_depth", "sigmoid", "capped_depth"] = (
        "normalized_inv_depth"  # depth tower input (docs/method.md a.3.2)
    )
    depth_cap: float = 80.0  # only for depth_input = capped_depth, network depth units
    detach_depth: bool = True  # stop pose-loss gradients into the depth net (models.sfm)
    width_mult: float = 1.0  # channel multiplier of both towers
    group_norm: bool = False  # GroupNorm in the towers (packnet) or none (SfMLearner)
    depth_group_norm: bool | None = None  # GroupNorm in the depth tower alone; None: as group_norm
    group_norm_groups: int = 16  # groups of each tower GroupNorm (packnet: 16); see pose_net
    # The towers' first conv sees the two frames ("frames", the paper) or the first frame and
    # difference_gain x their difference ("difference": the same function class; pose_net).
    pair_input: Literal["frames", "difference"] = "frames"
    difference_gain: float = 1.0
    # "correlation": an extra arm, not the paper's: the RGB tower compares its frames'
    # features by a correlation layer (FlowNetC; models.pose_net).
    rgb_tower: Literal["paper", "correlation"] = "paper"
    # Share of training pairs answered by one tower alone (RGB or depth, equal chance) instead
    # of the two-stream mean, so that each tower must predict the whole motion itself
    # (models.options.Pressures; not the paper's); 0: off.
    solo_tower_probability: float = 0.0


@dataclass(**_FROZEN)
class LossConfig:
    ssim_weight: float = 0.85  # alpha, paper section 4.2
    smoothness_weight: float = 0.1  # lambda, paper section 4.2 (monodepth2 uses 1e-3)
    automask: bool = True  # identity-reprojection auto-mask (paper eq. 2)
    min_over_sources: bool = True  # per-pixel minimum over sources (paper eq. 3)
    padding_mode: Literal["border", "zeros"] = "border"  # warp padding (monodepth2: border)
    # Weight of the static-pair term (models.pair_terms.static_pair_share): the motion predicted
    # for a target paired with itself, whose truth is the identity, so that the pose net
    # cannot answer from the first image alone; 0: off.
    static_pair_weight: float = 0.0
    # Weight of the rotation-pair term: each target paired with its view from the camera
    # turned by a random yaw up to rotation_pair_max_deg (a homography: exact at any depth),
    # the predicted turn against the drawn one (models.sample_transforms.rotation_pairs,
    # models.pair_terms.rotation_pair_error); 0: off.
    rotation_pair_weight: float = 0.0
    rotation_pair_max_deg: float = 3.0
    # Weight of the composition term (models.pair_terms.composition_error): the pose net's motion
    # between the two contexts against its two motions through the target composed (detached),
    # so that a pair twice as far apart must be answered with twice the step; 0: off.
    composition_weight: float = 0.0
    # Whether that term scores the rotation too (false: the translation alone).
    composition_rotation: bool = True
    # Weight of the static-view term (models.pair_terms.static_view_error): each target warped
    # onto itself with its depth and the motion predicted for it paired with itself, scored by
    # the photometric error without the auto-mask (the truth, the identity, scores 0); 0: off.
    static_view_weight: float = 0.0
    # Weight of the per-tower photometric term: the photometric loss of each pose tower's own
    # motion with the depth detached, so that each tower must make the whole warp and a wrong
    # one cannot teach the depth net (models.pressure_terms, tower_photometric_loss; two-stream,
    # fusion mean or learned; not the paper's); 0: off.
    tower_photometric_weight: float = 0.0


@dataclass(**_FROZEN)
class NoisePatchConfig:
    enabled: bool = True  # sparsity-inducing augmentation of the pose inputs (paper 3.4)
    coverage: tuple[float, float] = (0.2, 0.4)  # share of the image, paper section 4.2
    side_px: tuple[int, int] = (80, 100)  # square side at reference_size, paper section 4.2
    reference_size: int = 320  # resolution the side range refers to (scaled by area)
    probability: float = 1.0  # per frame (per pair unless independent); docs/method.md a.6 step 5
    # The two frames of a pose-net pair: masks and noise drawn per frame ("independent"), one
    # mask for both ("same_pixels"), or the same patches on both ("same_noise"); see
    # models.augment.
    pair_patches: Literal["independent", "same_pixels", "same_noise"] = "independent"


@dataclass(**_FROZEN)
class ColorJitterConfig:
    enabled: bool = True  # jitter of the network inputs only (monodepth2)
    brightness: float = 0.2  # factor in [0.8, 1.2], monodepth2
    contrast: float = 0.2
    saturation: float = 0.2
    hue: float = 0.1  # fraction of the hue circle, [-0.1, 0.1]
    probability: float = 0.5  # monodepth2 applies jitter to half the samples


@dataclass(**_FROZEN)
class AugmentConfig:
    noise_patches: NoisePatchConfig = field(default_factory=NoisePatchConfig)
    color_jitter: ColorJitterConfig = field(default_factory=ColorJitterConfig)
    # Mirror whole samples left-right, loss images and intrinsics too (monodepth2: 0.5); the
    # paper does not say, so 0 (off) in the paper preset; 0.5 in the cpu preset.
    mirror_probability: float = 0.0
    # Play whole samples backwards (contexts at -k and +k swapped), so that no image the pose
    # net sees first of a pair comes with one motion only
    # (models.sample_transforms.reverse_samples); 0: off.
    reversal_probability: float = 0.0
    # Make a sample's earliest frame its target, so its contexts lie one and two frames ahead
    # and the first image of a pose pair comes with more than one step
    # (models.sample_transforms.retarget_to_first_frame); 0: off.
    retarget_probability: float = 0.0


@dataclass(**_FROZEN)
class OptimConfig:
    batch_size: int = 8  # per step over all workers, paper section 4.2
    epochs: int = 200  # paper section 4.2
    lr_depth: float = 1e-3  # Adam, paper section 4.2
    lr_pose: float = 5e-4
    betas: tuple[float, float] = (0.9, 0.999)
    # StepLR: multiply by lr_gamma every this many epochs (paper: 80 of 200). Fractions are
    # allowed, so that a run of a few epochs or a --max-steps budget keeps the schedule's shape.
    lr_step_epochs: float = 80.0
    lr_gamma: float = 0.5
    # Linear learning-rate ramp from lr/warmup_steps to lr over the first optimiser steps (0:
    # none, the paper). Adam's first steps are its largest relative to the gradient's scale.
    warmup_steps: int = 0
    # Clip the global gradient norm (over both networks) to this before each step (0: off).
    grad_clip_norm: float = 0.0
    # Stop with an error after this many steps in a row with an exactly-zero gradient (0: off).
    collapse_patience: int = 50
    weight_decay: float = 0.0  # the paper uses none
    # Keep an exponential moving average of the weights with this decay (0: off, the paper);
    # checkpoints, validation and everything downstream then use the average
    # (pipeline.averaging). Its memory is about 1 / (1 - decay) steps.
    weight_average_decay: float = 0.0
    # dtype of the DDP gradient all-reduce: "fp32", or "bf16"/"fp16" for half the bytes
    grad_allreduce: Literal["fp32", "bf16", "fp16"] = "fp32"


@dataclass(**_FROZEN)
class ScheduleConfig:
    """How often the loop logs, looks, validates and checkpoints (in optimiser steps)."""

    log_every: int = 10  # loss terms, learning rates, samples/s to mlflow and the progress line
    image_every: int = 200  # input / inverse depth / warped source / auto-mask panel
    checkpoint_every: int = 500  # a checkpoint is also written at the last step
    validate: bool = True  # held-out validation at every checkpoint (needs a 'val' split)
    val_max_samples: int = 256  # first samples of the val split, read in order


@dataclass(**_FROZEN)
class TrainConfig:
    preset: str = "paper"  # which preset this config started from (provenance only)
    seed: int = 0
    experiment_name: str = "twostream"
    data: DataConfig = field(default_factory=DataConfig)
    depth_net: DepthNetConfig = field(default_factory=DepthNetConfig)
    pose_net: PoseNetConfig = field(default_factory=PoseNetConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    schedule: ScheduleConfig = field(default_factory=ScheduleConfig)


def paper_preset() -> TrainConfig:
    """Exactly the paper's setup (section 4.2): 320x320, batch 8, 200 epochs, ..."""
    return TrainConfig(preset="paper")


def cpu_preset() -> TrainConfig:
    """Small enough to learn on 2 CPU cores: 128x128, half-width networks, batch 4.

    The learning-rate schedule keeps the paper's shape (halve at 40 % of training); patch sides
    scale with the resolution (32-40 px at 128x128). Departures from the paper, each measured
    on the learning benchmark's worlds (the evidence: docs/research-notes.md, under the
    question named; the decisions table of the README):

    - smoothness weight 1e-3 (monodepth2), not 0.1: 0.1 collapsed depth to a constant map
      ("Why did the depth net collapse?", smoothness weight);
    - learning rates 2e-3 depth / 1e-3 pose, not 1e-3 / 5e-4: the paper's left the pose net
      near zero motion for hundreds of steps at batch 4; a faster pose rate let it explain the
      road's motion as pitch before depth took shape (learning rates; pitch-and-climb mode);
    - a 100-step linear warm-up: without it Adam's first steps sometimes blew the pose net up
      (warm-up);
    - GroupNorm in the pose towers and in the depth net (packnet): without it layers died and
      the nets output constants (dead pose towers; a dead depth encoder);
    - whole-sample mirror with probability 0.5 (monodepth2): without it the pose net learned
      the streets' left-right asymmetry as a turn bias ("What each pressure did", mirror);
    - a weight average, decay 0.998: its held-out ATE is steadier and lower than the trained
      weights' ("What each pressure did", weight average).
    """
    return TrainConfig(
        preset="cpu",
        experiment_name="twostream-cpu",
        data=DataConfig(height=128, width=128),
        depth_net=DepthNetConfig(width_mult=0.5, group_norm=True),
        pose_net=PoseNetConfig(width_mult=0.5, group_norm=True),
        loss=LossConfig(smoothness_weight=1e-3),
        augment=AugmentConfig(mirror_probability=0.5),
        optim=OptimConfig(
            batch_size=4,
            epochs=20,
            lr_step_epochs=8.0,
            lr_depth=2e-3,
            lr_pose=1e-3,
            warmup_steps=100,
            weight_average_decay=0.998,
        ),
        schedule=ScheduleConfig(
            log_every=5, image_every=50, checkpoint_every=100, val_max_samples=64
        ),
    )


PRESETS = {"paper": paper_preset, "cpu": cpu_preset}


def to_dict(cfg: Any) -> dict[str, Any]:
    """Nested plain dict (tuples become lists) for TOML/JSON/Ray."""

    def convert(value: Any) -> Any:
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            return {f.name: convert(getattr(value, f.name)) for f in dataclasses.fields(value)}
        if isinstance(value, tuple):
            return [convert(v) for v in value]
        return value

    return convert(cfg)


def to_flat_dict(cfg: Any) -> dict[str, Any]:
    """Dotted keys, e.g. ``{"optim.lr_depth": 0.001}`` (for mlflow params)."""
    flat: dict[str, Any] = {}

    def walk(prefix: str, value: Any) -> None:
        if isinstance(value, dict):
            for key, sub in value.items():
                walk(f"{prefix}{key}.", sub)
        else:
            flat[prefix[:-1]] = value

    walk("", to_dict(cfg))
    return flat


def _check_value(path: str, hint: Any, value: Any) -> Any:
    """Type-check ``value`` against ``hint`` and convert lists to tuples."""
    origin = typing.get_origin(hint)
    if origin is Literal:
        if value not in typing.get_args(hint):
            raise ValueError(f"{path}: {value!r} is not one of {list(typing.get_args(hint))}")
        return value
    if origin is tuple:
        if not isinstance(value, Sequence) or isinstance(value, str):
            raise ValueError(f"{path}: expected a list, got {value!r}")
        args = typing.get_args(hint)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_check_value(f"{path}[{i}]", args[0], v) for i, v in enumerate(value))
        if len(value) != len(args):
            raise ValueError(f"{path}: expected {len(args)} values, got {list(value)!r}")
        return tuple(
            _check_value(f"{path}[{i}]", a, v)
            for i, (a, v) in enumerate(zip(args, value, strict=True))
        )
    if origin in (types.UnionType, typing.Union):
        for option in typing.get_args(hint):
            try:
                return _check_value(path, option, value)
            except ValueError:
                continue
        raise ValueError(f"{path}: {value!r} does not match {hint}")
    if hint is type(None):
        if value is not None:
            raise ValueError(f"{path}: expected null, got {value!r}")
        return value
    if hint is bool:
        if not isinstance(value, bool):
            raise ValueError(f"{path}: expected true/false, got {value!r}")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"{path}: expected an integer, got {value!r}")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ValueError(f"{path}: expected a number, got {value!r}")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise ValueError(f"{path}: expected a string, got {value!r}")
        return value
    raise TypeError(f"{path}: unsupported config type {hint}")  # a bug in this module


def from_dict(cls: type, data: Mapping[str, Any], *, base: Any = None, path: str = "") -> Any:
    """Build dataclass ``cls`` from a nested mapping, strictly.

    Keys absent from ``data`` keep their value in ``base`` (or the field default). An unknown
    key raises ``ValueError`` naming it and listing the valid keys of that section.
    """
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    unknown = sorted(set(data) - set(names))
    if unknown:
        where = path.rstrip(".") or "top level"
        raise ValueError(
            f"unknown config key(s) {[path + k for k in unknown]} in {where}; valid keys: {names}"
        )
    values = {}
    for name in names:
        hint = hints[name]
        current = getattr(base, name) if base is not None else None
        if dataclasses.is_dataclass(hint):
            sub = data.get(name, {})
            if not isinstance(sub, Mapping):
                raise ValueError(f"{path}{name}: expected a table of keys, got {sub!r}")
            values[name] = from_dict(hint, sub, base=current, path=f"{path}{name}.")
        elif name in data:
            values[name] = _check_value(path + name, hint, data[name])
        elif base is not None:
            values[name] = current
    return cls(**values)


def parse_override(text: str) -> tuple[list[str], Any]:
    """Parse ``a.b.c=value``; the value is read as TOML (``1e-4``, ``true``, ``[1, 2]``)
    and falls back to a bare string (``fusion=concat``)."""
    key, sep, raw = text.partition("=")
    if not sep or not key.strip():
        raise ValueError(f"override {text!r} must look like section.key=value")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    return key.strip().split("."), value


def _merge(into: dict[str, Any], keys: list[str], value: Any) -> None:
    node = into
    for key in keys[:-1]:
        node = node.setdefault(key, {})
        if not isinstance(node, dict):
            raise ValueError(f"override {'.'.join(keys)}: {key} is not a section")
    node[keys[-1]] = value


def validate(cfg: TrainConfig) -> TrainConfig:
    """Cross-field checks that types alone cannot express; raises ``ValueError``."""
    problems = []
    if cfg.data.height < MIN_IMAGE_SIDE or cfg.data.width < MIN_IMAGE_SIDE:
        problems.append(f"data.height and data.width must be at least {MIN_IMAGE_SIDE}")
    if 0 in cfg.data.context_offsets or not cfg.data.context_offsets:
        problems.append("data.context_offsets must be non-empty and non-zero")
    if cfg.pose_net.group_norm_groups < 1 or not cfg.pose_net.difference_gain > 0:
        problems.append("need pose_net.group_norm_groups >= 1 and pose_net.difference_gain > 0")
    if not 0 < cfg.depth_net.min_depth < cfg.depth_net.max_depth:
        problems.append("need 0 < depth_net.min_depth < depth_net.max_depth")
    patches = cfg.augment.noise_patches
    low, high = patches.coverage
    if not 0.0 <= low <= high < 1.0:
        problems.append("augment.noise_patches.coverage must satisfy 0 <= low <= high < 1")
    if not 1 <= patches.side_px[0] <= patches.side_px[1]:
        problems.append("augment.noise_patches.side_px must satisfy 1 <= low <= high")
    side_scale = math.sqrt(cfg.data.height * cfg.data.width) / patches.reference_size
    smallest_share = (patches.side_px[0] * side_scale) ** 2 / (cfg.data.height * cfg.data.width)
    if patches.enabled and high > 0 and smallest_share > high:
        problems.append(
            "augment.noise_patches: the smallest patch covers more than "
            "coverage[1]; no mask can satisfy the range"
        )
    if not 0.0 <= cfg.augment.mirror_probability <= 1.0:
        problems.append("augment.mirror_probability must be in [0, 1]")
    if not 0.0 <= cfg.augment.reversal_probability <= 1.0:
        problems.append("augment.reversal_probability must be in [0, 1]")
    for name in ("static_pair_weight", "static_view_weight"):
        if getattr(cfg.loss, name) < 0:
            problems.append(f"loss.{name} must be >= 0")
    if cfg.loss.rotation_pair_weight < 0 or not cfg.loss.rotation_pair_max_deg > 0:
        problems.append("loss.rotation_pair_weight must be >= 0, rotation_pair_max_deg > 0")
    offsets = cfg.data.context_offsets
    if cfg.loss.composition_weight < 0:
        problems.append("loss.composition_weight must be >= 0")
    elif cfg.loss.composition_weight > 0 and not (len(offsets) == 2 and offsets[0] < offsets[1]):
        problems.append("loss.composition_weight needs two data.context_offsets in time order")
    solo = cfg.pose_net.solo_tower_probability
    if not 0.0 <= solo <= 1.0:
        problems.append("pose_net.solo_tower_probability must be in [0, 1]")
    elif solo > 0 and not (cfg.pose_net.two_stream and cfg.pose_net.fusion == "mean"):
        problems.append("pose_net.solo_tower_probability needs two_stream and fusion = mean")
    towers = cfg.loss.tower_photometric_weight
    if towers < 0:
        problems.append("loss.tower_photometric_weight must be >= 0")
    elif towers > 0 and not (cfg.pose_net.two_stream and cfg.pose_net.fusion != "concat"):
        problems.append("loss.tower_photometric_weight needs two_stream and fusion mean or learned")
    if not 0.0 <= cfg.augment.retarget_probability <= 1.0:
        problems.append("augment.retarget_probability must be in [0, 1]")
    for name in ("batch_size", "epochs"):
        if getattr(cfg.optim, name) < 1:
            problems.append(f"optim.{name} must be at least 1")
    if not 0.0 <= cfg.optim.weight_average_decay < 1.0:
        problems.append("optim.weight_average_decay must be in [0, 1) (0: off)")
    if not cfg.optim.lr_step_epochs > 0:
        problems.append("optim.lr_step_epochs must be > 0")
    for name in ("warmup_steps", "grad_clip_norm", "collapse_patience"):
        if getattr(cfg.optim, name) < 0:
            problems.append(f"optim.{name} must be >= 0 (0: off)")
    for name in ("log_every", "image_every", "checkpoint_every", "val_max_samples"):
        if getattr(cfg.schedule, name) < 1:
            problems.append(f"schedule.{name} must be at least 1")
    if problems:
        raise ValueError("invalid config: " + "; ".join(problems))
    return cfg


def load_config(
    preset: str = "paper",
    *,
    path: str | Path | None = None,
    paths: Sequence[str | Path] = (),
    overrides: Sequence[str] = (),
) -> TrainConfig:
    """Preset, then TOML override files in order (``path``, then ``paths``: a later file
    overrides an earlier one key by key), then ``--set`` overrides; strict and validated."""
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; valid presets: {sorted(PRESETS)}")
    files = [Path(p) for p in ([path] if path is not None else []) + list(paths)]
    data: dict[str, Any] = {}
    for file in files:
        try:
            layer = tomllib.loads(file.read_text())
        except FileNotFoundError:
            raise ValueError(f"config file {file} does not exist") from None
        except tomllib.TOMLDecodeError as error:
            raise ValueError(f"config file {file} is not valid TOML: {error}") from None
        for keys, value in _leaves(layer):
            _merge(data, keys, value)
    for text in overrides:
        keys, value = parse_override(text)
        _merge(data, keys, value)
    try:
        cfg = from_dict(TrainConfig, data, base=PRESETS[preset]())
    except ValueError as error:
        source = f" (from {', '.join(map(str, files))})" if files else ""
        raise ValueError(f"{error}{source}") from None
    return validate(cfg)


def _leaves(table: Mapping[str, Any], prefix: tuple[str, ...] = ()) -> list[tuple[list[str], Any]]:
    """(key path, value) of every non-table value of a TOML table."""
    leaves = []
    for key, value in table.items():
        if isinstance(value, Mapping):
            leaves += _leaves(value, (*prefix, key))
        else:
            leaves.append(([*prefix, key], value))
    return leaves


def config_from_dict(data: Mapping[str, Any]) -> TrainConfig:
    """Rebuild a full config from ``to_dict`` output (checkpoints, Ray workers)."""
    return validate(from_dict(TrainConfig, data))
