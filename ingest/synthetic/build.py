"""Assemble the world of one sequence from its camera path and a seed.

Independent random streams drive the street layout, the textures, the light and the moving
objects, so switching moving objects off (a static world) leaves everything else unchanged.
"""

from __future__ import annotations

import cv2
import numpy as np

from ingest.synthetic import textures
from ingest.synthetic.ground import GroundGrid, build_ground, with_shadows
from ingest.synthetic.movers import camera_arclength, place_movers
from ingest.synthetic.paths import CameraPath
from ingest.synthetic.scenery import (
    Placer,
    choose_cross_streets,
    draw_character,
    place_buildings,
    place_parked_cars,
    place_poles,
    place_trees,
)
from ingest.synthetic.street import build_centreline
from ingest.synthetic.world import Lighting, Materials, RoadProfile, World

LANE_WIDTH_M = (3.0, 3.6)
PARKING_LANE_M = 2.2
SHOULDER_M = 0.4  # asphalt between the outer line and the curb when there is no parking
SIDEWALK_M = (2.0, 4.5)
DASH_PATTERNS_M = ((12.0, 4.0), (9.0, 3.0), (6.0, 3.0))  # (period, dash length)
NUM_FACADE_STYLES = 4
SUN_ELEVATION_DEG = (20.0, 60.0)
# Metres per level-0 texel of the tiling textures.
TEXEL_M = {
    "asphalt": 0.01,
    "pavers": 0.0125,
    "verge": 0.02,
    "stone": 0.01,
    "metal": 0.004,
    "bark": 0.006,
    "foliage": 0.012,
    "macro": 0.5,
}


def draw_road(rng: np.random.Generator) -> RoadProfile:
    """Cross-section of a street: ego lane at d = 0, oncoming lane(s) on the left."""
    lane = rng.uniform(*LANE_WIDTH_M)
    lanes_left = 1 if rng.random() < 0.7 else 2
    park_right, park_left = rng.random() < 0.7, rng.random() < 0.4
    right_edge = 0.5 * lane + (PARKING_LANE_M if park_right else SHOULDER_M)
    outer_left = -0.5 * lane - lanes_left * lane
    left_edge = outer_left - (PARKING_LANE_M if park_left else SHOULDER_M)
    solid = (
        0.5 * lane + 0.1 if park_right else right_edge - 0.25,
        outer_left - 0.1 if park_left else left_edge + 0.25,
    )
    dashed = tuple(-0.5 * lane - k * lane for k in range(lanes_left))
    period, length = DASH_PATTERNS_M[rng.integers(len(DASH_PATTERNS_M))]
    parking = ((0.5 * lane + 0.5 * PARKING_LANE_M,) if park_right else ()) + (
        (outer_left - 0.5 * PARKING_LANE_M,) if park_left else ()
    )
    return RoadProfile(
        lane_width=lane,
        left_edge=left_edge,
        right_edge=right_edge,
        sidewalk_left=rng.uniform(*SIDEWALK_M),
        sidewalk_right=rng.uniform(*SIDEWALK_M),
        solid_lines=solid,
        dashed_lines=dashed,
        parking_lanes=parking,
        dash_period=period,
        dash_length=length,
        verge_is_grass=bool(rng.random() < 0.5),
    )


def draw_lighting(rng: np.random.Generator) -> Lighting:
    """Sun position, light levels, sky colours and exposure drift of a world."""
    elevation = np.deg2rad(rng.uniform(*SUN_ELEVATION_DEG))
    azimuth = rng.uniform(0.0, 2.0 * np.pi)
    sun = np.array(
        [
            np.cos(elevation) * np.sin(azimuth),
            -np.sin(elevation),
            np.cos(elevation) * np.cos(azimuth),
        ]
    )
    zenith = (np.array([0.32, 0.48, 0.78]) * rng.uniform(0.85, 1.1, 3)).astype(np.float32)
    horizon = (np.array([0.72, 0.78, 0.84]) * rng.uniform(0.9, 1.05, 3)).astype(np.float32)
    return Lighting(
        sun=sun,
        sun_intensity=rng.uniform(0.55, 0.75),
        ambient=rng.uniform(0.35, 0.5),
        zenith=zenith,
        horizon=horizon,
        sun_glow=rng.uniform(0.1, 0.3),
        exposure=rng.uniform(0.95, 1.1),
        exposure_swing=rng.uniform(0.01, 0.03),
        exposure_period_s=rng.uniform(8.0, 25.0),
        exposure_phase=rng.uniform(0.0, 2.0 * np.pi),
        flicker=0.002,
    )


