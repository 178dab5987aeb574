"""The learning benchmark's curves figure, drawn from a real mlflow store."""

from __future__ import annotations

from pathlib import Path

import cv2
import pytest

from jobs.bench_learning import ArmRun, _flat_depth_verdict, benchmark_learning, plot_curves
from pipeline import tracking


def test_curves_figure_is_drawn_from_a_real_store_with_a_baseline_metric(tmp_path: Path) -> None:
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    tracking.init_store(uri)
    tracker = tracking.Tracker(uri)
    run_id = tracker.start("learning-benchmark-test", run_name="arm")
    for step, ate in ((100, 0.08), (200, 0.05), (300, 0.03)):
        tracker.log_metrics(
            {"val_ate5_mean": ate, "val_ate5_straight": 0.045, "val_abs_rel": 0.3,
             "val_inv_depth_cv": 0.9, "val_photometric": 0.06},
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
            tracker.log_metrics({"val_inv_depth_cv": value}, step)
        tracker.end()
        arms.append(ArmRun(name, 200, 1.0, "ckpt", "ckpt", run_id))
    verdict = _flat_depth_verdict(arms, uri)
    assert verdict.startswith("- Depth COLLAPSED") and "collapsed (200 steps, 0.07)" in verdict
    assert "learned" not in verdict and "recovered" not in verdict
    assert "no run ended" in _flat_depth_verdict([arms[0], arms[2]], uri)


def test_reusing_an_arm_that_does_not_exist_fails_before_any_work() -> None:
    with pytest.raises(ValueError, match=r"no arm named \['RGB only'\]"):
        benchmark_learning(False, None, None, reuse={"RGB only": "0123"})
