"""The objective scan's oracle: with the true depth of a rendered world, the photometric loss
is lowest at the true motion, in yaw and in step; the turn statistics of exact predictions."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import bending_world

from pipeline.benchmarks.objective_scan import (
    STEP,
    YAW,
    sample,
    scaled,
    true_depth,
    true_depth_loss,
    true_vectors,
    turn_statistics,
)
from pipeline.benchmarks.probe import World
from pipeline.build import build_sfm_model
from pipeline.config import load_config


@pytest.fixture(scope="module")
def turning_world() -> World:
    return bending_world()


def test_the_true_depth_loss_is_lowest_at_the_true_yaw_and_step(turning_world: World) -> None:
    model = build_sfm_model(load_config("cpu")).eval()
    t = 5
    truth = true_vectors(turning_world, t)
    assert np.degrees(abs(float(truth[1, YAW]))) > 2.0  # a bend, so the yaw matters
    inputs, depth = sample(turning_world, t), true_depth(turning_world, t)
    at_truth = true_depth_loss(model, inputs, depth, truth)
    for part, scales in ((YAW, (0.0, 2.0)), (STEP, (0.5, 2.0))):
        for s in scales:
            assert true_depth_loss(model, inputs, depth, scaled(truth, part, s)) > at_truth


def test_turn_statistics_of_exact_and_of_turn_blind_predictions() -> None:
    rng = np.random.default_rng(0)
    true = np.zeros((200, 6))
    true[:, YAW] = rng.normal(0, 0.005, 200)
    true[:, 2] = -1.0
    true[:, 0] = -0.5 * true[:, YAW]  # the chord of a bend points half the turn aside
    exact = turn_statistics(true, true)
    assert exact["yaw_gain"] == pytest.approx(1.0) and exact["yaw_corr"] == pytest.approx(1.0)
    assert exact["sideways_vs_yaw_corr_predicted"] == pytest.approx(
        exact["sideways_vs_yaw_corr_true"]
    )
    blind = true.copy()
    blind[:, YAW] = rng.normal(0, 0.005, 200)
    blind[:, 0] = rng.normal(0, 0.002, 200)
    stats = turn_statistics(blind, true)
    assert abs(stats["yaw_gain"]) < 0.3 and abs(stats["sideways_vs_yaw_corr_predicted"]) < 0.3
