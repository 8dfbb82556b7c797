"""Least-squares calibration: a hand-written Levenberg–Marquardt loop against
`optimistix.LevenbergMarquardt`, on the same residuals, from the same start.

    python benchmarks/calibration.py                       # ~15 minutes on 2 cores
    python benchmarks/calibration.py --problems rod --repeat 1
    python benchmarks/calibration.py --out benchmarks/results   # also calibration.json

Problems:

- `rod`: the one of tests/test_calibration.py (noise-free recovery): a 0.25 m Kirchhoff
  rod with a precurved section, four tip loads, three measured points each; free: the
  three bending–torsion stiffnesses (true: ×1.15, ×1.15, ×0.85), the base position
  (1.5, −1.0, 0.4 mm off) and the shear–extension stiffnesses, which the shape does
  not depend on (reported as insensitive, left unchanged).
- `ctr`: the two-tube robot of dissertation Table 3.5 (scripts/calibrate_ctr.py) at
  5 translations × 4 rotations of the inner tube, unloaded and with the listed tip
  load: 40 experiments, points at the base, the outer tube's end and the tip, with
  Gaussian noise of 0.33 mm per axis; ten free parameters (E, G of both tubes, base
  position and XYZ Euler corrections of the base frame; true values of Table 3.8).
- `failing`: a robustness case. The `rod` robot 2.5 times softer than its nominal
  values, heavier loads, and a shooting Newton without continuation and with few
  iterations, so that the first, nearly Gauss–Newton steps land where some solves do
  not converge; 0.1 mm noise.

Methods:

- `custom`: the loop that `ctr_jax.calibration.fit_least_squares` used to be, kept
  here unchanged: Jacobian by `jax.jacfwd` at each accepted point, Marquardt scaling
  diag(JᵀJ), damping ×1/3 on success and ×4 on failure; a step at which a solve fails
  is rejected.
- `optimistix`: `fit_least_squares` as it is now: `optimistix.LevenbergMarquardt`
  (its damped Newton descent and trust-region update) stepped in a `lax.while_loop`,
  the guesses warm-started from each accepted point, the variables scaled once by the
  starting Jacobian's column norms, a failed solve making the residual NaN (a
  rejected step).
- `optimistix-linearize`: the same, with optimistix linearising the residuals itself
  (`jax.linearize`) instead of being handed the Jacobian as a matrix.
- `optimistix-unguarded` (`failing` only): a failed solve leaves its experiment out
  of the trial's loss instead of rejecting the step; what a plain
  `optx.least_squares` on these residuals would do.

Reported per method: the first call's wall time and the compile time in it (the sum of
JAX's trace, lowering and compile events), the run time (the best of `--repeat`
further calls, less any compilation in them: the custom loop recompiles on every
call), accepted and rejected steps, BVP solves, trial steps with a failed solve, the
final loss (mean over experiments of the summed squared point errors, m²) against the
loss at the true parameters (the noise floor), and the errors of the fitted
parameters against the truth.
"""

import argparse
import importlib.util
import json
import math
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
COMPILE_EVENTS = (
    "/jax/core/compile/jaxpr_trace_duration",
    "/jax/core/compile/jaxpr_to_mlir_module_duration",
    "/jax/core/compile/backend_compile_duration",
)
_compile_seconds = [0.0]


def _on_event(event, duration, **_):
    if event in COMPILE_EVENTS:
        _compile_seconds[0] += duration


