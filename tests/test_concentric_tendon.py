"""The hybrid robot: precurved concentric tubes around a tendon-actuated inner tube
(`ConcentricTendonRobot`, point-moment tendons on tube 1).

Checked against two independent formulations: its own tubes' loaded model (zero
tension) and, for a single tube, the point-moment tendon robot on a rod of the same
section (`TendonRobot`), which shares no code with it beyond the route samples; and
against the moment balance of the whole robot and finite-difference Jacobians.
"""

import json

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest

import ctr_jax as cj
from ctr_jax import (
    ConcentricTendonRobot,
    FixedStep,
    HelicalRoute,
    Load,
    LoadedConcentricTubeRobot,
    Propagation,
    RobotFileError,
    Rod,
    StraightRoute,
    TendonRobot,
    Tube,
    jacobians,
    load_robot,
    solve,
)
from ctr_jax.cli import main
from ctr_jax.lie import vee
from ctr_jax.robot_files import read_toml, robot_from_dict

E, G = 60e9, 23.1e9
OD, ID, LS, LC, KAPPA = 2.0e-3, 1.0e-3, 0.10, 0.08, 8.0
FINE = FixedStep(steps_per_segment=200)


def _tube():
    return Tube.from_material(outer_diameter=OD, inner_diameter=ID, straight_length=LS,
                              curved_length=LC, youngs_modulus=E, shear_modulus=G,
                              curvature=KAPPA)


def _rod(beta, alpha):
    c, s = np.cos(alpha), np.sin(alpha)
    return Rod.from_material(LS + LC + beta, OD, E, inner_diameter=ID, shear_modulus=G,
                             sections=[(LS + beta, (0.0, 0.0, 0.0)), (LC, (KAPPA, 0.0, 0.0))],
                             base_rotation=np.array([[c, -s, 0.0], [s, c, 0.0], [0, 0, 1]]))


def test_one_tube_is_the_point_moment_tendon_robot():
    """One tube with tendons = a precurved rod with point-moment tendons: out of the
    precurvature's plane, on a helix, one tendon ending early."""
    routes = [StraightRoute([0.8e-3, 0.0]), StraightRoute([0.0, 0.8e-3]),
              HelicalRoute(0.8e-3, 3.0, 0.3)]
    ends = [LS + LC, 0.12, LS + LC]
    hybrid = ConcentricTendonRobot.from_tubes([_tube()], routes, ends)
    assert hybrid.num_actuators == 5 and hybrid.early == (1,)
    tau = jnp.array([1.0, 0.5, 0.7])
    a = solve(hybrid, jnp.concatenate([jnp.array([0.3, 0.0]), tau]), integrator=FINE,
              throw=True)
    rod = TendonRobot(_rod(0.0, 0.3), routes, ends, tendon_model="point_moment")
    b = solve(rod, tau, integrator=FINE, throw=True)
    assert float(jnp.max(jnp.abs(a.tip_position))) > 0.02  # well bent
    np.testing.assert_allclose(a.tip_position, b.tip_position, rtol=0, atol=1e-10)
    np.testing.assert_allclose(a.tip_rotation, b.tip_rotation, rtol=0, atol=1e-9)


def test_translated_tube_carries_its_tendons():
    """β₁ < 0: the routes and the early end travel with tube 1 (in the plane of its
    precurvature, where no torsion is stored behind s = 0)."""
    routes = [StraightRoute([0.0, 0.8e-3]), StraightRoute([0.0, -0.8e-3])]
    ends = [LS + LC, 0.12]
    beta = -0.03
    hybrid = ConcentricTendonRobot.from_tubes([_tube()], routes, ends)
    tau = jnp.array([1.0, 1.5])
    a = solve(hybrid, jnp.concatenate([jnp.array([0.3, beta]), tau]), integrator=FINE,
              throw=True)
    rod = TendonRobot(_rod(beta, 0.3), routes, [e + beta for e in ends],
                      tendon_model="point_moment")
    b = solve(rod, tau, integrator=FINE, throw=True)
    np.testing.assert_allclose(a.tip_position, b.tip_position, rtol=0, atol=1e-12)
    # Retracted until the early tendon ends inside the constraint: it no longer acts.
    q = jnp.array([0.3, -0.125, 1.0, 1.5])
    only_tip = jnp.array([0.3, -0.125, 1.0, 0.0])
    c, d = (solve(hybrid, x, integrator=FINE, throw=True) for x in (q, only_tip))
    np.testing.assert_allclose(c.tip_position, d.tip_position, rtol=0, atol=1e-14)


@pytest.fixture(scope="module")
def builtin():
    return load_robot("concentric_tendon")


def test_zero_tension_is_the_tubes_model_and_tendons_balance(builtin):
    q = builtin.actuation_from_options(alpha=[0.2, 1.0, -0.5], beta=[-0.12, -0.05, 0.0])
    load = Load(tip_force=[0.05, 0.0, -0.02], point_arc_lengths=[0.2],
                point_forces=[[0.0, 0.03, 0.0]], point_moments=[[0.0, 0.0, 1e-3]])
    a = solve(builtin, q, load, throw=True)
    b = solve(builtin.tubes_model, q[:6], load, throw=True)
    np.testing.assert_allclose(a.tip_position, b.tip_position, rtol=0, atol=1e-13)

    # With tension: the internal wrench at the base balances every external load
    # about it, the tendons' termination moments included.
    tau = jnp.array([1.2, 0.7])
    q = q.at[6:].set(tau)
    sol = solve(builtin, q, load, throw=True)
    n, m = builtin.internal_wrench(sol)
    b = builtin.breakpoints(q, load)
    L = builtin._termination_moments([0, 1], b[-1], 0.5 * (b[-2] + b[-1]), sol.states[-1], q)
    p0, tip = sol.position[0], sol.tip_position
    j = int(jnp.argmin(jnp.abs(sol.s - 0.2)))
    expected = (jnp.sum(L, axis=1) + jnp.cross(tip - p0, load.tip_force)
                + jnp.cross(sol.position[j] - p0, load.point_forces[0])
                + load.point_moments[0])
    np.testing.assert_allclose(n[0], load.tip_force + load.point_forces[0], atol=1e-12)
    np.testing.assert_allclose(m[0], expected, rtol=0, atol=1e-6 * float(jnp.max(jnp.abs(m[0]))))
    assert float(jnp.linalg.norm(sol.tip_position - a.tip_position)) > 2e-3


