"""Tip accuracy against cost of fixed-step integrators on every built-in robot.

For each robot of `ctr_jax/robots/*.toml`, unloaded and under a typical load, over
random admissible actuations (`workspace.draw_actuations(..., scheme="random",
seed=0)`; a rod has none: N copies of its one configuration):

- the TRUE max tip error of `FixedStep` RK4 at every candidate step count of
  `ctr_jax.accuracy.choose_steps` (and 40, 96, 128 for the step-doubling partners), and
  of fixed-step `diffrax.Tsit5()` and `diffrax.Dopri8()` at a few step counts, against
  RK4 at 256 steps per segment (checked two ways: its own step-doubling estimate from
  128 steps, and its distance to Dopri8 at 16 steps). Counts are solved fine to coarse;
  below the first count with an error over 1 mm, coarser ones are not solved (but
  RK4 at 16 steps, the default, always is);
- the step-doubling (Richardson) estimate of `ctr_jax.accuracy` at every count whose
  double was solved, its ratio to the true error, and the count `choose_steps` would
  pick (the same rule, `accuracy.step_table`, on the same tips);
- the smallest step count of each method with max error ≤ 1 µm and ≤ 0.5 µm, and its
  cost per solve: a jitted, vmapped batch of N tip-only solves (`dense=False`),
  warm-started from the reference solution (a tracking loop: ~1 Newton iteration),
  timed after a warm-up call, `block_until_ready`, best of `--repeats` interleaved runs;
  with the number of slope evaluations per segment, which does not depend on the
  machine.

Cases: concentric robots unloaded and with 0.4 N at the tip (along base x; Table 3.1's
free-space model ignores loads, so it is run unloaded only); rods unloaded and at
P L²/EI = 10 (along base x); the tendon prototype with random tensions on all six
tendons (in `actuation_bounds`; 0–5 N each when the model declares none) and with one
random tendon at a time (the experiments of Table 4.2). A loaded case's cold solve
starts from the unloaded case's reference solution.

`--unrolled ROBOTS` adds Tsit5 and Dopri8 written out stage by stage like `ctr_jax.RK4`
(`UnrolledERK`, same tableaux): diffrax's generic Runge–Kutta step costs 3–4× more per
slope evaluation than the hand-written RK4, and this shows what hand-written
higher-order methods would cost.

Every step count of one method runs in one compiled program
(`ctr_jax.accuracy.TracedFixedStep`: the same solver steps as `FixedStep(solver, n)`
with `n` traced; same arithmetic and same speed), so the run time is mostly 3
compilations per model structure (RK4 with the default `Newton`, the others without
continuation: they start from the converged reference), each tens of seconds on a
2-core CPU and minutes for the tendon robot. Actuations whose cold solve (RK4, 32 steps)
or reference solve does not converge are left out (counted).

Run: `python benchmarks/accuracy.py [--samples 64] [--repeats 7] [--robots a,b]
[--unrolled a,b] [--cache DIR]` (`--cache`: a persistent XLA compilation cache, which
makes reruns fast; on the shared 2-core development machine, load average ≈ 6, the full
run with `--unrolled cantilever,table5_1,table5_3` took 11 min with a warm cache and
about 30 min from scratch, nearly all of it compiling). Writes
`benchmarks/results/accuracy.json`. Float64; timings are
from whatever device JAX picks and are noisy on a shared machine (the JSON records the
load average).
"""

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import diffrax  # noqa: E402
import equinox as eqx  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import ctr_jax  # noqa: E402
from ctr_jax import accuracy, workspace  # noqa: E402

RK4_STEPS = accuracy.DEFAULT_CANDIDATES
RK4_ALL = sorted(set(RK4_STEPS) | {2 * n for n in RK4_STEPS} | {128})
TSIT5_STEPS = (2, 3, 4, 6, 8, 12, 16)
DOPRI8_STEPS = (1, 2, 3, 4, 6, 8, 12, 16)
REF_STEPS = 256
COLD_STEPS = 32
TOLS = (1e-6, 5e-7)
STOP_ERROR = 1e-3  # m: coarser step counts than one this bad are not solved
NO_CONTINUATION = ctr_jax.Newton(continuation=False)


