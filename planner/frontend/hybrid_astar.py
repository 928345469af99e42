"""Hybrid A* for the differential-drive base on the scene's floor plan.

Why hybrid A*: the reward (Appendix A) penalizes curvature above kappa_max = 2 m^-1 and any
lateral slip, so a turn-in-place or grid-staircase guess starts the optimizer far from a
feasible trajectory. Motion primitives here are arcs of curvature {-kappa_max, -kappa_max/2,
0, +kappa_max/2, +kappa_max}, driven forward or in reverse, so the guess already satisfies
the nonholonomic model. The heuristic is an obstacle-aware 2-D Dijkstra distance from the
goal (computed once per query), which keeps expansions in the low hundreds in rooms, and
analytic expansions (cusp-free Dubins shots to the goal, ``planner.frontend.dubins``) end
most searches within a few expansions.

The footprint test uses a 2-D Euclidean distance field of the floor's obstacles and three
discs along the base's long axis that together cover the Tracer box.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass
from functools import cached_property, partial

import numpy as np

from planner.frontend.dubins import dubins_paths


#: after the first expansion, analytic expansions are tried only this close to the goal
#: (obstacle-aware distance, m): farther out they rarely clear the clutter in between
SHOT_RANGE_M = 3.0
#: an analytic expansion keeps this footprint clearance (m) except in its last
#: SHOT_NEAR_GOAL_M, where the goal's own tight spot is
SHOT_MARGIN_M = 0.1
SHOT_NEAR_GOAL_M = 0.8
#: goal base poses closer than this to an obstacle need a free straight approach of one of
#: APPROACH_LENGTHS_M (``approach_segment``); the front end plans to its pre-pose
APPROACH_CLEARANCE_M = 0.1
APPROACH_LENGTHS_M = (0.3, 0.6)
#: the budget fallback's grid path pays up to 1 + this per metre near obstacles
FALLBACK_CROWDING = 4.0


@dataclass(frozen=True)
class FloorField:
    """Distance (m) from each floor cell centre to the nearest base-height obstacle."""

    origin: np.ndarray  # [2] xy of cell (0, 0)'s centre
    resolution: float
    dist: np.ndarray  # [nx, ny] float

    @classmethod
    def from_floor_grid(cls, floor, band: str = "base") -> "FloorField":
        """View of ``planner.world.floor.FloorGrid.clearance(band)`` with cell-centre origin."""
        return cls(floor.origin + 0.5 * floor.resolution, float(floor.resolution), floor.clearance(band))

    @cached_property
    def gradient_bound(self) -> float:
        """A bound on the gradient's norm of ``lookup`` inside the grid (per metre; inf when the
        distances are not all finite). In a cell the bilinear x slope is a blend of the two
        x differences of its corners, so ``|d/dx| <= Lx = max |dist[i+1, j] - dist[i, j]| /
        resolution`` (likewise y) and the norm is at most ``hypot(Lx, Ly)``; about sqrt(2)
        for a Euclidean distance. The compiled search clears whole groups of footprint
        samples with it (``hybrid_astar.c``, ``clear_at_least``)."""
        d = self.dist
        if d.shape[0] < 2 or d.shape[1] < 2 or not np.isfinite(d).all():
            return math.inf
        return float(math.hypot(np.abs(np.diff(d, axis=0)).max(), np.abs(np.diff(d, axis=1)).max()) / self.resolution)

    def lookup(self, xy: np.ndarray) -> np.ndarray:
        """Bilinear distance at points ``[..., 2]`` (outside the grid: 0, i.e. blocked)."""
        g = (np.asarray(xy, float) - self.origin) / self.resolution
        i0 = np.floor(g).astype(np.intp)
        nx, ny = self.dist.shape
        inside = (i0[..., 0] >= 0) & (i0[..., 1] >= 0) & (i0[..., 0] < nx - 1) & (i0[..., 1] < ny - 1)
        a, b = np.clip(i0[..., 0], 0, nx - 2), np.clip(i0[..., 1], 0, ny - 2)
        f = g - i0
        fx, fy = f[..., 0], f[..., 1]
        D = self.dist.ravel()
        k = a * ny + b
        v = (D[k] * (1 - fx) + D[k + ny] * fx) * (1 - fy) + (D[k + 1] * (1 - fx) + D[k + ny + 1] * fx) * fy
        return np.where(inside, v, 0.0)


@dataclass(frozen=True)
class Footprint:
    """The base box as a grid of sample points in the base frame.

    If every sample is at least ``required`` from the nearest blocked cell, every point of
    the box is at least ``margin`` from it: ``required = margin + half the sample grid's
    cell diagonal``. Unlike a disc cover, this does not overshoot the box's front by
    ~0.2 m, which matters when the base must stand close to a table to reach across it.
    """

    offsets: np.ndarray  # [M, 2] sample points in the base frame
    required: float  # clearance each sample needs (m)

    @classmethod
    def for_box(cls, length: float, width: float, margin: float = 0.03, spacing: float = 0.08) -> "Footprint":
        nx, ny = int(math.ceil(length / spacing)) + 1, int(math.ceil(width / spacing)) + 1
        xs, ys = np.linspace(-length / 2, length / 2, nx), np.linspace(-width / 2, width / 2, ny)
        gx, gy = np.meshgrid(xs, ys, indexing="ij")
        half_diag = 0.5 * math.hypot(xs[1] - xs[0], ys[1] - ys[0])
        return cls(np.stack([gx.ravel(), gy.ravel()], -1), margin + half_diag)

    def clearance(self, field: FloorField, x, y, th) -> np.ndarray:
        """Min over samples of (distance field - required); >= 0 means the footprint is free."""
        x, y, th = np.broadcast_arrays(np.asarray(x, float), np.asarray(y, float), np.asarray(th, float))
        c, s = np.cos(th)[..., None], np.sin(th)[..., None]
        px = x[..., None] + c * self.offsets[:, 0] - s * self.offsets[:, 1]
        py = y[..., None] + s * self.offsets[:, 0] + c * self.offsets[:, 1]
        return (field.lookup(np.stack([px, py], -1)) - self.required).min(-1)

    @cached_property
    def reach(self) -> float:
        """Distance from the base centre to the farthest sample (m)."""
        return float(np.linalg.norm(self.offsets, axis=1).max())

    def free(self, field: FloorField, x, y, th) -> np.ndarray:
        """``clearance(...) >= 0``, answered from the centre's distance where that decides it
        (the distance field is 1-Lipschitz: a centre farther than the farthest sample's
        reach is free); only undecided poses pay for the full sample test."""
        x, y, th = np.broadcast_arrays(np.asarray(x, float), np.asarray(y, float), np.asarray(th, float))
        d = field.lookup(np.stack([x, y], -1))
        out = d >= self.reach + self.required + field.resolution  # bilinear interpolation error margin
        todo = ~out & (d > 0)
        if todo.any():
            out[todo] = self.clearance(field, x[todo], y[todo], th[todo]) >= 0
        return out


@dataclass
class AStarResult:
    path: np.ndarray | None  # [N, 3] x, y, theta (theta unwrapped), or None
    expansions: int
    reason: str  # "ok", "start_blocked", "goal_blocked", "no_path", "budget"
    cusps: int = 0  # changes of drive direction along the path (0 for the grid fallback)


def _dijkstra_heuristic(field: FloorField, goal_xy, min_clear: float, comfort_m: float = 0.0, crowding: float = 0.0) -> np.ndarray:
    """8-connected grid distance (m) from every free cell to the goal's cell (inf if cut off).

    With ``crowding > 0`` a step whose cells are closer than ``comfort_m`` to an obstacle
    costs up to ``1 + crowding`` times its length (linearly in the shortfall): the
    distance then prefers the middle of a passage (no longer a lower bound)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra

    free = field.dist >= min_clear
    nx, ny = free.shape
    gi = np.clip(np.round((np.asarray(goal_xy) - field.origin) / field.resolution).astype(int), 0, [nx - 1, ny - 1])
    free_goal = free.copy()
    free_goal[gi[0], gi[1]] = True  # the search starts at the goal cell even if it is tight
    idx = np.arange(nx * ny).reshape(nx, ny)

    def shift(d: int, n: int) -> tuple[slice, slice]:  # (cells, their neighbours at offset d)
        return (slice(0, n - d), slice(d, n)) if d >= 0 else (slice(-d, n), slice(0, n + d))

    rows, cols, w = [], [], []
    for di, dj, c in ((1, 0, 1.0), (0, 1, 1.0), (1, 1, math.sqrt(2)), (1, -1, math.sqrt(2))):
        (sa, da), (sb, db) = shift(di, nx), shift(dj, ny)
        m = free_goal[sa, sb] & free_goal[da, db]
        rows.append(idx[sa, sb][m])
        cols.append(idx[da, db][m])
        step = np.full(int(m.sum()), c * field.resolution)
        if crowding > 0:
            d_mid = 0.5 * (field.dist[sa, sb][m] + field.dist[da, db][m])
            step *= 1 + crowding * np.clip(1 - d_mid / comfort_m, 0, 1)
        w.append(step)
    r, c_, ww = np.concatenate(rows), np.concatenate(cols), np.concatenate(w)
    G = coo_matrix((ww, (r, c_)), shape=(nx * ny, nx * ny)).tocsr()
    H = dijkstra(G, directed=False, indices=int(idx[gi[0], gi[1]]))
    return H.reshape(nx, ny)


