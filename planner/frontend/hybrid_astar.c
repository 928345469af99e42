/* Hybrid A* search loop in C: the same search as planner/frontend/hybrid_astar.py's
 * ``_search_python`` (the reference implementation), operation for operation.
 *
 * Why: the Python loop spends about 0.2 ms per expansion (numpy calls on 40-point arrays),
 * and the cusp-free turnarounds the expert needs in clutter take thousands of expansions.
 * Here an expansion costs a few microseconds. Python still builds the heuristic (scipy's
 * Dijkstra), the motion primitives and the budget's grid fallback, and turns the node
 * chain into a path; this file only searches.
 *
 * Same arithmetic as the Python, in the same order (bilinear floor lookup, footprint
 * samples, node keys with round-half-even, Dubins words and their sampling), so both give
 * the same search; numpy's vectorized sin/cos may differ from libm's in the last bit, which
 * can flip a footprint test that sits exactly on its threshold (tests compare the two).
 *
 * One difference in how, not what: a footprint test (every sample at least a threshold from
 * the nearest obstacle) skips a group of samples whose centre is far enough that the field's
 * gradient bound clears them all, and stops at the first sample below the threshold; the
 * Dubins shot tests every 8th pose of its tail first. Each gives the same verdict as testing
 * every sample of every pose, and the verdicts are all the search uses; it halves the front
 * end's time on the paper scenes (BENCHMARKS.md, issue 18, sixteenth session).
 */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#define EXPORT __attribute__((visibility("default")))
#define TWO_PI (2.0 * M_PI)
/* the Dubins shot checks every SHOT_STRIDE-th pose of its tail first (same verdict) */
#define SHOT_STRIDE 8

typedef struct {
  const double* D; /* [nx, ny] C order: distance (m) at cell centres */
  long nx, ny;
  double ox, oy, res; /* centre of cell (0, 0), cell size */
} Field;

#define MAX_CLUSTERS 64

typedef struct {
  const double *o0, *o1; /* [M] footprint samples in the base frame */
  long M;
  double required, reach;
  /* the samples in clusters (foot_clusters): cluster j holds samples cs0/cs1[cstart[j] ..
   * cstart[j + 1]), all within crad[j] of (cx[j], cy[j]); lip bounds the field's gradient
   * (FloorField.gradient_bound; not finite: no cluster is skipped) */
  long nc;
  long cstart[MAX_CLUSTERS + 1];
  double cx[MAX_CLUSTERS], cy[MAX_CLUSTERS], crad[MAX_CLUSTERS];
  double *cs0, *cs1;
  double lip;
} Foot;

/* FloorField.lookup: bilinear, 0 (blocked) outside the grid */
static double lookup(const Field* F, double x, double y) {
  double gx = (x - F->ox) / F->res, gy = (y - F->oy) / F->res;
  double fx0 = floor(gx), fy0 = floor(gy);
  if (!(fx0 >= 0 && fy0 >= 0 && fx0 < (double)(F->nx - 1) && fy0 < (double)(F->ny - 1))) return 0.0;
  long a = (long)fx0, b = (long)fy0;
  double fx = gx - fx0, fy = gy - fy0;
  long k = a * F->ny + b, ny = F->ny;
  const double* D = F->D;
  return (D[k] * (1 - fx) + D[k + ny] * fx) * (1 - fy) + (D[k + 1] * (1 - fx) + D[k + ny + 1] * fx) * fy;
}

/* slack (m) of the cluster bound over the rounding of the lookups it stands for */
#define BOUND_EPS 1e-9

/* The samples grouped by a CLUSTER_GRID x CLUSTER_GRID grid over their bounding box, so that
 * a cluster far from every obstacle is cleared by one lookup at its centre: along a segment
 * inside the grid the bilinear field changes by at most lip per metre, so every sample of
 * cluster j reads at least lookup(centre) - lip * crad[j]. Returns 0, or -1 out of memory. */
