"""Benchmarks of the concentric-tube models on the Table 5.1 robot (float64, CPU).

    python benchmarks/concentric.py [--batch 1000 10000] [--steps 16] [--devices 1 2]

Reports, for the free-space and the loaded model:

- integration accuracy: tip-position error of fixed-step RK4 against a converged
  reference (256 steps per segment) over random configurations;
- compile time (first call) apart from run time;
- warm single-solve latency: each solve warm-started from the solution of a
  neighbouring configuration (a teleoperation-like path);
- robustness: the fraction of cold solves of uniformly random actuations that
  converge (every failure flagged);
- cold batched throughput (vmapped `solve`, default cold guess) and the fraction
  converged, on one host device and, in a subprocess with
  `XLA_FLAGS=--xla_force_host_platform_device_count=2`, on two (`NamedSharding` on the
  batch axis).
"""

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

ROBOT = Path(__file__).resolve().parents[1] / "robots" / "table5_1.toml"


def _setup():
    import jax

    jax.config.update("jax_enable_x64", True)


def random_actuations(model, n, seed=0):
    """Uniform α in (−π, π] and admissible β (inner tubes behind, reaching further)."""
    import numpy as np

    rng = np.random.default_rng(seed)
    L = np.asarray(model.lengths)
    k = model.num_tubes
    alpha = rng.uniform(-np.pi, np.pi, (n, k))
    beta = np.zeros((n, k))
    for j in range(n):
        b = [0.0] * k
        b[k - 1] = rng.uniform(-L[k - 1], 0.0)
        for i in range(k - 2, -1, -1):
            lo = max(b[i + 1] + L[i + 1] - L[i], -L[i] + 1e-3)
            b[i] = rng.uniform(lo, b[i + 1])
        beta[j] = b
    return np.concatenate([alpha, beta], axis=1)


def _models():
    from ctr_jax.robot_files import load_robot

    loaded = load_robot(ROBOT)
    return loaded.free_space(), loaded


def accuracy(steps, num=20):
    import jax
    import numpy as np

    from ctr_jax import FixedStep, Load, solve

    free, loaded = _models()
    qs = random_actuations(loaded, num, seed=1)
    load = Load(tip_force=(0.0, 0.0, -0.4))
    out = {}
    for name, model, ld in (("free", free, Load()), ("loaded", loaded, load)):
        ref_fn = jax.jit(jax.vmap(lambda q: solve(model, q, ld,
                                                   integrator=FixedStep(steps_per_segment=256))))
        ref = ref_fn(qs)
        errs = {}
        for n in steps:
            fn = jax.jit(jax.vmap(lambda q, g: solve(model, q, ld, guess=g,
                                                      integrator=FixedStep(steps_per_segment=n))))
            sol = fn(qs, ref.unknowns)
            ok = np.asarray(sol.converged & ref.converged)
            e = np.linalg.norm(np.asarray(sol.tip_position - ref.tip_position), axis=1)[ok]
            errs[n] = float(e.max()) if len(e) else float("nan")
        out[name] = errs
    return out


