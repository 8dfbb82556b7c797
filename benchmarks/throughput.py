"""Throughput of every model, in one run: the benchmark that tells the speed story.

    python benchmarks/throughput.py [--samples 2000] [--models ctr_loaded tendon ...]
                                    [--json benchmarks/results/throughput.json]

Per model (the demo rod, the Table 5.1 robot under the free-space model, the loaded
model without load and with a 0.4 N tip force, the tendon prototype of 4.4.1 under the
coupled and the point-moment model), with the model's default integrator:

- `batched_per_s_1dev`, `batched_per_s_2dev`: cold random admissible actuations
  (`workspace.draw_actuations`, seed 0) solved by `ctr_jax.solve_batch`, samples/s on
  one and on two host devices (`XLA_FLAGS=--xla_force_host_platform_device_count=2`,
  a subprocess each); `compile_s`: first call minus a compiled call of the same size;
  `converged`: fraction converged.
- `warm_chain_per_s`: `ctr_jax.realtime_solver(jacobians=False)` chained along a path
  through actuation space (each solve warm-started from the last solution and its
  shooting Jacobian), pinned to one core.
- `warm_solve_J_C_us`: `realtime_solver` with J and C on the same path, median µs per
  call, pinned; `realtime_compile_s`.
- `max_tip_error_m`: largest tip distance, over up to 200 converged samples, from the
  same root re-solved with 4× the steps per segment (the integration error of the
  default settings).
- `scipy_per_s`, `ratio_to_scipy` (loaded concentric models): the NumPy/SciPy loop of
  `benchmarks/_scipy_ctr.py` (`solve_ivp` RK45 at rtol 1e-8 + MINPACK `root`) on 10
  samples of the same actuations.

Writes a JSON file (after each model, merged with the models already in it) and a bar
chart beside it. Timings on these 2-core machines are
noisy (±10 % batched, ±30 % single calls); compare figures from one run.
"""

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
MODELS = ("rod", "ctr_free", "ctr_loaded", "ctr_loaded_0.4N", "tendon", "tendon_point_moment")


def build(name):
    import ctr_jax
    from ctr_jax import Load

    if name == "rod":
        from ctr_jax._workspace_demo import demo_robot

        model, load, _, _ = demo_robot()
        return model, load
    if name.startswith("ctr"):
        model = ctr_jax.load_robot("table5_1")
        if name == "ctr_free":
            return model.free_space(), Load()
        if name == "ctr_loaded_0.4N":
            return model, Load(tip_force=(0.4, 0.0, 0.0))
        return model, Load()
    model = ctr_jax.load_robot("tendon_prototype")
    if name == "tendon_point_moment":
        model = model.with_tendon_model("point_moment")
    return model, Load()


TENDON_MAX_TENSION = 5.0  # N: tensions drawn in [0, this] for a model without bounds


def draw(model, samples, seed):
    """Random admissible actuations: `workspace.draw_actuations` where the model
    declares actuation bounds; else (tendon robots) tensions uniform in
    [0, TENDON_MAX_TENSION] N."""
    import numpy as np

    from ctr_jax import workspace

    try:
        model.actuation_bounds()
    except NotImplementedError:
        rng = np.random.default_rng(seed)
        return rng.uniform(0.0, TENDON_MAX_TENSION, size=(samples, model.num_actuators))
    return np.asarray(workspace.draw_actuations(model, samples, scheme="random", seed=seed))


def _integrator(model):
    from ctr_jax._core.solve import DEFAULT_INTEGRATOR

    default = getattr(model, "default_integrator", None)
    return default() if callable(default) else DEFAULT_INTEGRATOR


def batched(name, samples):
    import jax
    import numpy as np

    import ctr_jax

    model, load = build(name)
    integrator = _integrator(model)
    q = draw(model, samples, 0)
    t0 = time.perf_counter()
    ctr_jax.solve_batch(model, q, load, integrator=integrator)
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    sol = ctr_jax.solve_batch(model, q, load, integrator=integrator)
    run = time.perf_counter() - t0
    return {
        "devices": len(jax.devices()),
        "samples": samples,
        "per_s": samples / run,
        "seconds": run,
        "compile_s": max(first - run, 0.0),
        "converged": float(np.mean(sol.converged)),
        "mean_iterations": float(np.mean(sol.iterations)),
        "phases": np.bincount(sol.phase + 1, minlength=4).tolist(),
    }, (model, load, integrator, q, sol)


