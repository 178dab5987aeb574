"""Cityscapes sequences: ``leftImg8bit_sequence/<split>/<city>/<stem>_leftImg8bit.png``.

``<stem>`` is ``<city>_<seq>_<frame>`` (6-digit sequence and frame numbers).

Conventions of the real dataset (and of ``ingest.synthetic``'s ``cityscapes`` layout):

- Sessions: one per *snippet*, a run of consecutive frame numbers of one ``<city>_<seq>``.
  Real Cityscapes ships 30-frame snippets around each annotated frame, and several snippets
  can share a ``<seq>`` with gaps between them (e.g. ``frankfurt_000000_000275..000304`` and
  ``..._000557..000586``), so a gap in the numbering starts a new session. Session name:
  ``<split>_<city>_<seq>_<first frame>``; location: the snippet's first image file.
- Timestamps: none in the layout; ``frame number / 17 Hz`` (the Cityscapes camera's rate).
- Intrinsics: ``camera/<split>/<city>/<city>_<seq>_<frame>_camera.json``, fields
  ``intrinsic.fx, fy, u0, v0`` at the stored 2048x1024. Real Cityscapes has one per annotated
  frame (the 20th of a snippet), the synthetic writer one per frame: the snippet's
  lowest-numbered camera file is used for all its frames.
- Poses: real Cityscapes has none. Optional ``poses/<split>/<city>/<city>_<seq>_poses.txt``
  (the synthetic writer's extra) holds KITTI pose lines, line k for frame number k.
- GT depth: none. Real Cityscapes disparity is stereo matching (SGM) output, not ground
  truth, so ``disparity_sequence`` is not read.
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterator
from pathlib import Path

from ingest.records import (
    REASON_BAD_INTRINSICS,
    REASON_NO_INTRINSICS,
    FrameRecord,
    SessionRef,
)
from ingest.sources.common import (
    Intrinsics,
    K_from_values,
    PlannedFrame,
    Rejection,
    SourceError,
    by_number,
    chunk_of,
    no_sessions_error,
    read_png_frames,
    read_pose_file,
    require_folder,
    subfolders,
    validated_K,
)

NAME = "cityscapes"
EXPECTED = (
    "<root>/leftImg8bit_sequence/<split>/<city>/<city>_<seq>_<frame>_leftImg8bit.png "
    "(Cityscapes sequences)"
)
IMAGES_DIR = "leftImg8bit_sequence"
CAMERA_DIR = "camera"
POSES_DIR = "poses"
IMAGE_SUFFIX = "_leftImg8bit.png"
CAMERA_SUFFIX = "_camera.json"
POSES_SUFFIX = "_poses.txt"
FRAME_RATE_HZ = 17.0  # Cityscapes: 17 Hz video from the front stereo camera
INTRINSIC_FIELDS = ("fx", "fy", "u0", "v0")
_IMAGE_NAME = re.compile(rf"^(?P<city>.+)_(?P<seq>\d+)_(?P<frame>\d+){re.escape(IMAGE_SUFFIX)}$")

# One snippet: (frame number, image path) pairs, consecutive numbers, ascending.
Snippet = list[tuple[int, Path]]


def _parse_name(name: str) -> tuple[str, int] | None:
    """(``<city>_<seq>`` prefix, frame number) of an image file name, None for other files."""
    match = _IMAGE_NAME.match(name)
    if match is None:
        return None
    return f"{match['city']}_{match['seq']}", int(match["frame"])


def snippets_in(city_folder: Path) -> dict[str, list[Snippet]]:
    """Snippets of one city folder by ``<city>_<seq>``: maximal runs of consecutive frames."""
    by_sequence: dict[str, list[tuple[int, Path]]] = {}
    for path in sorted(city_folder.glob(f"*{IMAGE_SUFFIX}")):
        parsed = _parse_name(path.name)
        if parsed is not None:
            by_sequence.setdefault(parsed[0], []).append((parsed[1], path))
    snippets: dict[str, list[Snippet]] = {}
    for sequence, frames in sorted(by_sequence.items()):
        runs: list[Snippet] = []
        for number, path in sorted(frames):
            if runs and number == runs[-1][-1][0] + 1:
                runs[-1].append((number, path))
            else:
                runs.append([(number, path)])
        snippets[sequence] = runs
    return snippets


def session_name(split: str, sequence: str, first_frame: int) -> str:
    """``<split>_<city>_<seq>_<first frame>``: unique in a root, with no path separator."""
    return f"{split}_{sequence}_{first_frame:06d}"


def list_sessions(root: str | Path) -> list[SessionRef]:
    """One session per snippet under ``leftImg8bit_sequence``, sorted by name."""
    root = require_folder(root, NAME, EXPECTED)
    refs = []
    for split in subfolders(root / IMAGES_DIR):
        for city in subfolders(split):
            for sequence, runs in snippets_in(city).items():
                refs.extend(
                    SessionRef(
                        source=NAME,
                        name=session_name(split.name, sequence, run[0][0]),
                        location=str(run[0][1]),
                    )
                    for run in runs
                )
    if not refs:
        raise no_sessions_error(root, NAME, EXPECTED)
    return sorted(refs, key=lambda ref: ref.name)


def snippet_of(first_image: Path) -> tuple[str, Snippet]:
    """``<city>_<seq>`` and the snippet that starts at ``first_image`` (a session's location)."""
    parsed = _parse_name(first_image.name)
    if parsed is None:
        raise SourceError(f"{first_image}: not a Cityscapes image name ({EXPECTED})")
    sequence, first = parsed
    for run in snippets_in(first_image.parent).get(sequence, []):
        if run[0][0] == first:
            return sequence, run
    raise SourceError(f"{first_image}: no snippet starts here (files moved since listing?)")


def read_camera_json(path: Path) -> Intrinsics:
    """Intrinsics of a Cityscapes ``camera.json`` (``intrinsic.fx, fy, u0, v0``)."""
    try:
        intrinsic = json.loads(path.read_text(encoding="utf-8"))["intrinsic"]
        fx, fy, cx, cy = (float(intrinsic[field]) for field in INTRINSIC_FIELDS)
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise Rejection(REASON_BAD_INTRINSICS, f"{path}: unreadable: {error}") from None
    except (KeyError, TypeError, ValueError):
        raise Rejection(
            REASON_BAD_INTRINSICS,
            f"{path}: needs numbers intrinsic.{', '.join(INTRINSIC_FIELDS)}",
        ) from None
    K = validated_K(K_from_values(fx, fy, cx, cy), str(path))
    return Intrinsics(K=K, source_file=str(path))


def snippet_intrinsics(snippet: Snippet, camera_folder: Path) -> Intrinsics:
    """K of the snippet's lowest-numbered frame that has a camera file."""
    for _, image in snippet:
        path = camera_folder / (image.name.removesuffix(IMAGE_SUFFIX) + CAMERA_SUFFIX)
        if path.is_file():
            return read_camera_json(path)
    first, last = snippet[0][1].name, snippet[-1][1].name
    raise Rejection(
        REASON_NO_INTRINSICS,
        f"{camera_folder}: no {CAMERA_SUFFIX} for any frame from {first} to {last}",
    )


def read_session(ref: SessionRef, *, jpeg_quality: int) -> Iterator[FrameRecord]:
    """The snippet's frames in frame order: PNGs encoded once as JPEG, K from camera.json."""
    first_image = Path(ref.location)
    sequence, snippet = snippet_of(first_image)
    city_folder, split_folder = first_image.parent, first_image.parent.parent
    root = split_folder.parent.parent
    relative = Path(split_folder.name) / city_folder.name
    try:
        camera: Intrinsics | Rejection = snippet_intrinsics(snippet, root / CAMERA_DIR / relative)
    except Rejection as rejection:
        camera = rejection
    poses = read_pose_file(root / POSES_DIR / relative / f"{sequence}{POSES_SUFFIX}")
    planned = [
        PlannedFrame(path=path, timestamp_s=number / FRAME_RATE_HZ, pose=by_number(poses, number))
        for number, path in chunk_of(snippet, ref)
    ]
    return read_png_frames(planned, ref, intrinsics=camera, jpeg_quality=jpeg_quality)


def count_frames(ref: SessionRef) -> int:
    """Frames of the snippet (its image files), without reading them."""
    return len(snippet_of(Path(ref.location))[1])
