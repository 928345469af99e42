"""Device, mixed precision and loader workers (``[runtime]``), exercised on the CPU."""

from __future__ import annotations

import pytest
import torch

from tests.training.conftest import SyntheticSource, make_batch, tiny_config
from training.checkpoint import flow_policy_from, load_checkpoint
from training.configs import ConfigError, RuntimeConfig, TrainingConfig
from training.errors import TrainingError
from training.normalization import streaming_stats
from training.pretrain import pretrain
from training.runtime import Runtime, resolve_device


def test_auto_device_is_cuda_only_when_present():
    want = "cuda" if torch.cuda.is_available() else "cpu"
    assert resolve_device("auto").type == want
    assert Runtime(RuntimeConfig()).dtype == (torch.bfloat16 if want == "cuda" and torch.cuda.is_bf16_supported() else None)


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has a GPU")
def test_cuda_without_a_gpu_is_a_user_error():
    with pytest.raises(TrainingError, match="no CUDA device"):
        Runtime(RuntimeConfig(device="cuda"))


@pytest.mark.parametrize("bad", [{"device": "tpu"}, {"amp": "fp8"}, {"num_workers": -1}, {"device": "cuda:x"}])
def test_bad_runtime_values_name_the_key(bad):
    with pytest.raises(ConfigError, match="runtime"):
        TrainingConfig.from_dict({"runtime": bad})


def test_paper_config_asks_for_the_gpu_path():
    from training.configs import load_config

    rt = load_config("paper").runtime
    assert (rt.device, rt.amp) == ("auto", "auto") and rt.num_workers > 0


def test_bf16_autocast_pretrain_steps_on_cpu(tmp_path):
    """The autocast path the GPU run takes, on the CPU: finite losses, an fp32 checkpoint."""
    cfg = tiny_config(max_steps=4)
    cfg.runtime = RuntimeConfig(device="cpu", amp="bf16", threads=1)
    source = SyntheticSource(n_batches=2, B=4)
    out = pretrain(cfg, source, tmp_path, action_stats=streaming_stats(source(0)), progress=False, log=lambda s: None)
    assert out["step"] == 4 and all(torch.isfinite(torch.tensor(out["losses"])))
    policy = flow_policy_from(load_checkpoint(out["checkpoint"]))
    assert all(p.dtype == torch.float32 for p in policy.parameters())
    assert policy.sample_local(make_batch(2)).dtype == torch.float32


def test_loader_workers_give_the_same_rows(tmp_path):
    from tests.training.conftest import write_tiny_dataset
    from training.data_source import open_split

    write_tiny_dataset(tmp_path / "ds")
    ds, _ = open_split(tmp_path / "ds", "il", 8, shuffle=False)
    ids = lambda batches: sorted(i for b in batches for i in b["episode_id"])  # noqa: E731
    plain = ids(Runtime(RuntimeConfig(device="cpu", num_workers=0)).batches(ds, 0))
    workers = ids(Runtime(RuntimeConfig(device="cpu", num_workers=2)).batches(ds, 0))
    assert plain == workers and len(plain) == 32


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has a GPU")
def test_cli_device_flag_without_a_gpu_is_one_line(tmp_path, capsys):
    from training.cli import main

    rc = main(["pretrain", str(tmp_path), "--out", str(tmp_path / "run"), "--device", "cuda"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "no CUDA device" in err[0], err
    rc = main(["pretrain", str(tmp_path), "--out", str(tmp_path / "run"), "--device", "gpu0"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "runtime.device" in err[0], err
