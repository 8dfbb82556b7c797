"""Manipulator Jacobians and compliance matrices, four ways (dissertation, §5.1).

[`jacobians`][] solves a configuration and returns the spatial Jacobian $J^s$ (eq. 5.8)
and the spatial compliance $C^s$ (eq. 5.9) at the tip and, on request, along the robot,
with their body-frame versions, for any [`ctr_jax.AbstractRobotModel`][]:

- `"propagation"`: derivative propagation (eqs. 5.10–5.16), one integration of the
  state and $V = \\partial y/\\partial x$ after shooting (the default and the fastest);
- `"autodiff"`: forward-mode autodiff (`jax.jacfwd`) of the discretised solution through
  the core's implicit derivatives at the root (what [`ctr_jax.solve`][] attaches), an
  independent check of the same matrices;
- `"ivp_fd"`: finite differences on the initial-value problem (§5.1.3), then 5.8–5.9;
- `"bvp_fd"`: finite differences on the boundary-value problem (eq. 5.4).

Conventions: twists $[v; \\omega]$, linear part first; $J^s$ is $6 \\times n_q$; $C^s$ is
$6 \\times 6$ with respect to the tip wrench $[F_\\ell; L_\\ell]$ in the base frame (the
moment about the tip point). Body versions are $\\mathrm{Ad}_{g^{-1}}$ times the spatial
ones (same wrench coordinates).
"""

import abc
import dataclasses
import warnings
from typing import ClassVar, Literal

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from ._core.integrate import AbstractIntegrator, ModelDefault, integrate, resolve_integrator
from ._core.problem import AbstractRobotModel
from ._core.sensitivity import (
    PropagatedNewton,
    body_from_spatial,
    eliminate_unknowns,
    fixed_arc_length,
    node_arc_length_derivatives,
    node_derivatives,
    pack_parameters,
    propagate,
    spatial_twists,
    unpack_parameters,
)
from ._core.shooting import (
    AbstractShootingSolver,
    Newton,
    Result,
    check_shooting_solver,
    implicit_unknowns,
)
from ._load import Load
from .lie import hat

Method = Literal["propagation", "autodiff", "ivp_fd", "bvp_fd"]
METHODS: tuple[str, ...] = ("propagation", "autodiff", "ivp_fd", "bvp_fd")


class Jacobians(eqx.Module):
    """Jacobians and compliance matrices of a solved configuration.

    Tip quantities are total derivatives of the distal pose $g(\\ell)$ (which moves with
    $q$ when the robot's length does); quantities along the robot are derivatives at a
    fixed arc length $s$, the dissertation's $J^s(s)$ and $C^s(s)$.

    **Fields:**

    - `spatial_jacobian`: $J^s$ at the tip, columns $(\\partial g/\\partial q_i\\,
      g^{-1})^\\vee$, shape (6, actuation).
    - `spatial_compliance`: $C^s$ at the tip with respect to the tip wrench
      $[F_\\ell; L_\\ell]$ (base frame), shape (6, 6).
    - `body_jacobian`, `body_compliance`: $\\mathrm{Ad}_{g^{-1}} J^s$,
      $\\mathrm{Ad}_{g^{-1}} C^s$ at the tip.
    - `tip_frame_compliance`: the body twist per tip wrench in tip-frame components,
      $\\mathrm{Ad}_{g^{-1}} C^s\\, \\mathrm{diag}(R, R)$; symmetric when the loads are
      conservative (see [`work_conjugate_compliance`][]).
    - `point_arc_lengths`: arc lengths of the load's point loads, shape (P,).
    - `point_spatial_compliance`, `point_body_compliance`: the tip twist per point
      wrench $[F_j; L_j]$ (base frame, moment about the point $p(s_j)$), shape (P, 6, 6).
    - `tip_position`, `tip_rotation`, `unknowns`, `converged`, `residual_norm`,
      `iterations`, `result` (a [`ctr_jax.Result`][]): the solve. With
      [`BVPFiniteDifference`][], `converged` is also false where a perturbed BVP did
      not converge; `result` is the base solve's.
    - `s`, `position`, `rotation`: nodes along the robot (as in [`ctr_jax.Solution`][]);
      `None` unless asked for with `along=True`.
    - `spatial_jacobian_along`, `spatial_compliance_along`, `body_jacobian_along`,
      `body_compliance_along`: shapes (nodes, 6, actuation) and (nodes, 6, 6); `None`
      unless `along=True`.
    - `method`: which method computed them.

    Every matrix is NaN when the solve did not converge.
    """

    spatial_jacobian: Float[Array, "6 actuation"]
    spatial_compliance: Float[Array, "6 6"]
    body_jacobian: Float[Array, "6 actuation"]
    body_compliance: Float[Array, "6 6"]
    tip_frame_compliance: Float[Array, "6 6"]
    point_arc_lengths: Float[Array, " P"]
    point_spatial_compliance: Float[Array, "P 6 6"]
    point_body_compliance: Float[Array, "P 6 6"]
    tip_position: Float[Array, "3"]
    tip_rotation: Float[Array, "3 3"]
    unknowns: Float[Array, " unknowns"]
    converged: Bool[Array, ""]
    residual_norm: Float[Array, ""]
    iterations: Int[Array, ""]
    result: Result
    s: Float[Array, " nodes"] | None = None
    position: Float[Array, "nodes 3"] | None = None
    rotation: Float[Array, "nodes 3 3"] | None = None
    spatial_jacobian_along: Float[Array, "nodes 6 actuation"] | None = None
    spatial_compliance_along: Float[Array, "nodes 6 6"] | None = None
    body_jacobian_along: Float[Array, "nodes 6 actuation"] | None = None
    body_compliance_along: Float[Array, "nodes 6 6"] | None = None
    method: str = eqx.field(static=True, default="propagation")


