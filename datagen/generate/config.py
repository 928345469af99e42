"""Typed configuration of ``datagen generate``, loaded strictly from a pipeline TOML.

A pipeline file (``pipelines/tiny.toml``, ``pipelines/paper.toml``) has a ``[generate]``
table (this module), an optional ``[planner]`` table (``planner.config.PlannerConfig``),
an optional ``[tasks]`` table (``planner.tasks.TaskConfig``), an optional ``[scenes]``
table (``datagen.scenes.config.ProceduralConfig``) and an optional ``[real]`` table
(``RealConfig``: imported maps for the ``real`` split, 10 tasks per map by default). Unknown keys anywhere fail at load
with the key named: a typo must not silently fall back to a default.

Sizes are per scene, at the paper's proportions (Appendix B, Table "Dataset composition"):
with 30 training scenes, 300 ``il``, 250 high-quality ``rl``, 30 ``seen`` tasks per
training scene and 30 ``unseen`` tasks per unseen scene give 9,000 / 7,500 / 900 / 900;
``suboptimal_ratio`` r adds r suboptimal ``rl`` trajectories per high-quality one (0.2 ->
1,500). ``scale`` multiplies every per-scene count (rounded, at least 1).
"""

from __future__ import annotations

import functools
import math
import tomllib
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from datagen.errors import DatagenError
from datagen.resources import named_toml, resource_dir
from rlmm_core.config import StrictConfig, from_table

PIPELINES_DIR = resource_dir("pipelines")
#: Candidate-task streams and the split each feeds. ``rl_sub`` are relaxed-mode plans.
STREAMS = ("il", "rl_high", "rl_sub", "seen", "unseen", "real")  # append only: the index is in every task seed
STREAM_SPLIT = {"il": "il", "rl_high": "rl", "rl_sub": "rl", "seen": "seen", "unseen": "unseen", "real": "real"}
EXECUTORS = ("pool", "ray")


def _check(cond: bool, msg: str) -> None:
    if not cond:
        raise DatagenError(msg)


