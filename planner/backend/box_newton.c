/* The trust-region Newton loop of planner/backend/newton.py (BoxNewton) in C, over two
 * CasADi-generated functions of the same library. A template: newton.py substitutes the
 * names and sizes (@FGH@, @F@, @N@, @NAUX@) and compiles it into the problem's library.
 *
 * Why: in Python the loop's own work (eigen-decomposition, projections, calls) costs about
 * as much per iteration as the compiled objective, gradient and Hessian it calls.
 *
 * The loop pauses (returns RLMM_PAUSE) at an iterate whose auxiliary outputs pass the gate
 * (aux[0] <= gate_le, aux[1] >= gate_ge) when `recheck` iterations have passed since the
 * last pause, or at the last iteration; the caller runs its own test there and calls again
 * with resume = 1 to go on from the same iterate (nothing else may be solved in between).
 * Single-threaded: the work buffers are static, like the ESDF grid pointer.
 */
#include <math.h>
#include <stdlib.h>
#include <string.h>

typedef long long int casadi_int;
typedef double casadi_real;
#define N @N@
#define NAUX @NAUX@
#define EXPORT __attribute__((visibility("default")))

int @FGH@(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem);
int @FGH@_work(casadi_int* sz_arg, casadi_int* sz_res, casadi_int* sz_iw, casadi_int* sz_w);
int @F@(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem);
int @F@_work(casadi_int* sz_arg, casadi_int* sz_res, casadi_int* sz_iw, casadi_int* sz_w);

enum { RLMM_PAUSE = 0, RLMM_CONVERGED = 1, RLMM_STALLED = 2, RLMM_MAX_ITER = 3, RLMM_SLOW = 4, RLMM_ERROR = -1 };

/* options, in this order: max_iter, gtol, lam0, eig_floor, slow_window, slow_rtol,
 * gate_le, gate_ge, recheck (gate_le = -inf: never pause) */
enum { O_MAX_ITER, O_GTOL, O_LAM0, O_EIG_FLOOR, O_SLOW_W, O_SLOW_RTOL, O_GATE_LE, O_GATE_GE, O_RECHECK };
/* state: lam, it, nf, stalled, last pause iteration, then f at every iterate (max_iter + 1) */
enum { S_LAM, S_IT, S_NF, S_STALLED, S_LAST, S_HIST };

typedef struct {
  const casadi_real** arg;
  casadi_real** res;
  casadi_int* iw;
  casadi_real* w;
} fn_work;

static fn_work W_FGH, W_F;
static int ready = 0;
/* the last iterate's evaluation: a resumed call goes on from it without evaluating again */
static double F_X, G_X[N], H_X[N * N], AUX_X[NAUX > 0 ? NAUX : 1];

static int alloc_work(fn_work* fw, int (*work)(casadi_int*, casadi_int*, casadi_int*, casadi_int*)) {
  casadi_int a, r, i, w;
  if (work(&a, &r, &i, &w)) return 1;
  fw->arg = (const casadi_real**)calloc(a > 0 ? a : 1, sizeof(casadi_real*));
  fw->res = (casadi_real**)calloc(r > 0 ? r : 1, sizeof(casadi_real*));
  fw->iw = (casadi_int*)calloc(i > 0 ? i : 1, sizeof(casadi_int));
  fw->w = (casadi_real*)calloc(w > 0 ? w : 1, sizeof(casadi_real));
  return !(fw->arg && fw->res && fw->iw && fw->w);
}

static int eval_fgh(const double* x, const double* p, double* f, double* g, double* H, double* aux) {
  int k;
  W_FGH.arg[0] = x;
  W_FGH.arg[1] = p;
  W_FGH.res[0] = f;
  W_FGH.res[1] = g;
  W_FGH.res[2] = H;
  for (k = 0; k < NAUX; ++k) W_FGH.res[3 + k] = aux + k;
  return @FGH@(W_FGH.arg, W_FGH.res, W_FGH.iw, W_FGH.w, 0);
}

