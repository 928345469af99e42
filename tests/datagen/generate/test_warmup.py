"""The driver builds the planner's compiled libraries before the workers start
(datagen/generate/warmup.py): a compiler that fails on them is one line and exit 2; a
finished build leaves a marker that lets later runs skip it."""

from __future__ import annotations

import stat

import pytest

from datagen.cli import main


@pytest.mark.slow
def test_a_compiler_that_fails_on_the_planner_is_one_line(tmp_path, monkeypatch, capsys):
    cc = tmp_path / "cc_failing_on_large.sh"  # compiles the small ESDF libraries, refuses the NLPs
    cc.write_text("#!/bin/bash\nfor a in \"$@\"; do case $a in *.c) if [ $(stat -c %s \"$a\") -gt 100000 ]; then\n"
                  "echo \"refusing $a\" >&2; exit 1; fi;; esac; done\nexec cc \"$@\"\n")  # fmt: skip
    cc.chmod(cc.stat().st_mode | stat.S_IEXEC)
    monkeypatch.setenv("CC", str(cc))
    monkeypatch.setenv("RLMM_CACHE_DIR", str(tmp_path / "cache"))
    rc = main(["generate", "--config", "tiny", "--out", str(tmp_path / "ds"), "--no-progress"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1, err
    assert "compiled back end could not be built" in err[0] and "refusing" in err[0] and "Traceback" not in err[0]
    assert not (tmp_path / "ds").exists()


@pytest.mark.slow
def test_a_finished_build_is_marked_and_skipped_next_time(tmp_path):
    from datagen.generate import load_pipeline
    from datagen.generate.run import code_fingerprint
    from datagen.generate.warmup import PlannerWarmup

    pipe = load_pipeline("tiny")
    code = code_fingerprint()
    first = PlannerWarmup(pipe, False, code)
    if first.enabled:  # the default cache may hold the marker already (another run made it)
        first.start()
        assert first.finish() > 0
    assert first.marker.exists() and first.marker.parent.name == "native"
    again = PlannerWarmup(pipe, False, code).start()
    assert not again.enabled and again.finish() is None
    assert PlannerWarmup(pipe, False, "another code version").enabled  # other code: built again
