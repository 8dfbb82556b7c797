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
PARTS = ("v", "snap", "tendon", "loop")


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


def snap_crossing(step_deg=2.0, stop_deg=300.0):
    """The snap guard on a trajectory that crosses an instability: the two-tube robot of
    Table 3.1, its inner tube rotated from 0 towards -300° at the base (the relative
    rotation passes the fold of 3.2.8 near 194°, where the equilibrium branch ends and
    the robot snaps). The commanded tip frames are the followed branch's own
    (`equilibria.follow_path`) up to the fold, then continued by the branch's last
    frame increment (`control.continued_frames`: a smooth command, as an operator's
    hand would give), so the controller (full pose, damping 1, three iterations per
    pose) is asked to carry on across the fold."""
    import jax.numpy as jnp
    import numpy as np

    import ctr_jax
    from ctr_jax import control
    from ctr_jax.equilibria import follow_path

    robot = ctr_jax.load_robot("table3_1")
    angles = -np.radians(np.arange(0.0, stop_deg, step_deg))
    qs = jnp.stack([jnp.array([a, 0.0, 0.0, 0.0]) for a in angles])
    path = follow_path(robot, qs)
    k_snap = path.snap_indices[0]
    cmd_p, cmd_R = control.continued_frames(path.tip_position, path.solutions.tip_rotation,
                                            k_snap)
    ctrl = control.ResolvedRates.for_robot(robot, damping=1.0)
    state = ctrl.init(qs[0])
    state, trace = control.track(ctrl, state, cmd_p, cmd_R, iterations_per_pose=3)
    acc = np.asarray(trace.accepted)
    first_refused = int(np.flatnonzero(~acc)[0]) if np.any(~acc) else None
    # The open-loop robot (the actuation path itself) snaps at the fold; the loop's tip
    # path should have no such jump.
    tips = np.asarray(path.tip_position)
    open_jump = float(np.linalg.norm(tips[k_snap] - tips[k_snap - 1]) * 1e3)
    loop_tips = np.asarray(trace.tip_position)
    loop_step = float(np.max(np.linalg.norm(np.diff(loop_tips, axis=0), axis=1)) * 1e3)
    err = np.asarray(trace.position_error)
    res = {
        "fold_deg": float(np.degrees(-angles[k_snap])),
        "poses": int(angles.size),
        "first_refused_pose": first_refused,
        "first_refused_deg": (None if first_refused is None
                              else float(np.degrees(-angles[first_refused]))),
        "refused_poses": int(np.sum(~acc)),
        "refused_as_snap": int(np.sum(np.asarray(trace.snapped))),
        "refused_not_converged": int(np.sum(~np.asarray(trace.converged))),
        "open_loop_tip_jump_at_fold_mm": open_jump,
        "loop_largest_tip_step_mm": loop_step,
        "position_error_mm_final": float(np.asarray(trace.position_error)[-1] * 1e3),
        "position_error_mm_max_before_fold": float(err[:k_snap - 2].max() * 1e3),
        "nan_commands": int(np.sum(~np.isfinite(np.asarray(trace.q)))),
    }
    return res, angles, path, trace


def snap_figure(angles, path, trace, res, out):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    deg = -np.degrees(angles)
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4))
    a.plot(deg, deg, "k--", lw=1, label="commanded path (inner tube)")
    a.plot(deg, -np.degrees(np.asarray(trace.q)[:, 0]), "r", label="controller")
    a.axvline(res["fold_deg"], color="0.5", lw=1)
    a.text(res["fold_deg"], 10, " fold", color="0.4")
    a.set_xlabel("inner-tube rotation along the path (deg)")
    a.set_ylabel("inner-tube rotation set by the loop (deg)")
    a.legend(loc="upper left")
    b.semilogy(deg, np.maximum(np.asarray(trace.position_error) * 1e3, 1e-6), "b")
    refused = ~np.asarray(trace.accepted)
    b.plot(deg[refused], np.maximum(np.asarray(trace.position_error)[refused] * 1e3, 1e-6),
           "kx", ms=4, label="step refused (no equilibrium near the followed one)")
    b.set_xlabel("inner-tube rotation along the path (deg)")
    b.set_ylabel("tip position error (mm)")
    b.legend(loc="upper left")
    fig.suptitle("Snap guard, Table 3.1 robot: the steps across the fold are refused;\nthe "
                 f"open-loop robot's tip jumps {res['open_loop_tip_jump_at_fold_mm']:.0f} mm "
                 f"there, the loop's largest tip step is "
                 f"{res['loop_largest_tip_step_mm']:.1f} mm")
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)


