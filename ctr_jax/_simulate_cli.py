"""`ctr-jax simulate`: the command-line front of [`ctr_jax.dynamics`][].

Schedule CSV (optional; a header row, then one row per instant, SI units; lines
starting with `#` are comments): a column `t` (s, increasing) and any of `tau1` …
`taun` (tendon tensions, N), `fx`, `fy`, `fz` (tip force, N, base frame), `mx`, `my`,
`mz` (tip moment, N·m). Between rows the inputs are interpolated linearly; before the
first row and after the last they hold. Columns not given come from the command line
(`--tension`, `--tip-force`, `--tip-moment`), and the static equilibrium at $t = 0$ is
solved for the inputs at $t = 0$.

Writes to DIR: `trajectory.npz` (every field of the trajectory), `tip.csv` (time, tip
position, tensions, tip force, energies, converged), `tip.png` (the tip's coordinates
and the inputs against time), `summary.json` (settings, the real-time factor, the
largest tip excursion) and, with `--animate`, `simulate.gif`.
"""

import csv
import dataclasses
import json
import math
import sys
import time
from pathlib import Path

FORCE_COLUMNS = ("fx", "fy", "fz")
MOMENT_COLUMNS = ("mx", "my", "mz")


def add_simulate_parser(subparsers) -> None:
    """Add `ctr-jax simulate` to the command line's subparsers."""
    from .cli import _add_load_options, _add_robot_argument, _positive_float, _positive_int

    p = subparsers.add_parser(
        "simulate",
        help="simulate the robot's motion (Cosserat-rod dynamics, implicit steps)",
        description="Simulate the rod or tendon robot in ROBOT.toml from a static "
        "equilibrium for --duration seconds in implicit BDF-alpha steps of --dt seconds "
        "(dissertation 4.3; each step a boundary-value problem solved by shooting). "
        "Inputs are constant (--tension, --tip-force, --tip-moment) or follow a "
        "--schedule CSV (columns t, tau1..taun, fx fy fz, mx my mz; linear between rows).",
    )
    _add_robot_argument(p, example="tendon_prototype")
    p.add_argument("--duration", type=_positive_float, required=True, metavar="T",
                   help="simulated time (s)")
    p.add_argument("--dt", type=_positive_float, required=True, metavar="DT",
                   help="time step (s); below single shooting's floor each step is shot "
                   "in stretches (see --blocks); a step too short for the grid is refused")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--tension", nargs="+", type=float, metavar="N",
                   help="tendon tensions during the motion, one per tendon (N); the "
                   "robot starts at rest without them (a tension step at t = 0)")
    p.add_argument("--initial-tension", nargs="+", type=float, metavar="N",
                   help="tendon tensions of the static equilibrium at t = 0 (default 0; "
                   "with --schedule: the schedule's at t = 0)")
    p.add_argument("--ramp", type=float, default=0.05, metavar="T",
                   help="--tension and the tip load rise linearly from their t = 0 values "
                   "over T seconds (default 0.05: a sudden step of a large tension can "
                   "defeat the shooting; 0 for a sudden step)")
    _add_load_options(p)
    p.add_argument("--schedule", metavar="FILE.csv",
                   help="inputs against time (columns t, tau1..taun, fx, fy, fz, mx, my, mz)")
    p.add_argument("--mass-per-length", type=_positive_float, metavar="KG_PER_M",
                   help="mass per unit length (default: the robot's weight per length / g)")
    p.add_argument("--drag", type=float, default=0.0, metavar="C",
                   help="linear drag per unit length (N*s/m^2, default 0: no damping)")
    p.add_argument("--alpha", type=float, default=0.0,
                   help="BDF-alpha parameter in [-0.5, 0] (0: BDF2, default; -0.5: "
                   "trapezoidal, no numerical damping)")
    p.add_argument("--steps", type=_positive_int, default=16,
                   help="RK4 steps per segment along the robot (default 16)")
    p.add_argument("--blocks", type=_positive_int, default=None, metavar="M",
                   help="shooting stretches per segment, dividing --steps (default: the "
                   "fewest within 5 bending decay lengths of a step each; 1: single "
                   "shooting)")
    p.add_argument("--animate", action="store_true", help="also write simulate.gif")
    p.add_argument("--frames", type=_positive_int, default=40,
                   help="frames of the animation (default 40)")


