"""On-disk writers: each synthetic sequence laid out the way its real source is.

Layouts (``<out>`` is the dataset root; NN, XXXX, <seq> count from the sequence index):

- ``kitti`` (odometry): ``sequences/NN/image_2/000000.png``, ``sequences/NN/calib.txt`` (P0..P3),
  ``sequences/NN/times.txt``, ``poses/NN.txt`` (12 numbers per line, camera-to-world) and GT
  depth ``sequences/NN/depth_2/000000.png`` (uint16, metres x 256, 0 = no value). The rendered
  camera is both cam0 and cam2: ``P0 = P2 = [K | 0]``, and the poses are its poses.
- ``kitti-raw``: ``<date>/<date>_drive_XXXX_sync/image_02/data/0000000000.png`` with
  ``image_02/timestamps.txt``, and ``<date>/calib_cam_to_cam.txt`` (``P_rect_02 = [K | 0]``).
  Synthetic extras in each drive: ``proj_depth/groundtruth/image_02/`` (KITTI depth PNGs) and
  ``poses.txt`` (camera-to-world of image_02, as in the odometry layout).
- ``cityscapes``: ``leftImg8bit_sequence/<split>/<city>/<city>_<seq>_<frame>_leftImg8bit.png``
  and ``camera/<split>/<city>/<city>_<seq>_<frame>_camera.json`` for every frame. Extras:
  ``disparity_sequence/...`` (Cityscapes convention ``d = (p - 1) / 256``, 0 = invalid) and
  ``poses/<split>/<city>/<city>_<seq>_poses.txt``.
- ``sessions`` (a fleet's raw logs): ``session_XXXX/images/<timestamp_ns>.jpg``,
  ``session_XXXX/intrinsics.json`` and ``session_XXXX/ground_truth.jsonl`` (per frame:
  timestamp, image, ``T_world_cam`` as 12 row-major numbers, and ``moved``: whether the pose
  differs from the previous frame's; null for the first frame).
- ``video``: ``session_XXXX/video.mp4`` (MPEG-4 part 2, ``mp4v``) with the same intrinsics and
  ground truth (``frame`` instead of ``image``).
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterable
from datetime import UTC, datetime, timedelta
from pathlib import Path

import cv2
import numpy as np

from ingest.synthetic.camera import Camera
from ingest.synthetic.paths import CAMERA_HEIGHT_M, FRAME_DT_S, moved_since_previous
from ingest.synthetic.render import Frame
from ingest.synthetic.sequence import SynthConfig, SynthSequence

LAYOUTS: tuple[str, ...] = ("kitti", "kitti-raw", "cityscapes", "sessions", "video")
DEPTH_SCALE = 256.0  # KITTI depth benchmark: uint16 = metres * 256, 0 = no value
UINT16_MAX = 65535
KITTI_STEREO_BASELINE_M = 0.54  # KITTI colour stereo pair (P3 only; nothing renders it)
RAW_DATE = "2030_01_01"
RAW_START = datetime(2030, 1, 1, 12, 0, 0, tzinfo=UTC)
SESSION_EPOCH_NS = int(datetime(2030, 1, 1, tzinfo=UTC).timestamp()) * 1_000_000_000
SESSION_SPACING_S = 3600  # sessions start an hour apart
FRAME_DT_NS = round(FRAME_DT_S * 1e9)
CITYSCAPES_CITY = "synthcity"
CITYSCAPES_BASELINE_M = 0.209313  # the real Cityscapes stereo baseline
JPEG_QUALITY = 92
PNG_COMPRESSION = 3
VIDEO_FOURCC = "mp4v"
VIDEO_NAME = "video.mp4"
NUMBER_FORMAT = "%.12e"  # KITTI writes %e; 12 digits keep poses exact to well below 1e-6

Tick = Callable[[], None]


def format_numbers(values: np.ndarray) -> str:
    """Space-separated numbers in ``NUMBER_FORMAT``."""
    return " ".join(NUMBER_FORMAT % v for v in np.asarray(values, np.float64).ravel())


def pose_lines(poses: np.ndarray) -> str:
    """KITTI pose file text: one line of 12 row-major numbers of each (4, 4) pose."""
    return "".join(format_numbers(T[:3, :4]) + "\n" for T in poses)


def projection(camera: Camera, baseline_m: float = 0.0) -> np.ndarray:
    """(3, 4) rectified projection ``K [I | -b e_x]`` of a camera ``baseline_m`` to the right."""
    P = np.zeros((3, 4))
    P[:, :3] = camera.K
    if baseline_m:
        P[0, 3] = -camera.fx * baseline_m
    return P


def depth_to_kitti_png(depth: np.ndarray) -> np.ndarray:
    """(H, W) float32 metres (0 = none) -> (H, W) uint16 ``round(256 d)``, 0 = no value."""
    scaled = np.rint(depth.astype(np.float64) * DEPTH_SCALE)
    return np.where((depth > 0) & (scaled <= UINT16_MAX), scaled, 0).astype(np.uint16)


def depth_to_cityscapes_disparity(depth: np.ndarray, fx: float, baseline_m: float) -> np.ndarray:
    """(H, W) depth -> uint16 Cityscapes disparity PNG ``p = 256 d + 1`` (0 = invalid)."""
    with np.errstate(divide="ignore"):
        disparity = np.where(depth > 0, fx * baseline_m / depth.astype(np.float64), 0.0)
    encoded = np.rint(disparity * DEPTH_SCALE) + 1.0
    return np.where((depth > 0) & (encoded <= UINT16_MAX), encoded, 0).astype(np.uint16)


def _write_image(path: Path, image: np.ndarray, params: list[int]) -> None:
    """Write an RGB (H, W, 3) uint8 or (H, W) uint16 image; raise when OpenCV cannot."""
    path.parent.mkdir(parents=True, exist_ok=True)
    data = cv2.cvtColor(image, cv2.COLOR_RGB2BGR) if image.ndim == 3 else image
    if not cv2.imwrite(str(path), data, params):
        raise OSError(f"could not write {path}")


def _write_png(path: Path, image: np.ndarray) -> None:
    _write_image(path, image, [cv2.IMWRITE_PNG_COMPRESSION, PNG_COMPRESSION])


def _write_text(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text, encoding="utf-8")


def kitti_name(index: int) -> str:
    """KITTI odometry sequence folder name of output sequence ``index``."""
    return f"{index:02d}"


def write_kitti(sequence: SynthSequence, frames: Iterable[Frame], out: Path, tick: Tick) -> Path:
    """Write one sequence in the KITTI odometry layout; returns its sequence folder."""
    name = kitti_name(sequence.index)
    folder = out / "sequences" / name
    calib = "".join(
        f"P{k}: {format_numbers(projection(sequence.camera, b))}\n"
        for k, b in enumerate((0.0, KITTI_STEREO_BASELINE_M, 0.0, KITTI_STEREO_BASELINE_M))
    )
    _write_text(folder / "calib.txt", calib)
    _write_text(folder / "times.txt", "".join(f"{t:.6e}\n" for t in sequence.path.times_s))
    _write_text(out / "poses" / f"{name}.txt", pose_lines(sequence.path.poses))
    for k, frame in enumerate(frames):
        _write_png(folder / "image_2" / f"{k:06d}.png", frame.rgb)
        _write_png(folder / "depth_2" / f"{k:06d}.png", depth_to_kitti_png(frame.depth))
        tick()
    return folder


def raw_drive_name(index: int) -> str:
    """KITTI raw drive folder name of output sequence ``index``."""
    return f"{RAW_DATE}_drive_{index + 1:04d}_sync"


def prepare_kitti_raw(out: Path, config: SynthConfig) -> None:
    """Write the date folder's ``calib_cam_to_cam.txt`` (all drives share the camera)."""
    camera = config.camera
    lines = [f"calib_time: {RAW_START:%d-%b-%Y %H:%M:%S}", "corner_dist: 9.950000e-02"]
    size = format_numbers([camera.width, camera.height])
    for cam, baseline in enumerate((0.0, KITTI_STEREO_BASELINE_M, 0.0, KITTI_STEREO_BASELINE_M)):
        lines += [
            f"S_{cam:02d}: {size}",
            f"K_{cam:02d}: {format_numbers(camera.K)}",
            f"D_{cam:02d}: {format_numbers(np.zeros(5))}",
            f"R_{cam:02d}: {format_numbers(np.eye(3))}",
            f"T_{cam:02d}: {format_numbers([-baseline, 0.0, 0.0])}",
            f"S_rect_{cam:02d}: {size}",
            f"R_rect_{cam:02d}: {format_numbers(np.eye(3))}",
            f"P_rect_{cam:02d}: {format_numbers(projection(camera, baseline))}",
        ]
    _write_text(out / RAW_DATE / "calib_cam_to_cam.txt", "\n".join(lines) + "\n")


