"""Procedural, tileable surface textures with mip pyramids, and their prefiltered sampling.

Every texture is an RGBA float32 image. RGB is the albedo; alpha marks a second part of the
surface that a primitive may tint differently (window glass on a facade, paint on a car).
Textures are drawn per world from its seed with spectral (1/f^beta) noise, which is tileable
by construction and has detail at every scale.

Antialiasing is done by prefiltering instead of supersampling: each texture carries a box-
filtered mip pyramid and is sampled trilinearly at the level whose texel matches the pixel's
footprint on the surface (``sample``), so distant surfaces neither shimmer nor alias.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

# cv2.remap needs destination sides below SHRT_MAX; point lists are laid out in rows of this.
REMAP_ROW = 1024
RGBA = 4


@dataclass(frozen=True, slots=True)
class MipTexture:
    """A box-filtered mip pyramid packed into one padded atlas image.

    Attributes:
        levels: level l has shape (h / 2^l, w / 2^l, 4) float32; each is the 2x2 mean of the
            previous one.
        atlas: (Ha, Wa, 4) float32, every level with a one-texel border (wrapped for tiles,
            replicated for atlases), so one ``cv2.remap`` samples any level of any point.
        origin: (L, 2) float32 atlas (x, y) of texel (0, 0) of each level.
        wrap: True for tiling textures (coordinates wrap), False for atlases (clamped).
    """

    levels: tuple[np.ndarray, ...]
    atlas: np.ndarray
    origin: np.ndarray
    wrap: bool

    @property
    def shape(self) -> tuple[int, int]:
        """(height, width) of level 0 in texels."""
        return self.levels[0].shape[:2]


def build_mip(image: np.ndarray, *, wrap: bool = True) -> MipTexture:
    """Build the pyramid and atlas of an (h, w, 4) image whose sides are powers of two."""
    levels = [np.ascontiguousarray(image, dtype=np.float32)]
    while min(levels[-1].shape[:2]) >= 2:
        top = levels[-1]
        h, w = top.shape[0] // 2, top.shape[1] // 2
        # An exact 2x2 mean keeps tiles tileable (cv2.pyrDown would blur across the seam).
        levels.append(top.reshape(h, 2, w, 2, RGBA).mean(axis=(1, 3), dtype=np.float32))
    border = cv2.BORDER_WRAP if wrap else cv2.BORDER_REPLICATE
    padded = [cv2.copyMakeBorder(level, 1, 1, 1, 1, border) for level in levels]
    h0, w0 = padded[0].shape[:2]
    # Level 0 on the left, the smaller levels stacked in a column to its right.
    side_heights = [p.shape[0] for p in padded[1:]]
    side_width = max((p.shape[1] for p in padded[1:]), default=0)
    atlas = np.zeros((max(h0, sum(side_heights)), w0 + side_width, RGBA), np.float32)
    atlas[:h0, :w0] = padded[0]
    origin = [(1.0, 1.0)]
    row = 0
    for p in padded[1:]:
        atlas[row : row + p.shape[0], w0 : w0 + p.shape[1]] = p
        origin.append((w0 + 1.0, row + 1.0))
        row += p.shape[0]
    return MipTexture(
        levels=tuple(levels), atlas=atlas, origin=np.array(origin, np.float32), wrap=wrap
    )


def _remap_points(image: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Bilinearly sample an (h, w, 4) image at N points; returns (N, 4) float32."""
    n = x.shape[0]
    rows = -(-n // REMAP_ROW)
    map_x = np.zeros(rows * REMAP_ROW, np.float32)
    map_y = np.zeros(rows * REMAP_ROW, np.float32)
    map_x[:n] = x
    map_y[:n] = y
    out = cv2.remap(
        image,
        map_x.reshape(rows, REMAP_ROW),
        map_y.reshape(rows, REMAP_ROW),
        cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_REPLICATE,
    )
    return out.reshape(rows * REMAP_ROW, RGBA)[:n]


def _wrap(u: np.ndarray, period: int) -> np.ndarray:
    """``u mod period`` in float64 (np.mod is ~10x slower), returned as float32.

    Wrapping happens at level 0 and in float64 because far from the origin float32 would
    lose sub-texel precision; level l has period / 2^l texels, so it is exact on every level.
    """
    return (u - np.floor(u * (1.0 / period)) * period).astype(np.float32)


def sample(texture: MipTexture, u: np.ndarray, v: np.ndarray, footprint: np.ndarray) -> np.ndarray:
    """Sample a texture trilinearly with a per-point prefilter width.

    Args:
        texture: the mip pyramid.
        u: (N,) float64 column coordinate in level-0 texels (texel centres at integers).
        v: (N,) float64 row coordinate in level-0 texels.
        footprint: (N,) size of the pixel on the surface, in level-0 texels.

    Returns:
        (N, 4) float32 RGBA.
    """
    h, w = texture.shape
    top = len(texture.levels) - 1
    level = np.clip(np.log2(np.maximum(footprint, 1.0)), 0.0, top).astype(np.float32)
    base = level.astype(np.int64)
    frac = (level - base)[:, None]
    if texture.wrap:
        u32, v32 = _wrap(u, w), _wrap(v, h)
    else:
        u32 = np.clip(u, 0.0, w - 1.0).astype(np.float32)
        v32 = np.clip(v, 0.0, h - 1.0).astype(np.float32)
    # Pixel-centre rule between levels: x_l = (x + 0.5) 2^-l - 0.5.
    scales = np.float32(0.5) ** np.arange(top + 1, dtype=np.float32)

    def at(lvl: np.ndarray) -> np.ndarray:
        scale = scales[lvl]
        shift = 0.5 * scale - 0.5
        return _remap_points(
            texture.atlas,
            u32 * scale + shift + texture.origin[lvl, 0],
            v32 * scale + shift + texture.origin[lvl, 1],
        )

    near = at(base)
    return near + (at(np.minimum(base + 1, top)) - near) * frac


def spectral_noise(
    rng: np.random.Generator,
    height: int,
    width: int,
    beta: float,
    *,
    min_cycles: float = 1.0,
    stretch: tuple[float, float] = (1.0, 1.0),
) -> np.ndarray:
    """Tileable noise with power spectrum ``1 / f^beta``.

    Args:
        rng: random source.
        height: rows; width: columns.
        beta: spectral slope (0 white, 2 natural/brownian).
        min_cycles: frequencies below this many cycles per tile are removed.
        stretch: (row, column) frequency scaling; > 1 makes the noise finer along that axis.

    Returns:
        (height, width) float32 with zero mean and unit standard deviation.
    """
    spectrum = np.fft.rfft2(rng.standard_normal((height, width)))
    fy = np.fft.fftfreq(height)[:, None] * height * stretch[0]
    fx = np.fft.rfftfreq(width)[None, :] * width * stretch[1]
    radius = np.hypot(fx, fy)
    gain = np.where(radius >= min_cycles, np.maximum(radius, 1e-9) ** (-beta / 2.0), 0.0)
    field = np.fft.irfft2(spectrum * gain, s=(height, width))
    field -= field.mean()
    return (field / max(field.std(), 1e-12)).astype(np.float32)


def _rgba(rgb: np.ndarray, alpha: np.ndarray | float = 0.0) -> np.ndarray:
    """Stack (h, w, 3) albedo and (h, w) alpha into (h, w, 4) float32 clipped to [0, 1]."""
    alpha_plane = np.broadcast_to(np.asarray(alpha, np.float32), rgb.shape[:2])
    return np.clip(np.dstack([rgb, alpha_plane]), 0.0, 1.0).astype(np.float32)


def _colourise(field: np.ndarray, colour: np.ndarray, contrast: float) -> np.ndarray:
    """(h, w, 3): a base colour modulated by a unit-variance field."""
    return colour[None, None, :] * (1.0 + contrast * field[..., None])


def _soft_box(coord: np.ndarray, lo: float, hi: float, edge: float) -> np.ndarray:
    """1 inside [lo, hi], 0 outside, linear ramps of width ``edge`` (antialiased shapes)."""
    return np.clip(np.minimum(coord - lo, hi - coord) / edge + 0.5, 0.0, 1.0)


def asphalt(rng: np.random.Generator, size: int = 512) -> np.ndarray:
    """(size, size, 4) road surface: grain, aggregate speckles, repair patches and cracks."""
    grey = rng.uniform(0.26, 0.38)
    tone = np.array([grey, grey, grey * rng.uniform(0.97, 1.06)], np.float32)
    grain = spectral_noise(rng, size, size, 0.6, min_cycles=32)
    wear = spectral_noise(rng, size, size, 2.2)
    speckle = spectral_noise(rng, size, size, 0.0)
    field = 0.7 * grain + 0.6 * wear + 0.8 * np.clip(np.abs(speckle) - 1.5, 0, None)
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float32)
    for _ in range(int(rng.integers(2, 6))):  # rectangular repair patches with crisp edges
        x0, y0 = rng.uniform(0, size, 2)
        w, h = rng.uniform(0.1, 0.45, 2) * size
        inside = _soft_box((xx - x0) % size, 0.0, w, 1.0) * _soft_box((yy - y0) % size, 0.0, h, 1.0)
        field += rng.uniform(-1.2, 1.2) * inside
    ridge = np.abs(spectral_noise(rng, size, size, 1.8, min_cycles=2))
    field -= 2.5 * np.clip(1.0 - ridge / 0.06, 0.0, 1.0)  # thin dark cracks along zero lines
    return _rgba(_colourise(field, tone, 0.3))


