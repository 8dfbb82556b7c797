"""Step-doubling error estimates and the choice of a step count (`ctr_jax.accuracy`).

The reference is the built-in cantilever at P L²/EI = 10 (tip deflection ~0.8 L), solved
with `Adaptive()` and checked against the closed-form elastica.
"""

import diffrax
import jax
import numpy as np
import pytest
from elastica import cantilever_tip

import ctr_jax as cj
from ctr_jax import accuracy

ROBOT = cj.load_robot("cantilever")
L = float(ROBOT.length)
EI = float(ROBOT.bending_torsion_stiffness[0])
ALPHA = 10.0
LOAD = cj.Load(tip_force=(ALPHA * EI / L**2, 0.0, 0.0))
NO_ACTUATION = np.zeros((1, 0))
TABLE5_1 = cj.load_robot("table5_1")  # only for input checks (nothing is compiled)


@pytest.fixture(scope="module")
def reference():
    sol = cj.solve(ROBOT, load=LOAD, integrator=cj.Adaptive(), dense=False)
    assert bool(sol.converged)
    x, z, _ = cantilever_tip(ALPHA)
    tip = np.asarray(sol.tip_position)
    assert np.allclose(tip, [x * L, 0.0, z * L], rtol=0, atol=1e-8), "Adaptive vs elastica"
    return tip


@pytest.fixture(scope="module")
def estimate():
    """Step doubling of 8 RK4 steps, through the vmapped batch helper (N = 1)."""
    est = accuracy.integration_error_batch(
        ROBOT, NO_ACTUATION, LOAD, integrator=cj.FixedStep(steps_per_segment=8)
    )
    return jax.tree.map(lambda x: np.asarray(x)[0] if hasattr(x, "shape") else x, est)


def _err(tip, reference):
    return float(np.linalg.norm(np.asarray(tip) - reference))


def test_estimate_within_a_factor_3_of_the_true_error(reference, estimate):
    assert bool(estimate.converged) and bool(estimate.refined_converged)
    assert estimate.steps == 8 and estimate.order == 4
    true = _err(estimate.tip_position, reference)
    true_refined = _err(estimate.refined_tip_position, reference)
    assert true > 1e-5, "the 8-step solve should have a clearly measurable error"
    ratio = float(estimate.error) / true
    ratio_refined = float(estimate.refined_error) / true_refined
    assert 1 / 3 < ratio < 3, f"estimate/true = {ratio:.3g} at 8 steps"
    assert 1 / 3 < ratio_refined < 3, f"estimate/true = {ratio_refined:.3g} at 16 steps"


def test_single_call_has_scalar_fields():
    out = jax.eval_shape(
        lambda: accuracy.integration_error(
            ROBOT, None, LOAD, integrator=cj.FixedStep(steps_per_segment=8)
        )
    )
    assert out.error.shape == () and out.tip_position.shape == (3,)
    assert out.steps == 8 and out.order == 4


def test_traced_step_count_is_fixed_step(estimate):
    tips = accuracy.sweep_tips(ROBOT, NO_ACTUATION, LOAD, accuracy.TracedFixedStep(), [8, 16])
    assert np.allclose(tips[8][0][0], estimate.tip_position, rtol=0, atol=1e-12)
    assert np.allclose(tips[16][0][0], estimate.refined_tip_position, rtol=0, atol=1e-12)


@pytest.mark.parametrize("tol", [1e-5, 2e-6])
def test_choose_steps_meets_tol_and_is_minimal(reference, tol):
    choice = accuracy.choose_steps(ROBOT, None, LOAD, tol=tol)
    steps, table = choice.steps, choice.table
    with pytest.warns(DeprecationWarning, match="unpacking a StepChoice"):
        old_steps, old_table = choice
    assert old_steps == steps and old_table is table
    assert steps in accuracy.DEFAULT_CANDIDATES
    assert table.candidates == accuracy.DEFAULT_CANDIDATES and table.chosen == steps
    previous = accuracy.DEFAULT_CANDIDATES[accuracy.DEFAULT_CANDIDATES.index(steps) - 1]
    tips = accuracy.sweep_tips(
        ROBOT, NO_ACTUATION, LOAD, accuracy.TracedFixedStep(), [previous, steps]
    )
    assert _err(tips[steps][0][0], reference) <= tol, f"{steps} steps miss tol {tol}"
    assert _err(tips[previous][0][0], reference) > tol, f"{previous} steps already meet {tol}"
    i = table.candidates.index(steps)
    assert table.estimated_error[i] <= tol and table.next_difference[i] <= tol
    assert table.estimated_error[i - 1] > tol