def raw_timestamp(index: int, frame: int) -> str:
    """KITTI raw timestamp line ``YYYY-MM-DD HH:MM:SS.nnnnnnnnn`` of a frame."""
    start = RAW_START + timedelta(seconds=SESSION_SPACING_S * index)
    ns = frame * FRAME_DT_NS
    whole = start + timedelta(seconds=ns // 1_000_000_000)
    return f"{whole:%Y-%m-%d %H:%M:%S}.{ns % 1_000_000_000:09d}"


def write_kitti_raw(
    sequence: SynthSequence, frames: Iterable[Frame], out: Path, tick: Tick
) -> Path:
    """Write one sequence as a KITTI raw ``*_sync`` drive; returns the drive folder."""
    drive = out / RAW_DATE / raw_drive_name(sequence.index)
    image_dir = drive / "image_02"
    _write_text(
        image_dir / "timestamps.txt",
        "".join(raw_timestamp(sequence.index, k) + "\n" for k in range(sequence.num_frames)),
    )
    _write_text(drive / "poses.txt", pose_lines(sequence.path.poses))
    for k, frame in enumerate(frames):
        _write_png(image_dir / "data" / f"{k:010d}.png", frame.rgb)
        _write_png(
            drive / "proj_depth" / "groundtruth" / "image_02" / f"{k:010d}.png",
            depth_to_kitti_png(frame.depth),
        )
        tick()
    return drive


def cityscapes_stem(index: int, frame: int) -> str:
    """``<city>_<seq>_<frame>`` of a Cityscapes file."""
    return f"{CITYSCAPES_CITY}_{index:06d}_{frame:06d}"


def cityscapes_camera(camera: Camera) -> dict:
    """Cityscapes ``camera.json`` content of the synthetic camera."""
    return {
        "extrinsic": {
            "baseline": CITYSCAPES_BASELINE_M,
            "pitch": 0.0,
            "roll": 0.0,
            "x": 0.0,
            "y": 0.0,
            "yaw": 0.0,
            "z": CAMERA_HEIGHT_M,
        },
        "intrinsic": {"fx": camera.fx, "fy": camera.fy, "u0": camera.cx, "v0": camera.cy},
    }


def write_cityscapes(
    sequence: SynthSequence, frames: Iterable[Frame], out: Path, tick: Tick
) -> Path:
    """Write one sequence as a Cityscapes sequence snippet; returns its image folder."""
    split = sequence.config.split
    images = out / "leftImg8bit_sequence" / split / CITYSCAPES_CITY
    cameras = out / "camera" / split / CITYSCAPES_CITY
    disparities = out / "disparity_sequence" / split / CITYSCAPES_CITY
    camera_json = json.dumps(cityscapes_camera(sequence.camera), indent=2) + "\n"
    _write_text(
        out / "poses" / split / CITYSCAPES_CITY / f"{CITYSCAPES_CITY}_"
        f"{sequence.index:06d}_poses.txt",
        pose_lines(sequence.path.poses),
    )
    for k, frame in enumerate(frames):
        stem = cityscapes_stem(sequence.index, k)
        _write_png(images / f"{stem}_leftImg8bit.png", frame.rgb)
        _write_text(cameras / f"{stem}_camera.json", camera_json)
        _write_png(
            disparities / f"{stem}_disparity.png",
            depth_to_cityscapes_disparity(frame.depth, sequence.camera.fx, CITYSCAPES_BASELINE_M),
        )
        tick()
    return images


def session_name(index: int) -> str:
    """Folder name of session ``index``."""
    return f"session_{index:04d}"


def session_timestamps_ns(index: int, num_frames: int) -> np.ndarray:
    """(N,) int64 nanosecond timestamps of a session's frames at 10 Hz."""
    start = SESSION_EPOCH_NS + index * SESSION_SPACING_S * 1_000_000_000
    return start + np.arange(num_frames, dtype=np.int64) * FRAME_DT_NS


def intrinsics_json(camera: Camera) -> str:
    """Content of a session's ``intrinsics.json``."""
    return (
        json.dumps(
            {
                "width": camera.width,
                "height": camera.height,
                "fx": camera.fx,
                "fy": camera.fy,
                "cx": camera.cx,
                "cy": camera.cy,
                "K": camera.K.tolist(),
                "distortion": [0.0] * 5,
            },
            indent=2,
        )
        + "\n"
    )


def ground_truth_records(sequence: SynthSequence, timestamps: np.ndarray) -> list[dict]:
    """Per-frame truth: index, timestamp, pose and whether the vehicle moved since k - 1."""
    poses = sequence.path.poses
    moved = [None, *(bool(m) for m in moved_since_previous(poses))]
    return [
        {
            "frame": k,
            "timestamp_ns": int(timestamps[k]),
            "T_world_cam": [float(v) for v in poses[k, :3, :4].ravel()],
            "moved": moved[k],
        }
        for k in range(poses.shape[0])
    ]


def _write_jsonl(path: Path, records: list[dict]) -> None:
    _write_text(path, "".join(json.dumps(r) + "\n" for r in records))


def write_session(sequence: SynthSequence, frames: Iterable[Frame], out: Path, tick: Tick) -> Path:
    """Write one drive session of JPEG frames named by timestamp; returns its folder."""
    folder = out / session_name(sequence.index)
    stamps = session_timestamps_ns(sequence.index, sequence.num_frames)
    records = ground_truth_records(sequence, stamps)
    for record in records:
        record["image"] = f"images/{record['timestamp_ns']}.jpg"
    _write_text(folder / "intrinsics.json", intrinsics_json(sequence.camera))
    _write_jsonl(folder / "ground_truth.jsonl", records)
    for record, frame in zip(records, frames, strict=True):
        _write_image(folder / record["image"], frame.rgb, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
        tick()
    return folder


def write_video(sequence: SynthSequence, frames: Iterable[Frame], out: Path, tick: Tick) -> Path:
    """Write one drive session as a single video file; returns its folder."""
    folder = out / session_name(sequence.index)
    folder.mkdir(parents=True, exist_ok=True)
    stamps = session_timestamps_ns(sequence.index, sequence.num_frames)
    _write_text(folder / "intrinsics.json", intrinsics_json(sequence.camera))
    _write_jsonl(folder / "ground_truth.jsonl", ground_truth_records(sequence, stamps))
    camera = sequence.camera
    path = folder / VIDEO_NAME
    writer = cv2.VideoWriter(
        str(path),
        cv2.VideoWriter_fourcc(*VIDEO_FOURCC),
        1.0 / FRAME_DT_S,
        (camera.width, camera.height),
    )
    if not writer.isOpened():
        raise OSError(f"OpenCV cannot write {VIDEO_FOURCC} video to {path}")
    try:
        for frame in frames:
            writer.write(cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2BGR))
            tick()
    finally:
        writer.release()
    return folder


SequenceWriter = Callable[[SynthSequence, Iterable[Frame], Path, Tick], Path]
WRITERS: dict[str, SequenceWriter] = {
    "kitti": write_kitti,
    "kitti-raw": write_kitti_raw,
    "cityscapes": write_cityscapes,
    "sessions": write_session,
    "video": write_video,
}
PREPARERS: dict[str, Callable[[Path, SynthConfig], None]] = {"kitti-raw": prepare_kitti_raw}


def check_layout(layout: str) -> str:
    """Return ``layout`` if known, else raise ``ValueError`` listing the known ones."""
    if layout not in WRITERS:
        raise ValueError(f"unknown layout {layout!r}; choose one of {', '.join(LAYOUTS)}")
    return layout
