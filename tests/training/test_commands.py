"""Commands through the real loader: wrong format / missing columns fail in one line; a tiny run."""

from __future__ import annotations

import json

import pyarrow.parquet as pq
import pytest

from tests.training.conftest import MINI_MODEL_TOML, write_tiny_dataset
from training.cli import main


@pytest.fixture(scope="module")
def tiny_ds(tmp_path_factory):
    root = tmp_path_factory.mktemp("ds") / "tiny"
    write_tiny_dataset(root, n_points=96, sizes={"il": 16, "rl": 16, "seen": 4, "unseen": 4})
    return root


def _config(tmp_path):
    path = tmp_path / "cfg.toml"
    path.write_text(MINI_MODEL_TOML + """
[pretrain]
batch_size = 8
max_steps = 4
lr = 1e-3
goal_loss_weight = 1.0
sideways_loss_weight = 1.0
[posttrain]
batch_size = 8
total_updates = 3
warmup_updates = 1
t_cf = 2
eval_every = 2
eval_batches = 1
""")
    return path


def test_wrong_format_version_is_one_clear_line(tiny_ds, tmp_path, capsys):
    import shutil

    bad = tmp_path / "bad"
    shutil.copytree(tiny_ds, bad)
    m = json.loads((bad / "manifest.json").read_text())
    m["format_version"] = "99.0.0"
    (bad / "manifest.json").write_text(json.dumps(m))
    rc = main(["pretrain", str(bad), "--out", str(tmp_path / "o"), "--config", str(_config(tmp_path))])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "format version" in err[0], err


def test_missing_columns_is_one_clear_line(tiny_ds, tmp_path, capsys):
    import shutil

    bad = tmp_path / "bad"
    shutil.copytree(tiny_ds, bad)
    for p in (bad / "data").rglob("*.parquet"):
        t = pq.read_table(p)
        pq.write_table(t.drop_columns(["next_obs_points"]), p)
    rc = main(["posttrain", str(bad), "--flow", str(tmp_path / "none.pt"), "--out", str(tmp_path / "o"),
               "--config", str(_config(tmp_path))])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "next_obs_points" in err[0], err


def test_bad_config_key_and_missing_checkpoint(tiny_ds, tmp_path, capsys):
    cfg = tmp_path / "typo.toml"
    cfg.write_text("[pretrain]\nlearning_rate = 1e-3\n")
    assert main(["pretrain", str(tiny_ds), "--out", str(tmp_path / "o"), "--config", str(cfg)]) == 2
    assert "unknown key(s) learning_rate" in capsys.readouterr().err
    rc = main(["posttrain", str(tiny_ds), "--flow", str(tmp_path / "none.pt"), "--out", str(tmp_path / "o"),
               "--config", str(_config(tmp_path))])
    assert rc == 2 and "checkpoint not found" in capsys.readouterr().err


@pytest.mark.slow
def test_pretrain_then_posttrain_through_the_loader(tiny_ds, tmp_path, capsys):
    cfg = str(_config(tmp_path))
    assert main(["pretrain", str(tiny_ds), "--out", str(tmp_path), "--config", cfg, "--no-progress"]) == 0
    # start frame, per channel: the normalization comes from the dataset's own statistics
    assert "action statistics from stats.json" in capsys.readouterr().out
    assert main(["posttrain", str(tiny_ds), "--flow", str(tmp_path / "flow.pt"), "--method", "rlmm_flow", "iql",
                 "--out", str(tmp_path), "--config", cfg, "--no-progress"]) == 0
    assert (tmp_path / "rlmm_flow.pt").is_file() and (tmp_path / "eval_curves.png").is_file()
    # the sampled-chunk diagnostic the issue-20 probes report ("planned EE")
    from benchmarks.diag_sampled_chunks import main as diag

    capsys.readouterr()
    assert diag([str(tmp_path / "flow.pt"), str(tiny_ds), "--splits", "il", "seen"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert [line.split(" ")[0] for line in out] == ["il", "seen"] and all("sampled: final EE median" in line for line in out)


def test_configs_load_by_name_from_any_directory(tmp_path, monkeypatch, capsys):
    from training.configs import load_config

    monkeypatch.chdir(tmp_path)  # the default `--config cpu_small` used to be a cwd-relative path
    (tmp_path / "cpu_small").mkdir()  # a folder of that name is not a config
    assert load_config("cpu_small").pretrain.batch_size == 16
    assert load_config("paper").pretrain.batch_size == 256  # Appendix C
    assert main(["pretrain", str(tmp_path), "--config", "nope", "--out", str(tmp_path / "run")]) == 2
    assert "named configs: ['cpu_hour', 'cpu_small', 'paper']" in capsys.readouterr().err