def hybrid_astar(
    field: FloorField,
    footprint: Footprint,
    start: np.ndarray,
    goal: np.ndarray,
    *,
    kappa_max: float,  # the robot file's (RobotModel.kappa_max)
    step: float = 0.25,
    xy_tol: float = 0.3,
    heading_tol: float = 0.6,
    reverse_penalty: float = 1.5,
    turn_penalty: float = 0.05,
    max_expansions: int = 3000,
    heading_bins: int = 36,
    heuristic_weight: float = 1.0,
    switch_penalty: float = 2.0,
    shot_every: int = 4,
    shot_step: float = 0.1,
    native: bool | None = None,
) -> AStarResult:
    """Plan a forward/reverse arc path from ``start`` to ``goal`` (each [x, y, theta]).

    ``switch_penalty`` (m) is charged per change of drive direction (a cusp). At the first
    expansion, and every ``shot_every`` expansions within ``SHOT_RANGE_M`` of the goal, the
    search tries an analytic expansion: a Dubins path to the goal itself, forward or
    backward, checked every ``shot_step`` m; the first collision-free one whose cost is within
    one turn-around of the obstacle-aware distance ends the search on the goal pose exactly
    (``shot_every = 0`` disables them).

    ``native``: run the search loop in C (``hybrid_astar.c``, about 50 times faster per
    expansion), in Python (the reference), or (None) in C when a C compiler works. Both
    loops perform the same operations in the same order."""
    start, goal = np.asarray(start, float), np.asarray(goal, float)
    if footprint.clearance(field, *start) < 0:
        return AStarResult(None, 0, "start_blocked")
    if footprint.clearance(field, *goal) < 0:
        return AStarResult(None, 0, "goal_blocked")
    # heuristic grid: cells where the base's inscribed half-width fits (never overestimates
    # the cost-to-go, and knows walls are walls)
    inscribed = float(np.abs(footprint.offsets[:, 1]).max())
    H = _dijkstra_heuristic(field, goal[:2], inscribed)
    prims = _primitives(kappa_max, step, reverse_penalty, turn_penalty)
    args = (field, footprint, H, start, goal, prims)
    kw = dict(xy_tol=xy_tol, heading_tol=heading_tol, max_expansions=max_expansions, heading_bins=heading_bins,
              heuristic_weight=heuristic_weight, switch_penalty=switch_penalty, shot_every=shot_every, shot_step=shot_step,
              reverse_penalty=reverse_penalty, kappa_max=kappa_max)  # fmt: skip
    if native is None:
        from . import native_search

        native = native_search.available()
    if native:
        from . import native_search

        reason, expansions, chain, cusps, tail = native_search.search(*args, **kw)
    else:
        reason, expansions, chain, cusps, tail = _search_python(*args, **kw)
    if reason == "ok":
        path = chain
        if tail is not None:
            tail[:, 2] += np.round((path[-1, 2] - tail[0, 2]) / (2 * math.pi)) * 2 * math.pi
            path = np.vstack([path, tail[1:]])
        path[:, 2] = np.unwrap(path[:, 2])
        return AStarResult(path, expansions, "ok", cusps)
    if reason == "budget":
        # the fallback follows a distance that keeps off obstacles where it can: the
        # plain one hugs corners the box cannot turn around, and the optimizer then
        # settled in collision (most collision defects of budget-limited searches)
        Hc = _dijkstra_heuristic(field, goal[:2], inscribed, footprint.reach + footprint.required, FALLBACK_CROWDING)
        fallback = grid_path(field, Hc, start, goal)
        return AStarResult(fallback, expansions, "budget_grid_fallback" if fallback is not None else "budget")
    return AStarResult(None, expansions, "no_path")


