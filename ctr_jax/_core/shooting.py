"""Shooting: damped Newton on the distal residual, continuation when it fails, and
implicit differentiation at the solution."""

import abc

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
from jaxtyping import Array, Bool, Float, Int

from .._custom_types import Actuation, Unknowns
from .._load import Load
from .integrate import AbstractIntegrator, FixedStep, integrate
from .problem import AbstractRobotModel


class AbstractShootingSolver(eqx.Module):
    """How the shooting problem $b(y_u(0)) = 0$ is solved: the strategy that
    [`ctr_jax.solve`][], [`ctr_jax.jacobians`][] and everything built on them take as
    their `newton` argument.

    Implementations: [`Newton`][] (damped Newton with a chord correction and
    continuation along the model's homotopy; the default) and [`PropagatedNewton`][]
    (Newton with $B_u$ from derivative propagation, no continuation: for warm starts);
    [`MultipleShooting`][] (the state at interior nodes as unknowns too: for problems
    too ill-conditioned to shoot at once, such as implicit time steps of dynamics).
    A new strategy subclasses this and implements [`shoot`][ctr_jax.AbstractShootingSolver.shoot].

    Every strategy has `tol` (the convergence threshold on the largest entry of the
    scaled residual `residual / model.residual_scale`; `None`: 1e-10 in float64, 1e-4
    in float32), `max_backtracks` (halvings of a step in the line search) and
    `max_total_steps` (its iteration budget).
    """

    tol: eqx.AbstractVar[float | None]
    max_backtracks: eqx.AbstractVar[int]
    max_total_steps: eqx.AbstractVar[int]

    def tolerance(self, dtype) -> float:
        """`tol`, or its default for `dtype`."""
        if self.tol is not None:
            return self.tol
        return 1e-10 if jnp.finfo(dtype).bits == 64 else 1e-4

    @abc.abstractmethod
    def shoot(
        self,
        model: AbstractRobotModel,
        q: Actuation,
        load: Load,
        guess: Unknowns,
        integrator: AbstractIntegrator,
    ) -> tuple[Unknowns, "ShootingStats", Array]:
        """Find $y_u(0)$ with $b = 0$ from `guess`: `(unknowns, stats, distal state)`.

        Runs under `jit` and `vmap`; not differentiated itself (the callers add
        implicit derivatives at the root)."""


def check_shooting_solver(newton) -> None:
    """Raise `TypeError` unless `newton` is an [`AbstractShootingSolver`][] (the check
    of every entry point that takes one)."""
    if not isinstance(newton, AbstractShootingSolver):
        raise TypeError(
            "newton must be a shooting strategy, ctr_jax.Newton(...) or "
            f"ctr_jax.PropagatedNewton(...); got a {type(newton).__name__}"
        )