BVP_FD_TOL = 1e-12
"""Newton tolerance (scaled residual) of the BVPs that `"bvp_fd"` differences."""


def _default_step(scheme, dtype, noise=0.0):
    """$\\sqrt{\\epsilon}$ (forward) or $\\epsilon^{1/3}$ (central), with $\\epsilon$ the
    relative noise of what is differenced: round-off, or the Newton tolerance for
    BVP finite differences (each perturbed BVP is solved only to that tolerance)."""
    eps = max(float(jnp.finfo(dtype).eps), noise)
    return eps**0.5 if scheme == "forward" else eps ** (1.0 / 3.0)


class AbstractJacobianMethod(eqx.Module):
    """How [`jacobians`][] differentiates a solved configuration. The four methods of
    §5.1 are [`Propagation`][], [`ForwardAutodiff`][], [`IVPFiniteDifference`][] and
    [`BVPFiniteDifference`][]; their settings are static (a new setting compiles
    anew)."""

    name: ClassVar[str]

    def prepared(self, newton: Newton, dtype) -> tuple["AbstractJacobianMethod", Newton]:
        """The method with its defaults filled in for `dtype`, and the Newton settings
        its solves need. Default: itself, unchanged settings."""
        del dtype
        return self, newton

    @abc.abstractmethod
    def derivatives(self, model, q, load, unknowns, integrator, newton, along):
        """`(y_tip, V_tip, y_nodes, V_nodes, ok)` at the converged `unknowns`."""


class Propagation(AbstractJacobianMethod):
    """Derivative propagation (eqs. 5.10–5.16): one integration of the state and
    $V = \\partial y/\\partial x$ after shooting. The default, and the fastest."""

    name: ClassVar[str] = "propagation"

    def derivatives(self, model, q, load, unknowns, integrator, newton, along):
        return (*_propagation(model, q, load, unknowns, integrator, along), True)


class ForwardAutodiff(AbstractJacobianMethod):
    """Forward-mode autodiff (`jax.jacfwd`) of the discretised solution through the
    core's implicit derivatives at the root: an independent check of
    [`Propagation`][]."""

    name: ClassVar[str] = "autodiff"

    def derivatives(self, model, q, load, unknowns, integrator, newton, along):
        return (*_autodiff(model, q, load, unknowns, integrator, along), True)


class _FiniteDifference(AbstractJacobianMethod):
    step: float | None = eqx.field(static=True, default=None)
    scheme: Literal["forward", "central"] = eqx.field(static=True, default="forward")
    batched: bool = eqx.field(static=True, default=True)

    def __check_init__(self):
        if self.scheme not in ("forward", "central"):
            raise ValueError(f"scheme must be 'forward' or 'central', got {self.scheme!r}")
        if self.step is not None and not (0.0 < self.step < 1.0):
            raise ValueError(f"step = {self.step!r}: a relative step in (0, 1)")

    def _noise(self, newton, dtype) -> float:
        del newton, dtype
        return 0.0

    def prepared(self, newton, dtype):
        step = self.step
        if step is None:
            step = _default_step(self.scheme, dtype, self._noise(newton, dtype))
        return dataclasses.replace(self, step=float(step)), newton

    def _key(self) -> str:
        """The scheme as the difference helpers read it."""
        return self.scheme if self.batched else self.scheme + "-sequential"


