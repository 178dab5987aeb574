"""Resize at ingest keeps image and intrinsics consistent (and agrees with models/)."""

from __future__ import annotations

import cv2
import numpy as np
import torch

from ingest.images import resize_jpeg, scale_intrinsics_np
from models.geometry import scale_intrinsics


def test_numpy_rule_agrees_with_the_torch_geometry() -> None:
    K = np.array([[718.856, 0.0, 607.1928], [0.0, 718.856, 185.2157], [0.0, 0.0, 1.0]])
    for sx, sy in ((320 / 1241, 320 / 376), (2.0, 0.5)):
        expected = scale_intrinsics(torch.from_numpy(K)[None], sx, sy)[0].numpy()
        np.testing.assert_allclose(scale_intrinsics_np(K, sx, sy), expected, rtol=0, atol=1e-12)


def test_resized_jpeg_keeps_a_projected_point_on_its_blob() -> None:
    # A bright blob at a point's projection must sit at that point's projection under the
    # scaled intrinsics after resize + re-encode (centroid oracle, to ~0.1 px after JPEG).
    H, W = 240, 400
    K = np.array([[300.0, 0, 199.5], [0, 310.0, 119.5], [0, 0, 1]])
    point = np.array([1.2, -0.4, 6.0])
    u, v = (K @ point)[:2] / point[2]
    ys, xs = np.mgrid[0:H, 0:W]
    blob = np.exp(-((xs - u) ** 2 + (ys - v) ** 2) / (2 * 8.0**2))
    image = np.repeat((40 + 200 * blob)[..., None], 3, axis=2).astype(np.uint8)
    data = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 95])[1].tobytes()
    resized, K_new = resize_jpeg(data, K, (160, 120), quality=95)
    small = cv2.imdecode(np.frombuffer(resized, np.uint8), cv2.IMREAD_GRAYSCALE).astype(float)
    assert small.shape == (120, 160)
    weights = np.clip(small - 40, 0, None)
    yy, xx = np.mgrid[0:120, 0:160]
    cu, cv = (weights * xx).sum() / weights.sum(), (weights * yy).sum() / weights.sum()
    eu, ev = (K_new @ point)[:2] / point[2]
    assert abs(cu - eu) < 0.15 and abs(cv - ev) < 0.15
