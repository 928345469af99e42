"""A per-task time budget that native code cannot ignore: checked between stages, no signals.

Why not ``SIGALRM``: a signal handler that raises runs wherever the interpreter happens to
be. Inside IPOPT (CasADi turns it into ``KeyboardInterruptException`` and abandons the
solve) or inside fcl's distance callback (which ignores it and prints ``Exception ignored
in: 'fcl.fcl.DistanceCallBack'`` with a traceback) it either corrupts the stage or leaks
into the user's terminal; and a timer that fires under load changes which candidates
succeed, so rows would depend on machine load.

Here the budget is a deadline the caller opens (``with deadline(s): ...``) and the planner
*checks* at the seams of its own work: each task-sampling attempt, after the IK, after the
front end, after the back end (``check``). IPOPT bounds itself with its own
``max_cpu_time`` option and a ``max_wall_time`` that follows the open budget's length
(``total``, ``backend/nlp.py``), so a retry with a larger budget is not stopped at the same
wall-time cap again. So a stage is never cut
in the middle; an over-budget task stops at the next seam with ``DeadlineExceeded``.

What *decides* rows are the deterministic caps (IPOPT iterations, A* expansions, IK
iterations and seeds, task attempts); this budget is a safety net whose firing the
generator counts and retries with a larger budget (``datagen/generate/worker.py``), so a
loaded machine costs time, not different rows.
"""

from __future__ import annotations

import threading
import time
from contextlib import contextmanager
from typing import Iterator

_STATE = threading.local()


class DeadlineExceeded(BaseException):
    """The task ran past its budget (a BaseException: the planner's ``except Exception``
    guards, which turn planner bugs into a status, must not swallow it)."""

    def __init__(self, stage: str, budget_s: float) -> None:
        super().__init__(f"task exceeded its {budget_s:.0f} s budget (at {stage})")
        self.stage, self.budget_s = stage, budget_s


@contextmanager
def deadline(seconds: float | None) -> Iterator[None]:
    """Open a budget of ``seconds`` (None: unlimited) for the calling thread."""
    old = getattr(_STATE, "d", None)
    _STATE.d = None if seconds is None else (time.monotonic() + float(seconds), float(seconds))
    try:
        yield
    finally:
        _STATE.d = old


def remaining() -> float | None:
    """Seconds left in the open budget (None: no budget open)."""
    d = getattr(_STATE, "d", None)
    return None if d is None else d[0] - time.monotonic()


def total() -> float | None:
    """The open budget's full length in seconds (None: no budget open): the generator's
    retries open 1x, 2x, 4x budgets, and IPOPT's wall-time cap follows this length
    (``backend/nlp.py``), so a retry on a loaded machine is not cut at the first cap again."""
    d = getattr(_STATE, "d", None)
    return None if d is None else d[1]


def check(stage: str) -> None:
    """Raise ``DeadlineExceeded`` if the open budget is spent (a no-op without one)."""
    d = getattr(_STATE, "d", None)
    if d is not None and time.monotonic() > d[0]:
        raise DeadlineExceeded(stage, d[1])


#: IPOPT return statuses that mean a time limit, not the problem, stopped the solve
TIME_LIMIT_STATUSES = ("Maximum_CpuTime_Exceeded", "Maximum_WallTime_Exceeded")