class IVPFiniteDifference(_FiniteDifference):
    """Finite differences of the initial-value problem (§5.1.3), then eqs. 5.8–5.9.

    **Arguments:** `step`: relative step, $\\Delta x_i$ = `step` $\\cdot
    \\max(|x_i|, 1)$ (SI units; default $\\sqrt{\\epsilon}$ forward,
    $\\epsilon^{1/3}$ central); `scheme`: `"forward"` (the dissertation's, $n + 1$
    evaluations) or `"central"`; `batched`: evaluate the perturbed problems as one
    `jax.vmap` batch (default) or one after the other (`jax.lax.map`)."""

    name: ClassVar[str] = "ivp_fd"

    def derivatives(self, model, q, load, unknowns, integrator, newton, along):
        out = _ivp_fd(model, q, load, unknowns, integrator, along, self.step, self._key())
        return (*out, True)


class BVPFiniteDifference(_FiniteDifference):
    """Finite differences of the boundary-value problem (eq. 5.4), each perturbed
    problem warm-started from the base solution and solved, like the base, to
    [`BVP_FD_TOL`][] (or the `newton` tolerance if tighter); the default step is set by
    that tolerance. Arguments as [`IVPFiniteDifference`][]."""

    name: ClassVar[str] = "bvp_fd"

    def prepared(self, newton, dtype):
        if jnp.finfo(dtype).bits == 64:
            # With 1e-10 and a forward step of 1e-5 the quotients were 6e-5 to 9e-5 off
            # in dp/dbeta: the BVPs are solved a Newton step or two tighter.
            newton = dataclasses.replace(newton, tol=min(newton.tolerance(dtype),
                                                         BVP_FD_TOL))
        return super().prepared(newton, dtype)[0], newton

    def _noise(self, newton, dtype):
        return newton.tolerance(dtype)

    def derivatives(self, model, q, load, unknowns, integrator, newton, along):
        return _bvp_fd(model, q, load, unknowns, integrator, newton, along, self.step,
                       self._key())


#: The methods by their names (the command line's `--method`).
METHOD_CLASSES: dict[str, type[AbstractJacobianMethod]] = {
    cls.name: cls
    for cls in (Propagation, ForwardAutodiff, IVPFiniteDifference, BVPFiniteDifference)
}


def _propagation(model, q, load, unknowns, integrator, along):
    pr = propagate(model, integrator, unknowns, q, load, dense=along)
    n_t = pack_parameters(q, load).shape[0]
    V_tip = eliminate_unknowns(pr.V_end, pr.B, n_t)
    V_nodes = eliminate_unknowns(pr.V_nodes, pr.B, n_t) if along else None
    return pr.y_end, V_tip, pr.y_nodes, V_nodes


def _autodiff(model, q, load, unknowns, integrator, along):
    n_q = model.num_actuators
    theta = pack_parameters(q, load)

    def states(th):
        qq, ld = unpack_parameters(th, load, n_q)
        # The core's implicit derivatives at the root (what `solve` attaches).
        u = implicit_unknowns(model, qq, ld, unknowns, integrator)
        y_end, _, ys = integrate(model, integrator, u, qq, ld, dense=along)
        return (ys if along else y_end), (y_end, ys)

    V, (y_end, ys) = jax.jacfwd(states, has_aux=True)(theta)
    return y_end, (V[-1] if along else V), ys, (V if along else None)


def _steps(x, step):
    return step * jnp.maximum(jnp.abs(x), 1.0)


def _bcast(h, a):
    return h.reshape((-1,) + (1,) * (a.ndim - 1))


def _perturbed(fn, x, step, scheme):
    """`fn` at every perturbed `x` (one batch: $x + h_i e_i$, and for central
    differences also $x - h_i e_i$), vectorised with `jax.vmap` or, for a scheme
    ending in `"-sequential"`, one after the other (`jax.lax.map`)."""
    h = _steps(x, step)
    E = jnp.diag(h)
    X = x[None] + E if scheme.startswith("forward") else jnp.concatenate([x[None] + E, x[None] - E])
    if scheme.endswith("-sequential"):
        return h, jax.lax.map(fn, X)
    return h, jax.vmap(fn)(X)


