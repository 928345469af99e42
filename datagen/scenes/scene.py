"""The Scene: one object whatever its source (procedural, mesh import, point-cloud import).

A scene is its convex pieces (or, for a scan, its occupied voxels and points) plus what
is derived from them once: the signed distance grid, the floor plan and the task regions.
``build_grids`` is the one place that derivation happens for pieces, so a procedural
scene and an imported one are built the same way.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from planner.world.esdf import ESDF, signed_distance_from_occupancy
from planner.world.floor import FloorGrid

from . import voxelize
from .config import GridConfig
from .pieces import ConvexPieces

SCENE_KINDS = ("procedural", "mesh", "pointcloud")


@dataclass
class Region:
    """A task-sampling region: a usable horizontal surface. Targets go 3-20 cm above it."""

    category: str  # table, desk, counter, shelf, cabinet, surface (unknown furniture)
    z: float  # m, surface height
    center_xy: np.ndarray  # [2] m
    size_xy: np.ndarray  # [2] m, along the rectangle's own axes (yaw)
    yaw: float  # rad
    free_height: float  # m of free space above the surface (shelves: up to the next board)
    source: str = ""  # furniture or mesh node it lies on

    def __post_init__(self) -> None:
        self.center_xy = np.asarray(self.center_xy, dtype=np.float64).reshape(2)
        self.size_xy = np.asarray(self.size_xy, dtype=np.float64).reshape(2)
        self.z, self.yaw, self.free_height = float(self.z), float(self.yaw), float(self.free_height)

    def corners_xy(self) -> np.ndarray:
        """Rectangle corners ``[4, 2]`` (counter-clockwise)."""
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        h = self.size_xy / 2
        local = np.array([[-h[0], -h[1]], [h[0], -h[1]], [h[0], h[1]], [-h[0], h[1]]])
        return local @ np.array([[c, -s], [s, c]]).T + self.center_xy

    def sample(self, n: int, rng: np.random.Generator, height_m: tuple[float, float] = (0.03, 0.20)) -> np.ndarray:
        """``n`` points ``[n, 3]`` uniform over the rectangle, ``height_m`` above the surface
        (capped by the free height, keeping 2 cm below the board above)."""
        hi = min(height_m[1], max(height_m[0], self.free_height - 0.02))
        u = rng.uniform(-0.5, 0.5, size=(n, 2)) * self.size_xy
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        xy = u @ np.array([[c, -s], [s, c]]).T + self.center_xy
        z = self.z + rng.uniform(height_m[0], hi, size=n)
        return np.column_stack([xy, z])

    def to_dict(self) -> dict[str, Any]:
        return {
            "category": self.category,
            "z": _r(self.z),
            "center_xy": [_r(v) for v in self.center_xy],
            "size_xy": [_r(v) for v in self.size_xy],
            "yaw": _r(self.yaw),
            "free_height": _r(self.free_height),
            "source": self.source,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "Region":
        return cls(**d)


@dataclass
class Furniture:
    """One placed item (procedural) or mesh node (import): its footprint box and category."""

    name: str
    category: str
    center_xy: np.ndarray  # [2] m
    size: np.ndarray  # [3] m: length along yaw, width, height
    yaw: float

    def __post_init__(self) -> None:
        self.center_xy = np.asarray(self.center_xy, dtype=np.float64).reshape(2)
        self.size = np.asarray(self.size, dtype=np.float64).reshape(3)
        self.yaw = float(self.yaw)

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "category": self.category, "center_xy": [_r(v) for v in self.center_xy],
                "size": [_r(v) for v in self.size], "yaw": _r(self.yaw)}  # fmt: skip

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "Furniture":
        return cls(**d)


def _r(v: float) -> float:
    """Round for the JSON description (1e-9 m): stable text, exact enough for anything."""
    return round(float(v), 9)


@dataclass
class Scene:
    """A scene; see the module docstring and docs/ARCHITECTURE.md ("Scene API")."""

    id: str
    kind: str  # one of SCENE_KINDS
    seed: int | None
    params: dict[str, Any]  # generator / importer configuration and source
    bounds: np.ndarray  # [2, 3] m
    pieces: ConvexPieces
    esdf: ESDF
    floor: FloorGrid
    regions: list[Region] = field(default_factory=list)
    furniture: list[Furniture] = field(default_factory=list)
    rooms: list[list[float]] = field(default_factory=list)  # [xmin, ymin, xmax, ymax] per room
    boxes: np.ndarray | None = None  # [M, 2, 3] occupied-voxel boxes (point clouds)
    points: np.ndarray | None = None  # [P, 3] obstacle points (point clouds, reconstructions), downsampled
    # exact surface triangles (room reconstructions): (vertices [V, 3], faces [F, 3]), an fcl BVH mesh
    mesh: tuple[np.ndarray, np.ndarray] | None = None

    def __post_init__(self) -> None:
        if self.kind not in SCENE_KINDS:
            raise ValueError(f"scene kind must be one of {SCENE_KINDS}, got {self.kind!r}")
        self.bounds = np.asarray(self.bounds, dtype=np.float64).reshape(2, 3)
        self._world = None

    def collision_world(self):
        """The exact fcl world of this scene (built on first use, then kept)."""
        if self._world is None:
            from planner.world.collision import CollisionWorld

            self._world = CollisionWorld(list(self.pieces), self.boxes)
            if self.mesh is not None and len(self.mesh[1]):
                _add_bvh_mesh(self._world, *self.mesh)
        return self._world

    def sample_surface_points(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """``n`` points ``[n, 3]`` on obstacle surfaces (observations' scene points).

        Pieces: area-weighted uniform samples on their triangles, dropping samples buried
        more than a voxel inside the obstacles (faces where two pieces meet: a shelf
        board inside its side panels, wall ends inside walls), which no sensor could see.
        Point clouds: a random subset of the stored, downsampled points (with repeats
        when fewer)."""
        if self.points is not None and len(self.points):
            idx = rng.choice(len(self.points), size=n, replace=len(self.points) < n)
            return self.points[idx].copy()
        v, f = self.pieces.vertices, self.pieces.faces
        if len(f) == 0 or n <= 0:
            return np.zeros((0, 3))
        offs = np.repeat(self.pieces.vert_start[:-1], np.diff(self.pieces.face_start))
        tri = v[f + offs[:, None]]  # [F, 3, 3]
        area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
        prob = area / area.sum()
        out: list[np.ndarray] = []
        have = 0
        for _ in range(20):
            m = 2 * (n - have) + 16
            pick = rng.choice(len(tri), size=m, p=prob)
            a, b = rng.random((2, m))
            flip = a + b > 1
            a[flip], b[flip] = 1 - a[flip], 1 - b[flip]
            t = tri[pick]
            p = t[:, 0] + a[:, None] * (t[:, 1] - t[:, 0]) + b[:, None] * (t[:, 2] - t[:, 0])
            p = p[self.esdf.query(p) >= -self.esdf.resolution]
            out.append(p)
            have += len(p)
            if have >= n:
                break
        return np.concatenate(out)[:n]

    def description(self) -> dict[str, Any]:
        """The ``scene.json`` content (everything but the arrays)."""
        return {
            "id": self.id,
            "kind": self.kind,
            "seed": self.seed,
            "params": self.params,
            "bounds": [[_r(v) for v in row] for row in self.bounds],
            "rooms": [[_r(v) for v in r] for r in self.rooms],
            "furniture": [f.to_dict() for f in self.furniture],
            "regions": [r.to_dict() for r in self.regions],
            "counts": {"pieces": len(self.pieces), "boxes": 0 if self.boxes is None else int(len(self.boxes)),
                       "points": 0 if self.points is None else int(len(self.points)),
                       "mesh_faces": 0 if self.mesh is None else int(len(self.mesh[1]))},  # fmt: skip
        }


def _add_bvh_mesh(world, vertices: np.ndarray, faces: np.ndarray) -> None:
    """Add one triangle mesh to a ``CollisionWorld`` as an fcl BVH (OBBRSS) model: a room
    reconstruction is a surface, not a solid, and its exact triangles are the truth the
    labeller checks against (convex hulls of a whole-room surface fill the room)."""
    import fcl

    m = fcl.BVHModel()
    v = np.ascontiguousarray(vertices, dtype=np.float64)
    f = np.ascontiguousarray(faces, dtype=np.int32)
    m.beginModel(len(v), len(f))
    m.addSubModel(v, f)
    m.endModel()
    obj = fcl.CollisionObject(m, fcl.Transform())
    world.objects.append(obj)
    world.manager.registerObject(obj)
    world.manager.setup()


def grid_frame(bounds: np.ndarray, grid: GridConfig) -> tuple[np.ndarray, tuple[int, int, int], np.ndarray, tuple[int, int]]:
    """ESDF origin and shape, floor origin and shape, for a scene with xy ``bounds``.

    Origins are snapped to multiples of the resolution so the grids do not move when a
    bound moves by less than a voxel (and so two runs give identical grids)."""
    r = grid.esdf_resolution_m
    lo = np.floor((bounds[0, :2] - grid.esdf_margin_m) / r) * r
    hi = np.ceil((bounds[1, :2] + grid.esdf_margin_m) / r) * r
    z0 = np.floor(grid.esdf_z_min_m / r) * r
    nz = int(np.ceil((grid.esdf_z_max_m - z0) / r - 1e-9)) + 1
    n = np.round((hi - lo) / r).astype(int) + 1
    origin = np.array([lo[0], lo[1], z0])
    fr = grid.floor_resolution_m
    flo = np.floor(bounds[0, :2] / fr) * fr
    fn = np.ceil((bounds[1, :2] - flo) / fr - 1e-9).astype(int)
    return origin, (int(n[0]), int(n[1]), nz), flo, (int(fn[0]), int(fn[1]))


def build_grids(pieces: ConvexPieces, bounds: np.ndarray, known_floor, grid: GridConfig, with_labels: bool = False):
    """ESDF and floor grid from convex pieces -> ``(esdf, floor, occupancy, labels)``.

    ``known_floor(origin_xy, resolution, shape) -> bool [nx, ny]`` says where floor exists.
    ESDF values are rounded to float32 once here, so a saved and reloaded scene is equal
    to the freshly built one."""
    origin, shape, forigin, fshape = grid_frame(bounds, grid)
    occ, labels = voxelize.occupancy(pieces, origin, grid.esdf_resolution_m, shape, with_labels=True)
    sdf = signed_distance_from_occupancy(occ, grid.esdf_resolution_m).astype(np.float32).astype(np.float64)
    esdf = ESDF(origin, grid.esdf_resolution_m, sdf)
    fr = grid.floor_resolution_m
    obstacle = voxelize.footprint(pieces, forigin, fr, fshape, 0.0, grid.base_band_m)
    obstacle_body = voxelize.footprint(pieces, forigin, fr, fshape, 0.0, grid.body_band_m)
    floor = FloorGrid(forigin, fr, known_floor(forigin, fr, fshape), obstacle, obstacle_body, grid.base_band_m, grid.body_band_m)
    return esdf, floor, occ, (labels if with_labels else None)


def known_from_rects(rects: list[list[float]]):
    """A ``known_floor`` callback: floor exists inside these ``[xmin, ymin, xmax, ymax]``."""

    def known(origin_xy: np.ndarray, res: float, shape: tuple[int, int]) -> np.ndarray:
        xs = origin_xy[0] + res * (np.arange(shape[0]) + 0.5)
        ys = origin_xy[1] + res * (np.arange(shape[1]) + 0.5)
        out = np.zeros(shape, dtype=bool)
        for x0, y0, x1, y1 in rects:
            out |= ((xs >= x0) & (xs <= x1))[:, None] & ((ys >= y0) & (ys <= y1))[None, :]
        return out

    return known
