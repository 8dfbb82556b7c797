"""Cantilever rod benchmark: compile time, warm single-solve latency, vmapped throughput.

    python benchmarks/rod.py [--batches 1 100 1000 10000] [--json out.json]

Robot: robots/cantilever.toml (0.5 m, 2 mm steel, Kirchhoff), tip force in the x–z
plane with PL²/EI up to 2 (large deflection), default integrator (16 RK4 steps per
segment; tip error ~1e-7 L against the elastica at PL²/EI = 2).
"""

import argparse
import json
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import ctr_jax as cj  # noqa: E402


def timeit(fn, *args, repeat=20):
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batches", type=int, nargs="+", default=[1, 100, 1000, 10000])
    parser.add_argument("--json", default=None)
    args = parser.parse_args()

    rod = cj.io.load_robot("robots/cantilever.toml")
    EI = float(rod.bending_torsion_stiffness[0])
    P_max = 2.0 * EI / 0.5**2

    single = jax.jit(lambda F, guess: cj.solve(rod, load=cj.Load(tip_force=F), guess=guess))
    F0 = jnp.array([0.5 * P_max, 0.0, 0.1 * P_max])
    cold_guess = jnp.zeros(6)
    t0 = time.perf_counter()
    sol = jax.block_until_ready(single(F0, cold_guess))
    compile_single = time.perf_counter() - t0
    cold = timeit(single, F0, cold_guess)
    # Warm: the neighbouring configuration's solution as the guess (as in control).
    warm_guess = single(F0 * 0.99, cold_guess).unknowns
    warm = timeit(single, F0, warm_guess, repeat=200)
    rows = [("single solve, cold (zero guess)", cold * 1e6, int(sol.iterations)),
            ("single solve, warm (1% step)", warm * 1e6,
             int(single(F0, warm_guess).iterations))]

    batched = jax.jit(jax.vmap(lambda F: cj.solve(rod, load=cj.Load(tip_force=F))))
    rng = np.random.default_rng(0)
    through = []
    for n in args.batches:
        F = jnp.asarray(np.stack([rng.uniform(0, P_max, n), rng.uniform(-0.3, 0.3, n) * P_max,
                                  rng.uniform(-0.3, 0.3, n) * P_max], 1))
        t0 = time.perf_counter()
        out = jax.block_until_ready(batched(F))
        compile_batch = time.perf_counter() - t0
        t = timeit(batched, F, repeat=3 if n >= 1000 else 10)
        through.append({"batch": n, "compile_s": compile_batch, "run_s": t,
                        "solves_per_s": n / t, "converged": int(out.converged.sum())})

    print(f"jax {jax.__version__}, devices: {jax.devices()}, float64")
    print(f"compile (single solve): {compile_single:.2f} s")
    print(f"{'case':38s} {'time (us)':>10s} {'iterations':>10s}")
    for name, us, it in rows:
        print(f"{name:38s} {us:10.1f} {it:10d}")
    print(f"\n{'batch':>7s} {'compile (s)':>12s} {'run (s)':>10s} {'solves/s':>10s} "
          f"{'converged':>10s}")
    for r in through:
        print(f"{r['batch']:7d} {r['compile_s']:12.2f} {r['run_s']:10.4f} "
              f"{r['solves_per_s']:10.0f} {r['converged']:>10d}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"compile_single_s": compile_single, "single": rows,
                       "batched": through}, f, indent=2)


if __name__ == "__main__":
    main()
