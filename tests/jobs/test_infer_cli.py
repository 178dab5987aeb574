"""``jobs/infer.py``: outputs of a folder and a video, intrinsics lookup, input errors."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import pytest

from ingest.footage import Footage
from ingest.synthetic import SynthConfig, write_dataset
from ingest.synthetic.layouts import session_name
from jobs.infer import EXIT_BAD_INPUT, main
from pipeline import tracking
from pipeline.build import build_optimizer, build_scheduler, build_sfm_model
from pipeline.checkpoint import TrainState, save_checkpoint
from pipeline.config import load_config
from pipeline.dataset import decode_rgb
from pipeline.infer_job import K_at_input_size
from pipeline.inference import load_model, predict_sequence
from pipeline.trajectory import chain_relative_transforms, read_trajectory

REPO_ROOT = Path(__file__).resolve().parents[2]
SCRIPT = REPO_ROOT / "jobs" / "infer.py"
TINY = ["data.height=32", "data.width=48", "depth_net.width_mult=0.25", "pose_net.width_mult=0.25"]
NET_SIZE = (48, 32)  # (width, height) of TINY: the depth PNGs are written at this size
INPUT_SIZE = (96, 64)
NUM_FRAMES = 8
VIDEO_FRAMES, VIDEO_FPS = 6, 5.0
POSE_TOLERANCE = 1e-5  # float32 network, other chunk boundaries than the reference pass


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("ckpt")
    cfg = load_config("cpu", overrides=TINY)
    model = build_sfm_model(cfg)
    optimizer = build_optimizer(cfg, model)
    scheduler = build_scheduler(cfg, optimizer, steps_per_epoch=1)
    save_checkpoint(
        folder, model=model, optimizer=optimizer, scheduler=scheduler, state=TrainState(), cfg=cfg
    )
    return folder


@pytest.fixture(scope="module")
def session(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A sessions-layout drive: ``<session>/images/<ns>.jpg`` and ``<session>/intrinsics.json``."""
    root = tmp_path_factory.mktemp("synth")
    width, height = INPUT_SIZE
    config = SynthConfig(num_sequences=1, num_frames=NUM_FRAMES, width=width, height=height)
    write_dataset(config, "sessions", root)
    return root / session_name(0)


def image_files(session: Path) -> list[Path]:
    return sorted((session / "images").glob("*.jpg"))


def run_script(*args: str | Path) -> subprocess.CompletedProcess[str]:
    command = [sys.executable, str(SCRIPT), *(str(a) for a in args)]
    return subprocess.run(command, cwd=REPO_ROOT, capture_output=True, text=True, timeout=120)


def write_K_text(path: Path, K: np.ndarray) -> Path:
    path.write_text("\n".join(" ".join(repr(float(v)) for v in row) for row in K) + "\n")
    return path


def session_K(session: Path) -> np.ndarray:
    return np.array(json.loads((session / "intrinsics.json").read_text())["K"])


def test_folder_outputs_match_the_models_own_predictions(
    checkpoint: Path, session: Path, tmp_path: Path
) -> None:
    # The reference: the same JPEGs decoded as training decodes them, one pass of batch 16.
    model, _ = load_model(checkpoint)
    frames = [decode_rgb(path.read_bytes(), NET_SIZE) for path in image_files(session)]
    depths: dict[int, np.ndarray] = {}
    reference = predict_sequence(model, frames, on_depth=depths.__setitem__)
    expected = chain_relative_transforms(reference.T_next_prev)

    out = tmp_path / "out"
    # Batch 3: chunk boundaries fall elsewhere than in the reference pass.
    done = run_script(
        "--run", checkpoint, "--images", session / "images", "--out", out, "--batch", 3
    )
    assert done.returncode == 0, done.stderr
    assert f"{NUM_FRAMES}/{NUM_FRAMES} frames" in done.stderr

    kitti = np.loadtxt(out / "trajectory_kitti.txt")
    assert kitti.shape == (NUM_FRAMES, 12)
    np.testing.assert_array_equal(kitti[0], np.eye(4)[:3].ravel())
    poses = read_trajectory(out / "trajectory_kitti.txt").poses
    np.testing.assert_allclose(poses, expected, atol=POSE_TOLERANCE)
    tum = read_trajectory(out / "trajectory_tum.txt")
    assert len(tum) == NUM_FRAMES
    np.testing.assert_allclose(tum.timestamps, np.arange(NUM_FRAMES) / 10.0)  # no times.txt
    np.testing.assert_allclose(tum.poses, expected, atol=POSE_TOLERANCE)

    depth_files = sorted((out / "depth").glob("*.png"))
    assert [p.name for p in depth_files] == [f"{i:06d}.png" for i in range(NUM_FRAMES)]
    for index, path in enumerate(depth_files):
        raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        assert raw.dtype == np.uint16 and raw.shape == (NET_SIZE[1], NET_SIZE[0])
        np.testing.assert_allclose(raw / 256.0, depths[index], atol=1.0 / 256 + 1e-4)
    previews = sorted((out / "depth_color").glob("*.jpg"))
    assert len(previews) == NUM_FRAMES
    assert cv2.imread(str(previews[0])).shape == (NET_SIZE[1], NET_SIZE[0], 3)
    assert cv2.imread(str(out / "trajectory.png")) is not None

    intrinsics = json.loads((out / "intrinsics.json").read_text())
    assert (intrinsics["width"], intrinsics["height"]) == INPUT_SIZE
    np.testing.assert_allclose(intrinsics["K"], session_K(session))  # found in the parent
    summary = json.loads((out / "summary.json").read_text())
    assert summary["frames"] == NUM_FRAMES
    assert summary["inference_fps"] > 0
    assert summary["checkpoint"] == str(checkpoint.resolve()) and summary["run"] is None
    assert summary["preset"] == "cpu"
    assert summary["source"]["kind"] == "folder"


