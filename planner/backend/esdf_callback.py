"""The ESDF as an external CasADi function whose grid can be swapped between solves.

Why a callback: the NLP is built once per robot and reused across scenes and tasks. A
parametric interpolant would make the ESDF grid an NLP parameter (about 1.8 M values for
a 10 x 10 x 2.2 m window), which CasADi's ``map`` cannot vectorize without copying the
grid per evaluation (it fails with ``bad_alloc``). An external function evaluated by the
same numpy trilinear interpolation as the rewards and labels (``ESDF.query_grad``) costs
one vectorized call per NLP evaluation, and swapping scenes is an attribute assignment.

Shapes: input ``P`` is ``3 x n`` (sphere centres as columns), output is ``1 x n``.
"""

from __future__ import annotations

import casadi as ca
import numpy as np


class ESDFHolder:
    """The ESDF the callbacks read; set ``holder.esdf`` before each solve."""

    def __init__(self) -> None:
        self.esdf = None

    def require(self):
        if self.esdf is None:
            raise RuntimeError("no ESDF set on the planner (call set_scene first)")
        return self.esdf


class _ESDFJacobian(ca.Callback):
    def __init__(self, name: str, n: int, holder: ESDFHolder, opts: dict) -> None:
        ca.Callback.__init__(self)
        self.n, self.holder = n, holder
        rows = np.repeat(np.arange(n), 3)
        cols = np.arange(3 * n)
        self._sp = ca.Sparsity.triplet(n, 3 * n, rows.tolist(), cols.tolist())
        self.construct(name, opts)

    def get_n_in(self) -> int:
        return 2  # P, nominal output

    def get_n_out(self) -> int:
        return 1

    def get_sparsity_in(self, i):
        return ca.Sparsity.dense(3, self.n) if i == 0 else ca.Sparsity.dense(1, self.n)

    def get_sparsity_out(self, i):
        return self._sp

    def eval(self, arg):
        P = np.asarray(arg[0]).reshape(3, self.n, order="F")
        _, g = self.holder.require().query_grad(P.T)
        # nonzeros in column-major order: column 3i+k holds d d_i / d P[k, i]
        return [ca.DM(self._sp, g.reshape(-1))]


class ESDFCallback(ca.Callback):
    """``d = esdf(P)`` for ``P`` of shape 3 x n, with an exact (trilinear) sparse Jacobian."""

    def __init__(self, name: str, n: int, holder: ESDFHolder, opts: dict | None = None) -> None:
        ca.Callback.__init__(self)
        self.n, self.holder = n, holder
        self._jac = None
        self.construct(name, {"enable_fd": False, **(opts or {})})

    def get_n_in(self) -> int:
        return 1

    def get_n_out(self) -> int:
        return 1

    def get_sparsity_in(self, i):
        return ca.Sparsity.dense(3, self.n)

    def get_sparsity_out(self, i):
        return ca.Sparsity.dense(1, self.n)

    def eval(self, arg):
        P = np.asarray(arg[0]).reshape(3, self.n, order="F")
        d = self.holder.require().query(P.T)
        return [ca.DM(d.reshape(1, -1))]

    def has_jacobian(self) -> bool:
        return True

    def get_jacobian(self, name, inames, onames, opts):
        self._jac = _ESDFJacobian(name, self.n, self.holder, opts)
        return self._jac
