"""Moving cars: one that drives ahead in the ego lane, oncoming ones, and cars crossing
along side streets, each given per frame and never closer to the camera than a safe margin.
"""

from __future__ import annotations

import numpy as np

from ingest.synthetic.ground import GroundGrid
from ingest.synthetic.scenery import car_boxes, draw_car
from ingest.synthetic.street import Centreline
from ingest.synthetic.world import BoxSet, RoadProfile

MOVER_CLEARANCE_M = 1.0  # margin between a moving car's body and the camera, metres


def camera_arclength(
    centreline: Centreline, ground: GroundGrid, positions: np.ndarray
) -> np.ndarray:
    """(N,) arclength s of camera positions (N, 3), projected onto their nearest sample."""
    nearest = ground.lookup_nearest(ground.nearest, positions[:, 0], positions[:, 2])
    offset = positions[:, [0, 2]] - centreline.points[nearest][:, [0, 2]]
    return centreline.s[nearest] + (offset * centreline.tangent[nearest]).sum(-1)


def _collides(camera_xz: np.ndarray, xz: np.ndarray, yaw: np.ndarray, dims: np.ndarray) -> bool:
    """True when a car footprint (plus margin) contains the camera in any frame."""
    rel = camera_xz - xz
    local_x = np.cos(yaw) * rel[:, 0] - np.sin(yaw) * rel[:, 1]
    local_z = np.sin(yaw) * rel[:, 0] + np.cos(yaw) * rel[:, 1]
    inside = (np.abs(local_x) < 0.5 * dims[1] + MOVER_CLEARANCE_M) & (
        np.abs(local_z) < 0.5 * dims[0] + MOVER_CLEARANCE_M
    )
    return bool(inside.any())


def mover_trajectory(
    kind: str,
    rng: np.random.Generator,
    centreline: Centreline,
    road: RoadProfile,
    cross_streets: np.ndarray,
    camera_s: np.ndarray,
    times: np.ndarray,
) -> tuple[np.ndarray, np.ndarray] | None:
    """(N, 2) world x, z and (N,) yaw of one moving car per frame, or None if impossible.

    Kinds: ``ahead`` drives in the ego lane at a varying gap, ``oncoming`` in the opposite
    lane, ``crossing`` along a side street in front of the camera.
    """
    if kind == "ahead":
        gap = rng.uniform(14.0, 30.0) + rng.uniform(0.0, 4.0) * np.sin(
            2.0 * np.pi * times / rng.uniform(6.0, 15.0) + rng.uniform(0.0, 2.0 * np.pi)
        )
        point, tangent, _ = centreline.frame_at(camera_s + gap)
        return point[:, [0, 2]], np.arctan2(tangent[:, 0], tangent[:, 1])
    if kind == "oncoming":
        s = camera_s[0] + rng.uniform(40.0, 160.0) - rng.uniform(7.0, 13.0) * times
        point, tangent, normal = centreline.frame_at(s)
        xz = point[:, [0, 2]] - road.lane_width * normal
        return xz, np.arctan2(-tangent[:, 0], -tangent[:, 1])
    ahead = [
        (s, hw) for s, hw in cross_streets if np.any((s - camera_s > 15.0) & (s - camera_s < 50.0))
    ]
    if not ahead:
        return None
    s_x, half_width = ahead[rng.integers(len(ahead))]
    frames = np.flatnonzero((s_x - camera_s > 15.0) & (s_x - camera_s < 50.0))
    t_cross = times[frames[rng.integers(len(frames))]]
    direction = rng.choice([-1.0, 1.0])
    speed = rng.uniform(6.0, 11.0)
    point, tangent, normal = centreline.frame_at(np.full(times.shape, s_x))
    lateral = direction * speed * (times - t_cross)
    xz = (
        point[:, [0, 2]] + lateral[:, None] * normal - direction * 0.5 * half_width * tangent
    )  # keep to the right of the side street
    heading = direction * normal
    return xz, np.arctan2(heading[:, 0], heading[:, 1])


def place_movers(
    rng: np.random.Generator,
    num_movers: int,
    centreline: Centreline,
    ground: GroundGrid,
    road: RoadProfile,
    cross_streets: np.ndarray,
    camera_positions: np.ndarray,
    times: np.ndarray,
) -> tuple[BoxSet, ...]:
    """Per-frame boxes of up to ``num_movers`` moving cars (none that would hit the camera)."""
    if num_movers <= 0:
        return ()
    camera_s = camera_arclength(centreline, ground, camera_positions)
    camera_xz = camera_positions[:, [0, 2]]
    kinds = ["ahead", "oncoming", "crossing"]
    per_frame: list[list[dict]] = [[] for _ in times]
    for index in range(num_movers):
        kind = kinds[index % 3] if index < 3 else kinds[int(rng.integers(3))]
        dims, colour = draw_car(rng)
        trajectory = mover_trajectory(kind, rng, centreline, road, cross_streets, camera_s, times)
        if trajectory is None or _collides(camera_xz, *trajectory, dims):
            continue
        xz, yaw = trajectory
        ground_y = ground.height_at(xz[:, 0], xz[:, 1])
        for k in range(len(times)):
            per_frame[k].extend(car_boxes(xz[k], float(ground_y[k]), float(yaw[k]), dims, colour))
    return tuple(BoxSet.from_rows(rows) for rows in per_frame)
