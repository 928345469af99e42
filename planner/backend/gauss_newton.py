"""A structured Gauss-Newton Hessian of the trajectory NLP's Lagrangian, for IPOPT.

Why: with L-BFGS the median solve needs ~170 IPOPT iterations; CasADi's exact Lagrangian
Hessian of this problem generates ~90 MB of C (forward-over-reverse through the mapped
kinematics). The costs that involve the kinematics are all sums of penalties of sphere
positions, so a Gauss-Newton model of them needs only the first derivatives of the sphere
centres (the FK Jacobian, one 3S x 9 matrix per configuration) and of the ESDF:

* obstacles: ``sum_s Phi(d(p_s) - r_s)`` -> ``G^T diag(w) G`` per configuration, with
  ``G_s = grad d(p_s)^T dp_s/dq`` and ``w = collision_penalty_gn_weight`` (Phi's curvature
  along the clearance, kept positive inside obstacles where Phi is linear); a midpoint
  configuration (the mean of two knots) contributes to both knots' blocks;
* self-collision: no block (see below), its gradient is exact;
* sphere smoothness: the residual ``p_{i+1} - 2 p_i + p_{i-1}`` is linear in the sphere
  positions, so its Gauss-Newton blocks are products ``J_j^T J_k`` of knots two apart or less.

The knot-level terms (joint smoothness, curvature, regularization, arc lengths, goal) and
every constraint are small SX expressions: their Hessians are exact. The result is a
positive semi-definite model of the costs plus the exact constraint curvature, banded over
the knots, which IPOPT factors with MUMPS like any exact Hessian.
"""

from __future__ import annotations

from collections import defaultdict

import casadi as ca
import numpy as np

from planner import costs as C


#: C of the external ``gn_blocks``: the costly, mostly-zero part of the model. In SX every
#: sphere's term would be unrolled and evaluated (~3 ms per Hessian); here spheres whose
#: Gauss-Newton weight is zero (clearance beyond eps_c: almost all of them) are skipped and
#: the Jacobian products are contiguous dot products the compiler vectorizes.
_GN_C = r"""
typedef long long int casadi_int;
typedef double casadi_real;
#define EXPORT __attribute__((visibility("default")))
#define S {S}
#define NC {nc}
#define KN {kn}
#define R3 (3 * S)
/* inputs: J [3S x 9 NC] (column-major, FK Jacobians side by side), w [1 x S NC] weights,
   g [3 x S NC] ESDF gradients; outputs: obstacle blocks [9 x 9 NC], and products
   J_j^T J_(j+off) of knots j = 1..KN-1-off for off = 0, 1, 2 [9 x 9 (KN-1-off)] */
static const casadi_int sp_J[3] = {{R3, 9 * NC, 1}}, sp_w[3] = {{1, S * NC, 1}}, sp_g[3] = {{3, S * NC, 1}};
static const casadi_int sp_B[3] = {{9, 9 * NC, 1}};
static const casadi_int sp_P0[3] = {{9, 9 * (KN - 1), 1}}, sp_P1[3] = {{9, 9 * (KN - 2), 1}}, sp_P2[3] = {{9, 9 * (KN - 3), 1}};
static void rlmm_gn_range(const double* col, int* lo, int* hi) {{
  int l = 0, h = R3;
  while (l < h && col[l] == 0.0) ++l;
  while (h > l && col[h - 1] == 0.0) --h;
  *lo = l; *hi = h;
}}
EXPORT int {name}(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* wk, int mem) {{
  const double *J = arg[0], *w = arg[1], *g = arg[2];
  double* B = res[0];
  if (B) {{
    for (casadi_int c = 0; c < NC; ++c) {{
      double* H = B + 81 * c;
      for (int i = 0; i < 81; ++i) H[i] = 0.0;
      const double* Jc = J + (casadi_int)9 * c * R3;
      for (casadi_int s = 0; s < S; ++s) {{
        double ws = w[c * S + s];
        if (ws == 0.0) continue;
        const double* gs = g + 3 * (c * S + s);
        double v[9];
        for (int a = 0; a < 9; ++a) {{
          const double* col = Jc + a * R3 + 3 * s;
          v[a] = gs[0] * col[0] + gs[1] * col[1] + gs[2] * col[2];
        }}
        for (int b = 0; b < 9; ++b)
          for (int a = 0; a < 9; ++a) H[9 * b + a] += ws * v[a] * v[b];
      }}
    }}
  }}
  /* each column's nonzero rows lie in [lo, hi) (a joint moves only the spheres beyond it):
     the products run over the overlap of the two columns' ranges only */
  int lo[KN][9], hi[KN][9];
  if (res[1] || res[2] || res[3])
    for (casadi_int j = 1; j < KN; ++j)
      for (int a = 0; a < 9; ++a) rlmm_gn_range(J + ((casadi_int)9 * j + a) * R3, &lo[j][a], &hi[j][a]);
  for (int off = 0; off < 3; ++off) {{
    double* P = res[1 + off];
    if (!P) continue;
    for (casadi_int j = 1; j < KN - off; ++j) {{
      const double *Ja = J + (casadi_int)9 * j * R3, *Jb = J + (casadi_int)9 * (j + off) * R3;
      const int *lo_a = lo[j], *hi_a = hi[j], *lo_b = lo[j + off], *hi_b = hi[j + off];
      double* H = P + 81 * (j - 1);
      for (int b = 0; b < 9; ++b)
        for (int a = 0; a < 9; ++a) {{
          if (off == 0 && a > b) continue; /* J^T J is symmetric: mirrored below */
          int r0 = lo_a[a] > lo_b[b] ? lo_a[a] : lo_b[b], r1 = hi_a[a] < hi_b[b] ? hi_a[a] : hi_b[b];
          const double *x = Ja + a * R3, *y = Jb + b * R3;
          double acc = 0.0;
          for (int r = r0; r < r1; ++r) acc += x[r] * y[r];
          H[9 * b + a] = acc;
        }}
      if (off == 0)
        for (int b = 0; b < 9; ++b)
          for (int a = b + 1; a < 9; ++a) H[9 * b + a] = H[9 * a + b];
    }}
  }}
  return 0;
}}
EXPORT casadi_int {name}_n_in(void) {{ return 3; }}
EXPORT casadi_int {name}_n_out(void) {{ return 4; }}
EXPORT const char* {name}_name_in(casadi_int i) {{ return i == 0 ? "J" : (i == 1 ? "w" : (i == 2 ? "g" : 0)); }}
EXPORT const char* {name}_name_out(casadi_int i) {{ return i == 0 ? "B" : (i == 1 ? "P0" : (i == 2 ? "P1" : (i == 3 ? "P2" : 0))); }}
EXPORT const casadi_int* {name}_sparsity_in(casadi_int i) {{ return i == 0 ? sp_J : (i == 1 ? sp_w : (i == 2 ? sp_g : 0)); }}
EXPORT const casadi_int* {name}_sparsity_out(casadi_int i) {{
  return i == 0 ? sp_B : (i == 1 ? sp_P0 : (i == 2 ? sp_P1 : (i == 3 ? sp_P2 : 0)));
}}
EXPORT int {name}_work(casadi_int* sz_arg, casadi_int* sz_res, casadi_int* sz_iw, casadi_int* sz_w) {{
  if (sz_arg) *sz_arg = 3; if (sz_res) *sz_res = 4; if (sz_iw) *sz_iw = 0; if (sz_w) *sz_w = 0;
  return 0;
}}
"""