def test_choose_steps_raises_when_no_candidate_reaches_tol():
    with pytest.raises(accuracy.ToleranceNotReached, match="no candidate") as info:
        accuracy.choose_steps(ROBOT, None, LOAD, tol=1e-6, candidates=(2, 3))
    assert info.value.table.candidates == (2, 3)
    assert np.all(info.value.table.estimated_error > 1e-6)


@pytest.mark.parametrize(
    "actuations, match",
    [
        (np.zeros((0, 6)), "empty"),
        (np.zeros((4, 5)), r"shape \(N, 6\)"),
        (np.zeros(6), r"shape \(N, 6\)"),
        (None, "6 actuators"),
        (np.full((2, 6), np.nan), "finite"),
    ],
)
def test_choose_steps_rejects_bad_actuations(actuations, match):
    with pytest.raises(ValueError, match=match):
        accuracy.choose_steps(TABLE5_1, actuations)


@pytest.mark.parametrize("tol", [0.0, -1e-6, float("nan"), float("inf"), "1e-6", True])
def test_choose_steps_rejects_bad_tol(tol):
    with pytest.raises(ValueError, match="tol"):
        accuracy.choose_steps(TABLE5_1, np.zeros((2, 6)), tol=tol)


@pytest.mark.parametrize("candidates", [(), (0, 4), (2.5,), 8])
def test_choose_steps_rejects_bad_candidates(candidates):
    with pytest.raises(ValueError, match="candidates"):
        accuracy.choose_steps(TABLE5_1, np.zeros((2, 6)), candidates=candidates)


def test_integration_error_rejects_bad_input():
    with pytest.raises(ValueError, match="FixedStep"):
        accuracy.integration_error(ROBOT, integrator=cj.Adaptive())
    with pytest.raises(ValueError, match=r"shape \(6,\)"):
        accuracy.integration_error(TABLE5_1, np.zeros(5))
    with pytest.raises(ValueError, match=r"shape \(N, 6\)"):
        accuracy.integration_error_batch(TABLE5_1, np.zeros((3, 2)))
    with pytest.raises(ValueError, match="empty"):
        accuracy.integration_error_batch(TABLE5_1, np.zeros((0, 6)))


class _NoOrder(cj.RK4):
    def order(self, terms):
        return None


def test_solver_order_and_forward_mode_solver():
    assert accuracy.solver_order(cj.RK4()) == 4
    assert accuracy.solver_order(diffrax.Tsit5()) == 5
    assert accuracy.solver_order(diffrax.Dopri8()) == 8
    with pytest.raises(ValueError, match="order"):
        accuracy.solver_order(_NoOrder())
    assert accuracy.forward_mode_solver(diffrax.Tsit5()).scan_kind == "lax"
    assert accuracy.forward_mode_solver(diffrax.Dopri8(scan_kind="bounded")).scan_kind == (
        "bounded"
    )
    rk4 = cj.RK4()
    assert accuracy.forward_mode_solver(rk4) is rk4


def test_free_space_default_steps_meet_1um_on_table5_1():
    """The free-space model's own step rule (fewer steps per radian than the loaded
    model's) keeps Table 5.1 within 1 µm of 4× the steps on random configurations;
    fails if the rule falls to 16 steps (1.55 µm at worst over 200 configurations;
    20 steps: 0.64 µm, 25: 0.26 µm)."""
    from ctr_jax import workspace

    free = TABLE5_1.free_space()
    steps = free.default_integrator().steps_per_segment
    assert steps < TABLE5_1.default_integrator().steps_per_segment
    q = np.asarray(workspace.draw_actuations(free, 12, scheme="random", seed=3))
    tips = accuracy.sweep_tips(free, q, None, accuracy.TracedFixedStep(), [steps, 4 * steps])
    (coarse, ok_coarse), (fine, ok_fine) = tips[steps], tips[4 * steps]
    assert ok_coarse.all() and ok_fine.all()
    err = np.linalg.norm(coarse - fine, axis=1)
    assert err.max() <= 1e-6, f"{steps} steps: {err.max():.3g} m from {4 * steps}"
    assert err.max() > 1e-9, "the check should see the integration error"
