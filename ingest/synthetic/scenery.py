"""Street furniture of a world: buildings, parked and moving cars, poles, signs, trees, hedges.

Objects are placed in road coordinates (arclength s, lateral offset d) and then checked
against the distance-to-path grid, so that nothing ever stands on the driven path, also where
the path bends or returns to a street it drove before.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ingest.synthetic.ground import GroundGrid
from ingest.synthetic.street import Centreline
from ingest.synthetic.world import (
    MATERIAL_BARK,
    MATERIAL_BUILDING,
    MATERIAL_CAR_BODY,
    MATERIAL_CAR_CABIN,
    MATERIAL_FOLIAGE,
    MATERIAL_METAL,
    MATERIAL_STONE,
    BoxSet,
    EllipsoidSet,
    RoadProfile,
)

# Objects farther than this from every camera position are never placed (never visible).
PLACEMENT_RANGE_M = 270.0
CURVE_TOLERANCE_M = 1.0  # an object may sit this much closer to the path than planned
MIN_CLEARANCE_M = 1.6  # ... but never closer than this to any point of the path
SKIRT_M = 1.0  # boxes reach below the lowest ground under them: no gaps on slopes
BUILDING_LENGTH_M = (8.0, 30.0)
BUILDING_DEPTH_M = (8.0, 20.0)
BAY_WIDTH_M = (2.6, 4.0)
FLOOR_HEIGHT_M = (2.8, 3.6)
PARAPET_M = (0.3, 1.2)
CAR_LENGTH_M = (3.9, 4.8)
CAR_WIDTH_M = (1.7, 1.9)
CAR_BODY_TOP_M = (0.95, 1.1)
CAR_CABIN_M = (0.42, 0.55)
CAR_COLOURS = np.array(
    [
        [0.85, 0.85, 0.85],
        [0.08, 0.08, 0.09],
        [0.55, 0.56, 0.58],
        [0.32, 0.33, 0.35],
        [0.6, 0.08, 0.07],
        [0.1, 0.2, 0.5],
        [0.12, 0.28, 0.16],
        [0.72, 0.66, 0.5],
        [0.9, 0.75, 0.1],
        [0.35, 0.15, 0.08],
    ],
    np.float32,
)
SIGN_COLOURS = np.array(
    [[0.8, 0.1, 0.1], [0.1, 0.3, 0.8], [0.95, 0.8, 0.1], [0.9, 0.9, 0.9]], np.float32
)
CROSS_STREET_SPACING_M = 90.0
CROSS_STREET_HALF_WIDTH_M = (4.0, 6.0)
CROSS_STREET_STRAIGHTNESS_RAD = np.deg2rad(6.0)


@dataclass(frozen=True, slots=True)
class Character:
    """Per-world style choices (a suburb, a downtown, ...)."""

    floors: tuple[int, int]
    gap_chance: float
    setback_m: tuple[float, float]
    parking_occupancy: float
    tree_spacing_m: float  # 0: no street trees
    pole_spacing_m: tuple[float, float]
    hedge_chance: float
    num_facades: int


def draw_character(rng: np.random.Generator, num_facades: int) -> Character:
    """Draw the style of a world."""
    kind = rng.integers(3)
    floors = [(1, 3), (2, 5), (3, 8)][kind]
    return Character(
        floors=floors,
        gap_chance=[0.45, 0.25, 0.1][kind],
        setback_m=[(1.0, 7.0), (0.0, 4.0), (0.0, 1.5)][kind],
        parking_occupancy=rng.uniform(0.3, 0.9),
        tree_spacing_m=float(rng.choice([0.0, 9.0, 14.0])),
        pole_spacing_m=(18.0, 36.0),
        hedge_chance=[0.5, 0.25, 0.05][kind],
        num_facades=num_facades,
    )


@dataclass(slots=True)
class Placer:
    """Collects objects; knows the street, the ground and the clearance rules."""

    centreline: Centreline
    ground: GroundGrid
    camera_distance: np.ndarray  # (Hg, Wg) metres to the nearest camera position
    blocked: list[tuple[float, float]]  # s-intervals kept free (cross streets)
    sun: np.ndarray
    rows: list[dict]
    crowns: list[tuple[np.ndarray, np.ndarray, np.ndarray]]
    shadows: list[np.ndarray]
    densities: list[float]

    def frame(self, s: float, d: float) -> tuple[np.ndarray, float]:
        """World (x, z) of road coordinates and the street heading (yaw) there."""
        point, tangent, normal = self.centreline.frame_at(s)
        xz = point[[0, 2]] + d * normal
        return xz, float(np.arctan2(tangent[0], tangent[1]))

    def is_free(self, s_lo: float, s_hi: float) -> bool:
        """True when the s-interval does not touch a cross street."""
        return all(s_hi < lo or s_lo > hi for lo, hi in self.blocked)

    def footprint(
        self, xz: np.ndarray, yaw: float, hx: float, hz: float, num: int = 4
    ) -> np.ndarray:
        """(num * num, 2) sample points covering a turned rectangle (corners included)."""
        a, b = np.meshgrid(np.linspace(-1.0, 1.0, num), np.linspace(-1.0, 1.0, num))
        axis_x = np.array([np.cos(yaw), -np.sin(yaw)])
        axis_z = np.array([np.sin(yaw), np.cos(yaw)])
        return xz + (a.reshape(-1, 1) * hx) * axis_x + (b.reshape(-1, 1) * hz) * axis_z

    def clear_of_path(self, points: np.ndarray, planned: float) -> bool:
        """True when points keep the planned distance from the path (within tolerance)."""
        g = self.ground
        distance = g.lookup_nearest(g.distance, points[:, 0], points[:, 1])
        near_camera = g.lookup_nearest(self.camera_distance, points[:, 0], points[:, 1])
        required = max(MIN_CLEARANCE_M, planned - CURVE_TOLERANCE_M)
        return bool(distance.min() >= required and near_camera.min() < PLACEMENT_RANGE_M)

    def add_box(
        self,
        xz: np.ndarray,
        yaw: float,
        half_xz: tuple[float, float],
        height: float,
        *,
        base: float | None = None,
        **appearance: object,
    ) -> None:
        """Add a box standing on the ground (``base``: height of its bottom above ground)."""
        hx, hz = half_xz
        points = self.footprint(xz, yaw, hx, hz, num=3)
        ground_y = self.ground.height_at(points[:, 0], points[:, 1])
        if base is None:
            top = ground_y.min() - height
            bottom = ground_y.max() + SKIRT_M
        else:
            centre_ground = float(self.ground.height_at(xz[:1], xz[1:])[0])
            top, bottom = centre_ground - base - height, centre_ground - base
        self.rows.append(
            dict(
                centre=[xz[0], 0.5 * (top + bottom), xz[1]],
                half=[hx, 0.5 * (bottom - top), hz],
                yaw=yaw,
                **appearance,
            )
        )
        if appearance.get("cast_shadow", True):
            lift = float(ground_y.max() - top)
            self.add_shadow(points, lift, 1.0)

    def add_shadow(self, points: np.ndarray, lift: float, density: float) -> None:
        """Shadow of a prism over ``points`` of height ``lift``, cast away from the sun."""
        shift = self.sun[[0, 2]] * lift / max(-self.sun[1], 1e-3)
        self.shadows.append(np.concatenate([points, points - shift]))
        self.densities.append(density)

    def boxes(self) -> BoxSet:
        """All boxes added so far."""
        return BoxSet.from_rows(self.rows)

    def crown_set(self) -> EllipsoidSet:
        """All tree crowns added so far."""
        if not self.crowns:
            return EllipsoidSet(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3), np.float32))
        centre, radii, tint = (np.array(x) for x in zip(*self.crowns, strict=True))
        return EllipsoidSet(centre=centre, radii=radii, tint=tint.astype(np.float32))


def _appearance(
    material: int,
    *,
    style: int = 0,
    tint0: np.ndarray | None = None,
    tint1: np.ndarray | None = None,
    uv_scale: tuple[float, float] = (1.0, 1.0),
    uv_offset: tuple[float, float] = (0.0, 0.0),
    cast_shadow: bool = True,
) -> dict:
    ones = np.ones(3, np.float32)
    return {
        "material": material,
        "style": style,
        "tint0": ones if tint0 is None else tint0,
        "tint1": ones if tint1 is None else tint1,
        "uv_scale": uv_scale,
        "uv_offset": uv_offset,
        "cast_shadow": cast_shadow,
    }


def side_edge(road: RoadProfile, side: int) -> float:
    """Lateral distance from the ego path to the outer edge of the sidewalk on one side."""
    if side > 0:
        return road.right_edge + road.sidewalk_right
    return -road.left_edge + road.sidewalk_left


def place_buildings(
    placer: Placer, rng: np.random.Generator, road: RoadProfile, character: Character, side: int
) -> None:
    """A row of buildings with facades of window bays along one side of the street."""
    c = placer.centreline
    edge = side_edge(road, side)
    position = c.s[0] + rng.uniform(0.0, 10.0)
    while position < c.s[-1] - 40.0:
        length = rng.uniform(*BUILDING_LENGTH_M)
        if rng.random() < character.gap_chance:
            position += rng.uniform(4.0, 15.0)
        setback = rng.uniform(*character.setback_m)
        depth = rng.uniform(*BUILDING_DEPTH_M)
        if not placer.is_free(position - 2.0, position + length + 2.0):
            position += 5.0
            continue
        xz, yaw = placer.frame(position + 0.5 * length, side * (edge + setback + 0.5 * depth))
        points = placer.footprint(xz, yaw, 0.5 * depth, 0.5 * length, num=5)
        if not placer.clear_of_path(points, edge + setback):
            position += 4.0
            continue
        floor = rng.uniform(*FLOOR_HEIGHT_M)
        floors = rng.integers(character.floors[0], character.floors[1] + 1)
        height = floors * floor + rng.uniform(*PARAPET_M)
        wall = (rng.uniform(0.8, 1.2, 3) * rng.uniform(0.75, 1.15)).astype(np.float32)
        glass = np.full(3, rng.uniform(0.8, 1.2), np.float32)
        placer.add_box(
            xz,
            yaw,
            (0.5 * depth, 0.5 * length),
            height,
            **_appearance(
                MATERIAL_BUILDING,
                style=int(rng.integers(character.num_facades)),
                tint0=wall,
                tint1=glass,
                uv_scale=(rng.uniform(*BAY_WIDTH_M), floor),
                uv_offset=tuple(rng.uniform(0.0, 64.0, 2)),
            ),
        )
        if setback > 2.0 and rng.random() < character.hedge_chance:
            thickness = rng.uniform(0.5, 0.9)
            hedge_xz, _ = placer.frame(
                position + 0.5 * length, side * (edge + 0.4 + 0.5 * thickness)
            )
            material = MATERIAL_FOLIAGE if rng.random() < 0.6 else MATERIAL_STONE
            placer.add_box(
                hedge_xz,
                yaw,
                (0.5 * thickness, 0.5 * length - 0.5),
                rng.uniform(0.7, 1.4),
                **_appearance(material, tint0=rng.uniform(0.8, 1.2, 3).astype(np.float32)),
            )
        position += length + rng.uniform(0.0, 2.0)


def car_boxes(
    xz: np.ndarray, ground_y: float, yaw: float, dims: np.ndarray, colour: np.ndarray
) -> list[dict]:
    """Body and cabin boxes of one car on flat ground at ``ground_y``.

    Args:
        dims: (5,) length, width, body top, cabin height, cabin length fraction.
    """
    length, width, body_top, cabin_h, cabin_frac = dims
    forward = np.array([np.sin(yaw), np.cos(yaw)])
    body = dict(
        centre=[xz[0], ground_y - 0.5 * body_top + 0.025, xz[1]],
        half=[0.5 * width, 0.5 * body_top + 0.025, 0.5 * length],
        yaw=yaw,
        **_appearance(MATERIAL_CAR_BODY, tint1=colour),
    )
    cabin_xz = xz - 0.06 * length * forward
    cabin = dict(
        centre=[cabin_xz[0], ground_y - body_top - 0.5 * cabin_h, cabin_xz[1]],
        half=[0.44 * width, 0.5 * cabin_h, 0.5 * cabin_frac * length],
        yaw=yaw,
        **_appearance(MATERIAL_CAR_CABIN, tint1=colour),
    )
    return [body, cabin]


def draw_car(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Random (5,) car dimensions (see ``car_boxes``) and (3,) paint colour."""
    dims = np.array(
        [
            rng.uniform(*CAR_LENGTH_M),
            rng.uniform(*CAR_WIDTH_M),
            rng.uniform(*CAR_BODY_TOP_M),
            rng.uniform(*CAR_CABIN_M),
            rng.uniform(0.5, 0.6),
        ]
    )
    colour = CAR_COLOURS[rng.integers(len(CAR_COLOURS))] * rng.uniform(0.9, 1.1)
    return dims, colour.astype(np.float32)


