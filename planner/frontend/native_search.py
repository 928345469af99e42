"""The hybrid A* search loop compiled from ``hybrid_astar.c``, called through ctypes.

The library is built once per source version with the planner's compiler set-up
(``planner.backend.native``: cached under ``RLMM_CACHE_DIR``, written atomically, one
compile however many workers start at once); it is a few kB and compiles in about a second.
Without a C compiler ``available()`` is False and ``hybrid_astar`` runs its Python loop.
"""

from __future__ import annotations

import ctypes
import logging
import math
from pathlib import Path

import numpy as np

from planner.backend import native

log = logging.getLogger(__name__)

_SRC = Path(__file__).with_name("hybrid_astar.c")
_LIB: ctypes.CDLL | None = None
_FAILED: str | None = None
_REASONS = {0: "ok", 1: "budget", 2: "no_path"}

_D = ctypes.POINTER(ctypes.c_double)
_L = ctypes.c_long
_ARGTYPES = [
    _D, _L, _L, ctypes.c_double, ctypes.c_double, ctypes.c_double,  # field
    _D, _D, _L, ctypes.c_double, ctypes.c_double,  # footprint
    _D, _D, _D,  # heuristic, start, goal
    _D, _D, _D, _L, _L, _D, ctypes.POINTER(ctypes.c_int),  # primitives
    _D, ctypes.POINTER(ctypes.c_long),  # parameters
    _D, _L, _D, _L, ctypes.POINTER(ctypes.c_long),  # outputs
]  # fmt: skip


def _library() -> ctypes.CDLL:
    global _LIB
    if _LIB is None:
        path = native.compile_library([_SRC], "hybrid_astar")
        lib = ctypes.CDLL(str(path))
        lib.rlmm_hybrid_astar.argtypes = _ARGTYPES
        lib.rlmm_hybrid_astar.restype = ctypes.c_int
        _LIB = lib
    return _LIB


def available() -> bool:
    """True when the compiled search loads (compiling it on first use)."""
    global _FAILED
    if _FAILED is None and _LIB is None:
        try:
            _library()
        except native.NativeUnavailable as e:
            _FAILED = str(e)
            log.warning("compiled hybrid A* unavailable (%s); using the Python search loop", e)
    return _LIB is not None


def _ptr(a: np.ndarray, ctype=ctypes.c_double):
    return a.ctypes.data_as(ctypes.POINTER(ctype))


def search(field, footprint, H, start, goal, prims, *, xy_tol: float, heading_tol: float, max_expansions: int,
           heading_bins: int, heuristic_weight: float, switch_penalty: float, shot_every: int, shot_step: float,
           reverse_penalty: float, kappa_max: float) -> tuple:  # fmt: skip
    """``hybrid_astar._search_python``'s contract, in C."""
    from .hybrid_astar import SHOT_MARGIN_M, SHOT_NEAR_GOAL_M, SHOT_RANGE_M, heuristic_at

    lib = _library()
    dist = np.ascontiguousarray(field.dist, dtype=np.float64)
    Hc = np.ascontiguousarray(H, dtype=np.float64)
    off = np.ascontiguousarray(footprint.offsets, dtype=np.float64)
    o0, o1 = np.ascontiguousarray(off[:, 0]), np.ascontiguousarray(off[:, 1])
    start = np.ascontiguousarray(start, dtype=np.float64)
    goal = np.ascontiguousarray(goal, dtype=np.float64)
    LX, LY, LT = (np.ascontiguousarray(a, dtype=np.float64) for a in (prims.LX, prims.LY, prims.LT))
    costs = np.ascontiguousarray(prims.costs, dtype=np.float64)
    pdir = np.ascontiguousarray(prims.direction, dtype=np.int32)
    n_prims, n_sub = LX.shape
    dpar = np.array([xy_tol, heading_tol, heuristic_weight, switch_penalty, reverse_penalty, kappa_max, shot_step,
                     SHOT_RANGE_M, SHOT_MARGIN_M, SHOT_NEAR_GOAL_M, field.gradient_bound], dtype=np.float64)  # fmt: skip
    ipar = np.array([heading_bins, shot_every, max_expansions], dtype=np.int64)
    # a node chain visits each expanded node once (its ancestors were all expanded); a
    # Dubins tail is no longer than the first shot's budget (or the longest Dubins word)
    chain = np.empty((max_expansions + 2, 3))
    h0 = heuristic_at(field, Hc, start[0], start[1])
    r = 1.0 / kappa_max
    budget = (max(h0, SHOT_RANGE_M) + math.pi * r + 0.5) * max(reverse_penalty, 1.0)
    if not math.isfinite(budget):
        budget = float(np.hypot(*(goal[:2] - start[:2]))) + 8 * math.pi * r
    tail = np.empty((int(math.ceil(budget / shot_step)) + 8, 3))
    out = np.zeros(5, dtype=np.int64)
    rc = lib.rlmm_hybrid_astar(
        _ptr(dist), dist.shape[0], dist.shape[1], float(field.origin[0]), float(field.origin[1]), float(field.resolution),
        _ptr(o0), _ptr(o1), len(o0), float(footprint.required), float(footprint.reach),
        _ptr(Hc), _ptr(start), _ptr(goal),
        _ptr(LX), _ptr(LY), _ptr(LT), n_prims, n_sub, _ptr(costs), _ptr(pdir, ctypes.c_int),
        _ptr(dpar), _ptr(ipar, ctypes.c_long),
        _ptr(chain), len(chain), _ptr(tail), len(tail), _ptr(out, ctypes.c_long),
    )  # fmt: skip
    if rc < 0:
        raise MemoryError("hybrid A*: out of memory") if rc == -1 else RuntimeError("hybrid A*: an output buffer was too small")
    expansions = int(out[0])
    if rc != 0:
        return _REASONS[rc], expansions, None, 0, None
    t = tail[: out[3]].copy() if out[3] > 0 else None
    return "ok", expansions, chain[: out[1]].copy(), int(out[2]), t

