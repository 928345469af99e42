"""The IK's trust-region Newton method (planner.backend.newton) and the compiled functions
it calls, against independent references: scipy's L-BFGS-B, finite differences, the
numpy kinematics and ESDF, and CasADi's own evaluation of the same graph."""

import casadi as ca
import numpy as np
import pytest
from scipy.optimize import minimize, minimize_scalar

from planner import costs as C
from planner.backend import native
from planner.backend.newton import BoxNewton, CompiledNewton
from planner.frontend import ik as IKM
from planner.robot import kinematics as K
from planner.tasks import robot_clearance


def _numpy_problem(f, grad, hess):
    """``fgh`` / ``f`` callables in the shape BoxNewton expects (arrays in lists)."""

    def fgh(x, p):
        return [np.array([f(x)]), grad(x), hess(x).ravel(order="F"), np.array([x[0]])]

    return fgh, lambda x, p: [np.array([f(x)])]


def _rosenbrock():
    f = lambda x: (1 - x[0]) ** 2 + 100 * (x[1] - x[0] ** 2) ** 2
    g = lambda x: np.array([-2 * (1 - x[0]) - 400 * x[0] * (x[1] - x[0] ** 2), 200 * (x[1] - x[0] ** 2)])
    h = lambda x: np.array([[2 - 400 * (x[1] - 3 * x[0] ** 2), -400 * x[0]], [-400 * x[0], 200.0]])
    return f, g, h


INF = np.full(2, np.inf)


def test_unbounded_rosenbrock_reaches_its_minimum():
    fgh, f = _numpy_problem(*_rosenbrock())
    r = BoxNewton(fgh, f, 2, max_iter=100).solve(np.array([-1.2, 1.0]), np.zeros(0), -INF, INF)
    assert r.status in ("converged", "stalled")
    np.testing.assert_allclose(r.x, [1.0, 1.0], atol=1e-6)
    assert r.aux[0][0] == r.x[0]  # the further outputs are those of the returned iterate


@pytest.mark.parametrize("x0", [[-1.2, 1.0], [0.2, 0.1], [0.5, -0.4]])
def test_a_bound_constrained_minimum_matches_scipy(x0):
    """The box cuts off (1, 1); the minimum lies on y = 0.3, where scipy's bounded scalar
    search finds it (on [0, 0.6]: a second, higher local minimum lies at x < 0). L-BFGS-B
    (scipy) must not find a lower point."""
    f, g, h = _rosenbrock()
    fgh, fo = _numpy_problem(f, g, h)
    lb, ub = np.array([-2.0, -1.0]), np.array([0.6, 0.3])
    r = BoxNewton(fgh, fo, 2, max_iter=100).solve(np.array(x0), np.zeros(0), lb, ub)
    edge = minimize_scalar(lambda x: f([x, 0.3]), bounds=(0.0, 0.6), method="bounded", options={"xatol": 1e-10})
    np.testing.assert_allclose(r.x, [edge.x, 0.3], atol=1e-6)
    lbfgsb = minimize(f, x0, jac=g, method="L-BFGS-B", bounds=list(zip(lb, ub)))
    assert r.f <= lbfgsb.fun + 1e-12
    assert np.all(r.x >= lb) and np.all(r.x <= ub)


def test_an_indefinite_start_still_descends():
    """At a saddle-like start the Newton step of the raw Hessian climbs; |H| descends."""
    f = lambda x: x[0] ** 4 - 2 * x[0] ** 2 + x[1] ** 2
    g = lambda x: np.array([4 * x[0] ** 3 - 4 * x[0], 2 * x[1]])
    h = lambda x: np.array([[12 * x[0] ** 2 - 4, 0.0], [0.0, 2.0]])
    fgh, fo = _numpy_problem(f, g, h)
    r = BoxNewton(fgh, fo, 2, max_iter=50).solve(np.array([0.05, 1.0]), np.zeros(0), -INF, INF)
    np.testing.assert_allclose(r.x, [1.0, 0.0], atol=1e-6)


def test_stop_ends_at_the_first_iterate_it_accepts():
    fgh, f = _numpy_problem(*_rosenbrock())
    seen = []

    def stop(x, aux, it):
        seen.append(it)
        return it == 3

    r = BoxNewton(fgh, f, 2, max_iter=100).solve(np.array([-1.2, 1.0]), np.zeros(0), -INF, INF, stop)
    assert (r.status, r.iterations, seen) == ("stopped", 3, [0, 1, 2, 3])