def _quotients(base, values, h, scheme):
    """Difference quotients from `_perturbed`'s batch (and the unperturbed `base` for
    forward differences); the derivative axis goes last."""
    n = h.shape[0]

    def one(b, v):
        if scheme.startswith("forward"):
            d = (v - b[None]) / _bcast(h, v)
        else:
            d = (v[:n] - v[n:]) / (2.0 * _bcast(h, v[:n]))
        return jnp.moveaxis(d, 0, -1)

    return jax.tree.map(one, base, values)


def _ivp_fd(model, q, load, unknowns, integrator, along, step, scheme):
    n_q = model.num_actuators
    theta = pack_parameters(q, load)
    n_t = theta.shape[0]

    def ivp(x):
        qq, ld = unpack_parameters(x[:n_t], load, n_q)
        y_end, _, ys = integrate(model, integrator, x[n_t:], qq, ld, dense=along)
        return y_end, model.residual(y_end, qq, ld), (ys if along else y_end)

    x = jnp.concatenate([theta, unknowns])
    base = ivp(x)
    h, values = _perturbed(ivp, x, step, scheme)
    y_end, _, ys = base
    V, B, Vn = _quotients(base, values, h, scheme)
    V_tip = eliminate_unknowns(V, B, n_t)
    return (
        y_end,
        V_tip,
        (ys if along else None),
        (eliminate_unknowns(Vn, B, n_t) if along else None),
    )


def _bvp_fd(model, q, load, unknowns, integrator, newton, along, step, scheme):
    n_q = model.num_actuators
    theta = pack_parameters(q, load)

    def bvp(th):
        qq, ld = unpack_parameters(th, load, n_q)
        # Each perturbed BVP is solved anew, warm-started from the base solution.
        u, stats, y_end = newton.shoot(model, qq, ld, unknowns, integrator)
        if along:
            _, _, ys = integrate(model, integrator, u, qq, ld, dense=True)
            return ys, stats.converged
        return y_end, stats.converged

    # The base solution polished to the same (tight) tolerance as the perturbed ones,
    # which are warm-started from it: their difference is then the derivative, not
    # the solver's tolerance over the step.
    unknowns, base_stats, _ = newton.shoot(model, q, load, unknowns, integrator)
    y_end, _, ys = integrate(model, integrator, unknowns, q, load, dense=along)
    base = ys if along else y_end
    h, (values, ok) = _perturbed(bvp, theta, step, scheme)
    ok = ok & base_stats.converged
    V = _quotients(base, values, h, scheme)
    y_end = base[-1] if along else base
    return (
        y_end,
        (V[-1] if along else V),
        (base if along else None),
        (V if along else None),
        jnp.all(ok),
    )


class _Solved(eqx.Module):
    unknowns: Array
    converged: Array
    residual_norm: Array
    iterations: Array
    result: Result


@eqx.filter_jit
def _solve_stage(model, q, load, guess, integrator, solver):
    """The shooting solve, shared by every method (one compilation per model)."""
    args = jax.tree.map(
        lambda x: jax.lax.stop_gradient(x) if eqx.is_array(x) else x,
        (model, q, load, guess),
    )
    u, stats, _ = solver.shoot(*args, integrator)
    return _Solved(u, stats.converged, stats.residual_norm, stats.iterations, stats.result)


