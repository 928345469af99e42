"""The front end's pieces: Dubins paths, hybrid A* with analytic expansions, the arm's
reachability map, and the drive-direction bounds the back end takes from the guess."""

import math

import numpy as np
import pytest

from planner.backend.nlp import TrajectoryNLP
from planner.frontend.dubins import dubins_paths
from planner.frontend.hybrid_astar import FloorField, Footprint, _dijkstra_heuristic, approach_segment, grid_path, hybrid_astar
from planner.frontend.reach import ReachMap
from planner.robot import kinematics as K

R = 0.5  # the Tracer's minimum turning radius (kappa_max = 2 / m)


def _wrap(a):
    return (a + math.pi) % (2 * math.pi) - math.pi


def _euler(path, h=5e-3):
    """The path's end pose by small unicycle steps from its word and segment lengths
    (independent of the closed-form arcs ``DubinsPath`` integrates with)."""
    x, y, th = path.start
    if path.reverse:
        th += math.pi
    for seg, L in zip(path.word, path.lengths):
        k = {"L": 1.0, "S": 0.0, "R": -1.0}[seg] / path.radius
        n = max(int(round(L / h)), 1)
        for _ in range(n):
            th_mid = th + 0.5 * k * L / n
            x, y, th = x + L / n * math.cos(th_mid), y + L / n * math.sin(th_mid), th + k * L / n
    return np.array([x, y, th])


def test_dubins_paths_land_on_the_goal_within_the_curvature_bound():
    rng = np.random.default_rng(0)
    words = set()
    for i in range(300):
        s = rng.uniform([-3, -3, -np.pi], [3, 3, np.pi])
        g = rng.uniform([-3, -3, -np.pi], [3, 3, np.pi])
        paths = dubins_paths(s, g, R)
        assert paths, "LSL and RSR exist for every pair of poses"
        assert [p.length for p in paths] == sorted(p.length for p in paths)
        for p in paths:
            words.add(p.word)
            q = p.sample(0.05)
            # integrated independently of the closed form: chord steps and heading changes
            assert np.allclose(q[0], s, atol=1e-9)
            assert np.allclose(q[-1, :2], g[:2], atol=1e-6) and abs(_wrap(q[-1, 2] - g[2])) < 1e-6
            ds = np.hypot(*np.diff(q[:, :2], axis=0).T)
            assert (np.abs(np.diff(q[:, 2])) <= 1.01 * ds / R + 1e-9).all()
            assert p.length >= math.hypot(*(g[:2] - s[:2])) - 1e-9
            if i < 40:  # small-step integration is slow: every word of the first 40 pairs
                assert np.abs(_euler(p)[:2] - g[:2]).max() < 2e-3
    assert words == {"LSL", "RSR", "LSR", "RSL", "RLR", "LRL"}


def test_dubins_straight_ahead_and_reverse():
    fwd = dubins_paths((0, 0, 0), (3, 0, 0), R)[0]
    assert fwd.length == pytest.approx(3.0) and not fwd.reverse
    back = dubins_paths((0, 0, 0), (-2, 0, 0), R, reverse=True)[0]
    assert back.length == pytest.approx(2.0)
    q = back.sample(0.5)
    # driven backward: the heading stays 0 while x decreases
    assert np.allclose(q[:, 2], 0.0) and (np.diff(q[:, 0]) < 0).all()
    # forward to a pose behind the robot needs a loop: longer than the reverse drive
    assert dubins_paths((0, 0, 0), (-2, 0, 0), R)[0].length > 2.0 + math.pi * R


def test_dubins_max_length_drops_exactly_the_longer_words():
    rng = np.random.default_rng(3)
    for _ in range(50):
        a, b = rng.uniform(-3, 3, 3), rng.uniform(-3, 3, 3)
        for rev in (False, True):
            every = dubins_paths(a, b, R, reverse=rev)
            cap = rng.uniform(0, 12)
            assert [p.word for p in dubins_paths(a, b, R, reverse=rev, max_length=cap)] == [p.word for p in every if p.length <= cap]


@pytest.fixture(scope="module")
def open_floor():
    """A 10 x 6 m room with a 1 m table block in the middle (distance field by hand)."""
    res = 0.05
    xs, ys = np.arange(0, 10, res), np.arange(0, 6, res)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    walls = np.minimum.reduce([X, 10 - X, Y, 6 - Y])
    dx = np.maximum(np.abs(X - 5) - 0.5, 0)
    dy = np.maximum(np.abs(Y - 3) - 0.5, 0)
    table = np.hypot(dx, dy)
    return FloorField(np.array([0.0, 0.0]), res, np.minimum(walls, table))