def pavers(rng: np.random.Generator, size: int = 256) -> np.ndarray:
    """(size, size, 4) sidewalk: stone pavers with grooves, per-stone tone and grain."""
    cells = int(rng.choice([8, 16]))
    colour = (
        np.array([0.55, 0.53, 0.50], np.float32)
        * rng.uniform(0.75, 1.15)
        * rng.uniform(0.95, 1.05, 3)
    )
    cell = size // cells
    yy, xx = np.mgrid[0:size, 0:size]
    tone = rng.uniform(0.88, 1.12, (cells, cells))[yy // cell, xx // cell]
    gx, gy = xx % cell, yy % cell
    groove = np.minimum(_soft_box(gx, 1.0, cell - 1.0, 1.5), _soft_box(gy, 1.0, cell - 1.0, 1.5))
    grain = spectral_noise(rng, size, size, 1.0, min_cycles=8)
    rgb = _colourise(0.5 * grain, colour, 0.25) * (tone * (0.5 + 0.5 * groove))[..., None]
    return _rgba(rgb)


def grass(rng: np.random.Generator, size: int = 256) -> np.ndarray:
    """(size, size, 4) verge: green-brown vegetation noise."""
    green = np.array([0.22, 0.34, 0.12], np.float32) * rng.uniform(0.85, 1.15, 3)
    dry = np.array([0.42, 0.38, 0.22], np.float32)
    mix = np.clip(0.5 + 0.35 * spectral_noise(rng, size, size, 2.0), 0, 1)[..., None]
    blades = spectral_noise(rng, size, size, 0.8, min_cycles=16, stretch=(0.4, 1.0))
    rgb = (green * (1 - mix) + dry * mix) * (1.0 + 0.4 * blades[..., None])
    return _rgba(rgb)


def facade(rng: np.random.Generator, size: int = 256) -> np.ndarray:
    """(size, size, 4) one window bay of a building; alpha is the window glass."""
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float32)
    kind = rng.integers(3)
    wall_colour = rng.uniform(0.35, 0.85) * rng.uniform(0.8, 1.0, 3).astype(np.float32)
    if kind == 0:  # plaster with stains
        field = 0.6 * spectral_noise(rng, size, size, 2.0) + 0.4 * spectral_noise(
            rng, size, size, 0.8, min_cycles=16
        )
        wall = _colourise(field, wall_colour, 0.18)
    elif kind == 1:  # brick courses
        rows = int(rng.choice([32, 64]))
        course = size / rows
        row = np.floor(yy / course)
        shift = (row % 2) * course
        bx = (xx + shift) % (2 * course)
        mortar = np.minimum(
            _soft_box(bx, 0.6, 2 * course - 0.6, 1.0),
            _soft_box(yy % course, 0.6, course - 0.6, 1.0),
        )
        brick_tone = rng.uniform(0.85, 1.15, (rows, 2 * rows + 2))[
            row.astype(int), ((xx + shift) // (2 * course)).astype(int) % (2 * rows + 2)
        ]
        wall_colour = np.array([0.55, 0.27, 0.18], np.float32) * rng.uniform(0.8, 1.2, 3)
        grain = spectral_noise(rng, size, size, 1.0, min_cycles=8)
        wall = _colourise(0.5 * grain, wall_colour, 0.15) * (brick_tone * mortar)[..., None]
        wall += (1.0 - mortar)[..., None] * 0.55
    else:  # concrete panels
        seams = np.minimum(_soft_box(xx, 1.5, size - 1.5, 2.0), _soft_box(yy, 1.5, size - 1.5, 2.0))
        field = spectral_noise(rng, size, size, 1.6)
        wall = _colourise(field, wall_colour, 0.15) * (0.6 + 0.4 * seams)[..., None]
    x0, x1 = np.sort(rng.uniform([0.15, 0.6], [0.35, 0.85])) * size
    y0, y1 = np.sort(rng.uniform([0.2, 0.65], [0.4, 0.85])) * size
    frame_w = rng.uniform(3.0, 8.0)
    outer = _soft_box(xx, x0 - frame_w, x1 + frame_w, 1.0) * _soft_box(
        yy, y0 - frame_w, y1 + frame_w, 1.0
    )
    glass = _soft_box(xx, x0, x1, 1.0) * _soft_box(yy, y0, y1, 1.0)
    frame_colour = np.full(3, rng.uniform(0.15, 0.9), np.float32)
    reflection = 0.18 + 0.12 * (1.0 - (yy - y0) / max(y1 - y0, 1.0))
    glass_rgb = (
        reflection[..., None]
        * np.array([0.75, 0.85, 1.0], np.float32)
        * (1.0 + 0.15 * spectral_noise(rng, size, size, 1.5)[..., None])
    )
    cornice = _soft_box(yy, -1.0, rng.uniform(6.0, 14.0), 1.0)  # band at each floor's top
    wall = wall * (1.0 - cornice[..., None]) + (wall * rng.uniform(0.55, 1.4)) * cornice[..., None]
    rgb = wall * (1 - outer[..., None]) + frame_colour * (outer - glass)[..., None]
    rgb += glass_rgb * glass[..., None]
    return _rgba(rgb, glass)


def car_side(rng: np.random.Generator, width: int = 256, height: int = 64) -> np.ndarray:
    """(height, width, 4) side of a car body, front at u = 0; alpha is the paint."""
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float32)
    u, v = (xx + 0.5) / width, (yy + 0.5) / height
    px = 1.0 / height  # antialiasing ramp of one texel, in normalised units
    paint = np.ones((height, width), np.float32)
    paint *= _soft_box(v, -1.0, 0.82, px)  # dark sill below
    for seam in (0.38, 0.62):
        paint *= 1.0 - 0.7 * _soft_box(u, seam - 0.004, seam + 0.004, px)
    tyre = np.zeros_like(paint)
    rim = np.zeros_like(paint)
    for centre in (0.18, 0.82):
        r = np.hypot((u - centre) * width / height, v - 0.78)
        tyre = np.maximum(tyre, np.clip((0.3 - r) / px + 0.5, 0, 1))
        rim = np.maximum(rim, np.clip((0.16 - r) / px + 0.5, 0, 1))
    paint *= 1.0 - tyre
    grain = 1.0 + 0.04 * spectral_noise(rng, height, width, 1.0)
    rgb = np.full((height, width, 3), 0.8, np.float32) * grain[..., None]
    dark = np.full(3, 0.08, np.float32)
    rgb = rgb * paint[..., None] + dark * (1.0 - paint[..., None])
    rgb += (rim * 0.45)[..., None]
    return _rgba(rgb, paint)


