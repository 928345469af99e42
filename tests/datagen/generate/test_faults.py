"""Faults a run must survive with the same rows: budgets that fire under load, workers stuck
in native code, workers that die, and the bad environments of a first run (a read-only or
full disk, another configuration's output, a work directory of other code, no C compiler).

The synthetic planner (``synthetic_planner.py``) keeps these to seconds."""

from __future__ import annotations

import errno
import os
import signal
import threading
import time
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from datagen.cli import main
from datagen.errors import DatagenError
from datagen.generate import executors, generate, load_pipeline
from datagen.generate.run import RUN_JSON, default_work_dir
from tests.datagen.generate import synthetic_planner
from tests.datagen.generate.test_run import SYNTH, _assert_same, _rows, need_ray

# smaller than test_run's: one scene, il 3 + rl 1 + 1 suboptimal (these runs are repeated)
SMALL = (SYNTH.replace("unseen_scenes = 1", "unseen_scenes = 0").replace("il = 4", "il = 3").replace("rl = 4", "rl = 1")
         .replace("seen = 2\nunseen = 2", "seen = 0\nunseen = 0"))


def _pipeline(tmp: Path, workers: int = 1, executor: str = "pool") -> Path:
    p = tmp / f"small-{workers}-{executor}.toml"
    p.write_text(SMALL.format(workers=workers, executor=executor))
    return p


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Path:
    tmp = tmp_path_factory.mktemp("ref-small")
    generate(load_pipeline(_pipeline(tmp, 2)), tmp / "ds", progress=False)
    return tmp / "ds"


def _fast_watchdog(monkeypatch) -> None:
    """A watchdog that ends a stuck attempt after 2 x 0.5 + 3 s (60 s grace in real runs)."""
    monkeypatch.setattr(executors, "HANG_GRACE_S", 3.0)
    monkeypatch.setattr(executors, "WATCH_EVERY_S", 0.2)


def _with_timeout(tmp: Path, timeout_s: float, workers: int = 2, executor: str = "pool") -> Path:
    p = _pipeline(tmp, workers, executor)
    p.write_text(p.read_text().replace("[generate]\n", f"[generate]\ntask_timeout_s = {timeout_s}\n", 1))
    return p


@pytest.mark.slow
def test_budget_overruns_are_run_again_and_give_the_same_rows(reference, tmp_path, monkeypatch):
    """Every plan takes 0.15 s against a 0.1 s budget (a loaded machine): each candidate is
    stopped at the next stage seam, run again with 0.2 s, and the rows are the reference's."""
    monkeypatch.setenv("SYNTH_PLANNER_SLEEP_S", "0.15")
    rep = generate(load_pipeline(_with_timeout(tmp_path, 0.1)), tmp_path / "ds", progress=False)
    assert rep.timeouts >= sum(rep.rows.values()) and rep.timeouts_final == 0, rep.to_dict()
    assert "timeout" not in rep.status
    _assert_same(reference, tmp_path / "ds")


def test_a_task_over_every_budget_is_recorded_as_timeout_without_a_traceback(tmp_path, monkeypatch, capfd):
    from datagen.generate.units import SceneRef, Unit
    from datagen.generate.worker import TIMEOUT_RETRIES, read_unit_meta, run_unit

    monkeypatch.setattr(synthetic_planner, "SLEEP_S", 0.3)  # in this process: run_unit runs here
    pipe = load_pipeline(_with_timeout(tmp_path, 0.05, workers=1))
    res = run_unit(pipe, None, Unit("il", SceneRef(0, "proc-x", 11, "train"), 0, 0, 2))
    s = res["summary"]
    planned = s["candidates"] - s["status"].get("no_task", 0)
    assert planned > 0 and s["timeouts_final"] == planned and s["timeouts"] == planned * (TIMEOUT_RETRIES + 1), s
    (tmp_path / "u.parquet").write_bytes(res["data"])
    recs = [r for r in read_unit_meta(tmp_path / "u.parquet")["records"] if r["status"] == "timeout"]
    assert {r["stage"] for r in recs} == {"labelling"} and {r["attempts"] for r in recs} == {TIMEOUT_RETRIES + 1}
    err = capfd.readouterr()
    assert "Traceback" not in err.out + err.err and "Exception ignored" not in err.out + err.err


