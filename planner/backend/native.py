"""Compiled back end: the ESDF lookup in C and the NLP's functions generated to C by CasADi.

Why: interpreted, one IPOPT iteration costs ~20 ms, most of it CasADi's virtual machine and
the Python ESDF callback (``esdf_callback.py``). Here the ESDF is a CasADi *external*
function written in C (the same trilinear interpolation and clamping as ``ESDF.query``);
the NLP built around it is code-generated with ``generate_dependencies`` and compiled with
the system C compiler into one shared library, which IPOPT then calls directly.

The ESDF grid is not an NLP parameter (a 10 x 10 x 2.2 m window is ~1.8 M values): the
library keeps a pointer to the current grid, set from Python before each solve
(:func:`set_grid`), so the NLP is still built once per robot and reused across scenes.

Libraries are cached on disk under ``~/.cache/rlmm-datagen/native`` (``RLMM_CACHE_DIR``
overrides the root), keyed by a hash of their C source and compiler flags, written
atomically, so parallel workers compile at most once and never load a half-written file.

First run: compiling is most of it (about 150 CPU-seconds for the planner's libraries: the
IK's 5 MB source, the trajectory NLP's functions and its Hessian, 2 and 3 MB). Every source
becomes its own object file, compiled in a background thread (``compile_library_async``)
by at most one compiler process per CPU of this process, so the libraries of one planner
compile side by side while Python generates the next one's code; a message at INFO level
(logger ``planner.backend.native``) says what is being compiled and how long it took.
"""

from __future__ import annotations

import ctypes
import fcntl
import hashlib
import logging
import os
import shutil
import subprocess
import tempfile
import threading
import time
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import numpy as np

# -O1: on the generated sources -O0 compiles 4-8x faster but its code solves 1.7x slower
# (BENCHMARKS.md, "First run"), which every later plan would pay
CFLAGS = ("-O1", "-fPIC", "-shared", "-fno-math-errno")  # part of the cache key
_LOADED: dict[str, ctypes.CDLL] = {}
log = logging.getLogger(__name__)


def _n_jobs() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


# one compiler process per CPU of this process, shared by every library being compiled;
# libraries are compiled in threads (the compiler runs outside the GIL)
_JOBS = threading.BoundedSemaphore(_n_jobs())
# two pools: a library's thread waits for its objects' threads, which wait for nothing but
# _JOBS, so neither pool can fill up with threads that wait on each other
_POOL_LOCK = threading.Lock()
_POOLS: dict[str, ThreadPoolExecutor] = {}


def _pool(kind: str) -> ThreadPoolExecutor:
    with _POOL_LOCK:
        if kind not in _POOLS:
            _POOLS[kind] = ThreadPoolExecutor(max_workers=4 * _n_jobs(), thread_name_prefix=f"rlmm-cc-{kind}")
        return _POOLS[kind]


class NativeUnavailable(RuntimeError):
    """No C compiler, or compiling failed: callers fall back to the interpreted back end."""


def cache_dir() -> Path:
    root = os.environ.get("RLMM_CACHE_DIR")
    base = Path(root) if root else Path.home() / ".cache" / "rlmm-datagen"
    return base / "native"


def compiler() -> str | None:
    for cc in (os.environ.get("CC"), "cc", "gcc", "clang"):
        if cc and shutil.which(cc):
            return cc
    return None


