"""`ctr-jax sense`: the command-line front of [`ctr_jax.sensing.ForceEKF`][].

Input CSV (a header row, then one measurement per row, SI units):

- `measurement = planar` (robots in the plane, e.g. `planar_prototype`): columns
  `x`, `y` (m), `theta` (rad), then `q1` … `qn` (the actuation, the robot's units);
- `measurement = position` (any robot): `px`, `py`, `pz` (m), then `q1` … `qn`;
- `measurement = pose` (a 6-DOF tracker): `px`, `py`, `pz` (m), `rx`, `ry`, `rz` (the
  tip's rotation vector, rad), then `q1` … `qn`;
- with `--points S1 S2 …` (backbone points at those arc lengths, m; not with
  `planar`): also `b1x`, `b1y`, `b1z`, `b2x`, … (m) for the points in that order.

Other columns (a time stamp, say) are ignored. Output CSV, one row per measurement
after the first (which initialises the filter): `step`, `converged`, the force estimate
`F_x`, `F_y` (, `F_z`) in N, its standard deviations `sigma_F_x`, … and the covariance
entries `cov_F_x_F_y`, … (N²), then the estimated pose columns.
"""

import csv
import math
import sys
from pathlib import Path

POSE_COLUMNS = {"planar": ("x", "y", "theta"), "position": ("px", "py", "pz"),
                "pose": ("px", "py", "pz", "rx", "ry", "rz")}
FORCE_NAMES = ("F_x", "F_y", "F_z")


def add_sense_parser(subparsers) -> None:
    """Add `ctr-jax sense` to the command line's subparsers."""
    from .cli import _add_robot_argument

    p = subparsers.add_parser(
        "sense",
        help="estimate the tip force from measured tip poses (extended Kalman filter)",
        description="Estimate the tip force on the robot in ROBOT.toml from a CSV of "
        "measured tip poses and actuations, with the extended Kalman filter of the "
        "dissertation's 5.4.4 (state [pose, actuation, force]). Input columns: "
        "x, y, theta, q1..qn (--measurement planar), px, py, pz, q1..qn (position) or "
        "px, py, pz, rx, ry, rz, q1..qn (pose), and b1x, b1y, b1z, ... for --points; "
        "SI units. Writes the estimates and their covariances as CSV.",
    )
    _add_robot_argument(p, "planar_prototype")
    p.add_argument("--measurements", required=True, metavar="FILE.csv",
                   help="measured poses and actuations, one row per time step")
    p.add_argument("--out", metavar="FILE.csv",
                   help="where to write the estimates (default: standard output)")
    p.add_argument("--measurement", choices=tuple(POSE_COLUMNS), default=None,
                   help="pose columns: planar (x, y, theta), position (px, py, pz) or "
                   "pose (px, py, pz, rx, ry, rz: position and rotation vector); "
                   "default planar for a planar robot, else position")
    p.add_argument("--points", type=float, nargs="+", default=None, metavar="S",
                   help="arc lengths (m) of measured backbone points; columns b1x, b1y, "
                   "b1z, b2x, ... (not with planar)")
    p.add_argument("--position-sigma", type=float, default=1e-3, metavar="M",
                   help="standard deviation of each measured coordinate (m; default "
                   "1e-3, eq. 5.50's 1 mm)")
    p.add_argument("--angle-sigma", type=float, default=1.0, metavar="DEG",
                   help="standard deviation of the measured theta, or of each rotation "
                   "vector component (degrees; default 1)")
    p.add_argument("--actuator-sigma", type=float, default=1e-3, metavar="X",
                   help="standard deviation of each measured actuator value (its units; "
                   "default 1e-3, eq. 5.50's 1 mN m)")
    p.add_argument("--force-prior-sigma", type=float, default=0.01, metavar="N",
                   help="standard deviation of the force prior (N; default 0.01, eq. "
                   "5.52's 100 mN^2)")
    p.add_argument("--force-process-sigma", type=float, default=None, metavar="N",
                   help="carry the force covariance, growing by this (N) per step; "
                   "default: the dissertation's fixed prior")
    p.add_argument("--averaged", type=int, default=1, metavar="K",
                   help="each row is the mean of K raw measurements (Q/K; default 1)")
    p.add_argument("--iterations", type=int, default=1, metavar="K",
                   help="relinearisations per step (1: the EKF; more: iterated EKF)")


