"""Ray gives the pool's rows: with the real planner on the tiny config, and on a two-node
cluster (a head and a second node started on this machine, loopback only).

CI installs ray with the test extra and sets RLMM_REQUIRE_RAY=1 (.ci/run), so these fail
there instead of skipping when ray is missing."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from datagen.generate import generate, load_pipeline
from tests.datagen.generate.test_run import _assert_same, _pipeline, need_ray, reference  # noqa: F401 - a fixture


@pytest.mark.slow
def test_real_planner_tiny_pool_and_ray_same_rows(tmp_path):
    """The expert planner and labeller on the tiny config (one scene of each kind): Ray's
    rows are the pool's, bit for bit (every column but the solve wall time)."""
    need_ray()
    pipe = load_pipeline("tiny").with_overrides(scenes=1, unseen_scenes=1, workers=2)
    rep = generate(pipe, tmp_path / "pool", progress=False)
    assert rep.rows.get("il", 0) > 0, rep.to_dict()
    rep_ray = generate(pipe.with_overrides(executor="ray"), tmp_path / "ray", progress=False)
    try:
        _assert_same(tmp_path / "pool", tmp_path / "ray")
    except AssertionError as e:  # say how the two runs' candidates ended
        keys = ("rows", "status", "timeouts", "timeouts_final", "worker_hangs")
        raise AssertionError(f"{e}\npool: {({k: rep.to_dict().get(k) for k in keys})}\nray: {({k: rep_ray.to_dict().get(k) for k in keys})}") from None


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# `ray start --node-ip-address 127.0.0.1` replaces a loopback address by the machine's
# outward one (ray._private.services.resolve_ip_for_localhost); this test cluster must stay
# on loopback, so its nodes and the driver keep the address they are given
_LOOPBACK = ("import sys, ray._private.services as s; s.resolve_ip_for_localhost = lambda h: h; "
             "from ray.scripts.scripts import main; sys.argv[0] = 'ray'; main()")


def _ray_cli(*args: str) -> None:
    p = subprocess.run([sys.executable, "-c", _LOOPBACK, "start", *args, "--node-ip-address", "127.0.0.1",
                        "--num-cpus", "1", "--disable-usage-stats"], capture_output=True, text=True, timeout=180)
    assert p.returncode == 0, p.stdout[-1500:] + p.stderr[-1500:]
    assert "Local node IP: 127.0.0.1" in p.stdout + p.stderr


def _kill_cluster(temp_dir: str) -> None:
    """End the processes of this test's cluster only (their command lines name its temp dir),
    and their children; never ``ray stop``, which would end every Ray on the machine."""
    procs = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                procs[int(d.name)] = (int((d / "stat").read_text().rsplit(")", 1)[1].split()[1]),
                                      (d / "cmdline").read_bytes().decode(errors="replace"))
            except (OSError, ValueError, IndexError):
                pass
    roots = {p for p, (_, cmd) in procs.items() if temp_dir in cmd}
    victims = roots | {p for p, (pp, _) in procs.items() if pp in roots}
    for p in victims:
        try:
            os.kill(p, signal.SIGKILL)
        except ProcessLookupError:
            pass


@pytest.mark.slow
def test_two_node_cluster_same_rows(reference, tmp_path, monkeypatch):
    """A head and a second node on this machine, every address loopback: the pool's rows."""
    ray = need_ray()
    import ray._private.services as services

    monkeypatch.setattr(services, "resolve_ip_for_localhost", lambda h: h)  # the driver too
    temp_dir, port = f"/tmp/rlmm-ray-{os.getpid()}-{time.time_ns() % 10**6}", _free_port()
    try:
        _ray_cli("--head", "--port", str(port), "--temp-dir", temp_dir, "--include-dashboard", "false")
        _ray_cli("--address", f"127.0.0.1:{port}")
        rep = generate(load_pipeline(_pipeline(tmp_path, 2, "ray")), tmp_path / "ds", ray_address=f"127.0.0.1:{port}",
                       progress=False)
        assert rep.workers == 2  # the cluster's CPUs: one per node
        _assert_same(reference, tmp_path / "ds")
        ray.init(address=f"127.0.0.1:{port}")
        try:
            assert [n["NodeManagerAddress"] for n in ray.nodes() if n["Alive"]] == ["127.0.0.1"] * 2
        finally:
            ray.shutdown()
    finally:
        _kill_cluster(temp_dir)


def test_an_unreachable_cluster_address_is_one_line_before_any_work(tmp_path, capsys):
    from datagen.cli import main

    rc = main(["generate", "--config", str(_pipeline(tmp_path, 1, "ray")), "--out", str(tmp_path / "ds"),
               "--ray-address", f"127.0.0.1:{_free_port()}", "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and "no Ray cluster answers" in err, err
    assert not (tmp_path / "ds").exists() and not (tmp_path / "ds.work").exists()
