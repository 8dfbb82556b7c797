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


def plot_solution(model, solution, path=None, *, title=None, load=None):
    """Draw a solved robot: a 3D view and its three projections (x–z, y–z, x–y).

    **Arguments:**

    - `model`: the robot model (it chooses what to draw: backbone, tubes, tendons).
    - `solution`: a converged [`Solution`][].
    - `path`: write the figure there if given (PNG, PDF or SVG by the extension).
    - `title`: default: the model and its tip position.
    - `load`: a [`ctr_jax.Load`][] to draw: its tip force as an arrow at the tip
      (length 20 % of the robot's extent, its magnitude in the legend).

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
    points = np.concatenate([p for _, p in layers])
    tip = np.asarray(solution.tip_position)
    base = np.asarray(solution.position)[0]
    for where, marker, label in ((base, "s", "base"), (tip, "o", "tip")):
        ax3.scatter(*where, color="k", marker=marker, s=24, label=label)
        for ax, (a, b, _, _) in zip(axes2, views):
            ax.scatter(where[a], where[b], color="k", marker=marker, s=20, zorder=3)
    force = np.zeros(3) if load is None else np.asarray(load.tip_force, dtype=float)
    magnitude = float(np.linalg.norm(force))
    if magnitude > 0:
        span = np.nanmax(points, axis=0) - np.nanmin(points, axis=0)  # NaN: absent tubes
        extent = float(np.max(span)) or 1.0
        end = tip + 0.2 * extent * force / magnitude
        label = f"tip force {magnitude:.3g} N"
        ax3.plot(*np.stack([tip, end]).T, color="crimson", lw=2.0, label=label)
        ax3.scatter(*end, color="crimson", marker="^", s=18)
        for ax, (a, b, _, _) in zip(axes2, views):
            ax.plot([tip[a], end[a]], [tip[b], end[b]], color="crimson", lw=2.0)
            ax.annotate("", xy=(end[a], end[b]), xytext=(tip[a], tip[b]),
                        annotation_clip=False,
                        arrowprops=dict(arrowstyle="-|>", color="crimson", lw=2.0))
        points = np.concatenate([points, [end]])
    ax3.set_xlabel("x (m)")
    ax3.set_ylabel("y (m)")
    ax3.set_zlabel("z (m)")
    _equal_3d(ax3, points)
    for ax, (_, _, xl, yl) in zip(axes2, views):
        ax.set_xlabel(xl)
        ax.set_ylabel(yl)
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(True, alpha=0.3)
    ax3.legend(loc="upper left", fontsize=8)
    where = ", ".join(f"{v:.4g}" for v in tip)
    fig.suptitle(title or f"{type(model).__name__}: tip at ({where}) m")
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


# Layer colours of a tracked robot: for concentric tubes inner red, middle blue, outer
# black, as in Figure 5.4.
_TRACK_COLORS = ["tab:red", "tab:blue", "k", "tab:green", "tab:orange"]


def _track_shapes(model, load, trace, count):
    """The solved layers (lists of (nodes, 3) arrays) at `count` evenly spaced steps
    of a trace, and those steps; a step whose re-solve fails has no layers."""
    from ._core.solve import solve

    qs = np.asarray(trace.q)
    steps = np.unique(np.linspace(0, len(qs) - 1, count).astype(int))
    shapes = []
    for k in steps:
        sol = solve(model, qs[k], load)
        shapes.append([np.asarray(p) for _, p in model.plot_layers(sol)]
                      if bool(sol.converged) else [])
    return shapes, steps


def _track_axes(ax, shapes, commands, tip, drawn=None):
    """Commanded (dashed) and achieved tip paths (the first `drawn` points of the
    achieved one; default all), axes equal over everything, labels. Returns the
    achieved path's line."""
    cmd = np.asarray(commands)
    shown = tip if drawn is None else tip[:drawn]
    ax.plot(cmd[:, 0], cmd[:, 1], cmd[:, 2], "g--", lw=1.5, label="commanded")
    line = ax.plot(shown[:, 0], shown[:, 1], shown[:, 2], "m-", lw=1.5,
                   label="achieved tip")[0]
    _equal_3d(ax, np.concatenate([p for layers in shapes for p in layers] + [cmd, tip]))
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.legend(loc="upper left", fontsize=8)
    return line


def draw_track(ax, model, load, trace, commands, *, instants: int = 5):
    """Draw a tracked trajectory ([`ctr_jax.control.track`][]) on 3-D axes `ax`: the
    robot at `instants` moments, the commanded tip path (dashed) and the achieved
    one."""
    shapes, _ = _track_shapes(model, load, trace, instants)
    for layers in shapes:
        for i, pts in enumerate(layers):
            ax.plot(pts[:, 0], pts[:, 1], pts[:, 2], color=_TRACK_COLORS[i % len(_TRACK_COLORS)],
                    lw=1.0 + 0.8 * i, alpha=0.8)
    _track_axes(ax, shapes, commands, np.asarray(trace.tip_position))