static int eval_f(const double* x, const double* p, double* f) {
  W_F.arg[0] = x;
  W_F.arg[1] = p;
  W_F.res[0] = f;
  return @F@(W_F.arg, W_F.res, W_F.iw, W_F.w, 0);
}

/* Cyclic Jacobi: A (m x m, row-major, destroyed) = V diag(e) V^T, V's columns the vectors. */
static void jacobi_eig(double* A, int m, double* e, double* V) {
  int i, j, k, sweep;
  for (i = 0; i < m; ++i)
    for (j = 0; j < m; ++j) V[i * m + j] = (i == j);
  for (sweep = 0; sweep < 60; ++sweep) {
    double off = 0.0, tot = 0.0;
    for (i = 0; i < m; ++i)
      for (j = 0; j < m; ++j) {
        tot += A[i * m + j] * A[i * m + j];
        if (i != j) off += A[i * m + j] * A[i * m + j];
      }
    if (off <= 1e-30 * tot || off == 0.0) break;
    for (i = 0; i < m - 1; ++i)
      for (j = i + 1; j < m; ++j) {
        double apq = A[i * m + j], theta, t, c, s;
        if (fabs(apq) < 1e-300) continue;
        theta = (A[j * m + j] - A[i * m + i]) / (2.0 * apq);
        t = (theta >= 0 ? 1.0 : -1.0) / (fabs(theta) + sqrt(theta * theta + 1.0));
        c = 1.0 / sqrt(t * t + 1.0);
        s = t * c;
        for (k = 0; k < m; ++k) { /* columns i, j */
          double aki = A[k * m + i], akj = A[k * m + j];
          A[k * m + i] = c * aki - s * akj;
          A[k * m + j] = s * aki + c * akj;
        }
        for (k = 0; k < m; ++k) { /* rows i, j */
          double aik = A[i * m + k], ajk = A[j * m + k];
          A[i * m + k] = c * aik - s * ajk;
          A[j * m + k] = s * aik + c * ajk;
        }
        for (k = 0; k < m; ++k) {
          double vki = V[k * m + i], vkj = V[k * m + j];
          V[k * m + i] = c * vki - s * vkj;
          V[k * m + j] = s * vki + c * vkj;
        }
      }
  }
  for (i = 0; i < m; ++i) e[i] = A[i * m + i];
}

static double clip(double v, double lo, double hi) { return v < lo ? lo : (v > hi ? hi : v); }

/* x (in/out), p, lb, ub, opts, state (S_HIST + max_iter + 1; zeroed by the caller for a new
 * solve), out (f, aux[NAUX]) at x; resume: go on after a pause at x. */
