"""Shooting: damped Newton on the distal residual, continuation when it fails, and
implicit differentiation at the solution."""

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int

from .._custom_types import Actuation, Unknowns
from .._load import Load
from .integrate import AbstractIntegrator, FixedStep, integrate
from .problem import AbstractRobotModel


class Newton(eqx.Module):
    """Damped Newton settings for the shooting problem.

    **Arguments:**

    - `tol`: convergence threshold on the largest entry of the scaled residual
      (`residual / model.residual_scale`, dimensionless). `None`: 1e-10 in float64,
      1e-4 in float32.
    - `max_steps`: Newton iterations allowed from the guess before the solver falls
      back to continuation, and per continuation stage (static).
    - `max_backtracks`: halvings of the step in the line search (static).
    - `continuation`: follow `model.homotopy` from its easy problem (fraction 0) to the
      real one when Newton from the guess fails, with adaptive stage lengths (static).
    - `max_total_steps`: Newton iterations in all, continuation included (static).
    """

    tol: float | None = None
    max_steps: int = eqx.field(static=True, default=20)
    max_backtracks: int = eqx.field(static=True, default=8)
    continuation: bool = eqx.field(static=True, default=True)
    max_total_steps: int = eqx.field(static=True, default=200)

    def tolerance(self, dtype) -> float:
        if self.tol is not None:
            return self.tol
        return 1e-10 if jnp.finfo(dtype).bits == 64 else 1e-4


class ShootingStats(eqx.Module):
    converged: Bool[Array, ""]
    residual_norm: Float[Array, ""]
    iterations: Int[Array, ""]


def _scaled_residual(model, integrator, q, load):
    scale = model.residual_scale(q, load)

    def fn(unknowns):
        y_end, _, _ = integrate(model, integrator, unknowns, q, load)
        return model.residual(y_end, q, load) / scale

    return fn


def _norm(r):
    return jnp.where(jnp.all(jnp.isfinite(r)), jnp.max(jnp.abs(r)), jnp.inf)


def _newton_step(fn, x, max_backtracks):
    """One Newton step from `x` with a backtracking line search on the max-norm.

    The residual at `x` comes out of the same forward-mode pass as the Jacobian, and
    the line search tries λ = 1, 1/2, … in one loop, so the integration is traced
    only twice here (compile time grows with every trace).
    Returns (x_new, norm at x_new, norm at x, progressed)."""
    J, r = jax.jacfwd(lambda u: (fn(u), fn(u)), has_aux=True)(x)
    nrm = _norm(r)
    dx = jnp.linalg.solve(J, -r)
    dx = jnp.where(jnp.all(jnp.isfinite(dx)), dx, 0.0)

    def bt_cond(c):
        lam, n_new, k = c
        return (n_new > (1.0 - 1e-4 * lam) * nrm) & (k <= max_backtracks)

    def bt_body(c):
        lam, _, k = c
        lam = jnp.where(k == 0, 1.0, 0.5 * lam)
        return lam, _norm(fn(x + lam * dx)), k + 1

    lam, n_new, _ = jax.lax.while_loop(
        bt_cond, bt_body, (jnp.ones((), x.dtype), jnp.asarray(jnp.inf, x.dtype), 0)
    )
    accept = n_new < nrm
    return jnp.where(accept, x + lam * dx, x), jnp.where(accept, n_new, nrm), nrm, accept


class _State(eqx.Module):
    x: Array  # current iterate
    nrm: Array  # its scaled residual norm at the current target (inf: not yet known)
    target: Array  # fraction of the homotopy being solved now
    good: Array  # last fraction solved (-1: none yet)
    x_good: Array
    step: Array  # continuation stage length
    stage_iters: Array
    total_iters: Array
    continuing: Array  # False while on the direct attempt
    done: Array
    converged: Array