class Newton(AbstractShootingSolver):
    """Damped Newton settings for the shooting problem (the default strategy).

    Each iteration: the Jacobian and residual from one forward-mode pass, a
    backtracking line search on the max-norm of the scaled residual and, once a step has
    cut that norm tenfold, one chord correction with the same factorised Jacobian.
    When Newton from the guess fails and `continuation` is on, the solver follows the
    model's homotopy from its easy end, along each of `model.num_homotopy_paths` paths
    in turn until one reaches the problem asked for.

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

    def shoot(self, model, q, load, guess, integrator):
        return shoot(model, q, load, guess, integrator, self)


class Result(eqx.Enumeration):
    """How a shooting solve ended (`Solution.result`; compare with `==`, e.g.
    `sol.result == Result.successful`, which also works on a batch of them)."""

    successful = ""
    stalled = (
        "Newton made no progress: no step along its direction lowered the residual "
        "(give a closer guess, or Newton(continuation=True) to follow the model's "
        "homotopy)"
    )
    max_steps_reached = (
        "the Newton iteration budget ran out (raise Newton(max_total_steps=...) or give "
        "a closer guess)"
    )
    continuation_exhausted = (
        "continuation stalled on every homotopy path: its stages shrank below 1/1024 "
        "(a fold of the solution branch, or no solution near this actuation and load)"
    )


class ShootingStats(eqx.Module):
    converged: Bool[Array, ""]
    residual_norm: Float[Array, ""]
    iterations: Int[Array, ""]
    result: Result


# --- linear solves ---------------------------------------------------------------------

_LU = lx.LU()


def factorise(matrix: Float[Array, "n n"]):
    """LU factors of a square matrix for several solves ([`solve_factored`][]), by
    lineax's `LU`. The shooting Jacobians are small (2 to 7 unknowns) and dense; a
    singular one gives non-finite solutions, which the callers reject."""
    return _LU.init(lx.MatrixLinearOperator(matrix), {})


def solve_factored(factors, b: Float[Array, " n"]) -> Float[Array, " n"]:
    """$A^{-1} b$ from [`factorise`][]'s factors (differentiable, batches under vmap).

    The optimised program of a solve is the same as with `jax.scipy.linalg.lu_factor`
    and `lu_solve` called directly (compared for the cantilever, Table 5.1 and the
    tendon prototype with debug information stripped); `benchmarks/linear_solves.py`
    times both. The solver's `compute`, not `lineax.linear_solve`: the latter's tangent solves raise
    an error on non-finite input, where a failed solve must stay NaN under
    differentiation (a calibration loss masks failed experiments; a test checks it).
    The solve itself is the same LU either way."""
    solution, _, _ = _LU.compute(factors, b, {})
    return solution


def linear_solve(matrix: Float[Array, "n n"], b: Float[Array, " n"]) -> Float[Array, " n"]:
    """$A^{-1} b$ by LU (lineax)."""
    return solve_factored(factorise(matrix), b)


def _scaled_residual(model, integrator, q, load):
    """`fn(unknowns) -> (scaled residual, distal state)`."""
    scale = model.residual_scale(q, load)

    def fn(unknowns):
        y_end, _, _ = integrate(model, integrator, unknowns, q, load)
        return model.residual(y_end, q, load) / scale, y_end

    return fn


def _norm(r):
    return jnp.where(jnp.all(jnp.isfinite(r)), jnp.max(jnp.abs(r)), jnp.inf)


class _Trial(eqx.Module):
    chord: Array  # False: backtracking along the Newton direction; True: chord step
    lam: Array
    direction: Array
    base: Array  # the point the current direction starts from
    base_norm: Array  # its norm (the line search's reference)
    x: Array  # best point so far, its norm and distal state
    nrm: Array
    y: Array
    k: Array  # trials made
    done: Array


def _newton_step(fn, x, max_backtracks, tol):
    """One Newton step from `x` with a backtracking line search on the max-norm, and a
    chord correction when the step converged fast.

    The residual at `x` comes out of the same forward-mode pass as the Jacobian. The
    line search tries λ = 1, 1/2, … ; when the accepted point has cut the norm tenfold
    (the quadratic regime) but is not yet converged, one more trial moves by
    $-J^{-1} r$ with the same factorised Jacobian (a chord step, kept only if it lowers
    the norm): a warm start then converges in one Jacobian instead of two. All trials
    run in one loop, so the integration is traced only twice here (compile time grows
    with every trace). When `x` already solves the problem (norm ≤ `tol`) no trial
    runs. Returns (x_new, norm at x_new, distal state at x_new, norm at x, progressed)."""
    J, (r, y) = jax.jacfwd(lambda u: (lambda out: (out[0], out))(fn(u)), has_aux=True)(x)
    nrm = _norm(r)
    lu = factorise(J)

    def newton_direction(res):
        d = solve_factored(lu, -res)
        return jnp.where(jnp.all(jnp.isfinite(d)), d, 0.0)

    def body(t):
        lam = jnp.where(t.chord | (t.k == 0), 1.0, 0.5 * t.lam)
        trial = t.base + lam * t.direction
        r_new, y_new = fn(trial)
        n_new = _norm(r_new)
        # Line search: Armijo-like decrease of the max-norm; chord: any decrease.
        ok = jnp.where(t.chord, n_new < t.nrm, n_new <= (1.0 - 1e-4 * lam) * t.base_norm)
        k = t.k + 1
        # The last backtrack is kept if it lowers the norm at all.
        last = (~t.chord) & (k > max_backtracks)
        better = (ok | last) & (n_new < t.nrm)
        x_b = jnp.where(better, trial, t.x)
        n_b = jnp.where(better, n_new, t.nrm)
        y_b = jnp.where(better, y_new, t.y)
        to_chord = (~t.chord) & ok & (n_new > tol) & (n_new < 0.1 * t.base_norm)
        done = t.chord | (ok & ~to_chord) | last
        return _Trial(
            chord=t.chord | to_chord,
            lam=lam,
            direction=jnp.where(to_chord, newton_direction(r_new), t.direction),
            base=jnp.where(to_chord, trial, t.base),
            base_norm=t.base_norm,
            x=x_b,
            nrm=n_b,
            y=y_b,
            k=k,
            done=done,
        )

    t0 = _Trial(
        chord=jnp.asarray(False),
        lam=jnp.ones((), x.dtype),
        direction=newton_direction(r),
        base=x,
        base_norm=nrm,
        x=x,
        nrm=nrm,
        y=y,
        k=jnp.asarray(0),
        done=nrm <= tol,
    )
    t = jax.lax.while_loop(lambda t: ~t.done, body, t0)
    return t.x, t.nrm, t.y, nrm, t.nrm < nrm


class _State(eqx.Module):
    x: Array  # current iterate
    y_end: Array  # distal state at x (of the problem at `target`)
    nrm: Array  # its scaled residual norm at the current target (inf: not yet known)
    target: Array  # fraction of the homotopy being solved now
    good: Array  # last fraction solved (-1: none yet)
    x_good: Array
    step: Array  # continuation stage length
    stage_iters: Array
    total_iters: Array
    continuing: Array  # False while on the direct attempt
    path: Array  # which of the model's homotopy paths continuation follows
    done: Array
    converged: Array
    result: Result


def shoot(
    model: AbstractRobotModel,
    q: Actuation,
    load: Load,
    guess: Unknowns,
    integrator: AbstractIntegrator,
    newton: Newton,
) -> tuple[Unknowns, ShootingStats, Array]:
    """Find $y_u(0)$ with $b = 0$; returns `(unknowns, stats, distal state)`.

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

    def fn_at(fraction, path):
        q_f, load_f = model.homotopy(q, load, fraction, path)
        return _scaled_residual(model, integrator, q_f, load_f)


    fn_real = _scaled_residual(model, integrator, q, load)
    one = jnp.ones((), dtype)
    # The residual at the guess is first evaluated inside the first Newton step
    # (with its Jacobian): a warm start pays for no separate integration.
    state = _State(
        x=guess,
        y_end=jnp.full((model.num_states,), jnp.nan, dtype),
        nrm=jnp.asarray(jnp.inf, dtype),
        target=one,
        good=-one,
        x_good=guess,
        step=0.125 * one,
        stage_iters=jnp.asarray(0),
        total_iters=jnp.asarray(0),
        continuing=jnp.asarray(False),
        path=jnp.asarray(0),
        done=jnp.asarray(False),
        converged=jnp.asarray(False),
        result=Result.successful,
    )
    min_step = 1.0 / 1024.0
    num_paths = model.num_homotopy_paths
    # The cold start of every path, computed once (the loop picks one by index).
    cold_guesses = jnp.stack(
        [model.initial_guess(*model.homotopy(q, load, 0.0, p)) for p in range(num_paths)]
    )

    def cond(st):
        return ~st.done

    def body(st):
        fn = fn_at(st.target, st.path)
        x, nrm, y_end, nrm_before, progressed = _newton_step(
            fn, st.x, newton.max_backtracks, tol
        )
        # A stage whose starting point already solves it (known only now, when the
        # residual there was first evaluated) counts as solved without a step, and
        # not as an iteration.
        already = nrm_before <= tol
        stage_iters = st.stage_iters + 1
        total = st.total_iters + jnp.where(already, 0, 1)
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
        # Stages too short on this path: start again from fraction 0 along the next.
        next_path = retreat & (new_step < min_step) & (st.path + 1 < num_paths)
        path = jnp.where(next_path, st.path + 1, st.path)
        cold = cold_guesses[path]
        new_step = jnp.where(next_path, 0.125, new_step)
        retreat = retreat & ~next_path
        start_cont = start_cont | next_path
        good = jnp.where(advance, st.target, jnp.where(next_path, -1.0, st.good))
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
        stalled = failed & (~st.continuing) & (not newton.continuation)
        exhausted = retreat & (new_step < min_step)
        done = finished | stalled | exhausted | out_of_budget
        result = Result.where(
            finished, Result.successful, Result.where(
                exhausted, Result.continuation_exhausted, Result.where(
                    stalled & ~progressed, Result.stalled, Result.max_steps_reached)))
        return _State(
            x=x_next,
            y_end=y_end,
            nrm=jnp.where(changed, jnp.inf, nrm),
            target=target,
            good=good,
            x_good=x_good,
            step=new_step,
            stage_iters=jnp.where(changed, 0, stage_iters),
            total_iters=total,
            continuing=st.continuing | start_cont,
            path=path,
            done=done,
            converged=finished,
            result=result,
        )

    st = jax.lax.while_loop(cond, body, state)
    x = st.x

    def recheck():
        # Report the residual of the real problem at the returned iterate.
        r, y_end = fn_real(x)
        return _norm(r), y_end

    nrm, y_end = jax.lax.cond(st.converged, lambda: (st.nrm, st.y_end), recheck)
    converged = st.converged & (nrm <= tol)
    stats = ShootingStats(
        converged=converged, residual_norm=nrm, iterations=st.total_iters,
        # A converged stage whose real problem rechecks above the tolerance (rounding
        # on the last stage) counts as out of steps: more iterations would finish it.
        result=Result.where(converged, Result.successful,
                            Result.where(st.converged, Result.max_steps_reached, st.result)),
    )
    return x, stats, y_end


