"""Derivative propagation (dissertation, §5.1.4–5.1.5, eqs. 5.10–5.16), for every model.

Alongside the model's initial-value problem (eq. 5.5) the core integrates the matrix

$$V = \\partial y / \\partial x,\\qquad x = [\\theta;\\ y_u(0)],\\qquad
\\theta = [q;\\ F_\\ell;\\ L_\\ell;\\ F_1;\\ L_1;\\ \\dots;\\ F_P;\\ L_P],$$

the derivative of the flat state (pose included) with respect to the actuation, the tip
wrench, the point wrenches and the unknown initial values. Its right-hand side (eq. 5.15)
$V' = \\partial f/\\partial y\\, V + \\partial f/\\partial x$ comes from `jax.jvp` of the
model's own vector field, so no model writes derivative code. Because the pose lives in
the state, the columns of $E$ (eq. 5.13) are read from the pose rows of $V$:
$\\hat\\omega = \\partial R\\, R^T$, $v = \\partial p - \\omega \\times p$.

**Moving breakpoints.** The core integrates every segment $[s_k, s_{k+1}]$ in the
rescaled variable $\\tau \\in [0, 1]$, $s = s_k + \\tau (s_{k+1} - s_k)$, with the
breakpoints functions of $q$. In $\\tau$ the segment's vector field
$h\\, f(s_k + \\tau h, y)$, $h = s_{k+1} - s_k$, depends on $x$ through $s_k$ and $h$ too,
and the propagated matrix is the derivative at fixed $\\tau$,
$V_\\tau = V_s + y'(s)\\, \\partial s / \\partial x$ with
$\\partial s/\\partial x = (1 - \\tau)\\, \\partial s_k/\\partial x + \\tau\\, \\partial
s_{k+1}/\\partial x$. $V_\\tau$ is continuous across a breakpoint except for the model's
own jump, linearised: $V_\\tau^+ = \\partial J/\\partial y\\, V_\\tau^- + \\partial J /
\\partial x + \\partial J/\\partial s\\, \\partial s_k/\\partial x$. Converting back to a
fixed arc length on either side gives the dissertation's transition (§5.2)
$V_s^+ = V_s^- + (y'^- - y'^+)\\, \\partial s_k/\\partial x$ for a continuous state,
and at the tip $V_\\tau$ is the total derivative of the state at the moving distal end
(the dissertation's "$y'^+ = 0$"). [`fixed_arc_length`][] performs the conversion
for output along the robot.

Integrating $(y, V)$ with the same fixed-step Runge–Kutta scheme as $y$ gives exactly
the derivative of the discrete solution, so derivative propagation and forward-mode
autodiff of the discretised solution agree to round-off.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from .._custom_types import Actuation, State, Unknowns
from .._load import Load
from ..lie import adjoint, inverse_transform, make_transform, spatial_twist_from_pose
from .integrate import AbstractIntegrator, resolve_integrator
from .problem import AbstractRobotModel, Segment
from .shooting import (
    AbstractShootingSolver,
    Result,
    ShootingStats,
    factorise,
    linear_solve,
    solve_factored,
)

# --- the parameter vector θ = [q; tip wrench; point wrenches] -------------------------


def num_parameters(model: AbstractRobotModel, load: Load) -> int:
    """Length of $\\theta = [q; F_\\ell; L_\\ell; F_1; L_1; \\dots]$:
    $n_q + 6 + 6P$ for $P$ point loads."""
    return model.num_actuators + 6 + 6 * load.num_point_loads


def pack_parameters(q: Actuation, load: Load) -> Float[Array, " parameters"]:
    """$\\theta = [q;\\ F_\\ell;\\ L_\\ell;\\ F_1;\\ L_1;\\ \\dots;\\ F_P;\\ L_P]$ (base
    frame)."""
    point = jnp.concatenate([load.point_forces, load.point_moments], axis=-1).reshape(-1)
    return jnp.concatenate([q, load.tip_wrench, point])


def unpack_parameters(
    theta: Float[Array, " parameters"], load: Load, num_actuators: int
) -> tuple[Actuation, Load]:
    """Inverse of [`pack_parameters`][]: the actuation and `load` with its tip and point
    wrenches taken from `theta` (everything else of `load` kept)."""
    n_q = num_actuators
    q = theta[:n_q]
    tip = theta[n_q : n_q + 6]
    point = theta[n_q + 6 :].reshape(load.num_point_loads, 6)
    new = load.with_tip_wrench(tip)
    new = eqx.tree_at(
        lambda ld: (ld.point_forces, ld.point_moments), new, (point[:, :3], point[:, 3:])
    )
    return q, new


# --- derivative propagation -----------------------------------------------------------


class Propagated(eqx.Module):
    """The IVP (eq. 5.5) and its derivative matrices, from one integration.

    Columns of the derivative matrices are ordered $x = [\\theta; y_u(0)]$ (see
    [`pack_parameters`][]); `num_parameters` of them belong to $\\theta$.

    **Fields:**

    - `y_end`: the state at the distal end.
    - `V_end`: $\\partial y(\\ell)/\\partial x$, the total derivative at the (possibly
      moving) distal end, shape (state, x).
    - `residual`: $b$ (unscaled, eq. 5.3); `B`: $\\partial b/\\partial x$ (eq. 5.14),
      shape (unknowns, x).
    - `breakpoints`, `breakpoint_derivatives`: $s_k$ and $\\partial s_k/\\partial\\theta$.
    - `s_nodes`, `y_nodes`, `V_nodes`: per-segment nodes (both ends, as in
      [`ctr_jax.integrate`][]) and $V_\\tau$ there; `None` unless dense.
    """

    y_end: State
    V_end: Float[Array, "state x"]
    residual: Unknowns
    B: Float[Array, "unknowns x"]
    breakpoints: Float[Array, " segments+1"]
    breakpoint_derivatives: Float[Array, "segments+1 parameters"]
    s_nodes: Float[Array, " nodes"] | None
    y_nodes: Float[Array, "nodes state"] | None
    V_nodes: Float[Array, "nodes state x"] | None


def _linearised_columns(fn, primals, tangents):
    """`fn(*primals)` and its directional derivatives along each column of the tangent
    matrices (last axis), via one linearisation."""
    out, lin = jax.linearize(fn, *primals)
    cols = jax.vmap(lin, in_axes=tuple(-1 for _ in primals), out_axes=-1)(*tangents)
    return out, cols


def propagate(
    model: AbstractRobotModel,
    integrator: AbstractIntegrator,
    unknowns: Unknowns,
    q: Actuation,
    load: Load,
    *,
    wrt_parameters: bool = True,
    dense: bool = False,
) -> Propagated:
    """Integrate the model's IVP together with $V = \\partial y/\\partial x$
    (eqs. 5.11, 5.15, 5.16) and evaluate $b$ and $B$ at the distal end (eq. 5.14).

    **Arguments:**

    - `model`, `integrator`: as for [`ctr_jax.solve`][].
    - `unknowns`: $y_u(0)$ (e.g. a converged shooting solution).
    - `q`, `load`: actuation and load.
    - `wrt_parameters`: `True` for all columns $x = [\\theta; y_u(0)]$; `False` for the
      $y_u(0)$ columns only (what a Newton step needs: $B_u$). Static.
    - `dense`: also return the states and $V_\\tau$ at every node. Static.

    **Returns:** a [`Propagated`][].
    """
    n_q = model.num_actuators
    theta = pack_parameters(q, load)
    n_t = theta.shape[0]
    m = unknowns.shape[0]
    dtype = unknowns.dtype
    if wrt_parameters:
        n_x = n_t + m
        T_theta = jnp.eye(n_t, n_x, dtype=dtype)
        T_u = jnp.eye(m, n_x, k=n_t, dtype=dtype)
    else:
        n_x = m
        T_theta = jnp.zeros((n_t, n_x), dtype)
        T_u = jnp.eye(m, dtype=dtype)

    def split(th):
        return unpack_parameters(th, load, n_q)

    def breaks(th):
        return model.breakpoints(*split(th))

    s_break, ds_break_theta = _linearised_columns(
        breaks, (theta,), (jnp.eye(n_t, dtype=dtype),)
    )
    ds_break = ds_break_theta @ T_theta  # (K+1, n_x)

    def initial(u, th):
        qq, ld = split(th)
        return model.initial_state(u, qq, ld)

    y, V = _linearised_columns(initial, (unknowns, theta), (T_u, T_theta))
    n = y.shape[0]
    num_segments = model.num_segments(load)
    # Which candidate each breakpoint is: integer data, fixed under the linearisation.
    events = model.events(*split(theta)) if num_segments > 1 else None
    integrator = resolve_integrator(model, integrator)
    num_nodes = integrator.nodes_per_segment() if dense else None

    def segment_step(y, V, k, jump_index):
        """Integrate $(y, V_\\tau)$ over segment `k` (a Python int, or traced when the
        model scans its segments) and apply the linearised jump `jump_index` after it
        (`None`: none)."""
        s0, s1 = s_break[k], s_break[k + 1]
        ds0, ds1 = ds_break[k], ds_break[k + 1]

        def field(tau, yy, th, a, b):
            qq, ld = split(th)
            h = b - a
            return h * model.vector_field(a + tau * h, yy, qq, ld, Segment(k, a, b))

        def augmented(tau, z):
            yy, VV = z[:n], z[n:].reshape(n, n_x)
            dy, dV = _linearised_columns(
                lambda y_, th_, a_, b_: field(tau, y_, th_, a_, b_),
                (yy, theta, s0, s1),
                (VV, T_theta, ds0, ds1),
            )
            return jnp.concatenate([dy, dV.reshape(-1)])

        z0 = jnp.concatenate([y, V.reshape(-1)])
        z, nodes = integrator.integrate_segment(augmented, z0, num_nodes)
        y, V = z[:n], z[n:].reshape(n, n_x)
        out = None
        if dense:
            s_seg = s0 + jnp.linspace(0.0, 1.0, num_nodes, dtype=dtype) * (s1 - s0)
            out = (s_seg, nodes[:, :n], nodes[:, n:].reshape(num_nodes, n, n_x))
        if jump_index is not None:

            def jump(yy, th, sk):
                qq, ld = split(th)
                return model.jump(events.at(jump_index), sk, yy, qq, ld)

            y, V = _linearised_columns(jump, (y, theta, s1), (V, T_theta, ds1))
        return y, V, out

    if getattr(model, "scan_segments", False) and num_segments > 1:
        # Few copies of the step in the compiled program, as in the core's
        # `integrate`: the segments before the last in one scan (each followed by its
        # jump, with a traced index), the last one (no jump) after it.
        def body(carry, k):
            y1, V1, out = segment_step(*carry, k, k + 1)
            return (y1, V1), out

        (y, V), outs = jax.lax.scan(body, (y, V), jnp.arange(num_segments - 1))
        y, V, out_last = segment_step(y, V, num_segments - 1, None)
        if dense:
            s_nodes = [outs[0].reshape(-1), out_last[0]]
            y_nodes = [outs[1].reshape(-1, n), out_last[1]]
            V_nodes = [outs[2].reshape(-1, n, n_x), out_last[2]]
    else:
        s_nodes, y_nodes, V_nodes = [], [], []
        for k in range(num_segments):
            last = k + 1 == num_segments
            y, V, out = segment_step(y, V, k, None if last else k + 1)
            if dense:
                s_nodes.append(out[0])
                y_nodes.append(out[1])
                V_nodes.append(out[2])

    def distal(yy, th):
        qq, ld = split(th)
        return model.residual(yy, qq, ld)

    b, B = _linearised_columns(distal, (y, theta), (V, T_theta))
    return Propagated(
        y_end=y,
        V_end=V,
        residual=b,
        B=B,
        breakpoints=s_break,
        breakpoint_derivatives=ds_break_theta,
        s_nodes=jnp.concatenate(s_nodes) if dense else None,
        y_nodes=jnp.concatenate(y_nodes) if dense else None,
        V_nodes=jnp.concatenate(V_nodes) if dense else None,
    )


def eliminate_unknowns(
    V: Float[Array, "*nodes state x"], B: Float[Array, "unknowns x"], num_parameters: int
) -> Float[Array, "*nodes state parameters"]:
    """Keep $b = 0$: $\\partial y_u(0)/\\partial\\theta = -B_u^{-1} B_\\theta$, so the
    derivative of the BVP's solution is $V_\\theta - V_u B_u^{-1} B_\\theta$; through the
    pose rows this is $J^s = E_q - E_u B_u^{-1} B_q$ and $C^s = E_w - E_u B_u^{-1} B_w$
    (eqs. 5.8, 5.9; $B_u$ is square, so $B_u^\\dagger = B_u^{-1}$)."""
    n_t = num_parameters
    lu = factorise(B[:, n_t:])
    K = jax.vmap(lambda b: solve_factored(lu, b), in_axes=1, out_axes=1)(B[:, :n_t])
    return V[..., :n_t] - V[..., n_t:] @ K


# --- from state derivatives to twists -------------------------------------------------


def spatial_twists(
    model: AbstractRobotModel, y: State, V: Float[Array, "state cols"]
) -> Float[Array, "6 cols"]:
    """Columns $(\\partial g\\, g^{-1})^\\vee$ (eq. 5.13) from state derivatives: the
    pose rows of each column of `V` through `model.pose`, then
    $[\\partial p - \\omega \\times p;\\ \\omega]$, $\\hat\\omega = \\partial R\\, R^T$."""
    p, R = model.pose(y)

    def one(v):
        _, (dp, dR) = jax.jvp(model.pose, (y,), (v,))
        return spatial_twist_from_pose(p, R, dp, dR)

    return jax.vmap(one, in_axes=1, out_axes=1)(V)


def body_from_spatial(p, R, X: Float[Array, "6 cols"]) -> Float[Array, "6 cols"]:
    """Body-frame columns $\\mathrm{Ad}_{g^{-1}} X$ of spatial twist columns `X`."""
    return adjoint(inverse_transform(make_transform(R, p))) @ X


def node_derivatives(
    model: AbstractRobotModel,
    breakpoints,
    y_nodes: Float[Array, "nodes state"],
    q: Actuation,
    load: Load,
    nodes_per_segment: int,
) -> Float[Array, "nodes state"]:
    """$y'(s)$ at every node, each segment's nodes with that segment's vector field (so
    a breakpoint's first copy gets $y'^-$ and its second $y'^+$)."""
    out = []
    tau = jnp.linspace(0.0, 1.0, nodes_per_segment, dtype=y_nodes.dtype)
    for k in range(model.num_segments(load)):
        s0, s1 = breakpoints[k], breakpoints[k + 1]
        seg = Segment(k, s0, s1)
        ys = y_nodes[k * nodes_per_segment : (k + 1) * nodes_per_segment]
        out.append(
            jax.vmap(lambda s, yy: model.vector_field(s, yy, q, load, seg))(
                s0 + tau * (s1 - s0), ys
            )
        )
    return jnp.concatenate(out)


