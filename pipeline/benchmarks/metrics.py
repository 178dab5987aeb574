"""Odometry metric speed on KITTI sequence 00 (4541 frames), against the C++ devkit.

``benchmark_metrics`` returns a Markdown section for BENCHMARKS.md (``jobs/benchmark.py
metrics``). The estimate is GT 00 with a deterministic perturbation (2 % scale drift, noise on
every step), so every segment, snippet and pair is scored. Times are medians of repeated
in-process runs after a warm-up: interpreter start and imports are excluded, as asked.
"""

from __future__ import annotations

import functools
import tempfile
from pathlib import Path

import numpy as np

from ingest import kitti_gt
from pipeline.benchmarks.common import median_seconds
from pipeline.metrics import (
    ALIGN_MODES,
    ate_umeyama,
    evaluate_odometry,
    express_in_frame,
    relative_pose_error,
    segment_errors,
    snippet_ate,
)
from pipeline.trajectory import (
    Trajectory,
    chain_relative_transforms,
    match_to_reference,
    read_trajectory,
    relative_transforms,
    write_trajectory,
)

SEQUENCE = "00"
# The official devkit (evaluate_odometry.cpp) on sequence 00 takes this long; the target is 5x.
DEVKIT_SECONDS = 0.026
TARGET_SECONDS = 5 * DEVKIT_SECONDS
REPEATS = 15
WARMUP = 2
# Perturbation of the benchmark estimate: per-step scale drift and noise levels.
SCALE_DRIFT = 0.02
ROTATION_NOISE_RAD = 1e-3
TRANSLATION_NOISE_M = 0.01
SEED = 0


def _small_rotations(rotvecs: np.ndarray) -> np.ndarray:
    """(M, 3) rotation vectors to (M, 3, 3) rotations (Rodrigues)."""
    angle = np.linalg.norm(rotvecs, axis=1, keepdims=True)[..., None]  # (M, 1, 1)
    k = rotvecs / np.maximum(angle[..., 0], 1e-12)
    K = np.zeros((len(rotvecs), 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    K = K - np.swapaxes(K, 1, 2)
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * (K @ K)


def perturbed_estimate(gt: np.ndarray, seed: int = SEED) -> np.ndarray:
    """(N, 4, 4) GT with a scale drift and noise on every relative step, chained again."""
    rng = np.random.default_rng(seed)
    steps = relative_transforms(gt)  # (N-1, 4, 4) T_{i+1}_i
    noise = np.tile(np.eye(4), (len(steps), 1, 1))
    noise[:, :3, :3] = _small_rotations(rng.normal(0, ROTATION_NOISE_RAD, (len(steps), 3)))
    noise[:, :3, 3] = rng.normal(0, TRANSLATION_NOISE_M, (len(steps), 3))
    steps = noise @ steps
    steps[:, :3, 3] *= 1 + SCALE_DRIFT
    return chain_relative_transforms(steps)


def benchmark_metrics() -> str:
    """Time every odometry metric on sequence 00 (the shipped ground truth); return Markdown."""
    gt_trajectory = read_trajectory(kitti_gt.pose_file(SEQUENCE))
    gt = gt_trajectory.poses
    est = perturbed_estimate(gt)
    gt0, est0 = express_in_frame(gt), express_in_frame(est)

    timed = functools.partial(median_seconds, repeats=REPEATS, warmup=WARMUP)
    rows: list[tuple[str, float]] = []
    for mode in ALIGN_MODES:
        seconds = timed(lambda mode=mode: evaluate_odometry(gt, est, align=mode))
        rows.append((f"`evaluate_odometry(align={mode!r})`: every metric", seconds))
    with tempfile.TemporaryDirectory(prefix="bench_metrics_") as folder:
        est_path = Path(folder) / "est.txt"
        write_trajectory(est_path, Trajectory(est, np.arange(len(est)), None, "est"))
        # The plain text file, as the devkit reads it (not the shipped .xz copy).
        gt_path = Path(folder) / f"{SEQUENCE}.txt"
        gt_path.write_text(kitti_gt.read_text(kitti_gt.pose_file(SEQUENCE)))

        def from_files() -> None:
            reference, estimate = read_trajectory(gt_path), read_trajectory(est_path)
            poses, valid = match_to_reference(reference, estimate)
            evaluate_odometry(reference.poses, poses, valid=valid)

        def read_files() -> None:
            read_trajectory(gt_path), read_trajectory(est_path)

        total_from_files = timed(from_files)
        rows.append(("read both files + match + every metric (align='none')", total_from_files))
        rows.append(("part: read and check both KITTI files", timed(read_files)))
    rows += [
        (
            "part: devkit segments (t_rel, r_rel)",
            timed(lambda: segment_errors(gt0, est0)),
        ),
        (
            "part: snippet ATE, 5 + 3 frames",
            timed(lambda: [snippet_ate(gt0, est0, n) for n in (5, 3)]),
        ),
        (
            "part: ATE SE(3) + Sim(3)",
            timed(lambda: [ate_umeyama(gt0, est0, with_scale=s) for s in (False, True)]),
        ),
        ("part: RPE", timed(lambda: relative_pose_error(gt0, est0))),
    ]
    worst = max(seconds for name, seconds in rows[: len(ALIGN_MODES) + 1])
    table = "\n".join(
        f"| {name} | {seconds * 1e3:.1f} | {seconds / DEVKIT_SECONDS:.2f}x |"
        for name, seconds in rows
    )
    verdict = "met" if worst <= TARGET_SECONDS else "NOT met"
    return (
        f"Sequence {SEQUENCE} ({len(gt)} frames, {len(segment_errors(gt0, est0))} segments), "
        f"estimate = GT with {SCALE_DRIFT:.0%} scale drift and per-step noise; medians of "
        f"{REPEATS} runs after {WARMUP} warm-ups, in process (interpreter start and imports "
        "excluded). Devkit reference: the official C++ `evaluate_odometry` on sequence 00, "
        f"{DEVKIT_SECONDS} s.\n\n"
        "| what | time (ms) | vs devkit |\n|---|---|---|\n"
        f"{table}\n\n"
        f"Slowest full evaluation {worst:.3f} s against the target of {TARGET_SECONDS:.2f} s "
        f"(5x the devkit): target {verdict}."
    )


if __name__ == "__main__":
    print(benchmark_metrics())