def place_parked_cars(
    placer: Placer, rng: np.random.Generator, character: Character, lane_d: float
) -> None:
    """Cars parked along the curb of a parking lane centred at ``lane_d``."""
    c = placer.centreline
    position = c.s[0] + rng.uniform(0.0, 5.0)
    while position < c.s[-1] - 20.0:
        dims, colour = draw_car(rng)
        length, width = dims[0], dims[1]
        if rng.random() < character.parking_occupancy and placer.is_free(
            position - 1.0, position + length + 1.0
        ):
            xz, yaw = placer.frame(position + 0.5 * length, lane_d + rng.uniform(-0.15, 0.15))
            yaw += rng.normal(0.0, 0.02) + (np.pi if rng.random() < 0.2 else 0.0)
            points = placer.footprint(xz, yaw, 0.5 * width, 0.5 * length, num=3)
            if placer.clear_of_path(points, abs(lane_d) - 0.5 * width):
                ground_y = float(placer.ground.height_at(xz[:1], xz[1:])[0])
                for row in car_boxes(xz, ground_y, yaw, dims, colour):
                    placer.rows.append(row)
                placer.add_shadow(points, float(dims[2] + dims[3]), 0.9)
        position += length + rng.uniform(0.6, 3.0)


def place_poles(
    placer: Placer, rng: np.random.Generator, road: RoadProfile, character: Character, side: int
) -> None:
    """Street lamps (pole and arm over the road) and sign posts on the sidewalk."""
    c = placer.centreline
    edge = road.right_edge if side > 0 else -road.left_edge
    position = c.s[0] + rng.uniform(0.0, 20.0)
    tint = np.full(3, rng.uniform(0.5, 1.2), np.float32)
    while position < c.s[-1] - 20.0:
        position += rng.uniform(*character.pole_spacing_m)
        if not placer.is_free(position - 1.0, position + 1.0):
            continue
        d = side * (edge + 0.45)
        xz, yaw = placer.frame(position, d)
        if not placer.clear_of_path(placer.footprint(xz, yaw, 0.1, 0.1, num=2), edge + 0.35):
            continue
        height = rng.uniform(5.0, 8.0)
        metal = _appearance(MATERIAL_METAL, tint0=tint)
        placer.add_box(xz, yaw, (0.07, 0.07), height, **metal)
        arm_xz, _ = placer.frame(position, d - side * 0.75)
        placer.add_box(arm_xz, yaw, (0.75, 0.05), 0.1, base=height - 0.2, **metal)
        if rng.random() < 0.35:
            sign_xz, _ = placer.frame(position + 3.0, d)
            placer.add_box(sign_xz, yaw, (0.04, 0.04), 2.6, **metal)
            colour = SIGN_COLOURS[rng.integers(len(SIGN_COLOURS))]
            placer.add_box(
                sign_xz,
                yaw,
                (0.32, 0.02),
                0.6,
                base=2.0,
                **_appearance(MATERIAL_METAL, tint0=colour * 1.4, cast_shadow=False),
            )


