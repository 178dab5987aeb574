"""``jobs/infer.py``: a trained model over new footage, writing the trajectory, depth maps,
previews, the intrinsics used and a summary (the outputs are listed in the job's docstring).

The footage and its intrinsics are read by ``ingest.footage``; ``run_inference`` checks them
before the model is loaded, then streams the frames through ``pipeline.inference``.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import cv2
import numpy as np
import torch

from ingest.footage import (
    DEFAULT_FPS,
    Footage,
    InputError,
    find_intrinsics,
    iter_frames_bgr,
    probe_footage,
)
from ingest.schema import encode_depth_png
from ingest.sources.common import Intrinsics
from ingest.sources.kitti_odometry import TIMES_FILE
from models.geometry import scale_intrinsics
from models.sfm import SfMModel
from pipeline import tracking
from pipeline.config import TrainConfig
from pipeline.dataset import bgr_to_network
from pipeline.inference import load_model, predict_sequence, resolve_checkpoint
from pipeline.trajectory import (
    Trajectory,
    chain_relative_transforms,
    read_timestamps,
    write_trajectory,
)
from pipeline.validation import colorize

# K for another size is rescaled only for a pure resize; a different aspect means a crop.
ASPECT_TOLERANCE = 0.01
FRAME_NAME = "{:06d}"
DEPTH_DIR, PREVIEW_DIR = "depth", "depth_color"
KITTI_FILE, TUM_FILE = "trajectory_kitti.txt", "trajectory_tum.txt"
PLOT_FILE, INTRINSICS_OUT, SUMMARY_FILE = "trajectory.png", "intrinsics.json", "summary.json"
PREVIEW_JPEG_QUALITY = 90
PLOT_SIZE_IN, PLOT_DPI = (7.0, 7.0), 110
TTY_INTERVAL_S, LOG_INTERVAL_S = 0.2, 5.0  # progress redraw rate: terminal, log file / pipe


def K_at_input_size(camera: Intrinsics, footage: Footage) -> np.ndarray:
    """(3, 3) K for the input images: as given, or rescaled when the file states another size."""
    size = (footage.width, footage.height)
    if camera.width is None or camera.height is None or (camera.width, camera.height) == size:
        return np.array(camera.K)
    scale_x, scale_y = footage.width / camera.width, footage.height / camera.height
    if abs(scale_x / scale_y - 1.0) > ASPECT_TOLERANCE:
        raise InputError(
            f"{footage.path}: frames are {footage.width}x{footage.height} but "
            f"{camera.source_file} is for {camera.width}x{camera.height}, another aspect ratio "
            f"(a crop?); give intrinsics for {footage.width}x{footage.height} with --intrinsics"
        )
    K = scale_intrinsics(torch.from_numpy(np.array(camera.K)), scale_x, scale_y)
    return K.numpy()


# --- timestamps -------------------------------------------------------------------------------


def frame_timestamps(
    footage: Footage, num_frames: int, fps: float | None
) -> tuple[np.ndarray, str]:
    """(N,) seconds for the TUM file and where they came from.

    A KITTI ``times.txt`` in or beside a folder wins; otherwise frame index / rate, the rate
    being ``--fps``, else the video's own, else ``DEFAULT_FPS``.
    """
    if footage.kind == "folder":
        for times in (footage.path / TIMES_FILE, footage.path.parent / TIMES_FILE):
            if times.is_file():
                stamps = read_timestamps(times)
                if len(stamps) != num_frames:
                    raise InputError(f"{times}: {len(stamps)} timestamps for {num_frames} frames")
                return stamps, str(times)
    rate = fps or footage.video_fps or DEFAULT_FPS
    return np.arange(num_frames) / rate, f"frame index / {rate:g} fps"


# --- the model --------------------------------------------------------------------------------


def _looks_like_path(text: str) -> bool:
    return "/" in text or "\\" in text or text.endswith(".pt") or text.startswith(".")


def _tracking_uri(run: str, explicit: str | None) -> str:
    """The store to look run id ``run`` up in; refuses to create an empty sqlite store."""
    if _looks_like_path(run):
        raise InputError(f"{run}: no such checkpoint folder or file")
    uri = tracking.resolve_tracking_uri(explicit)
    database = tracking.sqlite_path(uri)
    if database is not None and not database.is_file():
        # mlflow would create an empty store there and then report the run missing.
        raise InputError(
            f"{run}: not a checkpoint folder, and there is no mlflow store at {database} to "
            "find it as a run id in; give a checkpoint folder or --mlflow-uri"
        )
    return uri


@dataclass(frozen=True)
class TrainedModel:
    model: SfMModel
    cfg: TrainConfig
    provenance: dict[str, Any] = field(default_factory=dict)  # checkpoint / run, for the summary


def load_trained_model(run: str, mlflow_uri: str | None) -> TrainedModel:
    """The model of a checkpoint folder or file, or of an mlflow run's ``checkpoint/last``."""
    uri = None if Path(run).exists() else _tracking_uri(run, mlflow_uri)
    # A run's checkpoint is only needed until the weights are in memory.
    with tempfile.TemporaryDirectory(prefix="infer-checkpoint-") as download_to:
        source = resolve_checkpoint(run, uri=uri, download_to=Path(download_to))
        model, cfg = load_model(source.path)
    if source.run is None:
        return TrainedModel(model, cfg, {"checkpoint": source.path, "run": None})
    run_info = {k: v for k, v in source.run.items() if not k.startswith("tag.")}
    provenance = {
        "checkpoint": f"mlflow run {run}: checkpoint/last",
        "run": run_info,
        "tracking_uri": uri,
    }
    return TrainedModel(model, cfg, provenance)


