"""Execute a chunk: time-parameterize it, track it with the MPC, return what was executed.

``ChunkTracker(robot).execute(chunk)`` is the one executor that every evaluation uses
(``training evaluate``, the expert-chunk check, the post-training curves). The executed
trajectory is the plant's state at the control rate, from the chunk's first waypoint (at
rest) until the robot has settled on the last one or ``settle_s`` after the reference ended;
``planner.quality.evaluate_trajectory`` then scores it like any other trajectory.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from planner.control.limits import ControlLimits
from planner.control.mpc import NZ, MPCSettings, TrackingMPC
from planner.control.timing import TimedChunk, time_parameterize
from planner.robot.model import RobotModel

SETTLE_S = 2.0  # time allowed after the reference ends for the robot to come to rest on it
SETTLED_POS_M, SETTLED_ANGLE_RAD, SETTLED_RATE = 2e-3, 5e-3, 5e-3


@dataclass(frozen=True)
class Execution:
    """What the controller executed: ``q`` [T, 9] world configurations at times ``t`` [T] (s),
    the reference at the same times ``q_ref`` [T, 9], the rates ``rates`` [T, 8]
    (v, omega, qd1..6) and the applied inputs ``inputs`` [T-1, 8] (a, alpha, qdd1..6)."""

    t: np.ndarray
    q: np.ndarray
    q_ref: np.ndarray
    rates: np.ndarray
    inputs: np.ndarray
    reference_duration_s: float
    settled: bool
    cpu_s: float

    @property
    def duration_s(self) -> float:
        return float(self.t[-1])

    def tracking_errors(self) -> dict[str, float]:
        """Mean and max base position error (m) and max-over-joints arm error (rad)."""
        pos = np.linalg.norm(self.q[:, :2] - self.q_ref[:, :2], axis=1)
        joint = np.abs(self.q[:, 3:] - self.q_ref[:, 3:]).max(axis=1)
        return {"track_pos_mean_m": float(pos.mean()), "track_pos_max_m": float(pos.max()),
                "track_joint_mean_rad": float(joint.mean()), "track_joint_max_rad": float(joint.max())}


def _ref_states(timed: TimedChunk, times: np.ndarray, lim: ControlLimits) -> tuple[np.ndarray, np.ndarray]:
    q, r = timed.sample(times)
    q[:, 3:] = np.clip(q[:, 3:], lim.q_lower, lim.q_upper)
    return np.concatenate([q[:, :3], r[:, :2], q[:, 3:], r[:, 2:]], axis=1), q


class ChunkTracker:
    """The tracking controller for one robot (the QP is built once, ~0.3 s)."""

    def __init__(self, robot: RobotModel, settings: MPCSettings | None = None, settle_s: float = SETTLE_S) -> None:
        self.limits = ControlLimits.from_robot(robot)
        self.mpc = TrackingMPC(self.limits, settings)
        self.settle_s = settle_s

    @property
    def settings(self) -> MPCSettings:
        return self.mpc.cfg

    def execute(self, chunk: np.ndarray) -> Execution:
        """Track ``chunk`` [H, 9] (world) from rest at its first waypoint."""
        c0 = time.process_time()
        lim, mpc, dt, N = self.limits, self.mpc, self.mpc.dt, self.mpc.N
        timed = time_parameterize(chunk, lim)
        z = np.zeros(NZ)
        z[:3], z[5:11] = timed.q[0, :3], np.clip(timed.q[0, 3:], lim.q_lower, lim.q_upper)
        mpc.reset()
        zs, us, refs = [z], [], [timed.q[0]]
        end = timed.q[-1].copy()
        end[3:] = np.clip(end[3:], lim.q_lower, lim.q_upper)
        n_max = int(np.ceil((timed.duration + self.settle_s) / dt))
        settled = False
        for n in range(n_max):
            t = n * dt
            ref, _ = _ref_states(timed, t + dt * np.arange(1, N + 1), lim)
            u = mpc.step(z, ref)
            z = mpc.plant(z, u)
            zs.append(z)
            us.append(u)
            refs.append(_ref_states(timed, np.array([t + dt]), lim)[1][0])
            if t + dt >= timed.duration and self._settled(z, end):
                settled = True
                break
        Z = np.array(zs)
        q = np.concatenate([Z[:, :3], Z[:, 5:11]], axis=1)
        rates = np.concatenate([Z[:, 3:5], Z[:, 11:17]], axis=1)
        return Execution(dt * np.arange(len(Z)), q, np.array(refs), rates, np.array(us).reshape(-1, 8),
                         timed.duration, settled, time.process_time() - c0)

    @staticmethod
    def _settled(z: np.ndarray, end: np.ndarray) -> bool:
        return bool(np.linalg.norm(z[:2] - end[:2]) < SETTLED_POS_M and abs(z[2] - end[2]) < SETTLED_ANGLE_RAD
                    and np.all(np.abs(z[5:11] - end[3:]) < SETTLED_ANGLE_RAD)
                    and np.all(np.abs(np.r_[z[3:5], z[11:17]]) < SETTLED_RATE))
