"""The dataset card (``README.md``), generated from the manifest and statistics, so what
it says about sizes, quality mix and loading cannot drift from the data."""

from __future__ import annotations

import json

from datagen.dataset.layout import SPLITS

_SPLIT_MEANING = {"il": "imitation (high quality only)", "rl": "offline RL (high quality + suboptimal)",
                  "seen": "evaluation, held-out tasks in training scenes", "unseen": "evaluation, tasks in unseen scenes",
                  "real": "evaluation, tasks in imported real maps (scans, reconstructions)"}


def _fmt(x: float) -> str:
    return f"{x:.4g}"


def _value_coverage(manifest: dict, stats: dict) -> list[str]:
    """What the critic sees: the sigma of every raw reward component over the normalization
    split (0 = a term it cannot learn from) and the suboptimal rows by defect."""
    norm = manifest["reward_normalization"]
    feats = stats.get("splits", {}).get(norm["split"], {}).get("features", {})
    lines = ["", f"Raw reward components over `{norm['split']}` (Appendix A; sigma 0 would make a term invisible to the critic):", "",
             "| component | weight | mu | sigma | min | max |", "| --- | ---: | ---: | ---: | ---: | ---: |"]
    for k, w, mu, sd in zip(norm["keys"], norm["weights"], norm["mu"], norm["sigma"]):
        f = feats.get(f"reward_{k}_raw", {})
        flag = " (constant!)" if not sd > 0 else ""
        lines.append(f"| `{k}`{flag} | {w} | {_fmt(mu)} | {_fmt(sd)} | {_fmt(f.get('min', float('nan')))} | {_fmt(f.get('max', float('nan')))} |")
    e = manifest["splits"].get("rl")
    n_sub = e["quality"].get("suboptimal", 0) if e else 0
    if n_sub:
        lines += ["", f"`rl` defects ({n_sub} suboptimal rows; a row can show several; high-quality rows have none):", "",
                  "| defect | rows | share of suboptimal |", "| --- | ---: | ---: |"]
        lines += [f"| `{k}` | {v} | {v / n_sub:.1%} |" for k, v in sorted(e["defects"].items(), key=lambda kv: -kv[1])]
    if manifest.get("labels"):
        p = manifest["labels"]["parameters"]
        lines += ["", "Label rule parameters (`manifest.json` labels, with the rule in words and the robot hulls it checks): "
                  + ", ".join(f"{k} {_fmt(v)}" for k, v in p.items())]
    return lines