#define CLUSTER_GRID 3
_Static_assert(CLUSTER_GRID * CLUSTER_GRID <= MAX_CLUSTERS, "more groups than Foot holds");
static int foot_clusters(Foot* P, double lip) {
  long M = P->M, g = CLUSTER_GRID;
  P->lip = lip;
  P->nc = 0;
  P->cs0 = malloc((size_t)(2 * (M > 0 ? M : 1)) * sizeof(double));
  if (!P->cs0) return -1;
  P->cs1 = P->cs0 + M;
  double xl = INFINITY, xh = -INFINITY, yl = INFINITY, yh = -INFINITY;
  for (long i = 0; i < M; ++i) {
    xl = fmin(xl, P->o0[i]), xh = fmax(xh, P->o0[i]);
    yl = fmin(yl, P->o1[i]), yh = fmax(yh, P->o1[i]);
  }
  double wx = (xh - xl) / (double)g, wy = (yh - yl) / (double)g;
  long n = 0;
  for (long bx = 0; bx < g; ++bx) {
    for (long by = 0; by < g; ++by) {
      long first = n;
      double ax = INFINITY, zx = -INFINITY, ay = INFINITY, zy = -INFINITY;
      for (long i = 0; i < M; ++i) {
        long ix = wx > 0 ? (long)((P->o0[i] - xl) / wx) : 0, iy = wy > 0 ? (long)((P->o1[i] - yl) / wy) : 0;
        if (ix > g - 1) ix = g - 1;
        if (iy > g - 1) iy = g - 1;
        if (ix != bx || iy != by) continue;
        P->cs0[n] = P->o0[i], P->cs1[n] = P->o1[i], ++n;
        ax = fmin(ax, P->o0[i]), zx = fmax(zx, P->o0[i]), ay = fmin(ay, P->o1[i]), zy = fmax(zy, P->o1[i]);
      }
      if (n == first) continue;
      long j = P->nc++;
      P->cstart[j] = first;
      P->cx[j] = 0.5 * (ax + zx), P->cy[j] = 0.5 * (ay + zy);
      double r = 0.0;
      for (long i = first; i < n; ++i) r = fmax(r, hypot(P->cs0[i] - P->cx[j], P->cs1[i] - P->cy[j]));
      P->crad[j] = r;
    }
  }
  P->cstart[P->nc] = n;
  return 0;
}

/* (min over samples of lookup - required) >= thr, as Footprint.clearance(...) >= thr says:
 * a cluster whose centre's bound clears thr is skipped; any other stops at its first sample
 * below thr (the min is >= thr exactly when no sample is below it; a NaN counts for neither) */
static int clear_at_least(const Field* F, const Foot* P, double x, double y, double th, double thr) {
  double c = cos(th), s = sin(th);
  int bound = isfinite(P->lip);
  double hx = (double)(F->nx - 1), hy = (double)(F->ny - 1);
  for (long j = 0; j < P->nc; ++j) {
    if (bound) {
      double px = x + c * P->cx[j] - s * P->cy[j], py = y + s * P->cx[j] + c * P->cy[j];
      double gx = (px - F->ox) / F->res, gy = (py - F->oy) / F->res, rg = P->crad[j] / F->res + 1e-6;
      /* the cluster's disc inside the interpolated grid: none of its samples reads the 0 outside */
      if (gx - rg >= 0 && gy - rg >= 0 && gx + rg < hx && gy + rg < hy &&
          lookup(F, px, py) - P->required - P->lip * P->crad[j] - BOUND_EPS >= thr)
        continue;
    }
    for (long i = P->cstart[j]; i < P->cstart[j + 1]; ++i) {
      double px = x + c * P->cs0[i] - s * P->cs1[i];
      double py = y + s * P->cs0[i] + c * P->cs1[i];
      if (lookup(F, px, py) - P->required < thr) return 0;
    }
  }
  return 1;
}

/* Footprint.free */
static int foot_free(const Field* F, const Foot* P, double x, double y, double th) {
  double d = lookup(F, x, y);
  if (d >= P->reach + P->required + F->res) return 1;
  if (!(d > 0)) return 0;
  return clear_at_least(F, P, x, y, th, 0.0);
}