def read_schedule(path, num_tendons: int):
    """(times (R,), columns {name: values (R,)}) of a schedule CSV, checked."""
    import numpy as np

    from ._csv import numbers, read_rows
    from .cli import CliError

    header, rows = read_rows(path, comments=True)
    header = [h.strip() for h in header]
    rows = [{k.strip(): v for k, v in row.items() if k is not None} for row in rows]
    if "t" not in header:
        raise CliError(f"{path}: needs a column t (s); header: {', '.join(header) or 'none'}")
    tau = [f"tau{i + 1}" for i in range(num_tendons)]
    known = {"t", *tau, *FORCE_COLUMNS, *MOMENT_COLUMNS}
    unknown = [h for h in header if h not in known]
    if unknown:
        allowed = ", ".join(["t", *tau, *FORCE_COLUMNS, *MOMENT_COLUMNS])
        raise CliError(f"{path}: unknown column(s) {', '.join(unknown)} (allowed: {allowed})")
    for group in (FORCE_COLUMNS, MOMENT_COLUMNS):
        present = [c for c in group if c in header]
        if present and len(present) != 3:
            raise CliError(f"{path}: give all of {', '.join(group)} or none")
    columns = [c for c in header if c in known]
    values = numbers(path, rows, columns, lambda i: f"row {i + 1}")
    if not values:
        raise CliError(f"{path}: no rows")
    a = np.asarray(values)
    data = {c: a[:, j] for j, c in enumerate(columns)}
    t = data.pop("t")
    if np.any(np.diff(t) <= 0):
        k = int(np.argmax(np.diff(t) <= 0))
        raise CliError(f"{path}: row {k + 2}: t must increase (t = {t[k + 1]:g} after "
                       f"{t[k]:g})")
    for c in tau:
        if c in data and np.any(data[c] < 0):
            k = int(np.argmax(data[c] < 0))
            raise CliError(f"{path}: row {k + 1}: {c} = {data[c][k]:g} N; tendons can only "
                           "pull (>= 0)")
    return t, data


def _inputs(args, model, times):
    """Tensions (K, m), tip forces and moments (K, 3) at `times`, and at t = 0."""
    import numpy as np

    from .cli import CliError

    m = model.num_actuators
    steady = {
        "tension": np.zeros(m) if args.tension is None else np.asarray(args.tension, float),
        "force": np.asarray(args.tip_force or (0.0, 0.0, 0.0), float),
        "moment": np.asarray(args.tip_moment or (0.0, 0.0, 0.0), float),
    }
    if m == 0 and (args.tension is not None or args.initial_tension is not None):
        raise CliError(f"{args.robot}: the robot has no tendons (--tension is for tendon "
                       "robots)")
    if steady["tension"].shape != (m,):
        raise CliError(f"--tension: give one tension per tendon ({m}), got "
                       f"{steady['tension'].size}")
    initial = {"tension": np.zeros(m), "force": np.zeros(3), "moment": np.zeros(3)}
    if args.initial_tension is not None:
        initial["tension"] = np.asarray(args.initial_tension, float)
        if initial["tension"].shape != (m,):
            raise CliError(f"--initial-tension: give one tension per tendon ({m}), got "
                           f"{initial['tension'].size}")
    for name, value in (("--tension", steady["tension"]),
                        ("--initial-tension", initial["tension"])):
        if np.any(~np.isfinite(value)) or np.any(value < 0):
            raise CliError(f"{name}: tensions must be finite and >= 0 (tendons can only "
                           "pull)")
    K = times.shape[0]
    if not (math.isfinite(args.ramp) and args.ramp >= 0):
        raise CliError(f"--ramp {args.ramp}: must be >= 0 seconds")
    rise = np.ones(K) if args.ramp == 0 else np.minimum(times / args.ramp, 1.0)
    series = {k: initial[k][None] + rise[:, None] * (v - initial[k])[None]
              for k, v in steady.items()}
    if args.schedule:
        t_s, data = read_schedule(args.schedule, m)
        at0 = dict(initial)
        for key, cols in (("tension", [f"tau{i + 1}" for i in range(m)]),
                          ("force", FORCE_COLUMNS), ("moment", MOMENT_COLUMNS)):
            for j, c in enumerate(cols):
                if c in data:
                    series[key][:, j] = np.interp(times, t_s, data[c])
                    at0[key] = at0[key].copy()
                    at0[key][j] = np.interp(0.0, t_s, data[c])
        if args.initial_tension is None:
            initial = at0
        else:
            initial = {**at0, "tension": initial["tension"]}
    return series, initial


def _dynamic_model(model, args):
    from .cli import CliError
    from .dynamics import DynamicRod, DynamicTendonRobot
    from .models.rod import Rod
    from .models.tendon import TendonRobot

    try:
        if isinstance(model, TendonRobot):
            return DynamicTendonRobot.from_robot(model, mass_per_length=args.mass_per_length,
                                                 drag=args.drag)
        if isinstance(model, Rod):
            return DynamicRod.from_rod(model, mass_per_length=args.mass_per_length,
                                       drag=args.drag)
    except ValueError as e:
        message = str(e).replace("give mass_per_length", "give --mass-per-length")
        raise CliError(f"{args.robot}: {message}") from None
    raise CliError(f"{args.robot}: simulate supports rod and tendon robots, not "
                   f"{type(model).__name__}")


