"""Concentric-tube robots: physics checks of the free-space and loaded models.

Compilation dominates the run time, so the tests share a few robots and jitted
functions (one compiled solve per model structure)."""

from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import central_difference

from ctr_jax import (
    ConcentricTubeRobot,
    FixedStep,
    Load,
    LoadedConcentricTubeRobot,
    PolynomialPrecurvature,
    RobotFileError,
    Rod,
    Tube,
    solve,
)
from ctr_jax.models.concentric import make_robot
from ctr_jax.robot_files import load_robot, robot_from_dict

ROBOTS = Path(__file__).resolve().parents[1] / "robots"

# Table 5.1 (innermost first).
TABLE_5_1 = [
    dict(outer_diameter=1.00e-3, inner_diameter=0.50e-3, straight_length=0.45,
         curved_length=0.15, curvature=20.0, youngs_modulus=60e9, shear_modulus=23.1e9),
    dict(outer_diameter=1.75e-3, inner_diameter=1.25e-3, straight_length=0.25,
         curved_length=0.15, curvature=10.0, youngs_modulus=60e9, shear_modulus=23.1e9),
    dict(outer_diameter=2.50e-3, inner_diameter=2.00e-3, straight_length=0.10,
         curved_length=0.10, curvature=5.0, youngs_modulus=60e9, shear_modulus=23.1e9),
]
TUBES = [Tube.from_material(**t) for t in TABLE_5_1]
FREE = make_robot(TUBES, model="free_space")
LOADED = make_robot(TUBES)
# An admissible configuration with every segment of positive length.
Q = jnp.array([0.4, -1.1, 2.0, -0.21, -0.14, -0.03])


def _solve(model, q, load=None, guess=None, integrator=FixedStep()):
    """`solve` with an explicit guess and load, so that every call on one model shares
    one compilation."""
    load = Load() if load is None else load
    guess = model.initial_guess(q, load) if guess is None else guess
    return _jit_solve(model, q, load, guess, integrator)


@eqx.filter_jit
def _jit_solve(model, q, load, guess, integrator):
    return solve(model, q, load, guess=guess, integrator=integrator)


