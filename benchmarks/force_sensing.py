"""Force sensing from deflection (§5.4): Figures 5.8–5.10 and the filter's consistency.

    python benchmarks/force_sensing.py [--runs 200] [--out benchmarks/results]

- `figure_5_8.png`: the planar prototype of §5.4.3 at μ_τ = (120, −60) mN m; σ and 3σ
  ellipses of the tip from Σ_τ = I (mN m)² (left) and from Σ_F = 100 I mN² (right).
- `figure_5_9.png`: simulation (a), the tip force jumps 0 → (30, 30) mN while the
  actuators move; Q of eq. 5.50 (left) and the mean of 10 measurements with Q/10 (right).
- `figure_5_10.png`: simulation (b), fixed actuators, force ramped 0 → (100, 100) mN in
  (20, 20) mN steps in the stiff direction; Q (left) and 100 averaged, Q/100 (right).
  In 5.9 and 5.10: the true shape, the true force as an arrow at the tip (1 mm per
  mN), the σ/3σ ellipses of the estimated tip (blue) and of the estimated force
  vector's end (red).
- `force_sensing.json`: over `--runs` seeded runs of each case, the final and mean
  force errors and the 3σ coverage (how often the true force lies inside the
  estimate's 3σ ellipse; 98.9 % for a consistent filter), for the dissertation's fixed
  force prior, for a carried prior with process noise, and for the fixed prior with
  the actuation measurement used once (`actuation_in_update=False`); the 3-D estimate on the
  Table 5.1 robot and the tendon prototype (singular values of the position
  compliance and the force resolution a 0.1 mm tracker gives in each direction), with
  three sensor layouts: tip position, tip pose (6-DOF), tip and mid-length positions.
"""

import argparse
import json
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ARROW_MM_PER_MN = 1.0


def _setup():
    import jax

    jax.config.update("jax_enable_x64", True)


def figure_5_8(out):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    import ctr_jax
    from ctr_jax import sensing
    from ctr_jax.models.planar import dissertation_robot

    robot = dissertation_robot()
    q = np.array([0.120, -0.060])
    sol = ctr_jax.solve(robot, q, ctr_jax.Load())
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.5))
    cases = (("actuator uncertainty, $\\Sigma_\\tau = I$ (mN m)$^2$",
              dict(actuation_cov=1e-6 * np.eye(2))),
             ("force uncertainty, $\\Sigma_F = 100 I$ mN$^2$",
              dict(force_cov=1e-4 * np.eye(2))))
    summary = {}
    for ax, (title, cov) in zip(axes, cases):
        pc = sensing.pose_covariance(robot, q, kind="planar", **cov)
        ax.plot(1e3 * sol.position[:, 0], 1e3 * sol.position[:, 1], "k-", lw=2)
        for k, style in ((1, "b-"), (3, "b--")):
            e = sensing.ellipse(pc.mean[:2], pc.covariance[:2, :2], k)
            ax.plot(1e3 * e[:, 0], 1e3 * e[:, 1], style, lw=1, label=f"{k}σ")
        ax.set_aspect("equal")
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("y (mm)")
        ax.legend(loc="lower right")
        w = np.linalg.eigvalsh(np.asarray(pc.covariance[:2, :2]))
        summary["actuators" if "actuation_cov" in cov else "force"] = {
            "sigma_axes_mm": (1e3 * np.sqrt(w)).tolist(),
            "condition_number_of_axes": float(np.sqrt(w[1] / w[0])),
        }
    fig.suptitle("Figure 5.8: tip uncertainty of the planar prototype")
    fig.tight_layout()
    fig.savefig(out / "figure_5_8.png", dpi=120)
    plt.close(fig)
    return summary


def _case(name):
    from ctr_jax import sensing

    if name.startswith("a"):
        return sensing.force_jump_scenario(40)
    return sensing.force_ramp_scenario(4)


def _run(ekf, poses, tau, F, averaged, seed, Q):
    import numpy as np

    from ctr_jax import sensing

    z = sensing.noisy_measurements(poses, tau, Q, averaged=averaged, seed=seed)
    st = ekf.init(z[0])
    states = ekf.run(st, z[1:], Q / averaged)
    est = np.asarray(ekf.force(states))
    cov = np.asarray(ekf.force_covariance(states))
    err = est - F[1:]
    d2 = np.asarray(sensing.mahalanobis_squared(err, cov))
    return states, est, cov, err, d2, bool(np.all(np.asarray(states.converged)))


