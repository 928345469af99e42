"""Flow-policy pretraining on the ``il`` split: rectified flow, logit-normal time (Appendix C).

The loop, top to bottom: build (or resume) the policy and Adam; for each epoch, for each batch:
encode the observation, normalise the expert chunk a_1 = action_local, draw a_0 ~ N(0, I) and
t = sigmoid(z), z ~ N(-1.2, 1.2^2), minimise ||v(a_t, t, s) - (a_1 - a_0)||^2 (plus, with
``pretrain.goal_loss_weight > 0``, the goal-point loss of ``training.task_losses``); log; checkpoint.
Checkpoints carry the config, the action statistics (as the policy's buffers), the optimizer and
the (epoch, batch-in-epoch, step) position, so ``resume=True`` continues exactly where it left off.
"""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from training.checkpoint import config_of, flow_policy_from, load_checkpoint, save_checkpoint
from training.configs import ACTION_DIM, TrainingConfig
from training.errors import TrainingError
from training.task_losses import ChunkObjective
from training.models.flow_policy import FlowPolicy, logit_normal_time
from training.models.point_transformer import NeighbourCache
from training.runtime import Runtime

BatchSource = Callable[[int], Iterable[dict[str, torch.Tensor]]]  # epoch -> batches of that epoch
#: (policy in eval mode, step) -> figures for the learning curve, e.g. {"val_loss", "success"}
EvalHook = Callable[[FlowPolicy, int], dict[str, float]]
CKPT_NAME = "flow.pt"
BEST_NAME = "flow_best.pt"  # the checkpoint with the best executed success (then validation loss)


def validation_loss_hook(batches: list[dict[str, torch.Tensor]], cfg: TrainingConfig) -> EvalHook:
    """Mean flow loss on fixed held-out batches with fixed noise and flow times, so successive
    evaluations differ only by the network."""

    @torch.no_grad()
    def hook(policy: FlowPolicy, step: int) -> dict[str, float]:
        gen = torch.Generator().manual_seed(cfg.pretrain.seed + 1)
        total, n = 0.0, 0
        for b in batches:
            a1 = policy.target(b)
            a0 = torch.randn(a1.shape, generator=gen).to(policy.device)
            t = logit_normal_time(a1.shape[0], cfg.pretrain.time_mu, cfg.pretrain.time_sigma, generator=gen).to(policy.device)
            total += float(policy.flow_loss(policy.encode(b), a1, a0, t).sum())
            n += a1.shape[0]
        return {"val_loss": total / max(n, 1)}

    return hook