/* Python's float % with a positive divisor */
static double pymod(double a, double m) {
  double r = fmod(a, m);
  if (r != 0.0) {
    if (r < 0) r += m;
  } else {
    r = 0.0;
  }
  return r;
}

static double mod2pi(double a) { return a - TWO_PI * floor(a / TWO_PI); }

/* ---------------------------------------------------------------- Dubins (dubins.py) */
typedef struct {
  int word; /* 0 LSL, 1 RSR, 2 LSR, 3 RSL, 4 RLR, 5 LRL */
  double len[3];
  double length;
} Dub;

static const char WORDS[6][3] = {{'L', 'S', 'L'}, {'R', 'S', 'R'}, {'L', 'S', 'R'}, {'R', 'S', 'L'}, {'R', 'L', 'R'}, {'L', 'R', 'L'}};

static void dstep(double* x, double* y, double* th, char seg, double u, double r) {
  if (seg == 'S') {
    *x = *x + u * cos(*th);
    *y = *y + u * sin(*th);
    return;
  }
  double sgn = seg == 'L' ? 1.0 : -1.0;
  double a = *th + sgn * u / r;
  double nx = *x + sgn * r * (sin(a) - sin(*th)), ny = *y - sgn * r * (cos(a) - cos(*th));
  *x = nx;
  *y = ny;
  *th = a;
}

/* _words: normalized lengths of each word that exists; returns how many (in ``out``) */
static int dwords(double alpha, double beta, double d, int* wid, double (*lens)[3]) {
  double sa = sin(alpha), sb = sin(beta), ca = cos(alpha), cb = cos(beta), cab = cos(alpha - beta);
  int n = 0;
  double p2, tmp, p, t;
  p2 = 2 + d * d - 2 * cab + 2 * d * (sa - sb);
  if (p2 >= 0) {
    tmp = atan2(cb - ca, d + sa - sb);
    wid[n] = 0; lens[n][0] = mod2pi(-alpha + tmp); lens[n][1] = sqrt(p2); lens[n][2] = mod2pi(beta - tmp); ++n;
  }
  p2 = 2 + d * d - 2 * cab + 2 * d * (sb - sa);
  if (p2 >= 0) {
    tmp = atan2(ca - cb, d - sa + sb);
    wid[n] = 1; lens[n][0] = mod2pi(alpha - tmp); lens[n][1] = sqrt(p2); lens[n][2] = mod2pi(-beta + tmp); ++n;
  }
  p2 = -2 + d * d + 2 * cab + 2 * d * (sa + sb);
  if (p2 >= 0) {
    p = sqrt(p2);
    tmp = atan2(-ca - cb, d + sa + sb) - atan2(-2.0, p);
    wid[n] = 2; lens[n][0] = mod2pi(-alpha + tmp); lens[n][1] = p; lens[n][2] = mod2pi(-mod2pi(beta) + tmp); ++n;
  }
  p2 = -2 + d * d + 2 * cab - 2 * d * (sa + sb);
  if (p2 >= 0) {
    p = sqrt(p2);
    tmp = atan2(ca + cb, d - sa - sb) - atan2(2.0, p);
    wid[n] = 3; lens[n][0] = mod2pi(alpha - tmp); lens[n][1] = p; lens[n][2] = mod2pi(beta - tmp); ++n;
  }
  tmp = (6 - d * d + 2 * cab + 2 * d * (sa - sb)) / 8;
  if (fabs(tmp) <= 1) {
    p = mod2pi(TWO_PI - acos(tmp));
    t = mod2pi(alpha - atan2(ca - cb, d - sa + sb) + p / 2);
    wid[n] = 4; lens[n][0] = t; lens[n][1] = p; lens[n][2] = mod2pi(alpha - beta - t + p); ++n;
  }
  tmp = (6 - d * d + 2 * cab + 2 * d * (sb - sa)) / 8;
  if (fabs(tmp) <= 1) {
    p = mod2pi(TWO_PI - acos(tmp));
    t = mod2pi(-alpha - atan2(ca - cb, d + sa - sb) + p / 2);
    wid[n] = 5; lens[n][0] = t; lens[n][1] = p; lens[n][2] = mod2pi(mod2pi(beta) - alpha - t + p); ++n;
  }
  return n;
}

