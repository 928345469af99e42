"""Real maps (issue 21): floor found under tilt and offset, fused room reconstructions kept
as exact triangles, LiDAR-like maps, bad inputs, and the shared files.

The synthetic cases are built here (a furnished room as one fused mesh, turned and offset,
with a ceiling; the same room scanned by a simulated LiDAR, tilted and noisy), so the
importers are tested on more than the one scan they were tuned on."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from datagen.errors import DatagenError
from datagen.scenes.importers import import_any, import_point_cloud
from datagen.scenes.levelling import find_floor
from datagen.scenes.store import SceneStore
from datagen.scenes.variants import _rot, lidar_points, write_pcd
from tests.datagen.scenes.test_scene_import import _cli_fails


def _furnished_room(ceiling: bool = True) -> trimesh.Trimesh:
    """A 6 x 5 m room as one surface: floor, walls with a doorway gap, a table (0.75 m),
    a desk (0.72 m), a shelf with a board, a cabinet; optionally a ceiling slab at 2.6 m."""
    B = trimesh.creation.box
    parts = [B([6.0, 5.0, 0.02], trimesh.transformations.translation_matrix([0, 0, -0.01]))]
    for (cx, cy, sx, sy) in [(0, 2.5, 6, 0.1), (0, -2.5, 6, 0.1), (-3, 0.9, 0.1, 3.2), (-3, -2.1, 0.1, 0.8), (3, 0, 0.1, 5)]:
        parts.append(B([sx, sy, 2.5], trimesh.transformations.translation_matrix([cx, cy, 1.25])))
    def table(cx, cy, sx, sy, h):
        out = [B([sx, sy, 0.04], trimesh.transformations.translation_matrix([cx, cy, h - 0.02]))]
        for dx in (-1, 1):
            for dy in (-1, 1):
                out.append(B([0.05, 0.05, h - 0.04], trimesh.transformations.translation_matrix(
                    [cx + dx * (sx / 2 - 0.05), cy + dy * (sy / 2 - 0.05), (h - 0.04) / 2])))
        return out
    parts += table(0.5, 0.3, 1.4, 0.8, 0.75) + table(-1.8, 1.9, 1.2, 0.6, 0.72)
    parts.append(B([0.5, 1.0, 0.9], trimesh.transformations.translation_matrix([2.7, -1.5, 0.45])))  # cabinet
    for z in (0.02, 0.6, 1.2):  # shelf boards on two sides
        parts.append(B([0.4, 1.0, 0.03], trimesh.transformations.translation_matrix([2.75, 1.2, z + 0.015])))
    for dy in (-0.5, 0.5):
        parts.append(B([0.4, 0.03, 1.25], trimesh.transformations.translation_matrix([2.75, 1.2 + dy, 0.625])))
    if ceiling:
        parts.append(B([6.0, 5.0, 0.05], trimesh.transformations.translation_matrix([0, 0, 2.625])))
    return trimesh.util.concatenate(parts)


def _placed(mesh: trimesh.Trimesh, yaw_deg: float, offset) -> trimesh.Trimesh:
    m = mesh.copy()
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = _rot(np.radians(yaw_deg)), offset
    m.apply_transform(T)
    return m


@pytest.fixture(scope="module")
def fused_room_file(tmp_path_factory):
    p = tmp_path_factory.mktemp("fused") / "office_scan.ply"
    _placed(_furnished_room(), 30.0, (0.4, -0.3, -1.2)).export(p)
    return p


@pytest.fixture(scope="module")
def lidar_file(tmp_path_factory):
    room = _furnished_room()
    pts = lidar_points(room, [(-1.0, -1.0, 1.0), (0.5, -1.5, 1.0), (1.6, 0.2, 1.0)], beams=32, azimuths=720, noise_m=0.02)
    R = _rot(np.radians(20), np.radians(3.0), np.radians(-2.0))
    local = (pts - np.array([-1.0, -1.0, 1.0])) @ R  # the first pose's tilted frame: floor near z = -1
    return write_pcd(tmp_path_factory.mktemp("lidar") / "lidar_map.pcd", local)


def _regions_near(scene, z, tol=0.06):
    return [r for r in scene.regions if abs(r.z - z) < tol]


def test_floor_under_tilt_with_a_bigger_surface_above():
    """RANSAC floor: 4 deg tilt, 1.3 m below the origin, a table plane with 3x the floor's
    points above it; the floor wins because nothing lies below it."""
    rng = np.random.default_rng(0)
    floor = np.column_stack([rng.uniform(-3, 3, (4000, 2)), np.zeros(4000)])
    table = np.column_stack([rng.uniform(-1, 1, (12000, 2)), np.full(12000, 0.75)])
    wall = np.column_stack([np.full(3000, 3.0), rng.uniform(-3, 3, 3000), rng.uniform(0, 2.5, 3000)])
    pts = np.concatenate([floor, table, wall]) + rng.normal(0, 0.005, (19000, 3))
    R = _rot(0.3, np.radians(4.0), 0.0)
    fit = find_floor(pts @ R.T + [0.2, 0.1, -1.3])
    assert abs(fit.tilt_deg - 4.0) < 0.2
    lev = fit.apply(pts @ R.T + [0.2, 0.1, -1.3])
    assert np.abs(lev[:4000, 2]).max() < 0.03 and abs(np.median(lev[4000:16000, 2]) - 0.75) < 0.01


def test_fused_reconstruction_is_kept_as_triangles(fused_room_file, robot_collision, tmp_path):
    s = import_any(fused_room_file)
    assert s.params["mode"] == "reconstruction" and len(s.pieces) == 0  # never decomposed
    assert abs(s.params["level"]["shift"][2] - 1.2) < 0.02 and s.params["level"]["tilt_deg"] < 0.5
    v, f = s.mesh
    assert len(f) > 0 and v[np.unique(f)][:, 2].max() < 2.6  # the ceiling slab is cut
    assert s.floor.free_area_m2() > 8.0
    assert _regions_near(s, 0.75, 0.05) and _regions_near(s, 0.9, 0.05)  # table / desk tops, cabinet top
    assert len(s.regions) >= 3
    world = s.collision_world()
    free = np.argwhere(s.floor.largest_component())
    xy = s.floor.cell_to_world(free[len(free) // 2])
    q = np.array([xy[0], xy[1], 0.0, 0, 0.3, -0.5, 0, 0, 0])
    assert world.in_collision(robot_collision, q) is False  # the floor itself is not an obstacle
    table = max(_regions_near(s, 0.75), key=lambda r: r.size_xy.prod())
    q[:2] = table.center_xy
    assert world.in_collision(robot_collision, q) is True  # the base under the table hits its legs or top
    store = SceneStore(tmp_path)
    store.save(s)
    back = store.load(s.id)
    assert np.array_equal(back.mesh[1], s.mesh[1]) and np.allclose(back.mesh[0], s.mesh[0])
    assert back.collision_world().in_collision(robot_collision, q) is True


def test_lidar_map_tilted_noisy_and_offset(lidar_file):
    s = import_point_cloud(lidar_file)
    lv = s.params["level"]
    assert abs(lv["tilt_deg"] - np.hypot(3.0, 2.0)) < 0.6 and abs(lv["shift"][2] - 1.0) < 0.05
    assert s.params["scanner_disc"]  # the blind disc under the first pose is floor
    assert s.floor.free_area_m2() > 6.0
    assert len(s.regions) >= 2 and _regions_near(s, 0.75, 0.08)


# ----------------------------------------------------------------------------- bad input


def test_cloud_with_no_floor(tmp_path, capsys):
    """The room scanned without its floor (walls, furniture): no plane has the floor's extent
    with nothing below it (table tops have legs and walls below, the lowest shelf board is small)."""
    room = _furnished_room(ceiling=True)
    keep = room.triangles_center[:, 2] > 0.001
    room.update_faces(keep)
    write_pcd(tmp_path / "nofloor.pcd", lidar_points(room, [(0.0, -1.0, 1.0)], azimuths=720) - [0, 0, 1.0])
    assert "has no floor" in _cli_fails(tmp_path, capsys, "--import", str(tmp_path / "nofloor.pcd"))


def test_mesh_with_no_horizontal_surface(tmp_path, capsys):
    tube = trimesh.creation.cylinder(radius=2.0, height=2.5, sections=48)
    keep = np.abs(tube.face_normals[:, 2]) < 0.5  # walls only: no floor, no table, no cap
    tube.update_faces(keep)
    tube.export(tmp_path / "tube.ply")
    err = _cli_fails(tmp_path, capsys, "--import", str(tmp_path / "tube.ply"))
    assert "no floor" in err


def test_room_100x_too_large(tmp_path, capsys, lidar_file):
    from datagen.scenes.pcd import read_points

    write_pcd(tmp_path / "huge.pcd", read_points(lidar_file) * 100.0)
    assert "wrong --units" in _cli_fails(tmp_path, capsys, "--import", str(tmp_path / "huge.pcd"), "--crop-radius", "0")


def test_empty_point_cloud(tmp_path, capsys):
    write_pcd(tmp_path / "none.pcd", np.zeros((0, 3)))
    assert "no points" in _cli_fails(tmp_path, capsys, "--import", str(tmp_path / "none.pcd"))


def test_nan_points_in_a_lidar_map(tmp_path, capsys, lidar_file):
    from datagen.scenes.pcd import read_points

    p = read_points(lidar_file)
    p[::1000] = np.nan
    write_pcd(tmp_path / "nan.pcd", p)
    assert "NaN" in _cli_fails(tmp_path, capsys, "--import", str(tmp_path / "nan.pcd"))


def test_pypcd4_and_our_reader_agree(shared_scenes_dir):
    pytest.importorskip("pypcd4")
    from datagen.scenes.pcd import _read_pcd_own, read_pcd

    a = read_pcd(shared_scenes_dir / "pcl_room_scan1.pcd")
    assert np.array_equal(a, _read_pcd_own(shared_scenes_dir / "pcl_room_scan1.pcd"))


# ----------------------------------------------------------------------------- the shared files
@pytest.mark.real_scenes
@pytest.mark.slow
def test_shared_scan_and_house_give_five_reachable_regions(shared_scenes_dir):
    for name in ("pcl_room_scan1.pcd", "aws_small_house_collision.glb"):
        s = import_any(shared_scenes_dir / name)
        assert len(s.regions) >= 5, (name, [r.to_dict() for r in s.regions])
        assert s.floor.free_area_m2() > 3.0


@pytest.mark.real_scenes
@pytest.mark.slow
def test_fused_house_room_from_the_visual_model(shared_scenes_dir, tmp_path):
    """The README's fused-reconstruction case, cut to the living room (20k faces)."""
    from datagen.scenes.variants import fused_room

    p = fused_room(shared_scenes_dir / "aws_small_house_visual.glb", tmp_path / "living.ply",
                   crop_xy=(-2.5, -5.7, 4.8, 1.0), yaw_deg=-60, offset=(0.2, 0.3, -0.8))
    s = import_any(p)
    assert s.params["mode"] == "reconstruction" and len(s.pieces) == 0
    assert len(s.regions) >= 5 and s.floor.free_area_m2() > 10.0
