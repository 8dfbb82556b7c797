"""Synthetic reproduction of the concentric-tube calibration of dissertation 3.5.2.

    python scripts/calibrate_ctr.py [--out DIR] [--noise MM] [--max-nm-evaluations N]

The two-tube robot of Table 3.5 is actuated at the 40 configurations of Tables
3.6–3.7 (5 translations × 8 rotations of the inner tube), each unloaded and with the
listed tip load: 80 experiments. "Measured" points at the base (s = 0), the outer
tube's end (s = ℓ₂) and the tip (s = ℓ₁) come from a "true" robot whose stiffnesses and
base-frame offsets are the calibrated values of Table 3.8, plus Gaussian noise like the
stereo system's (σ = 0.33 mm per axis, ≈ 0.5 mm mean error). Starting from the nominal
values of Table 3.5 / 3.8, the script recovers the ten parameters
{E₁I₁, G₁J₁, E₂I₂, G₂J₂, δx, δy, δz, δα, δβ, δγ}

- by Levenberg–Marquardt with exact implicit derivatives through every solve, and
- by Nelder–Mead (the dissertation's method) from the same start on the dissertation's
  loss (the summed point distances), stopped when it matches the gradient fit's loss,

and prints the parameter table, the tip-error statistics before and after (as in
Tables 3.9–3.10), iterations, solves and wall time of both, and saves a plot of loss
against iteration and of predicted against measured backbones.

Assumption: the tubes' measured precurvature (Figure 3.15) is not tabulated in the
text, so both tubes are given constant precurvature (κ₁ = 5.0 1/m, κ₂ = 4.0 1/m). The
tip load pulls along −x of the base frame (a pulley beside the robot).
"""

import argparse
import json
import math
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import equinox as eqx  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from ctr_jax import calibration as cal  # noqa: E402
from ctr_jax import lie  # noqa: E402
from ctr_jax.models.concentric import ConstantPrecurvature, Tube, make_robot  # noqa: E402

BETA1_MM = [-131.7, -154.7, -177.7, -200.7, -223.7]
BETA2_MM = -30.7
LOADS_N = [0.981, 0.981, 0.981, 1.962, 4.905]
ALPHA1_DEG = [0, 45, 90, 135, 180, 225, 270, 315]
TRUE_STIFFNESS = {"E1I1": 0.0197, "G1J1": 0.0123, "E2I2": 0.0368, "G2J2": 0.0331}
TRUE_OFFSET_MM = [-1.7, -1.0, 0.3]
TRUE_EULER_DEG = [-0.06, 0.67, -0.58]


def tubes(kappa=(5.0, 4.0)):
    return [
        Tube.from_material(outer_diameter=1.75e-3, inner_diameter=1.25e-3,
                           straight_length=0.1227, curved_length=0.2069,
                           youngs_modulus=60e9, shear_modulus=23.1e9,
                           precurvature=ConstantPrecurvature(kappa[0])),
        Tube.from_material(outer_diameter=2.37e-3, inner_diameter=2.00e-3,
                           straight_length=0.0307, curved_length=0.1025,
                           youngs_modulus=60e9, shear_modulus=23.1e9,
                           precurvature=ConstantPrecurvature(kappa[1])),
    ]


def second_moments(robot):
    D, d = np.asarray(robot.outer_diameter), np.asarray(robot.inner_diameter)
    return np.pi * (D**4 - d**4) / 64


def experiments_layout(robot):
    q, force, arcs, ids = [], [], [], []
    L = np.asarray(robot.lengths)
    for b1, load in zip(BETA1_MM, LOADS_N):
        for a1 in ALPHA1_DEG:
            for loaded in (False, True):
                beta = np.array([b1, BETA2_MM]) * 1e-3
                q.append([math.radians(a1), 0.0, *beta])
                force.append([-load if loaded else 0.0, 0.0, 0.0])
                arcs.append([0.0, beta[1] + L[1], beta[0] + L[0]])
                ids.append(f"b{b1:.1f}_a{a1}_{'loaded' if loaded else 'free'}")
    return np.array(q), np.array(force), np.array(arcs), ids


