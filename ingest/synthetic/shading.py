"""Surface shading: albedo from prefiltered textures and painted lines, then Lambertian light.

Colours depend on the surface point alone (no view-dependent terms), apart from the prefilter
width, so the same point looks the same from every frame: exactly what photometric
self-supervision assumes. Textures are sampled with mip pyramids (``textures.sample``) and
painted lines are box-filtered analytically, both at the pixel's footprint on the surface.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ingest.synthetic import textures
from ingest.synthetic.camera import Rays
from ingest.synthetic.world import (
    MATERIAL_BARK,
    MATERIAL_BUILDING,
    MATERIAL_CAR_BODY,
    MATERIAL_CAR_CABIN,
    MATERIAL_FOLIAGE,
    MATERIAL_METAL,
    MATERIAL_STONE,
    BoxSet,
    World,
)

MIN_INCIDENCE_COS = 0.03  # caps the footprint of grazing views
# Prefilter width relative to the pixel footprint: slightly wider than one pixel trades a
# little sharpness for no shimmer and accurate bilinear resampling in the warp tests.
MIP_BIAS = 1.25
MARKING_WIDTH_M = 0.14
MARKING_ALBEDO = np.array([0.85, 0.85, 0.82], np.float32)
CURB_WIDTH_M = 0.22
CURB_TINT = np.float32(1.25)
ZEBRA_PERIOD_M = 1.0
ZEBRA_DEPTH_M = 3.0
SHADOW_STRENGTH = 0.8
MACRO_CONTRAST = 0.18
PAINT_ALBEDO = np.float32(0.8)
FOLIAGE_TRANSLUCENCY = 0.25
CLOUD_HEIGHT_M = 1000.0
CLOUD_TEXEL_M = 12.0
CLOUD_HORIZON_FADE = 0.08  # sine of the elevation below which clouds fade into haze
SUN_GLOW_POWER = 48.0
WINDOW_TINT = (0.55, 1.45)
# Texture jobs of box pixels, after the facade styles (job = style for facades).
JOB_METAL, JOB_BARK, JOB_FOLIAGE, JOB_STONE, JOB_CAR_SIDE, JOB_CAR_END, JOB_CABIN, JOB_PAINT = (
    range(8)
)
NUM_JOBS = 8
HASH_BUCKETS = 1024


def coverage(
    x: np.ndarray, lo: float | np.ndarray, hi: float | np.ndarray, width: np.ndarray
) -> np.ndarray:
    """Fraction of the box filter ``[x - width/2, x + width/2]`` inside ``[lo, hi]``."""
    half = 0.5 * width
    return np.clip((np.minimum(hi, x + half) - np.maximum(lo, x - half)) / width, 0.0, 1.0)


def periodic_coverage(x: np.ndarray, period: float, length: float, width: np.ndarray) -> np.ndarray:
    """Box-filtered coverage of dashes ``[k P, k P + L]``; the mean L/P for wide filters."""
    phase = np.mod(x, period)
    near = sum(coverage(phase, k * period, k * period + length, width) for k in (-1, 0, 1))
    blend = np.clip((width - 0.5 * period) / (0.5 * period), 0.0, 1.0)
    return near * (1.0 - blend) + (length / period) * blend


def _hash01(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Deterministic integer hash of cell indices to [0, 1)."""
    h = (
        (a.astype(np.int64) * 73856093)
        ^ (b.astype(np.int64) * 19349663)
        ^ (c.astype(np.int64) * 83492791)
    )
    return (np.abs(h) % HASH_BUCKETS).astype(np.float32) / HASH_BUCKETS


@dataclass(frozen=True, slots=True)
class Surface:
    """Shading inputs of N hit points, one contiguous (N,) array per component.

    Attributes:
        t: z-depth; x, y, z: world position; dx, dy, dz: unnormalised world ray direction
        (camera z = 1); ray_norm: its length; footprint_m: pixel size across the ray there.
    """

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    z: np.ndarray
    dx: np.ndarray
    dy: np.ndarray
    dz: np.ndarray
    ray_norm: np.ndarray
    footprint_m: np.ndarray


