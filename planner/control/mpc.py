"""A linear time-varying MPC that tracks a timed chunk with executable commands.

Model (continuous, integrated by RK4 over one control period ``dt``): a unicycle base and a
double-integrator arm,

    state  z = [x, y, theta, v, omega, q1..q6, qd1..qd6]      (17)
    input  u = [a, alpha, qdd1..qdd6]                          (8)
    x' = v cos theta,  y' = v sin theta,  theta' = omega,  v' = a,  omega' = alpha,
    q' = qd,  qd' = qdd.

Each control step solves one QP (real-time iteration): the dynamics are linearized around
the previous step's predicted trajectory (shifted by one step), bounds hold on every
predicted state and input (speed, acceleration, joint position / velocity / acceleration),
and the curvature limit ``|omega| <= kappa |v|`` is linear once the drive direction of each
predicted step is fixed (taken from the linearization trajectory, or the reference where
that is at rest); it is softened by a heavily weighted slack so the QP is always feasible.
Whatever the QP returns, ``safe_input`` projects the applied input onto the set that keeps
the next state inside every limit, so the executed motion never exceeds one.

The CasADi QP is built once per (robot limits, settings) and solved with ProxQP (1.2 ms a
step on this machine, against 2.2 ms for OSQP, 3.7 ms DAQP and 19 ms sparse qpOASES on
the same problem).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from planner.control.limits import ControlLimits

NZ, NU = 17, 8
KAPPA_MARGIN = 1.0  # the robot file's kappa_max itself; sampled chords read ~0.3 % high, inside the label tolerance


@dataclass(frozen=True)
class MPCSettings:
    """Rate, horizon and weights (docs/DECISIONS.md says how they were chosen)."""

    rate_hz: float = 10.0
    horizon: int = 10
    w_pos: float = 200.0  # per m^2 of base position error
    w_theta: float = 20.0  # per rad^2 of heading error
    w_q: float = 200.0  # per rad^2 of joint error
    w_v: float = 1.0  # base speed error (m/s)^2 and turn-rate error (rad/s)^2
    w_qd: float = 1.0  # joint speed error
    w_u: float = 0.01  # inputs (accelerations)
    terminal: float = 5.0  # terminal weight multiplier
    w_slack: float = 1e4  # curvature slack (L1 and L2)

    @property
    def dt(self) -> float:
        return 1.0 / self.rate_hz


def _continuous(z, u):
    th, v, om = z[2], z[3], z[4]
    return ca.vertcat(v * ca.cos(th), v * ca.sin(th), om, u[0], u[1], z[11:17], u[2:8])


def rk4(f, z, u, dt: float, substeps: int = 1):
    h = dt / substeps
    for _ in range(substeps):
        k1 = f(z, u)
        k2 = f(z + h / 2 * k1, u)
        k3 = f(z + h / 2 * k2, u)
        k4 = f(z + h * k3, u)
        z = z + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return z


class TrackingMPC:
    """``step(z, ref_z [N, 17], direction [N]) -> u [8]``; ``reset()`` before a new chunk."""

    def __init__(self, limits: ControlLimits, settings: MPCSettings | None = None) -> None:
        self.lim, self.cfg = limits, settings or MPCSettings()
        self.N, self.dt = self.cfg.horizon, self.cfg.dt
        zs, us = ca.SX.sym("z", NZ), ca.SX.sym("u", NU)
        F = rk4(_continuous, zs, us, self.dt)
        self._F = ca.Function("F", [zs, us], [F, ca.jacobian(F, zs), ca.jacobian(F, us)])
        self._plant = ca.Function("plant", [zs, us], [rk4(_continuous, zs, us, self.dt, substeps=8)])
        self._build()
        self.reset()

    # ------------------------------------------------------------------ QP
    def _build(self) -> None:
        N, c, L = self.N, self.cfg, self.lim
        Z = ca.SX.sym("Z", NZ, N)  # z_1..z_N
        U = ca.SX.sym("U", NU, N)  # u_0..u_{N-1}
        S = ca.SX.sym("S", 1, N)  # curvature slack of z_1..z_N
        z0 = ca.SX.sym("z0", NZ)
        Zb = ca.SX.sym("Zb", NZ, N)  # linearization states zbar_0..zbar_{N-1}
        Ub = ca.SX.sym("Ub", NU, N)
        R = ca.SX.sym("R", NZ, N)  # reference of z_1..z_N
        D = ca.SX.sym("D", 1, N)  # drive direction of z_1..z_N: +1, -1 or 0
        q = np.array([c.w_pos, c.w_pos, c.w_theta, c.w_v, c.w_v] + [c.w_q] * 6 + [c.w_qd] * 6)
        g, f = [], 0
        kap = KAPPA_MARGIN * L.kappa_max
        for k in range(N):
            zk = z0 if k == 0 else Z[:, k - 1]
            Fk, Ak, Bk = self._F(Zb[:, k], Ub[:, k])
            g.append(Z[:, k] - (Fk + Ak @ (zk - Zb[:, k]) + Bk @ (U[:, k] - Ub[:, k])))
            v, om = Z[3, k], Z[4, k]
            g.append(om - D[k] * kap * v - S[k])
            g.append(-om - D[k] * kap * v - S[k])
            e = Z[:, k] - R[:, k]
            w = q * (c.terminal if k == N - 1 else 1.0)
            f += ca.dot(w * e, e) + c.w_u * ca.dot(U[:, k], U[:, k]) + c.w_slack * (S[k] + S[k] ** 2)
        w = ca.vertcat(ca.vec(Z), ca.vec(U), ca.vec(S))
        p = ca.vertcat(z0, ca.vec(Zb), ca.vec(Ub), ca.vec(R), ca.vec(D))
        self._qp = ca.qpsol("mpc", "proxqp", {"x": w, "p": p, "f": f, "g": ca.vertcat(*g)},
                            {"error_on_fail": False})
        zlo = np.r_[-np.inf, -np.inf, -np.inf, -L.v_max, -L.omega_max, L.q_lower, -L.qd_max]
        zhi = np.r_[np.inf, np.inf, np.inf, L.v_max, L.omega_max, L.q_upper, L.qd_max]
        ulo, uhi = -L.accel_max, L.accel_max
        self._lbx = np.concatenate([np.tile(zlo, N), np.tile(ulo, N), np.zeros(N)])
        self._ubx = np.concatenate([np.tile(zhi, N), np.tile(uhi, N), np.full(N, np.inf)])
        per = [0.0] * NZ + [-np.inf, -np.inf]
        self._lbg = np.tile(per, N)
        self._ubg = np.zeros(N * (NZ + 2))

    def reset(self) -> None:
        self._Zb = None
        self._Ub = np.zeros((NU, self.N))

    def step(self, z: np.ndarray, ref: np.ndarray) -> np.ndarray:
        """One control step from state ``z`` [17] toward ``ref`` [N, 17] (states of the next N
        steps); returns the input to apply now, already made safe."""
        N = self.N
        if self._Zb is None:  # first step: linearize around the reference, started at z
            Zb = np.vstack([z, ref[:-1]]).T
        else:
            Zb = self._Zb
        Zb = Zb.copy()
        Zb[:, 0] = z
        vb = np.concatenate([Zb[3, 1:], [ref[-1, 3]]])  # predicted v of z_1..z_N
        D = np.where(np.abs(vb) > 1e-3, np.sign(vb), np.sign(np.where(np.abs(ref[:, 3]) > 1e-3, ref[:, 3], 0.0)))
        p = np.concatenate([z, Zb.T.ravel(), self._Ub.T.ravel(), ref.ravel(), D])
        sol = self._qp(p=p, lbx=self._lbx, ubx=self._ubx, lbg=self._lbg, ubg=self._ubg)
        w = np.asarray(sol["x"]).ravel()
        Z = w[: NZ * N].reshape(N, NZ).T
        U = w[NZ * N: NZ * N + NU * N].reshape(N, NU).T
        if not np.all(np.isfinite(U)):
            U = np.zeros_like(U)
            Z = np.repeat(z[:, None], N, axis=1)
        # shift for the next step's linearization
        self._Zb = Z  # next step: zbar_0 <- z_1 (then replaced by the measured state), zbar_k <- z_{k+1}
        self._Ub = np.hstack([U[:, 1:], U[:, -1:]])
        return self.safe_input(z, U[:, 0])

    # ------------------------------------------------------------------ safety
    def safe_input(self, z: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Project ``u`` so the next state keeps every limit (see the module docstring)."""
        L, dt = self.lim, self.dt
        u = np.clip(np.asarray(u, float), -L.accel_max, L.accel_max)
        # arm: speed, then position (with the speed the step ends at) inside the limits
        q, qd = z[5:11], z[11:17]
        qdd = np.clip(u[2:], (-L.qd_max - qd) / dt, (L.qd_max - qd) / dt)
        qdd = np.clip(qdd, 2 * (L.q_lower - q - qd * dt) / dt**2, 2 * (L.q_upper - q - qd * dt) / dt**2)
        u[2:] = np.clip(qdd, -L.qdd_max, L.qdd_max)
        # base: speed inside +-v_max, no sign change inside a step, then the curvature
        v, om = z[3], z[4]
        a = float(np.clip(u[0], (-L.v_max - v) / dt, (L.v_max - v) / dt))
        vn = v + a * dt
        if v * vn < 0:
            a, vn = -v / dt, 0.0
        kap = KAPPA_MARGIN * L.kappa_max
        lo = max(-L.alpha_max, (-kap * abs(vn) - om) / dt)
        hi = min(L.alpha_max, (kap * abs(vn) - om) / dt)
        if lo <= hi:
            u[0], u[1] = a, float(np.clip(u[1], lo, hi))
        else:  # brake speed and turn rate together: their ratio, hence the curvature, is kept
            lam = max(0.0, 1 - L.a_max * dt / abs(v) if v else 0.0, 1 - L.alpha_max * dt / abs(om) if om else 0.0)
            u[0], u[1] = (lam - 1) * v / dt, (lam - 1) * om / dt
        return u

    def plant(self, z: np.ndarray, u: np.ndarray) -> np.ndarray:
        """The executed motion over one period: the same model, integrated finely (8 RK4 steps)."""
        return np.asarray(self._plant(z, u)).ravel()
