"""OMPL peers of the expert planner for a differential-drive base (issue 18).

Why this state space: the base is a Tracer-class differential drive that may reverse
(the front end's hybrid A* drives forward and backward, ``planner/frontend``), so the
fair sampling-based peer plans the base in OMPL's ``ReedsSheppStateSpace`` (forward and
reverse arcs at the robot file's minimum turning radius ``1 / kappa_max``, cusps allowed)
and the 6 arm joints in a ``RealVectorStateSpace`` within their limits, as one compound
space. Every motion between two states is a Reeds-Shepp curve for the base with the arm
moving linearly along it, so a peer's path never slips sideways: whatever it returns
can be labelled with the expert's rules.

The compound distance is ``RS length (m) + ARM_WEIGHT_M_PER_RAD * |dq_arm| (rad)``:
the path-length objective of BIT* then trades a metre of driving against two radians of
arm motion (docs/DECISIONS.md, "OMPL peers").

Validity is the labeller's: joint limits, ``world.in_collision(rcm, q)`` (the same fcl
world and robot hulls as ``planner.quality``) and the hull self-collision pairs. A motion
is checked at states spaced so that no robot point moves more than ``MOTION_STEP_M``
between two checks (bounded with ``RobotCollisionModel.max_displacement`` for the base's
arc length, the heading change it implies at ``kappa_max`` and the arm's joint change),
in bisection order so that a collision is found early.
"""

from __future__ import annotations

import math
import time
from collections import deque

import numpy as np

MOTION_STEP_M = 0.015  # no robot point moves more than this between two validity checks
ARM_WEIGHT_M_PER_RAD = 0.5  # compound distance: metres of base path per radian of arm motion
DENSE_STEP_M = 0.02  # a returned path is interpolated at this compound-distance spacing before labelling
#: peer name -> (OMPL planner, simplify the path after solving)
KINDS = {"rrtconnect": ("RRTConnect", True), "bitstar": ("BITstar", False)}


def ompl_available() -> tuple[bool, str]:
    """(importable, version or the import error)."""
    try:
        from ompl import base as ob, geometric as og  # noqa: F401
    except Exception as e:  # noqa: BLE001 - any import failure means "not available"
        return False, f"{type(e).__name__}: {e}"
    try:
        from importlib.metadata import version

        return True, version("ompl")
    except Exception:  # noqa: BLE001
        return True, "unknown version"


def bisection_order(n: int) -> np.ndarray:
    """Fractions k/n, k = 1..n: n first, then midpoints coarse to fine (early collision exit)."""
    order, q = [n], deque([(0, n)])
    while q:
        lo, hi = q.popleft()
        if hi - lo >= 2:
            mid = (lo + hi) // 2
            order.append(mid)
            q.extend(((lo, mid), (mid, hi)))
    return np.asarray(order, float) / n


def _forward(qa: np.ndarray, qb: np.ndarray) -> float:
    """The base's displacement from ``qa`` to ``qb`` along their mean heading (its sign is
    the drive direction)."""
    th = 0.5 * (qa[2] + qb[2] + 2 * math.pi * round((qa[2] - qb[2]) / (2 * math.pi)))
    return float((qb[0] - qa[0]) * math.cos(th) + (qb[1] - qa[1]) * math.sin(th))


def dense_path(space, states: list, to_q) -> np.ndarray:
    """The configurations along a path through ``states``, each motion sampled at
    ``DENSE_STEP_M`` of the space's distance, with every change of drive direction inside
    a motion (a Reeds-Shepp cusp) found by bisection and sampled exactly.

    Why: a sample interval that straddles a cusp holds a forward and a backward piece, so
    its chord is short while the heading turns, which reads as a curvature and slip
    violation that the path does not have (the expert's chunks snap to their cusps the
    same way, ``datagen.chunks.snap_to_cusps``)."""
    tmp = space.allocState()

    def at(a, b, t: float) -> np.ndarray:
        space.interpolate(a, b, float(t), tmp)
        return to_q(tmp)

    def drive(a, b, t: float) -> float:  # sign of the base's velocity at t (0: standing)
        t0, t1 = (t, t + 1e-6) if t < 1.0 else (t - 1e-6, t)
        f = _forward(at(a, b, t0), at(a, b, t1))
        return 0.0 if abs(f) < 1e-12 else math.copysign(1.0, f)

    out = [to_q(states[0])]
    for a, b in zip(states[:-1], states[1:]):
        n = max(1, int(math.ceil(space.distance(a, b) / DENSE_STEP_M)))
        ts = np.linspace(0.0, 1.0, n + 1)
        dirs = [drive(a, b, t) for t in ts]
        for k in range(1, n + 1):
            if dirs[k - 1] * dirs[k] < 0:  # the drive direction flips inside this sample interval
                lo, hi = ts[k - 1], ts[k]
                for _ in range(40):
                    mid = 0.5 * (lo + hi)
                    lo, hi = (mid, hi) if drive(a, b, mid) == dirs[k - 1] else (lo, mid)
                out.append(at(a, b, 0.5 * (lo + hi)))
            out.append(at(a, b, ts[k]))
    return np.array(out)