class UnrolledERK(diffrax.AbstractSolver):
    """An explicit Runge–Kutta method written out stage by stage with constant
    coefficients, like `ctr_jax.RK4` (no loop over stages), from a diffrax solver's
    Butcher tableau: what a hand-written Tsit5 or Dopri8 would cost (`--unrolled`)."""

    term_structure = diffrax.AbstractTerm
    interpolation_cls = diffrax.LocalLinearInterpolation
    c: tuple = eqx.field(static=True)
    a: tuple = eqx.field(static=True)
    b: tuple = eqx.field(static=True)
    ssal: bool = eqx.field(static=True)
    p: int = eqx.field(static=True)

    @classmethod
    def of(cls, solver):
        t = solver.tableau
        return cls(
            c=(0.0,) + tuple(float(x) for x in t.c),
            a=tuple(tuple(float(x) for x in row) for row in t.a_lower),
            b=tuple(float(x) for x in t.b_sol),
            ssal=bool(t.ssal and t.fsal),
            p=accuracy.solver_order(solver),
        )

    def order(self, terms):
        return self.p

    def init(self, terms, t0, t1, y0, args):
        return terms.vf(t0, y0, args) if self.ssal else None

    def step(self, terms, t0, t1, y0, args, solver_state, made_jump):
        del made_jump
        h = t1 - t0
        k = [solver_state if self.ssal else terms.vf(t0, y0, args)]
        z = y0
        for ci, row in zip(self.c[1:], self.a):
            z = y0 + h * sum(aij * kj for aij, kj in zip(row, k) if aij != 0.0)
            k.append(terms.vf(t0 + ci * h, z, args))
        if self.ssal:  # the last stage is the solution, its slope the next first stage
            y1, state = z, k[-1]
        else:
            y1, state = y0 + h * sum(bj * kj for bj, kj in zip(self.b, k) if bj != 0.0), None
        return y1, None, dict(y0=y0, y1=y1), state, diffrax.RESULTS.successful

    def func(self, terms, t0, y0, args):
        return terms.vf(t0, y0, args)


METHODS = {
    # name: (solver, step counts, Newton settings, slope evaluations per segment)
    "RK4": (ctr_jax.RK4(), RK4_ALL, ctr_jax.Newton(), lambda n: 4 * n),
    "Tsit5": (diffrax.Tsit5(), TSIT5_STEPS, NO_CONTINUATION, lambda n: 6 * n + 1),
    "Dopri8": (diffrax.Dopri8(), DOPRI8_STEPS, NO_CONTINUATION, lambda n: 13 * n + 1),
}
UNROLLED = {
    "Tsit5-unrolled": (
        UnrolledERK.of(diffrax.Tsit5()), TSIT5_STEPS, NO_CONTINUATION, lambda n: 6 * n + 1
    ),
    "Dopri8-unrolled": (
        UnrolledERK.of(diffrax.Dopri8()), DOPRI8_STEPS, NO_CONTINUATION, lambda n: 13 * n + 1
    ),
}
ROBOTS = (
    "cantilever",
    "precurved_rod",
    "table3_1",
    "table3_2",
    "table5_1",
    "table5_3",
    "tendon_prototype",
    "concentric_tendon",
)
CONCENTRIC_TIP_FORCE = 0.4  # N
TENDON_MAX_TENSION = 5.0  # N, when the model declares no bounds
ROD_LOAD_PARAMETER = 10.0  # P L^2 / EI


@eqx.filter_jit
def batch_solve(model, qs, load, integrator, guesses, newton):
    def one(q, guess):
        sol = ctr_jax.solve(
            model, q, load, guess=guess, integrator=integrator, newton=newton, dense=False
        )
        return sol.tip_position, sol.converged, sol.unknowns, sol.iterations

    return jax.vmap(one)(qs, guesses)


def _np(out):
    return tuple(np.asarray(x) for x in jax.block_until_ready(out))


