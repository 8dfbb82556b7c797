"""Tendon-driven robots (dissertation, chapter 4): the coupled model (4.13–4.20), the
point-moment model (4.2.8), routes, continuation and robot files.

Compilation dominates the cost of this file, so almost every solve goes through one
robot structure (`MIXED`: straight, helical and polynomial tendons, one ending
mid-length) and one load structure (no point loads), reused by changing array values
only; point loads and shear/extension share a second, one-tendon structure.
"""

import math
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import central_difference

from ctr_jax import (
    FixedStep,
    HelicalRoute,
    Load,
    PolynomialAngleRoute,
    RobotFileError,
    Rod,
    StraightRoute,
    TabulatedRoute,
    TendonRobot,
    solve,
    solve_batch,
)
from ctr_jax.lie import vee
from ctr_jax.models.tendon_routes import route_samples
from ctr_jax.robot_files import load_robot, robot_from_dict

ROBOTS = Path(__file__).resolve().parent.parent / "robots"

# The prototype of section 4.4.1.
LENGTH = 0.242
DIAMETER = 0.8e-3
E = 210e9
NU = 0.3125
OFFSET = 8e-3
WEIGHT = (-0.47, 0.0, 0.0)  # self-weight along -x ("up" is +x)
EI = E * math.pi * DIAMETER**4 / 64
GJ = E / (2 * (1 + NU)) * math.pi * DIAMETER**4 / 32
EA = E * math.pi * DIAMETER**2 / 4
POLY = (0.0, 6.0, 320.0, -2849.0, 5887.0)  # eq. 4.28, rad
END_0 = 0.10  # tendon 0 ends here
POINT_S = 0.15  # arc length of the point load of the one-tendon robot


def _backbone(weight=(0.0, 0.0, 0.0), model="kirchhoff"):
    return Rod.from_material(
        LENGTH, DIAMETER, E, poisson_ratio=NU, model=model, weight_per_length=weight
    )


def _tabulated():
    s = np.linspace(0.0, LENGTH, 9)
    angle = 1.5 * np.sin(np.pi * s / LENGTH) + 0.3
    radius = OFFSET * (0.8 + 0.2 * np.cos(2 * np.pi * s / LENGTH))
    return TabulatedRoute(s, np.stack([radius * np.cos(angle), radius * np.sin(angle)], 1))


def _mixed(weight=(0.0, 0.0, 0.0), turns=1.0 / LENGTH, tendon_model="coupled"):
    routes = [
        StraightRoute([OFFSET, 0.0]),  # 0: top, ends mid-length
        StraightRoute([0.0, OFFSET]),  # 1: side
        HelicalRoute(OFFSET, turns, 0.0),  # 2
        PolynomialAngleRoute(OFFSET, POLY),  # 3: eq. 4.28
    ]
    ends = [END_0, LENGTH, LENGTH, LENGTH]
    return TendonRobot(
        _backbone(weight),
        routes,
        ends,
        tendon_model=tendon_model,
        cross_section_radius=0.01,
    )


MIXED = _mixed()
MIXED_PM = MIXED.with_tendon_model("point_moment")


def _load(tip_force=(0, 0, 0), tip_moment=(0, 0, 0), f=(0, 0, 0)):
    return Load(tip_force=tip_force, tip_moment=tip_moment, distributed_force=f)


def _q(**tensions):
    q = np.zeros(4)
    for key, value in tensions.items():
        q[int(key[1:])] = value
    return jnp.asarray(q)


def _with_weight(model, weight):
    return eqx.tree_at(
        lambda m: m.backbone.weight_per_length, model, jnp.asarray(weight, float)
    )


@eqx.filter_jit
def _tip_jacobian(model, q, load):
    """d(tip position, tip rotation)/dq through the solver (implicit derivatives)."""

    def tip(qq):
        sol = solve(model, qq, load)
        return jnp.concatenate([sol.tip_position, sol.tip_rotation.reshape(9)])

    return jax.jacfwd(tip)(q)


