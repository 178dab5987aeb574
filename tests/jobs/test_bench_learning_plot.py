"""The learning benchmark's curves figure, drawn from a real mlflow store."""

from __future__ import annotations

from pathlib import Path

import cv2

from jobs.bench_learning import ArmRun, plot_curves
from pipeline import tracking


def test_curves_figure_is_drawn_from_a_real_store_with_a_baseline_metric(tmp_path: Path) -> None:
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    tracking.init_store(uri)
    tracker = tracking.Tracker(uri)
    run_id = tracker.start("learning-benchmark-test", run_name="arm")
    for step, ate in ((100, 0.08), (200, 0.05), (300, 0.03)):
        tracker.log_metrics(
            {"val_ate5_mean": ate, "val_ate5_straight": 0.045, "val_abs_rel": 0.3,
             "val_photometric": 0.06},
            step,
        )  # fmt: skip
    tracker.end()
    arm = ArmRun("two-stream", 300, 1.0, "ckpt", "ckpt", run_id)
    path = tmp_path / "docs" / "curves.png"
    plot_curves([arm], uri, path)
    image = cv2.imread(str(path))
    assert image is not None and image.shape[0] > 100 and image.shape[1] > 300
    assert image.std() > 10  # something is drawn, not a blank canvas