FREE = [
    cal.FreeParameter("youngs_modulus", lambda m: m.youngs_modulus),
    cal.FreeParameter("shear_modulus", lambda m: m.shear_modulus),
    cal.FreeParameter("base_position", lambda m: m.base_position, cal.Offset(1e-3)),
    cal.FreeParameter("base_rotation", lambda m: m.base_rotation, cal.RotationOffset()),
]


def parameter_rows(robot):
    I = second_moments(robot)
    E, G = np.asarray(robot.youngs_modulus), np.asarray(robot.shear_modulus)
    R = np.asarray(robot.base_rotation)
    # XYZ Euler angles of R = Rx(a) Ry(b) Rz(c).
    b = math.asin(max(-1.0, min(1.0, R[0, 2])))
    a = math.atan2(-R[1, 2], R[2, 2])
    c = math.atan2(-R[0, 1], R[0, 0])
    p = np.asarray(robot.base_position) * 1e3
    return {
        "E1I1 (N m^2)": E[0] * I[0], "G1J1 (N m^2)": G[0] * 2 * I[0],
        "E2I2 (N m^2)": E[1] * I[1], "G2J2 (N m^2)": G[1] * 2 * I[1],
        "dx (mm)": p[0], "dy (mm)": p[1], "dz (mm)": p[2],
        "da (deg)": math.degrees(a), "db (deg)": math.degrees(b), "dc (deg)": math.degrees(c),
    }


def tip_errors(robot, data):
    points, ok = cal.predict_experiments(robot, data)
    err = np.linalg.norm(np.asarray(points[:, 2] - data.points[:, 2]), axis=-1) * 1e3
    return np.where(np.asarray(ok), err, np.nan)