def custom_levenberg_marquardt(model, data, free, *, steps=50, tol=1e-8, damping=1e-3,
                               integrator=None, newton=None):
    """The hand-written loop (`fit_least_squares` before it went through optimistix)."""
    import jax
    import jax.numpy as jnp
    import numpy as np
    from jax.flatten_util import ravel_pytree

    from ctr_jax._core.integrate import batched_integrator, resolve_integrator
    from ctr_jax._core.solve import DEFAULT_INTEGRATOR, DEFAULT_NEWTON
    from ctr_jax.calibration import (
        CalibrationResult,
        _apply,
        _numpy,
        _residual_function,
    )

    integrator = DEFAULT_INTEGRATOR if integrator is None else integrator
    newton = DEFAULT_NEWTON if newton is None else newton
    nominals = [p.where(model) for p in free]
    z0, unravel = ravel_pytree([p.transform.initial(n) for p, n in zip(free, nominals)])
    loads = data.loads()
    integrator = batched_integrator(resolve_integrator(model, integrator))

    # The library's residuals (the same as the old loop's, one array per experiment).
    residual_function = _residual_function(model, free, data, unravel, integrator, newton)

    def residuals(zf, guesses):
        r, err, ok, unknowns = residual_function(zf, guesses)
        return r.reshape(-1), (err, ok, unknowns)

    @jax.jit
    def linearise(zf, guesses):
        r, aux = residuals(zf, guesses)
        J = jax.jacfwd(lambda zz: residuals(zz, guesses)[0])(zf)
        return r, J, aux

    evaluate = jax.jit(residuals)
    start = time.perf_counter()
    guesses = jax.vmap(model.initial_guess)(data.actuation, loads)
    r, J, (err0, ok0, unknowns) = linearise(z0, guesses)
    guesses = jnp.where(ok0[:, None], unknowns, guesses)
    insensitive = tuple(
        p.name
        for p, g in zip(free, unravel(jnp.max(jnp.abs(J), axis=0)))
        if float(jnp.max(g)) == 0.0
    )
    zf, lam, cost = z0, damping, float(r @ r)
    history, failed, solves = [cost], int(not bool(jnp.all(ok0))), data.count
    for _ in range(steps):
        JTJ, g = J.T @ J, J.T @ r
        scale = jnp.maximum(jnp.diagonal(JTJ), 1e-30)
        step = -jnp.linalg.solve(JTJ + lam * jnp.diag(scale), g)
        step = jnp.where(jnp.diagonal(JTJ) > 0, step, 0.0)
        r_try, (_, ok_try, unk_try) = evaluate(zf + step, guesses)
        solves += data.count
        cost_try = float(r_try @ r_try)
        if bool(jnp.all(ok_try)) and cost_try < cost:
            zf, lam = zf + step, lam / 3.0
            guesses = jnp.where(ok_try[:, None], unk_try, guesses)
            improvement = cost - cost_try
            r, J, _ = linearise(zf, guesses)
            solves += data.count
            cost = float(r @ r)
            history.append(cost)
            if improvement <= tol * max(cost, 1e-300) or cost == 0.0:
                break
        else:
            failed += int(not bool(jnp.all(ok_try)))
            lam *= 4.0
            if lam > 1e12:
                break
    _, (err1, ok1, _) = evaluate(zf, guesses)
    fitted = _apply(model, free, unravel(zf), nominals)
    return CalibrationResult(
        model=fitted,
        values={p.name: _numpy(p.where(fitted)) for p in free},
        nominal={p.name: _numpy(n) for p, n in zip(free, nominals)},
        loss_history=np.asarray(history),
        errors_before=np.asarray(err0),
        errors_after=np.asarray(err1),
        converged_before=np.asarray(ok0),
        converged_after=np.asarray(ok1),
        failed_steps=failed,
        insensitive=insensitive,
        solves=solves,
        wall_time=time.perf_counter() - start,
        variables=list(unravel(zf)),
    )


# --------------------------------------------------------------------------------------
# Problems: (nominal model, true model, experiments, free parameters, newton)
# --------------------------------------------------------------------------------------


def _rod_problem(failing=False):
    import equinox as eqx
    import jax.numpy as jnp
    import numpy as np

    import ctr_jax as cj
    from ctr_jax import calibration as cal

    nominal = cj.Rod.from_material(0.25, 1e-3, 60e9, poisson_ratio=0.3,
                                   sections=[(0.1, (0.0, 0.0, 0.0)), (0.15, (4.0, 0.0, 0.0))])
    forces = np.array([[0.04, 0.0, 0.0], [0.0, -0.05, 0.01], [-0.03, 0.03, 0.0],
                       [0.0, 0.0, 0.0]])
    arcs = np.tile([0.0, 0.1, 0.25], (4, 1))
    free = [
        cal.FreeParameter("stiffness", lambda m: m.bending_torsion_stiffness),
        cal.FreeParameter("base_position", lambda m: m.base_position, cal.Offset(1e-3)),
    ]
    if not failing:
        stiffness = nominal.bending_torsion_stiffness * jnp.array([1.15, 1.15, 0.85])
        true = eqx.tree_at(lambda m: (m.bending_torsion_stiffness, m.base_position),
                           nominal, (stiffness, jnp.array([1.5e-3, -1.0e-3, 0.4e-3])))
        data = cal.synthetic_experiments(true, np.zeros((4, 0)), forces, arcs)
        free.append(cal.FreeParameter("shear", lambda m: m.shear_extension_stiffness))
        return nominal, true, data, free, cj.Newton()
    stiffness = nominal.bending_torsion_stiffness * jnp.array([0.4, 0.4, 0.5])
    true = eqx.tree_at(lambda m: (m.bending_torsion_stiffness, m.base_position),
                       nominal, (stiffness, jnp.array([1.5e-3, -1.0e-3, 0.4e-3])))
    forces = np.concatenate([forces, [[0.06, 0.04, 0.0], [-0.05, -0.05, 0.02]]]) * 1.5
    arcs = np.tile([0.0, 0.1, 0.25], (6, 1))
    data = cal.synthetic_experiments(true, np.zeros((6, 0)), forces, arcs, noise=1e-4,
                                     seed=3)
    return nominal, true, data, free, cj.Newton(max_steps=6, continuation=False)


