"""A trust-region Newton method for small bound-constrained problems (the whole-body IK).

Why not IPOPT: the IK has 9 variables and box bounds only. IPOPT spends about 0.28 ms of its
own per iteration on it (barrier, filter line search, sparse linear algebra for a 9 x 9
system), as much as evaluating the compiled objective, gradient and Hessian. Here one
iteration is one call of a compiled ``fgh(x, p) -> (f, grad, Hessian, *aux)`` and usually
one of ``f(x, p)``, with a 9 x 9 eigen-decomposition between: 0.25 ms per iteration in C
against IPOPT's 0.56 (``benchmarks/profile_tasks.py``).

The method (Nocedal & Wright, ch. 4 and 16.7, in its simplest form):

* the model Hessian is the exact one with its eigenvalues replaced by their absolute values
  (at least ``eig_floor``): a descent direction where the penalties make it indefinite;
* the step solves ``(|H| + lam I) d = -g`` on the free variables (those not at a bound the
  gradient pushes against) and is projected onto the box;
* it is accepted when the actual decrease is at least ``1e-4`` of the model's; ``lam`` grows
  10x (to at least 1e-6) after a rejected step and shrinks 3x after a very good one (Levenberg-Marquardt);
* it stops at ``max_iter`` Hessians, a projected gradient below ``gtol``, no progress, (with
  ``slow_window`` w) when f fell by less than ``slow_rtol * |f|`` over the last w iterations,
  or when ``stop(x, aux, it)`` says the iterate is good enough (the IK's acceptance test).
  With a ``gate = (le, ge, recheck)``, ``stop`` is asked only where ``aux[0] <= le`` and
  ``aux[1] >= ge`` (the cheap part of the test, computed with f), at most every ``recheck``
  iterations, and at the last one.

``BoxNewton`` is the loop in numpy, the reference; ``CompiledNewton`` is the same loop in C
(``box_newton.c``), compiled into the library of the functions it calls: a Python loop
spent about as much per iteration on its own work as on the compiled functions.
"""

from __future__ import annotations

import ctypes
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

_SRC = Path(__file__).with_name("box_newton.c")


@dataclass
class NewtonResult:
    x: np.ndarray
    f: float
    aux: list[np.ndarray]  # fgh's further outputs at x
    iterations: int  # Hessians evaluated
    f_evals: int  # trial points evaluated (rejected steps included)
    status: str  # "stopped" (stop() said so), "converged", "stalled", "max_iter", "slow"


Gate = tuple[float, float, int]  # (aux[0] at most, aux[1] at least, iterations between two asks)


class BoxNewton:
    def __init__(self, fgh: Callable, f: Callable, n: int, max_iter: int, gtol: float = 1e-8,
                 lam0: float = 1e-3, eig_floor: float = 1e-8, slow_window: int = 0, slow_rtol: float = 0.0,
                 gate: Gate | None = None) -> None:  # fmt: skip
        """``fgh(x, p) -> [f, grad, H (n*n, column-major), *aux]`` and ``f(x, p) -> [f]``:
        arrays that may be overwritten by the next call (``CompiledFunction``)."""
        self.fgh, self.f, self.n = fgh, f, int(n)
        self.max_iter, self.gtol, self.lam0, self.eig_floor = int(max_iter), float(gtol), float(lam0), float(eig_floor)
        self.slow_window, self.slow_rtol = int(slow_window), float(slow_rtol)
        self.gate = gate

    def solve(self, x0: np.ndarray, p: np.ndarray, lb: np.ndarray, ub: np.ndarray,
              stop: Callable[[np.ndarray, list[np.ndarray], int], bool] | None = None) -> NewtonResult:  # fmt: skip
        """Minimize from ``x0`` (clipped into the box). ``stop(x, aux, iteration)`` is asked at
        every iterate, ``x0`` included, or where the gate lets it (see the module docstring)."""
        n = self.n
        p = np.ascontiguousarray(p, dtype=float)
        x = np.clip(np.asarray(x0, dtype=float), lb, ub)
        lam, it, nf, status, stalled = self.lam0, 0, 0, "max_iter", False
        hist: list[float] = []
        last = -self.gate[2] if self.gate else 0
        while True:
            out = self.fgh(x, p)
            f, g = float(out[0][0]), out[1].copy()
            hist.append(f)
            aux = [a.copy() for a in out[3:]]
            if stop is not None and self._gate_open(aux, it, last):
                if self.gate:
                    last = it
                if stop(x, aux, it):
                    status = "stopped"
                    break
            if stalled:
                status = "stalled"
                break
            if it >= self.max_iter:
                break
            w = self.slow_window
            if w and it >= 2 * w and hist[-1 - w] - f < self.slow_rtol * abs(f):
                status = "slow"  # less than slow_rtol decrease over the last w iterations
                break
            H = out[2].reshape(n, n)  # symmetric: column-major = row-major
            it += 1
            free = ~(((x <= lb) & (g > 0)) | ((x >= ub) & (g < 0)))
            gf = g[free]
            if not gf.size or float(np.abs(gf).max()) < self.gtol:
                status = "converged"
                break
            Hf = H if free.all() else H[np.ix_(free, free)]
            e, V = np.linalg.eigh(Hf)
            e = np.maximum(np.abs(e), self.eig_floor)
            Vg = V.T @ gf
            step = None
            while lam < 1e10:
                d = np.zeros(n)
                d[free] = -(V @ (Vg / (e + lam)))
                xn = np.clip(x + d, lb, ub)
                s = xn - x
                pred = -(g @ s + 0.5 * (s @ H @ s))
                fn = float(self.f(xn, p)[0][0])
                nf += 1
                if pred > 0 and f - fn >= 1e-4 * pred:
                    step = (xn, fn, (f - fn) / pred)
                    break
                lam = max(10.0 * lam, 1e-6)
            if step is None:  # no decrease at any damping: x (and its f, aux) is the answer
                status = "stalled"
                break
            x, f_new, rho = step
            lam = max(lam / 3.0 if rho > 0.75 else (lam * 2.0 if rho < 0.25 else lam), 1e-9)
            stalled = f - f_new <= 1e-12 * (1.0 + abs(f))  # stop after evaluating the new x
        return NewtonResult(x, f, aux, it, nf, status)

    def _gate_open(self, aux, it: int, last: int) -> bool:
        if self.gate is None:
            return True
        le, ge, recheck = self.gate
        return aux[0][0] <= le and aux[1][0] >= ge and (it - last >= recheck or it >= self.max_iter)


