"""Rendering a frame: visibility, shading, distance haze, exposure, sensor noise and 8 bits.

Depth convention of ``Frame.depth``: metric z-depth, and 0 where the pixel sees the sky
(infinitely far, no value), which is also KITTI's "no value" in depth PNGs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ingest.synthetic.camera import MAX_DEPTH_M, Camera, Rays, camera_rays
from ingest.synthetic.raycast import KIND_BOX, KIND_CROWN, KIND_GROUND, KIND_SKY, Hits, cast
from ingest.synthetic.shading import (
    shade_boxes,
    shade_crowns,
    shade_ground,
    shade_sky,
    surface_of,
)
from ingest.synthetic.world import BoxSet, World


@dataclass(frozen=True, slots=True)
class Frame:
    """One rendered frame.

    Attributes:
        rgb: (H, W, 3) uint8, RGB order.
        depth: (H, W) float32 metric z-depth, 0 where the pixel sees the sky.
        dynamic: (H, W) bool, True on moving objects.
    """

    rgb: np.ndarray
    depth: np.ndarray
    dynamic: np.ndarray


def shade(world: World, rays: Rays, hits: Hits, camera: Camera, boxes: BoxSet) -> np.ndarray:
    """(H, W, 3) float32 scene radiance before exposure (roughly [0, 1])."""
    kind = hits.kind.ravel()
    out = np.zeros((kind.size, 3), np.float32)
    focal = 0.5 * (camera.fx + camera.fy)
    horizon = world.lighting.horizon
    for k in (KIND_GROUND, KIND_BOX, KIND_CROWN):
        flat = np.flatnonzero(kind == k)
        if not flat.size:
            continue
        surface = surface_of(rays, hits.depth, flat, focal)
        if k == KIND_GROUND:
            colour = shade_ground(world, surface)
        elif k == KIND_BOX:
            colour = shade_boxes(world, boxes, hits.index.ravel()[flat], surface)
        else:
            colour = shade_crowns(world, hits.index.ravel()[flat], surface)
        haze = ((surface.t / MAX_DEPTH_M) ** 2).astype(np.float32)[:, None]
        out[flat] = colour * (1.0 - haze) + horizon * haze
    sky = np.flatnonzero(kind == KIND_SKY)
    if sky.size:
        out[sky] = shade_sky(world, rays, sky, focal)
    return out.reshape(*hits.kind.shape, 3)


def exposure_at(world: World, time_s: float, rng: np.random.Generator) -> float:
    """Auto-exposure gain at a time: slow drift plus a small per-frame flicker."""
    light = world.lighting
    drift = 1.0 + light.exposure_swing * np.sin(
        2.0 * np.pi * time_s / light.exposure_period_s + light.exposure_phase
    )
    return float(light.exposure * drift * (1.0 + light.flicker * rng.standard_normal()))


def render_frame(
    world: World,
    camera: Camera,
    T_world_cam: np.ndarray,
    frame: int,
    *,
    time_s: float,
    noise_seed: int,
    noise_std: float = 1.0,
    supersample: int = 1,
) -> Frame:
    """Render one frame of a world.

    Args:
        world: the sequence's world.
        camera: intrinsics of the output image.
        T_world_cam: (4, 4) camera-to-world pose.
        frame: frame index (selects the moving objects' positions and the noise).
        time_s: time of the frame (exposure drift).
        noise_seed: seed of the sensor noise and flicker of this sequence.
        noise_std: standard deviation of the Gaussian sensor noise in 8-bit levels.
        supersample: render colour at this factor per axis and average (depth is always
            exact at the pixel centre).

    Returns:
        The frame: uint8 image, z-depth (0 = sky) and moving-object mask.
    """
    boxes = BoxSet.concat([world.boxes, world.dynamic_boxes(frame)])
    render_camera = camera.scaled(supersample) if supersample > 1 else camera
    rays = camera_rays(render_camera, T_world_cam)
    hits = cast(rays, render_camera, world.ground, boxes, world.crowns)
    radiance = shade(world, rays, hits, render_camera, boxes)
    if supersample > 1:
        radiance = radiance.reshape(camera.height, supersample, camera.width, supersample, 3).mean(
            axis=(1, 3)
        )
        hits = cast(camera_rays(camera, T_world_cam), camera, world.ground, boxes, world.crowns)
    rng = np.random.default_rng(np.random.SeedSequence([noise_seed, frame]))
    gain = exposure_at(world, time_s, rng)
    levels = radiance * np.float32(255.0 * gain)
    if noise_std > 0:
        levels += np.float32(noise_std) * rng.standard_normal(levels.shape, np.float32)
    rgb = np.clip(np.rint(levels), 0, 255).astype(np.uint8)
    depth = np.where(np.isfinite(hits.depth), hits.depth, 0.0).astype(np.float32)
    dynamic = (hits.kind == KIND_BOX) & (hits.index >= len(world.boxes))
    return Frame(rgb=rgb, depth=depth, dynamic=dynamic)