def _assemble(model, q, load, integrator, solved, y_tip, V_tip, y_nodes, V_nodes, method):
    n_q = model.num_actuators
    P = load.num_point_loads
    p, R = model.pose(y_tip)
    X = spatial_twists(model, y_tip, V_tip)  # (6, θ)
    X_body = body_from_spatial(p, R, X)
    block = jax.scipy.linalg.block_diag(R, R)
    ok = solved.converged
    nan_unless_ok = lambda x: jnp.where(ok, x, jnp.nan)  # noqa: E731

    def points(Y):
        return Y[:, n_q + 6 :].reshape(6, P, 6).transpose(1, 0, 2)

    fields = dict(
        spatial_jacobian=X[:, :n_q],
        spatial_compliance=X[:, n_q : n_q + 6],
        body_jacobian=X_body[:, :n_q],
        body_compliance=X_body[:, n_q : n_q + 6],
        tip_frame_compliance=X_body[:, n_q : n_q + 6] @ block,
        point_spatial_compliance=points(X),
        point_body_compliance=points(X_body),
        tip_position=p,
        tip_rotation=R,
    )
    s_nodes = None
    if V_nodes is not None:
        npseg = resolve_integrator(model, integrator).nodes_per_segment()
        theta = pack_parameters(q, load)
        n_t = theta.shape[0]

        def breaks(th):
            return model.breakpoints(*unpack_parameters(th, load, n_q))

        s_break = breaks(theta)
        ds_break = jax.jacfwd(breaks)(theta).reshape(-1, n_t)
        tau = jnp.linspace(0.0, 1.0, npseg, dtype=s_break.dtype)
        s_nodes = (s_break[:-1, None] + tau[None, :] * jnp.diff(s_break)[:, None]).reshape(-1)
        dy_ds = node_derivatives(model, s_break, y_nodes, q, load, npseg)
        ds_nodes = node_arc_length_derivatives(ds_break, npseg)
        V_s = fixed_arc_length(V_nodes, dy_ds, ds_nodes)
        positions, rotations = jax.vmap(model.pose)(y_nodes)
        Xs = jax.vmap(lambda y, V: spatial_twists(model, y, V[:, : n_q + 6]))(y_nodes, V_s)
        Xb = jax.vmap(body_from_spatial)(positions, rotations, Xs)
        fields.update(
            position=positions,
            rotation=rotations,
            spatial_jacobian_along=Xs[:, :, :n_q],
            spatial_compliance_along=Xs[:, :, n_q:],
            body_jacobian_along=Xb[:, :, :n_q],
            body_compliance_along=Xb[:, :, n_q:],
        )
    fields = {k: nan_unless_ok(v) for k, v in fields.items()}
    return Jacobians(
        **fields,
        point_arc_lengths=load.point_arc_lengths,
        unknowns=solved.unknowns,
        converged=solved.converged,
        residual_norm=solved.residual_norm,
        iterations=solved.iterations,
        result=solved.result,
        s=s_nodes,
        method=method,
    )


@eqx.filter_jit
def _derivative_stage(model, q, load, solved, integrator, newton, method, along):
    *out, ok = method.derivatives(model, q, load, solved.unknowns, integrator, newton,
                                  along)
    solved = eqx.tree_at(lambda sv: sv.converged, solved, solved.converged & ok)
    return _assemble(model, q, load, integrator, solved, *out, method.name)


DEFAULT_INTEGRATOR = ModelDefault()
DEFAULT_NEWTON = Newton()


