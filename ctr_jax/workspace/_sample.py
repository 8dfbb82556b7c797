"""The entry point: `sample` (drawing, the store, and an executor solving the chunks)."""

from __future__ import annotations

import math
import time
from pathlib import Path

import equinox as eqx
import jax
import numpy as np

from .._core.integrate import AbstractIntegrator, resolve_integrator
from .._core.problem import AbstractRobotModel
from .._core.shooting import Newton
from .._core.solve import DEFAULT_INTEGRATOR, DEFAULT_NEWTON
from .._load import Load
from . import _store
from ._draw import _check_samples, _draw, resolve_bounds
from ._executors.base import AbstractExecutor, ChunkDone, ChunkJob
from ._executors.local import LocalExecutor
from ._plot import _robot_title, plot_workspace
from ._progress import Progress
from ._sequences import SCHEMES
from ._storage import (
    WorkspaceResult,
    _concatenate,
    _prepare_store,
    _settings,
)

# `solve_batch`'s smallest bucket (`min_bucket`) is a compiled program of its own, which
# pays off only in long runs. Measured on one core, 1,000 cold random Table 5.1 samples:
# the loaded model solved 3.4 s faster with buckets of 128, 32 and 8 than with 128 and
# 32, and compiled 20 s longer (first call 103 s against 80 s); the free-space model
# solved no faster (4.1 s both) and compiled 14 s longer. Runs of fewer samples than this
# (the demo's 1,000) use two bucket sizes.
_LONG_RUN = 6000
_MIN_BUCKET_SHORT, _MIN_BUCKET_LONG = 32, 4


@eqx.filter_jit
def _base_position(model, load):
    q = model.default_actuation()
    y0 = model.initial_state(model.initial_guess(q, load), q, load)
    return model.pose(y0)[0]


def _on_chunk_written(k: int) -> None:
    """Called after chunk `k` is safely on disk (tests replace it to simulate a kill)."""


# --- the entry point ----------------------------------------------------------------------


