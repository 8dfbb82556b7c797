"""Latency and batched throughput of the tendon-robot models (dissertation, ch. 4).

The prototype of section 4.4.1 (0.242 m spring-steel backbone, self-weight 0.47 N/m)
with one straight tendon (Table 4.1, tendon 1, 2.94 N) or one helical tendon (tendon 5,
4.91 N), under the coupled model (eq. 4.17, Kirchhoff backbone) and the point-moment
model (section 4.2.8). For each case:

- compile: first call minus a compiled call (tracing + XLA compilation), s;
- cold: a compiled solve from the model's straight-robot guess, ms (median);
- warm: a compiled solve warm-started from the solution at a 1 % different tension, ms;
- batch: `jax.vmap` of the solve over random tensions in [0, 1.5 τ], solves/s.

Then the six-tendon prototype of `robots/tendon_prototype.toml` (both models): the
compile time of the first `solve` split into tracing (`jax.jit(f).lower`) and XLA
compilation (`.compile()`), wall and process CPU seconds (on a loaded machine the CPU
seconds are the steadier number), and the batched throughput of
`jax.jit(jax.vmap(lambda q: solve(model, q, dense=False)))` over random tensions.

Run: `python benchmarks/tendon.py [--batch 256] [--repeats 20] [--skip-prototype]`.
Runs in float64 on whatever device JAX picks; numbers are noisy (±30 % for single
calls).
"""

import argparse
import time

import jax

jax.config.update("jax_enable_x64", True)

import equinox as eqx  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from ctr_jax import Load, Rod, load_robot, solve  # noqa: E402
from ctr_jax.models.tendon import HelicalRoute, StraightRoute, TendonRobot  # noqa: E402


def prototype(route, tendon_model):
    rod = Rod.from_material(
        0.242, 0.8e-3, 210e9, poisson_ratio=0.3125, weight_per_length=(-0.47, 0.0, 0.0)
    )
    return TendonRobot(rod, [route], tendon_model=tendon_model, cross_section_radius=0.01)


def _block(sol):
    return jax.block_until_ready(sol)


