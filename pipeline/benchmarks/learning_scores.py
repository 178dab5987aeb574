"""Scoring for the learning benchmark: a checkpoint and the baselines, world by world.

Each world is scored on its own by the evaluation code of ``jobs/evaluate.py --run`` (snippet
ATE, drift after iterative snippet scaling, Eigen depth, and the pose-net diagnostics: the
static share and the stride-2 ratio); a set's pooled value is the frame-weighted mean over its
worlds. The baselines, scored by the same code: zero motion, a constant straight-ahead step
(strong under the per-snippet scale of snippet ATE) and a constant depth (median scaled).

``METRICS`` names what the tables and ``docs/learning.json`` report, and where it comes from.
"""

from __future__ import annotations

import math

import numpy as np

from ingest.sources import read_session
from pipeline.benchmarks.learning_worlds import WorldSet
from pipeline.evaluation import evaluate_sequence, mean_depth_metrics, score_trajectory
from pipeline.inference import load_model
from pipeline.metrics import STRAIGHT_AHEAD_STEP, depth_errors
from pipeline.model_evaluation import JPEG_QUALITY, eval_frame, sequence_refs

# Reported name -> the evaluation's metric key.
METRICS = {
    "ate5": "ate5_mean",
    "ate3": "ate3_mean",
    "t_rel": "t_rel_snippet",
    "r_rel": "r_rel_snippet",
    "static_share": "static_t_share",
    "stride2_ratio": "stride2_step_ratio",
    "yaw_gain": "yaw_gain",
    "yaw_corr": "yaw_corr",
    "depth_abs_rel": "depth_abs_rel",
}
POSE_ERRORS = ("ate5", "ate3", "t_rel", "r_rel")  # compared with the straight-ahead step
BASELINES = ("straight_ahead", "zero_motion")
Metrics = dict[str, float | None]  # reported name -> value, None where it does not apply


def reported(raw: dict[str, float]) -> Metrics:
    """``METRICS`` of one evaluation's raw metric dict (None where absent or NaN)."""
    values: Metrics = {}
    for name, key in METRICS.items():
        value = raw.get(key)
        values[name] = None if value is None or math.isnan(value) else float(value)
    values["frames"] = raw.get("frames")
    return values


def score_checkpoint(checkpoint: str, worlds: WorldSet) -> dict[str, Metrics]:
    """Every world of ``worlds`` scored on its own: world name -> metrics."""
    model, cfg = load_model(checkpoint)
    scores = {}
    for ref in sequence_refs("kitti-odometry", str(worlds.root), list(worlds.names)):
        frames = map(eval_frame, read_session(ref, jpeg_quality=JPEG_QUALITY))
        result = evaluate_sequence(
            model, cfg, ref.name, frames, batch_size=16, depth_crop="none",
            static_pairs=True, stride_pairs=True,
        )  # fmt: skip
        scores[ref.name] = reported(result.metrics())
    return scores


def score_baselines(worlds: WorldSet) -> dict[str, dict[str, Metrics]]:
    """Zero motion and the constant straight-ahead step per world (pose metrics; the
    diagnostics do not apply), and the constant depth (depth abs rel)."""
    scores: dict[str, dict[str, Metrics]] = {name: {} for name in (*BASELINES, "constant_depth")}
    for ref in sequence_refs("kitti-odometry", str(worlds.root), list(worlds.names)):
        frames = [eval_frame(record) for record in read_session(ref, jpeg_quality=JPEG_QUALITY)]
        gt = np.stack([f.pose for f in frames])
        for name, step in (("zero_motion", np.eye(4)), ("straight_ahead", STRAIGHT_AHEAD_STEP)):
            motions = np.repeat(step[None], len(gt) - 1, axis=0)
            raw = score_trajectory(ref.name, gt, motions).metrics()
            scores[name][ref.name] = {
                **reported(raw), "static_share": None, "stride2_ratio": None,
                "yaw_gain": None, "yaw_corr": None, "depth_abs_rel": None,
            }  # fmt: skip
        rows = [depth_errors(f.depth, np.ones_like(f.depth), garg_crop=False)[0]
                for f in frames if f.depth is not None]  # fmt: skip
        abs_rel = mean_depth_metrics(rows).get("abs_rel") if rows else None
        scores["constant_depth"][ref.name] = {**dict.fromkeys(METRICS), "depth_abs_rel": abs_rel,
                                              "frames": float(len(frames))}  # fmt: skip
    return scores


def pooled(per_world: dict[str, Metrics]) -> Metrics:
    """Frame-weighted mean over worlds of each metric (None where no world has it)."""
    result: Metrics = {}
    for name in METRICS:
        pairs = [(m[name], m.get("frames") or 1.0) for m in per_world.values()
                 if m.get(name) is not None]  # fmt: skip
        result[name] = (
            float(np.average([v for v, _ in pairs], weights=[w for _, w in pairs]))
            if pairs
            else None
        )
    return result


def ratios(model: dict[str, Metrics], baseline: dict[str, Metrics]) -> dict[str, dict[str, float]]:
    """Per world, each pose error over the baseline's on that world."""
    return {
        world: {
            name: metrics[name] / baseline[world][name]
            for name in POSE_ERRORS
            if metrics.get(name) is not None and baseline[world].get(name)
        }
        for world, metrics in model.items()
    }