def _solved(model, q, load):
    sol = solve(model, q, load)
    assert bool(sol.converged), f"solve did not converge (residual {sol.residual_norm})"
    return sol


# --- the plain rod as a special case --------------------------------------------------


def test_zero_tension_is_the_plain_rod():
    load = _load(tip_force=(0.05, -0.02, 0.01), tip_moment=(0, 0.002, 0.001))
    # Same integration grid: the rod gets a (straight-to-straight) section boundary
    # where tendon 0 ends.
    rod = Rod.from_material(LENGTH, DIAMETER, E, poisson_ratio=NU, weight_per_length=WEIGHT,
                            sections=[(END_0, (0.0, 0.0, 0.0))])
    ref = _solved(rod, None, load)
    for model in (_with_weight(MIXED, WEIGHT), _with_weight(MIXED_PM, WEIGHT)):
        sol = _solved(model, jnp.zeros(4), load)
        np.testing.assert_allclose(
            sol.tip_position, ref.tip_position, atol=1e-12, err_msg="tip position"
        )
        np.testing.assert_allclose(
            sol.tip_rotation, ref.tip_rotation, atol=1e-10, err_msg="tip rotation"
        )
        np.testing.assert_allclose(
            sol.unknowns, ref.unknowns, atol=1e-10, err_msg="base wrench"
        )
    assert float(jnp.linalg.norm(ref.tip_position[:2])) > 0.01, "the load bends the rod"


# --- tendons ending mid-length: exact circular arcs -------------------------------------


@pytest.mark.parametrize("model", [MIXED, MIXED_PM], ids=["coupled", "point_moment"])
def test_tendon_ending_mid_length(model):
    # Without external load a straight tendon at offset d bends a Kirchhoff backbone with
    # the constant moment tau*d (both models, any deflection), so the backbone is a
    # circular arc of curvature tau*d/EI up to the tendon's end and straight after it.
    tau = 3.0
    sol = _solved(model, _q(t0=tau), _load())
    kappa = tau * OFFSET / EI
    s = np.asarray(sol.s)
    on_arc = s <= END_0
    arc = np.stack(
        [(1 - np.cos(kappa * s)) / kappa, 0 * s, np.sin(kappa * s) / kappa], axis=1
    )
    end = np.array(
        [(1 - math.cos(kappa * END_0)) / kappa, 0.0, math.sin(kappa * END_0) / kappa]
    )
    tangent = np.array([math.sin(kappa * END_0), 0.0, math.cos(kappa * END_0)])
    line = end + (s - END_0)[:, None] * tangent
    expected = np.where(on_arc[:, None], arc, line)
    np.testing.assert_allclose(sol.position, expected, atol=1e-8, err_msg="backbone shape")
    assert float(sol.tip_position[0]) > 0.02, "the tendon on +x bends the robot towards +x"


@pytest.mark.parametrize("model", ["coupled", "point_moment"])
def test_point_load_where_a_tendon_ends_is_applied_once(model):
    # A point load exactly at tendon 0's end: the two breakpoints coincide, and the
    # core's event record tells the jump which is which, so the termination and the
    # load are each applied once, the termination first, from the tendon's tangent on
    # the proximal side. That is the same as a load just beyond the end (a load
    # doubled or lost would move the tip by centimetres). The coupled model balances
    # the whole section's wrench, so there a load just before the end agrees too; the
    # point-moment model's termination follows the curvature, which a point moment
    # just before the end has changed.
    robot = MIXED.with_tendon_model(model)
    q = _q(t0=2.0, t2=1.0)

    def tip(s_point, scale=1.0):
        load = Load(point_arc_lengths=[s_point],
                    point_forces=[[0.0, 0.3 * scale, -0.2 * scale]],
                    point_moments=[[0.0, 0.0, 0.004 * scale]])
        return np.asarray(_solved(robot, q, load).tip_position)

    at = tip(END_0)
    np.testing.assert_allclose(at, tip(END_0 + 1e-9), atol=1e-8)
    before = tip(END_0 - 1e-9)
    if model == "coupled":
        np.testing.assert_allclose(at, before, atol=1e-8)
    else:
        assert np.linalg.norm(at - before) > 1e-4, "the order matters without coupling"
    assert np.linalg.norm(at - tip(END_0, 0.0)) > 0.03, "the load moves the tip"


