"""The workspace plot."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ._storage import WorkspaceResult

# --- plot ---------------------------------------------------------------------------------


def plot_workspace(result: WorkspaceResult, path=None, *, title=None, max_points=50_000):
    """Draw the reachable tip positions: a 3D scatter and the x–z, y–z and x–y
    projections, converged tips coloured by distance from the base, failures marked
    with red crosses at the tip of their last Newton iterate.

    **Arguments:**

    - `result`: a [`WorkspaceResult`][].
    - `path`: write a PNG there if given.
    - `max_points`: draw at most this many points of each kind (evenly thinned).

    **Returns:** the matplotlib figure.
    """
    from ..plot import _equal_3d, _matplotlib

    plt = _matplotlib()
    ok = result.converged
    tips = result.tip_position[ok]
    fails = result.last_iterate_tip_position[~ok]
    fails = fails[np.all(np.isfinite(fails), axis=1)]
    if tips.size:  # failures far outside the workspace would squash the plot
        lo, hi = tips.min(0), tips.max(0)
        margin = 0.25 * np.max(hi - lo) + 1e-9
        near = np.all((fails >= lo - margin) & (fails <= hi + margin), axis=1)
        fails = fails[near]
    tips, fails = _thin(tips, max_points), _thin(fails, max_points)
    dist = np.linalg.norm(tips - result.base_position, axis=1)
    n_fail = int(np.sum(~ok))

    fig = plt.figure(figsize=(11, 8))
    ax3 = fig.add_subplot(2, 2, 1, projection="3d")
    views = [(0, 2, "x (m)", "z (m)"), (1, 2, "y (m)", "z (m)"), (0, 1, "x (m)", "y (m)")]
    axes2 = [fig.add_subplot(2, 2, i + 2) for i in range(3)]
    size = 4 if len(tips) > 2000 else 10
    sc = None
    if len(tips):
        sc = ax3.scatter(tips[:, 0], tips[:, 1], tips[:, 2], c=dist, s=size,
                         cmap="viridis", depthshade=False, label="converged")
    if len(fails):
        ax3.scatter(fails[:, 0], fails[:, 1], fails[:, 2], c="red", marker="x", s=18,
                    label=f"not converged ({n_fail}; last iterate)")
    for ax, (a, b, xl, yl) in zip(axes2, views):
        if len(tips):
            ax.scatter(tips[:, a], tips[:, b], c=dist, s=size, cmap="viridis",
                       linewidths=0)
        if len(fails):
            ax.scatter(fails[:, a], fails[:, b], c="red", marker="x", s=18)
        ax.plot(result.base_position[a], result.base_position[b], "k^", ms=6)
        ax.set_xlabel(xl)
        ax.set_ylabel(yl)
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(True, alpha=0.3)
    ax3.set_xlabel("x (m)")
    ax3.set_ylabel("y (m)")
    ax3.set_zlabel("z (m)")
    pts = [p for p in (tips, fails, result.base_position[None]) if len(p)]
    _equal_3d(ax3, np.concatenate(pts))
    if len(tips) or len(fails):
        ax3.legend(loc="upper left", fontsize=8)
    if sc is not None:
        fig.colorbar(sc, ax=axes2[-1], label="distance from base (m)", shrink=0.8)
    head = title or "workspace"
    fig.suptitle(f"{head}: {result.num_samples:,} samples, {n_fail:,} not converged "
                 f"({100 * result.failure_rate:.1f} %)")
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=110)
        plt.close(fig)
    return fig


def _thin(points: np.ndarray, limit: int) -> np.ndarray:
    if len(points) <= limit:
        return points
    return points[np.linspace(0, len(points) - 1, limit).astype(int)]


# --- demo ---------------------------------------------------------------------------------


def _robot_title(model, robot_file=None) -> str:
    """`table5_1 (ConcentricTubeRobot)`, or the model's type without a file."""
    name = type(model).__name__
    return name if robot_file is None else f"{Path(str(robot_file)).stem} ({name})"