def cases(name, model, samples, seed):
    """(case name, Load, actuations (N, n_q), note, warm-start from case) for one robot."""
    if isinstance(model, ctr_jax.Rod):
        ei = float(model.bending_torsion_stiffness[0])
        p = ROD_LOAD_PARAMETER * ei / float(model.length) ** 2
        qs = np.zeros((samples, 0))  # no actuators: N copies (same batch shapes)
        return [
            ("none", ctr_jax.Load(), qs, "", None),
            (f"tip {p:.3g} N (PL²/EI=10)", ctr_jax.Load(tip_force=(p, 0, 0)), qs, "", "none"),
        ]
    if isinstance(model, ctr_jax.TendonRobot):
        n_t = model.num_actuators
        try:
            hi = np.asarray(model.actuation_bounds()[1], dtype=float)
            bounded = bool(np.all(np.isfinite(hi)))
        except NotImplementedError:
            bounded = False
        if bounded:
            qs = workspace.draw_actuations(model, samples, scheme="random", seed=seed)
            note = "tensions from actuation_bounds"
        else:
            hi = np.full(n_t, TENDON_MAX_TENSION)
            qs = hi * np.random.default_rng(seed).uniform(size=(samples, n_t))
            note = f"no actuation_bounds: tensions uniform in [0, {TENDON_MAX_TENSION}] N"
        rng = np.random.default_rng(seed + 1)
        which = rng.integers(0, n_t, samples)
        single = np.zeros((samples, n_t))
        single[np.arange(samples), which] = hi[which] * rng.uniform(size=samples)
        return [
            ("all tendons, random tensions", ctr_jax.Load(), qs, note, None),
            ("one tendon at a time", ctr_jax.Load(), single, note, None),
        ]
    qs = workspace.draw_actuations(model, samples, scheme="random", seed=seed)
    out = [("none", ctr_jax.Load(), qs, "", None)]
    if isinstance(model, ctr_jax.LoadedConcentricTubeRobot):
        load = ctr_jax.Load(tip_force=(CONCENTRIC_TIP_FORCE, 0, 0))
        out.append((f"tip {CONCENTRIC_TIP_FORCE} N", load, qs, "", "none"))
    return out


def _smallest(errors: dict, tol):
    for n in sorted(errors):
        if errors[n] <= tol:
            return n
    return None


