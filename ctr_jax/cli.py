"""The `ctr-jax` command line. Runs in float64. Angles on the command line are in
degrees; everything else is SI."""

import argparse
import json
import math
import sys
from pathlib import Path

EXIT_OK, EXIT_NOT_CONVERGED, EXIT_BAD_INPUT = 0, 1, 2


class CliError(Exception):
    """A user error: printed as one line, exit status 2."""


def _version():
    from . import __version__

    return __version__


def _add_robot_argument(p, example="table5_1"):
    p.add_argument("robot", metavar="ROBOT.toml",
                   help=f"robot file, or the name of a built-in robot (e.g. {example})")


def _add_load_options(p):
    p.add_argument("--tip-force", nargs=3, type=float, metavar=("FX", "FY", "FZ"),
                   help="tip force in the base frame (N)")
    p.add_argument("--tip-moment", nargs=3, type=float, metavar=("MX", "MY", "MZ"),
                   help="tip moment in the base frame (N·m)")


def _add_actuation_options(p):
    p.add_argument("--alpha", nargs="+", type=float, metavar="DEG",
                   help="tube base rotations, one per tube, innermost first (degrees)")
    p.add_argument("--beta", nargs="+", type=float, metavar="M",
                   help="tube base positions, one per tube, innermost first (m, <= 0)")
    p.add_argument("--tension", nargs="+", type=float, metavar="N",
                   help="tendon tensions, one per tendon (N)")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="ctr-jax",
        description="ctr-jax: a differentiable simulator for continuum robots "
        "(concentric-tube, tendon-driven, Cosserat rods). SI units; angles on the "
        "command line in degrees.",
    )
    parser.add_argument("--version", action="version", version=f"ctr-jax {_version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    solve = sub.add_parser("solve", help="solve one configuration of a robot file",
                           description="Solve one configuration of the robot in ROBOT.toml.")
    _add_robot_argument(solve)
    _add_actuation_options(solve)
    _add_load_options(solve)
    solve.add_argument("--json", action="store_true", help="print the result as one JSON object")
    solve.add_argument("--plot", metavar="FILE.png",
                       help="draw the solved robot to FILE (.png, .pdf or .svg)")
    solve.add_argument("--nodes", type=_positive_int, default=None,
                       help="RK4 steps per segment (default: the robot's own choice, "
                            "for <= 1 um at the tip)")
    solve.add_argument("--no-stability", dest="stability", action="store_false",
                       help="skip the stability classification of the solution "
                            "(stable / unstable / marginal, by conjugate points)")

    jac = sub.add_parser(
        "jacobian", help="Jacobian and compliance matrices of one configuration",
        description="Spatial and body Jacobian J (6 x n_q) and compliance C (6 x 6, "
        "with respect to the tip wrench [F; L] in the base frame) of the robot in "
        "ROBOT.toml, at the tip and on request along the robot (dissertation 5.1).")
    _add_robot_argument(jac)
    _add_actuation_options(jac)
    _add_load_options(jac)
    jac.add_argument("--method", default="propagation",
                     choices=["propagation", "autodiff", "ivp_fd", "bvp_fd"],
                     help="derivative propagation (default), forward-mode autodiff, "
                     "IVP or BVP finite differences")
    jac.add_argument("--fd-scheme", choices=["forward", "central"], default="forward",
                     help="finite-difference scheme of ivp_fd and bvp_fd (default forward)")
    jac.add_argument("--fd-step", type=_positive_float, default=None, metavar="H",
                     help="relative finite-difference step (default: sqrt or cube root of "
                     "the noise of what is differenced)")
    jac.add_argument("--nodes", type=_positive_int, default=None,
                     help="RK4 steps per segment (default: the robot's own choice)")
    jac.add_argument("--along", action="store_true", help="also the matrices along s")
    jac.add_argument("--json", action="store_true", help="print one JSON object")

    from ._sense_cli import add_sense_parser
    from ._simulate_cli import add_simulate_parser
    from ._track_cli import add_track_parser
    from ._workspace_cli import add_workspace_parser

    add_workspace_parser(sub)
    add_sense_parser(sub)
    add_track_parser(sub)
    add_simulate_parser(sub)

    sub.add_parser("robots", help="list the built-in robots",
                   description="List the robot files shipped with ctr-jax, one line each "
                   "(name, type, what it is). Any command takes a name in place of a file.")
    check = sub.add_parser(
        "check", help="validate a robot file without solving",
        description="Read ROBOT.toml, check every key and value, build its model and "
        "print a one-line summary; nothing is solved. Exit status 2 for a malformed "
        "file, with a message naming the key.")
    _add_robot_argument(check)
    check.add_argument("--json", action="store_true", help="print one JSON object")

    demo = sub.add_parser(
        "demo", help="workspace of the built-in Table 5.1 robot, with its plot",
        description="Sample the workspace of the built-in three-tube robot of the "
        "dissertation's Table 5.1 (Sobol actuations, no load) and write the samples, a "
        "summary and workspace.png to DIR. About a minute on a laptop CPU.")
    demo.add_argument("--out", default="ctr-jax-demo", metavar="DIR",
                      help="output folder (default ./ctr-jax-demo)")
    demo.add_argument("--samples", type=_positive_int, default=1000,
                      help="sample count (default 1000)")
    demo.add_argument("--quiet", action="store_true", help="no progress bar")
    return parser