def place_trees(
    placer: Placer, rng: np.random.Generator, road: RoadProfile, character: Character, side: int
) -> None:
    """Trees on the sidewalk: a bark trunk and an ellipsoid crown high above the road."""
    if character.tree_spacing_m <= 0:
        return
    sidewalk = road.sidewalk_right if side > 0 else road.sidewalk_left
    edge = road.right_edge if side > 0 else -road.left_edge
    c = placer.centreline
    position = c.s[0] + rng.uniform(0.0, character.tree_spacing_m)
    while position < c.s[-1] - 20.0:
        position += character.tree_spacing_m * rng.uniform(0.8, 1.25)
        if not placer.is_free(position - 3.0, position + 3.0):
            continue
        offset = edge + min(1.2, 0.5 * sidewalk)
        xz, yaw = placer.frame(position, side * offset)
        if not placer.clear_of_path(placer.footprint(xz, yaw, 0.15, 0.15, num=2), offset):
            continue
        trunk_h = rng.uniform(3.3, 4.8)
        radius = rng.uniform(1.3, 2.8)
        radius_v = rng.uniform(1.2, 2.4)
        path_distance = float(
            placer.ground.lookup_nearest(placer.ground.distance, xz[:1], xz[1:])[0]
        )
        radius = min(radius, max(0.8, path_distance - 1.0))
        placer.add_box(
            xz,
            yaw,
            (0.15, 0.15),
            trunk_h + 0.3 * radius_v,
            **_appearance(MATERIAL_BARK, tint0=rng.uniform(0.8, 1.2, 3).astype(np.float32)),
        )
        ground_y = float(placer.ground.height_at(xz[:1], xz[1:])[0])
        centre = np.array([xz[0], ground_y - trunk_h - 0.55 * radius_v, xz[1]])
        placer.crowns.append(
            (centre, np.array([radius, radius_v, radius]), rng.uniform(0.75, 1.2, 3))
        )
        angles = np.linspace(0.0, 2.0 * np.pi, 12, endpoint=False)
        ring = xz + radius * np.stack([np.cos(angles), np.sin(angles)], -1)
        placer.add_shadow(ring, trunk_h + 0.55 * radius_v, 0.6)


def choose_cross_streets(
    centreline: Centreline, rng: np.random.Generator, camera_s: np.ndarray
) -> np.ndarray:
    """(K, 2) [s_centre, half_width] of side streets on straight parts of the road."""
    c = centreline
    heading = np.unwrap(np.arctan2(c.tangent[:, 0], c.tangent[:, 1]))
    lo, hi = camera_s.min() - 150.0, camera_s.max() + 200.0
    streets = []
    position = max(c.s[0] + 40.0, lo) + rng.uniform(20.0, CROSS_STREET_SPACING_M)
    while position < min(c.s[-1] - 40.0, hi):
        window = np.abs(c.s - position) < 30.0
        if np.ptp(heading[window]) < CROSS_STREET_STRAIGHTNESS_RAD and rng.random() < 0.6:
            streets.append([position, rng.uniform(*CROSS_STREET_HALF_WIDTH_M)])
            position += CROSS_STREET_SPACING_M
        position += rng.uniform(20.0, 60.0)
    return np.array(streets, np.float64).reshape(-1, 2)
