"""Jacobians and compliance matrices (dissertation §5.1): four methods, one answer.

Compile time dominates these tests, so every model and load keeps one structure and the
jitted stages are reused across tests (module-scoped fixtures).
"""

import json
import os
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jaxtyping import Array, Float

import ctr_jax as ctr
from ctr_jax import jacobian_json, jacobians, work_conjugate_compliance
from ctr_jax.lie import hat, log_se3, make_transform

INTEGRATOR = ctr.FixedStep(steps_per_segment=16)
ROOT = Path(__file__).resolve().parents[1]


class InsertedRod(ctr.AbstractRobotModel):
    """A Kirchhoff rod with actuators and moving breakpoints, for the tests only.

    $q = [\\alpha, \\beta, \\kappa]$: the base is rotated by $\\alpha$ about $z$; the rod
    is inserted by $\\beta \\le 0$ (exposed length $L + \\beta$), so both the boundary
    between its straight proximal section and its curved distal section,
    $s_1 = L_s + \\beta$, and the tip move with $\\beta$; $\\kappa$ is the distal
    section's curvature about the local $x$ axis (an actuator that enters the vector
    field directly). Integration stops at `stop` (∞ by default), which lets the tests
    read the state at a fixed arc length.
    """

    bending_torsion_stiffness: Float[Array, "3"]
    length: Float[Array, ""]
    straight_length: Float[Array, ""]
    stop: Float[Array, ""]

    @property
    def num_states(self):
        return 18

    @property
    def num_unknowns(self):
        return 6

    @property
    def num_actuators(self):
        return 3

    def num_segments(self, load):
        return 2

    def breakpoints(self, q, load):
        beta = q[1]
        s = jnp.stack(
            [jnp.zeros_like(beta), self.straight_length + beta, self.length + beta]
        )
        return jnp.minimum(s, self.stop)

    def initial_state(self, unknowns, q, load):
        c, s = jnp.cos(q[0]), jnp.sin(q[0])
        zero, one = jnp.zeros_like(c), jnp.ones_like(c)
        R0 = jnp.stack(
            [
                jnp.stack([c, -s, zero]),
                jnp.stack([s, c, zero]),
                jnp.stack([zero, zero, one]),
            ]
        )
        return jnp.concatenate([jnp.zeros(3), R0.reshape(9), unknowns])

    def vector_field(self, s, y, q, load, segment):
        R = y[3:12].reshape(3, 3)
        n, m = y[12:15], y[15:18]
        kappa = q[2] if segment.index == 1 else jnp.zeros_like(q[2])
        u = (R.T @ m) / self.bending_torsion_stiffness + jnp.stack(
            [kappa, jnp.zeros_like(kappa), jnp.zeros_like(kappa)]
        )
        dp = R[:, 2]
        return jnp.concatenate(
            [dp, (R @ hat(u)).reshape(9), -load.distributed_force, -jnp.cross(dp, n)]
        )

    def residual(self, y_end, q, load):
        return jnp.concatenate(
            [y_end[12:15] - load.tip_force, y_end[15:18] - load.tip_moment]
        )

    def residual_scale(self, q, load):
        EI = self.bending_torsion_stiffness[0]
        return jnp.concatenate(
            [jnp.full(3, EI / self.length**2), jnp.full(3, EI / self.length)]
        )

    def pose(self, y):
        return y[:3], y[3:12].reshape(3, 3)


def _inserted_rod(stop=jnp.inf):
    EI = 60e9 * np.pi * (2e-3) ** 4 / 64
    return InsertedRod(
        bending_torsion_stiffness=jnp.array([EI, EI, EI / 1.3]),
        length=jnp.asarray(0.3),
        straight_length=jnp.asarray(0.18),
        stop=jnp.asarray(stop, dtype=float),
    )