def _configure_jax():
    import jax

    from ._cache import enable_compilation_cache

    jax.config.update("jax_enable_x64", True)
    # Compiled solvers are reused across command-line calls (CTR_JAX_NO_CACHE=1: off).
    enable_compilation_cache()


def _load_model(path):
    from .robot_files import load_robot

    return load_robot(path)


def _actuation(model, args):
    alpha = None if args.alpha is None else [math.radians(a) for a in args.alpha]
    try:
        q = model.actuation_from_options(alpha=alpha, beta=args.beta, tension=args.tension)
        model.check_actuation(q)
    except ValueError as e:
        raise CliError(str(e)) from None
    return q


def _integrator(args):
    """`--nodes N`: N RK4 steps per segment; else the robot's own choice."""
    from ._core.integrate import FixedStep, ModelDefault

    return ModelDefault() if args.nodes is None else FixedStep(steps_per_segment=args.nodes)


def _load(args):
    from ._load import Load

    return Load(
        tip_force=args.tip_force or (0.0, 0.0, 0.0),
        tip_moment=args.tip_moment or (0.0, 0.0, 0.0),
    )


def solution_json(model, sol) -> dict:
    import numpy as np

    ok = bool(sol.converged)
    out = {
        "robot": model.describe(),
        "converged": ok,
        "residual_norm": float(sol.residual_norm),
        "iterations": int(sol.iterations),
    }
    if not ok:
        out["reason"] = sol.message
    if ok:
        out["tip_position"] = np.asarray(sol.tip_position).tolist()
        out["tip_rotation"] = np.asarray(sol.tip_rotation).tolist()
        out["backbone"] = {
            "s": np.asarray(sol.s).tolist(),
            "position": np.asarray(sol.position).tolist(),
            "rotation": np.asarray(sol.rotation).tolist(),
        }
    return out


def cmd_solve(args) -> int:
    from . import solve
    from .plot import plot_solution

    if args.plot:
        check_plot_path("--plot", args.plot)
    model = _load_model(args.robot)
    q = _actuation(model, args)
    load = _load(args)
    integrator = _integrator(args)
    sol = solve(model, q, load, integrator=integrator)
    out = solution_json(model, sol)
    if args.stability and out["converged"]:
        from .stability import stability

        out["stability"] = stability(model, q, load, solution=sol,
                                     integrator=integrator).to_json()
    if args.json:
        print(json.dumps(out))
    else:
        _print_summary(out)
    if not out["converged"]:
        print("ctr-jax: the solve did not converge "
              f"(scaled residual {out['residual_norm']:.3g} after {out['iterations']} "
              f"iterations): {out['reason']}; no shape is reported", file=sys.stderr)
        return EXIT_NOT_CONVERGED
    if args.plot:
        plot_solution(model, sol, args.plot, load=load)
        if not args.json:
            print(f"plot written to {args.plot}")
    return EXIT_OK


