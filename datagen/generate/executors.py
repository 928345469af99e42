"""Where work units run: a local process pool (default) or a Ray cluster.

Both take units and hand back ``(unit, result)`` pairs as they finish; the driver commits
each result, so the executor never touches the dataset. Because a unit's outcome is a
function of the configuration and the unit alone, both give the same rows.

Watchdog (both executors, in the driver): before each attempt at a candidate a worker
marks (candidate, budget, its pid) -- pool: a file under ``<work>/inflight``; Ray: a small
actor, since Ray workers need not share a filesystem with the driver. A worker stuck
inside native code reaches no stage seam (``planner/budget.py``), so the driver ends it
when a mark is older than ``2 x budget + HANG_GRACE_S``: pool, ``SIGKILL`` to that pid;
Ray, ``ray.cancel(force=True)``. The unit is then run again (the candidate may have been
starved by load, not stuck); a candidate that hangs a worker ``MAX_HANGS`` times is
recorded as ``timeout`` without running. A unit whose worker died for another reason
(OOM killer, a killed process, a lost Ray node) is run again too, up to
``MAX_BREAKS_PER_UNIT`` times.

Pool: ``spawn``-started processes (no state inherited from the driver, as on a remote
machine). A dead worker breaks the whole pool; it is rebuilt and every unit in flight
submitted again.

Ray: ``ray.init(address)`` joins an existing cluster (``--ray-address auto`` or
``ray://host:10001``); without an address a local Ray instance with ``workers`` CPUs is
started. Results travel back as bytes and scenes are regenerated from their seeds where
the driver's store is not visible, so workers need no shared filesystem. Ray itself
retries a task whose worker or node died up to twice; the driver re-runs it after that.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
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
MAX_HANGS = 2
HANG_GRACE_S = 60.0
WATCH_EVERY_S = 5.0

# One BLAS/OpenMP thread per worker: the workers already fill the cores, and OpenBLAS's
# own threads (2 per process here) spin against the other workers' solves. Measured on
# the 2-core VM, paper scale 0.1: 7,310 -> 8,202 trajectories/h, planning 56.7 -> 44.2 s
# and system time 13.4 -> 2.8 s. A value the user has set is kept.
WORKER_THREAD_ENV = {v: "1" for v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
                                       "NUMEXPR_NUM_THREADS", "VECLIB_MAXIMUM_THREADS")}


def worker_env() -> dict[str, str]:
    """The thread limits workers start with (the user's own settings win)."""
    return {k: os.environ.get(k, v) for k, v in WORKER_THREAD_ENV.items()}


def spawn_pool(workers: int) -> ProcessPoolExecutor:
    """Spawned processes with the workers' thread limits (work units, scenes, split writers).
    Spawn children copy os.environ when they start (lazily, at submits), and they load numpy
    before any initializer could run: the limits go into the driver's environment, which
    only does I/O and the final statistics."""
    os.environ.update(worker_env())
    return ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn"))


def n_workers(requested: int) -> int:
    """``0`` means all cores this process may use."""
    if requested > 0:
        return requested
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


class FileMark:
    """The pool workers' candidate marker: ``"<i> <unix time> <budget s> <pid>"`` in a file."""

    def __init__(self, path: str) -> None:
        self.path = path

    def __call__(self, i: int, budget_s: float) -> None:
        Path(self.path).write_text(f"{i} {time.time():.3f} {budget_s:.3f} {os.getpid()}\n")

    def read(self) -> tuple[int, float, float, int] | None:
        """(candidate, age s, budget s, pid), or None (no mark yet, or half written)."""
        try:
            i, t, b, pid = Path(self.path).read_text().split()
            return int(i), time.time() - float(t), float(b), int(pid)
        except (OSError, ValueError):
            return None


def is_stuck(age_s: float, budget_s: float) -> bool:
    """An attempt this old reached no stage seam: the worker is stuck in native code."""
    return age_s > 2 * budget_s + HANG_GRACE_S


class _Retries:
    """Per-unit re-run bookkeeping shared by both executors."""

    def __init__(self) -> None:
        self.skip: dict[str, set[int]] = {}
        self.hangs: dict[tuple[str, int], int] = {}
        self.breaks: dict[str, int] = {}
        self.n_hangs = 0  # workers the watchdog ended
        self.n_breaks = 0  # units re-run because a worker died (theirs, or the pool's)

    def hung(self, unit: Unit, i: int) -> None:
        self.n_hangs += 1
        k = (unit.uid, i)
        self.hangs[k] = self.hangs.get(k, 0) + 1
        if self.hangs[k] >= MAX_HANGS:
            self.skip.setdefault(unit.uid, set()).add(i)

    def broke(self, unit: Unit, why: str) -> None:
        """``unit``'s own worker died (not the watchdog's doing): at most MAX_BREAKS_PER_UNIT."""
        self.breaks[unit.uid] = self.breaks.get(unit.uid, 0) + 1
        if self.breaks[unit.uid] > MAX_BREAKS_PER_UNIT:
            raise DatagenError(f"work unit {unit.uid} lost its worker {MAX_BREAKS_PER_UNIT + 1} times ({why}; out of "
                               "memory? see the kernel log); the run can be resumed with the same command")

    def skipped(self, unit: Unit) -> tuple[int, ...]:
        return tuple(sorted(self.skip.get(unit.uid, ())))


class PoolExecutor:
    """Local processes; see the module docstring."""

    name = "pool"

    def __init__(self, pipeline: Pipeline, scene_store: Path, inflight_dir: Path, workers: int) -> None:
        self.pipeline, self.store = pipeline, str(scene_store)
        self.inflight_dir = inflight_dir
        self.inflight_dir.mkdir(parents=True, exist_ok=True)
        self.workers = workers
        self.retries = _Retries()
        self._pool = self._new_pool()
        self._futs: dict = {}
        self._killed: set[int] = set()  # pids the watchdog ended
        self._watched = time.monotonic()

    def _new_pool(self) -> ProcessPoolExecutor:
        return spawn_pool(self.workers)

    @property
    def capacity(self) -> int:
        return 2 * self.workers  # one running and one queued per worker keeps every core busy

    def in_flight(self) -> int:
        return len(self._futs)

    def _mark(self, unit: Unit) -> FileMark:
        return FileMark(str(self.inflight_dir / f"{unit.uid}.inflight"))

    def submit(self, unit: Unit) -> None:
        mark = self._mark(unit)
        Path(mark.path).unlink(missing_ok=True)
        fut = self._pool.submit(run_unit, self.pipeline, self.store, unit, self.retries.skipped(unit), mark)
        self._futs[fut] = unit

    def completed(self) -> Iterator[tuple[Unit, dict]]:
        """Wait up to ``WATCH_EVERY_S`` for units to finish; yield every finished one."""
        if not self._futs:
            return
        done, _ = wait(list(self._futs), timeout=WATCH_EVERY_S, return_when=FIRST_COMPLETED)
        if time.monotonic() - self._watched >= WATCH_EVERY_S:  # also while other units keep finishing
            self._watched = time.monotonic()
            self._watch()
        if not done:
            return
        broken = []
        for fut in done:
            unit = self._futs.pop(fut)
            try:
                res = fut.result()
            except BrokenProcessPool:
                broken.append(unit)
                continue
            Path(self._mark(unit).path).unlink(missing_ok=True)
            yield unit, res
        if broken:
            self._recover(broken)

    def _watch(self) -> None:
        """End the worker of any candidate attempt that is stuck (see ``is_stuck``)."""
        for unit in self._futs.values():
            m = self._mark(unit).read()
            if m is not None and is_stuck(m[1], m[2]) and m[3] not in self._killed:
                self.retries.hung(unit, m[0])
                self._killed.add(m[3])
                try:
                    os.kill(m[3], signal.SIGKILL)
                except ProcessLookupError:
                    pass

    def _recover(self, broken: list[Unit]) -> None:
        """A worker died: rebuild the pool and resubmit everything that was in flight; the
        units that were running in a dead process count a break."""
        broken = broken + list(self._futs.values())
        self._futs.clear()
        self._pool.shutdown(wait=False, cancel_futures=True)
        self.retries.n_breaks += sum(1 for u in broken if self._mark(u).read() is not None)  # started, lost
        for unit in broken:
            m = self._mark(unit).read()
            if m is not None and m[3] not in self._killed and not _alive(m[3]):
                self.retries.broke(unit, "its worker process died")
        self._pool = self._new_pool()
        for unit in broken:
            self.submit(unit)

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # pragma: no cover - someone else's process reused the pid
        return True
    try:  # a zombie (dead, not yet reaped by the broken pool) is not alive
        return Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0] != "Z"
    except OSError:
        return False


