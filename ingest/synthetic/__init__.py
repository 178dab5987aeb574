"""A procedural street world with exact ground truth, written in the layouts we ingest.

Typical use in a test fixture::

    from ingest.synthetic import SynthConfig, make_sequence, render_sequence, write_dataset

    config = SynthConfig(num_sequences=1, num_frames=3, width=160, height=128, num_movers=0)
    sequence = make_sequence(config, 0)          # path + world of sequence 0
    frames = list(render_sequence(sequence))     # Frame(rgb, depth, dynamic) per frame
    poses, K = sequence.path.poses, sequence.camera.K
    write_dataset(config, "kitti", tmp_path)     # or kitti-raw, cityscapes, sessions, video

Conventions are those of ``models/geometry.py``: poses are ``T_world_cam`` (camera-to-world),
camera x right, y down, z forward, depth is metric z-depth (0 where the pixel sees the sky),
pixel (u, v) is the centre of column u, row v. Everything here is numpy/OpenCV only.

Modules, from data to disk: ``paths`` (KITTI and procedural camera paths), ``street`` (the
centreline), ``ground`` (the road height field), ``world`` / ``scenery`` / ``movers`` /
``build`` (the scene from a seed), ``textures``, ``camera`` (intrinsics and rays), ``terrain``
and ``raycast`` (visibility), ``shading`` and ``render`` (frames), ``sequence`` (config and
seeds), ``layouts`` (the five on-disk writers), ``dataset`` (parallel generation),
``progress``, ``job`` (the run behind ``jobs/synth.py``).
"""

from ingest.images import parse_size
from ingest.synthetic.camera import Camera, camera_for_size
from ingest.synthetic.dataset import SequenceInfo, write_dataset, write_sequence
from ingest.synthetic.layouts import LAYOUTS
from ingest.synthetic.paths import (
    CAMERA_HEIGHT_M,
    FRAME_RATE_HZ,
    KITTI_POSES_ENV,
    CameraPath,
    StopPattern,
    default_kitti_poses_dir,
    kitti_path,
    load_kitti_poses,
    moved_since_previous,
    procedural_path,
    reanchor,
)
from ingest.synthetic.progress import ProgressLine
from ingest.synthetic.render import Frame, render_frame
from ingest.synthetic.sequence import (
    PATH_SOURCES,
    SynthConfig,
    SynthSequence,
    make_path,
    make_sequence,
    render_sequence,
)
from ingest.synthetic.world import World

__all__ = [
    "CAMERA_HEIGHT_M",
    "FRAME_RATE_HZ",
    "KITTI_POSES_ENV",
    "LAYOUTS",
    "PATH_SOURCES",
    "Camera",
    "CameraPath",
    "Frame",
    "ProgressLine",
    "SequenceInfo",
    "StopPattern",
    "SynthConfig",
    "SynthSequence",
    "World",
    "camera_for_size",
    "default_kitti_poses_dir",
    "kitti_path",
    "load_kitti_poses",
    "make_path",
    "make_sequence",
    "moved_since_previous",
    "parse_size",
    "procedural_path",
    "reanchor",
    "render_frame",
    "render_sequence",
    "write_dataset",
    "write_sequence",
]