def node_arc_length_derivatives(
    breakpoint_derivatives: Float[Array, "segments+1 cols"], nodes_per_segment: int
) -> Float[Array, "nodes cols"]:
    """$\\partial s/\\partial\\theta$ at the nodes of fixed $\\tau$:
    $(1 - \\tau)\\, \\partial s_k/\\partial\\theta + \\tau\\, \\partial s_{k+1}/\\partial
    \\theta$ on segment $k$."""
    tau = jnp.linspace(0.0, 1.0, nodes_per_segment, dtype=breakpoint_derivatives.dtype)
    start = breakpoint_derivatives[:-1, None, :]
    end = breakpoint_derivatives[1:, None, :]
    per = (1.0 - tau)[None, :, None] * start + tau[None, :, None] * end
    return per.reshape(-1, breakpoint_derivatives.shape[-1])


def fixed_arc_length(
    V_nodes: Float[Array, "nodes state cols"],
    dy_ds: Float[Array, "nodes state"],
    ds_nodes: Float[Array, "nodes cols"],
) -> Float[Array, "nodes state cols"]:
    """$V_s = V_\\tau - y'(s)\\, \\partial s/\\partial x$: derivatives at a fixed arc
    length from derivatives at fixed $\\tau$ (the jump terms of §5.2)."""
    return V_nodes - dy_ds[:, :, None] * ds_nodes[:, None, :]


