"""Where task sampling's time goes: ``make_task`` over procedural scenes, with the IK's
IPOPT solves counted and timed, and every failing IK call split by what failed.

    PYTHONPATH=. OMP_NUM_THREADS=1 taskset -c 0 python benchmarks/profile_tasks.py --scenes 15 --draws 12

Why a separate script: ``profile_worker.py`` times the stages under cProfile, which inflates
Python loops; this times the IK's pieces without a profiler and says, for the solves of IK
calls that failed, which body (or test) failed them, and how many accepted seeds ran the
iteration cap.
"""

from __future__ import annotations

import os
import sys
import time
from collections import Counter
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from profile_worker import parse_draw_args, warm_planner  # noqa: E402 - the probes share their set-up


def main(argv=None) -> int:
    args = parse_draw_args(__doc__, argv, scenes=15, seed=(int, 2000, "rng seed of scene i is seed + i"),
                           ipopt=(bool, False, "solve the IK with IPOPT (the interpreted back end's solver) instead of Newton"))
    import numpy as np

    from planner import costs as C
    from planner.frontend import ik as IKM
    from planner.robot import kinematics as K
    from planner.tasks import Rejections

    robot, planner, scenes = warm_planner(args.scenes)
    if args.ipopt:  # the solver before the Newton method, with its exact Hessian
        from planner.frontend.ik import WholeBodyIK

        planner.ik = WholeBodyIK(robot, planner.cfg, ipopt=True)
        planner.ik.problem.wait()
    ik = planner.ik
    solves: list[dict] = []
    solve_seed = ik.solve_seed

    def timed_solve_seed(esdf, *a, **kw):
        t0 = time.perf_counter()
        r = solve_seed(esdf, *a, **kw)
        solves.append({"t": time.perf_counter() - t0, "iters": r.iterations, "status": r.status, "x": r.q, "esdf": esdf})
        return r

    ik.solve_seed = timed_solve_seed
    calls: list[tuple[str, int, int, np.ndarray, object]] = []  # reason, first solve, end, goal points, free_pose
    solve = ik.solve

    def timed_solve(esdf, free_pose, goal_pts, *a, **kw):
        n0 = len(solves)
        res = solve(esdf, free_pose, goal_pts, *a, **kw)
        calls.append((res.reason, n0, len(solves), np.asarray(goal_pts), free_pose))
        return res

    ik.solve = timed_solve
    rej, kept = Rejections(), 0
    t0 = time.perf_counter()
    for i, sc in enumerate(scenes):
        rng = np.random.default_rng(args.seed + i)
        for k in range(args.draws):
            kept += planner.make_task(sc, rng, f"t{k}", k, rej) is not None
    total = time.perf_counter() - t0
    t_solve = sum(s["t"] for s in solves)
    failing = [s for r, a, b, _, _ in calls if r != "ok" for s in solves[a:b]]
    accepted = [solves[b - 1] for r, a, b, _, _ in calls if r == "ok" and b > a]
    why: Counter = Counter()
    for r, a, b, gp, free_pose in calls:
        if r == "ok":
            continue
        for s in solves[a:b]:
            q = s["x"]
            d = s["esdf"].query(K.sphere_centers(robot, q)) - robot.spheres.radius
            if float(C.goal_distance(K.goal_points(robot, q), gp)) > IKM.GOAL_TOL_M:
                why["goal not reached"] += 1
            elif d.min() < IKM.CLEARANCE_MIN_M:
                why[f"sphere of {robot.bodies[robot.spheres.body[int(np.argmin(d))]]}"] += 1
            elif not bool(free_pose(q[0], q[1], q[2])):
                why["base footprint"] += 1
            else:
                why["exact (fcl) check"] += 1
    cap = int(planner.cfg.ik_max_iter)
    print(f"{kept} kept tasks of {args.scenes * args.draws} draws in {total:.2f} s: {1000 * total / max(kept, 1):.1f} ms per kept task "
          f"(one process; load average {os.getloadavg()[0]:.2f})")
    ends = Counter(s["status"] for s in solves)
    print(f"{'IPOPT' if args.ipopt else 'Newton'}: {len(solves)} IK seed solves, {len(solves) / max(kept, 1):.1f} per kept task, "
          f"{1000 * t_solve / max(len(solves), 1):.1f} ms each (acceptance tests included), {100 * t_solve / total:.0f} % of task sampling; "
          f"{1000 * t_solve / max(sum(s['iters'] for s in solves), 1):.2f} ms per iteration; ended: "
          + ", ".join(f"{k} {v}" for k, v in ends.most_common()))
    print(f"solves in IK calls that failed on every seed: {len(failing)} ({100 * len(failing) / max(len(solves), 1):.0f} %); "
          f"accepted seeds at the {cap}-iteration cap: {sum(s['iters'] >= cap for s in accepted)} of {len(accepted)}")
    print("what failed the solves of failing calls: " + ", ".join(f"{k} {v}" for k, v in why.most_common()))
    print("rejections: " + ", ".join(f"{k} {v}" for k, v in sorted(rej.counts.items(), key=lambda kv: -kv[1])))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
