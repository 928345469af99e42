"""The floor plan the base drives on: a 2-D grid the front end runs A* over.

Cell ``(i, j)`` covers ``origin + resolution * ([i, i+1), [j, j+1))``; its centre is
``origin + resolution * (i + 0.5, j + 0.5)``. Three boolean layers, all ``[nx, ny]``:

- ``known``: floor that exists and was seen (inside the rooms of a procedural scene,
  under the floor nodes of a mesh, where floor points of a scan landed). Unknown floor is
  never free: a planner must not drive through a wall gap into nothing.
- ``obstacle``: some obstacle intersects the *base* height band ``[0, base_band_m]``
  (the base box is 0.155 m tall, plus a margin).
- ``obstacle_body``: some obstacle intersects the taller *body* band ``[0, body_band_m]``
  (the tucked arm); a base pose whose footprint avoids these can turn in place under
  nothing. Table tops are in this layer and not in the base layer.

``free_for_radius(r)`` is where the footprint *centre* can be with any heading: known,
and farther than ``r`` from every blocked cell (obstacle or unknown). With ``r`` the
footprint's circumscribed radius that is exact for any heading, up to one cell.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

DEFAULT_FLOOR_RESOLUTION_M = 0.05
TRACER_CIRCUMSCRIBED_RADIUS_M = float(np.hypot(0.685 / 2, 0.570 / 2))  # 0.4456 m


@dataclass
class FloorGrid:
    """Top-down occupancy of the floor; see the module docstring for the layers."""

    origin: np.ndarray  # [2] m, world xy of cell (0, 0)'s lower corner
    resolution: float  # m
    known: np.ndarray  # [nx, ny] bool
    obstacle: np.ndarray  # [nx, ny] bool, base band
    obstacle_body: np.ndarray  # [nx, ny] bool, body band (superset of obstacle)
    base_band_m: float = 0.205
    body_band_m: float = 1.0
    default_radius_m: float = TRACER_CIRCUMSCRIBED_RADIUS_M

    def __post_init__(self) -> None:
        self.origin = np.asarray(self.origin, dtype=np.float64).reshape(2)
        self.resolution = float(self.resolution)
        self.known = np.asarray(self.known, dtype=bool)
        self.obstacle = np.asarray(self.obstacle, dtype=bool)
        self.obstacle_body = np.asarray(self.obstacle_body, dtype=bool) | self.obstacle
        if not (self.known.shape == self.obstacle.shape == self.obstacle_body.shape) or self.known.ndim != 2:
            raise ValueError("floor layers must be 2-D and share one shape")
        self._cache: dict = {}

    @property
    def shape(self) -> tuple[int, int]:
        return tuple(int(n) for n in self.known.shape)  # type: ignore[return-value]

    # ------------------------------------------------------------------ coordinates
    def world_to_cell(self, xy: np.ndarray) -> np.ndarray:
        """Cell indices ``[..., 2]`` int of world points ``[..., 2]`` (may be out of range)."""
        return np.floor((np.asarray(xy, dtype=np.float64) - self.origin) / self.resolution).astype(np.int64)

    def cell_to_world(self, ij: np.ndarray) -> np.ndarray:
        """World xy ``[..., 2]`` of cell centres."""
        return self.origin + self.resolution * (np.asarray(ij, dtype=np.float64) + 0.5)

    def _lookup(self, grid: np.ndarray, xy: np.ndarray) -> np.ndarray:
        ij = self.world_to_cell(xy)
        inside = np.all((ij >= 0) & (ij < np.asarray(self.shape)), axis=-1)
        out = np.zeros(ij.shape[:-1], dtype=bool)
        out[inside] = grid[ij[inside][..., 0], ij[inside][..., 1]]
        return out

    # ------------------------------------------------------------------ layers
    def blocked(self, band: str = "base") -> np.ndarray:
        """Cells the footprint must not overlap: obstacle of the band, or unknown floor."""
        if band not in ("base", "body"):
            raise ValueError(f"band must be 'base' or 'body', got {band!r}")
        obst = self.obstacle if band == "base" else self.obstacle_body
        return obst | ~self.known

    def clearance(self, band: str = "base") -> np.ndarray:
        """Distance (m) from each cell centre to the nearest blocked cell's edge ``[nx, ny]``."""
        key = ("clearance", band)
        if key not in self._cache:
            from scipy.ndimage import distance_transform_edt

            blocked = self.blocked(band)
            if blocked.all():
                d = np.zeros(self.shape)
            else:
                # the grid's outside counts as blocked: pad by one blocked cell
                padded = np.pad(~blocked, 1, constant_values=False)
                d = distance_transform_edt(padded, sampling=self.resolution)[1:-1, 1:-1] - 0.5 * self.resolution
            self._cache[key] = np.maximum(d, 0.0)
        return self._cache[key]

    def free_for_radius(self, r: float | None = None, band: str = "base") -> np.ndarray:
        """Bool ``[nx, ny]``: the footprint centre can be in this cell with any heading
        when the footprint fits in a disc of radius ``r`` (default: circumscribed radius)."""
        r = self.default_radius_m if r is None else float(r)
        return self.known & (self.clearance(band) > r)

    def components(self, r: float | None = None, band: str = "base") -> tuple[np.ndarray, int]:
        """Connected components (8-neighbour) of ``free_for_radius`` -> (labels [nx, ny], count)."""
        from scipy.ndimage import label

        labels, n = label(self.free_for_radius(r, band), structure=np.ones((3, 3), dtype=int))
        return labels, int(n)

    def largest_component(self, r: float | None = None, band: str = "base") -> np.ndarray:
        """Bool ``[nx, ny]``: the largest connected region of free floor (where tasks start)."""
        key = ("largest", r, band)
        if key not in self._cache:
            labels, n = self.components(r, band)
            if n == 0:
                self._cache[key] = np.zeros(self.shape, dtype=bool)
            else:
                sizes = np.bincount(labels.ravel())[1:]
                self._cache[key] = labels == (1 + int(np.argmax(sizes)))
        return self._cache[key]

    def free_area_m2(self, r: float | None = None, band: str = "base") -> float:
        """Area of the largest free component (m^2)."""
        return float(self.largest_component(r, band).sum()) * self.resolution**2

    def is_free(self, xy: np.ndarray, r: float | None = None, band: str = "base") -> np.ndarray:
        """Whether world points ``[..., 2]`` fall in free cells of the largest component."""
        return self._lookup(self.largest_component(r, band), xy)

    def sample_free(self, n: int, rng: np.random.Generator, r: float | None = None, band: str = "base") -> np.ndarray:
        """``n`` world xy ``[n, 2]`` uniform over the largest free component (jittered in cells)."""
        cells = np.argwhere(self.largest_component(r, band))
        if len(cells) == 0:
            raise ValueError("the floor has no free region for this radius")
        pick = cells[rng.integers(0, len(cells), size=n)]
        return self.origin + self.resolution * (pick + rng.uniform(0.0, 1.0, size=(n, 2)))

    def to_arrays(self) -> dict[str, np.ndarray]:
        """Arrays for ``floor.npz`` (see ``from_arrays``)."""
        return {
            "origin": self.origin,
            "resolution": np.array(self.resolution),
            "known": self.known,
            "obstacle": self.obstacle,
            "obstacle_body": self.obstacle_body,
            "bands": np.array([self.base_band_m, self.body_band_m, self.default_radius_m]),
        }

    @classmethod
    def from_arrays(cls, a: dict) -> "FloorGrid":
        bands = np.asarray(a["bands"], dtype=np.float64)
        return cls(a["origin"], float(a["resolution"]), a["known"], a["obstacle"], a["obstacle_body"], *bands.tolist())


