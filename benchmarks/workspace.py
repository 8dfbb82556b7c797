"""Workspace-sampling throughput: samples per second against chunk size and device count,
and against a plain NumPy/SciPy loop (`solve_ivp` + `root` shooting), in one run.

The robot: a Kirchhoff rod (0.3 m nitinol, 1 mm) actuated by the bending moment at its
tip, under a constant tip force, so every sample is a genuinely nonlinear shooting
problem: the demo's fallback robot. Both solvers start Newton from zero and stop at the
same scaled residual; their tips are compared to a tight SciPy reference.

    python benchmarks/workspace.py                  # ~3 minutes on 2 cores
    python benchmarks/workspace.py --samples 8192 --scipy-samples 100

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

import numpy as np


def build():
    import jax.numpy as jnp

    from ctr_jax import FixedStep, Load
    from ctr_jax._workspace_demo import TipMomentRod
    from ctr_jax.models.rod import Rod

    rod = Rod.from_material(0.3, 1.0e-3, 60e9, shear_modulus=23.1e9)
    EI = float(rod.bending_torsion_stiffness[0])
    model = TipMomentRod(rod, jnp.asarray(1.5 * EI / 0.3))
    load = Load(tip_force=(0.02, 0.0, -0.03))
    return model, load, FixedStep(steps_per_segment=32)


def jax_throughput(num_samples, chunk_sizes, devices):
    """{chunk: (compile_s, samples_per_s)} for sampling on `devices` devices."""
    import jax

    jax.config.update("jax_enable_x64", True)
    from ctr_jax import workspace

    model, load, integrator = build()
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


def jax_tips(actuations):
    import jax
    import jax.numpy as jnp

    jax.config.update("jax_enable_x64", True)
    from ctr_jax import solve

    model, load, integrator = build()
    sol = jax.vmap(lambda q: solve(model, q, load, integrator=integrator))(
        jnp.asarray(actuations)
    )
    return np.asarray(sol.tip_position), np.asarray(sol.converged)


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


def scipy_throughput(actuations, rtol, atol):
    solve = scipy_solver(rtol, atol)
    tips, oks = [], []
    t0 = time.perf_counter()
    for q in actuations:
        tip, ok = solve(q)
        tips.append(tip)
        oks.append(ok)
    elapsed = time.perf_counter() - t0
    return len(actuations) / elapsed, np.array(tips), np.array(oks)


def worker(args):
    out = jax_throughput(args.samples, args.chunks, args.devices)
    print("RESULT " + json.dumps({str(k): v for k, v in out.items()}))


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--samples", type=int, default=4096)
    p.add_argument("--chunks", type=int, nargs="+", default=[64, 256, 1024],
                   help="chunk sizes per device")
    p.add_argument("--scipy-samples", type=int, default=40)
    p.add_argument("--devices", type=int, default=1, help=argparse.SUPPRESS)
    p.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.worker:
        return worker(args)

    import jax

    jax.config.update("jax_enable_x64", True)
    from ctr_jax import workspace

    model, _, _ = build()
    q = workspace.draw_actuations(model, args.scipy_samples, scheme="random", seed=3)

    print(f"JAX {jax.__version__}, {os.cpu_count()} CPU cores, float64; robot: "
          "tip-moment-actuated Kirchhoff rod under a tip force, 32 RK4 steps")
    print(f"\nworkspace.sample, {args.samples} samples, 1 device")
    one = jax_throughput(args.samples, args.chunks, 1)
    for chunk, r in one.items():
        print(f"  chunk {chunk:5d}: {r['samples_per_s']:9.0f} samples/s   "
              f"(compile {r['compile_s']:.1f} s, failures {100 * r['failure_rate']:.1f} %)")

    print(f"\nworkspace.sample, {args.samples} samples, 2 CPU devices (subprocess)")
    env = dict(os.environ)
    env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") +
                        " --xla_force_host_platform_device_count=2").strip()
    proc = subprocess.run(
        [sys.executable, __file__, "--worker", "--devices", "2", "--samples",
         str(args.samples), "--chunks", *map(str, args.chunks)],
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

    print(f"\nSciPy loop (solve_ivp RK45 + root hybr), {args.scipy_samples} samples")
    ref_rate, ref_tips, _ = scipy_throughput(q, 1e-12, 1e-14)
    j_tips, j_ok = jax_tips(q)
    err_jax = np.max(np.linalg.norm(j_tips - ref_tips, axis=1))
    print(f"  reference rtol 1e-12: {ref_rate:7.1f} samples/s")
    print(f"  JAX (32 RK4 steps): tip error {err_jax:.1e} m against it "
          f"(converged {j_ok.mean():.0%})")
    matched = None
    for rtol in (1e-5, 1e-6, 1e-7, 1e-8):
        rate, tips, ok = scipy_throughput(q, rtol, rtol * 1e-2)
        err = np.max(np.linalg.norm(tips - ref_tips, axis=1))
        print(f"  rtol {rtol:.0e}: {rate:7.1f} samples/s  tip error {err:.1e} m "
              f"(converged {ok.mean():.0%})")
        if matched is None and err <= err_jax:
            matched = (rtol, rate, err)
    if matched is None:
        matched = (rtol, rate, err)
    rtol, rate, _ = matched
    print(f"  same accuracy: SciPy at rtol {rtol:.0e} (the loosest at least as accurate "
          "as JAX)")

    best_one = max(r["samples_per_s"] for r in one.values())
    best_two = max((r["samples_per_s"] for r in two.values()), default=float("nan"))
    print("\nratios (same run):")
    print(f"  JAX 1 device / SciPy (same accuracy):  {best_one / rate:8.0f}x")
    print(f"  JAX 2 devices / SciPy (same accuracy): {best_two / rate:8.0f}x")
    print(f"  JAX 2 devices / 1 device:              {best_two / best_one:8.2f}x")


if __name__ == "__main__":
    main()
