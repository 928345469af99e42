"""The run machinery: same rows for 1 and 2 workers and for Ray, kill (SIGKILL) and
resume, disjoint splits, rewards normalized over rl, refusal of a foreign directory.

These use the synthetic planner (``synthetic_planner.py``) so they take seconds; the
real planner end to end is ``test_real_planner_tiny`` (slow)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from planner.robot import load_robot

from datagen.errors import DatagenError
from datagen.generate import generate, load_pipeline

REPO = Path(__file__).resolve().parents[3]
SYNTH = """
[generate]
scenes = 1
unseen_scenes = 1
batch_size = 2
workers = {workers}
executor = "{executor}"
planner = "tests.datagen.generate.synthetic_planner:SyntheticPlanner"
labeller = "tests.datagen.generate.synthetic_planner:label"
[generate.per_scene]
il = 4
rl = 4
seen = 2
unseen = 2
"""
TIMING = ["planner_solve_time_s"]


def _pipeline(tmp: Path, workers: int = 1, executor: str = "pool") -> Path:
    p = tmp / f"synth-{workers}-{executor}.toml"
    p.write_text(SYNTH.format(workers=workers, executor=executor))
    return p


def _rows(root: Path) -> pa.Table:
    t = pa.concat_tables([pq.read_table(p) for p in sorted((root / "data").rglob("*.parquet"))])
    return t.drop_columns(TIMING).sort_by("episode_id")


def _assert_same(a: Path, b: Path) -> None:
    ta, tb = _rows(a), _rows(b)
    assert ta.num_rows == tb.num_rows > 0
    assert ta.column("episode_id").to_pylist() == tb.column("episode_id").to_pylist()
    for name in ta.column_names:
        assert ta.column(name).equals(tb.column(name)), name


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Path:
    tmp = tmp_path_factory.mktemp("ref")
    generate(load_pipeline(_pipeline(tmp, 1)), tmp / "ds", progress=False)
    return tmp / "ds"


def test_sizes_splits_and_rewards(reference):
    t = _rows(reference)
    split = np.array(t.column("split").to_pylist())
    quality = np.array(t.column("quality").to_pylist())
    assert {s: int((split == s).sum()) for s in ("il", "rl", "seen", "unseen")} == {"il": 4, "rl": 5, "seen": 2, "unseen": 2}
    assert ((split == "rl") & (quality == "suboptimal")).sum() == 1  # 0.2 x 4 -> 1
    assert (quality[split == "il"] == "high").all()
    tasks = t.column("task_id").to_pylist()
    assert len(set(tasks)) == len(tasks)  # splits hold disjoint tasks
    scenes = {s: set(np.array(t.column("scene_id").to_pylist())[split == s]) for s in ("il", "unseen")}
    assert not scenes["il"] & scenes["unseen"]
    # normalized total = sum_k alpha_k clip((r_k - mu_k) / (sigma_k + eps), -5, 5), mu/sigma over rl
    raw = np.stack([t.column(f"reward_{k}_raw").to_numpy() for k in ("goal", "lim", "colli", "smooth", "joint")], 1)
    rl = raw[split == "rl"]
    z = np.clip((raw - rl.mean(0)) / (rl.std(0) + 1e-6), -5, 5)
    np.testing.assert_allclose(t.column("reward").to_numpy(), z @ [2.5, 2.0, 1.5, 1.5, 2.5], rtol=1e-12, atol=1e-12)
    a = np.stack(t.column("action").to_numpy(zero_copy_only=False))
    assert (reference / "scenes").is_dir() and not Path(f"{reference}.work").exists()


def test_every_row_is_a_terminal_one_chunk_episode_and_the_dataset_validates(reference):
    """``done`` is true on every row, success or not (row schema; docs/DECISIONS.md), every
    suboptimal row shows a defect, and ``datagen validate`` passes (not --strict: the
    synthetic planner's arm never leaves its limits, so its joint term is constant)."""
    from datagen.dataset.validate import label_rule_problems, validate

    t = _rows(reference)
    assert t.column("done").to_pylist() == [True] * t.num_rows
    assert not all(t.column("success").to_pylist())  # failed chunks are terminal too
    assert label_rule_problems(t) == []
    assert [c.name for c in validate(reference) if not c.ok] == []
    assert [c.name for c in validate(reference, strict=True) if not c.ok] == ["strict: every reward component varies"]


@pytest.mark.slow
def test_two_workers_same_rows(reference, tmp_path):
    generate(load_pipeline(_pipeline(tmp_path, 2)), tmp_path / "ds", progress=False)
    _assert_same(reference, tmp_path / "ds")


def test_a_planner_with_a_repair_ladder_is_asked_with_the_rows_label(tmp_path):
    """With the planner's ladder on (``cfg.repair.attempts``), the worker passes ``accept``: the
    stored chunk's defects. A plan it repairs becomes a row with its repair steps recorded."""
    p = tmp_path / "repair.toml"
    p.write_text(SYNTH.format(workers=1, executor="pool").replace("synthetic_planner:SyntheticPlanner",
                                                                  "synthetic_planner:RepairingSyntheticPlanner"))
    ref = generate(load_pipeline(_pipeline(tmp_path, 1)), tmp_path / "ref", progress=False)
    rep = generate(load_pipeline(p), tmp_path / "ds", progress=False)
    assert not any(s in rep.status for s in ("no_accept", "accept_mismatch")) and not any(s.startswith("error") for s in rep.status)
    assert ref.high < ref.converged and rep.high == rep.converged  # every rejected plan was repaired
    assert rep.rows == ref.rows and rep.candidates < ref.candidates
    t = _rows(tmp_path / "ds")
    assert (np.array(t.column("quality").to_pylist())[np.array(t.column("split").to_pylist()) == "il"] == "high").all()


def test_finished_dataset_is_not_redone_and_foreign_dir_is_refused(reference, tmp_path):
    rep = generate(load_pipeline(_pipeline(tmp_path, 1)), reference, progress=False)
    assert rep.already_complete
    other = load_pipeline(_pipeline(tmp_path, 1)).with_overrides(seed=5)
    with pytest.raises(DatagenError, match="another configuration"):
        generate(other, reference, progress=False)
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / "x.txt").write_text("x")
    with pytest.raises(DatagenError, match="not a dataset of this run"):
        generate(other, tmp_path / "junk", progress=False)


