"""The learning benchmark's pieces that run without training: its figure and verdicts from a
real mlflow store, the checks of a reused run, the per-world report and ``learning.json``."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import cv2
import pytest

from pipeline import tracking
from pipeline.benchmarks.common import main_run_entry, main_run_map, seed_list
from pipeline.benchmarks.learning import benchmark_learning, input_size
from pipeline.benchmarks.learning_report import (
    Scored,
    acceptance,
    flat_depth_verdict,
    learning_json,
    plot_curves,
    row,
    worlds_below,
)
from pipeline.benchmarks.learning_runs import (
    MAIN_CONFIG,
    Arm,
    ArmRun,
    config_mismatches,
    lr_schedule_text,
)
from pipeline.benchmarks.learning_scores import METRICS, pooled, ratios
from pipeline.benchmarks.learning_worlds import world_config, write_test, write_val
from pipeline.config import load_config, to_flat_dict
from pipeline.metric_names import logged_metrics


def test_curves_figure_is_drawn_from_a_real_store_with_a_baseline_metric(tmp_path: Path) -> None:
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    tracking.init_store(uri)
    tracker = tracking.Tracker(uri)
    run_id = tracker.start("learning-benchmark-test", run_name="arm")
    for step, ate in ((100, 0.08), (200, 0.05), (300, 0.03)):
        tracker.log_metrics(  # under the names training logs them by
            logged_metrics(
                {"val_ate5_mean": ate, "val_ate5_straight": 0.045, "val_abs_rel": 0.3,
                 "val_inv_depth_cv": 0.9, "val_photometric": 0.06, "val_yaw_gain": ate * 10,
                 "val_stride2_step_ratio": 0.06 / ate, "val_stride2_step_ratio_true": 1.99}),
            step,
        )  # fmt: skip
    tracker.end()
    path = tmp_path / "docs" / "curves.png"
    plot_curves([ArmRun("two-stream", 300, 1.0, "ckpt", "ckpt", run_id)], uri, path)
    image = cv2.imread(str(path))
    assert image is not None and image.shape[0] > 100 and image.shape[1] > 300
    assert image.std() > 10  # something is drawn, not a blank canvas


def test_flat_depth_verdict_names_the_runs_whose_last_validation_is_flat(tmp_path: Path) -> None:
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    tracking.init_store(uri)
    arms = []
    # One run that learned depth, one whose depth went flat and stayed, one that recovered.
    for name, curve in (("learned", (0.3, 0.9)), ("collapsed", (0.4, 0.07)),
                        ("recovered", (0.05, 0.8))):  # fmt: skip
        tracker = tracking.Tracker(uri)
        run_id = tracker.start("learning-benchmark-test", run_name=name)
        for step, value in zip((100, 200), curve, strict=True):
            tracker.log_metrics(logged_metrics({"val_inv_depth_cv": value}), step)
        tracker.end()
        arms.append(ArmRun(name, 200, 1.0, "ckpt", "ckpt", run_id))
    verdict = flat_depth_verdict(arms, uri)
    assert verdict.startswith("- Depth COLLAPSED") and "collapsed (200 steps, 0.07)" in verdict
    assert "learned" not in verdict and "recovered" not in verdict
    assert "no run ended" in flat_depth_verdict([arms[0], arms[2]], uri)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"reuse": {"RGB only": "0123"}}, r"no arm named \['RGB only'\]"),
        ({"seeds": (1, 1)}, "seeds repeat"),
        ({"seeds": (1, 2), "main_runs": {3: "0123"}}, r"--main-run for seeds not in --seeds"),
        ({"lr_step_share": 0.0}, r"lr_step_share must be in \(0, 1\]"),
    ],
)
def test_contradictory_options_fail_before_any_work(kwargs: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        benchmark_learning(False, None, None, **kwargs)


def test_the_stated_schedule_follows_the_configured_rate_factor() -> None:
    assert lr_schedule_text(0.5) == "halved at 40 % and 80 % of each run"
    assert lr_schedule_text(1.0) == "constant"
    assert lr_schedule_text(0.1) == "times 0.1 at 40 % and 80 % of each run"
    assert lr_schedule_text(0.5, 0.8) == "halved at 80 % of each run"
    assert lr_schedule_text(0.5, 1.0) == "constant"  # a step at the very end acts on nothing


def test_seed_and_main_run_options() -> None:
    assert seed_list("1,2,3") == (1, 2, 3)
    with pytest.raises(argparse.ArgumentTypeError, match="'1,x'"):
        seed_list("1,x")
    assert main_run_entry("abc123") == (None, "abc123")
    assert main_run_entry("2=abc123") == (2, "abc123")
    with pytest.raises(argparse.ArgumentTypeError, match="'x=abc'"):
        main_run_entry("x=abc")
    with pytest.raises(ValueError, match="for seed 1: a and c"):
        main_run_map([(1, "a"), (2, "b"), (1, "c")])


def test_a_reused_run_is_checked_against_the_config_it_was_logged_with(tmp_path: Path) -> None:
    # The run's params go through the tracker and the store as a training job logs them, so
    # the comparison sees the strings mlflow gives back (floats, lists as JSON).
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    tracking.init_store(uri)
    trained_with = ["seed=2", "optim.lr_step_epochs=0.123456789",
                    "augment.noise_patches.probability=0.5"]  # fmt: skip
    tracker = tracking.Tracker(uri)
    run_id = tracker.start("learning-benchmark", run_name="arm")
    params = to_flat_dict(load_config("cpu", overrides=trained_with))
    tracker.log_params({**params, "job.workers": 2, "job.shards": "/tmp/elsewhere"})
    tracker.end()
    logged = tracker.client.get_run(run_id).data.params
    assert config_mismatches(logged, load_config("cpu", overrides=trained_with)) == []
    other = load_config("cpu", overrides=["seed=2", "optim.lr_step_epochs=0.123456789"])
    assert config_mismatches(logged, other) == [
        "augment.noise_patches.probability: run 0.5, expected 1.0"
    ]
    del logged["optim.lr_pose"]
    assert config_mismatches(logged, load_config("cpu", overrides=trained_with)) == [
        f"optim.lr_pose: run (not logged), expected {params['optim.lr_pose']}"
    ]


def test_a_field_added_after_a_run_matches_only_at_its_default() -> None:
    params = tracking.flatten_params(to_flat_dict(load_config("cpu")))
    del params["augment.reversal_probability"]
    assert config_mismatches(params, load_config("cpu")) == []
    asked = load_config("cpu", overrides=["augment.reversal_probability=0.25"])
    assert config_mismatches(params, asked) == [
        "augment.reversal_probability: run (not logged), expected 0.25"
    ]


def _metrics(frames: float, **values: float) -> dict[str, float | None]:
    return {**dict.fromkeys(METRICS), "frames": frames, **values}


MODEL = {"a": _metrics(100, ate5=0.01, t_rel=20.0, static_share=0.2),
         "b": _metrics(300, ate5=0.05, t_rel=60.0, static_share=0.4)}  # fmt: skip
STRAIGHT = {"a": _metrics(100, ate5=0.02, t_rel=40.0), "b": _metrics(300, ate5=0.04, t_rel=50.0)}


def test_pooled_metrics_are_frame_weighted_and_ratios_are_per_world() -> None:
    pool = pooled(MODEL)
    assert pool["ate5"] == pytest.approx((100 * 0.01 + 300 * 0.05) / 400)  # 0.04
    assert pool["static_share"] == pytest.approx(0.35) and pool["yaw_gain"] is None
    per_world = ratios(MODEL, STRAIGHT)
    assert per_world["a"] == pytest.approx({"ate5": 0.5, "t_rel": 0.5})
    assert per_world["b"] == pytest.approx({"ate5": 1.25, "t_rel": 1.2})
    assert worlds_below(MODEL, STRAIGHT) == 1
    # Pooled 0.04 / 0.035 = 1.14x, worlds from 0.50x to 1.25x.
    assert "| 1.14x (0.50-1.25) |" in row("m", "1", "10", "1", MODEL, STRAIGHT)


def test_acceptance_names_every_bar_met_or_not() -> None:
    scored = Scored(ArmRun("main", 10, 130.0, "c", "c", "r"), 1, True, MODEL, MODEL)
    lines = acceptance(scored, STRAIGHT)
    assert "static_share 0.35 (<= 0.3): NOT met" in lines
    assert "ate5 1.14x straight-ahead (<= 0.6x): NOT met" in lines
    assert "worlds with ATE5 and t_rel below straight-ahead 1 of 2 (>= 6): NOT met" in lines
    assert "training 130 min (<= 120): NOT met" in lines
    good = Scored(ArmRun("main", 10, 60.0, "c", "c", "r"), 1, True,
                  {w: {**m, "static_share": 0.1} for w, m in MODEL.items()}, MODEL)  # fmt: skip
    assert "static_share 0.10 (<= 0.3): met" in acceptance(good, STRAIGHT)
    assert "training 60 min (<= 120): met" in acceptance(good, STRAIGHT)
    assert not [line for line in acceptance(good, STRAIGHT) if "budget" in line]
    stopped = Scored(ArmRun("main", 7, 60.0, "c", "c", "r", stopped="training collapsed: x"),
                     1, True, MODEL, MODEL)  # fmt: skip
    assert ("trained to the end of its budget: NOT met (training collapsed: x; scored at its "
            "last checkpoint, step 7)") in acceptance(stopped, STRAIGHT)  # fmt: skip


def test_learning_json_has_every_arm_world_and_baseline() -> None:
    scored = [Scored(ArmRun("main", 10, 60.0, "c", "c", "r1"), 1, True, MODEL, MODEL),
              Scored(ArmRun("rgb", 5, 30.0, "c", "c", "r2", stopped="training collapsed: x"),
                     1, False, MODEL, MODEL)]  # fmt: skip
    data = learning_json("python jobs/benchmark.py learning", "abc", scored,
                         {"straight_ahead": STRAIGHT, "zero_motion": STRAIGHT})  # fmt: skip
    assert set(data) == {"command", "code", "baselines", "arms"}
    assert set(data["baselines"]) == {"straight_ahead", "zero_motion"}
    assert set(data["baselines"]["straight_ahead"]["test_worlds"]) == {"a", "b"}
    main = data["arms"][0]
    assert main["main"] is True and main["seed"] == 1 and main["steps"] == 10
    assert set(main["test"]) == set(METRICS) and set(main["test_worlds"]) == {"a", "b"}
    assert main["test_worlds"]["a"]["yaw_gain"] is None  # null where it does not apply
    assert not data["arms"][1]["main"]
    assert main["stopped"] is None and data["arms"][1]["stopped"] == "training collapsed: x"
    assert math.isclose(main["test"]["ate5"], 0.04)


def test_a_wider_world_keeps_the_field_of_view_with_more_pixels_per_degree() -> None:
    square = world_config(("09",), 1, 1, 10).camera
    wide = world_config(("09",), 1, 1, 10, width=256, height=64).camera
    assert (wide.width, wide.height) == (256, 64)

    def horizontal_fov(camera) -> float:
        return 2 * math.atan(camera.width / 2 / camera.fx)

    assert horizontal_fov(wide) == pytest.approx(horizontal_fov(square))
    assert wide.fx / square.fx == pytest.approx(2.0)  # pixels per degree at the centre


def test_the_worlds_follow_the_arms_input_size_and_arms_must_agree_on_it() -> None:
    wide = ("data.width=256", "data.height=64")
    plain, widened = Arm("a", (MAIN_CONFIG,), ()), Arm("b", (MAIN_CONFIG,), wide)
    assert input_size([plain]) == (128, 128) and input_size([widened, widened]) == (256, 64)
    with pytest.raises(ValueError, match=r"different input sizes \[\(128, 128\), \(256, 64\)\]"):
        input_size([plain, widened])


def test_every_set_is_written_at_the_size_asked_for(tmp_path: Path) -> None:
    val = write_val(tmp_path / "val", 2, width=32, height=16)
    test = write_test(tmp_path / "test", 2, width=32, height=16)
    for world_set in (val, test):
        for name in world_set.names:
            image = cv2.imread(str(world_set.root / "sequences" / name / "image_2" / "000001.png"))
            assert image.shape == (16, 32, 3), (world_set.root, name)