# ----------------------------------------------------------------------------- ESDF in C
_ESDF_CORE = r"""
#include <math.h>
#include <stddef.h>
typedef long long int casadi_int;
typedef double casadi_real;
#define EXPORT __attribute__((visibility("default")))

/* the current grid: node (i, j, k) at origin + res * (i, j, k), values C-ordered [nx, ny, nz] */
static const double* rlmm_vals = NULL;
static casadi_int rlmm_n[3] = {0, 0, 0};
static double rlmm_o[3] = {0, 0, 0};
static double rlmm_res = 1.0;

EXPORT void rlmm_esdf_set(const double* vals, casadi_int nx, casadi_int ny, casadi_int nz,
                          double ox, double oy, double oz, double res) {
  rlmm_vals = vals; rlmm_n[0] = nx; rlmm_n[1] = ny; rlmm_n[2] = nz;
  rlmm_o[0] = ox; rlmm_o[1] = oy; rlmm_o[2] = oz; rlmm_res = res;
}

/* the cell of p[3] (clamped onto the grid box, like ESDF.query): pointer to its corner
   (0, 0, 0) value, fractions f[3] in the cell, and which axes were clamped */
static const double* rlmm_cell(const double* p, double* f, int* outside) {
  casadi_int i0[3];
  for (int a = 0; a < 3; ++a) {
    double u = (p[a] - rlmm_o[a]) / rlmm_res, hi = (double)(rlmm_n[a] - 1);
    outside[a] = (u < 0.0) || (u > hi);
    if (u < 0.0) u = 0.0;
    if (u > hi) u = hi;
    casadi_int i = (casadi_int)u; /* u >= 0 here: truncation is floor, without the libm call */
    if (i > rlmm_n[a] - 2) i = rlmm_n[a] - 2;
    i0[a] = i; f[a] = u - (double)i;
  }
  return rlmm_vals + (i0[0] * rlmm_n[1] + i0[1]) * rlmm_n[2] + i0[2];
}

/* trilinear distance at p[3] (clamped onto the grid box, like ESDF.query); gradient g[3]
   (NULL to skip) is the exact gradient of the trilinear field, zero along a clamped axis */
static double rlmm_esdf_eval(const double* p, double* g) {
  double f[3]; int outside[3];
  const double* c = rlmm_cell(p, f, outside);
  const casadi_int sx = rlmm_n[1] * rlmm_n[2], sy = rlmm_n[2];
  double c000 = c[0], c001 = c[1], c010 = c[sy], c011 = c[sy + 1];
  double c100 = c[sx], c101 = c[sx + 1], c110 = c[sx + sy], c111 = c[sx + sy + 1];
  double fx = f[0], fy = f[1], fz = f[2];
  double c00 = c000 * (1 - fx) + c100 * fx, c01 = c001 * (1 - fx) + c101 * fx;
  double c10 = c010 * (1 - fx) + c110 * fx, c11 = c011 * (1 - fx) + c111 * fx;
  double c0 = c00 * (1 - fy) + c10 * fy, c1 = c01 * (1 - fy) + c11 * fy;
  if (g) {
    double dx00 = c100 - c000, dx01 = c101 - c001, dx10 = c110 - c010, dx11 = c111 - c011;
    double dx0 = dx00 * (1 - fy) + dx10 * fy, dx1 = dx01 * (1 - fy) + dx11 * fy;
    g[0] = outside[0] ? 0.0 : (dx0 * (1 - fz) + dx1 * fz) / rlmm_res;
    double dy0 = c10 - c00, dy1 = c11 - c01;
    g[1] = outside[1] ? 0.0 : (dy0 * (1 - fz) + dy1 * fz) / rlmm_res;
    g[2] = outside[2] ? 0.0 : (c1 - c0) / rlmm_res;
  }
  return c0 * (1 - fz) + c1 * fz;
}

/* Hessian of the trilinear field at p[3] into h[9] (column-major 3 x 3): the diagonal is
   zero inside a cell; mixed terms are zero along a clamped axis */
static void rlmm_esdf_hess(const double* p, double* h) {
  double f[3]; int outside[3];
  const double* c = rlmm_cell(p, f, outside);
  const casadi_int sx = rlmm_n[1] * rlmm_n[2], sy = rlmm_n[2];
  double c000 = c[0], c001 = c[1], c010 = c[sy], c011 = c[sy + 1];
  double c100 = c[sx], c101 = c[sx + 1], c110 = c[sx + sy], c111 = c[sx + sy + 1];
  double r2 = rlmm_res * rlmm_res;
  double hxy = ((c000 - c100 - c010 + c110) * (1 - f[2]) + (c001 - c101 - c011 + c111) * f[2]) / r2;
  double hxz = ((c000 - c100 - c001 + c101) * (1 - f[1]) + (c010 - c110 - c011 + c111) * f[1]) / r2;
  double hyz = ((c000 - c010 - c001 + c011) * (1 - f[0]) + (c100 - c110 - c101 + c111) * f[0]) / r2;
  if (outside[0] || outside[1]) hxy = 0.0;
  if (outside[0] || outside[2]) hxz = 0.0;
  if (outside[1] || outside[2]) hyz = 0.0;
  h[0] = 0.0; h[1] = hxy; h[2] = hxz; h[3] = hxy; h[4] = 0.0; h[5] = hyz; h[6] = hxz; h[7] = hyz; h[8] = 0.0;
}
"""

