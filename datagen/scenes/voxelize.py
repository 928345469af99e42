"""Occupancy of convex pieces on a voxel grid and on the floor grid.

Rule (what ``planner.world.esdf.signed_distance_from_occupancy`` expects): a node is
occupied when the cube of side ``resolution`` centred on it touches a piece. Tested with
the piece's face planes as separating axes plus its bounding box: a cube touches a convex
polytope iff no axis separates them, and the face normals and the coordinate axes are
all but the edge-edge ones, so the test is conservative (a cube near an edge may be
marked too) and never loses a piece thinner than a voxel: a 4 cm chair leg stays in a 5 cm
grid. Pieces are solid: the inside is filled, not just the surface.
"""

from __future__ import annotations

import numpy as np

from .pieces import ConvexPieces


def _index_range(lo: float, hi: float, origin: float, res: float, n: int, half: float) -> tuple[int, int]:
    """Node indices whose cell [x - half, x + half] overlaps [lo, hi]."""
    i0 = int(np.ceil((lo - half - origin) / res - 1e-9))
    i1 = int(np.floor((hi + half - origin) / res + 1e-9))
    return max(i0, 0), min(i1, n - 1)


def _mark_boxes(
    pieces: ConvexPieces, origin: np.ndarray, res: np.ndarray, shape: tuple[int, ...], half: np.ndarray, out: np.ndarray, labels: np.ndarray | None
) -> None:
    """Mark nodes whose box (half extents ``half``) touches each piece. 3-D grids."""
    for p in range(len(pieces)):
        v, _ = pieces.piece(p)
        lo, hi = v.min(0), v.max(0)
        rng = [_index_range(lo[a], hi[a], origin[a], res[a], shape[a], half[a]) for a in range(3)]
        if any(r[0] > r[1] for r in rng):
            continue
        axes = [origin[a] + res[a] * np.arange(rng[a][0], rng[a][1] + 1) for a in range(3)]
        A, b = pieces.halfspaces(p)
        support = np.abs(A) @ half  # [f] extent of the cell along each face normal
        X, Y, Z = np.meshgrid(*axes, indexing="ij")
        s = A[:, 0, None, None, None] * X + A[:, 1, None, None, None] * Y + A[:, 2, None, None, None] * Z
        hit = np.all(s - (b + support)[:, None, None, None] <= 1e-12, axis=0)
        sl = tuple(slice(r[0], r[1] + 1) for r in rng)
        out[sl] |= hit
        if labels is not None:
            labels[sl][hit] = pieces.label[p]


def occupancy(pieces: ConvexPieces, origin: np.ndarray, resolution: float, shape: tuple[int, int, int], with_labels: bool = False):
    """Bool ``[nx, ny, nz]`` occupancy of nodes ``origin + resolution * (i, j, k)``;
    with ``with_labels`` also the label of (one of) the pieces at each node (-1: free)."""
    occ = np.zeros(shape, dtype=bool)
    labels = np.full(shape, -1, dtype=np.int32) if with_labels else None
    res = np.full(3, float(resolution))
    _mark_boxes(pieces, np.asarray(origin, float), res, shape, res / 2, occ, labels)
    return (occ, labels) if with_labels else occ


def footprint(pieces: ConvexPieces, origin_xy: np.ndarray, resolution: float, shape: tuple[int, int], z_lo: float, z_hi: float) -> np.ndarray:
    """Bool ``[nx, ny]``: floor cells whose column over ``[z_lo, z_hi]`` touches a piece.

    Cells are ``origin + res * [i, i+1)`` (the floor grid convention), so the cell
    centres are shifted half a cell from the 3-D node rule.
    """
    out = np.zeros(tuple(shape) + (1,), dtype=bool)
    res = np.array([resolution, resolution, z_hi - z_lo])
    origin = np.array([origin_xy[0] + resolution / 2, origin_xy[1] + resolution / 2, (z_lo + z_hi) / 2])
    _mark_boxes(pieces, origin, res, tuple(shape) + (1,), res / 2, out, None)
    return out[:, :, 0]


def rasterize_triangles_2d(tris_xy: np.ndarray, origin: np.ndarray, res: float, shape: tuple[int, int]) -> np.ndarray:
    """Cells whose centre lies in any of the triangles ``[T, 3, 2]``."""
    out = np.zeros(shape, dtype=bool)
    for t in tris_xy:
        lo = np.clip(np.floor((t.min(0) - origin) / res).astype(int), 0, np.asarray(shape) - 1)
        hi = np.clip(np.ceil((t.max(0) - origin) / res).astype(int), 0, np.asarray(shape) - 1)
        xs = origin[0] + res * (np.arange(lo[0], hi[0] + 1) + 0.5)
        ys = origin[1] + res * (np.arange(lo[1], hi[1] + 1) + 0.5)
        P = np.stack(np.meshgrid(xs, ys, indexing="ij"), -1)
        a, b, c = t
        v0, v1 = b - a, c - a
        den = v0[0] * v1[1] - v0[1] * v1[0]
        if abs(den) < 1e-12:
            continue
        d = P - a
        u = (d[..., 0] * v1[1] - d[..., 1] * v1[0]) / den
        v = (v0[0] * d[..., 1] - v0[1] * d[..., 0]) / den
        out[lo[0] : hi[0] + 1, lo[1] : hi[1] + 1] |= (u >= -1e-9) & (v >= -1e-9) & (u + v <= 1 + 1e-9)
    return out