def _cli(cfg: Path, out: Path, **popen) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(REPO), SYNTH_PLANNER_SLEEP_S="0.15")
    return subprocess.Popen([sys.executable, "-m", "datagen.cli", "generate", "--config", str(cfg), "--out", str(out),
                             "--no-progress"], cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, **popen)


@pytest.mark.slow
def test_kill_and_resume(reference, tmp_path):
    cfg, out = _pipeline(tmp_path, 2), tmp_path / "ds"
    units = Path(f"{out}.work") / "units"
    proc = _cli(cfg, out, start_new_session=True)
    deadline = time.time() + 120
    while time.time() < deadline and len(list(units.glob("*.parquet"))) < 3 and proc.poll() is None:
        time.sleep(0.05)
    assert proc.poll() is None, f"run ended before it could be killed: {proc.stdout.read().decode()[-2000:]}"
    os.killpg(proc.pid, signal.SIGKILL)  # the CLI and its spawned workers: its own session
    proc.wait()
    done_before = len(list(units.glob("*.parquet")))
    assert done_before >= 3 and not (out / "manifest.json").exists()
    again = _cli(cfg, out)
    log = again.communicate(timeout=300)[0].decode()
    assert again.returncode == 0, log[-2000:]
    assert "reused" in log and f"reused {done_before}" in log
    assert "Traceback" not in log and "Exception ignored" not in log, log[-2000:]
    _assert_same(reference, out)


def need_ray():
    """ray, or a skip; a failure where CI requires it (``RLMM_REQUIRE_RAY``, .ci/run)."""
    try:
        import ray
    except ImportError:
        if os.environ.get("RLMM_REQUIRE_RAY"):
            pytest.fail("RLMM_REQUIRE_RAY is set but ray is not installed (pip install -e '.[test]')")
        pytest.skip("ray is not installed (pip install 'ray>=2.9' or the [test] extra)")
    return ray