def test_footage_without_intrinsics_needs_the_option(
    checkpoint: Path, session: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bare = tmp_path / "bare" / "images"
    shutil.copytree(session / "images", bare)
    out = tmp_path / "out"
    assert main(["--run", str(checkpoint), "--images", str(bare), "--out", str(out)]) == 2
    error = capsys.readouterr().err
    assert "--intrinsics" in error and str(bare) in error
    assert not out.exists()  # refused before any work

    K = session_K(session)
    K_file = write_K_text(tmp_path / "K.txt", K)
    args = ["--run", str(checkpoint), "--images", str(bare), "--out", str(out)]
    assert main([*args, "--intrinsics", str(K_file)]) == 0
    assert np.loadtxt(out / "trajectory_kitti.txt").shape == (NUM_FRAMES, 12)
    np.testing.assert_allclose(json.loads((out / "intrinsics.json").read_text())["K"], K)

    # A KITTI calib.txt beside the folder is found without the option, and its times.txt used.
    P2 = np.hstack([K, np.zeros((3, 1))]).ravel()
    (bare.parent / "calib.txt").write_text("P2: " + " ".join(map(repr, P2.tolist())) + "\n")
    times = np.arange(NUM_FRAMES) * 0.1037
    (bare.parent / "times.txt").write_text("".join(f"{t:.6e}\n" for t in times))
    assert main(args) == 0
    np.testing.assert_allclose(read_trajectory(out / "trajectory_tum.txt").timestamps, times)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["intrinsics_source"] == str(bare.parent / "calib.txt")


def test_intrinsics_for_another_size_are_rescaled_or_refused(session: Path, tmp_path: Path) -> None:
    from ingest.sources.common import Intrinsics

    K = session_K(session)
    footage = Footage(session / "images", "folder", [], *INPUT_SIZE, NUM_FRAMES)
    # The same camera at twice the size: f' = 2 f, c' = 2 c + 0.5 (pixel centres).
    K_double = K.copy()
    K_double[:2] *= 2.0
    K_double[:2, 2] += 0.5
    double = Intrinsics(K=K_double, source_file="k.json", width=192, height=128)
    np.testing.assert_allclose(K_at_input_size(double, footage), K)  # half-pixel rule
    cropped = Intrinsics(K=K, source_file="k.json", width=96, height=96)
    with pytest.raises(ValueError, match="another aspect ratio"):
        K_at_input_size(cropped, footage)


def _empty(folder: Path, session: Path) -> None:
    folder.mkdir()


def _one_frame(folder: Path, session: Path) -> None:
    folder.mkdir()
    shutil.copy(image_files(session)[0], folder)


def _corrupt(folder: Path, session: Path) -> None:
    folder.mkdir()
    for path in image_files(session)[:2]:
        shutil.copy(path, folder)
    (folder / "9999999999999999999.jpg").write_bytes(b"not a jpeg at all")


def _truncated(folder: Path, session: Path) -> None:
    folder.mkdir()
    for path in image_files(session)[:2]:
        shutil.copy(path, folder)
    data = image_files(session)[2].read_bytes()
    (folder / "9999999999999999999.jpg").write_bytes(data[: len(data) // 2])


def _mixed_sizes(folder: Path, session: Path) -> None:
    folder.mkdir()
    for path in image_files(session)[:2]:
        shutil.copy(path, folder)
    small = cv2.resize(cv2.imread(str(image_files(session)[2])), (48, 32))
    cv2.imwrite(str(folder / "9999999999999999999.jpg"), small)


def _bad_video(folder: Path, session: Path) -> Path:
    folder.mkdir()
    (folder / "drive.mp4").write_bytes(b"\x00\x00\x00\x18ftypmp42 but nothing more")
    return folder / "drive.mp4"


BAD_INPUTS: dict[str, tuple[Callable[[Path, Path], Path | None], str, str]] = {
    # case: (builder, the path the message names, what it says)
    "empty": (_empty, "", "no images"),
    "one-frame": (_one_frame, "", "at least 2 frames"),
    "corrupt": (_corrupt, "9999999999999999999.jpg", "unreadable image"),
    "truncated": (_truncated, "9999999999999999999.jpg", "truncated"),
    "mixed-sizes": (_mixed_sizes, "9999999999999999999.jpg", "all frames must be one size"),
    "bad-video": (_bad_video, "", "cannot open the video"),
}


@pytest.mark.parametrize("case", sorted(BAD_INPUTS))
def test_bad_footage_is_named(
    case: str,
    checkpoint: Path,
    session: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    build, named, message = BAD_INPUTS[case]
    folder = tmp_path / "input"
    images = build(folder, session) or folder
    K_file = write_K_text(tmp_path / "K.txt", session_K(session))
    argv = ["--run", str(checkpoint), "--images", str(images), "--intrinsics", str(K_file)]
    assert main([*argv, "--out", str(tmp_path / "out")]) == EXIT_BAD_INPUT
    error = capsys.readouterr().err
    assert message in error
    assert str(images / named if named else images) in error


def test_missing_checkpoint_or_store_is_named(
    session: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    base = ["--images", str(session / "images"), "--out", str(tmp_path / "out")]
    assert main(["--run", str(tmp_path / "nope"), *base]) == EXIT_BAD_INPUT
    assert f"{tmp_path / 'nope'}: no such checkpoint" in capsys.readouterr().err
    uri = f"sqlite:///{tmp_path / 'absent.db'}"
    assert main(["--run", "0123abcd", "--mlflow-uri", uri, *base]) == EXIT_BAD_INPUT
    assert "no mlflow store" in capsys.readouterr().err
    assert not (tmp_path / "absent.db").exists()  # not created by looking


def test_run_id_downloads_the_checkpoint(
    checkpoint: Path,
    session: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    scratch = tmp_path / "tmp"  # where the download goes, to see it removed
    scratch.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(scratch))
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    tracking.init_store(uri)
    tracker = tracking.Tracker(uri)
    run_id = tracker.start("pretrain-test", run_name="tiny")
    tracker.log_artifact(checkpoint / "checkpoint.pt", "checkpoint/last")
    tracker.end()
    out = tmp_path / "out"
    argv = ["--run", run_id, "--mlflow-uri", uri, "--images", str(session / "images")]
    assert main([*argv, "--out", str(out)]) == 0, capsys.readouterr().err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["run"]["run_id"] == run_id
    assert summary["run"]["experiment_name"] == "pretrain-test"
    assert summary["frames"] == NUM_FRAMES
    assert not any(scratch.iterdir())


def test_video_with_intrinsics_option(checkpoint: Path, session: Path, tmp_path: Path) -> None:
    video = tmp_path / "drive.mp4"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"mp4v"), VIDEO_FPS, INPUT_SIZE)
    assert writer.isOpened()
    for path in image_files(session)[:VIDEO_FRAMES]:
        writer.write(cv2.imread(str(path)))
    writer.release()
    K_file = tmp_path / "camera" / "K.json"
    K_file.parent.mkdir()
    shutil.copy(session / "intrinsics.json", K_file)

    out = tmp_path / "out"
    argv = ["--run", str(checkpoint), "--images", str(video), "--intrinsics", str(K_file)]
    assert main([*argv, "--out", str(out)]) == 0
    kitti = np.loadtxt(out / "trajectory_kitti.txt")
    assert kitti.shape == (VIDEO_FRAMES, 12)
    np.testing.assert_array_equal(kitti[0], np.eye(4)[:3].ravel())
    tum = read_trajectory(out / "trajectory_tum.txt")
    np.testing.assert_allclose(tum.timestamps, np.arange(VIDEO_FRAMES) / VIDEO_FPS)
    assert len(list((out / "depth").glob("*.png"))) == VIDEO_FRAMES
    summary = json.loads((out / "summary.json").read_text())
    assert summary["frames"] == VIDEO_FRAMES and summary["source"]["kind"] == "video"