# --- shooting with B_u from derivative propagation ------------------------------------


class PropagatedNewton(AbstractShootingSolver):
    """Damped Newton on $b(y_u) = 0$ with $B_u$ from derivative propagation: a
    shooting strategy for warm starts (pass it as `newton=` to [`ctr_jax.solve`][] or
    [`ctr_jax.jacobians`][]).

    Every iteration is one integration of $(y, V_u)$ (eq. 5.15 with the $y_u(0)$
    columns only), which yields both the residual at the trial point and the $B_u$ for
    the next direction; a trial that does not decrease the scaled max-norm residual is
    halved, up to `max_backtracks` times in a row. There is no continuation: from a
    poor guess it reports [`Result`][]`.stalled` where [`Newton`][] would follow the
    model's homotopy.

    **Arguments:**

    - `tol`: as for [`Newton`][].
    - `max_backtracks`: halvings of a trial in a row before it gives up (static).
    - `max_total_steps`: integrations allowed in all (static).
    """

    tol: float | None = None
    max_backtracks: int = eqx.field(static=True, default=8)
    max_total_steps: int = eqx.field(static=True, default=200)

    def shoot(self, model, q, load, guess, integrator):
        return _shoot_propagated(model, q, load, guess, integrator, self)


class _NewtonState(eqx.Module):
    x: Array  # accepted iterate
    y: Array  # distal state at x
    dx: Array  # Newton direction at x
    nrm: Array
    x_try: Array
    lam: Array
    it: Array
    done: Array
    converged: Array