def _timeit(fn, *args, repeat=200):
    import jax

    t0 = time.perf_counter()
    jax.block_until_ready(fn(*args))
    compile_s = time.perf_counter() - t0
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t0)
    times.sort()
    return compile_s, times[len(times) // 2]


def warm_latency(steps):
    """Median (and 10th/90th percentile) latency of warm-started solves along a
    teleoperation-like path, with the full solution (`dense=True`) and with the tip
    only (`dense=False`)."""
    import equinox as eqx
    import jax
    import jax.numpy as jnp
    import numpy as np

    from ctr_jax import FixedStep, Load, solve

    free, loaded = _models()
    integ = FixedStep(steps_per_segment=steps)
    q0 = jnp.asarray(random_actuations(loaded, 1, seed=2)[0])
    dq = jnp.asarray(np.r_[np.full(3, 1e-3), np.full(3, 1e-5)])  # 0.06°, 10 µm
    load = Load(tip_force=(0.0, 0.0, -0.4))
    out = {}
    for name, model, ld in (("free", free, Load()), ("loaded", loaded, load)):
        for dense in (True, False):
            f = eqx.filter_jit(
                lambda q, g: solve(model, q, ld, guess=g, integrator=integ, dense=dense)
            )
            sol = f(q0, model.initial_guess(q0, ld))
            q = q0
            for _ in range(5):  # compile and settle
                q = q + dq
                sol = jax.block_until_ready(f(q, sol.unknowns))
            # Chain along a path: each solve starts from the previous one.
            times, conv, iters = [], 0, 0
            for _ in range(500):
                q = q + dq
                t0 = time.perf_counter()
                sol = f(q, sol.unknowns)
                jax.block_until_ready(sol)
                times.append(time.perf_counter() - t0)
                conv += bool(sol.converged)
                iters += int(sol.iterations)
            t = 1e6 * np.sort(times)
            key = f"{name}, {'full solution' if dense else 'tip only'}"
            out[key] = {"median_us": float(t[250]), "p10_us": float(t[50]),
                        "p90_us": float(t[450]), "converged": conv / 500,
                        "mean_iterations": iters / 500}
    return out


def batched(batch_sizes, steps, devices):
    import jax
    import jax.numpy as jnp
    import numpy as np
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    from ctr_jax import FixedStep, Load, solve

    free, loaded = _models()
    integ = FixedStep(steps_per_segment=steps)
    load = Load(tip_force=(0.0, 0.0, -0.4))
    mesh = Mesh(np.array(jax.devices()[:devices]), ("batch",))
    shard = NamedSharding(mesh, PartitionSpec("batch"))
    out = {}
    for name, model, ld in (("free", free, Load()), ("loaded", loaded, load)):
        fn = jax.jit(jax.vmap(lambda q: solve(model, q, ld, integrator=integ)))
        res = {}
        for n in batch_sizes:
            qs = jax.device_put(jnp.asarray(random_actuations(loaded, n, seed=3)), shard)
            t0 = time.perf_counter()
            sol = jax.block_until_ready(fn(qs))
            first = time.perf_counter() - t0
            t0 = time.perf_counter()
            sol = jax.block_until_ready(fn(qs))
            run = time.perf_counter() - t0
            res[n] = {"solves_per_s": n / run, "first_call_s": first, "run_s": run,
                      "converged": float(jnp.mean(sol.converged))}
        out[name] = res
    return out


def robustness(num, steps, chunk=500):
    """Cold solves (default guess, default Newton with continuation) of `num` uniformly
    random admissible actuations: the fraction converged, and that failures are
    flagged (NaN shapes), for the free-space and the loaded model without load."""
    import jax
    import numpy as np

    from ctr_jax import FixedStep, solve

    free, loaded = _models()
    integ = FixedStep(steps_per_segment=steps)
    qs = random_actuations(loaded, num, seed=0)
    out = {}
    for name, model in (("free", free), ("loaded", loaded)):
        fn = jax.jit(jax.vmap(lambda q: solve(model, q, integrator=integ, dense=False)))
        ok, its, flagged = [], [], []
        t0 = time.perf_counter()
        for i in range(0, num, chunk):
            sol = fn(qs[i : i + chunk])
            c = np.asarray(sol.converged)
            ok.append(c)
            its.append(np.asarray(sol.iterations))
            flagged.append(np.all(np.isnan(np.asarray(sol.tip_position))[~c]))
        ok, its = np.concatenate(ok), np.concatenate(its)
        out[name] = {"samples": num, "converged": float(ok.mean()),
                     "failures": int((~ok).sum()), "failures_flagged": bool(all(flagged)),
                     "mean_iterations": float(its.mean()), "max_iterations": int(its.max()),
                     "wall_s": time.perf_counter() - t0}
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--batch", type=int, nargs="+", default=[1000, 10000])
    ap.add_argument("--steps", type=int, default=16)
    ap.add_argument("--devices", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--only", choices=["accuracy", "warm", "batched", "robustness"],
                    default=None)
    ap.add_argument("--robustness-samples", type=int, default=4000)
    ap.add_argument("--json", action="store_true", help="(internal) print JSON only")
    ap.add_argument("--pin", action="store_true",
                    help="(internal) run on one CPU core (the latency measurement)")
    args = ap.parse_args()
    if args.pin:
        # Before JAX starts its threads, so that they all inherit the affinity.
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    _setup()
    if args.pin:
        print(json.dumps(warm_latency(args.steps)))
        return
    if args.json:  # the subprocess for one device count
        print(json.dumps(batched(args.batch, args.steps, args.devices[0])))
        return
    if args.only in (None, "accuracy"):
        acc = accuracy([8, 16, 32])
        print("max tip error vs 256 steps/segment (m):", json.dumps(acc))
    if args.only in (None, "warm"):
        # Single solves are a few hundred microseconds of work; on two cores the hand-off
        # between Python's thread and XLA's worker thread on the other core can cost as
        # much again (a waking core). A real-time loop pins its process to one core, as
        # this measurement does in a subprocess; the unpinned figures are shown too.
        r = subprocess.run([sys.executable, __file__, "--pin", "--steps", str(args.steps)],
                           capture_output=True, text=True, check=True)
        pinned = json.loads(r.stdout.strip().splitlines()[-1])
        unpinned = warm_latency(args.steps)
        print(f"warm chained solves, {args.steps} RK4 steps per segment (microseconds)")
        print(f"  {'case':30s} {'pinned median':>14s} {'p10':>6s} {'p90':>6s} "
              f"{'unpinned median':>16s} {'iterations':>10s}")
        for k, v in pinned.items():
            print(f"  {k:30s} {v['median_us']:14.0f} {v['p10_us']:6.0f} {v['p90_us']:6.0f} "
                  f"{unpinned[k]['median_us']:16.0f} {v['mean_iterations']:10.2f}")
    if args.only in (None, "robustness"):
        print("cold random solves:", json.dumps(robustness(args.robustness_samples,
                                                            args.steps)))
    if args.only in (None, "batched"):
        for d in args.devices:
            env = dict(os.environ)
            env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") +
                                f" --xla_force_host_platform_device_count={d}").strip()
            r = subprocess.run(
                [sys.executable, __file__, "--json", "--devices", str(d), "--steps",
                 str(args.steps), "--batch", *map(str, args.batch)],
                env=env, capture_output=True, text=True, check=True,
            )
            print(f"{d} host device(s), cold batched:", r.stdout.strip().splitlines()[-1])


if __name__ == "__main__":
    main()