def surface_of(rays: Rays, depth: np.ndarray, flat: np.ndarray, focal: float) -> Surface:
    """Shading inputs of the pixels ``flat`` (flat indices) hit at z-depth ``depth``."""
    t = depth.ravel()[flat]
    dx, dy, dz = rays.dx.ravel()[flat], rays.dy.ravel()[flat], rays.dz.ravel()[flat]
    o = rays.origin
    return Surface(
        t=t,
        x=o[0] + t * dx,
        y=o[1] + t * dy,
        z=o[2] + t * dz,
        dx=dx,
        dy=dy,
        dz=dz,
        ray_norm=np.sqrt(dx * dx + dy * dy + dz * dz),
        footprint_m=t / focal,
    )


def _incidence(surface: Surface, nx: np.ndarray, ny: np.ndarray, nz: np.ndarray) -> np.ndarray:
    """|cos| of the angle between ray and unit normal, floored at grazing views."""
    cos = np.abs(nx * surface.dx + ny * surface.dy + nz * surface.dz) / surface.ray_norm
    return np.maximum(cos, MIN_INCIDENCE_COS)


def _lambert(
    world: World,
    nx: np.ndarray,
    ny: np.ndarray,
    nz: np.ndarray,
    shadow: np.ndarray | float,
    translucency: float = 0.0,
) -> np.ndarray:
    """(N, 1) light: ambient from the sky dome plus the (shadowed) sun, for unit normals."""
    light = world.lighting
    sun = light.sun
    sky_view = 0.8 - 0.2 * ny  # faces up (y < 0) see more sky
    direct = np.maximum(nx * sun[0] + ny * sun[1] + nz * sun[2], 0.0) + translucency
    lit = light.ambient * sky_view + light.sun_intensity * direct * (
        1.0 - SHADOW_STRENGTH * np.asarray(shadow)
    )
    return lit.astype(np.float32)[:, None]


def _macro(world: World, u_m: np.ndarray, v_m: np.ndarray, footprint_m: np.ndarray) -> np.ndarray:
    """(N, 1) large-scale brightness variation (dirt, wear) at surface coordinates in metres."""
    texel = world.materials.texel_m["macro"]
    field = textures.sample(world.materials.macro, u_m / texel, v_m / texel, footprint_m / texel)
    return (1.0 + MACRO_CONTRAST * field[:, :1]).astype(np.float32)


def _ground_layers(
    world: World, s: np.ndarray, d: np.ndarray, fp_s: np.ndarray, fp_d: np.ndarray
) -> tuple[list[np.ndarray], np.ndarray]:
    """Antialiased (N,) weights of road, curb, sidewalk and verge, and paint coverage (N,)."""
    road = world.road
    on_road = coverage(d, road.left_edge, road.right_edge, fp_d)
    cross = np.zeros_like(d)
    zebra = np.zeros_like(d)
    for s_x, half in world.cross_streets:
        near = np.flatnonzero(np.abs(s - s_x) < half + ZEBRA_DEPTH_M + 1.0 + fp_s)
        if not near.size:
            continue
        cross[near] = np.maximum(cross[near], coverage(s[near], s_x - half, s_x + half, fp_s[near]))
        zebra[near] = np.maximum(
            zebra[near],
            coverage(s[near], s_x - half - ZEBRA_DEPTH_M - 0.5, s_x - half - 0.5, fp_s[near]),
        )
    rest = (1.0 - on_road) * (1.0 - cross)
    curb = rest * (
        coverage(d, road.right_edge, road.right_edge + CURB_WIDTH_M, fp_d)
        + coverage(d, road.left_edge - CURB_WIDTH_M, road.left_edge, fp_d)
    )
    side = rest * (
        coverage(d, road.right_edge + CURB_WIDTH_M, road.right_edge + road.sidewalk_right, fp_d)
        + coverage(d, road.left_edge - road.sidewalk_left, road.left_edge - CURB_WIDTH_M, fp_d)
    )
    verge = np.clip(rest - curb - side, 0.0, 1.0)
    half_line = 0.5 * MARKING_WIDTH_M
    paint = sum(coverage(d, m - half_line, m + half_line, fp_d) for m in road.solid_lines)
    dashes = periodic_coverage(s, road.dash_period, road.dash_length, fp_s)
    for m in road.dashed_lines:
        paint = paint + coverage(d, m - half_line, m + half_line, fp_d) * dashes
    if world.cross_streets.size:
        paint = paint + zebra * periodic_coverage(d, ZEBRA_PERIOD_M, 0.5 * ZEBRA_PERIOD_M, fp_d)
    paint = np.clip(paint, 0.0, 1.0) * on_road
    return [on_road + (1.0 - on_road) * cross, curb, side, verge], paint


