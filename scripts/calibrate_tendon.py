"""Synthetic reproduction of the tendon-robot calibration of dissertation 4.4.3.

    python scripts/calibrate_tendon.py [--out DIR] [--noise MM] [--model coupled]

The prototype of 4.4.1 (robots/tendon_prototype.toml) is actuated as in the 25
straight-tendon experiments of Table 4.2 (tendons 1–4 in turn at 0.98, 1.96, 2.94,
2.94, 2.94 and 4.91 N, with tip loads of 0, 0, 0, 0.098, 0.196 and 0 N, plus the
untensioned robot). "Measured" tip positions come from a "true" robot with the
calibrated values of Table 4.3 (coupled model: E = 229.6 GPa, XYZ Euler angles of the
base 177.9°, 2.2°, −89.7°), plus Gaussian noise (σ = 0.3 mm per axis). Starting from
the nominal values (210 GPa; 180°, 0°, −90°) the script recovers E (with Poisson's
ratio held, so the shear modulus scales with it, as in the text) and the three base
angles by Levenberg–Marquardt through the solver, and by Nelder–Mead (the
dissertation's method) on the dissertation's loss (summed tip distances) from the same
start; it prints the parameter table, the tip-error statistics before and after (as in
Table 4.4), iterations, solves and wall time of both, and saves a plot.

Gravity and the tip loads act along the world direction of the robot's local −x axis
at the nominal base orientation (the hanging weights).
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

import ctr_jax as cj  # noqa: E402
from ctr_jax import calibration as cal  # noqa: E402
from ctr_jax import lie  # noqa: E402

TENSIONS = [0.98, 1.96, 2.94, 2.94, 2.94, 4.91]
TIP_LOADS = [0.0, 0.0, 0.0, 0.098, 0.196, 0.0]
NOMINAL_E, TRUE_E = 210e9, 229.6e9
NOMINAL_EULER_DEG = [180.0, 0.0, -90.0]
TRUE_EULER_DEG = [177.9, 2.2, -89.7]

FREE = [
    cal.FreeParameter(
        "youngs_modulus_scale",
        lambda m: (m.backbone.bending_torsion_stiffness, m.backbone.shear_extension_stiffness),
        cal.SharedScale(),
    ),
    cal.FreeParameter("base_rotation", lambda m: m.backbone.base_rotation,
                      cal.RotationOffset()),
]


def robot(model_name, euler_deg, E_scale, gravity):
    base = cj.load_robot("tendon_prototype").with_tendon_model(model_name)
    R = lie.euler_xyz(jnp.radians(jnp.asarray(euler_deg)))
    bb = base.backbone
    return eqx.tree_at(
        lambda m: (m.backbone.base_rotation, m.backbone.weight_per_length,
                   m.backbone.bending_torsion_stiffness,
                   m.backbone.shear_extension_stiffness),
        base,
        (R, gravity * 0.47, bb.bending_torsion_stiffness * E_scale,
         bb.shear_extension_stiffness * E_scale),
    )


def euler_deg(R):
    R = np.asarray(R)
    b = math.asin(max(-1.0, min(1.0, R[0, 2])))
    return [math.degrees(math.atan2(-R[1, 2], R[2, 2])), math.degrees(b),
            math.degrees(math.atan2(-R[0, 1], R[0, 0]))]


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="calibration-tendon")
    parser.add_argument("--noise", type=float, default=0.3, help="σ per axis (mm)")
    parser.add_argument("--model", default="coupled", choices=["coupled", "point_moment"])
    parser.add_argument("--max-nm-evaluations", type=int, default=1500)
    args = parser.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    R_nom = lie.euler_xyz(jnp.radians(jnp.asarray(NOMINAL_EULER_DEG)))
    gravity = R_nom @ jnp.array([-1.0, 0.0, 0.0])  # local -x at the nominal base
    nominal = robot(args.model, NOMINAL_EULER_DEG, 1.0, gravity)
    true = robot(args.model, TRUE_EULER_DEG, TRUE_E / NOMINAL_E, gravity)
    n_t = nominal.num_tendons
    q, force, ids = [np.zeros(n_t)], [np.zeros(3)], ["untensioned"]
    for tendon in range(4):
        for tension, tip in zip(TENSIONS, TIP_LOADS):
            qi = np.zeros(n_t)
            qi[tendon] = tension
            q.append(qi)
            force.append(np.asarray(gravity) * tip)
            ids.append(f"tendon{tendon + 1}_{tension}N_{tip}N")
    length = float(nominal.backbone.length)
    arcs = np.full((len(q), 1), length)
    t0 = time.perf_counter()
    data = cal.synthetic_experiments(true, np.array(q), np.array(force), arcs,
                                     noise=args.noise * 1e-3, ids=ids)
    cal.save_experiments(data, out / "experiments.csv")
    print(f"generated {data.count} experiments ({args.model} model) in "
          f"{time.perf_counter() - t0:.1f} s")

    def tip_errors(model):
        points, ok = cal.predict_experiments(model, data)
        err = np.linalg.norm(np.asarray(points[:, 0] - data.points[:, 0]), axis=-1) * 1e3
        return np.where(np.asarray(ok), err, np.nan)

    before = tip_errors(nominal)
    lm = cal.fit_least_squares(nominal, data, FREE)
    after = tip_errors(lm.model)
    objective, _ = cal.make_loss(nominal, FREE, data, loss="euclidean")
    evaluate = jax.jit(objective)
    guesses = jnp.zeros((data.count, nominal.num_unknowns))
    loss_lm = float(evaluate(lm.variables, guesses)[0])
    loss_start = float(evaluate([jnp.zeros(()), jnp.zeros(3)], guesses)[0])
    nm = cal.fit_nelder_mead(nominal, data, FREE, target=loss_lm * 1.001,
                             max_evaluations=args.max_nm_evaluations)
    after_nm = tip_errors(nm.model)

    def E_of(m):
        return float(m.backbone.bending_torsion_stiffness[0]
                     / nominal.backbone.bending_torsion_stiffness[0] * NOMINAL_E / 1e9)

    rows = [("E (GPa)", E_of(nominal), E_of(true), E_of(lm.model), E_of(nm.model))]
    angles = [euler_deg(m.backbone.base_rotation) for m in (nominal, true, lm.model,
                                                           nm.model)]
    for i, name in enumerate(["alpha (deg)", "beta (deg)", "gamma (deg)"]):
        rows.append((name, *[a[i] for a in angles]))
    print(f"\n{'parameter':12s} {'nominal':>9s} {'true':>9s} {'gradient':>9s} "
          f"{'Nelder-Mead':>12s}")
    for r in rows:
        print(f"{r[0]:12s} {r[1]:9.2f} {r[2]:9.2f} {r[3]:9.2f} {r[4]:12.2f}")
    print("\ntip error (mm)   mean   std    min    max")
    for label, e in (("nominal", before), ("gradient fit", after), ("Nelder-Mead", after_nm)):
        print(f"{label:14s} {np.mean(e):6.2f} {np.std(e):6.2f} {np.min(e):6.2f} "
              f"{np.max(e):6.2f}")
    print(f"\nloss (mean tip distance, m): start {loss_start:.4e}, gradient fit {loss_lm:.4e},"
          f" Nelder-Mead {nm.loss:.4e}")
    print(f"gradient (Levenberg-Marquardt): {len(lm.loss_history) - 1} accepted steps, "
          f"{lm.solves} BVP solves, {lm.wall_time:.1f} s")
    print(f"Nelder-Mead: {nm.evaluations} loss evaluations, {nm.solves} BVP solves, "
          f"{nm.wall_time:.1f} s, reached the gradient fit's loss: {nm.reached_target}")
    if nm.reached_target:
        print(f"ratio: {nm.solves / lm.solves:.1f}x the solves, "
              f"{nm.wall_time / lm.wall_time:.1f}x the wall time")
    summary = {"parameters": rows,
               "tip_error_mm": {k: [float(np.mean(e)), float(np.max(e))] for k, e in
                                (("nominal", before), ("gradient", after),
                                 ("nelder_mead", after_nm))},
               "gradient": {"steps": len(lm.loss_history) - 1, "solves": lm.solves,
                            "wall_time_s": lm.wall_time},
               "nelder_mead": {k: getattr(nm, k) for k in ("evaluations", "solves", "wall_time",
                                                   "reached_target")}}
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=float))

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(12, 5))
    axes[0].semilogy(lm.loss_history, "o-", label="Levenberg–Marquardt (squared)")
    axes[0].semilogy(np.minimum.accumulate(nm.history), label="Nelder–Mead (distances)")
    axes[0].set_xlabel("iteration / evaluation")
    axes[0].set_ylabel("loss")
    axes[0].legend()
    pred_nom, _ = cal.predict_experiments(nominal, data)
    pred_fit, _ = cal.predict_experiments(lm.model, data)
    m = np.asarray(data.points[:, 0]) * 1e3
    for pts, style, label in ((np.asarray(pred_nom[:, 0]) * 1e3, "o", "nominal"),
                              (np.asarray(pred_fit[:, 0]) * 1e3, "+", "calibrated")):
        axes[1].plot(pts[:, 0], pts[:, 1], style, mfc="none", label=label)
    axes[1].plot(m[:, 0], m[:, 1], "kx", label="measured")
    axes[1].set_xlabel("x (mm)")
    axes[1].set_ylabel("y (mm)")
    axes[1].set_aspect("equal", adjustable="datalim")
    axes[1].legend()
    axes[1].set_title("tip positions")
    fig.tight_layout()
    fig.savefig(out / "calibration.png", dpi=110)
    print(f"wrote {out / 'summary.json'} and {out / 'calibration.png'}")


if __name__ == "__main__":
    main()
