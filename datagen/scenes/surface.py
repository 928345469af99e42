"""Grids of a scene known only by its surface: a point-cloud map or a room reconstruction.

Both importers end here with levelled points (floor at z = 0, ceiling cut): ``obstacle``
points (the surface above the floor band) and ``floor`` points (within it). What a
scanner sees is a shell, so occupancy is the voxels that hold surface points, and the
ESDF is signed from that shell (inside a thick object it turns positive again past the
shell: the sign means something within about a voxel of the surface, which is where the
planner's costs act).

Free floor has to survive what real maps do to it:

* noise: a floor point 3 cm high must not be an obstacle, so the floor band is the
  importer's ``floor_drop_m`` or three times the fitted floor's residual, whichever is
  larger, and a voxel is occupied when ``min_voxel_points`` points fall in it or when it
  holds one and two of its 26 neighbours hold some (a lone noisy return does not close a
  corridor; a table top seen at a grazing angle, one return per voxel, stays). The floor plan's obstacles are the footprints
  of exactly those voxels, so the planner's map and the labeller's fcl boxes agree;
* scan-line gaps: seen floor cells are closed over ``floor_gap_m`` (rings of a spinning
  LiDAR are tens of centimetres apart a few metres out);
* shadows: floor hidden behind furniture is filled when enclosed by seen floor and
  obstacles at any height (``binary_fill_holes``), i.e. a robot would find floor there;
* the scanner's blind disc (a LiDAR 1 m up with a -30 deg lowest beam sees no floor within
  1.7 m): the scanner stood on floor, so the disc out to the nearest seen floor is floor
  (``seen_discs``, from the map's origin when it is a plausible scanner pose).

Regions are found in the occupancy by ``regions.detect_regions`` and kept when the base
can reach them (``regions.keep_reachable``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import binary_closing, binary_fill_holes

from planner.world.esdf import ESDF, signed_distance_from_occupancy
from planner.world.floor import FloorGrid

from .config import GridConfig
from .regions import detect_regions, keep_reachable
from .scene import Region, grid_frame


@dataclass
class SurfaceGrids:
    esdf: ESDF
    floor: FloorGrid
    occupancy: np.ndarray
    bounds: np.ndarray  # [2, 3]
    candidates: int  # horizontal surfaces found before the reachability test
    regions: list[Region]
    points: np.ndarray  # [P, 3] observation points, one per points_voxel_m voxel (float32-exact)


def voxel_first(points: np.ndarray, voxel: float) -> np.ndarray:
    """One point per ``voxel`` cube (the first in input order): deterministic downsampling."""
    if len(points) == 0:
        return points
    key = np.floor(points / voxel).astype(np.int64)
    _, first = np.unique(key, axis=0, return_index=True)
    return points[np.sort(first)]


def _cells(p: np.ndarray, origin: np.ndarray, res: float, shape: tuple[int, int]) -> np.ndarray:
    """Points per floor cell ``[nx, ny]`` (int)."""
    ij = np.floor((p[:, :2] - origin) / res).astype(np.int64)
    ok = np.all((ij >= 0) & (ij < np.asarray(shape)), axis=1)
    out = np.zeros(shape, dtype=np.int64)
    np.add.at(out, tuple(ij[ok].T), 1)
    return out


def _voxel_footprint(occ: np.ndarray, origin: np.ndarray, res: float, z_top: float, forigin: np.ndarray, fr: float,
                     fshape: tuple[int, int]) -> np.ndarray:
    """Floor cells under occupied voxels whose cube (node +- res/2) starts below ``z_top``:
    the floor plan sees exactly the voxels fcl gets as boxes."""
    z_lo = origin[2] + res * (np.arange(occ.shape[2]) - 0.5)
    cols = occ[:, :, z_lo < z_top].any(axis=2)
    ij = np.argwhere(cols)
    out = np.zeros(fshape, dtype=bool)
    if len(ij) == 0:
        return out
    lo = origin[:2] + res * (ij - 0.5)
    a = np.floor((lo - forigin) / fr + 1e-9).astype(np.int64)
    b = np.floor((lo + res - forigin) / fr - 1e-9).astype(np.int64)
    span = int(np.max(b - a)) + 1
    for di in range(span):
        for dj in range(span):
            c = a + [di, dj]
            ok = np.all((c <= b) & (c >= 0) & (c < np.asarray(fshape)), axis=1)
            out[tuple(c[ok].T)] = True
    return out


def build_surface_grids(obstacle: np.ndarray, floor_pts: np.ndarray, grid: GridConfig, *, floor_gap_m: float,
                        min_voxel_points: int, points_voxel_m: float, categories: tuple[str, ...],
                        seen_discs: list[tuple[float, float, float]] = ()) -> SurfaceGrids:
    """ESDF, floor plan and reachable regions from levelled surface points (module docstring)."""
    res = grid.esdf_resolution_m
    allp = np.concatenate([obstacle, floor_pts]) if len(floor_pts) else obstacle
    lo, hi = allp.min(0), allp.max(0)
    bounds = np.array([[lo[0], lo[1], 0.0], [hi[0], hi[1], max(float(hi[2]), 0.0)]])
    origin, shape, forigin, fshape = grid_frame(bounds, grid)
    ijk = np.round((obstacle - origin) / res).astype(np.int64)
    keep = np.all((ijk >= 0) & (ijk < np.asarray(shape)), axis=1)
    count = np.zeros(shape, dtype=np.int32)
    np.add.at(count, tuple(ijk[keep].T), 1)
    occ = count >= min_voxel_points
    if min_voxel_points > 1:  # a sparse surface (a table top at a grazing angle) is one point per voxel
        from scipy.ndimage import convolve

        one = count >= 1
        nb = convolve(one.astype(np.int8), np.ones((3, 3, 3), np.int8), mode="constant") - one
        occ |= one & (nb >= 2)
    sdf = signed_distance_from_occupancy(occ, res).astype(np.float32).astype(np.float64)
    esdf = ESDF(origin, res, sdf)
    fr = grid.floor_resolution_m
    seen = _cells(floor_pts, forigin, fr, fshape) > 0
    xs = forigin[0] + fr * (np.arange(fshape[0]) + 0.5)
    ys = forigin[1] + fr * (np.arange(fshape[1]) + 0.5)
    for cx, cy, r in seen_discs:  # the scanner's blind disc: it stood on floor
        seen |= (xs[:, None] - cx) ** 2 + (ys[None, :] - cy) ** 2 <= r * r
    k = max(1, int(round(floor_gap_m / fr)))
    known = binary_closing(seen, np.ones((2 * k + 1, 2 * k + 1), bool)) | seen
    base = _voxel_footprint(occ, origin, res, grid.base_band_m, forigin, fr, fshape)
    body = _voxel_footprint(occ, origin, res, grid.body_band_m, forigin, fr, fshape)
    anything = _voxel_footprint(occ, origin, res, np.inf, forigin, fr, fshape)
    # floor shadowed by furniture is floor when seen floor and obstacles (walls above the
    # furniture included) close around it; cells under an obstacle are floor too (blocked)
    known = binary_fill_holes(known | anything)
    floor = FloorGrid(forigin, fr, known, base, base | body, grid.base_band_m, grid.body_band_m)
    found = detect_regions(occ, esdf, grid, categories=categories)
    regions = keep_reachable(found, floor, grid)
    inside = obstacle[keep][occ[tuple(ijk[keep].T)]]  # the points of occupied voxels only
    pts = voxel_first(inside, points_voxel_m).astype(np.float32).astype(np.float64)
    return SurfaceGrids(esdf, floor, occ, bounds, len(found), regions, pts)