class _Board:
    """Ray actor: the candidate each running Ray task is in and since when (actor clock)."""

    def __init__(self) -> None:
        self.marks: dict[str, tuple[int, float, float]] = {}

    def mark(self, uid: str, i: int, budget_s: float) -> None:
        self.marks[uid] = (i, time.time(), budget_s)

    def clear(self, uid: str) -> None:
        self.marks.pop(uid, None)

    def ages(self) -> dict[str, tuple[int, float, float]]:
        now = time.time()
        return {u: (i, now - t, b) for u, (i, t, b) in self.marks.items()}


_NODE_CODE: str | None = None


def _ray_run_unit(pipeline: Pipeline, store: str, unit: Unit, skip: tuple[int, ...], board, code: str) -> dict:
    global _NODE_CODE
    if _NODE_CODE is None:
        from datagen.generate.run import code_fingerprint

        _NODE_CODE = code_fingerprint()
    if _NODE_CODE != code:  # a node with another checkout would give other rows
        import socket

        raise DatagenError(f"Ray node {socket.gethostname()} runs other code than the driver (code {_NODE_CODE[:12]}, "
                           f"driver {code[:12]}): give every node the same checkout (see README, Ray cluster)")

    def mark(i: int, budget_s: float) -> None:
        board.mark.remote(unit.uid, i, budget_s)

    board.clear.remote(unit.uid)  # a retry (Ray's own, after its worker died): the old mark is stale

    return run_unit(pipeline, store if os.path.isdir(store) else None, unit, skip, mark)


