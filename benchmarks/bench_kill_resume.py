"""Kill-anywhere proof: SIGKILL a generation at random moments, restart it with the same
command each time, and compare the finished dataset with an uninterrupted run's.

    PYTHONPATH=. python benchmarks/bench_kill_resume.py --kills 24 -- --config paper --scenes 2 --scale 0.05
    PYTHONPATH=. python benchmarks/bench_kill_resume.py --compare DIR_A DIR_B   # just the comparison

Each cycle starts ``datagen generate <args> --out <root>/killed`` (in its own session) and
does one of:

* ``driver``      : pool executor; SIGKILL the driver after a random delay;
* ``pool_worker`` : pool executor; SIGKILL one busy pool worker (the run goes on), then the driver;
* ``ray_worker``  : Ray executor; SIGKILL one Ray worker process (``ray::...``), then the driver;
* ``finalize``    : once the work is done, SIGKILL the driver while it writes shards, scenes
                    and the manifest (after a random 0-1 s from its first write in ``<out>``).

After a driver kill every process the driver had started (pool workers, the local Ray
instance) is killed too, from a snapshot of its process tree, so nothing of the killed run
keeps working. When ``--kills`` kills are done the same command runs to the end. The
finished dataset must equal the uninterrupted reference (pool): same episode ids, every
column identical except ``planner_solve_time_s`` (a wall time), and ``datagen validate``
passing. Results go to ``benchmarks/results/kill_resume.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
TIMING_COLUMNS = ("planner_solve_time_s",)


# ----------------------------------------------------------------------------- comparison
def read_rows(root: Path):
    import pyarrow as pa
    import pyarrow.parquet as pq

    t = pa.concat_tables([pq.read_table(p) for p in sorted((Path(root) / "data").rglob("*.parquet"))])
    return t.sort_by("episode_id")


def compare(a: Path, b: Path) -> dict:
    """{"same_episode_ids", "differing_columns", "rows", ...}: b against the reference a."""
    ta, tb = read_rows(a), read_rows(b)
    ids_a, ids_b = ta.column("episode_id").to_pylist(), tb.column("episode_id").to_pylist()
    same_ids = ids_a == ids_b
    differing = []
    if same_ids:
        differing = [c for c in ta.column_names if c not in TIMING_COLUMNS and not ta.column(c).equals(tb.column(c))]
    per_split = {}
    for t, k in ((ta, "reference"), (tb, "result")):
        s = t.column("split").to_pylist()
        per_split[k] = {x: s.count(x) for x in sorted(set(s))}
    return {"rows": [ta.num_rows, tb.num_rows], "same_episode_ids": same_ids, "unique_episode_ids": len(set(ids_b)) == len(ids_b),
            "differing_columns": differing, "compared_columns": len(ta.column_names) - len(TIMING_COLUMNS),
            "action_equal": same_ids and ta.column("action").equals(tb.column("action")),
            "reward_equal": same_ids and all(ta.column(c).equals(tb.column(c)) for c in ta.column_names
                                             if c.startswith("reward")),
            "per_split": per_split, "identical": same_ids and not differing}


def validate(root: Path) -> tuple[int, str]:
    p = subprocess.run([sys.executable, "-m", "datagen.cli", "validate", str(root)], cwd=REPO, env=_env(),
                       capture_output=True, text=True)
    return p.returncode, (p.stdout + p.stderr)[-1500:]


# ----------------------------------------------------------------------------- processes
def _env() -> dict:
    return dict(os.environ, PYTHONPATH=os.pathsep.join(x for x in (str(REPO), os.environ.get("PYTHONPATH", "")) if x))


def _procs() -> dict[int, tuple[int, str]]:
    """pid -> (ppid, cmdline) of every process."""
    out = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
            ppid = int(stat.rsplit(")", 1)[1].split()[1])
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace").strip()
        except (OSError, IndexError, ValueError):
            continue
        out[int(d.name)] = (ppid, cmd)
    return out


def descendants(pid: int) -> dict[int, str]:
    procs = _procs()
    kids: dict[int, list[int]] = {}
    for p, (pp, _) in procs.items():
        kids.setdefault(pp, []).append(p)
    out, todo = {}, [pid]
    while todo:
        for c in kids.get(todo.pop(), []):
            if c not in out:
                out[c] = procs[c][1]
                todo.append(c)
    return out


def _kill(pid: int) -> bool:
    try:
        os.kill(pid, signal.SIGKILL)
        return True
    except ProcessLookupError:
        return False


def kill_tree(proc: subprocess.Popen) -> None:
    """SIGKILL the driver first (the kill under test), then everything it had started."""
    tree = descendants(proc.pid)
    _kill(proc.pid)
    proc.wait()
    for pid in tree:
        _kill(pid)
    for pid in descendants(proc.pid):  # pragma: no cover - started in the meantime
        _kill(pid)
    time.sleep(0.5)


def pool_workers(pid: int) -> list[int]:
    return [p for p, c in descendants(pid).items() if "multiprocessing.spawn" in c or "spawn_main" in c]


def ray_workers(pid: int) -> list[int]:
    """Ray worker processes running a unit (not Ray's own agents: killing the raylet's
    RuntimeEnvAgent takes the whole local node down, a different fault)."""
    return [p for p, c in descendants(pid).items() if c.startswith("ray::_ray_run_unit")]


# ----------------------------------------------------------------------------- the proof
def start(args: list[str], out: Path, executor: str, log) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "datagen.cli", "generate", *args, "--out", str(out), "--executor", executor, "--no-progress"]
    return subprocess.Popen(cmd, cwd=REPO, env=_env(), stdout=log, stderr=subprocess.STDOUT, start_new_session=True)


def units_done(out: Path) -> int:
    d = out.parent / f"{out.name}.work" / "units"
    return len(list(d.glob("*.parquet"))) if d.is_dir() else 0


def wait_or_timeout(proc: subprocess.Popen, seconds: float, out: Path, rng: random.Random, t0: float) -> bool:
    """True if the process ended within ``seconds``. If it reaches the finalize first, it is
    left 0-1 s into it (then killed by the caller): a run never finishes in a kill cycle."""
    end = time.time() + seconds
    while time.time() < end:
        if proc.poll() is not None:
            return True
        if finalizing_since(out, t0):
            time.sleep(rng.uniform(0.0, 1.0))
            return proc.poll() is not None
        time.sleep(0.05)
    return False


def in_finalize(out: Path) -> bool:
    return out.is_dir() and any(out.iterdir())


def finalizing_since(out: Path, t0: float) -> bool:
    """This start writes the dataset: a file under ``out`` newer than the start."""
    if not out.is_dir():
        return False
    for p in out.rglob("*"):
        try:
            if p.stat().st_mtime > t0:
                return True
        except OSError:
            pass
    return False


def cycle(kind: str, gen_args: list[str], out: Path, rng: random.Random, log) -> dict:
    """One start and its kills; returns what happened."""
    executor = "ray" if kind == "ray_worker" else "pool"
    t0 = time.time()
    proc = start(gen_args, out, executor, log)
    ev = {"kind": kind, "executor": executor, "units_before": units_done(out), "kills": []}
    if kind == "finalize":
        end = time.time() + 600
        while time.time() < end and proc.poll() is None and not finalizing_since(out, t0):
            time.sleep(0.05)
        if proc.poll() is None:
            time.sleep(rng.uniform(0.0, 1.0))
    elif kind in ("pool_worker", "ray_worker"):
        find = pool_workers if kind == "pool_worker" else ray_workers
        end = time.time() + rng.uniform(10.0, 45.0)
        victims: list[int] = []
        while time.time() < end and proc.poll() is None and not victims and not finalizing_since(out, t0):
            victims = find(proc.pid)
            time.sleep(0.2)
        if victims and proc.poll() is None:
            time.sleep(rng.uniform(0.0, 4.0))
            v = rng.choice(victims)
            if _kill(v):
                ev["kills"].append({"target": kind, "t_s": round(time.time() - t0, 2)})
        wait_or_timeout(proc, rng.uniform(5.0, 30.0), out, rng, t0)
    else:
        # a start (imports, scenes, workers building their NLPs) takes 10-20 s on the loaded
        # 2-core box and a paper unit (8 candidates) about as long: kills spread over 5-60 s
        # land in start-up, mid-unit and between commits
        wait_or_timeout(proc, rng.uniform(5.0, 60.0), out, rng, t0)
    if proc.poll() is None:
        ev["kills"].append({"target": "driver_in_finalize" if finalizing_since(out, t0) else "driver",
                            "t_s": round(time.time() - t0, 2)})
        kill_tree(proc)
    else:
        ev["exit"] = proc.returncode
    ev["units_after"] = units_done(out)
    ev["wall_s"] = round(time.time() - t0, 1)
    return ev


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--kills", type=int, default=20)
    ap.add_argument("--root", type=Path, default=Path("/tmp/rlmm-kill-resume"))
    ap.add_argument("--seed", type=int, default=0, help="seed of the kill schedule")
    ap.add_argument("--ray-share", type=float, default=0.25, help="share of cycles that use Ray and kill a Ray worker")
    ap.add_argument("--compare", nargs=2, type=Path, default=None, metavar=("REFERENCE", "OTHER"))
    ap.add_argument("--results", type=Path, default=REPO / "benchmarks" / "results" / "kill_resume.json")
    ap.add_argument("gen_args", nargs=argparse.REMAINDER, help="-- then the datagen generate arguments (no --out)")
    a = ap.parse_args(argv)
    if a.compare:
        r = compare(*a.compare)
        r["validate_rc"], _ = validate(a.compare[1])
        print(json.dumps(r, indent=2))
        return 0 if r["identical"] and r["validate_rc"] == 0 else 1
    gen_args = [x for x in a.gen_args if x != "--"]
    a.root.mkdir(parents=True, exist_ok=True)
    ref, out = a.root / "reference", a.root / "killed"
    log = open(a.root / "log.txt", "a")
    t_ref = time.time()
    if not (ref / "manifest.json").exists():
        p = start(gen_args, ref, "pool", log)
        if p.wait() != 0:
            print(f"reference run failed; see {a.root / 'log.txt'}", file=sys.stderr)
            return 1
    t_ref = time.time() - t_ref
    rng = random.Random(a.seed)
    events, kills, t0 = [], 0, time.time()
    finalize_seen = 0
    while kills < a.kills:
        if (out / "manifest.json").exists():
            break  # finished before enough kills: reported as such
        if in_finalize(out) or finalize_seen:
            kind = "finalize"  # every unit is committed: what is left to kill is the finalize
            finalize_seen += 1
        else:
            x = rng.random()
            kind = "ray_worker" if x < a.ray_share else ("pool_worker" if x < a.ray_share + 0.3 else "driver")
        ev = cycle(kind, gen_args, out, rng, log)
        kills += len(ev["kills"])
        events.append(ev)
        print(f"[{time.time() - t0:6.0f} s] {kind:12s} kills {len(ev['kills'])} (total {kills}); units "
              f"{ev['units_before']} -> {ev['units_after']}; {'exit ' + str(ev['exit']) if 'exit' in ev else 'killed'}",
              flush=True)
    final = start(gen_args, out, "pool", log)
    rc = final.wait()
    r = compare(ref, out) if rc == 0 else {"identical": False}
    r["validate_rc"], r["validate_tail"] = validate(out) if rc == 0 else (None, "")
    by_target: dict[str, int] = {}
    for ev in events:
        for k in ev["kills"]:
            by_target[k["target"]] = by_target.get(k["target"], 0) + 1
    res = {"generate_args": gen_args, "kills": kills, "kills_by_target": by_target, "cycles": len(events),
           "final_rc": rc, "reference_wall_s": round(t_ref, 1), "kill_phase_wall_s": round(time.time() - t0, 1),
           "load_avg": os.getloadavg(), "comparison": r, "events": events}
    a.results.parent.mkdir(parents=True, exist_ok=True)
    a.results.write_text(json.dumps(res, indent=2) + "\n")
    print(json.dumps({k: v for k, v in res.items() if k != "events"}, indent=2))
    return 0 if r.get("identical") and r.get("validate_rc") == 0 and kills >= a.kills else 1


if __name__ == "__main__":
    sys.exit(main())