def cmd_jacobian(args) -> int:
    import numpy as np

    from ._jacobians import jacobian_json, jacobians

    model = _load_model(args.robot)
    q = _actuation(model, args)
    result = jacobians(model, q, _load(args), method=args.method, along=args.along,
                       integrator=_integrator(args), fd_scheme=args.fd_scheme,
                       fd_step=args.fd_step)
    out = jacobian_json(result)
    labels = model.actuator_labels()
    out["units"] = {
        "twist_rows": list(TWIST_ROWS),
        "wrench_columns": list(WRENCH_COLUMNS),
        "actuators": [{"name": n, "unit": u} for n, u in labels],
        "jacobian": "column j: m and rad of tip twist per unit of actuator j (per rad "
                    "for an angle, whatever the command line's degrees)",
        "compliance": "m and rad of tip twist per N and per N*m of tip wrench",
    }
    if args.json:
        print(json.dumps(out))
    elif out["converged"]:
        np.set_printoptions(precision=5, suppress=False, linewidth=120)
        print(f"converged (scaled residual {out['residual_norm']:.3g}); method {args.method}")
        print("rows: " + ", ".join(TWIST_ROWS))
        columns = ", ".join(f"{n} (per {u})" if u else n for n, u in labels)
        print(f"Jacobian columns: {columns}" + (
            "; angles per radian, not per degree" if any(u == "rad" for _, u in labels)
            else ""))
        print("compliance columns: " + ", ".join(WRENCH_COLUMNS))
        for frame, key in (("spatial", "spatial"), ("body", "body")):
            print(f"{frame} Jacobian J^{key[0]}:")
            print(np.asarray(out[f"{key}_jacobian"], dtype=float))
            print(f"{frame} compliance C^{key[0]}:")
            print(np.asarray(out[f"{key}_compliance"], dtype=float))
    if not out["converged"]:
        print(f"ctr-jax: the solve did not converge: {out['reason']}; no matrices are "
              "reported", file=sys.stderr)
        return EXIT_NOT_CONVERGED
    return EXIT_OK


TWIST_ROWS = ("v_x (m)", "v_y (m)", "v_z (m)", "w_x (rad)", "w_y (rad)", "w_z (rad)")
"""Rows of the Jacobians and compliances: the tip twist [v; ω]."""
WRENCH_COLUMNS = ("F_x (N)", "F_y (N)", "F_z (N)", "L_x (N*m)", "L_y (N*m)", "L_z (N*m)")
"""Columns of the compliances: the tip wrench [F; L] in the base frame."""


def _printable(text: str) -> str:
    """`text` on one line: control and other unprintable characters (a key in a robot
    file may hold any) as Python escapes."""
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)


def _print_summary(out):
    print(f"converged: {out['converged']}  (scaled residual {out['residual_norm']:.3g}, "
          f"{out['iterations']} Newton iterations)")
    if out["converged"]:
        p = out["tip_position"]
        print(f"tip position (m): [{p[0]:.6g}, {p[1]:.6g}, {p[2]:.6g}]")
    st = out.get("stability")
    if st is not None:
        detail = {"stable": "a local energy minimum",
                  "unstable": f"{st['index']} unstable direction(s)",
                  "marginal": f"at a fold or degenerate, margin {st['margin']:.2g}"}
        print(f"stability: {st['classification']} ({detail[st['classification']]})")


PLOT_FORMATS = ("png", "pdf", "svg")
"""File types `--plot` writes (matplotlib's, by the file name's extension)."""


def _check_writable(path: Path) -> None:
    """`path` can be written: its folder exists and is writable, and it is not a folder."""
    from ._paths import cannot_write

    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise CliError(f"{path}: folder {folder} does not exist")
    if path.is_dir():
        raise CliError(f"{path}: a folder, not a file name")
    reason = cannot_write(folder)
    if reason:
        raise CliError(f"{folder}: the folder {reason}")


def check_plot_path(option: str, path: str) -> Path:
    """Check a plot file name before any solving: a supported extension (the file is
    written under exactly this name) and a writable folder."""
    p = Path(path)
    suffix = p.suffix.lower().lstrip(".")
    if suffix not in PLOT_FORMATS:
        kinds = ", ".join(f".{k}" for k in PLOT_FORMATS)
        found = f"extension .{suffix}" if suffix else "no extension"
        raise CliError(f"{option} {path}: {found}; give a file name ending in {kinds}")
    _check_writable(p)
    return p