def run_case(name, model, load_name, load, qs, note, methods, repeats, prior, log):
    t_case = time.perf_counter()
    phases = {}
    qs = jnp.asarray(qs, jnp.result_type(float))
    n_all = qs.shape[0]
    cold_guess = jax.vmap(lambda q: model.initial_guess(q, load))(qs)
    start = cold_guess if prior is None else jnp.asarray(prior)
    rk4 = accuracy.TracedFixedStep(ctr_jax.RK4())

    t0 = time.perf_counter()
    _, ok32, u32, it32 = _np(
        batch_solve(model, qs, load, rk4.with_steps(COLD_STEPS), start, ctr_jax.Newton())
    )
    phases["cold_solve"] = time.perf_counter() - t0
    if not ok32.any():
        log(f"  {name} / {load_name}: nothing converged")
        return {"robot": name, "load": load_name, "samples": int(n_all), "kept": 0}, None
    # Actuations whose cold solve failed are replaced by a converged one (and dropped):
    # a batch under vmap iterates as long as its slowest member.
    sel = np.where(ok32, np.arange(n_all), np.flatnonzero(ok32)[0])
    t0 = time.perf_counter()
    ref, ok_ref, u_ref, _ = _np(
        batch_solve(
            model, qs[sel], load, rk4.with_steps(REF_STEPS), jnp.asarray(u32[sel]),
            ctr_jax.Newton(),
        )
    )
    phases["reference"] = time.perf_counter() - t0
    keep = ok32 & ok_ref
    result = {
        "robot": name,
        "model": type(model).__name__,
        "load": load_name,
        "note": note,
        "samples": int(n_all),
        "kept": int(keep.sum()),
        "cold_start": "cold guess" if prior is None else "the unloaded reference",
        "cold_iterations_max": int(it32.max()),
    }
    if not keep.any():
        log(f"  {name} / {load_name}: nothing converged")
        return result, None
    # Left-out actuations are replaced by a kept one and masked out of the statistics:
    # every batch keeps the shape (N, ...), so no case compiles anything again.
    sel = np.where(keep, np.arange(n_all), np.flatnonzero(keep)[0])
    qk, uk, ref_k = qs[sel], jnp.asarray(u_ref[sel]), ref[keep]
    u_full = np.where(keep[:, None], u_ref, np.asarray(cold_guess))

    tips, errors, iters, skipped = {}, {}, {}, {}
    for method, (solver, steps, newton, _) in methods.items():
        t0 = time.perf_counter()
        integ = accuracy.TracedFixedStep(solver)
        tips[method], errors[method], skipped[method] = {}, {}, []
        # Fine to coarse; below a count whose error exceeds STOP_ERROR, coarser counts are
        # not solved (they cannot meet any tolerance of interest, and Newton struggles
        # there), except the default, RK4 at 16 steps.
        stopped = False
        for n in sorted(steps, reverse=True):
            if stopped and not (method == "RK4" and n == 16):
                skipped[method].append(n)
                continue
            tip, ok, _, it = _np(batch_solve(model, qk, load, integ.with_steps(n), uk, newton))
            tip, ok, it = tip[keep], ok[keep], it[keep]
            tips[method][n] = (tip, ok)
            errors[method][n] = np.where(ok, np.linalg.norm(tip - ref_k, axis=1), np.inf)
            iters[(method, n)] = float(it.mean())
            stopped = stopped or bool(np.max(errors[method][n]) > STOP_ERROR)
        for n in skipped[method]:
            tips[method][n] = (np.full_like(ref_k, np.nan), np.zeros(ref_k.shape[0], bool))
        phases[f"sweep_{method}"] = time.perf_counter() - t0
    # the reference, checked
    ref_richardson = float(np.max(np.linalg.norm(tips["RK4"][128][0] - ref_k, axis=1)) / 15.0)
    ref_vs_dopri8 = float(np.max(errors["Dopri8"][16]))

    per_method = {}
    for method, (solver, steps, _, evals) in methods.items():
        worst = {n: float(np.max(errors[method][n])) for n in errors[method]}
        p = accuracy.solver_order(solver)
        rows = []
        for n in sorted(worst):
            row = {
                "steps": n,
                "true_max_error": worst[n],
                "converged": float(tips[method][n][1].mean()),
                "newton_iterations_mean": iters[(method, n)],
                "slope_evaluations_per_segment": evals(n),
            }
            if 2 * n in errors[method]:
                (t1, o1), (t2, o2) = tips[method][n], tips[method][2 * n]
                f = 2.0**p
                est = np.where(o1 & o2, np.linalg.norm(t1 - t2, axis=1) * f / (f - 1), np.inf)
                true = errors[method][n]
                row["estimated_max_error"] = float(np.max(est))
                sig = (true > 1e-10) & np.isfinite(true) & np.isfinite(est)
                if sig.any() and np.all(np.isfinite(true)):
                    r = est[sig] / true[sig]
                    row["estimate_over_true"] = {
                        "of_max": float(np.max(est) / np.max(true)),
                        "min": float(np.min(r)),
                        "median": float(np.median(r)),
                        "max": float(np.max(r)),
                    }
            rows.append(row)
        candidates = [n for n in (RK4_STEPS if method == "RK4" else steps) if n in worst]
        per_method[method] = {
            "order": p,
            "steps": {str(tol): _smallest({n: worst[n] for n in candidates}, tol) for tol in TOLS},
            "not_solved": skipped[method],
            "errors": rows,
        }
    per_method["RK4"]["choose_steps"] = {
        str(tol): accuracy.step_table(tips["RK4"], RK4_STEPS, order=4, tol=tol).chosen
        for tol in TOLS
    }
    per_method["RK4"]["default_16_max_error"] = float(np.max(errors["RK4"][16]))

    # cost per solve of each option
    options = []
    for method, info in per_method.items():
        for n in sorted({n for n in info["steps"].values() if n is not None}):
            options.append((method, n))
    if ("RK4", 16) not in options:
        options.append(("RK4", 16))
    integrators = {
        (m, n): accuracy.TracedFixedStep(methods[m][0]).with_steps(n) for m, n in options
    }
    t0 = time.perf_counter()
    batch = int(qk.shape[0])
    times = {o: [] for o in options}
    for o in options:  # warm-up (compiled already: same shapes)
        _np(batch_solve(model, qk, load, integrators[o], uk, methods[o[0]][2]))
    for _ in range(repeats):
        for o in options:
            t1 = time.perf_counter()
            _np(batch_solve(model, qk, load, integrators[o], uk, methods[o[0]][2]))
            times[o].append(time.perf_counter() - t1)
    phases["timing"] = time.perf_counter() - t0
    cost = []
    for m, n in options:
        cost.append(
            {
                "method": m,
                "steps": n,
                "us_per_solve": 1e6 * min(times[(m, n)]) / batch,
                "us_per_solve_median": 1e6 * float(np.median(times[(m, n)])) / batch,
                "batch": batch,
                "true_max_error": float(np.max(errors[m][n])),
                "slope_evaluations_per_segment": methods[m][3](n),
                "newton_iterations_mean": iters[(m, n)],
            }
        )
    result.update(
        {
            "segments": int(model.num_segments(load)),
            "reference": {
                "method": f"RK4, {REF_STEPS} steps per segment",
                "step_doubling_estimate_max": ref_richardson,
                "max_distance_to_dopri8_16": ref_vs_dopri8,
            },
            "methods": per_method,
            "cost": cost,
            "phases_s": phases,
            "wall_s": time.perf_counter() - t_case,
        }
    )
    return result, u_full