def test_slow_progress_gives_up_and_the_cap_binds():
    """f = 1 + x^4: a Newton step keeps about 2/3 of x, so over iterations 3-6 f falls by
    about x_3^4 = 0.8 % of f (slow at 1 %) and over 9-12 by 5e-7 (progress at 1e-9)."""
    fgh, f = _numpy_problem(lambda x: 1 + x[0] ** 4, lambda x: 4 * x ** 3, lambda x: 12 * x.reshape(1, 1) ** 2)
    x0, inf = np.array([1.0]), np.array([np.inf])
    capped = BoxNewton(fgh, f, 1, max_iter=4).solve(x0, np.zeros(0), -inf, inf)
    assert (capped.status, capped.iterations) == ("max_iter", 4)
    kept = BoxNewton(fgh, f, 1, max_iter=12, slow_window=3, slow_rtol=1e-9).solve(x0, np.zeros(0), -inf, inf)
    assert kept.status == "max_iter"
    slow = BoxNewton(fgh, f, 1, max_iter=12, slow_window=3, slow_rtol=1e-2).solve(x0, np.zeros(0), -inf, inf)
    assert (slow.status, slow.iterations) == ("slow", 6)  # judged once two windows have run


# ----------------------------------------------------------------------------- the IK's compiled functions
needs_compiler = pytest.mark.skipif(native.compiler() is None, reason="no C compiler")


@pytest.fixture(scope="module")
def ik_fns(planner, proc_scene):
    ik = planner.ik
    if ik.newton is None:
        pytest.skip("the compiled back end is not available")
    ik.problem.bind(proc_scene.esdf)
    return ik, ik.problem.compiled("ik_fgh"), ik.problem.compiled("ik_f")


def _random_configs(ik, proc_scene, n, seed=0):
    rng = np.random.default_rng(seed)
    lo, hi = proc_scene.esdf.origin[:2] + 0.5, proc_scene.esdf.upper[:2] - 0.5
    q = np.zeros((n, 9))
    q[:, :2] = rng.uniform(lo, hi, (n, 2))
    q[:, 2] = rng.uniform(-np.pi, np.pi, n)
    q[:, 3:] = rng.uniform(ik.robot.arm_lower, ik.robot.arm_upper, (n, 6))
    return q, rng


@needs_compiler
@pytest.mark.slow
def test_compiled_ik_outputs_equal_the_numpy_kinematics_and_esdf(ik_fns, proc_scene):
    ik, fgh, f = ik_fns
    q, rng = _random_configs(ik, proc_scene, 20)
    for qi in q:
        gp = K.goal_points(ik.robot, qi + rng.normal(0, 0.05, 9))  # a goal near, not at, this configuration
        p = np.concatenate([gp.T.reshape(-1, order="F"), qi])
        out = fgh(qi, p)
        assert out[3][0] == pytest.approx(float(C.goal_distance(K.goal_points(ik.robot, qi), gp)), abs=1e-10)
        assert out[4][0] == pytest.approx(robot_clearance(ik.robot, proc_scene.esdf, qi), abs=1e-10)
        assert f(qi, p)[0][0] == pytest.approx(out[0][0], rel=1e-12)


@needs_compiler
@pytest.mark.slow
def test_compiled_ik_gradient_and_hessian_match_finite_differences(ik_fns, proc_scene):
    ik, fgh, f = ik_fns
    q, rng = _random_configs(ik, proc_scene, 6, seed=1)
    h = 1e-6
    for qi in q:
        p = np.concatenate([K.goal_points(ik.robot, qi + rng.normal(0, 0.05, 9)).T.reshape(-1, order="F"), qi])
        out = fgh(qi, p)
        g, H = out[1].copy(), out[2].reshape(9, 9).copy()
        g_fd = np.array([(f(qi + h * e, p)[0][0] - f(qi - h * e, p)[0][0]) / (2 * h) for e in np.eye(9)])  # floats: no aliasing
        H_fd = np.stack([(fgh(qi + h * e, p)[1].copy() - fgh(qi - h * e, p)[1]) / (2 * h) for e in np.eye(9)])
        np.testing.assert_allclose(g, g_fd, rtol=1e-4, atol=1e-4 * (1 + np.abs(g).max()))
        np.testing.assert_allclose(H, H_fd, rtol=1e-3, atol=1e-3 * (1 + np.abs(H).max()))
        np.testing.assert_allclose(H, H.T, atol=1e-9)


