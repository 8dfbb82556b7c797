"""One integration per element: the library's kernels against minimal hand-written ones.

    python benchmarks/kernels.py [--batch 128] [--steps 32] [--repeats 3]
                                 [--json benchmarks/results/kernels.json]

For the Table 5.1 robot under the free-space and the loaded model (no distributed
load: a tip load enters only through the boundary conditions), one fixed-step RK4
integration of a batch of random admissible configurations, and for the rod model
(`ctr_jax.models.rod.Rod`, the demo rod of `ctr_jax._workspace_demo`: 0.3 m of 1 mm
nitinol, Kirchhoff, straight, under its own weight as a distributed force) of a batch
of random proximal wrenches (the rod's unknowns; forces ~N(0, 0.05 N), about 1.5×
its force scale EI/ℓ², moments ~N(0, 0.02 N·m), about 2× EI/ℓ), µs per element:

- `vmap`: `jax.vmap` of the single-sample integration (`ctr_jax._core.integrate.
  integrate`, what `vmap(solve)` runs);
- `rows`: `integrate_batch`, the library's batch-last kernel (the model's
  `vector_field_rows` on a state held as one array of shape (batch,) per entry; what
  `solve_batch` runs; for the rod, `Rod.vector_field_rows` in its general form, the
  precurvature and the distributed moment added though zero here);
- `hand`: the same equations written for this benchmark as directly as they can be:
  a `lax.scan` RK4 over a tuple of (batch,) rows, cos/sin of the tube angles as
  states, sums over tubes written out, per-segment constants (stiffness ratios, the
  segment length) folded in before the loop, tubes that are always present not
  masked; for the rod, eq. 2.15 as the demo rod has it (v = e3, u* = 0): p' = h R e3,
  R' = R û with u = (h/K_BT) Rᵀ m, n' = −h f, m' = −p' × n (derivatives in the
  segment's unit parameter), 3×3 products written out.
  The floor the library's kernels are measured against.

Every variant is timed `--repeats` times, interleaved, in one process (this machine's
speed drifts by ±30 % over minutes: only ratios within one run count), after a
warm-up call; the median is reported with the ratio to `hand`. The variants agree to
rounding (checked; the largest difference from `vmap` is printed). Pin with
`taskset -c 1` for single-core figures.
"""

import argparse
import json
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def _setup():
    import jax

    jax.config.update("jax_enable_x64", True)


def _time(fn, args, number=5):
    import jax

    jax.block_until_ready(fn(*args))
    t0 = time.perf_counter()
    for _ in range(number):
        jax.block_until_ready(fn(*args))
    return (time.perf_counter() - t0) / number


def _segment_constants(model, q, load):
    """Per-segment, per-sample constants, batch last: h (K, N), present and the
    stiffness-weighted precurvature (K, tubes, N)."""
    import jax
    import jax.numpy as jnp

    n = model.num_tubes
    sb = jax.vmap(lambda qq: model.breakpoints(qq, load))(q)  # (N, K+1)
    s0, s1 = sb[:, :-1].T, sb[:, 1:].T
    h, mid = s1 - s0, 0.5 * (s0 + s1)
    beta = q[:, n:]
    ends, trans = beta + model.lengths, beta + model.straight_length
    present = (mid[:, :, None] < ends[None]) | (jnp.arange(n) == 0)
    curved = (mid[:, :, None] > trans[None]) & present
    EI = jnp.where(present, model.bending_stiffness, 0.0)
    kappa = jnp.stack([p.curvature for p in model.precurvatures])
    ux = jnp.where(curved, kappa, 0.0)
    move = lambda a: jnp.moveaxis(a, 1, -1)  # noqa: E731  (K, N, n) -> (K, n, N)
    return h, move(present.astype(q.dtype)), move(EI), move(ux)


def _rk4(vf, rows, steps):
    import jax

    dt = 1.0 / steps

    def step(r, _):
        k1 = vf(r)
        k2 = vf(tuple(a + 0.5 * dt * b for a, b in zip(r, k1)))
        k3 = vf(tuple(a + 0.5 * dt * b for a, b in zip(r, k2)))
        k4 = vf(tuple(a + dt * b for a, b in zip(r, k3)))
        return tuple(
            a + (dt / 6.0) * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
            for a, b1, b2, b3, b4 in zip(r, k1, k2, k3, k4)
        ), None

    return jax.lax.scan(step, rows, None, length=steps)[0]


