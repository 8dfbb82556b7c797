"""A compiled warm solve for control loops: tip pose, Jacobian and compliance per call.

```python
step = ctr_jax.realtime_solver(robot)              # compiles on the first call
out = step(q, tip_wrench, out.unknowns, out.newton_jacobian)   # no Python work per call
out.tip_position, out.spatial_jacobian, out.spatial_compliance
```

[`realtime_solver`][] returns a plain `jax.jit`-compiled function of arrays only
(actuation, tip wrench, warm-start unknowns and, optionally, the last call's
shooting Jacobian): no pytree flattening of a model, no `equinox` filtering, no host
work per call.

Inside, with a shooting Jacobian from the last call, Newton runs as quasi-Newton
iterations $y_u \\leftarrow y_u - B_u^{-1} b(y_u)$ from that matrix, kept up to date
by Broyden's rank-one update: each costs one integration, against one forward-mode
pass (several integrations' worth) for a Newton iteration. When an iteration fails to
halve the residual, or without a matrix, damped Newton runs from the best point (at
most `max_iterations` iterations, a `while_loop` that stops at convergence). Then one
forward-mode integration with the unknowns, the actuation and the tip wrench as
tangents gives the spatial Jacobian
$J^s$ (eq. 5.8) and compliance $C^s$ (eq. 5.9) by the implicit function theorem at
the root, exactly as [`ctr_jax.jacobians`][] defines them, and the shooting Jacobian
$B_u$ for the next call.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from ._core.integrate import AbstractIntegrator, integrate
from ._core.problem import AbstractRobotModel
from ._core.sensitivity import (
    body_from_spatial,
    eliminate_unknowns,
    pack_parameters,
    spatial_twists,
    unpack_parameters,
)
from ._core.shooting import Newton, _newton_step, _norm, _scaled_residual
from ._core.solve import DEFAULT_INTEGRATOR, DEFAULT_NEWTON
from ._jacobians import with_probe_loads
from ._load import Load


class RealtimeResult(eqx.Module):
    """One real-time solve. Every pose and matrix is NaN when `converged` is false.

    **Fields:**

    - `tip_position` (3,), `tip_rotation` (3, 3): the distal pose (base frame).
    - `spatial_jacobian` (6, n_q), `spatial_compliance` (6, 6): $J^s$ and $C^s$ at the
      tip, twists $[v; \\omega]$, compliance with respect to the tip wrench $[F; L]$
      (base frame), as in [`ctr_jax.Jacobians`][]; `body_jacobian`, `body_compliance`:
      $\\mathrm{Ad}_{g^{-1}}$ times them. `None` with `jacobians=False`.
    - `unknowns`: $y_u(0)$, to warm-start the next call.
    - `newton_jacobian`: $B_u$, the Jacobian of the scaled shooting residual with
      respect to the unknowns near the root, for the next call's quasi-Newton iterations.
    - `converged`, `residual_norm` (scaled), `iterations` (Newton and quasi-Newton
      iterations).
    - `point_positions` (P, 3), `point_spatial_jacobian` (P, 6, n_q),
      `point_spatial_compliance` (P, 6, 6): at the backbone points asked for with
      `points` (twists of the body frame there, per tip wrench); `None` otherwise.
    """

    tip_position: Float[Array, "3"]
    tip_rotation: Float[Array, "3 3"]
    spatial_jacobian: Float[Array, "6 actuation"] | None
    spatial_compliance: Float[Array, "6 6"] | None
    body_jacobian: Float[Array, "6 actuation"] | None
    body_compliance: Float[Array, "6 6"] | None
    unknowns: Float[Array, " unknowns"]
    newton_jacobian: Float[Array, "unknowns unknowns"]
    converged: Bool[Array, ""]
    residual_norm: Float[Array, ""]
    iterations: Int[Array, ""]
    point_positions: Float[Array, "points 3"] | None = None
    point_spatial_jacobian: Float[Array, "points 6 actuation"] | None = None
    point_spatial_compliance: Float[Array, "points 6 6"] | None = None


def _warm_newton(model, integrator, q, load, guess, tol, max_iterations, max_backtracks):
    fn = _scaled_residual(model, integrator, q, load)
    dtype = guess.dtype
    carry = (
        guess,
        jnp.asarray(jnp.inf, dtype),
        jnp.full((model.num_states,), jnp.nan, dtype),
        jnp.asarray(0, jnp.int32),
        jnp.asarray(0, jnp.int32),
        jnp.asarray(False),
    )

    def step(c):
        x, _, _, its, k, _ = c
        x_new, n_new, y_new, n_before, progressed = _newton_step(fn, x, max_backtracks, tol)
        # A guess that already solves the problem costs one evaluation, no step.
        its = its + jnp.where(n_before <= tol, 0, 1)
        return x_new, n_new, y_new, its, k + 1, (n_new <= tol) | ~progressed

    # A single sample: the loop stops as soon as it has converged (no batch to wait for).
    x, nrm, y_end, its, _, _ = jax.lax.while_loop(
        lambda c: (~c[5]) & (c[4] < max_iterations), step, carry
    )
    return x, nrm, y_end, its


def _broyden(fn, x, B, tol, max_iterations):
    """Quasi-Newton iterations from `x` with the Jacobian estimate `B` and Broyden's
    rank-one update after every step (one integration each): stop when converged, when
    an iteration fails to halve the norm (the best point is kept), or after
    `max_iterations`. Returns (x, norm, distal state, iterations, updated B)."""
    r, y = fn(x)
    nrm = _norm(r)
    carry = (x, nrm, y, r, B, jnp.asarray(0, jnp.int32), nrm <= tol)

    def body(c):
        x, nrm, y, r, B, k, _ = c
        d = jnp.linalg.solve(B, -r)
        d = jnp.where(jnp.all(jnp.isfinite(d)), d, 0.0)
        x_new = x + d
        r_new, y_new = fn(x_new)
        n_new = _norm(r_new)
        dd = jnp.dot(d, d)
        B_new = B + jnp.outer(r_new - r - B @ d, d) / jnp.where(dd > 0, dd, 1.0)
        B_new = jnp.where(jnp.all(jnp.isfinite(B_new)) & (dd > 0), B_new, B)
        better = n_new < nrm
        stop = (n_new <= tol) | ~(n_new <= 0.5 * nrm)
        return (
            jnp.where(better, x_new, x),
            jnp.where(better, n_new, nrm),
            jnp.where(better, y_new, y),
            jnp.where(better, r_new, r),
            B_new,
            k + 1,
            stop,
        )

    x, nrm, y, _, B, k, _ = jax.lax.while_loop(
        lambda c: (~c[6]) & (c[5] < max_iterations), body, carry
    )
    return x, nrm, y, k, B


def realtime_solver(
    model: AbstractRobotModel,
    load: Load | None = None,
    *,
    integrator: AbstractIntegrator = DEFAULT_INTEGRATOR,
    newton: Newton = DEFAULT_NEWTON,
    max_iterations: int = 8,
    jacobians: bool = True,
    points=None,
):
    """A compiled warm solve `step(q, tip_wrench, guess) -> RealtimeResult`.

    **Arguments:**

    - `model`: any [`AbstractRobotModel`][] (fixed: its parameters are compiled in).
    - `load`: the load besides the tip wrench (distributed loads, point loads); its tip
      wrench is replaced by the `tip_wrench` of each call. Default none.
    - `integrator`: as for [`ctr_jax.solve`][].
    - `newton`: its `tol` and `max_backtracks` apply; there is no continuation (a warm
      start from the last solution is the point of a real-time loop).
    - `max_iterations`: Newton iterations at most per call (static).
    - `jacobians`: also return $J$ and $C$ (default); `False` for the tip pose alone.
    - `points`: arc lengths (m) of backbone points (e.g. electromagnetic trackers or
      FBG stations along the robot) whose positions and derivatives are returned too:
      zero probe loads put a node at each, and the same forward-mode pass gives their
      spatial Jacobians and compliances (fixed arc length). Needs `jacobians=True` and
      a model that takes point loads.

    **Returns:** a function of arrays `step(q, tip_wrench, guess, newton_jacobian=None)`:
    `q` shape (n_q,), `tip_wrench` = $[F; L]$ shape (6,) in the base frame, `guess`
    shape (n_u,) (e.g. the previous call's `unknowns`; `model.initial_guess(q, load)`
    for a cold start), `newton_jacobian` shape (n_u, n_u) (the previous call's, for
    quasi-Newton iterations; `None`: damped Newton from the start). Compiled with `jax.jit`
    on its first call (once with and once without a Jacobian); every later call with
    arrays of the same shapes runs the compiled program. Returns a [`RealtimeResult`][].
    """
    if load is None:
        load = Load()
    if isinstance(max_iterations, bool) or not isinstance(max_iterations, int) or (
        max_iterations < 1
    ):
        raise ValueError(f"max_iterations must be a positive integer, got {max_iterations!r}")
    n_q = model.num_actuators
    probes = None
    if points is not None:
        probes = np.asarray(points, dtype=float).reshape(-1)
        if not jacobians:
            raise ValueError("points: needs jacobians=True")
        if probes.size == 0 or not np.all(np.isfinite(probes)) or np.any(probes <= 0):
            raise ValueError(f"points: arc lengths must be finite and > 0 m (the base "
                             f"does not move), got {np.asarray(points).tolist()}")
        load = with_probe_loads(load, probes)
        try:
            s_break = np.asarray(model.breakpoints(model.default_actuation(), load))
        except ValueError as e:
            raise ValueError(f"points: {e}") from None
        if np.any(probes > s_break[-1] + 1e-12):
            raise ValueError(f"points: {probes.tolist()} m: beyond the tip (the robot is "
                             f"{float(s_break[-1]):.6g} m long at its default actuation)")
        missing = [float(a) for a in probes if not np.any(np.abs(s_break - a) <= 1e-12)]
        if missing:
            raise ValueError(f"points: {type(model).__name__} places no node at "
                             f"{missing} m (it takes no point loads there)")
        probes = jnp.asarray(probes)

    def step(q, tip_wrench, guess, newton_jacobian=None):
        q = jnp.asarray(q, guess.dtype)
        ld = load.with_tip_wrench(jnp.asarray(tip_wrench, guess.dtype))
        tol = newton.tolerance(guess.dtype)
        fn = _scaled_residual(model, integrator, q, ld)

        def newton_from(x0, its0):
            x, nrm, y_end, its = _warm_newton(model, integrator, q, ld, x0, tol,
                                              max_iterations, newton.max_backtracks)
            return x, nrm, y_end, its0 + its

        if newton_jacobian is None:
            x, nrm, y_end, its = newton_from(guess, jnp.asarray(0, jnp.int32))
            B_u = None
        else:
            x, nrm, y_end, its, B_u = _broyden(
                fn, guess, jnp.asarray(newton_jacobian, guess.dtype), tol, max_iterations
            )
            quasi_ok = nrm <= tol
            x, nrm, y_end, its = jax.lax.cond(
                quasi_ok, lambda: (x, nrm, y_end, its), lambda: newton_from(x, its)
            )
        ok = nrm <= tol
        theta = pack_parameters(q, ld)
        # Tangents along the actuation and the tip wrench only (point loads' wrenches,
        # probes included, are held fixed).
        n_t = n_q + 6
        fixed = theta[n_t:]
        point_fields = (None, None, None)
        if jacobians:
            def ivp(z):
                qq, lz = unpack_parameters(jnp.concatenate([z[:n_t], fixed]), ld, n_q)
                y_end, s_nodes, y_nodes = integrate(model, integrator, z[n_t:], qq, lz,
                                                    dense=probes is not None)
                if probes is None:
                    return (y_end, model.residual(y_end, qq, lz)), (y_end, None)
                # The first node at each probe: the end of the segment before it.
                idx = jnp.argmin(jnp.abs(jax.lax.stop_gradient(s_nodes)[None, :]
                                         - probes[:, None]), axis=1)
                y_pts = y_nodes[idx]
                return (y_end, model.residual(y_end, qq, lz), y_pts), (y_end, y_pts)

            out, (y_end, y_pts) = jax.jacfwd(ivp, has_aux=True)(jnp.concatenate([theta[:n_t], x]))
            V, B = out[0], out[1]
            B_next = B[:, n_t:] / model.residual_scale(q, ld)[:, None]
            p, R = model.pose(y_end)
            X = spatial_twists(model, y_end, eliminate_unknowns(V, B, n_t))
            Xb = body_from_spatial(p, R, X)
            mats = (X[:, :n_q], X[:, n_q : n_q + 6], Xb[:, :n_q], Xb[:, n_q : n_q + 6])
            mats = tuple(jnp.where(ok, a, jnp.nan) for a in mats)
            if probes is not None:
                V_pts = eliminate_unknowns(out[2], B, n_t)  # (P, state, n_t)
                X_pts = jax.vmap(lambda y, v: spatial_twists(model, y, v))(y_pts, V_pts)
                p_pts = jax.vmap(lambda y: model.pose(y)[0])(y_pts)
                point_fields = tuple(jnp.where(ok, a, jnp.nan) for a in (
                    p_pts, X_pts[:, :, :n_q], X_pts[:, :, n_q:]))
        else:
            p, R = model.pose(y_end)  # the distal state of the last Newton evaluation
            mats = (None, None, None, None)

            def renewed():
                return jax.jacfwd(lambda u: fn(u)[0])(x)

            # Broyden's estimate while it converges; renewed where Newton took over.
            B_next = renewed() if B_u is None else jax.lax.cond(quasi_ok, lambda: B_u, renewed)
        B_next = jnp.where(jnp.all(jnp.isfinite(B_next)), B_next, jnp.nan)
        return RealtimeResult(
            jnp.where(ok, p, jnp.nan),
            jnp.where(ok, R, jnp.nan),
            *mats,
            unknowns=x,
            newton_jacobian=B_next,
            converged=ok,
            residual_norm=nrm,
            iterations=its,
            point_positions=point_fields[0],
            point_spatial_jacobian=point_fields[1],
            point_spatial_compliance=point_fields[2],
        )

    # No buffer donation: the arguments are a few numbers (nothing to save), and a
    # donated `out.unknowns` would be unusable after the call that took it.
    return jax.jit(step)


__all__ = ["RealtimeResult", "realtime_solver"]
