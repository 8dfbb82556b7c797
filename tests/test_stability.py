"""Stability of equilibria (the conjugate-point test of `ctr_jax.stability`) against
Euler's buckling loads, the elastica's buckled branch, the two-tube analytic solution
(Gilbert, Ha and Dupont's criterion: the sign of dθ0/dθL) and the free-space model."""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import brentq
from scipy.special import ellipe, ellipk

import ctr_jax as cj
from ctr_jax import analytic
from ctr_jax.stability import stability, stability_of_roots

ROD = cj.load_robot("cantilever")  # Kirchhoff, round, 0.5 m
EI = float(ROD.bending_torsion_stiffness[0])
LENGTH = float(ROD.length)
P_EULER = math.pi**2 * EI / (4 * LENGTH**2)  # first buckling load of a cantilever


def _compressed(f):
    return cj.Load(tip_force=(0.0, 0.0, -f * P_EULER))


@pytest.mark.parametrize("cosserat", [False, True])
def test_straight_cantilever_loses_stability_at_the_euler_load(cosserat):
    rod = ROD.stability_model() if cosserat else ROD
    below = stability(rod, None, _compressed(0.99))
    assert below.classification == "stable" and below.index == 0
    # Beyond: the straight rod still solves (converged), but two directions (the two
    # bending planes of the round section) lower the energy.
    load = _compressed(1.01)
    sol = cj.solve(rod, None, load)
    assert bool(sol.converged)
    np.testing.assert_allclose(sol.tip_position[:2], 0.0, atol=1e-9)  # straight
    np.testing.assert_allclose(sol.tip_position[2], LENGTH, rtol=1e-5)  # up to P/EA
    beyond = stability(rod, None, load, solution=sol)
    assert beyond.classification == "unstable" and beyond.index == 2
    assert beyond.tip_index == 2 and beyond.dirichlet_index == 0
    # The second cantilever mode buckles at 9 P_Euler: two more directions.
    assert stability(rod, None, _compressed(8.9)).index == 2
    assert stability(rod, None, _compressed(9.1)).index == 4


def test_kirchhoff_rod_is_classified_through_its_extensible_counterpart():
    counterpart = ROD.stability_model()
    assert counterpart.shear_extension and not ROD.shear_extension
    np.testing.assert_array_equal(counterpart.bending_torsion_stiffness,
                                  ROD.bending_torsion_stiffness)
    assert counterpart.stability_model() is counterpart


def _elastica_tip(f):
    """The buckled cantilever under a dead compressive load f P_Euler (Euler's
    elastica): modulus k = sin(θ_L/2) from K(k) = L sqrt(P/EI); tip lateral offset
    2k/K and axial position 2E/K - 1, per unit length."""
    target = 0.5 * math.pi * math.sqrt(f)
    k = brentq(lambda k: ellipk(k * k) - target, 1e-9, 1 - 1e-12)
    K, E = ellipk(k * k), ellipe(k * k)
    return 2 * k / K, 2 * E / K - 1


def test_buckled_branches_are_found_and_stable():
    # A rectangular-like section, weak about x (EI_yy = 3 EI_xx): beyond the weak
    # axis's Euler load and below the strong one's, the straight rod has one unstable
    # direction and two buckled equilibria (±y), both stable.
    rod = dataclasses.replace(
        ROD, bending_torsion_stiffness=ROD.bending_torsion_stiffness * jnp.array([1.0, 3.0, 1.0])
    )
    eq = cj.find_equilibria(rod, None, _compressed(1.5))
    assert eq.count == 3, f"found {eq.count} equilibria"
    tips = np.asarray(eq.solutions.tip_position)
    straight = int(np.argmax(tips[:, 2]))
    np.testing.assert_allclose(tips[straight], [0.0, 0.0, LENGTH], atol=1e-6)
    assert eq.stability[straight].classification == "unstable"
    assert eq.stability[straight].index == 1
    lateral, axial = _elastica_tip(1.5)
    buckled = [k for k in range(3) if k != straight]
    assert sorted(eq.stable) == sorted(buckled)
    for k in buckled:
        assert abs(tips[k, 0]) < 1e-9
        np.testing.assert_allclose(abs(tips[k, 1]), lateral * LENGTH, rtol=1e-5)
        np.testing.assert_allclose(tips[k, 2], axial * LENGTH, rtol=1e-5)
    assert tips[buckled[0], 1] * tips[buckled[1], 1] < 0


def test_round_rod_buckles_onto_a_circle_of_marginal_equilibria():
    # With a round section the buckled shape can be turned about the load axis
    # (with the material frame): a continuum of equilibria, each neutral along it.
    eq = cj.find_equilibria(ROD, None, _compressed(1.5), num_guesses=16)
    tips = np.asarray(eq.solutions.tip_position)
    bent = np.hypot(tips[:, 0], tips[:, 1]) > 1e-3
    assert bent.sum() >= 2
    lateral, _ = _elastica_tip(1.5)
    np.testing.assert_allclose(np.hypot(tips[bent, 0], tips[bent, 1]), lateral * LENGTH,
                               rtol=1e-5)
    for k in np.flatnonzero(bent):
        assert eq.stability[k].classification == "marginal", eq.stability[k]