_ESDF_FUNC = r"""
/* ---- {name}: P[3 x {n}] -> d[1 x {n}], and jac_{name}: (P, d) -> dd/dP [{n} x {n3}] */
static const casadi_int {name}_sp_P[3] = {{3, {n}, 1}};
static const casadi_int {name}_sp_d[3] = {{1, {n}, 1}};
static casadi_int {name}_sp_J[2 + {n3} + 1 + {n3}];
static int {name}_sp_J_ready = 0;
static void {name}_make_sp(void) {{
  casadi_int* s = {name}_sp_J; s[0] = {n}; s[1] = {n3};
  for (casadi_int c = 0; c <= {n3}; ++c) s[2 + c] = c;
  for (casadi_int c = 0; c < {n3}; ++c) s[2 + {n3} + 1 + c] = c / 3;
  {name}_sp_J_ready = 1;
}}
EXPORT int {name}(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem) {{
  if (!rlmm_vals) return 1;
  const double* P = arg[0]; double* d = res[0];
  if (!d) return 0;
  for (casadi_int i = 0; i < {n}; ++i) d[i] = rlmm_esdf_eval(P + 3 * i, NULL);
  return 0;
}}
EXPORT casadi_int {name}_n_in(void) {{ return 1; }}
EXPORT casadi_int {name}_n_out(void) {{ return 1; }}
EXPORT const char* {name}_name_in(casadi_int i) {{ return i == 0 ? "P" : 0; }}
EXPORT const char* {name}_name_out(casadi_int i) {{ return i == 0 ? "d" : 0; }}
EXPORT const casadi_int* {name}_sparsity_in(casadi_int i) {{ return i == 0 ? {name}_sp_P : 0; }}
EXPORT const casadi_int* {name}_sparsity_out(casadi_int i) {{ return i == 0 ? {name}_sp_d : 0; }}
EXPORT int {name}_work(casadi_int* sz_arg, casadi_int* sz_res, casadi_int* sz_iw, casadi_int* sz_w) {{
  if (sz_arg) *sz_arg = 1; if (sz_res) *sz_res = 1; if (sz_iw) *sz_iw = 0; if (sz_w) *sz_w = 0;
  return 0;
}}
EXPORT int jac_{name}(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem) {{
  if (!rlmm_vals) return 1;
  const double* P = arg[0]; double* J = res[0];
  if (!J) return 0;
  for (casadi_int i = 0; i < {n}; ++i) rlmm_esdf_eval(P + 3 * i, J + 3 * i);
  return 0;
}}
EXPORT casadi_int jac_{name}_n_in(void) {{ return 2; }}
EXPORT casadi_int jac_{name}_n_out(void) {{ return 1; }}
EXPORT const char* jac_{name}_name_in(casadi_int i) {{ return i == 0 ? "P" : (i == 1 ? "out_d" : 0); }}
EXPORT const char* jac_{name}_name_out(casadi_int i) {{ return i == 0 ? "jac_d_P" : 0; }}
EXPORT const casadi_int* jac_{name}_sparsity_in(casadi_int i) {{ return i == 0 ? {name}_sp_P : (i == 1 ? {name}_sp_d : 0); }}
EXPORT const casadi_int* jac_{name}_sparsity_out(casadi_int i) {{
  if (!{name}_sp_J_ready) {name}_make_sp();
  return i == 0 ? {name}_sp_J : 0;
}}
EXPORT int jac_{name}_work(casadi_int* sz_arg, casadi_int* sz_res, casadi_int* sz_iw, casadi_int* sz_w) {{
  if (sz_arg) *sz_arg = 2; if (sz_res) *sz_res = 1; if (sz_iw) *sz_iw = 0; if (sz_w) *sz_w = 0;
  return 0;
}}
/* jac_jac_{name}: (P, d, J) -> (dvec(J)/dP [{n} * {n3} x {n3}], dvec(J)/dd [zero]); the entry
   J[i, 3i+a] sits at row i + {n} (3i + a) of vec(J) */
static casadi_int* {name}_sp_H = NULL;
static casadi_int* {name}_sp_Z = NULL;
static void {name}_make_sp_H(void) {{
  static casadi_int H[2 + {n3} + 1 + 3 * {n3}];
  static casadi_int Z[2 + {n} + 1];
  H[0] = (casadi_int){n} * {n3}; H[1] = {n3};
  for (casadi_int c = 0; c <= {n3}; ++c) H[2 + c] = 3 * c;
  for (casadi_int c = 0; c < {n3}; ++c)
    for (int a = 0; a < 3; ++a) H[2 + {n3} + 1 + 3 * c + a] = c / 3 + (casadi_int){n} * (3 * (c / 3) + a);
  Z[0] = (casadi_int){n} * {n3}; Z[1] = {n};
  for (casadi_int c = 0; c <= {n}; ++c) Z[2 + c] = 0;
  {name}_sp_H = H; {name}_sp_Z = Z;
}}
EXPORT int jac_jac_{name}(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem) {{
  if (!rlmm_vals) return 1;
  const double* P = arg[0]; double* H = res[0];
  if (!H) return 0;
  for (casadi_int i = 0; i < {n}; ++i) rlmm_esdf_hess(P + 3 * i, H + 9 * i);
  return 0;
}}
EXPORT casadi_int jac_jac_{name}_n_in(void) {{ return 3; }}
EXPORT casadi_int jac_jac_{name}_n_out(void) {{ return 2; }}
EXPORT const casadi_int* jac_jac_{name}_sparsity_in(casadi_int i) {{
  if (!{name}_sp_J_ready) {name}_make_sp();
  return i == 0 ? {name}_sp_P : (i == 1 ? {name}_sp_d : (i == 2 ? {name}_sp_J : 0));
}}
EXPORT const casadi_int* jac_jac_{name}_sparsity_out(casadi_int i) {{
  if (!{name}_sp_H) {name}_make_sp_H();
  return i == 0 ? {name}_sp_H : (i == 1 ? {name}_sp_Z : 0);
}}
EXPORT int jac_jac_{name}_work(casadi_int* sz_arg, casadi_int* sz_res, casadi_int* sz_iw, casadi_int* sz_w) {{
  if (sz_arg) *sz_arg = 3; if (sz_res) *sz_res = 2; if (sz_iw) *sz_iw = 0; if (sz_w) *sz_w = 0;
  return 0;
}}
"""


