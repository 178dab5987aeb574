"""A synthetic sequence: configuration, its seeds, its camera path, its world and its frames.

Every sequence (or session) ``index`` of a dataset draws its path, world and sensor noise
from ``SeedSequence([seed, index])``: sequences are different worlds, and the same seed and
arguments give byte-identical data in any process and in any order.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from typing import Literal

import numpy as np

from ingest.synthetic.build import build_world
from ingest.synthetic.camera import Camera, camera_for_size
from ingest.synthetic.paths import (
    KITTI_NUM_SEQUENCES,
    CameraPath,
    StopPattern,
    kitti_path,
    kitti_sequence_name,
    procedural_path,
)
from ingest.synthetic.render import Frame, render_frame
from ingest.synthetic.world import World

PathSource = Literal["procedural", "kitti"]
PATH_SOURCES: tuple[str, ...] = ("procedural", "kitti")
ALL_KITTI_SEQUENCES = tuple(f"{k:02d}" for k in range(KITTI_NUM_SEQUENCES))
MAX_SUPERSAMPLE = 4


@dataclass(frozen=True, slots=True, kw_only=True)
class SynthConfig:
    """What to generate. Defaults make a demo-sized set (4 x 100 frames at 320x320).

    Attributes:
        num_sequences: sequences (or sessions) in the dataset, each its own world.
        num_frames: frames per sequence, at 10 Hz.
        width, height: image size in pixels.
        seed: dataset seed (>= 0).
        path: ``"procedural"`` (stop-and-go drives) or ``"kitti"`` (real trajectories).
        kitti_sequences: KITTI odometry sequences cycled over the output sequences.
        kitti_start: first KITTI frame of the first round over ``kitti_sequences``; round r
            starts at ``kitti_start + r * num_frames``.
        kitti_poses_dir: folder of ``00.txt..10.txt``; None: ``default_kitti_poses_dir()``.
        stop_every_s, stop_duration_s: procedural stops (mean driving / standing seconds;
            ``stop_every_s = 0`` never stops).
        num_movers: moving cars per sequence (0: fully static world).
        noise_std: sensor noise in 8-bit levels.
        supersample: colour supersampling factor per axis (1: prefiltered textures only).
        focal_px: focal length in pixels; None keeps KITTI's field of view at any width.
        split: split folder name of the cityscapes layout.
    """

    num_sequences: int = 4
    num_frames: int = 100
    width: int = 320
    height: int = 320
    seed: int = 0
    path: PathSource = "procedural"
    kitti_sequences: tuple[str, ...] = ALL_KITTI_SEQUENCES
    kitti_start: int = 0
    kitti_poses_dir: str | None = None
    stop_every_s: float = 8.0
    stop_duration_s: float = 3.0
    num_movers: int = 3
    noise_std: float = 1.0
    supersample: int = 1
    focal_px: float | None = None
    split: str = "train"

    def __post_init__(self) -> None:
        if self.num_sequences < 1 or self.num_frames < 1:
            raise ValueError(
                f"need at least one sequence and one frame, got "
                f"{self.num_sequences} sequences x {self.num_frames} frames"
            )
        if self.path not in PATH_SOURCES:
            raise ValueError(f"path must be one of {PATH_SOURCES}, got {self.path!r}")
        if self.seed < 0:
            raise ValueError(f"seed must be >= 0, got {self.seed}")
        if not self.kitti_sequences:
            raise ValueError("kitti_sequences must name at least one sequence")
        for name in self.kitti_sequences:
            kitti_sequence_name(name)
        if self.kitti_start < 0:
            raise ValueError(f"kitti_start must be >= 0, got {self.kitti_start}")
        if not 1 <= self.supersample <= MAX_SUPERSAMPLE:
            raise ValueError(f"supersample must be in 1..{MAX_SUPERSAMPLE}, got {self.supersample}")
        if self.noise_std < 0 or self.num_movers < 0:
            raise ValueError("noise_std and num_movers must be >= 0")
        if not self.split or "/" in self.split:
            raise ValueError(f"split must be a plain folder name, got {self.split!r}")
        StopPattern(self.stop_every_s, self.stop_duration_s)
        camera_for_size(self.width, self.height, focal_px=self.focal_px)

    @property
    def camera(self) -> Camera:
        """Intrinsics of every frame of the dataset."""
        return camera_for_size(self.width, self.height, focal_px=self.focal_px)


@dataclass(frozen=True, slots=True)
class SynthSequence:
    """One sequence ready to render.

    Attributes:
        index: position in the dataset; camera: intrinsics; path: poses and times;
        world: the static world plus moving objects; noise_seed: sensor noise stream;
        config: the dataset configuration it came from.
    """

    index: int
    camera: Camera
    path: CameraPath
    world: World
    noise_seed: int
    config: SynthConfig

    @property
    def num_frames(self) -> int:
        """Number of frames."""
        return int(self.path.poses.shape[0])


def _seeds(config: SynthConfig, index: int) -> tuple[np.random.SeedSequence, ...]:
    """Independent (path, world, noise) seed sequences of sequence ``index``."""
    return tuple(np.random.SeedSequence([config.seed, index]).spawn(3))


def kitti_source(config: SynthConfig, index: int) -> tuple[str, int]:
    """(KITTI sequence, start frame) that output sequence ``index`` takes its path from."""
    rounds, pick = divmod(index, len(config.kitti_sequences))
    return (
        kitti_sequence_name(config.kitti_sequences[pick]),
        config.kitti_start + rounds * config.num_frames,
    )


def make_path(config: SynthConfig, index: int) -> CameraPath:
    """The camera path of sequence ``index`` (raises a clear error for bad KITTI ranges)."""
    if config.path == "kitti":
        name, start = kitti_source(config, index)
        return kitti_path(name, start, config.num_frames, config.kitti_poses_dir)
    rng = np.random.default_rng(_seeds(config, index)[0])
    return procedural_path(
        config.num_frames, rng, StopPattern(config.stop_every_s, config.stop_duration_s)
    )


def make_sequence(config: SynthConfig, index: int) -> SynthSequence:
    """Build sequence ``index`` of a dataset: its path and its world."""
    if index < 0:
        raise ValueError(f"sequence index must be >= 0, got {index}")
    _, world_seed, noise_seed = _seeds(config, index)
    path = make_path(config, index)
    world = build_world(path, world_seed, num_movers=config.num_movers)
    return SynthSequence(
        index=index,
        camera=config.camera,
        path=path,
        world=world,
        noise_seed=int(noise_seed.generate_state(1)[0]),
        config=config,
    )


def render_sequence(sequence: SynthSequence, frames: range | None = None) -> Iterator[Frame]:
    """Render the frames of a sequence in order (all of them by default)."""
    cfg = sequence.config
    for k in frames if frames is not None else range(sequence.num_frames):
        yield render_frame(
            sequence.world,
            sequence.camera,
            sequence.path.poses[k],
            k,
            time_s=float(sequence.path.times_s[k]),
            noise_seed=sequence.noise_seed,
            noise_std=cfg.noise_std,
            supersample=cfg.supersample,
        )
