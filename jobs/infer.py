"""Run a trained model over a new drive: trajectory, depth maps, previews and a summary.

Examples::

    python jobs/infer.py --run runs/pretrain/checkpoint --images drive/images --out out/drive
    python jobs/infer.py --run 0f3c9a...e1 --images drive.mp4 --intrinsics cam.json --out out/
    python jobs/infer.py --run ckpt/ --images kitti/sequences/09/image_2 --out out/09 --batch 32

``--run`` is a checkpoint folder (or its ``checkpoint.pt``) or an mlflow run id, whose
``checkpoint/last`` artifact is downloaded into a temporary folder (removed afterwards) from
``--mlflow-uri``, else ``$MLFLOW_TRACKING_URI``, else the embedded store. The network is rebuilt
from the config stored in the checkpoint (``pipeline.inference``).

``--images`` is a folder of ``*.png`` / ``*.jpg`` / ``*.jpeg`` frames (in name order; names
that are integers in numeric order) or a video file OpenCV can open. Frames are streamed: each
is decoded, resized to the network size (``INTER_AREA`` when shrinking, exactly as
``pipeline.dataset.decode_rgb`` does for training) and dropped after its network pass.

Intrinsics are required, so that the outputs can be used metrically later (evaluation,
fine-tuning, reprojection); the pose net itself does not take K. Without ``--intrinsics``
they are looked up beside the footage: for a folder, ``intrinsics.json`` (the ``sessions``
layout: ``fx, fy, cx, cy`` or a 3x3 ``K``, optional ``width, height``) or a KITTI ``calib.txt``
(the ``P2`` line), in the folder or its parent; for a video, ``<video stem>.json`` or
``intrinsics.json`` beside it. ``--intrinsics FILE`` takes either format, or a text file of the
9 numbers of K. K describes the input images; one stated for another image size of the same
aspect ratio is rescaled to the input size (half-pixel rule of ``models.geometry``).

Outputs in ``--out``:

- ``trajectory_kitti.txt``: KITTI 12 columns, camera-to-world poses, frame 0 the identity.
- ``trajectory_tum.txt``: ``timestamp tx ty tz qx qy qz qw``; timestamps from a KITTI
  ``times.txt`` in or beside the folder, else frame index / ``--fps`` (default: the video's own
  frame rate, else 10 Hz, KITTI's).
- ``depth/NNNNNN.png``: 16-bit KITTI depth PNGs (value / 256 = depth, 0 = none, capped at
  255.99) at the **network size** ``cfg.data.width x cfg.data.height``, where the depth net
  predicts; depth is in the model's network units.
- ``depth_color/NNNNNN.jpg``: inverse-depth previews, each normalised to its own 5th..95th
  percentile (``pipeline.validation.colorize``), so colours do not compare across frames.
- ``trajectory.png``: top-down x-z plot; ``intrinsics.json``: the K used, at the input size;
  ``summary.json``: frame count, inference frames/s, source, checkpoint / run, config preset.

Monocular scale is arbitrary: translations and depths are in the model's network units, not
metres, and are only consistent with each other (align with ``jobs/evaluate.py --align``).

A bad input (no frames, an unreadable or truncated image, frames of differing sizes, a video
OpenCV cannot open, fewer than 2 frames, missing intrinsics) stops the job with a message
naming the path and exit status 2; the frame checks that need decoding happen while the
frames stream, so the outputs of the frames before it may already be written.
"""

from __future__ import annotations

import sys
from pathlib import Path

if __package__ in (None, ""):
    # Run as `python jobs/NAME.py`: the repository root replaces jobs/ on sys.path, where
    # jobs/ingest.py would shadow the ingest package (see jobs/_bootstrap.py).
    sys.path[0] = str(Path(__file__).resolve().parents[1])

from jobs._bootstrap import prepare_process

prepare_process()  # before anything imports ray

import argparse
import json
import re
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any, Literal, TextIO

import cv2
import numpy as np
import torch

from ingest.jpeg import inspect_jpeg
from ingest.schema import encode_depth_png
from ingest.sources.common import Intrinsics, Rejection, numbered_files, validated_K
from ingest.sources.kitti_odometry import CALIB_FILE, TIMES_FILE, read_calibration
from ingest.sources.sessions import INTRINSICS_FILE, read_intrinsics_json
from models.geometry import scale_intrinsics
from models.sfm import SfMModel
from pipeline import tracking
from pipeline.config import TrainConfig
from pipeline.dataset import bgr_to_network
from pipeline.inference import DEFAULT_BATCH, load_model, predict_sequence, resolve_checkpoint
from pipeline.trajectory import (
    Trajectory,
    chain_relative_transforms,
    read_timestamps,
    write_trajectory,
)
from pipeline.validation import colorize

