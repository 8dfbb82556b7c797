"""Plots of solved robots (matplotlib, no screen needed)."""

import numpy as np


def _matplotlib():
    import matplotlib

    if matplotlib.get_backend().lower() not in ("agg", "module://matplotlib_inline.backend_inline"):
        try:
            matplotlib.use("Agg")
        except Exception:  # pragma: no cover - a backend is already in use
            pass
    import matplotlib.pyplot as plt

    return plt


def plot_solution(model, solution, path=None, *, title=None):
    """Draw a solved robot: a 3D view and its three projections (x–z, y–z, x–y).

    **Arguments:**

    - `model`: the robot model (it chooses what to draw: backbone, tubes, tendons).
    - `solution`: a converged [`Solution`][].
    - `path`: write a PNG there if given.

    **Returns:** the matplotlib figure.
    """
    plt = _matplotlib()
    layers = [(label, np.asarray(p)) for label, p in model.plot_layers(solution)]
    fig = plt.figure(figsize=(11, 8))
    ax3 = fig.add_subplot(2, 2, 1, projection="3d")
    views = [(0, 2, "x (m)", "z (m)"), (1, 2, "y (m)", "z (m)"), (0, 1, "x (m)", "y (m)")]
    axes2 = [fig.add_subplot(2, 2, i + 2) for i in range(3)]
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, (label, p) in enumerate(layers):
        c = colors[i % len(colors)]
        lw = 3.0 if i == 0 else 1.5
        ax3.plot(p[:, 0], p[:, 1], p[:, 2], color=c, lw=lw, label=label)
        for ax, (a, b, _, _) in zip(axes2, views):
            ax.plot(p[:, a], p[:, b], color=c, lw=lw, label=label)
    tip = np.asarray(solution.tip_position)
    ax3.scatter(*tip, color="k", s=20)
    ax3.set_xlabel("x (m)")
    ax3.set_ylabel("y (m)")
    ax3.set_zlabel("z (m)")
    _equal_3d(ax3, np.concatenate([p for _, p in layers]))
    for ax, (_, _, xl, yl) in zip(axes2, views):
        ax.set_xlabel(xl)
        ax.set_ylabel(yl)
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(True, alpha=0.3)
    ax3.legend(loc="upper left", fontsize=8)
    fig.suptitle(title or f"{type(model).__name__}: tip at {np.round(tip, 4)} m")
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=110)
        plt.close(fig)
    return fig


def _equal_3d(ax, points):
    points = points[np.all(np.isfinite(points), axis=1)]
    if len(points) == 0:
        return
    lo, hi = points.min(0), points.max(0)
    centre, half = (lo + hi) / 2, max((hi - lo).max() / 2, 1e-6)
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_zlim(centre[2] - half, centre[2] + half)


def plot_track(model, load, trace, commands, path=None, *, title=None, instants: int = 5):
    """Draw a tracked trajectory ([`ctr_jax.control.track`][]): the robot at `instants`
    moments (for concentric tubes inner red, middle blue, outer black, as in Figure
    5.4), the commanded tip path (dashed) and the achieved one.

    **Returns:** the matplotlib figure (written as a PNG to `path` if given).
    """
    from ._core.solve import solve

    plt = _matplotlib()
    colors = ["tab:red", "tab:blue", "k", "tab:green", "tab:orange"]
    qs = np.asarray(trace.q)
    fig = plt.figure(figsize=(7, 6.5))
    ax = fig.add_subplot(1, 1, 1, projection="3d")
    points = []
    for k in np.linspace(0, len(qs) - 1, instants).astype(int):
        sol = solve(model, qs[k], load)
        if not bool(sol.converged):
            continue
        for i, (_, pts) in enumerate(model.plot_layers(sol)):
            pts = np.asarray(pts)
            points.append(pts)
            ax.plot(pts[:, 0], pts[:, 1], pts[:, 2], color=colors[i % len(colors)],
                    lw=1.0 + 0.8 * i, alpha=0.8)
    cmd = np.asarray(commands)
    tip = np.asarray(trace.tip_position)
    ax.plot(cmd[:, 0], cmd[:, 1], cmd[:, 2], "g--", lw=1.5, label="commanded")
    ax.plot(tip[:, 0], tip[:, 1], tip[:, 2], "m-", lw=1.5, label="achieved tip")
    _equal_3d(ax, np.concatenate(points + [cmd, tip]))
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.legend(loc="upper left", fontsize=8)
    err = 1e3 * np.asarray(trace.position_error)
    fig.suptitle(title or "resolved-rate tracking")
    ax.set_title(f"position error: mean {err.mean():.2g} mm, max {err.max():.2g} mm",
                 fontsize=9)
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=110)
        plt.close(fig)
    return fig


def animate_track(model, load, trace, commands, path, *, frames: int = 30, fps: int = 10,
                  title=None):
    """A GIF of a tracked trajectory: the robot at `frames` instants following the
    commanded path (dashed), the achieved tip path growing behind it. Written with
    matplotlib's Pillow writer to `path`."""
    from matplotlib.animation import FuncAnimation, PillowWriter

    from ._core.solve import solve

    plt = _matplotlib()
    colors = ["tab:red", "tab:blue", "k", "tab:green", "tab:orange"]
    qs = np.asarray(trace.q)
    tip = np.asarray(trace.tip_position)
    cmd = np.asarray(commands)
    ks = np.unique(np.linspace(0, len(qs) - 1, frames).astype(int))
    shapes = []
    for k in ks:
        sol = solve(model, qs[k], load)
        layers = [np.asarray(p) for _, p in model.plot_layers(sol)] if bool(
            sol.converged) else []
        shapes.append(layers)
    fig = plt.figure(figsize=(6, 5.5))
    ax = fig.add_subplot(1, 1, 1, projection="3d")
    _equal_3d(ax, np.concatenate([p for s in shapes for p in s] + [cmd, tip]))
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.plot(cmd[:, 0], cmd[:, 1], cmd[:, 2], "g--", lw=1.2, label="commanded")
    (achieved,) = ax.plot([], [], [], "m-", lw=1.5, label="achieved tip")
    n_layers = max((len(s) for s in shapes), default=0)
    lines = [ax.plot([], [], [], color=colors[i % len(colors)], lw=1.0 + 0.8 * i)[0]
             for i in range(n_layers)]
    ax.legend(loc="upper left", fontsize=8)
    fig.suptitle(title or "resolved-rate tracking")

    def draw(f):
        for line, pts in zip(lines, shapes[f]):
            line.set_data_3d(pts[:, 0], pts[:, 1], pts[:, 2])
        t = tip[: ks[f] + 1]
        achieved.set_data_3d(t[:, 0], t[:, 1], t[:, 2])
        return [*lines, achieved]

    anim = FuncAnimation(fig, draw, frames=len(ks), interval=1000 / fps, blit=False)
    anim.save(str(path), writer=PillowWriter(fps=fps))
    plt.close(fig)
    return path
