"""The dissertation's Table 5.2: Jacobian and compliance matrices four ways, timed.

At 100 evenly spread configuration-space points (a Halton sequence), for each method
(BVP finite differences, IVP finite differences, derivative propagation, forward-mode
autodiff) and for integrators of different order at a mean step of 0.01 m, the time to
compute $J^s$ and $C^s$ at the tip of an already solved configuration, and the same with
the (shared) shooting solve added; ratios to derivative propagation measured in the same
run. Also: single-call latency of solve + J + C with a warm start, batched throughput,
and shooting with $B_u$ from derivative propagation against the default Newton.

The robot: the Table 5.1 three-tube robot under the loaded model with a 0.4 N tip force
(−y, base frame) when `ctr_jax.models.concentric` and `robots/table5_1.toml` are
available; otherwise a Kirchhoff rod with varying tip loads (the output says which).
Compile time is reported apart from run time.

    python benchmarks/jacobians.py                     # ~15 minutes on 2 cores
    python benchmarks/jacobians.py --points 20 --integrators rk4
    python benchmarks/jacobians.py --out results/      # JSON + PNG there
    python benchmarks/jacobians.py --pin               # one core (latency as deployed)
"""

import argparse
import importlib
import json
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def halton(n, dim):
    """The first `n` points of the Halton sequence in $[0, 1]^{dim}$ (skipping 0)."""
    primes = [2, 3, 5, 7, 11, 13, 17, 19, 23, 29][:dim]
    out = np.empty((n, dim))
    for j, b in enumerate(primes):
        for i in range(n):
            f, r, k = 1.0, 0.0, i + 1
            while k > 0:
                f /= b
                r += f * (k % b)
                k //= b
            out[i, j] = r
    return out


def build(points):
    """(model, description, actuations (points, n_q), loads (list of Load))."""
    import jax.numpy as jnp

    from ctr_jax import Load
    from ctr_jax.models.rod import Rod

    table = ROOT / "robots" / "table5_1.toml"
    try:
        import ctr_jax.models.concentric  # noqa: F401
        from ctr_jax.robot_files import load_robot

        have_ctr = table.exists()
    except ImportError:
        have_ctr = False
    if have_ctr:
        model = load_robot(table)
        if hasattr(type(model), "loaded") and not type(model).__name__.startswith("Loaded"):
            model = model.loaded()
        unit = halton(points, 6)
        alpha = np.pi * (unit[:, :3] - 0.5)  # ±90°
        b3 = -0.08 * unit[:, 5]
        b2 = b3 - 0.08 * unit[:, 4]
        b1 = b2 - 0.08 * unit[:, 3]
        q = np.concatenate([alpha, np.stack([b1, b2, b3], axis=1)], axis=1)
        for qi in q:
            model.check_actuation(qi)
        load = Load(tip_force=(0.0, -0.4, 0.0))
        desc = (
            f"Table 5.1 robot, {type(model).__name__}, tip force 0.4 N along -y; "
            "alpha in ±90°, beta_i spread over 8 cm steps (Halton)"
        )
        return model, desc, jnp.asarray(q), [load] * points
    model = Rod.from_material(0.5, 2e-3, 200e9, shear_modulus=80e9)
    unit = halton(points, 3)
    forces = 0.5 * (unit - 0.5)
    loads = [Load(tip_force=f) for f in forces]
    desc = (
        "FALLBACK: Kirchhoff rod 0.5 m, 2 mm steel (no concentric-tube model found); "
        "100 tip forces in ±0.25 N (Halton). No actuators: compliance only."
    )
    return model, desc, jnp.zeros((points, 0)), loads


def midpoint_solver():
    """The explicit midpoint rule (order 2) as a lean diffrax solver, written out like
    the core's RK4 (diffrax's stock Runge–Kutta solvers are not forward-mode
    differentiable, which the core's Newton needs)."""
    import diffrax

    class Midpoint(diffrax.AbstractSolver):
        term_structure = diffrax.AbstractTerm
        interpolation_cls = diffrax.LocalLinearInterpolation

        def order(self, terms):
            return 2

        def init(self, terms, t0, t1, y0, args):
            return None

        def step(self, terms, t0, t1, y0, args, solver_state, made_jump):
            h = t1 - t0
            k1 = terms.vf(t0, y0, args)
            k2 = terms.vf(t0 + 0.5 * h, y0 + (0.5 * h) * k1, args)
            y1 = y0 + h * k2
            return y1, None, dict(y0=y0, y1=y1), None, diffrax.RESULTS.successful

        def func(self, terms, t0, y0, args):
            return terms.vf(t0, y0, args)

    return Midpoint()


