"""`ctr-jax workspace`: the command-line front of [`ctr_jax.workspace.sample`][].

Kept apart from `workspace.py` so that building the parser does not load the sampling
machinery; `cmd_workspace` imports it when it runs."""

import sys
from pathlib import Path

from .workspace._sequences import SCHEMES, grid_points_per_axis


def add_workspace_parser(subparsers) -> None:
    """Add `ctr-jax workspace` to the command line's subparsers."""
    from .cli import _positive_int

    p = subparsers.add_parser(
        "workspace",
        help="sample a robot's workspace",
        description="Solve the robot in ROBOT.toml at N admissible actuations (vmapped "
        "chunks over all JAX devices, or over the workers of a Dask cluster) and write "
        "the samples, settings and summary to the Zarr store DIR (open it with "
        "zarr.open or xarray.open_zarr) and a plot of the reachable tip positions "
        "beside it (run.zarr: run.png). Several CPU devices: "
        "XLA_FLAGS=--xla_force_host_platform_device_count=K.",
    )
    p.add_argument("robot", metavar="ROBOT.toml", help="robot file")
    p.add_argument("--samples", "-n", type=_positive_int, required=True, metavar="N",
                   help="number of samples (grid: the largest full grid of at most N)")
    p.add_argument("--out", required=True, metavar="DIR",
                   help="output Zarr store (a folder, e.g. run.zarr)")
    p.add_argument("--scheme", choices=SCHEMES, default="random",
                   help="sampling scheme (default random)")
    p.add_argument("--seed", type=int, default=0,
                   help="random seed (also shifts sobol/halton; default 0)")
    p.add_argument("--bounds", nargs=2, type=float, action="append", metavar=("LO", "HI"),
                   help="bounds of one actuator; give it once per actuator in the robot's "
                   "actuation order (concentric tubes: alpha_1..n, then beta_1..n), in SI "
                   "units: radians for rotations (not degrees), m, N; nan keeps the "
                   "robot's own bound. Default: the robot's constraints")
    p.add_argument("--tip-force", nargs=3, type=float, metavar=("FX", "FY", "FZ"),
                   help="constant tip force in the base frame (N)")
    p.add_argument("--tip-moment", nargs=3, type=float, metavar=("MX", "MY", "MZ"),
                   help="constant tip moment in the base frame (N·m)")
    p.add_argument("--distributed-force", nargs=3, type=float, metavar=("FX", "FY", "FZ"),
                   help="constant force per length in the base frame, e.g. weight (N/m)")
    p.add_argument("--chunk-size", type=_positive_int, default=1024,
                   help="samples per vmapped call (default 1024)")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--workers", type=_positive_int, metavar="K",
                       help="solve the chunks on a Dask LocalCluster of K worker processes "
                       '(needs pip install "ctr_jax[distributed]")')
    where.add_argument("--scheduler", metavar="ADDRESS",
                       help="solve the chunks on the Dask cluster whose scheduler is at "
                       "ADDRESS (tcp://host:8786); DIR must be on a file system every "
                       "worker sees")
    p.add_argument("--compilation-cache", metavar="CACHE",
                   help="with --workers/--scheduler: the folder, seen by every worker, of "
                   "JAX's compilation cache (default ctr-jax's cache folder)")
    p.add_argument("--resume", action="store_true",
                   help="finish an interrupted run in DIR (settings must match)")
    p.add_argument("--quiet", "-q", action="store_true", help="no progress bar")
    p.add_argument("--no-plot", action="store_true", help="do not write workspace.png")


def cmd_workspace(args) -> int:
    """Run `ctr-jax workspace`; returns the exit status (0; bad input raises)."""
    from ._load import Load
    from .cli import CliError
    from .robot_files import load_robot
    from .workspace import sample
    from .workspace._store import plot_path, read_summary

    model = load_robot(args.robot)
    bounds = None
    if args.bounds:
        if len(args.bounds) != model.num_actuators:
            raise CliError(
                f"--bounds given {len(args.bounds)} times; the robot has "
                f"{model.num_actuators} actuators (give one LO HI pair for each)"
            )
        bounds = ([b[0] for b in args.bounds], [b[1] for b in args.bounds])
    load = Load(
        tip_force=args.tip_force or (0.0, 0.0, 0.0),
        tip_moment=args.tip_moment or (0.0, 0.0, 0.0),
        distributed_force=args.distributed_force or (0.0, 0.0, 0.0),
    )
    executor = None
    if args.workers is not None or args.scheduler is not None:
        from .workspace import DaskExecutor

        try:
            executor = DaskExecutor(args.workers, scheduler=args.scheduler,
                                    compilation_cache=args.compilation_cache)
        except ImportError as e:
            raise CliError(str(e)) from None
    elif args.compilation_cache is not None:
        raise CliError("--compilation-cache is for --workers or --scheduler (this process "
                       "uses ctr-jax's own cache)")
    try:
        result = sample(
            model, args.samples, scheme=args.scheme, seed=args.seed, bounds=bounds,
            load=load, chunk_size=args.chunk_size, out=args.out, resume=args.resume,
            quiet=args.quiet, plot=not args.no_plot, robot_file=args.robot,
            executor=executor,
        )
    except ValueError as e:
        raise CliError(str(e)) from None
    except KeyboardInterrupt:
        print(f"ctr-jax workspace: interrupted; the finished chunks are in {args.out}; "
              "run the same command with --resume to finish", file=sys.stderr)
        return 130
    summary = read_summary(Path(args.out))
    if args.scheme == "grid" and summary["samples"] != args.samples:
        n = model.num_actuators
        per_axis = grid_points_per_axis(args.samples, n)
        print(f"grid: {summary['samples']:,} samples, not {args.samples:,}: the largest "
              f"full grid of at most {args.samples:,} points over {n} actuators has "
              f"{per_axis} per actuator ({per_axis ** n:,}), of which only the admissible "
              f"are kept; {(per_axis + 1) ** n:,} give {per_axis + 1} per actuator")
    run = summary["this_run"]
    print(f"samples: {summary['samples']:,}  converged: {summary['converged']:,}  "
          f"failed: {summary['failed']:,} ({100 * summary['failure_rate']:.2f} %)")
    if summary["reach"] is not None:
        print(f"reach: {summary['reach']:.6g} m from the base")
    if run["samples_per_second"]:
        where = (f"{run['devices']} {run['platform']} device(s)"
                 if run["executor"] == "local" else f"{run['workers']} Dask worker(s)")
        print(f"solved {run['samples_solved']:,} samples in {run['seconds']:.1f} s "
              f"({run['samples_per_second']:,.0f} samples/s on {where}, compile time "
              "included)")
    plot = plot_path(Path(args.out))
    print(f"wrote {result.out}" + (f" and {plot}" if not args.no_plot else ""))
    return 0


__all__ = ["add_workspace_parser", "cmd_workspace"]