@pytest.mark.slow
def test_ray_executor_same_rows(reference, tmp_path):
    need_ray()
    generate(load_pipeline(_pipeline(tmp_path, 2, "ray")), tmp_path / "ds", progress=False)
    _assert_same(reference, tmp_path / "ds")


@pytest.mark.slow
def test_real_planner_tiny(tmp_path):
    """The README's main command (the tiny config, real planner and labeller): every quota
    filled, one label rule for every row. (A relaxed solve that kept the converged
    curvature-change cost passed every check on all six rl_sub candidates of proc-2: one
    suboptimal row short, a warning on the README's first run.)"""
    pytest.importorskip("planner.quality", reason="planner.quality (the labeller) is not there yet")
    pipe = load_pipeline("tiny").with_overrides(workers=2)
    rep = generate(pipe, tmp_path / "ds", progress=False)
    assert rep.shortfalls == [] and rep.rows == {"il": 2, "rl": 4, "seen": 2, "unseen": 1}, rep.to_dict()
    from datagen.dataset.layout import read_json
    from datagen.dataset.validate import label_rule_problems
    from planner.quality import LabelParams

    t = _rows(tmp_path / "ds")
    assert t.column("done").to_pylist() == [True] * t.num_rows and label_rule_problems(t) == []
    labels = read_json(tmp_path / "ds/manifest.json")["labels"]
    assert LabelParams(**labels["parameters"]) == LabelParams.for_robot(load_robot())
    assert [b["body"] for b in labels["robot_hulls"]["bodies"]] == list(load_robot().bodies)
    # every stored label is reproduced from the manifest's parameters and hulls and the
    # dataset's own scenes (benchmarks/relabel_dataset.py)
    import importlib.util

    spec = importlib.util.spec_from_file_location("relabel_dataset", Path(__file__).resolve().parents[3] / "benchmarks" / "relabel_dataset.py")
    relabel = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(relabel)
    assert relabel.main([str(tmp_path / "ds")]) == 0


def test_resume_reruns_the_batches_an_interrupted_run_had_in_flight():
    """Batches 0 and 2 committed, batch 1 was in flight when the run died: the resumed run
    must schedule batch 1 again (without it the stream's prefix could never close), and
    nothing that was committed."""
    from datagen.generate.units import SceneRef, StreamState

    st = StreamState("il", SceneRef(0, "proc-0", 0, "train"), quota=3, max_candidates=12, batch_size=2)
    st.planned, st.done = 3, {0: [0], 2: [4, 5]}  # what _scan finds after the kill
    assert [u.batch for u in st.gaps()] == [1]
    assert not st.satisfied and st.plan_more(0.6) == []  # plan_more alone waits for batch 1 forever
    st.done[1] = []
    assert st.gaps() == [] and st.satisfied and st.selected() == [0, 4, 5]


def test_units_planned_ahead_are_skipped_once_earlier_batches_cover_the_quota():
    """Batch 3 was planned at the expected yield, but batches 0-2 already hold the quota:
    none of its candidates can be among the first ``quota`` qualifying ones, so it need not
    run. Batch 2 still must while batch 1 is outstanding (its rows could come first)."""
    from datagen.generate.units import SceneRef, StreamState

    st = StreamState("il", SceneRef(0, "proc-0", 0, "train"), quota=3, max_candidates=40, batch_size=4)
    st.planned, st.done = 4, {0: [0, 2], 2: [9]}
    assert not st.covered_before(1) and not st.covered_before(2)
    assert st.covered_before(3) and st.covered_before(4)
    st.done[1] = [5]
    assert st.satisfied and st.selected() == [0, 2, 5]  # batch 2's row is not needed either


