"""The post-training loop shared by every method: update, evaluate, checkpoint, resume.

    for t in T_done+1 .. T:  logs = method.update(next batch, t)
                             every eval_every: curve.record(t, hook(method, t))
                             every ckpt_every: checkpoint (all networks, optimizers, t, RNG)

The batch source is re-opened at the end of each epoch (offline data: B <- D_RL, Line 1).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any

import torch
from tqdm import tqdm

from training.checkpoint import config_of, flow_policy_from, load_checkpoint, save_checkpoint
from training.configs import TrainingConfig
from training.errors import TrainingError
from training.posttrain import method_class
from training.posttrain.curve import EvalHook, RewardCurve, plot_curves
from training.runtime import Runtime

BatchSource = Callable[[int], Iterable[dict[str, torch.Tensor]]]


def _forever(batches: BatchSource) -> Iterator[dict[str, torch.Tensor]]:
    epoch = 0
    while True:
        n = 0
        for batch in batches(epoch):
            n += 1
            yield batch
        if n == 0:
            raise TrainingError("the rl split gave no batches: nothing to post-train on")
        epoch += 1


BEST_SUFFIX = "_best.pt"  # <method>_best.pt: the evaluation curve's best point (executed success, then reward)


def _rank(row: dict[str, float]) -> tuple[float, float]:
    """Order of evaluation points: executed success (when the hook executes), then the reward."""
    s = row.get("success", -math.inf)
    return (s if math.isfinite(s) else -math.inf, row["eval_reward"])


def build_method(name: str, cfg: TrainingConfig, flow_blob: dict[str, Any], scene_dir: str | Path | None = None):
    cls, options = method_class(name)
    return cls(cfg, flow_policy_from(flow_blob), generator_seed=cfg.posttrain.seed, scene_dir=scene_dir, **options)


def posttrain(method_name: str, cfg: TrainingConfig, flow_ckpt: str | Path, batches: BatchSource, out_dir: str | Path,
              *, eval_hook: EvalHook | None = None, resume: bool = False, progress: bool = True,
              meta: dict[str, Any] | None = None, log: Callable[[str], None] = print,
              runtime: Runtime | None = None, scene_dir: str | Path | None = None) -> dict[str, Any]:
    """Run ``method_name`` for T updates from the pretrained ``flow_ckpt``; returns the checkpoint
    path, the method object and the per-iteration logs; ``<method>_best.pt`` beside it holds the
    evaluation curve's best point (executed success, then reward; update 0 is the pretrained
    policy itself, so a run that never improved on it says so). ``cfg.model`` comes from the flow checkpoint;
    ``scene_dir`` (the dataset's scene store) is needed only by a collision term in the objective."""
    out_dir = Path(out_dir)
    ckpt_path = out_dir / f"{method_name}.pt"
    flow_blob = load_checkpoint(flow_ckpt, kind="flow")
    cfg = TrainingConfig.from_dict({**cfg.to_dict(), "model": config_of(flow_blob).to_dict()["model"]})
    t_done = 0
    if resume:
        blob = load_checkpoint(ckpt_path, kind="posttrain")
        if blob["method"] != method_name:
            raise TrainingError(f"{ckpt_path} is a {blob['method']!r} run, not {method_name!r}")
        # networks come from the files; the budget (total_updates, eval/ckpt cadence) from ``cfg``
    torch.manual_seed(cfg.posttrain.seed)
    rt = runtime or Runtime(cfg.runtime)
    method = build_method(method_name, cfg, flow_blob, scene_dir).to(rt.device)
    log(f"{method_name} on {rt.describe()}")
    if resume:
        for k, m in method.modules().items():
            m.load_state_dict(blob["modules"][k])
        for k, o in method.optimizers().items():
            o.load_state_dict(blob["optimizers"][k])
        t_done = blob["state"]["step"]
        method.gen.set_state(blob["state"]["generator"])
        log(f"resuming {ckpt_path} at update {t_done}")
    pc = cfg.posttrain
    curve = RewardCurve(out_dir / f"{method_name}_eval_curve.csv")
    meta = {**(meta or {}), "flow_checkpoint": str(flow_ckpt)}

    def checkpoint(t: int, path: Path = ckpt_path) -> None:
        save_checkpoint(path, kind="posttrain", method=method_name, config=cfg, modules=method.modules(),
                        optimizers=method.optimizers(), state={"step": t, "generator": method.gen.get_state()}, meta=meta)

    history: list[dict[str, float]] = []
    best_path = out_dir / f"{method_name}{BEST_SUFFIX}"
    # a resumed run keeps competing with its own earlier points; a fresh one replaces any old best file
    best = max((_rank(r) for r in curve.rows if r["step"] <= t_done), default=None) if resume and best_path.is_file() else None

    def evaluate(t: int, logs: dict[str, float]) -> None:
        nonlocal best
        val = eval_hook(method, t)
        val = dict(val) if isinstance(val, dict) else {"eval_reward": val}
        row = {"eval_reward": val.pop("eval_reward"), **val}
        curve.record(t, row["eval_reward"], **val, **{k: v for k, v in logs.items() if k.startswith("loss")})
        if best is None or _rank(row) > best:  # the curve's best point, kept beside the last
            best = _rank(row)
            checkpoint(t, best_path)

    if eval_hook is not None and t_done == 0:
        evaluate(0, {})
    data = _forever(batches)
    bar = tqdm(total=pc.total_updates, initial=t_done, disable=not progress, desc=f"posttrain {method_name}", unit="upd")
    for t in range(t_done + 1, pc.total_updates + 1):
        logs = method.update(rt.to(next(data)), t)  # fp32 (TF32 matmuls on CUDA): critics' targets want it
        if not all(math.isfinite(v) for v in logs.values()):
            raise FloatingPointError(f"{method_name}: non-finite loss at update {t}: {logs}")
        history.append(logs)
        bar.update(1)
        bar.set_postfix({k: f"{v:.3g}" for k, v in logs.items() if k != "stage"})
        if not progress and pc.log_every and t % pc.log_every == 0:
            log(f"update {t} " + " ".join(f"{k} {v:.4g}" for k, v in logs.items()))
        if eval_hook is not None and t % pc.eval_every == 0:
            evaluate(t, logs)
        if pc.ckpt_every and t % pc.ckpt_every == 0:
            checkpoint(t)
    bar.close()
    checkpoint(pc.total_updates)
    if curve.rows:
        plot_curves({method_name: curve.path}, out_dir / f"{method_name}_eval_curve.png", f"Evaluation: {method_name}")
    return {"checkpoint": ckpt_path, "method": method, "history": history, "curve": curve.path}