# --- coupled versus point-moment model --------------------------------------------------


def test_in_plane_loading_models_agree_and_out_of_plane_they_differ():
    # In-plane: tendon 0 (on +x) with weight, tip and point forces all in the x-z plane.
    # The tendon then runs along the backbone tangent, so the coupled model's extra
    # loads are an axial force, which a Kirchhoff backbone ignores: the models agree.
    heavy = _with_weight(MIXED, WEIGHT)
    heavy_pm = _with_weight(MIXED_PM, WEIGHT)
    in_plane = _load(tip_force=(-0.1, 0, 0.02), tip_moment=(0, 0.003, 0))
    a = _solved(heavy, _q(t0=2.94), in_plane)
    b = _solved(heavy_pm, _q(t0=2.94), in_plane)
    np.testing.assert_allclose(a.position, b.position, atol=1e-9, err_msg="in plane")
    assert abs(float(a.tip_position[1])) < 1e-12, "in-plane case stays in the plane"
    # Out of plane: tendon 1 (on +y) against gravity along -x and a tip load (the case
    # of section 4.4.5, 6.38 N and 0.196 N): the tendon no longer follows the tangent and
    # its distributed loads matter. The dissertation measured the two models 57 mm and
    # 12.8 mm from the data; they must differ by centimetres.
    out_of_plane = _load(tip_force=(-0.196, 0, 0))
    c = _solved(heavy, _q(t1=6.38), out_of_plane)
    d = _solved(heavy_pm, _q(t1=6.38), out_of_plane)
    gap = float(jnp.linalg.norm(c.tip_position - d.tip_position))
    assert gap > 0.02, f"out-of-plane tip positions differ by only {gap * 1e3:.2f} mm"


def test_in_plane_cosserat_models_agree_up_to_axial_compression():
    # With extension, the coupled model's tendon reaction compresses the backbone by
    # tau/EA per unit length; the point-moment model does not. The shapes agree
    # otherwise: the arc-length difference is tau*L/EA, the tip gap of the same order.
    tau = 4.0
    rod = _backbone(WEIGHT, model="cosserat")
    coupled = TendonRobot(rod, [StraightRoute([OFFSET, 0.0])])
    point = coupled.with_tendon_model("point_moment")
    load = Load(tip_force=(-0.05, 0.0, 0.0), point_arc_lengths=[POINT_S],
                point_forces=[[0.03, 0.0, 0.01]])
    a = _solved(coupled, jnp.array([tau]), load)
    b = _solved(point, jnp.array([tau]), load)

    def arc_length(sol):
        return float(jnp.sum(jnp.linalg.norm(jnp.diff(sol.position, axis=0), axis=1)))

    compression = tau * LENGTH / EA
    shortening = arc_length(b) - arc_length(a)
    assert shortening == pytest.approx(compression, rel=0.05), "axial compression"
    gap = float(jnp.linalg.norm(a.tip_position - b.tip_position))
    assert 0.2 * compression < gap < 3 * compression, f"tip gap {gap:.3g} m"
    # Global equilibrium with shear, extension and a point load (tendon tangent with v).
    _check_balance(coupled, [tau], load, a, tol=1e-7)


# --- equilibrium ----------------------------------------------------------------------


def _simpson(s, values, num_segments):
    s = np.asarray(s).reshape(num_segments, -1)
    v = np.asarray(values).reshape(num_segments, s.shape[1], -1)
    h = (s[:, -1] - s[:, 0]) / (s.shape[1] - 1)
    w = np.ones(s.shape[1])
    w[1:-1:2], w[2:-1:2] = 4.0, 2.0
    return np.einsum("k,n,knd->d", h / 3.0, w, v)


