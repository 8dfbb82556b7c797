"""Sharded solving and scheduling: `sample`."""

from __future__ import annotations

import math
import time
from pathlib import Path

import equinox as eqx
import jax
import numpy as np

from .._core.batch import _mesh, solve_batch
from .._core.integrate import AbstractIntegrator, resolve_integrator
from .._core.problem import AbstractRobotModel
from .._core.shooting import Newton
from .._core.solve import DEFAULT_INTEGRATOR, DEFAULT_NEWTON
from .._load import Load
from ._draw import _check_samples, _draw, resolve_bounds
from ._plot import _robot_title, plot_workspace
from ._progress import Progress
from ._sequences import SCHEMES
from ._storage import (
    _RESULT_FIELDS,
    PLOT,
    SUMMARY,
    WorkspaceResult,
    _concatenate,
    _prepare_folder,
    _read_chunk,
    _settings,
    _write_chunk,
    _write_json,
)

# `solve_batch`'s smallest bucket (`min_bucket`) is a compiled program of its own, which
# pays off only in long runs. Measured on one core, 1,000 cold random Table 5.1 samples:
# the loaded model solved 3.4 s faster with buckets of 128, 32 and 8 than with 128 and
# 32, and compiled 20 s longer (first call 103 s against 80 s); the free-space model
# solved no faster (4.1 s both) and compiled 14 s longer. Runs of fewer samples than this
# (the demo's 1,000) use two bucket sizes.
_LONG_RUN = 6000
_MIN_BUCKET_SHORT, _MIN_BUCKET_LONG = 32, 4


class _Run:
    """The chunk loop: every chunk solved by [`ctr_jax.solve_batch`][] (which lets
    converged samples leave and retries only the hard ones), then written."""

    def __init__(self, model, load, integrator, newton, mesh, actuations, chunk, write,
                 bar):
        self.model, self.load, self.integrator, self.newton = model, load, integrator, newton
        self.devices = list(mesh.devices.flat)
        self.actuations, self.chunk = actuations, chunk
        self.min_bucket = (_MIN_BUCKET_LONG if actuations.shape[0] >= _LONG_RUN
                           else _MIN_BUCKET_SHORT)
        self.write, self.bar = write, bar
        self.solved = 0

    def chunk_actuations(self, k):
        start = k * self.chunk
        stop = min(start + self.chunk, self.actuations.shape[0])
        return start, stop, self.actuations[start:stop]

    def dispatch(self, k) -> dict[str, np.ndarray]:
        _, _, q = self.chunk_actuations(k)
        sol = solve_batch(self.model, q, self.load, integrator=self.integrator,
                          newton=self.newton, devices=self.devices,
                          min_bucket=self.min_bucket, check=False)
        return {name: np.array(getattr(sol, name)) for name in _RESULT_FIELDS}

    def run(self, todo: list[int]) -> None:
        for k in todo:
            start, stop, q = self.chunk_actuations(k)
            data = {"index": np.arange(start, stop, dtype=np.int64),
                    "actuation": np.array(q, dtype=float)}
            data.update(self.dispatch(k))
            data["iterations"] = data["iterations"].astype(np.int64)
            self.write(k, data)
            self.solved += stop - start
            self.bar.update(stop - start)
            _on_chunk_written(k)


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
    - `chunk_size`: samples per chunk file and jitted call (at most the run's size;
      the batch is padded to a multiple of the device count, so a run may be resumed
      on another number of devices).
    - `out`: output folder (see the module docstring), or `None` to keep everything in
      memory.
    - `resume`: finish the run in `out` (its manifest must match); a missing manifest
      starts a new run.
    - `progress`: draw a progress bar on stderr; `None`: only on a terminal.
    - `quiet`: no progress bar whatever `progress` says.
    - `devices`: JAX devices to shard over (a list, or a count); default all.
    - `integrator`, `newton`: solver settings, as for [`ctr_jax.solve`][].
    - `plot`: with `out`, also write `workspace.png`.
    - `robot_file`: recorded in the manifest (the command line passes its path).

    **Returns:** a [`WorkspaceResult`][] with every sample, failures included.

    Raises `ValueError` (naming the value) for N ≤ 0, an unknown scheme, bounds outside
    the robot's constraints, a bad chunk size, an unwritable `out`, or a resume whose
    manifest does not match.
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
    load = Load() if load is None else load
    integrator = resolve_integrator(model, integrator)  # the manifest records the choice
    mesh = _mesh(devices)
    num_devices = mesh.devices.size
    lo, hi, user_bounds = resolve_bounds(model, bounds)
    # Every input is checked once, above; the draw and the chunks' solves check nothing.
    actuations = _draw(model, samples, scheme, seed, lo, hi, user_bounds)
    num = actuations.shape[0]
    if num == 0:
        raise ValueError(
            f"bounds: lower={lo.tolist()}, upper={hi.tolist()}: no grid point of "
            f"{samples} is an admissible actuation"
        )
    chunk = min(int(chunk_size), num)  # samples per file, whatever the devices
    num_chunks = math.ceil(num / chunk)
    base = np.asarray(_base_position(model, load), dtype=float)

    writer = out is not None and jax.process_index() == 0
    out_path = None if out is None else Path(out)
    settings = _settings(model, samples, num, scheme, seed, (lo, hi), user_bounds, chunk,
                         load, integrator, newton)
    if writer:
        _prepare_folder(out_path, settings, resume, base, robot_file)

    parts: dict[int, dict[str, np.ndarray]] = {}
    todo = []
    for k in range(num_chunks):
        expected = np.arange(k * chunk, min((k + 1) * chunk, num))
        data = _read_chunk(out_path, k, expected) if (writer and resume) else None
        if data is not None:
            parts[k] = data
        else:
            todo.append(k)
    if jax.process_count() > 1:  # every process must run the same chunks
        from jax.experimental import multihost_utils

        mask = np.zeros(num_chunks, np.int32)
        mask[todo] = 1
        mask = np.asarray(multihost_utils.broadcast_one_to_all(mask))
        todo = [k for k in range(num_chunks) if mask[k]]

    done = sum(p["index"].shape[0] for p in parts.values())
    bar = Progress(num, done, enabled=False if quiet else progress)

    def write(k, data):
        parts[k] = data
        if writer:
            _write_chunk(out_path, k, data)

    loop = _Run(model, load, integrator, newton, mesh, actuations, chunk, write, bar)
    t0 = time.perf_counter()
    try:
        loop.run(todo)
    finally:
        bar.close()
    elapsed = time.perf_counter() - t0
    solved = loop.solved

    result = _concatenate([parts[k] for k in sorted(parts)], base, model.num_actuators,
                          out_path, num)
    if writer:
        summary = result.summary()
        summary["this_run"] = {
            "samples_solved": solved,
            "seconds": elapsed,
            "samples_per_second": solved / elapsed if elapsed > 0 and solved else None,
            "devices": num_devices,
            "platform": mesh.devices.flat[0].platform,
        }
        _write_json(out_path / SUMMARY, summary)
        if plot:
            plot_workspace(result, out_path / PLOT,
                           title=f"{_robot_title(model, robot_file)} workspace")
    return result
