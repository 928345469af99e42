"""Build the expert planner's compiled libraries in the driver, before any worker starts.

Why: on a machine with an empty cache (``planner.backend.native``) every worker would
build the same libraries: the first takes the compile lock and the others wait on it,
library after library, so the compilers ran one at a time while the progress bar sat at
0 with no word. Built here, in a thread that runs while the scenes are made, the
libraries compile side by side on every core (``native.compile_library_async``), the
run says what it is compiling and for how long, and the workers find them cached.

Once the libraries of one code version and planner configuration are built, a marker in
the cache says so and later runs skip the build here (about 2 s of code generation): the
marker is only a shortcut; a worker that misses a library still builds it.
"""

from __future__ import annotations

import logging
import sys
import threading
import time

log = logging.getLogger(__name__)
NATIVE_LOGGER = "planner.backend.native"


class PlannerWarmup:
    """``start()`` builds the planner (codegen, then its libraries compile in the
    background); ``finish()`` waits for them and returns the seconds it took (None when
    nothing was built here: another planner, or the interpreted back end)."""

    def __init__(self, pipeline, progress: bool, code: str) -> None:
        from datagen.generate.config import GenerateConfig

        self.enabled = pipeline.generate.planner == GenerateConfig.planner and pipeline.planner_config().backend != "python"
        self.pipeline, self.progress = pipeline, progress
        self.marker = _marker(pipeline, code) if self.enabled else None
        if self.marker is not None and self.marker.exists():
            self.enabled = False
        self._thread: threading.Thread | None = None
        self._error: BaseException | None = None
        self._handler: logging.Handler | None = None
        self.seconds: float | None = None
        self.compile_cpu_s = 0.0

    def start(self) -> "PlannerWarmup":
        if not self.enabled:
            return self
        if self.progress:  # the compile messages (INFO) go to stderr while the run is interactive
            self._handler = logging.StreamHandler(sys.stderr)
            self._handler.setFormatter(logging.Formatter("%(message)s"))
            lg = logging.getLogger(NATIVE_LOGGER)
            lg.addHandler(self._handler)
            self._level = lg.level
            lg.setLevel(logging.INFO)
        from planner.backend.native import compiler_cpu_s

        self._t0, self._cc0, self._t_done = time.perf_counter(), compiler_cpu_s(), None
        self._thread = threading.Thread(target=self._build, name="planner-warmup", daemon=True)
        self._thread.start()
        return self

    def _build(self) -> None:
        try:
            from planner.expert import ExpertPlanner
            from planner.robot import load_robot

            planner = ExpertPlanner(load_robot(), self.pipeline.planner_config(), self.pipeline.task_config())
            for part in (planner.nlp, planner.ik):
                part.problem.wait()
        except BaseException as e:  # noqa: BLE001 - re-raised in finish(), on the main thread
            self._error = e
        finally:  # when the libraries were ready, not when the scenes were (finish's caller)
            self._t_done = time.perf_counter()

    def finish(self) -> float | None:
        if self._thread is None:
            return None
        from planner.backend.native import compiler_cpu_s

        self._thread.join()
        self.seconds = (self._t_done or time.perf_counter()) - self._t0
        self.compile_cpu_s = compiler_cpu_s() - self._cc0
        if self._handler is not None and self.compile_cpu_s > 1.0:
            print(f"planner ready after {self.seconds:.0f} s ({self.compile_cpu_s:.0f} CPU-seconds of C compilers)", file=sys.stderr)
        if self._handler is not None:
            lg = logging.getLogger(NATIVE_LOGGER)
            lg.removeHandler(self._handler)
            lg.setLevel(self._level)
        if self._error is not None:
            from datagen.errors import DatagenError
            from planner.backend.native import NativeUnavailable

            if isinstance(self._error, NativeUnavailable):  # a compiler that fails: one line, as the workers say it
                raise DatagenError(f"the planner's compiled back end could not be built ({str(self._error)[:300]}); fix the "
                                   "compiler, or set backend = \"python\" in the pipeline's [planner] table") from None
            raise self._error
        try:
            self.marker.write_text("the planner's compiled libraries of this code and configuration are built\n")
        except OSError:  # a read-only cache: the workers find the libraries all the same
            pass
        return self.seconds


def _marker(pipeline, code: str):
    """The cache file that says this code's and configuration's libraries are built."""
    import hashlib

    import casadi

    from planner.backend import native

    key = "\0".join((code, casadi.__version__, repr(pipeline.planner_config()), " ".join(native.CFLAGS), str(native.compiler())))
    return native.cache_dir() / f"warm_{hashlib.sha1(key.encode()).hexdigest()[:16]}"