def jacobians(
    model: AbstractRobotModel,
    q: Float[Array, " actuation"] | None = None,
    load: Load | None = None,
    *,
    method: AbstractJacobianMethod | Method = "propagation",
    along: bool = False,
    guess: Float[Array, " unknowns"] | None = None,
    integrator: AbstractIntegrator = DEFAULT_INTEGRATOR,
    newton: AbstractShootingSolver = DEFAULT_NEWTON,
    wrench_arc_lengths=None,
    fd_step: float | None = None,
    fd_scheme: Literal["forward", "central"] = "forward",
    fd_batched: bool = True,
    shooting: Literal["default", "propagation"] | None = None,
) -> Jacobians:
    """Solve a configuration and compute its Jacobian and compliance matrices (§5.1).

    Two jitted stages: the shooting solve (shared by every method) and the method's
    derivatives at the converged $y_u(0)$.

    **Arguments:**

    - `model`: any [`ctr_jax.AbstractRobotModel`][].
    - `q`: actuation, shape (model.num_actuators,); default: the model's rest actuation.
    - `load`: external [`ctr_jax.Load`][]; default: none.
    - `method`: a method object, [`Propagation`][] (default; derivative propagation,
      eqs. 5.10–5.16), [`ForwardAutodiff`][], [`IVPFiniteDifference`][] or
      [`BVPFiniteDifference`][] (with their step and scheme), or one's name:
      `"propagation"`, `"autodiff"`, `"ivp_fd"`, `"bvp_fd"` (then `fd_step`,
      `fd_scheme` and `fd_batched` set a finite-difference method's arguments).
    - `along`: also return the matrices at every node along the robot (fixed-$s$
      derivatives: eqs. 5.8–5.9 as functions of $s$).
    - `guess`: warm start for $y_u(0)$ (e.g. the `unknowns` of a nearby result).
    - `integrator`, `newton`: as for [`ctr_jax.solve`][]: `newton` is the shooting
      strategy, [`Newton`][] (default) or [`PropagatedNewton`][] (Newton with $B_u$
      from derivative propagation, no continuation). It solves the configuration and,
      for [`BVPFiniteDifference`][], every perturbed problem.
    - `wrench_arc_lengths`: arc lengths (m) at which to add zero point loads, so that
      `point_spatial_compliance` also reports the tip's compliance to a wrench applied
      there (the model must support point loads, as [`ctr_jax.Rod`][] does). Changing
      their number recompiles.
    - `fd_step`, `fd_scheme`, `fd_batched`: with a method named by a string, the
      `step`, `scheme` and `batched` of [`IVPFiniteDifference`][] or
      [`BVPFiniteDifference`][] (ignored by the other two).
    - `shooting`: deprecated; pass `newton=PropagatedNewton()` instead.
      `"propagation"` solves the configuration with a [`PropagatedNewton`][] of
      `newton`'s `tol`, `max_backtracks` and `max_total_steps` (finite differences of
      the BVP still use `newton`); `"default"` changes nothing.

    **Returns:** a [`Jacobians`][].
    """
    method = _method(method, fd_step, fd_scheme, fd_batched)
    solver = _shooting_solver(newton, shooting)
    if q is None:
        q = model.default_actuation()
    q = jnp.asarray(q, dtype=jnp.result_type(float))
    if load is None:
        load = Load()
    if wrench_arc_lengths is not None:
        load = with_probe_loads(load, wrench_arc_lengths)
    if guess is None:
        guess = model.initial_guess(q, load)
    solved = _solve_stage(model, q, load, guess, integrator, solver)
    method, newton = method.prepared(newton, q.dtype)
    return _derivative_stage(model, q, load, solved, integrator, newton, method, along)


def _shooting_solver(newton, shooting) -> AbstractShootingSolver:
    """The strategy that solves the configuration, from `jacobians`' `newton` and its
    deprecated `shooting` string."""
    check_shooting_solver(newton)
    if shooting is None:
        return newton
    if shooting not in ("default", "propagation"):
        raise ValueError(f"shooting must be 'default' or 'propagation', got {shooting!r}")
    warnings.warn(
        "jacobians(shooting=...) is deprecated: pass newton=ctr_jax.PropagatedNewton() "
        "for Newton with B_u from derivative propagation",
        DeprecationWarning,
        stacklevel=3,
    )
    if shooting == "default":
        return newton
    return PropagatedNewton(tol=newton.tol, max_backtracks=newton.max_backtracks,
                            max_total_steps=newton.max_total_steps)


def _method(method, fd_step, fd_scheme, fd_batched) -> AbstractJacobianMethod:
    """A method object from `jacobians`' `method` argument."""
    if isinstance(method, AbstractJacobianMethod):
        if (fd_step, fd_scheme, fd_batched) != (None, "forward", True):
            raise ValueError(
                "fd_step, fd_scheme and fd_batched go with a method named by a string; "
                f"give them to {type(method).__name__}(step=, scheme=, batched=) instead"
            )
        return method
    if method not in METHOD_CLASSES:
        raise ValueError(f"method must be one of {METHODS} or a method object such as "
                         f"Propagation(), got {method!r}")
    cls = METHOD_CLASSES[method]
    if issubclass(cls, _FiniteDifference):
        return cls(step=fd_step, scheme=fd_scheme, batched=fd_batched)
    return cls()


def with_probe_loads(load: Load, arc_lengths) -> Load:
    """`load` with zero point wrenches added at `arc_lengths` (m), after its own point
    loads; their compliance columns come last in `point_spatial_compliance`."""
    s_new = jnp.atleast_1d(jnp.asarray(arc_lengths, dtype=jnp.result_type(float)))
    zeros = jnp.zeros((s_new.shape[0], 3), s_new.dtype)
    return Load(
        tip_force=load.tip_force,
        tip_moment=load.tip_moment,
        distributed_force=load.distributed_force,
        distributed_moment=load.distributed_moment,
        point_arc_lengths=jnp.concatenate([load.point_arc_lengths, s_new]),
        point_forces=jnp.concatenate([load.point_forces, zeros]),
        point_moments=jnp.concatenate([load.point_moments, zeros]),
    )