def sample(
    model: AbstractRobotModel,
    samples: int,
    *,
    scheme: str = "random",
    seed: int = 0,
    bounds=None,
    load: Load | None = None,
    chunk_size: int = 1024,
    out=None,
    resume: bool = False,
    progress: bool | None = None,
    quiet: bool = False,
    devices=None,
    executor: AbstractExecutor | None = None,
    integrator: AbstractIntegrator = DEFAULT_INTEGRATOR,
    newton: Newton = DEFAULT_NEWTON,
    plot: bool = True,
    robot_file=None,
) -> WorkspaceResult:
    """Sample the workspace of `model`: solve it at `samples` admissible actuations.

    **Arguments:**

    - `model`: any robot model with actuators (its `actuation_bounds`,
      `actuation_from_unit` and `is_admissible` define what is sampled); a model without
      actuators is solved `samples` times at its one configuration.
    - `samples`: number of samples N > 0 (`"grid"`: the largest full grid of at most N).
    - `scheme`: `"random"` (uniform), `"sobol"`, `"halton"` or `"grid"`.
    - `seed`: makes `"random"` reproducible and shifts Sobol/Halton (see
      [`draw_actuations`][]).
    - `bounds`: `None` (the robot's own constraints) or `(lower, upper)` inside them,
      model order, SI units (NaN keeps the robot's bound); outside: `ValueError`.
    - `load`: a constant external [`Load`][] for every sample; default none.
    - `chunk_size`: samples per chunk of the store and per task (at most the run's
      size; the batch is padded to a multiple of the device count, so a run may be
      resumed on another number of devices, or with another executor).
    - `out`: the run's Zarr store, a folder (see the module docstring), or `None` to
      keep everything in memory.
    - `resume`: finish the run in `out` (its settings must match); a missing store
      starts a new run.
    - `progress`: draw a progress bar on stderr; `None`: only on a terminal.
    - `quiet`: no progress bar whatever `progress` says.
    - `devices`: JAX devices to shard over (a list, or a count); default all. Only for
      the default executor.
    - `executor`: where the chunks are solved: default `LocalExecutor(devices)`; a
      [`DaskExecutor`][] needs `out`.
    - `integrator`, `newton`: solver settings, as for [`ctr_jax.solve`][].
    - `plot`: with `out`, also write the plot beside the store (`run.zarr` →
      `run.png`).
    - `robot_file`: recorded in the store's attributes (the command line passes its
      path).

    **Returns:** a [`WorkspaceResult`][] with every sample, failures included.

    Raises `ValueError` (naming the value) for N ≤ 0, an unknown scheme, bounds outside
    the robot's constraints, a bad chunk size, an unwritable `out`, or a resume whose
    settings do not match.
    """
    samples = _check_samples(samples)
    if isinstance(chunk_size, bool) or not isinstance(chunk_size, (int, np.integer)) or (
        chunk_size <= 0
    ):
        raise ValueError(f"chunk_size must be a positive integer, got {chunk_size!r}")
    if scheme not in SCHEMES:
        raise ValueError(f"scheme must be one of {', '.join(SCHEMES)}; got {scheme!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    if resume and out is None:
        raise ValueError("resume=True needs the output folder `out` of the run to finish")
    if executor is None:
        executor = LocalExecutor(devices)
    elif devices is not None:
        raise ValueError("devices: only for the default executor; give the executor "
                         "its devices instead")
    elif not isinstance(executor, LocalExecutor) and out is None:
        raise ValueError(f"a {type(executor).__name__} writes its chunks to a store: "
                         "give `out`")
    load = Load() if load is None else load
    integrator = resolve_integrator(model, integrator)  # the store records the choice
    lo, hi, user_bounds = resolve_bounds(model, bounds)
    # Every input is checked once, above; the draw and the chunks' solves check nothing.
    actuations = _draw(model, samples, scheme, seed, lo, hi, user_bounds)
    num = actuations.shape[0]
    if num == 0:
        raise ValueError(
            f"bounds: lower={lo.tolist()}, upper={hi.tolist()}: no grid point of "
            f"{samples} is an admissible actuation"
        )
    chunk = min(int(chunk_size), num)  # samples per store chunk, whatever the devices
    num_chunks = math.ceil(num / chunk)
    base = np.asarray(_base_position(model, load), dtype=float)

    # Under `jax.distributed`, every process solves every chunk; process 0 writes.
    writer = out is not None and jax.process_index() == 0
    out_path = None if out is None else Path(out)
    settings = _settings(model, samples, num, scheme, seed, (lo, hi), user_bounds, chunk,
                         load, integrator, newton)
    finished = np.zeros(num_chunks, bool)
    if writer:
        finished = _prepare_store(out_path, settings, resume, base, robot_file,
                                  model.num_actuators, _labels(model))
    todo = np.flatnonzero(~finished).tolist()
    if jax.process_count() > 1:  # every process must run the same chunks
        from jax.experimental import multihost_utils

        mask = np.asarray(multihost_utils.broadcast_one_to_all((~finished).astype(np.int32)))
        todo = np.flatnonzero(mask).tolist()

    def inputs(k):
        start = k * chunk
        return start, actuations[start:min(start + chunk, num)]

    job = ChunkJob(model, load, integrator, newton,
                   _MIN_BUCKET_LONG if num >= _LONG_RUN else _MIN_BUCKET_SHORT,
                   str(out_path) if writer else None)
    parts: dict[int, dict[str, np.ndarray]] = {}
    done = num - sum(inputs(k)[1].shape[0] for k in todo)
    bar = Progress(num, done, enabled=False if quiet else progress)
    solved = 0

    def on_done(chunk_done: ChunkDone):
        nonlocal solved
        if chunk_done.data is not None:
            parts[chunk_done.k] = chunk_done.data
        solved += chunk_done.count
        bar.update(chunk_done.count)
        _on_chunk_written(chunk_done.k)

    t0 = time.perf_counter()
    try:
        if todo:  # a finished run starts no cluster
            executor.run(job, todo, inputs, on_done)
    finally:
        bar.close()
    elapsed = time.perf_counter() - t0

    if writer:
        from ._storage import _load_store

        result = _load_store(out_path)
        summary = result.summary()
        summary["this_run"] = {
            "samples_solved": solved,
            "seconds": elapsed,
            "samples_per_second": solved / elapsed if elapsed > 0 and solved else None,
            **executor.describe(),
        }
        _store.write_summary(out_path, summary)
        if plot:
            plot_workspace(result, _store.plot_path(out_path),
                           title=f"{_robot_title(model, robot_file)} workspace")
        return result
    return _concatenate([parts[k] for k in sorted(parts)], base, model.num_actuators,
                        out_path, num)


def _labels(model):
    try:
        return model.actuator_labels()
    except (NotImplementedError, AttributeError):
        return None
