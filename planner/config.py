"""Typed planner configuration, loaded strictly from the ``[planner]`` table of a pipeline TOML.

Unknown keys, wrong types and out-of-range values fail at load with one line naming the key
and the value (``rlmm_core.config``): a typo must not silently fall back to a default.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from planner.errors import PlannerUserError
from rlmm_core.config import StrictConfig, from_table


#: how the NLPs are evaluated (planner/backend/problem.py)
BACKENDS = ("auto", "native", "python")
#: the trajectory NLP's Hessian (planner/backend/gauss_newton.py)
HESSIANS = ("gauss-newton", "limited-memory")


@dataclass
class Weights(StrictConfig):
    """Cost weights of the back end (dimensionless multipliers of each term's mean)."""

    SECTION = "planner.weights"
    ERROR = PlannerUserError

    goal: float = 2000.0  # on d_goal^2 (m^2); the goal is also a hard constraint when converged
    collision: float = 400.0  # on the mean collision penalty Phi (m) over spheres and checks
    self_collision: float = 200.0
    smooth_sphere: float = 500.0  # on the mean squared second difference of sphere positions (m^2)
    smooth_joint: float = 2.0  # on the mean squared second difference of the configuration
    curvature: float = 10.0  # on the mean softplus curvature penalty
    regularize: float = 1e-3  # pulls toward the front-end guess, keeps the problem well posed
    path_length: float = 0.1  # on the mean squared base arc length per segment (m^2)
    uniform_speed: float = 500.0  # on the variance of the per-segment base arc length (m^2)
    # on the mean over segments of |arm step|^2 / (base arc^2 + 0.05^2): converged
    # Gauss-Newton plans otherwise slow the base to a stop in the last segments while the arm
    # finishes its reach, which the arc-length chunk compresses into one step (non_smooth on
    # 19 of 40 chunks without it, 11 with it). Raising uniform_speed instead (20,000) also
    # fixed the chunks but pinned the base's speed near obstacles: 17 collisions in 100 plans
    arm_per_arc: float = 1.0
    # on the mean squared arm joint step (rad^2): without it the Gauss-Newton solves fold the
    # arm in and out along the base's turns (arm path 15 rad on the benchmark tasks; 8 here)
    arm_motion: float = 20.0
    # on the mean squared change of signed curvature between consecutive segments (m^-2,
    # backend/nlp.py curvature_changes): a curvature jump at a knot is a kink of the base's
    # corner spheres in the chunk. 10: 7 more high-quality plans of 300 on the two task draws
    # it was chosen on (9 gained, 2 lost; 5: +4, 20: +7 with more iterations), 2 fewer on a
    # third, held-out draw (BENCHMARKS.md, issue 18, eleventh session)
    curvature_change: float = 10.0
    # on the goal points of the knot(s) before the last (planner.approach_knots), turned away
    # from the target's orientation (m^2, backend/nlp.py approach_turn): the tool arrives
    # turned as the target is and no longer swings across a shelf lip on the last segment.
    # 5000: high quality on three task draws of 150 went 125 -> 127, 126 -> 130 and 122 -> 122
    # (10 gained, 4 lost; 2000: +3 net), the gains mostly those sweeps; Appendix B success
    # +1.3 to +2.7 points (BENCHMARKS.md, issue 18, fourteenth session)
    approach_turn: float = 5000.0
    # on the same points' common offset off the target's pre-grasp line (m^2, approach_offset).
    # Off: with approach_turn at the same 100-500 it removed 4-5 collisions per 150 plans and raised
    # Appendix B success by 3-4 points, but the arm then cancels the base's roll across the
    # axis in the last segment, a kink in the chunk (non_smooth 6 -> 18): 4-9 fewer
    # high-quality plans of 150 (BENCHMARKS.md, issue 18, fourteenth session)
    approach_offset: float = 0.0

    def check(self) -> None:
        self.in_range(*self.__dataclass_fields__, lo=0.0)


@dataclass
class SolverOptions(StrictConfig):
    """IPOPT termination for one mode."""

    SECTION = "planner.converged"
    ERROR = PlannerUserError

    max_iter: int = 800  # the binding limit (deterministic); ~3.5 ms per iteration compiled
    tol: float = 1e-4
    acceptable_tol: float = 1e3  # effectively off: see the acceptable_* notes in backend/nlp.py
    acceptable_iter: int = 3
    # a safety net only: a solve stopped by CPU time depends on machine load, so the same
    # seed could give different rows; iteration caps do not
    max_cpu_time: float = 60.0
    obj_change_tol: float = 1e-3  # "acceptable" needs the cost's relative change below this

    def check(self) -> None:
        self.in_range("max_iter", lo=1)
        self.in_range("tol", "acceptable_tol", "max_cpu_time", lo=0.0, lo_open=True)
        self.in_range("acceptable_iter", "obj_change_tol", lo=0.0)


#: the relaxations a relaxed solve draws from (RelaxedMode.mix), each aimed at one of the
#: defects Appendix B lists for the suboptimal trajectories
RELAXATIONS = ("early_stop", "soft_obstacles", "free_drive", "soft_curvature", "soft_joints")


@dataclass
class RelaxationMix(StrictConfig):
    """Relative frequency of each relaxation (normalized; 0 turns one off). Every relaxed
    solve stops early; on top of that it softens one part of the problem:

    - ``early_stop``: nothing else (incomplete goal reaching, mostly);
    - ``soft_obstacles``: obstacle and self-collision weights scaled by ``obstacle_scale``
      (insufficient clearance, slight collision);
    - ``free_drive``: the drive-direction constraint dropped and the smoothness and
      arm-per-arc weights scaled by ``smooth_scale`` (cusps, an arm step where the base
      stands: local non-smoothness);
    - ``soft_curvature``: the turning-radius constraint dropped and its cost scaled by
      ``curvature_scale`` (excessive base curvature);
    - ``soft_joints``: the arm's position bounds widened by ``joint_slack_rad`` and the
      excursion priced by ``joint_penalty`` V(q), and only the arm refined on the front
      end's base path (partial joint-limit violation). Soft bounds alone gave no
      violation in ~75 relaxed plans of paper scenes 3, 5, 8, 11 (penalty 0, 1 and 10): the Z1's optimized
      configurations keep >= 0.05 rad from every limit, nothing pulls past one. On the
      front end's base path, which ends short of the IK's stand pose, the arm reaches
      further: 5 of 15 plans (scenes 3, 8) stretched the elbow past its limit (0.02-0.15 rad); in the
      paper run of BENCHMARKS.md 5 of the 14 stored soft_joints rows.

    Weights: ``soft_joints`` is doubled because only a third of its plans show the defect
    it aims at (docs/DECISIONS.md has the mix measured on a paper run).
    """

    early_stop: float = 1.0
    soft_obstacles: float = 1.0
    free_drive: float = 1.0
    soft_curvature: float = 1.0
    soft_joints: float = 2.0

    SECTION = "planner.relaxed.mix"
    ERROR = PlannerUserError

    def check(self) -> None:
        w = [getattr(self, k) for k in RELAXATIONS]
        if any(x < 0 for x in w) or sum(w) <= 0:
            raise PlannerUserError(f"planner.relaxed.mix weights must be >= 0 with a positive sum, got {dict(zip(RELAXATIONS, w))}")

    def probabilities(self):
        import numpy as np

        w = np.array([float(getattr(self, k)) for k in RELAXATIONS])
        return w / w.sum()


@dataclass
class RelaxedMode(StrictConfig):
    """Relaxed convergence for structured suboptimal trajectories (Appendix B).

    The same NLP, stopped early: an iteration cap drawn per task from
    ``[max_iter_min, max_iter_max]`` (``soft_max_iter`` for the softening relaxations, which
    need iterations to move toward their softened optimum), a loose acceptable tolerance, a
    wall-time cap, and the obstacle / smoothness weights scaled by a factor drawn from
    ``weight_scale``; then one relaxation of ``mix`` softens a part of the problem
    (``planner.backend.nlp.Softening``).
    """

    max_iter_min: int = 3
    max_iter_max: int = 15
    max_cpu_time: float = 10.0  # safety net; the iteration cap is what stops a relaxed solve
    weight_scale: tuple[float, float] = (0.2, 1.0)
    # the Hessian of relaxed solves: a few Gauss-Newton steps already finish most plans (12
    # of 25 relaxed plans had no defect, against 5 of 25 with L-BFGS), so relaxed solves
    # stop a first-order (L-BFGS) run early, as REMANI-style relaxed convergence does
    hessian: str = "limited-memory"
    mix: RelaxationMix = field(default_factory=RelaxationMix)
    soft_max_iter: tuple[int, int] = (15, 60)
    obstacle_scale: tuple[float, float] = (0.0, 0.05)
    smooth_scale: tuple[float, float] = (0.0, 0.05)
    curvature_scale: tuple[float, float] = (0.0, 0.1)
    joint_slack_rad: float = 0.5  # the widest excursion a soft_joints solve may reach
    joint_penalty: float = 1.0  # on the mean V(q) (rad^2) over the arm knots
    # multiplies weights.curvature_change in every relaxed solve. 0: relaxed solves keep
    # the problem the suboptimal rows were designed on. At 1 (the converged weight) 44 and 39
    # of 150 relaxed plans passed every check on two task draws, against 36 and 29 at 0: the
    # rl_sub stream kept 215 rows of 300 against 233, and the README's tiny run ended one
    # suboptimal row short (benchmarks/bench_relaxed.py; issue 18, twelfth session)
    curvature_change_scale: float = 0.0
    # multiplies weights.approach_turn / approach_offset in every relaxed solve. 0, for the
    # same reason: at 1 the README's tiny run ended one suboptimal row short (rl_sub in proc-2,
    # 0 of 1 after 6 candidates; issue 18, fourteenth session)
    approach_scale: float = 0.0

    SECTION = "planner.relaxed"
    ERROR = PlannerUserError

    def check(self) -> None:
        self.in_range("max_cpu_time", lo=0.0, lo_open=True)
        for k in ("weight_scale", "obstacle_scale", "smooth_scale", "curvature_scale", "soft_max_iter"):
            v = tuple(getattr(self, k))
            if len(v) != 2 or not 0 <= v[0] <= v[1]:
                raise PlannerUserError(f"planner.relaxed.{k} must be [lo, hi] with 0 <= lo <= hi, got {list(v)}")
        if self.soft_max_iter[0] < 1:
            raise PlannerUserError(f"planner.relaxed.soft_max_iter must be >= 1, got {list(self.soft_max_iter)}")
        self.in_range("curvature_change_scale", "approach_scale", lo=0.0)
        if self.joint_slack_rad < 0 or self.joint_penalty < 0:
            raise PlannerUserError(f"planner.relaxed.joint_slack_rad and joint_penalty must be >= 0, got "
                                   f"{self.joint_slack_rad}, {self.joint_penalty}")  # fmt: skip


#: the front end's last-resort lattice searches (PlannerConfig.astar_last_resorts): name ->
#: (on the tight box, cusps forbidden). A cusp-free search on the default box is the retry
#: that runs before them (astar_cuspfree_expansions)
LAST_RESORTS = {"tight_cuspfree": (True, True), "tight": (True, False), "long": (False, False)}
#: the repair ladder's steps, in order (ExpertPlanner._repair_step says what each changes)
REPAIR_STEPS = ("weights_up", "new_goal", "weights_down", "new_goal", "early_arm")


@dataclass
class RepairConfig(StrictConfig):
    """Re-plans after a converged plan that the caller's check rejects (``ExpertPlanner.plan``'s
    ``accept``). The back end's plans sit in local minima that small changes of the problem
    move: on the 33 plans of 150 paper-scene tasks that were not high quality, a re-solve
    with the obstacle and smoothness weights x3 or /3, another whole-body IK goal, or the arm
    moving from the drive's start each fixed some, none most (BENCHMARKS.md, issue 18, ninth
    session). Off by default: a rejected candidate costs the generator less to replace by a
    new task than to repair (``datagen`` keeps the first qualifying candidates either way)."""

    SECTION = "planner.repair"
    ERROR = PlannerUserError

    attempts: int = 0  # ladder steps tried after a rejected plan (0: off; at most len(REPAIR_STEPS))
    time_budget_s: float = 3.0  # no new step starts once the task's planning took this long
    weight_factor: float = 3.0  # weights_up / weights_down scale obstacle + smoothness by this

    def check(self) -> None:
        self.in_range("attempts", lo=0, hi=len(REPAIR_STEPS))
        self.in_range("time_budget_s", lo=0.0, lo_open=True)
        self.in_range("weight_factor", lo=1.0, lo_open=True)


@dataclass
class PlannerConfig(StrictConfig):
    SECTION = "planner"
    ERROR = PlannerUserError

    knots: int = 24  # waypoints of the optimized trajectory (first fixed to the start)
    approach_knots: int = 1  # knots before the last that weights.approach_turn / approach_offset act on
    midpoint_checks: bool = True  # ESDF checks between knots so thin obstacles are not skipped
    goal_tolerance_m: float = 0.01  # hard RMS goal-point constraint when converged
    goal_rotation_tolerance_deg: float = 15.0  # hard bound on the tool's turn from the target (Appendix B allows 20)
    self_collision_slack_m: float = 0.06  # arm-arm spheres may overlap this much (they overshoot the meshes)
    velocity_fraction: float = 0.7  # the duration makes the guess use this fraction of the speed limits
    min_duration_s: float = 3.0
    ik_seeds: int = 4
    # Newton iterations per IK seed: a seed that has not converged by then rarely does (10 %
    # of solves ran past 100 iterations and took 45 % of the IK time); moving on to the next
    # seed or target kept as many tasks at 0.26 s per kept task against 0.60 s with 200
    ik_max_iter: int = 30
    # pull of the IK's base toward its seed pose (per m^2). Seeds stand on free floor facing
    # the target; with only the 1e-3 regularization every seed slid to the same base pose,
    # often under a table top, which the front end's footprint test then refused (167 of 399
    # IK solves in 60 sampled tasks). With 1.0: 213 solves for the same 60 kept tasks, task
    # sampling 0.25 -> 0.11 s per kept task (the reachability map on in both)
    ik_base_weight: float = 1.0
    # arm-arm self-collision pairs kept in the optimizer: those involving the distal bodies
    # (the wrist and gripper are what folds back onto the shoulder); labels check all pairs
    self_collision_bodies: tuple[str, ...] = ("link06", "gripperStator", "gripperMover")
    # "auto": compile the NLPs to C when a C compiler works (planner/backend/native.py), else
    # interpret them; "native" / "python" force one
    backend: str = "auto"
    # "gauss-newton": a structured Hessian model (FK Jacobians, exact for the knot terms and
    # constraints; planner/backend/gauss_newton.py), compiled back end only (the interpreted
    # one always uses L-BFGS); "limited-memory": IPOPT's L-BFGS (~4x the iterations)
    hessian: str = "gauss-newton"
    # Levenberg-Marquardt damping added to the Gauss-Newton model of converged solves (times
    # IPOPT's objective factor; relaxed solves use L-BFGS): it shortens the first, long Newton
    # steps, which otherwise can carry the base across a thin obstacle into a local minimum
    # inside it (7 of 100 benchmark plans at 0; none of those 7 at 10). A constant damping
    # also makes the last iterations converge linearly: 10 -> 1 cut the median IPOPT
    # iterations 27 -> 19 and the median plan 0.110 -> 0.080 s, with as many high-quality
    # plans and no more collisions, on two task sets (BENCHMARKS.md, issue 18, fifth session)
    gn_damping: float = 1.0
    # each base segment keeps the front-end guess's drive direction (forward or reverse),
    # except next to the guess's own cusps (backend/nlp.py constraint_bounds)
    keep_drive_direction: bool = True
    ipopt_print_level: int = 0  # 5 prints IPOPT's iteration log (debugging)
    # IPOPT's mumps_scaling for the trajectory NLP: 0 (none) or MUMPS's own choices (77:
    # automatic, IPOPT's default). The constraints are normalized already; without MUMPS's
    # scaling the linear algebra costs ~25 % less per iteration for the same iterations
    # (BENCHMARKS.md, issue 18)
    mumps_scaling: int = 0
    # the lattice searches avoid obstacles up to this height (m; world.floor.raise_body_band), not
    # only up to the floor's body band (0.6 m, the folded arm): the travel poses the start
    # arm is drawn around reach 0.83-1.04 m (planner.tasks.TRAVEL_POSES), and a base driven
    # under a 0.75 m table top with that arm left the upper arm in the table, at a stationary
    # point of the optimizer (the sphere at the top of its arc, the ESDF gradient vertical).
    # Where the start or the goal's pre-pose is under such a top, the body band's searches
    # run instead. 0 (or at most the body band): off. 1.05: 5 plans gained and none lost on
    # three task draws of 150 (BENCHMARKS.md, issue 18, eleventh session)
    travel_band_m: float = 1.05
    weights: Weights = field(default_factory=Weights)
    converged: SolverOptions = field(default_factory=SolverOptions)
    relaxed: RelaxedMode = field(default_factory=RelaxedMode)
    repair: RepairConfig = field(default_factory=RepairConfig)
    # lattice expansions before the grid-path fallback. 1500 -> 300: on 175 tasks of ten
    # training scenes the same high-quality count (108 vs 111) for 12 % less planning time;
    # searches past 300 expansions were mostly turn-arounds ending in a cusp, which the
    # chunk labels non-smooth anyway (docs/DECISIONS.md)
    astar_max_expansions: int = 300
    # when that search returns a path with a cusp or runs out of budget: a second search
    # that forbids cusps (a change of drive direction is a kink of the stored chunk,
    # labelled non_smooth), with this many expansions, before the cusp path or the grid
    # fallback (0: off). Compiled (frontend/hybrid_astar.c) it costs 0.04-0.08 s mean on the
    # tasks that need it and turns 39 of their 53 into cusp-free lattice paths on the 30
    # paper scenes; the Python loop needs ~50x longer (BENCHMARKS.md, issue 18)
    astar_cuspfree_expansions: int = 20000
    # when the lattice still has no path (both searches spent their budgets, or none was
    # found, or the start or the approach pre-pose is blocked): these searches in turn, each
    # with astar_last_resort_expansions, before the grid fallback; a cusp-free one also runs
    # on a path with a cusp. "*cuspfree" forbids a change of drive direction, "long" may
    # reverse on the default box, "tight*" use the base box with the labels' clearance threshold
    # (planner.quality.CLEARANCE_DEFECT_M: closer is a defect anyway) for its 3 cm margin,
    # for bases parked where that margin leaves no move. () : off. The default, cusp-free
    # on the tight box only, gained plans on three task draws and lost none; "tight" after
    # it (cusps allowed) lost as many as it gained: its cusped paths pass Appendix B but
    # are kinks in the chunk, where the grid path sometimes optimizes into a smooth plan
    # (docs/DECISIONS.md)
    astar_last_resorts: tuple[str, ...] = ("tight_cuspfree",)
    astar_last_resort_expansions: int = 3000
    # weighted A* (f = g + w h): w = 2 cuts expansions ~3x for ~4 % longer base paths, which
    # the back end shortens anyway
    astar_heuristic_weight: float = 2.0
    # hybrid A*: cost (m) per change of drive direction, and an analytic (Dubins) expansion
    # every this many expansions (0: off); see frontend/hybrid_astar.py
    astar_switch_penalty: float = 2.0
    astar_shot_every: int = 4

    def check(self) -> None:
        if self.knots < 6:
            raise PlannerUserError(f"planner.knots must be >= 6, got {self.knots}")
        if not 1 <= self.approach_knots <= self.knots - 3:
            raise PlannerUserError(f"planner.approach_knots must be in [1, knots - 3], got {self.approach_knots}")
        if self.backend not in BACKENDS:
            raise PlannerUserError(f"planner.backend must be one of {BACKENDS}, got {self.backend!r}")
        if self.hessian not in HESSIANS:
            raise PlannerUserError(f"planner.hessian must be one of {HESSIANS}, got {self.hessian!r}")
        if self.relaxed.hessian not in HESSIANS:
            raise PlannerUserError(f"planner.relaxed.hessian must be one of {HESSIANS}, got {self.relaxed.hessian!r}")
        if self.ik_max_iter < 1:
            raise PlannerUserError(f"planner.ik_max_iter must be >= 1, got {self.ik_max_iter}")
        if self.gn_damping < 0:
            raise PlannerUserError(f"planner.gn_damping must be >= 0, got {self.gn_damping}")
        if not 0 < self.velocity_fraction <= 1:
            raise PlannerUserError(f"planner.velocity_fraction must be in (0, 1], got {self.velocity_fraction}")
        lo, hi = self.relaxed.max_iter_min, self.relaxed.max_iter_max
        if not 1 <= lo <= hi:
            raise PlannerUserError(f"planner.relaxed.max_iter_min/max must satisfy 1 <= min <= max, got {lo}, {hi}")
        self.in_range("goal_tolerance_m", "min_duration_s", lo=0.0, lo_open=True)
        self.in_range("travel_band_m", lo=0.0, hi=3.0)
        self.in_range("goal_rotation_tolerance_deg", lo=0.0, hi=180.0, lo_open=True)
        self.in_range("self_collision_slack_m", "ik_base_weight", "astar_switch_penalty", "astar_shot_every",
                      "astar_cuspfree_expansions", lo=0.0)
        self.in_range("ik_seeds", "astar_max_expansions", "astar_last_resort_expansions", lo=1)
        bad = sorted(set(self.astar_last_resorts) - set(LAST_RESORTS))
        if bad:
            raise PlannerUserError(f"planner.astar_last_resorts: unknown {bad}; choose from {list(LAST_RESORTS)}")
        self.in_range("astar_heuristic_weight", lo=1.0)
        self.in_range("ipopt_print_level", lo=0, hi=12)
        if self.mumps_scaling not in (-2, -1, 0, 1, 3, 4, 7, 8, 77):
            raise PlannerUserError(f"planner.mumps_scaling must be one of IPOPT's values (0: none, 77: automatic, ...), got {self.mumps_scaling}")


def from_dict(cls, data: dict[str, Any], where: str = "planner"):
    """Build config dataclass ``cls`` (``PlannerConfig``, ``TaskConfig``, ...) from the TOML
    table ``data``: unknown keys, wrong types and out-of-range values are one-line
    ``PlannerUserError`` s (``rlmm_core.config.from_table``)."""
    return from_table(cls, data, where, PlannerUserError)
