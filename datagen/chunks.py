"""Action chunks: a planned trajectory resampled to H = 50 whole-body waypoints (Appendix C).

The paper samples the H waypoints "uniformly along the base path according to arc length
and synchronously interpolate[s] the six manipulator joint trajectories at the
corresponding points". Here:

1. headings of the dense trajectory are unwrapped once (2 pi multiples added where a
   step jumps), so a chunk never jumps by 2 pi and its first heading is the start's;
2. the path parameter is the cumulative planar base arc length ``s``;
3. the H targets ``u_k`` are uniform in ``[0, s_end]``; every column (x, y, theta and the
   six arm joints) is interpolated linearly at the same fractional dense index, which is
   what "synchronously" means: the arm is where it was when the base was there;
4. the first waypoint is set to the start configuration and the last to the trajectory's
   end, exactly (float64), so interpolation round-off cannot move them;
5. where the base reverses (a cusp), the nearest target moves onto the cusp
   (``snap_to_cusps``), so no chunk segment drives forward and back in one chord.

When the base barely moves (``s_end`` below ``min_base_path_m``, e.g. a task reached by
the arm alone, or a turn on the spot) base arc length cannot order the waypoints, so the
chunk falls back to a whole-body path parameter (``resample_mode = "whole_body"``):

    d sigma = |d(x, y)| + W_HEADING |d theta| + W_ARM * sum_j |d q_j|

``W_HEADING = 0.45 m/rad`` is the base's circumscribed radius (how far a footprint corner
moves per radian of heading), ``W_ARM = 0.3 m/rad`` a typical Z1 lever arm (how far the
gripper moves per radian of one joint): both turn angles into the metres a point of the
robot travels, so no part of the motion dominates by its units.

Where the base stands still in the middle of a moving trajectory (a turn on the spot
between two drives) the base arc length is flat; there the parameter gets a 1e-9 share of
the whole-body increment so it stays strictly increasing and the heading change is
placed between the two waypoints around that spot (the curvature reward then sees the
turn, as it must).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

H_DEFAULT = 50
W_HEADING_M_PER_RAD = 0.45  # base circumscribed radius (0.685 x 0.57 m footprint)
W_ARM_M_PER_RAD = 0.3  # typical Z1 lever arm from a joint to the gripper
MIN_BASE_PATH_M = 0.05  # below this the base "barely moves": whole-body fallback
_TIE_BREAK = 1e-9  # share of the whole-body increment mixed into flat base arc length

MODES = ("base_arclength", "whole_body")


@dataclass(frozen=True)
class Chunk:
    """One resampled chunk: ``q`` [H, 9] float64 (world), how it was parameterized, and the
    path lengths of the dense trajectory it came from."""

    q: np.ndarray  # [H, 9]
    mode: str  # base_arclength | whole_body
    base_path_m: float  # planar base arc length of the dense trajectory
    whole_body_path: float  # sigma_end of the dense trajectory (m-equivalent)


def unwrap_headings(q: np.ndarray) -> np.ndarray:
    """``q`` [M, 9] with theta made continuous from ``q[0, 2]``: each heading moves by the
    multiple of 2 pi that removes a jump (``np.unwrap``), so headings that need no
    correction, the first among them, keep their exact values."""
    q = np.array(q, dtype=np.float64, copy=True)
    q[:, 2] = np.unwrap(q[:, 2])
    return q


def whole_body_increments(q: np.ndarray) -> np.ndarray:
    """Per-step whole-body path increments ``d sigma`` [M-1] of ``q`` [M, 9] (see module doc)."""
    dq = np.diff(q, axis=0)
    return (np.hypot(dq[:, 0], dq[:, 1]) + W_HEADING_M_PER_RAD * np.abs(dq[:, 2])
            + W_ARM_M_PER_RAD * np.abs(dq[:, 3:]).sum(axis=1))


def resample(dense_q: np.ndarray, horizon: int = H_DEFAULT, start_q: np.ndarray | None = None,
             min_base_path_m: float = MIN_BASE_PATH_M) -> Chunk:
    """Resample a dense trajectory ``[M, 9]`` to ``[horizon, 9]`` (module docstring).

    ``start_q`` (default ``dense_q[0]``) is the exact first waypoint; the trajectory must
    start there up to 1e-6 (a planner that moved its first knot is a bug, reported)."""
    q = np.asarray(dense_q, dtype=np.float64)
    if q.ndim != 2 or q.shape[1] != 9 or len(q) < 2:
        raise ValueError(f"dense trajectory must be [M >= 2, 9], got {q.shape}")
    if not np.isfinite(q).all():
        raise ValueError("dense trajectory contains NaN or infinite values")
    if horizon < 2:
        raise ValueError(f"horizon must be >= 2, got {horizon}")
    start = q[0] if start_q is None else np.asarray(start_q, dtype=np.float64)
    if np.abs(q[0] - start).max() > 1e-6:
        raise ValueError(f"dense trajectory starts {np.abs(q[0] - start).max():.2e} away from start_q")
    q = q.copy()
    q[0] = start
    q = unwrap_headings(q)
    ds_base = np.hypot(*np.diff(q[:, :2], axis=0).T)
    ds_body = whole_body_increments(q)
    base_len, body_len = float(ds_base.sum()), float(ds_body.sum())
    if base_len >= min_base_path_m:
        mode, inc = "base_arclength", ds_base + _TIE_BREAK * ds_body
    else:
        mode, inc = "whole_body", ds_body
    s = np.concatenate([[0.0], np.cumsum(inc)])
    if s[-1] <= 0.0:  # nothing moves at all: every waypoint is the start
        out = np.repeat(start[None], horizon, axis=0)
        return Chunk(out, mode, base_len, body_len)
    # steps that do not advance s (exact standstill) carry no motion: drop them so
    # np.interp sees a strictly increasing parameter
    keep = np.concatenate([[True], inc > 0])
    s, qk = s[keep], q[keep]
    u = np.linspace(0.0, s[-1], horizon)
    if mode == "base_arclength":
        u = snap_to_cusps(u, s, qk)
    out = np.column_stack([np.interp(u, s, qk[:, j]) for j in range(9)])
    out[0] = start
    out[-1] = q[-1]
    return Chunk(out, mode, base_len, body_len)


def cusp_indices(q: np.ndarray, eps_m: float = 1e-6) -> np.ndarray:
    """Dense indices where the base reverses (a cusp): the vertex before the first step
    whose forward speed ``dx cos(theta) + dy sin(theta)`` has the other sign."""
    d = np.diff(q[:, :2], axis=0)
    v = d[:, 0] * np.cos(q[:-1, 2]) + d[:, 1] * np.sin(q[:-1, 2])
    moving = np.flatnonzero(np.abs(v) > eps_m)
    flips = moving[1:][np.sign(v[moving[1:]]) != np.sign(v[moving[:-1]])]
    return flips


def snap_to_cusps(u: np.ndarray, s: np.ndarray, q: np.ndarray) -> np.ndarray:
    """The targets ``u`` with the nearest interior one moved onto each cusp's parameter.

    Why: a chunk segment that spans a cusp replaces "drive forward, then back" by one
    chord, a sideways (slip) and sharply turning step that the base cannot drive and the
    labeller rightly calls a curvature / slip defect; on 30 benchmark tasks 4 of the
    expert's plans that were defect-free when dense failed only so (BENCHMARKS.md, issue
    18). With a waypoint on the cusp each segment keeps one drive direction. The shift is
    at most half a spacing, so ``u`` stays strictly increasing; the other targets keep
    their uniform spacing."""
    u = u.copy()
    used = {0, len(u) - 1}
    for i in cusp_indices(q):
        k = int(np.argmin(np.abs(u - s[i])))
        if k in used:  # two cusps within one spacing (or at an end): the first one wins
            continue
        used.add(k)
        u[k] = s[i]
    return u


def arclength_profile(chunk_q: np.ndarray) -> np.ndarray:
    """Planar base step lengths [H-1] of a chunk (uniform for ``base_arclength`` chunks)."""
    return np.hypot(*np.diff(np.asarray(chunk_q, dtype=np.float64)[:, :2], axis=0).T)
