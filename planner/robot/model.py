"""The robot: one description file, one pinocchio model, one kinematic chain.

The robot file (``planner/robots/<name>.toml``) is the single source of truth. From it we
build a pinocchio model of the whole mobile manipulator (a planar joint for the base, the
Z1 arm from example-robot-data appended at the mount, the gripper locked at its opening)
and from that model a small *chain program*: joint placements, joint kinds and axes, and
frame placements, read from pinocchio, never typed by hand. The numpy and CasADi forward
kinematics both interpret the same chain program, so they cannot drift apart, and pinocchio
stays the independent reference the tests compare against.
"""

from __future__ import annotations

import json
import math
import tomllib
from dataclasses import dataclass, field
from functools import cached_property
from importlib.metadata import PackageNotFoundError, distribution
from pathlib import Path

import numpy as np

from rlmm_core.errors import UserError

ROBOTS_DIR = Path(__file__).resolve().parent.parent / "robots"
DOF = 9  # [x, y, theta, q1..q6]
BASE_BODY = "base"


class RobotError(UserError, ValueError):
    """A user-facing problem with a robot file or a configuration (a user error: one line
    from every CLI; still a ValueError for callers that check values)."""


# ----------------------------------------------------------------------------- chain program
@dataclass(frozen=True)
class ChainJoint:
    """One joint of the chain: ``oMi = oMi[parent] @ placement @ motion(q[q_index])``."""

    name: str
    parent: int  # index into the chain's joints, -1 for the world
    placement: np.ndarray  # [4, 4] parent joint frame -> this joint frame at q = 0
    kind: str  # "planar" (uses q[0:3]) or "revolute"
    axis: np.ndarray  # [3] unit axis in the joint frame (revolute only)
    q_index: int  # first configuration index this joint reads


@dataclass(frozen=True)
class ChainFrame:
    """A body frame rigidly attached to a joint: ``oMf = oMi[joint] @ placement``."""

    name: str
    joint: int
    placement: np.ndarray  # [4, 4]


@dataclass(frozen=True)
class SphereSet:
    """Collision spheres, each attached to one body frame (Appendix A, eq. collision_sphere_fk)."""

    body: np.ndarray  # [S] int index into RobotModel.bodies
    center_local: np.ndarray  # [S, 3] in the body frame, m
    radius: np.ndarray  # [S] m

    @property
    def count(self) -> int:
        return int(self.radius.shape[0])


