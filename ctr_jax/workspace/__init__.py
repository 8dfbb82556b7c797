"""Workspace sampling: solve a robot at many admissible actuations and record where its
tip goes.

```python
import jax
jax.config.update("jax_enable_x64", True)
from ctr_jax import workspace
from ctr_jax import load_robot

robot = load_robot("robots/table5_1.toml")
result = workspace.sample(robot, 10_000, scheme="sobol", out="ws")   # or out=None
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

**Several devices.**

- CPU cores: `XLA_FLAGS=--xla_force_host_platform_device_count=2` (set before JAX is
  imported) makes two CPU devices; `sample` uses all of them (or pass `devices=`).
- A GPU: nothing to do; JAX's default devices are used.
- Several hosts: not spread yet. Under `jax.distributed.initialize(...)` every
  process draws the same samples (same seed), solves every chunk on its own local
  devices, and only process 0 writes the output folder: correct, but no faster than
  one host.

**Output folder** (`out=`; every file opens without ctr-jax):

- `manifest.json`, written first: robot, scheme, seed, bounds, sample count, chunk
  size, load, solver settings, versions.
- `chunks/chunk-NNNNNN.npz`, one NumPy archive per chunk, written atomically (a
  temporary name, then `os.replace`): `index`, `actuation`, `tip_position`,
  `tip_rotation`, `converged`, `residual_norm`, `iterations` and
  `last_iterate_tip_position` (the tip of the last Newton iterate: equal to the tip when
  converged, a location to mark failures at otherwise; not a solution).
- `summary.json` (counts, failure rate, bounding box, reach, throughput) and
  `workspace.png` (3D scatter and three projections of the reachable tip positions,
  failures marked), written at the end.

A run killed at any moment is finished by the same call with `resume=True`
(`ctr-jax workspace … --resume`): finished chunks are kept, leftover temporary files
are removed, the manifest must match, and no sample is solved or stored twice.
One process per output folder at a time.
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
    "PLOT",
    "Progress",
    "SCHEMES",
    "SUMMARY",
    "UnitSequence",
    "WorkspaceResult",
    "demo_robot",
    "draw_actuations",
    "grid",
    "halton",
    "load_workspace",
    "plot_workspace",
    "resolve_bounds",
    "run_demo",
    "sample",
    "sobol",
]
