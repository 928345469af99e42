"""A corrupt compiled-library cache entry is rebuilt, never loaded (a full disk or a crash
of another tool can leave a truncated ``.so`` under ~/.cache/rlmm-datagen/native)."""

from __future__ import annotations

import ctypes

import pytest

from planner.backend import native

pytestmark = pytest.mark.slow  # compiles libraries into a fresh cache


@pytest.fixture
def cache(tmp_path, monkeypatch):
    if native.compiler() is None:
        pytest.skip("no C compiler")
    monkeypatch.setenv("RLMM_CACHE_DIR", str(tmp_path))
    return tmp_path / "native"


def test_a_truncated_library_is_rebuilt(cache):
    src = [native.esdf_source({"esdf_t": 4})]
    lib = native.compile_library(src, "esdf")
    good = lib.read_bytes()
    lib.write_bytes(good[: len(good) // 3])  # truncated
    again = native.compile_library(src, "esdf")
    assert again == lib and lib.read_bytes() == good
    ctypes.CDLL(str(again))


def test_an_overwritten_library_that_still_loads_is_rebuilt(cache):
    """Bytes changed but still an ELF the loader takes: only the recorded digest tells."""
    src = [native.esdf_source({"esdf_u": 4})]
    lib = native.compile_library(src, "esdf")
    good = lib.read_bytes()
    other = native.compile_library([native.esdf_source({"esdf_v": 4})], "esdf")
    lib.write_bytes(other.read_bytes())
    assert native.compile_library(src, "esdf") == lib and lib.read_bytes() == good


def test_an_entry_from_older_code_without_a_digest_is_kept_if_it_loads(cache):
    src = [native.esdf_source({"esdf_w": 4})]
    lib = native.compile_library(src, "esdf")
    lib.with_suffix(".sha256").unlink()
    mtime = lib.stat().st_mtime_ns
    assert native.compile_library(src, "esdf") == lib and lib.stat().st_mtime_ns == mtime
    assert lib.with_suffix(".sha256").exists()


def test_compiler_cpu_counts_the_compilers_and_not_other_child_processes(cache):
    """The first-run message's "CPU-seconds of C compilers" must not count a scene pool's
    processes (or any other child) as compiling."""
    import subprocess
    import sys

    c0 = native.compiler_cpu_s()
    subprocess.run([sys.executable, "-c", "s = 0\nfor i in range(3_000_000): s += i"], check=True)  # ~0.2 CPU-s, not a compiler
    assert native.compiler_cpu_s() == c0
    native.compile_library([native.esdf_source({"esdf_cpu": 4})], "esdf")
    assert native.compiler_cpu_s() > c0


def test_a_compiler_error_is_reported_with_its_message(cache):
    with pytest.raises(native.NativeUnavailable, match="error"):
        native.compile_library(["int f( { syntax"], "broken")
