"""The static street world of one sequence, built around its camera path from a seed.

World frame: the first camera's frame (x right, y down, z forward; see ``paths.py``). The road
surface is a smooth height field ``y = h(x, z)`` that follows the path 1.65 m below the
camera. Every grid cell knows its nearest centreline sample, which gives road coordinates
``(s, d)``: arclength along the street and signed lateral offset from the ego path (+d to the
right). Lane markings, curbs and sidewalks are drawn in ``(s, d)``.

Objects are vertical boxes (buildings, cars, poles, trunks, hedges) turned about y to follow
the street, and ellipsoids (tree crowns). Moving cars are given per frame. All geometry is
fixed once built, so any two frames of a sequence see one consistent world.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ingest.synthetic import textures
from ingest.synthetic.ground import GroundGrid
from ingest.synthetic.street import Centreline

# Box materials (``BoxSet.material``).
MATERIAL_BUILDING = 0
MATERIAL_CAR_BODY = 1
MATERIAL_CAR_CABIN = 2
MATERIAL_METAL = 3
MATERIAL_BARK = 4
MATERIAL_FOLIAGE = 5
MATERIAL_STONE = 6


@dataclass(frozen=True, slots=True)
class RoadProfile:
    """Cross-section of the street in lateral offset d from the ego path (+d right), metres.

    Attributes:
        lane_width: width of one lane; the ego lane is centred on d = 0.
        left_edge, right_edge: curbs (left_edge < 0 < right_edge).
        sidewalk_left, sidewalk_right: sidewalk widths beyond the curbs.
        solid_lines, dashed_lines: d of the centres of painted lines.
        parking_lanes: d of the centres of parking lanes along the curbs.
        dash_period, dash_length: dash pattern along s.
        verge_is_grass: whether the ground beyond the sidewalks is grass or paving.
    """

    lane_width: float
    left_edge: float
    right_edge: float
    sidewalk_left: float
    sidewalk_right: float
    solid_lines: tuple[float, ...]
    dashed_lines: tuple[float, ...]
    parking_lanes: tuple[float, ...]
    dash_period: float
    dash_length: float
    verge_is_grass: bool


@dataclass(frozen=True, slots=True)
class BoxSet:
    """N boxes turned by ``yaw`` about the world y axis (local z along ``(sin yaw, cos yaw)``).

    Attributes:
        centre: (N, 3) world centre; half: (N, 3) half extents along local x, y, z.
        yaw: (N,) radians; material: (N,) int (``MATERIAL_*``); style: (N,) int texture
            variant; tint0 / tint1: (N, 3) colour of the alpha = 0 / alpha = 1 texture parts;
            uv_scale: (N, 2) metres per texture tile (u, v); uv_offset: (N, 2) tile offset.
    """

    centre: np.ndarray
    half: np.ndarray
    yaw: np.ndarray
    material: np.ndarray
    style: np.ndarray
    tint0: np.ndarray
    tint1: np.ndarray
    uv_scale: np.ndarray
    uv_offset: np.ndarray

    def __len__(self) -> int:
        return int(self.centre.shape[0])

    @staticmethod
    def concat(parts: list[BoxSet]) -> BoxSet:
        """Concatenate box sets in order."""
        names = BoxSet.__slots__
        return BoxSet(**{n: np.concatenate([getattr(p, n) for p in parts]) for n in names})

    @staticmethod
    def empty() -> BoxSet:
        """A set without boxes."""
        return BoxSet.from_rows([])

    @staticmethod
    def from_rows(rows: list[dict]) -> BoxSet:
        """Build from dicts with the field names as keys (other keys are ignored)."""

        def column(name: str, width: int, dtype: type) -> np.ndarray:
            values = [np.asarray(r[name], dtype) for r in rows]
            shape = (len(rows), width) if width else (len(rows),)
            return np.array(values, dtype).reshape(shape)

        return BoxSet(
            centre=column("centre", 3, np.float64),
            half=column("half", 3, np.float64),
            yaw=column("yaw", 0, np.float64),
            material=column("material", 0, np.int64),
            style=column("style", 0, np.int64),
            tint0=column("tint0", 3, np.float32),
            tint1=column("tint1", 3, np.float32),
            uv_scale=column("uv_scale", 2, np.float64),
            uv_offset=column("uv_offset", 2, np.float64),
        )


@dataclass(frozen=True, slots=True)
class EllipsoidSet:
    """N axis-aligned ellipsoids (tree crowns).

    Attributes:
        centre: (N, 3); radii: (N, 3) semi-axes along world x, y, z; tint: (N, 3).
    """

    centre: np.ndarray
    radii: np.ndarray
    tint: np.ndarray

    def __len__(self) -> int:
        return int(self.centre.shape[0])


@dataclass(frozen=True, slots=True)
class Lighting:
    """Sun, sky and exposure of a world.

    Attributes:
        sun: (3,) unit vector towards the sun (y < 0: above the horizon).
        sun_intensity, ambient: Lambertian direct and ambient light.
        zenith, horizon: (3,) sky colours; sun_glow: strength of the halo around the sun.
        exposure, exposure_swing, exposure_period_s, exposure_phase: slow auto-exposure drift
            ``exposure * (1 + swing * sin(2 pi t / period + phase))``.
        flicker: per-frame random relative exposure jitter (standard deviation).
    """

    sun: np.ndarray
    sun_intensity: float
    ambient: float
    zenith: np.ndarray
    horizon: np.ndarray
    sun_glow: float
    exposure: float
    exposure_swing: float
    exposure_period_s: float
    exposure_phase: float
    flicker: float


@dataclass(frozen=True, slots=True)
class Materials:
    """The textures of one world (RGBA mip pyramids) and their scale in metres per texel."""

    asphalt: textures.MipTexture
    pavers: textures.MipTexture
    verge: textures.MipTexture
    facades: tuple[textures.MipTexture, ...]
    car_side: textures.MipTexture
    car_end: textures.MipTexture
    cabin: textures.MipTexture
    metal: textures.MipTexture
    bark: textures.MipTexture
    foliage: textures.MipTexture
    stone: textures.MipTexture
    clouds: textures.MipTexture
    macro: textures.MipTexture
    texel_m: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class World:
    """Everything needed to render any frame of one sequence.

    Attributes:
        centreline, ground, road: the street.
        cross_streets: (K, 2) [s_centre, half_width] of side streets crossing the road.
        boxes, crowns: static objects.
        movers: per frame k, the boxes of the moving objects (empty tuple: static world).
        lighting, materials: appearance.
    """

    centreline: Centreline
    ground: GroundGrid
    road: RoadProfile
    cross_streets: np.ndarray
    boxes: BoxSet
    crowns: EllipsoidSet
    movers: tuple[BoxSet, ...]
    lighting: Lighting
    materials: Materials

    def dynamic_boxes(self, frame: int) -> BoxSet:
        """Boxes of the moving objects at frame ``frame`` (empty for a static world)."""
        if not self.movers:
            return BoxSet.empty()
        return self.movers[frame]
