"""Convex pieces of an arbitrary mesh: hulls where that is exact, coacd where not, cached.

A mesh node is split into connected components (after merging duplicate vertices, since
exported meshes often repeat a vertex per face). A component whose every face lies on
its convex hull *is* convex and is kept as its hull; a flat one (a picture, a single wall
quad) becomes a 1 cm slab; the rest go to coacd. coacd costs seconds per component, so its
result is cached on disk by the sha256 of the component's vertex and face bytes and the
parameters: the cost is paid once per asset, on any machine that shares the cache.

Cache directory: ``$RLMM_CACHE_DIR/coacd`` if the variable is set, else
``~/.cache/rlmm-datagen/coacd``. Entries are written atomically (temp file, rename).
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

SLAB_M = 0.01  # thickness given to flat components
COACD_VERSION_TAG = "coacd-1"  # bump when the call below changes meaning


@dataclass(frozen=True)
class CoacdParams:
    """The coacd settings that change its output (part of the cache key)."""

    threshold: float = 0.08
    max_convex_hull: int = 24
    preprocess_resolution: int = 30
    resolution: int = 1000
    mcts_nodes: int = 10
    mcts_iterations: int = 60
    mcts_max_depth: int = 2
    seed: int = 0


def cache_dir() -> Path:
    """Where decompositions are cached (see the module docstring)."""
    root = os.environ.get("RLMM_CACHE_DIR")
    base = Path(root) if root else Path.home() / ".cache" / "rlmm-datagen"
    return base / "coacd"


def _hull(points: np.ndarray):
    """(vertices, faces) of the convex hull; flat point sets become a thin slab; None if degenerate."""
    import trimesh

    p = np.unique(np.round(np.asarray(points, dtype=np.float64), 9), axis=0)
    if len(p) < 3:
        return None
    c = p - p.mean(0)
    _, s, Vt = np.linalg.svd(c, full_matrices=False)
    scale = max(float(s[0]), 1e-12)
    if len(s) < 3 or s[2] / scale < 1e-6:
        if len(s) < 2 or s[1] / scale < 1e-6:
            return None  # a line or a point: nothing to collide with
        n = Vt[2] if len(Vt) > 2 else np.cross(Vt[0], Vt[1])
        p = np.concatenate([p + n * SLAB_M / 2, p - n * SLAB_M / 2])
    h = trimesh.convex.convex_hull(p)
    return np.asarray(h.vertices, dtype=np.float64), np.asarray(h.faces, dtype=np.int32)


def is_convex(mesh, tol_rel: float = 1e-3) -> bool:
    """Every face of ``mesh`` lies on its convex hull (within ``tol_rel`` of its size)."""
    hull = _hull(mesh.vertices)
    if hull is None:
        return True
    hv, hf = hull
    tri = hv[hf]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    b = np.einsum("fi,fi->f", n, tri[:, 0])
    depth = (mesh.triangles_center @ n.T - b).max(axis=1)  # 0 on the hull, < 0 inside it
    size = float(np.ptp(mesh.vertices, axis=0).max())
    return bool(depth.min() > -tol_rel * max(size, 1e-3) - SLAB_M)


def _key(vertices: np.ndarray, faces: np.ndarray, params: CoacdParams) -> str:
    h = hashlib.sha256()
    h.update(COACD_VERSION_TAG.encode())
    h.update(json.dumps(params.__dict__, sort_keys=True).encode())
    h.update(np.ascontiguousarray(vertices, dtype=np.float64).tobytes())
    h.update(np.ascontiguousarray(faces, dtype=np.int64).tobytes())
    return h.hexdigest()


def decompose(vertices: np.ndarray, faces: np.ndarray, params: CoacdParams = CoacdParams(), use_cache: bool = True) -> list[tuple[np.ndarray, np.ndarray]]:
    """coacd pieces ``[(vertices, faces), ...]`` of one mesh, from the cache when present."""
    key = _key(vertices, faces, params)
    path = cache_dir() / key[:2] / f"{key}.npz"
    if use_cache and path.exists():
        try:
            with np.load(path) as z:
                return [(z[f"v{i}"], z[f"f{i}"]) for i in range(int(z["count"]))]
        except Exception:
            pass  # a damaged entry is recomputed and rewritten
    import coacd

    coacd.set_log_level("error")
    mesh = coacd.Mesh(np.asarray(vertices, dtype=np.float64), np.asarray(faces, dtype=np.int64))
    parts = coacd.run_coacd(
        mesh,
        threshold=params.threshold,
        max_convex_hull=params.max_convex_hull,
        preprocess_resolution=params.preprocess_resolution,
        resolution=params.resolution,
        mcts_nodes=params.mcts_nodes,
        mcts_iterations=params.mcts_iterations,
        mcts_max_depth=params.mcts_max_depth,
        seed=params.seed,
    )
    out = []
    for v, _f in parts:
        h = _hull(np.asarray(v))
        if h is not None:
            out.append(h)
    if use_cache:
        _write_atomic(path, out)
    return out


def _write_atomic(path: Path, pieces: list[tuple[np.ndarray, np.ndarray]]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays = {"count": np.array(len(pieces))}
    for i, (v, f) in enumerate(pieces):
        arrays[f"v{i}"], arrays[f"f{i}"] = v, f
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".tmp-", suffix=".npz")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(buf.getvalue())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


@dataclass
class DecompositionStats:
    components: int = 0
    convex: int = 0
    decomposed: int = 0
    cache_hits: int = 0
    pieces: int = 0


def convex_pieces_of(mesh, params: CoacdParams, convex_fill: float, stats: DecompositionStats, use_cache: bool = True,
                     small_m: float = 0.0):
    """Convex pieces of one world-frame mesh node -> list of (vertices, faces)."""
    plan = plan_pieces(mesh, convex_fill, stats, small_m)
    return assemble_pieces([plan], params, stats, use_cache)[0]


def plan_pieces(mesh, convex_fill: float, stats: DecompositionStats, small_m: float = 0.0) -> list:
    """Per connected component of one node: its hull ``("hull", (v, f))`` or a coacd job
    ``("coacd", (v, f))``. Components whose bounding-box diagonal is below ``small_m`` are
    kept as their hull: coacd's time grows with faces, not size, and a detailed 8 cm vase
    cost 26 s for pieces no planner could tell from its hull."""
    m = mesh.copy()
    m.merge_vertices()
    out: list = []
    for comp in m.split(only_watertight=False):
        stats.components += 1
        if len(comp.faces) == 0:
            continue
        small = float(np.linalg.norm(np.ptp(comp.vertices, axis=0))) < small_m
        if small or is_convex(comp) or _fills_hull(comp, convex_fill) or _solid_panel(comp, convex_fill):
            h = _hull(comp.vertices)
            if h is not None:
                out.append(("hull", h))
                stats.convex += 1
            continue
        stats.decomposed += 1
        out.append(("coacd", (np.asarray(comp.vertices, np.float64), np.asarray(comp.faces, np.int64))))
    return out


def _decompose_job(args):
    v, f, params, use_cache = args
    return decompose(v, f, params, use_cache)


def assemble_pieces(plans: list[list], params: CoacdParams, stats: DecompositionStats, use_cache: bool = True,
                    workers: int = 1, progress: bool = False) -> list[list]:
    """Run the coacd jobs of ``plans`` (cache first, then ``workers`` processes: coacd is
    single-threaded and deterministic per component, so the pieces do not depend on the
    number of workers) -> per plan, its pieces in plan order."""
    jobs = [(i, k, v, f) for i, plan in enumerate(plans) for k, (kind, (v, f)) in enumerate(plan) if kind == "coacd"]
    results: dict[tuple[int, int], list] = {}
    todo = []
    for i, k, v, f in jobs:
        key = _key(v, f, params)
        if use_cache and (cache_dir() / key[:2] / f"{key}.npz").exists():
            stats.cache_hits += 1
            results[(i, k)] = decompose(v, f, params, use_cache)
        else:
            todo.append((i, k, v, f))
    bar = None
    if progress and todo:
        from tqdm import tqdm

        bar = tqdm(total=len(todo), desc="coacd", unit="part", leave=False, disable=None)
    if workers > 1 and len(todo) > 1:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        todo.sort(key=lambda j: -len(j[3]))  # longest first: a big part started last is the whole tail
        with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("fork")) as ex:
            futs = {ex.submit(_decompose_job, (v, f, params, use_cache)): (i, k) for i, k, v, f in todo}
            from concurrent.futures import as_completed

            for fut in as_completed(futs):
                results[futs[fut]] = fut.result()
                if bar is not None:
                    bar.update(1)
    else:
        for i, k, v, f in todo:
            results[(i, k)] = decompose(v, f, params, use_cache)
            if bar is not None:
                bar.update(1)
    if bar is not None:
        bar.close()
    out = []
    for i, plan in enumerate(plans):
        pieces = []
        for k, (kind, data) in enumerate(plan):
            pieces.extend([data] if kind == "hull" else results[(i, k)])
        stats.pieces += len(pieces)
        out.append(pieces)
    return out


PANEL_M = 0.06  # thinner than this (m) across its thinnest axis, a component is a panel


def _solid_panel(comp, fill: float) -> bool:
    """A thin component (a cabinet side, a door leaf, a picture) whose outline fills
    ``fill`` of its hull's outline in its own plane: its hull errs by less than its
    thickness. A door *frame* is thin too but its outline is a ring, so it is decomposed
    (its hull would close the doorway)."""
    v = np.asarray(comp.vertices, dtype=np.float64)
    c = v.mean(0)
    _, s, Vt = np.linalg.svd(v - c, full_matrices=False)
    uvw = (v - c) @ Vt.T
    if len(s) < 3 or np.ptp(uvw[:, 2]) >= PANEL_M:
        return False
    uv = uvw[:, :2]
    size = np.ptp(uv, axis=0)
    pitch = max(float(size.max()) / 64, 1e-4)
    lo = uv.min(0) - pitch
    shape = tuple(np.ceil((size + 2 * pitch) / pitch).astype(int) + 1)
    from scipy.spatial import ConvexHull

    from .voxelize import rasterize_triangles_2d

    tri = uv[np.asarray(comp.faces)]
    area = rasterize_triangles_2d(tri, lo, pitch, shape).sum()
    try:
        h = ConvexHull(uv)
    except Exception:  # noqa: BLE001 - degenerate outline: a line
        return True
    hv = uv[h.vertices]
    fan = np.stack([np.repeat(hv[:1], len(hv) - 2, 0), hv[1:-1], hv[2:]], axis=1)
    hull_area = rasterize_triangles_2d(fan, lo, pitch, shape).sum()
    return hull_area > 0 and area / hull_area >= fill


def _fills_hull(comp, fill: float) -> bool:
    """A component filling ``fill`` of its hull's volume is kept as the hull. Closed
    components are measured exactly; open ones (most visual models: a cabinet's side panel
    is five faces of a box) by their filled voxelization at 1/40 of their size, which
    overestimates by about one voxel layer, so only near-convex parts pass."""
    h = _hull(comp.vertices)
    if h is None:
        return True
    import trimesh

    hv = trimesh.Trimesh(*h).volume
    if hv <= 0:
        return True
    if comp.is_watertight:
        return abs(comp.volume) / hv >= fill
    pitch = max(float(np.linalg.norm(np.ptp(comp.vertices, axis=0))) / 40, 0.005)
    try:
        vol = float(comp.voxelized(pitch).fill().volume)
    except Exception:  # noqa: BLE001 - a mesh trimesh cannot voxelize is decomposed
        return False
    return vol / hv >= fill