def hand_free(model, steps):
    """The free-space model (eqs. 3.19–3.25, planar precurvature) written out."""
    import jax
    import jax.numpy as jnp

    from ctr_jax import Load

    n = model.num_tubes
    ratio = [float(r) for r in model.bending_stiffness / model.torsional_stiffness]

    def run(u0, q):
        h, pres, EI, ux = _segment_constants(model, q, Load())
        A = EI * ux * (h / jnp.sum(EI, axis=1))[:, None]  # h EI_i u*_i / sum EI
        dtau_k = -ux * jnp.asarray(ratio)[None, :, None]
        hp = h[:, None] * pres
        psi0 = q[:, :n] - q[:, n:] * u0
        N = q.shape[0]
        one, zero = jnp.ones(N, q.dtype), jnp.zeros(N, q.dtype)
        R0 = model.base_rotation
        rows = tuple(
            [zero] * 3 + [one * R0[i // 3, i % 3] for i in range(9)]
            + [jnp.cos(psi0[:, i]) for i in range(n)] + [jnp.sin(psi0[:, i]) for i in range(n)]
            + [u0[:, i] for i in range(n)] + [zero] * (n - 1)
        )

        def segment(rows, xs):
            h, A, dk, hp = xs

            def vf(y):
                R, c, s, tau = y[3:12], y[12:12 + n], y[12 + n:12 + 2 * n], y[12 + 2 * n:]
                ubx = sum(A[i] * c[i] for i in range(n))
                uby = sum(A[i] * s[i] for i in range(n))
                out_c, out_s, out_t = [], [], []
                for i in range(n):
                    dpsi = tau[i] * (h if i == 0 else hp[i])
                    out_c.append(-s[i] * dpsi)
                    out_s.append(c[i] * dpsi)
                    out_t.append(dk[i] * (c[i] * uby - s[i] * ubx))
                dR = []
                for i in range(3):
                    r1, r2, r3 = R[3 * i], R[3 * i + 1], R[3 * i + 2]
                    dR += [-uby * r3, ubx * r3, uby * r1 - ubx * r2]
                return tuple([h * R[2], h * R[5], h * R[8]] + dR + out_c + out_s + out_t
                             + [hp[i] for i in range(1, n)])

            return _rk4(vf, rows, steps), None

        rows, _ = jax.lax.scan(segment, rows, (h, A, dtau_k, hp))
        return jnp.stack(rows, axis=1)

    return jax.jit(run)


def hand_loaded(model, steps):
    """The loaded model (eq. 3.58, moment form, planar precurvature, no distributed
    load, no point loads: no jumps) written out."""
    import jax
    import jax.numpy as jnp

    from ctr_jax import Load

    n = model.num_tubes
    ratio = [float(r) for r in model.bending_stiffness / model.torsional_stiffness]
    GJ = [float(g) for g in model.torsional_stiffness]

    def run(u0, q):
        h, pres, EI, ux = _segment_constants(model, q, Load())
        inv = 1.0 / jnp.sum(EI, axis=1)  # (K, N)
        A = EI * ux  # (K, n, N)
        dtau_k = -ux * jnp.asarray(ratio)[None, :, None]
        hGJ = pres * jnp.asarray(GJ)[None, :, None]
        alpha, beta = q[:, :n], q[:, n:]
        tau0, mxy = u0[:, :n], u0[:, n:]
        a1 = alpha[:, 0] - beta[:, 0] * tau0[:, 0]
        theta = alpha - alpha[:, :1] - (beta * tau0 - beta[:, :1] * tau0[:, :1])
        R0 = jax.vmap(lambda a: model.base_rotation @ jnp.array(
            [[jnp.cos(a), -jnp.sin(a), 0.0], [jnp.sin(a), jnp.cos(a), 0.0], [0.0, 0.0, 1.0]]))(a1)
        N = q.shape[0]
        zero = jnp.zeros(N, q.dtype)
        rows = tuple(
            [zero] * 3 + [R0[:, i // 3, i % 3] for i in range(9)] + [zero] * 3
            + [mxy[:, 0], mxy[:, 1]] + [tau0[:, i] for i in range(n)]
            + [jnp.cos(theta[:, i]) for i in range(n)] + [jnp.sin(theta[:, i]) for i in range(n)]
            + [zero] * (n - 1)
        )

        def segment(rows, xs):
            h, A, inv, dk, pres, hGJ = xs

            def vf(y):
                R, nf, mx, my = y[3:12], y[12:15], y[15], y[16]
                tau, c, s = y[17:17 + n], y[17 + n:17 + 2 * n], y[17 + 2 * n:17 + 3 * n]
                u1x = inv * (mx + sum(A[i] * c[i] for i in range(n)))
                u1y = inv * (my + sum(A[i] * s[i] for i in range(n)))
                u1z = tau[0]
                nb0 = R[0] * nf[0] + R[3] * nf[1] + R[6] * nf[2]
                nb1 = R[1] * nf[0] + R[4] * nf[1] + R[7] * nf[2]
                mbz = GJ[0] * tau[0] + sum(hGJ[i] * tau[i] for i in range(1, n))
                out_t, out_c, out_s = [], [], []
                for i in range(n):
                    out_t.append(h * dk[i] * (c[i] * u1y - s[i] * u1x))
                    dth = (h if i == 0 else h * pres[i]) * (tau[i] - u1z)
                    out_c.append(-s[i] * dth)
                    out_s.append(c[i] * dth)
                dR = []
                for i in range(3):
                    r1, r2, r3 = R[3 * i], R[3 * i + 1], R[3 * i + 2]
                    dR += [h * (u1z * r2 - u1y * r3), h * (u1x * r3 - u1z * r1),
                           h * (u1y * r1 - u1x * r2)]
                dmx = h * (u1z * my - u1y * mbz + nb1)
                dmy = h * (u1x * mbz - u1z * mx - nb0)
                return tuple([h * R[2], h * R[5], h * R[8]] + dR + [0.0 * h] * 3 + [dmx, dmy]
                             + out_t + out_c + out_s + [h * pres[i] for i in range(1, n)])

            return _rk4(vf, rows, steps), None

        rows, _ = jax.lax.scan(segment, rows, (h, A, inv, dtau_k, pres, hGJ))
        return jnp.stack(rows, axis=1)

    return jax.jit(run)


def hand_rod(rod, load, steps):
    """The Cosserat rod (eq. 2.15) as the demo rod has it written out: Kirchhoff
    (v = e3), straight (u* = 0), a distributed force (its weight, taken from the
    batched load), no distributed moment and no point loads: no jumps."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    if (rod.shear_extension or np.any(np.asarray(rod.section_curvatures))
            or np.any(np.asarray(load.distributed_moment)) or load.num_point_loads):
        raise ValueError("hand_rod is written for a straight Kirchhoff rod under a "
                         "distributed force alone")
    inv_bt = [1.0 / float(k) for k in rod.bending_torsion_stiffness]
    p0 = [float(x) for x in rod.base_position]
    R0 = [float(x) for x in np.asarray(rod.base_rotation).reshape(9)]

    def run(u0, q, load):
        sb = jax.vmap(rod.breakpoints)(q, load)  # (N, K+1)
        h = (sb[:, 1:] - sb[:, :-1]).T  # (K, N)
        f = load.distributed_force + rod.weight_per_length  # (N, 3)
        c = [h * k for k in inv_bt]  # h / K_BT,j
        dn = [-h * f[None, :, j] for j in range(3)]  # h n'
        one = jnp.ones(q.shape[0], u0.dtype)
        rows = tuple([one * x for x in p0 + R0] + [u0[:, i] for i in range(6)])

        def segment(rows, xs):
            h, c0, c1, c2, dn0, dn1, dn2 = xs

            def vf(y):
                R, n, m = y[3:12], y[12:15], y[15:18]
                ux = c0 * (R[0] * m[0] + R[3] * m[1] + R[6] * m[2])
                uy = c1 * (R[1] * m[0] + R[4] * m[1] + R[7] * m[2])
                uz = c2 * (R[2] * m[0] + R[5] * m[1] + R[8] * m[2])
                dp = [h * R[2], h * R[5], h * R[8]]
                dR = []
                for i in range(3):
                    r1, r2, r3 = R[3 * i], R[3 * i + 1], R[3 * i + 2]
                    dR += [uz * r2 - uy * r3, ux * r3 - uz * r1, uy * r1 - ux * r2]
                dm = [n[1] * dp[2] - n[2] * dp[1], n[2] * dp[0] - n[0] * dp[2],
                      n[0] * dp[1] - n[1] * dp[0]]
                return tuple(dp + dR + [dn0, dn1, dn2] + dm)

            return _rk4(vf, rows, steps), None

        rows, _ = jax.lax.scan(segment, rows, (h, *c, *dn))
        return jnp.stack(rows, axis=1)

    return jax.jit(run)


def _measure(name, fns, args, repeats):
    """Check `fns` agree with `fns["vmap"]` on `args`, time them interleaved and
    print and return the medians (µs per element) with the ratios to `hand`."""
    import numpy as np

    N = args[0].shape[0]
    ref = np.asarray(fns["vmap"](*args))
    worst = 0.0
    for key, fn in fns.items():
        diff = float(np.max(np.abs(np.asarray(fn(*args)) - ref)))
        if not diff < 1e-9:
            raise AssertionError(f"{name} {key}: differs from vmap by {diff}")
        worst = max(worst, diff)
    times = {k: [] for k in fns}
    for _ in range(repeats):
        for key, fn in fns.items():
            times[key].append(_time(fn, args))
    us = {k: float(np.median(v)) / N * 1e6 for k, v in times.items()}
    print(f"{name:7s} " + "  ".join(
        f"{k} {us[k]:7.1f} us ({us[k] / us['hand']:.2f}x)" for k in us)
        + f"  [max |diff| vs vmap {worst:.1e}]", flush=True)
    return {"us_per_element": us, "ratio_to_hand": {k: us[k] / us["hand"] for k in us}}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--batch", type=int, default=128)
    parser.add_argument("--steps", type=int, default=32)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--json", type=Path, default=HERE / "results" / "kernels.json")
    args = parser.parse_args(argv)
    _setup()
    import jax
    import jax.numpy as jnp
    import numpy as np

    import ctr_jax
    from ctr_jax import Load, workspace
    from ctr_jax._core.integrate import (
        FixedStep,
        _uses_rows_kernel,
        integrate,
        integrate_batch,
    )
    from ctr_jax._workspace_demo import demo_robot

    base = ctr_jax.load_robot("table5_1")
    N = args.batch
    integ = FixedStep(steps_per_segment=args.steps, batched=True)
    results = {"batch": N, "steps_per_segment": args.steps, "models": {}}
    for name, model, hand in (("free", base.free_space(), hand_free),
                              ("loaded", base, hand_loaded)):
        load = Load()
        q = jnp.asarray(workspace.draw_actuations(model, N, scheme="random", seed=0))
        L = jax.tree.map(lambda a: jnp.broadcast_to(a, (N, *jnp.shape(a))), load)
        u0 = jax.vmap(lambda qq: model.initial_guess(qq, load))(q) + 0.1
        fns = {
            "vmap": jax.jit(jax.vmap(lambda u, qq, ll: integrate(model, integ, u, qq, ll)[0])),
            "rows": jax.jit(lambda u, qq, ll: integrate_batch(model, integ, u, qq, ll)),
            "hand": (lambda f: (lambda u, qq, ll: f(u, qq)))(hand(model, args.steps)),
        }
        results["models"][name] = _measure(name, fns, (u0, q, L), args.repeats)

    # The rod: no actuation, the unknowns (proximal force and moment) drawn at random.
    demo, load, _, _ = demo_robot()
    rod = demo.rod
    assert _uses_rows_kernel(rod, integ)  # integrate_batch runs its rows
    rng = np.random.default_rng(0)
    u0 = jnp.asarray(np.concatenate(
        [rng.normal(0.0, 0.05, (N, 3)), rng.normal(0.0, 0.02, (N, 3))], axis=1))
    q = jnp.zeros((N, rod.num_actuators))
    L = jax.tree.map(lambda a: jnp.broadcast_to(a, (N, *jnp.shape(a))), load)
    fns = {
        "vmap": jax.jit(jax.vmap(lambda u, qq, ll: integrate(rod, integ, u, qq, ll)[0])),
        "rows": jax.jit(lambda u, qq, ll: integrate_batch(rod, integ, u, qq, ll)),
        "hand": hand_rod(rod, load, args.steps),
    }
    results["models"]["rod"] = _measure("rod", fns, (u0, q, L), args.repeats)
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(results, indent=2) + "\n")
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