EXIT_BAD_INPUT = 2  # argparse's status for a bad command line; a bad input file is the same
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
JPEG_SUFFIXES = (".jpg", ".jpeg")
DEFAULT_FPS = 10.0  # KITTI's and the fleet cameras' rate, when neither times nor a video tell
# K for another size is rescaled only for a pure resize; a different aspect means a crop.
ASPECT_TOLERANCE = 0.01
K_VALUES = 9
# Decode as stored: K describes the stored pixel grid, so no EXIF rotation (as ingest does).
READ_FLAGS = cv2.IMREAD_COLOR_BGR | cv2.IMREAD_IGNORE_ORIENTATION
FRAME_NAME = "{:06d}"
DEPTH_DIR, PREVIEW_DIR = "depth", "depth_color"
KITTI_FILE, TUM_FILE = "trajectory_kitti.txt", "trajectory_tum.txt"
PLOT_FILE, INTRINSICS_OUT, SUMMARY_FILE = "trajectory.png", "intrinsics.json", "summary.json"
PREVIEW_JPEG_QUALITY = 90
PLOT_SIZE_IN, PLOT_DPI = (7.0, 7.0), 110
TTY_INTERVAL_S, LOG_INTERVAL_S = 0.2, 5.0  # progress redraw rate: terminal, log file / pipe
NO_INTRINSICS_HINT = (
    "pass them with --intrinsics FILE: an intrinsics.json (fx, fy, cx, cy or a 3x3 K, "
    "optional width, height), a KITTI calib.txt (P2 line) or a text file of the 9 numbers of K"
)


class InputError(ValueError):
    """The footage, its intrinsics or the checkpoint cannot be used; the message names it."""


# --- the footage ------------------------------------------------------------------------------


@dataclass(frozen=True)
class Footage:
    """What was found at ``--images``, checked before the model is loaded.

    Attributes:
        path: the folder or video file.
        kind: ``folder`` or ``video``.
        files: the frame files of a folder, in order ([] for a video).
        width, height: the input size (of the first frame).
        expected_frames: the number of frames (a video's is the container's estimate).
        video_fps: the container's frame rate, None when unknown or not a video.
    """

    path: Path
    kind: Literal["folder", "video"]
    files: list[Path]
    width: int
    height: int
    expected_frames: int
    video_fps: float | None = None


def read_image(path: Path) -> np.ndarray:
    """(H, W, 3) uint8 BGR of an image file.

    The bytes are read once and decoded with OpenCV (what ``cv2.imread`` does); JPEGs are
    first walked by ``ingest.jpeg.inspect_jpeg``, because libjpeg decodes a file cut short
    into a half-grey image with only a warning, which would silently corrupt the trajectory.
    """
    try:
        data = path.read_bytes()
    except OSError as error:
        raise InputError(f"{path}: cannot read: {error.strerror}") from None
    if path.suffix.lower() in JPEG_SUFFIXES:
        try:
            inspect_jpeg(data)
        except ValueError as error:  # ingest.jpeg.JpegError
            raise InputError(f"{path}: unreadable image: {error}") from None
    try:
        image = cv2.imdecode(np.frombuffer(data, np.uint8), READ_FLAGS)
    except cv2.error:
        image = None
    if image is None:
        raise InputError(f"{path}: unreadable image (empty, corrupt or not an image)")
    return image


def _open_video(path: Path) -> cv2.VideoCapture:
    capture = cv2.VideoCapture(str(path))
    if not capture.isOpened():
        capture.release()
        raise InputError(f"{path}: cannot open the video (not a video, or a codec OpenCV lacks)")
    return capture


def _probe_folder(folder: Path) -> Footage:
    files = numbered_files(folder, IMAGE_SUFFIXES)
    if not files:
        raise InputError(f"{folder}: no images (*.png, *.jpg, *.jpeg) in the folder")
    if len(files) < 2:
        raise InputError(f"{folder}: a trajectory needs at least 2 frames, found {len(files)}")
    first = read_image(files[0])
    return Footage(folder, "folder", files, first.shape[1], first.shape[0], len(files))


def _probe_video(path: Path) -> Footage:
    capture = _open_video(path)
    try:
        # Two frames decoded now: a video too short for a trajectory fails before any work.
        frames = [frame for ok, frame in (capture.read() for _ in range(2)) if ok]
        count = int(capture.get(cv2.CAP_PROP_FRAME_COUNT))
        fps = capture.get(cv2.CAP_PROP_FPS)
    finally:
        capture.release()
    if len(frames) < 2:
        raise InputError(
            f"{path}: a trajectory needs at least 2 frames, the video has {len(frames)}"
        )
    height, width = frames[0].shape[:2]
    video_fps = fps if np.isfinite(fps) and fps > 0 else None
    return Footage(path, "video", [], width, height, max(count, 2), video_fps)


def probe_footage(path: Path) -> Footage:
    """List (folder) or open (video) the footage and read its first frame for the size."""
    if path.is_dir():
        return _probe_folder(path)
    if not path.exists():
        raise InputError(f"{path}: no such folder or video")
    if path.suffix.lower() in IMAGE_SUFFIXES:
        raise InputError(f"{path}: a single image; give the folder of the sequence's frames")
    return _probe_video(path)


def _checked_size(image: np.ndarray, where: str, footage: Footage) -> np.ndarray:
    if image.shape[:2] != (footage.height, footage.width):
        raise InputError(
            f"{where}: frame is {image.shape[1]}x{image.shape[0]}, the first frame of "
            f"{footage.path} is {footage.width}x{footage.height}; all frames must be one size"
        )
    return image