def shade_ground(world: World, surface: Surface) -> np.ndarray:
    """(N, 3) lit colour of road, curbs, sidewalks and verges."""
    g, c, mats = world.ground, world.centreline, world.materials
    x, z = surface.x, surface.z
    nearest = g.lookup_nearest(g.nearest, x, z)
    rel_x, rel_z = x - c.points[nearest, 0], z - c.points[nearest, 2]
    tx, tz = c.tangent[nearest, 0], c.tangent[nearest, 1]
    s = c.s[nearest] + rel_x * tx + rel_z * tz
    d = rel_x * tz - rel_z * tx  # along the right-hand normal (tz, -tx)
    stencil = g.weights(x, z)
    _, hx, hz = g.interpolate(g.height, stencil, gradient=True)
    inv = 1.0 / np.sqrt(hx * hx + hz * hz + 1.0)
    nx, ny, nz = hx * inv, -inv, hz * inv
    lateral = surface.footprint_m
    along = lateral / _incidence(surface, nx, ny, nz)  # foreshortened along the ray
    inv_g = 1.0 / np.maximum(np.sqrt(surface.dx * surface.dx + surface.dz * surface.dz), 1e-12)
    gs = (surface.dx * tx + surface.dz * tz) * inv_g  # ray direction in (s, d)
    gd = (surface.dx * tz - surface.dz * tx) * inv_g
    fp_s = np.sqrt((along * gs) ** 2 + (lateral * gd) ** 2)
    fp_d = np.sqrt((along * gd) ** 2 + (lateral * gs) ** 2)
    mip_fp = np.sqrt(lateral * along) * MIP_BIAS
    weights, paint = _ground_layers(world, s, d, fp_s, fp_d)
    albedo = np.zeros((d.shape[0], 3), np.float32)
    layers = (
        (mats.asphalt, "asphalt", 1.0),
        (mats.stone, "stone", CURB_TINT),
        (mats.pavers, "pavers", 1.0),
        (mats.verge, "verge", 1.0),
    )
    for weight, (texture, name, tint) in zip(weights, layers, strict=True):
        sel = np.flatnonzero(weight > 1e-4)
        if sel.size:
            texel = mats.texel_m[name]
            rgba = textures.sample(texture, s[sel] / texel, d[sel] / texel, mip_fp[sel] / texel)
            albedo[sel] += (weight[sel] * tint).astype(np.float32)[:, None] * rgba[:, :3]
    paint = paint.astype(np.float32)[:, None]
    albedo = albedo * (1.0 - paint) + MARKING_ALBEDO * paint
    albedo *= _macro(world, x, z, mip_fp)
    shadow = g.interpolate(g.shadow, stencil)[0]
    return albedo * _lambert(world, nx, ny, nz, shadow)


@dataclass(frozen=True, slots=True)
class BoxFaces:
    """Where N rays hit their boxes.

    Attributes:
        axis: (N,) local axis of the face normal (0 x, 1 y, 2 z).
        nx, ny, nz: (N,) world unit normal.
        u, v: (N,) metres from the face corner; v runs down from the top on vertical faces.
        size_u, size_v: (N,) face size in metres.
    """

    axis: np.ndarray
    nx: np.ndarray
    ny: np.ndarray
    nz: np.ndarray
    u: np.ndarray
    v: np.ndarray
    size_u: np.ndarray
    size_v: np.ndarray


