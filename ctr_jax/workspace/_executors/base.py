"""The executor interface and the unit of work it runs: one chunk."""

from __future__ import annotations

import abc
import dataclasses
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from .._store import write_chunk


@dataclasses.dataclass(frozen=True)
class ChunkJob:
    """What solving a chunk needs, wherever it runs: the robot and solver settings, and
    the store its results go to (`None`: returned to the caller instead).

    A job is pickled whole to remote workers, so it holds only the robot, the settings
    and a path: the actuations travel with each task, a chunk's worth at a time."""

    model: Any
    load: Any
    integrator: Any
    newton: Any
    min_bucket: int
    store: str | None = None

    def solve(self, q: np.ndarray, devices=None) -> dict[str, np.ndarray]:
        """The solver's fields for the actuations `q` of one chunk, on `devices` (the
        local ones by default)."""
        from ..._core.batch import solve_batch
        from .._storage import _RESULT_FIELDS

        sol = solve_batch(self.model, q, self.load, integrator=self.integrator,
                          newton=self.newton, devices=devices, min_bucket=self.min_bucket,
                          check=False)
        return {name: np.array(getattr(sol, name)) for name in _RESULT_FIELDS}


@dataclasses.dataclass(frozen=True)
class ChunkDone:
    """A finished chunk: its number `k`, its sample count, and its fields when the job
    has no store (else `None`: they are in the store, marked done)."""

    k: int
    count: int
    data: dict[str, np.ndarray] | None = None


def run_chunk(job: ChunkJob, k: int, start: int, q: np.ndarray, devices=None) -> ChunkDone:
    """Solve chunk `k` (samples `start` … `start + len(q)`) and write it whole to the
    job's store, or return it."""
    q = np.asarray(q, dtype=float)
    data = {"index": np.arange(start, start + q.shape[0], dtype=np.int64), "actuation": q}
    data.update(job.solve(q, devices))
    data["iterations"] = data["iterations"].astype(np.int64)
    data["result"] = data["result"].astype(np.int32)
    if job.store is None:
        return ChunkDone(k, q.shape[0], data)
    write_chunk(job.store, k, start, data)
    return ChunkDone(k, q.shape[0])


class AbstractExecutor(abc.ABC):
    """Runs the chunks of a workspace run: [`LocalExecutor`][] (this process's JAX
    devices) or [`DaskExecutor`][] (the workers of a `dask.distributed` cluster)."""

    @abc.abstractmethod
    def run(self, job: ChunkJob, todo: Sequence[int],
            inputs: Callable[[int], tuple[int, np.ndarray]],
            on_done: Callable[[ChunkDone], None]) -> None:
        """Solve the chunks `todo`; `inputs(k)` gives chunk `k`'s first sample number
        and actuations; `on_done` is called in this process once per finished chunk
        (in any order), after its results are stored."""

    @abc.abstractmethod
    def describe(self) -> dict[str, Any]:
        """What ran the chunks, for the run's summary (JSON-ready)."""