@needs_compiler
@pytest.mark.slow
def test_compiled_call_equals_casadis_own_evaluation_and_checks_its_inputs(ik_fns, proc_scene):
    ik, fgh, f = ik_fns
    fn = ik.problem._functions["ik_fgh"]  # the CasADi Function that was generated into the library
    # CasADi evaluates it with the ESDF external of its own library: point that one at the grid
    esdf_lib = native.compile_library([native.esdf_source({ik._esdf_name: ik.robot.spheres.count})], "esdf")
    native.set_grid(native.load(esdf_lib), proc_scene.esdf)
    q, _ = _random_configs(ik, proc_scene, 3, seed=2)
    p = np.concatenate([K.goal_points(ik.robot, q[0]).T.reshape(-1, order="F"), q[1]])
    ref = fn(q[2], p)  # CasADi's virtual machine, the ESDF through its external
    out = fgh(q[2], p)
    for a, b in zip(out, ref):
        np.testing.assert_allclose(a, np.asarray(ca.DM(b).nonzeros()), rtol=1e-12, atol=1e-12)
    with pytest.raises(ValueError, match="input 0"):
        fgh(q[2][:8].copy(), p)
    with pytest.raises(TypeError, match="2 inputs"):
        fgh(q[2])


@needs_compiler
@pytest.mark.slow
def test_newton_ik_solutions_pass_the_independent_checks(planner, proc_scene, robot):
    """Accepted IK answers: the goal reached (numpy FK), spheres within the allowance (numpy
    ESDF) and no contact in the exact geometry (python-fcl)."""
    world = proc_scene.collision_world()
    from planner.quality import Checker

    checker = Checker(robot, world)
    found = 0
    for seed in range(12):
        task = planner.make_task(proc_scene, np.random.default_rng(500 + seed), "t", seed)
        if task is None:
            continue
        q = task.goal_q
        found += 1
        assert float(C.goal_distance(K.goal_points(robot, q), task.target_goal_points)) <= IKM.GOAL_TOL_M
        assert robot_clearance(robot, proc_scene.esdf, q) >= IKM.CLEARANCE_MIN_M
        assert not world.in_collision(checker.rcm, q)
        assert np.all(q[3:] >= robot.arm_lower - 1e-12) and np.all(q[3:] <= robot.arm_upper + 1e-12)
    assert found >= 3


@pytest.mark.parametrize("gate", [None, (0.5, -1.0, 2)])
def test_the_gate_asks_stop_only_where_it_opens(gate):
    fgh, f = _numpy_problem(*_rosenbrock())  # aux[0] = x[0]; a second aux column for the gate
    fgh2 = lambda x, p: [*fgh(x, p), np.array([0.0])]
    asked = []
    r = BoxNewton(fgh2, f, 2, max_iter=30, gate=gate).solve(np.array([-1.2, 1.0]), np.zeros(0), -INF, INF,
                                                            lambda x, aux, it: asked.append((it, aux[0][0])) or False)
    its = [it for it, _ in asked]
    if gate is None:
        assert its == list(range(r.iterations + 1))  # every iterate, x0 and the last included
    else:
        assert all(a <= 0.5 for _, a in asked) and all(b - a >= 2 for a, b in zip(its, its[1:]))
        assert its[0] == 0 and len(its) >= 3  # x0 (x = -1.2) and later iterates below 0.5 were asked
        assert r.x[0] > 0.5 and its[-1] < r.iterations  # the end, past the gate, was not


@needs_compiler
@pytest.mark.slow
def test_the_c_loop_follows_the_numpy_reference(ik_fns, proc_scene):
    """CompiledNewton (box_newton.c) against BoxNewton over the same compiled functions, on
    IK seeds of real targets: the same status, iterations and answer."""
    ik, fgh, f = ik_fns
    ref = BoxNewton(fgh, f, 9, ik.newton.max_iter, **ik.NEWTON)
    q, rng = _random_configs(ik, proc_scene, 16, seed=3)
    same_path = 0
    for k, qi in enumerate(q):
        gp = K.goal_points(ik.robot, qi)
        q0 = qi + np.concatenate([rng.normal(0, 0.3, 3), rng.normal(0, 0.4, 6)])
        q0[3:] = np.clip(q0[3:], ik.lbx[3:], ik.ubx[3:])
        p = np.concatenate([gp.T.reshape(-1, order="F"), q0])
        stop = (lambda x, aux, it: it >= 4) if k % 2 else None  # paused and resumed, or not
        a = ref.solve(q0, p, ik.lbx, ik.ubx, stop)
        b = ik.newton.solve(q0, p, ik.lbx, ik.ubx, stop)
        assert (b.status, b.iterations) == (a.status, a.iterations)
        np.testing.assert_allclose(b.x, a.x, atol=1e-7)
        np.testing.assert_allclose(b.aux[0], a.aux[0], atol=1e-9)
        same_path += b.f_evals == a.f_evals
    assert same_path >= 12  # rejected trial steps too, but for rounding at a ratio test's edge


@needs_compiler
@pytest.mark.slow
def test_the_c_loop_checks_its_inputs(ik_fns):
    ik, _, _ = ik_fns
    with pytest.raises(ValueError, match="9 values"):
        ik.newton.solve(np.zeros(8), np.zeros(21), ik.lbx, ik.ubx)