class CompiledNewton(BoxNewton):
    """``BoxNewton.solve`` with the loop in C (``box_newton.c``), calling ``fgh`` and ``f``
    inside the library; ``stop`` is asked from Python where the gate lets it, then the loop
    goes on from the same iterate. Needs the library that ``source()`` was compiled into."""

    STATUS = {1: "converged", 2: "stalled", 3: "max_iter", 4: "slow"}
    #: fgh's auxiliary outputs after (f, grad, H): two scalars, the ones the gate reads
    N_AUX = 2

    @staticmethod
    def source(fgh_name: str, f_name: str, n: int) -> str:
        """The loop's C source for these functions (``fgh`` with N_AUX scalar auxiliary outputs)."""
        s = _SRC.read_text()
        for k, v in {"@FGH@": fgh_name, "@F@": f_name, "@N@": str(int(n)), "@NAUX@": str(CompiledNewton.N_AUX)}.items():
            s = s.replace(k, v)
        return s

    def __init__(self, lib: ctypes.CDLL, fgh_name: str, n: int, max_iter: int, **kw) -> None:
        super().__init__(None, None, n, max_iter, **kw)
        self._c = getattr(lib, f"rlmm_newton_{fgh_name}")
        self._c.argtypes = [ctypes.c_void_p] * 7 + [ctypes.c_int]
        self._c.restype = ctypes.c_int
        le, ge, recheck = self.gate if self.gate else (-np.inf, np.inf, 1)
        self._opts = np.array([self.max_iter, self.gtol, self.lam0, self.eig_floor, self.slow_window, self.slow_rtol,
                               le, ge, recheck], float)  # fmt: skip

    def solve(self, x0, p, lb, ub, stop=None) -> NewtonResult:
        p = np.ascontiguousarray(p, dtype=float)
        lb, ub = np.ascontiguousarray(lb, dtype=float), np.ascontiguousarray(ub, dtype=float)
        x = np.array(x0, dtype=float)  # a copy: the loop writes the iterate into it
        if x.shape != (self.n,) or p.ndim != 1 or lb.shape != (self.n,) or ub.shape != (self.n,):
            raise ValueError(f"CompiledNewton: x0, lb, ub must have {self.n} values")
        opts = self._opts if stop is not None else np.concatenate([self._opts[:6], [-np.inf, np.inf, 1]])
        state = np.zeros(5 + self.max_iter + 1)
        out = np.zeros(1 + self.N_AUX)
        ptrs = [a.ctypes.data for a in (x, p, lb, ub, opts, state, out)]
        resume = 0
        while True:
            code = self._c(*ptrs, resume)
            if code < 0:
                raise RuntimeError("CompiledNewton: a function evaluation failed")
            aux = [out[1 + k : 2 + k].copy() for k in range(self.N_AUX)]
            if code == 0:  # paused where the gate is open: the caller's test decides
                if stop(x.copy(), aux, int(state[1])):
                    return NewtonResult(x, float(out[0]), aux, int(state[1]), int(state[2]), "stopped")
                resume = 1
                continue
            return NewtonResult(x, float(out[0]), aux, int(state[1]), int(state[2]), self.STATUS[code])
