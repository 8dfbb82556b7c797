"""Fixed-step explicit Runge–Kutta methods other than RK4.

`FixedStep` steps any explicit diffrax tableau (Dopri8, Tsit5, Heun, …) with its own
stage loop, single-sample and batch-last: the same method as diffrax's, so a step
must agree with `diffrax`'s own step to rounding, and the batch-last form with the
single-sample one.
"""

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ctr_jax import FixedStep
from ctr_jax._core.integrate import (
    _explicit_tableau,
    _uses_rows_kernel,
    integrate,
    integrate_batch,
)
from ctr_jax.workspace import demo_robot

SOLVERS = [diffrax.Dopri8(), diffrax.Tsit5(), diffrax.Dopri5(), diffrax.Heun(),
           diffrax.Bosh3()]


def _rigid_body(t, y):
    # A nonlinear, non-autonomous test field (every stage's c_j matters).
    return jnp.stack([y[1] * y[2] + jnp.sin(3.0 * t), -y[0] * y[2], -0.5 * y[0] * y[1]])


@pytest.mark.parametrize("solver", SOLVERS, ids=lambda s: type(s).__name__)
def test_tableau_step_equals_diffrax(solver):
    y0 = jnp.array([1.0, 0.3, -0.7])
    ours, _ = FixedStep(solver=solver, steps_per_segment=5).integrate_segment(
        _rigid_body, y0, None)
    theirs = diffrax.diffeqsolve(
        diffrax.ODETerm(lambda t, y, args: _rigid_body(t, y)), solver, t0=0.0, t1=1.0,
        dt0=0.2, y0=y0, stepsize_controller=diffrax.ConstantStepSize()).ys[-1]
    np.testing.assert_allclose(ours, theirs, rtol=0, atol=1e-14)
    # ... and the order is the method's: one step with half the step size is off
    # from the converged answer by about 2^-order as much.
    ref, _ = FixedStep(solver=diffrax.Dopri8(), steps_per_segment=200).integrate_segment(
        _rigid_body, y0, None)
    coarse, fine = (
        float(jnp.max(jnp.abs(FixedStep(solver=solver, steps_per_segment=n)
                              .integrate_segment(_rigid_body, y0, None)[0] - ref)))
        for n in (8, 16))
    order = solver.order(None)
    assert 0.5 * 2.0**order < coarse / fine < 2.0 * 2.0**order


def test_tableau_drops_unused_stages():
    c, A, b = _explicit_tableau(diffrax.Dopri8())
    # 14 stages, the last one the next step's first ("same stage as last").
    assert c.shape == (13,) and A.shape == (13, 13) and b.shape == (13,)
    assert np.isclose(b.sum(), 1.0) and np.allclose(np.triu(A), 0.0)
    assert _explicit_tableau(diffrax.Euler()) is None
    assert _explicit_tableau(diffrax.Kvaerno5()) is None


@pytest.mark.parametrize("solver", [diffrax.Dopri8(), diffrax.Tsit5()],
                         ids=lambda s: type(s).__name__)
def test_batch_last_tableau_equals_vmapped(solver):
    model, load, _, _ = demo_robot()
    integrator = FixedStep(solver=solver, steps_per_segment=4)
    assert _uses_rows_kernel(model, integrator)
    n = 5
    rng = np.random.default_rng(0)
    q = jnp.zeros((n, 0))
    u = jnp.asarray(rng.normal(scale=0.5, size=(n, 6))
                    * np.asarray(model.residual_scale(q[0], load)))
    loads = jax.tree.map(lambda a: jnp.broadcast_to(jnp.asarray(a), (n, *jnp.shape(a))), load)
    rows = integrate_batch(model, integrator, u, q, loads)

    def one(v):
        return jax.vmap(lambda ui, qi, li: integrate(model, integrator, ui, qi, li)[0])(
            v, q, loads)

    ref = one(u)
    assert float(jnp.max(jnp.abs(rows - ref) / (1.0 + jnp.abs(ref)))) < 1e-13
    t = jnp.asarray(rng.normal(size=u.shape))
    d_rows = jax.jvp(lambda v: integrate_batch(model, integrator, v, q, loads), (u,), (t,))[1]
    d_one = jax.jvp(one, (u,), (t,))[1]
    assert float(jnp.max(jnp.abs(d_rows - d_one) / (1.0 + jnp.abs(d_one)))) < 1e-11