@dataclass(frozen=True)
class Primitives:
    """The lattice's motion primitives: arcs of 5 curvatures, forward and reverse, each
    sampled at ``n_sub`` points (local frame) for the footprint test."""

    LX: np.ndarray  # [n_prims, n_sub] local x of each sample
    LY: np.ndarray
    LT: np.ndarray  # local heading change
    costs: np.ndarray  # [n_prims] length (times the reverse penalty) plus the turn penalty
    direction: np.ndarray  # [n_prims] +1 forward, -1 reverse


def _primitives(kappa_max: float, step: float, reverse_penalty: float, turn_penalty: float, n_sub: int = 4) -> Primitives:
    curv = np.array([-1.0, -0.5, 0.0, 0.5, 1.0]) * kappa_max
    locs, costs, dirs = [], [], []
    for k in curv:
        for direction in (1.0, -1.0):
            s = np.linspace(step / n_sub, step, n_sub) * direction
            if abs(k) < 1e-9:
                loc = np.stack([s, np.zeros_like(s), np.zeros_like(s)], -1)
            else:
                loc = np.stack([np.sin(k * s) / k, (1 - np.cos(k * s)) / k, k * s], -1)
            locs.append(loc)
            costs.append(step * (reverse_penalty if direction < 0 else 1.0) + turn_penalty * abs(k) * step)
            dirs.append(int(direction))
    LX, LY, LT = (np.ascontiguousarray(np.stack([loc[:, a] for loc in locs])) for a in range(3))
    return Primitives(LX, LY, LT, np.array(costs, float), np.array(dirs, np.int32))