@pytest.mark.parametrize("executor", ["pool", pytest.param("ray", marks=pytest.mark.slow)])
@pytest.mark.slow
def test_a_worker_stuck_in_native_code_is_ended_and_its_candidate_recorded(tmp_path, monkeypatch, executor):
    """Candidate il/00001 never returns (no stage seam): the watchdog ends its worker, the
    unit runs again, the candidate hangs again and is then recorded as timeout; every other
    candidate, and every quota, is as without the hang."""
    if executor == "ray":
        need_ray()
    _fast_watchdog(monkeypatch)
    monkeypatch.setenv("SYNTH_PLANNER_HANG", "il/00001")
    rep = generate(load_pipeline(_with_timeout(tmp_path, 0.5, executor=executor)), tmp_path / "ds", progress=False,
                   keep_work=True)
    # >=: on a loaded machine a starved candidate may also pass the test's 4 s threshold once
    assert rep.worker_hangs >= executors.MAX_HANGS and rep.timeouts_final == 1, rep.to_dict()
    eps = _rows(tmp_path / "ds").column("episode_id").to_pylist()
    assert rep.rows["il"] == 3 and not any("/il/00001/" in e for e in eps)
    units = default_work_dir(tmp_path / "ds") / "units"
    meta = pq.read_schema(next(units.glob("il-*-b0000.parquet"))).metadata
    assert b'"hard_timeout": true' in meta[b"datagen_generate_unit"]


@pytest.mark.slow
def test_a_killed_pool_worker_costs_a_rerun_not_rows(reference, tmp_path, monkeypatch):
    """SIGKILL to a busy worker (the OOM killer, a user): the pool is rebuilt, the units that
    were in flight run again, and the rows are the reference's."""
    monkeypatch.setenv("SYNTH_PLANNER_SLEEP_S", "0.15")
    out = tmp_path / "ds"
    inflight = default_work_dir(out) / "inflight"
    killed: list[int] = []

    def killer() -> None:
        end = time.time() + 60
        while time.time() < end and not killed:
            for f in inflight.glob("*.inflight") if inflight.is_dir() else []:
                m = executors.FileMark(str(f)).read()
                if m is not None:
                    os.kill(m[3], signal.SIGKILL)
                    killed.append(m[3])
                    return
            time.sleep(0.05)

    t = threading.Thread(target=killer, daemon=True)
    t.start()
    rep = generate(load_pipeline(_pipeline(tmp_path, 2)), out, progress=False)
    t.join()
    assert killed and rep.units_rerun >= 1, rep.to_dict()
    _assert_same(reference, out)


# ----------------------------------------------------------------------------- bad environments
def _cli(capsys, *argv) -> tuple[int, str]:
    rc = main(["generate", *map(str, argv), "--no-progress"])
    return rc, capsys.readouterr().err


@pytest.mark.slow
def test_a_full_disk_mid_run_is_one_line_and_the_same_command_finishes(reference, tmp_path, monkeypatch, capsys):
    from datagen.dataset import layout

    cfg, out = _pipeline(tmp_path, 2), tmp_path / "ds"
    real_enter, calls = layout.atomic_path.__enter__, []

    def filling(self):
        calls.append(self.path)
        if sum(1 for p in calls if p.suffix == ".parquet") > 4:  # the disk fills after 4 commits
            raise OSError(errno.ENOSPC, "No space left on device", str(self.path))
        return real_enter(self)

    monkeypatch.setattr(layout.atomic_path, "__enter__", filling)
    rc, err = _cli(capsys, "--config", cfg, "--out", out)
    assert rc == 2 and err.count("\n") == 1 and "no space left" in err and "Traceback" not in err, err
    assert not (out / "manifest.json").exists()
    units = default_work_dir(out) / "units"
    assert len(list(units.glob("*.parquet"))) == 4 and not list(units.glob(".*.tmp"))  # kept, nothing half written
    monkeypatch.setattr(layout.atomic_path, "__enter__", real_enter)
    rc, err = _cli(capsys, "--config", cfg, "--out", out)
    assert rc == 0, err
    _assert_same(reference, out)