Q = jnp.array([0.3, -0.04, 6.0])
ACT_LOAD = ctr.Load(tip_force=(0.15, -0.2, 0.1), tip_moment=(0.01, 0.0, -0.005))
ROD = ctr.Rod.from_material(
    0.3, 2e-3, 60e9, shear_modulus=23e9, sections=[(0.3, (5.0, 1.0, 0.0))]
)
# One point load (two segments); the second load has the same structure and only dead
# forces (conservative), for the symmetry tests.
ROD_LOAD = ctr.Load(
    tip_force=(0.2, -0.1, 0.15),
    tip_moment=(0.01, -0.02, 0.005),
    point_arc_lengths=(0.12,),
    point_forces=((0.0, 0.1, -0.05),),
    point_moments=((0.005, 0.0, 0.0),),
)
ROD_DEAD = ctr.Load(
    tip_force=(0.2, -0.1, 0.15),
    point_arc_lengths=(0.12,),
    point_forces=((0.0, 0.1, -0.05),),
)


def _all_methods(model, q, load):
    out = {}
    for method in ("propagation", "autodiff", "ivp_fd", "bvp_fd"):
        res = jacobians(
            model,
            q,
            load,
            method=method,
            along=True,
            integrator=INTEGRATOR,
            fd_scheme="central",
        )
        assert bool(res.converged), f"{method}: solve did not converge"
        out[method] = res
    return out


@pytest.fixture(scope="module")
def actuated():
    return _all_methods(_inserted_rod(), Q, ACT_LOAD)


@pytest.fixture(scope="module")
def rod():
    return _all_methods(ROD, None, ROD_LOAD)


def _rel(a, b):
    a, b = np.asarray(a), np.asarray(b)
    return np.max(np.abs(a - b)) / np.max(np.abs(b))


FIELDS = (
    "spatial_jacobian",
    "spatial_compliance",
    "body_jacobian",
    "body_compliance",
    "point_spatial_compliance",
    "spatial_jacobian_along",
    "spatial_compliance_along",
    "body_jacobian_along",
    "body_compliance_along",
)


def _check_agreement(results, fields):
    ref = results["propagation"]
    for name in fields:
        a = getattr(ref, name)
        if a.size == 0:
            continue
        err_ad = _rel(getattr(results["autodiff"], name), a)
        assert err_ad < 1e-11, (
            f"{name}: autodiff vs derivative propagation, rel. {err_ad:.2e}"
        )
        for fd in ("ivp_fd", "bvp_fd"):
            err = _rel(getattr(results[fd], name), a)
            assert err < 1e-5, f"{name}: {fd} vs derivative propagation, rel. {err:.2e}"


def _tip_pose(res):
    return make_transform(res.tip_rotation, res.tip_position)


def _spatial_change(g1, g0):
    """$\\log(g_1 g_0^{-1})^\\vee$: the spatial twist taking $g_0$ to $g_1$."""
    return log_se3(g1 @ jnp.linalg.inv(g0))


# --- the actuated model: J and C with moving breakpoints ---------------------------------


def test_methods_agree_actuated(actuated):
    _check_agreement(actuated, FIELDS)
    ref = actuated["propagation"]
    assert ref.spatial_jacobian.shape == (6, 3)
    assert ref.spatial_compliance_along.shape == (2 * 17, 6, 6)


def test_jacobian_predicts_actuation_step(actuated):
    model, ref = _inserted_rod(), actuated["propagation"]
    dq = jnp.array([2e-4, 1e-5, 3e-3])
    for sign in (1.0, -1.0):
        res = jacobians(
            model,
            Q + sign * dq,
            ACT_LOAD,
            along=True,
            integrator=INTEGRATOR,
            guess=ref.unknowns,
        )
        twist = _spatial_change(_tip_pose(res), _tip_pose(ref))
        predicted = ref.spatial_jacobian @ (sign * dq)
        err = np.linalg.norm(twist - predicted) / np.linalg.norm(predicted)
        assert err < 2e-3, f"tip twist for an actuation step: rel. error {err:.2e}"


def test_compliance_predicts_wrench_step(actuated):
    model, ref = _inserted_rod(), actuated["propagation"]
    dw = jnp.array([1e-3, -2e-3, 1e-3, 1e-4, 5e-5, -1e-4])
    load = ACT_LOAD.with_tip_wrench(ACT_LOAD.tip_wrench + dw)
    res = jacobians(model, Q, load, along=True, integrator=INTEGRATOR, guess=ref.unknowns)
    twist = _spatial_change(_tip_pose(res), _tip_pose(ref))
    predicted = ref.spatial_compliance @ dw
    err = np.linalg.norm(twist - predicted) / np.linalg.norm(predicted)
    assert err < 5e-3, f"tip twist for a wrench step: rel. error {err:.2e}"


