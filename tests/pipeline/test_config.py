"""The config tree: presets, strict loading, overrides, round trips."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from pipeline.config import (
    TrainConfig,
    config_from_dict,
    cpu_preset,
    load_config,
    paper_preset,
    to_dict,
    to_flat_dict,
)


def test_paper_preset_is_exactly_the_paper() -> None:
    cfg = paper_preset()
    assert (cfg.data.height, cfg.data.width) == (320, 320)
    assert cfg.optim.batch_size == 8
    assert cfg.optim.epochs == 200
    assert cfg.optim.betas == (0.9, 0.999)
    assert (cfg.optim.lr_depth, cfg.optim.lr_pose) == (1e-3, 5e-4)
    assert (cfg.optim.lr_step_epochs, cfg.optim.lr_gamma) == (80, 0.5)
    assert cfg.optim.warmup_steps == 0 and cfg.optim.grad_clip_norm == 0.0  # no warm-up, no clip
    assert cfg.loss.ssim_weight == 0.85
    assert cfg.loss.smoothness_weight == 0.1
    patches = cfg.augment.noise_patches
    assert patches.enabled and patches.coverage == (0.2, 0.4) and patches.side_px == (80, 100)
    assert cfg.pose_net.two_stream and cfg.depth_net.width_mult == 1.0


def test_cpu_preset_is_small() -> None:
    cfg = cpu_preset()
    assert cfg.data.height * cfg.data.width <= 128 * 128
    assert cfg.depth_net.width_mult == 0.5 and cfg.pose_net.width_mult == 0.5
    assert cfg.preset == "cpu"
    assert cfg.loss.smoothness_weight == 1e-3  # see cpu_preset's docstring
    assert (cfg.optim.lr_depth, cfg.optim.lr_pose) == (2e-3, 1e-3)  # ditto
    assert cfg.optim.warmup_steps == 100  # ditto
    assert cfg.loss.ssim_weight == 0.85 and cfg.augment.noise_patches.coverage == (0.2, 0.4)


def test_configs_are_frozen_and_slotted() -> None:
    cfg = paper_preset()
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.seed = 3  # type: ignore[misc]
    with pytest.raises((AttributeError, TypeError)):
        object.__setattr__(cfg.optim, "batchsize", 3)


def test_unknown_key_is_an_error_listing_valid_keys(tmp_path: Path) -> None:
    path = tmp_path / "exp.toml"
    path.write_text("[optim]\nbatchsize = 4\n")
    with pytest.raises(ValueError, match=r"optim\.batchsize") as info:
        load_config("cpu", path=path)
    message = str(info.value)
    assert "batch_size" in message and "lr_depth" in message and str(path) in message
    with pytest.raises(ValueError, match="valid keys"):
        load_config("cpu", overrides=["lossx.ssim_weight=0.5"])


def test_config_files_layer_in_order_then_set_overrides(tmp_path: Path) -> None:
    base, arm = tmp_path / "main.toml", tmp_path / "arm.toml"
    base.write_text(
        "seed = 3\n[optim]\nlr_pose = 5e-4\nbatch_size = 8\n[pose_net]\nfusion = 'learned'\n"
    )
    arm.write_text("[optim]\nlr_pose = 2e-4\n[pose_net]\ntwo_stream = false\n")
    cfg = load_config("cpu", paths=[base, arm], overrides=["optim.batch_size=2"])
    assert cfg.seed == 3 and cfg.pose_net.fusion == "learned"  # from the first file
    assert cfg.optim.lr_pose == 2e-4 and not cfg.pose_net.two_stream  # the second overrides
    assert cfg.optim.batch_size == 2  # --set last
    assert cfg.optim.lr_depth == 2e-3  # the preset where no layer says otherwise
    with pytest.raises(ValueError, match=r"does not exist"):
        load_config("cpu", paths=[base, tmp_path / "missing.toml"])


def test_types_and_choices_are_checked() -> None:
    with pytest.raises(ValueError, match="integer"):
        load_config("cpu", overrides=["optim.batch_size=2.5"])
    with pytest.raises(ValueError, match="one of"):
        load_config("cpu", overrides=["pose_net.fusion=sum"])
    with pytest.raises(ValueError, match="true/false"):
        load_config("cpu", overrides=["loss.automask=1"])
    with pytest.raises(ValueError, match="2 values"):
        load_config("cpu", overrides=["augment.noise_patches.coverage=[0.1]"])
    with pytest.raises(ValueError, match="unknown preset"):
        load_config("gpu")


def test_file_then_overrides_then_validation(tmp_path: Path) -> None:
    path = tmp_path / "exp.toml"
    path.write_text('seed = 7\n[pose_net]\nfusion = "concat"\n[optim]\nlr_pose = 1e-4\n')
    cfg = load_config(
        "cpu",
        path=path,
        overrides=[
            "optim.lr_pose=2e-4",
            "pose_net.fusion=learned",
            "augment.noise_patches.coverage=[0.1, 0.3]",
        ],
    )
    assert cfg.seed == 7
    assert cfg.optim.lr_pose == 2e-4  # --set wins over the file
    assert cfg.pose_net.fusion == "learned"
    assert cfg.augment.noise_patches.coverage == (0.1, 0.3)
    assert cfg.data.height == 128  # untouched keys keep the preset
    with pytest.raises(ValueError, match="min_depth"):
        load_config("cpu", overrides=["depth_net.min_depth=200.0"])
    with pytest.raises(ValueError, match="smallest patch"):
        load_config("cpu", overrides=["augment.noise_patches.coverage=[0.01, 0.02]"])
    with pytest.raises(ValueError, match="weight_average_decay"):
        load_config("cpu", overrides=["optim.weight_average_decay=1.0"])


def test_dict_round_trip_and_flat_keys() -> None:
    cfg = load_config("cpu", overrides=["pose_net.two_stream=false"])
    assert config_from_dict(to_dict(cfg)) == cfg
    flat = to_flat_dict(cfg)
    assert flat["optim.lr_depth"] == cfg.optim.lr_depth
    assert flat["augment.noise_patches.side_px"] == [80, 100]
    assert flat["pose_net.two_stream"] is False
    assert len(flat) == len(set(flat))
    assert isinstance(config_from_dict(to_dict(TrainConfig())), TrainConfig)


EXPERIMENTS = Path(__file__).resolve().parents[2] / "infra" / "experiments"


@pytest.mark.parametrize("path", sorted(EXPERIMENTS.glob("*.toml")), ids=lambda p: p.name)
def test_every_recorded_experiment_loads_strictly(path: Path) -> None:
    """Each checked-in experiment configuration is valid for the preset it is run with
    (learning-benchmark arms on top of its main arm)."""
    if path.name.startswith(("arm-", "sweep-")):
        cfg = load_config("cpu", paths=[EXPERIMENTS / "learning-main.toml", path])
    else:
        cfg = load_config("cpu" if path.name.startswith("learning") else "paper", paths=[path])
    assert cfg.optim.epochs >= 1
