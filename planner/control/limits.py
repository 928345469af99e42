"""What the tracking controller may command: the robot file's velocity, acceleration and
curvature limits, gathered once (``ControlLimits.from_robot``)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner.robot.model import RobotError, RobotModel


@dataclass(frozen=True)
class ControlLimits:
    """Executable-command limits. Base: unicycle ``v`` (m/s), ``omega`` (rad/s), their
    accelerations, curvature ``|omega| <= kappa_max |v|``; arm: joint position, velocity and
    acceleration limits ``[6]``."""

    v_max: float
    omega_max: float
    a_max: float
    alpha_max: float
    kappa_max: float
    q_lower: np.ndarray  # [6] rad
    q_upper: np.ndarray  # [6] rad
    qd_max: np.ndarray  # [6] rad/s
    qdd_max: np.ndarray  # [6] rad/s^2

    @classmethod
    def from_robot(cls, robot: RobotModel) -> "ControlLimits":
        try:
            lim = cls(robot.max_linear_velocity, robot.max_angular_velocity, robot.max_linear_acceleration,
                      robot.max_angular_acceleration, robot.kappa_max, robot.arm_lower.copy(), robot.arm_upper.copy(),
                      np.asarray(robot.velocity_limit[3:], float).copy(), robot.arm_acceleration_limit)
        except KeyError as e:
            raise RobotError(f"{robot.path}: the tracking controller needs {e.args[0]!r} in the robot file "
                             "([base] max_linear_acceleration_m_s2, max_angular_acceleration_rad_s2; "
                             "[arm] acceleration_limit_rad_s2)") from None
        vals = [lim.v_max, lim.omega_max, lim.a_max, lim.alpha_max, lim.kappa_max]
        if min(vals) <= 0 or np.any(lim.qd_max <= 0) or np.any(lim.qdd_max <= 0):
            raise RobotError(f"{robot.path}: velocity, acceleration and curvature limits must be positive")
        return lim

    @property
    def rate_max(self) -> np.ndarray:
        """[8] speed limit per tracked coordinate: base path (m/s), heading, six joints."""
        return np.concatenate([[self.v_max, self.omega_max], self.qd_max])

    @property
    def accel_max(self) -> np.ndarray:
        """[8] acceleration limit per tracked coordinate (same order as ``rate_max``)."""
        return np.concatenate([[self.a_max, self.alpha_max], self.qdd_max])