def _check_balance(model, q, load, sol, tol):
    # The robot beyond its base section is held by the backbone's n(0), m(0) and by
    # the tendons, each pulling with tau_i along its own tangent where it crosses the
    # base section: together they balance every external load (and the self-weight).
    q = np.asarray(q, dtype=float)
    rod = model.backbone
    y0 = np.asarray(sol.states[0])
    p0, R0 = y0[:3], y0[3:12].reshape(3, 3)
    n0, m0 = y0[12:15], y0[15:18]
    u0 = (R0.T @ m0) / np.asarray(rod.bending_torsion_stiffness)  # straight reference
    v0 = np.array([0.0, 0.0, 1.0])
    if rod.shear_extension:
        v0 = v0 + (R0.T @ n0) / np.asarray(rod.shear_extension_stiffness)
    force, moment = n0.copy(), m0.copy()
    for i, route in enumerate(model.routes):
        r, dr, _ = (np.asarray(x) for x in route(0.0))
        tangent = R0 @ (np.cross(u0, r) + dr + v0)
        pull = q[i] * tangent / np.linalg.norm(tangent)
        force += pull
        moment += np.cross(R0 @ r, pull)
    f = np.asarray(load.distributed_force + rod.weight_per_length)
    pos = np.asarray(sol.position)
    s = np.asarray(sol.s)
    ext_force = np.asarray(load.tip_force) + f * LENGTH
    ext_moment = (
        np.asarray(load.tip_moment)
        + np.cross(pos[-1] - p0, load.tip_force)
        + _simpson(s, np.cross(pos - p0, f), model.num_segments(load))
    )
    for s_j, F_j, L_j in zip(
        np.asarray(load.point_arc_lengths), np.asarray(load.point_forces),
        np.asarray(load.point_moments),
    ):
        arm = pos[np.argmax(np.isclose(s, s_j, atol=0, rtol=1e-12))] - p0
        ext_force = ext_force + F_j
        ext_moment = ext_moment + L_j + np.cross(arm, F_j)
    scale = float(np.max(q)) + 0.1
    np.testing.assert_allclose(force, ext_force, atol=tol * scale, err_msg="force balance")
    np.testing.assert_allclose(
        moment, ext_moment, atol=tol * scale * LENGTH, err_msg="moment balance"
    )


def test_global_force_and_moment_balance_with_tendon_loads():
    model = _with_weight(MIXED, WEIGHT)
    load = _load(tip_force=(0.02, 0.05, -0.01), tip_moment=(0.0, 0.0, 0.002),
                 f=(0.0, 0.1, 0.0))
    q = _q(t0=1.0, t1=0.7, t2=1.2, t3=0.9)
    sol = _solved(model, q, load)
    # Exact in the model; the tolerance is the 16-step RK4 error (about 2e-6 N per N of
    # tension here, most of it from the fast-turning polynomial route of eq. 4.28).
    # Where tendon 0 ends, the curvature jumps and the other tendons kink; leaving
    # their kink forces out (eq. 4.20 alone) breaks this balance by 2.5e-3 N.
    _check_balance(model, q, load, sol, tol=2e-5)
    # The check itself can fail: dropping one tendon's pull breaks it.
    with pytest.raises(AssertionError):
        _check_balance(model, q.at[2].set(0.0), load, sol, tol=2e-5)


# --- helical routing ---------------------------------------------------------------------