def test_hybrid_astar_ends_on_the_goal_exactly_with_an_analytic_expansion(open_floor):
    fp = Footprint.for_box(0.685, 0.57)
    start, goal = np.array([1.5, 1.5, math.pi]), np.array([8.5, 4.5, 0.5])  # start faces away
    res = hybrid_astar(open_floor, fp, start, goal, kappa_max=2.0, heuristic_weight=2.0)
    assert res.reason == "ok"
    assert np.allclose(res.path[-1, :2], goal[:2], atol=1e-6) and abs(_wrap(res.path[-1, 2] - goal[2])) < 1e-6
    assert fp.free(open_floor, res.path[:, 0], res.path[:, 1], res.path[:, 2]).all()
    # no cusp: the turn-around is one direction of travel (the switch penalty and the
    # forward / backward Dubins shots avoid them)
    s = TrajectoryNLP.base_controls(res.path)[:, 0]
    signs = np.sign(s[np.abs(s) > 1e-3])
    assert (np.diff(signs) == 0).all() and res.cusps == 0
    # the lattice alone needs far more expansions for the turn-around (here: its whole budget)
    lat = hybrid_astar(open_floor, fp, start, goal, kappa_max=2.0, heuristic_weight=2.0, shot_every=0)
    assert lat.expansions > 10 * res.expansions


def test_hybrid_astar_counts_the_cusps_of_its_path():
    """Nosed into a dead-end corridor with the goal in the room behind, facing the room:
    with a cheap switch the path backs out and drives forward (one cusp); the count is
    what the path's drive directions say; with cusps forbidden it turns around in one direction
    of travel."""
    from scipy.ndimage import distance_transform_edt

    res = 0.05
    X, Y = np.meshgrid(np.arange(0, 10, res), np.arange(0, 6, res), indexing="ij")
    free = ((X > 0.1) & (X < 6) & (Y > 0.1) & (Y < 5.9)) | ((X >= 6) & (X < 9) & (np.abs(Y - 3) < 0.45))
    field = FloorField(np.array([0.0, 0.0]), res, distance_transform_edt(free) * res)
    fp = Footprint.for_box(0.685, 0.57)
    for switch, want in ((0.5, 1), (2.0, None), (math.inf, 0)):  # inf: cusps forbidden (the expert's retry)
        r = hybrid_astar(field, fp, np.array([8.5, 3.0, 0.0]), np.array([3.0, 3.0, math.pi]), kappa_max=2.0,
                         heuristic_weight=2.0, switch_penalty=switch)  # fmt: skip
        assert r.reason == "ok"
        s = TrajectoryNLP.base_controls(r.path)[:, 0]
        signs = np.sign(s[np.abs(s) > 1e-3])
        assert r.cusps == int((np.diff(signs) != 0).sum())
        if want is not None:
            assert r.cusps == want


@pytest.mark.skipif(not __import__("planner.frontend.native_search", fromlist=["x"]).available(), reason="no C compiler")
def test_compiled_search_loop_equals_the_python_reference():
    """``hybrid_astar.c`` against ``_search_python`` (the reference) on random start / goal
    poses in procedural rooms, with cusps allowed and forbidden and a budget that runs out:
    the same outcome, expansions, cusps and path on every query."""
    from datagen.scenes import generate
    from planner.expert import FLOOR_BAND

    fp = Footprint.for_box(0.685, 0.57)
    rng = np.random.default_rng(11)
    outcomes = set()
    for seed in (0, 7):
        scene = generate(seed)
        field = FloorField.from_floor_grid(scene.floor, FLOOR_BAND)
        lo = field.origin
        hi = field.origin + field.resolution * (np.array(field.dist.shape) - 1)
        n = 0
        while n < 12:
            a, b = rng.uniform([*lo, -np.pi], [*hi, np.pi]), rng.uniform([*lo, -np.pi], [*hi, np.pi])
            if min(fp.clearance(field, *a), fp.clearance(field, *b)) < 0:
                continue
            n += 1
            for switch, budget in ((2.0, 300), (math.inf, 1500), (2.0, 15)):
                kw = dict(kappa_max=2.0, heuristic_weight=2.0, switch_penalty=switch, max_expansions=budget)
                py = hybrid_astar(field, fp, a, b, native=False, **kw)
                c = hybrid_astar(field, fp, a, b, native=True, **kw)
                outcomes.add(py.reason)
                assert (c.reason, c.expansions, c.cusps) == (py.reason, py.expansions, py.cusps)
                assert (c.path is None) == (py.path is None)
                if py.path is not None:
                    assert c.path.shape == py.path.shape and np.abs(c.path - py.path).max() < 1e-9
    assert {"ok", "budget_grid_fallback"} <= outcomes  # both ends of the search were compared