def _shoot_propagated(model, q, load, guess, integrator, newton):
    tol = newton.tolerance(guess.dtype)
    scale = model.residual_scale(q, load)

    def evaluate(u):
        pr = propagate(model, integrator, u, q, load, wrt_parameters=False)
        r = pr.residual / scale
        B_u = pr.B / scale[:, None]
        nrm = jnp.where(jnp.all(jnp.isfinite(r)), jnp.max(jnp.abs(r)), jnp.inf)
        dx = linear_solve(B_u, -r)
        return nrm, jnp.where(jnp.all(jnp.isfinite(dx)), dx, 0.0), pr.y_end

    nrm0, dx0, y0 = evaluate(guess)
    one = jnp.ones((), guess.dtype)
    st = _NewtonState(
        x=guess,
        y=y0,
        dx=dx0,
        nrm=nrm0,
        x_try=guess + dx0,
        lam=one,
        it=jnp.asarray(1),
        done=nrm0 <= tol,
        converged=nrm0 <= tol,
    )
    min_lam = 0.5**newton.max_backtracks

    def body(st):
        nrm, dx, y = evaluate(st.x_try)
        accept = nrm < (1.0 - 1e-4 * st.lam) * st.nrm
        x = jnp.where(accept, st.x_try, st.x)
        y = jnp.where(accept, y, st.y)
        new_dx = jnp.where(accept, dx, st.dx)
        new_nrm = jnp.where(accept, nrm, st.nrm)
        lam = jnp.where(accept, one, 0.5 * st.lam)
        converged = accept & (nrm <= tol)
        it = st.it + 1
        gave_up = (lam < min_lam) | (it >= newton.max_total_steps)
        return _NewtonState(
            x=x,
            y=y,
            dx=new_dx,
            nrm=new_nrm,
            x_try=x + lam * new_dx,
            lam=lam,
            it=it,
            done=converged | gave_up,
            converged=converged,
        )

    st = jax.lax.while_loop(lambda st: ~st.done, body, st)
    stalled = (~st.converged) & (st.it < newton.max_total_steps)
    return st.x, ShootingStats(
        converged=st.converged, residual_norm=st.nrm, iterations=st.it,
        result=Result.where(st.converged, Result.successful, Result.where(
            stalled, Result.stalled, Result.max_steps_reached)),
    ), st.y


__all__ = [
    "Propagated",
    "PropagatedNewton",
    "body_from_spatial",
    "eliminate_unknowns",
    "fixed_arc_length",
    "node_arc_length_derivatives",
    "node_derivatives",
    "num_parameters",
    "pack_parameters",
    "propagate",
    "spatial_twists",
    "unpack_parameters",
]
