"""The compiled back end against its references: numpy for the ESDF, the interpreted NLP."""

import casadi as ca
import numpy as np
import pytest

from planner.backend import native
from planner.backend.nlp import TrajectoryNLP
from planner.backend.problem import ESDFProblem
from planner.config import PlannerConfig
from planner.errors import PlannerUserError

pytestmark = pytest.mark.skipif(native.compiler() is None, reason="no C compiler")


@pytest.fixture(scope="module")
def esdf_lib(proc_scene):
    n = 400
    path = native.compile_library([native.esdf_source({"esdf_test": n})], "esdf_test")
    native.set_grid(native.load(path), proc_scene.esdf)
    return ca.external("esdf_test", str(path)), n


def _points(esdf, n, seed=0):
    """Points over the grid and 0.3 m beyond it on every side (the clamped region)."""
    rng = np.random.default_rng(seed)
    lo, hi = esdf.origin - 0.3, esdf.upper + 0.3
    return rng.uniform(lo, hi, size=(n, 3))


def test_c_esdf_values_and_gradients_equal_numpy(esdf_lib, proc_scene):
    f, n = esdf_lib
    e = proc_scene.esdf
    P = _points(e, n)
    d_ref, g_ref = e.query_grad(P)
    d = np.asarray(f(P.T)).ravel()
    Pm = ca.MX.sym("P", 3, n)
    J = ca.Function("J", [Pm], [ca.jacobian(f(Pm), Pm)])(P.T).sparse()
    g = np.stack([J[i, 3 * i : 3 * i + 3].toarray().ravel() for i in range(n)])
    assert np.abs(d - d_ref).max() < 1e-12
    assert np.abs(g - g_ref).max() < 1e-10
    assert (np.abs(d_ref) > 0.05).mean() > 0.5  # the points do see obstacles and free space


def test_c_esdf_hessian_matches_finite_differences(esdf_lib, proc_scene):
    f, n = esdf_lib
    e = proc_scene.esdf
    P = _points(e, n, seed=1)
    # stay off cell faces so central differences see one trilinear piece
    u = (P - e.origin) / e.resolution
    P = e.origin + e.resolution * (np.floor(u) + np.clip(u - np.floor(u), 0.2, 0.8))
    w = np.random.default_rng(2).normal(size=n)
    Pm = ca.MX.sym("P", 3, n)
    H = ca.Function("H", [Pm], [ca.hessian(ca.mtimes(f(Pm), ca.DM(w)), Pm)[0]])(P.T).sparse()
    h = 1e-5
    worst = 0.0
    for i in range(0, n, 7):
        for b in range(3):
            dp = np.zeros(3)
            dp[b] = h
            g1 = e.query_grad((P[i] + dp)[None])[1][0]
            g0 = e.query_grad((P[i] - dp)[None])[1][0]
            fd = w[i] * (g1 - g0) / (2 * h)
            an = np.array([H[3 * i + a, 3 * i + b] for a in range(3)])
            worst = max(worst, float(np.abs(fd - an).max()))
    assert worst < 1e-6


@pytest.mark.slow
def test_native_and_interpreted_trajectory_nlps_agree(robot, proc_scene):
    """Same objective at the guess and the same iterates: the generated C is the same problem
    (both with L-BFGS; the interpreted back end has no Gauss-Newton Hessian)."""
    nat = TrajectoryNLP(robot, PlannerConfig(backend="native", hessian="limited-memory"))
    py = TrajectoryNLP(robot, PlannerConfig(backend="python"))
    assert (nat.backend, py.backend) == ("native", "python")
    rng = np.random.default_rng(0)
    Kn = nat.cfg.knots
    free = proc_scene.floor.sample_free(2, rng, band="body")
    t = np.linspace(0, 1, Kn)[:, None]
    guess = np.zeros((Kn, 9))
    guess[:, :2] = free[0] + t * (free[1] - free[0])
    guess[:, 2] = np.arctan2(*(free[1] - free[0])[::-1])
    guess[:, 3:] = [0.0, 1.2, -1.2, 0.0, 0.2, 0.0]
    guess[:, 4] += 0.5 * t[:, 0]
    goal = np.asarray(robot.goal_points_local) + guess[-1, :3] + [0.3, 0.0, 0.6]
    out = {}
    for name, nlp in (("nat", nat), ("py", py)):
        p = nlp.param_vector(guess[0], goal, 8.0, guess)
        x0 = nlp.guess_to_x(guess)
        res = []
        for it in (0, 3):
            s = nlp._solver(it, 1e-8, 1e3, 100, 60.0, 1e-12)
            sol = s(proc_scene.esdf, x0=x0, p=p, lbx=nlp.lbx, ubx=nlp.ubx, lbg=nlp.lbg, ubg=nlp.ubg)
            res.append((float(sol["f"]), np.asarray(sol["x"]).ravel()))
        out[name] = res
    (f0n, _), (_, x3n) = out["nat"]
    (f0p, _), (_, x3p) = out["py"]
    assert abs(f0n - f0p) <= 1e-9 * max(1.0, abs(f0p))
    assert np.abs(x3n - x3p).max() < 1e-6