def test_helical_tendon_twists_with_the_handedness_of_the_helix():
    # Linear order at zero tension (straight rod, no load): a tendon along
    # r = rho [cos θ, sin θ] with θ' = 2π k carries tension along the unit tangent
    # (r' + e3)/sqrt(1 + rho² θ'²), so the backbone carries the axial moment
    # -tau rho² θ' / sqrt(1 + rho² θ'²): the tip turns about +z by
    # d(phi_z)/d(tau) = -L rho² θ' / (GJ sqrt(1 + rho² θ'²)).
    for turns in (1.0 / LENGTH, -2.0 / LENGTH):
        model = _mixed(turns=turns)
        jac = np.asarray(_tip_jacobian(model, jnp.zeros(4), _load()))
        rate = 2 * math.pi * turns
        expected = -LENGTH * OFFSET**2 * rate / (GJ * math.sqrt(1 + (OFFSET * rate) ** 2))
        twist = float(vee(jnp.asarray(jac[3:, 2].reshape(3, 3)))[2])
        assert twist == pytest.approx(expected, rel=1e-6), "axial twist per newton"
    # Large deflection: the backbone bends towards the tendon, so its curvature
    # direction turns once around the axis with the helix (right-handed: +2π), and the
    # mirror-image helix gives the mirror-image robot.
    right = _solved(_mixed(turns=1.0 / LENGTH), _q(t2=2.0), _load())
    left = _solved(_mixed(turns=-1.0 / LENGTH), _q(t2=2.0), _load())
    np.testing.assert_allclose(
        np.asarray(left.position), np.asarray(right.position) * [1.0, -1.0, 1.0],
        atol=1e-10,
        err_msg="mirror-image helices give mirror-image shapes",
    )
    for sol, sign in ((right, 1.0), (left, -1.0)):
        R = np.asarray(sol.rotation)
        m = np.asarray(sol.states[:, 15:18])
        u = np.einsum("nji,nj->ni", R, m)  # body frame, proportional to curvature
        turned = np.unwrap(np.arctan2(u[:, 1], u[:, 0]))
        total = sign * (turned[-1] - turned[0])
        assert 1.5 * math.pi < total < 2.5 * math.pi, f"curvature turned {total:.3f} rad"


# --- derivatives ----------------------------------------------------------------------


def test_tension_gradients_match_finite_differences():
    model = _with_weight(MIXED, WEIGHT)
    load = _load(tip_force=(0.0, 0.02, 0.0))
    q = _q(t0=1.0, t1=0.5, t2=0.8, t3=0.6)
    jac = np.asarray(_tip_jacobian(model, q, load))[:3]

    def tip(qq):
        return solve(model, qq, load).tip_position

    fd = np.asarray(central_difference(tip, q, eps=1e-6))
    np.testing.assert_allclose(jac, fd, rtol=1e-5, atol=1e-9, err_msg="d tip / d tension")
    assert np.all(np.abs(jac).max(axis=0) > 1e-4), "every tendon moves the tip"


# --- hard cases -----------------------------------------------------------------------


def test_high_tension_and_large_load_converge_by_continuation():
    # Out-of-plane tension far beyond the experiments (30 N: the backbone curls through
    # about two turns) and a 1 N tip load. With 16 RK4 steps per segment plain Newton
    # from the straight guess does not get there (more than the 20 direct iterations
    # are used), continuation in tension and load does, and the answer satisfies global
    # equilibrium.
    model = _with_weight(MIXED, WEIGHT)
    load = _load(tip_force=(-1.0, 0.5, 0.0))
    q = _q(t1=30.0)
    sol = solve(model, q, load, integrator=FixedStep(steps_per_segment=16))
    assert bool(sol.converged)
    assert int(sol.iterations) > 20, "this case needs continuation"
    # Curvature near 60 1/m: 16 RK4 steps per segment leave about 2e-4 N per N of
    # tension (the error scales as tension x (step x curvature)^4).
    _check_balance(model, q, load, sol, tol=4e-4)
    # The model's default (8 fixed Dopri8 steps) is accurate enough for Newton to get
    # there directly, and balances the loads far more closely.
    best = _solved(model, q, load)
    _check_balance(model, q, load, best, tol=1e-6)


# --- outputs --------------------------------------------------------------------------


