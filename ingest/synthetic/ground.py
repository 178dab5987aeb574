"""The road surface: a smooth height field over a regular grid, and maps derived from it.

Every cell knows its nearest centreline sample (road coordinates), its distance to the path
(placement clearance) and its cast-shadow density. Per-block height and slope bounds let the
ray caster (``terrain.py``) skip what a ray cannot reach.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import cv2
import numpy as np

from ingest.synthetic.paths import CAMERA_HEIGHT_M
from ingest.synthetic.street import Centreline

GRID_MARGIN_M = 60.0  # height field beyond the outermost path sample; clamped further out
# The grid covers this much around the cameras: farther than anything rendered or placed.
VISIBLE_REACH_M = 300.0
GRID_MIN_RES_M = 0.5
GRID_MAX_CELLS = 4_000_000  # coarser cells for very long trajectories (memory)
HEIGHT_SMOOTHING_M = 5.0  # keeps the height field C1-like so ray marching converges
FAR_SMOOTHING_M = 25.0
FAR_DECIMATION = 8  # the wide blur runs on a grid this much coarser
LEVEL_CORRIDOR_M = (8.0, 30.0)  # distance from the path where near turns into far smoothing
HEIGHT_BLOCK = 32  # cells per side of the blocks that bound the road height locally
SHADOW_PENUMBRA_M = 0.35
SHADOW_SUBCELL_BITS = 2  # shadow polygons are placed to a quarter cell


@dataclass(frozen=True, slots=True)
class GroundGrid:
    """Regular grid over the world's (x, z) plane; cell (i, j) is centred at (x0 + j r, z0 + i r).

    Attributes:
        x0, z0: world coordinates of the centre of cell (0, 0).
        res: cell size in metres.
        height: (Hg, Wg) float64 road surface y (down) at cell centres.
        nearest: (Hg, Wg) int32 index of the nearest centreline sample.
        distance: (Hg, Wg) float32 metres to the nearest centreline sample.
        shadow: (Hg, Wg) float32 cast-shadow density in [0, 1].
        block_min, block_max, block_slope: height extremes and the bound on |grad h| over
            blocks of HEIGHT_BLOCK x HEIGHT_BLOCK cells (bilinear gradients are convex
            combinations of cell differences, so the largest difference bounds them).
        near_top, near_bottom: float32 block_min / block_max over each block's 3 x 3
            neighbourhood, rounded outwards: bound the road anywhere within one block.
    """

    x0: float
    z0: float
    res: float
    height: np.ndarray
    nearest: np.ndarray
    distance: np.ndarray
    shadow: np.ndarray
    block_min: np.ndarray
    block_max: np.ndarray
    block_slope: np.ndarray
    near_top: np.ndarray
    near_bottom: np.ndarray

    def height_range(self, x: float, z: float, radius: float) -> tuple[float, float, float]:
        """(min y, max y, max slope) of the road within ``radius`` metres (a square window)."""
        rows, cols = self.block_min.shape
        span = HEIGHT_BLOCK * self.res
        j0 = int(np.clip((x - radius - self.x0) // span, 0, cols - 1))
        j1 = int(np.clip((x + radius - self.x0) // span, 0, cols - 1))
        i0 = int(np.clip((z - radius - self.z0) // span, 0, rows - 1))
        i1 = int(np.clip((z + radius - self.z0) // span, 0, rows - 1))
        window = np.s_[i0 : i1 + 1, j0 : j1 + 1]
        return (
            float(self.block_min[window].min()),
            float(self.block_max[window].max()),
            float(self.block_slope[window].max()),
        )

    def block_bounds(self, x: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Highest and lowest road y (``near_top``, ``near_bottom``) around world points."""
        scale = 1.0 / (HEIGHT_BLOCK * self.res)
        rows, cols = self.near_top.shape
        # Truncation is the floor here: the clip to 0 absorbs points before the grid.
        j = np.clip(((x - self.x0) * scale).astype(np.int32), 0, cols - 1)
        i = np.clip(((z - self.z0) * scale).astype(np.int32), 0, rows - 1)
        flat = i * cols + j
        return self.near_top.ravel()[flat], self.near_bottom.ravel()[flat]

    def cell_coords(self, x: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Continuous (column, row) grid coordinates of world points, clamped to the grid."""
        rows, cols = self.height.shape
        gx = np.clip((x - self.x0) / self.res, 0.0, cols - 1.000001)
        gz = np.clip((z - self.z0) / self.res, 0.0, rows - 1.000001)
        return gx, gz

    def weights(self, x: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Bilinear stencil of world points: flat index of the top-left cell and (a, b)."""
        gx, gz = self.cell_coords(x, z)
        j, i = gx.astype(np.int64), gz.astype(np.int64)
        return i * self.height.shape[1] + j, gx - j, gz - i

    def interpolate(
        self,
        grid: np.ndarray,
        stencil: tuple[np.ndarray, np.ndarray, np.ndarray],
        *,
        gradient: bool = False,
    ) -> tuple[np.ndarray, ...]:
        """Bilinear value of a grid on a stencil from ``weights``; with its (x, z) gradient.

        Returns:
            (value,) or (value, d/dx, d/dz), each shaped like the stencil (the gradient is 0
            outside the grid, where values are clamped).
        """
        idx, a, b = stencil
        cols = grid.shape[1]
        flat = grid.ravel()
        g00, g01 = flat[idx], flat[idx + 1]
        g10, g11 = flat[idx + cols], flat[idx + cols + 1]
        top = g00 + a * (g01 - g00)
        bottom = g10 + a * (g11 - g10)
        value = top + b * (bottom - top)
        if not gradient:
            return (value,)
        dx = ((1.0 - b) * (g01 - g00) + b * (g11 - g10)) / self.res
        return value, dx, (bottom - top) / self.res

    def bilinear(
        self, grid: np.ndarray, x: np.ndarray, z: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Bilinear value and (x, z) gradient of a grid at world points."""
        value, dx, dz = self.interpolate(grid, self.weights(x, z), gradient=True)
        return value, dx, dz

    def lookup_nearest(self, grid: np.ndarray, x: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Value of the cell containing each world point (nearest-cell lookup)."""
        gx, gz = self.cell_coords(x, z)
        return grid[np.rint(gz).astype(np.int64), np.rint(gx).astype(np.int64)]

    def height_at(self, x: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Road surface y at world points (bilinear)."""
        return self.interpolate(self.height, self.weights(x, z))[0]


def build_ground(centreline: Centreline, cameras: np.ndarray | None = None) -> GroundGrid:
    """Height field and nearest-centreline maps over the street.

    Args:
        centreline: the street.
        cameras: (N, 3) camera positions; the grid then only covers what they can see
            (``VISIBLE_REACH_M`` around them). Outside the grid the road is clamped.
    """
    xz = centreline.points[:, [0, 2]]
    lo = xz.min(axis=0) - GRID_MARGIN_M
    hi = xz.max(axis=0) + GRID_MARGIN_M
    if cameras is not None:
        lo = np.maximum(lo, cameras[:, [0, 2]].min(axis=0) - VISIBLE_REACH_M)
        hi = np.minimum(hi, cameras[:, [0, 2]].max(axis=0) + VISIBLE_REACH_M)
    inside = np.all((xz >= lo) & (xz <= hi), axis=1)
    if not inside.any():
        raise ValueError("the street's centreline does not pass near its cameras")
    samples = np.flatnonzero(inside)
    area = float(np.prod(hi - lo))
    res = max(GRID_MIN_RES_M, float(np.sqrt(area / GRID_MAX_CELLS)))
    cols, rows = (np.ceil((hi - lo) / res).astype(int) + 1).tolist()
    cell = np.rint((xz[samples] - lo) / res).astype(np.int64)  # (M, 2) column, row
    seeds = np.full((rows, cols), 255, np.uint8)
    seeds[cell[:, 1], cell[:, 0]] = 0
    distance, labels = cv2.distanceTransformWithLabels(
        seeds, cv2.DIST_L2, 5, labelType=cv2.DIST_LABEL_PIXEL
    )
    to_sample = np.zeros(int(labels.max()) + 1, np.int32)
    to_sample[labels[cell[:, 1], cell[:, 0]]] = samples.astype(np.int32)
    nearest = to_sample[labels]
    road_y = centreline.points[nearest, 1] + CAMERA_HEIGHT_M
    # Level with the road near it; far from it a wide blur, so that where two stretches of
    # the path at different heights meet, the ground ramps instead of stepping.
    near = cv2.GaussianBlur(
        road_y, (0, 0), HEIGHT_SMOOTHING_M / res, borderType=cv2.BORDER_REPLICATE
    )
    far = _wide_blur(road_y, FAR_SMOOTHING_M / res)
    blend = np.clip(
        (distance * res - LEVEL_CORRIDOR_M[0]) / (LEVEL_CORRIDOR_M[1] - LEVEL_CORRIDOR_M[0]),
        0.0,
        1.0,
    )
    blend = blend * blend * (3.0 - 2.0 * blend)  # smoothstep: no kink at the corridor's edge
    height = (near + (far - near) * blend).astype(np.float64)
    # Inside a cell the bilinear gradient is a blend of the cell's edge differences, so the
    # largest differences along x and along z bound |grad h| (per block, and any window).
    step_x = np.abs(np.diff(height, axis=1, append=height[:, -1:]))
    step_z = np.abs(np.diff(height, axis=0, append=height[-1:, :]))
    return GroundGrid(
        x0=float(lo[0]),
        z0=float(lo[1]),
        res=res,
        height=height,
        nearest=nearest,
        distance=(distance * res).astype(np.float32),
        shadow=np.zeros((rows, cols), np.float32),
        block_min=(top := _block_reduce(height, np.min)),
        block_max=(bottom := _block_reduce(height, np.max)),
        block_slope=np.hypot(_block_reduce(step_x, np.max), _block_reduce(step_z, np.max)) / res,
        near_top=np.nextafter((-_grow(-top)).astype(np.float32), -np.inf),
        near_bottom=np.nextafter(_grow(bottom).astype(np.float32), np.inf),
    )


def _grow(grid: np.ndarray) -> np.ndarray:
    """Maximum over each cell's 3 x 3 neighbourhood (edges replicated)."""
    padded = np.pad(grid, 1, mode="edge")
    rows, cols = grid.shape
    return np.max([padded[i : i + rows, j : j + cols] for i in range(3) for j in range(3)], axis=0)


def _wide_blur(grid: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian blur of a large sigma, computed at 1/FAR_DECIMATION resolution (fast)."""
    rows, cols = grid.shape
    small = cv2.resize(
        grid,
        (max(1, cols // FAR_DECIMATION), max(1, rows // FAR_DECIMATION)),
        interpolation=cv2.INTER_AREA,
    )
    small = cv2.GaussianBlur(small, (0, 0), sigma / FAR_DECIMATION, borderType=cv2.BORDER_REPLICATE)
    return cv2.resize(small, (cols, rows), interpolation=cv2.INTER_LINEAR)


def _block_reduce(grid: np.ndarray, reduce: Callable[..., np.ndarray]) -> np.ndarray:
    """Reduce HEIGHT_BLOCK x HEIGHT_BLOCK blocks (edge-padded) of a grid."""
    rows, cols = grid.shape
    pad = (-rows % HEIGHT_BLOCK, -cols % HEIGHT_BLOCK)
    blocks = np.pad(grid, ((0, pad[0]), (0, pad[1])), mode="edge").reshape(
        (rows + pad[0]) // HEIGHT_BLOCK, HEIGHT_BLOCK, (cols + pad[1]) // HEIGHT_BLOCK, HEIGHT_BLOCK
    )
    return reduce(blocks, axis=(1, 3))


def with_shadows(
    ground: GroundGrid, polygons: list[np.ndarray], densities: list[float]
) -> GroundGrid:
    """Rasterise cast-shadow polygons ((K, 2) world x, z each) into the ground's shadow map."""
    shadow = np.zeros_like(ground.shadow)
    origin = np.array([ground.x0, ground.z0])
    scale = (1 << SHADOW_SUBCELL_BITS) / ground.res
    # Denser shadows are drawn last, so overlaps keep the darker one (a max, without layers).
    for k in np.argsort(np.asarray(densities), kind="stable"):
        cells = np.rint((polygons[k] - origin) * scale).astype(np.int32)
        hull = cv2.convexHull(cells)
        cv2.fillConvexPoly(shadow, hull, float(densities[k]), cv2.LINE_8, SHADOW_SUBCELL_BITS)
    sigma = max(SHADOW_PENUMBRA_M / ground.res, 0.5)
    shadow = cv2.GaussianBlur(shadow, (0, 0), sigma, borderType=cv2.BORDER_REPLICATE)
    return replace(ground, shadow=shadow)
