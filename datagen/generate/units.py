"""Work units, per-task seeds and the quota rule that makes a run independent of workers.

A *stream* is the ordered sequence of candidate tasks of one (stream, scene): candidate
``i`` of stream ``il`` in scene ``k`` always has the same seed,

    SeedSequence(run_seed, spawn_key=(stream code, scene index, i)),

so a candidate is the same task whoever computes it and whenever. A *work unit* is one
batch of consecutive candidates ``[b * B, (b + 1) * B)`` of one stream; its outcome is a
pure function of the configuration and ``(stream, scene, b)``, and of ``need`` when it is
told to stop at the rows its stream still needs (then its records are a prefix of the
whole batch's).

The rows a stream contributes are **the first ``quota`` qualifying candidates in index
order**. Units are planned ahead from an expected yield and more are added while the
computed prefix holds too few; extra units computed beyond what the quota needed are
simply not used. So the selected rows do not depend on the number of workers, the
executor, the order units finish in, or on a kill and resume.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from datagen.generate.config import STREAM_SPLIT, STREAMS, GenerateConfig

STREAM_CODE = {s: i for i, s in enumerate(STREAMS)}


@dataclass(frozen=True)
class SceneRef:
    """A scene of the run: its id, procedural seed, and which scene set it belongs to."""

    index: int  # position in its set (train or unseen)
    scene_id: str
    seed: int
    kind: str  # "train" | "unseen" | "real" (an imported map: seed -1, never regenerated)


@dataclass(frozen=True)
class Unit:
    """One work unit: candidates ``start .. start + count - 1`` of (stream, scene)."""

    stream: str
    scene: SceneRef
    batch: int
    start: int
    count: int
    # qualifying candidates the stream still needs when every earlier batch has reported:
    # the unit stops once it has found them (the rest of the batch could never be
    # selected); None runs the whole batch
    need: int | None = None

    @property
    def uid(self) -> str:
        return f"{self.stream}-{self.scene.scene_id}-b{self.batch:04d}"

    @property
    def split(self) -> str:
        return STREAM_SPLIT[self.stream]

    @property
    def mode(self) -> str:
        return "relaxed" if self.stream == "rl_sub" else "converged"


def candidate_seed(run_seed: int, stream: str, scene_index: int, i: int) -> np.random.SeedSequence:
    """The seed sequence of one candidate task (see the module docstring)."""
    return np.random.SeedSequence(int(run_seed), spawn_key=(STREAM_CODE[stream], int(scene_index), int(i)))


def seed_int(ss: np.random.SeedSequence) -> int:
    """A non-negative int64 for the ``seed`` column, from the sequence's state."""
    return int(ss.generate_state(1, np.uint64)[0] >> np.uint64(1))


def task_id(stream: str, scene_id: str, i: int) -> str:
    """Task ids name their stream, so tasks of different splits can never coincide."""
    return f"{scene_id}/{stream}/{i:05d}"


@dataclass
class StreamState:
    """Bookkeeping of one (stream, scene): which batches exist, which are done, and the
    qualifying candidate indices they found."""

    stream: str
    scene: SceneRef
    quota: int
    max_candidates: int
    batch_size: int
    planned: int = 0  # batches handed out so far (0 .. planned-1)
    done: dict[int, list[int]] = field(default_factory=dict)  # batch -> qualifying indices

    def unit(self, b: int) -> Unit:
        start = b * self.batch_size
        return Unit(self.stream, self.scene, b, start, min(self.batch_size, self.max_candidates - start))

    @property
    def n_batches_max(self) -> int:
        return math.ceil(self.max_candidates / self.batch_size)

    def prefix(self) -> tuple[int, list[int]]:
        """(batches done contiguously from 0, qualifying indices in that prefix, sorted)."""
        n, q = 0, []
        while n in self.done:
            q.extend(self.done[n])
            n += 1
        return n, sorted(q)

    @property
    def satisfied(self) -> bool:
        """The quota is met by the contiguous prefix, or every candidate has been tried."""
        n, q = self.prefix()
        return len(q) >= self.quota or n >= self.n_batches_max

    def selected(self) -> list[int]:
        """The first ``quota`` qualifying indices (only meaningful once satisfied)."""
        return self.prefix()[1][: self.quota]

    def covered_before(self, b: int) -> bool:
        """Batches before ``b`` already hold ``quota`` qualifying candidates, so no candidate
        of batch ``b`` or later can be selected: a unit planned ahead that need not run."""
        return self._found_before(b) >= self.quota

    def _found_before(self, b: int) -> int:
        """Qualifying candidates in the reported batches before ``b``."""
        return sum(len(v) for k, v in self.done.items() if k < b)

    def likely_covered_before(self, b: int, running: set[int], yield_est: float) -> bool:
        """Batches before ``b`` would hold ``quota`` qualifying candidates if the ones still
        running (``running``) qualify at ``yield_est``: a unit worth holding back until they
        report. Never decides which rows are kept, only when (or whether) ``b`` runs."""
        found = self._found_before(b)
        expect = yield_est * sum(self.unit(k).count for k in running if k < b)
        return found + expect >= self.quota

    def with_need(self, unit: Unit) -> Unit:
        """``unit`` told how many qualifying candidates its stream still needs, when every
        batch before it has reported (else unchanged)."""
        if any(k not in self.done for k in range(unit.batch)):
            return unit
        return replace(unit, need=max(self.quota - self._found_before(unit.batch), 1))

    def gaps(self) -> list[Unit]:
        """Batches handed out but not committed: at the start of a resumed run, the units
        the interrupted run had in flight. They must run again, or the contiguous prefix
        (and with it the stream) could never complete."""
        return [self.unit(b) for b in range(self.planned) if b not in self.done]

    def plan_more(self, expected_yield: float) -> list[Unit]:
        """Units to add so that, at the expected yield, the quota would be met."""
        if self.satisfied:
            return []
        found = sum(len(v) for v in self.done.values())
        pending = self.planned - len(self.done)
        need = self.quota - found
        if need <= 0 and pending > 0:
            return []  # enough found, waiting for earlier batches to close the prefix
        want = math.ceil(max(need, 1) / (expected_yield * self.batch_size)) - pending
        want = max(want, 1 if pending == 0 else 0)
        new = list(range(self.planned, min(self.planned + want, self.n_batches_max)))
        self.planned += len(new)
        return [self.unit(b) for b in new]


def stream_batch_size(cfg: GenerateConfig, quota: int) -> int:
    """Candidates per unit of a stream: ``batch_size``, or fewer when the quota at the
    expected yield needs fewer (a stream that needs one row does not plan 16 candidates;
    small runs wasted most of their candidates that way: 160 planned for 28 rows). A
    function of the configuration only, so units (and rows) stay independent of workers."""
    return max(1, min(cfg.batch_size, math.ceil(quota / cfg.expected_yield)))


def make_streams(cfg: GenerateConfig, train: list[SceneRef], unseen: list[SceneRef],
                 real: list[SceneRef] = ()) -> list[StreamState]:
    """Every (stream, scene) with a non-zero quota, in a fixed order; the ``real`` stream
    runs in the imported maps only, so real scenes never reach a training split."""
    out = []
    for stream in STREAMS:
        for sc in unseen if stream == "unseen" else real if stream == "real" else train:
            q = cfg.quota(stream)
            if q > 0:
                out.append(StreamState(stream, sc, q, cfg.max_candidates(stream), stream_batch_size(cfg, q)))
    return out