def test_a_batch_waits_while_its_running_predecessors_would_cover_the_quota():
    """Batch 1 of stream A would be wasted if batch 0, still running, qualifies at the
    stream's yield so far: B's unit goes first, A's batch 1 waits, and it runs only when
    batch 0 reports too few (and is skipped when batch 0 covers the quota)."""
    from datagen.generate.run import RunReport, _Scheduler
    from datagen.generate.units import SceneRef, StreamState

    def setup():
        a = StreamState("il", SceneRef(0, "proc-0", 0, "train"), quota=3, max_candidates=40, batch_size=4)
        b = StreamState("rl_high", SceneRef(0, "proc-0", 0, "train"), quota=3, max_candidates=40, batch_size=4)
        a.planned, b.planned = 2, 1
        rep = RunReport(out="x", streams={"il": {"candidates": 40, "qualifying": 36, "cpu_s": 1.0}})
        sched = _Scheduler([a.unit(0), a.unit(1), b.unit(0)], {("il", "proc-0"): a, ("rl_high", "proc-0"): b}, rep, 0.6)
        return a, sched, rep

    for batch0_rows, then in (([0], 1), ([0, 1, 3], None)):
        a, sched, rep = setup()
        first = sched.next_unit()
        assert (first.stream, first.batch) == ("il", 0)
        sched.running(first)
        second = sched.next_unit()  # 0.9 x 4 expected from batch 0 >= 3: batch 1 is held
        assert (second.stream, second.batch) == ("rl_high", 0)
        assert sched.next_unit() is None and sched.waiting()
        a.done[0] = batch0_rows
        sched.finished(first)
        third = sched.next_unit()
        assert (third.batch if third else None) == then
        if third is not None:  # every earlier batch has reported: it stops at the 2 rows still needed
            assert third.need == 2 and (third.start, third.count) == (4, 4)
        assert rep.units_skipped == (then is None) and not sched.waiting()
    # with no yield seen yet the configured one counts: 0.6 x 4 < 3, batch 1 goes at once
    a, sched, rep = setup()
    rep.streams.clear()
    sched.running(sched.next_unit())
    nxt = sched.next_unit()
    assert nxt.batch == 1 and nxt.need is None  # batch 0 has not reported: the whole batch runs


def test_a_unit_told_its_streams_need_stops_at_it_with_the_same_first_rows(tmp_path):
    """``Unit.need``: the unit stops once it holds that many qualifying candidates, and those
    are the whole batch's first ones (what the quota rule would have selected)."""
    from datagen.generate.units import SceneRef, Unit
    from datagen.generate.worker import run_unit

    pipe = load_pipeline(_pipeline(tmp_path, 1))
    ref = SceneRef(0, "proc-x", 11, "train")
    whole = run_unit(pipe, None, Unit("il", ref, 0, 0, 8))
    (tmp_path / "whole.parquet").write_bytes(whole["data"])
    kept = pq.read_table(tmp_path / "whole.parquet").column("episode_id").to_pylist()
    assert len(kept) >= 3, whole["summary"]
    part = run_unit(pipe, None, Unit("il", ref, 0, 0, 8, need=2))
    (tmp_path / "part.parquet").write_bytes(part["data"])
    t = pq.read_table(tmp_path / "part.parquet")
    assert t.column("episode_id").to_pylist() == kept[:2]
    assert part["summary"]["kept"] == 2 and part["summary"]["candidates"] < whole["summary"]["candidates"]


def test_stream_batches_shrink_to_what_the_quota_needs():
    from datagen.generate.units import stream_batch_size

    cfg = load_pipeline("paper").generate
    assert stream_batch_size(cfg, 300) == cfg.batch_size
    assert stream_batch_size(cfg, 1) == 2  # one row at the expected yield of 0.6
    assert stream_batch_size(cfg, 0) == 1