def test_moving_breakpoint_columns_at_fixed_arc_length(actuated):
    """β moves the section boundary $s_1$ and the tip: the fixed-$s$ Jacobian along the
    robot (jump terms of §5.2) against finite differences of the state at a fixed arc
    length, read by stopping the integration there."""
    ref = actuated["propagation"]
    h = 1e-6
    e_beta = jnp.array([0.0, h, 0.0])
    sols = {
        sign: jacobians(
            _inserted_rod(),
            Q + sign * e_beta,
            ACT_LOAD,
            along=True,
            integrator=INTEGRATOR,
            guess=ref.unknowns,
        )
        for sign in (1.0, -1.0)
    }
    base_u = ref.unknowns

    @eqx.filter_jit
    def state_at(stop, unknowns, q):
        y, _, _ = ctr.integrate(_inserted_rod(stop), INTEGRATOR, unknowns, q, ACT_LOAD)
        return make_transform(y[3:12].reshape(3, 3), y[:3])

    npseg = 17
    s1 = float(ref.s[npseg - 1])
    assert abs(s1 - float(ref.s[npseg])) < 1e-15
    # (node, finite-difference signs): interior nodes centrally; the moving breakpoint
    # from each side (s1 moves right for +h: the fixed point s1 then lies in segment 0).
    cases = [
        (5, (1.0, -1.0)),
        (npseg + 9, (1.0, -1.0)),
        (npseg - 1, (1.0, 0.0)),
        (npseg, (0.0, -1.0)),
    ]
    for node, (a, b) in cases:
        s_fixed = ref.s[node]
        g = {
            0.0: state_at(s_fixed, base_u, Q),
            1.0: state_at(s_fixed, sols[1.0].unknowns, Q + e_beta),
            -1.0: state_at(s_fixed, sols[-1.0].unknowns, Q - e_beta),
        }
        fd = _spatial_change(g[a], g[0.0]) - _spatial_change(g[b], g[0.0])
        fd = fd / ((a - b) * h)
        column = ref.spatial_jacobian_along[node, :, 1]
        err = np.max(np.abs(fd - column)) / np.max(np.abs(column))
        assert err < 1e-4, f"∂g/∂β at fixed s = {float(s_fixed):.4f}: rel. error {err:.2e}"
    # The dissertation's transition: E⁺ − E⁻ = Ad_g (ξ⁻ − ξ⁺) ∂s₁/∂β, with ∂s₁/∂β = 1.
    jump = (
        ref.spatial_jacobian_along[npseg, :, 1]
        - ref.spatial_jacobian_along[npseg - 1, :, 1]
    )
    g1 = make_transform(ref.rotation[npseg], ref.position[npseg])
    xi_jump = jnp.array([0.0, 0.0, 0.0, -Q[2], 0.0, 0.0])  # ξ⁻ − ξ⁺: u* jumps by κ e_x
    expected = ctr.lie.adjoint(g1) @ xi_jump
    assert np.allclose(jump, expected, rtol=1e-8, atol=1e-10), "β-column jump at s₁"


def test_tip_jacobian_moving_tip(actuated):
    """At the moving tip the total derivative includes the tip's own motion: the
    fixed-s column at the last node plus
    $\\mathrm{Ad}_g \\xi(\\ell)\\, \\partial\\ell/\\partial\\beta$."""
    ref = actuated["propagation"]
    g = _tip_pose(ref)
    R = ref.tip_rotation
    m_body = R.T @ jnp.asarray(ACT_LOAD.tip_moment)
    u = m_body / _inserted_rod().bending_torsion_stiffness + jnp.array([Q[2], 0.0, 0.0])
    xi = jnp.concatenate([jnp.array([0.0, 0.0, 1.0]), u])
    total = ref.spatial_jacobian_along[-1, :, 1] + ctr.lie.adjoint(g) @ xi
    # (u from the applied moment, equal to m(ℓ) up to the shooting tolerance)
    assert np.allclose(ref.spatial_jacobian[:, 1], total, rtol=1e-6, atol=1e-9)