def jvp_with_zero_tangents(fn, problem, t_problem):
    """`jax.jvp(fn, (problem,), (t_problem,))` for a pytree `problem` whose tangents,
    as `eqx.filter_custom_jvp` hands them over, are `None` for non-differentiated
    leaves (zero tangents there; non-float leaves stay static)."""
    diff, static = eqx.partition(problem, eqx.is_inexact_array)
    t_diff = jax.tree.map(
        lambda t, p: None if p is None else (jnp.zeros_like(p) if t is None else t),
        t_problem,
        diff,
        is_leaf=lambda x: x is None,
    )
    return jax.jvp(lambda d: fn(eqx.combine(d, static)), (diff,), (t_diff,))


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
    _, db = jvp_with_zero_tangents(lambda p: residual(unknowns, p), problem, t_problem)
    B_u = jax.jacfwd(lambda u: residual(u, problem))(unknowns)
    return unknowns, -linear_solve(B_u, db)


def implicit_unknowns(model, q, load, unknowns, integrator):
    """Attach implicit derivatives to a converged `unknowns` of (model, q, load)."""

    def residual(u, problem):
        m, qq, ld = problem
        y_end, _, _ = integrate(m, integrator, u, qq, ld)
        return m.residual(y_end, qq, ld)

    return _implicit(jax.lax.stop_gradient(unknowns), (model, q, load), residual=residual)


__all__ = [
    "AbstractShootingSolver",
    "FixedStep",
    "Newton",
    "Result",
    "ShootingStats",
    "check_shooting_solver",
    "factorise",
    "implicit_unknowns",
    "linear_solve",
    "shoot",
    "solve_factored",
]