def esdf_source(sizes: dict[str, int]) -> str:
    """C source of ESDF externals: ``{name: number of query points}``."""
    return _ESDF_CORE + "".join(_ESDF_FUNC.format(name=k, n=int(n), n3=3 * int(n)) for k, n in sorted(sizes.items()))


# ----------------------------------------------------------------------------- compiling
def compile_library(sources: list[str | Path], tag: str, cflags: tuple[str, ...] = ()) -> Path:
    """Compile C sources (text or paths) into a cached shared library; returns its path.
    ``cflags``: compiler options after ``CFLAGS`` (part of the cache key too)."""
    return compile_library_async(sources, tag, cflags).result()


def compile_library_async(sources: list[str | Path], tag: str, cflags: tuple[str, ...] = ()) -> Future:
    """``compile_library`` in the background: a Future of the library's path (already done
    when the library is cached). Raises ``NativeUnavailable`` now when there is no compiler;
    a compiler error is raised by ``Future.result()``."""
    cc = compiler()
    if cc is None:
        raise NativeUnavailable("no C compiler (cc, gcc or clang) on PATH")
    texts = [Path(s).read_text() if isinstance(s, Path) else s for s in sources]
    flags = (*CFLAGS, *cflags)
    h = hashlib.sha1()
    for t in (*texts, *flags):
        h.update(t.encode())
    out = cache_dir() / f"{tag}_{h.hexdigest()[:16]}.so"
    if _intact(out):
        done: Future = Future()
        done.set_result(out)
        return done
    out.parent.mkdir(parents=True, exist_ok=True)
    return _pool("library").submit(_build, cc, texts, out, tag, flags)