def test_shooting_with_propagated_jacobian(actuated):
    """`PropagatedNewton` is a shooting strategy: the same root as the default
    `Newton`, through `solve` and `jacobians`, and its own result codes."""
    ref = actuated["propagation"]
    model = _inserted_rod()
    guess = ref.unknowns * 0.9
    solver = ctr.PropagatedNewton()
    u, stats, y_end = eqx.filter_jit(solver.shoot)(model, Q, ACT_LOAD, guess, INTEGRATOR)
    assert bool(stats.converged), "Newton with B_u from derivative propagation"
    assert stats.result == ctr.Result.successful
    assert np.allclose(u, ref.unknowns, rtol=1e-8, atol=1e-12)
    # The distal state it reports is the one at the root.
    y_ref, _, _ = ctr.integrate(model, INTEGRATOR, u, Q, ACT_LOAD)
    assert np.allclose(y_end, y_ref, rtol=0.0, atol=1e-14)

    sol = ctr.solve(model, Q, ACT_LOAD, guess=guess, integrator=INTEGRATOR, newton=solver)
    assert sol.result == ctr.Result.successful
    assert np.allclose(sol.tip_position, ref.tip_position, rtol=0.0, atol=1e-12)

    J = jacobians(model, Q, ACT_LOAD, guess=guess, integrator=INTEGRATOR, newton=solver)
    assert np.allclose(J.spatial_jacobian, ref.spatial_jacobian, rtol=1e-7, atol=1e-10)
    with pytest.warns(DeprecationWarning, match="PropagatedNewton"):
        old = jacobians(model, Q, ACT_LOAD, guess=guess, integrator=INTEGRATOR,
                        shooting="propagation")
    assert np.array_equal(old.spatial_jacobian, J.spatial_jacobian)

    # Without continuation, a budget too small to converge is reported as such.
    short = ctr.PropagatedNewton(max_total_steps=2)
    _, stats, _ = eqx.filter_jit(short.shoot)(model, Q, ACT_LOAD, guess, INTEGRATOR)
    assert not bool(stats.converged)
    assert stats.result == ctr.Result.max_steps_reached


def test_shooting_strategy_is_checked():
    model = _inserted_rod()
    with pytest.raises(TypeError, match="shooting strategy"):
        ctr.solve(model, Q, newton="propagation")
    with pytest.raises(TypeError, match="shooting strategy"):
        jacobians(model, Q, newton=None)
    with pytest.raises(TypeError, match="must be a ctr_jax.Newton"):
        ctr.solve_batch(model, np.asarray(Q)[None], newton=ctr.PropagatedNewton())


# --- the rod: compliance under tip and point loads ---------------------------------------


def test_methods_agree_rod(rod):
    _check_agreement(rod, FIELDS)
    ref = rod["propagation"]
    assert ref.spatial_jacobian.shape == (6, 0)
    assert ref.point_spatial_compliance.shape == (1, 6, 6)


def test_rod_compliance_predicts_point_and_tip_wrench(rod):
    ref = rod["propagation"]
    dw = jnp.array([1e-3, 2e-3, -1e-3, 1e-4, -5e-5, 1e-4])
    tip = ROD_LOAD.with_tip_wrench(ROD_LOAD.tip_wrench + dw)
    point = eqx.tree_at(
        lambda ld: (ld.point_forces, ld.point_moments),
        ROD_LOAD,
        (ROD_LOAD.point_forces + dw[None, :3], ROD_LOAD.point_moments + dw[None, 3:]),
    )
    for load, C, what in (
        (tip, ref.spatial_compliance, "tip"),
        (point, ref.point_spatial_compliance[0], "point"),
    ):
        res = jacobians(
            ROD, None, load, along=True, integrator=INTEGRATOR, guess=ref.unknowns
        )
        twist = _spatial_change(_tip_pose(res), _tip_pose(ref))
        predicted = C @ dw
        err = np.linalg.norm(twist - predicted) / np.linalg.norm(predicted)
        assert err < 5e-3, f"tip twist for a {what} wrench step: rel. error {err:.2e}"


@pytest.fixture(scope="module")
def rod_dead():
    return jacobians(ROD, None, ROD_DEAD, along=True, integrator=INTEGRATOR)