def plot_track(model, load, trace, commands, path=None, *, title=None, instants: int = 5):
    """[`draw_track`][] on a figure of its own, with the tracking error in the title.

    **Returns:** the matplotlib figure (written as a PNG to `path` if given).
    """
    plt = _matplotlib()
    fig = plt.figure(figsize=(7, 6.5))
    ax = fig.add_subplot(1, 1, 1, projection="3d")
    draw_track(ax, model, load, trace, commands, instants=instants)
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

    plt = _matplotlib()
    tip = np.asarray(trace.tip_position)
    shapes, ks = _track_shapes(model, load, trace, frames)
    fig = plt.figure(figsize=(6, 5.5))
    ax = fig.add_subplot(1, 1, 1, projection="3d")
    achieved = _track_axes(ax, shapes, commands, tip, drawn=0)
    n_layers = max((len(layers) for layers in shapes), default=0)
    lines = [ax.plot([], [], [], color=_TRACK_COLORS[i % len(_TRACK_COLORS)],
                     lw=1.0 + 0.8 * i)[0] for i in range(n_layers)]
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


def plot_tip_trace(trajectory, path=None, *, title=None):
    """The tip's coordinates against time (one panel each) and, below, the inputs: the
    tendon tensions of a tendon robot, and the kinetic energy.

    **Arguments:** `trajectory`, a [`Trajectory`][ctr_jax.dynamics.Trajectory] from
    [`ctr_jax.dynamics.simulate`][];
    `path`, where to write the figure (PNG, PDF or SVG); `title`.

    **Returns:** the matplotlib figure.
    """
    plt = _matplotlib()
    t = np.asarray(trajectory.t)
    tip = np.asarray(trajectory.tip_position)
    tension = np.asarray(trajectory.tension)
    fig, axes = plt.subplots(4, 1, figsize=(8, 9), sharex=True)
    for i, name in enumerate("xyz"):
        axes[i].plot(t, 1e3 * tip[:, i], color=f"C{i}")
        axes[i].set_ylabel(f"tip {name} (mm)")
    ax = axes[3]
    if tension.shape[1]:
        for j in range(tension.shape[1]):
            ax.plot(t, tension[:, j], label=f"tendon {j + 1}")
        ax.set_ylabel("tension (N)")
        ax.legend(fontsize=7, ncol=min(6, tension.shape[1]), loc="upper right")
    else:
        ax.plot(t, 1e3 * np.asarray(trajectory.kinetic_energy), color="C3")
        ax.set_ylabel("kinetic energy (mJ)")
    failed = ~np.asarray(trajectory.converged, dtype=bool)
    if failed.any():
        for a in axes:
            a.axvline(t[int(np.argmax(failed))], color="crimson", ls="--", lw=1)
        axes[0].set_title("a step did not converge (dashed): the motion ends there",
                          fontsize=9, color="crimson")
    ax.set_xlabel("t (s)")
    fig.suptitle(title or "tip trajectory")
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=110)
        plt.close(fig)
    return fig


def animate_trajectory(trajectory, path, *, frames: int = 40, title=None):
    """A GIF of a simulated motion: the backbone in its x–z and y–z projections at
    `frames` instants (played in real time where the frame rate allows), the tip's path
    behind it. Written with matplotlib's Pillow writer to `path`."""
    from matplotlib.animation import FuncAnimation, PillowWriter

    plt = _matplotlib()
    t = np.asarray(trajectory.t)
    pos = np.asarray(trajectory.position)
    tip = np.asarray(trajectory.tip_position)
    ks = np.unique(np.linspace(0, len(t) - 1, frames).astype(int))
    fps = max(1, min(25, round((len(ks) - 1) / max(t[-1], 1e-9))))
    fig, axes = plt.subplots(1, 2, figsize=(9, 4.8))
    finite = pos[np.all(np.isfinite(pos), axis=-1)]
    lines, trails = [], []
    for ax, (a, b, la, lb) in zip(axes, ((0, 2, "x (m)", "z (m)"), (1, 2, "y (m)", "z (m)"))):
        lo, hi = finite.min(axis=0), finite.max(axis=0)
        pad = 0.05 * float(np.max(hi - lo) or 1.0)
        ax.set_xlim(lo[a] - pad, hi[a] + pad)
        ax.set_ylim(lo[b] - pad, hi[b] + pad)
        ax.set_aspect("equal")
        ax.set_xlabel(la)
        ax.set_ylabel(lb)
        ax.plot(pos[0, :, a], pos[0, :, b], color="0.75", lw=1, label="t = 0")
        lines.append((ax.plot([], [], color="C0", lw=2.5, label="backbone")[0], a, b))
        trails.append((ax.plot([], [], color="m", lw=1, label="tip path")[0], a, b))
    axes[0].legend(fontsize=7, loc="upper left")
    label = fig.suptitle(title or "")

    def draw(f):
        k = ks[f]
        for line, a, b in lines:
            line.set_data(pos[k, :, a], pos[k, :, b])
        for line, a, b in trails:
            line.set_data(tip[: k + 1, a], tip[: k + 1, b])
        label.set_text(f"{title + ': ' if title else ''}t = {t[k]:.3f} s")
        return [line for line, _, _ in lines + trails]

    anim = FuncAnimation(fig, draw, frames=len(ks), interval=1000 / fps, blit=False)
    anim.save(str(path), writer=PillowWriter(fps=fps))
    plt.close(fig)
    return path


__all__ = [
    "animate_track",
    "animate_trajectory",
    "draw_track",
    "plot_solution",
    "plot_tip_trace",
    "plot_track",
]