def _ctr_problem():
    import equinox as eqx
    import jax.numpy as jnp

    import ctr_jax as cj
    from ctr_jax import calibration as cal
    from ctr_jax import lie

    spec = importlib.util.spec_from_file_location("calibrate_ctr",
                                                  ROOT / "scripts" / "calibrate_ctr.py")
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    nominal = script.make_robot(script.tubes(), model="loaded")
    inertia = script.second_moments(nominal)
    k = script.TRUE_STIFFNESS
    true = eqx.tree_at(
        lambda m: (m.youngs_modulus, m.shear_modulus, m.base_position, m.base_rotation),
        nominal,
        (jnp.array([k["E1I1"] / inertia[0], k["E2I2"] / inertia[1]]),
         jnp.array([k["G1J1"] / (2 * inertia[0]), k["G2J2"] / (2 * inertia[1])]),
         jnp.array(script.TRUE_OFFSET_MM) * 1e-3,
         lie.euler_xyz(jnp.radians(jnp.array(script.TRUE_EULER_DEG)))),
    )
    q, force, arcs, ids = script.experiments_layout(nominal)
    keep = [i for i, name in enumerate(ids) if int(name.split("_a")[1].split("_")[0]) % 90 == 0]
    data = cal.synthetic_experiments(true, q[keep], force[keep], arcs[keep], noise=0.33e-3,
                                     seed=0, ids=[ids[i] for i in keep])
    return nominal, true, data, list(script.FREE), cj.Newton()


PROBLEMS = {"rod": lambda: _rod_problem(False), "ctr": _ctr_problem,
            "failing": lambda: _rod_problem(True)}


def methods(problem):
    from ctr_jax import calibration as cal

    def optimistix(jacobian="matrix", guard=True):
        def run(model, data, free, newton):
            if jacobian == "matrix" and guard:
                return cal.fit_least_squares(model, data, free, newton=newton)
            return cal._fit_least_squares(model, data, free, steps=50, tol=1e-8,
                                          damping=1e-3, integrator=cal.DEFAULT_INTEGRATOR,
                                          newton=newton, jacobian=jacobian, guard=guard)
        return run

    out = {
        "custom": lambda model, data, free, newton: custom_levenberg_marquardt(
            model, data, free, newton=newton),
        "optimistix": optimistix(),
        "optimistix-linearize": optimistix(jacobian="linearize"),
    }
    if problem == "failing":
        out["optimistix-unguarded"] = optimistix(guard=False)
    return out


# --------------------------------------------------------------------------------------
# Measures
# --------------------------------------------------------------------------------------


def floor_loss(true, data):
    """The loss at the true parameters: the noise floor."""
    import numpy as np

    from ctr_jax import calibration as cal

    points, ok = cal.predict_experiments(true, data)
    d = np.where(np.asarray(data.mask)[..., None], np.asarray(points - data.points), 0.0)
    return float(np.sum(d**2) / data.count), bool(np.all(np.asarray(ok)))


def parameter_errors(free, fitted, true):
    """name → (error, unit): relative (%) for stiffness-like parameters, mm for
    offsets, degrees (rotation angle) for base-frame corrections."""
    import numpy as np

    from ctr_jax import calibration as cal

    out = {}
    for p in free:
        got = p.where(fitted)
        want = p.where(true)
        if isinstance(p.transform, cal.RotationOffset):
            R = np.asarray(got).T @ np.asarray(want)
            angle = math.degrees(math.acos(max(-1.0, min(1.0, (np.trace(R) - 1) / 2))))
            out[p.name] = (angle, "deg")
        elif isinstance(p.transform, cal.Offset):
            out[p.name] = (float(np.max(np.abs(np.asarray(got) - np.asarray(want)))) * 1e3,
                           "mm")
        else:
            got = got if isinstance(got, tuple) else (got,)
            want = want if isinstance(want, tuple) else (want,)
            rel = max(float(np.max(np.abs(np.asarray(g) / np.asarray(w) - 1)))
                      for g, w in zip(got, want))
            out[p.name] = (100 * rel, "%")
    return out