def _fmt_steps(n):
    return "-" if n is None else str(n)


def print_table(results, out=sys.stdout):
    """Per case: smallest steps for 1 µm / 0.5 µm per method, µs per solve at the 1 µm
    count, RK4@16's error, the estimate/true ratio there, and choose_steps' pick."""
    names = list(METHODS) + [m for m in UNROLLED if any(m in r.get("methods", {}) for r in results)]
    short = {"RK4": "RK4", "Tsit5": "Ts5", "Dopri8": "Dp8", "Tsit5-unrolled": "Ts5u",
             "Dopri8-unrolled": "Dp8u"}
    head = f"{'robot / case':<40} {'N':>3} |"
    for m in names:
        head += f" {short[m] + ' 1µm/.5µm':>13}"
    head += " | µs/solve @1µm:"
    for m in names:
        head += f" {short[m]:>6}"
    head += f" | {'RK4@16':>9} {'est/true':>8} {'choose':>6}"
    print(head, file=out)
    print("-" * len(head), file=out)
    for r in results:
        label = f"{r['robot']} / {r['load']}"[:40]
        if "methods" not in r:
            print(f"{label:<40} {r['samples']:>3} | nothing converged", file=out)
            continue
        m = r["methods"]
        c = {(x["method"], x["steps"]): x["us_per_solve"] for x in r["cost"]}
        line = f"{label:<40} {r['kept']:>3} |"
        for k in names:
            st = m[k]["steps"] if k in m else {"1e-06": None, "5e-07": None}
            cell = f"{_fmt_steps(st['1e-06'])}/{_fmt_steps(st['5e-07'])}"
            line += f" {cell if k in m else '':>13}"
        line += " |" + " " * 14
        for k in names:
            n = m[k]["steps"]["1e-06"] if k in m else None
            line += f" {'-' if n is None else format(c[(k, n)], '.0f'):>6}"
        row16 = next(x for x in m["RK4"]["errors"] if x["steps"] == 16)
        ratio = row16.get("estimate_over_true", {}).get("of_max")
        line += (
            f" | {m['RK4']['default_16_max_error'] * 1e6:>7.2f}µm"
            f" {('-' if ratio is None else f'{ratio:.2f}'):>8}"
            f" {_fmt_steps(m['RK4']['choose_steps']['1e-06']):>6}"
        )
        print(line, file=out)