def heuristic_at(field: FloorField, H: np.ndarray, x: float, y: float) -> float:
    """The heuristic grid's value at the cell nearest (x, y) (inf off the grid)."""
    i = int(round((x - field.origin[0]) / field.resolution))
    j = int(round((y - field.origin[1]) / field.resolution))
    if not (0 <= i < H.shape[0] and 0 <= j < H.shape[1]):
        return math.inf
    return float(H[i, j])


def _search_python(field: FloorField, footprint: Footprint, H: np.ndarray, start: np.ndarray, goal: np.ndarray,
                   prims: Primitives, *, xy_tol: float, heading_tol: float, max_expansions: int, heading_bins: int,
                   heuristic_weight: float, switch_penalty: float, shot_every: int, shot_step: float,
                   reverse_penalty: float, kappa_max: float) -> tuple:  # fmt: skip
    """The search loop (the reference for ``hybrid_astar.c``): (reason "ok" / "budget" /
    "no_path", expansions, node chain ``[n, 3]`` or None, cusps, Dubins tail ``[m, 3]`` or None)."""
    res = field.resolution
    h = partial(heuristic_at, field, H)
    LX, LY, LT = prims.LX, prims.LY, prims.LT  # [n_prims, n_sub]
    costs = [float(c) for c in prims.costs]
    prim_dir = [int(d) for d in prims.direction]

    def key(x, y, th):
        return (int(round(x / res / 2)), int(round(y / res / 2)), int(round((th % (2 * math.pi)) / (2 * math.pi) * heading_bins)) % heading_bins)

    def shot(pose, direction, hv):
        """A collision-free Dubins path from ``pose`` to the goal and its drive direction,
        or (None, 0) (see ``hybrid_astar``)."""
        budget = (hv + math.pi / kappa_max + 0.5) * max(reverse_penalty, 1.0)  # may turn around once, no more
        cands = []
        for rev in (False, True):
            d = -1 if rev else 1
            pen, sw = (reverse_penalty if rev else 1.0), (switch_penalty if direction and d != direction else 0.0)
            cands += [(p.length * pen + sw, d, p) for p in dubins_paths(pose, goal, 1.0 / kappa_max, reverse=rev, max_length=(budget - sw) / pen)]
        for c, d, p in sorted(cands, key=lambda t: t[0])[:4]:
            q = p.sample(shot_step)
            cl = footprint.clearance(field, q[:, 0], q[:, 1], q[:, 2])
            # free everywhere, and away from the goal's own tight spot with a margin: a path
            # grazing furniture is a guess the optimizer spends its iterations pushing away
            far = np.arange(len(q))[::-1] * shot_step > SHOT_NEAR_GOAL_M
            if (cl >= 0).all() and (cl[far] >= SHOT_MARGIN_M).all():
                return q, d
        return None, 0

    start_key = key(*start)
    nodes = [(start, -1, 0.0, 0)]  # pose, parent, g, drive direction into it (0: start)
    best_g = {start_key: 0.0}
    heap = [(heuristic_weight * h(start[0], start[1]), 0.0, 0)]
    expansions = 0
    while heap:
        f, g, idx = heapq.heappop(heap)
        pose, _, g_node, direction = nodes[idx]
        if g > g_node + 1e-12:
            continue
        expansions += 1
        tail, tail_dir = None, 0
        if shot_every and (expansions == 1 or expansions % shot_every == 0):
            hv = h(pose[0], pose[1])
            if expansions == 1 or hv <= SHOT_RANGE_M:
                tail, tail_dir = shot(pose, direction, hv)
        dth = (pose[2] - goal[2] + math.pi) % (2 * math.pi) - math.pi
        if tail is not None or (math.hypot(pose[0] - goal[0], pose[1] - goal[1]) <= xy_tol and abs(dth) <= heading_tol):
            chain, dirs = [], [tail_dir]
            while idx >= 0:
                chain.append(nodes[idx][0])
                dirs.append(nodes[idx][3])
                idx = nodes[idx][1]
            dirs = [d for d in dirs if d]
            cusps = sum(a != b for a, b in zip(dirs[:-1], dirs[1:]))
            return "ok", expansions, np.array(chain[::-1]), cusps, tail
        if expansions > max_expansions:
            return "budget", expansions, None, 0, None
        # all primitives from this pose in one footprint query
        c, s_ = math.cos(pose[2]), math.sin(pose[2])
        wx = pose[0] + c * LX - s_ * LY  # [n_prims, n_sub]
        wy = pose[1] + s_ * LX + c * LY
        wt = pose[2] + LT
        free = footprint.free(field, wx, wy, wt).all(-1)
        for p in np.nonzero(free)[0]:
            end = np.array([wx[p, -1], wy[p, -1], wt[p, -1]])
            kk = key(*end)
            d_p = prim_dir[p]
            ng = g + costs[p] + (switch_penalty if direction and d_p != direction else 0.0)
            if ng >= best_g.get(kk, math.inf):
                continue
            hv = h(end[0], end[1])
            if not math.isfinite(hv):
                continue
            best_g[kk] = ng
            nodes.append((end, idx, ng, d_p))
            heapq.heappush(heap, (ng + heuristic_weight * hv, ng, len(nodes) - 1))
    return "no_path", expansions, None, 0, None