def measure(method, run, problem, repeat):
    import jax

    nominal, true, data, free, newton = problem
    _compile_seconds[0] = 0.0
    t = time.perf_counter()
    res = run(nominal, data, free, newton)
    jax.block_until_ready(res.variables)
    first = time.perf_counter() - t
    compile_first = _compile_seconds[0]
    runs = []
    for _ in range(repeat):
        _compile_seconds[0] = 0.0
        t = time.perf_counter()
        res = run(nominal, data, free, newton)
        jax.block_until_ready(res.variables)
        runs.append((time.perf_counter() - t - _compile_seconds[0], _compile_seconds[0]))
    run_s, recompile = min(runs) if runs else (first - compile_first, compile_first)
    E = data.count
    accepted = len(res.loss_history) - 1
    if method == "custom":  # one evaluation per trial, one Jacobian per accepted point
        rejected = res.solves // E - 1 - 2 * accepted
    else:  # optimistix: one evaluation at the start, then one per step
        rejected = res.solves // E - 2 - accepted
    return {
        "first_call_s": first,
        "compile_s": compile_first,
        "run_s": run_s,
        "recompile_per_call_s": recompile,
        "accepted_steps": accepted,
        "rejected_steps": rejected,
        "solves": res.solves,
        "failed_steps": res.failed_steps,
        "final_loss": float(res.loss_history[-1]),
        "converged_after": int(res.converged_after.sum()),
        "insensitive": list(res.insensitive),
        "parameter_errors": parameter_errors(free, res.model, true),
    }


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--problems", default="rod,ctr,failing",
                        help="comma list of " + ", ".join(PROBLEMS))
    parser.add_argument("--methods", default=None,
                        help="comma list (default all: custom, optimistix, "
                        "optimistix-linearize, optimistix-unguarded)")
    parser.add_argument("--repeat", type=int, default=2,
                        help="timed calls after the first (the best is reported)")
    parser.add_argument("--out", type=Path, default=None,
                        help="folder for calibration.json (e.g. benchmarks/results)")
    args = parser.parse_args(argv)

    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.monitoring

    jax.monitoring.register_event_duration_secs_listener(_on_event)
    chosen = None if args.methods is None else set(args.methods.split(","))
    report = {"device": str(jax.devices()[0]), "repeat": args.repeat, "problems": {}}
    for name in args.problems.split(","):
        problem = PROBLEMS[name]()
        nominal, true, data, free, _ = problem
        floor, ok = floor_loss(true, data)
        print(f"\n{name}: {data.count} experiments, {len(free)} free parameter groups; "
              f"loss at the true parameters {floor:.4e} m^2 (all converged: {ok})",
              flush=True)
        rows = {}
        for method, run in methods(name).items():
            if chosen is not None and method not in chosen:
                continue
            rows[method] = row = measure(method, run, problem, args.repeat)
            errors = ", ".join(f"{k} {v:.2g} {u}" for k, (v, u) in
                               row["parameter_errors"].items())
            print(f"  {method:21s} first {row['first_call_s']:6.1f} s (compile "
                  f"{row['compile_s']:5.1f} s), run {row['run_s']:6.3f} s "
                  f"(+{row['recompile_per_call_s']:.1f} s recompiling), steps "
                  f"{row['accepted_steps']:2d}+{row['rejected_steps']:2d} rejected, "
                  f"{row['solves']:4d} solves, failed {row['failed_steps']}, loss "
                  f"{row['final_loss']:.4e} m^2\n"
                  f"  {'':21s} errors: {errors}", flush=True)
        report["problems"][name] = {"experiments": data.count, "floor_loss": floor,
                                    "methods": rows}
    print("\n| problem | method | first call (s) | compile (s) | run (s) | steps acc+rej "
          "| solves | failed | final loss (m²) | floor (m²) | parameter errors |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for name, entry in report["problems"].items():
        for method, row in entry["methods"].items():
            errors = "; ".join(f"{k} {v:.2g} {u}" for k, (v, u) in
                               row["parameter_errors"].items())
            print(f"| {name} | {method} | {row['first_call_s']:.1f} | {row['compile_s']:.1f} "
                  f"| {row['run_s']:.3f} | {row['accepted_steps']}+{row['rejected_steps']} "
                  f"| {row['solves']} | {row['failed_steps']} "
                  f"| {row['final_loss']:.4e} | {entry['floor_loss']:.4e} | {errors} |")
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        path = args.out / "calibration.json"
        path.write_text(json.dumps(report, indent=1))
        print(f"wrote {path}")


if __name__ == "__main__":
    main()