def figure_sim(out, name, cases, title, fname):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    import ctr_jax
    from ctr_jax import sensing
    from ctr_jax.models.planar import dissertation_robot

    robot = dissertation_robot()
    ekf = sensing.ForceEKF(robot)
    Q = sensing.dissertation_measurement_cov()
    tau, F = _case(name)
    poses = sensing.true_poses(robot, tau, F)
    fig, axes = plt.subplots(1, len(cases), figsize=(5 * len(cases), 5))
    every = max(1, (tau.shape[0] - 1) // 8)
    for ax, (label, averaged) in zip(axes, cases):
        states, est, cov, _, _, _ = _run(ekf, poses, tau, F, averaged, 1, Q)
        pcov = np.asarray(ekf.pose_covariance(states))
        pmean = np.asarray(ekf.pose(states))
        for t in range(1, tau.shape[0], every):
            sol = ctr_jax.solve(robot, tau[t], ctr_jax.Load(tip_force=(*F[t], 0.0)))
            xy = 1e3 * np.asarray(sol.position[:, :2])
            ax.plot(xy[:, 0], xy[:, 1], "k-", lw=1, alpha=0.6)
            tip = xy[-1]
            arrow = ARROW_MM_PER_MN * 1e3 * F[t]
            ax.annotate("", tip + arrow, tip, arrowprops=dict(arrowstyle="->", color="k"))
            for k, style in ((1, "-"), (3, "--")):
                e = 1e3 * sensing.ellipse(pmean[t - 1, :2], pcov[t - 1, :2, :2], k)
                ax.plot(e[:, 0], e[:, 1], "b" + style, lw=0.8)
                ef = sensing.ellipse(tip + ARROW_MM_PER_MN * 1e3 * est[t - 1],
                                     (ARROW_MM_PER_MN * 1e3) ** 2 * cov[t - 1], k)
                ax.plot(ef[:, 0], ef[:, 1], "r" + style, lw=0.8)
        ax.set_aspect("equal")
        ax.set_title(label, fontsize=10)
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("y (mm)")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(out / fname, dpi=120)
    plt.close(fig)


def consistency(runs):
    import numpy as np

    from ctr_jax import sensing
    from ctr_jax.models.planar import dissertation_robot

    robot = dissertation_robot()
    Q = sensing.dissertation_measurement_cov()
    filters = {
        "fixed prior (5.52)": sensing.ForceEKF(robot),
        "carried prior, W = 1 mN^2": sensing.ForceEKF(robot, force_process_cov=1e-6),
        "fixed prior, actuation used once": sensing.ForceEKF(robot,
                                                             actuation_in_update=False),
    }
    nominal = sensing.coverage_probability(2)
    table = {}
    for name, averaged in (("a", 1), ("a", 10), ("b", 1), ("b", 100)):
        tau, F = _case(name)
        poses = sensing.true_poses(robot, tau, F)
        for fname, ekf in filters.items():
            final, mean_err, inside, ok = [], [], [], True
            t0 = time.perf_counter()
            for seed in range(runs):
                _, _, _, err, d2, conv = _run(ekf, poses, tau, F, averaged, seed, Q)
                ok &= conv
                final.append(1e3 * np.linalg.norm(err[-1]))
                mean_err.append(1e3 * np.mean(np.linalg.norm(err, axis=1)))
                inside.append(np.mean(d2 <= 9.0))
            key = f"({name}) Q/{averaged}, {fname}"
            table[key] = {
                "runs": runs,
                "final_error_mN_mean": float(np.mean(final)),
                "final_error_mN_p90": float(np.percentile(final, 90)),
                "mean_error_mN": float(np.mean(mean_err)),
                "coverage_3sigma": float(np.mean(inside)),
                "nominal_coverage_3sigma": nominal,
                "all_converged": bool(ok),
                "seconds": time.perf_counter() - t0,
            }
            print(f"{key:48s} final |e| {table[key]['final_error_mN_mean']:6.2f} mN  "
                  f"mean |e| {table[key]['mean_error_mN']:6.2f} mN  3σ coverage "
                  f"{100 * table[key]['coverage_3sigma']:5.1f} % (nominal "
                  f"{100 * nominal:.1f} %)", flush=True)
    return table


def three_d(runs):
    """The filter on 3-D robots: a 0.1 mm tracker at the tip (and 1° in orientation
    for the 6-DOF case, and a second 0.1 mm tracker at mid-length), actuators measured
    to 1e-4 of their bounds, a constant tip force; the iterated EKF (Levenberg-Marquardt,
    eight relinearisations per step), carried force prior."""
    import jax.numpy as jnp
    import numpy as np

    import ctr_jax
    from ctr_jax import Load, sensing

    results = {}
    sigma_p, sigma_r = 1e-4, np.radians(1.0)
    layouts = (("tip position", "position", False), ("tip pose", "pose", False),
               ("tip and mid-length positions", "position", True))
    for name, q, F in (
        ("table5_1", None, np.array([0.01, -0.01, 0.005])),
        ("tendon_prototype", np.array([2.0, 0.0, 1.0, 0.0, 0.5, 0.0]),
         np.array([0.02, -0.02, 0.01])),
    ):
        robot = ctr_jax.load_robot(name)
        if q is None:
            q = np.asarray(robot.default_actuation())
        nq = robot.num_actuators
        try:
            lo, hi = (np.asarray(b) for b in robot.actuation_bounds())
            act_var = (1e-4 * np.where(np.isfinite(hi - lo), hi - lo, 1.0)) ** 2
        except NotImplementedError:
            act_var = np.full(nq, 1e-6)
        pc = sensing.pose_covariance(robot, q, Load(tip_force=tuple(F)), kind="position")
        s = np.linalg.svd(np.asarray(pc.compliance), compute_uv=False)
        _, _, Vt = np.linalg.svd(np.asarray(pc.compliance))
        sol = ctr_jax.solve(robot, jnp.asarray(q), Load(tip_force=tuple(F)))
        length = float(np.asarray(sol.s)[-1])
        entry = {
            "actuation": np.asarray(q).tolist(),
            "true_force_N": F.tolist(),
            "compliance_singular_values_m_per_N": s.tolist(),
            "force_directions": Vt.tolist(),
            "single_measurement_force_sigma_N": (sigma_p / s).tolist(),
        }
        for label, kind, mid in layouts:
            points = (0.5 * length,) if mid else None
            pose_var = [sigma_p**2] * 3 + ([sigma_r**2] * 3 if kind == "pose" else [])
            pose_var += [sigma_p**2] * (3 if mid else 0)
            Qm = np.diag(np.concatenate([pose_var, act_var]))
            ekf = sensing.ForceEKF(robot, measurement=kind, points=points,
                                   measurement_cov=Qm, force_prior_cov=0.1**2 * np.eye(3),
                                   force_process_cov=1e-6, iterations=8)
            wrench = jnp.concatenate([jnp.asarray(F), jnp.zeros(3)])
            truth = ctr_jax.realtime_solver(robot, points=points)(
                jnp.asarray(q), wrench, sol.unknowns)
            pose = [np.asarray(sensing.pose_vector(truth.tip_position, truth.tip_rotation,
                                                   kind))]
            if mid:
                pose.append(np.asarray(truth.point_positions).reshape(-1))
            pose = np.concatenate(pose)[None]
            T = 40
            coverage, final, sig, converged = [], [], [], []
            t0 = time.perf_counter()
            for seed in range(runs):
                z = sensing.noisy_measurements(np.repeat(pose, T, 0), np.tile(q, (T, 1)),
                                               Qm, seed=seed)
                states = ekf.run(ekf.init(z[0]), z[1:])
                err = np.asarray(ekf.force(states)) - F
                P = np.asarray(ekf.force_covariance(states))
                d2 = np.asarray(sensing.mahalanobis_squared(err, P))
                coverage.append(np.mean(d2 <= 9.0))
                converged.append(np.mean(np.asarray(states.converged)))
                final.append(np.abs(Vt @ err[-1]))
                sig.append(np.sqrt(np.diag(Vt @ P[-1] @ Vt.T)))
            entry[label] = {
                "final_abs_error_along_directions_N_mean": np.mean(final, axis=0).tolist(),
                "final_sigma_along_directions_N_mean": np.mean(sig, axis=0).tolist(),
                "coverage_3sigma": float(np.mean(coverage)),
                "converged_steps": float(np.mean(converged)),
                "seconds": time.perf_counter() - t0,
            }
            print(f"{name}, {label}: after {T} steps |error| along the compliance's "
                  f"directions {np.array2string(np.mean(final, axis=0), precision=3)} N, "
                  f"σ {np.array2string(np.mean(sig, axis=0), precision=3)} N, 3σ "
                  f"coverage {100 * np.mean(coverage):.1f} %", flush=True)
        entry.update(nominal_coverage_3sigma=sensing.coverage_probability(3), steps=40,
                     runs=runs)
        results[name] = entry
        resolution = np.array2string(sigma_p / s, precision=3)
        print(f"{name}: C singular values {np.array2string(s, precision=4)} m/N; one "
              f"0.1 mm measurement resolves the force to {resolution} N along its "
              f"directions", flush=True)
    return results


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=200)
    parser.add_argument("--runs-3d", type=int, default=10)
    parser.add_argument("--out", type=Path, default=HERE / "results")
    parser.add_argument("--only-3d", action="store_true",
                        help="run the 3-D study alone (merged into an existing JSON)")
    args = parser.parse_args(argv)
    _setup()
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / "force_sensing.json"
    if args.only_3d:
        report = json.loads(path.read_text()) if path.exists() else {}
        report["three_d"] = three_d(args.runs_3d)
        path.write_text(json.dumps(report, indent=1))
        print(f"wrote {path}")
        return
    report = {"figure_5_8": figure_5_8(args.out)}
    figure_sim(args.out, "a", (("Q (5.50)", 1), ("10 averaged, Q/10", 10)),
               "Figure 5.9: the tip force jumps to (30, 30) mN, actuators moving",
               "figure_5_9.png")
    figure_sim(args.out, "b", (("Q (5.50)", 1), ("100 averaged, Q/100", 100)),
               "Figure 5.10: force ramped to (100, 100) mN in the stiff direction",
               "figure_5_10.png")
    report["consistency"] = consistency(args.runs)
    report["three_d"] = three_d(args.runs_3d)
    path.write_text(json.dumps(report, indent=1))
    print(f"wrote {path} and the figures beside it")


if __name__ == "__main__":
    main()
