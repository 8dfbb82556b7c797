"""Resolved-rate control: the "V" trace of Figure 5.4 and the control-loop rate.

    python benchmarks/control.py [--json benchmarks/results/control.json]
                                 [--figure benchmarks/results/figure_5_4.png]

- **Figure 5.4**: the Table 5.1 robot's tip traces the letter "V" (20 mm wide, 20 mm
  deep, in the plane across the base axis) by damped-least-squares resolved rates
  (`ctr_jax.control`, position tracking, the dissertation's weights with damping
  factor 1 instead of 40, three iterations per commanded pose), with no load
  and under a constant 0.4 N tip force in −z. The figure shows the tubes (inner red,
  middle blue, outer black) at five instants of each trace and the commanded against
  the achieved tip path; the JSON has the tracking errors (mean and max, mm).
- **Loop rate**: one full iteration (DLS step from the current solution, a warm solve
  at the new actuation with J and C, the snap guard), jitted, pinned to one core:
  median and 99th-percentile latency and iterations per second, for the Table 5.1
  and the Table 5.3 robots.
"""

import argparse
import json
import os
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def v_path(p0, R0, width=0.02, depth=0.02, samples=90):
    """Waypoints of a V in the tip's initial x-y plane: from the top left down to the
    bottom and up to the top right, starting at the tip."""
    import numpy as np

    ex, ey = R0[:, 0], R0[:, 1]
    corners = [p0, p0 + 0.5 * width * ex - depth * ey, p0 + width * ex]
    out = []
    for a, b in zip(corners[:-1], corners[1:]):
        t = np.linspace(0.0, 1.0, samples // 2, endpoint=False)[:, None]
        out.append(a + t * (b - a))
    out.append(corners[-1][None])
    return np.concatenate(out)


def trace_v(robot, load, q0):
    import numpy as np

    from ctr_jax import control

    ctrl = control.ResolvedRates.for_robot(robot, load, position_only=True, damping=1.0)
    state = ctrl.init(q0)
    p0 = np.asarray(state.solution.tip_position)
    R0 = np.asarray(state.solution.tip_rotation)
    # Orientation in the base frame of the V: the plane across the base axis z.
    frame = np.eye(3)
    path = v_path(p0, frame)
    del R0
    _, trace = control.track(ctrl, state, path, iterations_per_pose=3)
    err = np.asarray(trace.position_error)
    return ctrl, path, trace, {
        "poses": int(path.shape[0]),
        "iterations_per_pose": 3,
        "position_error_mm_mean": float(err.mean() * 1e3),
        "position_error_mm_max": float(err.max() * 1e3),
        "position_error_mm_max_after_5": float(err[5:].max() * 1e3),
        "accepted": float(np.mean(np.asarray(trace.accepted))),
        "snapped": int(np.sum(np.asarray(trace.snapped))),
    }


def figure(robot, runs, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from ctr_jax.plot import draw_track

    fig, axes = plt.subplots(1, len(runs), figsize=(6 * len(runs), 6),
                             subplot_kw={"projection": "3d"})
    for ax, (title, load, cmd, trace) in zip(np.atleast_1d(axes), runs):
        draw_track(ax, robot, load, trace, cmd)
        ax.set_title(title)
    fig.suptitle('Figure 5.4: the Table 5.1 robot traces a "V" (inner red, middle blue, '
                 "outer black)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def loop_rate(robot, q0, iterations=300):
    import equinox as eqx
    import jax
    import jax.numpy as jnp
    import numpy as np

    from ctr_jax import control

    ctrl = control.ResolvedRates.for_robot(robot, position_only=True)
    state = ctrl.init(q0)
    step = eqx.filter_jit(ctrl.step)
    p0 = state.solution.tip_position
    R0 = state.solution.tip_rotation
    # A slow circle of 5 mm radius across the base axis.
    angles = np.linspace(0.0, 2 * np.pi, iterations)
    cmds = np.asarray(p0) + 5e-3 * np.stack([np.cos(angles) - 1, np.sin(angles),
                                             0 * angles], axis=1)
    t0 = time.perf_counter()
    state, _ = step(state, jnp.asarray(cmds[0]), R0)
    jax.block_until_ready(state.q)
    compile_s = time.perf_counter() - t0
    times, accepted = [], 0
    for c in cmds:
        t0 = time.perf_counter()
        state, info = step(state, jnp.asarray(c), R0)
        jax.block_until_ready(state.q)
        times.append(time.perf_counter() - t0)
        accepted += bool(info.accepted)
    times = np.asarray(times[10:])
    return {
        "median_us": float(np.median(times) * 1e6),
        "p99_us": float(np.percentile(times, 99) * 1e6),
        "rate_hz": float(1.0 / np.median(times)),
        "compile_s": compile_s,
        "accepted": accepted / len(cmds),
        "steps_per_segment": getattr(robot.default_integrator(), "steps_per_segment", None),
    }


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--json", default=str(HERE / "results" / "control.json"))
    p.add_argument("--figure", default=str(HERE / "results" / "figure_5_4.png"))
    args = p.parse_args()
    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    import ctr_jax

    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    robot = ctr_jax.load_robot("table5_1")
    q0 = jnp.array([0.3, -0.5, 0.8, -0.25, -0.17, -0.05])
    results = {"figure_5_4": {}, "loop_rate": {}}
    runs = []
    for label, load in (("no load", ctr_jax.Load()),
                        ("0.4 N tip force in -z", ctr_jax.Load(tip_force=(0.0, 0.0, -0.4)))):
        _, cmd, trace, res = trace_v(robot, load, q0)
        results["figure_5_4"][label] = res
        runs.append((label, load, cmd, trace))
        print(f"V trace, {label}: " + ", ".join(f"{k} {v:.4g}" for k, v in res.items()),
              flush=True)
    Path(args.figure).parent.mkdir(parents=True, exist_ok=True)
    figure(robot, runs, args.figure)
    for name, q in (("table5_1", q0), ("table5_3", None)):
        r = ctr_jax.load_robot(name)
        if q is None:
            q = r.actuation_from_unit(jnp.full(r.num_actuators, 0.5))
        res = loop_rate(r, q)
        results["loop_rate"][name] = res
        print(f"loop {name}: " + ", ".join(f"{k} {v:.4g}" for k, v in res.items()),
              flush=True)
    Path(args.json).write_text(json.dumps(results, indent=2) + "\n")
    print(f"wrote {args.json} and {args.figure}")


if __name__ == "__main__":
    sys.exit(main())