def test_the_fields_gradient_bound_bounds_every_change_of_its_lookup():
    """``FloorField.gradient_bound``, which lets the compiled search clear a group of footprint
    samples from its centre: on a procedural room's field no two points inside the grid differ
    by more than the bound times their distance (random pairs, close and far), the bound is
    near sqrt(2) for a Euclidean distance, and it is off (inf) for a field that is not finite."""
    from datagen.scenes import generate
    from planner.expert import FLOOR_BAND

    field = FloorField.from_floor_grid(generate(3).floor, FLOOR_BAND)
    L = field.gradient_bound
    assert 1.0 <= L <= 1.5
    rng = np.random.default_rng(5)
    lo = field.origin
    hi = field.origin + field.resolution * (np.array(field.dist.shape) - 1) - 1e-9
    a = rng.uniform(lo, hi, (20000, 2))
    step = rng.normal(size=(20000, 2)) * rng.choice([0.01, 0.1, 1.0], (20000, 1))
    b = a + step
    inside = ((b >= lo) & (b < hi)).all(1)
    a, b = a[inside], b[inside]
    change = np.abs(field.lookup(b) - field.lookup(a))
    dist = np.linalg.norm(b - a, axis=1)
    assert (change <= L * dist + 1e-12).all()
    assert (change / dist).max() > 0.9  # the pairs did reach the field's steep parts
    blocked = FloorField(field.origin, field.resolution, np.where(field.dist > 1.0, np.inf, field.dist))
    assert blocked.gradient_bound == math.inf


def test_budget_fallback_keeps_off_obstacles_where_a_wider_passage_exists():
    """A 1 m thick wall with two openings: a 0.7 m one straight ahead (just wider than the
    base) and a 1.6 m one 1.6 m aside. The plain distance squeezes through the narrow one;
    the fallback's crowding-weighted distance takes the wide one, farther from the wall."""
    from scipy.ndimage import distance_transform_edt

    from planner.frontend.hybrid_astar import FALLBACK_CROWDING

    res = 0.05
    X, Y = np.meshgrid(np.arange(0, 8, res), np.arange(0, 8, res), indexing="ij")
    blocked = (np.abs(X - 4) < 0.5) & ~((np.abs(Y - 3.0) < 0.35) | (np.abs(Y - 4.6) < 0.8))
    field = FloorField(np.array([0.0, 0.0]), res, distance_transform_edt(~blocked) * res)
    fp = Footprint.for_box(0.685, 0.57)
    start, goal = np.array([2.0, 3.0, 0.0]), np.array([6.0, 3.0, 0.0])
    inscribed = float(np.abs(fp.offsets[:, 1]).max())
    plain = grid_path(field, _dijkstra_heuristic(field, goal[:2], inscribed), start, goal)
    crowded = grid_path(field, _dijkstra_heuristic(field, goal[:2], inscribed, fp.reach + fp.required, FALLBACK_CROWDING), start, goal)
    y_at_wall = [p[np.argmin(np.abs(p[:, 0] - 4.0)), 1] for p in (plain, crowded)]
    assert abs(y_at_wall[0] - 3.0) < 0.1 and abs(y_at_wall[1] - 4.6) < 0.8
    assert field.lookup(crowded[:, :2]).min() > field.lookup(plain[:, :2]).min() + 0.1


def test_approach_segment_drives_straight_into_a_tight_goal(open_floor):
    fp = Footprint.for_box(0.685, 0.57)
    # parked facing the table's west side, 5 cm of clearance left
    goal = np.array([5 - 0.5 - 0.685 / 2 - fp.required - 0.05, 3.0, 0.0])
    assert 0 <= fp.clearance(open_floor, *goal) < 0.1
    seg, pre = approach_segment(open_floor, fp, goal)
    assert seg is not None
    assert np.allclose(seg[-1], goal) and pre[0] < goal[0] and pre[1] == goal[1]  # from behind, straight
    assert fp.free(open_floor, seg[:, 0], seg[:, 1], seg[:, 2]).all()
    # a pose boxed in ahead and behind (walls across its heading just beyond the
    # footprint) is free, but has no straight approach
    x0 = 5.0
    a = 0.685 / 2 + fp.required + 0.02
    X = np.arange(0, 10, 0.05)[:, None] + np.zeros((1, 120))
    pocket = FloorField(open_floor.origin, 0.05, np.minimum(np.abs(X - (x0 - a)), np.abs(X - (x0 + a))))
    wedged = np.array([x0, 3.0, 0.0])
    assert fp.clearance(pocket, *wedged) >= 0
    assert approach_segment(pocket, fp, wedged)[0] is None