def _box_faces(boxes: BoxSet, index: np.ndarray, surface: Surface) -> BoxFaces:
    """Face, normal and face coordinates of the hit points on their boxes.

    Per-box quantities are gathered from contiguous per-box columns; once relative to the box
    centre, coordinates are small and float32 is exact enough (and half the memory traffic).
    """
    f32 = np.float32
    cos_box, sin_box = np.cos(boxes.yaw).astype(f32), np.sin(boxes.yaw).astype(f32)
    cos, sin = cos_box[index], sin_box[index]
    hx, hy, hz = (np.ascontiguousarray(boxes.half[:, k], f32)[index] for k in range(3))
    rx = (surface.x - boxes.centre[:, 0][index]).astype(f32)
    ry = (surface.y - boxes.centre[:, 1][index]).astype(f32)
    rz = (surface.z - boxes.centre[:, 2][index]).astype(f32)
    lx, lz = cos * rx - sin * rz, sin * rx + cos * rz
    gap_x = np.abs(np.abs(lx) - hx)
    gap_y = np.abs(np.abs(ry) - hy)
    gap_z = np.abs(np.abs(lz) - hz)
    on_x = (gap_x <= gap_y) & (gap_x <= gap_z)
    on_y = ~on_x & (gap_y <= gap_z)
    on_z = ~on_x & ~on_y
    axis = on_y.astype(np.int8) + 2 * on_z.astype(np.int8)
    sign = np.sign(np.where(on_x, lx, np.where(on_y, ry, lz)))
    # Local axes in the world: x_l = (cos, 0, -sin), y_l = (0, 1, 0), z_l = (sin, 0, cos).
    nx = sign * np.where(on_x, cos, np.where(on_z, sin, f32(0.0)))
    nz = sign * np.where(on_x, -sin, np.where(on_z, cos, f32(0.0)))
    ny = np.where(on_y, sign, f32(0.0))
    u = np.where(on_x, lz + hz, lx + hx)
    v = np.where(on_y, lz + hz, ry + hy)
    size_u = f32(2.0) * np.where(on_x, hz, hx)
    size_v = f32(2.0) * np.where(on_y, hz, hy)
    return BoxFaces(axis=axis, nx=nx, ny=ny, nz=nz, u=u, v=v, size_u=size_u, size_v=size_v)


def _box_jobs(world: World, boxes: BoxSet, index: np.ndarray, faces: BoxFaces) -> np.ndarray:
    """(N,) uint8 texture job of each box pixel (see ``_shade_boxes``)."""
    num_facades = len(world.materials.facades)
    material, style = boxes.material[index], boxes.style[index]
    vertical = faces.axis != 1
    job = np.full(index.shape, num_facades + JOB_PAINT, np.uint8)  # car roofs: plain paint
    tiled = {
        MATERIAL_METAL: JOB_METAL,
        MATERIAL_BARK: JOB_BARK,
        MATERIAL_FOLIAGE: JOB_FOLIAGE,
        MATERIAL_STONE: JOB_STONE,
    }
    for mat, code in tiled.items():
        job[material == mat] = num_facades + code
    building = material == MATERIAL_BUILDING
    job[building & ~vertical] = num_facades + JOB_STONE  # roofs
    job[building & vertical] = style[building & vertical]
    body, cabin = material == MATERIAL_CAR_BODY, material == MATERIAL_CAR_CABIN
    job[body & (faces.axis == 0)] = num_facades + JOB_CAR_SIDE
    job[body & (faces.axis == 2)] = num_facades + JOB_CAR_END
    job[cabin & vertical] = num_facades + JOB_CABIN
    return job


def shade_boxes(world: World, boxes: BoxSet, index: np.ndarray, surface: Surface) -> np.ndarray:
    """(N, 3) lit colour of box surfaces (buildings, cars, poles, trunks, hedges).

    Pixels are grouped by texture job: a facade style (tiles of one window bay, scaled per
    building), a tiling material in metres, or a car atlas stretched over the face.
    """
    mats = world.materials
    f = _box_faces(boxes, index, surface)
    fp_m = (surface.footprint_m / np.sqrt(_incidence(surface, f.nx, f.ny, f.nz)) * MIP_BIAS).astype(
        np.float32
    )
    job = _box_jobs(world, boxes, index, f)
    num_facades = len(mats.facades)
    tiled = {
        JOB_METAL: (mats.metal, "metal"),
        JOB_BARK: (mats.bark, "bark"),
        JOB_FOLIAGE: (mats.foliage, "foliage"),
        JOB_STONE: (mats.stone, "stone"),
    }
    atlases = {JOB_CAR_SIDE: mats.car_side, JOB_CAR_END: mats.car_end, JOB_CABIN: mats.cabin}
    rgba = np.empty((len(index), 4), np.float32)
    tint1 = boxes.tint1[index]
    order = np.argsort(job, kind="stable")  # radix sort on uint8
    counts = np.bincount(job, minlength=num_facades + NUM_JOBS)
    start = 0
    for code, count in enumerate(counts):
        sel = order[start : start + count]
        start += count
        if not count:
            continue
        u, v, fp, box = f.u[sel], f.v[sel], fp_m[sel], index[sel]
        if code < num_facades:
            h, w = mats.facades[code].shape
            scale, offset = boxes.uv_scale[box], np.floor(boxes.uv_offset[box])
            tile_u, tile_v = u / scale[:, 0] + offset[:, 0], v / scale[:, 1] + offset[:, 1]
            tile_fp = fp / np.sqrt(scale[:, 0] * scale[:, 1])
            rgba[sel] = textures.sample(mats.facades[code], tile_u * w, tile_v * h, tile_fp * w)
            window = WINDOW_TINT[0] + (WINDOW_TINT[1] - WINDOW_TINT[0]) * _hash01(
                np.floor(tile_u), np.floor(tile_v), box
            )
            tint1[sel] *= window[:, None]
            rgba[sel, :3] *= _macro(world, u + 40.0 * offset[:, 0], v + 40.0 * offset[:, 1], fp)
        elif code - num_facades in tiled:
            texture, name = tiled[code - num_facades]
            texel = mats.texel_m[name]
            rgba[sel] = textures.sample(texture, u / texel, v / texel, fp / texel)
        elif code - num_facades in atlases:
            atlas = atlases[code - num_facades]
            h, w = atlas.shape
            size_u = f.size_u[sel]
            rgba[sel] = textures.sample(
                atlas, u / size_u * w, v / f.size_v[sel] * h, fp / size_u * w
            )
        else:
            rgba[sel] = [PAINT_ALBEDO, PAINT_ALBEDO, PAINT_ALBEDO, 1.0]
    alpha = rgba[:, 3:]
    albedo = rgba[:, :3] * (boxes.tint0[index] * (1.0 - alpha) + tint1 * alpha)
    return albedo * _lambert(world, f.nx, f.ny, f.nz, 0.0)