# --- outputs ----------------------------------------------------------------------------------


class Progress:
    """``infer: 48/120 frames, 23.1 frames/s`` on stderr: redrawn in place on a terminal,
    a new line every few seconds in a log."""

    def __init__(self, total: int, stream: TextIO | None = None) -> None:
        self.total = total
        self.stream = sys.stderr if stream is None else stream  # looked up now: tests swap it
        self.start = time.perf_counter()
        self.last = -float("inf")
        self.shown = -1  # frames done on the last line written
        self.interactive = bool(getattr(self.stream, "isatty", lambda: False)())

    def __call__(self, done: int, *, final: bool = False) -> None:
        now = time.perf_counter()
        interval = TTY_INTERVAL_S if self.interactive else LOG_INTERVAL_S
        if (not final and now - self.last < interval) or (
            final and not self.interactive and done == self.shown
        ):
            return
        self.last, self.shown = now, done
        total = done if final else max(self.total, done)  # a video's count is an estimate
        rate = done / max(now - self.start, 1e-9)
        text = f"infer: {done}/{total} frames, {rate:.1f} frames/s"
        if self.interactive:
            self.stream.write("\r" + text + ("\n" if final else ""))
        else:
            self.stream.write(text + "\n")
        self.stream.flush()


class DepthWriter:
    """``on_depth`` callback: a 16-bit depth PNG and an inverse-depth preview per frame."""

    def __init__(self, out: Path) -> None:
        self.depth_dir = out / DEPTH_DIR
        self.preview_dir = out / PREVIEW_DIR
        self.depth_dir.mkdir(parents=True, exist_ok=True)
        self.preview_dir.mkdir(parents=True, exist_ok=True)

    def __call__(self, index: int, depth: np.ndarray) -> None:
        name = FRAME_NAME.format(index)
        # encode_depth_png takes metres; here they are network units (scale is arbitrary).
        (self.depth_dir / f"{name}.png").write_bytes(encode_depth_png(depth))
        preview = cv2.cvtColor(colorize(1.0 / depth), cv2.COLOR_RGB2BGR)
        path = self.preview_dir / f"{name}.jpg"
        if not cv2.imwrite(str(path), preview, [cv2.IMWRITE_JPEG_QUALITY, PREVIEW_JPEG_QUALITY]):
            raise OSError(f"{path}: could not write the preview")


