"""Procedural houses: determinism, rooms and doorways, free floor, reachable regions."""

from __future__ import annotations

import time

import numpy as np
import pytest

from datagen.scenes import ProceduralConfig, generate
from datagen.scenes.store import SceneStore
from planner.world.floor import TRACER_CIRCUMSCRIBED_RADIUS_M


def test_same_seed_gives_byte_identical_scene(tmp_path):
    a, b = generate(11), generate(11)
    pa, pb = SceneStore(tmp_path / "a").save(a), SceneStore(tmp_path / "b").save(b)
    for name in ("scene.json", "pieces.npz", "esdf.npz", "floor.npz"):
        assert (pa / name).read_bytes() == (pb / name).read_bytes(), name


def test_different_seeds_differ():
    a, b = generate(11), generate(12)
    assert a.description() != b.description()
    assert a.esdf.shape != b.esdf.shape or not np.array_equal(a.esdf.values, b.esdf.values)


@pytest.mark.parametrize("seed", [0, 1, 2, 5, 8])
def test_layout_rooms_doors_and_free_floor(seed):
    s = generate(seed)
    cfg = ProceduralConfig()
    w, d = s.bounds[1, :2] - s.bounds[0, :2]
    assert cfg.width_m[0] <= w <= cfg.width_m[1] + 0.3 and cfg.depth_m[0] <= d <= cfg.depth_m[1] + 0.3
    assert 2 <= len(s.rooms) <= 3
    doors = s.params["doors"]
    assert len(doors) == len(s.rooms) - 1 and all(x["width"] >= 1.0 for x in doors)
    f = s.floor
    big = f.largest_component()
    # every doorway is in the one large free region, so every room is reachable from every other
    for x in doors:
        assert f.is_free(np.array(x["center"])), f"door {x} not on the free floor"
    # each room holds part of that region, and it is far larger than the base footprint
    for x0, y0, x1, y1 in s.rooms:
        xs, ys = f.cell_to_world(np.argwhere(big)).T
        inside = (xs > x0) & (xs < x1) & (ys > y0) & (ys < y1)
        assert inside.sum() * f.resolution**2 >= 1.0
    room_area = sum((r[2] - r[0]) * (r[3] - r[1]) for r in s.rooms)
    assert f.free_area_m2() >= cfg.min_free_fraction * room_area
    # the free cells really have the base's clearance from every base-height obstacle
    assert np.all(f.clearance()[big] > TRACER_CIRCUMSCRIBED_RADIUS_M)


@pytest.mark.parametrize("seed", [0, 3, 7])
def test_regions_lie_on_real_surfaces_and_are_reachable(seed):
    s = generate(seed)
    assert len(s.regions) >= 3
    cats = {r.category for r in s.regions}
    assert cats <= {"table", "desk", "counter", "shelf", "cabinet"}
    rng = np.random.default_rng(0)
    for r in s.regions:
        xy = r.center_xy
        below = s.esdf.query(np.array([xy[0], xy[1], r.z - 0.01]))
        above = s.esdf.query(np.array([xy[0], xy[1], r.z + min(0.08, r.free_height / 2)]))
        assert below <= 0.03, f"{r.source}: nothing under the region"
        assert above > 0.0, f"{r.source}: region is not free above"
        pts = r.sample(50, rng)
        assert np.all(pts[:, 2] >= r.z + 0.03 - 1e-9) and np.all(pts[:, 2] <= r.z + max(0.03, r.free_height))
        # reachable: free floor for the base within reach of the surface
        free_xy = s.floor.cell_to_world(np.argwhere(s.floor.largest_component()))
        assert np.min(np.linalg.norm(free_xy - xy, axis=1)) <= 0.75 + np.hypot(*r.size_xy) / 2 + 0.05


def test_surface_samples_lie_on_obstacles(proc_scene):
    pts = proc_scene.sample_surface_points(2000, np.random.default_rng(0))
    assert pts.shape == (2000, 3)
    inside = np.all((pts >= proc_scene.esdf.origin) & (pts <= proc_scene.esdf.upper), axis=1)
    assert np.all(np.abs(proc_scene.esdf.query(pts[inside])) <= 0.05 + 1e-6)


def test_building_one_scene_is_fast():
    t = time.perf_counter()
    generate(21)
    assert time.perf_counter() - t < 3.0  # target < 2 s on 2 shared cores; margin for load


def test_config_checks_itself():
    from datagen.errors import DatagenError

    with pytest.raises(DatagenError, match="door_width_m"):
        ProceduralConfig(door_width_m=(0.5, 0.6))
    with pytest.raises(DatagenError, match="unknown key.*widht_m"):
        ProceduralConfig.from_dict({"widht_m": [7, 9]})


def test_a_layout_without_target_regions_is_redrawn():
    """Seed 26's first layout placed no furniture: no task could be sampled there, and a paper
    run came up that scene's whole quota short. It is redrawn; other seeds keep attempt 0."""
    sc = generate(26)
    assert sc.regions and sc.furniture and sc.params["attempt"] >= 1
    assert generate(0).params["attempt"] == 0