EXPORT int rlmm_newton_@FGH@(double* x, const double* p, const double* lb, const double* ub, const double* opts,
                             double* state, double* out, int resume) {
  const int max_iter = (int)opts[O_MAX_ITER], w = (int)opts[O_SLOW_W], recheck = (int)opts[O_RECHECK];
  double f, *g = G_X, *H = H_X, *aux = AUX_X;
  double Hf[N * N], e[N], V[N * N], gf[N], Vg[N], d[N], xn[N], s[N];
  int fr[N], nfree, i, j, it;
  if (!ready) {
    if (alloc_work(&W_FGH, @FGH@_work) || alloc_work(&W_F, @F@_work)) return RLMM_ERROR;
    ready = 1;
  }
  if (!resume) {
    state[S_LAM] = opts[O_LAM0];
    state[S_IT] = state[S_NF] = state[S_STALLED] = 0.0;
    state[S_LAST] = -opts[O_RECHECK];
    for (i = 0; i < N; ++i) x[i] = clip(x[i], lb[i], ub[i]);
  }
  for (;;) {
    it = (int)state[S_IT];
    if (!resume && eval_fgh(x, p, &F_X, g, H, aux)) return RLMM_ERROR;
    f = F_X;
    out[0] = f;
    for (i = 0; i < NAUX; ++i) out[1 + i] = aux[i];
    if (!resume) {
      state[S_HIST + it] = f;
      if (NAUX >= 2 && aux[0] <= opts[O_GATE_LE] && aux[1] >= opts[O_GATE_GE] &&
          (it - state[S_LAST] >= recheck || it >= max_iter)) {
        state[S_LAST] = it;
        return RLMM_PAUSE;
      }
    }
    resume = 0;
    if (state[S_STALLED] != 0.0) return RLMM_STALLED;
    if (it >= max_iter) return RLMM_MAX_ITER;
    if (w > 0 && it >= 2 * w && state[S_HIST + it - w] - f < opts[O_SLOW_RTOL] * fabs(f)) return RLMM_SLOW;
    state[S_IT] = ++it;
    /* free variables: not at a bound the gradient pushes against */
    nfree = 0;
    {
      double pg = 0.0;
      for (i = 0; i < N; ++i) {
        int act = (x[i] <= lb[i] && g[i] > 0) || (x[i] >= ub[i] && g[i] < 0);
        if (!act) {
          fr[nfree++] = i;
          if (fabs(g[i]) > pg) pg = fabs(g[i]);
        }
      }
      if (nfree == 0 || pg < opts[O_GTOL]) return RLMM_CONVERGED;
    }
    for (i = 0; i < nfree; ++i) {
      gf[i] = g[fr[i]];
      for (j = 0; j < nfree; ++j) Hf[i * nfree + j] = H[fr[i] * N + fr[j]];
    }
    jacobi_eig(Hf, nfree, e, V);
    for (i = 0; i < nfree; ++i) {
      double a = fabs(e[i]);
      e[i] = a > opts[O_EIG_FLOOR] ? a : opts[O_EIG_FLOOR];
      Vg[i] = 0.0;
      for (j = 0; j < nfree; ++j) Vg[i] += V[j * nfree + i] * gf[j];
    }
    {
      double lam = state[S_LAM], fn = 0.0, rho = 0.0;
      int found = 0;
      while (lam < 1e10) {
        double pred = 0.0, sHs = 0.0;
        memset(d, 0, sizeof d);
        for (i = 0; i < nfree; ++i) {
          double acc = 0.0;
          for (j = 0; j < nfree; ++j) acc += V[i * nfree + j] * (Vg[j] / (e[j] + lam));
          d[fr[i]] = -acc;
        }
        for (i = 0; i < N; ++i) {
          xn[i] = clip(x[i] + d[i], lb[i], ub[i]);
          s[i] = xn[i] - x[i];
        }
        for (i = 0; i < N; ++i) {
          double hs = 0.0;
          for (j = 0; j < N; ++j) hs += H[i * N + j] * s[j];
          sHs += s[i] * hs;
          pred += g[i] * s[i];
        }
        pred = -(pred + 0.5 * sHs);
        if (eval_f(xn, p, &fn)) return RLMM_ERROR;
        state[S_NF] += 1.0;
        if (pred > 0 && f - fn >= 1e-4 * pred) {
          rho = (f - fn) / pred;
          found = 1;
          break;
        }
        lam = 10.0 * lam > 1e-6 ? 10.0 * lam : 1e-6;
      }
      if (!found) {
        state[S_LAM] = lam;
        return RLMM_STALLED; /* x, out are the current iterate's */
      }
      memcpy(x, xn, sizeof xn);
      lam = rho > 0.75 ? lam / 3.0 : (rho < 0.25 ? lam * 2.0 : lam);
      state[S_LAM] = lam > 1e-9 ? lam : 1e-9;
      state[S_STALLED] = (f - fn <= 1e-12 * (1.0 + fabs(f))) ? 1.0 : 0.0;
    }
  }
}