def single(name, model, load, integrator, q, sol):
    import diffrax  # noqa: F401  (imported by ctr_jax anyway)
    import jax
    import jax.numpy as jnp
    import numpy as np

    import ctr_jax
    from ctr_jax import FixedStep

    out = {}
    # Accuracy of the default integrator: the same roots with 4x the steps.
    ok = np.flatnonzero(sol.converged)[:200]
    steps = getattr(integrator, "steps_per_segment", None)
    if steps is not None and ok.size:
        fine = FixedStep(solver=integrator.solver, steps_per_segment=4 * steps)
        ref = ctr_jax.solve_batch(model, q[ok], load, guess=sol.unknowns[ok], integrator=fine,
                                  neighbours=False)
        both = ref.converged
        err = np.linalg.norm(ref.tip_position[both] - sol.tip_position[ok][both], axis=1)
        out["max_tip_error_m"] = float(err.max()) if err.size else None
        out["steps_per_segment"] = steps
    # Real-time entry point, pinned to one core, along a path through actuation space.
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    # A straight path between two random admissible actuations (admissible sets are
    # convex), 400 calls.
    ends = draw(model, 2, 1)
    path = ends[0] + np.linspace(0.0, 1.0, 400)[:, None] * (ends[1] - ends[0])
    wrench = jnp.asarray(load.tip_wrench)
    start = ctr_jax.solve(model, path[0], load, integrator=integrator, dense=False)
    for label, jac in (("warm_chain", False), ("warm_solve_J_C", True)):
        step = ctr_jax.realtime_solver(model, load, integrator=integrator, jacobians=jac)
        t0 = time.perf_counter()
        res = jax.block_until_ready(step(path[0], wrench, jnp.array(start.unknowns)))
        # The second call compiles the quasi-Newton variant (with a shooting Jacobian).
        res = jax.block_until_ready(step(path[0], wrench, res.unknowns, res.newton_jacobian))
        compile_s = time.perf_counter() - t0
        times, conv, its = [], 0, []
        for qk in path:
            t0 = time.perf_counter()
            res = step(qk, wrench, res.unknowns, res.newton_jacobian)
            jax.block_until_ready(res.unknowns)
            times.append(time.perf_counter() - t0)
            conv += bool(res.converged)
            its.append(int(res.iterations))
        times = np.asarray(times[10:])
        if jac:
            out["warm_solve_J_C_us"] = float(np.median(times) * 1e6)
            out["realtime_compile_s"] = compile_s
        else:
            out["warm_chain_per_s"] = float(1.0 / np.mean(times))
            out["warm_chain_us_median"] = float(np.median(times) * 1e6)
        out[f"{label}_converged"] = conv / len(path)
        out[f"{label}_mean_iterations"] = float(np.mean(its))
    if name.startswith("ctr_loaded"):
        sys.path.insert(0, str(HERE))
        from workspace import scipy_ctr

        solver = scipy_ctr(model).solver(rtol=1e-8, atol=1e-10, method="RK45",
                                         tip_force=np.asarray(load.tip_force),
                                         tip_moment=np.asarray(load.tip_moment))
        t0 = time.perf_counter()
        for qk in q[:10]:
            solver(qk)
        out["scipy_per_s"] = 10 / (time.perf_counter() - t0)
    return out


def worker(args):
    import jax

    jax.config.update("jax_enable_x64", True)
    result, ctx = batched(args.model, args.samples)
    if args.single:
        result.update(single(args.model, *ctx))
    print("RESULT " + json.dumps(result), flush=True)


def _run_worker(model, samples, devices, single):
    env = dict(os.environ)
    env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") +
                        f" --xla_force_host_platform_device_count={devices}").strip()
    cmd = [sys.executable, __file__, "--worker", "--model", model, "--samples", str(samples)]
    if single:
        cmd.append("--single")
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True)
    for line in proc.stdout.splitlines():
        if line.startswith("RESULT "):
            return json.loads(line[7:])
    raise RuntimeError(f"worker {model} ({devices} devices) failed:\n{proc.stderr[-3000:]}")


def plot(results, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    names = list(results)
    fig, axes = plt.subplots(1, 3, figsize=(14, 4.2))
    x = np.arange(len(names))
    one = [results[n].get("batched_per_s_1dev", 0) for n in names]
    two = [results[n].get("batched_per_s_2dev", 0) for n in names]
    axes[0].bar(x - 0.2, one, 0.4, label="1 device")
    axes[0].bar(x + 0.2, two, 0.4, label="2 devices")
    axes[0].set_yscale("log")
    axes[0].set_title("cold random batched solves / s")
    axes[0].legend()
    axes[1].bar(x, [results[n].get("warm_solve_J_C_us", 0) for n in names], color="C2")
    axes[1].axhline(250, color="k", ls="--", lw=1, label="250 µs target")
    axes[1].set_title("warm solve + J + C, µs (one core)")
    axes[1].set_yscale("log")
    axes[1].legend()
    axes[2].bar(x, [results[n].get("compile_s", 0) for n in names], color="C3")
    axes[2].axhline(10, color="k", ls="--", lw=1, label="10 s target")
    axes[2].set_title("compile, s (batched solver)")
    axes[2].legend()
    for ax in axes:
        ax.set_xticks(x, names, rotation=30, ha="right")
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--models", nargs="+", choices=MODELS, default=list(MODELS))
    p.add_argument("--samples", type=int, default=2000)
    p.add_argument("--json", default=str(HERE / "results" / "throughput.json"))
    p.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--single", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--model", help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.worker:
        return worker(args)
    results = {}
    for name in args.models:
        r1 = _run_worker(name, args.samples, 1, single=True)
        r2 = _run_worker(name, args.samples, 2, single=False)
        res = {k: v for k, v in r1.items() if k not in ("per_s", "seconds", "devices")}
        res["batched_per_s_1dev"] = r1["per_s"]
        res["batched_per_s_2dev"] = r2["per_s"]
        res["two_device_speedup"] = r2["per_s"] / r1["per_s"]
        res["converged_2dev"] = r2["converged"]
        if "scipy_per_s" in res:
            res["ratio_to_scipy"] = res["batched_per_s_2dev"] / res["scipy_per_s"]
        results[name] = res
        print(f"{name}: " + ", ".join(
            f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}" for k, v in res.items()),
            flush=True)
        # Written after every model, merged into the models already in the file (runs
        # of some models update their entries only).
        out = Path(args.json)
        out.parent.mkdir(parents=True, exist_ok=True)
        merged = json.loads(out.read_text()) if out.exists() else {}
        merged.update(results)
        out.write_text(json.dumps(merged, indent=2) + "\n")
    results = json.loads(Path(args.json).read_text())
    plot(results, Path(args.json).with_suffix(".png"))
    print(f"wrote {args.json} and {Path(args.json).with_suffix('.png')}")


if __name__ == "__main__":
    sys.exit(main())