def test_a_read_only_output_is_one_line_and_nothing_is_made(tmp_path, monkeypatch, capsys):
    real_mkdir, ro = Path.mkdir, tmp_path / "ro"

    def mkdir(self, *a, **k):  # as on a read-only mount: nothing under ro/ can be created
        if self.is_relative_to(ro) and self != ro:
            raise OSError(errno.EROFS, "Read-only file system", str(self))
        return real_mkdir(self, *a, **k)

    ro.mkdir()
    monkeypatch.setattr(Path, "mkdir", mkdir)
    rc, err = _cli(capsys, "--config", _pipeline(tmp_path, 1), "--out", ro / "ds")
    assert rc == 2 and err.count("\n") == 1 and "read-only" in err, err
    assert list(ro.iterdir()) == []


@pytest.mark.slow
def test_another_configurations_output_is_refused_with_one_line(reference, tmp_path, capsys):
    before = (reference / "manifest.json").read_bytes()
    rc, err = _cli(capsys, "--config", _pipeline(tmp_path, 1), "--out", reference, "--seed", 5)
    assert rc == 2 and err.count("\n") == 1 and "another configuration" in err, err
    assert (reference / "manifest.json").read_bytes() == before


@pytest.mark.slow
def test_a_work_directory_of_other_code_is_refused_and_kept(tmp_path, capsys):
    import json

    cfg, out = _pipeline(tmp_path, 1), tmp_path / "ds"
    generate(load_pipeline(cfg), out, progress=False, keep_work=True)
    (out / "manifest.json").unlink()  # an unfinished run, as far as the next command can tell
    work = default_work_dir(out)
    run = json.loads((work / RUN_JSON).read_text())
    (work / RUN_JSON).write_text(json.dumps({**run, "code": "0" * 64}))
    units = sorted(p.name for p in (work / "units").glob("*.parquet"))
    rc, err = _cli(capsys, "--config", cfg, "--out", out)
    assert rc == 2 and err.count("\n") == 1 and "other code" in err and "000000000000" in err, err
    assert sorted(p.name for p in (work / "units").glob("*.parquet")) == units


def test_no_c_compiler_is_one_line_before_any_work(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("PATH", str(tmp_path / "empty"))
    monkeypatch.delenv("CC", raising=False)
    rc, err = _cli(capsys, "--config", "tiny", "--out", tmp_path / "ds")
    assert rc == 2 and err.count("\n") == 1 and "no C compiler" in err, err
    assert not (tmp_path / "ds").exists() and not default_work_dir(tmp_path / "ds").exists()


@pytest.mark.slow
def test_an_interpreted_fallback_inside_a_worker_stops_the_run(tmp_path):
    """A compiler that is there but fails (auto back end fell back): rows would differ from
    the compiled back end's, so the worker refuses with one line."""
    from datagen.generate.worker import WorkerContext

    class Fallen:
        def __init__(self, robot, cfg=None, task_cfg=None) -> None:
            self.nlp = type("N", (), {"backend": "python"})()

    import sys

    mod = type(sys)("fallen_planner")
    mod.Fallen = Fallen
    sys.modules["fallen_planner"] = mod
    try:
        pipe = load_pipeline(_pipeline(tmp_path, 1)).with_overrides(planner="fallen_planner:Fallen")
        with pytest.raises(DatagenError, match="compiled back end could not be built"):
            WorkerContext(pipe, None)
    finally:
        del sys.modules["fallen_planner"]
