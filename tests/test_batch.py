"""The batched solver (`solve_batch`) and the real-time entry point (`realtime_solver`).

Every sample `solve_batch` calls converged must be a root of the problem asked for: a
plain `solve` started from its unknowns needs no iteration and gives the same tip. The
real-time Jacobian and compliance must equal those of `ctr_jax.jacobians` and finite
differences of solves.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import ctr_jax
from ctr_jax import FixedStep, Load, Newton, Result, workspace
from ctr_jax._core import batch

ROBOT = ctr_jax.load_robot("table5_1")
INTEGRATOR = FixedStep(steps_per_segment=8)
# One bucket size and one device: one compiled pass for the whole file.
OPTS = dict(integrator=INTEGRATOR, max_bucket=16, min_bucket=16, devices=1)


def _actuations(n, seed=0):
    return np.asarray(workspace.draw_actuations(ROBOT, n, scheme="random", seed=seed))


@jax.jit
def _check(q, load, unknowns):
    return jax.vmap(lambda qi, li, ui: ctr_jax.solve(
        ROBOT, qi, li, guess=ui, integrator=INTEGRATOR, dense=False))(q, load, unknowns)


def _assert_roots(q, load, sol, what):
    ok = np.flatnonzero(sol.converged)
    loads = jax.tree.map(lambda a: jnp.asarray(a)[ok], load)
    again = _check(jnp.asarray(q[ok]), loads, jnp.asarray(sol.unknowns[ok]))
    assert bool(np.all(again.converged)), f"{what}: a reported root is no root"
    assert int(np.max(again.iterations)) == 0, f"{what}: a reported root needs iterations"
    np.testing.assert_allclose(again.tip_position, sol.tip_position[ok], atol=1e-15,
                               err_msg=f"{what}: tip of the root")
    assert np.all(sol.residual_norm[ok] <= 1e-10), f"{what}: residual at the root"


def _batched(load, n):
    return jax.tree.map(lambda a: np.broadcast_to(np.asarray(a), (n, *np.shape(a))), load)


def test_every_sample_converges_to_a_root():
    q = _actuations(40)
    load = Load(tip_force=(0.2, -0.1, 0.0))
    sol = ctr_jax.solve_batch(ROBOT, q, load, **OPTS)
    assert sol.converged.all(), "every random Table 5.1 configuration converges"
    _assert_roots(q, _batched(load, 40), sol, "solve_batch")
    assert set(np.unique(sol.phase)) <= {0, 1, 2}
    # Far more samples converge in the first phase than later.
    assert np.mean(sol.phase == 0) > 0.7


def test_continuation_phase_solves_what_newton_cannot():
    """With one Newton iteration allowed and no neighbours, what converges does so
    through the batched continuation, and is a root of the real problem."""
    q = _actuations(16, seed=3)
    newton = Newton(max_steps=1)
    sol = ctr_jax.solve_batch(ROBOT, q, None, newton=newton, neighbours=False, **OPTS)
    assert np.any(sol.phase == 2), "some samples need continuation"
    assert sol.converged.mean() > 0.9
    _assert_roots(q, _batched(Load(), 16), sol, "continuation")
    off = ctr_jax.solve_batch(ROBOT, q, None, newton=Newton(max_steps=1, continuation=False),
                              neighbours=False, **OPTS)
    assert not np.any(off.phase == 2) and off.converged.sum() < sol.converged.sum()
    # Why each ended: converged samples 0 (Result.successful); without continuation the
    # others stalled or ran out of steps, never "continuation exhausted".
    assert np.all((sol.result == 0) == sol.converged)
    assert np.all((off.result == 0) == off.converged)
    assert set(off.result[~off.converged]) <= {int(Result.stalled._value),
                                               int(Result.max_steps_reached._value)}
    assert all(bool(m) != ok for m, ok in zip(off.messages(), off.converged))


def test_batched_loads_equal_separate_solves():
    q = _actuations(6, seed=5)
    forces = np.array([[0.1 * k, 0.0, -0.05 * k] for k in range(6)])
    loads = jax.vmap(lambda f: Load(tip_force=f))(jnp.asarray(forces))
    together = ctr_jax.solve_batch(ROBOT, q, loads, **OPTS)
    assert together.converged.all()
    _assert_roots(q, loads, together, "batched loads")
    k = int(np.flatnonzero(together.phase == 0)[-1])
    alone = ctr_jax.solve_batch(ROBOT, q[k:k + 1], Load(tip_force=forces[k]), **OPTS)
    assert alone.phase[0] == 0 and together.phase[k] == 0
    np.testing.assert_allclose(alone.tip_position[0], together.tip_position[k], atol=1e-12,
                               err_msg="the same problem from the same guess, the same root")


def test_failures_are_flagged():
    q = _actuations(5)
    sol = ctr_jax.solve_batch(ROBOT, q, Load(tip_force=(np.nan, 0.0, 0.0)), **OPTS)
    assert not sol.converged.any()
    assert np.isnan(sol.tip_position).all() and np.all(sol.phase == -1)
    assert not np.any(sol.residual_norm <= 1e-10)
    # A NaN load defeats the direct Newton and every homotopy path from its start.
    assert np.all(sol.result == int(Result.continuation_exhausted._value))


def test_empty_batch_and_bad_input():
    empty = ctr_jax.solve_batch(ROBOT, np.zeros((0, 6)), **OPTS)
    assert empty.num_samples == 0 and empty.tip_position.shape == (0, 3)
    with pytest.raises(ValueError, match=r"shape \(N, 6\)"):
        ctr_jax.solve_batch(ROBOT, np.zeros(6))
    with pytest.raises(ValueError, match="finite"):
        ctr_jax.solve_batch(ROBOT, np.full((2, 6), np.nan))
    with pytest.raises(ValueError, match="batched load"):
        ctr_jax.solve_batch(ROBOT, _actuations(3), Load(tip_force=np.zeros((2, 3)),
                                                        tip_moment=np.zeros((2, 3))))
    with pytest.raises(ValueError, match="guess"):
        ctr_jax.solve_batch(ROBOT, _actuations(3), guess=np.zeros((3, 2)))
    with pytest.raises(ValueError, match="min_bucket"):
        ctr_jax.solve_batch(ROBOT, _actuations(3), max_bucket=8, min_bucket=16)
    with pytest.raises(ValueError, match="pass_iterations"):
        ctr_jax.solve_batch(ROBOT, _actuations(3), pass_iterations=0)


def test_bucket_sizes():
    assert batch._bucket_sizes(128, 16, 1) == [32, 128]
    assert batch._bucket_sizes(128, 8, 2) == [8, 32, 128]
    assert batch._bucket_sizes(7, 7, 2) == [8]
    assert batch._pick([8, 32, 128], 9) == 32 and batch._pick([8, 32, 128], 500) == 128


def test_nearest_neighbours_wrap_angles():
    # α = π − 0.01 is next to α = −π + 0.01, not to α = 0.5.
    q_from = np.array([[np.pi - 0.01, -0.1, -0.05, -0.01, 0.0, 0.0]])
    q_to = np.array([[0.5, -0.1, -0.05, -0.01, 0.0, 0.0],
                     [-np.pi + 0.01, -0.1, -0.05, -0.01, 0.0, 0.0]])
    assert batch.nearest_neighbours(ROBOT, q_from, q_to).tolist() == [1]


# --- the real-time entry point -----------------------------------------------------------

Q = jnp.array([0.4, -1.1, 2.0, -0.21, -0.14, -0.03])
WRENCH = jnp.array([0.15, -0.05, 0.1, 0.0, 0.002, 0.0])


@pytest.fixture(scope="module")
def step():
    return ctr_jax.realtime_solver(ROBOT, integrator=INTEGRATOR)


def test_realtime_matches_jacobians(step):
    load = Load(tip_force=WRENCH[:3], tip_moment=WRENCH[3:])
    ref = ctr_jax.jacobians(ROBOT, Q, load, integrator=INTEGRATOR)
    out = step(Q, WRENCH, ROBOT.initial_guess(Q, load))
    assert bool(out.converged)
    np.testing.assert_allclose(out.tip_position, ref.tip_position, atol=1e-14,
                               err_msg="tip position")
    np.testing.assert_allclose(out.spatial_jacobian, ref.spatial_jacobian, atol=1e-12,
                               err_msg="spatial Jacobian against derivative propagation")
    np.testing.assert_allclose(out.spatial_compliance, ref.spatial_compliance, rtol=1e-9,
                               atol=1e-11, err_msg="spatial compliance")
    np.testing.assert_allclose(out.body_jacobian, ref.body_jacobian, atol=1e-12,
                               err_msg="body Jacobian")


def test_realtime_newton_jacobian_is_the_shooting_jacobian(step):
    from ctr_jax._core.shooting import _scaled_residual

    load = Load(tip_force=WRENCH[:3], tip_moment=WRENCH[3:])
    out = step(Q, WRENCH, ROBOT.initial_guess(Q, load))
    fn = _scaled_residual(ROBOT, INTEGRATOR, Q, load)
    B = jax.jacfwd(lambda u: fn(u)[0])(out.unknowns)
    np.testing.assert_allclose(out.newton_jacobian, B, rtol=1e-10, atol=1e-10)
    # Warm from it, with J and C: one or two iterations along a short step.
    nxt = step(Q.at[1].add(0.005), WRENCH, out.unknowns, out.newton_jacobian)
    assert bool(nxt.converged) and int(nxt.iterations) <= 3


def test_realtime_jacobian_against_finite_differences(step):
    out = step(Q, WRENCH, ROBOT.initial_guess(Q, Load()))
    J = np.asarray(out.spatial_jacobian)
    u0 = jnp.array(out.unknowns)
    h = 1e-6
    for i in (0, 4):  # a rotation and a translation
        e = jnp.zeros(6).at[i].set(h)
        plus = step(Q + e, WRENCH, jnp.array(u0))
        minus = step(Q - e, WRENCH, jnp.array(u0))
        dp = (np.asarray(plus.tip_position) - np.asarray(minus.tip_position)) / (2 * h)
        p = np.asarray(out.tip_position)
        w = J[3:, i]
        np.testing.assert_allclose(dp - np.cross(w, p), J[:3, i], rtol=1e-5, atol=1e-7,
                                   err_msg=f"linear column {i} of J^s by central differences")


def test_realtime_warm_chain_and_failure():
    step = ctr_jax.realtime_solver(ROBOT, integrator=INTEGRATOR, jacobians=False)
    out = step(Q, WRENCH, ROBOT.initial_guess(Q, Load()))
    assert bool(out.converged) and out.spatial_jacobian is None
    for k in range(1, 4):
        out = step(Q.at[0].add(0.01 * k), WRENCH, out.unknowns)
        assert bool(out.converged) and int(out.iterations) <= 2, "warm starts converge fast"
    # With the last call's shooting Jacobian: Broyden iterations, one integration each.
    for k in range(4, 8):
        out = step(Q.at[0].add(0.01 * k), WRENCH, out.unknowns, out.newton_jacobian)
        assert bool(out.converged) and int(out.iterations) <= 6
    ref = step(Q.at[0].add(0.07), WRENCH, ROBOT.initial_guess(Q, Load()))
    np.testing.assert_allclose(out.tip_position, ref.tip_position, atol=1e-9,
                               err_msg="quasi-Newton and Newton reach the same root")
    # A useless matrix costs time, not the answer: damped Newton takes over.
    junk = step(Q.at[0].add(0.3), WRENCH, out.unknowns, jnp.eye(out.unknowns.shape[0]))
    assert bool(junk.converged)
    nan = step(Q.at[0].add(0.3), WRENCH, junk.unknowns, jnp.full_like(out.newton_jacobian,
                                                                      jnp.nan))
    assert bool(nan.converged)
    bad = step(Q, WRENCH.at[0].set(jnp.nan), out.unknowns)
    assert not bool(bad.converged) and bool(jnp.all(jnp.isnan(bad.tip_position)))
    with pytest.raises(ValueError, match="max_iterations"):
        ctr_jax.realtime_solver(ROBOT, max_iterations=0)


def _variants():
    """Models that take the batch-last kernel, with loads that exercise every term.
    Concentric tubes: planar and general precurvature, every torsion model,
    distributed loads and a point load (a jump inside the integration). Rods: the
    demo robot under its weight; a Cosserat rod (shear and extension) with sections of
    precurvature, its own weight, a turned base and distributed loads; a Kirchhoff rod
    with point loads (one on a section boundary: two jumps, one of them there). Tendon
    robots: the built-in prototype (Kirchhoff backbone under its weight; straight,
    helical and polynomial routes) in both tendon models; a soft Cosserat backbone
    with a precurved section, tabulated, helical and straight routes, two tendons
    ending early (jumps of the coupled model) and distributed and point loads."""
    from ctr_jax import (
        HelicalRoute,
        PolynomialPrecurvature,
        StraightRoute,
        TabulatedPrecurvature,
        TabulatedRoute,
        TendonRobot,
        Tube,
    )
    from ctr_jax.lie import euler_xyz
    from ctr_jax.workspace import demo_robot

    pre = PolynomialPrecurvature([[8.0, 20.0], [0.0, 15.0], [0.0, 0.0]])
    tab = TabulatedPrecurvature([0.0, 0.05, 0.1], [[10.0, 0.0, 0.0], [6.0, 4.0, 1.0],
                                                   [2.0, 8.0, 0.0]])
    tubes = [Tube.from_material(outer_diameter=1.0e-3, inner_diameter=0.5e-3,
                                straight_length=0.5, curved_length=0.1, precurvature=p,
                                youngs_modulus=60e9, shear_modulus=23.1e9)
             for p in (pre, tab)]
    from_tubes = ctr_jax.LoadedConcentricTubeRobot.from_tubes
    general = from_tubes([tubes[0], ROBOT.tubes[1], ROBOT.tubes[2]])
    two = from_tubes([tubes[1], ROBOT.tubes[1]])
    heavy = Load(tip_force=(0.2, -0.1, 0.05), tip_moment=(0.0, 0.01, 0.002),
                 distributed_force=(0.0, 0.3, -0.2), distributed_moment=(0.01, 0.0, 0.02))
    point = Load(tip_force=(0.0, 0.05, 0.0), distributed_force=(0.0, 0.0, -0.2),
                 point_arc_lengths=[0.12], point_forces=[[0.05, 0.1, -0.05]],
                 point_moments=[[0.0, 0.002, 0.001]])
    free = ROBOT.free_space()
    demo, weight, _, _ = demo_robot()
    # Stubby and soft, so that shear and extension are not negligible.
    cosserat = ctr_jax.Rod.from_material(
        0.05, 0.01, 5e6, poisson_ratio=0.45, model="cosserat",
        weight_per_length=(0.0, 0.02, -0.05),
        sections=[(0.02, (20.0, 0.0, 0.0)), (0.02, (5.0, -10.0, 8.0))],
        base_position=(0.01, -0.02, 0.0),
        base_rotation=euler_xyz(jnp.array([0.3, -0.2, 0.5])))
    kirchhoff = ctr_jax.Rod.from_material(
        0.3, 1.0e-3, 60e9, shear_modulus=23.1e9,
        sections=[(0.1, (0.0, 3.0, 0.0)), (0.1, (2.0, 0.0, 1.0))])
    rod_points = Load(distributed_force=(0.01, 0.0, -0.05), distributed_moment=(0.0, 0.002, 0.0),
                      point_arc_lengths=[0.1, 0.23],
                      point_forces=[[0.02, -0.01, 0.0], [0.0, 0.03, 0.01]],
                      point_moments=[[0.0, 0.0, 0.001], [0.002, 0.0, 0.0]])
    tendon = ctr_jax.load_robot("tendon_prototype")
    # Soft (EA ≈ 400 N, GA ≈ 140 N: tensions of a few N stretch and shear it visibly),
    # precurved on [0, 0.03], its own weight; tendons 1 and 4 end early (at 0.055 and
    # 0.07), the tabulated routes in one group, every route kind but the polynomial.
    soft = ctr_jax.Rod.from_material(
        0.08, 5e-3, 2e7, poisson_ratio=0.45, model="cosserat",
        weight_per_length=(0.0, -0.1, -0.2), sections=[(0.03, (5.0, -3.0, 1.0))])
    routes = [
        TabulatedRoute([0.0, 0.02, 0.05, 0.08],
                       [[2e-3, 0.0], [1.5e-3, 1e-3], [0.5e-3, 2e-3], [-1e-3, 1.8e-3]]),
        HelicalRoute(1.8e-3, 6.0, 0.5),
        TabulatedRoute([0.0, 0.03, 0.06, 0.09],
                       [[-2e-3, 0.0], [-1.5e-3, -1e-3], [0.0, -2e-3], [1e-3, -1.8e-3]]),
        StraightRoute([0.0, 2e-3]),
    ]
    soft_tendons = TendonRobot(soft, routes, [0.055, 0.08, 0.08, 0.07])
    tendon_loads = Load(tip_force=(0.05, 0.0, -0.1), distributed_force=(0.1, -0.2, 0.05),
                        distributed_moment=(0.003, -0.002, 0.004), point_arc_lengths=[0.04],
                        point_forces=[[0.05, -0.1, 0.02]], point_moments=[[0.0, 0.002, -0.001]])
    return [
        ("free transmissional", free.with_torsion_model("transmissional"), Load()),
        ("free no torsion", free.with_torsion_model("none"), Load()),
        ("free general precurvature", general.free_space(), Load()),
        ("loaded general precurvature", general, heavy),
        ("loaded tabulated, point load", two, point),
        ("demo rod, its weight", demo, weight),
        ("cosserat rod, precurved, distributed loads", cosserat,
         Load(distributed_force=(0.1, -0.2, 0.05), distributed_moment=(0.003, -0.002, 0.004))),
        ("kirchhoff rod, precurved, point loads", kirchhoff, rod_points),
        ("tendon prototype, its weight", tendon, Load()),
        ("tendon prototype, point moment", tendon.with_tendon_model("point_moment"), Load()),
        ("cosserat tendon robot, loaded", soft_tendons, tendon_loads),
        ("cosserat tendon robot, point moment", soft_tendons.with_tendon_model("point_moment"),
         tendon_loads),
    ]


def _is_rod(model):
    return isinstance(getattr(model, "rod", model), ctr_jax.Rod)


def _is_tendon(model):
    from ctr_jax import TendonRobot

    return isinstance(model, TendonRobot)


def _variant_actuations(model, n, rng):
    """`n` actuations of `model`: the workspace's random draw, or for a tendon robot
    (no actuation bounds to draw in) tensions uniform in [0, 3] N."""
    if _is_tendon(model):
        return rng.uniform(0.0, 3.0, size=(n, model.num_tendons))
    return workspace.draw_actuations(model, n, scheme="random", seed=3)


@pytest.mark.parametrize("name, model, load", _variants(), ids=[v[0] for v in _variants()])
def test_batch_last_kernel_equals_the_vector_field(name, model, load):
    # The batch-last kernel (`vector_field_rows`, used by `solve_batch`) and the
    # single-sample vector field are one set of equations in two layouts: the
    # integrations agree to rounding at random states (not only at roots).
    from ctr_jax._core.integrate import _uses_rows_kernel, integrate, integrate_batch

    assert model.has_rows_kernel and _uses_rows_kernel(model, INTEGRATOR), name
    n = 6
    rng = np.random.default_rng(1)
    q = jnp.asarray(_variant_actuations(model, n, rng))
    u = rng.normal(scale=0.5, size=(n, model.num_unknowns))
    if _is_rod(model) or _is_tendon(model):
        # The proximal wrench on the rod's (the backbone's) own scale (EI/ℓ², EI/ℓ): a
        # bend of order a radian, not of tens.
        u = u * np.asarray(model.residual_scale(q[0], load))
    if _is_tendon(model):
        # ... about the wrench that holds the tendons' pull (tens of EI/ℓ² along the
        # backbone: without it, 8 RK4 steps diverge on the coupled model).
        u = u + np.asarray(jax.vmap(model.initial_guess, in_axes=(0, None))(q, load))
    u = jnp.asarray(u)
    loads = jax.tree.map(lambda a: jnp.broadcast_to(jnp.asarray(a), (n, *jnp.shape(a))), load)

    def rows(v):
        return integrate_batch(model, INTEGRATOR, v, q, loads)

    def one(v):
        return jax.vmap(lambda ui, qi, li: integrate(model, INTEGRATOR, ui, qi, li)[0])(
            v, q, loads)

    # ... and so do their tangents (the Newton Jacobian of a batched pass), where
    # checked: values and tangents from one forward-mode pass each. Not on the soft
    # Cosserat tendon robots: the single-sample tangent program of eq. 4.16 alone
    # compiles for ~100 s, and the prototype's tangents go through the same code.
    tangents = (name == "loaded general precurvature" or _is_rod(model)
                or name.startswith("tendon prototype"))
    if tangents:
        t = jnp.asarray(rng.normal(size=u.shape))
        (y_rows, d_rows), (y_one, d_one) = jax.jvp(rows, (u,), (t,)), jax.jvp(one, (u,), (t,))
    else:
        y_rows, y_one = rows(u), one(u)
    scale = 1.0 + jnp.abs(y_one)
    assert float(jnp.max(jnp.abs(y_rows - y_one) / scale)) < 1e-12, name
    if tangents:
        assert float(jnp.max(jnp.abs(d_rows - d_one) / (1.0 + jnp.abs(d_one)))) < 1e-10, name


def test_demo_rod_batch_equals_separate_solves():
    """`solve_batch` on the workspace demo's robot (a rod under its weight, run through
    its batch-last kernel) finds the roots `jax.vmap(ctr_jax.solve)` finds: every one a
    root of the single-sample problem to rounding, at the tip `solve` reaches from the
    default guess (to the solver's tolerance)."""
    from ctr_jax._core.integrate import _uses_rows_kernel
    from ctr_jax.workspace import demo_robot

    model, load, _, _ = demo_robot()
    assert _uses_rows_kernel(model, INTEGRATOR)
    q = np.asarray(workspace.draw_actuations(model, 24, scheme="random", seed=2))
    sol = ctr_jax.solve_batch(model, q, load, **OPTS)
    assert sol.converged.all()
    loads = _batched(load, 24)

    @jax.jit
    def solve_each(q, load, guess):
        return jax.vmap(lambda qi, li, ui: ctr_jax.solve(
            model, qi, li, guess=ui, integrator=INTEGRATOR, dense=False))(q, load, guess)

    again = solve_each(jnp.asarray(q), loads, jnp.asarray(sol.unknowns))
    assert bool(np.all(again.converged)) and int(np.max(again.iterations)) == 0
    np.testing.assert_allclose(again.tip_position, sol.tip_position, rtol=0, atol=1e-15,
                               err_msg="tip at the batch's root")
    assert np.all(sol.residual_norm <= 1e-10)
    guess = jax.vmap(model.initial_guess)(jnp.asarray(q), loads)
    cold = solve_each(jnp.asarray(q), loads, guess)
    assert bool(np.all(cold.converged))
    # Two Newton runs to one root agree to the solver's tolerance (scaled residual
    # 1e-10, a tip error of order 1e-10 ℓ), not to rounding.
    np.testing.assert_allclose(cold.tip_position, sol.tip_position, rtol=0,
                               atol=10 * 1e-10 * float(model.rod.length),
                               err_msg="vmap(solve) from the default guess")


def test_tendon_batch_equals_separate_solves():
    """`solve_batch` on the tendon prototype (coupled model, through its batch-last
    kernel) finds roots of the single-sample problem: `ctr_jax.solve` started from
    each needs no iteration and gives the same tip, and from the default guess it
    reaches the same tip (to the solver's tolerance)."""
    from ctr_jax._core.integrate import _uses_rows_kernel

    model = ctr_jax.load_robot("tendon_prototype")
    assert _uses_rows_kernel(model, INTEGRATOR)
    n = 8
    q = np.random.default_rng(4).uniform(0.0, 3.0, size=(n, model.num_tendons))
    load = Load(tip_force=(0.0, 0.05, -0.02))
    sol = ctr_jax.solve_batch(model, q, load, integrator=INTEGRATOR, max_bucket=8,
                              min_bucket=8, devices=1)
    assert sol.converged.all() and np.all(sol.residual_norm <= 1e-10)
    # One sample at a time: one compiled single-sample solve (its vmap compiles slower).
    for i in range(n):
        qi = jnp.asarray(q[i])
        for guess, what in ((sol.unknowns[i], "the batch's root"),
                            (model.initial_guess(qi, load), "the default guess")):
            alone = ctr_jax.solve(model, qi, load, guess=jnp.asarray(guess),
                                  integrator=INTEGRATOR, dense=False)
            assert bool(alone.converged), (i, what)
            if what == "the batch's root":
                assert int(alone.iterations) == 0, i
                atol = 1e-15
            else:
                # Two Newton runs to one root agree to the solver's tolerance (scaled
                # residual 1e-10, a tip error of order 1e-10 ℓ), not to rounding.
                atol = 10 * 1e-10 * float(model.backbone.length)
            np.testing.assert_allclose(alone.tip_position, sol.tip_position[i], rtol=0,
                                       atol=atol, err_msg=f"sample {i}, from {what}")


def test_models_without_rows_kernel_are_vmapped():
    from ctr_jax._core.integrate import _uses_rows_kernel

    assert not ROBOT.with_formulation("curvature").has_rows_kernel
    assert not _uses_rows_kernel(ROBOT, ctr_jax.Adaptive())
    from ctr_jax import TendonRobot

    class OwnField(TendonRobot):
        def vector_field(self, s, y, q, load, segment):
            return super().vector_field(s, y, q, load, segment)

    tendon = ctr_jax.load_robot("tendon_prototype")
    assert tendon.has_rows_kernel
    assert tendon.with_tendon_model("point_moment").has_rows_kernel
    own = OwnField(tendon.backbone, tendon.routes, tendon.ends)
    assert not own.has_rows_kernel
    assert not _uses_rows_kernel(own, INTEGRATOR)
