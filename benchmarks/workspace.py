"""Workspace-sampling throughput: samples per second against chunk size and device count,
and against a plain NumPy/SciPy loop (`solve_ivp` + `root` shooting), in one run.

Two robots (`--robot`):

- `rod` (default): a Kirchhoff rod (0.3 m nitinol, 1 mm) actuated by the bending moment
  at its tip, under a constant tip force, so every sample is a genuinely nonlinear
  shooting problem: the demo's fallback robot; 32 RK4 steps.
- `ctr`: the three-tube concentric-tube robot of Table 5.1 (`robots/table5_1.toml`)
  under the loaded model and no external load, as `ctr-jax workspace
  robots/table5_1.toml` samples it (the integrator is `workspace.sample`'s default).
  The SciPy version is `benchmarks/_scipy_ctr.py`.

Both solvers start from zero unknowns and stop at the same scaled residual; their tips
are compared to a tight SciPy reference.

    python benchmarks/workspace.py                  # ~3 minutes on 2 cores
    python benchmarks/workspace.py --samples 8192 --scipy-samples 100
    python benchmarks/workspace.py --robot ctr
    python benchmarks/workspace.py --executor dask --workers 2 --samples 100000

`--executor dask` compares, writing the same Zarr store, the local executor on 2 CPU
devices (a subprocess) with a Dask `LocalCluster` of `--workers` processes (one device
each), both warmed up first (compilation apart): the distributed path's overhead.

Two CPU devices are measured in a subprocess with
`XLA_FLAGS=--xla_force_host_platform_device_count=2` (XLA fixes the device count at
start-up). Compile time is reported apart from run time.
"""

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROBOTS = ("rod", "ctr")
BRANCH = 1e-3  # CTR: unknowns this close (scaled) to the reference's: the same branch


def build(robot="rod"):
    """(model, load, integrator) of the robot measured."""
    if robot == "ctr":
        return build_ctr()
    import jax.numpy as jnp

    from ctr_jax import FixedStep, Load
    from ctr_jax._workspace_demo import TipMomentRod
    from ctr_jax.models.rod import Rod

    rod = Rod.from_material(0.3, 1.0e-3, 60e9, shear_modulus=23.1e9)
    EI = float(rod.bending_torsion_stiffness[0])
    model = TipMomentRod(rod, jnp.asarray(1.5 * EI / 0.3))
    load = Load(tip_force=(0.02, 0.0, -0.03))
    return model, load, FixedStep(steps_per_segment=32)


def build_ctr():
    """The Table 5.1 robot, loaded model, no load, `workspace.sample`'s own integrator."""
    import inspect

    from ctr_jax import Load, workspace
    from ctr_jax.robot_files import load_robot

    model = load_robot("table5_1")  # a LoadedConcentricTubeRobot (model = "loaded")
    integrator = inspect.signature(workspace.sample).parameters["integrator"].default
    return model, Load(), integrator


def jax_throughput(num_samples, chunk_sizes, devices, robot="rod"):
    """{chunk: (compile_s, samples_per_s)} for sampling on `devices` devices."""
    import jax

    jax.config.update("jax_enable_x64", True)
    from ctr_jax import workspace

    model, load, integrator = build(robot)
    results = {}
    for chunk in chunk_sizes:
        t0 = time.perf_counter()  # compile (and solve one chunk)
        workspace.sample(model, chunk * devices, chunk_size=chunk * devices, load=load,
                         integrator=integrator, devices=devices, quiet=True, seed=1)
        first = time.perf_counter() - t0
        t0 = time.perf_counter()
        r = workspace.sample(model, num_samples, chunk_size=chunk * devices, load=load,
                             integrator=integrator, devices=devices, quiet=True, seed=2)
        elapsed = time.perf_counter() - t0
        per_chunk = elapsed / np.ceil(num_samples / (chunk * devices))
        results[chunk] = dict(
            compile_s=max(first - per_chunk, 0.0),
            samples_per_s=num_samples / elapsed,
            failure_rate=r.failure_rate,
        )
    return results


def jax_tips(actuations, robot="rod"):
    """Tips, converged flags and unknowns of `ctr_jax.solve` with the benchmark's
    integrator."""
    import jax
    import jax.numpy as jnp

    jax.config.update("jax_enable_x64", True)
    from ctr_jax import solve

    model, load, integrator = build(robot)
    sol = jax.vmap(lambda q: solve(model, q, load, integrator=integrator))(
        jnp.asarray(actuations)
    )
    return np.asarray(sol.tip_position), np.asarray(sol.converged), np.asarray(sol.unknowns)


# --- the SciPy loop -----------------------------------------------------------------------


