"""The Python API checks its inputs like the command line: the cases of the
validation issue, each refused before anything is compiled, with the command line's
message."""

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest

import ctr_jax as cj
from ctr_jax._core import solve as solve_module
from ctr_jax._core.actuation import spec_of

TENDON = cj.load_robot("tendon_prototype")
ROD = cj.load_robot("cantilever")
CTR = cj.load_robot("table5_1")
GOOD_CTR = jnp.array([0.0, 0.0, 0.0, -0.3, -0.2, -0.1])


@pytest.fixture(autouse=True)
def no_solving(monkeypatch):
    """Nothing here may reach the solver: every case must be refused first."""
    monkeypatch.setattr(solve_module, "_solve",
                        lambda *a, **k: pytest.fail("reached the solver"))


@pytest.mark.parametrize("model, q, load, error, phrase", [
    (TENDON, jnp.array([0.0, 1.0]), None, ValueError, "shape (6,)"),  # was broadcast
    (TENDON, -jnp.ones(6), None, ValueError, "tendons can only pull"),
    (TENDON, jnp.array([0.0, 1.0, jnp.nan, 0, 0, 0]), None, ValueError, "must be finite"),
    (CTR, GOOD_CTR.at[3].set(0.01), None, ValueError, "beta_1 = 0.01 m: must be <= 0"),
    (CTR, jnp.array([0.0, 0.0, 0.0, -0.1, -0.2, -0.15]), None, ValueError,
     "inner tube bases must lie behind outer ones"),
    (CTR, GOOD_CTR[:5], None, ValueError, "shape (6,)"),
    (ROD, jnp.array([1.0, 2.0]), None, ValueError, "has no actuators"),
    (ROD, None, {"tip_force": (1.0, 0.0, 0.0)}, TypeError, "must be a ctr_jax.Load"),
    (ROD, None, cj.Load(tip_force=(np.nan, 0.0, 0.0)), ValueError,
     "load.tip_force = [nan, 0.0, 0.0]: must be finite"),
    # A point load past the tip used to integrate backwards and report converged.
    (ROD, None, cj.Load(point_arc_lengths=[5.0], point_forces=[[0.0, 0.1, 0.0]]),
     ValueError, "point loads must lie on the robot"),
    (CTR, GOOD_CTR, cj.Load(point_arc_lengths=[0.35], point_forces=[[0.0, 0.1, 0.0]]),
     ValueError, "point loads must lie on the robot"),
])
def test_solve_refuses(model, q, load, error, phrase):
    with pytest.raises(error) as info:
        cj.solve(model, q, load)
    assert phrase in str(info.value)


def test_solve_refuses_a_bad_guess():
    with pytest.raises(ValueError, match=r"guess must have shape \(6,\)"):
        cj.solve(ROD, guess=jnp.zeros(5))
    with pytest.raises(ValueError, match="guess .* must be finite"):
        cj.solve(ROD, guess=jnp.full(6, jnp.inf))


def test_messages_match_the_command_line():
    """The same rule, the same words: `check_actuation` is what the command line calls."""
    q = GOOD_CTR.at[3].set(0.01)
    with pytest.raises(ValueError) as api:
        cj.solve(CTR, q)
    with pytest.raises(ValueError) as cli:
        CTR.check_actuation(q)
    assert str(api.value) == str(cli.value)


def test_check_false_skips_the_checks(monkeypatch):
    monkeypatch.setattr(solve_module, "_solve", lambda *a, **k: "solved")
    assert cj.solve(CTR, GOOD_CTR.at[3].set(0.01), check=False) == "solved"
    assert cj.solve(CTR, GOOD_CTR) == "solved"


def test_find_equilibria_refuses_a_wrong_length_q():
    with pytest.raises(ValueError, match=r"shape \(4,\)"):
        cj.find_equilibria(cj.load_robot("table3_1"), jnp.zeros(3))


def test_solve_batch_refuses_an_inadmissible_row():
    q = np.tile(np.asarray(GOOD_CTR), (4, 1))
    q[2, 3] = 0.02
    with pytest.raises(ValueError, match=r"q\[2\]: beta_1 = 0.02 m: must be <= 0"):
        cj.solve_batch(CTR, q)
    tensions = np.ones((3, 6))
    tensions[1, 4] = -0.5
    with pytest.raises(ValueError, match=r"q\[1\]: tension_5 = -0.5 N"):
        cj.solve_batch(TENDON, tensions)


@pytest.mark.parametrize("name", ["table5_1", "tendon_prototype", "planar_prototype",
                                  "concentric_tendon"])
def test_one_validator_concrete_and_traced(name):
    """`check_actuation` (concrete, naming the value), `is_admissible` (traced, also with
    the model's own parameters traced) and `actuation_constraints` are one rule set:
    they agree on actuations scattered across the limits."""
    model = cj.load_robot(name)
    lo, hi = (np.asarray(b) for b in (
        model.actuation_bounds() if name != "tendon_prototype"
        else (np.zeros(6), np.full(6, 5.0))))
    span = hi - lo
    rng = np.random.default_rng(3)
    # Admissible draws, perturbed: near every limit, on both sides.
    unit = rng.uniform(size=(300, lo.shape[0]))
    if name == "tendon_prototype":  # tensions have no upper bound to sample to
        admissible = lo + span * unit
    else:
        admissible = np.stack([np.asarray(model.actuation_from_unit(jnp.asarray(u)))
                               for u in unit])
    qs = admissible + 0.08 * span * rng.standard_normal(admissible.shape)
    traced = np.asarray(eqx.filter_jit(eqx.filter_vmap(
        lambda m, q: m.is_admissible(q), in_axes=(None, 0)))(model, jnp.asarray(qs)))
    c = np.asarray(eqx.filter_vmap(model.actuation_constraints)(jnp.asarray(qs)))
    concrete = []
    for q in qs:
        try:
            model.check_actuation(q)
            concrete.append(True)
        except ValueError:
            concrete.append(False)
    concrete = np.asarray(concrete)
    assert 0.1 < concrete.mean() < 0.9  # both sides sampled
    np.testing.assert_array_equal(traced, concrete)
    strict_ok = np.all(c <= 1e-12, axis=1)
    np.testing.assert_array_equal(strict_ok[concrete], True)
    assert model.actuation_spec.size == model.num_actuators
    # Kept for a model with concrete parameters (the check runs on every solve).
    assert spec_of(model) is spec_of(model) and spec_of(model).concrete
    assert [label for label, _ in model.actuator_labels()] == [
        label for g in model.actuation_spec.groups for label in g.labels()]