def stats(err, loaded_mask):
    out = {}
    for name, m in (("unloaded", ~loaded_mask), ("loaded", loaded_mask),
                    ("all", np.ones_like(loaded_mask))):
        e = err[m]
        out[name] = {"mean": float(np.mean(e)), "min": float(np.min(e)),
                     "max": float(np.max(e)), "std": float(np.std(e))}
    return out


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="calibration-ctr", help="output folder")
    parser.add_argument("--noise", type=float, default=0.33, help="σ per axis (mm)")
    parser.add_argument("--max-nm-evaluations", type=int, default=3000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    nominal = make_robot(tubes(), model="loaded")
    I = second_moments(nominal)
    true = eqx.tree_at(
        lambda m: (m.youngs_modulus, m.shear_modulus, m.base_position, m.base_rotation),
        nominal,
        (jnp.array([TRUE_STIFFNESS["E1I1"] / I[0], TRUE_STIFFNESS["E2I2"] / I[1]]),
         jnp.array([TRUE_STIFFNESS["G1J1"] / (2 * I[0]), TRUE_STIFFNESS["G2J2"] / (2 * I[1])]),
         jnp.array(TRUE_OFFSET_MM) * 1e-3,
         lie.euler_xyz(jnp.radians(jnp.array(TRUE_EULER_DEG)))),
    )
    q, force, arcs, ids = experiments_layout(nominal)
    t0 = time.perf_counter()
    data = cal.synthetic_experiments(true, q, force, arcs, noise=args.noise * 1e-3,
                                     seed=args.seed, ids=ids)
    cal.save_experiments(data, out / "experiments.csv")
    print(f"generated {data.count} experiments in {time.perf_counter() - t0:.1f} s "
          f"(written to {out / 'experiments.csv'})")
    loaded = np.array(["loaded" in i for i in ids])

    before = tip_errors(nominal, data)
    lm = cal.fit_least_squares(nominal, data, FREE)
    after = tip_errors(lm.model, data)
    objective, _ = cal.make_loss(nominal, FREE, data, loss="euclidean")
    zero = [p.transform.initial(p.where(nominal)) for p in FREE]
    guesses = jnp.zeros((data.count, nominal.num_unknowns))
    # The dissertation's loss (summed distances) at the gradient fit, for Nelder-Mead.
    evaluate = jax.jit(objective)
    loss_lm = float(evaluate(lm.variables, guesses)[0])
    loss_start = float(evaluate(zero, guesses)[0])
    nm = cal.fit_nelder_mead(nominal, data, FREE, target=loss_lm * 1.001,
                             max_evaluations=args.max_nm_evaluations)
    after_nm = tip_errors(nm.model, data)

    rows_nom, rows_true = parameter_rows(nominal), parameter_rows(true)
    rows_lm, rows_nm = parameter_rows(lm.model), parameter_rows(nm.model)
    print(f"\n{'parameter':14s} {'nominal':>10s} {'true':>10s} {'gradient':>10s} "
          f"{'Nelder-Mead':>12s}")
    for k in rows_nom:
        print(f"{k:14s} {rows_nom[k]:10.4f} {rows_true[k]:10.4f} {rows_lm[k]:10.4f} "
              f"{rows_nm[k]:12.4f}")
    s_before, s_after, s_nm = stats(before, loaded), stats(after, loaded), stats(after_nm, loaded)
    print("\ntip error (mm)      mean    min    max    std")
    for label, s in (("nominal", s_before), ("gradient fit", s_after),
                     ("Nelder-Mead", s_nm)):
        for case in ("unloaded", "loaded", "all"):
            v = s[case]
            print(f"{label:12s} {case:9s} {v['mean']:6.2f} {v['min']:6.2f} {v['max']:6.2f} "
                  f"{v['std']:6.2f}")
    print(f"\nloss (mean summed distance, m): start {loss_start:.4e}, gradient fit "
          f"{loss_lm:.4e}, Nelder-Mead {nm.loss:.4e}")
    print(f"gradient (Levenberg-Marquardt): {len(lm.loss_history) - 1} accepted steps, "
          f"{lm.solves} BVP solves (each Jacobian: one batched forward-mode solve), "
          f"{lm.wall_time:.1f} s")
    print(f"Nelder-Mead: {nm.evaluations} loss evaluations, {nm.solves} BVP solves, "
          f"{nm.wall_time:.1f} s, reached the gradient fit's loss: {nm.reached_target}")
    if nm.reached_target:
        print(f"ratio: {nm.solves / lm.solves:.1f}x the solves, "
              f"{nm.wall_time / lm.wall_time:.1f}x the wall time")

    summary = {"parameters": {"nominal": rows_nom, "true": rows_true, "gradient": rows_lm,
                              "nelder_mead": rows_nm},
               "tip_error_mm": {"nominal": s_before, "gradient": s_after, "nelder_mead": s_nm},
               "gradient": {"steps": len(lm.loss_history) - 1, "solves": lm.solves,
                            "wall_time_s": lm.wall_time},
               "nelder_mead": {"evaluations": nm.evaluations, "solves": nm.solves,
                               "wall_time_s": nm.wall_time,
                               "reached_target": nm.reached_target},
               "loss": {"start": loss_start, "gradient": loss_lm, "nelder_mead": nm.loss}}
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    _plot(out, lm, nm, nominal, data)
    print(f"wrote {out / 'summary.json'} and {out / 'calibration.png'}")


def _plot(out, lm, nm, nominal, data):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    import ctr_jax as cj

    fig, axes = plt.subplots(1, 2, figsize=(12, 5))
    ax = axes[0]
    ax.semilogy(np.arange(len(lm.loss_history)), lm.loss_history, "o-",
                label="Levenberg–Marquardt (squared errors)")
    hist = np.minimum.accumulate(nm.history)
    ax.semilogy(np.arange(len(hist)), hist, label="Nelder–Mead (summed distances), per evaluation")
    ax.set_xlabel("iteration / evaluation")
    ax.set_ylabel("loss")
    ax.legend()
    ax.set_title("calibration loss")
    ax = axes[1]
    for i in [0, 1, 6, 7]:
        q = data.actuation[i]
        load = cj.Load(tip_force=data.tip_force[i])
        for model, style, label in ((nominal, ":", "nominal"), (lm.model, "-", "calibrated")):
            sol = cj.solve(model, q, load)
            p = np.asarray(sol.position) * 1e3
            ax.plot(p[:, 0], p[:, 2], style, color=f"C{i % 10}",
                    label=label if i == 0 else None)
        m = np.asarray(data.points[i]) * 1e3
        ax.plot(m[:, 0], m[:, 2], "kx", label="measured" if i == 0 else None)
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("z (mm)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend()
    ax.set_title("predicted and measured backbones (x–z)")
    fig.tight_layout()
    fig.savefig(out / "calibration.png", dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    main()