def iter_frames_bgr(footage: Footage) -> Iterator[np.ndarray]:
    """Every frame as (H, W, 3) uint8 BGR at the input size, one at a time, checked in size."""
    if footage.kind == "folder":
        for path in footage.files:
            yield _checked_size(read_image(path), str(path), footage)
        return
    capture = _open_video(footage.path)  # from the start again: seeking is unreliable
    try:
        index = 0
        while True:
            ok, frame = capture.read()
            if not ok:
                return
            yield _checked_size(frame, f"{footage.path} frame {index}", footage)
            index += 1
    finally:
        capture.release()


# --- intrinsics -------------------------------------------------------------------------------


def _rejection_as_error(rejection: Rejection) -> InputError:
    return InputError(rejection.detail)  # ingest's details already name the file


def _read_matrix_text(path: Path, text: str) -> Intrinsics:
    tokens = [t for t in re.split(r"[\s,;\[\]()]+", text) if t]
    try:
        values = [float(t) for t in tokens]
    except ValueError:
        values = []
    if len(values) != K_VALUES:
        raise InputError(
            f"{path}: not intrinsics: expected JSON, a KITTI calib.txt with a P2 line or the "
            f"9 numbers of K, found {len(tokens)} tokens"
        )
    K = validated_K(np.array(values).reshape(3, 3), str(path))
    return Intrinsics(K=K, source_file=str(path))


def read_intrinsics_file(path: Path) -> Intrinsics:
    """Intrinsics from a sessions ``intrinsics.json``, a KITTI ``calib.txt`` or a 3x3 text file."""
    if not path.is_file():
        raise InputError(f"{path}: no such intrinsics file")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as error:
        raise InputError(f"{path}: cannot read the intrinsics: {error}") from None
    try:
        if path.suffix.lower() == ".json" or text.lstrip().startswith("{"):
            return read_intrinsics_json(path)
        if re.search(r"^\s*P2\s*:", text, flags=re.MULTILINE):
            return read_calibration(path)[0]
        return _read_matrix_text(path, text)
    except Rejection as rejection:
        raise _rejection_as_error(rejection) from None


def intrinsics_candidates(footage: Footage) -> list[Path]:
    """Where intrinsics are looked for when ``--intrinsics`` is not given, in order.

    ``intrinsics.json`` is also looked for in a folder's parent because the ``sessions``
    layout keeps it there (``<session>/intrinsics.json`` beside ``<session>/images/``), as
    KITTI keeps ``calib.txt`` beside ``image_2/``.
    """
    if footage.kind == "video":
        return [footage.path.with_suffix(".json"), footage.path.parent / INTRINSICS_FILE]
    folder = footage.path
    return [
        folder / INTRINSICS_FILE,
        folder / CALIB_FILE,
        folder.parent / INTRINSICS_FILE,
        folder.parent / CALIB_FILE,
    ]


def find_intrinsics(footage: Footage, explicit: Path | None) -> Intrinsics:
    """``--intrinsics`` if given, else the first file of ``intrinsics_candidates``."""
    if explicit is not None:
        return read_intrinsics_file(explicit)
    candidates = intrinsics_candidates(footage)
    for candidate in candidates:
        if candidate.is_file():
            return read_intrinsics_file(candidate)
    looked = ", ".join(str(c) for c in candidates)
    raise InputError(
        f"{footage.path}: no intrinsics found (looked for {looked}); {NO_INTRINSICS_HINT}"
    )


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


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="infer", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--run", required=True, help="mlflow run id, or a checkpoint folder / file")
    p.add_argument(
        "--images", required=True, type=Path, help="folder of PNG/JPEG frames, or a video file"
    )
    p.add_argument(
        "--intrinsics",
        type=Path,
        default=None,
        help="intrinsics.json, KITTI calib.txt (P2) or 9 numbers of K (default: beside --images)",
    )
    p.add_argument("--out", required=True, type=Path, help="output folder (created)")
    p.add_argument(
        "--batch", type=int, default=DEFAULT_BATCH, help="frames per network pass (%(default)s)"
    )
    p.add_argument("--mlflow-uri", default=None, help="tracking store of a --run id")
    p.add_argument(
        "--fps",
        type=float,
        default=None,
        help="frame rate for the TUM timestamps when there is no times.txt "
        f"(default: the video's own, else {DEFAULT_FPS:g})",
    )
    return p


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


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.batch < 1:
        parser.error(f"--batch must be >= 1, got {args.batch}")
    if args.fps is not None and not args.fps > 0:
        parser.error(f"--fps must be > 0, got {args.fps}")
    try:
        summary = run_inference(args)
    except (OSError, ValueError) as error:  # InputError, checkpoint, trajectory and store errors
        print(f"infer: error: {error}", file=sys.stderr)
        return EXIT_BAD_INPUT
    print(
        f"{summary['frames']} frames at {summary['inference_fps']:.1f} frames/s; "
        f"outputs in {args.out}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