def draw_materials(rng: np.random.Generator, verge_is_grass: bool) -> Materials:
    """All textures of a world, drawn from its seed."""
    mip = textures.build_mip
    return Materials(
        asphalt=mip(textures.asphalt(rng)),
        pavers=mip(textures.pavers(rng)),
        verge=mip(textures.grass(rng) if verge_is_grass else textures.pavers(rng)),
        facades=tuple(mip(textures.facade(rng)) for _ in range(NUM_FACADE_STYLES)),
        car_side=mip(textures.car_side(rng), wrap=False),
        car_end=mip(textures.car_end(rng), wrap=False),
        cabin=mip(textures.cabin(rng), wrap=False),
        metal=mip(textures.streaks(rng, (0.5, 0.52, 0.55), 0.15)),
        bark=mip(textures.streaks(rng, (0.3, 0.22, 0.15), 0.35)),
        foliage=mip(textures.foliage(rng)),
        stone=mip(textures.streaks(rng, (0.6, 0.58, 0.55), 0.12, size=256)),
        clouds=mip(textures.clouds(rng)),
        macro=mip(textures.macro(rng)),
        texel_m=dict(TEXEL_M),
    )


def _camera_distance(ground: GroundGrid, positions: np.ndarray) -> np.ndarray:
    """(Hg, Wg) metres from each cell to the nearest camera position."""
    seeds = np.full(ground.height.shape, 255, np.uint8)
    cols, rows = ground.cell_coords(positions[:, 0], positions[:, 2])
    seeds[np.rint(rows).astype(int), np.rint(cols).astype(int)] = 0
    return cv2.distanceTransform(seeds, cv2.DIST_L2, 5) * np.float32(ground.res)


def build_world(
    path: CameraPath, seed: int | np.random.SeedSequence, *, num_movers: int = 3
) -> World:
    """Build the street world around a camera path.

    Args:
        path: the sequence's camera path (its layout points shape the street).
        seed: world seed; layout, textures, light and moving objects come from it.
        num_movers: moving cars to try to place (0: fully static world).

    Returns:
        A world whose static geometry is the same for every frame of the path.
    """
    seq = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(seed)
    layout_rng, texture_rng, light_rng, mover_rng = (np.random.default_rng(s) for s in seq.spawn(4))
    centreline = build_centreline(path)
    ground = build_ground(centreline, path.poses[:, :3, 3])
    road = draw_road(layout_rng)
    lighting = draw_lighting(light_rng)
    materials = draw_materials(texture_rng, road.verge_is_grass)
    character = draw_character(layout_rng, NUM_FACADE_STYLES)
    positions = path.poses[:, :3, 3]
    camera_s = camera_arclength(centreline, ground, positions)
    cross_streets = choose_cross_streets(centreline, layout_rng, camera_s)
    placer = Placer(
        centreline=centreline,
        ground=ground,
        camera_distance=_camera_distance(ground, positions),
        blocked=[(s - h, s + h) for s, h in cross_streets],
        sun=lighting.sun,
        rows=[],
        crowns=[],
        shadows=[],
        densities=[],
    )
    for side in (1, -1):
        place_buildings(placer, layout_rng, road, character, side)
        for lane_d in (d for d in road.parking_lanes if np.sign(d) == side):
            place_parked_cars(placer, layout_rng, character, lane_d)
        place_poles(placer, layout_rng, road, character, side)
        place_trees(placer, layout_rng, road, character, side)
    ground = with_shadows(ground, placer.shadows, placer.densities)
    movers = place_movers(
        mover_rng, num_movers, centreline, ground, road, cross_streets, positions, path.times_s
    )
    return World(
        centreline=centreline,
        ground=ground,
        road=road,
        cross_streets=cross_streets,
        boxes=placer.boxes(),
        crowns=placer.crown_set(),
        movers=movers,
        lighting=lighting,
        materials=materials,
    )
