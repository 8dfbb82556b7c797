"""The two-tube analytic solution (3.26–3.39) against the numerical model, and the
multiple equilibria of 3.2.8 (Table 3.1 tubes)."""

import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ctr_jax import FixedStep, Load, Result, analytic, solve
from ctr_jax.equilibria import find_equilibria, follow_path
from ctr_jax.robot_files import load_robot

ROBOT = load_robot(Path(__file__).resolve().parents[1] / "robots" / "table3_1.toml")
OVERLAP = 0.140  # the outer tube's length: both tubes curved over [0, 0.14]
A = analytic.two_tube_parameter_of(ROBOT)
# A fine fixed step keeps the RK4 truncation error (~h^4) well below the tolerances.
FINE = FixedStep(steps_per_segment=64)


def _theta(sol):
    """θ = ψ2 − ψ1 and θ' at the nodes within the overlap."""
    s = np.asarray(sol.s)
    psi = np.asarray(ROBOT.tube_angles(sol))
    tau = np.asarray(ROBOT.torsion(sol))
    inside = s <= OVERLAP + 1e-12
    theta = np.unwrap(psi[inside, 1] - psi[inside, 0])
    dtheta = tau[inside, 1] - tau[inside, 0]  # ψ_i' = τ_i (no axial precurvature)
    return s[inside], theta, dtheta


def _q(theta_0):
    # Outer tube fixed, inner wire rotated by -θ0: θ0 = α2 − α1.
    return jnp.array([-theta_0, 0.0, 0.0, 0.0])


def test_parameter_by_hand():
    # eq. 3.28 with equal Poisson ratios reduces to κ1 κ2 (1 + ν) (E1I1E2I2/(..)) form;
    # check the general formula against a direct computation from the table.
    E, G = 58e9, 21.5e9
    I1 = math.pi * 1.6e-3**4 / 64
    I2 = math.pi * (2.39e-3**4 - 2.01e-3**4) / 64
    EI1, EI2, GJ1, GJ2 = E * I1, E * I2, 2 * G * I1, 2 * G * I2
    a = 13.8 * 9.9 * (EI1 * EI2 / (EI1 + EI2)) / (GJ1 * GJ2 / (GJ1 + GJ2))
    assert abs(A - a) < 1e-9 * a
    assert analytic.has_multiple_solutions(A, OVERLAP)  # L√a ≈ 1.90 ≥ π/2
    assert not analytic.has_multiple_solutions(A, 0.08)


@pytest.mark.parametrize("theta_0", [math.pi / 2, 2.5])
def test_analytic_matches_numerical(theta_0):
    roots = analytic.two_tube_solutions(theta_0, A, OVERLAP)
    q = _q(theta_0)
    sol = solve(ROBOT, q, Load(), guess=ROBOT.initial_guess(q, None), integrator=FINE)
    assert bool(sol.converged)
    s, theta, dtheta = _theta(sol)
    theta_L = theta[-1]
    # The numerical root is one of the analytic ones.
    j = np.argmin(np.abs(np.angle(np.exp(1j * (roots - theta_L)))))
    th, dth = analytic.two_tube_angle(s, roots[j], A, OVERLAP)
    offset = 2 * math.pi * np.round((theta_L - th[-1]) / (2 * math.pi))
    np.testing.assert_allclose(theta, th + offset, atol=1e-8, err_msg="θ(s)")
    np.testing.assert_allclose(dtheta, dth, atol=1e-7, err_msg="θ'(s)")
    assert abs(theta[0] - theta_0) < 1e-12


@pytest.mark.parametrize("theta_0", [0.0, 1e-6, -3e-4, 2 * math.pi])
def test_small_base_angles_have_the_near_untwisted_root(theta_0):
    """At θ0 = 0 (mod 2π) the untwisted θ ≡ 0 is a solution, and for small θ0 the root
    near it is the linearised θ_L = θ0 / cosh(L√a) (θ'' = aθ, θ'(L) = 0); the grid on
    γ_L missed both (the elliptic parameter k² rounds to 1 there)."""
    roots = analytic.two_tube_solutions(theta_0, A, OVERLAP)
    wrapped = math.remainder(theta_0, 2 * math.pi)
    expected = wrapped / math.cosh(OVERLAP * math.sqrt(A)) % (2 * math.pi)
    gap = np.abs(np.angle(np.exp(1j * (roots - expected))))
    assert gap.min() < 1e-9 + 1e-3 * abs(wrapped), f"roots {roots}, expected {expected}"
    # Above the bifurcation (L√a ≈ 1.90 ≥ π/2) θ0 = 0 has no other root: the two
    # twisted branches exist only near θ0 = π.
    assert len(roots) == 1
    th, dth = analytic.two_tube_angle(np.array([0.0, OVERLAP]), roots[0], A, OVERLAP)
    assert abs(math.remainder(th[0] - theta_0, 2 * math.pi)) < 1e-9 and abs(dth[1]) < 1e-12


