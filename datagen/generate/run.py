"""The ``datagen generate`` run: scenes, work units, commits, shards, finalize.

Commit protocol (kill at any moment, SIGKILL included, then the same command finishes):

* the run's own state lives in a work directory beside the dataset (``<out>.work/``; the
  dataset writer owns ``<out>`` and refuses a directory it did not start), holding
  ``run.json`` (the run's identity: a different configuration is refused), the scene
  store, ``scene_table.json``, and one Parquet file per finished work unit
  (``units/<uid>.parquet``) written to a temporary name, fsynced and renamed: a unit is
  done exactly when its file exists;
* on start, units whose files exist are not run again; the rest are;
* once every stream has its quota, shards are built from the unit files in a fixed order
  (split, stream, scene, candidate index) and written with ``DatasetWriter.write_shard``
  (atomic, idempotent: a shard index always gets the same rows), scenes are copied into
  ``<out>/scenes``, and ``finalize`` writes the statistics and the manifest last;
* the work directory is removed after the manifest exists; a run that finds a finished
  dataset of the same configuration does nothing.
"""

from __future__ import annotations

import errno
import json
import os
import shutil
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa

from datagen.dataset.layout import MANIFEST_PATH, SPLITS, atomic_path, read_json, write_json
from datagen.errors import DatagenError
from datagen.generate.config import STREAM_SPLIT, STREAMS, Pipeline
from datagen.generate.executors import make_executor, n_workers, spawn_pool
from datagen.generate.units import SceneRef, StreamState, Unit, make_streams
from datagen.generate.worker import read_unit_meta, read_unit_table

STAGES = ("scenes", "tasks", "planning", "validation", "observations", "writing")
RUN_JSON, SCENE_TABLE_JSON, SCENES_DIR, UNITS_DIR = "run.json", "scene_table.json", "scenes", "units"


@dataclass
class RunReport:
    """What a run did; ``stage_s`` sums worker CPU-seconds and driver seconds per stage."""

    out: str
    rows: dict[str, int] = field(default_factory=dict)
    quotas: dict[str, int] = field(default_factory=dict)
    shortfalls: list[str] = field(default_factory=list)
    candidates: int = 0
    converged: int = 0
    high: int = 0
    status: dict[str, int] = field(default_factory=dict)
    # per stream: candidates run, how many qualified (before the quota's cut) and the worker
    # CPU-seconds they took, so a run says which stream its time went to
    streams: dict[str, dict[str, float]] = field(default_factory=dict)
    units_run: int = 0
    units_skipped: int = 0  # planned ahead, found unnecessary before they ran
    units_reused: int = 0
    # expected timeouts (planner/budget.py): candidate attempts past their budget (each run
    # again with a larger one), candidates recorded as timeout after every budget, workers the
    # watchdog ended (stuck in native code), units re-run because their worker died
    timeouts: int = 0
    timeouts_final: int = 0
    worker_hangs: int = 0
    units_rerun: int = 0
    stage_s: dict[str, float] = field(default_factory=lambda: {s: 0.0 for s in STAGES})
    wall_s: float = 0.0
    # driver seconds from the start of the scenes to the planner's compiled libraries being
    # ready (datagen.generate.warmup: overlaps the scenes; most of a first run)
    planner_build_s: float = 0.0
    workers: int = 0
    already_complete: bool = False

    @property
    def trajectories_per_hour(self) -> float:
        return sum(self.rows.values()) / self.wall_s * 3600 if self.wall_s > 0 else 0.0

    def stage_shares(self) -> dict[str, float]:
        tot = sum(self.stage_s.values()) or 1.0
        return {k: v / tot for k, v in self.stage_s.items()}

    def to_dict(self) -> dict[str, Any]:
        d = dict(self.__dict__)
        d.update(trajectories_per_hour=self.trajectories_per_hour, stage_shares=self.stage_shares())
        return d


def default_work_dir(out: Path) -> Path:
    return out.parent / f"{out.name}.work"


_REPO = Path(__file__).resolve().parents[2]