def approach_segment(field: FloorField, footprint: Footprint, goal: np.ndarray, lengths: tuple[float, ...] = APPROACH_LENGTHS_M,
                     step: float = 0.1):  # fmt: skip
    """(straight segment pre-pose -> goal ``[n, 3]``, pre-pose): the first of ``lengths`` whose
    straight drive into ``goal`` (forward, else backing in) keeps the footprint free, or
    (None, goal) when there is none."""
    c, s = math.cos(goal[2]), math.sin(goal[2])
    for L in lengths:
        for sign in (1.0, -1.0):  # drive in forward, or back in
            u = np.linspace(-sign * L, 0.0, max(int(math.ceil(L / step)), 1) + 1)
            seg = np.column_stack([goal[0] + u * c, goal[1] + u * s, np.full_like(u, goal[2])])
            if footprint.free(field, seg[:, 0], seg[:, 1], seg[:, 2]).all():
                return seg, seg[0].copy()
    return None, goal


def grid_path(field: FloorField, H: np.ndarray, start: np.ndarray, goal: np.ndarray) -> np.ndarray | None:
    """Steepest descent on the Dijkstra cost-to-go from the start cell: a holonomic path with
    headings along its tangent. Used when hybrid A* runs out of budget: the optimizer then
    repairs curvature, and a guess in the right corridor beats no guess."""
    res = field.resolution
    nx, ny = H.shape
    ij = np.round((start[:2] - field.origin) / res).astype(int)
    if not (0 <= ij[0] < nx and 0 <= ij[1] < ny) or not np.isfinite(H[ij[0], ij[1]]):
        return None
    cells = [ij]
    for _ in range(nx * ny):
        i, j = cells[-1]
        if H[i, j] == 0:
            break
        nb = [(i + a, j + b) for a in (-1, 0, 1) for b in (-1, 0, 1) if (a or b) and 0 <= i + a < nx and 0 <= j + b < ny]
        best = min(nb, key=lambda c: H[c])
        if H[best] >= H[i, j]:
            break
        cells.append(np.array(best))
    xy = field.origin + res * np.array(cells, float)
    xy[0] = start[:2]
    xy = np.vstack([xy, goal[None, :2]])
    d = np.diff(xy, axis=0)
    th = np.concatenate([[start[2]], np.arctan2(d[:, 1], d[:, 0])])
    th[-1] = goal[2]
    return np.column_stack([xy, np.unwrap(th)])