/* dubins_paths: the landing words no longer than max_length, shortest first (stable) */
static int dubins_paths(const double* start, const double* goal, double radius, int reverse, double max_length, Dub* out) {
  double x0 = start[0], y0 = start[1], t0 = start[2], x1 = goal[0], y1 = goal[1], t1 = goal[2];
  if (reverse) {
    t0 = t0 + M_PI;
    t1 = t1 + M_PI;
  }
  double dx = x1 - x0, dy = y1 - y0;
  double d = hypot(dx, dy) / radius;
  double phi = d > 1e-12 ? atan2(dy, dx) : 0.0;
  double alpha = mod2pi(t0 - phi), beta = mod2pi(t1 - phi);
  int wid[6];
  double lens[6][3];
  int nw = dwords(alpha, beta, d, wid, lens), n = 0;
  for (int w = 0; w < nw; ++w) {
    if ((((0.0 + lens[w][0]) + lens[w][1]) + lens[w][2]) * radius > max_length) continue;
    Dub p;
    p.word = wid[w];
    for (int k = 0; k < 3; ++k) p.len[k] = lens[w][k] * radius;
    p.length = ((0.0 + p.len[0]) + p.len[1]) + p.len[2];
    double x = x0, y = y0, th = start[2] + (reverse ? M_PI : 0.0);
    for (int k = 0; k < 3; ++k) dstep(&x, &y, &th, WORDS[p.word][k], p.len[k], radius);
    th = th - (reverse ? M_PI : 0.0);
    double dth = pymod(th - goal[2] + M_PI, TWO_PI) - M_PI;
    if (hypot(x - x1, y - y1) < 1e-6 * (radius > 1.0 ? radius : 1.0) && fabs(dth) < 1e-6) {
      int i = n++;
      while (i > 0 && out[i - 1].length > p.length) {
        out[i] = out[i - 1];
        --i;
      }
      out[i] = p;
    }
  }
  return n;
}

/* DubinsPath.sample into q [n, 3]; returns n, or -1 if more than cap */
static long dubins_sample(const double* start, const Dub* p, double radius, int reverse, double step, double* q, long cap) {
  long n = (long)ceil(p->length / step);
  if (n < 1) n = 1;
  if (n + 1 > cap) return -1;
  double ds = p->length / (double)n;
  double bounds[4] = {0.0, p->len[0], p->len[0] + p->len[1], 0.0};
  bounds[3] = bounds[2] + p->len[2];
  double x = start[0], y = start[1], th = start[2];
  if (reverse) th += M_PI;
  for (int k = 0; k < 3; ++k) {
    char seg = WORDS[p->word][k];
    for (long i = 0; i <= n; ++i) {
      double s = i == n ? p->length : (double)i * ds + 0.0;
      if (!(s >= bounds[k] && s <= bounds[k + 1] + 1e-12)) continue;
      double u = s - bounds[k], px = x, py = y, pt = th;
      if (seg == 'S') {
        px = x + u * cos(th);
        py = y + u * sin(th);
      } else {
        double sgn = seg == 'L' ? 1.0 : -1.0;
        pt = th + sgn * u / radius;
        px = x + sgn * radius * (sin(pt) - sin(th));
        py = y - sgn * radius * (cos(pt) - cos(th));
      }
      q[3 * i] = px;
      q[3 * i + 1] = py;
      q[3 * i + 2] = pt;
    }
    dstep(&x, &y, &th, seg, p->len[k], radius);
  }
  if (reverse)
    for (long i = 0; i <= n; ++i) q[3 * i + 2] -= M_PI;
  return n + 1;
}