@pytest.mark.slow
def test_libraries_are_cached_by_source(tmp_path, monkeypatch):
    monkeypatch.setenv("RLMM_CACHE_DIR", str(tmp_path))
    src = native.esdf_source({"esdf_c": 3})
    a = native.compile_library([src], "t")
    mtime = a.stat().st_mtime_ns
    assert native.compile_library([src], "t") == a and a.stat().st_mtime_ns == mtime
    b = native.compile_library([native.esdf_source({"esdf_c": 4})], "t")
    assert b != a and b.exists()
    assert not list(tmp_path.rglob("*.c"))  # sources live in a temporary directory only


def test_a_library_s_own_compiler_options_reach_the_compiler_and_its_cache_key(tmp_path, monkeypatch):
    """``cflags`` (the trajectory NLP's ``TRAJ_CFLAGS``) come after ``CFLAGS`` on every
    compiler call of that library, and only there; they are part of the cache key."""
    from planner.backend.nlp import TRAJ_CFLAGS

    monkeypatch.setenv("RLMM_CACHE_DIR", str(tmp_path))
    calls = []
    real = native._cc
    monkeypatch.setattr(native, "_cc", lambda args: calls.append(args) or real(args))
    src = native.esdf_source({"esdf_c": 3})
    a = native.compile_library([src], "t")
    n = len(calls)
    b = native.compile_library([src], "t", TRAJ_CFLAGS)
    assert a != b and a.exists() and b.exists() and n == 2 and len(calls) == 4  # an object and the link, each
    assert all(not set(TRAJ_CFLAGS) & set(c) for c in calls[:n])
    assert all(set(TRAJ_CFLAGS) <= set(c) and c.index(TRAJ_CFLAGS[0]) > c.index(native.CFLAGS[0]) for c in calls[n:])


def test_sources_compile_to_separate_objects_in_the_background(tmp_path, monkeypatch):
    """Each source is its own object (compiled side by side), linked into one library:
    a function in one source calls one in another; a compiler error comes out of the
    Future's result, with the compiler's message."""
    import ctypes

    monkeypatch.setenv("RLMM_CACHE_DIR", str(tmp_path))
    big = "double rlmm_t_g(double x) { return 2.0 * x; }\n" + "/* padding */\n" * 8000  # a "large" source (> 100 kB)
    fut = native.compile_library_async(["double rlmm_t_g(double); double rlmm_t_f(double x) { return rlmm_t_g(x) + 1.0; }", big], "t")
    lib = ctypes.CDLL(str(fut.result(timeout=120)))
    lib.rlmm_t_f.restype, lib.rlmm_t_f.argtypes = ctypes.c_double, [ctypes.c_double]
    assert lib.rlmm_t_f(3.0) == 7.0
    bad = native.compile_library_async(["int rlmm_t_broken( { return 0; }"], "t")
    with pytest.raises(native.NativeUnavailable, match="failed on t"):
        bad.result(timeout=120)
    assert not list(tmp_path.rglob("t_*.so")) or len(list(tmp_path.rglob("t_*.so"))) == 1  # nothing half-written


def test_without_a_compiler_auto_falls_back_and_native_is_a_clear_error(monkeypatch, robot):
    monkeypatch.setattr(native, "compiler", lambda: None)
    x = ca.MX.sym("x", 3)

    def make(fns):
        return {"x": x, "f": ca.sumsqr(fns["esdf_q"](x)), "p": ca.MX.sym("p", 0)}

    pb = ESDFProblem("fb", make, {"esdf_q": 1}, {"ipopt.print_level": 0, "print_time": False}, "auto")
    assert pb.backend == "python"
    with pytest.raises(PlannerUserError, match="native"):
        ESDFProblem("fb", make, {"esdf_q": 1}, {}, "native")
    with pytest.raises(PlannerUserError, match="backend"):
        ESDFProblem("fb", make, {"esdf_q": 1}, {}, "gpu")
