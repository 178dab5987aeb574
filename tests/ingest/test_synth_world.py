"""The world and its renderer: determinism, the static switch, antialiasing, conventions."""

from __future__ import annotations

import numpy as np
import pytest

from ingest.synthetic import (
    SynthConfig,
    camera_for_size,
    make_sequence,
    parse_size,
    render_frame,
    render_sequence,
)
from ingest.synthetic.camera import camera_rays
from ingest.synthetic.raycast import KIND_GROUND, cast
from ingest.synthetic.shading import coverage, periodic_coverage
from ingest.synthetic.terrain import intersect_ground
from ingest.synthetic.textures import build_mip, sample

SMALL = {"num_sequences": 2, "num_frames": 4, "width": 96, "height": 64, "seed": 7}


def test_same_seed_same_frames_and_every_sequence_is_its_own_world() -> None:
    config = SynthConfig(**SMALL)
    first = [f.rgb for f in render_sequence(make_sequence(config, 0))]
    again = [f.rgb for f in render_sequence(make_sequence(config, 0))]
    other = [f.rgb for f in render_sequence(make_sequence(config, 1))]
    assert all(np.array_equal(a, b) for a, b in zip(first, again, strict=True))
    assert np.abs(first[0].astype(int) - other[0].astype(int)).mean() > 10


def test_static_switch_keeps_the_world_and_removes_only_the_movers() -> None:
    moving = make_sequence(SynthConfig(**SMALL | {"num_frames": 40, "num_movers": 3}), 0)
    static = make_sequence(SynthConfig(**SMALL | {"num_frames": 40, "num_movers": 0}), 0)
    np.testing.assert_array_equal(moving.world.boxes.centre, static.world.boxes.centre)
    assert static.world.movers == ()
    assert len(moving.world.dynamic_boxes(0)) > 0
    assert not any(f.dynamic.any() for f in render_sequence(static, range(0, 40, 8)))
    assert any(f.dynamic.any() for f in render_sequence(moving, range(0, 40, 8)))


def test_supersampling_keeps_depth_exact_at_pixel_centres() -> None:
    plain = make_sequence(SynthConfig(**SMALL), 0)
    fine = make_sequence(SynthConfig(**SMALL | {"supersample": 2}), 0)
    a, b = next(render_sequence(plain)), next(render_sequence(fine))
    np.testing.assert_array_equal(a.depth, b.depth)
    assert np.abs(a.rgb.astype(float) - b.rgb.astype(float)).mean() < 8.0  # same scene


def test_road_hits_lie_on_the_height_field_and_sky_has_no_depth() -> None:
    sequence = make_sequence(SynthConfig(**SMALL), 0)
    world, camera, pose = sequence.world, sequence.camera, sequence.path.poses[2]
    rays = camera_rays(camera, pose)
    hits = cast(rays, camera, world.ground, world.boxes, world.crowns)
    ground = hits.kind == KIND_GROUND
    t = hits.depth[ground]
    x = rays.origin[0] + t * rays.dx[ground]
    y = rays.origin[1] + t * rays.dy[ground]
    z = rays.origin[2] + t * rays.dz[ground]
    np.testing.assert_allclose(y, world.ground.height_at(x, z), atol=1e-3)
    frame = render_frame(world, camera, pose, 2, time_s=0.2, noise_seed=0)
    np.testing.assert_array_equal(frame.depth == 0, ~np.isfinite(hits.depth))
    assert (frame.depth[0] == 0).any() and (frame.depth[-1] > 0).all()


def test_road_intersection_agrees_with_a_dense_march() -> None:
    """Every ray's first road hit (or miss) equals a brute-force march in 5 cm steps.

    A wide, low image puts many rays near the horizon, where hits are hardest to find.
    """
    sequence = make_sequence(SynthConfig(**SMALL | {"num_frames": 60}), 0)
    ground = sequence.world.ground
    camera = camera_for_size(240, 40)
    rays = camera_rays(camera, sequence.path.poses[45])
    depth = intersect_ground(rays, ground).ravel()
    steps = np.arange(0.05, 250.0, 0.05)
    picks = np.random.default_rng(0).choice(depth.size, 150, replace=False)
    o = rays.origin
    for i in picks:
        dx, dy, dz = (a.ravel()[i] for a in (rays.dx, rays.dy, rays.dz))
        under = o[1] + steps * dy > ground.height_at(o[0] + steps * dx, o[2] + steps * dz)
        if under.any():
            assert depth[i] == pytest.approx(steps[np.argmax(under)], abs=0.06)
        else:
            assert not np.isfinite(depth[i])


def test_kitti_sized_frame() -> None:
    sequence = make_sequence(SynthConfig(num_sequences=1, num_frames=1, width=1242, height=375), 0)
    frame = next(render_sequence(sequence))
    assert frame.rgb.shape == (375, 1242, 3) and frame.depth.shape == (375, 1242)
    assert sequence.camera.fx == pytest.approx(718.856 / 1241 * 1242)


def test_mip_sampling_averages_a_checkerboard_it_cannot_resolve() -> None:
    """Hand arithmetic: a 1-texel checkerboard of 0 and 1 averages to 0.5 at coarse levels."""
    checker = (np.indices((16, 16)).sum(0) % 2).astype(np.float32)
    texture = build_mip(np.dstack([checker] * 4))
    u = np.linspace(0.0, 200.0, 50)
    v = np.linspace(3.0, 90.0, 50)
    fine = sample(texture, np.rint(u), np.rint(v), np.ones(50))[:, 0]
    np.testing.assert_array_equal(fine, (np.rint(u) + np.rint(v)) % 2)
    coarse = sample(texture, u, v, np.full(50, 4.0))[:, 0]
    np.testing.assert_allclose(coarse, 0.5, atol=1e-6)


def test_box_filtered_stripes() -> None:
    """Coverage of [0, 1] by a unit-wide filter centred at x: 1 - |x - 0.5| ... by hand."""
    x = np.array([-1.0, 0.0, 0.5, 1.0, 2.0])
    np.testing.assert_allclose(coverage(x, 0.0, 1.0, np.ones(5)), [0.0, 0.5, 1.0, 0.5, 0.0])
    wide = periodic_coverage(np.linspace(0, 10, 7), 1.0, 0.25, np.full(7, 5.0))
    np.testing.assert_allclose(wide, 0.25)


def test_camera_conventions_and_errors() -> None:
    camera = camera_for_size(320, 320)
    assert (camera.cx, camera.cy) == (159.5, 159.5)
    big = camera.scaled(2)
    assert (big.cx, big.fx) == (319.5, 2 * camera.fx)
    assert parse_size("1242x375") == (1242, 375)
    with pytest.raises(ValueError, match="WIDTHxHEIGHT"):
        parse_size("1242 by 375")
    with pytest.raises(ValueError, match="path"):
        SynthConfig(path="carla")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="seed"):
        SynthConfig(seed=-1)