def scipy_solver(rtol, atol):
    """A shooting solver for the same rod in NumPy/SciPy: `solve(q) -> (tip, ok)`."""
    from scipy.integrate import solve_ivp
    from scipy.optimize import root

    length, E, G, d = 0.3, 60e9, 23.1e9, 1.0e-3
    inertia = np.pi * d**4 / 64
    K = np.array([E * inertia, E * inertia, 2 * G * inertia])
    force = np.array([0.02, 0.0, -0.03])
    scale = np.concatenate([np.full(3, K[0] / length**2), np.full(3, K[0] / length)])

    def rhs(s, y):
        R = y[3:12].reshape(3, 3)
        n, m = y[12:15], y[15:18]
        u = (R.T @ m) / K
        dp = R[:, 2]
        uh = np.array([[0, -u[2], u[1]], [u[2], 0, -u[0]], [-u[1], u[0], 0]])
        dR = R @ uh
        return np.concatenate([dp, dR.reshape(9), np.zeros(3), -np.cross(dp, n)])

    def shoot(unknowns):
        y0 = np.concatenate([np.zeros(3), np.eye(3).reshape(9), unknowns])
        sol = solve_ivp(rhs, (0.0, length), y0, method="RK45", rtol=rtol, atol=atol)
        return sol.y[:, -1]

    def solve(q):
        tip_moment = np.array([q[0], q[1], 0.0])

        def residual(x):
            y = shoot(x * scale)
            return np.concatenate([y[12:15] - force, y[15:18] - tip_moment]) / scale

        r = root(residual, np.zeros(6), method="hybr", options={"xtol": 1e-12})
        ok = r.success and np.max(np.abs(residual(r.x))) <= 1e-10
        return shoot(r.x * scale)[:3], ok

    return solve


def scipy_ctr(model):
    """The NumPy/SciPy version of the Table 5.1 robot (`benchmarks/_scipy_ctr.py`)."""
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    from _scipy_ctr import ScipyConcentricTubeRobot

    return ScipyConcentricTubeRobot.from_model(model)


def scipy_throughput(actuations, rtol, atol, robot="rod", method="RK45"):
    """(samples/s, tips, converged flags, unknowns or None) of the SciPy loop."""
    if robot == "rod":
        solve = scipy_solver(rtol, atol)
    else:
        model, load, _ = build(robot)
        solve = scipy_ctr(model).solver(rtol=rtol, atol=atol, method=method,
                                        tip_force=np.asarray(load.tip_force),
                                        tip_moment=np.asarray(load.tip_moment))
    tips, oks, unknowns = [], [], []
    t0 = time.perf_counter()
    for q in actuations:
        out = solve(q)
        tips.append(out[0])
        oks.append(out[-1])
        unknowns.append(out[1] if len(out) == 3 else None)
    elapsed = time.perf_counter() - t0
    unknowns = None if robot == "rod" else np.array(unknowns)
    return len(actuations) / elapsed, np.array(tips), np.array(oks), unknowns


def worker(args):
    if args.executor == "local":  # the store-writing comparison's local side
        print("RESULT " + json.dumps(store_run(args, None)))
        return
    out = jax_throughput(args.samples, args.chunks, args.devices, args.robot)
    print("RESULT " + json.dumps({str(k): v for k, v in out.items()}))


def store_run(args, client):
    """Seconds and samples/s of a warm run of `args.samples` into a new store, on the
    local executor (`client` None: this process's devices) or Dask (`client`)."""
    import shutil
    import tempfile

    import jax

    jax.config.update("jax_enable_x64", True)
    from ctr_jax import workspace

    model, load, integrator = build(args.robot)
    executor = (lambda: None) if client is None else (
        lambda: workspace.DaskExecutor(client=client))
    chunk = args.chunks[0]
    folder = Path(tempfile.mkdtemp(prefix="ws-bench-"))
    try:
        kwargs = dict(load=load, integrator=integrator, chunk_size=chunk, quiet=True,
                      plot=False)
        t0 = time.perf_counter()
        # Warm-up: a run of the same size (every bucket size compiled on every worker).
        workspace.sample(model, args.samples, seed=1, out=folder / "warm.zarr",
                         executor=executor(), **kwargs)
        compile_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        r = workspace.sample(model, args.samples, seed=2, out=folder / "run.zarr",
                             executor=executor(), **kwargs)
        seconds = time.perf_counter() - t0
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    return {"seconds": seconds, "samples_per_s": args.samples / seconds,
            "warm_up_s": compile_s, "failure_rate": r.failure_rate}