def test_plot_layers_are_backbone_and_tendon_paths():
    sol = _solved(MIXED, _q(t1=1.0), _load())
    layers = MIXED.plot_layers(sol)
    names = [name for name, _ in layers]
    assert names == ["backbone"] + [f"tendon {i}" for i in range(1, 5)]
    tendon0 = layers[1][1]
    # Tendon 0 stops at its end; it starts at the base offset.
    np.testing.assert_allclose(tendon0[0], [OFFSET, 0.0, 0.0], atol=1e-15)
    dist = np.linalg.norm(layers[2][1] - np.asarray(sol.position), axis=1)
    np.testing.assert_allclose(dist, OFFSET, rtol=1e-9, err_msg="tendon 1 stays at 8 mm")
    assert len(tendon0) < len(layers[0][1])


# --- inputs that are refused ----------------------------------------------------------


@pytest.mark.parametrize(
    "route, match",
    [
        (StraightRoute([0.0, 0.0]), "moment arm"),
        (HelicalRoute(0.0, 4.0), "moment arm"),
        (PolynomialAngleRoute(0.0, [0.0, 1.0]), "moment arm"),
        (TabulatedRoute([0.0, 0.1, LENGTH], [[0.004, 0.0], [0.0, 0.0], [0.0, 0.004]]),
         "moment arm"),
        (StraightRoute([0.009, 0.006]), "outside cross_section_radius"),
        (HelicalRoute(0.012, 4.0), "outside cross_section_radius"),
        (TabulatedRoute([0.0, 0.12, LENGTH], [[0.008, 0.0], [0.0, 0.011], [-0.008, 0.0]]),
         "outside cross_section_radius"),
    ],
)
def test_bad_routes_are_refused(route, match):
    with pytest.raises(ValueError, match=match):
        TendonRobot(_backbone(), [route], cross_section_radius=0.01)


def test_bad_actuation_and_ends_are_refused():
    with pytest.raises(ValueError,
                       match=r"tension_2 = -0.5 N: must be >= 0 \(tendons can only pull\)"):
        MIXED.check_actuation([1.0, -0.5, 0.0, 0.0])
    with pytest.raises(ValueError, match=r"shape \(4,\) = \[tension \(4\)\]"):
        MIXED.check_actuation([1.0, 2.0])
    with pytest.raises(ValueError, match=r"--tension: expected 4 values \(one per tendon\), got 2"):
        MIXED.actuation_from_options(tension=[1.0, 2.0])
    with pytest.raises(ValueError, match="--alpha"):
        MIXED.actuation_from_options(alpha=[0.1])
    assert np.allclose(MIXED.actuation_from_options(tension=[1, 2, 3, 4]), [1, 2, 3, 4])
    with pytest.raises(ValueError, match=r"ends\[0\] = 0.3"):
        TendonRobot(_backbone(), [StraightRoute([OFFSET, 0.0])], [0.3])
    with pytest.raises(ValueError, match="tendon_model"):
        TendonRobot(_backbone(), [StraightRoute([OFFSET, 0.0])], tendon_model="pm")


def test_ends_moved_across_the_tip_after_construction_are_refused():
    """Which tendons end early is structure: an end moved with `eqx.tree_at` from the
    tip to mid-length (or back) is refused by every entry point, not silently solved
    with the old segments; an early end moved along the robot is data and solves."""
    q = jnp.array([0.0, 1.0, 0.0, 0.0])
    moved = eqx.tree_at(lambda m: m.ends, MIXED, MIXED.ends.at[1].set(0.5 * LENGTH))
    with pytest.raises(ValueError, match=r"puts tendons \[0, 1\] before the tip"):
        solve(moved, q)
    with pytest.raises(ValueError, match="Build a new TendonRobot"):
        solve_batch(moved, q[None])
    back = eqx.tree_at(lambda m: m.ends, MIXED, MIXED.ends.at[0].set(LENGTH))
    with pytest.raises(ValueError, match=r"built with \[0\] there"):
        solve(back, q)
    shorter = eqx.tree_at(lambda m: m.backbone.length, MIXED, jnp.asarray(END_0))
    with pytest.raises(ValueError, match="before the tip"):
        shorter.check_structure()
    along = eqx.tree_at(lambda m: m.ends, MIXED, MIXED.ends.at[0].set(0.8 * END_0))
    along.check_structure()