def raise_body_band(floor: FloorGrid, esdf, band_m: float) -> FloorGrid:
    """``floor`` with its body layer extended up to ``band_m``: also every cell over which the
    ESDF's column between the base band and ``band_m`` comes within half a voxel of an
    obstacle (a table top, a counter). From the column's least node value, interpolated at
    the cell centres (~8 ms a scene); ``esdf`` is a ``planner.world.esdf.ESDF``. The
    planner's lattice searches this floor so that the start arm's travel pose (up to ~1 m)
    is not driven under a 0.75 m table top (``PlannerConfig.travel_band_m``)."""
    from scipy.ndimage import map_coordinates

    zs = esdf.node_positions(2)
    kz = (zs >= floor.base_band_m - esdf.resolution) & (zs <= band_m + esdf.resolution)
    col = esdf.values[:, :, kz].min(-1) if kz.any() else np.full(esdf.shape[:2], np.inf)
    nx, ny = floor.shape
    cx = (floor.origin[0] + floor.resolution * (np.arange(nx) + 0.5) - esdf.origin[0]) / esdf.resolution
    cy = (floor.origin[1] + floor.resolution * (np.arange(ny) + 0.5) - esdf.origin[1]) / esdf.resolution
    CX, CY = np.meshgrid(cx, cy, indexing="ij")
    d = map_coordinates(col, [CX.ravel(), CY.ravel()], order=1, mode="nearest").reshape(nx, ny)
    tall = d < 0.5 * esdf.resolution
    return FloorGrid(floor.origin, floor.resolution, floor.known, floor.obstacle, floor.obstacle_body | tall,
                     floor.base_band_m, max(band_m, floor.body_band_m))