def pretrain(cfg: TrainingConfig, batches: BatchSource, out_dir: str | Path, *,
             action_stats: tuple[np.ndarray, np.ndarray] | None = None, stats_source: str = "given",
             resume: bool = False, meta: dict[str, Any] | None = None, progress: bool = True,
             log: Callable[[str], None] = print, eval_hook: EvalHook | None = None,
             runtime: Runtime | None = None, scene_dir: str | Path | None = None) -> dict[str, Any]:
    """Train the flow policy; returns ``{"checkpoint", "step", "losses", "curve"}`` (losses per step).

    With ``pretrain.eval_every > 0`` and an ``eval_hook``, every ``eval_every`` steps the hook's
    figures (validation loss, executed success) and the mean training loss since the last
    evaluation are appended to ``curves.csv``, ``curves.png`` is redrawn, and ``flow_best.pt``
    keeps the checkpoint with the best success (ties: the lower validation loss).

    ``runtime`` (default: ``cfg.runtime`` resolved) puts the policy on its device; batches are
    moved there as they arrive. ``scene_dir`` (the dataset's scene store) is needed by
    ``pretrain.collision_loss_weight > 0``. ``action_stats`` (mean [9], std [9]) must be given for a fresh
    run; on resume they come from the checkpoint (and the checkpoint's config replaces ``cfg``,
    like nanoGPT's resume).
    """
    out_dir = Path(out_dir)
    ckpt_path = out_dir / CKPT_NAME
    step = epoch = batch_in_epoch = 0
    minutes_before = 0.0  # wall time of the run before a resume (for max_minutes)
    if resume:
        blob = load_checkpoint(ckpt_path, kind="flow")
        # the network comes from the file; the budget (epochs, max_steps, logging) from ``cfg``,
        # so a finished run can be extended by resuming with a larger max_steps
        cfg = TrainingConfig(model=config_of(blob).model, pretrain=cfg.pretrain, posttrain=cfg.posttrain, evaluate=cfg.evaluate,
                             runtime=cfg.runtime)
        policy = flow_policy_from(blob, "flow")
        step, epoch, batch_in_epoch = (blob["state"][k] for k in ("step", "epoch", "batch_in_epoch"))
        minutes_before = float(blob["state"].get("minutes", 0.0))
        meta = {**blob["meta"], **(meta or {})}
        log(f"resuming {ckpt_path} at step {step} (epoch {epoch}, batch {batch_in_epoch})")
    else:
        if action_stats is None:
            raise TrainingError("pretrain needs action statistics for a fresh run")
        policy = FlowPolicy(cfg.model, torch.as_tensor(action_stats[0]), torch.as_tensor(action_stats[1]))
        meta = {**(meta or {}), "action_stats_source": stats_source}
    pc = cfg.pretrain
    rt = runtime or Runtime(cfg.runtime)
    policy.to(rt.device)
    policy.neighbour_cache = NeighbourCache()  # il observations repeat every epoch
    torch.manual_seed(pc.seed + step)  # a resumed run draws fresh (but reproducible) noise
    opt = torch.optim.Adam(policy.parameters(), lr=pc.lr, betas=pc.betas, weight_decay=pc.weight_decay, foreach=True)
    if resume:
        opt.load_state_dict(blob["optimizers"]["flow"])
    ema = None
    if pc.ema_decay > 0:
        ema = (flow_policy_from(blob, "flow_ema") if resume and "flow_ema" in blob["modules"] else copy.deepcopy(policy))
        ema.to(rt.device).eval().requires_grad_(False)
    n_params = sum(p.numel() for p in policy.parameters())
    log(f"flow policy: {n_params / 1e6:.2f} M parameters, batch {pc.batch_size}, lr {pc.lr}, on {rt.describe()}")

    def checkpoint(path: Path = ckpt_path) -> None:
        modules = {"flow": policy} if ema is None else {"flow": policy, "flow_ema": ema}
        save_checkpoint(path, kind="flow", config=cfg, modules=modules, optimizers={"flow": opt},
                        state={"step": step, "epoch": epoch, "batch_in_epoch": batch_in_epoch,
                               "minutes": minutes_before + (time.perf_counter() - t0) / 60.0}, meta=meta)

    from training.posttrain.curve import RewardCurve

    curve = RewardCurve(out_dir / "curves.csv")  # columns: step, eval_reward (= success), val_loss, train_loss
    best = max(((r.get("eval_reward", -1.0), -r.get("val_loss", math.inf)) for r in curve.rows), default=None)

    def evaluate() -> None:
        nonlocal best
        policy.eval()
        figs = dict(eval_hook(policy if ema is None else ema, step))
        policy.train()
        recent = losses[-pc.eval_every:] or [float("nan")]
        success = figs.pop("success", float("nan"))
        curve.record(step, success, train_loss=float(np.mean(recent)), **figs)
        key = (success if math.isfinite(success) else -1.0, -figs.get("val_loss", math.inf))
        if best is None or key > best:
            best = key
            checkpoint(out_dir / BEST_NAME)
        plot_learning_curves(curve.path, out_dir / "curves.png")
        log(f"step {step}: " + ", ".join(f"{k} {v:.4g}" for k, v in {"success": success, **figs}.items()))

    objective = ChunkObjective(pc, scene_dir)
    losses: list[float] = []
    bar = tqdm(total=pc.max_steps or None, initial=step, disable=not progress, desc="pretrain", unit="step")
    t0, done = time.perf_counter(), False
    policy.train()
    while epoch < pc.epochs and not done:
        for i, batch in enumerate(batches(epoch)):
            if i < batch_in_epoch:  # resumed mid-epoch: skip what this epoch already trained on
                continue
            batch = rt.to(batch)
            a1 = policy.target(batch)  # [B, 50, 9], the policy's frame
            a0 = torch.randn_like(a1)
            t = logit_normal_time(a1.shape[0], pc.time_mu, pc.time_sigma, device=rt.device)
            with rt.autocast():
                flow, a1_hat = policy.flow_terms(policy.encode(batch), a1, a0, t)
            per_sample, terms = objective(policy, flow, a1_hat, batch, t)
            loss, flow_loss = per_sample.mean(), flow.float().mean()  # the flow loss alone is logged (comparable to val_loss)
            if not math.isfinite(loss.item()):
                raise FloatingPointError(f"training loss is {loss.item()} (flow loss {flow_loss.item()}) at step {step}")
            opt.zero_grad(set_to_none=True)
            loss.backward()
            if pc.grad_clip > 0:
                torch.nn.utils.clip_grad_norm_(policy.parameters(), pc.grad_clip)
            for group in opt.param_groups:
                group["lr"] = learning_rate(pc, step, (time.perf_counter() - t0) / 60.0 + minutes_before)
            opt.step()
            if ema is not None:
                update_ema(ema, policy, pc.ema_decay)
            step += 1
            batch_in_epoch = i + 1
            losses.append(flow_loss.item())
            bar.update(1)
            extra = {k: f"{v.mean().item():.2f}" for k, v in terms.items()}
            bar.set_postfix(loss=f"{losses[-1]:.2f}", per_entry=f"{losses[-1] / (cfg.model.horizon * ACTION_DIM):.4f}", **extra, epoch=epoch)
            if pc.log_every and step % pc.log_every == 0 and not progress:
                shown = "".join(f" {k} {v}" for k, v in extra.items())
                log(f"step {step} epoch {epoch} loss {losses[-1]:.3f}{shown} ({(time.perf_counter() - t0) / len(losses):.3f} s/step)")
            if pc.ckpt_every and step % pc.ckpt_every == 0:
                checkpoint()
            if eval_hook is not None and pc.eval_every and step % pc.eval_every == 0:
                evaluate()
            if pc.max_steps and step >= pc.max_steps:
                done = True
                break
            if pc.max_minutes and (time.perf_counter() - t0) / 60.0 + minutes_before >= pc.max_minutes:
                log(f"stopping at step {step}: pretrain.max_minutes = {pc.max_minutes:g} reached")
                done = True
                break
        else:
            epoch, batch_in_epoch = epoch + 1, 0
    bar.close()
    checkpoint()
    if not losses and step == 0:
        raise TrainingError("the il split gave no batches: nothing to train on")
    return {"checkpoint": ckpt_path, "step": step, "losses": losses, "curve": curve.path if curve.rows else None}


