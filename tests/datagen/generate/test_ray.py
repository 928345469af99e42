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
    generate(pipe.with_overrides(executor="ray"), tmp_path / "ray", progress=False)
    _assert_same(tmp_path / "pool", tmp_path / "ray")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _ray_cli(*args: str) -> None:
    p = subprocess.run([sys.executable, "-m", "ray.scripts.scripts", "start", *args, "--node-ip-address", "127.0.0.1",
                        "--num-cpus", "1", "--disable-usage-stats"], capture_output=True, text=True, timeout=180)
    assert p.returncode == 0, p.stdout[-1500:] + p.stderr[-1500:]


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
def test_two_node_cluster_same_rows(reference, tmp_path):
    ray = need_ray()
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
            assert sum(1 for n in ray.nodes() if n["Alive"]) == 2
        finally:
            ray.shutdown()
    finally:
        _kill_cluster(temp_dir)
