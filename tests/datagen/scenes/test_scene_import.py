"""Imported scenes: the real house (meshes) and room scan (point cloud), and bad input."""

from __future__ import annotations

import struct

import numpy as np
import pytest
import trimesh

from datagen.cli import main as datagen_main
from datagen.errors import DatagenError
from datagen.scenes.importers import import_any, import_mesh, import_point_cloud
from datagen.scenes.pcd import lzf_decompress, read_pcd


def _check_both_queries(scene, robot_collision):
    """A free-floor pose is collision-free with positive ESDF; a pose in an obstacle collides."""
    f = scene.floor
    clear = np.where(f.largest_component(), f.clearance("body"), 0)
    ij = np.unravel_index(np.argmax(clear), clear.shape)
    xy = f.cell_to_world(np.array(ij))
    q = np.array([xy[0], xy[1], 0.0, 0, 0.3, -0.5, 0, 0, 0])
    world = scene.collision_world()
    assert len(world) > 0
    assert world.in_collision(robot_collision, q) is False
    assert scene.esdf.query(np.array([xy[0], xy[1], 0.3])) > 0.1
    # a base-height obstacle cell: the base box overlaps it
    obst = np.argwhere(f.obstacle)
    q_hit = q.copy()
    q_hit[:2] = f.cell_to_world(obst[len(obst) // 2])
    assert world.in_collision(robot_collision, q_hit) is True


@pytest.mark.real_scenes
@pytest.mark.slow
def test_house_meshes_import(shared_scenes_dir, robot_collision, tmp_path, monkeypatch):
    s = import_mesh(shared_scenes_dir / "aws_small_house_collision.glb")
    assert s.id == "mesh-aws_small_house_collision" and s.kind == "mesh"
    assert "FloorB_01_001" in s.params["floor_nodes"]
    assert s.bounds[0, 2] == 0.0 and 15 < s.bounds[1, 0] - s.bounds[0, 0] < 25
    assert s.floor.free_area_m2() > 30.0
    assert len(s.regions) >= 3 and {"table", "counter"} & {r.category for r in s.regions}
    for r in s.regions:
        assert s.esdf.query(np.array([*r.center_xy, r.z + 0.08])) > 0 or r.free_height < 0.1
    _check_both_queries(s, robot_collision)


@pytest.mark.real_scenes
def test_room_scan_imports(shared_scenes_dir, robot_collision):
    raw = read_pcd(shared_scenes_dir / "pcl_room_scan1.pcd")
    assert raw.shape == (112586, 3)
    s = import_point_cloud(shared_scenes_dir / "pcl_room_scan1.pcd")
    assert s.id == "pcd-pcl_room_scan1" and s.kind == "pointcloud"
    assert abs(s.params["level_shift"][2] - 1.28) < 0.05  # the floor was near z = -1.28
    assert s.floor.free_area_m2() > 2.0 and len(s.regions) >= 1
    pts = s.sample_surface_points(500, np.random.default_rng(0))
    # a point lies in its occupied voxel: within half a voxel diagonal of the node, and the
    # trilinear blend of the corner values stays below one voxel diagonal
    assert np.all(np.abs(s.esdf.query(pts)) <= 0.05 * np.sqrt(3) + 1e-6)
    _check_both_queries(s, robot_collision)


def test_lzf_literals_and_overlapping_back_reference():
    # "abc" as a literal run, then a 9-byte copy from 3 back (overlapping): "abc" * 4
    data = bytes([2]) + b"abc" + bytes([(7 << 5) | 0, 0, 2])
    assert lzf_decompress(data, 12) == b"abc" * 4
    with pytest.raises(ValueError):
        lzf_decompress(data, 13)


def _write_pcd(path, pts, mode="binary_compressed"):
    n = len(pts)
    head = f"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA {mode}\n"
    if mode == "ascii":
        body = "\n".join(" ".join(f"{v:.6f}" for v in p) for p in pts).encode() + b"\n"
    elif mode == "binary":
        body = pts.astype("<f4").tobytes()
    else:  # column-major, stored as literal runs only (valid LZF)
        raw = pts.astype("<f4").T.tobytes()
        comp = b"".join(bytes([len(raw[i : i + 32]) - 1]) + raw[i : i + 32] for i in range(0, len(raw), 32))
        body = struct.pack("<II", len(comp), len(raw)) + comp
    path.write_bytes(head.encode() + body)


@pytest.mark.parametrize("mode", ["ascii", "binary", "binary_compressed"])
def test_pcd_modes_read_the_same_points(tmp_path, mode):
    pts = np.random.default_rng(0).uniform(-2, 2, size=(57, 3)).astype(np.float32)
    _write_pcd(tmp_path / "a.pcd", pts, mode)
    assert np.allclose(read_pcd(tmp_path / "a.pcd"), pts, atol=1e-5)


def _room_points(rng):
    """A synthetic scanned room: floor, four walls, a table top."""
    g = np.stack(np.meshgrid(np.arange(-2, 2, 0.03), np.arange(-2, 2, 0.03)), -1).reshape(-1, 2)
    floor = np.column_stack([g, np.full(len(g), -1.0)])
    walls = []
    for z in np.arange(-1.0, 1.5, 0.04):
        t = np.arange(-2, 2, 0.03)
        walls += [np.column_stack([t, np.full_like(t, s), np.full_like(t, z)]) for s in (-2, 2)]
        walls += [np.column_stack([np.full_like(t, s), t, np.full_like(t, z)]) for s in (-2, 2)]
    tg = np.stack(np.meshgrid(np.arange(0.8, 1.6, 0.02), np.arange(-0.5, 0.5, 0.02)), -1).reshape(-1, 2)
    table = np.column_stack([tg, np.full(len(tg), -0.25)])
    return np.concatenate([floor, *walls, table]) + rng.normal(0, 0.003, size=(1, 3)) * 0


def test_synthetic_scan_levels_and_finds_the_table(tmp_path, robot_collision):
    pts = _room_points(np.random.default_rng(0))
    _write_pcd(tmp_path / "room.pcd", pts)
    s = import_any(tmp_path / "room.pcd")
    assert s.kind == "pointcloud"
    assert abs(s.params["level_shift"][2] - 1.0) < 0.02
    tables = [r for r in s.regions if abs(r.z - 0.75) < 0.06]
    assert tables, [r.to_dict() for r in s.regions]
    assert np.allclose(tables[0].center_xy, [1.2, 0.0], atol=0.1)
    _check_both_queries(s, robot_collision)


# ----------------------------------------------------------------------------- bad input
def _cli_fails(tmp_path, capsys, *args):
    out = tmp_path / "store"
    rc = datagen_main(["scenes", "--out", str(out), *args])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "\n" not in err and err.startswith("datagen scenes: error:"), err
    assert not out.exists(), "bad input must write nothing"
    return err


def test_empty_mesh_file(tmp_path, capsys):
    (tmp_path / "empty.obj").write_bytes(b"")
    assert "empty" in _cli_fails(tmp_path, capsys, "--import", str(tmp_path / "empty.obj"))


def test_unreadable_mesh_file(tmp_path, capsys):
    (tmp_path / "junk.glb").write_bytes(b"\x00\x01 this is not a glb file" * 10)
    assert "cannot read mesh" in _cli_fails(tmp_path, capsys, "--import", str(tmp_path / "junk.glb"))


def test_mesh_with_no_triangles(tmp_path, capsys):
    (tmp_path / "pts.obj").write_text("v 0 0 0\nv 1 0 0\n")
    err = _cli_fails(tmp_path, capsys, "--import", str(tmp_path / "pts.obj"))
    assert "no triangles" in err or "cannot read" in err


def test_wrong_units_scene_too_large(tmp_path, capsys):
    room = trimesh.creation.box(extents=[6000.0, 5000.0, 2500.0])  # a room in millimetres
    room.export(tmp_path / "room_mm.stl")
    err = _cli_fails(tmp_path, capsys, "--import", str(tmp_path / "room_mm.stl"), "--units", "m")
    assert "wrong --units" in err


def test_point_cloud_with_nans(tmp_path, capsys):
    pts = _room_points(np.random.default_rng(0))
    pts[5] = np.nan
    _write_pcd(tmp_path / "nan.pcd", pts)
    assert "NaN" in _cli_fails(tmp_path, capsys, "--import", str(tmp_path / "nan.pcd"))


def test_missing_file_is_one_line(tmp_path, capsys):
    assert "no such file" in _cli_fails(tmp_path, capsys, "--import", str(tmp_path / "nope.glb"))


def test_import_api_raises_datagen_error(tmp_path):
    (tmp_path / "e.ply").write_bytes(b"")
    with pytest.raises(DatagenError):
        import_any(tmp_path / "e.ply")
