"""`ctr-jax demo`: the main job on a built-in robot."""

from __future__ import annotations

from pathlib import Path

from .._load import Load
from .._workspace_demo import demo_robot
from ._plot import _robot_title, plot_workspace
from ._sample import sample
from ._storage import PLOT, WorkspaceResult, _SettingsMismatch

DEMO_STORE = "samples.zarr"


def run_demo(out_dir="ctr-jax-demo", *, robot_file=None, samples: int | None = None,
             quiet: bool = False, resume: bool = True) -> WorkspaceResult:
    """A workspace run that writes `out_dir/workspace.png` (and its samples to the Zarr
    store `out_dir/samples.zarr`): by default of a built-in
    robot (a nitinol rod actuated by its tip moment, under its own weight; 4000 Sobol
    samples, about half a minute on a laptop CPU, compilation included), or of the
    robot in `robot_file` (e.g. `robots/table5_1.toml`; 2000 samples by default;
    a concentric-tube robot under the free-space model, exact without load).

    **Arguments:**

    - `out_dir`: output folder; an earlier demo's is finished or, if complete, only
      summarised and plotted again (`resume`).
    - `robot_file`: a robot file to sample instead of the built-in robot.
    - `samples`: sample count (default: 4000 for the built-in robot, 2000 otherwise).
    - `quiet`: no progress bar.

    **Returns:** the [`WorkspaceResult`][].
    """
    if robot_file is None:
        model, load, default_samples, title = demo_robot()
    else:
        from ..robot_files import load_robot

        model, load, default_samples = load_robot(robot_file), Load(), 2000
        free_space = getattr(model, "free_space", None)
        if callable(free_space):
            # No load: the free-space torsion model (eqs. 3.19-3.25) is the loaded
            # model's exact zero-load case, with fewer states (faster to compile and
            # to run).
            model = free_space()
        title = _robot_title(model, robot_file)
    out = Path(out_dir)
    try:
        result = sample(model, samples or default_samples, scheme="sobol", load=load,
                        chunk_size=500, out=out / DEMO_STORE, resume=resume,
                        quiet=quiet, plot=False, robot_file=robot_file)
    except _SettingsMismatch as e:
        raise ValueError(
            f"{out} holds another demo run, which this one cannot finish: {e.details}; "
            "choose another folder (--out) or delete this one"
        ) from None
    plot_workspace(result, out / PLOT, title=title)
    return result
