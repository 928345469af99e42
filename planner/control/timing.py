"""Time parameterization of a waypoint chunk under the controller's limits.

A chunk ``[H, 9]`` is a geometric path: between waypoints the base follows the unicycle arc
the planner optimizes (``TrajectoryNLP.base_controls``: signed arc length ``s``, heading
change ``dtheta``) and the arm moves linearly. Each segment gets one duration, so every
coordinate moves at a constant rate inside it: ``rate = [s, dtheta, dq1..dq6] / T_i``.

The path parameter ``sigma`` is time at full speed: per segment ``dsigma_i = max_j
|delta_ij| / vmax_j``, so a path speed ``sigma' <= 1`` keeps every coordinate within its speed
limit. Path speeds at the knots then follow the classic forward-backward pass of time-optimal
parameterization (TOPP) for a piecewise-linear path:

1. ``sigma' = 0`` at both ends (the chunk starts and ends at rest);
2. at an inner knot the coordinates' rates jump by ``sigma' |d_i - d_{i-1}|`` (a corner of the
   path); the MPC absorbs it over the half-segments around the knot, which caps
   ``sigma'^2 <= a_j (dsigma_{i-1} + dsigma_i) / (2 |d_ij - d_{i-1,j}|)``;
3. inside segment ``i`` the path acceleration is at most ``min_j a_j / |d_ij|``; a forward and a
   backward pass bound each knot speed by what the neighbours can reach;
4. a segment's duration is its length over the mean of its two knot speeds, and inside it
   the path speed changes linearly in time, so the reference starts and stops smoothly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner.control.limits import ControlLimits
from rlmm_core.geometry import arc_controls, arc_poses

MIN_SEGMENT_S = 1e-3  # a segment that does not move still takes a millisecond
#: The reference uses this share of each speed and acceleration limit: a reference at a limit
#: leaves the controller no authority to catch up (a chunk timed at 1.0 of v_max lagged by
#: 1.7 cm on average and 2.7 cm at most behind it; docs/DECISIONS.md).
SPEED_SHARE, ACCEL_SHARE = 0.85, 0.7


@dataclass(frozen=True)
class TimedChunk:
    """A chunk with knot times: ``q`` [H, 9] (headings unwrapped), ``t`` [H] (s, ``t[0] = 0``),
    per-segment base arc ``s`` [H-1] (signed, m) and heading change ``dth`` [H-1] (rad), the
    path length ``dsig`` [H-1] (s at full speed) and the path speed at each knot ``sd`` [H];
    inside a segment the path speed changes linearly in time from one knot's to the next's."""

    q: np.ndarray
    t: np.ndarray
    s: np.ndarray
    dth: np.ndarray
    dsig: np.ndarray
    sd: np.ndarray

    @property
    def duration(self) -> float:
        return float(self.t[-1])

    def _delta(self) -> np.ndarray:
        return np.concatenate([self.s[:, None], self.dth[:, None], np.diff(self.q[:, 3:], axis=0)], axis=1)

    def sample(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Reference at ``times`` [T]: (configuration [T, 9] on the arcs, rates [T, 8]: v, omega,
        qd1..qd6). Before 0 it is the start at rest, after the end the last waypoint at rest."""
        times = np.asarray(times, float)
        i = np.clip(np.searchsorted(self.t, times, side="right") - 1, 0, len(self.t) - 2)
        T = self.t[i + 1] - self.t[i]
        tau = np.clip(times - self.t[i], 0.0, T)
        a = (self.sd[i + 1] - self.sd[i]) / T  # path acceleration inside the segment
        moving = self.dsig[i] > 0
        dsig = np.where(moving, self.dsig[i], 1.0)
        u = np.where(moving, (self.sd[i] * tau + 0.5 * a * tau**2) / dsig, tau / T)
        u = np.clip(u, 0.0, 1.0)
        delta = self._delta()[i]
        rates = np.where(moving[:, None], delta / dsig[:, None] * (self.sd[i] + a * tau)[:, None], 0.0)
        q0 = self.q[i]
        out = np.empty((len(times), 9))
        out[:, :3] = arc_poses(q0[:, :3], self.s[i] * u, self.dth[i] * u)
        out[:, 3:] = q0[:, 3:] + u[:, None] * (self.q[i + 1, 3:] - q0[:, 3:])
        rest = (times < 0) | (times >= self.t[-1])
        rates[rest] = 0.0
        out[times >= self.t[-1]] = self.q[-1]
        out[times < 0] = self.q[0]
        return out, rates


def time_parameterize(chunk: np.ndarray, limits: ControlLimits, speed_share: float = SPEED_SHARE,
                      accel_share: float = ACCEL_SHARE) -> TimedChunk:
    """Knot times for ``chunk`` [H >= 2, 9] (world) that respect ``speed_share`` of
    ``limits``' speeds and ``accel_share`` of their accelerations (module docstring)."""
    q = np.array(chunk, dtype=float, copy=True)
    if q.ndim != 2 or q.shape[1] != 9 or len(q) < 2:
        raise ValueError(f"a chunk must have shape [H >= 2, 9], got {q.shape}")
    q[:, 2] = np.unwrap(q[:, 2])
    if len(q) == 2:  # one segment would start and end at rest at once: split it on its arc
        from planner.expert import dense_trajectory

        q = dense_trajectory(q, per_segment=2)
    u = arc_controls(q[:, :3])
    delta = np.concatenate([u, np.diff(q[:, 3:], axis=0)], axis=1)  # [H-1, 8] signed
    vmax, amax = speed_share * limits.rate_max, accel_share * limits.accel_max
    # path parameter sigma: seconds at full speed; d = d(coordinates)/d(sigma), |d_j| <= vmax_j
    dsig = np.max(np.abs(delta) / vmax, axis=1)  # [H-1]
    moving = dsig > 1e-12
    d = np.where(moving[:, None], delta / np.where(moving, dsig, 1.0)[:, None], 0.0)
    acc = np.min(amax / np.maximum(np.abs(d), 1e-12), axis=1)  # [H-1] max sigma'' in each segment
    # knot speed caps: 1 (full speed), 0 at both ends, and the direction change at each inner
    # knot absorbed over the half-segments around it: sdot^2 |d_i - d_{i-1}| <= a (ds_{i-1} + ds_i) / 2
    cap = np.ones(len(q))
    cap[0] = cap[-1] = 0.0
    jump = np.abs(np.diff(d, axis=0))  # [H-2, 8]
    room = (dsig[:-1] + dsig[1:]) / 2
    with np.errstate(divide="ignore"):
        cap[1:-1] = np.minimum(1.0, np.sqrt(np.min(amax * room[:, None] / np.maximum(jump, 1e-12), axis=1)))
    sd = cap.copy()
    for i in range(len(dsig)):  # forward: accelerate at most acc_i over segment i
        sd[i + 1] = min(sd[i + 1], np.sqrt(sd[i] ** 2 + 2 * acc[i] * dsig[i]))
    for i in range(len(dsig) - 1, -1, -1):  # backward: decelerate at most acc_i
        sd[i] = min(sd[i], np.sqrt(sd[i + 1] ** 2 + 2 * acc[i] * dsig[i]))
    mean = (sd[:-1] + sd[1:]) / 2
    T = np.where(moving, dsig / np.maximum(mean, 1e-12), MIN_SEGMENT_S)
    t = np.concatenate([[0.0], np.cumsum(T)])
    return TimedChunk(q, t, u[:, 0].copy(), u[:, 1].copy(), np.where(moving, dsig, 0.0), sd)