def time_it(fn, repeat=1):
    import jax

    t = time.perf_counter()
    for _ in range(repeat):
        out = fn()
    jax.block_until_ready(out)
    return (time.perf_counter() - t) / repeat, out


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--points", type=int, default=100)
    parser.add_argument("--integrators", default="rk4,midpoint", help="comma list of rk4, midpoint")
    parser.add_argument(
        "--variants",
        default="bvp_fd,bvp_fd_seq,ivp_fd,ivp_fd_seq,propagation,autodiff",
        help="methods to time (propagation is always included)",
    )
    parser.add_argument(
        "--no-extras",
        action="store_true",
        help="skip latency, shooting and batched throughput",
    )
    parser.add_argument("--step", type=float, default=0.01, help="mean step (m)")
    parser.add_argument("--out", default=str(ROOT / "benchmarks" / "results"))
    parser.add_argument("--latency-calls", type=int, default=200)
    parser.add_argument(
        "--pin",
        action="store_true",
        help="run on one CPU core: single calls of a few hundred microseconds otherwise "
        "pay for waking XLA's worker thread on the other core",
    )
    args = parser.parse_args()
    if args.pin:  # before JAX starts its threads, so that they inherit it
        import os

        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})

    import jax
    import jax.numpy as jnp

    jax.config.update("jax_enable_x64", True)
    import equinox as eqx

    import ctr_jax as ctr
    jac = importlib.import_module("ctr_jax._jacobians")

    model, desc, Q, loads = build(args.points)
    print(desc)
    q0, load0 = Q[0], loads[0]
    K = model.num_segments(load0)
    arc = float(model.breakpoints(q0, load0)[-1])
    steps = max(1, round(arc / (K * args.step)))
    print(
        f"{K} segments, arc length {arc:.3f} m: {steps} steps per segment "
        f"(mean step {arc / (K * steps) * 1e3:.1f} mm)"
    )
    solvers = {
        "rk4": ("RK4 (order 4)", ctr.RK4()),
        "midpoint": ("Midpoint (order 2)", midpoint_solver()),
    }
    newton = ctr.Newton()
    # name -> (method, finite-difference scheme); "seq": perturbed problems one after
    # the other (lax.map) as in a plain loop, otherwise one vmap batch.
    variants = {
        "bvp_fd": ctr.BVPFiniteDifference(),
        "bvp_fd_seq": ctr.BVPFiniteDifference(batched=False),
        "ivp_fd": ctr.IVPFiniteDifference(),
        "ivp_fd_seq": ctr.IVPFiniteDifference(batched=False),
        "propagation": ctr.Propagation(),
        "autodiff": ctr.ForwardAutodiff(),
    }
    chosen = set(args.variants.split(",")) | {"propagation"}
    methods = tuple(m for m in variants if m in chosen)
    report = {
        "robot": desc,
        "points": args.points,
        "steps_per_segment": steps,
        "segments": K,
        "device": str(jax.devices()[0]),
        "integrators": {},
    }
    for key in args.integrators.split(","):
        label, solver = solvers[key]
        integrator = ctr.FixedStep(solver=solver, steps_per_segment=steps)
        print(f"\n=== {label} ===")
        entry = {"label": label}
        # Solve every point (shared by all methods), cold guess, continuation allowed.
        solve_stage = jac._solve_stage
        t0 = time.perf_counter()
        first = solve_stage(
            model, q0, load0, model.initial_guess(q0, load0), integrator, newton
        )
        jax.block_until_ready(first)
        entry["compile_solve_s"] = time.perf_counter() - t0
        solved, t_solve = [], 0.0
        for qi, ld in zip(Q, loads):
            dt, sv = time_it(
                lambda: solve_stage(
                    model,
                    qi,
                    ld,
                    model.initial_guess(qi, ld),
                    integrator,
                    newton,
                )
            )
            t_solve += dt
            solved.append(sv)
        ok = np.array([bool(s.converged) for s in solved])
        entry["converged"] = int(ok.sum())
        entry["timed_points"] = int(ok.sum())
        entry["solve_total_s"] = t_solve
        print(f"cold solves: {ok.sum()}/{len(ok)} converged, {t_solve:.3f} s in all")
        times, compiles, results, runs = {}, {}, {}, {}
        for name in methods:
            # The benchmark's own Newton settings for every method (not the tighter
            # tolerance `jacobians` gives BVP finite differences): the same solves.
            method = variants[name].prepared(newton, Q.dtype)[0]

            def run(i, method=method):
                return jac._derivative_stage(
                    model, Q[i], loads[i], solved[i], integrator, newton, method, False
                )

            t0 = time.perf_counter()
            jax.block_until_ready(run(0))
            compiles[name] = time.perf_counter() - t0
            runs[name] = run
            times[name], results[name] = [], {}
            print(f"{name:12s} compiled in {compiles[name]:.1f} s")
        # Only converged configurations (a failed base solve says nothing about the
        # cost of a Jacobian; BVP-FD would spend its iteration budget there). The
        # methods take turns at every point, so load from other processes on a
        # shared machine falls on all of them alike.
        for i in np.flatnonzero(ok):
            for name in methods:
                dt, out = time_it(lambda i=i, name=name: runs[name](i))
                times[name].append(dt)
                results[name][i] = out
        per_call = {m: float(np.median(times[m])) for m in methods}
        times = {m: float(np.sum(times[m])) for m in methods}
        for name in methods:
            print(
                f"{name:12s} {times[name]:8.4f} s in all, median "
                f"{per_call[name] * 1e6:8.0f} µs per configuration"
            )
        entry["median_per_configuration_s"] = per_call
        # Agreement with derivative propagation (converged points).
        agree = {}
        for method in methods:
            errs = []
            for i in np.flatnonzero(ok):
                a, b = results[method][i], results["propagation"][i]
                for name in ("spatial_jacobian", "spatial_compliance"):
                    x, y = np.asarray(getattr(a, name)), np.asarray(getattr(b, name))
                    if y.size:
                        errs.append(np.max(np.abs(x - y)) / np.max(np.abs(y)))
            agree[method] = float(np.max(errs)) if errs else float("nan")
        dp = times["propagation"]
        entry.update(
            derivative_times_s=times,
            compile_s=compiles,
            ratio_to_propagation={m: times[m] / dp for m in methods},
            ratio_with_solve={m: (times[m] + t_solve) / (dp + t_solve) for m in methods},
            max_relative_difference_to_propagation=agree,
        )
        # Warm single-call latency of solve + J + C along a slow actuation path.
        path = [] if args.no_extras else [solved[i] for i in np.flatnonzero(ok)[:1]]
        if path:
            i0 = int(np.flatnonzero(ok)[0])
            qa, ld = Q[i0], loads[i0]
            dq = (jnp.asarray(Q[min(i0 + 1, args.points - 1)]) - qa) * 1e-3
            guess = path[0].unknowns
            lat = {}
            solvers = {"default": ctr.Newton(), "propagation": ctr.PropagatedNewton()}
            for shooting, solver in solvers.items():
                jax.block_until_ready(
                    jac.jacobians(
                        model, qa, ld, guess=guess, integrator=integrator, newton=solver
                    )
                )
                ts, g = [], guess
                for k in range(args.latency_calls):
                    qk = qa + (k % 50) * dq
                    t = time.perf_counter()
                    r = jac.jacobians(
                        model, qk, ld, guess=g, integrator=integrator, newton=solver
                    )
                    jax.block_until_ready(r)
                    ts.append(time.perf_counter() - t)
                    g = r.unknowns
                lat[shooting] = {
                    "median_us": float(np.median(ts) * 1e6),
                    "p90_us": float(np.percentile(ts, 90) * 1e6),
                }
                print(
                    f"warm solve + J + C (shooting={shooting}): "
                    f"median {lat[shooting]['median_us']:.0f} µs, "
                    f"p90 {lat[shooting]['p90_us']:.0f} µs"
                )
            entry["warm_latency"] = lat
            # Shooting alone: default damped Newton vs Newton with propagated B_u.
            shoots = {}
            for name, solver in solvers.items():
                f = eqx.filter_jit(lambda m, q, ld, g, i, s: s.shoot(m, q, ld, g, i))
                cold = model.initial_guess(qa, ld)
                jax.block_until_ready(f(model, qa, ld, cold, integrator, solver))
                for start, g0 in (("warm", guess + 1e-3 * jnp.abs(guess)), ("cold", cold)):
                    ts = []
                    for _ in range(20):
                        t = time.perf_counter()
                        u, st = f(model, qa, ld, g0, integrator, solver)[:2]
                        jax.block_until_ready(u)
                        ts.append(time.perf_counter() - t)
                    shoots[f"{name}_{start}"] = {
                        "median_us": float(np.median(ts) * 1e6),
                        "iterations": int(st.iterations),
                        "converged": bool(st.converged),
                    }
            entry["shooting"] = shoots
            print("shooting:", json.dumps(shoots))
        if not args.no_extras:
            entry["batched"] = batched_throughput(
                model, Q, loads, solved, ok, integrator, newton, args.points
            )
        report["integrators"][key] = entry
        write(report, methods, Path(args.out))

    # The table.
    print(
        "\nTable 5.2 (this machine): J and C at the converged ones of "
        f"{args.points} configurations, seconds in all (ratio to derivative propagation)"
    )
    header = f"{'integrator':20s}" + "".join(f"{m:>22s}" for m in methods)
    print(header)
    for key, e in report["integrators"].items():
        row = f"{e['label']:20s}"
        for m in methods:
            row += f"{e['derivative_times_s'][m]:12.4f} ({e['ratio_to_propagation'][m]:5.2f}x)"
        print(row)
    print(
        "dissertation (MATLAB, RK4/5): BVP-FD 2.594 s, IVP-FD 0.457 s, DP 0.137 s "
        "(ratios 18.9, 3.3, 1)"
    )
    out_dir = write(report, methods, Path(args.out))
    print(f"wrote {out_dir / 'jacobians.json'} and {out_dir / 'jacobians.png'}")


