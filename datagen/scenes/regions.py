"""Task-sampling regions: which surfaces exist, and which of them the robot can reach.

Procedural furniture knows its surfaces; imported scenes do not, so ``detect_regions``
finds them in the voxel occupancy: an occupied voxel with free space above it is a
surface voxel; 26-connected groups of surface voxels one or two voxels thick form one
horizontal surface (a thicker group is split into its flat parts, ``_flat_parts``), fitted with a rectangle in its principal axes (5th-95th percentile of
the voxel centres, so a stray voxel does not inflate it). Both paths end in
``keep_reachable``: a region stays when the free floor (base centre, circumscribed
radius) comes within ``region_reach_m`` of it and it is big and open enough.
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import distance_transform_edt, label

from planner.world.esdf import ESDF
from planner.world.floor import FloorGrid

from .config import GridConfig
from .scene import Region

#: Mesh node name fragments -> region category (first match wins; None: not a task surface).
NAME_CATEGORIES: list[tuple[tuple[str, ...], str | None]] = [
    (("chair", "sofa", "couch", "bed", "stool", "wall", "door", "window", "curtain", "light", "chandelier", "portrait",
      "tv_", "trash", "tableware", "utensil", "seasoning", "tablet", "aircon", "camera", "dumbbell", "fitness", "vase", "handle", "rangehood"), None),
    (("shelf", "bookcase", "bookshelf", "rack", "wardrobe"), "shelf"),
    (("counter", "kitchen", "cooking", "bench", "sink"), "counter"),
    (("desk",), "desk"),
    (("table",), "table"),
    (("cabinet", "stand", "drawer", "dresser", "fridge", "refrigerator"), "cabinet"),
]  # fmt: skip


def category_for_name(name: str) -> str | None:
    """Region category of a mesh node name; "surface" when the name says nothing."""
    low = name.lower()
    for keys, cat in NAME_CATEGORIES:
        if any(k in low for k in keys):
            return cat
    return "surface"


def keep_reachable(regions: list[Region], floor: FloorGrid, grid: GridConfig) -> list[Region]:
    """Regions within the height range, large and open enough, near the base's free floor."""
    free = floor.largest_component()
    if not free.any():
        return []
    # distance (m) from each cell to the nearest free cell of the largest component
    dist = distance_transform_edt(~free, sampling=floor.resolution)
    out = []
    for r in regions:
        if not (grid.region_z_range_m[0] <= r.z <= grid.region_z_range_m[1]):
            continue
        if min(r.size_xy) < grid.region_min_side_m or r.free_height < grid.region_min_free_height_m:
            continue
        free_h = min(r.free_height, grid.esdf_z_max_m - r.z)
        if free_h < grid.region_min_free_height_m:
            continue
        # sample the rectangle (cell spacing) and ask the nearest free floor distance
        n = np.maximum(2, np.ceil(r.size_xy / floor.resolution).astype(int) + 1)
        u = np.stack(np.meshgrid(np.linspace(-0.5, 0.5, n[0]), np.linspace(-0.5, 0.5, n[1]), indexing="ij"), -1).reshape(-1, 2)
        c, s = np.cos(r.yaw), np.sin(r.yaw)
        xy = (u * r.size_xy) @ np.array([[c, -s], [s, c]]).T + r.center_xy
        ij = np.clip(floor.world_to_cell(xy), 0, np.asarray(floor.shape) - 1)
        if dist[ij[:, 0], ij[:, 1]].min() <= grid.region_reach_m:
            out.append(Region(r.category, r.z, r.center_xy, r.size_xy, r.yaw, free_h, r.source))
    return out


