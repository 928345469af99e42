"""An IPOPT problem that reads the scene's ESDF, interpreted or compiled, built once per robot.

Both the trajectory NLP and the whole-body IK are written as ``make_problem(esdf_fns)``: a
function that, given one CasADi ESDF function per query size, returns the MX problem
``{"x", "p", "f", "g"}``. This class picks how those ESDF functions are realized:

* ``native`` : C externals (``native.py``); the whole problem is then code-generated with
  ``generate_dependencies`` and compiled into one cached shared library, which IPOPT calls
  (no Python in the iteration loop);
* ``python`` : the numpy trilinear callback (``esdf_callback.py``) in CasADi's virtual
  machine: slower, but needs no C compiler;
* ``auto``   : ``native`` when a C compiler works, else ``python``.

On the compiled back end ``make_problem`` may add ``"hess_lag"``: a Function ``(x, p, lam_f,
lam_g) -> upper triangle of the Lagrangian's Hessian`` (named ``nlp_hess_l``), generated into
the same library, that replaces IPOPT's Hessian (L-BFGS or CasADi's exact one). It may also
add ``"functions"``: a zero-argument callable returning ``{name: Function}`` of further
functions of the same graph, generated into the library too and called from Python through
``compiled(name)`` (a solver of its own, such as the IK's Newton method). It is called on
the compiled back end only: the interpreted ESDF callback has no second derivatives.

Both read the same grid with the same formula as ``ESDF.query`` (they agree to 1e-14).

The grid is an argument of every solve: ``solver(opts)`` returns a ``GridSolver`` that is
called as ``solve(esdf, x0=..., p=...)``. The compiled externals keep the grid pointer in C
statics of their library, and one library file is one instance per process, shared by every
problem built from the same code (two planners with one configuration); pointing it at the
call's grid right before IPOPT runs, in the same call, makes each result depend on its own
arguments only, whatever was solved before (``tests/planner/test_expert.py`` plans two scenes
alternately).
"""

from __future__ import annotations

import logging
import tempfile
from pathlib import Path
from typing import Callable

import casadi as ca

from planner.config import BACKENDS
from planner.errors import PlannerUserError

from . import native
from .esdf_callback import ESDFCallback, ESDFHolder

log = logging.getLogger(__name__)


