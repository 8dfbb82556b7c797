"""Design sweeps: the workspace of a robot at each value of a design parameter, in one
store."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

import equinox as eqx
import numpy as np

from . import _store
from ._sample import sample
from ._storage import WorkspaceResult

_SWEEP_ATTR = "ctr_jax_sweep"


class SweepResult(eqx.Module):
    """A design sweep: one [`WorkspaceResult`][] per parameter value.

    **Fields:**

    - `parameter`: the swept values, shape (P,); `name`: what they are.
    - `runs`: the workspace runs, in the order of `parameter`.
    - `out`: the store, or `None`.
    """

    parameter: np.ndarray
    name: str
    runs: list
    out: Path | None = None

    def reach(self) -> np.ndarray:
        """The reach of each run (largest distance of a converged tip from the base;
        NaN where nothing converged), shape (P,)."""
        return np.array([np.nan if (r := run.summary()["reach"]) is None else r
                         for run in self.runs])

    def failure_rate(self) -> np.ndarray:
        return np.array([run.failure_rate for run in self.runs])


def sweep(
    model_for: Callable[[float], object],
    values: Sequence[float],
    samples: int,
    *,
    name: str = "parameter",
    out=None,
    resume: bool = False,
    plot: bool = True,
    **kwargs,
) -> SweepResult:
    """Sample the workspace of `model_for(v)` for every value `v` of a design parameter
    (a grid, or a random sample, of a tube's precurvature, a curved length, a tendon's
    offset …), the same actuation samples for each.

    **Arguments:**

    - `model_for`: the robot at one parameter value. Models of the same structure
      (only array values change, e.g. `eqx.tree_at` on a precurvature) share one
      compiled solver.
    - `values`: the parameter values, shape (P,).
    - `samples`: actuation samples per value.
    - `name`: the parameter's name (and unit), for the store and the plot.
    - `out`: one Zarr store for the sweep: a group `run-000`, `run-001`, … per value
      (each a workspace store of its own, see [`sample`][]), the array `parameter` and
      the attribute `ctr_jax_sweep`; or `None` to keep everything in memory.
    - `resume`: finish an interrupted sweep in `out` (finished runs are read, the
      others resumed).
    - `plot`: with `out`, write the reach against the parameter beside the store
      (`sweep.zarr` → `sweep.png`).
    - `**kwargs`: for [`sample`][] (`scheme`, `seed`, `chunk_size`, `load`,
      `executor`, …); `plot` of the single runs is off.

    **Returns:** a [`SweepResult`][].
    """
    values = np.asarray(values, dtype=float).reshape(-1)
    if values.size == 0 or not np.all(np.isfinite(values)):
        raise ValueError(f"values must be finite and not empty, got {values.tolist()}")
    out_path = None if out is None else Path(out)
    if out_path is not None:
        _prepare_sweep(out_path, values, name, resume)
    runs: list[WorkspaceResult] = []
    for i, v in enumerate(values):
        run_out = None if out_path is None else out_path / f"run-{i:03d}"
        runs.append(sample(model_for(float(v)), samples, out=run_out,
                           resume=resume and run_out is not None and _store.is_store(run_out),
                           plot=False, **kwargs))
    result = SweepResult(values, name, runs, out_path)
    if out_path is not None and plot:
        plot_reach(result, _store.plot_path(out_path))
    return result


def _prepare_sweep(out: Path, values: np.ndarray, name: str, resume: bool) -> None:
    import zarr

    record = {"name": name, "values": values.tolist(), "runs": [
        f"run-{i:03d}" for i in range(values.size)]}
    if _store.is_store(out):
        old = zarr.open_group(str(out), mode="r").attrs.get(_SWEEP_ATTR)
        if not resume:
            raise ValueError(f"out = {str(out)!r} already holds a store; pass resume=True "
                             "to finish it, or choose another folder")
        if old != record:
            raise ValueError(f"{out}: cannot resume: the sweep was started with other "
                             f"values or name (stored {old}, now {record})")
        return
    out.mkdir(parents=True, exist_ok=True)
    if any(out.iterdir()):
        raise ValueError(f"out = {str(out)!r}: the folder is not empty")
    root = zarr.open_group(str(out), mode="w-")
    root.create_array("parameter", data=values, dimension_names=("run",))
    root.attrs[_SWEEP_ATTR] = record


def plot_reach(result: SweepResult, path=None):
    """Reach (and failure rate) against the swept parameter; returns the figure."""
    from ..plot import _matplotlib

    plt = _matplotlib()
    fig, ax = plt.subplots(figsize=(5.5, 3.8), constrained_layout=True)
    ax.plot(result.parameter, 1e3 * result.reach(), "o-", label="reach")
    ax.set_xlabel(result.name)
    ax.set_ylabel("reach from the base (mm)")
    twin = ax.twinx()
    twin.plot(result.parameter, 100 * result.failure_rate(), "x--", color="tab:red",
              label="not converged")
    twin.set_ylabel("not converged (%)", color="tab:red")
    ax.set_title(f"workspace reach against {result.name}")
    if path is not None:
        fig.savefig(path, dpi=120)
    return fig