def learning_rate(pc, step: int, minutes: float = 0.0) -> float:
    """The lr of optimizer step ``step`` (0-based): linear warm-up, then constant or cosine to
    ``lr * min_lr_ratio`` at ``max_steps``, or at ``max_minutes`` of wall time if that comes first
    (a time-budgeted run on a shared machine still ends at the low lr)."""
    if pc.warmup_steps and step < pc.warmup_steps:
        return pc.lr * (step + 1) / pc.warmup_steps
    if pc.lr_schedule == "constant":
        return pc.lr
    span = max(pc.max_steps - pc.warmup_steps, 1)
    frac = min(max(step - pc.warmup_steps, 0) / span, 1.0)
    if pc.max_minutes:
        frac = max(frac, min(minutes / pc.max_minutes, 1.0))
    return pc.lr * (pc.min_lr_ratio + (1.0 - pc.min_lr_ratio) * 0.5 * (1.0 + math.cos(math.pi * frac)))


@torch.no_grad()
def update_ema(ema: FlowPolicy, policy: FlowPolicy, decay: float) -> None:
    """ema <- decay * ema + (1 - decay) * policy, parameters and floating buffers alike."""
    e = [t for t in ema.state_dict().values() if t.is_floating_point()]
    p = [t for t in policy.state_dict().values() if t.is_floating_point()]
    torch._foreach_lerp_(e, p, 1.0 - decay)


def plot_learning_curves(csv_path: str | Path, png_path: str | Path) -> Path:
    """curves.png: training and validation flow loss (left), executed success on seen (right)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from training.posttrain.curve import RewardCurve

    rows = RewardCurve(csv_path).rows
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(11, 4), dpi=110)
    steps = [r["step"] for r in rows]
    for key, label in (("train_loss", "train (mean since last point)"), ("val_loss", "validation (held-out seen rows)")):
        pts = [(r["step"], r[key]) for r in rows if key in r]
        if pts:
            ax.plot(*zip(*pts), marker="o", ms=3, label=label)
    ax.set_yscale("log")
    ax.set_xlabel("step")
    ax.set_ylabel("flow loss (sum over 50 x 9)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax2.plot(steps, [r["eval_reward"] for r in rows], marker="o", ms=3, c="tab:green")
    ax2.set_ylim(-2, 102)
    ax2.set_xlabel("step")
    ax2.set_ylabel("success of executed chunks on seen (%)")
    ax2.grid(alpha=0.3)
    fig.tight_layout()
    png_path = Path(png_path)
    fig.savefig(png_path)
    plt.close(fig)
    return png_path
