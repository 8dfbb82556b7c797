"""`ctr-jax track`: the command-line front of [`ctr_jax.control`][]'s resolved rates.

Trajectory CSV (a header row, then one commanded tip pose per row, SI units; lines
starting with `#` are comments):

- `px`, `py`, `pz`: commanded tip positions in the base frame (m); or
- `dx`, `dy`, `dz`: offsets from the robot's initial tip position (m), so one file
  (such as the built-in `v_trace`, the letter "V" of Figure 5.4) serves any robot;
- optionally `r11`, `r12`, …, `r33`: the commanded tip rotation, row-major (else the
  initial tip orientation is held, or only positions are tracked with
  `--position-only`).

Writes to DIR: `trace.csv` (per commanded pose: the actuation `q1` … `qn`, the achieved
tip, the command, position error in mm, angle error in degrees, and whether the step
was accepted, snapped or converged), `summary.json` (error statistics), `track.png`
(the robot at five instants, commanded and achieved tip paths) and, with `--animate`,
`track.gif`.
"""

import csv
import json
import math
from pathlib import Path

ROTATION_COLUMNS = tuple(f"r{i}{j}" for i in range(1, 4) for j in range(1, 4))


def add_track_parser(subparsers) -> None:
    """Add `ctr-jax track` to the command line's subparsers."""
    from .cli import _add_actuation_options, _add_load_options, _add_robot_argument

    p = subparsers.add_parser(
        "track",
        help="track a commanded tip trajectory by resolved rates (damped least squares)",
        description="Drive the robot in ROBOT.toml along the tip poses of a CSV file by "
        "damped-least-squares resolved rates (the dissertation's 5.3, with a known tip "
        "load if given), starting from the actuation given by --alpha/--beta/--tension. "
        "Columns: px, py, pz (m, base frame) or dx, dy, dz (offsets from the initial tip), "
        "optionally r11..r33. Built-in trajectory: v_trace (Figure 5.4's V, 20 mm).",
    )
    _add_robot_argument(p)
    p.add_argument("--trajectory", required=True, metavar="FILE.csv",
                   help="commanded tip poses, one per row (or a built-in: v_trace)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    _add_actuation_options(p)
    _add_load_options(p)
    p.add_argument("--position-only", action="store_true",
                   help="track positions only (rotation weights zero)")
    p.add_argument("--iterations-per-pose", type=int, default=3, metavar="K",
                   help="controller iterations per commanded pose (default 3)")
    p.add_argument("--animate", action="store_true",
                   help="also write track.gif, the robot following the trajectory")
    p.add_argument("--damping", type=float, default=1.0,
                   help="damping factor of eq. 5.33 (the dissertation's 250 Hz loop: 40; "
                   "default 1 for offline tracking with few iterations per pose)")


def resolve_trajectory(path) -> Path:
    """`path` itself if it exists, else a built-in trajectory of that name."""
    from .robot_files import resolve_builtin

    return resolve_builtin(path, ".csv")


def read_trajectory(path):
    """(positions or offsets (T, 3), relative: bool, rotations (T, 3, 3) or None)."""
    import numpy as np

    from ._csv import numbers, read_rows
    from .cli import CliError

    header, rows = read_rows(path, comments=True,
                             missing_hint=" (built-in trajectories: v_trace)")
    if all(c in header for c in ("px", "py", "pz")):
        cols, relative = ("px", "py", "pz"), False
    elif all(c in header for c in ("dx", "dy", "dz")):
        cols, relative = ("dx", "dy", "dz"), True
    else:
        raise CliError(f"{path}: needs columns px, py, pz (or dx, dy, dz); header: "
                       f"{', '.join(header) or 'none'}")
    with_rot = any(c in header for c in ROTATION_COLUMNS)
    if with_rot and not all(c in header for c in ROTATION_COLUMNS):
        missing = [c for c in ROTATION_COLUMNS if c not in header]
        raise CliError(f"{path}: rotation columns incomplete (missing {', '.join(missing)})")
    wanted = cols + (ROTATION_COLUMNS if with_rot else ())
    values = numbers(path, rows, wanted, lambda i: f"pose {i + 1}")
    if not values:
        raise CliError(f"{path}: no poses")
    a = np.asarray(values)
    rotations = None
    if with_rot:
        rotations = a[:, 3:].reshape(-1, 3, 3)
        err = np.abs(np.einsum("tij,tkj->tik", rotations, rotations) - np.eye(3)).max(axis=(1, 2))
        bad = np.flatnonzero((err > 1e-6) | (np.linalg.det(rotations) < 0))
        if bad.size:
            raise CliError(f"{path}: pose {bad[0] + 1}: r11..r33 is not a rotation matrix")
    return a[:, :3], relative, rotations


def cmd_track(args) -> int:
    import numpy as np

    from . import control
    from .cli import (
        EXIT_NOT_CONVERGED,
        EXIT_OK,
        CliError,
        _actuation,
        _check_writable,
        _load,
        _load_model,
    )
    from .plot import animate_track, plot_track

    if args.iterations_per_pose < 1:
        raise CliError(f"--iterations-per-pose {args.iterations_per_pose}: must be positive")
    if not (math.isfinite(args.damping) and args.damping > 0):
        raise CliError(f"--damping {args.damping}: must be positive")
    model = _load_model(args.robot)
    if model.num_actuators == 0:
        raise CliError(f"{args.robot}: the robot has no actuators to control")
    q0 = _actuation(model, args)
    load = _load(args)
    commands, relative, rotations = read_trajectory(resolve_trajectory(args.trajectory))
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise CliError(f"{out}: cannot create the output folder ({e.strerror})") from None
    for name in ("trace.csv", "summary.json", "track.png", "track.gif"):
        _check_writable(out / name)
    ctrl = control.ResolvedRates.for_robot(model, load, position_only=args.position_only,
                                           damping=args.damping)
    try:
        state = ctrl.init(q0)
    except ValueError as e:
        raise CliError(str(e)) from None
    p0 = np.asarray(state.solution.tip_position)
    positions = commands + p0 if relative else commands
    _, trace = control.track(ctrl, state, positions, rotations,
                             iterations_per_pose=args.iterations_per_pose)
    t = {k: np.asarray(getattr(trace, k)) for k in
         ("q", "tip_position", "command_position", "position_error", "angle_error",
          "accepted", "snapped", "converged")}
    nq = model.num_actuators
    with open(out / "trace.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["step", *(f"q{i + 1}" for i in range(nq)), "px", "py", "pz",
                    "command_px", "command_py", "command_pz", "position_error_mm",
                    "angle_error_deg", "accepted", "snapped", "converged"])
        for k in range(positions.shape[0]):
            w.writerow([k, *(f"{v:.10g}" for v in t["q"][k]),
                        *(f"{v:.10g}" for v in t["tip_position"][k]),
                        *(f"{v:.10g}" for v in t["command_position"][k]),
                        f"{1e3 * t['position_error'][k]:.6g}",
                        f"{math.degrees(t['angle_error'][k]):.6g}",
                        int(t["accepted"][k]), int(t["snapped"][k]), int(t["converged"][k])])
    err_mm = 1e3 * t["position_error"]
    ang = np.degrees(t["angle_error"])
    summary = {
        "robot": model.describe(),
        "poses": int(positions.shape[0]),
        "iterations_per_pose": args.iterations_per_pose,
        "position_only": bool(args.position_only),
        "tip_force": np.asarray(load.tip_force).tolist(),
        "position_error_mm_mean": float(err_mm.mean()),
        "position_error_mm_max": float(err_mm.max()),
        "angle_error_deg_mean": float(ang.mean()),
        "angle_error_deg_max": float(ang.max()),
        "refused_steps": int(np.sum(~t["accepted"].astype(bool))),
        "snaps": int(np.sum(t["snapped"])),
        "not_converged": int(np.sum(~t["converged"].astype(bool))),
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    plot_track(model, load, trace, positions, out / "track.png",
               title=f"{Path(args.robot).stem}: tracking {Path(args.trajectory).stem}")
    if args.animate:
        animate_track(model, load, trace, positions, out / "track.gif",
                      title=f"{Path(args.robot).stem}: tracking {Path(args.trajectory).stem}")
    print(f"tracked {summary['poses']} poses: position error mean "
          f"{summary['position_error_mm_mean']:.3g} mm, max {summary['position_error_mm_max']:.3g}"
          f" mm; {summary['refused_steps']} steps refused, {summary['snaps']} snaps; wrote "
          f"{out / 'trace.csv'}, {out / 'summary.json'}, {out / 'track.png'}")
    return EXIT_NOT_CONVERGED if summary["not_converged"] else EXIT_OK
