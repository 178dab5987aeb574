"""The learning benchmark's curves figure, drawn from a real mlflow store, and its checks."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import cv2
import pytest
from mlflow.tracking import MlflowClient

from jobs.bench_learning import (
    ArmRun,
    _distinct_runs,
    _flat_depth_verdict,
    _mean_metrics,
    _seeds_verdict,
    benchmark_learning,
    config_mismatches,
    lr_schedule_text,
    plot_curves,
)
from pipeline import tracking
from pipeline.benchmarks.common import main_run_entry, main_run_map, seed_list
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
    arm = ArmRun("two-stream", 300, 1.0, "ckpt", "ckpt", run_id)
    path = tmp_path / "docs" / "curves.png"
    plot_curves([arm], uri, path)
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
    verdict = _flat_depth_verdict(arms, uri)
    assert verdict.startswith("- Depth COLLAPSED") and "collapsed (200 steps, 0.07)" in verdict
    assert "learned" not in verdict and "recovered" not in verdict
    assert "no run ended" in _flat_depth_verdict([arms[0], arms[2]], uri)


def test_reusing_an_arm_that_does_not_exist_fails_before_any_work() -> None:
    with pytest.raises(ValueError, match=r"no arm named \['RGB only'\]"):
        benchmark_learning(False, None, None, reuse={"RGB only": "0123"})


def test_seeds_verdict_counts_per_metric_the_seeds_that_beat_straight_ahead() -> None:
    straight = {"ate5_mean": 0.04, "ate3_mean": 0.02, "t_rel_snippet": 50.0, "r_rel_snippet": 20.0}
    seeds = [
        {"ate5_mean": 0.03, "ate3_mean": 0.01, "t_rel_snippet": 40.0, "r_rel_snippet": 22.0},
        {"ate5_mean": 0.02, "ate3_mean": 0.03, "t_rel_snippet": 45.0, "r_rel_snippet": 24.0},
    ]
    verdict = _seeds_verdict(seeds, straight)
    assert "ATE5 in 2 of 2 (0.50x-0.75x)" in verdict
    assert "ATE3 in 1 of 2 (0.50x-1.50x)" in verdict
    assert "t_rel in 2 of 2 (0.80x-0.90x)" in verdict
    assert "r_rel in 0 of 2 (1.10x-1.20x)" in verdict
    seeds[1]["t_rel_snippet"] = math.nan  # a sequence too short for a 100 m segment
    assert "t_rel not defined for every seed" in _seeds_verdict(seeds, straight)


def test_mean_metrics_keeps_only_metrics_every_run_has() -> None:
    mean = _mean_metrics([{"ate5_mean": 0.02, "frames": 10.0}, {"ate5_mean": 0.04}])
    assert mean == {"ate5_mean": pytest.approx(0.03)}


def test_the_stated_schedule_follows_the_configured_rate_factor() -> None:
    # The budget line must not claim a halving that `--set optim.lr_gamma=1` switched off.
    assert lr_schedule_text(0.5) == "halved at 40 % and 80 % of each run"
    assert lr_schedule_text(1.0) == "constant"
    assert lr_schedule_text(0.1) == "times 0.1 at 40 % and 80 % of each run"


def test_an_arm_that_is_the_main_run_is_plotted_once() -> None:
    main = ArmRun("paper, seed 1", 100, 1.0, "ckpt", "ckpt", "run-a")
    other = ArmRun("RGB-only", 100, 1.0, "ckpt", "ckpt", "run-b")
    again = ArmRun("paper", 100, 1.0, "ckpt", "ckpt", "run-a")
    assert _distinct_runs([main, other, again]) == [main, other]


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"seeds": (1, 2), "overrides": ("seed=3",)}, "not both"),
        ({"seeds": (1, 2), "main_runs": {None: "0123"}}, "with --seeds give SEED=RUN_ID"),
        ({"seeds": (1, 2), "main_runs": {3: "0123"}}, "seeds \\['3'\\]"),
        ({"main_runs": {1: "0123"}}, "without --seeds one RUN_ID"),
        ({"seeds": (1, 1)}, "seeds repeat"),
    ],
)
def test_contradictory_seed_options_fail_before_any_work(kwargs: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        benchmark_learning(False, None, None, **kwargs)


def test_seeds_option_parses_a_comma_list_and_names_a_bad_one() -> None:
    assert seed_list("1,2,3") == (1, 2, 3)
    with pytest.raises(argparse.ArgumentTypeError, match="'1,x'"):
        seed_list("1,x")


def test_a_reused_run_is_checked_against_the_config_it_was_logged_with(tmp_path: Path) -> None:
    # The run's params go through the tracker and the store as a training job logs them, so
    # the comparison sees the strings mlflow gives back (floats, lists as JSON).
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    tracking.init_store(uri)
    trained_with = [
        "seed=2",
        "optim.lr_step_epochs=0.123456789",
        "augment.noise_patches.probability=0.5",
    ]
    tracker = tracking.Tracker(uri)
    run_id = tracker.start("learning-benchmark", run_name="arm")
    params = to_flat_dict(load_config("cpu", overrides=trained_with))
    tracker.log_params({**params, "job.workers": 2, "job.shards": "/tmp/elsewhere"})
    tracker.end()
    logged = MlflowClient(uri).get_run(run_id).data.params

    assert config_mismatches(logged, trained_with) == []
    other = config_mismatches(logged, ["seed=2", "optim.lr_step_epochs=0.123456789"])
    assert other == ["augment.noise_patches.probability: run 0.5, expected 1.0"]
    del logged["optim.lr_pose"]
    assert config_mismatches(logged, trained_with) == [
        f"optim.lr_pose: run (not logged), expected {params['optim.lr_pose']}"
    ]


def test_main_run_option_takes_a_run_id_or_seed_and_run_id_once_per_seed() -> None:
    assert main_run_entry("abc123") == (None, "abc123")
    assert main_run_entry("2=abc123") == (2, "abc123")
    with pytest.raises(argparse.ArgumentTypeError, match="'x=abc'"):
        main_run_entry("x=abc")
    assert main_run_map([(1, "a"), (2, "b")]) == {1: "a", 2: "b"}
    with pytest.raises(ValueError, match="for seed 1: a and c"):
        main_run_map([(1, "a"), (2, "b"), (1, "c")])


def test_settings_of_a_section_disabled_in_run_and_config_are_not_compared() -> None:
    # A no-patch arm trained before a patch setting existed is still that arm; once the
    # patches are on in either, their settings count again.
    off = ["augment.noise_patches.enabled=false"]
    params = tracking.flatten_params(to_flat_dict(load_config("cpu", overrides=off)))
    del params["augment.noise_patches.pair_patches"]
    params["augment.noise_patches.probability"] = "0.5"
    assert config_mismatches(params, off) == []
    params["augment.noise_patches.enabled"] = "True"
    assert sorted(m.split(":")[0] for m in config_mismatches(params, off)) == [
        "augment.noise_patches.enabled",
        "augment.noise_patches.probability",
    ]  # pair_patches, not logged, is at its default: see the next test


def test_a_field_added_after_a_run_matches_only_at_its_default() -> None:
    # A run trained before augment.reversal_probability existed trained without reversal,
    # which is what the field's default does; asked for reversal, it is not that run.
    params = tracking.flatten_params(to_flat_dict(load_config("cpu")))
    del params["augment.reversal_probability"]
    assert config_mismatches(params, []) == []
    assert config_mismatches(params, ["augment.reversal_probability=0.25"]) == [
        "augment.reversal_probability: run (not logged), expected 0.25"
    ]