TABLE3_1 = cj.load_robot("table3_1")
OVERLAP = 0.140


def test_two_tube_roots_at_180_degrees_match_gilberts_criterion():
    a = analytic.two_tube_parameter_of(TABLE3_1)
    assert OVERLAP * math.sqrt(a) > math.pi / 2  # beyond the bifurcation (eq. 3.39)
    q = jnp.array([-math.pi, 0.0, 0.0, 0.0])
    eq = cj.find_equilibria(TABLE3_1, q, num_guesses=48)
    assert eq.count == 3
    for k in range(eq.count):
        sol = jax.tree.map(lambda x: x[k], eq.solutions)
        psi = np.asarray(TABLE3_1.tube_angles(sol))
        i = int(np.argmin(np.abs(np.asarray(sol.s) - OVERLAP)))
        theta_L = float((psi[i, 1] - psi[i, 0]) % (2 * math.pi))
        # Independent: the analytic base angle as a function of the tip angle; stable
        # where it increases (Gilbert et al.; the middle root at 180° decreases).
        h = 1e-6
        slope = (analytic._theta_0_by_integration(theta_L + h, a, OVERLAP)
                 - analytic._theta_0_by_integration(theta_L - h, a, OVERLAP)) / (2 * h)
        st = eq.stability[k]
        assert st.classification == ("stable" if slope > 0 else "unstable"), (theta_L, st)
        if abs(theta_L - math.pi) < 1e-6:
            assert st.index == 1
    assert len(eq.stable) == 2


def test_loaded_and_free_space_models_agree_on_every_equilibrium():
    # Table 5.1 at the configuration: five equilibria, stable and unstable
    # alternating along the family (a fold between each pair), the same in both models.
    robot = cj.load_robot("table5_1")
    q = jnp.concatenate([jnp.radians(jnp.array([0.0, 15.0, -10.0])),
                         jnp.array([-0.38, -0.27, -0.12])])
    free = cj.find_equilibria(robot.free_space(), q)
    loaded = cj.find_equilibria(robot, q)
    assert free.count == loaded.count == 5
    cls_free = [s.classification for s in free.stability]
    cls_loaded = [s.classification for s in loaded.stability]
    assert cls_free == cls_loaded == ["stable", "unstable", "stable", "unstable", "stable"]
    for st in free.stability + loaded.stability:
        assert st.asymmetry < 1e-6 and st.margin > 0.1


def test_planar_robot_buckles_at_the_euler_load():
    robot = cj.load_robot("planar_prototype")
    EI_p, L_p = float(robot.bending_stiffness), float(robot.length)
    P = math.pi**2 * EI_p / (4 * L_p**2)
    q = jnp.zeros(robot.num_actuators)
    for f, expected in ((0.98, "stable"), (1.02, "unstable")):
        st = stability(robot, q, cj.Load(tip_force=(-f * P, 0.0, 0.0)))
        assert st.classification == expected, (f, st)


def test_every_built_in_robot_at_rest_is_stable():
    for name in ("cantilever", "precurved_rod", "table3_1", "table3_2", "planar_prototype"):
        robot = cj.load_robot(name)
        st = stability(robot)
        assert st.classification == "stable" and st.index == 0, (name, st)
        assert st.asymmetry < 1e-6, (name, st)


def test_a_tendon_robot_buckles_under_a_compressive_tip_load():
    # The point-moment model (4.2.8): the same backbone coordinates as the coupled
    # model, and a seventh of its compile time.
    backbone = cj.Rod.from_material(0.3, 1e-3, 60e9, poisson_ratio=0.3, model="cosserat")
    robot = cj.TendonRobot(backbone, [cj.StraightRoute((1e-3, 0.0))],
                           tendon_model="point_moment")
    EI_t = float(backbone.bending_torsion_stiffness[0])
    P = math.pi**2 * EI_t / (4 * 0.3**2)
    q = jnp.zeros(1)
    integ = cj.FixedStep(steps_per_segment=16)
    st = stability(robot, q, cj.Load(tip_force=(0.0, 0.0, -0.98 * P)), integrator=integ)
    assert st.classification == "stable"
    st = stability(robot, q, cj.Load(tip_force=(0.0, 0.0, -1.02 * P)), integrator=integ)
    assert st.classification == "unstable" and st.index == 2
    # A tension bends the robot (the tendon is off-axis) and leaves it stable.
    st = stability(robot, jnp.array([5 * P]), integrator=integ)
    assert st.classification == "stable", st


def test_an_unconverged_solution_is_refused():
    sol = cj.solve(ROD, None, _compressed(0.5))
    bad = dataclasses.replace(sol, converged=jnp.asarray(False))
    with pytest.raises(ValueError, match="did not converge"):
        stability(ROD, None, _compressed(0.5), solution=bad)
    assert stability_of_roots(ROD, jnp.zeros(0), cj.Load(), jnp.zeros((0, 6))) == []