@dataclass(frozen=True)
class PerScene(StrictConfig):
    """Trajectories per scene at scale 1 (the paper's sizes over 30 + 30 scenes)."""

    SECTION = "generate.per_scene"
    ERROR = DatagenError

    il: int = 300
    rl: int = 250  # high quality; suboptimal ones come from suboptimal_ratio
    seen: int = 30
    unseen: int = 30
    real: int = 10  # per imported real map (the paper: 10 trials in each of 10 maps)

    def check(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            _check(v >= 0, f"generate.per_scene.{f.name} must be an int >= 0, got {v!r}")


@dataclass(frozen=True)
class GenerateConfig(StrictConfig):
    """The ``[generate]`` table. Field names are the TOML keys."""

    SECTION = "generate"
    ERROR = DatagenError

    scenes: int = 30  # training scenes (il, rl, seen); the paper's 30 PhyScene rooms
    unseen_scenes: int = -1  # disjoint scenes for the unseen split; -1: as many as ``scenes``
    suboptimal_ratio: float = 0.2  # suboptimal per high-quality rl trajectory (paper: 1,500 / 7,500)
    scale: float = 1.0
    seed: int = 0  # run seed: scene seeds and every per-task seed derive from it
    per_scene: PerScene = field(default_factory=PerScene)
    # work units: candidate tasks per unit; units are planned ahead assuming this yield of
    # qualifying trajectories per candidate, and a stream gives up (reported) after
    # max_candidates_factor x its quota of candidates
    batch_size: int = 8
    expected_yield: float = 0.6
    max_candidates_factor: float = 6.0
    # chunks and observations
    horizon: int = 50
    dense_per_segment: int = 10  # points per knot interval of plan.dense() before resampling
    min_base_path_m: float = 0.05  # below this, whole-body resampling (datagen.chunks)
    scene_pool_points: int = 100_000
    workspace_box: tuple[float, ...] = (-1.5, -2.5, 0.0, 3.5, 2.5, 2.0)  # xmin ymin zmin xmax ymax zmax, robot frame
    # suboptimal rl trajectories must still be "meaningful whole-body motion" (Appendix B):
    # the gripper ends within this of the target (m) and the base moved at least min_motion_m
    suboptimal_max_goal_error_m: float = 0.5
    suboptimal_min_motion_m: float = 0.1
    # execution
    workers: int = 0  # 0: all cores
    executor: str = "pool"
    # per-task budget (task sampling + plan + label + rows), checked between stages; past it a
    # task is run again with 2x, 4x the budget, then recorded as timeout (planner/budget.py)
    task_timeout_s: float = 30.0
    rows_per_shard: int = 1024
    write_mcap: bool = True
    # the planner and the labeller, as "module:attribute" import paths (another planner is
    # another factory with the same make_task / plan API; tests use a fast synthetic one)
    planner: str = "planner.expert:ExpertPlanner"
    labeller: str = "planner.quality:label"

    def check(self) -> None:
        _check(self.scenes >= 1, f"generate.scenes must be an int >= 1, got {self.scenes!r}")
        _check(self.unseen_scenes >= -1,
               f"generate.unseen_scenes must be an int >= 0 (or -1: same as scenes), got {self.unseen_scenes!r}")
        _check(0 <= self.suboptimal_ratio <= 10, f"generate.suboptimal_ratio must be in [0, 10], got {self.suboptimal_ratio}")
        _check(0 < self.scale <= 100, f"generate.scale must be in (0, 100], got {self.scale}")
        _check(0 <= self.seed < 2**31, f"generate.seed must be an int in [0, 2^31), got {self.seed!r}")
        _check(1 <= self.batch_size <= 1000, f"generate.batch_size must be in 1..1000, got {self.batch_size}")
        _check(0 < self.expected_yield <= 1, f"generate.expected_yield must be in (0, 1], got {self.expected_yield}")
        _check(self.max_candidates_factor >= 1, f"generate.max_candidates_factor must be >= 1, got {self.max_candidates_factor}")
        _check(self.horizon >= 3, f"generate.horizon must be >= 3, got {self.horizon}")
        _check(self.dense_per_segment >= 1, f"generate.dense_per_segment must be >= 1, got {self.dense_per_segment}")
        _check(len(self.workspace_box) == 6 and all(self.workspace_box[i] < self.workspace_box[i + 3] for i in range(3)),
               f"generate.workspace_box must be [xmin, ymin, zmin, xmax, ymax, zmax] with min < max, got {list(self.workspace_box)}")
        _check(self.scene_pool_points >= 2048, f"generate.scene_pool_points must be >= 2048, got {self.scene_pool_points}")
        _check(self.workers >= 0, f"generate.workers must be an int >= 0 (0: all cores), got {self.workers!r}")
        _check(self.executor in EXECUTORS, f"generate.executor must be one of {list(EXECUTORS)}, got {self.executor!r}")
        _check(self.task_timeout_s > 0, f"generate.task_timeout_s must be > 0, got {self.task_timeout_s}")
        for k in ("planner", "labeller"):
            v = getattr(self, k)
            _check(v.count(":") == 1, f"generate.{k} must be 'module:attribute', got {v!r}")
        _check(1 <= self.rows_per_shard <= 2048, f"generate.rows_per_shard must be in 1..2048 (the writer's maximum), got {self.rows_per_shard}")
        self.in_range("min_base_path_m", "suboptimal_max_goal_error_m", "suboptimal_min_motion_m", lo=0.0)

    # ------------------------------------------------------------------ derived sizes
    @property
    def n_unseen_scenes(self) -> int:
        return self.scenes if self.unseen_scenes < 0 else self.unseen_scenes

    def quota(self, stream: str) -> int:
        """Trajectories of ``stream`` per scene after ``scale`` (0 stays 0, else >= 1)."""
        ps = self.per_scene
        base = {"il": ps.il, "rl_high": ps.rl, "seen": ps.seen, "unseen": ps.unseen, "real": ps.real}
        if stream == "rl_sub":
            return _scaled(self.quota("rl_high") * self.suboptimal_ratio, 1.0)
        return _scaled(base[stream], self.scale)

    def totals(self, real_maps: int = 0) -> dict[str, int]:
        """Expected rows per stream over all scenes (``real_maps`` imported maps)."""
        out = {}
        for s in STREAMS:
            n_sc = self.n_unseen_scenes if s == "unseen" else real_maps if s == "real" else self.scenes
            out[s] = self.quota(s) * n_sc
        return out

    def max_candidates(self, stream: str) -> int:
        q = self.quota(stream)
        return 0 if q == 0 else max(self.batch_size, int(math.ceil(q * self.max_candidates_factor)))

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["workspace_box"] = list(self.workspace_box)
        return d


def _scaled(n: float, scale: float) -> int:
    x = n * scale
    return 0 if x <= 0 else max(1, int(round(x)))


@dataclass(frozen=True)
class RealConfig(StrictConfig):
    """The ``[real]`` table: imported real maps for the ``real`` evaluation split.

    ``files``: meshes or point-cloud maps (``datagen scenes --import`` formats), relative
    paths resolved against the pipeline file's folder (``--real`` on the command line:
    against the working directory); ``[real.import]``: ``ImportConfig`` keys. Scenes are
    identified by content (sha256), so moving a file does not change the dataset."""

    SECTION = "real"
    ERROR = DatagenError

    files: tuple[str, ...] = ()
    import_config: dict[str, Any] = field(default_factory=dict)

    def scene_import_config(self):
        from datagen.scenes.config import ImportConfig

        return ImportConfig.from_dict(self.import_config)

    def sources(self) -> list[dict[str, str]]:
        """``{"path", "name", "sha256"}`` per file; a missing file is a one-line error."""
        out = []
        for f in self.files:
            p = Path(f)
            if not p.is_file():
                raise DatagenError(f"real map {f}: no such file")
            st = p.stat()
            out.append({"path": str(p), "name": p.name, "sha256": _sha256_cached(str(p.resolve()), st.st_size, st.st_mtime_ns)})
        return out


@functools.lru_cache(maxsize=64)
def _sha256_cached(path: str, size: int, mtime_ns: int) -> str:
    """sha256 of a real map, once per file version (``identity()`` is asked per work unit)."""
    from datagen.dataset.layout import sha256_file

    return sha256_file(Path(path))


def _real_table(data: Any, base: Path | None) -> RealConfig:
    if not isinstance(data, dict):
        raise DatagenError(f"[real] must be a table, got {type(data).__name__}")
    unknown = sorted(set(data) - {"files", "import"})
    if unknown:
        raise DatagenError(f"[real] has unknown key(s) {unknown}; known: ['files', 'import']")
    files = data.get("files", [])
    if not isinstance(files, list) or not all(isinstance(f, str) for f in files):
        raise DatagenError(f"real.files must be a list of paths, got {files!r}")
    resolved = tuple(str(Path(f) if Path(f).is_absolute() or base is None else base / f) for f in files)
    imp = data.get("import", {})
    if not isinstance(imp, dict):
        raise DatagenError("[real.import] must be a table")
    return RealConfig(resolved, imp)


@dataclass(frozen=True)
class Pipeline:
    """A whole pipeline file: generate settings plus the planner, task, scene and real-map tables."""

    name: str
    generate: GenerateConfig
    planner: dict[str, Any]  # raw [planner] table (checked by planner.config.from_dict)
    tasks: dict[str, Any]
    scenes: dict[str, Any]
    real: RealConfig = field(default_factory=RealConfig)

    def planner_config(self):
        from planner.config import PlannerConfig, from_dict

        return from_dict(PlannerConfig, self.planner, "planner")

    def task_config(self):
        from planner.config import from_dict
        from planner.tasks import TaskConfig

        return from_dict(TaskConfig, self.tasks, "tasks")

    def scene_config(self):
        from datagen.scenes.config import ProceduralConfig

        return ProceduralConfig.from_dict(self.scenes)

    def check(self) -> "Pipeline":
        """Build every sub-config once so a bad key fails before any work starts."""
        self.planner_config(), self.task_config(), self.scene_config(), self.real.scene_import_config()
        return self

    def with_real(self, files: list[str] | None) -> "Pipeline":
        """Replace the real maps (``--real FILE...``; None = keep the pipeline's)."""
        return self if files is None else replace(self, real=replace(self.real, files=tuple(str(f) for f in files)))

    def with_overrides(self, **kw: Any) -> "Pipeline":
        """Apply CLI overrides (None = keep) to the ``[generate]`` table, re-checked."""
        kw = {k: v for k, v in kw.items() if v is not None}
        return replace(self, generate=replace(self.generate, **kw)) if kw else self

    def identity(self) -> dict[str, Any]:
        """What makes two runs produce the same rows (the dataset's ``config``): everything
        except how the work is executed (workers, executor, the per-task budget: a safety net
        whose firing is retried with a larger one, planner/budget.py)."""
        g = self.generate.to_dict()
        for k in ("workers", "executor", "task_timeout_s"):
            g.pop(k)
        out = {"pipeline": self.name, "generate": g, "planner": self.planner_config().to_dict(),
               "tasks": asdict(self.task_config()), "scenes": self.scene_config().to_dict()}
        if self.real.files:  # by content: the same maps anywhere give the same identity
            out["real"] = {"maps": [{"name": s["name"], "sha256": s["sha256"]} for s in self.real.sources()],
                           "import": self.real.scene_import_config().to_dict()}
        else:
            g["per_scene"].pop("real")  # datasets without real maps keep their identity
        return out


def load_pipeline(path_or_name: str | Path) -> Pipeline:
    """Read a pipeline TOML (a path, or a name under ``pipelines/``: ``tiny``, ``paper``)."""
    p = named_toml(path_or_name, PIPELINES_DIR)
    try:
        data = tomllib.loads(p.read_text())
    except FileNotFoundError:
        have = sorted(x.stem for x in PIPELINES_DIR.glob("*.toml"))
        raise DatagenError(f"no pipeline file {p} (pipelines here: {have})") from None
    except tomllib.TOMLDecodeError as e:
        raise DatagenError(f"{p}: not valid TOML: {e}") from None
    unknown = sorted(set(data) - {"generate", "planner", "tasks", "scenes", "real"})
    if unknown:
        raise DatagenError(f"{p}: unknown table(s) {unknown}; known: ['generate', 'planner', 'real', 'scenes', 'tasks']")
    gen = from_table(GenerateConfig, data.get("generate", {}), "generate", DatagenError)
    real = _real_table(data.get("real", {}), p.parent)
    return Pipeline(p.stem, gen, data.get("planner", {}), data.get("tasks", {}), data.get("scenes", {}), real).check()