class OMPLPeer:
    """One OMPL planner in the Reeds-Shepp x R^6 space, from ``task.start_q`` to
    ``task.goal_q`` (the IK goal configuration the expert's front end also uses: OMPL plans
    to a configuration, not to a pose).

    ``kind``: a key of ``KINDS``; ``time_limit_s``: the planner's budget (BIT* is anytime and
    uses all of it; RRT-Connect stops at its first path, then ``simplifySolution`` runs for at
    most ``simplify_s``)."""

    def __init__(self, robot, kind: str, time_limit_s: float, simplify_s: float = 1.0, self_collision: bool = True,
                 seed: int = 0) -> None:  # fmt: skip
        from ompl import util as ou

        if kind not in KINDS:
            raise ValueError(f"OMPL peer kind must be one of {sorted(KINDS)}, got {kind!r}")
        ou.setLogLevel(ou.LOG_NONE)
        try:
            ou.RNG.setSeed(int(seed) + 1)  # only honoured before OMPL's first RNG
        except Exception:  # noqa: BLE001 - a second call raises; the first seed stands
            pass
        self.robot, self.kind = robot, kind
        self.time_limit_s, self.simplify_s = float(time_limit_s), float(simplify_s)
        self.self_collision = self_collision
        self.radius_m = 1.0 / float(robot.kappa_max)
        self.n_state_checks = self.n_motion_checks = 0

    @property
    def description(self) -> str:
        name, simplify = KINDS[self.kind]
        s = f"{name}, {self.time_limit_s:g} s"
        return s + (f" + simplifySolution({self.simplify_s:g} s)" if simplify else ", path-length objective")

    # ------------------------------------------------------------------ validity
    def _valid(self, Q: np.ndarray) -> bool:
        """All of ``Q [N, 9]`` valid (early exit)."""
        from planner.quality import self_collision

        r = self.robot
        if np.any(Q[:, 3:] < r.arm_lower) or np.any(Q[:, 3:] > r.arm_upper):
            return False
        self.n_state_checks += len(Q)
        if bool(np.any(self._world.in_collision(self._rcm, Q))):
            return False
        return not (self.self_collision and self_collision(self._checker, Q))

    # ------------------------------------------------------------------ solving
    def _base_space(self, scene, q0: np.ndarray, q1: np.ndarray, forward_only: bool = False):
        """SE(2) at the turning radius over the scene's bounds (and both poses): Reeds-Shepp
        (forward and reverse), or Dubins (forward only, so a path has no cusp)."""
        from ompl import base as ob

        space = ob.DubinsStateSpace(self.radius_m, False) if forward_only else ob.ReedsSheppStateSpace(self.radius_m)
        lo, hi = np.asarray(scene.bounds[0][:2], float), np.asarray(scene.bounds[1][:2], float)
        lo, hi = np.minimum(lo, np.minimum(q0[:2], q1[:2])), np.maximum(hi, np.maximum(q0[:2], q1[:2]))
        b = ob.RealVectorBounds(2)
        for i in range(2):
            b.setLow(i, float(lo[i]))
            b.setHigh(i, float(hi[i]))
        space.setBounds(b)
        return space

    def _bound(self, base_arc_m: float, arm_delta=(0.0,) * 6) -> np.ndarray:
        """What a motion can change per coordinate (``max_displacement``'s input): the base's
        arc length, the heading that turns at most kappa_max per metre of it, the arm's joint
        changes."""
        return np.array([base_arc_m, 0.0, base_arc_m / self.radius_m, *arm_delta], float)

    def _arm_space(self):
        """R^6 within the arm's joint limits."""
        from ompl import base as ob

        arm = ob.RealVectorStateSpace(6)
        ab = ob.RealVectorBounds(6)
        for i in range(6):
            ab.setLow(i, float(self.robot.arm_lower[i]))
            ab.setHigh(i, float(self.robot.arm_upper[i]))
        arm.setBounds(ab)
        return arm

    def _space(self, scene, q0: np.ndarray, q1: np.ndarray):
        from ompl import base as ob

        rs = self._base_space(scene, q0, q1)
        arm = self._arm_space()
        space = ob.CompoundStateSpace()
        space.addSubspace(rs, 1.0)
        space.addSubspace(arm, ARM_WEIGHT_M_PER_RAD)
        return space, rs

    def _plan(self, space, to_q, set_q, bound, qa: np.ndarray, qb: np.ndarray, name: str, simplify: bool,
              time_limit_s: float, direct_first: bool = False) -> dict:  # fmt: skip
        """One OMPL query in ``space`` from ``qa`` to ``qb`` (9-D configurations; ``to_q`` /
        ``set_q`` map a state to and from one). ``bound(a, b)`` bounds each coordinate's change
        along the motion between two configurations (``max_displacement``'s input).
        ``direct_first``: the direct motion (one Reeds-Shepp / Dubins curve, one straight arm
        motion), if valid, is the path, with no planner run. Returns the status, timings and
        ``path`` (the states of the returned path, or None)."""
        from ompl import base as ob, geometric as og

        ss = og.SimpleSetup(space)
        si = ss.getSpaceInformation()
        peer = self
        tmp = space.allocState()

        class MV(ob.MotionValidator):
            def checkMotion(self, s1, s2, *rest):  # noqa: N802 - OMPL's name
                peer.n_motion_checks += 1
                n = max(1, int(math.ceil(float(peer._rcm.max_displacement(np.zeros(9), bound(s1, s2))) / MOTION_STEP_M)))
                t = bisection_order(n)  # s2 first, as OMPL's discrete validator
                Q = np.empty((n, 9))
                for k, tk in enumerate(t):
                    space.interpolate(s1, s2, float(tk), tmp)
                    Q[k] = to_q(tmp)
                for c in range(0, n, 16):
                    if not peer._valid(Q[c : c + 16]):
                        return False
                return True

        ss.setStateValidityChecker(lambda s: peer._valid(to_q(s)[None]))
        mv = MV(si)
        si.setMotionValidator(mv)
        self._mv = mv  # keep the Python object alive while OMPL holds it
        s0, s1 = space.allocState(), space.allocState()
        set_q(s0, qa)
        set_q(s1, qb)
        ss.setStartAndGoalStates(s0, s1)
        if name == "BITstar":
            # path length, wrapped: OMPL's direct informed sampler for path length rejects
            # compound spaces, the wrapper falls back to its generic rejection sampler
            obj = ob.MultiOptimizationObjective(si)
            obj.addObjective(ob.PathLengthOptimizationObjective(si), 1.0)
            self._obj = obj
            ss.setOptimizationObjective(obj)
        t0 = time.perf_counter()
        if direct_first and mv.checkMotion(s0, s1):
            return {"status": "direct", "exact": True, "plan_s": time.perf_counter() - t0, "simplify_s": 0.0, "states_raw": 2,
                    "states_out": 2, "path": dense_path(space, [s0, s1], to_q)}  # fmt: skip
        ss.setPlanner(getattr(og, name)(si))
        status = ss.solve(float(time_limit_s))
        t_plan = time.perf_counter() - t0
        exact = bool(ss.haveExactSolutionPath())
        t_simp, n_raw, n_out, path = 0.0, 0, 0, None
        if exact:
            n_raw = ss.getSolutionPath().getStateCount()
            if simplify:
                t1 = time.perf_counter()
                ss.simplifySolution(self.simplify_s)
                t_simp = time.perf_counter() - t1
            p = ss.getSolutionPath()
            n_out = p.getStateCount()
            path = dense_path(space, [p.getState(k) for k in range(n_out)], to_q)
        return {"status": str(status), "exact": exact, "plan_s": t_plan, "simplify_s": t_simp, "states_raw": n_raw,
                "states_out": n_out, "path": path}  # fmt: skip

    def _bind(self, world, checker) -> None:
        self._world, self._checker, self._rcm = world, checker, checker.rcm
        self.n_state_checks = self.n_motion_checks = 0

    @staticmethod
    def _on_start_branch(path: np.ndarray, q0: np.ndarray) -> np.ndarray:
        """Headings unwrapped onto the start's branch, and the start bit-exact (OMPL wraps
        the heading into [-pi, pi))."""
        path = path.copy()
        path[:, 2] = np.unwrap(path[:, 2])
        path[:, 2] += 2 * math.pi * round((q0[2] - path[0, 2]) / (2 * math.pi))
        path[0] = q0
        return path

    def solve(self, scene, world, checker, task) -> dict:
        """Plan one task. Returns timings, the OMPL status, counters and ``path`` (the dense
        ``[M, 9]`` configurations along the returned path, or None without an exact one)."""
        self._bind(world, checker)
        q0 = np.asarray(task.start_q, float)
        q1 = np.asarray(task.goal_q, float)
        space, rs = self._space(scene, q0, q1)

        def to_q(s) -> np.ndarray:
            b, a = s[0], s[1]
            return np.array([b.getX(), b.getY(), b.getYaw(), *(a[i] for i in range(6))])

        def set_q(s, q) -> None:
            _set_pose(s[0], q)
            for i in range(6):
                s[1][i] = float(q[3 + i])

        def bound(s1, s2) -> np.ndarray:
            return self._bound(rs.distance(s1[0], s2[0]), [s2[1][i] - s1[1][i] for i in range(6)])

        name, simplify = KINDS[self.kind]
        c0 = time.process_time()
        r = self._plan(space, to_q, set_q, bound, q0, q1, name, simplify, self.time_limit_s)
        if r["path"] is not None:
            r["path"] = self._on_start_branch(r["path"], q0)
        return {**r, "time_s": r["plan_s"] + r["simplify_s"], "cpu_s": time.process_time() - c0,
                "state_checks": self.n_state_checks, "motion_checks": self.n_motion_checks}  # fmt: skip