def cmd_simulate(args) -> int:
    import jax
    import jax.numpy as jnp
    import numpy as np

    from ._core.shooting import Result
    from ._load import Load
    from .cli import EXIT_NOT_CONVERGED, EXIT_OK, CliError, _check_writable, _load_model
    from .dynamics import BDFAlpha, shooting_blocks, simulate
    from .plot import animate_trajectory, plot_tip_trace

    if not (-0.5 <= args.alpha <= 0.0):
        raise CliError(f"--alpha {args.alpha}: must lie in [-0.5, 0]")
    if args.steps < 2:
        raise CliError(f"--steps {args.steps}: must be at least 2")
    model = _load_model(args.robot)
    dyn = _dynamic_model(model, args)
    num = int(round(args.duration / args.dt))
    if num < 1:
        raise CliError(f"--duration {args.duration} is shorter than one step of {args.dt} s")
    times = np.arange(1, num + 1) * args.dt
    series, initial = _inputs(args, model, times)
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise CliError(f"{out}: cannot create the output folder ({e.strerror})") from None
    names = ["trajectory.npz", "tip.csv", "tip.png", "summary.json"]
    if args.animate:
        names.append("simulate.gif")
    for name in names:
        _check_writable(out / name)
    loads = jax.vmap(lambda f, m: Load(tip_force=f, tip_moment=m))(
        jnp.asarray(series["force"]), jnp.asarray(series["moment"]))
    initial_load = Load(tip_force=initial["force"], tip_moment=initial["moment"])
    tendon = model.num_actuators > 0
    kwargs = dict(duration=num * args.dt, dt=args.dt, load=loads, initial_load=initial_load,
                  alpha=args.alpha, steps=args.steps, blocks=args.blocks)
    if tendon:
        kwargs.update(tension=series["tension"], initial_tension=initial["tension"])
    start = time.perf_counter()
    try:
        tr = jax.block_until_ready(simulate(dyn, **kwargs))
    except ValueError as e:
        raise CliError(str(e)) from None
    wall = time.perf_counter() - start
    tr_np = {f.name: np.asarray(getattr(tr, f.name)) for f in dataclasses.fields(tr)
             if f.name != "result"}
    total_energy = np.asarray(tr.total_energy)
    np.savez_compressed(out / "trajectory.npz", **tr_np, total_energy=total_energy)
    m = model.num_actuators
    with open(out / "tip.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t", "px", "py", "pz", *(f"tau{i + 1}" for i in range(m)), "fx", "fy",
                    "fz", "kinetic_energy", "total_energy", "converged"])
        force = np.concatenate([initial["force"][None], series["force"]])
        for k in range(tr_np["t"].shape[0]):
            w.writerow([f"{tr_np['t'][k]:.10g}", *(f"{v:.10g}" for v in tr_np["tip_position"][k]),
                        *(f"{v:.10g}" for v in tr_np["tension"][k]),
                        *(f"{v:.10g}" for v in force[k]),
                        f"{tr_np['kinetic_energy'][k]:.10g}",
                        f"{total_energy[k]:.10g}", int(tr_np["converged"][k])])
    conv = tr_np["converged"].astype(bool)
    tip = tr_np["tip_position"]
    excursion = float(np.nanmax(np.linalg.norm(tip - tip[0], axis=1)))
    summary = {
        "robot": model.describe(),
        "duration": num * args.dt,
        "dt": args.dt,
        "steps": num,
        "grid": f"{args.steps} RK4 steps per segment",
        "shooting_stretches": shooting_blocks(dyn, BDFAlpha(args.dt, args.alpha), args.steps,
                                              args.blocks),
        "alpha": args.alpha,
        "drag": args.drag,
        "mass_per_length": float(dyn.mass_per_length),
        "wall_time_s": wall,
        "real_time_factor": (num * args.dt) / wall,
        "not_converged": int(np.sum(~conv)),
        "newton_iterations_mean": float(np.mean(tr_np["iterations"][1:])),
        "tip_start": tip[0].tolist(),
        "tip_end": tip[-1].tolist(),
        "max_tip_excursion": excursion,
    }
    summary["tip_end"] = [x if math.isfinite(x) else None for x in summary["tip_end"]]
    summary["ramp"] = args.ramp
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    title = f"{Path(args.robot).stem}: dt {args.dt:g} s, {args.steps} steps per segment"
    plot_tip_trace(tr, out / "tip.png", title=title)
    if args.animate:
        animate_trajectory(tr, out / "simulate.gif", frames=args.frames, title=title)
    print(f"simulated {num * args.dt:g} s in {num} steps of {args.dt:g} s: wall {wall:.3g} s "
          f"(compile included; {summary['real_time_factor']:.3g}x real time); tip moved up to "
          f"{1e3 * excursion:.4g} mm; wrote {', '.join(str(out / n) for n in names)}")
    if not conv.all():
        k = int(np.argmax(~conv))
        why = Result[jax.tree.map(lambda r: r[k], tr.result)]
        print(f"ctr-jax: the step at t = {tr_np['t'][k]:g} s did not converge ({why}; the "
              "motion ends there and later rows are NaN): try a smaller --dt or more "
              "--blocks, a ramp in --schedule instead of a sudden step, or more --steps",
              file=sys.stderr)
        return EXIT_NOT_CONVERGED
    return EXIT_OK