def test_the_near_untwisted_root_matches_the_numerical_model():
    theta_0 = 0.05
    (theta_L,) = analytic.two_tube_solutions(theta_0, A, OVERLAP)
    sol = solve(ROBOT, _q(theta_0), Load(), integrator=FINE)
    assert bool(sol.converged)
    assert abs(_theta(sol)[1][-1] - theta_L) < 1e-8


def test_single_solution_below_bifurcation():
    # L√a < π/2: only the trivial solution at θ0 = 180° (eq. 3.39).
    np.testing.assert_allclose(
        analytic.two_tube_solutions(math.pi, A, 0.08), [math.pi], atol=1e-9
    )
    # Above it: three, the two non-trivial ones symmetric about 180°.
    r = analytic.two_tube_solutions(math.pi, A, OVERLAP)
    assert len(r) == 3
    np.testing.assert_allclose(r[0] + r[2], 2 * math.pi, atol=1e-9)
    # The dissertation reports 84.4°, 180°, 275.6° (Figure 3.5).
    np.testing.assert_allclose(np.degrees(r), [84.4, 180.0, 275.6], atol=0.5)


def test_three_equilibria_at_180_degrees():
    eq = find_equilibria(ROBOT, _q(math.pi), num_guesses=48, integrator=FINE,
                         classify=False)
    assert eq.count == 3, f"found {eq.count} equilibria"
    assert np.all(np.asarray(eq.residual_norm) < 1e-10)
    theta_L = []
    for k in range(eq.count):
        sol = jax.tree.map(lambda x: x[k], eq.solutions)
        theta_L.append(_theta(sol)[1][-1] % (2 * math.pi))
    np.testing.assert_allclose(
        np.sort(theta_L), analytic.two_tube_solutions(math.pi, A, OVERLAP), atol=1e-6
    )


def test_equilibria_at_the_zero_solution_are_merged():
    """At θ0 = 0 the only root is the untwisted one, θ ≡ 0 (zero unknowns); merging
    relative to the largest unknown collapsed there and reported every guess as its own
    equilibrium."""
    eq = find_equilibria(ROBOT, _q(0.0), num_guesses=48, integrator=FINE, classify=False)
    assert eq.count == 1, f"found {eq.count} equilibria"
    np.testing.assert_allclose(eq.solutions.unknowns, 0.0, atol=1e-9)
    sol = jax.tree.map(lambda x: x[0], eq.solutions)
    np.testing.assert_allclose(_theta(sol)[1], 0.0, atol=1e-9)


def test_rotation_paths_reach_both_branches_and_snap():
    def theta_L_of(path, k):
        sol = jax.tree.map(lambda x: x[k], path.solutions)
        return _theta(sol)[1][-1] % (2 * math.pi)

    roots = analytic.two_tube_solutions(math.pi, A, OVERLAP)
    ends = []
    for sign in (-1.0, 1.0):
        angles = sign * np.radians(np.arange(0.0, 181.0, 5.0))
        qs = jnp.stack([jnp.array([a, 0.0, 0.0, 0.0]) for a in angles])
        path = follow_path(ROBOT, qs, integrator=FINE)
        assert bool(jnp.all(path.on_branch)), "no snap before 180°"
        ends.append(theta_L_of(path, -1))
    # The two directions end on the two non-trivial solutions.
    np.testing.assert_allclose(sorted(ends), [roots[0], roots[2]], atol=1e-6)
    # Rotating further, the followed branch disappears and the robot snaps.
    angles = -np.radians(np.arange(0.0, 300.0, 5.0))
    qs = jnp.stack([jnp.array([a, 0.0, 0.0, 0.0]) for a in angles])
    path = follow_path(ROBOT, qs, integrator=FINE)
    assert len(path.snap_indices) >= 1
    snap_deg = np.degrees(-angles[path.snap_indices[0]])
    assert 180.0 < snap_deg < 300.0, f"snap at θ0 = {snap_deg}°"
    assert bool(jnp.all(path.converged))
    assert bool(jnp.all(path.result == Result.successful))
