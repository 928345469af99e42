"""Procedural houses like the paper's PhyScene rooms, deterministic per seed.

A rectangular house is split into 2-3 rooms by guillotine cuts (PhyScene-style room
sizes, 6-12 m across); every interior wall gets a doorway wide enough for the base at any
heading. Each room gets a type (living, kitchen, bedroom, office) and furniture of that
type: wall items (shelves, bookcases, counters, cabinets, beds, sofas, desks) backed onto
a wall, tables in the open with chairs around them.

Free floor is guaranteed, not hoped for: every placement is tried on a floor raster in
which each item blocks its whole footprint rectangle (a superset of the base-height
obstacle the final floor plan sees), and is kept only if, with the base's circumscribed
radius, every doorway stays in the largest free component and every room keeps free floor
in it. The final floor plan is computed from the real pieces, which only adds freedom.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.ndimage import distance_transform_edt, label

from planner.world.floor import TRACER_CIRCUMSCRIBED_RADIUS_M

from datagen.errors import DatagenError

from .config import ProceduralConfig
from .furniture import FURNITURE, ROOM_TYPES, Placed
from .pieces import PieceBuilder
from .regions import keep_reachable
from .scene import Furniture, Region, Scene, build_grids, known_from_rects

GENERATOR_VERSION = 1
MIN_ROOM_FREE_M2 = 1.0


class _Raster:
    """Floor raster used while placing: blocked cells (walls, furniture, reserved)."""

    def __init__(self, lo: np.ndarray, hi: np.ndarray, res: float) -> None:
        self.lo, self.res = lo, res
        n = np.ceil((hi - lo) / res).astype(int)
        self.xs = lo[0] + res * (np.arange(n[0]) + 0.5)
        self.ys = lo[1] + res * (np.arange(n[1]) + 0.5)
        self.known = np.zeros(n, dtype=bool)
        self.blocked = np.zeros(n, dtype=bool)
        self.reserved = np.zeros(n, dtype=bool)

    def rect_mask(self, center, size, yaw: float, pad: float = 0.0) -> np.ndarray:
        c, s = math.cos(yaw), math.sin(yaw)
        dx = self.xs[:, None] - center[0]
        dy = self.ys[None, :] - center[1]
        u, v = c * dx + s * dy, -s * dx + c * dy
        return (np.abs(u) <= size[0] / 2 + pad) & (np.abs(v) <= size[1] / 2 + pad)

    def box_mask(self, x0: float, y0: float, x1: float, y1: float) -> np.ndarray:
        return ((self.xs >= x0) & (self.xs <= x1))[:, None] & ((self.ys >= y0) & (self.ys <= y1))[None, :]

    def free_components(self, blocked: np.ndarray, radius: float) -> np.ndarray:
        free = ~(blocked | ~self.known)
        clear = distance_transform_edt(np.pad(free, 1), sampling=self.res)[1:-1, 1:-1] - 0.5 * self.res
        labels, _ = label(self.known & (clear > radius), structure=np.ones((3, 3), dtype=int))
        return labels


class _House:
    """Rooms, walls and doorways of one house (all in metres, house floor at [0, W] x [0, D])."""

    def __init__(self, cfg: ProceduralConfig, rng: np.random.Generator) -> None:
        self.cfg = cfg
        self.W = float(rng.uniform(*cfg.width_m))
        self.D = float(rng.uniform(*cfg.depth_m))
        n_rooms = int(rng.integers(cfg.rooms[0], cfg.rooms[1] + 1))
        self.rooms: list[list[float]] = [[0.0, 0.0, self.W, self.D]]
        self.cuts: list[tuple[int, float, float, float]] = []  # (axis, position, from, to)
        for _ in range(n_rooms - 1):
            if not self._cut(rng):
                break

    def _cut(self, rng: np.random.Generator) -> bool:
        """Split the largest splittable room across its longer side."""
        m = self.cfg.min_room_side_m
        order = sorted(range(len(self.rooms)), key=lambda i: -(self.rooms[i][2] - self.rooms[i][0]) * (self.rooms[i][3] - self.rooms[i][1]))
        for i in order:
            x0, y0, x1, y1 = self.rooms[i]
            axis = 0 if (x1 - x0) >= (y1 - y0) else 1
            lo, hi = (x0, x1) if axis == 0 else (y0, y1)
            if hi - lo < 2 * m:
                continue
            pos = float(rng.uniform(max(lo + m, lo + 0.35 * (hi - lo)), min(hi - m, lo + 0.65 * (hi - lo))))
            if axis == 0:
                self.rooms[i:i + 1] = [[x0, y0, pos, y1], [pos, y0, x1, y1]]
                self.cuts.append((0, pos, y0, y1))
            else:
                self.rooms[i:i + 1] = [[x0, y0, x1, pos], [x0, pos, x1, y1]]
                self.cuts.append((1, pos, x0, x1))
            return True
        return False

    def build_walls(self, out: PieceBuilder, rng: np.random.Generator) -> list[dict]:
        """Outer walls, interior walls with one doorway each (and a lintel). Returns doors."""
        c, t, H = self.cfg, self.cfg.wall_thickness_m, self.cfg.wall_height_m
        W, D = self.W, self.D
        out.add_box([W / 2, -t / 2, H / 2], [W + 2 * t, t, H], 0.0, "wall")
        out.add_box([W / 2, D + t / 2, H / 2], [W + 2 * t, t, H], 0.0, "wall")
        out.add_box([-t / 2, D / 2, H / 2], [t, D, H], 0.0, "wall")
        out.add_box([W + t / 2, D / 2, H / 2], [t, D, H], 0.0, "wall")
        doors = []
        for axis, pos, a, b in self.cuts:
            width = float(rng.uniform(*c.door_width_m))
            margin = 0.25 + t
            mid = float(rng.uniform(a + margin + width / 2, b - margin - width / 2))
            segs = [(a, mid - width / 2, 0.0, H), (mid + width / 2, b, 0.0, H), (mid - width / 2, mid + width / 2, c.door_height_m, H)]
            for s0, s1, z0, z1 in segs:
                if s1 - s0 <= 1e-6:
                    continue
                cen, size = [(s0 + s1) / 2, (z0 + z1) / 2], [s1 - s0, z1 - z0]
                if axis == 0:
                    out.add_box([pos, cen[0], cen[1]], [t, size[0], size[1]], 0.0, "wall")
                else:
                    out.add_box([cen[0], pos, cen[1]], [size[0], t, size[1]], 0.0, "wall")
            xy = (pos, mid) if axis == 0 else (mid, pos)
            doors.append({"axis": axis, "center": xy, "width": width})
        return doors

    def room_interior(self, r: list[float]) -> list[float]:
        """Room rectangle minus the half thickness of interior walls."""
        h = self.cfg.wall_thickness_m / 2
        x0, y0, x1, y1 = r
        return [x0 + (h if x0 > 0 else 0), y0 + (h if y0 > 0 else 0), x1 - (h if x1 < self.W else 0), y1 - (h if y1 < self.D else 0)]


MAX_ATTEMPTS = 8
MIN_REGIONS = 1  # reachable target regions a scene must have (tasks are sampled on them)


def generate(seed: int, cfg: ProceduralConfig | None = None) -> Scene:
    """The procedural scene of ``seed`` (same seed, same scene, byte for byte).

    A layout whose free floor covers less than ``min_free_fraction`` of the rooms, or
    with no reachable target region (no furniture placed: no task can be sampled, so a
    dataset run would come up a whole scene's quota short; seeds 26 and 55 of the first 60
    drew such layouts), is redrawn from the next attempt's stream (still a function of the
    seed alone; every other seed keeps its first layout)."""
    cfg = cfg or ProceduralConfig()
    for attempt in range(MAX_ATTEMPTS):
        scene, fraction = _generate_once(int(seed), attempt, cfg)
        if fraction >= cfg.min_free_fraction and len(scene.regions) >= MIN_REGIONS:
            return scene
    raise DatagenError(f"seed {seed}: no layout with free floor >= {cfg.min_free_fraction:.0%} of the rooms and "
                       f">= {MIN_REGIONS} reachable target region(s) in {MAX_ATTEMPTS} attempts")


def _generate_once(seed: int, attempt: int, cfg: ProceduralConfig) -> tuple[Scene, float]:
    rng = np.random.default_rng(np.random.SeedSequence([seed, GENERATOR_VERSION, attempt]))
    house = _House(cfg, rng)
    out = PieceBuilder()
    doors = house.build_walls(out, rng)
    t = cfg.wall_thickness_m
    interiors = [house.room_interior(r) for r in house.rooms]
    door_rects = []
    for d in doors:
        (x, y), w = d["center"], d["width"]
        door_rects.append([x - t, y - w / 2, x + t, y + w / 2] if d["axis"] == 0 else [x - w / 2, y - t, x + w / 2, y + t])

    grid = cfg.grid
    raster = _Raster(np.array([-t, -t]), np.array([house.W + t, house.D + t]), grid.floor_resolution_m)
    for r in interiors + door_rects:
        raster.known |= raster.box_mask(*r)
    for d in doors:  # keep the approach to every doorway clear
        (x, y), w = d["center"], d["width"]
        depth = cfg.door_clearance_m
        size = [2 * depth, w] if d["axis"] == 0 else [w, 2 * depth]
        raster.reserved |= raster.rect_mask((x, y), size, 0.0)

    furniture: list[Furniture] = []
    regions: list[Region] = []
    types = list(ROOM_TYPES)
    room_types = [types[int(i)] for i in rng.permutation(len(types))[: len(interiors)]]
    for ri, (room, rtype) in enumerate(zip(interiors, room_types)):
        want = int(rng.integers(cfg.furniture_per_room[0], cfg.furniture_per_room[1] + 1))
        cats, weights = zip(*ROOM_TYPES[rtype])
        p = np.asarray(weights, float) / sum(weights)
        for _ in range(want):
            cat = cats[int(rng.choice(len(cats), p=p))]
            placed = _place(cat, room, raster, doors, interiors, rng, cfg)
            if placed is None:
                continue
            items = [placed] + (_chairs_for(placed, room, raster, doors, interiors, rng, cfg) if cat == "table" else [])
            for cat_i, center, yaw, size in items:
                name = f"{cat_i}-{len(furniture)}"
                pl = Placed(name, np.asarray(center), yaw, size, out)
                regions += FURNITURE[cat_i].build(pl, rng)
                furniture.append(Furniture(name, cat_i, center, size, yaw))

    pieces = out.build()
    bounds = np.array([[-t, -t, 0.0], [house.W + t, house.D + t, cfg.wall_height_m]])
    esdf, floor, _, _ = build_grids(pieces, bounds, known_from_rects(interiors + door_rects), grid)
    regions = keep_reachable(regions, floor, grid)
    room_area = sum((r[2] - r[0]) * (r[3] - r[1]) for r in interiors)
    params = {"generator": "procedural", "generator_version": GENERATOR_VERSION, "attempt": attempt, "config": cfg.to_dict(),
              "room_types": room_types, "doors": [{"axis": d["axis"], "center": [round(v, 9) for v in d["center"]],
                                                    "width": round(d["width"], 9)} for d in doors]}  # fmt: skip
    return Scene(f"proc-{int(seed)}", "procedural", int(seed), params, bounds, pieces, esdf, floor,
                 regions, furniture, [[round(v, 9) for v in r] for r in interiors]), floor.free_area_m2() / room_area  # fmt: skip


def _ok(raster: _Raster, blocked: np.ndarray, doors: list[dict], interiors: list[list[float]]) -> bool:
    """Every doorway in the largest free component, and each room keeps free floor in it."""
    labels = raster.free_components(blocked, TRACER_CIRCUMSCRIBED_RADIUS_M)
    if labels.max() == 0:
        return False
    big = 1 + int(np.argmax(np.bincount(labels.ravel())[1:]))
    comp = labels == big
    for d in doors:
        i = min(int((d["center"][0] - raster.lo[0]) / raster.res), comp.shape[0] - 1)
        j = min(int((d["center"][1] - raster.lo[1]) / raster.res), comp.shape[1] - 1)
        if not comp[i, j]:
            return False
    cell = raster.res**2
    return all((comp & raster.box_mask(*r)).sum() * cell >= MIN_ROOM_FREE_M2 for r in interiors)


def _try(raster: _Raster, center, size, yaw: float, doors, interiors, reserve_ok: bool = False) -> bool:
    m = raster.rect_mask(center, size, yaw)
    room_ok = not (m & ~raster.known).any() and not (m & raster.blocked).any()
    if not room_ok or (not reserve_ok and (m & raster.reserved).any()):
        return False
    new = raster.blocked | m
    if not _ok(raster, new, doors, interiors):
        return False
    raster.blocked = new
    return True


def _place(cat: str, room, raster: _Raster, doors, interiors, rng: np.random.Generator, cfg: ProceduralConfig):
    """One item of ``cat`` in ``room`` -> (cat, center, yaw, size) or None after the tries."""
    kind = FURNITURE[cat]
    x0, y0, x1, y1 = room
    gap = 0.02
    for _ in range(cfg.placement_tries):
        size = kind.sample_size(rng)
        if kind.against_wall:
            side = int(rng.integers(4))  # wall the item's back (+y) faces: 0 south, 1 east, 2 north, 3 west
            yaw = [math.pi, math.pi / 2, 0.0, -math.pi / 2][side]
            along = (x0, x1) if side in (0, 2) else (y0, y1)
            if along[1] - along[0] < size[0] + 2 * gap:
                continue
            s = float(rng.uniform(along[0] + size[0] / 2 + gap, along[1] - size[0] / 2 - gap))
            off = size[1] / 2 + gap
            center = {0: (s, y0 + off), 1: (x1 - off, s), 2: (s, y1 - off), 3: (x0 + off, s)}[side]
        else:
            yaw = float(rng.choice([0.0, math.pi / 2]))
            half = np.abs([[math.cos(yaw), math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]]) @ size[:2] / 2
            if x1 - x0 < 2 * half[0] + 1.2 or y1 - y0 < 2 * half[1] + 1.2:
                continue
            center = (float(rng.uniform(x0 + half[0] + 0.6, x1 - half[0] - 0.6)), float(rng.uniform(y0 + half[1] + 0.6, y1 - half[1] - 0.6)))
        if _try(raster, center, size, yaw, doors, interiors):
            return cat, center, yaw, size
    return None


def _chairs_for(table, room, raster: _Raster, doors, interiors, rng: np.random.Generator, cfg: ProceduralConfig):
    """Chairs around a table, facing it (their backs away from it), slightly turned."""
    _, center, yaw, size = table
    out = []
    c, s = math.cos(yaw), math.sin(yaw)
    slots = [(0.0, -1), (0.0, 1)] + ([(-0.25, -1), (0.25, -1)] if size[0] > 1.3 else [])
    for k in rng.permutation(len(slots))[: int(rng.integers(1, len(slots) + 1))]:
        frac, side = slots[int(k)]
        csize = FURNITURE["chair"].sample_size(rng)
        u = frac * size[0]
        v = side * (size[1] / 2 + csize[1] / 2 + rng.uniform(0.02, 0.10))
        cc = (center[0] + c * u - s * v, center[1] + s * u + c * v)
        cyaw = yaw + (0.0 if side > 0 else math.pi) + float(rng.uniform(-0.25, 0.25))
        if _try(raster, cc, csize, cyaw, doors, interiors):
            out.append(("chair", cc, cyaw, csize))
    return out