def shoot(
    model: AbstractRobotModel,
    q: Actuation,
    load: Load,
    guess: Unknowns,
    integrator: AbstractIntegrator,
    newton: Newton,
) -> tuple[Unknowns, ShootingStats]:
    """Find $y_u(0)$ with $b = 0$.

    Damped Newton from `guess`; if that stalls, continuation along `model.homotopy`
    from its easy end (fraction 0, cold guess) to the real problem, each stage
    warm-started from the last, stages lengthened after a success and shortened after
    a failure. All of it runs in one `while_loop` whose body is one Newton step, so
    under `jax.vmap` every element follows its own path at the cost of one step per
    iteration.

    Not differentiable by itself ([`solve`][] adds implicit derivatives).
    """
    tol = newton.tolerance(guess.dtype)
    dtype = guess.dtype

    def fn_at(fraction):
        q_f, load_f = model.homotopy(q, load, fraction)
        return _scaled_residual(model, integrator, q_f, load_f)

    fn_real = _scaled_residual(model, integrator, q, load)
    r0 = fn_real(guess)
    n0 = _norm(r0)
    one = jnp.ones((), dtype)
    state = _State(
        x=guess,
        nrm=n0,
        target=one,
        good=-one,
        x_good=guess,
        step=0.125 * one,
        stage_iters=jnp.asarray(0),
        total_iters=jnp.asarray(0),
        continuing=jnp.asarray(False),
        done=n0 <= tol,
        converged=n0 <= tol,
    )
    min_step = 1.0 / 1024.0
    q0, load0 = model.homotopy(q, load, 0.0)
    cold = model.initial_guess(q0, load0)

    def cond(st):
        return ~st.done

    def body(st):
        fn = fn_at(st.target)
        x, nrm, nrm_before, progressed = _newton_step(fn, st.x, newton.max_backtracks)
        # A stage whose starting point already solves it (known only now, when the
        # residual there was first evaluated) counts as solved without a step.
        already = nrm_before <= tol
        x = jnp.where(already, st.x, x)
        nrm = jnp.where(already, nrm_before, nrm)
        stage_iters = st.stage_iters + 1
        total = st.total_iters + 1
        solved = nrm <= tol
        failed = (~solved) & ((~progressed) | (stage_iters >= newton.max_steps))
        finished = solved & (st.target >= 1.0)
        out_of_budget = total >= newton.max_total_steps

        # Direct attempt failed: start continuation from fraction 0 and a cold guess.
        start_cont = failed & (~st.continuing) & newton.continuation
        # Continuation stage solved: advance (longer stage next time).
        advance = solved & (st.target < 1.0)
        # Continuation stage failed: back to the last solved fraction, shorter stage.
        retreat = failed & st.continuing
        new_step = jnp.where(
            advance, jnp.minimum(2.0 * st.step, 0.5), jnp.where(retreat, 0.25 * st.step, st.step)
        )
        good = jnp.where(advance, st.target, st.good)
        x_good = jnp.where(advance, x, st.x_good)
        base = jnp.maximum(good, 0.0)
        target = jnp.where(
            start_cont,
            0.0,
            jnp.where(
                advance | retreat,
                jnp.where(good < 0.0, 0.0, jnp.minimum(base + new_step, 1.0)),
                st.target,
            ),
        )
        x_next = jnp.where(
            start_cont, cold, jnp.where(retreat, jnp.where(good < 0, cold, x_good), x)
        )
        x_next = jnp.where(finished, x, x_next)
        changed = start_cont | advance | retreat
        gave_up = (failed & (~st.continuing) & (not newton.continuation)) | (
            retreat & (new_step < min_step)
        )
        done = finished | gave_up | out_of_budget
        return _State(
            x=x_next,
            nrm=jnp.where(changed, jnp.inf, nrm),
            target=target,
            good=good,
            x_good=x_good,
            step=new_step,
            stage_iters=jnp.where(changed, 0, stage_iters),
            total_iters=total,
            continuing=st.continuing | start_cont,
            done=done,
            converged=finished,
        )

    st = jax.lax.while_loop(cond, body, state)
    x = st.x
    # Report the residual of the real problem at the returned iterate.
    nrm = jax.lax.cond(st.converged, lambda: st.nrm, lambda: _norm(fn_real(x)))
    return x, ShootingStats(
        converged=st.converged & (nrm <= tol), residual_norm=nrm, iterations=st.total_iters
    )


@eqx.filter_custom_jvp
def _implicit(unknowns, problem, *, residual):
    del problem, residual
    return unknowns


@_implicit.def_jvp
def _implicit_jvp(primals, tangents, *, residual):
    """At a root $b(y_u, \\theta) = 0$: $dy_u = -B_u^{-1} (\\partial b/\\partial\\theta)
    d\\theta$ (implicit function theorem), never through the Newton iterations."""
    unknowns, problem = primals
    _, t_problem = tangents
    diff, static = eqx.partition(problem, eqx.is_inexact_array)
    t_diff = jax.tree.map(
        lambda t, p: None if p is None else (jnp.zeros_like(p) if t is None else t),
        t_problem,
        diff,
        is_leaf=lambda x: x is None,
    )

    def b_of_theta(d):
        return residual(unknowns, eqx.combine(d, static))

    _, db = jax.jvp(b_of_theta, (diff,), (t_diff,))
    B_u = jax.jacfwd(lambda u: residual(u, problem))(unknowns)
    return unknowns, -jnp.linalg.solve(B_u, db)


def implicit_unknowns(model, q, load, unknowns, integrator):
    """Attach implicit derivatives to a converged `unknowns` of (model, q, load)."""

    def residual(u, problem):
        m, qq, ld = problem
        y_end, _, _ = integrate(m, integrator, u, qq, ld)
        return m.residual(y_end, qq, ld)

    return _implicit(jax.lax.stop_gradient(unknowns), (model, q, load), residual=residual)


__all__ = ["Newton", "ShootingStats", "shoot", "implicit_unknowns", "FixedStep"]
