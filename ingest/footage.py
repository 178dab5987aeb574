"""New footage for inference (``jobs/infer.py``): a folder of frames or a video, its frames
one at a time, and the camera intrinsics given for it or found beside it (OpenCV and numpy,
no torch)."""

from __future__ import annotations

import re
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import cv2
import numpy as np

from ingest.jpeg import inspect_jpeg
from ingest.sources.common import Intrinsics, Rejection, numbered_files, validated_K
from ingest.sources.kitti_odometry import CALIB_FILE, read_calibration
from ingest.sources.sessions import INTRINSICS_FILE, read_intrinsics_json

DEFAULT_FPS = 10.0  # KITTI's and the fleet cameras' rate, when neither times nor a video tell

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
JPEG_SUFFIXES = (".jpg", ".jpeg")
K_VALUES = 9
# Decode as stored: K describes the stored pixel grid, so no EXIF rotation (as ingest does).
READ_FLAGS = cv2.IMREAD_COLOR_BGR | cv2.IMREAD_IGNORE_ORIENTATION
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
