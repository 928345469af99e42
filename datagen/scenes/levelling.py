"""The floor of a real map, found from its geometry, and the transform that levels it.

Real maps come in the sensor's frame: a LiDAR map (FAST-LIO2) has its origin at the first
scanner pose, so the floor lies a metre or more below z = 0 and is tilted by the IMU's
few degrees; a room reconstruction (TSDF, Replica, ScanNet) has its floor wherever the
capture put it. Neither node names nor the lowest point can be trusted (noise and
reflections reach below the floor), and the densest low slice fails under tilt (a 3 deg
tilt spreads a 10 m floor over 0.5 m of z).

So the floor is a plane found by RANSAC among near-horizontal planes (normal within
``max_tilt_deg`` of +z): a candidate scores its inliers (within ``inlier_m``), and only
candidates with almost nothing below them qualify (walls and furniture legs reach down to
the floor, so a table top or a sofa seat always has many points below it; the PCL room
scan has a 1.15 m surface with three times the floor's points). The winner is refined by
least squares (SVD) on its inliers, twice. RANSAC is seeded, so the same map gives the
same transform. Open3D's ``segment_plane`` does the same search but has no "nothing
below" rule and does not import here (docs/DECISIONS.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from datagen.errors import DatagenError


@dataclass(frozen=True)
class FloorFit:
    """Levelling ``p' = R p + t`` puts the floor plane at z = 0 with +z up."""

    R: np.ndarray  # [3, 3]
    t: np.ndarray  # [3]
    normal: np.ndarray  # [3] floor normal in the input frame
    tilt_deg: float  # angle between the input's +z and the floor normal
    inliers: int  # input points within inlier_m of the plane
    residual_m: float  # robust std (1.4826 MAD) of the inliers' distances to the plane

    def apply(self, p: np.ndarray) -> np.ndarray:
        return p @ self.R.T + self.t

    def to_dict(self) -> dict:
        return {"rotation": np.round(self.R, 12).tolist(), "shift": np.round(self.t, 12).tolist(),
                "tilt_deg": round(self.tilt_deg, 4), "floor_inliers": self.inliers, "floor_residual_m": round(self.residual_m, 6)}


def _plane(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    c = p.mean(0)
    n = np.linalg.svd(p - c, full_matrices=False)[2][2]
    return (n if n[2] > 0 else -n), c


def rotation_to_z(n: np.ndarray) -> np.ndarray:
    """The smallest rotation taking unit vector ``n`` to +z (Rodrigues)."""
    z = np.array([0.0, 0.0, 1.0])
    v = np.cross(n, z)
    s, c = float(np.linalg.norm(v)), float(n @ z)
    if s < 1e-12:
        return np.eye(3)
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + vx + vx @ vx * ((1 - c) / s**2)


def _solid_area(xy: np.ndarray, cell: float = 0.1) -> float:
    """Area (m^2) of the 10 cm cells the points cover, gaps up to 40 cm closed, then two
    cells eroded: a floor is a surface, not the rim of a tube or a few scan rings."""
    from scipy.ndimage import binary_closing, binary_erosion

    ij = np.floor(xy / cell).astype(np.int64)
    ij -= ij.min(0) - 3
    m = np.zeros(tuple(ij.max(0) + 4), dtype=bool)
    m[tuple(ij.T)] = True
    k = np.ones((3, 3), bool)
    m = binary_erosion(binary_closing(m, k, iterations=2), k, iterations=2)
    return float(m.sum()) * cell * cell


def find_floor(points: np.ndarray, *, max_tilt_deg: float = 20.0, inlier_m: float = 0.03, below_m: float = 0.10,
               max_below_fraction: float = 0.02, min_area_m2: float = 1.0, iterations: int = 400, sample: int = 40_000,
               seed: int = 0, what: str = "map") -> FloorFit:
    """The floor plane of ``points [N, 3]`` (see the module docstring) -> ``FloorFit``."""
    rng = np.random.default_rng(seed)
    pts = np.asarray(points, dtype=np.float64)
    sub = pts[rng.choice(len(pts), size=min(sample, len(pts)), replace=False)] if len(pts) > sample else pts
    if len(sub) < 50:
        raise DatagenError(f"{what} has no floor: only {len(pts)} points")
    cos_tilt = np.cos(np.radians(max_tilt_deg))
    low = sub[sub[:, 2] <= np.percentile(sub[:, 2], 30)]  # half the draws among the low points
    best, best_score = None, 0
    for it in range(iterations):
        src = low if it % 2 == 0 and len(low) >= 3 else sub
        a, b, c = src[rng.choice(len(src), 3, replace=False)]
        n = np.cross(b - a, c - a)
        nn = np.linalg.norm(n)
        if nn < 1e-9:
            continue
        n = n / nn
        if n[2] < 0:
            n = -n
        if n[2] < cos_tilt:
            continue
        d = (sub - a) @ n
        inl = int(np.count_nonzero(np.abs(d) < inlier_m))
        if inl <= best_score:
            continue
        if np.count_nonzero(d < -below_m) > max_below_fraction * len(sub):
            continue
        best, best_score = (n, a), inl
    if best is None:
        raise DatagenError(f"{what} has no floor: no near-horizontal plane (tilt <= {max_tilt_deg:g} deg) "
                           f"with at most {max_below_fraction:.0%} of the points below it")
    n, c = best
    for tol in (2 * inlier_m, inlier_m):  # refine on all points
        sel = pts[np.abs((pts - c) @ n) < tol]
        if len(sel) < 50:
            break
        n, c = _plane(sel)
    d = (pts - c) @ n
    inl = np.abs(d) < inlier_m
    R = rotation_to_z(n)
    area = _solid_area(inl_xy := (pts[inl] @ R.T)[:, :2])
    if area < min_area_m2:
        raise DatagenError(f"{what} has no floor: the lowest horizontal plane has {area:.2f} m^2 of solid extent "
                           f"(need {min_area_m2:g} m^2; {len(inl_xy)} points on it)")
    t = np.array([0.0, 0.0, -float((R @ c)[2])])
    resid = float(1.4826 * np.median(np.abs(d[inl] - np.median(d[inl]))))
    return FloorFit(R, t, n, float(np.degrees(np.arccos(np.clip(n[2], -1, 1)))), int(inl.sum()), resid)