/* ---------------------------------------------------------------- heap of (f, g, idx) */
typedef struct {
  double f, g;
  long idx;
} HItem;

static int hless(const HItem* a, const HItem* b) {
  if (a->f != b->f) return a->f < b->f;
  if (a->g != b->g) return a->g < b->g;
  return a->idx < b->idx;
}

typedef struct {
  HItem* v;
  long n, cap;
} Heap;

static int hpush(Heap* h, HItem it) {
  if (h->n == h->cap) {
    long nc = h->cap ? 2 * h->cap : 1024;
    HItem* nv = realloc(h->v, (size_t)nc * sizeof(HItem));
    if (!nv) return -1;
    h->v = nv;
    h->cap = nc;
  }
  long i = h->n++;
  while (i > 0) {
    long par = (i - 1) / 2;
    if (!hless(&it, &h->v[par])) break;
    h->v[i] = h->v[par];
    i = par;
  }
  h->v[i] = it;
  return 0;
}

static HItem hpop(Heap* h) {
  HItem top = h->v[0], last = h->v[--h->n];
  long i = 0;
  for (;;) {
    long c = 2 * i + 1;
    if (c >= h->n) break;
    if (c + 1 < h->n && hless(&h->v[c + 1], &h->v[c])) ++c;
    if (!hless(&h->v[c], &last)) break;
    h->v[i] = h->v[c];
    i = c;
  }
  if (h->n > 0) h->v[i] = last;
  return top;
}

/* ---------------------------------------------------------------- the search */
typedef struct {
  double x, y, th, g;
  long parent;
  int dir;
} Node;

/* parameters, in this order (doubles): xy_tol, heading_tol, heuristic_weight,
 * switch_penalty, reverse_penalty, kappa_max, shot_step, shot_range, shot_margin,
 * shot_near_goal, the field's gradient bound (FloorField.gradient_bound); ints:
 * heading_bins, shot_every, max_expansions
 *
 * returns 0 ok, 1 budget, 2 no path, -1 out of memory, -2 a buffer too small;
 * out_n[0] = expansions, [1] chain length, [2] cusps, [3] tail length, [4] tail direction */
