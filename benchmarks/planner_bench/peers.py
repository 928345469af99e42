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
    def _space(self, scene, q0: np.ndarray, q1: np.ndarray):
        from ompl import base as ob

        rs = ob.ReedsSheppStateSpace(self.radius_m)
        lo, hi = np.asarray(scene.bounds[0][:2], float), np.asarray(scene.bounds[1][:2], float)
        lo, hi = np.minimum(lo, np.minimum(q0[:2], q1[:2])), np.maximum(hi, np.maximum(q0[:2], q1[:2]))
        b = ob.RealVectorBounds(2)
        for i in range(2):
            b.setLow(i, float(lo[i]))
            b.setHigh(i, float(hi[i]))
        rs.setBounds(b)
        arm = ob.RealVectorStateSpace(6)
        ab = ob.RealVectorBounds(6)
        for i in range(6):
            ab.setLow(i, float(self.robot.arm_lower[i]))
            ab.setHigh(i, float(self.robot.arm_upper[i]))
        arm.setBounds(ab)
        space = ob.CompoundStateSpace()
        space.addSubspace(rs, 1.0)
        space.addSubspace(arm, ARM_WEIGHT_M_PER_RAD)
        return space, rs

    def solve(self, scene, world, checker, task) -> dict:
        """Plan one task. Returns timings, the OMPL status, counters and ``path`` (the dense
        ``[M, 9]`` configurations along the returned path, or None without an exact one)."""
        from ompl import base as ob, geometric as og

        self._world, self._checker, self._rcm = world, checker, checker.rcm
        q0 = np.asarray(task.start_q, float)
        q1 = np.asarray(task.goal_q, float)
        space, rs = self._space(scene, q0, q1)
        ss = og.SimpleSetup(space)
        si = ss.getSpaceInformation()
        peer = self

        def to_q(s) -> np.ndarray:
            b, a = s[0], s[1]
            return np.array([b.getX(), b.getY(), b.getYaw(), *(a[i] for i in range(6))])

        def set_q(s, q) -> None:
            s[0].setXY(float(q[0]), float(q[1]))
            s[0].setYaw(float((q[2] + math.pi) % (2 * math.pi) - math.pi))  # SO(2) bounds: [-pi, pi)
            for i in range(6):
                s[1][i] = float(q[3 + i])

        tmp = space.allocState()

        class MV(ob.MotionValidator):
            def checkMotion(self, s1, s2, *rest):  # noqa: N802 - OMPL's name
                peer.n_motion_checks += 1
                a, z = to_q(s1), to_q(s2)
                L = rs.distance(s1[0], s2[0])  # the base's Reeds-Shepp arc length
                bound = np.zeros(9)
                bound[0], bound[2] = L, L / peer.radius_m  # heading turns at most kappa_max per metre
                bound[3:] = z[3:] - a[3:]
                n = max(1, int(math.ceil(float(peer._rcm.max_displacement(np.zeros(9), bound)) / MOTION_STEP_M)))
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
        set_q(s0, q0)
        set_q(s1, q1)
        ss.setStartAndGoalStates(s0, s1)
        name, simplify = KINDS[self.kind]
        if name == "BITstar":
            # path length, wrapped: OMPL's direct informed sampler for path length rejects
            # compound spaces, the wrapper falls back to its generic rejection sampler
            obj = ob.MultiOptimizationObjective(si)
            obj.addObjective(ob.PathLengthOptimizationObjective(si), 1.0)
            self._obj = obj
            ss.setOptimizationObjective(obj)
        ss.setPlanner(getattr(og, name)(si))
        self.n_state_checks = self.n_motion_checks = 0
        c0, t0 = time.process_time(), time.perf_counter()
        status = ss.solve(self.time_limit_s)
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
            length = float(p.length())
            p.interpolate(max(n_out, int(math.ceil(length / DENSE_STEP_M)) + 1))
            path = np.array([to_q(p.getState(k)) for k in range(p.getStateCount())])
            path[:, 2] = np.unwrap(path[:, 2])
            path[:, 2] += 2 * math.pi * round((q0[2] - path[0, 2]) / (2 * math.pi))  # on the start's heading branch
            path[0] = q0  # bit-exact start (OMPL wraps the heading into [-pi, pi))
        cpu = time.process_time() - c0
        return {"status": str(status), "exact": exact, "plan_s": t_plan, "simplify_s": t_simp, "time_s": t_plan + t_simp,
                "cpu_s": cpu, "states_raw": n_raw, "states_out": n_out, "path": path,
                "state_checks": self.n_state_checks, "motion_checks": self.n_motion_checks}  # fmt: skip
