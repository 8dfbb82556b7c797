"""Cosserat and Kirchhoff rods against beam theory, the elastica, and equilibrium."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from elastica import cantilever_tip
from helpers import central_difference

import ctr_jax as cj
from ctr_jax._core import solve as solve_module

L = 0.5
ROD = cj.Rod.from_material(L, 2e-3, 200e9, poisson_ratio=0.25)
EI = float(ROD.bending_torsion_stiffness[0])
FINE = cj.FixedStep(steps_per_segment=64)


@pytest.fixture(scope="module")
def solve_tip_force():
    @jax.jit
    def run(force):
        return cj.solve(ROD, load=cj.Load(tip_force=force), integrator=FINE)

    return run


def test_small_deflection_matches_euler_bernoulli(solve_tip_force):
    P = 1e-6 * EI / L**2  # deflection ~ 3e-7 L: nonlinear terms ~ 1e-13
    sol = solve_tip_force(jnp.array([P, 0.0, 0.0]))
    assert bool(sol.converged)
    delta = P * L**3 / (3 * EI)
    slope = P * L**2 / (2 * EI)
    assert np.isclose(sol.tip_position[0], delta, rtol=1e-6), "tip deflection PL^3/3EI"
    tangent = sol.tip_rotation[:, 2]
    assert np.isclose(tangent[0], slope, rtol=1e-6), "tip slope PL^2/2EI"


def test_distributed_load_matches_euler_bernoulli():
    w = 1e-6 * EI / L**3
    sol = cj.solve(ROD, load=cj.Load(distributed_force=[w, 0.0, 0.0]), integrator=FINE)
    assert np.isclose(sol.tip_position[0], w * L**4 / (8 * EI), rtol=1e-6), "wL^4/8EI"


@pytest.mark.parametrize("alpha", [1.0, 3.0, 8.0])
def test_large_deflection_matches_elastica(solve_tip_force, alpha):
    P = alpha * EI / L**2
    x_ref, z_ref, phi = cantilever_tip(alpha)
    sol = solve_tip_force(jnp.array([P, 0.0, 0.0]))
    assert bool(sol.converged), f"no convergence at PL^2/EI = {alpha}"
    assert np.isclose(sol.tip_position[0] / L, x_ref, rtol=1e-6), "elastica tip x"
    assert np.isclose(sol.tip_position[2] / L, z_ref, rtol=1e-6), "elastica tip z"
    assert abs(float(sol.tip_position[1])) < 1e-12, "planar load stays planar"
    tangent = np.asarray(sol.tip_rotation[:, 2])
    assert np.isclose(np.arctan2(tangent[0], tangent[2]), phi, rtol=1e-6), "tip angle"


def test_tip_moment_bends_into_a_circular_arc():
    M = 0.8 * EI / L  # curvature 1.6 / m, a fair fraction of a turn
    sol = cj.solve(ROD, load=cj.Load(tip_moment=[0.0, M, 0.0]), integrator=FINE)
    kappa = M / EI
    s = np.asarray(sol.s)
    expected = np.stack([(1 - np.cos(kappa * s)) / kappa, 0 * s, np.sin(kappa * s) / kappa], 1)
    assert np.allclose(sol.position, expected, atol=1e-10 * L), "arc of curvature M/EI"


def test_precurved_sections_give_exact_arcs_without_load():
    kappa = 4.0
    rod = cj.Rod.from_material(L, 2e-3, 200e9, poisson_ratio=0.25,
                               sections=[(0.2, (0.0, 0.0, 0.0)), (0.3, (kappa, 0.0, 0.0))])
    sol = cj.solve(rod, integrator=FINE)
    # Straight 0.2 m along z, then an arc about x of curvature kappa bending towards -y.
    th = kappa * 0.3
    expected = np.array([0.0, -(1 - np.cos(th)) / kappa, 0.2 + np.sin(th) / kappa])
    assert np.allclose(sol.tip_position, expected, atol=1e-10), "straight + arc"
    assert float(sol.residual_norm) < 1e-10


def _simpson_moment(s, p, f, p0):
    """∫ (p - p0) × f ds over nodes evenly spaced per segment (Simpson per segment)."""
    total = np.zeros(3)
    seg = np.flatnonzero(np.diff(s) == 0.0)
    bounds = np.concatenate([[0], seg + 1, [len(s)]])
    for a, b in zip(bounds[:-1], bounds[1:]):
        from scipy.integrate import simpson

        integrand = np.cross(p[a:b] - p0, f)
        total += simpson(integrand, x=s[a:b], axis=0)
    return total


@pytest.mark.parametrize("model", ["kirchhoff", "cosserat"])
def test_global_force_and_moment_balance(model):
    rod = cj.Rod.from_material(L, 2e-3, 200e9, poisson_ratio=0.25, model=model,
                               weight_per_length=[0.0, -0.3, 0.0])
    load = cj.Load(tip_force=[1.0, 0.5, -0.4], tip_moment=[0.02, -0.05, 0.01],
                   distributed_force=[0.2, 0.0, 0.1],
                   point_arc_lengths=[0.2], point_forces=[[0.0, 0.7, 0.3]],
                   point_moments=[[0.01, 0.0, -0.02]])
    sol = cj.solve(rod, load=load, integrator=FINE)
    assert bool(sol.converged)
    n, m = rod.internal_wrench(sol.states)
    f = np.asarray(load.distributed_force + rod.weight_per_length)
    p = np.asarray(sol.position)
    s = np.asarray(sol.s)
    p_tip = p[-1]
    j = np.flatnonzero(np.isclose(s, 0.2))[0]
    p_point = p[j]
    # Free body from the base: the base wrench balances every applied load.
    F_total = load.tip_force + f * L + load.point_forces[0]
    assert np.allclose(n[0], F_total, rtol=1e-10, atol=1e-12), "force balance"
    M_total = (load.tip_moment + np.cross(p_tip - p[0], load.tip_force)
               + load.point_moments[0] + np.cross(p_point - p[0], load.point_forces[0])
               + _simpson_moment(s, p, f, p[0]))
    assert np.allclose(m[0], M_total, rtol=1e-7, atol=1e-9), "moment balance about the base"
    # Orthonormality of R along s.
    R = np.asarray(sol.rotation)
    err = np.abs(np.einsum("nij,nkj->nik", R, R) - np.eye(3)).max()
    assert err < 1e-9, f"R R^T - I = {err}"


def test_cosserat_approaches_kirchhoff_as_shear_and_axial_stiffness_grow():
    load = cj.Load(tip_force=[2.0, -1.0, -1.5], tip_moment=[0.0, 0.05, 0.02])
    kirchhoff = cj.solve(ROD, load=load).tip_position
    rod = cj.Rod.from_material(L, 2e-3, 200e9, poisson_ratio=0.25, model="cosserat")
    errors = []
    for factor in [1.0, 10.0, 100.0]:
        stiff = eqx.tree_at(lambda r: r.shear_extension_stiffness, rod,
                            rod.shear_extension_stiffness * factor)
        errors.append(float(jnp.linalg.norm(cj.solve(stiff, load=load).tip_position
                                             - kirchhoff)))
    assert errors[0] > 1e-7, "shear and extension must change the shape"
    assert errors[1] < errors[0] / 8 and errors[2] < errors[1] / 8, (
        f"difference must fall like 1/stiffness, got {errors}")


def test_cosserat_small_deflection_matches_timoshenko_and_axial_stretch():
    rod = cj.Rod.from_material(0.05, 4e-3, 200e9, poisson_ratio=0.3, model="cosserat")
    GA, _, EA = (float(x) for x in rod.shear_extension_stiffness)
    EIr = float(rod.bending_torsion_stiffness[0])
    Lr = 0.05
    P = 1e-7 * EIr / Lr**2
    tip = cj.solve(rod, load=cj.Load(tip_force=[P, 0.0, 0.0]), integrator=FINE).tip_position
    expected = P * Lr**3 / (3 * EIr) + P * Lr / GA
    assert np.isclose(tip[0], expected, rtol=1e-6), "Timoshenko: PL^3/3EI + PL/GA"
    T = 10.0
    tip = cj.solve(rod, load=cj.Load(tip_force=[0.0, 0.0, T]), integrator=FINE).tip_position
    assert np.isclose(tip[2] - Lr, T * Lr / EA, rtol=1e-9), "extension FL/EA"


def test_base_pose_moves_the_solution_rigidly():
    euler_xyz = cj.lie.euler_xyz

    R0 = euler_xyz(jnp.array([0.3, -0.7, 1.2]))
    p0 = jnp.array([0.1, -0.2, 0.05])
    moved = eqx.tree_at(lambda r: (r.base_position, r.base_rotation), ROD, (p0, R0))
    F, M = jnp.array([1.0, 0.5, 0.0]), jnp.array([0.0, 0.01, 0.03])
    ref = cj.solve(ROD, load=cj.Load(tip_force=F, tip_moment=M))
    sol = cj.solve(moved, load=cj.Load(tip_force=R0 @ F, tip_moment=R0 @ M))
    assert np.allclose(sol.position, p0[None, :] + ref.position @ R0.T, atol=1e-12)
    assert np.allclose(sol.tip_rotation, R0 @ ref.tip_rotation, atol=1e-12)


def test_point_load_on_a_section_boundary_is_applied_once():
    rod = cj.Rod.from_material(L, 2e-3, 200e9, poisson_ratio=0.25,
                               sections=[(0.25, (0.0, 0.0, 0.0)), (0.25, (1.0, 0.0, 0.0))])
    F = [[0.3, 0.0, 0.0]]

    def tip(s):
        return cj.solve(rod, load=cj.Load(point_arc_lengths=[s], point_forces=F)).tip_position

    on, before, after = tip(0.25), tip(0.25 - 1e-9), tip(0.25 + 1e-9)
    assert np.allclose(on, before, atol=1e-8) and np.allclose(on, after, atol=1e-8)


def test_vmapped_batch_equals_a_loop_of_single_solves():
    forces = jnp.stack([jnp.linspace(0.0, 3.0, 6), jnp.linspace(-1.0, 1.0, 6),
                        jnp.zeros(6)], axis=1)
    run = jax.jit(jax.vmap(lambda F: cj.solve(ROD, load=cj.Load(tip_force=F))))
    batch = run(forces)
    for i in range(6):
        single = cj.solve(ROD, load=cj.Load(tip_force=forces[i]))
        assert np.allclose(batch.tip_position[i], single.tip_position, atol=1e-13)
        assert int(batch.iterations[i]) == int(single.iterations)
    assert bool(jnp.all(batch.converged))


def test_each_batch_element_converges_or_fails_on_its_own():
    newton = cj.Newton(max_steps=3, continuation=False)
    forces = jnp.array([[0.1, 0.0, 0.0], [80.0, 0.0, 0.0]])
    out = jax.vmap(lambda F: cj.solve(ROD, load=cj.Load(tip_force=F), newton=newton))(forces)
    assert bool(out.converged[0]) and not bool(out.converged[1])
    assert np.all(np.isfinite(out.position[0]))
    assert np.all(np.isnan(out.position[1])), "a failed solve must not return a shape"
    assert np.all(np.isnan(out.tip_position[1]))
    assert float(out.residual_norm[1]) > 1e-10
    # Continuation (the default) reaches the hard case.
    hard = cj.solve(ROD, load=cj.Load(tip_force=forces[1]))
    assert bool(hard.converged)


def test_throw_raises_on_failure():
    newton = cj.Newton(max_steps=1, continuation=False)
    with pytest.raises(Exception, match="did not converge: the Newton iteration budget"):
        cj.solve(ROD, load=cj.Load(tip_force=[80.0, 0, 0]), newton=newton, throw=True)


@pytest.mark.parametrize(
    "force, newton, result",
    [
        (80.0, cj.Newton(), cj.Result.successful),
        (80.0, cj.Newton(max_total_steps=2), cj.Result.max_steps_reached),
        # 1e5 N on a 2 mm wire: the first Newton step from rest finds no decrease ...
        (1e5, cj.Newton(continuation=False), cj.Result.stalled),
        # ... and continuation cannot follow a load 1e7 N away (stages shrink to 1/1024).
        (1e7, cj.Newton(), cj.Result.continuation_exhausted),
    ],
)
def test_result_says_why_a_solve_ended(force, newton, result):
    sol = cj.solve(ROD, load=cj.Load(tip_force=[force, 0, 0]), newton=newton)
    assert bool(sol.result == result), sol.message
    assert bool(sol.converged) == (result == cj.Result.successful)
    assert (sol.message == "") == bool(sol.converged)


def test_implicit_gradients_match_finite_differences():
    rod = cj.Rod.from_material(L, 2e-3, 200e9, poisson_ratio=0.25, model="cosserat",
                               sections=[(0.3, (0.0, 0.0, 0.0)), (0.2, (2.0, 0.0, 0.0))])

    def tip(params):
        force, stiffness, s_point = params[:3], params[3], params[4]
        r = eqx.tree_at(lambda r: r.bending_torsion_stiffness, rod,
                        rod.bending_torsion_stiffness * stiffness)
        load = cj.Load(tip_force=force, point_arc_lengths=s_point[None],
                       point_forces=[[0.0, 0.4, 0.0]])
        return cj.solve(r, load=load).tip_position

    x = jnp.array([1.2, -0.3, 0.2, 1.0, 0.17])
    fwd = jax.jacfwd(tip)(x)
    rev = jax.jacrev(tip)(x)
    fd = central_difference(tip, x)
    assert np.allclose(fwd, rev, atol=1e-12), "forward and reverse mode agree"
    assert np.allclose(fwd, fd, rtol=1e-6, atol=1e-8), "implicit derivatives vs FD"


def test_adaptive_integrator_agrees_with_fixed_step():
    load = cj.Load(tip_force=[2.0, 0.5, 0.0])
    fixed = cj.solve(ROD, load=load, integrator=FINE)
    adaptive = cj.solve(ROD, load=load, integrator=cj.Adaptive())
    assert bool(adaptive.converged)
    assert np.allclose(fixed.tip_position, adaptive.tip_position, atol=1e-9)


def test_warm_start_converges_immediately():
    load = cj.Load(tip_force=[1.0, 0.0, 0.0])
    sol = cj.solve(ROD, load=load)
    again = cj.solve(ROD, load=load, guess=sol.unknowns)
    assert int(again.iterations) == 0 and bool(again.converged)


def test_tip_only_solution_and_its_derivatives():
    """`dense=False` returns base and tip from the shooting iterations themselves; the
    tip and its derivatives equal those of the full solution."""
    load = cj.Load(tip_force=[1.0, 0.3, -0.5])
    full = cj.solve(ROD, load=load)
    tip = cj.solve(ROD, load=load, dense=False)
    assert tip.states.shape == (2, full.states.shape[1])
    assert np.allclose(tip.s, [full.s[0], full.s[-1]])
    assert np.allclose(tip.tip_position, full.tip_position, atol=1e-14)
    assert np.allclose(tip.states[0], full.states[0], atol=1e-14)

    def tip_of(force, dense):
        return cj.solve(ROD, load=cj.Load(tip_force=force), dense=dense).tip_position

    f = jnp.array([1.0, 0.3, -0.5])
    d_full = jax.jacfwd(lambda x: tip_of(x, True))(f)
    d_tip = jax.jacfwd(lambda x: tip_of(x, False))(f)
    rev = jax.jacrev(lambda x: tip_of(x, False))(f)
    assert np.allclose(d_tip, d_full, atol=1e-12)
    assert np.allclose(rev, d_full, atol=1e-12)
    assert np.allclose(d_tip, central_difference(lambda x: tip_of(x, False), f),
                       rtol=1e-6, atol=1e-9)


def test_newton_step_chord_correction():
    """Once a Newton step has cut the residual tenfold, the chord step with the same
    Jacobian cuts it again: one iteration ends far below a plain Newton step."""
    from ctr_jax._core.shooting import _newton_step, _norm, _scaled_residual

    load = cj.Load(tip_force=[1.0, 0.0, -0.5])
    near = cj.solve(ROD, load=cj.Load(tip_force=[1.1, 0.0, -0.5])).unknowns
    fn = _scaled_residual(ROD, cj.FixedStep(), jnp.zeros(0), load)
    r0 = fn(near)[0]
    J = jax.jacfwd(lambda u: fn(u)[0])(near)
    plain = _norm(fn(near - jnp.linalg.solve(J, r0))[0])
    x1, n1, y1, n0, progressed = _newton_step(fn, near, 8, 1e-14)
    assert bool(progressed) and float(n0) == float(_norm(r0))
    assert float(plain) < 0.1 * float(n0), "the plain step is in the quadratic regime"
    assert float(n1) < 0.1 * float(plain)
    assert np.isclose(float(n1), float(_norm(fn(x1)[0])), rtol=1e-12, atol=0)
    assert np.allclose(y1, fn(x1)[1], atol=1e-14)


def test_no_load_and_an_explicit_zero_load_share_one_program():
    rod = cj.Rod.from_material(0.2, 1e-3, 60e9, shear_modulus=23e9)
    # A step count no other test uses: the first solve below must compile.
    steps = cj.FixedStep(steps_per_segment=13)
    traces = lambda: eqx.debug.get_num_traces(solve_module._solve.__wrapped__)  # noqa: E731
    before = traces()
    a = cj.solve(rod, integrator=steps)
    after_first = traces()
    b = cj.solve(rod, None, cj.Load(), integrator=steps)
    c = cj.solve(rod, None, cj.Load(tip_force=[0.1, 0.0, 0.0]), integrator=steps)
    assert after_first == before + 1 and traces() == after_first
    np.testing.assert_array_equal(a.tip_position, b.tip_position)
    assert float(c.tip_position[0]) > 0.0