def _median_time(fn, repeats):
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        _block(fn())
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def bench(name, model, tension, batch, repeats):
    load = Load()
    q = jnp.array([tension])
    t0 = time.perf_counter()
    sol = _block(solve(model, q, load))
    first = time.perf_counter() - t0
    assert bool(sol.converged), f"{name}: did not converge"
    cold = _median_time(lambda: solve(model, q, load), repeats)
    guess = solve(model, q * 0.99, load).unknowns
    warm = _median_time(lambda: solve(model, q, load, guess=guess), repeats)
    warm_iters = int(solve(model, q, load, guess=guess).iterations)

    def batched(qs):
        return _batched_tips(model, qs, load)

    qs = jnp.asarray(
        np.random.default_rng(0).uniform(0.0, 1.5 * tension, size=(batch, 1))
    )
    t0 = time.perf_counter()
    tips = _block(batched(qs))
    batch_first = time.perf_counter() - t0
    batch_time = _median_time(lambda: batched(qs), max(3, repeats // 5))
    ok = int(np.sum(np.all(np.isfinite(np.asarray(tips)), axis=1)))
    return {
        "case": name,
        "tension": tension,
        "iters": int(sol.iterations),
        "compile_s": first - cold,
        "cold_ms": 1e3 * cold,
        "warm_ms": 1e3 * warm,
        "warm_iters": warm_iters,
        "batch_compile_s": batch_first - batch_time,
        "batch_per_s": batch / batch_time,
        "batch_ok": f"{ok}/{batch}",
    }


@eqx.filter_jit
def _batched_tips(model, qs, load):
    return jax.vmap(lambda qq: solve(model, qq, load).tip_position)(qs)


def largest_converging_tension(model, tensions, load):
    """The largest tension of `tensions` below the first one that fails to converge
    from a cold start (NaN tip), and that first failure."""
    tips = np.asarray(_batched_tips(model, jnp.asarray(tensions)[:, None], load))
    ok = np.all(np.isfinite(tips), axis=1)
    failed = [t for t, c in zip(tensions, ok) if not c]
    first_fail = min(failed) if failed else None
    good = [t for t in tensions if first_fail is None or t < first_fail]
    return (max(good) if good else None), first_fail


def _clock():
    return time.perf_counter(), time.process_time()


def _split_compile(fn, arg):
    """(trace wall, trace cpu, compile wall, compile cpu, compiled) of `jax.jit(fn)`."""
    w0, c0 = _clock()
    lowered = jax.jit(fn).lower(arg)
    w1, c1 = _clock()
    compiled = lowered.compile()
    w2, c2 = _clock()
    return w1 - w0, c1 - c0, w2 - w1, c2 - c1, compiled


def bench_prototype(tendon_model, batch, repeats):
    """Compile split of the first solve and batched throughput, 6-tendon prototype."""
    model = load_robot("tendon_prototype").with_tendon_model(tendon_model)
    q = jnp.asarray([0.0, 0.0, 0.0, 0.0, 4.91, 0.0])
    tw, tc, cw, cc, single = _split_compile(
        lambda qq: solve(model, qq, dense=False).tip_position, q
    )
    _block(single(q))
    rng = np.random.default_rng(0)
    qs = jnp.asarray(rng.uniform(0.0, 3.0, (batch, 6)) * (rng.uniform(size=(batch, 6)) < 0.4))
    btw, btc, bcw, bcc, batched = _split_compile(
        jax.vmap(lambda qq: solve(model, qq, dense=False).tip_position), qs
    )
    tips = _block(batched(qs))
    batch_time = _median_time(lambda: batched(qs), max(3, repeats // 5))
    ok = int(np.sum(np.all(np.isfinite(np.asarray(tips)), axis=1)))
    return {
        "case": f"prototype / {tendon_model}",
        "trace": f"{tw:.1f} ({tc:.1f})",
        "xla": f"{cw:.1f} ({cc:.1f})",
        "batch_trace": f"{btw:.1f} ({btc:.1f})",
        "batch_xla": f"{bcw:.1f} ({bcc:.1f})",
        "batch_per_s": batch / batch_time,
        "batch_ok": f"{ok}/{batch}",
    }


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument(
        "--tension-scan", action="store_true",
        help="also find the largest tension that converges (straight tendon 1)",
    )
    parser.add_argument(
        "--skip-prototype", action="store_true",
        help="skip the six-tendon prototype (compile split and batched throughput)",
    )
    args = parser.parse_args()
    straight = StraightRoute([0.008, 0.0])
    helical = HelicalRoute(0.008, 1.0 / 0.242, 0.0)
    cases = [
        ("straight / coupled", prototype(straight, "coupled"), 2.94),
        ("straight / point moment", prototype(straight, "point_moment"), 2.94),
        ("helical / coupled", prototype(helical, "coupled"), 4.91),
        ("helical / point moment", prototype(helical, "point_moment"), 4.91),
    ]
    print(f"device: {jax.devices()[0]}, batch {args.batch}, float64")
    rows = [bench(n, m, t, args.batch, args.repeats) for n, m, t in cases]
    header = (
        f"{'case':<24}{'τ (N)':>7}{'iters':>6}{'compile s':>10}{'cold ms':>9}"
        f"{'warm ms':>9}{'(iters)':>8}{'batch compile s':>16}{'solves/s':>10}{'ok':>9}"
    )
    print(header)
    print("-" * len(header))
    for r in rows:
        print(
            f"{r['case']:<24}{r['tension']:>7.2f}{r['iters']:>6d}{r['compile_s']:>10.1f}"
            f"{r['cold_ms']:>9.2f}{r['warm_ms']:>9.2f}{r['warm_iters']:>8d}"
            f"{r['batch_compile_s']:>16.1f}{r['batch_per_s']:>10.0f}{r['batch_ok']:>9}"
        )
    if not args.skip_prototype:
        proto = [bench_prototype(tm, args.batch, args.repeats) for tm in
                 ("coupled", "point_moment")]
        print()
        print("six-tendon prototype; seconds wall (process CPU):")
        header = (
            f"{'case':<26}{'trace s':>12}{'XLA s':>13}{'batch trace s':>15}"
            f"{'batch XLA s':>14}{'solves/s':>10}{'ok':>9}"
        )
        print(header)
        print("-" * len(header))
        for r in proto:
            print(
                f"{r['case']:<26}{r['trace']:>12}{r['xla']:>13}{r['batch_trace']:>15}"
                f"{r['batch_xla']:>14}{r['batch_per_s']:>10.0f}{r['batch_ok']:>9}"
            )
    base = rows[1]["cold_ms"]
    if args.tension_scan:
        grid = [float(x) for x in range(5, 5 * (args.batch + 1), 5)][: args.batch]
        for name, model, _ in cases[:1] + cases[2:3]:
            for label, load in (
                ("self-weight", Load()),
                ("self-weight + 0.196 N tip load along -x", Load(tip_force=(-0.196, 0, 0))),
            ):
                best, fail = largest_converging_tension(model, grid, load)
                print(
                    f"{name}, {label}: converges up to {best} N "
                    f"(first failure on the 5 N grid: {fail} N)"
                )
    print(
        "coupled / point-moment cold-latency ratio: "
        f"straight {rows[0]['cold_ms'] / base:.2f}, "
        f"helical {rows[2]['cold_ms'] / rows[3]['cold_ms']:.2f}"
    )


if __name__ == "__main__":
    main()
