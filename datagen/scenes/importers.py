"""Imported scenes: rooms given as mesh files, and real point-cloud maps.

All end in the same ``Scene`` as a procedural room (ESDF, floor plan, regions, an fcl
world), so everything downstream works on them unchanged. Three kinds of input:

* object meshes (OBJ, GLB/GLTF, PLY, STL; ``units`` and ``up`` options), e.g. a modelled
  house with one node per model: each node at its world pose, floor/carpet nodes and thin
  slabs at z ~ 0 dropped (their footprint says where floor exists), the floor top moved to
  z = 0, each node reduced to convex pieces (``convex.py``: hulls where exact enough,
  coacd in parallel where not); regions found in the voxel occupancy, named after nodes;
* room reconstructions (one fused surface: TSDF, Replica, ScanNet style; detected or
  forced with ``reconstruction``): never decomposed; the exact triangles are the fcl
  geometry (a BVH mesh), the floor is found and levelled from the surface
  (``levelling.py``), ceiling and floor triangles are cut, and ESDF, floor plan and
  regions come from surface samples (``surface.py``);
* point-cloud maps (PCD incl. binary_compressed, PLY, XYZ): cropped to ``crop_radius_m``
  around the scanner, thinned to 2.5 cm, outliers removed, levelled (``levelling.py``),
  then ``surface.py``; fcl gets one tight box per vertical run of occupied voxels.

An input that gives no usable scene (empty, unreadable, NaN points, wrong units, no
floor, no free floor for the base, no reachable task surface) raises ``DatagenError``
with one line, before anything is written.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np

from datagen.errors import DatagenError
from planner.world.floor import FloorGrid

from .config import UNIT_SCALE, ImportConfig
from .convex import CoacdParams, DecompositionStats, assemble_pieces, plan_pieces
from .pcd import read_points
from .pieces import PieceBuilder
from .levelling import find_floor
from .regions import category_for_name, detect_regions, keep_reachable
from .scene import Furniture, Scene, build_grids
from .surface import build_surface_grids, voxel_first
from .voxelize import rasterize_triangles_2d

MESH_SUFFIXES = {".obj", ".glb", ".gltf", ".ply", ".stl", ".off", ".dae"}
POINT_SUFFIXES = {".pcd", ".ply", ".xyz"}
MIN_EXTENT_M = 1.0
MIN_FREE_FLOOR_M2 = 1.0  # less than this for the base: not a room the robot can work in


def scene_name(path: Path, name: str | None) -> str:
    raw = name or Path(path).stem
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", raw).strip("_") or "scene"


def _check_file(path: Path) -> Path:
    path = Path(path)
    if not path.is_file():
        raise DatagenError(f"{path}: no such file")
    if path.stat().st_size == 0:
        raise DatagenError(f"{path}: file is empty")
    return path


def _up_rotation(up: str) -> np.ndarray:
    """Rotation taking the file's up axis to +z (y-up: +90 deg about x)."""
    if up == "z":
        return np.eye(3)
    return np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


def _check_extent(path: Path, lo: np.ndarray, hi: np.ndarray, cfg: ImportConfig) -> None:
    ext = float(np.max(hi - lo))
    if not np.isfinite(ext):
        raise DatagenError(f"{path}: coordinates are not finite")
    if ext > cfg.grid.max_extent_m:
        raise DatagenError(f"{path}: scene is {ext:.0f} m across (limit {cfg.grid.max_extent_m:.0f} m): wrong --units? (given {cfg.units!r})")
    if ext < MIN_EXTENT_M:
        raise DatagenError(f"{path}: scene is {ext:.3f} m across (a room is at least {MIN_EXTENT_M} m): wrong --units? (given {cfg.units!r})")


# ----------------------------------------------------------------------------- meshes
def load_mesh_nodes(path: Path, cfg: ImportConfig) -> list[tuple[str, "object"]]:
    """World-frame ``(node name, trimesh.Trimesh)`` of every mesh node, units and up applied."""
    import trimesh

    path = _check_file(path)
    try:
        scene = trimesh.load(path, force="scene")
    except Exception as e:
        raise DatagenError(f"{path}: cannot read mesh ({type(e).__name__}: {e})") from None
    M = np.eye(4)
    M[:3, :3] = _up_rotation(cfg.up) * UNIT_SCALE[cfg.units]
    nodes = []
    for node in scene.graph.nodes_geometry:
        T, geom = scene.graph[node]
        g = scene.geometry.get(geom)
        if g is None or not hasattr(g, "faces") or len(g.faces) == 0:
            continue
        m = g.copy()
        m.apply_transform(M @ T)
        nodes.append((str(node), m))
    if not nodes:
        raise DatagenError(f"{path}: contains no triangles")
    return nodes