def work_conjugate_compliance(
    spatial_compliance: Float[Array, "6 6"], position: Float[Array, "3"]
) -> Float[Array, "6 6"]:
    """The compliance in work-conjugate coordinates: the change of the point's position
    and the spatial rotation, $[\\delta p;\\ \\omega] = [[I, -\\hat p], [0, I]]\\,
    (\\delta g\\, g^{-1})^\\vee$, per wrench $[F; L]$ (base frame, moment about $p$).

    Since $F \\cdot \\delta p + L \\cdot \\omega$ is the work of the wrench, this matrix
    is the inverse of a Hessian of the potential energy, hence symmetric, when the loads
    are conservative: dead forces (tip, point, distributed) and no applied moments at
    the configuration (a constant spatial moment does no conservative work under finite
    rotations). `tip_frame_compliance` is the same matrix in tip-frame components.
    """
    eye = jnp.eye(3, dtype=spatial_compliance.dtype)
    zero = jnp.zeros((3, 3), spatial_compliance.dtype)
    T = jnp.block([[eye, -hat(position)], [zero, eye]])
    return T @ spatial_compliance


def _plain(x):
    if x is None:
        return None
    a = np.asarray(x, dtype=float)
    out = a.tolist()

    def clean(v):
        if isinstance(v, list):
            return [clean(e) for e in v]
        return v if np.isfinite(v) else None

    return clean(out)


def jacobian_json(result: Jacobians, *, along: bool | None = None) -> dict:
    """A JSON-ready dict of a [`Jacobians`][] result (for `ctr-jax jacobian --json`).

    Keys: `method`, `converged`, `residual_norm`, `iterations`, `reason` (why the solve
    failed; "" when converged), `tip_position` (3),
    `tip_rotation` (3×3, row-major nested lists), `spatial_jacobian` (6×n_q),
    `spatial_compliance` (6×6), `body_jacobian`, `body_compliance`,
    `tip_frame_compliance`, `point_arc_lengths` and `point_spatial_compliance`,
    `point_body_compliance` (P×6×6); with `along` (default: whenever the result has
    them) also `along` = {`s`, `position`, `spatial_jacobian`, `spatial_compliance`,
    `body_jacobian`, `body_compliance`} per node. Twists are ordered [v; ω], wrenches
    [F; L] in the base frame, SI units; non-finite numbers (a failed solve) are `null`.

    **Arguments:**

    - `result`: what [`jacobians`][] returned (a single configuration, not a batch).
    - `along`: include the matrices along the robot; `None`: if present.

    **Returns:** a dict of plain Python values; `json.dumps` it.
    """
    out = {
        "method": result.method,
        "converged": bool(result.converged),
        "residual_norm": _plain(result.residual_norm),
        "iterations": int(result.iterations),
        "reason": "" if bool(result.converged) else (
            Result[result.result] or "a perturbed boundary-value problem did not converge"),
        "tip_position": _plain(result.tip_position),
        "tip_rotation": _plain(result.tip_rotation),
        "spatial_jacobian": _plain(result.spatial_jacobian),
        "spatial_compliance": _plain(result.spatial_compliance),
        "body_jacobian": _plain(result.body_jacobian),
        "body_compliance": _plain(result.body_compliance),
        "tip_frame_compliance": _plain(result.tip_frame_compliance),
        "point_arc_lengths": _plain(result.point_arc_lengths),
        "point_spatial_compliance": _plain(result.point_spatial_compliance),
        "point_body_compliance": _plain(result.point_body_compliance),
    }
    has_along = result.s is not None
    if along is None:
        along = has_along
    if along:
        if not has_along:
            raise ValueError("this result has no matrices along the robot (along=False)")
        out["along"] = {
            "s": _plain(result.s),
            "position": _plain(result.position),
            "spatial_jacobian": _plain(result.spatial_jacobian_along),
            "spatial_compliance": _plain(result.spatial_compliance_along),
            "body_jacobian": _plain(result.body_jacobian_along),
            "body_compliance": _plain(result.body_compliance_along),
        }
    return out


__all__ = [
    "METHODS",
    "AbstractJacobianMethod",
    "BVPFiniteDifference",
    "ForwardAutodiff",
    "IVPFiniteDifference",
    "Propagation",
    "Jacobians",
    "jacobian_json",
    "jacobians",
    "with_probe_loads",
    "work_conjugate_compliance",
]