def test_compliance_symmetric_for_conservative_loads(rod_dead, rod):
    """Dead forces, no applied moments: $[\\delta p; \\omega]$ per $[F; L]$ is the inverse
    Hessian of the potential energy, so symmetric (Maxwell–Betti). Runge–Kutta
    shooting is not a variational discretisation: symmetric to truncation error."""
    tol = 1e-6  # RK4, 16 steps per segment: the asymmetry is ~5e-8
    res = rod_dead
    C = work_conjugate_compliance(res.spatial_compliance, res.tip_position)
    assert _rel(C, C.T) < tol, "tip compliance in work-conjugate coordinates"
    assert _rel(res.tip_frame_compliance, res.tip_frame_compliance.T) < tol
    # Reciprocity between the point load at s_j and the tip.
    node = int(np.argmin(np.abs(np.asarray(res.s) - 0.12)))
    tip_per_point = work_conjugate_compliance(
        res.point_spatial_compliance[0], res.tip_position
    )
    point_per_tip = work_conjugate_compliance(
        res.spatial_compliance_along[node], res.position[node]
    )
    assert _rel(tip_per_point, point_per_tip.T) < tol, "reciprocity tip ↔ point load"
    # A general applied moment breaks the symmetry (a check that the test can fail).
    general = rod["propagation"]
    C_moment = work_conjugate_compliance(general.spatial_compliance, general.tip_position)
    asym = _rel(C_moment, C_moment.T)
    assert asym > 1e-3, f"applied moments: asymmetry {asym:.1e}"


def test_probe_wrench_arc_length(rod_dead):
    """`wrench_arc_lengths` adds a zero point load: its compliance column block is the
    transpose of the along-s tip compliance there (reciprocity)."""
    load = ctr.Load(tip_force=(0.2, -0.1, 0.15))
    res = jacobians(
        ROD, None, load, along=True, integrator=INTEGRATOR, wrench_arc_lengths=[0.2]
    )
    assert res.point_spatial_compliance.shape == (1, 6, 6)
    node = int(np.argmin(np.abs(np.asarray(res.s) - 0.2)))
    a = work_conjugate_compliance(res.point_spatial_compliance[0], res.tip_position)
    b = work_conjugate_compliance(res.spatial_compliance_along[node], res.position[node])
    assert _rel(a, b.T) < 1e-6, "reciprocity tip ↔ probe wrench"


def test_body_versions(rod):
    ref = rod["propagation"]
    g = _tip_pose(ref)
    Ad_inv = ctr.lie.adjoint(ctr.lie.inverse_transform(g))
    assert np.allclose(ref.body_compliance, Ad_inv @ ref.spatial_compliance, atol=1e-14)
    block = jax.scipy.linalg.block_diag(ref.tip_rotation, ref.tip_rotation)
    assert np.allclose(ref.tip_frame_compliance, ref.body_compliance @ block, atol=1e-14)


def test_jacobian_json(actuated):
    ref = actuated["propagation"]
    out = jacobian_json(ref)
    text = json.dumps(out, allow_nan=False)
    back = json.loads(text)
    assert back["converged"] is True
    assert np.asarray(back["spatial_jacobian"]).shape == (6, 3)
    assert np.asarray(back["spatial_compliance"]).shape == (6, 6)
    assert np.asarray(back["along"]["spatial_compliance"]).shape == (34, 6, 6)
    assert "along" not in jacobian_json(ref, along=False)


def test_invalid_method():
    with pytest.raises(ValueError, match="method"):
        jacobians(ROD, method="magic")
    with pytest.raises(ValueError, match="go with a method named by a string"):
        jacobians(ROD, method=ctr.IVPFiniteDifference(), fd_scheme="central")
    with pytest.raises(ValueError, match="scheme must be"):
        ctr.BVPFiniteDifference(scheme="upwind")
    with pytest.raises(ValueError, match="relative step"):
        ctr.IVPFiniteDifference(step=0.0)


def test_failed_solve_reports_why():
    res = jacobians(ROD, load=ctr.Load(tip_force=(80.0, 0.0, 0.0)),
                    newton=ctr.Newton(max_total_steps=1))
    assert not bool(res.converged) and bool(res.result == ctr.Result.max_steps_reached)
    assert jacobian_json(res)["reason"].startswith("the Newton iteration budget ran out")
    assert np.all(np.isnan(res.spatial_compliance))
    assert jacobian_json(jacobians(ROD))["reason"] == ""


