"""Where work units run: a local process pool (default) or a Ray cluster.

Both take units and hand back ``(unit, result)`` pairs as they finish; the driver commits
each result, so the executor never touches the dataset. Because a unit's outcome is a
function of the configuration and the unit alone, both give the same rows.

Pool: ``spawn``-started processes (no state inherited from the driver, as on a remote
machine). A worker that dies (the hard per-task watchdog, the OOM killer) breaks the
pool; the pool is rebuilt and the units that were in flight are submitted again, with a
candidate that was running for longer than the hard timeout recorded as ``timeout``.

Ray: ``ray.init(address)`` joins an existing cluster (``--ray-address auto`` or
``ray://host:10001``); without an address a local Ray instance with ``workers`` CPUs is
started. Workers need no shared filesystem (results travel back as bytes; scenes are
regenerated from their seeds where the driver's store is not visible). Ray retries a task
whose worker died up to twice.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import Iterator

from datagen.errors import DatagenError
from datagen.generate.config import Pipeline
from datagen.generate.units import Unit
from datagen.generate.worker import run_unit

MAX_BREAKS_PER_UNIT = 3

# One BLAS/OpenMP thread per worker: the workers already fill the cores, and OpenBLAS's
# own threads (2 per process here) spin against the other workers' solves. Measured on
# the 2-core VM, paper scale 0.1: 7,310 -> 8,202 trajectories/h, planning 56.7 -> 44.2 s
# and system time 13.4 -> 2.8 s. A value the user has set is kept.
WORKER_THREAD_ENV = {v: "1" for v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
                                       "NUMEXPR_NUM_THREADS", "VECLIB_MAXIMUM_THREADS")}


def worker_env() -> dict[str, str]:
    """The thread limits workers start with (the user's own settings win)."""
    return {k: os.environ.get(k, v) for k, v in WORKER_THREAD_ENV.items()}


def n_workers(requested: int) -> int:
    """``0`` means all cores this process may use."""
    if requested > 0:
        return requested
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


class PoolExecutor:
    """Local processes; see the module docstring."""

    name = "pool"

    def __init__(self, pipeline: Pipeline, scene_store: Path, inflight_dir: Path, workers: int) -> None:
        self.pipeline, self.store = pipeline, str(scene_store)
        self.inflight_dir = inflight_dir
        self.inflight_dir.mkdir(parents=True, exist_ok=True)
        self.workers = workers
        self.hard_timeout_s = 2 * pipeline.generate.task_timeout_s + 10
        self._pool = self._new_pool()
        self._futs: dict = {}
        self._skip: dict[str, set[int]] = {}
        self._breaks: dict[str, int] = {}

    def _new_pool(self) -> ProcessPoolExecutor:
        # spawn children copy os.environ when they start (lazily, at submits), and they
        # load numpy before any initializer could run: the limits go into the driver's
        # environment, which only does I/O and the final statistics.
        os.environ.update(worker_env())
        return ProcessPoolExecutor(self.workers, mp_context=mp.get_context("spawn"))

    @property
    def capacity(self) -> int:
        return 2 * self.workers  # one running and one queued per worker keeps every core busy

    def in_flight(self) -> int:
        return len(self._futs)

    def _inflight_path(self, unit: Unit) -> Path:
        return self.inflight_dir / f"{unit.uid}.inflight"

    def submit(self, unit: Unit) -> None:
        skip = tuple(sorted(self._skip.get(unit.uid, ())))
        fut = self._pool.submit(run_unit, self.pipeline, self.store, unit, skip, str(self._inflight_path(unit)))
        self._futs[fut] = unit

    def completed(self) -> Iterator[tuple[Unit, dict]]:
        """Block until at least one unit finishes; yield every finished one."""
        done, _ = wait(list(self._futs), return_when=FIRST_COMPLETED)
        broken = []
        for fut in done:
            unit = self._futs.pop(fut)
            try:
                res = fut.result()
            except BrokenProcessPool:
                broken.append(unit)
                continue
            self._inflight_path(unit).unlink(missing_ok=True)
            yield unit, res
        if broken:
            self._recover(broken)

    def _recover(self, broken: list[Unit]) -> None:
        """A worker died: find the hung candidates, rebuild the pool, resubmit."""
        broken = broken + list(self._futs.values())
        self._futs.clear()
        self._pool.shutdown(wait=False, cancel_futures=True)
        now = time.time()
        for unit in broken:
            p = self._inflight_path(unit)
            if p.exists():
                try:
                    i, t = p.read_text().split()
                    if now - float(t) >= self.hard_timeout_s - 1:
                        self._skip.setdefault(unit.uid, set()).add(int(i))
                except ValueError:
                    pass
            self._breaks[unit.uid] = self._breaks.get(unit.uid, 0) + 1
            if self._breaks[unit.uid] > MAX_BREAKS_PER_UNIT:
                raise DatagenError(f"work unit {unit.uid} crashed its worker {MAX_BREAKS_PER_UNIT + 1} times "
                                   "(out of memory? see the kernel log); the run can be resumed with the same command")
        self._pool = self._new_pool()
        for unit in broken:
            self.submit(unit)

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)


def _ray_run_unit(pipeline: Pipeline, store: str, unit: Unit) -> dict:
    return run_unit(pipeline, store if os.path.isdir(store) else None, unit)


class RayExecutor:
    """Ray tasks; see the module docstring."""

    name = "ray"

    def __init__(self, pipeline: Pipeline, scene_store: Path, workers: int, address: str | None) -> None:
        try:
            import ray
        except ImportError:
            raise DatagenError("--executor ray needs the ray package (pip install 'ray>=2.9', or the project's "
                               "[ray] extra)") from None
        self.ray = ray
        if not ray.is_initialized():
            repo = str(Path(__file__).resolve().parents[2])
            env = {"env_vars": {"PYTHONPATH": os.pathsep.join(x for x in (repo, os.environ.get("PYTHONPATH", "")) if x),
                                **worker_env()}}
            if address:
                ray.init(address=address, runtime_env=env, log_to_driver=False)
            else:
                ray.init(num_cpus=workers, runtime_env=env, log_to_driver=False, include_dashboard=False)
            self._owns = True
        else:
            self._owns = False
        self.workers = int(ray.cluster_resources().get("CPU", workers))
        self._remote = ray.remote(num_cpus=1, max_retries=2)(_ray_run_unit)
        self.pipeline, self.store = pipeline, str(scene_store)
        self._refs: dict = {}

    @property
    def capacity(self) -> int:
        return 2 * self.workers

    def in_flight(self) -> int:
        return len(self._refs)

    def submit(self, unit: Unit) -> None:
        self._refs[self._remote.remote(self.pipeline, self.store, unit)] = unit

    def completed(self) -> Iterator[tuple[Unit, dict]]:
        ready, _ = self.ray.wait(list(self._refs), num_returns=1)
        for ref in ready:
            unit = self._refs.pop(ref)
            yield unit, self.ray.get(ref)

    def close(self) -> None:
        for ref in self._refs:
            self.ray.cancel(ref, force=True)
        self._refs.clear()
        if self._owns:
            self.ray.shutdown()


def make_executor(name: str, pipeline: Pipeline, scene_store: Path, work_dir: Path, workers: int,
                  ray_address: str | None = None):
    if name == "pool":
        return PoolExecutor(pipeline, scene_store, work_dir / "inflight", workers)
    if name == "ray":
        return RayExecutor(pipeline, scene_store, workers, ray_address)
    raise DatagenError(f"unknown executor {name!r} (pool or ray)")