def test_reach_map_keeps_every_pose_the_arm_can_take(robot):
    reach = ReachMap.build(robot, samples=50_000)
    rng = np.random.default_rng(1)  # other configurations than the map's own samples
    q = np.zeros((3000, 9))
    q[:, 3:] = rng.uniform(robot.arm_lower, robot.arm_upper, (3000, 6))
    T = K.tool_pose(robot, q)
    mount = np.asarray(robot.spec["mount"]["xyz_m"])
    r = np.hypot(T[:, 0, 3] - mount[0], T[:, 1, 3] - mount[1])
    ring = (r > 0.25) & (r < 0.6)
    assert ring.sum() > 500
    assert all(reach.reachable(Ti) for Ti in T[ring])
    # far above the arm, or below the floor, nothing is reachable
    for z in (1.6, -0.2):
        Tz = np.eye(4)
        Tz[2, 3] = z
        assert not reach.reachable(Tz)
        assert not reach.height_reachable(z, (0.0, 0.9))
    # pointing further down costs height (the Z1 reaches ~1.08 m with a level tool)
    assert reach.max_height(0.0) > reach.max_height(0.6) > reach.max_height(0.9)
    assert 0.9 < reach.max_height(0.3) < 1.25


def test_drive_directions_fix_each_segment_but_the_cusps():
    # forward 5 segments, then reverse 4: the segments on either side of the cusp are free
    x = np.concatenate([np.arange(6) * 0.2, 1.0 - np.arange(1, 5) * 0.2])
    knots = np.column_stack([x, np.zeros_like(x), np.zeros_like(x)])
    d = TrajectoryNLP.drive_directions(knots)
    assert d.tolist() == [1, 1, 1, 1, 0, 0, -1, -1, -1]


@pytest.mark.slow
def test_converged_plans_keep_the_guess_drive_direction(planner, solved):
    for task, plan in solved:
        if plan.guess is None:
            continue
        d = TrajectoryNLP.drive_directions(plan.guess[:, :3])
        s = TrajectoryNLP.base_controls(plan.q[:, :3])[:, 0]
        assert (s[d > 0] >= -1e-4).all() and (s[d < 0] <= 1e-4).all()


def test_the_travel_band_blocks_the_floor_under_table_tops_for_the_lattice(robot, proc_scene):
    """The floor's body band (0.6 m) lets a base drive under a 0.72-0.74 m desk or table top;
    the start arm's travel poses reach above 0.8 m, so the lattice searches a floor whose body
    layer goes up to ``travel_band_m`` (planner.world.floor.raise_body_band). Under each top (between
    its legs) the cell is free in the body band and blocked in the travel band; away from
    every piece of furniture both agree; the default band clears every travel pose."""
    from planner.config import PlannerConfig
    from planner.expert import ExpertPlanner
    from planner.world.floor import raise_body_band
    from planner.tasks import TRAVEL_POSES

    fl = proc_scene.floor
    tall = raise_body_band(proc_scene.floor, proc_scene.esdf, 1.05)
    tops = [f for f in proc_scene.furniture if fl.body_band_m < f.size[2] < 1.05 and f.category in ("desk", "table")]
    assert len(tops) >= 2, [f.name for f in proc_scene.furniture]  # the seed-3 scene has a desk and a table
    for f in tops:
        c = tuple(fl.world_to_cell(f.center_xy))
        assert not fl.obstacle_body[c] and tall.obstacle_body[c], f.name
    assert (tall.obstacle_body >= fl.obstacle_body).all()  # a superset, and the base layer is the same
    assert (tall.obstacle == fl.obstacle).all()
    far = fl.clearance("body") > 1.0
    assert far.any() and not tall.obstacle_body[far].any()

    cfg = PlannerConfig()
    top = max(float((K.sphere_centers(robot, np.r_[0.0, 0.0, 0.0, q])[:, 2] + robot.spheres.radius).max()) for q in TRAVEL_POSES)
    assert cfg.travel_band_m >= top, (cfg.travel_band_m, top)
    pl = ExpertPlanner(robot, cfg)
    pl.set_scene(proc_scene)
    for f in tops:
        assert pl._field.lookup(f.center_xy) > 0 and pl._search_field.lookup(f.center_xy) == 0, f.name
    off = ExpertPlanner(robot, PlannerConfig.from_dict({"travel_band_m": 0.0}))
    off.set_scene(proc_scene)
    assert off._search_field is off._field
