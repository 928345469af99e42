"""The data folders a wheel installs, and where an installed package finds them."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

import datagen.resources as res

REPO = Path(__file__).resolve().parents[2]
DATA_FOLDERS = ("pipelines", "datasets/schema")


def test_every_data_file_is_shipped_in_wheels():
    """Each file under the top-level data folders matches a data-files glob, installed at the
    same relative path under share/rlmm-datagen (a new schema file the globs miss would be
    absent from ``pip install .``)."""
    spec = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]["data-files"]
    shipped = {}
    for dest, globs in spec.items():
        assert dest.startswith(f"share/{res.DIST}/"), dest
        for g in globs:
            for f in REPO.glob(g):
                shipped[f.relative_to(REPO).as_posix()] = f"{dest}/{f.name}"
    have = {f.relative_to(REPO).as_posix() for d in DATA_FOLDERS for f in (REPO / d).rglob("*") if f.is_file()}
    assert have and have <= set(shipped), sorted(have - set(shipped))
    for src, dst in shipped.items():
        assert dst == f"share/{res.DIST}/{src}"


def test_installed_copy_is_found_outside_a_checkout(tmp_path, monkeypatch):
    monkeypatch.setattr(res, "_CHECKOUT", tmp_path / "site-packages")  # no pyproject.toml: a wheel install
    (tmp_path / "site-packages" / "datasets").mkdir(parents=True)  # e.g. Hugging Face's datasets package
    monkeypatch.setattr(res.sysconfig, "get_path", lambda name: str(tmp_path / "prefix"))
    with pytest.raises(RuntimeError, match="datasets/schema"):
        res.resource_dir("datasets/schema")
    (tmp_path / "prefix" / "share" / res.DIST / "datasets" / "schema").mkdir(parents=True)
    assert res.resource_dir("datasets/schema") == tmp_path / "prefix" / "share" / res.DIST / "datasets" / "schema"


def test_checkout_folders_are_used_in_place():
    assert res.resource_dir("pipelines") == REPO / "pipelines"
