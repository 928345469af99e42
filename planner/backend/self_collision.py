"""Self-collision penalty terms shared by the trajectory NLP and the whole-body IK.

Two kinds: every arm sphere (bodies beyond the mount) against the base's *boxes* (deck and
riser; their exact
signed distance, since the base's own spheres overshoot the top plate by up to 6 cm and
would always touch the shoulder), and sphere pairs of arm bodies two or more links apart.
Arm spheres overshoot their meshes by 2-6 cm, so a pair may overlap by
``self_collision_slack_m`` before it is penalized; the exact label checks meshes.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from planner import costs as C
from planner.robot.model import BASE_BODY, RobotModel

#: bodies rigidly attached to the base top plate: never checked against the base box
MOUNT_BODIES = ("base", "link00", "link01")


class SelfCollisionTerms:
    def __init__(self, robot: RobotModel, cfg) -> None:
        sp = robot.spheres
        self.robot, self.slack = robot, float(cfg.self_collision_slack_m)
        self.arm_idx = [i for i in range(sp.count) if robot.bodies[sp.body[i]] not in MOUNT_BODIES]
        keep = set(cfg.self_collision_bodies or ())
        pairs = []
        for a, b in robot.self_collision_pairs:
            names = {robot.bodies[a], robot.bodies[b]}
            if BASE_BODY in names or (keep and not names & keep):
                continue
            pairs += [(int(i), int(j)) for i in np.nonzero(sp.body == a)[0] for j in np.nonzero(sp.body == b)[0]]
        self.pairs = pairs
        self.boxes = [(ca.DM((lo + hi) / 2), ca.DM((hi - lo) / 2)) for lo, hi in robot.base_boxes]

    @property
    def count(self) -> int:
        return len(self.arm_idx) * len(self.boxes) + len(self.pairs)

    def __call__(self, Sk, qk):
        """Column of penalties for sphere centres ``Sk`` (3 x S) at configuration ``qk``."""
        sp = self.robot.spheres
        x, y, th = qk[0], qk[1], qk[2]
        c, s = ca.cos(th), ca.sin(th)
        out = []
        for i in self.arm_idx:
            px, py = Sk[0, i] - x, Sk[1, i] - y
            pb = ca.vertcat(c * px + s * py, -s * px + c * py, Sk[2, i])
            for c_box, h_box in self.boxes:
                qd = ca.fabs(pb - c_box) - h_box
                sdf = ca.sqrt(ca.sumsqr(ca.fmax(qd, 0)) + 1e-9) + ca.fmin(ca.mmax(qd), 0)
                out.append(C.collision_penalty(sdf - sp.radius[i]))
        for i, j in self.pairs:
            dist = ca.sqrt(ca.sumsqr(Sk[:, i] - Sk[:, j]) + 1e-9)
            out.append(C.collision_penalty(dist - sp.radius[i] - sp.radius[j] + self.slack))
        return ca.vertcat(*out)