def test_tabulated_route_is_a_smooth_interpolant():
    # A natural cubic spline reproduces straight lines exactly, and its analytic
    # derivatives agree with finite differences of itself.
    s = np.array([0.0, 0.05, 0.11, 0.2, LENGTH])
    line = TabulatedRoute(s, np.stack([0.002 + 0.01 * s, -0.003 + 0.02 * s], 1))
    r, dr, ddr = line(0.137)
    np.testing.assert_allclose(r, [0.002 + 0.00137, -0.003 + 0.00274, 0.0], atol=1e-15)
    np.testing.assert_allclose(dr, [0.01, 0.02, 0.0], atol=1e-13)
    np.testing.assert_allclose(ddr, 0.0, atol=1e-10)
    route = _tabulated()
    for x in (0.03, 0.1, 0.21):
        h = 1e-6
        rp, rm = route(x + h)[0], route(x - h)[0]
        np.testing.assert_allclose(route(x)[1], (rp - rm) / (2 * h), atol=1e-8)
        dp, dm = route(x + h)[1], route(x - h)[1]
        np.testing.assert_allclose(route(x)[2], (dp - dm) / (2 * h), atol=1e-6)
    poly = PolynomialAngleRoute(OFFSET, POLY)
    theta = np.polynomial.polynomial.polyval(0.1, POLY)
    np.testing.assert_allclose(
        poly(0.1)[0], [OFFSET * math.cos(theta), OFFSET * math.sin(theta), 0], atol=1e-15
    )


def test_vectorised_route_samples_match_each_route():
    # The models evaluate all routes of a kind at once (stacked parameters, polynomial
    # coefficients padded to one degree, groups put back in tendon order); that must be
    # what each route gives on its own (to round-off: compiled, the trigonometric
    # functions may differ in the last bits), at one arc length or one per route.
    routes = [
        PolynomialAngleRoute(0.007, (1.0, 2.0)),
        StraightRoute([OFFSET, 0.0]),
        _tabulated(),
        HelicalRoute(OFFSET, -2.0 / LENGTH, 0.4),
        PolynomialAngleRoute(OFFSET, POLY),
        StraightRoute([0.0, -OFFSET]),
    ]

    def each(s):
        rows = [np.concatenate([np.asarray(x)[:2] for x in rt(t)]) for rt, t in zip(routes, s)]
        return np.stack(rows, axis=1)

    samples = jax.jit(lambda s: route_samples(routes, s))
    for s in (0.0, 0.13, LENGTH):
        got = np.asarray(samples(jnp.asarray(s)))
        np.testing.assert_allclose(
            got, each([s] * len(routes)), rtol=1e-12, atol=1e-16, err_msg=f"s = {s}"
        )
    s = np.linspace(0.01, LENGTH, len(routes))
    np.testing.assert_allclose(
        np.asarray(samples(jnp.asarray(s))), each(s), rtol=1e-12, atol=1e-16
    )


# --- robot files ----------------------------------------------------------------------


def test_prototype_robot_file():
    model = load_robot(ROBOTS / "tendon_prototype.toml")
    assert isinstance(model, TendonRobot)
    assert model.num_tendons == 6 and model.tendon_model == "coupled"
    kinds = [type(r).__name__ for r in model.routes]
    assert kinds == ["StraightRoute"] * 4 + ["HelicalRoute", "PolynomialAngleRoute"]
    np.testing.assert_allclose(model.backbone.bending_torsion_stiffness[0], EI, rtol=1e-12)
    np.testing.assert_allclose(model.backbone.weight_per_length, WEIGHT)
    quarter = model.routes[4](LENGTH / 4)[0]
    np.testing.assert_allclose(quarter, [0.0, OFFSET, 0.0], atol=1e-12)
    # Eq. 4.28 returns to the top at the tip (its angle there is about 0.006 rad).
    np.testing.assert_allclose(model.routes[5](LENGTH)[0][:2], [OFFSET, 0.0], atol=2e-4)


