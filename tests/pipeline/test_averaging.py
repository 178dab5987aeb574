"""The weight average: its ramped decay, its arithmetic, and that training never touches it."""

from __future__ import annotations

import itertools

import pytest
import torch
from helpers import TINY_MODEL, tiny_batch

from pipeline.averaging import WeightAverage, ramped_decay
from pipeline.build import build_optimizer, build_sfm_model
from pipeline.config import load_config
from pipeline.train_loop import train_step

SMALL = [*TINY_MODEL, "augment.noise_patches.enabled=false"]


def small_model():
    cfg = load_config("cpu", overrides=SMALL)
    return build_sfm_model(cfg), cfg


def test_the_decay_ramps_up_to_its_setting_and_never_past_it() -> None:
    assert ramped_decay(0.998, 0) == pytest.approx(0.1)
    assert ramped_decay(0.998, 90) == pytest.approx(0.91)
    decays = [ramped_decay(0.998, n) for n in range(20000)]
    assert all(a <= b for a, b in itertools.pairwise(decays))
    assert max(decays) == 0.998 and decays[-1] == 0.998


def test_the_average_follows_the_trained_weights_by_the_ramped_rule() -> None:
    torch.manual_seed(0)
    model, cfg = small_model()
    optimizer = build_optimizer(cfg, model)
    average = WeightAverage(model, decay=0.5)
    snapshots = [{k: v.clone() for k, v in model.state_dict().items()}]
    for _ in range(3):
        train_step(model, optimizer, tiny_batch())
        average.update(model)
        snapshots.append({k: v.clone() for k, v in model.state_dict().items()})
    assert average.updates == 3
    # Recompute the average by hand from the snapshots: a_0 = w_0, a_n = d a + (1 - d) w_n.
    averaged = average.model.state_dict()
    for key, first in snapshots[0].items():
        expected = first.clone()
        for n, snapshot in enumerate(snapshots[1:]):
            d = ramped_decay(0.5, n)
            expected = d * expected + (1 - d) * snapshot[key]
        torch.testing.assert_close(averaged[key], expected)
    # It is an average, not the last weights: the trained model moved on without it.
    head = "pose_net.rgb_head.weight"
    assert not torch.allclose(averaged[head], snapshots[-1][head])
    assert not any(p.requires_grad for p in average.model.parameters())
    assert not average.model.training


def test_an_average_of_unchanging_weights_is_those_weights() -> None:
    model, _ = small_model()
    average = WeightAverage(model, decay=0.99)
    for _ in range(5):
        average.update(model)
    for a, b in zip(average.model.state_dict().values(), model.state_dict().values(), strict=True):
        torch.testing.assert_close(a, b)


@pytest.mark.parametrize("decay", [0.0, 1.0, -0.5])
def test_a_decay_outside_the_open_unit_interval_is_refused(decay: float) -> None:
    model, _ = small_model()
    with pytest.raises(ValueError, match="decay"):
        WeightAverage(model, decay=decay)