def shade_crowns(world: World, index: np.ndarray, surface: Surface) -> np.ndarray:
    """(N, 3) lit colour of tree crowns (foliage wrapped around each ellipsoid)."""
    crowns, mats = world.crowns, world.materials
    centre, radii = crowns.centre[index].T, crowns.radii[index].T
    qx = (surface.x - centre[0]) / radii[0]  # on the unit sphere
    qy = (surface.y - centre[1]) / radii[1]
    qz = (surface.z - centre[2]) / radii[2]
    nx, ny, nz = qx / radii[0], qy / radii[1], qz / radii[2]
    inv = 1.0 / np.sqrt(nx * nx + ny * ny + nz * nz)
    nx, ny, nz = nx * inv, ny * inv, nz * inv
    texel = mats.texel_m["foliage"]
    u = np.arctan2(qx, qz) * radii[0] / texel
    v = np.arcsin(np.clip(qy, -1.0, 1.0)) * radii[1] / texel
    fp = surface.footprint_m / np.sqrt(_incidence(surface, nx, ny, nz)) * MIP_BIAS / texel
    rgba = textures.sample(mats.foliage, u, v, fp)
    albedo = rgba[:, :3] * crowns.tint[index]
    return albedo * _lambert(world, nx, ny, nz, 0.0, FOLIAGE_TRANSLUCENCY)


def shade_sky(world: World, rays: Rays, flat: np.ndarray, focal: float) -> np.ndarray:
    """(N, 3) sky colour by direction only (the sky is infinitely far)."""
    light, mats = world.lighting, world.materials
    dx, dy, dz = rays.dx.ravel()[flat], rays.dy.ravel()[flat], rays.dz.ravel()[flat]
    inv = 1.0 / np.sqrt(dx * dx + dy * dy + dz * dz)
    dx, dy, dz = dx * inv, dy * inv, dz * inv
    elevation = -dy
    up = np.sqrt(np.clip(elevation, 0.0, 1.0)).astype(np.float32)[:, None]
    colour = light.horizon * (1.0 - up) + light.zenith * up
    lift = np.maximum(elevation, 0.015) + 0.05
    reach = CLOUD_HEIGHT_M / lift  # distance to the cloud layer, flattened near the horizon
    rgba = textures.sample(
        mats.clouds,
        dx * reach / CLOUD_TEXEL_M,
        dz * reach / CLOUD_TEXEL_M,
        reach / lift / focal / CLOUD_TEXEL_M,
    )
    cover = (rgba[:, 3] * np.clip(elevation / CLOUD_HORIZON_FADE, 0.0, 1.0)).astype(np.float32)[
        :, None
    ]
    cloud = np.float32(0.92) * (0.85 + 0.15 * up)
    colour = colour * (1.0 - cover) + cloud * cover
    sun = light.sun
    glow = (
        light.sun_glow * np.maximum(dx * sun[0] + dy * sun[1] + dz * sun[2], 0.0) ** SUN_GLOW_POWER
    )
    return (colour + glow.astype(np.float32)[:, None]).astype(np.float32)