def print_details(r, out=sys.stdout):
    if "methods" not in r:
        return
    ref = r["reference"]
    print(
        f"\n{r['robot']} / {r['load']}: {r['kept']}/{r['samples']} actuations, "
        f"{r['segments']} segments; reference error ≲ {ref['step_doubling_estimate_max']:.1e}"
        f" m (step doubling), |ref − Dopri8@16| ≤ {ref['max_distance_to_dopri8_16']:.1e} m",
        file=out,
    )
    for method, info in r["methods"].items():
        parts = []
        for row in info["errors"]:
            est = row.get("estimate_over_true", {}).get("of_max")
            tag = "" if est is None else f" (est×{est:.2f})"
            parts.append(f"{row['steps']}:{row['true_max_error']:.1e}{tag}")
        print(f"  {method:<15} max error by steps: " + ", ".join(parts), file=out)
    for x in r["cost"]:
        print(
            f"  cost {x['method']:<15} {x['steps']:>3} steps: {x['us_per_solve']:8.1f} µs/solve"
            f" ({x['slope_evaluations_per_segment']} slopes/segment, error "
            f"{x['true_max_error']:.2e} m)",
            file=out,
        )
    print("  phases (s): " + ", ".join(f"{k} {v:.0f}" for k, v in r["phases_s"].items()),
          file=out)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--samples", type=int, default=64)
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--robots", default=",".join(ROBOTS))
    parser.add_argument(
        "--unrolled",
        default="",
        help="comma-separated robots on which hand-unrolled Tsit5/Dopri8 are also run "
        "(two more compilations per robot structure)",
    )
    parser.add_argument("--cache", default=None, help="persistent XLA compilation cache dir")
    parser.add_argument(
        "--out", default=str(Path(__file__).parent / "results" / "accuracy.json")
    )
    args = parser.parse_args(argv)
    if args.cache:
        jax.config.update("jax_compilation_cache_dir", args.cache)
    robots = [r for r in args.robots.split(",") if r]
    unrolled = {r for r in args.unrolled.split(",") if r}
    t_start = time.perf_counter()
    log = lambda msg: print(msg, file=sys.stderr, flush=True)  # noqa: E731
    results = []
    meta = {
        "samples": args.samples,
        "repeats": args.repeats,
        "seed": args.seed,
        "reference": f"RK4 with {REF_STEPS} steps per segment",
        "tip_force_concentric_N": CONCENTRIC_TIP_FORCE,
        "rod_load_parameter_PL2_over_EI": ROD_LOAD_PARAMETER,
        "stop_error_m": STOP_ERROR,
        "timing": "jitted vmapped tip-only batch solve, warm-started from the reference, "
        "best of repeats, per solve",
        "unrolled_robots": sorted(unrolled),
        "device": str(jax.devices()[0]),
        "platform": platform.platform(),
        "cpu_count": os.cpu_count(),
        "jax": jax.__version__,
        "diffrax": diffrax.__version__,
        "ctr_jax": ctr_jax.__version__,
        "command": " ".join(sys.argv),
    }
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    for name in robots:
        model = ctr_jax.load_robot(name)
        methods = dict(METHODS) | (dict(UNROLLED) if name in unrolled else {})
        solved = {}
        for case, load, qs, note, warm in cases(name, model, args.samples, args.seed):
            log(f"{name} / {case} ...")
            r, u = run_case(
                name, model, case, load, qs, note, methods, args.repeats, solved.get(warm), log
            )
            solved[case] = u
            results.append(r)
            print_details(r, out=sys.stderr)
            meta["wall_s"] = time.perf_counter() - t_start
            meta["loadavg"] = os.getloadavg()
            out.write_text(json.dumps({"meta": meta, "results": results}, indent=1) + "\n")
    print()
    print_table(results)
    print(f"\nwall time {time.perf_counter() - t_start:.0f} s; wrote {out}")
    return results


if __name__ == "__main__":
    main()
