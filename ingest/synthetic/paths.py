"""Camera paths of the synthetic world: real KITTI trajectories and procedural stop-and-go drives.

A path gives, for every frame k at 10 Hz, the camera pose ``T_world_cam`` (camera-to-world,
x right, y down, z forward, as in ``models/geometry.py``). Every path is *re-anchored*: its world
frame is the camera frame of its first frame, ``T_world_cam[k] = T_first^-1 @ T_k``, so
``poses[0]`` is the identity. A path also carries ``layout_points``: the camera-height
centreline of the road, longer than the drive itself, along which the world builds its street.

Procedural poses are functions of the arclength driven alone, so a standing vehicle has
bit-identical poses frame after frame, and "moved since the previous frame" is exactly "the
pose differs".
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ingest import kitti_gt

FRAME_RATE_HZ = 10.0
FRAME_DT_S = 1.0 / FRAME_RATE_HZ
# KITTI's cam0 is mounted 1.65 m above the road (Geiger et al., IJRR 2013, fig. 3).
CAMERA_HEIGHT_M = 1.65
KITTI_POSES_ENV = "TWOSTREAM_KITTI_POSES"
KITTI_NUM_SEQUENCES = 11  # odometry sequences 00-10 have ground truth
# Real road before and after a KITTI sub-range, so the street ahead follows the real turns.
KITTI_LAYOUT_MARGIN_FRAMES = 300

# Procedural drives: road geometry is generated this far before the start and after the end.
LAYOUT_MARGIN_M = 200.0
GEOMETRY_STEP_M = 0.25
LAYOUT_POINT_STEP = 2  # layout points every 2 geometry steps (0.5 m)
CRUISE_SPEED_MPS = (6.0, 13.0)  # urban driving, 22-47 km/h
SPEED_WANDER = 0.15  # relative slow variation of the cruise speed
SPEED_WANDER_PERIOD_S = (15.0, 40.0)
ACCEL_MPS2 = 1.5
DECEL_MPS2 = 2.5
# Below this speed a braking vehicle is standing: speed becomes exactly 0, poses repeat.
STOP_SNAP_MPS = 0.05
MIN_DRIVE_S = 2.0
MIN_STOP_S = 1.0
STRAIGHT_LENGTH_M = (40.0, 180.0)
TURN_RADIUS_M = (25.0, 150.0)
TURN_ANGLE_RAD = (np.deg2rad(15.0), np.deg2rad(90.0))
CURVATURE_SMOOTHING_M = 8.0  # Gaussian sigma: clothoid-like entry into every bend
HILL_AMPLITUDE_M = (0.0, 1.2)
HILL_WAVELENGTH_M = (150.0, 400.0)
NUM_HILL_WAVES = 2
SUSPENSION_PITCH_RAD = 0.003  # ~0.2 deg body pitch, periodic in distance
SUSPENSION_WAVELENGTH_M = (5.0, 9.0)
ROLL_RAD = 0.002
ROLL_WAVELENGTH_M = (11.0, 17.0)


@dataclass(frozen=True, slots=True)
class CameraPath:
    """Poses and times of one drive plus the road centreline the world is built around.

    Attributes:
        poses: (N, 4, 4) float64 ``T_world_cam``, re-anchored (``poses[0]`` is the identity
            up to the rounding of the source).
        times_s: (N,) float64 seconds since the first frame, 10 Hz.
        layout_points: (M, 3) float64 centreline of the road at camera height, world frame,
            in driving order and extending beyond the drive.
        source: human-readable origin, e.g. ``"kitti 05 [100, 300)"`` or ``"procedural"``.
    """

    poses: np.ndarray
    times_s: np.ndarray
    layout_points: np.ndarray
    source: str


@dataclass(frozen=True, slots=True)
class StopPattern:
    """When a procedural vehicle stands still.

    Attributes:
        every_s: mean driving time between stops in seconds (exponential); 0 disables stops.
        duration_s: mean standing time in seconds (uniform on 0.5x..1.5x, at least 1 s).
    """

    every_s: float = 8.0
    duration_s: float = 3.0

    def __post_init__(self) -> None:
        if self.every_s < 0 or self.duration_s < 0:
            raise ValueError(f"stop pattern times must be >= 0, got {self}")


def default_kitti_poses_dir() -> Path:
    """Return ``$TWOSTREAM_KITTI_POSES``, or the ground truth shipped in ``ingest/kitti_gt``."""
    override = os.environ.get(KITTI_POSES_ENV)
    return Path(override) if override else kitti_gt.POSES_DIR


def kitti_sequence_name(sequence: int | str) -> str:
    """Return the two-digit KITTI odometry name ``"00".."10"`` of a sequence number."""
    try:
        number = int(sequence)
    except ValueError:
        raise ValueError(f"KITTI sequence must be a number 00-10, got {sequence!r}") from None
    if not 0 <= number < KITTI_NUM_SEQUENCES:
        raise ValueError(f"KITTI odometry ground truth exists for 00-10 only, got {sequence!r}")
    return f"{number:02d}"


def load_kitti_poses(path: Path | str) -> np.ndarray:
    """Read a KITTI ``poses/NN.txt`` file (or its ``.xz`` / ``.gz`` copy).

    Returns:
        (N, 4, 4) float64 camera-to-world poses, one per line of 12 row-major numbers.
    """
    rows = np.loadtxt(path, dtype=np.float64, ndmin=2)
    if rows.shape[1] != 12:
        raise ValueError(f"{path}: expected 12 numbers per line, got {rows.shape[1]}")
    poses = np.tile(np.eye(4), (rows.shape[0], 1, 1))
    poses[:, :3, :] = rows.reshape(-1, 3, 4)
    return poses


def reanchor(poses: np.ndarray) -> np.ndarray:
    """Express poses relative to the first one: ``T_first^-1 @ T_k``.

    The exact matrix inverse is used, not ``R^T``: KITTI's rotations carry 7 digits and are
    orthonormal only to ~1e-6, which at 100 m would already move a translation by 1e-4 m.

    Poses equal to the first one (a vehicle standing at the start) become exactly the
    identity, so repeated poses stay bit-identical after re-anchoring.

    Args:
        poses: (N, 4, 4) camera-to-world poses in any world frame.

    Returns:
        (N, 4, 4) poses in the first camera's frame.
    """
    anchored = np.linalg.inv(poses[0]) @ poses
    anchored[np.all(poses == poses[0], axis=(1, 2))] = np.eye(4)
    return anchored


def moved_since_previous(poses: np.ndarray) -> np.ndarray:
    """Return (N - 1,) bool: whether pose k differs in any entry from pose k - 1 (k >= 1)."""
    return np.any(poses[1:] != poses[:-1], axis=(1, 2))


def kitti_path(
    sequence: int | str, start: int, num_frames: int, poses_dir: Path | str | None = None
) -> CameraPath:
    """Take frames ``[start, start + num_frames)`` of a KITTI ground-truth trajectory.

    Args:
        sequence: odometry sequence 0..10 (``"05"`` or ``5``).
        start: first frame of the sub-range.
        num_frames: number of frames.
        poses_dir: folder with ``00.txt..10.txt`` (or ``.txt.xz``); default
            ``default_kitti_poses_dir()``.

    Returns:
        The re-anchored sub-range at 10 Hz; its layout follows the real road up to
        ``KITTI_LAYOUT_MARGIN_FRAMES`` frames before and after.
    """
    name = kitti_sequence_name(sequence)
    folder = Path(poses_dir) if poses_dir is not None else default_kitti_poses_dir()
    file = kitti_gt.find_text_file(folder, f"{name}.txt")  # NN.txt, or NN.txt.xz as shipped
    if not file.is_file():
        raise FileNotFoundError(
            f"KITTI ground-truth poses not found: {file} (searched {folder}; set "
            f"{KITTI_POSES_ENV} to the folder holding 00.txt..10.txt, or use a procedural path)"
        )
    all_poses = load_kitti_poses(file)
    total = all_poses.shape[0]
    if start < 0 or num_frames < 1 or start + num_frames > total:
        raise ValueError(
            f"KITTI sequence {name} has {total} poses (frames 0..{total - 1}); requested "
            f"frames [{start}, {start + num_frames}) with start={start}, frames={num_frames}"
        )
    anchor_inv = np.linalg.inv(all_poses[start])
    poses = reanchor(all_poses[start : start + num_frames])
    lo = max(0, start - KITTI_LAYOUT_MARGIN_FRAMES)
    hi = min(total, start + num_frames + KITTI_LAYOUT_MARGIN_FRAMES)
    layout = (anchor_inv @ all_poses[lo:hi])[:, :3, 3]
    return CameraPath(
        poses=poses,
        times_s=np.arange(num_frames) * FRAME_DT_S,
        layout_points=layout,
        source=f"kitti {name} [{start}, {start + num_frames})",
    )


def _approach(speed: float, target: float) -> float:
    """One 10 Hz step of a speed towards its target under the acceleration limits."""
    step = float(np.clip(target - speed, -DECEL_MPS2 * FRAME_DT_S, ACCEL_MPS2 * FRAME_DT_S))
    speed = max(0.0, speed + step)
    return 0.0 if target == 0.0 and speed < STOP_SNAP_MPS else speed


def speed_profile(num_frames: int, rng: np.random.Generator, stops: StopPattern) -> np.ndarray:
    """Simulate a stop-and-go drive at 10 Hz.

    Returns:
        (N,) float64 arclength driven at each frame, starting at 0; exactly constant while the
        vehicle stands.
    """
    cruise = rng.uniform(*CRUISE_SPEED_MPS)
    wander_period = rng.uniform(*SPEED_WANDER_PERIOD_S)
    wander_phase = rng.uniform(0.0, 2.0 * np.pi)
    stopping = stops.every_s > 0 and stops.duration_s > 0

    def drive_time() -> float:
        return max(MIN_DRIVE_S, rng.exponential(stops.every_s)) if stopping else np.inf

    state, timer, speed, s = "drive", drive_time(), cruise, 0.0
    arclength = np.empty(num_frames)
    for k in range(num_frames):
        arclength[k] = s
        target = 0.0
        if state == "drive":
            target = cruise * (
                1.0
                + SPEED_WANDER * np.sin(2.0 * np.pi * k * FRAME_DT_S / wander_period + wander_phase)
            )
            timer -= FRAME_DT_S
            if timer <= 0:
                state, target = "brake", 0.0
        elif state == "stand":
            timer -= FRAME_DT_S
            if timer <= 0:
                state, timer = "drive", drive_time()
        speed = _approach(speed, target)
        if state == "brake" and speed == 0.0:
            state = "stand"
            timer = max(MIN_STOP_S, rng.uniform(0.5, 1.5) * stops.duration_s)
        s += speed * FRAME_DT_S
    return arclength


def _curvature_profile(s: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """(M,) curvature in 1/m on the arclength grid: straights and bends, smoothed."""
    curvature = np.zeros_like(s)
    position = s[0]
    while position < s[-1]:
        position += rng.uniform(*STRAIGHT_LENGTH_M)
        radius = rng.uniform(*TURN_RADIUS_M)
        length = radius * rng.uniform(*TURN_ANGLE_RAD)
        sign = rng.choice([-1.0, 1.0])
        curvature[(s >= position) & (s < position + length)] = sign / radius
        position += length
    sigma = CURVATURE_SMOOTHING_M / GEOMETRY_STEP_M
    taps = np.arange(-int(4 * sigma), int(4 * sigma) + 1)
    kernel = np.exp(-0.5 * (taps / sigma) ** 2)
    padded = np.pad(curvature, len(taps) // 2, mode="edge")
    return np.convolve(padded, kernel / kernel.sum(), mode="valid")


def _rotation(yaw: np.ndarray, pitch: np.ndarray, roll: np.ndarray) -> np.ndarray:
    """(N, 3, 3) ``Ry(yaw) @ Rx(pitch) @ Rz(roll)``: heading about y (down), then body tilt.

    ``Ry`` turns the forward axis z towards x (right), so positive yaw is a right turn;
    ``Rx`` with positive pitch lifts the forward axis towards -y (up).
    """
    cy, sy = np.cos(yaw), np.sin(yaw)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cr, sr = np.cos(roll), np.sin(roll)
    one, zero = np.ones_like(yaw), np.zeros_like(yaw)
    Ry = np.stack([cy, zero, sy, zero, one, zero, -sy, zero, cy], -1).reshape(-1, 3, 3)
    Rx = np.stack([one, zero, zero, zero, cp, -sp, zero, sp, cp], -1).reshape(-1, 3, 3)
    Rz = np.stack([cr, -sr, zero, sr, cr, zero, zero, zero, one], -1).reshape(-1, 3, 3)
    return Ry @ Rx @ Rz


def procedural_path(
    num_frames: int, rng: np.random.Generator, stops: StopPattern | None = None
) -> CameraPath:
    """Generate a drive on a winding, gently hilly road with stops.

    Args:
        num_frames: number of frames at 10 Hz.
        rng: source of every random choice (speed, bends, hills, body motion).
        stops: stop pattern; default ``StopPattern()``.

    Returns:
        Re-anchored path whose poses depend on the driven arclength only.
    """
    if num_frames < 1:
        raise ValueError(f"a path needs at least one frame, got {num_frames}")
    driven = speed_profile(num_frames, rng, stops if stops is not None else StopPattern())
    grid = np.arange(-LAYOUT_MARGIN_M, driven[-1] + LAYOUT_MARGIN_M, GEOMETRY_STEP_M)
    heading = np.cumsum(_curvature_profile(grid, rng)) * GEOMETRY_STEP_M
    x = np.cumsum(np.sin(heading)) * GEOMETRY_STEP_M
    z = np.cumsum(np.cos(heading)) * GEOMETRY_STEP_M
    amplitudes = rng.uniform(*HILL_AMPLITUDE_M, NUM_HILL_WAVES)
    wavenumbers = 2.0 * np.pi / rng.uniform(*HILL_WAVELENGTH_M, NUM_HILL_WAVES)
    hill_phases = rng.uniform(0.0, 2.0 * np.pi, NUM_HILL_WAVES)
    body_k = (
        2.0
        * np.pi
        / np.array([rng.uniform(*SUSPENSION_WAVELENGTH_M), rng.uniform(*ROLL_WAVELENGTH_M)])
    )
    body_phases = rng.uniform(0.0, 2.0 * np.pi, 2)

    def road_y(s: np.ndarray) -> np.ndarray:  # y points down: larger y is lower road
        return (amplitudes * np.sin(np.multiply.outer(s, wavenumbers) + hill_phases)).sum(-1)

    def road_slope(s: np.ndarray) -> np.ndarray:
        return (
            amplitudes * wavenumbers * np.cos(np.multiply.outer(s, wavenumbers) + hill_phases)
        ).sum(-1)

    poses = np.tile(np.eye(4), (num_frames, 1, 1))
    poses[:, 0, 3] = np.interp(driven, grid, x)
    poses[:, 1, 3] = road_y(driven) - CAMERA_HEIGHT_M
    poses[:, 2, 3] = np.interp(driven, grid, z)
    pitch = np.arctan(-road_slope(driven)) + SUSPENSION_PITCH_RAD * np.sin(
        body_k[0] * driven + body_phases[0]
    )
    roll = ROLL_RAD * np.sin(body_k[1] * driven + body_phases[1])
    poses[:, :3, :3] = _rotation(np.interp(driven, grid, heading), pitch, roll)
    layout = np.stack([x, road_y(grid) - CAMERA_HEIGHT_M, z], -1)[::LAYOUT_POINT_STEP]
    anchor_inv = np.linalg.inv(poses[0])
    layout = layout @ anchor_inv[:3, :3].T + anchor_inv[:3, 3]
    return CameraPath(
        poses=reanchor(poses),
        times_s=np.arange(num_frames) * FRAME_DT_S,
        layout_points=layout,
        source="procedural",
    )
