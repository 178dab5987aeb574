"""The learning benchmark's report: tables, the acceptance checks, ``docs/learning.json``, curves.

Pose errors are given as ratios to the constant straight-ahead step on the same worlds (below
1: better than driving straight at a constant speed), pooled over the test worlds, with their
spread over the worlds (the smallest and largest per-world ratio) and how many worlds alone
are below straight-ahead on both ATE5 and t_rel.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pipeline import tracking
from pipeline.benchmarks.learning_runs import ArmRun
from pipeline.benchmarks.learning_scores import POSE_ERRORS, Metrics, pooled, ratios
from pipeline.metric_names import logged_name
from pipeline.validation import DEPTH_VARIATION, FLAT_DEPTH_CV, STRIDE2_RATIO

# The main arm's bars (every seed, on the test set).
BARS = {
    "static_share": (None, 0.3),
    "stride2_ratio": (1.7, 2.3),
    "yaw_gain": (0.7, None),
    "yaw_corr": (0.8, None),
    "depth_abs_rel": (None, 0.2),
}
MAX_RATIO = 0.6  # each pose error at most this times straight-ahead's
MIN_WORLDS_BELOW = 6  # of the 8 test worlds, ATE5 and t_rel below straight-ahead alone
MAX_MINUTES = 120.0  # training time per seed on the 2-core machine


@dataclass(frozen=True)
class Scored:
    """One trained arm at one seed, scored on the test and validation worlds."""

    run: ArmRun
    seed: int
    main: bool
    test: dict[str, Metrics]  # world -> metrics
    val: dict[str, Metrics]


def _fmt(value: float | None, digits: int = 2) -> str:
    return "-" if value is None or math.isnan(value) else f"{value:.{digits}f}"


def _ratio_cell(model: dict[str, Metrics], straight: dict[str, Metrics], name: str) -> str:
    pooled_model, pooled_straight = pooled(model)[name], pooled(straight)[name]
    if pooled_model is None or not pooled_straight:
        return "-"
    per_world = [r[name] for r in ratios(model, straight).values() if name in r]
    spread = f" ({min(per_world):.2f}-{max(per_world):.2f})" if per_world else ""
    return f"{pooled_model / pooled_straight:.2f}x{spread}"


def worlds_below(model: dict[str, Metrics], straight: dict[str, Metrics]) -> int:
    """Worlds on which both ATE5 and t_rel are below the straight-ahead step's."""
    return sum(
        all(r.get(name, math.inf) < 1.0 for name in ("ate5", "t_rel"))
        for r in ratios(model, straight).values()
    )


HEADER = [
    "| model | seed | steps | min | ATE5 | ATE3 | t_rel | r_rel | static share | stride-2 ratio "
    "| yaw gain | yaw corr | depth abs rel | worlds below straight-ahead |",
    "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
]


def row(label: str, seed: str, steps: str, minutes: str, model: dict[str, Metrics],
        straight: dict[str, Metrics]) -> str:  # fmt: skip
    pool = pooled(model)
    cells = [_ratio_cell(model, straight, name) for name in POSE_ERRORS]
    cells += [_fmt(pool[name]) for name in ("static_share", "stride2_ratio", "yaw_gain",
                                            "yaw_corr")]  # fmt: skip
    cells.append(_fmt(pool["depth_abs_rel"], 3))
    below = f"{worlds_below(model, straight)} of {len(model)}" if pool["ate5"] is not None else "-"
    return f"| {label} | {seed} | {steps} | {minutes} | " + " | ".join(cells) + f" | {below} |"


def acceptance(scored: Scored, straight: dict[str, Metrics]) -> list[str]:
    """Each bar of the main arm: met or not, with the value."""
    pool = pooled(scored.test)
    lines = []
    for name, (low, high) in BARS.items():
        value = pool[name]
        ok = value is not None and (low is None or value >= low) and (high is None or value <= high)
        bound = f">= {low}" if high is None else f"<= {high}" if low is None else f"in {low}-{high}"
        lines.append(f"{name} {_fmt(value)} ({bound}): {'met' if ok else 'NOT met'}")
    pooled_straight = pooled(straight)
    for name in POSE_ERRORS:
        ratio = (
            (pool[name] / pooled_straight[name]) if pool[name] and pooled_straight[name] else None
        )
        ok = ratio is not None and ratio <= MAX_RATIO
        lines.append(f"{name} {_fmt(ratio)}x straight-ahead (<= {MAX_RATIO}x): "
                     f"{'met' if ok else 'NOT met'}")  # fmt: skip
    below = worlds_below(scored.test, straight)
    verdict = "met" if below >= MIN_WORLDS_BELOW else "NOT met"
    lines.append(f"worlds with ATE5 and t_rel below straight-ahead {below} of "
                 f"{len(scored.test)} (>= {MIN_WORLDS_BELOW}): {verdict}")  # fmt: skip
    minutes = scored.run.minutes
    lines.append(f"training {minutes:.0f} min (<= {MAX_MINUTES:.0f}): "
                 f"{'met' if minutes <= MAX_MINUTES else 'NOT met'}")  # fmt: skip
    if scored.run.stopped:
        lines.append(f"trained to the end of its budget: NOT met ({scored.run.stopped}; scored "
                     f"at its last checkpoint, step {scored.run.steps})")  # fmt: skip
    return lines


