"""Typed configuration of scene generation and import; each checks itself on creation.

Field names are the TOML keys a pipeline file would use (``[scenes]``, ``[scenes.grid]``,
``[real.import]``); ``from_dict`` rejects unknown keys and wrong types (``rlmm_core.config``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from datagen.errors import DatagenError
from rlmm_core.config import StrictConfig


def _check(cond: bool, msg: str) -> None:
    if not cond:
        raise DatagenError(msg)


def _range(name: str, r: tuple[float, float], lo: float = 0.0) -> None:
    _check(len(r) == 2 and lo <= r[0] <= r[1], f"{name} must be [min, max] with {lo} <= min <= max, got {list(r)}")


class _Config(StrictConfig):
    ERROR = DatagenError


@dataclass(frozen=True)
class GridConfig(_Config):
    """Resolution and extent of the ESDF and the floor plan (shared by every scene kind)."""

    SECTION = "grid"

    esdf_resolution_m: float = 0.05
    # z range of the ESDF: the arm on the 0.155 m base reaches ~1.3 m; 2.0 m covers it with room.
    esdf_z_min_m: float = -0.1
    esdf_z_max_m: float = 2.0
    # free margin around the scene's xy bounds (grid edges then read as free, see esdf.py)
    esdf_margin_m: float = 0.3
    floor_resolution_m: float = 0.05
    # base box top 0.155 m + 0.05 m margin; the folded Z1 stays under ~0.6 m
    base_band_m: float = 0.205
    body_band_m: float = 0.6
    # regions: surface heights the arm can work at, minimum usable size, and how far
    # (horizontally) free floor for the base centre may be from a surface's edge
    region_z_range_m: tuple[float, float] = (0.25, 1.5)
    region_min_side_m: float = 0.2
    region_reach_m: float = 0.75
    region_min_free_height_m: float = 0.15
    # size check against wrong units: no scene is wider than this
    max_extent_m: float = 100.0

    def check(self) -> None:
        _check(0.005 <= self.esdf_resolution_m <= 0.5, f"esdf_resolution_m must be in [0.005, 0.5], got {self.esdf_resolution_m}")
        _check(0.005 <= self.floor_resolution_m <= 0.5, f"floor_resolution_m must be in [0.005, 0.5], got {self.floor_resolution_m}")
        _check(self.esdf_z_max_m - self.esdf_z_min_m >= 2 * self.esdf_resolution_m, "esdf z range is shorter than two voxels")
        _check(self.esdf_margin_m >= self.esdf_resolution_m, "esdf_margin_m must be at least one voxel (grid edges must be free)")
        _check(0 < self.base_band_m <= self.body_band_m, f"need 0 < base_band_m <= body_band_m, got {self.base_band_m}, {self.body_band_m}")
        _range("region_z_range_m", self.region_z_range_m)
        _check(self.max_extent_m > 0, "max_extent_m must be positive")


@dataclass(frozen=True)
class ProceduralConfig(_Config):
    """Procedural houses: a rectangle split into rooms, doorways, furniture against walls and
    in the open. Defaults give 2-3 rooms, 6-12 m across, doorways wide enough that the
    0.685 x 0.57 m base (circumscribed radius 0.446 m) drives through at any heading."""

    SECTION = "scenes"

    width_m: tuple[float, float] = (7.0, 12.0)
    depth_m: tuple[float, float] = (5.5, 9.0)
    rooms: tuple[int, int] = (2, 3)
    min_room_side_m: float = 2.8
    wall_height_m: float = 2.5
    wall_thickness_m: float = 0.1
    door_width_m: tuple[float, float] = (1.1, 1.4)
    door_height_m: float = 2.1
    furniture_per_room: tuple[int, int] = (3, 6)
    placement_tries: int = 40
    # keep this much floor in front of every doorway free of furniture
    door_clearance_m: float = 1.0
    # the free floor (base centre, circumscribed radius) must cover this fraction of the rooms
    min_free_fraction: float = 0.2
    grid: GridConfig = field(default_factory=GridConfig)

    def check(self) -> None:
        _range("width_m", self.width_m, 3.0)
        _range("depth_m", self.depth_m, 3.0)
        _check(1 <= self.rooms[0] <= self.rooms[1] <= 4, f"rooms must be [min, max] within 1..4, got {list(self.rooms)}")
        _range("door_width_m", self.door_width_m, 0.9)
        _range("furniture_per_room", self.furniture_per_room)
        _check(self.wall_height_m > self.door_height_m > 1.0, "need wall_height_m > door_height_m > 1.0")
        _check(0 < self.wall_thickness_m < 0.5, f"wall_thickness_m must be in (0, 0.5), got {self.wall_thickness_m}")
        self.in_range("min_room_side_m", "door_clearance_m", lo=0.0)
        self.in_range("placement_tries", lo=1)
        self.in_range("min_free_fraction", lo=0.0, hi=1.0)


@dataclass(frozen=True)
class ImportConfig(_Config):
    """Importing a room from mesh files or a point-cloud map."""

    SECTION = "import"

    units: str = "m"  # m, cm, mm
    up: str = "z"  # z, y (y-up files are turned so that y becomes z)
    # mesh nodes whose name contains one of these are the floor (dropped: the floor is not
    # an obstacle), and so is any thin slab (thinner than floor_slab_m) near z = 0
    floor_names: tuple[str, ...] = ("floor", "carpet", "rug", "ground", "ceiling")
    floor_slab_m: float = 0.05
    # coacd: concavity threshold and a cap on the pieces of one connected component
    coacd_threshold: float = 0.08
    coacd_max_pieces: int = 24
    # object components smaller than this (bounding-box diagonal, m) are kept as their convex
    # hull without coacd: a vase, a handle, a seasoning box (the hull errs by less than their size)
    small_object_m: float = 0.35
    # a whole-room reconstruction (one surface for floor, walls and furniture) is kept as its
    # exact triangles, never decomposed: "auto" detects it (one node holding most faces and
    # spanning the room), "yes" / "no" force it
    reconstruction: str = "auto"
    # a component is kept as its convex hull when it fills this fraction of the hull
    convex_fill: float = 0.9
    # point clouds: crop radius around the scanner (0: no crop), floor and ceiling bands
    # (floor_drop_m is the least floor band; a noisy floor widens it to 3x its residual)
    crop_radius_m: float = 5.0
    floor_drop_m: float = 0.05
    ceiling_m: float = 2.0
    # floor search (RANSAC over near-horizontal planes, levelling.py)
    max_tilt_deg: float = 20.0
    floor_inlier_m: float = 0.03
    # statistical outlier removal of clouds: drop points whose mean distance to their k
    # neighbours exceeds the mean by outlier_std standard deviations (0: off)
    outlier_neighbours: int = 8
    outlier_std: float = 2.5
    # free floor: close scan-line gaps up to this wide; a voxel of a cloud is occupied when
    # this many points (after outlier removal) fall in it (mesh surface samples: one)
    floor_gap_m: float = 0.25
    min_voxel_points: int = 2
    # reconstructions: surface sample spacing (m) for the ESDF, floor plan and observations
    surface_sample_m: float = 0.025
    # point-cloud observation points are voxel-downsampled to this size
    points_voxel_m: float = 0.02
    # region categories kept for task sampling (mesh node names map onto categories)
    region_categories: tuple[str, ...] = ("table", "desk", "counter", "shelf", "cabinet", "surface")
    grid: GridConfig = field(default_factory=GridConfig)

    def check(self) -> None:
        _check(self.units in UNIT_SCALE, f"units must be one of {sorted(UNIT_SCALE)}, got {self.units!r}")
        _check(self.up in ("z", "y"), f"up must be 'z' or 'y', got {self.up!r}")
        _check(0 < self.coacd_threshold <= 1, f"coacd_threshold must be in (0, 1], got {self.coacd_threshold}")
        _check(self.coacd_max_pieces >= 1, "coacd_max_pieces must be >= 1")
        _check(self.crop_radius_m >= 0 and self.ceiling_m > self.floor_drop_m >= 0, "need crop_radius_m >= 0 and ceiling_m > floor_drop_m >= 0")
        _check(self.reconstruction in ("auto", "yes", "no"), f"reconstruction must be 'auto', 'yes' or 'no', got {self.reconstruction!r}")
        _check(0 < self.max_tilt_deg <= 60, f"max_tilt_deg must be in (0, 60], got {self.max_tilt_deg}")
        _check(0 < self.floor_inlier_m <= 0.2, f"floor_inlier_m must be in (0, 0.2], got {self.floor_inlier_m}")
        _check(self.outlier_neighbours >= 2 and self.outlier_std >= 0, "need outlier_neighbours >= 2 and outlier_std >= 0")
        _check(self.floor_gap_m >= 0 and self.min_voxel_points >= 1, "need floor_gap_m >= 0 and min_voxel_points >= 1")
        _check(0.002 <= self.surface_sample_m <= 0.1, f"surface_sample_m must be in [0.002, 0.1], got {self.surface_sample_m}")
        _check(self.small_object_m >= 0, "small_object_m must be >= 0")
        self.in_range("floor_slab_m", "convex_fill", "points_voxel_m", lo=0.0)
        self.in_range("convex_fill", hi=1.0)


UNIT_SCALE = {"m": 1.0, "cm": 0.01, "mm": 0.001}
