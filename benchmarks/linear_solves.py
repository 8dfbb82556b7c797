"""The shooting solvers' linear solves: lineax (the library's) against jax.scipy.

    python benchmarks/linear_solves.py [--robots table5_1,tendon_prototype,cantilever]
                                       [--calls 200] [--json benchmarks/results/linear_solves.json]

The shooting Newton step ([`ctr_jax.Newton`][]) factorises its Jacobian once and solves
with it twice (the Newton direction and the chord correction); the implicit derivatives
and [`ctr_jax.PropagatedNewton`][] solve once. The library does these solves through
lineax (`ctr_jax._core.shooting.factorise`, `solve_factored`, `linear_solve`). This
benchmark runs each robot twice, each time in a fresh process: once as shipped and once
with those three functions replaced by direct `jax.scipy.linalg.lu_factor`/`lu_solve`
calls (what the core did before), and reports for each

- the compile time of the first `solve` and of the first `jacobians` (µs→s, warm-up
  apart);
- the median warm `solve` (warm-started from the last solution, `check=False`,
  dense=False) along a slow actuation path, and the median warm `solve` + `jacobians`,
  each over `--calls` calls with `block_until_ready`;

and the ratio lineax / jax.scipy from the same run.
"""

import argparse
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

_CHILD = r"""
import json, sys, time
import jax
jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp
import numpy as np
import ctr_jax as ctr
from ctr_jax._core import shooting

robot, variant, calls = sys.argv[1], sys.argv[2], int(sys.argv[3])
if variant == "jax.scipy":
    def factorise(matrix):
        return jax.scipy.linalg.lu_factor(matrix)
    def solve_factored(factors, b):
        return jax.scipy.linalg.lu_solve(factors, b)
    def linear_solve(matrix, b):
        return jnp.linalg.solve(matrix, b)
    for mod in (shooting, __import__("ctr_jax._core.sensitivity", fromlist=["x"])):
        for name, fn in (("factorise", factorise), ("solve_factored", solve_factored),
                         ("linear_solve", linear_solve)):
            if hasattr(mod, name):
                setattr(mod, name, fn)

model = ctr.load_robot(robot)
q0 = model.default_actuation()
rng = np.random.default_rng(0)
q1 = np.asarray(model.default_actuation())
try:
    lo, hi = model.actuation_bounds() if model.num_actuators else (q1, q1)
except NotImplementedError:  # e.g. tensions without an upper bound: up to 2 (N)
    lo, hi = q1, q1 + 2.0
lo, hi = np.asarray(lo), np.asarray(hi)
step = (hi - lo) * rng.uniform(0.1, 0.3, size=q1.shape)
while not bool(model.is_admissible(jnp.asarray(q1 + step))):
    step = 0.5 * step  # a move the actuation constraints allow
path = [jnp.asarray(q1 + step * k / calls) for k in range(calls + 1)]
for q in path:
    model.check_actuation(q)

t = time.perf_counter()
sol = ctr.solve(model, path[0], dense=False)
jax.block_until_ready(sol)
compile_solve = time.perf_counter() - t
assert bool(sol.converged), sol.message
t = time.perf_counter()
jac = ctr.jacobians(model, path[0], guess=sol.unknowns)
jax.block_until_ready(jac)
compile_jac = time.perf_counter() - t

def run(fn):
    g, ts = sol.unknowns, []
    for q in path[1:]:
        t = time.perf_counter()
        out = fn(q, g)
        jax.block_until_ready(out)
        ts.append(time.perf_counter() - t)
        assert bool(out.converged)
        g = out.unknowns
    return float(np.median(ts))

warm_solve = run(lambda q, g: ctr.solve(model, q, guess=g, dense=False, check=False))
warm_jac = run(lambda q, g: ctr.jacobians(model, q, guess=g))
tip = np.asarray(ctr.solve(model, path[-1], check=False).tip_position)
print(json.dumps(dict(compile_solve_s=compile_solve, compile_jacobians_s=compile_jac,
                      warm_solve_us=warm_solve * 1e6, warm_jacobians_us=warm_jac * 1e6,
                      tip=tip.tolist())))
"""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", default="table5_1,tendon_prototype,cantilever")
    ap.add_argument("--calls", type=int, default=200)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    results = {}
    for robot in args.robots.split(","):
        results[robot] = {}
        # Alternate the order so that neither variant always runs on a cold machine.
        for variant in ("lineax", "jax.scipy", "lineax", "jax.scipy"):
            out = subprocess.run(
                [sys.executable, "-c", _CHILD, robot, variant, str(args.calls)],
                capture_output=True, text=True, cwd=ROOT, check=False,
            )
            if out.returncode:
                sys.exit(f"{robot} ({variant}) failed:\n{out.stderr[-3000:]}")
            r = json.loads(out.stdout.strip().splitlines()[-1])
            results[robot].setdefault(variant, []).append(r)
    print(f"{'robot':18s} {'variant':10s} {'compile solve':>14s} {'compile jac':>12s} "
          f"{'warm solve':>11s} {'solve+jac':>10s}")
    summary = {}
    for robot, by in results.items():
        best = {}
        for variant, runs in by.items():
            b = {k: min(r[k] for r in runs) for k in runs[0] if k != "tip"}
            best[variant] = b
            print(f"{robot:18s} {variant:10s} {b['compile_solve_s']:13.2f}s "
                  f"{b['compile_jacobians_s']:11.2f}s {b['warm_solve_us']:9.0f}µs "
                  f"{b['warm_jacobians_us']:8.0f}µs")
        tips = [r["tip"] for runs in by.values() for r in runs]
        diff = max(abs(a - b) for t in tips for a, b in zip(t, tips[0]))
        ratio = {k: best["lineax"][k] / best["jax.scipy"][k] for k in best["lineax"]}
        print(f"{robot:18s} {'ratio':10s} {ratio['compile_solve_s']:14.2f} "
              f"{ratio['compile_jacobians_s']:12.2f} {ratio['warm_solve_us']:11.2f} "
              f"{ratio['warm_jacobians_us']:10.2f}   (tips differ by {diff:.1e} m)")
        summary[robot] = dict(best=best, ratio_lineax_over_scipy=ratio, tip_difference_m=diff)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(summary, indent=2))


if __name__ == "__main__":
    main()