def test_jacobian_by_propagation_matches_finite_differences():
    """Two tubes, a tendon ending early on tube 1: the body Jacobian of the tip in α,
    β and τ against central differences of the solved tip pose."""
    outer = Tube.from_material(outer_diameter=3.0e-3, inner_diameter=2.2e-3,
                               straight_length=0.08, curved_length=0.06,
                               youngs_modulus=E, shear_modulus=G, curvature=6.0)
    tubes = LoadedConcentricTubeRobot.from_tubes([_tube(), outer])
    model = ConcentricTendonRobot(tubes, [StraightRoute([0.8e-3, 0.0]),
                                          StraightRoute([0.0, -0.8e-3])], [LS + LC, 0.15])
    q = jnp.array([0.4, -0.3, -0.02, -0.005, 0.8, 0.5])
    load = Load(tip_force=[0.0, 0.05, 0.0])
    J = jacobians(model, q, load, method=Propagation())
    assert bool(J.converged) and J.body_jacobian.shape == (6, 6)
    h = 1e-6
    for j in range(6):
        e = jnp.zeros(6).at[j].set(h)
        plus, minus = (solve(model, q + d, load, guess=J.unknowns) for d in (e, -e))
        dp = (plus.tip_position - minus.tip_position) / (2 * h)
        dR = (plus.tip_rotation - minus.tip_rotation) / (2 * h)
        fd = jnp.concatenate([J.tip_rotation.T @ dp, vee(J.tip_rotation.T @ dR)])
        scale = float(jnp.max(jnp.abs(fd)))
        assert scale > 1e-4, f"column {j} does not move the tip"
        np.testing.assert_allclose(J.body_jacobian[:, j], fd, rtol=0, atol=1e-5 * scale,
                                   err_msg=f"column {j}")


def test_actuation_rules(builtin):
    m = builtin
    assert m.actuator_labels()[-2:] == [("tension_1", "N"), ("tension_2", "N")]
    with pytest.raises(ValueError,
                       match=r"tension_2 = -1.0 N: must be >= 0 \(tendons can only pull\)"):
        m.check_actuation(np.r_[np.zeros(6), 1.0, -1.0])
    with pytest.raises(ValueError, match=r"shape \(8,\) = \[alpha \(3\), beta \(3\), "
                                         r"tension \(2\)\]"):
        m.check_actuation(np.zeros(6))
    with pytest.raises(ValueError, match="beta_1 = 0.1 m: must be <= 0"):
        m.check_actuation(np.r_[0, 0, 0, 0.1, 0, 0, 0, 0])
    with pytest.raises(ValueError, match=r"--tension: expected 2 values \(one per tendon\)"):
        m.actuation_from_options(tension=[1.0])
    assert not bool(m.is_admissible(jnp.r_[jnp.zeros(6), 1.0, -1.0]))
    lo, hi = m.actuation_bounds()
    rng = np.random.default_rng(1)
    for _ in range(20):
        q = m.actuation_from_unit(jnp.asarray(rng.uniform(size=8)))
        m.check_actuation(q)
        assert bool(m.is_admissible(q))
        assert np.all(np.asarray(m.actuation_constraints(q)) <= 1e-12)
    assert float(hi[-1]) > 0 and float(lo[-1]) == 0.0
    # Which tendons end before tube 1's tip is structure, fixed when it is built.
    moved = eqx.tree_at(lambda r: r.ends, m, m.ends.at[0].set(0.5 * m.ends[0]))
    with pytest.raises(ValueError, match="Build a new ConcentricTendonRobot"):
        solve(moved, np.r_[np.zeros(3), -0.1, -0.05, 0.0, 1.0, 0.0])


def test_robot_file_errors():
    data = read_toml(cj.robot_files.BUILTIN_DIR / "concentric_tendon.toml")

    def refused(change, match):
        bad = json.loads(json.dumps(data))
        change(bad)
        with pytest.raises(RobotFileError, match=match):
            robot_from_dict(bad, "f.toml")

    refused(lambda d: d["tendons"][0].update(offset=[0.7e-3, 0.0]),
            r"reaches distance 0.0007 m from the centroid, outside cross_section_radius")
    refused(lambda d: d["tendons"][1].update(end=0.6), r"end = 0.6: beyond")
    refused(lambda d: d.update(cross_section_radius=1e-3), "larger than tube 1's outer radius")
    refused(lambda d: d.pop("tendons"), r"\[\[tendons\]\]: missing")
    refused(lambda d: d.update(model="free_space"), "model")


def test_command_line_solve(capsys):
    assert main(["solve", "concentric_tendon", "--alpha", "0", "1", "0", "--tension", "3", "0",
                 "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["converged"] is True
    assert main(["solve", "concentric_tendon", "--tension", "-1", "0"]) != 0
    assert "tendons can only pull" in capsys.readouterr().err