EXPORT int rlmm_hybrid_astar(const double* dist, long nx, long ny, double ox, double oy, double res,
                             const double* off0, const double* off1, long M, double required, double reach,
                             const double* H, const double* start, const double* goal,
                             const double* LX, const double* LY, const double* LT, long n_prims, long n_sub,
                             const double* costs, const int* prim_dir, const double* dpar, const long* ipar,
                             double* chain, long chain_cap, double* tail, long tail_cap, long* out_n) {
  Field F = {dist, nx, ny, ox, oy, res};
  Foot P = {.o0 = off0, .o1 = off1, .M = M, .required = required, .reach = reach, .lip = INFINITY};
  double xy_tol = dpar[0], heading_tol = dpar[1], hw = dpar[2], switch_penalty = dpar[3], reverse_penalty = dpar[4];
  double kappa_max = dpar[5], shot_step = dpar[6], shot_range = dpar[7], shot_margin = dpar[8], shot_near = dpar[9];
  long bins = ipar[0], shot_every = ipar[1], max_exp = ipar[2];
  double radius = 1.0 / kappa_max;
  for (int i = 0; i < 5; ++i) out_n[i] = 0;

  /* best g per key (round(x / res / 2), round(y / res / 2), heading bin): dense over the
     keys a free pose can have (its centre lies on the grid) */
  double x_lo = ox - res, x_hi = ox + (double)nx * res, y_lo = oy - res, y_hi = oy + (double)ny * res;
  long ki0 = (long)nearbyint(x_lo / res / 2) - 2, kj0 = (long)nearbyint(y_lo / res / 2) - 2;
  long kni = (long)nearbyint(x_hi / res / 2) + 2 - ki0 + 1, knj = (long)nearbyint(y_hi / res / 2) + 2 - kj0 + 1;
  size_t nkeys = (size_t)kni * (size_t)knj * (size_t)bins;
  double* best = malloc(nkeys * sizeof(double));
  Node* nodes = malloc(1024 * sizeof(Node));
  long n_nodes = 0, nodes_cap = 1024;
  Heap heap = {NULL, 0, 0};
  int ret = 2;
  if (!best || !nodes || foot_clusters(&P, dpar[10])) {
    ret = -1;
    goto done;
  }
  for (size_t i = 0; i < nkeys; ++i) best[i] = INFINITY;

#define KEY(X, Y, T, OUT)                                                                  \
  do {                                                                                     \
    long _i = (long)nearbyint((X) / res / 2) - ki0, _j = (long)nearbyint((Y) / res / 2) - kj0; \
    long _b = (long)nearbyint(pymod((T), TWO_PI) / TWO_PI * (double)bins) % bins;          \
    if (_b < 0) _b += bins;                                                                \
    (OUT) = (_i < 0 || _j < 0 || _i >= kni || _j >= knj) ? -1 : ((_i * knj + _j) * bins + _b); \
  } while (0)
#define HVAL(X, Y, OUT)                                                                    \
  do {                                                                                     \
    double _gi = nearbyint(((X) - ox) / res), _gj = nearbyint(((Y) - oy) / res);          \
    (OUT) = (_gi >= 0 && _gj >= 0 && _gi < (double)nx && _gj < (double)ny) ? H[(long)_gi * ny + (long)_gj] : INFINITY; \
  } while (0)

  long k0;
  KEY(start[0], start[1], start[2], k0);
  if (k0 >= 0) best[k0] = 0.0;
  nodes[0] = (Node){start[0], start[1], start[2], 0.0, -1, 0};
  n_nodes = 1;
  double h0;
  HVAL(start[0], start[1], h0);
  if (hpush(&heap, (HItem){hw * h0, 0.0, 0})) {
    ret = -1;
    goto done;
  }
  long expansions = 0;
  double* wx = malloc((size_t)(n_prims * n_sub * 3) * sizeof(double));
  if (!wx) {
    ret = -1;
    goto done;
  }
  double *wy = wx + n_prims * n_sub, *wt = wy + n_prims * n_sub;
  while (heap.n > 0) {
    HItem it = hpop(&heap);
    long idx = it.idx;
    Node nd = nodes[idx];
    if (it.g > nd.g + 1e-12) continue;
    ++expansions;
    long tail_n = 0;
    int tail_dir = 0;
    if (shot_every && (expansions == 1 || expansions % shot_every == 0)) {
      double hv;
      HVAL(nd.x, nd.y, hv);
      if (expansions == 1 || hv <= shot_range) {
        /* shot(): forward and backward Dubins paths, cheapest four checked */
        double budget = (hv + M_PI / kappa_max + 0.5) * (reverse_penalty > 1.0 ? reverse_penalty : 1.0);
        Dub cand[12];
        double ccost[12];
        int cdir[12], nc = 0;
        double pose[3] = {nd.x, nd.y, nd.th};
        for (int rev = 0; rev < 2; ++rev) {
          int d = rev ? -1 : 1;
          double pen = rev ? reverse_penalty : 1.0;
          double sw = (nd.dir && d != nd.dir) ? switch_penalty : 0.0;
          Dub ps[6];
          int np = dubins_paths(pose, goal, radius, rev, (budget - sw) / pen, ps);
          for (int k = 0; k < np; ++k) {
            double c = ps[k].length * pen + sw;
            int i = nc++;
            while (i > 0 && ccost[i - 1] > c) {
              cand[i] = cand[i - 1];
              ccost[i] = ccost[i - 1];
              cdir[i] = cdir[i - 1];
              --i;
            }
            cand[i] = ps[k];
            ccost[i] = c;
            cdir[i] = d;
          }
        }
        for (int k = 0; k < nc && k < 4; ++k) {
          long nq = dubins_sample(pose, &cand[k], radius, cdir[k] < 0, shot_step, tail, tail_cap);
          if (nq < 0) {
            ret = -2;
            goto done_loop;
          }
          /* every pose must clear (the margin too, far from the goal): the verdict does not
           * depend on the order, so a coarse pass over every SHOT_STRIDE-th pose runs first,
           * and a blocked tail is found after a fraction of its poses */
          int ok = 1;
          for (long start = 0; start < SHOT_STRIDE && ok; ++start) {
            for (long i = start; i < nq && ok; i += SHOT_STRIDE) {
              int far = (double)(nq - 1 - i) * shot_step > shot_near;
              double thr = (far && shot_margin > 0) ? shot_margin : 0.0;
              if (!clear_at_least(&F, &P, tail[3 * i], tail[3 * i + 1], tail[3 * i + 2], thr)) ok = 0;
            }
          }
          if (ok) {
            tail_n = nq;
            tail_dir = cdir[k];
            break;
          }
        }
      }
    }
    double dth = pymod(nd.th - goal[2] + M_PI, TWO_PI) - M_PI;
    if (tail_n > 0 || (hypot(nd.x - goal[0], nd.y - goal[1]) <= xy_tol && fabs(dth) <= heading_tol)) {
      long len = 0, cusps = 0;
      int prev = tail_dir;
      for (long i = idx; i >= 0; i = nodes[i].parent) {
        ++len;
        int d = nodes[i].dir;
        if (d) {
          if (prev && d != prev) ++cusps;
          prev = d;
        }
      }
      if (len > chain_cap) {
        ret = -2;
        goto done_loop;
      }
      long j = len;
      for (long i = idx; i >= 0; i = nodes[i].parent) {
        --j;
        chain[3 * j] = nodes[i].x;
        chain[3 * j + 1] = nodes[i].y;
        chain[3 * j + 2] = nodes[i].th;
      }
      out_n[1] = len;
      out_n[2] = cusps;
      out_n[3] = tail_n;
      out_n[4] = tail_dir;
      ret = 0;
      goto done_loop;
    }
    if (expansions > max_exp) {
      ret = 1;
      goto done_loop;
    }
    double c = cos(nd.th), s_ = sin(nd.th);
    for (long p = 0; p < n_prims; ++p) {
      int clear = 1;
      for (long k = 0; k < n_sub; ++k) {
        long e = p * n_sub + k;
        wx[e] = nd.x + c * LX[e] - s_ * LY[e];
        wy[e] = nd.y + s_ * LX[e] + c * LY[e];
        wt[e] = nd.th + LT[e];
      }
      for (long k = 0; k < n_sub && clear; ++k) {
        long e = p * n_sub + k;
        clear = foot_free(&F, &P, wx[e], wy[e], wt[e]);
      }
      if (!clear) continue;
      long e = p * n_sub + n_sub - 1;
      double ex = wx[e], ey = wy[e], et = wt[e];
      long kk;
      KEY(ex, ey, et, kk);
      int d_p = prim_dir[p];
      double ng = it.g + costs[p] + ((nd.dir && d_p != nd.dir) ? switch_penalty : 0.0);
      if (kk < 0 || ng >= best[kk]) continue;
      double hv;
      HVAL(ex, ey, hv);
      if (!isfinite(hv)) continue;
      best[kk] = ng;
      if (n_nodes == nodes_cap) {
        Node* nn = realloc(nodes, (size_t)(2 * nodes_cap) * sizeof(Node));
        if (!nn) {
          ret = -1;
          goto done_loop;
        }
        nodes = nn;
        nodes_cap *= 2;
      }
      nodes[n_nodes] = (Node){ex, ey, et, ng, idx, d_p};
      if (hpush(&heap, (HItem){ng + hw * hv, ng, n_nodes})) {
        ret = -1;
        goto done_loop;
      }
      ++n_nodes;
    }
  }
  ret = 2;
done_loop:
  out_n[0] = expansions;
  free(wx);
done:
  free(P.cs0);
  free(best);
  free(nodes);
  free(heap.v);
  return ret;
#undef KEY
#undef HVAL
}