def _rz(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@pytest.fixture(scope="module")
def free_solution():
    sol = _solve(FREE, Q)
    assert bool(sol.converged)
    return sol


def test_one_constructor_per_family():
    """`from_tubes` builds the same models as the robot files' by-name `make_robot`;
    the old top-level factory still works, with a deprecation warning."""
    import ctr_jax

    same = lambda a, b: bool(eqx.tree_equal(a, b))  # noqa: E731
    assert same(ctr_jax.LoadedConcentricTubeRobot.from_tubes(TUBES), LOADED)
    assert same(ctr_jax.ConcentricTubeRobot.from_tubes(TUBES), FREE)
    for torsion, name in (("transmissional", "transmissional_torsion"),
                          ("none", "bending_only")):
        built = ctr_jax.ConcentricTubeRobot.from_tubes(TUBES, torsion_model=torsion)
        assert built.torsion_model == torsion
        assert same(built, make_robot(TUBES, model=name))
    with pytest.raises(ValueError, match="torsion_model = 'partial'"):
        ctr_jax.ConcentricTubeRobot.from_tubes(TUBES, torsion_model="partial")
    moved = ctr_jax.LoadedConcentricTubeRobot.from_tubes(
        TUBES, base_position=(0.0, 0.0, 0.1))
    assert np.array_equal(moved.base_position, [0.0, 0.0, 0.1])
    with pytest.warns(DeprecationWarning, match="from_tubes"):
        old = ctr_jax.concentric_tube_robot(TUBES)
    assert same(old, LOADED)


def test_robot_files_parse():
    m = load_robot(ROBOTS / "table5_1.toml")
    assert isinstance(m, LoadedConcentricTubeRobot) and m.num_tubes == 3
    np.testing.assert_allclose(m.lengths, [0.6, 0.4, 0.2])
    np.testing.assert_allclose(m.bending_stiffness, LOADED.bending_stiffness)
    for name in ("table3_1", "table3_2", "table5_3"):
        assert load_robot(ROBOTS / f"{name}.toml").num_tubes == 2 + (name == "table5_3")


def test_breakpoints_follow_beta():
    b = np.asarray(FREE.breakpoints(Q, Load()))
    # transitions beta_i + L_s,i and ends beta_i + L_i, tip beta_1 + L_1
    expected = sorted([0.0, -0.21 + 0.45, -0.14 + 0.25, -0.03 + 0.10,
                       -0.14 + 0.40, -0.03 + 0.20, -0.21 + 0.60])
    np.testing.assert_allclose(b, expected, atol=1e-15)


def test_rigid_rotation_about_z(free_solution):
    # Rotating every tube base by the same angle rotates the whole robot about z.
    delta = 0.7
    q2 = Q.at[:3].add(delta)
    sol2 = _solve(FREE, q2, guess=free_solution.unknowns)
    assert bool(sol2.converged)
    R = _rz(delta)
    np.testing.assert_allclose(
        sol2.position, free_solution.position @ R.T, atol=1e-9,
        err_msg="backbone after a common rotation of all tubes",
    )
    np.testing.assert_allclose(
        sol2.tip_rotation, R @ free_solution.tip_rotation, atol=1e-9,
        err_msg="tip frame after a common rotation",
    )


def test_torsion_boundary_conditions(free_solution):
    # eq. 3.24: zero torsion at every tube's end; eq. 3.23 at s = 0.
    sol = free_solution
    tau = np.asarray(FREE.torsion(sol))
    mask = np.asarray(FREE.tube_mask(sol))
    ends = np.asarray(FREE.tube_ends(Q))
    GJ = np.asarray(FREE.torsional_stiffness)
    for i in range(3):
        last = np.nonzero(mask[:, i])[0][-1]
        assert abs(sol.s[last] - ends[i]) < 1e-12, f"tube {i + 1} ends at beta + L"
        assert abs(GJ[i] * tau[last, i]) < 1e-10, f"axial moment at the end of tube {i + 1}"
    psi0 = np.asarray(FREE.tube_angles(sol)[0])
    np.testing.assert_allclose(psi0, Q[:3] - Q[3:] * tau[0], atol=1e-14,
                               err_msg="psi_i(0) = alpha_i - beta_i u_iz(0)")
    # Free space: the tubes' axial moments cancel everywhere (no external moment).
    np.testing.assert_allclose((np.where(mask, tau, 0.0) * GJ).sum(axis=1), 0.0,
                               atol=1e-9, err_msg="sum of axial moments in free space")


def test_free_space_torsion_is_needed(free_solution):
    # A check that can fail: the aligned configuration has zero torsion, this one not.
    assert np.max(np.abs(FREE.torsion(free_solution))) > 0.1


def test_zero_load_loaded_equals_free(free_solution):
    sol = _solve(LOADED, Q)
    assert bool(sol.converged)
    np.testing.assert_allclose(sol.position, free_solution.position, atol=1e-9,
                               err_msg="loaded model with zero load vs free-space model")
    np.testing.assert_allclose(sol.rotation, free_solution.rotation, atol=1e-8)
    np.testing.assert_allclose(sol.unknowns[:3], free_solution.unknowns, atol=1e-8,
                               err_msg="torsion at s = 0")
    np.testing.assert_allclose(sol.unknowns[3:], 0.0, atol=1e-9,
                               err_msg="bending moment at s = 0 in free space")


@pytest.fixture(scope="module")
def loaded_solution(free_solution):
    load = Load(tip_force=(0.3, -0.2, -0.4), tip_moment=(0.01, 0.02, -0.015))
    sol = _solve(LOADED, Q, load)
    assert bool(sol.converged)
    return sol, load


def test_loaded_equilibrium(loaded_solution):
    sol, load = loaded_solution
    n, m = LOADED.internal_wrench(sol)
    p = np.asarray(sol.position)
    F, L = np.asarray(load.tip_force), np.asarray(load.tip_moment)
    # Static balance of the part distal to s: n(s) = F, m(s) = (p(l) - p(s)) x F + L.
    np.testing.assert_allclose(n, np.broadcast_to(F, n.shape), atol=1e-12)
    m_expected = np.cross(p[-1] - p, F) + L
    # Up to the RK4 truncation error (16 steps per segment): ~1e-5 relative.
    np.testing.assert_allclose(m, m_expected, atol=1e-5 * np.abs(m).max(),
                               err_msg="moment balance")
    # Torsion-free ends of tubes 2 and 3 (eq. 5.20).
    tau = np.asarray(LOADED.torsion(sol))
    mask = np.asarray(LOADED.tube_mask(sol))
    GJ = np.asarray(LOADED.torsional_stiffness)
    for i in (1, 2):
        last = np.nonzero(mask[:, i])[0][-1]
        assert abs(GJ[i] * tau[last, i]) < 1e-10
    # The load moves the tip (a check that can fail).
    assert np.linalg.norm(sol.tip_position - _solve(LOADED, Q).tip_position) > 1e-3


def test_continuity_across_breakpoints(loaded_solution):
    sol, _ = loaded_solution
    s = np.asarray(sol.s)
    dup = np.nonzero(np.diff(s) == 0.0)[0]
    assert len(dup) == 6 - 1, "each interior breakpoint appears twice"
    y = np.asarray(sol.states)
    for j in dup:
        np.testing.assert_allclose(y[j + 1], y[j], atol=1e-14,
                                   err_msg=f"state continuity at s = {s[j]}")


def test_one_tube_equals_kirchhoff_rod():
    tube = Tube.from_material(outer_diameter=1.2e-3, inner_diameter=0.8e-3,
                              straight_length=0.2, curved_length=0.15, curvature=10.0,
                              youngs_modulus=60e9, poisson_ratio=0.3)
    robot = make_robot([tube])
    rod = Rod.from_material(0.35, 1.2e-3, 60e9, inner_diameter=0.8e-3, poisson_ratio=0.3,
                            model="kirchhoff",
                            sections=[(0.2, (0, 0, 0)), (0.15, (10.0, 0, 0))])
    load = Load(tip_force=(0.2, -0.1, 0.1), tip_moment=(0.0, 0.01, 0.02))
    # Same segments, different state forms: a fine step keeps truncation errors apart
    # from model differences.
    fine = FixedStep(steps_per_segment=64)
    a = _solve(robot, jnp.zeros(2), load, integrator=fine)
    b = _solve(rod, None, load, integrator=fine)
    assert bool(a.converged) and bool(b.converged)
    np.testing.assert_allclose(a.tip_position, b.tip_position, atol=1e-10,
                               err_msg="one-tube robot vs Kirchhoff rod: tip position")
    np.testing.assert_allclose(a.tip_rotation, b.tip_rotation, atol=1e-8)


def test_point_loads_and_curvature_form():
    # A two-tube robot with non-planar polynomial precurvature, a point load and a
    # distributed load: the m^b form (3.58) and the u form (3.54) must agree, and the
    # internal force must jump by the point force.
    pre = PolynomialPrecurvature([[8.0, 20.0], [0.0, 15.0], [0.0, 0.0]])
    t1 = Tube.from_material(outer_diameter=1.0e-3, inner_diameter=0.5e-3,
                            straight_length=0.2, curved_length=0.1, precurvature=pre,
                            youngs_modulus=60e9, shear_modulus=23.1e9)
    t2 = Tube.from_material(**TABLE_5_1[1])
    robot = make_robot([t1, t2])
    q = jnp.array([0.3, -0.8, -0.1, -0.05])
    F = np.array([0.05, 0.1, -0.05])
    load = Load(tip_force=(0.0, 0.05, 0.0), distributed_force=(0.0, 0.0, -0.2),
                point_arc_lengths=[0.12], point_forces=[F])
    a = _solve(robot, q, load)
    b = _solve(robot.with_formulation("curvature"), q, load)
    assert bool(a.converged) and bool(b.converged)
    np.testing.assert_allclose(a.position, b.position, atol=1e-9,
                               err_msg="moment form vs curvature form")
    n, _ = robot.internal_wrench(a)
    j = np.nonzero(np.asarray(a.s) == 0.12)[0]
    assert len(j) == 2
    np.testing.assert_allclose(n[j[0]] - n[j[1]], F, atol=1e-12, err_msg="force jump")
    ell = float(robot.arc_length(q))
    np.testing.assert_allclose(n[0], load.tip_force + F + load.distributed_force * ell,
                               atol=1e-12)


def test_gradients_against_finite_differences(free_solution):
    guess = free_solution.unknowns

    def tip(q):
        return _solve(FREE, q, guess=guess).tip_position

    J = jax.jacfwd(tip)(Q)
    J_fd = central_difference(lambda q: tip(q), Q, eps=1e-6)
    np.testing.assert_allclose(J, J_fd, rtol=1e-5, atol=1e-7,
                               err_msg="d tip / d(alpha, beta), beta moves breakpoints")
    assert np.linalg.norm(J[:, 3:]) > 0.1


def test_actuation_errors():
    with pytest.raises(ValueError, match="shape"):
        FREE.check_actuation(jnp.zeros(4))
    with pytest.raises(ValueError, match=r"beta_2 = 0\.01"):
        FREE.check_actuation([0, 0, 0, -0.1, 0.01, 0.0])
    with pytest.raises(ValueError, match=r"beta_1 = -0\.05 m > beta_2 = -0\.1"):
        FREE.check_actuation([0, 0, 0, -0.05, -0.1, -0.0])
    with pytest.raises(ValueError, match="end of tube 2"):
        FREE.check_actuation([0, 0, 0, -0.3, -0.0, 0.0])
    with pytest.raises(ValueError, match="finite"):
        FREE.check_actuation([np.nan, 0, 0, 0, 0, 0])
    with pytest.raises(ValueError, match="--alpha: expected 3"):
        FREE.actuation_from_options(alpha=[0.0, 1.0])
    with pytest.raises(ValueError, match="--tension"):
        FREE.actuation_from_options(tension=[1.0])
    q = FREE.actuation_from_options(alpha=[0.1, 0.2, 0.3], beta=[-0.2, -0.1, 0.0])
    np.testing.assert_allclose(q, [0.1, 0.2, 0.3, -0.2, -0.1, 0.0])
    FREE.check_actuation(FREE.default_actuation())


def _file(**tube_overrides):
    tube = {k: v for k, v in TABLE_5_1[0].items()}
    tube.update(tube_overrides)
    tube = {k: v for k, v in tube.items() if v is not None}
    return {"type": "concentric_tube", "tubes": [tube]}


@pytest.mark.parametrize(
    "data, message",
    [
        (_file(colour="red"), r"\[tubes\[0\]\] colour: unknown key"),
        (_file(outer_diameter=None), r"outer_diameter: missing required key"),
        (_file(inner_diameter=2e-3), r"inner_diameter = 0\.002: must be smaller"),
        (_file(poisson_ratio=0.3), r"exactly one of shear_modulus and poisson_ratio"),
        (_file(curved_length=-0.1), r"curved_length = -0\.1: must be non-negative"),
        (_file(curvature=None), r"exactly one of curvature and \[precurvature\]"),
        (_file(curvature=None, precurvature={"kind": "spiral"}), r"kind = 'spiral'"),
        (_file(curvature=None, precurvature={"kind": "tabulated", "arc_lengths": [0, 0.1],
                                             "curvature_x": [1.0]}),
         r"curvature_x = \[1\.0\]: must have 2 entries"),
        ({"type": "concentric_tube", "tubes": []}, r"at least one tube"),
        ({"type": "concentric_tube"}, r"tubes\]\]: missing"),
        ({**_file(), "model": "magic"}, r"model = 'magic'"),
        ({**_file(), "rod": {}}, r"rod: unknown key"),
        ({"type": "concentric_tube", "tubes": [TABLE_5_1[2], TABLE_5_1[0]]},
         r"outer_diameter = 0\.0025: larger than the inner_diameter"),
    ],
)
def test_robot_file_errors(data, message):
    with pytest.raises(RobotFileError, match=message):
        robot_from_dict(data, source="robot.toml")


def test_general_precurvature_from_file():
    data = _file(curvature=None, precurvature={
        "kind": "tabulated", "arc_lengths": [0.0, 0.15], "curvature_x": [20.0, 20.0]})
    m = robot_from_dict({**data, "model": "free_space"}, "robot.toml")
    assert isinstance(m, ConcentricTubeRobot)
    np.testing.assert_allclose(m.precurvatures[0](jnp.asarray(0.07)), [20.0, 0.0, 0.0])
    data = _file(curvature=None, precurvature={"kind": "polynomial",
                                               "coefficients_y": [1.0, 2.0]})
    m = robot_from_dict(data, "robot.toml")
    np.testing.assert_allclose(m.precurvatures[0](jnp.asarray(0.5)), [0.0, 2.0, 0.0])


def test_comparison_models(free_solution):
    # Bending only: no torsion, every tube keeps its base angle.
    none = FREE.with_torsion_model("none")
    trans = FREE.with_torsion_model("transmissional")
    a = _solve(none, Q)
    b = _solve(trans, Q)
    assert bool(a.converged) and bool(b.converged)
    np.testing.assert_allclose(none.tube_angles(a), np.broadcast_to(Q[:3], (a.s.shape[0], 3)),
                               atol=1e-14, err_msg="bending-only angles")
    # Three different predictions of the tip.
    tips = [free_solution.tip_position, a.tip_position, b.tip_position]
    assert min(np.linalg.norm(tips[i] - tips[j]) for i, j in ((0, 1), (0, 2), (1, 2))) > 1e-4
    # With all tubes aligned, every model gives the torsion-free planar shape.
    q0 = Q.at[:3].set(0.0)
    ref = _solve(FREE, q0).position
    for m in (none, trans):
        np.testing.assert_allclose(_solve(m, q0).position, ref, atol=1e-12)


def test_plot_layers(free_solution):
    layers = FREE.plot_layers(free_solution)
    assert [name for name, _ in layers] == ["tube 1", "tube 2", "tube 3"]
    ends = np.asarray(FREE.tube_ends(Q))
    s = np.asarray(free_solution.s)
    for i, (_, p) in enumerate(layers):
        drawn = s[np.all(np.isfinite(p), axis=1)]
        assert abs(drawn.max() - ends[i]) < 1e-12


def test_vmap_over_segment_orders():
    # Two configurations whose breakpoints come in different orders.
    qs = jnp.stack([Q, jnp.array([0.0, 0.5, -0.5, -0.05, -0.02, -0.01])])
    b = jax.vmap(lambda q: FREE.breakpoints(q, Load()))(qs)
    assert not np.allclose(np.argsort(FREE.interior_candidates(qs[0], Load())),
                           np.argsort(FREE.interior_candidates(qs[1], Load())))
    sols = eqx.filter_vmap(lambda q: _solve(FREE, q))(qs)
    assert bool(jnp.all(sols.converged))
    np.testing.assert_allclose(sols.tip_position[0], _solve(FREE, Q).tip_position, atol=1e-10)
    assert b.shape == (2, 7)




# Random Table 5.1 actuations (uniform α) whose continuation from aligned tubes about
# tube 1's angle meets a fold before the target: two tubes are nearly opposed.
HARD = jnp.array([
    [-2.67841865, -1.59337829, 0.467331059, -0.364780625, -0.225147441, -0.0367784221],
    [-0.736150501, 0.413269647, 3.05218063, -0.464462170, -0.272407978, -0.144159676],
    [0.0763351699, -1.91882606, 1.75894487, -0.225401722, -0.155226535, -0.00219086827],
])


class _OnePath(ConcentricTubeRobot):
    """The free-space model with continuation about tube 1's angle only."""

    @property
    def num_homotopy_paths(self):
        return 1


def test_continuation_falls_back_to_other_paths():
    one_path = _OnePath(*FREE._fields(), FREE.torsion_model)
    for q in HARD:
        sol = _solve(FREE, q)
        assert bool(sol.converged), q
        # A genuine equilibrium: zero twist at every tube's end, finite shape.
        tau = np.asarray(FREE.torsion(sol))
        assert np.all(np.isfinite(np.asarray(sol.position)))
        assert abs(tau[-1, 0]) < 1e-8
        # Continuation about tube 1 alone does not get there: the fallback is needed.
        assert not bool(_solve(one_path, q).converged), q



def test_loaded_search_finds_the_free_space_equilibria():
    """Table 5.1 at α = (0°, 15°, −10°), β = (−0.38, −0.27, −0.12) m has five free-space
    equilibria; the loaded model at zero load has the same five. Random guesses alone
    found one of them; seeded by the free-space roots (continued in the load) the
    search finds all five, each with the free-space tip."""
    from ctr_jax import find_equilibria

    robot = load_robot(ROBOTS / "table5_1.toml")
    q = jnp.array([0.0, np.radians(15.0), np.radians(-10.0), -0.38, -0.27, -0.12])
    # The loaded model's step count for both, so the tips agree to rounding.
    free = find_equilibria(robot.free_space(), q, num_guesses=32,
                           integrator=robot.default_integrator(), classify=False)
    loaded = find_equilibria(robot, q, num_guesses=32, classify=False)
    assert free.count == 5
    assert loaded.count == 5
    order = lambda p: np.asarray(p)[np.lexsort(np.asarray(p).T)]  # noqa: E731
    np.testing.assert_allclose(order(loaded.solutions.tip_position),
                               order(free.solutions.tip_position), atol=1e-9)
