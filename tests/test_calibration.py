"""Calibration: recovery of known parameters, gradients, reporting, CSV files."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from helpers import central_difference

import ctr_jax as cj
from ctr_jax import calibration as cal

NOMINAL = cj.Rod.from_material(0.25, 1e-3, 60e9, poisson_ratio=0.3,
                               sections=[(0.1, (0.0, 0.0, 0.0)), (0.15, (4.0, 0.0, 0.0))])
TRUE_STIFFNESS = NOMINAL.bending_torsion_stiffness * jnp.array([1.15, 1.15, 0.85])
TRUE_BASE = jnp.array([1.5e-3, -1.0e-3, 0.4e-3])
TRUE = eqx.tree_at(lambda m: (m.bending_torsion_stiffness, m.base_position), NOMINAL,
                   (TRUE_STIFFNESS, TRUE_BASE))
FORCES = np.array([[0.04, 0.0, 0.0], [0.0, -0.05, 0.01], [-0.03, 0.03, 0.0],
                   [0.0, 0.0, 0.0]])
ARCS = np.tile([0.0, 0.1, 0.25], (4, 1))
FREE = [
    cal.FreeParameter("stiffness", lambda m: m.bending_torsion_stiffness),
    cal.FreeParameter("base_position", lambda m: m.base_position, cal.Offset(1e-3)),
]


@pytest.fixture(scope="module")
def data():
    return cal.synthetic_experiments(TRUE, np.zeros((4, 0)), FORCES, ARCS)


def test_noise_free_data_recovers_the_true_parameters(data):
    free = FREE + [cal.FreeParameter("shear", lambda m: m.shear_extension_stiffness)]
    res = cal.fit_least_squares(NOMINAL, data, free)
    assert np.allclose(res.values["stiffness"], TRUE_STIFFNESS, rtol=1e-7), "EI, GJ"
    assert np.allclose(res.values["base_position"], TRUE_BASE, atol=1e-10), "base"
    assert res.errors_before.mean() > 1e-3 and res.errors_after.max() < 1e-9
    # A Kirchhoff rod's shape does not depend on GA, EA: reported, left unchanged.
    assert res.insensitive == ("shear",)
    assert np.array_equal(res.values["shear"], np.asarray(NOMINAL.shear_extension_stiffness))
    assert res.converged_after.all()
    assert np.all(np.diff(res.loss_history) <= 0), "only accepted steps are recorded"
    # A second fit with the same free parameters runs the programs compiled by the first.
    compiled = []

    def listener(event, duration, **_):
        if event == "/jax/core/compile/backend_compile_duration":
            compiled.append(duration)

    jax.monitoring.register_event_duration_secs_listener(listener)
    try:
        again = cal.fit_least_squares(NOMINAL, data, free)
    finally:
        jax.monitoring.unregister_event_duration_listener(listener)
    assert compiled == [] and again.solves == res.solves
    assert np.array_equal(again.values["stiffness"], res.values["stiffness"])


def test_noise_free_base_rotation_and_shared_modulus_are_recovered():
    rotation = cj.lie.euler_xyz(jnp.array([0.02, -0.03, 0.01]))
    true = eqx.tree_at(
        lambda m: (m.bending_torsion_stiffness, m.shear_extension_stiffness, m.base_rotation),
        NOMINAL, (1.2 * NOMINAL.bending_torsion_stiffness,
                  1.2 * NOMINAL.shear_extension_stiffness, rotation))
    data = cal.synthetic_experiments(true, np.zeros((4, 0)), FORCES, ARCS)
    free = [
        cal.FreeParameter(
            "E", lambda m: (m.bending_torsion_stiffness, m.shear_extension_stiffness),
            cal.SharedScale()),
        cal.FreeParameter("base_rotation", lambda m: m.base_rotation, cal.RotationOffset()),
    ]
    res = cal.fit_least_squares(NOMINAL, data, free)
    assert np.allclose(res.values["E"][0], true.bending_torsion_stiffness, rtol=1e-8)
    assert np.allclose(res.values["E"][1], true.shear_extension_stiffness, rtol=1e-8)
    assert np.allclose(res.values["base_rotation"], rotation, rtol=0, atol=1e-9)
    assert res.errors_after.max() < 1e-9 and res.failed_steps == 0


def test_a_trial_step_at_which_a_solve_fails_is_rejected():
    # A robot 2.5 times softer than the nominal one under heavier loads, and a shooting
    # Newton without continuation: the first, nearly Gauss-Newton steps land where some
    # solves fail. Such steps are rejected (not taken with those experiments missing
    # from the loss, which would look like progress); the fit still finds the truth.
    soft = eqx.tree_at(lambda m: m.bending_torsion_stiffness, NOMINAL,
                       NOMINAL.bending_torsion_stiffness * jnp.array([0.4, 0.4, 0.5]))
    forces = 1.5 * np.concatenate([FORCES, [[0.06, 0.04, 0.0], [-0.05, -0.05, 0.02]]])
    data = cal.synthetic_experiments(soft, np.zeros((6, 0)), forces, np.tile(ARCS[0], (6, 1)))
    newton = cj.Newton(max_steps=6, continuation=False)
    res = cal.fit_least_squares(NOMINAL, data, FREE[:1], newton=newton)
    assert res.converged_before.all() and res.failed_steps >= 1
    assert res.converged_after.all()
    assert np.allclose(res.values["stiffness"], soft.bending_torsion_stiffness, rtol=1e-8)


def test_loss_gradient_matches_finite_differences(data):
    objective, nominals = cal.make_loss(NOMINAL, FREE, data, loss="euclidean")
    guesses = jnp.zeros((data.count, NOMINAL.num_unknowns))

    def f(x):
        return objective([x[:3], x[3:]], guesses)[0]

    x = jnp.array([0.05, -0.02, 0.1, 0.3, -0.2, 0.1])
    grad = jax.grad(f)(x)
    fd = central_difference(lambda v: jnp.atleast_1d(f(v)), x)[0]
    assert np.allclose(grad, fd, rtol=1e-5, atol=1e-9), "implicit gradient vs FD"


def test_optax_adam_lowers_the_loss_and_keeps_insensitive_parameters():
    true = eqx.tree_at(lambda m: m.bending_torsion_stiffness, NOMINAL, TRUE_STIFFNESS)
    data = cal.synthetic_experiments(true, np.zeros((4, 0)), FORCES, ARCS)
    free = FREE[:1] + [cal.FreeParameter("shear", lambda m: m.shear_extension_stiffness)]
    adam = optax.adam(0.03)
    res = cal.fit(NOMINAL, data, free, optimizer=adam, steps=25)
    assert res.loss_history[-1] < 0.2 * res.loss_history[0], res.loss_history
    assert res.insensitive == ("shear",)
    assert np.array_equal(res.values["shear"], np.asarray(NOMINAL.shear_extension_stiffness))
    # Compiled once: a second fit of the same structure traces nothing again, and
    # gives the same result.
    traces = lambda: (eqx.debug.get_num_traces(cal._value_and_grad.__wrapped__),  # noqa: E731
                      eqx.debug.get_num_traces(cal._optimizer_update.__wrapped__))
    before = traces()
    again = cal.fit(NOMINAL, data, free, optimizer=adam, steps=25)
    assert traces() == before
    np.testing.assert_array_equal(again.loss_history, res.loss_history)


def test_a_failed_experiment_is_reported_not_averaged_in():
    forces = np.concatenate([FORCES[:2], [[60.0, 0.0, 0.0]]])
    data = cal.Experiments(
        actuation=jnp.zeros((3, 0)), tip_force=jnp.asarray(forces), tip_moment=jnp.zeros((3, 3)),
        arc_length=jnp.asarray(ARCS[:3]), points=jnp.zeros((3, 3, 3)),
        mask=jnp.ones((3, 3), bool), ids=("a", "b", "hard"))
    newton = cj.Newton(max_steps=8, continuation=False)
    objective, _ = cal.make_loss(NOMINAL, FREE, data, newton=newton)
    value, aux = objective([jnp.zeros(3), jnp.zeros(3)], jnp.zeros((3, 6)))
    assert list(np.asarray(aux["converged"])) == [True, True, False]
    assert np.isnan(aux["errors"][2]) and np.isfinite(value)
    res = cal.fit(NOMINAL, data, FREE, steps=1, newton=newton)
    assert not res.converged_before[2] and res.failed_steps >= 1


def test_csv_round_trip(tmp_path, data):
    path = tmp_path / "exp.csv"
    cal.save_experiments(data, path)
    back = cal.load_experiments(path)
    assert back.ids == data.ids
    for name in ["actuation", "tip_force", "tip_moment", "arc_length", "points", "mask"]:
        assert np.array_equal(getattr(back, name), getattr(data, name)), name


def test_csv_with_actuation_columns_and_ragged_experiments(tmp_path):
    path = tmp_path / "exp.csv"
    path.write_text("experiment,q0,q1,fx,fy,fz,mx,my,mz,s,x,y,z\n"
                    "e1,0.1,-0.2,0,0,0,0,0,0,0.0,0,0,0\n"
                    "e1,0.1,-0.2,0,0,0,0,0,0,0.1,0,0,0.1\n"
                    "e2,0.3,-0.1,1,0,0,0,0,0,0.1,0.01,0,0.1\n")
    data = cal.load_experiments(path)
    assert data.actuation.shape == (2, 2) and data.points.shape == (2, 2, 3)
    assert list(np.asarray(data.mask[1])) == [True, False]


@pytest.mark.parametrize("text,message", [
    ("", "empty file"),
    ("experiment,fx,fy\n", "header must be"),
    ("experiment,fx,fy,fz,mx,my,mz,s,x,y,z\ne,0,0,0,0,0,0,0.1,0,0\n", "10 columns, expected 11"),
    ("experiment,fx,fy,fz,mx,my,mz,s,x,y,z\ne,0,0,zero,0,0,0,0.1,0,0,0\n",
     "fz = 'zero': not a number"),
    ("experiment,fx,fy,fz,mx,my,mz,s,x,y,z\ne,0,0,0,0,0,0,nan,0,0,0\n", "s = 'nan': not finite"),
    ("experiment,fx,fy,fz,mx,my,mz,s,x,y,z\ne,0,0,0,0,0,0,-0.1,0,0,0\n", "must be non-negative"),
    ("experiment,fx,fy,fz,mx,my,mz,s,x,y,z\ne,0,0,0,0,0,0,0.1,0,0,0\ne,1,0,0,0,0,0,0.2,0,0,0\n",
     "changes its actuation or load"),
])
def test_malformed_csv_names_line_and_column(tmp_path, text, message):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(ValueError, match=message):
        cal.load_experiments(path)


def test_transforms_round_trip_their_nominal_values():
    nominal = jnp.array([0.3, 0.7])
    b = cal.Bounded(0.0, 1.0)
    assert np.allclose(b.value(b.initial(nominal), nominal), nominal)
    assert float(b.value(jnp.array(50.0), nominal[0])) <= 1.0
    with pytest.raises(ValueError, match="outside the bounds"):
        b.initial(jnp.array([1.5]))
    R = cj.lie.euler_xyz(jnp.array([0.2, 0.1, -0.3]))
    r = cal.RotationOffset()
    assert np.allclose(r.value(r.initial(R), R), R)


def test_backbone_interpolation_is_fourth_order():
    load = cj.Load(tip_force=[0.05, -0.03, 0.0])
    fine = cj.solve(TRUE, load=load, integrator=cj.FixedStep(steps_per_segment=256))
    s = jnp.array([0.03, 0.1, 0.137, 0.2, 0.25])
    ref = cal.backbone_at(TRUE, fine, jnp.zeros(0), load, s)
    errors = []
    for n in [4, 8]:
        sol = cj.solve(TRUE, load=load, integrator=cj.FixedStep(steps_per_segment=n))
        errors.append(float(jnp.abs(cal.backbone_at(TRUE, sol, jnp.zeros(0), load, s)
                                     - ref).max()))
    assert errors[1] < errors[0] / 10, f"halving the step: {errors}"


def test_shared_scale_moves_several_fields_by_one_factor():
    free = [cal.FreeParameter(
        "E", lambda m: (m.bending_torsion_stiffness, m.shear_extension_stiffness),
        cal.SharedScale())]
    nominals = [p.where(NOMINAL) for p in free]
    moved = cal._apply(NOMINAL, free, [jnp.log(1.1)], nominals)
    assert np.allclose(moved.bending_torsion_stiffness, 1.1 * NOMINAL.bending_torsion_stiffness)
    assert np.allclose(moved.shear_extension_stiffness, 1.1 * NOMINAL.shear_extension_stiffness)


def test_nelder_mead_reports_a_result_module(data):
    # The derivative-free comparison route: a few evaluations on the base offset alone
    # (its start is 1.5 mm off) lower the loss; the result reads like the old dict too.
    free = [FREE[1]]
    true_stiffness = eqx.tree_at(lambda m: m.bending_torsion_stiffness, NOMINAL,
                                 TRUE_STIFFNESS)
    res = cal.fit_nelder_mead(true_stiffness, data, free, max_evaluations=40)
    assert isinstance(res, cal.NelderMeadResult)
    assert res.evaluations == len(res.history) <= 45 and res.solves == 4 * res.evaluations
    assert res.loss < res.history[0] and res["loss"] == res.loss
    assert not res.reached_target
    with pytest.raises(KeyError):
        res["nothing"]