class ESDFProblem:
    def __init__(self, tag: str, make_problem: Callable[[dict[str, ca.Function]], dict], sizes: dict[str, int],
                 base_opts: dict, backend: str = "auto", native_opts: dict | None = None,
                 externals: dict[str, str] | None = None, ipopt: bool = True, sources: list[str] | None = None,
                 cflags: tuple[str, ...] = ()) -> None:  # fmt: skip
        """``ipopt=False``: on the compiled back end, generate only ``make_problem``'s
        ``"functions"`` (a caller with a solver of its own; ``solver()`` then fails there).
        ``sources``: further C sources compiled into the problem's library (that solver).
        ``native_opts`` override ``base_opts`` on the compiled back end only (e.g. exact
        Hessians, which the C ESDF provides and the Python callback does not). ``externals``
        are further C functions ``{name: source}`` passed to ``make_problem`` with the ESDF
        functions, on the compiled back end only (``make_problem`` must do without them).
        ``cflags``: compiler options for this problem's library, after ``native.CFLAGS``."""
        if backend not in BACKENDS:
            raise PlannerUserError(f"planner.backend must be one of {BACKENDS}, got {backend!r}")
        self.tag, self.base_opts = tag, dict(base_opts)
        self._solvers: dict[tuple, ca.Function] = {}
        self._esdf = None  # keeps the last call's grid alive while the C code points at it
        self.lib_path: Path | None = None
        self._lib = None
        self._functions: dict[str, ca.Function] = {}
        self._compiled: dict[str, native.CompiledFunction] = {}
        self._ipopt = bool(ipopt)
        self._cflags = tuple(cflags)
        if backend in ("auto", "native"):
            try:
                self.base_opts.update(native_opts or {})
                self._build_native(make_problem, sizes, externals or {}, list(sources or ()))
                self.backend = "native"
                return
            except native.NativeUnavailable as e:
                self.base_opts, self._functions = dict(base_opts), {}
                if backend == "native":
                    raise PlannerUserError(f"planner.backend = 'native' but {e}") from e
                log.warning("compiled planner back end unavailable (%s); using the interpreted one", e)
        self.holder = ESDFHolder()
        self._callbacks = {k: ESDFCallback(k, n, self.holder) for k, n in sizes.items()}  # CasADi holds weak refs
        self.problem = make_problem(self._callbacks)
        self.problem.pop("functions", None)  # compiled-only (see the module docstring)
        if "hess_lag" in self.problem:
            raise ValueError(f"{tag}: a custom hess_lag needs the compiled back end (it is generated into its library)")
        self.backend = "python"

    def _build_native(self, make_problem, sizes: dict[str, int], externals: dict[str, str], sources: list[str]) -> None:
        ext_c = [native.esdf_source(sizes), *externals.values()]
        ext_lib = native.compile_library(ext_c, "esdf")
        fns = {k: ca.external(k, str(ext_lib)) for k in (*sizes, *externals)}
        self.problem = make_problem(fns)
        hess = self.problem.pop("hess_lag", None)
        self._functions = self.problem.pop("functions", dict)()
        if not self._ipopt and not self._functions:
            raise ValueError(f"{self.tag}: ipopt=False needs make_problem's \"functions\"")
        with tempfile.TemporaryDirectory() as tmp:
            srcs = []
            if self._ipopt:
                # with a custom Hessian the prototype must not build CasADi's own (L-BFGS in base_opts)
                proto = ca.nlpsol(self.tag, "ipopt", self.problem, {**self.base_opts, "ipopt.print_level": 0, "print_time": False})
                srcs.append(dependency_source(proto, f"{self.tag}.c", tmp))
            if hess is not None:  # generate_dependencies leaves a custom hess_lag out
                cg = ca.CodeGenerator(f"{self.tag}_hess.c")
                cg.add(hess)
                cg.generate(f"{tmp}/")
                srcs.append(Path(tmp, f"{self.tag}_hess.c").read_text())
            if self._functions:
                cg = ca.CodeGenerator(f"{self.tag}_functions.c")
                for fn in self._functions.values():
                    cg.add(fn)
                cg.generate(f"{tmp}/")
                srcs.append(Path(tmp, f"{self.tag}_functions.c").read_text())
        # compiled in the background: the next problem's code generation (and the next
        # library's compiler) runs meanwhile; the first solve or bind waits for it
        self._lib_future = native.compile_library_async([*srcs, *sources, *ext_c], self.tag, self._cflags)
        if hess is not None:
            self.base_opts["ipopt.hessian_approximation"] = "exact"  # reads nlp_hess_l from the library

    def library(self):
        """The compiled library (ctypes), for callers of its own C functions (``sources``)."""
        return self._native_lib()

    def _native_lib(self):
        """The compiled library, once (waits for its compiler; a compiler error is raised here)."""
        if self._lib is None:
            self.lib_path = self._lib_future.result()
            self._lib = native.load(self.lib_path)
        return self._lib

    def wait(self) -> None:
        """Block until the compiled back end is built (no-op when interpreted)."""
        if self.backend == "native":
            self._native_lib()

    def compiled(self, name: str) -> "native.CompiledFunction | None":
        """A function of ``make_problem``'s ``"functions"`` from the compiled library (one
        caller per name; point it at a grid with ``bind`` first), or None when interpreted."""
        if self.backend != "native" or name not in self._functions:
            return None
        if name not in self._compiled:
            self._compiled[name] = native.CompiledFunction(self._native_lib(), self._functions[name])
        return self._compiled[name]

    def solver(self, opts: dict) -> "GridSolver":
        """The IPOPT instance for these options (cached: instances are reused across solves),
        called as ``solve(esdf, x0=..., p=..., ...)``."""
        if self.backend == "native" and not self._ipopt:
            raise RuntimeError(f"{self.tag}: this problem's library was built without IPOPT (ipopt=False)")
        full = {**self.base_opts, **opts}
        key = tuple(sorted((k, repr(v)) for k, v in full.items()))
        if key not in self._solvers:
            if self.backend == "native":
                self._native_lib()
            src = str(self.lib_path) if self.backend == "native" else self.problem
            self._solvers[key] = GridSolver(self, ca.nlpsol(self.tag, "ipopt", src, full))
        return self._solvers[key]

    def bind(self, esdf) -> None:
        """Point the ESDF functions at ``esdf`` for the evaluations that follow at once."""
        if esdf is None:
            raise ValueError(f"{self.tag}: a solve needs the scene's ESDF")
        self._esdf = esdf
        if self.backend == "native":
            native.set_grid(self._native_lib(), esdf)
        else:
            self.holder.esdf = esdf


def dependency_source(solver: ca.Function, name: str, folder: str) -> str:
    """The C code of ``solver.generate_dependencies(name)``, written into ``folder``.

    ``generate_dependencies`` writes into the process's working directory (CasADi 3.6-3.8
    take no folder), which library code must not change; this is its body (the oracle, then
    every function the solver evaluates, none jit-compiled here) with the folder given as
    ``CodeGenerator.generate``'s prefix: byte-identical code, so cached libraries stay valid."""
    gen = ca.CodeGenerator(name)
    gen.add(solver.oracle())
    for fn in solver.get_function():
        gen.add(solver.get_function(fn))
    gen.generate(f"{folder}/")
    return Path(folder, name).read_text()


class GridSolver:
    """An IPOPT instance whose every call names the grid it reads: ``solve(esdf, **args)``."""

    def __init__(self, problem: ESDFProblem, fn: ca.Function) -> None:
        self._problem, self._fn = problem, fn

    def __call__(self, esdf, **args):
        self._problem.bind(esdf)
        return self._fn(**args)

    def stats(self) -> dict:
        return self._fn.stats()

    def get_function(self, name: str) -> ca.Function:
        """One of the solver's own functions (``nlp_grad_f``, ``nlp_hess_l``, ...), for checks:
        they read the grid of this problem's last solve."""
        return self._fn.get_function(name)
