"""Image sizes and resizing at ingest: one decode, one resize, one encode, K scaled with it.

The intrinsics rule is the one of ``models.geometry.scale_intrinsics`` (pixel-area
resampling maps pixel centres ``u -> (u + 0.5) s - 0.5``), restated here in numpy because
``ingest/`` does not import torch; ``tests/ingest/test_images.py`` checks the two agree.
"""

from __future__ import annotations

import re

import cv2
import numpy as np

_SIZE_PATTERN = re.compile(r"^\s*(\d+)\s*[xX]\s*(\d+)\s*$")


def parse_size(text: str) -> tuple[int, int]:
    """Parse ``"WxH"`` (for example ``"1242x375"``) into ``(width, height)``."""
    match = _SIZE_PATTERN.match(text)
    if match is None:
        raise ValueError(f"size must look like WIDTHxHEIGHT, for example 320x320; got {text!r}")
    width, height = int(match.group(1)), int(match.group(2))
    if width < 2 or height < 2:
        raise ValueError(f"image size must be at least 2x2 pixels, got {text!r}")
    return width, height


def scale_intrinsics_np(K: np.ndarray, scale_x: float, scale_y: float) -> np.ndarray:
    """(3, 3) intrinsics after resizing by ``(scale_x, scale_y)`` (new / old size)."""
    K = np.array(K, dtype=np.float64)
    K[0, 0] *= scale_x
    K[0, 1] *= scale_x
    K[0, 2] = (K[0, 2] + 0.5) * scale_x - 0.5
    K[1, 1] *= scale_y
    K[1, 2] = (K[1, 2] + 0.5) * scale_y - 0.5
    return K


def resize_jpeg(
    data: bytes, K: np.ndarray, size: tuple[int, int], *, quality: int
) -> tuple[bytes, np.ndarray]:
    """Decode, resize to ``size = (width, height)`` and re-encode a JPEG; scale K with it.

    Shrinking uses ``INTER_AREA`` (a box prefilter, no aliasing), enlarging ``INTER_LINEAR``;
    both follow the pixel-centre convention of ``scale_intrinsics_np``.

    Raises:
        ValueError: when the bytes do not decode as an image.
    """
    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if image is None:
        raise ValueError("JPEG bytes do not decode")
    height, width = image.shape[:2]
    new_width, new_height = size
    shrinking = new_width * new_height < width * height
    resized = cv2.resize(
        image,
        (new_width, new_height),
        interpolation=cv2.INTER_AREA if shrinking else cv2.INTER_LINEAR,
    )
    ok, encoded = cv2.imencode(".jpg", resized, [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise ValueError("could not encode the resized image")
    return encoded.tobytes(), scale_intrinsics_np(K, new_width / width, new_height / height)