def car_end(rng: np.random.Generator, width: int = 128, height: int = 64) -> np.ndarray:
    """(height, width, 4) front or back of a car body; alpha is the paint."""
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float32)
    u, v = (xx + 0.5) / width, (yy + 0.5) / height
    px = 1.0 / height
    lights = np.maximum(_soft_box(u, 0.05, 0.25, px), _soft_box(u, 0.75, 0.95, px))
    lights *= _soft_box(v, 0.15, 0.4, px)
    plate = _soft_box(u, 0.38, 0.62, px) * _soft_box(v, 0.5, 0.68, px)
    bumper = _soft_box(v, 0.8, 2.0, px)
    paint = np.clip(1.0 - lights - plate - bumper, 0.0, 1.0)
    light_colour = np.array(
        [0.9, 0.25, 0.15] if rng.random() < 0.5 else [0.95, 0.9, 0.75], np.float32
    )
    rgb = (
        np.full(3, 0.8, np.float32) * paint[..., None]
        + light_colour * lights[..., None]
        + np.full(3, 0.92, np.float32) * plate[..., None]
        + np.full(3, 0.1, np.float32) * bumper[..., None]
    )
    return _rgba(rgb, paint)


def cabin(rng: np.random.Generator, width: int = 128, height: int = 64) -> np.ndarray:
    """(height, width, 4) car cabin face: dark glass between painted pillars (alpha = paint)."""
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float32)
    u, v = (xx + 0.5) / width, (yy + 0.5) / height
    px = 1.0 / height
    pillar = (1.0 - _soft_box(u, 0.07, 0.93, px)) + _soft_box(u, 0.47, 0.53, px)
    paint = np.clip(pillar + (1.0 - _soft_box(v, 0.12, 2.0, px)), 0.0, 1.0)
    glass = (0.12 + 0.1 * (1.0 - v))[..., None] * np.array([0.8, 0.9, 1.0], np.float32)
    glass = glass * (1.0 + 0.2 * spectral_noise(rng, height, width, 1.8)[..., None])
    rgb = np.full(3, 0.8, np.float32) * paint[..., None] + glass * (1.0 - paint[..., None])
    return _rgba(rgb, paint)