def write(report, methods, out_dir):
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "jacobians.json").write_text(json.dumps(report, indent=2))
    plot(report, methods, out_dir / "jacobians.png")
    return out_dir


def batched_throughput(model, Q, loads, solved, ok, integrator, newton, points):
    """Solve + J + C for all points in one vmap, from cold guesses and from warm ones
    (each point's converged unknowns, slightly perturbed)."""
    import equinox as eqx
    import jax
    import jax.numpy as jnp

    jac = importlib.import_module("ctr_jax._jacobians")

    load_b = jax.tree.map(lambda *xs: jnp.stack(xs), *loads)

    @eqx.filter_jit
    def batched(Q, load_b, guesses):
        def one(qi, ld, g):
            sv = jac._solve_stage.__wrapped__(model, qi, ld, g, integrator, newton)
            return jac._derivative_stage.__wrapped__(
                model, qi, ld, sv, integrator, newton, jac.Propagation(), False
            )

        return jax.vmap(one)(Q, load_b, guesses)

    cold = jnp.stack([model.initial_guess(qi, ld) for qi, ld in zip(Q, loads)])
    # Warm: the converged points (repeated to keep the batch shape), each from its own
    # solution slightly perturbed.
    idx = np.flatnonzero(ok)
    sel = idx[np.arange(points) % len(idx)]
    warm = jnp.stack([solved[i].unknowns for i in sel]) * (1.0 + 1e-4)
    t0 = time.perf_counter()
    jax.block_until_ready(batched(Q, load_b, cold))
    out = {"compile_s": time.perf_counter() - t0}
    load_w = jax.tree.map(lambda x: x[sel], load_b)
    for name, args in (("cold", (Q, load_b, cold)), ("warm", (Q[sel], load_w, warm))):
        dt, res = time_it(lambda args=args: batched(*args), repeat=3)
        conv = int(np.asarray(res.converged).sum())
        out[name] = {"points": points, "seconds": dt, "per_second": points / dt}
        out[name]["converged"] = conv
        print(
            f"batched solve + J + C ({name} start, {points} points): "
            f"{points / dt:.0f} configurations/s, {conv} converged"
        )
    return out


def plot(report, methods, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = list(report["integrators"])
    width = 0.8 / len(methods)
    fig, ax = plt.subplots(figsize=(7, 4))
    for j, m in enumerate(methods):
        vals = [report["integrators"][k]["derivative_times_s"][m] for k in keys]
        xs = [i + (j - (len(methods) - 1) / 2) * width for i in range(len(keys))]
        ax.bar(xs, vals, width, label=m)
    ax.set_xticks(range(len(keys)), [report["integrators"][k]["label"] for k in keys])
    timed = max(e["timed_points"] for e in report["integrators"].values())
    ax.set_ylabel(f"seconds for {timed} converged configurations")
    ax.set_yscale("log")
    ax.set_title("Jacobian + compliance (Table 5.2)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)


if __name__ == "__main__":
    main()
