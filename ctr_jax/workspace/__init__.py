"""Workspace sampling: solve a robot at many admissible actuations and record where its
tip goes.

```python
import jax
jax.config.update("jax_enable_x64", True)
from ctr_jax import workspace
from ctr_jax import load_robot

robot = load_robot("robots/table5_1.toml")
result = workspace.sample(robot, 10_000, scheme="sobol", out="ws.zarr")   # or out=None
result.tip_position[result.converged]                              # (k, 3) array
```

**How samples are drawn.** A scheme (`"random"`, `"sobol"`, `"halton"`, `"grid"`)
gives points of the unit cube $[0, 1]^{n_q}$; with the default bounds the model's own
`actuation_from_unit` maps them onto admissible actuations (for concentric tubes, onto
the ordered-β set, which is not a box). User `bounds` must lie inside the model's
`actuation_bounds()`; the cube is then mapped affinely onto them and points the model
does not admit (`is_admissible`) are skipped, the stream continuing until the requested
count is reached (a grid keeps only its admissible points). Every sample is admissible.

**How they are solved.** In chunks of `chunk_size` samples by
[`ctr_jax.solve_batch`][]: Newton in short passes over the chunk, converged samples
leaving between passes and the rest packed into smaller buckets (a few compiled
shapes), then a warm start from the nearest converged neighbour and continuation for
what is left. Each bucket is split over all JAX devices along the batch axis
(`jax.shard_map` over a 1-D mesh; buckets are multiples of the device count).
Samples that still do not converge are kept with `converged = False`, NaN tip pose and
their residual; they are never dropped.

**Where the chunks are solved** (`executor=`):

- [`LocalExecutor`][] (the default): this process's JAX devices. Several CPU devices:
  `XLA_FLAGS=--xla_force_host_platform_device_count=2` (set before JAX is imported);
  a GPU: nothing to do (JAX's default devices are used). Under
  `jax.distributed.initialize(...)` every process solves every chunk on its own local
  devices and only process 0 writes the store: correct, but no faster than one host.
- [`DaskExecutor`][] (`pip install "ctr_jax[distributed]"`): one task per chunk on the
  workers of a `dask.distributed` cluster (`DaskExecutor(workers=K)` starts a
  `LocalCluster` of K processes; `scheduler="tcp://host:8786"` joins a running one;
  on the command line `--workers K` or `--scheduler ADDRESS`). Each task solves its
  chunk on its worker's devices and writes its own region of the store, which must be
  on a file system every worker sees; the workers share JAX's persistent compilation
  cache (`compilation_cache=`), so each program is compiled once. A worker that dies
  costs only time: Dask runs its tasks again on the others.

**The store** (`out=`): one [Zarr](https://zarr.dev) v3 store per run, readable without
ctr-jax (`zarr.open(out)`, `xarray.open_zarr(out, consolidated=False)`):

- arrays along the sample axis, chunked by `chunk_size`: `index` (the sample number,
  written with its chunk), `actuation` (N, n_q), `tip_position` (N, 3), `tip_rotation`
  (N, 3, 3), `converged`, `residual_norm`, `iterations`, `result` (the
  [`ctr_jax.Result`][] codes) and `last_iterate_tip_position` (the tip of the last
  Newton iterate: equal to the tip when converged, a location to mark failures at
  otherwise; not a solution); dimension names `sample`, `actuator`, `axis`, `row`,
  `column` (for xarray). Samples not yet solved read as the fill values (NaN, −1,
  False).
- `done` (one flag per chunk): a chunk's flag is written after all its arrays, so a
  chunk is finished only when flagged; a chunk written in part by a killed process is
  solved again, never trusted.
- the attribute `ctr_jax`: settings (robot description and fingerprint, scheme, seed,
  bounds, sample count, chunk size, load, solver settings) and versions; `summary`
  (counts, failure rate, bounding box, reach, throughput), written at the end.
- beside the store, the plot of the reachable tip positions (3D scatter and three
  projections, failures marked): `run.zarr` → `run.png`.

**Design sweeps.** [`sweep`][] samples the workspace of a robot at each value of a
design parameter (a tube's precurvature, a curved length, …) into one store (a group
per value) and plots the reach against the parameter: see [`SweepResult`][].

A run killed at any moment is finished by the same call with `resume=True`
(`ctr-jax workspace … --resume`): only the chunks not flagged done are solved, the
settings must match, and no sample is stored twice. Runs in the `.npz` layout of
earlier versions (`manifest.json` and `chunks/chunk-NNNNNN.npz`) are still read by
[`load_workspace`][]; [`convert_workspace`][] turns one into a store (and then
`resume=True` finishes it).
"""

import importlib

# The public names, imported on first use (PEP 562): the command line reads the sampling
# schemes from `._sequences` (NumPy only) without importing JAX through the rest.
_NAMES = {
    "draw_actuations": "_draw",
    "resolve_bounds": "_draw",
    "demo_robot": "_demo",
    "run_demo": "_demo",
    "plot_workspace": "_plot",
    "Progress": "_progress",
    "AbstractExecutor": "_executors.base",
    "LocalExecutor": "_executors.local",
    "DaskExecutor": "_executors.dask",
    "convert_workspace": "_storage",
    "SweepResult": "_sweep",
    "plot_reach": "_sweep",
    "sweep": "_sweep",
    "sample": "_sample",
    "SCHEMES": "_sequences",
    "UnitSequence": "_sequences",
    "grid": "_sequences",
    "halton": "_sequences",
    "sobol": "_sequences",
    "PLOT": "_storage",
    "SUMMARY": "_storage",
    "WorkspaceResult": "_storage",
    "load_workspace": "_storage",
}


def __getattr__(name):
    if name not in _NAMES:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{_NAMES[name]}", __name__), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_NAMES))


__all__ = [
    "AbstractExecutor",
    "DaskExecutor",
    "LocalExecutor",
    "PLOT",
    "Progress",
    "SCHEMES",
    "SUMMARY",
    "SweepResult",
    "UnitSequence",
    "WorkspaceResult",
    "convert_workspace",
    "demo_robot",
    "draw_actuations",
    "grid",
    "halton",
    "load_workspace",
    "plot_reach",
    "plot_workspace",
    "resolve_bounds",
    "run_demo",
    "sample",
    "sobol",
    "sweep",
]