def test_pool_workers_run_single_threaded_blas_unless_the_user_says_otherwise(tmp_path, monkeypatch):
    from datagen.generate.executors import WORKER_THREAD_ENV, PoolExecutor

    for k in WORKER_THREAD_ENV:
        monkeypatch.delenv(k, raising=False)
    monkeypatch.setenv("MKL_NUM_THREADS", "3")  # the user's choice is kept
    ex = PoolExecutor(load_pipeline("tiny"), tmp_path / "scenes", tmp_path / "inflight", workers=1)
    try:
        # what a spawned worker sees
        child = {k: ex._pool.submit(os.getenv, k).result(timeout=120) for k in WORKER_THREAD_ENV}
    finally:
        ex.close()
    assert child["OPENBLAS_NUM_THREADS"] == child["OMP_NUM_THREADS"] == "1"
    assert child["MKL_NUM_THREADS"] == "3"


def test_pipeline_names_resolve_from_any_directory(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "tiny").mkdir()  # e.g. a dataset folder called tiny: not the config
    assert load_pipeline("tiny").name == "tiny"
    with pytest.raises(DatagenError, match="pipelines here"):
        load_pipeline("nope")


@pytest.mark.slow
def test_one_time_setup_is_not_charged_to_the_first_task(tmp_path):
    """A fresh worker builds the robot's fcl hulls (~2 s) and each scene's world once; under
    a per-task timeout shorter than that, the first candidates used to time out, so the rows
    depended on the machine's load."""
    p = tmp_path / "short-timeout.toml"
    p.write_text(SYNTH.format(workers=1, executor="pool").replace("[generate]\n", "[generate]\ntask_timeout_s = 0.5\n"))
    rep = generate(load_pipeline(p), tmp_path / "ds", progress=False)
    assert "timeout" not in rep.status, rep.status
    assert rep.stage_s["scenes"] > 0.5  # the setup ran, outside the deadlines


def _spy_spawn_pool(monkeypatch) -> list[str]:
    """The names of the functions submitted to ``run.spawn_pool``'s pools (filled as they are)."""
    import datagen.generate.run as R

    submitted: list[str] = []
    real_pool = R.spawn_pool

    def spy_pool(workers):
        pool = real_pool(workers)
        submit = pool.submit

        def spy_submit(fn, *args, **kwargs):
            submitted.append(fn.__name__)
            return submit(fn, *args, **kwargs)

        pool.submit = spy_submit
        return pool

    monkeypatch.setattr(R, "spawn_pool", spy_pool)
    return submitted


def test_scenes_made_on_two_processes_equal_those_made_in_the_driver(tmp_path, monkeypatch):
    from datagen.generate.run import PARALLEL_SCENES_MIN, _generate_scenes
    from datagen.scenes.store import SceneStore

    cfg = load_pipeline("tiny").scene_config()
    seeds = list(range(11, 11 + PARALLEL_SCENES_MIN))
    serial = dict(_generate_scenes(seeds, cfg, tmp_path / "a", workers=1))
    submitted = _spy_spawn_pool(monkeypatch)
    parallel = dict(_generate_scenes(seeds, cfg, tmp_path / "b", workers=2))
    assert submitted == ["_make_scene"] * len(seeds)  # made in the pool
    assert sorted(parallel) == sorted(serial) == sorted(seeds)
    assert parallel == serial  # the table entries: furniture, bounds, pieces digest
    a, b = SceneStore(tmp_path / "a"), SceneStore(tmp_path / "b")
    assert a.ids() == b.ids() and len(a.ids()) == len(seeds)
    for sid in a.ids():
        assert np.array_equal(a.load(sid).esdf.values, b.load(sid).esdf.values)


@pytest.mark.slow
def test_splits_written_on_two_processes_equal_those_written_in_the_driver(reference, tmp_path, monkeypatch):
    import datagen.generate.run as R

    monkeypatch.setattr(R, "PARALLEL_ASSEMBLE_MIN_ROWS", 0)  # the synthetic run is small
    submitted = _spy_spawn_pool(monkeypatch)
    generate(load_pipeline(_pipeline(tmp_path, 2)), tmp_path / "ds", progress=False)
    assert submitted.count("_write_split") == 4  # il, rl, seen, unseen, each in a process
    _assert_same(reference, tmp_path / "ds")
    from datagen.dataset.validate import validate

    assert [c.name for c in validate(tmp_path / "ds") if not c.ok] == []