def detect_regions(
    occ: np.ndarray,
    esdf: ESDF,
    grid: GridConfig,
    labels: np.ndarray | None = None,
    label_names: list[str] | None = None,
    categories: tuple[str, ...] = ("table", "desk", "counter", "shelf", "cabinet", "surface"),
) -> list[Region]:
    """Horizontal surfaces in an occupancy grid ``[nx, ny, nz]`` (nodes of ``esdf``)."""
    res = esdf.resolution
    z_nodes = esdf.node_positions(2)
    k_lo = int(np.searchsorted(z_nodes, grid.region_z_range_m[0] - res))
    k_hi = int(np.searchsorted(z_nodes, grid.region_z_range_m[1] + res))
    need = max(1, int(np.ceil(grid.region_min_free_height_m / res)))
    # free run above each voxel (capped at `need`): surface = occupied with `need` free above
    free = ~occ
    above_free = np.ones(occ.shape, dtype=bool)
    for m in range(1, need + 1):
        shifted = np.ones(occ.shape, dtype=bool)
        shifted[:, :, :-m] = free[:, :, m:]
        above_free &= shifted
    top = occ & above_free
    top[:, :, :k_lo] = False
    top[:, :, k_hi:] = False
    comp, n = label(top, structure=np.ones((3, 3, 3), dtype=int))
    if n == 0:
        return []
    regions = []
    min_cells = (grid.region_min_side_m / res) ** 2
    idx = np.argwhere(comp > 0)
    ids = comp[idx[:, 0], idx[:, 1], idx[:, 2]]
    order = np.argsort(ids, kind="stable")
    idx, ids = idx[order], ids[order]
    splits = np.flatnonzero(np.diff(ids)) + 1
    for cells in (part for comp_cells in np.split(idx, splits) for part in _flat_parts(comp_cells, min_cells)):
        cat, source = "surface", ""
        if labels is not None and label_names is not None:
            lab = labels[cells[:, 0], cells[:, 1], cells[:, 2]]
            lab = lab[lab >= 0]
            if len(lab):
                source = label_names[int(np.bincount(lab).argmax())]
                cat = category_for_name(source)
        if cat is None or cat not in categories:
            continue
        xy = esdf.origin[:2] + res * cells[:, :2]
        z = float(np.median(esdf.origin[2] + res * cells[:, 2])) + res / 2  # top of the voxel
        rect = _rectangle(xy, res)
        if rect is None:
            continue
        center, size, yaw = rect
        # free height: free voxels above the surface voxels, 10th percentile over the surface
        col = free[cells[:, 0], cells[:, 1], :]
        ks = cells[:, 2]
        heights = []
        for c_free, k in zip(col, ks):
            run = c_free[k + 1 :]
            stop = np.flatnonzero(~run)
            heights.append((stop[0] if len(stop) else len(run)) * res)
        regions.append(Region(cat, z, center, size, yaw, float(np.percentile(heights, 10)), source))
    return regions


def _flat_parts(cells: np.ndarray, min_cells: float):
    """Horizontal parts (at most 3 voxel levels thick) of one 26-connected group of surface
    voxels. A group thicker than that is not dropped whole: on real geometry a desk top
    touches the monitor on it, a counter the cabinet above it, and scanner noise thickens a
    surface, so each dense 3-level window is taken out and split into its 8-connected
    parts in the plane; sloped surfaces leave only thin strips, which the size rule drops."""
    if len(cells) < min_cells:
        return
    if np.ptp(cells[:, 2]) <= 2:
        yield cells
        return
    rest = cells
    while len(rest) >= min_cells:
        ks, counts = np.unique(rest[:, 2], return_counts=True)
        win = np.array([counts[np.abs(ks - k) <= 1].sum() for k in ks])
        if win.max() < min_cells:
            return
        k = ks[int(np.argmax(win))]
        sel = np.abs(rest[:, 2] - k) <= 1
        part, rest = rest[sel], rest[~sel]
        lo = part[:, :2].min(0)
        plane = np.zeros(tuple(np.ptp(part[:, :2], axis=0) + 1), dtype=bool)
        plane[tuple((part[:, :2] - lo).T)] = True
        lab, n = label(plane, structure=np.ones((3, 3), dtype=int))
        ids = lab[tuple((part[:, :2] - lo).T)]
        for c in range(1, n + 1):
            sub_cells = part[ids == c]
            if len(sub_cells) >= min_cells:
                yield sub_cells


def _rectangle(xy: np.ndarray, res: float):
    """Rectangle (center, size, yaw) over points ``[n, 2]`` in their principal axes."""
    mean = xy.mean(0)
    d = xy - mean
    if len(xy) < 3:
        return None
    w, V = np.linalg.eigh(d.T @ d)
    axis = V[:, 1]
    yaw = float(np.arctan2(axis[1], axis[0]))
    yaw = (yaw + np.pi / 2) % np.pi - np.pi / 2  # a rectangle's yaw is defined modulo pi
    c, s = np.cos(yaw), np.sin(yaw)
    uv = d @ np.array([[c, -s], [s, c]])
    lo, hi = np.percentile(uv, 5, axis=0), np.percentile(uv, 95, axis=0)
    size = hi - lo
    if np.any(size < res):
        return None
    mid = (lo + hi) / 2
    center = mean + np.array([c * mid[0] - s * mid[1], s * mid[0] + c * mid[1]])
    return center, size, yaw
