"""Multiple shooting: the state at interior nodes joins the unknowns.

Single shooting integrates the whole robot from the base unknowns, so the shooting
Jacobian holds the products of every stretch's sensitivity. Where the state's
response grows fast along $s$ (an implicit time step of rod dynamics: over the
decay length $l = (EI/(\\rho A c_0^2))^{1/4}$ a bending perturbation grows by $e$, and
the Jacobian's condition number like $e^{2\\ell/l}$), that product leaves float64's
reach. Multiple shooting cuts every segment into `blocks` equal stretches, takes the
state at each stretch's start as unknowns, and adds the continuity of the state at
each joint (through the model's jump where a stretch ends a segment) to the distal
conditions. Each stretch's sensitivity grows only by $e^{\\ell/(l M)}$, and the
Newton system, block bidiagonal, is solved whole by a pivoted LU.

Unknowns: $X = [y_u(0);\\ y_1;\\ \\dots;\\ y_{K-1}]$ with $K$ = segments × `blocks`
stretches; residuals: $[\\,\\mathrm{jump}(\\Phi_0(y_0)) - y_1;\\ \\dots;\\
b(\\Phi_{K-1}(y_{K-1}))/\\text{scale}\\,]$, $\\Phi_i$ the fixed-step integration of
stretch $i$ (the integrator's steps per segment divided evenly among the blocks:
the same grid and the same arithmetic as single shooting). The stretches are
integrated side by side (`vmap`), each carrying the tangents of its own start only.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array

from .._load import Load
from .integrate import AbstractIntegrator, FixedStep, integrate, resolve_integrator
from .problem import AbstractRobotModel, Segment
from .shooting import (
    AbstractShootingSolver,
    Result,
    ShootingStats,
    _implicit,
    _norm,
    factorise,
    solve_factored,
)


class MultipleShooting(AbstractShootingSolver):
    """Damped Newton on the multiple-shooting system (see the module's description).

    For boundary-value problems whose single-shooting Jacobian is too ill-conditioned
    to solve: implicit time steps of rod dynamics at small steps. Needs a
    [`FixedStep`][] integrator whose steps per segment `blocks` divides.

    Each iteration: the stretches' Jacobians in one forward-mode pass (side by side),
    the block system factorised once, a backtracking line search on the max-norm of
    the residual (the distal conditions scaled as in [`Newton`][], the continuity
    defects relative to $1 + |y|$), then chord steps with the same factors while
    they keep halving it. No continuation.

    **Arguments:**

    - `blocks`: stretches per segment (static).
    - `tol`: convergence threshold (`None`: 1e-10 in float64, 1e-4 in float32).
    - `max_backtracks`: halvings of a step (static).
    - `max_chord_steps`: chord steps after a Newton step (static).
    - `max_total_steps`: Newton iterations (Jacobians) allowed (static).
    """

    blocks: int = eqx.field(static=True, default=4)
    tol: float | None = None
    max_backtracks: int = eqx.field(static=True, default=8)
    max_chord_steps: int = eqx.field(static=True, default=4)
    max_total_steps: int = eqx.field(static=True, default=30)

    def __check_init__(self):
        if isinstance(self.blocks, bool) or not isinstance(self.blocks, int) or self.blocks < 1:
            raise ValueError(f"MultipleShooting(blocks={self.blocks!r}): must be an integer >= 1")

    def shoot(self, model, q, load, guess, integrator):
        """The [`AbstractShootingSolver`][] interface: from base unknowns `guess`
        (the interior states from one single-shooting integration of it); returns the
        base unknowns. [`solve_nodes`][ctr_jax.MultipleShooting.solve_nodes] keeps
        the interior states (warm starts, and shapes that are not integrated again
        from the base)."""
        system = MultipleShootingSystem.build(model, load, integrator, self.blocks)
        x0 = system.from_base(model, q, load, guess)
        x, stats, ends = newton_solve(system, model, q, load, x0, self)
        return x[: model.num_unknowns], stats, ends[-1]

    def solve_nodes(self, model, q, load, guess, integrator):
        """Solve from `guess`: base unknowns, or a whole iterate (the base unknowns,
        then the state at the start of every stretch after the first, flat; e.g. the
        last time step's, for a warm start).
        Returns `(x, stats, s, states)`: the whole iterate at the solution (with
        implicit derivatives), the statistics, and the node arc lengths and states of
        every segment (both ends, as in [`Solution`][]), integrated stretch by stretch
        from `x`; when not converged the states are NaN."""
        system = MultipleShootingSystem.build(model, load, integrator, self.blocks)
        if guess.shape == (model.num_unknowns,) and system.size != model.num_unknowns:
            guess = system.from_base(model, q, load, guess)
        elif guess.shape != (system.size,):
            raise ValueError(
                f"MultipleShooting.solve_nodes: guess of shape {guess.shape}; expected "
                f"the {model.num_unknowns} base unknowns or a whole iterate of "
                f"{system.size}")
        problem = (model, q, load)
        m0, q0, l0, g0 = jax.tree.map(
            lambda a: jax.lax.stop_gradient(a) if eqx.is_array(a) else a,
            (model, q, load, guess),
        )
        root, stats, _ = newton_solve(system, m0, q0, l0, g0, self)
        x = _implicit(
            jax.lax.stop_gradient(root), problem,
            residual=lambda xx, p: system.residual(*p, xx)[0],
        )
        s, states = system.dense(model, q, load, x)
        states = jnp.where(stats.converged, states, jnp.nan)
        return x, stats, s, states


class MultipleShootingSystem(eqx.Module):
    """The layout of a multiple-shooting problem: `segments` × `blocks` stretches of
    `block_steps` fixed steps each, the state size and the base unknowns' count.

    An iterate is one flat vector: the base unknowns, then the state at the start of
    stretch 1, 2, … (stretch $i$ = block $i$ mod `blocks` of segment $i$ div `blocks`).
    """

    integrator: FixedStep
    segments: int = eqx.field(static=True)
    blocks: int = eqx.field(static=True)
    block_steps: int = eqx.field(static=True)
    num_states: int = eqx.field(static=True)
    num_unknowns: int = eqx.field(static=True)
    scan_segments: bool = eqx.field(static=True)

    @classmethod
    def build(cls, model: AbstractRobotModel, load: Load, integrator: AbstractIntegrator,
              blocks: int) -> "MultipleShootingSystem":
        integrator = resolve_integrator(model, integrator)
        if not isinstance(integrator, FixedStep):
            raise TypeError(
                "MultipleShooting needs a FixedStep integrator (the stretches share its "
                f"grid), got {type(integrator).__name__}")
        N = integrator.steps_per_segment
        if N % blocks:
            raise ValueError(
                f"MultipleShooting(blocks={blocks}) must divide the integrator's "
                f"steps_per_segment = {N}")
        sub = FixedStep(solver=integrator.solver, steps_per_segment=N // blocks)
        return cls(sub, model.num_segments(load), blocks, N // blocks, model.num_states,
                   model.num_unknowns, model.scan_segments)

    @property
    def num_stretches(self) -> int:
        return self.segments * self.blocks

    @property
    def size(self) -> int:
        """The length of an iterate."""
        return self.num_unknowns + (self.num_stretches - 1) * self.num_states

    def node_indices(self) -> np.ndarray:
        """Where each stretch after the first starts among a [`Solution`][]'s dense
        nodes (segments × (steps + 1))."""
        nodes = self.blocks * self.block_steps + 1
        i = np.arange(1, self.num_stretches)
        return (i // self.blocks) * nodes + (i % self.blocks) * self.block_steps

    def from_states(self, unknowns, states) -> Array:
        """An iterate from base unknowns and dense node states (a solution on the
        same grid: e.g. the last time step's)."""
        starts = states[self.node_indices()]
        return jnp.concatenate([unknowns, starts.reshape(-1)])

    def _map(self, fn, *args):
        """`fn(i, *args_i)` over the stretches (or segment ends), side by side where the
        model takes a traced segment index."""
        count = args[0].shape[0]
        if self.scan_segments:
            return jax.vmap(fn)(jnp.arange(count), *args)
        outs = [fn(i, *(a[i] for a in args)) for i in range(count)]
        return jax.tree.map(lambda *xs: jnp.stack(xs), *outs)

    def _stretch(self, model, q, load, i, y, num_nodes=None):
        s_break = model.breakpoints(q, load)
        k, j = i // self.blocks, i % self.blocks
        s0, s1 = s_break[k], s_break[k + 1]
        hb = (s1 - s0) / self.blocks
        sa = s0 + jnp.asarray(j).astype(hb.dtype) * hb
        segment = Segment(k, s0, s1)

        def vf(tau, yy):
            return hb * model.vector_field(sa + tau * hb, yy, q, load, segment)

        return self.integrator.integrate_segment(vf, y, num_nodes)

    def _jump(self, model, q, load, k, y):
        """Across the breakpoint that ends segment `k`."""
        events = model.events(q, load)
        return model.jump(events.at(k + 1), model.breakpoints(q, load)[k + 1], y, q, load)

    def split(self, x):
        nu, ns = self.num_unknowns, self.num_states
        return x[:nu], x[nu:].reshape(self.num_stretches - 1, ns)

    def _segment_ends(self):
        return np.arange(1, self.segments) * self.blocks - 1

    def residual(self, model, q, load, x):
        """(raw residual, its norm, the stretches' end states)."""
        u0, Y = self.split(x)
        starts = jnp.concatenate([model.initial_state(u0, q, load)[None], Y])
        ends, _ = self._map(lambda i, y: self._stretch(model, q, load, i, y), starts)
        targets = ends[:-1]
        if self.segments > 1:
            idx = self._segment_ends()
            jumped = self._map(lambda k, y: self._jump(model, q, load, k, y), ends[idx])
            targets = targets.at[idx].set(jumped)
        return self._assemble(model, q, load, Y, targets, ends)

    def _assemble(self, model, q, load, Y, targets, ends):
        defects = targets - Y
        tip = model.residual(ends[-1], q, load) / model.residual_scale(q, load)
        r = jnp.concatenate([defects.reshape(-1), tip])
        nrm = jnp.maximum(_norm(defects / (1.0 + jnp.abs(Y))), _norm(tip))
        return r, nrm, ends

    def jacobian(self, model, q, load, x):
        """(Jacobian of the raw residual, raw residual, its norm, end states): the
        stretches' sensitivities side by side, each to its own start only."""
        nu, ns, K = self.num_unknowns, self.num_states, self.num_stretches
        u0, Y = self.split(x)
        G0, y0 = jax.jacfwd(lambda u: _twice(model.initial_state(u, q, load)),
                            has_aux=True)(u0)
        starts = jnp.concatenate([y0[None], Y])
        A, ends = self._map(
            lambda i, y: jax.jacfwd(
                lambda yy: _twice(self._stretch(model, q, load, i, yy)[0]), has_aux=True
            )(y),
            starts,
        )
        D = A[:-1]
        targets = ends[:-1]
        if self.segments > 1:
            idx = self._segment_ends()
            P, jumped = self._map(
                lambda k, y: jax.jacfwd(
                    lambda yy: _twice(self._jump(model, q, load, k, yy)), has_aux=True
                )(y),
                ends[idx],
            )
            D = D.at[idx].set(P @ A[idx])
            targets = targets.at[idx].set(jumped)
        r, nrm, ends = self._assemble(model, q, load, Y, targets, ends)
        scale = model.residual_scale(q, load)
        T = jax.jacfwd(lambda e: model.residual(e, q, load))(ends[-1]) / scale[:, None]
        n = self.size
        J = jnp.zeros((n, n), x.dtype)
        eye = jnp.eye(ns, dtype=x.dtype)

        def col(i):  # the columns of stretch i's start state (i >= 1)
            return slice(nu + (i - 1) * ns, nu + i * ns)

        for i in range(K - 1):
            rows = slice(i * ns, (i + 1) * ns)
            J = J.at[rows, :nu].set(D[0] @ G0) if i == 0 else J.at[rows, col(i)].set(D[i])
            J = J.at[rows, col(i + 1)].set(-eye)
        tip_rows = slice((K - 1) * ns, n)
        if K == 1:
            J = J.at[tip_rows, :nu].set(T @ A[0] @ G0)
        else:
            J = J.at[tip_rows, col(K - 1)].set(T @ A[-1])
        return J, r, nrm, ends

    def from_base(self, model, q, load, unknowns) -> Array:
        """An iterate from base unknowns: one integration of the whole grid from the
        base (single shooting's), read at the stretches' starts."""
        whole = FixedStep(solver=self.integrator.solver,
                          steps_per_segment=self.blocks * self.block_steps)
        _, _, states = integrate(model, whole, unknowns, q, load, dense=True)
        return self.from_states(unknowns, states)

    def dense(self, model, q, load, x):
        """Node arc lengths and states of every segment (both ends) from iterate `x`."""
        u0, Y = self.split(x)
        starts = jnp.concatenate([model.initial_state(u0, q, load)[None], Y])
        B, M, S = self.block_steps, self.blocks, self.segments
        _, nodes = self._map(lambda i, y: self._stretch(model, q, load, i, y, B + 1), starts)
        nodes = nodes.reshape(S, M, B + 1, -1)
        per_segment = jnp.concatenate(
            [nodes[:, :, :-1].reshape(S, M * B, -1), nodes[:, -1, -1:]], axis=1)
        s_break = model.breakpoints(q, load)
        tau = jnp.linspace(0.0, 1.0, M * B + 1)
        s = s_break[:-1, None] + tau[None, :] * (s_break[1:] - s_break[:-1])[:, None]
        return s.reshape(-1), per_segment.reshape(S * (M * B + 1), -1)


def _twice(y):
    return y, y


class _Trial(eqx.Module):
    k: Array  # halvings tried
    chords: Array  # chord steps taken
    x: Array  # best point so far, its residual and norm
    r: Array
    nrm: Array
    ends: Array
    moved: Array  # a point below the start's norm was found
    done: Array


def newton_solve(system: MultipleShootingSystem, model, q, load, x0,
                 settings: MultipleShooting) -> tuple[Array, ShootingStats, Array]:
    """Damped Newton with chord steps on `system` from `x0`: (x, stats, end states)."""
    tol = settings.tolerance(x0.dtype)

    def residual(x):
        return system.residual(model, q, load, x)

    def cond(st):
        x, nrm, ends, it, stalled = st
        return (nrm > tol) & ~stalled & (it < settings.max_total_steps)

    def body(st):
        x, _, _, it, _ = st
        # The residual at x comes out of the same forward-mode pass as the Jacobian:
        # the guess costs no separate integration.
        J, r, nrm, ends = system.jacobian(model, q, load, x)
        factors = factorise(J)
        direction = -solve_factored(factors, r)

        def t_cond(t):
            return ~t.done

        def t_body(t):
            chord = t.moved
            lam = jnp.power(0.5, t.k.astype(x.dtype))
            xt = jnp.where(chord, t.x - solve_factored(factors, t.r), x + lam * direction)
            rt, nt, et = residual(xt)
            better = nt < jnp.where(chord, 0.5 * t.nrm, nrm)
            take = better | (chord & (nt < t.nrm))
            new = _Trial(
                k=jnp.where(chord, t.k, t.k + 1),
                chords=jnp.where(chord, t.chords + 1, t.chords),
                x=jnp.where(take, xt, t.x), r=jnp.where(take, rt, t.r),
                nrm=jnp.where(take, nt, t.nrm), ends=jnp.where(take, et, t.ends),
                moved=t.moved | better, done=t.done,
            )
            # Done: converged; a chord step that did not halve the norm, or the last
            # allowed; a line search out of halvings.
            done = ((new.nrm <= tol)
                    | (chord & (~better | (new.chords >= settings.max_chord_steps)))
                    | (~chord & ~better & (new.k > settings.max_backtracks)))
            return eqx.tree_at(lambda tt: tt.done, new, done)

        t0 = _Trial(jnp.asarray(0), jnp.asarray(0), x, r, nrm, ends, jnp.asarray(False),
                    nrm <= tol)
        t = jax.lax.while_loop(t_cond, t_body, t0)
        # A guess that already solves the problem counts no iteration.
        return t.x, t.nrm, t.ends, it + (nrm > tol).astype(it.dtype), ~t.moved & (nrm > tol)

    ends0 = jnp.full((system.num_stretches, system.num_states), jnp.nan, x0.dtype)
    x, nrm, ends, it, stalled = jax.lax.while_loop(
        cond, body, (x0, jnp.asarray(jnp.inf, x0.dtype), ends0, jnp.asarray(0),
                     jnp.asarray(False)))
    converged = nrm <= tol
    result = Result.where(
        converged, Result.successful,
        Result.where(stalled, Result.stalled, Result.max_steps_reached))
    return x, ShootingStats(converged, nrm, it, result), ends


__all__ = ["MultipleShooting", "MultipleShootingSystem", "newton_solve"]