def code_fingerprint() -> str:
    """A hash of the code that makes rows (every ``.py`` of ``planner/`` and ``datagen/``,
    the robot files, the schema). A work directory records it: units committed by other code
    must not be mixed into one dataset, and git alone cannot say so (uncommitted edits)."""
    import hashlib

    h = hashlib.sha256()
    files = [*(_REPO / "planner").rglob("*.py"), *(_REPO / "datagen").rglob("*.py"),
             *(_REPO / "planner" / "robots").glob("*"), *(_REPO / "datasets" / "schema").glob("*.json")]
    for f in sorted(p for p in files if p.is_file() and "__pycache__" not in p.parts):
        h.update(str(f.relative_to(_REPO)).encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest()


#: errors of the filesystem the user can fix: one line, and the same command resumes
_FS_ERRNOS = {errno.EROFS: "the filesystem is read-only", errno.ENOSPC: "no space left on the device",
              errno.EDQUOT: "disk quota exceeded", errno.EACCES: "permission denied", errno.EPERM: "not permitted"}


def _fs_error(e: OSError) -> DatagenError:
    where = f" ({e.filename})" if e.filename else ""
    return DatagenError(f"cannot write the dataset or its work directory{where}: {_FS_ERRNOS[e.errno]}; "
                        "everything committed so far is kept: fix it and run the same command again")


def _check_compiler(pipeline: Pipeline) -> None:
    """The expert planner's compiled back end needs a C compiler; the interpreted fallback
    solves differently (L-BFGS, other rows), so a generation run does not fall back silently."""
    from datagen.generate.config import GenerateConfig
    from planner.backend.native import compiler

    if pipeline.generate.planner != GenerateConfig.planner or pipeline.planner_config().backend == "python":
        return
    if compiler() is None:
        raise DatagenError("no C compiler (cc, gcc or clang) on PATH: the planner's compiled back end needs one "
                           "(apt-get install gcc); or set backend = \"python\" in the pipeline's [planner] table "
                           "(slower, and its rows differ)")


# ----------------------------------------------------------------------------- scenes
def _scene_entry(scene) -> dict:
    """The writer's scene-table entry: furniture as boxes [cx, cy, cz, sx, sy, sz, yaw],
    every convex piece's triangles for the MCAP (walls included)."""
    boxes = [[*f.center_xy, f.size[2] / 2, *f.size, f.yaw] for f in scene.furniture]
    v, fc = scene.pieces.vertices, scene.pieces.faces
    tris = []
    if len(fc):
        offs = np.repeat(scene.pieces.vert_start[:-1], np.diff(scene.pieces.face_start))
        tris = np.round(v[fc + offs[:, None]], 4).tolist()
    info = {"rooms": len(scene.rooms), "furniture": len(scene.furniture), "regions": len(scene.regions),
            "free_floor_m2": round(float(scene.floor.free_area_m2()), 3)}
    return {"scene_id": scene.id, "kind": scene.kind, "seed": int(scene.seed if scene.seed is not None else -1),
            "bounds": np.round(scene.bounds, 9).tolist(), "boxes": np.round(np.asarray(boxes, float).reshape(-1, 7), 9).tolist(),
            "triangles": tris, "info_json": json.dumps(info, sort_keys=True)}


#: below this many scenes to make, starting processes costs more than it saves
PARALLEL_SCENES_MIN = 4


def _make_scene(seed: int, cfg, store_root: Path) -> dict:
    """Generate one procedural scene into the store; its scene-table entry."""
    from datagen.scenes.procedural import generate as gen_scene
    from datagen.scenes.store import SceneStore

    scene = gen_scene(seed, cfg)
    SceneStore(store_root).save(scene)
    return _scene_entry(scene)


def _generate_scenes(seeds: list[int], cfg, store_root: Path, workers: int):
    """``(seed, entry)`` for every seed, as each scene is saved. On the workers' cores: made
    one after another in the driver, the paper's 60 scenes kept one core idle for ~70 s
    before the first work unit. A scene depends on its seed alone, so where it is made does
    not change it."""
    if workers < 2 or len(seeds) < PARALLEL_SCENES_MIN:
        for seed in seeds:
            yield seed, _make_scene(seed, cfg, store_root)
        return
    from concurrent.futures import as_completed

    pool = spawn_pool(min(workers, len(seeds)))
    try:
        futs = {pool.submit(_make_scene, seed, cfg, store_root): seed for seed in seeds}
        for fut in as_completed(futs):
            yield futs[fut], fut.result()
    finally:  # an error (or Ctrl-C) stops the scenes not yet begun
        pool.shutdown(wait=True, cancel_futures=True)


def make_scenes(pipeline: Pipeline, work: Path, timer: dict) -> tuple[list[SceneRef], list[SceneRef], list[dict], list[SceneRef]]:
    """Generate (or find) the train and unseen scenes and import the real maps
    (``real.py``); returns train, unseen refs, table entries and real refs."""
    from datagen.generate.real import import_real_scenes, table_order
    from datagen.scenes.store import SceneStore, scene_seeds

    t0 = time.perf_counter()
    g = pipeline.generate
    store = SceneStore(work / SCENES_DIR)
    table_path = work / SCENE_TABLE_JSON
    table = read_json(table_path) if table_path.exists() else {}
    refs: dict[str, list[SceneRef]] = {"train": [], "unseen": []}
    cfg = pipeline.scene_config()
    seeds = {kind: scene_seeds(kind, count, g.seed) for kind, count in (("train", g.scenes), ("unseen", g.n_unseen_scenes))}
    missing = [sd for kind in seeds for sd in seeds[kind] if str(sd) not in table or table[str(sd)]["scene_id"] not in store]
    for seed, entry in _generate_scenes(missing, cfg, store.root, n_workers(g.workers)):
        table[str(seed)] = entry
        write_json(table_path, table)  # after each scene: a resumed run regenerates none it has
    for kind, kind_seeds in seeds.items():
        refs[kind] = [SceneRef(i, table[str(seed)]["scene_id"], seed, kind) for i, seed in enumerate(kind_seeds)]
    refs["real"] = import_real_scenes(pipeline, store, table, table_path, _scene_entry)
    ids = [r.scene_id for rs in refs.values() for r in rs]
    if len(set(ids)) != len(ids):
        raise DatagenError(f"scene ids collide: {sorted(k for k, n in Counter(ids).items() if n > 1)}")
    timer["scenes"] += time.perf_counter() - t0
    used = {str(r.seed) for k, rs in refs.items() if k != "real" for r in rs}
    used |= {k for k, e in table.items() if e["scene_id"] in {r.scene_id for r in refs["real"]}}
    return refs["train"], refs["unseen"], [table[k] for k in sorted(table, key=table_order) if k in used], refs["real"]


# ----------------------------------------------------------------------------- the run
def _unit_path(work: Path, uid: str) -> Path:
    return work / UNITS_DIR / f"{uid}.parquet"


def _scan(streams: list[StreamState], work: Path) -> int:
    """Mark units whose committed files exist as done; returns how many."""
    n = 0
    for st in streams:
        for b in range(st.n_batches_max):
            p = _unit_path(work, st.unit(b).uid)
            if not p.exists():
                continue
            st.done[b] = list(read_unit_meta(p)["kept"])
            st.planned = max(st.planned, b + 1)
            n += 1
    return n


def _progress(total: int, enabled: bool):
    from tqdm import tqdm

    return tqdm(total=total, unit="traj", desc="generate", disable=not enabled, dynamic_ncols=True,
                smoothing=0.1, mininterval=1.0)


def _kept(streams: list[StreamState]) -> int:
    return sum(min(st.quota, sum(len(v) for v in st.done.values())) for st in streams)


def run_units(pipeline: Pipeline, streams: list[StreamState], work: Path, report: RunReport, *,
              executor: str, workers: int, ray_address: str | None, progress: bool) -> None:
    """Run units until every stream is satisfied, committing each result as it arrives."""
    pending: list[Unit] = []
    for st in streams:
        pending.extend(st.gaps())  # a resumed run: what the interrupted one had in flight
        pending.extend(st.plan_more(pipeline.generate.expected_yield))
    # units of one scene next to each other (workers keep the scene they last loaded), its
    # streams interleaved: the units in flight when a stream meets its quota are then
    # mostly other streams' (stream after stream, up to the whole in-flight window of one
    # stream was planned-ahead work that ran for nothing)
    order = {(st.scene.kind, st.scene.index): k for k, st in enumerate(sorted(streams, key=lambda s: (s.scene.kind != "train", s.scene.index)))}
    pending.sort(key=lambda u: (order[(u.scene.kind, u.scene.index)], u.batch, STREAMS.index(u.stream)))
    if not pending:
        return
    by_key = {(st.stream, st.scene.scene_id): st for st in streams}
    bar = _progress(sum(st.quota for st in streams), progress)
    bar.update(_kept(streams))
    ex = make_executor(executor, pipeline, work / SCENES_DIR, work, workers, ray_address)
    sched = _Scheduler(pending, by_key, report, pipeline.generate.expected_yield)
    t_start, cands = time.perf_counter(), 0
    try:
        while sched.waiting() or ex.in_flight():
            while ex.in_flight() < ex.capacity and (unit := sched.next_unit()) is not None:
                ex.submit(unit)
                sched.running(unit)
            for unit, res in ex.completed():
                sched.finished(unit)
                t0 = time.perf_counter()
                with atomic_path(_unit_path(work, unit.uid)) as tmp:
                    tmp.write_bytes(res["data"])
                report.stage_s["writing"] += time.perf_counter() - t0
                s = res["summary"]
                for k, v in s["timings"].items():
                    report.stage_s["writing" if k == "staging" else k] += v
                report.units_run += 1
                report.candidates += s["candidates"]
                report.converged += s["converged"]
                report.high += s["high"]
                report.timeouts += s.get("timeouts", 0)
                report.timeouts_final += s.get("timeouts_final", 0)
                cands += s["candidates"]
                for k, v in s["status"].items():
                    report.status[k] = report.status.get(k, 0) + v
                per = report.streams.setdefault(unit.stream, {"candidates": 0, "qualifying": 0, "cpu_s": 0.0})
                per["candidates"] += s["candidates"]
                per["qualifying"] += s["kept"]
                per["cpu_s"] += sum(s["timings"].values())
                st = by_key[(unit.stream, unit.scene.scene_id)]
                before = _kept(streams)
                st.done[unit.batch] = list(read_unit_meta(_unit_path(work, unit.uid))["kept"])
                pending.extend(st.plan_more(pipeline.generate.expected_yield))
                bar.update(_kept(streams) - before)
                el = time.perf_counter() - t_start
                post = {"cand/s": f"{cands / el:.2f}", "hq": f"{report.high / max(report.converged, 1):.0%}"}
                # expected under load: counted here and in the report, never a traceback
                for k, v in (("timeouts", report.timeouts), ("hung", ex.retries.n_hangs), ("reruns", ex.retries.n_breaks)):
                    if v:
                        post[k] = v
                bar.set_postfix(post)
    finally:
        report.worker_hangs += ex.retries.n_hangs
        report.units_rerun += ex.retries.n_breaks
        ex.close()
        bar.close()


#: candidates the configured ``expected_yield`` counts as, before a stream's own yield is seen
#: (one ``paper`` batch)
PRIOR_YIELD_CANDIDATES = 8


class _Scheduler:
    """Which planned unit runs next. A unit whose stream's earlier batches are still running
    is held back while they would meet the quota at the stream's yield so far: without
    that, a stream's next batches went out before its running ones reported, and on the
    paper's scene distribution 40 % of the qualifying candidates computed at ``--scale
    0.05`` were beyond every quota (BENCHMARKS.md, issue 18, fifteenth session). A held
    unit runs once nothing else is waiting or its predecessors fall short; which rows a
    stream keeps never depends on this (``units``: the first ``quota`` in index order)."""

    def __init__(self, pending: list[Unit], by_key: dict, report: RunReport, prior_yield: float) -> None:
        self.pending, self.held = pending, []
        self.by_key, self.report, self.prior = by_key, report, prior_yield
        self.flying: dict[tuple[str, str], set[int]] = {}

    def waiting(self) -> bool:
        return bool(self.pending or self.held)

    def running(self, unit: Unit) -> None:
        self.flying.setdefault((unit.stream, unit.scene.scene_id), set()).add(unit.batch)

    def finished(self, unit: Unit) -> None:
        self.flying.get((unit.stream, unit.scene.scene_id), set()).discard(unit.batch)

    def yield_of(self, stream: str) -> float:
        """Qualifying per candidate of ``stream`` so far, the configured yield counting as one batch."""
        s = self.report.streams.get(stream, {})
        w = PRIOR_YIELD_CANDIDATES
        return (s.get("qualifying", 0) + w * self.prior) / (s.get("candidates", 0) + w)

    def _verdict(self, unit: Unit) -> str:
        st = self.by_key[(unit.stream, unit.scene.scene_id)]
        if st.covered_before(unit.batch):
            return "skip"
        running = self.flying.get((unit.stream, unit.scene.scene_id), set())
        return "hold" if st.likely_covered_before(unit.batch, running, self.yield_of(unit.stream)) else "run"

    def next_unit(self) -> Unit | None:
        while self.pending:
            unit = self.pending.pop(0)
            v = self._verdict(unit)
            if v == "run":
                return self._told(unit)
            if v == "hold":
                self.held.append(unit)
            else:
                self.report.units_skipped += 1  # planned ahead, no longer needed
        for unit in list(self.held):  # nothing else waits: a held unit whose predecessors fell short
            v = self._verdict(unit)
            if v == "hold":
                continue
            self.held.remove(unit)
            if v == "run":
                return self._told(unit)
            self.report.units_skipped += 1
        return None

    def _told(self, unit: Unit) -> Unit:
        return self.by_key[(unit.stream, unit.scene.scene_id)].with_need(unit)


def _shard_tables(pipeline: Pipeline, streams: list[StreamState], work: Path, split: str):
    """Yield pa.Tables of at most ``rows_per_shard`` rows of ``split``, in the fixed order."""
    per = pipeline.generate.rows_per_shard
    buf: list[pa.Table] = []
    n = 0
    for stream in STREAMS:
        if STREAM_SPLIT[stream] != split:
            continue
        for st in (s for s in streams if s.stream == stream):
            want = set(st.selected())
            for b in range(st.n_batches_max):
                if not want:
                    break
                if b not in st.done or not set(st.done[b]) & want:
                    continue
                p = _unit_path(work, st.unit(b).uid)
                kept = read_unit_meta(p)["kept"]
                rows = [k for k, i in enumerate(kept) if i in want]
                want -= {kept[k] for k in rows}
                t = read_unit_table(p).take(rows).replace_schema_metadata(None)
                buf.append(t)
                n += t.num_rows
                while n >= per:
                    whole = pa.concat_tables(buf)
                    yield whole.slice(0, per)
                    rest = whole.slice(per)
                    buf, n = ([rest] if rest.num_rows else []), rest.num_rows
    if n:
        yield pa.concat_tables(buf)


def _dataset_writer(pipeline: Pipeline, streams: list[StreamState], out: Path, scene_entries: list[dict], labels: bool = True):
    """The run's ``DatasetWriter`` (the same in the driver and in a split-writing process)."""
    from datagen.dataset.manifest import robot_info_from_file
    from datagen.dataset.mcap_writer import SphereModel
    from datagen.dataset.writer import DatasetWriter, WriteOptions
    from planner.quality import labels_manifest_entry
    from planner.robot import load_robot
    from planner.robot.model import robot_file

    g = pipeline.generate
    robot = load_robot()
    seeds = {"run_seed": g.seed, "train_scene_seeds": [e["seed"] for e in scene_entries if e["scene_id"] in
                                                        {st.scene.scene_id for st in streams if st.scene.kind == "train"}],
             "unseen_scene_seeds": [e["seed"] for e in scene_entries if e["scene_id"] in
                                    {st.scene.scene_id for st in streams if st.scene.kind == "unseen"}],
             "real_scenes": [{"scene_id": e["scene_id"], "source": e["source"], "sha256": e["sha256"]}
                             for e in scene_entries if "sha256" in e],
             "task_seed_rule": "numpy SeedSequence(run_seed, spawn_key=(stream index in "
                               f"{list(STREAMS)}, scene index in its set, candidate index)); spawn(3) -> task, plan, observation"}
    return DatasetWriter(out, pipeline.identity(), robot_info_from_file(robot_file()), scene_entries, dims={"H": g.horizon},
                         seeds=seeds, spheres=SphereModel.from_robot(robot),
                         options=WriteOptions(max_shard_rows=max(g.rows_per_shard, 64), row_group_rows=min(64, g.rows_per_shard),
                                              write_mcap=g.write_mcap),
                         labels=labels_manifest_entry(robot) if labels and g.labeller == "planner.quality:label" else None)


def _write_split(pipeline: Pipeline, streams: list[StreamState], work: Path, out: Path, scene_entries: list[dict],
                 split: str, writer=None) -> int:
    """Write the shards of one split that are not there yet; its row count."""
    from datagen.dataset.layout import mcap_path, parquet_path

    g = pipeline.generate
    writer = writer if writer is not None else _dataset_writer(pipeline, streams, out, scene_entries, labels=False)
    n = 0
    for k, table in enumerate(_shard_tables(pipeline, streams, work, split)):
        have = (out / parquet_path(split, k)).exists() and (not g.write_mcap or (out / mcap_path(split, k)).exists())
        if not have:  # a shard index always gets the same rows: an existing one is final
            writer.write_shard(split, k, table)
        n += table.num_rows
    return n


#: fewer rows than this are written in the driver: a process costs seconds to start
PARALLEL_ASSEMBLE_MIN_ROWS = 4096


def assemble(pipeline: Pipeline, streams: list[StreamState], work: Path, out: Path, scene_entries: list[dict],
             report: RunReport) -> dict:
    """Shards, scenes and the manifest from the committed units (idempotent).

    The splits are written on the workers' cores when the run is large: in the driver alone,
    the paper run's shards (mostly their MCAP files) kept one core idle at its end."""
    t0 = time.perf_counter()
    writer = _dataset_writer(pipeline, streams, out, scene_entries)
    writer.begin()  # before any other process opens the dataset: they find its progress file
    splits = [s for s in SPLITS if s != "real" or any(st.stream == "real" for st in streams)]  # no maps: no real split
    quota = {s: sum(st.quota for st in streams if STREAM_SPLIT[st.stream] == s) for s in splits}
    workers = min(n_workers(pipeline.generate.workers), len(splits))
    if workers >= 2 and sum(quota.values()) >= PARALLEL_ASSEMBLE_MIN_ROWS:
        pool = spawn_pool(workers)
        try:  # the largest splits first, so the two processes end together
            futs = {s: pool.submit(_write_split, pipeline, streams, work, out, scene_entries, s)
                    for s in sorted(splits, key=lambda s: -quota[s])}
            for s in splits:
                report.rows[s] = futs[s].result()
        finally:
            pool.shutdown(wait=True, cancel_futures=True)
    else:
        for s in splits:
            report.rows[s] = _write_split(pipeline, streams, work, out, scene_entries, s, writer)
    # the scene store, so evaluation finds <dataset>/scenes (copied whole, each scene atomically)
    src, dst = work / SCENES_DIR, out / SCENES_DIR
    for e in scene_entries:
        if not (dst / e["scene_id"]).exists():
            tmp = dst / f".tmp-{e['scene_id']}"
            shutil.rmtree(tmp, ignore_errors=True)
            shutil.copytree(src / e["scene_id"], tmp)
            os.replace(tmp, dst / e["scene_id"])
    manifest = writer.finalize(reward_stats_split="rl")
    report.stage_s["writing"] += time.perf_counter() - t0
    return manifest


def generate(pipeline: Pipeline, out: str | Path, *, work_dir: str | Path | None = None, ray_address: str | None = None,
             progress: bool = True, keep_work: bool = False) -> RunReport:
    """Make (or finish) the dataset of ``pipeline`` in ``out``; see the module docstring."""
    try:
        return _generate(pipeline, out, work_dir=work_dir, ray_address=ray_address, progress=progress, keep_work=keep_work)
    except OSError as e:
        if e.errno in _FS_ERRNOS:
            raise _fs_error(e) from None
        raise


def _generate(pipeline: Pipeline, out: str | Path, *, work_dir, ray_address, progress, keep_work) -> RunReport:
    t_wall = time.perf_counter()
    out = Path(out)
    work = Path(work_dir) if work_dir else default_work_dir(out)
    g = pipeline.generate
    report = RunReport(out=str(out), workers=n_workers(g.workers))
    from datagen.generate.worker import import_path

    import_path(g.planner), import_path(g.labeller)  # fail now, with one line, not in every worker
    _check_compiler(pipeline)
    if g.executor == "ray" and ray_address:
        from datagen.generate.executors import _probe

        _probe(ray_address)  # before any work: an unreachable cluster is one line, not minutes of retries
    ident = json.loads(json.dumps(pipeline.identity()))  # as stored (tuples -> lists)
    if (out / MANIFEST_PATH).exists():
        m = read_json(out / MANIFEST_PATH)
        if m.get("config") != ident:
            raise DatagenError(f"{out} holds a finished dataset of another configuration; use a new output directory")
        report.already_complete = True
        report.rows = {s: e["rows"] for s, e in m["splits"].items()}
        shutil.rmtree(work, ignore_errors=True)
        return report
    code = code_fingerprint()
    if (work / RUN_JSON).exists():
        run = read_json(work / RUN_JSON)
        if run.get("config") != ident:
            raise DatagenError(f"{work} holds an unfinished run of another configuration; "
                               "finish it with its own command, or remove it")
        if run.get("code") != code:
            raise DatagenError(f"{work} holds an unfinished run made by other code (code {str(run.get('code'))[:12]}, "
                               f"this is {code[:12]}); its units would mix two planners' rows: finish it with that "
                               f"code, or remove {work} to start over")
    else:
        if out.exists() and any(out.iterdir()):
            raise DatagenError(f"{out} exists and is not a dataset of this run; use a new output directory")
        work.mkdir(parents=True, exist_ok=True)
        write_json(work / RUN_JSON, {"config": ident, "code": code})
    from datagen.generate.warmup import PlannerWarmup

    warm = PlannerWarmup(pipeline, progress, code).start()  # compiles (first run) while the scenes are made
    train, unseen, entries, real = make_scenes(pipeline, work, report.stage_s)
    report.planner_build_s = warm.finish() or 0.0
    streams = make_streams(g, train, unseen, real)
    report.quotas = {s: sum(st.quota for st in streams if st.stream == s) for s in STREAMS}
    report.units_reused = _scan(streams, work)
    run_units(pipeline, streams, work, report, executor=g.executor, workers=report.workers, ray_address=ray_address,
              progress=progress)
    for st in streams:
        got = len(st.selected())
        if got < st.quota:
            report.shortfalls.append(f"{st.stream} in {st.scene.scene_id}: {got} of {st.quota} after "
                                     f"{st.max_candidates} candidates")
    assemble(pipeline, streams, work, out, entries, report)
    if not keep_work:
        shutil.rmtree(work, ignore_errors=True)
    report.wall_s = time.perf_counter() - t_wall
    return report


__all__ = ["RunReport", "STAGES", "assemble", "default_work_dir", "generate", "make_scenes"]
