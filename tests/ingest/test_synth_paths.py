"""Camera paths: KITTI sub-ranges re-anchored exactly, procedural drives with real stops."""

from __future__ import annotations

import lzma
from pathlib import Path

import numpy as np
import pytest

from ingest import kitti_gt
from ingest.synthetic import (
    FRAME_RATE_HZ,
    KITTI_POSES_ENV,
    StopPattern,
    SynthConfig,
    default_kitti_poses_dir,
    kitti_path,
    make_sequence,
    moved_since_previous,
    procedural_path,
    write_dataset,
)
from ingest.synthetic.ground import build_ground
from ingest.synthetic.street import build_centreline


def read_kitti_file(path: Path) -> np.ndarray:
    """Independent reader: (N, 4, 4) from 12 numbers per line."""
    text = lzma.decompress(path.read_bytes()).decode() if path.suffix == ".xz" else path.read_text()
    rows = [[float(x) for x in line.split()] for line in text.splitlines()]
    poses = np.tile(np.eye(4), (len(rows), 1, 1))
    poses[:, :3, :] = np.array(rows).reshape(-1, 3, 4)
    return poses


def test_kitti_path_is_the_reanchored_sub_range() -> None:
    truth = read_kitti_file(kitti_gt.pose_file("04"))
    path = kitti_path("04", 50, 30)
    expected = np.linalg.inv(truth[50]) @ truth[50:80]
    np.testing.assert_allclose(path.poses, expected, atol=1e-9)
    np.testing.assert_array_equal(path.poses[0], np.eye(4))
    np.testing.assert_allclose(np.diff(path.times_s), 1.0 / FRAME_RATE_HZ)


def test_written_kitti_poses_equal_the_trajectory(tmp_path: Path) -> None:
    """poses/NN.txt of a KITTI-path sequence == the re-anchored sub-range, to 1e-6."""
    config = SynthConfig(
        num_sequences=2,
        num_frames=4,
        width=48,
        height=32,
        path="kitti",
        kitti_sequences=("04", "07"),
        kitti_start=20,
        num_movers=0,
    )
    write_dataset(config, "kitti", tmp_path)
    for name, source in (("00", "04"), ("01", "07")):
        truth = read_kitti_file(kitti_gt.pose_file(source))
        expected = np.linalg.inv(truth[20]) @ truth[20:24]
        written = read_kitti_file(tmp_path / "poses" / f"{name}.txt")
        np.testing.assert_allclose(written[:, :3, :], expected[:, :3, :], rtol=0, atol=1e-6)


def test_frames_beyond_a_kitti_trajectory_are_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match=r"04 has 271 poses"):
        kitti_path("04", 250, 30)
    config = SynthConfig(num_sequences=3, num_frames=100, path="kitti", kitti_sequences=("04",))
    with pytest.raises(ValueError, match=r"\[200, 300\)"):
        write_dataset(config, "kitti", tmp_path / "never")
    assert not (tmp_path / "never").exists(), "checked before anything is written"


def test_shipped_poses_by_default_and_a_plain_kitti_folder_by_override(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv(KITTI_POSES_ENV, raising=False)
    assert default_kitti_poses_dir() == kitti_gt.POSES_DIR
    shipped = kitti_path("04", 10, 20)
    # A user's real KITTI folder holds plain NN.txt files.
    (tmp_path / "04.txt").write_text(kitti_gt.read_text(kitti_gt.pose_file("04")))
    monkeypatch.setenv(KITTI_POSES_ENV, str(tmp_path))
    np.testing.assert_array_equal(kitti_path("04", 10, 20).poses, shipped.poses)


def test_missing_kitti_poses_name_the_folder(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv(KITTI_POSES_ENV, str(tmp_path / "nowhere"))
    with pytest.raises(FileNotFoundError, match="nowhere"):
        kitti_path("00", 0, 5)
    with pytest.raises(ValueError, match="00-10"):
        kitti_path("11", 0, 5)


def test_procedural_path_has_stops_with_bit_identical_poses() -> None:
    path = procedural_path(400, np.random.default_rng(3), StopPattern(every_s=6.0, duration_s=3.0))
    np.testing.assert_array_equal(path.poses[0], np.eye(4))
    moved = moved_since_previous(path.poses)
    standing = ~moved
    assert standing.sum() >= 20, "several seconds of standing in 40 s of stop-and-go"
    runs = np.diff(np.flatnonzero(np.diff(np.concatenate([[0], standing, [0]]))))[::2]
    assert runs.max() >= 10, "at least one stop lasts a second or more"
    steps = np.linalg.norm(np.diff(path.poses[:, :3, 3], axis=0), axis=1)
    np.testing.assert_array_equal(steps == 0, standing)
    assert steps.max() < 2.0, "urban speeds: under 20 m/s"
    rotations = path.poses[:, :3, :3]
    np.testing.assert_allclose(
        rotations @ rotations.transpose(0, 2, 1),
        np.broadcast_to(np.eye(3), rotations.shape),
        atol=1e-9,
    )


def test_procedural_path_without_stops_always_moves() -> None:
    path = procedural_path(200, np.random.default_rng(4), StopPattern(every_s=0.0))
    assert moved_since_previous(path.poses).all()


def test_same_seed_same_path_and_sequences_differ() -> None:
    a = procedural_path(50, np.random.default_rng(9))
    b = procedural_path(50, np.random.default_rng(9))
    np.testing.assert_array_equal(a.poses, b.poses)
    config = SynthConfig(num_sequences=2, num_frames=50, width=32, height=32)
    first, second = make_sequence(config, 0), make_sequence(config, 1)
    assert not np.allclose(first.path.poses, second.path.poses)
    assert len(first.world.boxes) != len(second.world.boxes) or not np.allclose(
        first.world.boxes.centre, second.world.boxes.centre
    )


@pytest.mark.parametrize("source", ["procedural", "kitti"])
def test_camera_rides_1_65_m_above_the_road(source: str) -> None:
    path = (
        procedural_path(300, np.random.default_rng(5))
        if source == "procedural"
        else kitti_path("00", 1000, 300)
    )
    ground = build_ground(build_centreline(path))
    centres = path.poses[:, :3, 3]
    height = ground.height_at(centres[:, 0], centres[:, 2]) - centres[:, 1]
    np.testing.assert_allclose(height, 1.65, atol=0.15)