def learning_json(command: str, code: str, arms: list[Scored],
                  baselines: dict[str, dict[str, Metrics]]) -> dict[str, Any]:  # fmt: skip
    """The benchmark's results as ``docs/learning.json`` holds them."""

    def metrics(m: Metrics) -> dict[str, float | None]:
        return {key: value for key, value in m.items() if key != "frames"}

    return {
        "command": command,
        "code": code,
        "baselines": {
            name: {
                "test": metrics(pooled(baselines[name])),
                "test_worlds": {w: metrics(m) for w, m in baselines[name].items()},
            }
            for name in ("straight_ahead", "zero_motion")
        },
        "arms": [
            {
                "name": arm.run.name,
                "main": arm.main,
                "seed": arm.seed,
                "steps": arm.run.steps,
                "minutes": round(arm.run.minutes, 1),
                "stopped": arm.run.stopped or None,
                "mlflow_run": arm.run.run_id,
                "test": metrics(pooled(arm.test)),
                "test_worlds": {w: metrics(m) for w, m in arm.test.items()},
                "val": metrics(pooled(arm.val)),
            }
            for arm in arms
        ],
    }


def write_json(path: Path, data: dict[str, Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=1, sort_keys=False) + "\n")


def _history(client: Any, run_id: str, key: str) -> list[Any]:
    """A run's logged values of training metric ``key``, in step order."""
    return sorted(client.get_metric_history(run_id, logged_name(key)), key=lambda m: m.step)


def plot_curves(runs: list[ArmRun], uri: str, path: Path,
                labels: dict[str, str] | None = None) -> None:  # fmt: skip
    """Validation 5-frame ATE, yaw gain, stride-2 step ratio, depth abs rel, depth variation
    and photometric loss over training steps, one line per run, labelled by ``labels`` (run id
    -> label; default: the arm's name and steps)."""
    labels = labels or {}
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    client = tracking.Tracker(uri).client
    figure = Figure(figsize=(24.0, 4.5), dpi=100)
    FigureCanvasAgg(figure)
    axes = figure.subplots(1, 6)
    for key, ax, label in (
        ("val_ate5_mean", axes[0], "validation ATE, 5 frames (m)"),
        ("val_yaw_gain", axes[1], "validation yaw gain (1: full turns, 0: none)"),
        (STRIDE2_RATIO, axes[2], "validation stride-2 step ratio (1: read off one image)"),
        ("val_abs_rel", axes[3], "validation depth abs rel"),
        (DEPTH_VARIATION, axes[4], "validation inverse-depth variation (std/mean)"),
        ("val_photometric", axes[5], "validation photometric loss"),
    ):
        for run in runs:
            history = _history(client, run.run_id, key)
            if history:
                ax.plot([m.step for m in history], [m.value for m in history], marker="o",
                        markersize=3,
                        label=labels.get(run.run_id, f"{run.name} ({run.steps})"))  # fmt: skip
        ax.set(xlabel="step", ylabel=label)
        ax.grid(alpha=0.3)
    straight = _history(client, runs[0].run_id, "val_ate5_straight") if runs else []
    if straight:
        axes[0].axhline(straight[-1].value, color="0.4", linestyle="--", linewidth=1,
                        label="constant straight-ahead")  # fmt: skip
    axes[1].axhline(1.0, color="0.4", linestyle="--", linewidth=1, label="the true turns")
    axes[1].legend(fontsize=7)
    truth = [h for run in runs for h in _history(client, run.run_id, f"{STRIDE2_RATIO}_true")]
    if truth:
        axes[2].axhline(truth[-1].value, color="0.4", linestyle="--", linewidth=1,
                        label="the true ratio")  # fmt: skip
        axes[2].legend(fontsize=7)
    axes[4].axhline(FLAT_DEPTH_CV, color="0.4", linestyle="--", linewidth=1,
                    label="below: a flat depth map")  # fmt: skip
    axes[4].legend(fontsize=7)
    axes[0].set_yscale("log")
    axes[0].legend(fontsize=7)
    figure.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path)


def flat_depth_verdict(runs: list[ArmRun], uri: str) -> str:
    """Which runs ended with a flat depth map (last validation's variation below the mark)."""
    client = tracking.Tracker(uri).client
    flat = []
    for run in runs:
        history = _history(client, run.run_id, DEPTH_VARIATION)
        if history and history[-1].value < FLAT_DEPTH_CV:
            flat.append(f"{run.name} ({run.steps} steps, {history[-1].value:.2f})")
    if not flat:
        return (f"- Depth structure: no run ended with a flat depth map (validation "
                f"inverse-depth variation below {FLAT_DEPTH_CV:g}).")  # fmt: skip
    return (f"- Depth COLLAPSED to a flat map (validation inverse-depth variation below "
            f"{FLAT_DEPTH_CV:g}) in: {'; '.join(flat)}.")  # fmt: skip
