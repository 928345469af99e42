"""A reachability map of the arm: which tool heights and approach pitches the gripper can
take at all, so task sampling rejects hopeless targets before running the IK.

The IK (``planner.frontend.ik``) answers "is there a collision-free whole-body
configuration for this tool pose" with up to ``ik_seeds`` IPOPT solves; most of the task
sampler's IK time went to targets no configuration reaches (high shelf boards: 192 of 446
IK calls in 60 candidate tasks, median height 1.12 m, against a reach of about 1.08 m with a
horizontal approach). The base is planar and the mount height fixed, so reachability of a
tool pose depends only on its height, the pitch of its approach axis and the horizontal
distance from the arm's base; the yaw is the base's to choose and the roll the wrist's.

The map is a boolean grid over (height, pitch), filled from FK samples of uniformly drawn
arm configurations whose tool lies at the horizontal distances the IK seeds use, then
dilated by ``dilate`` cells in each direction: samples only find the inside of the
reachable set, so the dilation keeps targets at its edge (which the IK may still reach)
from being rejected. A capability map in the sense of Zacharias et al. (2007), reduced to
the two coordinates that matter for a planar base.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import binary_dilation

from planner.robot import kinematics as K
from planner.robot.model import RobotModel


def approach_pitch(tool_T: np.ndarray) -> np.ndarray:
    """Downward pitch (rad) of the tool's approach (x) axis: 0 horizontal, +pi/2 straight down."""
    a_z = np.asarray(tool_T)[..., 2, 0]
    return np.arcsin(np.clip(-a_z, -1.0, 1.0))


@dataclass(frozen=True)
class ReachMap:
    z0: float
    dz: float
    dp: float
    grid: np.ndarray  # [nz, np] bool: some configuration puts the tool at this (height, pitch)

    @classmethod
    def build(cls, robot: RobotModel, radius: tuple[float, float] = (0.25, 0.6), samples: int = 100_000,
              dz: float = 0.02, dp: float = 0.05, dilate: int = 2, seed: int = 0) -> "ReachMap":  # fmt: skip
        """Sample the arm (fixed seed: the map is the same in every process)."""
        rng = np.random.default_rng(seed)
        q = np.zeros((samples, 9))
        q[:, 3:] = rng.uniform(robot.arm_lower, robot.arm_upper, (samples, 6))
        T = K.tool_pose(robot, q)
        mount = np.asarray(robot.spec["mount"]["xyz_m"], float)
        r = np.hypot(T[:, 0, 3] - mount[0], T[:, 1, 3] - mount[1])
        # the IK moves the base, so tool distances a little outside the seed ring count too
        keep = (r >= max(radius[0] - 0.1, 0.0)) & (r <= radius[1] + 0.15)
        z, p = T[keep, 2, 3], approach_pitch(T[keep])
        z0 = float(min(z.min(), 0.0))
        nz = int(math.ceil((float(z.max()) - z0) / dz)) + 1 + 2 * dilate
        n_p = int(math.ceil(math.pi / dp)) + 1
        grid = np.zeros((nz, n_p), bool)
        grid[((z - z0) / dz).astype(int), np.clip(((p + math.pi / 2) / dp).astype(int), 0, n_p - 1)] = True
        grid = binary_dilation(grid, structure=np.ones((2 * dilate + 1, 2 * dilate + 1), bool))
        return cls(z0, dz, dp, grid)

    def _pitch_index(self, pitch: float) -> int:
        return int((float(pitch) + math.pi / 2) // self.dp)

    def reachable(self, tool_T: np.ndarray) -> bool:
        """Whether some arm configuration can put the tool at this height and pitch."""
        T = np.asarray(tool_T, float)
        pitch = float(approach_pitch(T))
        return self.height_reachable(T[2, 3], (pitch, pitch))

    def height_reachable(self, z: float, pitch_range: tuple[float, float]) -> bool:
        """Whether a tool at height ``z`` is reachable with some pitch in ``pitch_range``."""
        iz = int((float(z) - self.z0) // self.dz)
        if not 0 <= iz < self.grid.shape[0]:
            return False
        lo, hi = (self._pitch_index(p) for p in pitch_range)
        return bool(self.grid[iz, max(lo, 0) : hi + 1].any())

    def max_height(self, pitch: float) -> float:
        """Highest reachable tool height (m) at an approach pitch (rad): for reports and tests."""
        rows = np.nonzero(self.grid[:, self._pitch_index(pitch)])[0]
        return float(self.z0 + (rows.max() + 1) * self.dz) if len(rows) else -math.inf