def plot_trajectory(poses: np.ndarray, path: Path, title: str) -> None:
    """Top-down x-z plot of (N, 4, 4) camera-to-world poses (Agg canvas, no pyplot)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg  # only this job needs it
    from matplotlib.figure import Figure

    figure = Figure(figsize=PLOT_SIZE_IN, dpi=PLOT_DPI)
    FigureCanvasAgg(figure)
    axes = figure.subplots()
    xyz = poses[:, :3, 3]
    # x right, z forward: looking down the camera's -y (up) axis shows the road plan.
    axes.plot(xyz[:, 0], xyz[:, 2], color="tab:red", linewidth=1.2, label="estimate")
    axes.plot(xyz[0, 0], xyz[0, 2], "ks", label="start")
    axes.set(xlabel="x (network units)", ylabel="z (network units)", title=title)
    axes.set_aspect("equal", adjustable="datalim")
    axes.legend(loc="best")
    axes.grid(alpha=0.3)
    figure.tight_layout()
    figure.savefig(path)


def intrinsics_record(K: np.ndarray, footage: Footage, camera: Intrinsics) -> dict[str, Any]:
    """``intrinsics.json`` in the sessions format, so it can be given back to ``--intrinsics``."""
    return {
        "width": footage.width,
        "height": footage.height,
        "fx": float(K[0, 0]),
        "fy": float(K[1, 1]),
        "cx": float(K[0, 2]),
        "cy": float(K[1, 2]),
        "K": K.tolist(),
        "source": camera.source_file,
    }


def write_json(path: Path, payload: dict[str, Any]) -> None:
    path.write_text(json.dumps(payload, indent=2) + "\n")


# --- the job ----------------------------------------------------------------------------------


def run_inference(args: argparse.Namespace) -> dict[str, Any]:
    """Everything the job does; returns the summary (also written to ``summary.json``)."""
    footage = probe_footage(args.images)
    camera = find_intrinsics(footage, args.intrinsics)
    K = K_at_input_size(camera, footage)
    if (
        footage.kind == "folder"
    ):  # checked before any work; a video's count is only known at the end
        frame_timestamps(footage, footage.expected_frames, args.fps)
    trained = load_trained_model(args.run, args.mlflow_uri)
    cfg = trained.cfg
    size = (cfg.data.width, cfg.data.height)

    args.out.mkdir(parents=True, exist_ok=True)
    progress = Progress(footage.expected_frames)
    frames = (bgr_to_network(bgr, size) for bgr in iter_frames_bgr(footage))
    prediction = predict_sequence(
        trained.model,
        frames,
        batch_size=args.batch,
        on_depth=DepthWriter(args.out),
        on_progress=progress,
    )
    progress(prediction.num_frames, final=True)

    poses = chain_relative_transforms(prediction.T_next_prev)
    timestamps, time_source = frame_timestamps(footage, prediction.num_frames, args.fps)
    trajectory = Trajectory(poses, None, timestamps, name=str(args.out / KITTI_FILE))
    write_trajectory(args.out / KITTI_FILE, trajectory, "kitti")
    write_trajectory(args.out / TUM_FILE, trajectory, "tum")
    # Two path components: a bare "images" or "image_2" would not say which drive it is.
    name = f"{footage.path.parent.name}/{footage.path.name}"
    plot_trajectory(poses, args.out / PLOT_FILE, f"{name} (scale arbitrary)")
    write_json(args.out / INTRINSICS_OUT, intrinsics_record(K, footage, camera))
    summary = {
        "frames": prediction.num_frames,
        "inference_fps": prediction.frames_per_s,  # decoding and depth writing included
        "inference_seconds": prediction.seconds,
        "source": {
            "path": str(footage.path.resolve()),
            "kind": footage.kind,
            "width": footage.width,
            "height": footage.height,
        },
        **trained.provenance,
        "preset": cfg.preset,
        "network_size": {"width": cfg.data.width, "height": cfg.data.height},
        "two_stream": cfg.pose_net.two_stream,
        "batch": args.batch,
        "intrinsics_source": camera.source_file,
        "timestamps": time_source,
        "depth_png": "network units x 256 at the network size, 0 = none (scale arbitrary)",
    }
    write_json(args.out / SUMMARY_FILE, summary)
    return summary