def blocks_source(name: str, spheres: int, n_conf: int, knots: int) -> str:
    """C source of the ``gn_blocks`` external for these sizes."""
    return _GN_C.format(name=name, S=int(spheres), nc=int(n_conf), kn=int(knots))


def _knot_index(Kn: int) -> list[np.ndarray | None]:
    """Positions of knot j's nine variables in x = [vec(B) (3 x K-1), vec(A) (6 x K-1)]."""
    n1 = Kn - 1
    out: list[np.ndarray | None] = [None]  # knot 0 is the start, a parameter
    for j in range(1, Kn):
        out.append(np.concatenate([3 * (j - 1) + np.arange(3), 3 * n1 + 6 * (j - 1) + np.arange(6)]))
    return out


class _Assembler:
    """Maps 9 x 9 blocks of knot pairs onto the nonzeros of the upper triangle of H."""

    def __init__(self, Kn: int) -> None:
        self.idx = _knot_index(Kn)
        self.n = 9 * (Kn - 1)
        self.terms: list[tuple[dict, ca.MX, ca.MX]] = []

    def add(self, blocks: ca.MX, where: list[list[tuple[int, int, float]]], scale) -> None:
        """``blocks`` is 9 x 9m (m blocks side by side); ``where[b]`` lists the (j, k, coef),
        j <= k, meaning block b adds ``coef * block`` to the Hessian block of knots (j, k)."""
        acc: dict[tuple[tuple[int, int], int], float] = defaultdict(float)
        for b, targets in enumerate(where):
            for j, k, coef in targets:
                if j == 0 or k == 0 or coef == 0:
                    continue  # knot 0 is fixed
                for a in range(9):
                    for c in range(9):
                        if j == k and a > c:
                            continue  # a diagonal block's lower half duplicates its upper half
                        r, s = int(self.idx[j][a]), int(self.idx[k][c])
                        acc[((min(r, s), max(r, s)), 81 * b + 9 * c + a)] += coef  # vec(): column-major
        self.terms.append((acc, blocks, scale))

    def build(self) -> ca.MX:
        """H's upper triangle: for each term, a constant sparse map of its blocks' entries."""
        keys = sorted({rc for acc, _, _ in self.terms for rc, _ in acc}, key=lambda rc: (rc[1], rc[0]))
        order = {rc: i for i, rc in enumerate(keys)}  # CasADi stores nonzeros column by column
        nz = 0
        for acc, blocks, scale in self.terms:
            rows = [order[rc] for rc, _ in acc]
            cols = [col for _, col in acc]
            M = ca.DM(ca.Sparsity.triplet(len(keys), blocks.numel(), rows, cols), list(acc.values()))
            nz = nz + scale * ca.mtimes(M, ca.vec(blocks))
        sp = ca.Sparsity.triplet(self.n, self.n, [r for r, _ in keys], [c for _, c in keys])
        return ca.MX(sp, nz)