def _is_floor(name: str, mesh, cfg: ImportConfig) -> bool:
    lo, hi = mesh.bounds
    low = name.lower()
    return any(k in low for k in cfg.floor_names) or (hi[2] - lo[2] < cfg.floor_slab_m and hi[2] < cfg.floor_slab_m)


def import_mesh(path: Path, cfg: ImportConfig | None = None, name: str | None = None, use_cache: bool = True,
                progress: bool = False, workers: int = 0) -> Scene:
    """A scene from a mesh file (see the module docstring)."""
    cfg = cfg or ImportConfig()
    path = Path(path)
    nodes = load_mesh_nodes(path, cfg)
    lo = np.min([m.bounds[0] for _, m in nodes], axis=0)
    hi = np.max([m.bounds[1] for _, m in nodes], axis=0)
    _check_extent(path, lo, hi, cfg)
    if _is_reconstruction(nodes, cfg, lo, hi):
        return import_reconstruction(path, nodes, cfg, name, progress)
    floors = [(n, m) for n, m in nodes if _is_floor(n, m, cfg)]
    objects = [(n, m) for n, m in nodes if not _is_floor(n, m, cfg)]
    if not objects:
        raise DatagenError(f"{path}: every node is floor; nothing to collide with")
    z0 = float(np.median([m.bounds[1][2] for _, m in floors])) if floors else float(lo[2])
    shift = np.array([0.0, 0.0, -z0])
    params = CoacdParams(threshold=cfg.coacd_threshold, max_convex_hull=cfg.coacd_max_pieces)
    stats = DecompositionStats()
    out = PieceBuilder()
    furniture = []
    plans = []
    for n, m in objects:
        m.apply_translation(shift)
        plans.append(plan_pieces(m, cfg.convex_fill, stats, small_m=cfg.small_object_m))
    workers = workers or (os.cpu_count() or 1)
    for (n, m), node_pieces in zip(objects, assemble_pieces(plans, params, stats, use_cache, workers, progress)):
        for v, f in node_pieces:
            out.add(v, f, n)
        b = m.bounds
        furniture.append(Furniture(n, category_for_name(n) or "object", (b[0, :2] + b[1, :2]) / 2, b[1] - b[0], 0.0))
    pieces = out.build()
    bounds = pieces.bounds()
    bounds[0, 2], bounds[1, 2] = 0.0, max(bounds[1, 2], 0.0)

    def known(origin_xy, res, shape):
        if not floors:
            return np.ones(shape, dtype=bool)
        tris = np.concatenate([m.triangles[:, :, :2] for _, m in floors])
        return rasterize_triangles_2d(tris, origin_xy, res, shape)

    esdf, floor, occ, labels = build_grids(pieces, bounds, known, cfg.grid, with_labels=True)
    regions = detect_regions(occ, esdf, cfg.grid, labels, pieces.labels, cfg.region_categories)
    candidates = len(regions)
    regions = keep_reachable(regions, floor, cfg.grid)
    _check_usable(path, floor, regions, candidates)
    nm = scene_name(path, name)
    desc = {"importer": "mesh", "source": str(path.name), "config": cfg.to_dict(), "floor_nodes": [n for n, _ in floors],
            "z_shift": float(shift[2]), "decomposition": stats.__dict__}  # fmt: skip
    return Scene(f"mesh-{nm}", "mesh", None, desc, bounds, pieces, esdf, floor, regions, furniture)


# ----------------------------------------------------------------------------- surfaces
def sample_triangles(tris: np.ndarray, spacing: float, seed: int = 0) -> np.ndarray:
    """Points ``[P, 3]`` on triangles ``[T, 3, 3]`` about ``spacing`` apart: 2 area / spacing^2
    uniform samples per triangle (seeded) plus points every ``spacing`` along every edge, so
    slivers and thin parts are not lost. Cost is proportional to area and edge length (a
    barycentric grid per triangle costs edge length squared: slivers made millions)."""
    tris = np.asarray(tris, dtype=np.float64)
    if len(tris) == 0:
        return np.zeros((0, 3))
    rng = np.random.default_rng(seed)
    area = 0.5 * np.linalg.norm(np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0]), axis=1)
    k = np.ceil(2 * area / spacing**2).astype(np.int64)
    owner = np.repeat(np.arange(len(tris)), k)
    a, b = rng.random((2, len(owner)))
    flip = a + b > 1
    a[flip], b[flip] = 1 - a[flip], 1 - b[flip]
    t = tris[owner]
    inner = t[:, 0] + a[:, None] * (t[:, 1] - t[:, 0]) + b[:, None] * (t[:, 2] - t[:, 0])
    e0 = tris.reshape(-1, 3)
    e1 = tris[:, [1, 2, 0]].reshape(-1, 3)
    n = np.ceil(np.linalg.norm(e1 - e0, axis=1) / spacing).astype(np.int64) + 1
    own = np.repeat(np.arange(len(e0)), n)
    u = (np.arange(len(own)) - np.repeat(np.cumsum(n) - n, n)) / np.repeat(np.maximum(n - 1, 1), n)
    edges = e0[own] + u[:, None] * (e1[own] - e0[own])
    return np.concatenate([inner, edges])