@dataclass
class RobotModel:
    """Everything about the robot that the planner, rewards and evaluator use."""

    name: str
    version: int
    spec: dict
    path: Path
    joints: list[ChainJoint]
    frames: dict[str, ChainFrame]
    bodies: list[str]  # collision bodies, in sphere order: "base", then arm links
    lower: np.ndarray  # [9] position limits (base entries are -inf/+inf)
    upper: np.ndarray  # [9]
    velocity_limit: np.ndarray  # [9] m/s for x, y (as one linear speed), rad/s otherwise
    spheres: SphereSet | None
    goal_points_local: np.ndarray  # [G, 3] in the goal-point frame
    goal_frame: str
    tool_frame: str
    tool_offset: np.ndarray  # [3] in tool_frame
    self_collision_pairs: list[tuple[int, int]]  # body index pairs
    mesh_dir: Path
    urdf_path: Path
    gripper_opening: float
    base_box: np.ndarray = field(default_factory=lambda: np.zeros((2, 3)))  # [[min],[max]] base frame
    base_boxes: list = field(default_factory=list)  # every box of the base body (deck, riser), [[min],[max]]

    # ------------------------------------------------------------------ properties
    @property
    def dof(self) -> int:
        return DOF

    @property
    def arm_lower(self) -> np.ndarray:
        return self.lower[3:]

    @property
    def arm_upper(self) -> np.ndarray:
        return self.upper[3:]

    @property
    def kappa_max(self) -> float:
        return float(self.spec["base"]["kappa_max_per_m"])

    @property
    def base_length(self) -> float:
        return float(self.spec["base"]["length_m"])

    @property
    def base_width(self) -> float:
        return float(self.spec["base"]["width_m"])

    @property
    def max_linear_velocity(self) -> float:
        return float(self.spec["base"]["max_linear_velocity_m_s"])

    @property
    def max_angular_velocity(self) -> float:
        return float(self.spec["base"]["max_angular_velocity_rad_s"])

    @property
    def max_linear_acceleration(self) -> float:
        return float(self.spec["base"]["max_linear_acceleration_m_s2"])

    @property
    def max_angular_acceleration(self) -> float:
        return float(self.spec["base"]["max_angular_acceleration_rad_s2"])

    @property
    def arm_acceleration_limit(self) -> np.ndarray:
        """[6] rad/s^2 per arm joint (one value in the robot file's [arm] table)."""
        return np.full(6, float(self.spec["arm"]["acceleration_limit_rad_s2"]))

    @property
    def goal_radius(self) -> float:
        return float(self.spec["goal_points"]["radius_m"])

    @cached_property
    def collision_model(self):
        """The exact hulls of every body (python-fcl, ``planner.world.collision.RobotCollisionModel``),
        built once per robot object (~2 s) and kept on it by design: every labeller ``Checker``
        of this robot shares them (a cache keyed by ``id()`` could hand a new robot a freed one's)."""
        from planner.world.collision import RobotCollisionModel

        return RobotCollisionModel(self)

    @cached_property
    def pinocchio_model(self):
        """The pinocchio reference model (nq = 10: x, y, cos, sin, q1..q6)."""
        return _build_pinocchio(self.spec, self.urdf_path, self.gripper_opening)[0]

    def fingerprint(self) -> str:
        """A short hash of the robot description (file + spheres) for dataset manifests."""
        import hashlib

        h = hashlib.sha256(self.path.read_bytes())
        sp = self.path.parent / self.spec["spheres"]["file"]
        if sp.exists():
            h.update(sp.read_bytes())
        return h.hexdigest()[:16]

    def body_index(self, name: str) -> int:
        try:
            return self.bodies.index(name)
        except ValueError:
            raise RobotError(f"unknown body {name!r}; bodies are {self.bodies}") from None

    # ------------------------------------------------------------------ validation
    def check_q(self, q, *, within_limits: bool = False, name: str = "q") -> np.ndarray:
        """Return ``q`` as a float array ``[..., 9]`` or raise a one-line RobotError."""
        arr = np.asarray(q, dtype=float)
        if arr.ndim == 0 or arr.shape[-1] != DOF:
            raise RobotError(f"{name} must have shape [..., {DOF}] ([x, y, theta, q1..q6]); got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise RobotError(f"{name} contains NaN or infinite values")
        if within_limits:
            tol = 1e-9
            bad = (arr < self.lower - tol) | (arr > self.upper + tol)
            if np.any(bad):
                idx = np.argwhere(bad)[0]
                j = int(idx[-1])
                raise RobotError(
                    f"{name}{list(idx[:-1]) if arr.ndim > 1 else ''}: joint {j} = {arr[tuple(idx)]:.4f} "
                    f"outside [{self.lower[j]:.4f}, {self.upper[j]:.4f}]"
                )
        return arr

    def clip_to_limits(self, q: np.ndarray) -> np.ndarray:
        return np.clip(q, self.lower, self.upper)

    def random_configurations(self, n: int, rng: np.random.Generator, base_extent: float = 5.0) -> np.ndarray:
        """Uniform samples within limits (base uniform in a square of half-width base_extent)."""
        q = np.empty((n, DOF))
        q[:, :2] = rng.uniform(-base_extent, base_extent, size=(n, 2))
        q[:, 2] = rng.uniform(-math.pi, math.pi, size=n)
        q[:, 3:] = rng.uniform(self.arm_lower, self.arm_upper, size=(n, 6))
        return q

    def pin_q(self, q: np.ndarray) -> np.ndarray:
        """Map one ``[9]`` configuration to pinocchio's ``[10]`` (planar joint uses cos/sin)."""
        q = np.asarray(q, dtype=float)
        return np.concatenate([[q[0], q[1], math.cos(q[2]), math.sin(q[2])], q[3:]])

    def collision_mesh(self, body: str):
        """The collision mesh of a body in its own frame (trimesh.Trimesh)."""
        import trimesh

        if body == BASE_BODY:
            parts = []
            for lo, hi in self.base_boxes or [self.base_box]:
                box = trimesh.creation.box(extents=hi - lo)
                box.apply_translation((hi + lo) / 2)
                parts.append(box)
            return trimesh.util.concatenate(parts) if len(parts) > 1 else parts[0]
        mesh_name = _mesh_name(self.spec, self.mesh_dir, body)
        if mesh_name is None:
            raise RobotError(f"no collision mesh known for body {body!r}")
        return trimesh.load(self.mesh_dir / mesh_name, force="mesh")


def _mesh_name(spec: dict, mesh_dir: Path, body: str) -> str | None:
    """The collision mesh file of an arm body: the robot file's ``[meshes]`` entry, else the
    one file in ``mesh_dir`` whose name ends with the body's (case-insensitive: the Z1's
    ``link01`` -> ``z1_Link01.STL``), else None (the body has no collision geometry)."""
    if body in spec.get("meshes", {}):
        return spec["meshes"][body]
    hits = sorted(f.name for f in mesh_dir.glob("*") if f.stem.lower().endswith(body.lower())) if mesh_dir.is_dir() else []
    return hits[0] if len(hits) == 1 else None


def _collision_bodies(model, spec: dict, mesh_dir: Path) -> list[str]:
    """The robot's collision bodies in chain order: the base, then the robot file's
    ``[arm] bodies`` or else every arm body frame that has a collision mesh (the URDF's root
    link, ``world`` on the Z1, has none); nothing here names a particular arm."""
    import pinocchio as pin

    if "bodies" in spec["arm"]:
        return [BASE_BODY] + list(spec["arm"]["bodies"])
    names = [f.name for f in model.frames if f.type == pin.FrameType.BODY and f.name != BASE_BODY]
    return [BASE_BODY] + [n for n in dict.fromkeys(names) if _mesh_name(spec, mesh_dir, n) is not None]


# ----------------------------------------------------------------------------- loading
def robot_file(name_or_path: str | Path = "z1_tracer") -> Path:
    p = Path(name_or_path)
    if p.suffix == ".toml" and p.exists():
        return p
    cand = ROBOTS_DIR / f"{name_or_path}.toml"
    if cand.exists():
        return cand
    known = sorted(x.stem for x in ROBOTS_DIR.glob("*.toml"))
    raise RobotError(f"robot {str(name_or_path)!r} not found (known robots: {known}, or give a .toml path)")


def _distribution_path(dist_name: str, rel: str) -> Path:
    try:
        dist = distribution(dist_name)
    except PackageNotFoundError:
        raise RobotError(f"package {dist_name!r} is not installed (pip install {dist_name})") from None
    p = Path(str(dist.locate_file(rel)))
    if not p.exists():
        raise RobotError(f"{rel} not found inside the installed {dist_name} package")
    return p


def _rpy_matrix(rpy) -> np.ndarray:
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def _build_pinocchio(spec: dict, urdf_path: Path, gripper_opening: float):
    """Planar base + Z1 appended at the mount, gripper joint locked. Returns (model, arm_model)."""
    import pinocchio as pin

    arm_full = pin.buildModelFromUrdf(str(urdf_path))
    gid = arm_full.getJointId(spec["arm"]["gripper_joint"])
    q_lock = pin.neutral(arm_full)
    q_lock[arm_full.joints[gid].idx_q] = gripper_opening
    arm = pin.buildReducedModel(arm_full, [gid], q_lock)
    # The Z1 URDF names a fixed joint like the link it carries ("gripperStator");
    # appendModel needs unique frame names, so the joint frames get a suffix.
    for i, f in enumerate(arm.frames):
        if f.type != pin.FrameType.BODY and any(g.name == f.name and g.type == pin.FrameType.BODY for g in arm.frames):
            f = arm.frames[i]
            f.name = f.name + "_joint"
            arm.frames[i] = f

    base = pin.Model()
    base.name = "tracer_base"
    jid = base.addJoint(0, pin.JointModelPlanar(), pin.SE3.Identity(), "base_planar")
    base.addJointFrame(jid)
    base.addBodyFrame(BASE_BODY, jid, pin.SE3.Identity(), -1)
    mount = pin.SE3(_rpy_matrix(spec["mount"]["rpy_rad"]), np.asarray(spec["mount"]["xyz_m"], float))
    base_frame_id = base.getFrameId(BASE_BODY)
    model = pin.appendModel(base, arm, base_frame_id, mount)
    model.name = spec["name"]
    return model, arm


def _chain_from_pinocchio(model, arm_joint_names: list[str]) -> tuple[list[ChainJoint], dict[str, ChainFrame]]:
    """Read joint placements, kinds and axes from the pinocchio model."""
    import pinocchio as pin

    joints: list[ChainJoint] = []
    pin_to_chain: dict[int, int] = {0: -1}
    for jid in range(1, model.njoints):
        jm = model.joints[jid]
        short = jm.shortname()
        name = model.names[jid]
        placement = model.jointPlacements[jid].homogeneous.copy()
        parent = pin_to_chain[model.parents[jid]]
        if short == "JointModelPlanar":
            kind, axis, qi = "planar", np.array([0.0, 0.0, 1.0]), 0
        elif short in ("JointModelRX", "JointModelRY", "JointModelRZ"):
            kind = "revolute"
            axis = np.eye(3)["XYZ".index(short[-1])]
            qi = 3 + arm_joint_names.index(name)
        elif short == "JointModelRevoluteUnaligned":
            kind, axis = "revolute", np.asarray(jm.extract().axis, float)
            qi = 3 + arm_joint_names.index(name)
        else:
            raise RobotError(f"joint {name!r} of kind {short} is not supported by the chain program")
        pin_to_chain[jid] = len(joints)
        joints.append(ChainJoint(name, parent, placement, kind, axis, qi))
    frames: dict[str, ChainFrame] = {}
    for f in model.frames:
        if f.name in frames or f.name == "universe":
            continue
        frames[f.name] = ChainFrame(f.name, pin_to_chain[f.parentJoint], f.placement.homogeneous.copy())
    del pin
    return joints, frames


def load_robot(name_or_path: str | Path = "z1_tracer", *, require_spheres: bool = True) -> RobotModel:
    """Load a robot description file into a RobotModel (cached per path)."""
    path = robot_file(name_or_path).resolve()
    key = (str(path), require_spheres, path.stat().st_mtime_ns)
    if key not in _CACHE:
        _CACHE[key] = _load(path, require_spheres)
    return _CACHE[key]


_CACHE: dict = {}


def _load(path: Path, require_spheres: bool) -> RobotModel:
    try:
        spec = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as e:
        raise RobotError(f"{path}: not valid TOML ({e})") from None
    for section in ("arm", "base", "mount", "tool", "goal_points", "self_collision", "spheres"):
        if section not in spec:
            raise RobotError(f"{path}: missing [{section}] section")
    arm = spec["arm"]
    urdf_path = _distribution_path(arm["distribution"], arm["urdf"])
    mesh_dir = _distribution_path(arm["distribution"], arm["mesh_dir"])
    opening = float(arm["gripper_opening_rad"])
    model, _ = _build_pinocchio(spec, urdf_path, opening)
    joints, frames = _chain_from_pinocchio(model, list(arm["joints"]))

    lower = np.full(DOF, -np.inf)
    upper = np.full(DOF, np.inf)
    for j, jn in enumerate(arm["joints"]):
        jid = model.getJointId(jn)
        iq = model.joints[jid].idx_q
        lower[3 + j] = model.lowerPositionLimit[iq]
        upper[3 + j] = model.upperPositionLimit[iq]
    vel = np.full(DOF, float(arm["velocity_limit_rad_s"]))
    vel[0] = vel[1] = float(spec["base"]["max_linear_velocity_m_s"])
    vel[2] = float(spec["base"]["max_angular_velocity_rad_s"])

    b = spec["base"]
    base_box = np.array(
        [[-b["length_m"] / 2, -b["width_m"] / 2, b["ground_clearance_m"]], [b["length_m"] / 2, b["width_m"] / 2, b["height_m"]]]
    )
    base_boxes = [base_box]
    if "riser" in b:
        c, sz = np.asarray(b["riser"]["center_xy_m"], float), np.asarray(b["riser"]["size_m"], float)
        base_boxes.append(np.array([[c[0] - sz[0] / 2, c[1] - sz[1] / 2, b["height_m"]], [c[0] + sz[0] / 2, c[1] + sz[1] / 2, b["height_m"] + sz[2]]]))
    bodies = _collision_bodies(model, spec, mesh_dir)
    missing = [n for n in bodies if n not in frames]
    if missing:
        raise RobotError(f"{path}: bodies {missing} are not frames of the robot's model")

    spheres = None
    sphere_path = path.parent / spec["spheres"]["file"]
    if sphere_path.exists():
        data = json.loads(sphere_path.read_text())
        rows = [(bodies.index(s["body"]), s["center_m"], s["radius_m"]) for s in data["spheres"]]
        spheres = SphereSet(
            body=np.array([r[0] for r in rows], dtype=np.int64),
            center_local=np.array([r[1] for r in rows], dtype=float),
            radius=np.array([r[2] for r in rows], dtype=float),
        )
    elif require_spheres:
        raise RobotError(f"{sphere_path} is missing: run `planner robot --fit-spheres`")

    gp = spec["goal_points"]
    pts = np.asarray(gp["points_m"], float)
    if pts.ndim != 2 or pts.shape[0] < 3 or pts.shape[1] != 3:
        raise RobotError(f"{path}: goal_points.points_m needs at least three [x, y, z] points")
    if np.linalg.matrix_rank(pts[1:] - pts[0], tol=1e-6) < 2:
        raise RobotError(f"{path}: goal_points.points_m are collinear; orientation would be unobservable")
    pairs = []
    for a, c in spec["self_collision"]["pairs"]:
        if a not in bodies or c not in bodies:
            raise RobotError(f"{path}: self_collision pair {a!r}-{c!r} names an unknown body")
        pairs.append((bodies.index(a), bodies.index(c)))
    return RobotModel(
        name=spec["name"],
        version=int(spec["version"]),
        spec=spec,
        path=path,
        joints=joints,
        frames=frames,
        bodies=bodies,
        lower=lower,
        upper=upper,
        velocity_limit=vel,
        spheres=spheres,
        goal_points_local=pts,
        goal_frame=gp["frame"],
        tool_frame=spec["tool"]["frame"],
        tool_offset=np.asarray(spec["tool"]["xyz_m"], float),
        self_collision_pairs=pairs,
        mesh_dir=mesh_dir,
        urdf_path=urdf_path,
        gripper_opening=opening,
        base_box=base_box,
        base_boxes=base_boxes,
    )