def _file(**overrides):
    data = {
        "type": "tendon",
        "cross_section_radius": 0.01,
        "backbone": {
            "length": LENGTH,
            "outer_diameter": DIAMETER,
            "youngs_modulus": E,
            "poisson_ratio": NU,
        },
        "tendons": [{"route": "straight", "offset": [OFFSET, 0.0]}],
    }
    data.update(overrides)
    return data


def test_robot_file_tendon_kinds():
    model = robot_from_dict(
        _file(
            tendons=[
                {"route": "straight", "offset": [0.0, -OFFSET], "end": 0.1},
                {"route": "helical", "radius": OFFSET, "turns_per_length": 2.0},
                {"route": "polynomial_angle", "radius": OFFSET, "coefficients": [1.0, 2.0]},
                {"route": "tabulated", "arc_lengths": [0.0, 0.1, LENGTH],
                 "x": [0.005, 0.006, 0.005], "y": [0.0, 0.001, 0.002]},
            ],
            tendon_model="point_moment",
        )
    )
    assert model.tendon_model == "point_moment" and model.early == (0,)
    np.testing.assert_allclose(model.ends, [0.1, LENGTH, LENGTH, LENGTH])
    np.testing.assert_allclose(model.routes[3](0.1)[0], [0.006, 0.001, 0.0], atol=1e-15)


@pytest.mark.parametrize(
    "overrides, match",
    [
        ({"tendons": [{"route": "helical", "radius": 0.0, "turns_per_length": 1.0}]},
         r"\[tendons\[0\]\] radius = 0.0: must be positive"),
        ({"tendons": [{"route": "straight", "offset": [0.0, 0.0]}]}, "moment arm"),
        ({"tendons": [{"route": "straight", "offset": [0.02, 0.0]}]},
         "outside cross_section_radius"),
        ({"tendons": [{"route": "spiral"}]}, "route = 'spiral'"),
        ({"tendons": [{"route": "straight"}]}, "offset: missing"),
        ({"tendons": [{"route": "straight", "offset": [OFFSET, 0], "radius": 0.1}]},
         "radius: not a key of route = 'straight'"),
        ({"tendons": [{"route": "straight", "offset": [OFFSET, 0], "end": 0.3}]},
         "end = 0.3: beyond the backbone length"),
        ({"tendons": [{"route": "straight", "offset": [OFFSET]}]}, r"offset = \[0.008\]"),
        ({"tendons": [{"route": "tabulated", "arc_lengths": [0.0, 0.1], "x": [0.0, 0.0],
                       "y": [0.005]}]}, "same length"),
        ({"tendons": [{"route": "tabulated", "arc_lengths": [0.0, 0.1], "x": [0.005, 0.005],
                       "y": [0.0, 0.0]}]}, "must cover"),
        ({"tendons": []}, "at least one tendon"),
        ({"tendon_model": "exact"}, "tendon_model = 'exact'"),
        ({"cross_section_radius": -1.0}, "cross_section_radius = -1.0"),
        ({"rod": {}}, "rod: unknown key"),
    ],
)
def test_robot_file_errors_name_key_and_value(overrides, match):
    with pytest.raises(RobotFileError, match=match):
        robot_from_dict(_file(**overrides), source="bad.toml")


def test_robot_file_missing_tables():
    data = _file()
    del data["tendons"]
    with pytest.raises(RobotFileError, match="tendons"):
        robot_from_dict(data, source="bad.toml")
    data = _file()
    del data["cross_section_radius"]
    with pytest.raises(RobotFileError, match="cross_section_radius: missing"):
        robot_from_dict(data, source="bad.toml")