def _positive(convert, noun: str):
    """An argparse type: `convert(text)`, finite and > 0 (for integers: ≥ 1)."""
    def parse(text: str):
        try:
            value = convert(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not {noun}") from None
        if not (math.isfinite(value) and value > 0):
            raise argparse.ArgumentTypeError(
                f"{value}: must be a positive {noun.split()[-1]}")
        return value

    return parse


_positive_float = _positive(float, "a number")
_positive_int = _positive(int, "an integer")


def builtin_robot_lines() -> list[str]:
    """`name  type  first sentence of the file's leading comment`, per built-in robot
    (read from the files: no model is built)."""
    import tomllib

    from .robot_files import BUILTIN_DIR  # imports no JAX

    lines = []
    for path in sorted(BUILTIN_DIR.glob("*.toml")):
        name, text = path.stem, path.read_text(encoding="utf-8")
        data = tomllib.loads(text)
        kind = data.get("type", "?") + (f" ({data['model']})" if "model" in data else "")
        comment = []
        for line in text.splitlines():
            if not line.startswith("#") or not line.lstrip("#").strip():
                break  # the first paragraph of the leading comment
            comment.append(line.lstrip("#").strip())
        about = " ".join(comment)
        for stop in (" (", ". ", "; "):
            about = about.split(stop)[0]
        about = about.rstrip(".:")
        if len(about) > 90:
            about = about[:89].rsplit(" ", 1)[0] + "…"
        lines.append(f"{name:18s} {kind:30s} {about}")
    return lines


def cmd_robots(args) -> int:
    del args
    print("\n".join(builtin_robot_lines()))
    return EXIT_OK


def cmd_check(args) -> int:
    model = _load_model(args.robot)
    summary = {
        "robot": str(args.robot),
        "model": type(model).__name__,
        "actuators": model.num_actuators,
        "unknowns": model.num_unknowns,
        "states": model.num_states,
    }
    integrator = model.default_integrator()
    steps = getattr(integrator, "steps_per_segment", None)
    if steps is not None:
        solver = type(getattr(integrator, "solver", None)).__name__
        summary["default_integrator"] = f"{steps} {solver} steps per segment"
    if args.json:
        print(json.dumps(summary))
    else:
        extra = f", {summary['default_integrator']}" if steps is not None else ""
        print(f"{args.robot}: valid ({summary['model']}, {summary['actuators']} "
              f"actuators, {summary['unknowns']} unknowns{extra})")
    return EXIT_OK


def cmd_demo(args) -> int:
    from .robot_files import resolve_robot_path
    from .workspace import PLOT, run_demo
    from .workspace._demo import DEMO_STORE

    try:
        result = run_demo(args.out, robot_file=str(resolve_robot_path("table5_1")),
                          samples=args.samples, quiet=args.quiet)
    except ValueError as e:
        raise CliError(str(e)) from None
    summary = result.summary()
    print(f"Table 5.1 concentric-tube robot: {summary['samples']:,} samples, "
          f"{summary['failed']:,} not converged; reach {summary['reach']:.4g} m")
    print(f"wrote {Path(args.out) / PLOT} and the samples in "
          f"{Path(args.out) / DEMO_STORE}")
    return EXIT_OK


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return EXIT_BAD_INPUT
    from .robot_files import RobotFileError

    if args.command == "robots":  # no JAX
        return cmd_robots(args)
    _configure_jax()
    try:
        if args.command == "check":
            return cmd_check(args)
        if args.command == "solve":
            return cmd_solve(args)
        if args.command == "demo":
            return cmd_demo(args)
        if args.command == "jacobian":
            return cmd_jacobian(args)
        if args.command == "workspace":
            from ._workspace_cli import cmd_workspace

            return cmd_workspace(args)
        if args.command == "track":
            from ._track_cli import cmd_track

            return cmd_track(args)
        if args.command == "simulate":
            from ._simulate_cli import cmd_simulate

            return cmd_simulate(args)
        if args.command == "sense":
            from ._sense_cli import cmd_sense

            return cmd_sense(args)
        raise AssertionError(args.command)  # pragma: no cover
    except (CliError, RobotFileError) as e:
        print(f"ctr-jax: error: {_printable(str(e))}", file=sys.stderr)
        return EXIT_BAD_INPUT


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