def _local_loopback(ray) -> str:
    """A local Ray instance talks over loopback only: by default Ray binds its services to the
    machine's outward address (``resolve_ip_for_localhost`` replaces 127.0.0.1 by it), which
    puts a one-machine run's traffic on a network interface for nothing."""
    try:
        import ray._private.services as services

        services.resolve_ip_for_localhost = lambda host: host
    except (ImportError, AttributeError):  # another Ray layout: its default address then
        pass
    return "127.0.0.1"


def _probe(address: str) -> None:
    """A ``host:port`` cluster address must accept a connection: ``ray.init`` retries an
    unreachable one for minutes, printing a warning every few seconds."""
    import socket

    host, sep, port = address.rpartition(":")
    if not sep or not port.isdigit() or "://" in address:
        return  # "auto", "ray://...": Ray resolves and reports these itself
    try:
        socket.create_connection((host, int(port)), timeout=10).close()
    except OSError as e:
        raise DatagenError(f"no Ray cluster answers at {address} ({e.strerror or e}); start one "
                           f"(ray start --head --port {port}) or fix --ray-address") from None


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
            env_vars = {"PYTHONPATH": os.pathsep.join(x for x in (repo, os.environ.get("PYTHONPATH", "")) if x),
                        **worker_env()}
            if os.environ.get("RLMM_CACHE_DIR"):
                env_vars["RLMM_CACHE_DIR"] = os.environ["RLMM_CACHE_DIR"]
            env = {"env_vars": env_vars}
            if address:
                _probe(address)
            try:
                if address:
                    ray.init(address=address, runtime_env=env, log_to_driver=False)
                else:
                    ray.init(num_cpus=workers, runtime_env=env, log_to_driver=False, include_dashboard=False,
                             _node_ip_address=_local_loopback(ray))
            except ConnectionError as e:
                raise DatagenError(f"cannot join the Ray cluster at {address!r}: {str(e).splitlines()[0]}") from None
            self._owns = True
        else:
            self._owns = False
        self.workers = int(ray.cluster_resources().get("CPU", workers))
        self._remote = ray.remote(num_cpus=1, max_retries=2, retry_exceptions=False)(_ray_run_unit)
        # restarted elsewhere if its node dies (its marks are lost, the handles stay valid)
        self._board = ray.remote(num_cpus=0, max_restarts=-1)(_Board).remote()
        self.pipeline, self.store = pipeline, str(scene_store)
        from datagen.generate.run import code_fingerprint

        self._code = code_fingerprint()
        self.retries = _Retries()
        self._refs: dict = {}
        self._cancelled: set = set()
        self._watched = time.monotonic()

    @property
    def capacity(self) -> int:
        return 2 * self.workers

    def in_flight(self) -> int:
        return len(self._refs)

    def submit(self, unit: Unit) -> None:
        self._board.clear.remote(unit.uid)
        self._refs[self._remote.remote(self.pipeline, self.store, unit, self.retries.skipped(unit), self._board,
                                       self._code)] = unit

    def completed(self) -> Iterator[tuple[Unit, dict]]:
        from ray.exceptions import RayError, RayTaskError

        if not self._refs:
            return
        ready, _ = self.ray.wait(list(self._refs), num_returns=1, timeout=WATCH_EVERY_S)
        if time.monotonic() - self._watched >= WATCH_EVERY_S:  # also while other units keep finishing
            self._watched = time.monotonic()
            self._watch()
        if not ready:
            return
        for ref in ready:
            unit = self._refs.pop(ref)
            self._board.clear.remote(unit.uid)
            try:
                res = self.ray.get(ref)
            except RayTaskError as e:  # an exception inside run_unit (not inside a candidate)
                cause = getattr(e, "cause", None)
                if isinstance(cause, DatagenError):
                    raise DatagenError(str(cause)) from None
                raise
            except RayError as e:  # the worker or its node died, or the watchdog cancelled it
                if ref in self._cancelled:
                    self._cancelled.discard(ref)
                else:
                    self.retries.n_breaks += 1
                    self.retries.broke(unit, type(e).__name__)
                self.submit(unit)
                continue
            yield unit, res

    def _watch(self) -> None:
        from ray.exceptions import RayError

        try:
            ages = self.ray.get(self._board.ages.remote(), timeout=30)
        except (RayError, TimeoutError):  # the board is restarting (its node died): next time
            return
        for ref, unit in list(self._refs.items()):
            m = ages.get(unit.uid)
            if m is not None and is_stuck(m[1], m[2]) and ref not in self._cancelled:
                self.retries.hung(unit, m[0])
                self._cancelled.add(ref)
                self._board.clear.remote(unit.uid)
                self.ray.cancel(ref, force=True)

    def close(self) -> None:
        for ref in self._refs:
            self.ray.cancel(ref, force=True)
        self._refs.clear()
        if self._owns:
            self.ray.shutdown()
        else:
            self.ray.kill(self._board)


def make_executor(name: str, pipeline: Pipeline, scene_store: Path, work_dir: Path, workers: int,
                  ray_address: str | None = None):
    if name == "pool":
        return PoolExecutor(pipeline, scene_store, work_dir / "inflight", workers)
    if name == "ray":
        return RayExecutor(pipeline, scene_store, workers, ray_address)
    raise DatagenError(f"unknown executor {name!r} (pool or ray)")