def test_method_objects_are_the_named_methods():
    load = ctr.Load(tip_force=(0.3, 0.0, -0.1))
    for obj, name, options in [
        (ctr.Propagation(), "propagation", {}),
        (ctr.ForwardAutodiff(), "autodiff", {}),
        (ctr.IVPFiniteDifference(step=1e-6, scheme="central"), "ivp_fd",
         dict(fd_step=1e-6, fd_scheme="central")),
        (ctr.BVPFiniteDifference(batched=False), "bvp_fd", dict(fd_batched=False)),
    ]:
        a = jacobians(ROD, load=load, method=obj)
        b = jacobians(ROD, load=load, method=name, **options)
        assert a.method == b.method == name
        np.testing.assert_array_equal(a.spatial_compliance, b.spatial_compliance)


# --- the dissertation's robots (slow to compile: opt in) ------------------------------

SLOW = pytest.mark.skipif(
    not os.environ.get("CTR_JAX_SLOW_TESTS"),
    reason="compiles the concentric-tube and tendon models (minutes); "
    "set CTR_JAX_SLOW_TESTS=1",
)


def _robot_case(name):
    from ctr_jax.robot_files import load_robot

    model = load_robot(ROOT / "robots" / name)
    if name == "table5_1.toml":
        q = jnp.array([0.4, -0.3, 0.8, -0.1, -0.06, -0.02])
        load = ctr.Load(tip_force=(0.0, -0.4, 0.0))
    else:
        q = jnp.array([0.0, 1.5, 0.0, 0.0, 2.0, 0.0])
        load = ctr.Load(tip_force=(0.0, 0.05, 0.0))
    return model, q, load


@SLOW
@pytest.mark.parametrize("name", ["table5_1.toml", "tendon_prototype.toml"])
def test_methods_agree_dissertation_robots(name):
    model, q, load = _robot_case(name)
    integrator = ctr.FixedStep(steps_per_segment=8)
    res = {
        m: jacobians(model, q, load, method=m, along=True, integrator=integrator)
        for m in ("propagation", "autodiff", "ivp_fd")
    }
    for m, r in res.items():
        assert bool(r.converged), f"{name}: {m} did not converge"
    ref = res["propagation"]
    for field in ("spatial_jacobian", "spatial_compliance", "spatial_jacobian_along"):
        a = getattr(ref, field)
        err = _rel(getattr(res["autodiff"], field), a)
        assert err < 1e-10, f"{name} {field}: autodiff vs propagation rel. {err:.1e}"
        err = _rel(getattr(res["ivp_fd"], field), a)
        assert err < 1e-4, f"{name} {field}: IVP-FD vs propagation rel. {err:.1e}"
    # J predicts a small actuation step.
    dq = 1e-4 * jnp.ones_like(q)
    step = jacobians(
        model, q + dq, load, along=True, integrator=integrator, guess=ref.unknowns
    )
    twist = _spatial_change(_tip_pose(step), _tip_pose(ref))
    predicted = ref.spatial_jacobian @ dq
    err = np.linalg.norm(twist - predicted) / np.linalg.norm(predicted)
    assert err < 1e-2, f"{name}: tip twist for an actuation step, rel. error {err:.1e}"


def test_finite_differences_agree_at_their_defaults():
    """Both finite-difference methods at their default scheme and step (forward, the
    dissertation's) agree with derivative propagation to 1e-5 relative on the actuated
    rod (the base and the perturbed BVPs solved to `BVP_FD_TOL`: at the solve's own
    1e-10 the BVP quotients were 1e-5 and more off)."""
    from ctr_jax._jacobians import BVP_FD_TOL

    assert BVP_FD_TOL < 1e-10
    model = _inserted_rod()
    ref = jacobians(model, Q, ACT_LOAD, integrator=INTEGRATOR)
    for method in ("ivp_fd", "bvp_fd"):
        res = jacobians(model, Q, ACT_LOAD, method=method, integrator=INTEGRATOR)
        assert bool(res.converged)
        for name in ("spatial_jacobian", "spatial_compliance"):
            err = _rel(getattr(res, name), getattr(ref, name))
            assert err < 1e-5, f"{method} {name}: rel. {err:.2e} at the defaults"