def tendon_circle(poses=120, radius=3e-3):
    """A tendon robot tracking a circle with tensions: the prototype of 4.4.1 with its
    two straight tendons (`benchmarks/robots/tendon_two_straight.toml`), starting at
    (1, 1) N, its tip commanded around a circle of `radius` in the plane across the base
    axis (tip x and y in its own frame tracked, the axial coordinate free: two
    actuators), tensions kept ≥ 0 by the controller's limits."""
    import jax.numpy as jnp
    import numpy as np

    import ctr_jax
    from ctr_jax import control

    robot = ctr_jax.load_robot(HERE / "robots" / "tendon_two_straight.toml")
    W0 = jnp.array([1e6, 1e6, 0.0, 0.0, 0.0, 0.0])
    ctrl0 = control.ResolvedRates.for_robot(robot, position_only=True, damping=1.0)
    ctrl = control.ResolvedRates(robot, tracking_weight=W0, terms=ctrl0.terms)
    q0 = jnp.array([1.0, 1.0])
    state = ctrl.init(q0)
    p0 = np.asarray(state.solution.tip_position)
    R0 = np.asarray(state.solution.tip_rotation)
    t = np.linspace(0.0, 2 * np.pi, poses)
    # Around a centre 3 mm inward (towards the straight robot) from the start.
    centre = p0 - radius * R0[:, 0]
    cmd = centre + radius * (np.cos(t)[:, None] * R0[:, 0] + np.sin(t)[:, None] * R0[:, 1])
    state, trace = control.track(ctrl, state, cmd, iterations_per_pose=3)
    # The error in the tracked directions (the tip's own x and y).
    p = np.asarray(trace.tip_position)
    lateral = np.einsum("ij,ti->tj", R0[:, :2], cmd - p)
    err = np.linalg.norm(lateral, axis=1)
    q = np.asarray(trace.q)
    return {
        "poses": poses,
        "radius_mm": radius * 1e3,
        "lateral_error_mm_mean": float(err.mean() * 1e3),
        "lateral_error_mm_max": float(err.max() * 1e3),
        "lateral_error_mm_max_after_5": float(err[5:].max() * 1e3),
        "tension_min_N": float(q.min()),
        "tension_max_N": float(q.max()),
        "accepted": float(np.mean(np.asarray(trace.accepted))),
    }, cmd, trace, R0


def tendon_figure(cmd, trace, R0, out):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    p = np.asarray(trace.tip_position)
    c2 = (cmd @ R0[:, :2]) * 1e3
    p2 = (p @ R0[:, :2]) * 1e3
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4))
    a.plot(c2[:, 0], c2[:, 1], "k--", label="commanded")
    a.plot(p2[:, 0], p2[:, 1], "r", label="tip")
    a.set_aspect("equal")
    a.set_xlabel("tip x (mm, start frame)")
    a.set_ylabel("tip y (mm, start frame)")
    a.legend()
    q = np.asarray(trace.q)
    b.plot(q[:, 0], label="tendon 1 (x = 8 mm)")
    b.plot(q[:, 1], label="tendon 2 (y = 8 mm)")
    b.set_xlabel("pose")
    b.set_ylabel("tension (N)")
    b.legend()
    fig.suptitle("Tendon prototype, two straight tendons: a 3 mm circle by resolved rates")
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--json", default=str(HERE / "results" / "control.json"))
    p.add_argument("--figure", default=str(HERE / "results" / "figure_5_4.png"))
    p.add_argument("--parts", nargs="+", choices=PARTS, default=list(PARTS),
                   help="what to run (the JSON keeps the other parts' last results)")
    args = p.parse_args()
    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    import ctr_jax

    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    robot = ctr_jax.load_robot("table5_1")
    q0 = jnp.array([0.3, -0.5, 0.8, -0.25, -0.17, -0.05])
    path = Path(args.json)
    results = json.loads(path.read_text()) if path.exists() else {}
    out_dir = Path(args.figure).parent
    out_dir.mkdir(parents=True, exist_ok=True)
    if "v" in args.parts:
        results["figure_5_4"] = {}
        runs = []
        for label, load in (("no load", ctr_jax.Load()),
                            ("0.4 N tip force in -z",
                             ctr_jax.Load(tip_force=(0.0, 0.0, -0.4)))):
            _, cmd, trace, res = trace_v(robot, load, q0)
            results["figure_5_4"][label] = res
            runs.append((label, load, cmd, trace))
            print(f"V trace, {label}: " + ", ".join(f"{k} {v:.4g}" for k, v in res.items()),
                  flush=True)
        figure(robot, runs, args.figure)
    if "snap" in args.parts:
        res, angles, fpath, trace = snap_crossing()
        results["snap_guard"] = res
        snap_figure(angles, fpath, trace, res, out_dir / "snap_guard.png")
        print("snap guard: " + ", ".join(f"{k} {v}" for k, v in res.items()), flush=True)
    if "tendon" in args.parts:
        res, cmd, trace, R0 = tendon_circle()
        results["tendon_circle"] = res
        tendon_figure(cmd, trace, R0, out_dir / "tendon_circle.png")
        print("tendon circle: " + ", ".join(f"{k} {v:.4g}" for k, v in res.items()),
              flush=True)
    if "loop" not in args.parts:
        path.write_text(json.dumps(results, indent=2) + "\n")
        print(f"wrote {args.json}")
        return
    results["loop_rate"] = {}
    for name, q in (("table5_1", q0), ("table5_3", None)):
        r = ctr_jax.load_robot(name)
        if q is None:
            q = r.actuation_from_unit(jnp.full(r.num_actuators, 0.5))
        res = loop_rate(r, q)
        results["loop_rate"][name] = res
        print(f"loop {name}: " + ", ".join(f"{k} {v:.4g}" for k, v in res.items()),
              flush=True)
    Path(args.json).write_text(json.dumps(results, indent=2) + "\n")
    print(f"wrote {args.json}" + (f" and {args.figure}" if "v" in args.parts else ""))


if __name__ == "__main__":
    sys.exit(main())