def _set_pose(s, q) -> None:
    """An SE(2) (Reeds-Shepp) state from a configuration's base pose."""
    s.setXY(float(q[0]), float(q[1]))
    s.setYaw(float((q[2] + math.pi) % (2 * math.pi) - math.pi))  # SO(2) bounds: [-pi, pi)


class DecoupledPeer(OMPLPeer):
    """Reach, drive, reach: an independent feasibility oracle (issue 18). With
    ``forward_only`` the base drives in OMPL's Dubins space, forward the whole way or, failing
    that, backing up the whole way, so a path it finds has no cusp: it proves that a cusp-free
    path exists (a cusp is a kink of the stored chunk).

    The arm carries one pose while the base drives: the start's travel pose, else the goal
    configuration's joints, else one of the task sampler's travel poses
    (``planner.tasks.TRAVEL_POSES``), the first that is valid at both the start's and the
    goal's base pose. The arm first moves to it with the base standing at the start
    (RRT-Connect in R^6), the base then drives alone in the Reeds-Shepp space to the goal
    configuration's base pose (RRT-Connect), and the arm moves to the goal joints with the
    base standing there. Each stage tries the direct motion first (one curve, one straight
    arm motion), then RRT-Connect + ``simplifySolution``, with the same validity
    checker and motion resolution as the other peers, so every returned path is
    collision-free, slip-free and within the turning radius and the joint limits.

    Why: one 9-D query in the compound space is hard for sampling planners (BIT* at 30 s
    proved 7 of 30 tasks feasible), while its low-dimensional stages are easy, and a path
    found either way proves the task feasible. The oracle is conservative: a task that
    needs the arm to move while driving is not proven by it. Its path is judged as a path
    (``runner.feasibility``), not as the 50-waypoint chunk: the chunk is resampled in base
    arc length, which folds a reach at a standstill into one step (a property of the
    dataset's format, not of the task)."""

    def __init__(self, robot, time_limit_s: float, simplify_s: float = 1.0, self_collision: bool = True, seed: int = 0,
                 forward_only: bool = False) -> None:  # fmt: skip
        super().__init__(robot, "rrtconnect", time_limit_s, simplify_s, self_collision, seed)
        self.forward_only = forward_only

    @property
    def description(self) -> str:
        drive = "Dubins, forward or else reverse the whole way" if self.forward_only else "Reeds-Shepp"
        return (f"reach, drive, reach: the direct motion, else RRT-Connect, in R^6 (base standing) and in {drive} (arm held), "
                f"{self.time_limit_s:g} s per stage + simplifySolution({self.simplify_s:g} s)")

    def _carried_arm(self, q0: np.ndarray, q1: np.ndarray) -> np.ndarray | None:
        """The first arm pose valid at both base poses (class docstring), or None."""
        from planner.tasks import TRAVEL_POSES

        for a in (q0[3:], q1[3:], *(np.clip(np.asarray(t, float), self.robot.arm_lower, self.robot.arm_upper) for t in TRAVEL_POSES)):
            if self._valid(np.array([[*q0[:3], *a], [*q1[:3], *a]])):
                return np.asarray(a, float)
        return None

    def _reach(self, pose: np.ndarray, a0: np.ndarray, a1: np.ndarray) -> dict:
        """The arm from ``a0`` to ``a1`` with the base standing at ``pose``."""
        arm = self._arm_space()

        def to_q(s) -> np.ndarray:
            return np.array([*pose, *(s[i] for i in range(6))])

        def set_q(s, q) -> None:
            for i in range(6):
                s[i] = float(q[3 + i])

        def bound(s1, s2) -> np.ndarray:
            return self._bound(0.0, [s2[i] - s1[i] for i in range(6)])

        return self._plan(arm, to_q, set_q, bound, np.array([*pose, *a0]), np.array([*pose, *a1]), "RRTConnect", True,
                          self.time_limit_s, direct_first=True)  # fmt: skip

    def _drive(self, scene, q0: np.ndarray, q1: np.ndarray, arm: np.ndarray, reverse: bool = False) -> dict:
        """The base from ``q0``'s pose to ``q1``'s with the arm held at ``arm``. ``reverse``
        (forward-only spaces): the base backs up the whole way, planned as a forward drive of
        the base turned by pi (a reverse-only path has no cusp either)."""
        rs = self._base_space(scene, q0, q1, self.forward_only)
        flip = math.pi if reverse else 0.0

        def to_q(s) -> np.ndarray:
            return np.array([s.getX(), s.getY(), s.getYaw() + flip, *arm])

        def set_q(s, q) -> None:
            _set_pose(s, [q[0], q[1], q[2] - flip])

        def bound(s1, s2) -> np.ndarray:
            return self._bound(rs.distance(s1, s2))

        return self._plan(rs, to_q, set_q, bound, np.array([*q0[:3], *arm]), np.array([*q1[:3], *arm]), "RRTConnect", True,
                          self.time_limit_s, direct_first=True)  # fmt: skip

    def _drive_any(self, scene, q0: np.ndarray, q1: np.ndarray, arm: np.ndarray) -> dict:
        """``_drive``; in a forward-only space, then backing up the whole way if that fails."""
        r = self._drive(scene, q0, q1, arm)
        if r["exact"] or not self.forward_only:
            return r
        back = self._drive(scene, q0, q1, arm, reverse=True)
        for k in ("plan_s", "simplify_s", "states_raw", "states_out"):
            back[k] += r[k]
        back["status"] = f"forward: {r['status']}; reverse: {back['status']}"
        return back

    def solve(self, scene, world, checker, task) -> dict:
        self._bind(world, checker)
        q0 = np.asarray(task.start_q, float)
        q1 = np.asarray(task.goal_q, float)
        c0 = time.process_time()
        out = {"exact": False, "path": None, "carried_arm": None}
        stages: list[tuple[str, dict]] = []
        ends_valid = self._valid(np.stack([q0, q1]))
        carry = self._carried_arm(q0, q1) if ends_valid else None
        if carry is None:
            out["status"] = "no arm pose valid at both base poses" if ends_valid else "start or goal invalid"
        else:
            out["carried_arm"] = "start" if np.array_equal(carry, q0[3:]) else "goal" if np.array_equal(carry, q1[3:]) else "travel pose"
            parts = [q0[None]]
            plan = [("reach", lambda: self._reach(q0[:3], q0[3:], carry))] if not np.array_equal(carry, q0[3:]) else []
            plan.append(("drive", lambda: self._drive_any(scene, q0, q1, carry)))
            if not np.array_equal(carry, q1[3:]):
                plan.append(("reach", lambda: self._reach(parts[-1][-1, :3], carry, q1[3:])))
            for name, run in plan:
                r = run()
                stages.append((name, r))
                if not r["exact"]:
                    break
                # a reach stands where the previous stage ended (its heading branch included)
                piece = self._on_start_branch(r["path"], parts[-1][-1]) if name == "drive" else r["path"]
                parts.append(piece[1:])
            else:
                out["path"], out["exact"] = np.vstack(parts), True
            out["status"] = " | ".join(f"{n}: {r['status']}" for n, r in stages)
        for k in ("plan_s", "simplify_s", "states_raw", "states_out"):
            out[k] = sum(r[k] for _, r in stages)
        return {**out, "time_s": out["plan_s"] + out["simplify_s"], "cpu_s": time.process_time() - c0,
                "state_checks": self.n_state_checks, "motion_checks": self.n_motion_checks}  # fmt: skip
