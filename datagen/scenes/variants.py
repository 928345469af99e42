"""Real-like test maps made from a mesh scene, for testing the importers beyond one file.

Real reconstructions and LiDAR maps differ from a modelled house in ways that broke the
importers (issue 21): one fused surface with no names, a ceiling, the floor far from
z = 0, a turned frame; a scanner's noise, tilt, shadows and range limit. These builders
make such inputs from any mesh (``../shared/scenes/aws_small_house_*.glb``), without
downloads, deterministically per seed:

* ``fused_room``: every node merged into one nameless mesh, optionally cropped to an xy
  box, a ceiling slab added, then turned about z and offset (a TSDF / Replica-style room);
* ``lidar_map``: the mesh scanned from scanner poses (a FAST-LIO2 map is accumulated
  along the path the scanner was carried, so pass several poses along a path) (a spinning multi-beam LiDAR: beams
  over a vertical field of view, a full turn of azimuths), hits beyond ``max_range_m``
  dropped, range noise added, then the map expressed in a tilted, offset scanner frame
  (a FAST-LIO2-style map: its origin is the first scanner pose, the floor well below 0).

Scanning is a spherical depth buffer over surface samples (``lidar_points``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


def _rot(yaw: float = 0.0, roll: float = 0.0, pitch: float = 0.0) -> np.ndarray:
    cy, sy, cr, sr, cp, sp = np.cos(yaw), np.sin(yaw), np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch)
    Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1.0]])
    Rx = np.array([[1.0, 0, 0], [0, cr, -sr], [0, sr, cr]])
    Ry = np.array([[cp, 0, sp], [0, 1.0, 0], [-sp, 0, cp]])
    return Rz @ Ry @ Rx


def merged_mesh(src: Path):
    """Every node of ``src`` at its world pose, merged into one trimesh (names dropped)."""
    import trimesh

    scene = trimesh.load(src, force="scene")
    return scene.to_geometry() if hasattr(scene, "to_geometry") else scene.dump(concatenate=True)


def fused_room(src: Path, out: Path, *, crop_xy: tuple[float, float, float, float] | None = None, ceiling_z: float | None = 2.7,
               yaw_deg: float = 25.0, offset: tuple[float, float, float] = (1.5, -0.7, -1.2)) -> Path:
    """Write a fused room reconstruction (PLY) made from ``src`` (module docstring)."""
    import trimesh

    m = merged_mesh(src)
    if crop_xy is not None:
        x0, y0, x1, y1 = crop_xy
        c = m.triangles_center
        keep = (c[:, 0] >= x0) & (c[:, 0] <= x1) & (c[:, 1] >= y0) & (c[:, 1] <= y1)
        m.update_faces(keep)
        m.remove_unreferenced_vertices()
    parts = [m]
    if ceiling_z is not None:
        lo, hi = m.bounds
        slab = trimesh.creation.box(extents=[hi[0] - lo[0], hi[1] - lo[1], 0.05])
        slab.apply_translation([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, ceiling_z + 0.025])
        parts.append(slab)
    fused = trimesh.util.concatenate(parts)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = _rot(np.radians(yaw_deg)), offset
    fused.apply_transform(T)
    out = Path(out)
    fused.export(out)
    return out


def lidar_points(mesh, poses: list[tuple[float, float, float]], *, beams: int = 32, fov_deg: tuple[float, float] = (-30.0, 30.0),
                 azimuths: int = 1024, max_range_m: float = 8.0, noise_m: float = 0.02, seed: int = 0,
                 sample_m: float = 0.02) -> np.ndarray:
    """Returns ``[P, 3]`` (world frame) of a spinning LiDAR at each scanner position.

    A spherical depth buffer: the surface is sampled every ``sample_m``, each sample falls
    in one (beam, azimuth) bin as seen from the scanner, the nearest sample of a bin is
    its return (so objects shadow what is behind them), and the point is put on the
    beam's exact direction at that range (so the map has a LiDAR's rings and the gaps
    between them). Much faster than casting rays against 100k triangles without embree."""
    from datagen.scenes.importers import sample_triangles

    rng = np.random.default_rng(seed)
    surf = sample_triangles(np.asarray(mesh.triangles), sample_m)
    el0, el1 = np.radians(fov_deg[0]), np.radians(fov_deg[1])
    out = []
    for p in poses:
        o = np.asarray(p, dtype=np.float64)
        d = surf - o
        r = np.linalg.norm(d, axis=1)
        ok = (r > 0.05) & (r <= max_range_m)
        d, r = d[ok], r[ok]
        el = np.arcsin(d[:, 2] / r)
        az = np.arctan2(d[:, 1], d[:, 0]) % (2 * np.pi)
        bi = np.round((el - el0) / (el1 - el0) * (beams - 1)).astype(np.int64)
        ai = np.round(az / (2 * np.pi) * azimuths).astype(np.int64) % azimuths
        keep = (bi >= 0) & (bi < beams)
        bi, ai, r = bi[keep], ai[keep], r[keep]
        key = bi * azimuths + ai
        order = np.lexsort((r, key))
        first = order[np.r_[True, np.diff(key[order]) != 0]]
        e = el0 + (el1 - el0) * bi[first] / (beams - 1)
        a = 2 * np.pi * ai[first] / azimuths
        rr = r[first] + rng.normal(0.0, noise_m, len(first))
        dirs = np.stack([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)], -1)
        out.append(o + dirs * rr[:, None])
    return np.concatenate(out)


def write_pcd(path: Path, points: np.ndarray) -> Path:
    """A binary PCD (x y z float32), as PCL writes it."""
    p = np.ascontiguousarray(points, dtype="<f4")
    head = ("# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\n"
            f"WIDTH {len(p)}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {len(p)}\nDATA binary\n")
    Path(path).write_bytes(head.encode("ascii") + p.tobytes())
    return Path(path)


def lidar_map(src: Path, out: Path, poses: list[tuple[float, float, float]], *, tilt_deg: tuple[float, float] = (2.5, -1.5),
              yaw_deg: float = 40.0, noise_m: float = 0.02, max_range_m: float = 8.0, seed: int = 0, **kw) -> Path:
    """Write a LiDAR-like map (PCD) of ``src`` scanned from ``poses`` (module docstring):
    points in the frame of the first scanner pose, turned by ``yaw_deg`` and tilted by
    ``tilt_deg`` (roll, pitch), so the floor lies at about minus the scanner height."""
    m = merged_mesh(src)
    pts = lidar_points(m, poses, max_range_m=max_range_m, noise_m=noise_m, seed=seed, **kw)
    R = _rot(np.radians(yaw_deg), np.radians(tilt_deg[0]), np.radians(tilt_deg[1]))
    local = (pts - np.asarray(poses[0])) @ R  # world -> scanner frame: R^T (p - o)
    return write_pcd(out, local)
