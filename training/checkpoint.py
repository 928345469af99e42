"""Checkpoints that carry their configuration and action normalisation (nanoGPT style).

A checkpoint is one ``torch.save`` dict of plain types and tensors (loadable with
``weights_only=True``): ``format`` (this module's version), ``kind`` ("flow" for pretraining,
"posttrain" for a post-training method), ``config`` (``TrainingConfig.to_dict()``), ``method``,
``state`` (step / epoch counters), ``modules`` and ``optimizers`` (state dicts), ``meta``
(dataset path, action-statistics source). Resuming rebuilds every network from the file alone.
Writes are atomic (temp file + rename), so a run killed mid-save keeps the previous checkpoint.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import torch

from training.configs import TrainingConfig
from training.errors import CheckpointError
from training.models.flow_policy import FlowPolicy

CHECKPOINT_FORMAT = 1


def save_checkpoint(path: str | Path, *, kind: str, config: TrainingConfig, modules: dict[str, torch.nn.Module],
                    optimizers: dict[str, torch.optim.Optimizer] | None = None, state: dict[str, Any] | None = None,
                    method: str | None = None, meta: dict[str, Any] | None = None) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    blob = {
        "format": CHECKPOINT_FORMAT,
        "kind": kind,
        "method": method,
        "config": config.to_dict(),
        "state": dict(state or {}),
        "modules": {k: m.state_dict() for k, m in modules.items()},
        "optimizers": {k: o.state_dict() for k, o in (optimizers or {}).items()},
        "meta": dict(meta or {}),
    }
    tmp = path.with_name(path.name + ".tmp")
    torch.save(blob, tmp)
    os.replace(tmp, path)
    return path


def load_checkpoint(path: str | Path, kind: str | None = None) -> dict[str, Any]:
    """Load and check a checkpoint; ``kind`` ("flow" / "posttrain") is enforced when given."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint not found: {path}")
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # truncated / foreign file: a user-fixable input problem
        raise CheckpointError(f"{path}: not a readable training checkpoint ({type(e).__name__}: {e})") from None
    if not isinstance(blob, dict) or blob.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{path}: not a checkpoint of format {CHECKPOINT_FORMAT} written by training/")
    if kind is not None and blob["kind"] != kind:
        raise CheckpointError(f"{path}: is a {blob['kind']!r} checkpoint, expected {kind!r}")
    return blob


def config_of(blob: dict[str, Any]) -> TrainingConfig:
    cfg = blob["config"]
    if "prediction" not in cfg.get("model", {}):  # written before these keys existed: v head, no chunk head
        cfg = {**cfg, "model": {**cfg["model"], "prediction": "velocity", "chunk_head": False}}
    if "action_frame" not in cfg.get("model", {}):  # written before the goal frame: the start frame
        cfg = {**cfg, "model": {**cfg["model"], "action_frame": "start"}}
    if "normalization" not in cfg.get("model", {}):  # and per-channel statistics
        cfg = {**cfg, "model": {**cfg["model"], "normalization": "channel"}}
    return TrainingConfig.from_dict(cfg, "checkpoint config")


def flow_policy_from(blob: dict[str, Any], key: str | None = None) -> FlowPolicy:
    """Rebuild the flow policy stored under ``modules[key]`` (normalisation buffers included).
    Default: the weights' moving average ``flow_ema`` when pretraining kept one, else ``flow``."""
    key = key or ("flow_ema" if "flow_ema" in blob["modules"] else "flow")
    sd = blob["modules"][key]
    policy = FlowPolicy(config_of(blob).model, sd["action_mean"], sd["action_std"])
    policy.load_state_dict(sd)
    return policy