def compare_executors(args):
    import distributed

    print(f"{os.cpu_count()} CPU cores; {args.samples:,} samples of the {args.robot} "
          f"robot, chunks of {args.chunks[0]}, into a Zarr store; warm runs")
    env = dict(os.environ)
    env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") +
                        " --xla_force_host_platform_device_count=2").strip()
    proc = subprocess.run(
        [sys.executable, __file__, "--worker", "--executor", "local", "--robot", args.robot,
         "--samples", str(args.samples), "--chunks", str(args.chunks[0])],
        env=env, capture_output=True, text=True)
    line = [x for x in proc.stdout.splitlines() if x.startswith("RESULT ")]
    if not line:
        raise SystemExit("local run failed:\n" + proc.stderr[-3000:])
    local = json.loads(line[0][7:])
    print(f"  local, 2 CPU devices:      {local['samples_per_s']:9.0f} samples/s  "
          f"({local['seconds']:.1f} s; warm-up {local['warm_up_s']:.1f} s)")
    with distributed.LocalCluster(n_workers=args.workers, threads_per_worker=1,
                                  processes=True, dashboard_address=None) as cluster, \
            distributed.Client(cluster) as client:
        dask = store_run(args, client)
    print(f"  Dask, {args.workers} workers x 1 device: {dask['samples_per_s']:9.0f} "
          f"samples/s  ({dask['seconds']:.1f} s; warm-up {dask['warm_up_s']:.1f} s)")
    print(f"  overhead of the Dask path: {100 * (dask['seconds'] / local['seconds'] - 1):+.1f} %"
          " (time against the local executor, same run)")


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--robot", choices=ROBOTS, default="rod",
                   help="rod: tip-moment rod (default); ctr: the Table 5.1 robot")
    p.add_argument("--samples", type=int, default=4096)
    p.add_argument("--chunks", type=int, nargs="+", default=[64, 256, 1024],
                   help="chunk sizes per device")
    p.add_argument("--scipy-samples", type=int, default=None,
                   help="samples of the SciPy loop (default 40 for rod, 20 for ctr)")
    p.add_argument("--executor", choices=("local", "dask"), default=None,
                   help="dask: the local executor against a Dask LocalCluster, both "
                   "writing a Zarr store")
    p.add_argument("--workers", type=int, default=2, help="Dask workers (default 2)")
    p.add_argument("--devices", type=int, default=1, help=argparse.SUPPRESS)
    p.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.worker:
        return worker(args)
    if args.executor == "dask":
        if args.chunks == [64, 256, 1024]:
            args.chunks = [1024]
        return compare_executors(args)
    if args.scipy_samples is None:
        args.scipy_samples = 40 if args.robot == "rod" else 20

    import jax

    jax.config.update("jax_enable_x64", True)
    from ctr_jax import workspace

    model, _, integrator = build(args.robot)
    q = workspace.draw_actuations(model, args.scipy_samples, scheme="random", seed=3)

    if args.robot == "rod":
        robot = "tip-moment-actuated Kirchhoff rod under a tip force, 32 RK4 steps"
    else:
        robot = (f"Table 5.1 concentric-tube robot ({model.num_tubes} tubes, loaded "
                 f"model, no load), {integrator.steps_per_segment} RK4 steps per segment "
                 "(workspace.sample's default)")
    print(f"JAX {jax.__version__}, {os.cpu_count()} CPU cores, float64; robot: {robot}")
    print(f"\nworkspace.sample, {args.samples} samples, 1 device")
    one = jax_throughput(args.samples, args.chunks, 1, args.robot)
    for chunk, r in one.items():
        print(f"  chunk {chunk:5d}: {r['samples_per_s']:9.0f} samples/s   "
              f"(compile {r['compile_s']:.1f} s, failures {100 * r['failure_rate']:.1f} %)")

    print(f"\nworkspace.sample, {args.samples} samples, 2 CPU devices (subprocess)")
    env = dict(os.environ)
    env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") +
                        " --xla_force_host_platform_device_count=2").strip()
    proc = subprocess.run(
        [sys.executable, __file__, "--worker", "--robot", args.robot, "--devices", "2",
         "--samples", str(args.samples), "--chunks", *map(str, args.chunks)],
        env=env, capture_output=True, text=True,
    )
    line = [x for x in proc.stdout.splitlines() if x.startswith("RESULT ")]
    two = {int(k): v for k, v in json.loads(line[0][7:]).items()} if line else {}
    if not two:
        print("  (failed)", proc.stderr[-2000:])
    for chunk, r in two.items():
        ratio = r["samples_per_s"] / one[chunk]["samples_per_s"]
        print(f"  chunk {chunk:5d} per device: {r['samples_per_s']:9.0f} samples/s   "
              f"(compile {r['compile_s']:.1f} s)   {ratio:.2f}x one device")

    best_one = max(r["samples_per_s"] for r in one.values())
    if args.robot == "rod":
        rtol, rate = scipy_rod(q, args.scipy_samples)
        print(f"  same accuracy: SciPy at rtol {rtol:.0e} (the loosest at least as "
              "accurate as JAX)")
    else:
        rtol, rate = scipy_ctr_loop(model, q, args.scipy_samples, integrator, best_one)
        print(f"  same accuracy: SciPy at rtol {rtol:.0e} (the tightest no more accurate "
              "than JAX)")

    best_two = max((r["samples_per_s"] for r in two.values()), default=float("nan"))
    print("\nratios (same run):")
    print(f"  JAX 1 device / SciPy (same accuracy):  {best_one / rate:8.0f}x")
    print(f"  JAX 2 devices / SciPy (same accuracy): {best_two / rate:8.0f}x")
    print(f"  JAX 2 devices / 1 device:              {best_two / best_one:8.2f}x")


