"""The learning benchmark's worlds: training, validation and test sets, generated, never shared.

Every world is a synthetic street world (``ingest.synthetic``) whose camera follows a piece of
a real KITTI trajectory; a world is drawn from its set's seed and its index, so the same
arguments give the same worlds byte for byte.

- **Training**: 120-frame pieces of the KITTI 00/02/05/08 paths (the ingest's ``val`` split is
  its last world, for the training job's own validation).
- **Validation**: three worlds along the 03, 04 and 07 paths, which no other set uses. They
  are for choosing settings (``python jobs/benchmark.py probe`` scores on them) and nothing else.
- **Test**: eight worlds along four paths, each at two world seeds: the first 1200 frames of
  09 and of 10, the first 1100 of 06, and frames 3000-4100 of 02 (a stretch of road the
  training pieces, frames 0-1440, never reach). Used only for the final tables; no setting is
  chosen by looking at them.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ingest.synthetic import SynthConfig, write_dataset

SIZE = 128  # the `cpu` preset's network input, SIZE x SIZE; the benchmark renders its worlds
# at the main arm's input size, so that no image is resized on the way to the network
TRAIN_PATHS = ("00", "02", "05", "08")
TRAIN_SEED, TRAIN_FRAMES, TRAIN_WORLDS = 11, 120, 48
VAL_PATHS, VAL_SEED, VAL_FRAMES = ("03", "04", "07"), 31, 250
TEST_SEEDS = (12, 13)


@dataclass(frozen=True)
class WorldGroup:
    """Worlds along KITTI paths ``paths`` (one each), from ``start`` for ``frames`` frames."""

    paths: tuple[str, ...]
    start: int
    frames: int


TEST_GROUPS = (
    WorldGroup(("09", "10"), 0, 1200),
    WorldGroup(("06",), 0, 1100),
    WorldGroup(("02",), 3000, 1100),
)


@dataclass(frozen=True)
class WorldSet:
    """A set's worlds on disk: ``root`` in the ``kitti`` layout, sequences named ``names``."""

    root: Path
    names: tuple[str, ...]


def world_config(paths: tuple[str, ...], seed: int, count: int, frames: int, start: int = 0,
                 width: int = SIZE, height: int = SIZE) -> SynthConfig:  # fmt: skip
    """The generator's settings for ``count`` worlds along KITTI ``paths`` (cycled), rendered
    at ``width`` x ``height`` with KITTI's horizontal field of view."""
    return SynthConfig(num_sequences=count, num_frames=frames, width=width, height=height,
                       seed=seed, path="kitti", kitti_sequences=paths,
                       kitti_start=start)  # fmt: skip


def write_train(root: Path, worlds: int = TRAIN_WORLDS, frames: int = TRAIN_FRAMES, *,
                width: int = SIZE, height: int = SIZE) -> WorldSet:  # fmt: skip
    """The training worlds at ``width`` x ``height``, as every writer here takes it."""
    config = world_config(TRAIN_PATHS, TRAIN_SEED, worlds, frames, 0, width, height)
    write_dataset(config, "kitti", root, workers=2)
    return WorldSet(root, tuple(f"{i:02d}" for i in range(worlds)))


def write_val(root: Path, frames: int = VAL_FRAMES, *, width: int = SIZE, height: int = SIZE
              ) -> WorldSet:  # fmt: skip
    config = world_config(VAL_PATHS, VAL_SEED, len(VAL_PATHS), frames, 0, width, height)
    write_dataset(config, "kitti", root, workers=2)
    return WorldSet(root, tuple(f"{i:02d}" for i in range(len(VAL_PATHS))))


def test_world_name(path: str, seed: int) -> str:
    """``"09-s12"``: the KITTI path a test world follows and its world seed."""
    return f"{path}-s{seed}"


def write_test(root: Path, frames: int | None = None, *, width: int = SIZE, height: int = SIZE
               ) -> WorldSet:  # fmt: skip
    """The eight test worlds in one ``kitti``-layout root, named by ``test_world_name``
    (``frames`` shortens every world, for ``--quick``)."""
    names = []
    for seed in TEST_SEEDS:
        for group in TEST_GROUPS:
            part = root / f"part-s{seed}-{group.start}-{'-'.join(group.paths)}"
            config = world_config(group.paths, seed, len(group.paths), frames or group.frames,
                                  group.start, width, height)  # fmt: skip
            write_dataset(config, "kitti", part, workers=2)
            for index, path in enumerate(group.paths):
                name = test_world_name(path, seed)
                (root / "sequences").mkdir(parents=True, exist_ok=True)
                (root / "poses").mkdir(exist_ok=True)
                (part / "sequences" / f"{index:02d}").rename(root / "sequences" / name)
                (part / "poses" / f"{index:02d}.txt").rename(root / "poses" / f"{name}.txt")
                names.append(name)
    return WorldSet(root, tuple(names))
