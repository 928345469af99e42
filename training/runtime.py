"""Where training runs: device, mixed precision, CPU threads and batch loading (``[runtime]``).

One place decides these for pretraining, post-training and evaluation, so a run configured
for a GPU (``pipelines/training/paper.toml``: ``device = "auto"``, bf16 autocast, loader
workers, pinned memory) and one for this 2-core CPU differ only in the TOML. Networks run on
the chosen device; the tracking controller and the metrics stay on the CPU (numpy), so the
policy's chunks are brought back to the CPU where they are executed.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterable, Iterator

import torch

from training.configs import RuntimeConfig
from training.errors import TrainingError


def resolve_device(name: str) -> torch.device:
    """``"auto"`` -> CUDA when present, else CPU; ``"cuda"`` without a GPU is a user error."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    dev = torch.device(name)
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise TrainingError(f"runtime.device = {name!r} but this machine has no CUDA device (torch {torch.__version__}); "
                            "use device = \"auto\" or \"cpu\"")
    if dev.type == "cuda" and dev.index is not None and dev.index >= torch.cuda.device_count():
        raise TrainingError(f"runtime.device = {name!r} but only {torch.cuda.device_count()} CUDA device(s) exist")
    return dev


def amp_dtype(rt: RuntimeConfig, device: torch.device) -> torch.dtype | None:
    """The autocast dtype, or None for full fp32. ``"auto"``: bf16 on a CUDA device that has it,
    fp32 on the CPU (bf16 autocast on this CPU was measured slower, BENCHMARKS.md "Training")."""
    if rt.amp == "off" or (rt.amp == "auto" and device.type != "cuda"):
        return None
    if device.type == "cuda" and not torch.cuda.is_bf16_supported():
        if rt.amp == "bf16":
            raise TrainingError("runtime.amp = 'bf16' but this GPU has no bf16; set amp = \"off\" or \"auto\"")
        return None
    return torch.bfloat16


class Runtime:
    """The resolved runtime: ``rt.device``, ``rt.autocast()``, ``rt.to(batch)``, ``rt.batches(...)``."""

    def __init__(self, cfg: RuntimeConfig):
        self.cfg = cfg
        self.device = resolve_device(cfg.device)
        self.dtype = amp_dtype(cfg, self.device)
        if self.device.type == "cpu" and cfg.threads:
            torch.set_num_threads(cfg.threads)
        if self.device.type == "cuda":
            torch.backends.cuda.matmul.allow_tf32 = True
            torch.backends.cudnn.allow_tf32 = True

    def describe(self) -> str:
        amp = f", autocast {str(self.dtype).removeprefix('torch.')}" if self.dtype else ""
        if self.device.type == "cuda":
            where = torch.cuda.get_device_name(self.device)
        else:
            where = f"{torch.get_num_threads()} threads of {os.cpu_count()} cores"
        return f"{self.device} ({where}{amp}, {self.cfg.num_workers} loader workers)"

    def autocast(self):
        """Mixed precision for forward passes (the loss and optimizer step stay fp32)."""
        if self.dtype is None:
            return contextlib.nullcontext()
        return torch.autocast(self.device.type, dtype=self.dtype)

    def to(self, batch: dict) -> dict:
        """Tensors of a batch onto the device (non-blocking from pinned memory); ids stay lists."""
        if self.device.type == "cpu":
            return batch
        return {k: v.to(self.device, non_blocking=True) if torch.is_tensor(v) else v for k, v in batch.items()}

    def batches(self, dataset, epoch: int) -> Iterator[dict]:
        """One epoch of ``ShardDataset`` batches, through DataLoader workers when configured (each
        worker reads its own row groups), pinned for the copy to a GPU, then moved to the device."""
        dataset.set_epoch(epoch)
        it: Iterable = dataset
        if self.cfg.num_workers > 0:  # not persistent: each epoch's workers see its set_epoch shuffle
            from torch.utils.data import DataLoader

            it = DataLoader(dataset, batch_size=None, num_workers=self.cfg.num_workers,
                            pin_memory=self.device.type == "cuda", prefetch_factor=2)
        for batch in it:
            yield self.to(batch)