def scipy_rod(q, num):
    """The SciPy loop for the rod; (rtol, samples/s) at JAX's accuracy."""
    print(f"\nSciPy loop (solve_ivp RK45 + root hybr), {num} samples")
    ref_rate, ref_tips, _, _ = scipy_throughput(q, 1e-12, 1e-14)
    j_tips, j_ok, _ = jax_tips(q)
    err_jax = np.max(np.linalg.norm(j_tips - ref_tips, axis=1))
    print(f"  reference rtol 1e-12: {ref_rate:7.1f} samples/s")
    print(f"  JAX (32 RK4 steps): tip error {err_jax:.1e} m against it "
          f"(converged {j_ok.mean():.0%})")
    matched = None
    for rtol in (1e-5, 1e-6, 1e-7, 1e-8):
        rate, tips, ok, _ = scipy_throughput(q, rtol, rtol * 1e-2)
        err = np.max(np.linalg.norm(tips - ref_tips, axis=1))
        print(f"  rtol {rtol:.0e}: {rate:7.1f} samples/s  tip error {err:.1e} m "
              f"(converged {ok.mean():.0%})")
        if matched is None and err <= err_jax:
            matched = (rtol, rate, err)
    if matched is None:
        matched = (rtol, rate, err)
    return matched[0], matched[1]


def scipy_ctr_loop(model, q, num, integrator, one_rate):
    """The SciPy loop for the Table 5.1 robot; (rtol, samples/s) at the tightest
    tolerance tried whose tip error is no better than JAX's.

    A random CTR actuation can have several equilibria, and two solvers started alike
    may land on different ones. Tip errors are therefore taken over the samples where
    both solutions converged to the same branch: unknowns within `BRANCH` of the
    reference's, in the units of the scaled shooting problem (tau_i in scale / G_iJ_i,
    m^b_xy in scale, scale = sum E_iI_i / L_1)."""
    sp = scipy_ctr(model)
    unit = np.concatenate([sp.moment_scale / sp.GJ, np.full(2, sp.moment_scale)])

    def error(tips, ok, unknowns):
        same = ok & ref_ok & np.all(np.abs(unknowns - ref_u) / unit <= BRANCH, axis=1)
        err = np.linalg.norm(tips - ref_tips, axis=1)
        return (np.max(err[same]) if same.any() else np.nan), int(same.sum())

    print(f"\nSciPy loop (solve_ivp + root hybr, segment by segment), {num} samples")
    ref_rate, ref_tips, ref_ok, ref_u = scipy_throughput(q, 1e-11, 1e-13, "ctr", "DOP853")
    print(f"  reference DOP853 rtol 1e-11: {ref_rate:7.1f} samples/s "
          f"(converged {ref_ok.mean():.0%})")
    j_tips, j_ok, j_u = jax_tips(q, "ctr")
    err_jax, n_jax = error(j_tips, j_ok, j_u)
    steps = integrator.steps_per_segment
    print(f"  JAX ({steps} RK4 steps per segment): tip error {err_jax:.1e} m against it "
          f"on the {n_jax} samples on the same branch (converged {j_ok.mean():.0%})")
    runs = []
    for rtol in (1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8):
        rate, tips, ok, u = scipy_throughput(q, rtol, rtol * 1e-2, "ctr", "RK45")
        err, n_same = error(tips, ok, u)
        print(f"  RK45 rtol {rtol:.0e}: {rate:7.1f} samples/s  tip error {err:.1e} m "
              f"on {n_same} samples on the same branch (converged {ok.mean():.0%})")
        runs.append((rtol, rate, err))
    # The tightest tolerance no more accurate than JAX (the comparison the ratios use,
    # which favours SciPy), and the loosest at least as accurate (the rod's rule).
    worse = [r for r in runs if r[2] >= err_jax]
    better = [r for r in runs if r[2] <= err_jax]
    if better:
        rtol, rate, _ = better[0]
        print(f"  SciPy at rtol {rtol:.0e} (the loosest at least as accurate as JAX): "
              f"JAX 1 device is {one_rate / rate:.0f}x faster")
    matched = worse[-1] if worse else runs[0]
    return matched[0], matched[1]


if __name__ == "__main__":
    main()
