"""Real-time factor of the tendon prototype's dynamics, and batched schedules.

    taskset -c 0 python benchmarks/dynamics_realtime.py [--duration 1.0] [--batch 8]
        [--models point_moment coupled] [--grids 16 24]
        [--json benchmarks/results/dynamics_realtime.json]

Robot: the prototype of 4.4.1 (`tendon_prototype`: 0.242 m spring-steel backbone, six
tendons), mass 47.9 g/m from its measured weight, drag 1 N·s/m², both tendon models.
Motion: the helical tendon (5) pulled to 1 N over a 50 ms ramp and held, from rest under
the robot's weight. Grid: 16 and 24 RK4 steps along the robot. Time steps: 1 ms, 2 ms
and 5 ms, each shot in the default number of stretches (`shooting_blocks`: at 1 ms the
robot spans 17.2 bending decay lengths of a step, so 4 stretches), and at 2 ms also by
single shooting (12.2 decay lengths), for comparison.

Measured (float64, one process, pinned to one core by `taskset`): the first call
(compile) apart, then the median of 3 warm calls (`block_until_ready`); the real-time
factor is simulated time over warm wall time (> 1: faster than real time); whether every
step converged and the mean Newton iterations (Jacobians) per step. Then a batch of
schedules (tensions 0.25 … 2 N on the helical tendon) under `jax.vmap` against the same
schedules one after another.
"""

import argparse
import json
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import ctr_jax as cj  # noqa: E402
from ctr_jax.dynamics import BDFAlpha, DynamicTendonRobot, shooting_blocks, simulate  # noqa: E402,E501


def timed(fn, repeat=3):
    t0 = time.perf_counter()
    out = jax.block_until_ready(fn())
    first = time.perf_counter() - t0
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t0)
    return out, first, float(np.median(times))


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=1.0)
    parser.add_argument("--batch", type=int, default=8)
    parser.add_argument("--models", nargs="+", default=["point_moment", "coupled"])
    parser.add_argument("--grids", nargs="+", type=int, default=[16, 24])
    parser.add_argument("--json", default="benchmarks/results/dynamics_realtime.json")
    args = parser.parse_args()

    proto = cj.load_robot("tendon_prototype")
    results = {"duration_s": args.duration, "runs": [], "batch": {}}
    unit = jnp.zeros(6).at[4].set(1.0)

    def schedule(peak):
        return lambda t: peak * unit * jnp.minimum(t / 0.05, 1.0)

    for model in args.models:
        dyn = DynamicTendonRobot.from_robot(proto.with_tendon_model(model), drag=1.0)
        for steps in args.grids:
            for dt, blocks in ((1e-3, None), (2e-3, None), (2e-3, 1), (5e-3, None)):
                run = lambda: simulate(dyn, duration=args.duration, dt=dt, steps=steps,  # noqa: E731
                                       tension=schedule(1.0), blocks=blocks)
                tr, first, warm = timed(run)
                row = {
                    "model": model, "steps": steps, "dt_s": dt,
                    "blocks": shooting_blocks(dyn, BDFAlpha(dt), steps, blocks),
                    "compile_and_first_s": first, "warm_s": warm,
                    "real_time_factor": args.duration / warm,
                    "converged": bool(np.all(tr.converged)),
                    "newton_iterations_mean": float(np.mean(tr.iterations[1:])),
                    "ms_per_step": 1e3 * warm / (tr.t.shape[0] - 1),
                }
                results["runs"].append(row)
                print(f"{model:12s} {steps:2d} steps  dt {1e3 * dt:5.2f} ms "
                      f"{row['blocks']} stretch(es): warm {warm:6.3f} s "
                      f"for {args.duration} s -> {row['real_time_factor']:5.2f}x real time "
                      f"({row['ms_per_step']:.2f} ms/step, {row['newton_iterations_mean']:.2f} "
                      f"Newton it.), converged {row['converged']}, first call {first:.1f} s",
                      flush=True)

    # A batch of schedules: vmap against a loop (point-moment model, 16 steps, 5 ms).
    dyn = DynamicTendonRobot.from_robot(proto.with_tendon_model("point_moment"), drag=1.0)
    peaks = jnp.linspace(0.25, 2.0, args.batch)

    def batched():
        return jax.vmap(lambda p: simulate(dyn, duration=args.duration, dt=5e-3, steps=16,
                                           tension=schedule(p)).tip_position)(peaks)

    def looped():
        return jnp.stack([simulate(dyn, duration=args.duration, dt=5e-3, steps=16,
                                   tension=schedule(p)).tip_position for p in peaks])

    tips_b, first_b, warm_b = timed(batched)
    tips_l, first_l, warm_l = timed(looped)
    results["batch"] = {
        "schedules": args.batch, "vmap_warm_s": warm_b, "loop_warm_s": warm_l,
        "vmap_compile_and_first_s": first_b, "speedup": warm_l / warm_b,
        "max_difference_m": float(jnp.max(jnp.abs(tips_b - tips_l))),
        "all_finite": bool(jnp.all(jnp.isfinite(tips_b))),
    }
    print(f"batch of {args.batch} schedules: vmap {warm_b:.3f} s, loop {warm_l:.3f} s "
          f"({warm_l / warm_b:.2f}x), max difference {results['batch']['max_difference_m']:.1e} m")
    with open(args.json, "w") as f:
        json.dump(results, f, indent=1)
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
