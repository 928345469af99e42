"""The trajectory NLP's Gauss-Newton Hessian against finite differences of its exact gradient."""

import numpy as np
import pytest

from planner import costs as C
from planner.backend import native
from planner.backend.nlp import TrajectoryNLP
from planner.config import PlannerConfig
from planner.errors import PlannerUserError

pytestmark = pytest.mark.skipif(native.compiler() is None, reason="no C compiler")


@pytest.fixture(scope="module")
def converged(planner, solved):
    """A converged plan (``solved``, tests/planner/conftest.py) and the solver's functions at
    its solution."""
    assert planner.nlp.backend == "native" and planner.cfg.hessian == "gauss-newton"
    ok = [(t, p) for t, p in solved if p.success]
    assert ok, "no converged plan on the test scene"
    task, plan = ok[0]
    nlp = planner.nlp
    o = nlp.cfg.converged
    solver = nlp._solver(o.max_iter, o.tol, o.acceptable_tol, o.acceptable_iter, o.max_cpu_time, o.obj_change_tol)
    p = nlp.param_vector(task.start_q, task.target_goal_points, plan.duration_s, plan.guess)
    return nlp, solver, nlp.guess_to_x(plan.q), p


def _fd_jacobian(fn, x, h=1e-6):
    cols = []
    for i in range(x.size):
        e = np.zeros_like(x)
        e[i] = h
        cols.append((fn(x + e) - fn(x - e)) / (2 * h))
    return np.stack(cols, axis=1)


def _full(H):
    H = np.asarray(H.full())
    return H + np.triu(H, 1).T


@pytest.mark.slow
def test_cost_hessian_matches_finite_differences_at_a_solution(converged):
    """At a converged plan the residuals the model drops are small: the model must match the
    exact cost Hessian closely (a wrong scale or block placement shows up as O(1) error)."""
    nlp, solver, x, p = converged
    grad = solver.get_function("nlp_grad_f")
    hess = solver.get_function("nlp_hess_l")
    H = _full(hess(x, p, 1.0, np.zeros(nlp.lbg.size)))
    H_fd = _fd_jacobian(lambda z: np.asarray(grad(z, p)[1]).ravel(), x)
    H_fd = (H_fd + H_fd.T) / 2
    assert np.linalg.norm(H - H_fd) / np.linalg.norm(H_fd) < 2e-2
    # banded over the knots: nothing couples arm joints of knots more than two apart (the
    # base variables are coupled by the constant-speed term, whose mean spans all segments)
    n1 = nlp.cfg.knots - 1
    knot = np.concatenate([np.repeat(np.arange(n1), 3), np.repeat(np.arange(n1), 6)])
    arm = np.arange(knot.size) >= 3 * n1
    far = (np.abs(knot[:, None] - knot[None, :]) > 2) & arm[:, None] & arm[None, :]
    assert far.any() and np.abs(H[far]).max() == 0.0


@pytest.mark.slow
def test_constraint_hessians_are_exact(converged):
    """``hess_lag`` is linear in the multipliers: with lam_f = 0 and one multiplier set it is
    that constraint's Hessian, which the model takes exactly."""
    nlp, solver, x, p = converged
    jac_g = solver.get_function("nlp_jac_g")
    hess = solver.get_function("nlp_hess_l")
    n1 = nlp.cfg.knots - 1
    rows = {"no-slip": 3, "curvature": n1 + 5, "linear speed": 2 * n1 + 7, "goal": nlp.lbg.size - 2, "goal rotation": nlp.lbg.size - 1}
    for name, i in rows.items():
        lam = np.zeros(nlp.lbg.size)
        lam[i] = 1.0
        H = _full(hess(x, p, 0.0, lam))
        H_fd = _fd_jacobian(lambda z: np.asarray(jac_g(z, p)[1].full())[i], x)
        scale = max(np.abs(H_fd).max(), 1e-6)
        assert np.abs(H - (H_fd + H_fd.T) / 2).max() / scale < 1e-4, name


def test_gauss_newton_weight_is_phis_curvature_in_the_buffer_and_positive_inside():
    d = np.array([-0.2, -0.01, 0.0, 0.01, 0.049, 0.05, 0.3])
    w = C.collision_penalty_gn_weight(d)
    h = 1e-5
    exact = (C.collision_penalty(d + h) - 2 * C.collision_penalty(d) + C.collision_penalty(d - h)) / h**2
    in_buffer = (d > h) & (d < C.EPS_C - h)
    assert np.allclose(w[in_buffer], exact[in_buffer], rtol=1e-4)
    assert (w[d < 0] > 0).all() and np.all(np.diff(w[d <= 0]) > 0)  # grows toward the surface
    assert w[d >= C.EPS_C].tolist() == [0.0, 0.0]
    # continuous at contact: rho = sqrt(2 Phi), rho'^2 from both sides
    assert C.collision_penalty_gn_weight(np.array([-1e-9]))[0] == pytest.approx(1 / C.EPS_C, rel=1e-6)


def test_interpreted_back_end_uses_limited_memory_and_bad_names_are_user_errors(robot):
    nlp = TrajectoryNLP(robot, PlannerConfig(backend="python"))
    assert nlp.backend == "python" and "hess_lag" not in nlp.problem.base_opts
    assert nlp.problem.base_opts["ipopt.hessian_approximation"] == "limited-memory"
    with pytest.raises(PlannerUserError, match="hessian"):
        PlannerConfig(hessian="bfgs")


@pytest.mark.slow
def test_the_goal_rotation_row_is_the_turn_against_its_tolerance(converged, solved, robot):
    """The last constraint row bounds the tool's turn: for targets turned about the goal points'
    principal axis through their centroid (the axis that moves them least), the row is
    (1 - cos phi) / (1 - cos tol), so it is <= 1 exactly when phi <= goal_rotation_tolerance_deg."""
    import math

    from planner.robot import kinematics as K

    nlp, solver, x, _ = converged
    task, plan = next((t, p) for t, p in solved if p.success)  # the plan ``converged`` holds
    P = K.goal_points(robot, plan.q[-1][None])[0]  # [G, 3] where the plan's tool ends
    c = P.mean(axis=0)
    M = (P - c).T @ (P - c) / len(P)
    n = np.linalg.eigh(M)[1][:, -1]
    tol = math.radians(nlp.cfg.goal_rotation_tolerance_deg)
    g_fn = solver.get_function("nlp_g")
    for deg in (5.0, 14.0, 16.0, 25.0):
        phi = math.radians(deg)
        Kx = np.array([[0, -n[2], n[1]], [n[2], 0, -n[0]], [-n[1], n[0], 0]])
        R = np.eye(3) + math.sin(phi) * Kx + (1 - math.cos(phi)) * Kx @ Kx  # Rodrigues
        target = c + (P - c) @ R.T + np.array([0.003, -0.002, 0.001])  # a turn and a small shift
        p = nlp.param_vector(task.start_q, target, plan.duration_s, plan.guess)
        row = float(np.asarray(g_fn(x, p)).ravel()[-1])
        assert row == pytest.approx((1 - math.cos(phi)) / (1 - math.cos(tol)), rel=1e-6), deg