def _floor_band(fit, cfg: ImportConfig) -> float:
    return max(cfg.floor_drop_m, 3.0 * fit.residual_m)


def _surface_scene(sid: str, kind: str, desc: dict, obstacle: np.ndarray, floor_pts: np.ndarray, cfg: ImportConfig,
                   path: Path, seen_discs=(), min_voxel_points: int = 1, **geometry) -> Scene:
    """The scene of levelled surface points (``surface.py``); a scene nobody could use is an error."""
    g = build_surface_grids(obstacle, floor_pts, cfg.grid, floor_gap_m=cfg.floor_gap_m, min_voxel_points=min_voxel_points,
                            points_voxel_m=cfg.points_voxel_m, categories=cfg.region_categories, seen_discs=seen_discs)
    _check_usable(path, g.floor, g.regions, g.candidates)
    desc["surface_candidates"] = g.candidates
    if kind == "pointcloud":
        geometry["boxes"] = _column_boxes(g.occupancy, g.esdf.origin, g.esdf.resolution, obstacle)
    return Scene(sid, kind, None, desc, g.bounds, PieceBuilder().build(), g.esdf, g.floor, g.regions, points=g.points, **geometry)


def _check_usable(path: Path, floor: FloorGrid, regions: list, candidates: int) -> None:
    free = floor.free_area_m2()
    if free < MIN_FREE_FLOOR_M2:
        raise DatagenError(f"{path}: {free:.2f} m^2 of free floor for the base (need {MIN_FREE_FLOOR_M2:g}); "
                           "no floor, or the floor is cluttered everywhere")
    if not regions:
        raise DatagenError(f"{path}: no reachable task surface ({candidates} horizontal surfaces found, none at "
                           "0.25-1.5 m with free space above and free floor within reach)")


def _is_reconstruction(nodes: list, cfg: ImportConfig, lo: np.ndarray, hi: np.ndarray) -> bool:
    """One node holding most of the faces and spanning the scene: a fused room surface."""
    if cfg.reconstruction != "auto":
        return cfg.reconstruction == "yes"
    faces = np.array([len(m.faces) for _, m in nodes])
    big = int(np.argmax(faces))
    b = nodes[big][1].bounds
    span = (b[1, :2] - b[0, :2]) / np.maximum(hi[:2] - lo[:2], 1e-9)
    return len(nodes) <= 5 and faces[big] >= 0.5 * faces.sum() and bool(np.all(span >= 0.8))


def import_reconstruction(path: Path, nodes: list, cfg: ImportConfig, name: str | None, progress: bool = False) -> Scene:
    """A room reconstruction: its triangles kept exactly (fcl BVH), the floor found and
    levelled from the surface, the ceiling and the floor itself cut from the obstacles."""
    import trimesh

    steps = _Steps(progress, 4, f"import {path.name}")
    mesh = trimesh.util.concatenate([m for _, m in nodes])
    v, f = np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int64)
    area = float(mesh.area)
    samples = sample_triangles(v[f], cfg.surface_sample_m)
    steps.done("sampled")
    fit = find_floor(samples, max_tilt_deg=cfg.max_tilt_deg, inlier_m=cfg.floor_inlier_m, what=f"{path}: mesh")
    steps.done("floor")
    v, samples = fit.apply(v), fit.apply(samples)
    band = _floor_band(fit, cfg)
    z = v[f][:, :, 2]
    keep = (z.min(1) < cfg.ceiling_m) & ~(np.abs(z).max(1) <= band)  # ceiling and floor cut
    faces = f[keep]
    used = np.unique(faces)
    remap = np.full(len(v), -1, np.int64)
    remap[used] = np.arange(len(used))
    zs = samples[:, 2]
    obstacle = samples[(zs > band) & (zs < cfg.ceiling_m)]
    floor_pts = samples[np.abs(zs) <= band]
    nm = scene_name(path, name)
    desc = {"importer": "mesh", "mode": "reconstruction", "source": str(path.name), "config": cfg.to_dict(),
            "faces_in": int(len(f)), "faces_kept": int(len(faces)), "surface_area_m2": round(area, 3),
            "floor_band_m": round(band, 6), "level": fit.to_dict()}  # fmt: skip
    scene = _surface_scene(f"mesh-{nm}", "mesh", desc, obstacle, floor_pts, cfg, path,
                           mesh=(v[used], remap[faces].astype(np.int32)))
    steps.done("grids")
    steps.close()
    return scene