def _sphere_jacobian(sph_fn: ca.Function) -> ca.Function:
    """The FK Jacobian of the sphere centres, ``q -> 3S x 9`` (rows x, y, z per sphere)."""
    q = ca.SX.sym("q", 9)
    return ca.Function("gn_jsph", [q], [ca.jacobian(ca.vec(sph_fn(q)), q)])


def gauss_newton_hessian(*, robot, cfg, n_conf: int, xs: ca.SX, p: ca.SX, f_knots: ca.SX, g: ca.SX, xm: ca.MX, pm: ca.MX,
                         Qm: ca.MX, P_all: ca.MX, esdf: ca.Function, blocks: ca.Function, sph_fn: ca.Function,
                         scale_obst: ca.MX, scale_smooth: ca.MX) -> ca.Function:  # fmt: skip
    """``hess_lag(x, p, lam_f, lam_g)`` -> upper triangle of the Hessian model (see module doc).

    ``f_knots`` / ``g`` are the SX knot-level cost and the constraints over ``xs``, ``p``
    (exact Hessians); ``Qm`` the MX configurations (knots 0..K-1, then midpoints), ``P_all``
    their sphere centres, in the order the NLP's cost uses them; ``blocks`` the compiled
    ``gn_blocks`` external (:func:`blocks_source`).
    """
    Kn, S, w = cfg.knots, robot.spheres.count, cfg.weights
    lam_f_sx, lam_g_sx = ca.SX.sym("lam_f"), ca.SX.sym("lam_g", g.shape[0])
    H_exact = ca.triu(ca.hessian(lam_f_sx * f_knots + ca.dot(lam_g_sx, g), xs)[0])
    exact = ca.Function("gn_exact", [xs, p, lam_f_sx, lam_g_sx], [H_exact])

    jac = _sphere_jacobian(sph_fn)
    lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", g.shape[0])
    J_all = jac.map(n_conf, "serial")(Qm)  # 3S x 9 n_conf
    Pn = ca.MX.sym("P", 3, S * n_conf)
    d_and_grad = ca.Function("gn_esdf", [Pn], [esdf(Pn), ca.sum1(ca.jacobian(esdf(Pn), Pn))])
    d, grad = d_and_grad(P_all)
    delta = ca.SX.sym("delta", 1, S * n_conf)
    weight = ca.Function("gn_weight", [delta], [C.collision_penalty_gn_weight(delta)])
    radii = ca.repmat(ca.DM(robot.spheres.radius).T, 1, n_conf)
    B_obst, P0, P1, P2 = blocks(J_all, weight(d - radii), ca.reshape(grad, 3, -1))
    asm = _Assembler(Kn)

    # obstacles: knots 0..K-1 own their block; midpoint m is (q_m + q_{m+1}) / 2
    where = [[(j, j, 1.0)] for j in range(Kn)]
    if n_conf > Kn:
        where += [[(m, m, 0.25), (m + 1, m + 1, 0.25), (m, m + 1, 0.25)] for m in range(Kn - 1)]
    asm.add(B_obst, where, lam_f * scale_obst * w.collision / n_conf)
    # self-collision has no block: its terms are rarely active, and on the benchmark tasks
    # leaving them to the exact gradient alone took fewer iterations (32 against 36 median)
    # for the same plans, while their SX Jacobians cost ~0.3 ms per Hessian
    # sphere smoothness: A_i = [J_{i-1}, -2 J_i, J_{i+1}] for centres i = 1..K-2; A^T A in
    # blocks J_j^T J_k, |j - k| <= 2 (P0, P1, P2)
    coef: dict[tuple[int, int], float] = defaultdict(float)
    c3 = (1.0, -2.0, 1.0)
    for i in range(1, Kn - 1):
        for a in range(3):
            for b in range(a, 3):
                coef[(i - 1 + a, i - 1 + b)] += c3[a] * c3[b]
    scale_ss = 2.0 * lam_f * scale_smooth * w.smooth_sphere / ((Kn - 2) * S)  # d2/dx2 of r^2 = 2 J^T J
    for off, P in enumerate((P0, P1, P2)):
        asm.add(P, [[(j, j + off, coef.get((j, j + off), 0.0))] for j in range(1, Kn - off)], scale_ss)
    H = exact(xm, pm, lam_f, lam_g) + asm.build()
    if cfg.gn_damping > 0:
        H = H + lam_f * cfg.gn_damping * ca.DM.eye(asm.n)
    return ca.Function("nlp_hess_l", [xm, pm, lam_f, lam_g], [H], ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"])