def _read(path: Path, columns):
    from ._csv import numbers, read_rows
    from .cli import CliError

    header, rows = read_rows(path)
    missing = [c for c in columns if c not in header]
    if missing:
        raise CliError(f"{path}: missing column(s) {', '.join(missing)} (header: "
                       f"{', '.join(header) or 'none'})")
    values = numbers(path, rows, columns, lambda i: f"line {i + 2}")
    if len(values) < 2:
        raise CliError(f"{path}: at least two measurements are needed (the first "
                       f"initialises the filter), got {len(values)}")
    return values


def cmd_sense(args) -> int:
    import numpy as np

    from . import sensing
    from .cli import EXIT_NOT_CONVERGED, EXIT_OK, CliError, _check_writable, _load_model
    from .models.planar import PlanarTendonRobot

    if args.out:
        _check_writable(Path(args.out))
    model = _load_model(args.robot)
    kind = args.measurement or ("planar" if isinstance(model, PlanarTendonRobot)
                                else "position")
    for name in ("position_sigma", "angle_sigma", "actuator_sigma", "force_prior_sigma"):
        value = getattr(args, name)
        if not (math.isfinite(value) and value > 0):
            raise CliError(f"--{name.replace('_', '-')} {value}: must be positive")
    if args.force_process_sigma is not None and not (
            math.isfinite(args.force_process_sigma) and args.force_process_sigma >= 0):
        raise CliError(f"--force-process-sigma {args.force_process_sigma}: must be >= 0")
    for name in ("averaged", "iterations"):
        if getattr(args, name) < 1:
            raise CliError(f"--{name} {getattr(args, name)}: must be a positive integer")
    nq = model.num_actuators
    if args.points is not None and kind == "planar":
        raise CliError("--points: backbone points need --measurement position or pose")
    point_columns = tuple(f"b{i + 1}{c}" for i in range(len(args.points or ()))
                          for c in "xyz")
    columns = POSE_COLUMNS[kind] + point_columns + tuple(f"q{i + 1}" for i in range(nq))
    z = np.asarray(_read(Path(args.measurements), columns))
    pose_var = [args.position_sigma**2] * 3
    if kind == "planar":
        pose_var[2] = math.radians(args.angle_sigma) ** 2
    elif kind == "pose":
        pose_var += [math.radians(args.angle_sigma) ** 2] * 3
    pose_var += [args.position_sigma**2] * len(point_columns)
    Q = np.diag(pose_var + [args.actuator_sigma**2] * nq)
    nf = sensing.force_dimension(kind)
    W = None if args.force_process_sigma is None else args.force_process_sigma**2
    try:
        ekf = sensing.ForceEKF(model, measurement=kind, points=args.points,
                               measurement_cov=Q,
                               force_prior_cov=args.force_prior_sigma**2 * np.eye(nf),
                               force_process_cov=W, iterations=args.iterations)
        state = ekf.init(z[0])
    except (ValueError, RuntimeError) as e:
        raise CliError(str(e)) from None
    states = ekf.run(state, z[1:], Q / args.averaged)
    F = np.asarray(ekf.force(states))
    P = np.asarray(ekf.force_covariance(states))
    pose = np.asarray(ekf.pose(states))
    ok = np.asarray(states.converged)
    names = FORCE_NAMES[:nf]
    header = (["step", "converged", *names, *(f"sigma_{n}" for n in names)]
              + [f"cov_{names[i]}_{names[j]}" for i in range(nf) for j in range(i, nf)]
              + [f"estimated_{c}" for c in POSE_COLUMNS[kind] + point_columns])
    out = open(args.out, "w", newline="") if args.out else sys.stdout
    try:
        w = csv.writer(out)
        w.writerow(header)
        for t in range(F.shape[0]):
            cov = [P[t, i, j] for i in range(nf) for j in range(i, nf)]
            w.writerow([t + 1, int(ok[t]), *(f"{v:.9g}" for v in F[t]),
                        *(f"{math.sqrt(max(P[t, i, i], 0.0)):.6g}" for i in range(nf)),
                        *(f"{v:.6g}" for v in cov), *(f"{v:.9g}" for v in pose[t])])
    finally:
        if args.out:
            out.close()
    if not np.all(ok):
        print(f"ctr-jax: {int(np.sum(~ok))} of {ok.size} steps did not converge (the "
              f"estimate was kept; see the converged column)", file=sys.stderr)
        return EXIT_NOT_CONVERGED
    if args.out:
        last = ", ".join(f"{n} = {v:.4g} +- {math.sqrt(max(P[-1, i, i], 0.0)):.2g}"
                         for i, (n, v) in enumerate(zip(names, F[-1])))
        print(f"wrote {F.shape[0]} estimates to {args.out}; last: {last} N")
    return EXIT_OK