# ----------------------------------------------------------------------------- point clouds
def remove_outliers(points: np.ndarray, k: int, std: float) -> np.ndarray:
    """Statistical outlier removal (as PCL's / Open3D's): keep points whose mean distance to
    their ``k`` nearest neighbours is within ``std`` standard deviations of the mean."""
    if std <= 0 or len(points) <= k:
        return points
    from scipy.spatial import cKDTree

    d, _ = cKDTree(points).query(points, k=k + 1, workers=-1)
    m = d[:, 1:].mean(1)
    return points[m <= m.mean() + std * m.std()]


def level_floor(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation and shift putting the floor plane at z = 0 -> ``(R [3, 3], t [3])`` (``levelling.find_floor``)."""
    fit = find_floor(points, what="point cloud")
    return fit.R, fit.t


BOX_PAD_M = 0.01  # point boxes reach this far past their points (scanner noise, the gaps between returns)


def _column_boxes(occ: np.ndarray, origin: np.ndarray, res: float, points: np.ndarray | None = None) -> np.ndarray:
    """One box ``[2, 3]`` per vertical run of occupied voxels (cells centred on nodes).

    With ``points``: each box is the bounding box of the run's points padded by
    ``BOX_PAD_M`` (clipped to the run's cells). Whole voxel cubes reach up to half a voxel
    past the surface the scanner saw, further than the ESDF (distance to the nearest
    occupied node) says, so the labeller found collisions the optimizer could not see:
    in the PCL scan 4 of 10 expert plans failed that way."""
    padded = np.concatenate([np.zeros(occ.shape[:2] + (1,), bool), occ, np.zeros(occ.shape[:2] + (1,), bool)], axis=2)
    d = np.diff(padded.astype(np.int8), axis=2)
    starts = np.argwhere(d == 1)
    ends = np.argwhere(d == -1)  # same (i, j) order, same count
    lo = origin + res * (starts - 0.5)
    hi = origin + res * (np.column_stack([ends[:, :2], ends[:, 2] - 1]) + 0.5)
    if points is None or len(starts) == 0:
        return np.stack([lo, hi], axis=1)
    run = np.full(occ.shape, -1, dtype=np.int64)
    for r, (s, e) in enumerate(zip(starts, ends)):
        run[s[0], s[1], s[2]: e[2]] = r
    ijk = np.round((points - origin) / res).astype(np.int64)
    ok = np.all((ijk >= 0) & (ijk < np.asarray(occ.shape)), axis=1)
    rid = run[tuple(ijk[ok].T)]
    p = points[ok][rid >= 0]
    rid = rid[rid >= 0]
    plo = np.full((len(starts), 3), np.inf)
    phi = np.full((len(starts), 3), -np.inf)
    np.minimum.at(plo, rid, p)
    np.maximum.at(phi, rid, p)
    seen = np.isfinite(plo[:, 0])
    lo[seen] = np.maximum(lo[seen], plo[seen] - BOX_PAD_M)
    hi[seen] = np.minimum(hi[seen], phi[seen] + BOX_PAD_M)
    return np.stack([lo, hi], axis=1)


def import_point_cloud(path: Path, cfg: ImportConfig | None = None, name: str | None = None, progress: bool = False) -> Scene:
    """A scene from a point-cloud map (see the module docstring)."""
    cfg = cfg or ImportConfig()
    path = _check_file(Path(path))
    steps = _Steps(progress, 4, f"import {path.name}")
    pts = read_points(path)
    if len(pts) == 0:
        raise DatagenError(f"{path}: point cloud has no points")
    bad = ~np.isfinite(pts).all(axis=1)
    if bad.any():
        raise DatagenError(f"{path}: {int(bad.sum())} of {len(pts)} points are NaN or infinite; clean the map first")
    n_in = len(pts)
    pts = (pts @ _up_rotation(cfg.up).T) * UNIT_SCALE[cfg.units]
    _check_extent(path, pts.min(0), pts.max(0), cfg)
    if cfg.crop_radius_m > 0:
        pts = pts[np.hypot(pts[:, 0], pts[:, 1]) <= cfg.crop_radius_m]
    pts = voxel_first(pts, min(cfg.points_voxel_m, cfg.grid.esdf_resolution_m / 2))  # bounds the work on dense maps
    steps.done("read")
    pts = remove_outliers(pts, cfg.outlier_neighbours, cfg.outlier_std)
    steps.done("outliers")
    fit = find_floor(pts, max_tilt_deg=cfg.max_tilt_deg, inlier_m=cfg.floor_inlier_m, what=f"{path}: point cloud")
    pts = fit.apply(pts)
    band = _floor_band(fit, cfg)
    steps.done("floor")
    obstacle = pts[(pts[:, 2] > band) & (pts[:, 2] < cfg.ceiling_m)]
    floor_pts = pts[np.abs(pts[:, 2]) <= band]
    if len(obstacle) == 0:
        raise DatagenError(f"{path}: nothing above the floor below {cfg.ceiling_m} m")
    discs = _scanner_disc(fit.apply(np.zeros(3)), floor_pts, cfg)
    nm = scene_name(path, name)
    desc = {"importer": "pointcloud", "source": str(path.name), "config": cfg.to_dict(), "points_in": int(n_in),
            "points_kept": int(len(pts)), "floor_band_m": round(band, 6), "level": fit.to_dict(),
            "scanner_disc": [round(float(x), 6) for d in discs for x in d],
            "level_rotation": np.round(fit.R, 12).tolist(), "level_shift": np.round(fit.t, 12).tolist()}  # fmt: skip
    scene = _surface_scene(f"pcd-{nm}", "pointcloud", desc, obstacle, floor_pts, cfg, path, seen_discs=discs,
                           min_voxel_points=cfg.min_voxel_points)
    steps.done("grids")
    steps.close()
    return scene


def _scanner_disc(origin: np.ndarray, floor_pts: np.ndarray, cfg: ImportConfig) -> list[tuple[float, float, float]]:
    """The blind disc under the scanner, when the map's origin is a plausible scanner pose
    (0.2-3 m above the floor, floor seen within 5 m of it): out to the nearest seen floor
    (0.5th percentile of the floor points' distances) plus the gap closing width."""
    if not (0.2 <= origin[2] <= 3.0) or len(floor_pts) < 50:
        return []
    r = np.hypot(floor_pts[:, 0] - origin[0], floor_pts[:, 1] - origin[1])
    r0 = float(np.percentile(r, 0.5))
    return [(float(origin[0]), float(origin[1]), r0 + cfg.floor_gap_m)] if r0 < 5.0 else []


_OPEN_BARS: list = []


class _Steps:
    """A progress bar over an import's steps (stderr, terminals only; off unless asked).
    ``import_any`` closes every open bar when an import fails, so the error stays one line."""

    def __init__(self, enabled: bool, total: int, desc: str) -> None:
        self.bar = None
        if enabled:
            from tqdm import tqdm

            self.bar = tqdm(total=total, desc=desc, unit="step", leave=False, disable=None)
            _OPEN_BARS.append(self.bar)

    def done(self, what: str) -> None:
        if self.bar is not None:
            self.bar.set_postfix_str(what)
            self.bar.update(1)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def import_any(path: Path, cfg: ImportConfig | None = None, name: str | None = None, progress: bool = False) -> Scene:
    """Mesh or point cloud by content: ``.pcd`` and face-less PLY are point clouds."""
    try:
        return _import_any(path, cfg, name, progress)
    finally:
        while _OPEN_BARS:
            _OPEN_BARS.pop().close()


def _import_any(path: Path, cfg: ImportConfig | None, name: str | None, progress: bool) -> Scene:
    path = _check_file(Path(path))
    suffix = path.suffix.lower()
    if suffix == ".pcd" or suffix == ".xyz":
        return import_point_cloud(path, cfg, name, progress=progress)
    if suffix == ".ply":
        head = path.read_bytes()[:4096].decode("latin-1", errors="replace")
        faces = re.search(r"element face (\d+)", head)
        if not faces or int(faces.group(1)) == 0:
            return import_point_cloud(path, cfg, name, progress=progress)
    if suffix not in MESH_SUFFIXES:
        raise DatagenError(f"{path}: unknown scene file type {suffix!r} (meshes: {sorted(MESH_SUFFIXES)}, point clouds: {sorted(POINT_SUFFIXES)})")
    return import_mesh(path, cfg, name, progress=progress)