def _build(cc: str, texts: list[str], out: Path, tag: str, flags: tuple[str, ...]) -> Path:
    with open(out.with_suffix(".lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # parallel workers: one compiles, the others wait for it
        if out.exists() and not _intact(out):
            # a truncated or overwritten cache entry (a full disk, a crash of another tool):
            # rebuilt, never loaded
            log.warning("compiled planner library %s is corrupt; rebuilding it", out)
            out.unlink()
        if not out.exists():
            _compile(cc, texts, out, tag, flags)
    return out


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _intact(path: Path) -> bool:
    """The cached library is the one that was compiled: its SHA-256 matches the one written
    beside it at compile time (an entry without one, from older code, must at least load)."""
    if not path.exists():
        return False
    side = path.with_suffix(".sha256")
    try:
        if side.exists():
            return side.read_text().strip() == _digest(path)
        ctypes.CDLL(str(path))
        tmp = side.with_name(f".{side.name}.{os.getpid()}")
        tmp.write_text(_digest(path) + "\n")
        os.replace(tmp, side)
        return True
    except OSError:
        return False


_cc_cpu_s = 0.0  # CPU seconds of the compiler processes this process ran
_CC_CPU_LOCK = threading.Lock()


def compiler_cpu_s() -> float:
    """CPU seconds the C compilers started by this process have used (finished ones): what a
    first run spends compiling, told apart from other child processes (a scene pool)."""
    return _cc_cpu_s


def _cc(args: list[str]) -> tuple[int, str]:
    """Run one compiler process: (exit code, stderr), its CPU time added to ``compiler_cpu_s``."""
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    err = proc.stderr.read()  # until the compiler exits (it holds stderr open until then)
    proc.stderr.close()
    _, status, ru = os.wait4(proc.pid, 0)  # reaps it, with its own resource usage
    proc.returncode = os.waitstatus_to_exitcode(status)
    global _cc_cpu_s
    with _CC_CPU_LOCK:
        _cc_cpu_s += ru.ru_utime + ru.ru_stime
    return proc.returncode, err


def _run_cc(args: list[str], tag: str, small: bool = False) -> None:
    """Run the compiler. At most one large compilation per CPU over every library in
    flight; a ``small`` one (a few kB, about a second) does not queue behind them: the next
    problem's code generation waits for its ESDF library."""
    if small:
        rc, err = _cc(args)
    else:
        with _JOBS:
            rc, err = _cc(args)
    if rc != 0:
        raise NativeUnavailable(f"{args[0]} failed on {tag}: {err.strip()[-800:]}")


def _compile(cc: str, texts: list[str], out: Path, tag: str, flags: tuple[str, ...]) -> None:
    size_mb = sum(len(t) for t in texts) / 1e6
    # a few-kB library compiles in a second: only the large ones are worth a word
    level = logging.INFO if size_mb >= 0.1 else logging.DEBUG
    log.log(level, "compiling the planner's %s library to C (%.1f MB of generated C, %d part(s) on %d CPU(s); once "
            "per code version, about 2.5 CPU-minutes for all the planner's libraries; cached in %s)", tag, size_mb, len(texts), _n_jobs(), out.parent)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(dir=out.parent) as tmp:
        objs = []
        for i, t in enumerate(texts):
            p = Path(tmp) / f"src{i}.c"
            p.write_text(t)
            objs.append((str(p), str(p.with_suffix(".o"))))
        # one object per source, side by side (the largest first: it bounds the wall time)
        order = sorted(range(len(objs)), key=lambda i: -len(texts[i]))
        small = [len(t) < 100_000 for t in texts]
        obj_flags = [f for f in flags if f != "-shared"]  # one source to an object
        futs = [_pool("object").submit(_run_cc, [cc, *obj_flags, "-c", objs[i][0], "-o", objs[i][1]], tag, small[i])
                for i in order[1:]]  # fmt: skip
        _run_cc([cc, *obj_flags, "-c", objs[order[0]][0], "-o", objs[order[0]][1]], tag, small[order[0]])
        for f in futs:
            f.result()
        lib = Path(tmp) / "lib.so"
        _run_cc([cc, *flags, *(o for _, o in objs), "-o", str(lib), "-lm"], tag, small=True)
        side = Path(tmp) / "lib.sha256"
        side.write_text(_digest(lib) + "\n")
        os.replace(side, out.with_suffix(".sha256"))  # before the library: a reader checks it against this
        os.replace(lib, out)  # atomic: a reader never sees a half-written library
    log.log(level, "compiled the planner's %s library in %.0f s", tag, time.perf_counter() - t0)


def load(path: Path) -> ctypes.CDLL:
    """The library's handle (``dlopen`` of one path is one instance per process, so the grid
    set here is the grid CasADi's externals from the same file read)."""
    key = str(path)
    if key not in _LOADED:
        lib = ctypes.CDLL(key)
        lib.rlmm_esdf_set.argtypes = [ctypes.c_void_p, ctypes.c_longlong, ctypes.c_longlong, ctypes.c_longlong,
                                      ctypes.c_double, ctypes.c_double, ctypes.c_double, ctypes.c_double]  # fmt: skip
        lib.rlmm_esdf_set.restype = None
        _LOADED[key] = lib
    return _LOADED[key]


def set_grid(lib: ctypes.CDLL, esdf) -> None:
    """Point the library's ESDF lookups at ``esdf`` (the caller keeps ``esdf`` alive)."""
    v = esdf.values
    if not (v.flags["C_CONTIGUOUS"] and v.dtype == np.float64):
        raise ValueError("ESDF values must be C-contiguous float64")
    nx, ny, nz = esdf.shape
    o = esdf.origin
    lib.rlmm_esdf_set(v.ctypes.data, nx, ny, nz, float(o[0]), float(o[1]), float(o[2]), float(esdf.resolution))


class CompiledFunction:
    """A CasADi-generated C function of a loaded library, called through ctypes.

    Why: calling a compiled CasADi ``external`` from Python costs 60-100 us of argument
    conversion; the generated C function itself (``int name(arg, res, iw, w, mem)``) is
    called here with preallocated buffers for a few microseconds. The outputs are numpy
    arrays owned by this object and overwritten by the next call (copy what you keep);
    inputs must be C-contiguous float64 arrays of the function's input sizes (dense), and a
    caller that reads the ESDF points the library at its grid first (``set_grid``). One
    instance per thread: the buffers are not shared safely."""

    def __init__(self, lib: ctypes.CDLL, fn) -> None:
        """``fn``: the ``casadi.Function`` that was code-generated into ``lib`` (its name and
        output sparsities; outputs are returned as their nonzeros, column-major)."""
        name = fn.name()
        self.name = name
        self._c = getattr(lib, name)
        self._c.argtypes = [ctypes.c_void_p] * 4 + [ctypes.c_int]
        self._c.restype = ctypes.c_int
        sz = [ctypes.c_longlong() for _ in range(4)]
        getattr(lib, name + "_work")(*(ctypes.byref(s) for s in sz))
        n_arg, n_res, n_iw, n_w = (max(int(s.value), 1) for s in sz)
        self.n_in = fn.n_in()
        self._in_sizes = [fn.sparsity_in(i).nnz() for i in range(self.n_in)]
        self.outputs = [np.zeros(fn.sparsity_out(i).nnz()) for i in range(fn.n_out())]
        self._iw, self._w = np.zeros(n_iw, np.int64), np.zeros(n_w)
        self._arg, self._res = (ctypes.c_void_p * n_arg)(), (ctypes.c_void_p * n_res)()
        for i, o in enumerate(self.outputs):
            self._res[i] = o.ctypes.data
        checkout = getattr(lib, name + "_checkout", None)
        self._mem = int(checkout()) if checkout is not None else 0
        self._ptrs = (self._arg, self._res, self._iw.ctypes.data, self._w.ctypes.data, self._mem)

    def __call__(self, *inputs: np.ndarray) -> list[np.ndarray]:
        if len(inputs) != self.n_in:
            raise TypeError(f"{self.name} takes {self.n_in} inputs, got {len(inputs)}")
        for i, a in enumerate(inputs):
            if a.dtype != np.float64 or not a.flags["C_CONTIGUOUS"] or a.size != self._in_sizes[i]:
                raise ValueError(f"{self.name}: input {i} must be {self._in_sizes[i]} contiguous float64 values")
            self._arg[i] = a.ctypes.data
        if self._c(*self._ptrs):
            raise RuntimeError(f"{self.name}: evaluation failed")
        return self.outputs