def streaks(
    rng: np.random.Generator, colour: tuple[float, float, float], contrast: float, size: int = 128
) -> np.ndarray:
    """(size, size, 4) vertically streaked material (bark, painted metal)."""
    field = spectral_noise(rng, size, size, 1.2, stretch=(0.15, 1.0))
    fine = spectral_noise(rng, size, size, 0.5, min_cycles=16)
    base = np.asarray(colour, np.float32) * rng.uniform(0.85, 1.15)
    return _rgba(_colourise(0.8 * field + 0.4 * fine, base, contrast))


def foliage(rng: np.random.Generator, size: int = 256) -> np.ndarray:
    """(size, size, 4) leaves: high-contrast clumps of greens with dark gaps."""
    clumps = spectral_noise(rng, size, size, 1.4, min_cycles=4)
    leaves = spectral_noise(rng, size, size, 0.4, min_cycles=24)
    light = np.array([0.3, 0.45, 0.15], np.float32) * rng.uniform(0.8, 1.2, 3)
    dark = np.array([0.05, 0.1, 0.04], np.float32)
    mix = np.clip(0.55 + 0.3 * clumps + 0.25 * leaves, 0.0, 1.0)[..., None]
    return _rgba(dark * (1.0 - mix) + light * mix)


def clouds(rng: np.random.Generator, size: int = 256) -> np.ndarray:
    """(size, size, 4) cloud cover in alpha (0 clear sky .. 1 cloud), white RGB."""
    cover = rng.uniform(-0.6, 0.8)
    field = spectral_noise(rng, size, size, 2.6)
    alpha = np.clip(0.6 * (field + cover), 0.0, 1.0)
    return _rgba(np.ones((size, size, 3), np.float32), alpha)


def macro(rng: np.random.Generator, size: int = 256) -> np.ndarray:
    """(size, size, 4) unit-variance low-frequency field in RGB (large-scale dirt, wear)."""
    field = spectral_noise(rng, size, size, 2.2)
    return np.dstack([field, field, field, np.zeros_like(field)]).astype(np.float32)