def render_card(manifest: dict, stats: dict, data_bytes: int) -> str:
    """Markdown card: what the dataset is, how it was made, sizes, quality mix, loading."""
    splits = manifest["splits"]
    total_rows = sum(s["rows"] for s in splits.values())
    norm = manifest["reward_normalization"]
    first_split = next(s for s in SPLITS if s in splits)
    d = manifest["dims"]
    lines = [
        "# RLMM-Flow expert-planner dataset", "",
        f"Whole-body mobile manipulation trajectories for the robot `{manifest['robot']['name']}` "
        f"(robot file version {manifest['robot']['version']}, sha256 `{manifest['robot']['sha256'][:12]}...`): "
        "a Unitree Z1 arm on a differential-drive base. One row is one chunk-level transition (s, a, r, s', d): "
        f"a robot-centric point cloud of N = {d['N']} points with a type per point, the start configuration and target "
        f"pose, an action chunk of H = {d['H']} whole-body waypoints [x, y, theta, q1..q6] (world frame), the next "
        "observation at the chunk's end, five raw reward components and the normalized total reward, the planner's "
        "status and the trajectory metrics.", "",
        "## How it was made",
        "Scenes -> tasks -> expert plans (REMANI-style whole-body optimization, CasADi + IPOPT; a relaxed mode gives the "
        "suboptimal trajectories) -> exact quality labels (python-fcl) -> arc-length resampled chunks, observations and "
        "rewards -> shards. The full generator configuration, seeds and code version are in `manifest.json`.", "",
        f"- format version: `{manifest['format_version']}`; code: `{manifest['code_version'].get('git_commit') or manifest['code_version']['package_version']}`",
        f"- units SI (m, rad, s), world frame z up, quaternions **{manifest['conventions']['quaternion_order']}**",
        f"- reward normalization over the `{norm['split']}` split ({norm['count']} rows): mu = {[_fmt(x) for x in norm['mu']]}, "
        f"sigma = {[_fmt(x) for x in norm['sigma']]}, clip {norm['clip']}, weights {norm['weights']}", "",
        "## Sizes and quality mix", "",
        "| split | meaning | rows | shards | scenes | high | suboptimal | defects |",
        "| --- | --- | ---: | ---: | ---: | ---: | ---: | --- |",
    ]
    for s in SPLITS:
        if s in splits:
            e = splits[s]
            defects = ", ".join(f"{k} {v}" for k, v in e["defects"].items()) or "-"
            lines.append(f"| `{s}` | {_SPLIT_MEANING[s]} | {e['rows']} | {len(e['shards'])} | {e.get('scenes', 0)} | "
                         f"{e['quality'].get('high', 0)} | {e['quality'].get('suboptimal', 0)} | {defects} |")
    lines += _value_coverage(manifest, stats)
    lines += ["", f"{total_rows} rows; {data_bytes / 2**20:.1f} MiB in all "
              f"({data_bytes / max(total_rows, 1) / 1000:.1f} kB per transition, Parquet + MCAP shards).", ""]
    if first_split in stats.get("splits", {}):
        f = stats["splits"][first_split]["features"]
        lines += [f"Some statistics of the `{first_split}` split (all in `stats.json`):", "",
                  "| feature | mean | std | q01 | q99 |", "| --- | ---: | ---: | ---: | ---: |"]
        for k in ("planner_solve_time_s", "ee_pos_error_m", "min_clearance_m", "base_path_length_m", "reward"):
            if f.get(k, {}).get("count"):
                lines.append(f"| `{k}` | {_fmt(f[k]['mean'])} | {_fmt(f[k]['std'])} | {_fmt(f[k]['q01'])} | {_fmt(f[k]['q99'])} |")
        lines.append("")
    lines += [
        "## Files",
        "`manifest.json` (features with dtype, shape, unit and meaning; splits; sha256 of every file), `stats.json`, "
        "`scenes.parquet` (scene table), `data/<split>/shard-NNNNN.parquet` (zstd, 64-row row groups), "
        "`mcap/<split>/shard-NNNNN.mcap` (open in Foxglove: point cloud, robot spheres, base path, scene). "
        "Tensors are nested fixed-size lists with the shape in the field metadata. Check a copy with `datagen validate DIR`.", "",
        "## Loading", "", "pyarrow:", "```python",
        "import pyarrow.dataset as ds",
        f"table = ds.dataset(\"data/{first_split}\", format=\"parquet\").to_table()",
        "points = table.column(\"obs_points\").combine_chunks().flatten().flatten().to_numpy().reshape(len(table), -1, 3)",
        "```", "Hugging Face `datasets`:", "```python",
        "from datasets import load_dataset",
        f"ds = load_dataset(\"parquet\", data_files={{\"train\": \"data/{first_split}/*.parquet\"}}, split=\"train\")",
        "ds = ds.with_format(\"numpy\")  # ds[0]['action'].shape == (50, 9)", "```", "DuckDB / Polars:", "```python",
        f"import duckdb; duckdb.sql(\"SELECT split, quality, count(*) FROM 'data/*/*.parquet' GROUP BY ALL\").show()",
        f"import polars as pl; df = pl.read_parquet(\"data/{first_split}/*.parquet\")  # obs_points: Array(Float32, ({d['N']}, 3))",
        "```", "PyTorch (this repository): `training.data.ShardDataset(DIR, split, batch_size=256)`.", "",
    ]
    return "\n".join(lines)
