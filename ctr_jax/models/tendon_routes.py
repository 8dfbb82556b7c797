"""Tendon routes: where a tendon crosses the backbone's cross section (eq. 4.8).

A route gives $r_i(s) = [x_i(s), y_i(s), 0]^T$ in the attached backbone frame together
with $\\dot r_i$ and $\\ddot r_i$, which the coupled model needs in eq. 4.14.
"""

import abc

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from .._core.actuation import concrete as _concrete
from .._custom_types import Vec3


def _as_float(x) -> Array:
    return jnp.asarray(x, dtype=jnp.result_type(float))


def _planar(x, y):
    zero = jnp.zeros_like(x)
    return jnp.stack([x, y, zero])


def _angle_samples(rho, d1, d2, c, sn):
    """$(x, y, \\dot x, \\dot y, \\ddot x, \\ddot y)$ of $r = \\rho [\\cos\\theta,
    \\sin\\theta]$ from $\\theta'$ (`d1`), $\\theta''$ (`d2`, `None` where it is zero)
    and $\\cos\\theta$, $\\sin\\theta$ (`c`, `sn`): the formulas of every route at a
    fixed radius (helical, polynomial angle), for one route or a stacked group."""
    if d2 is None:
        ddx, ddy = -rho * d1**2 * c, -rho * d1**2 * sn
    else:
        ddx, ddy = -rho * (d2 * sn + d1**2 * c), rho * (d2 * c - d1**2 * sn)
    return rho * c, rho * sn, -rho * d1 * sn, rho * d1 * c, ddx, ddy


class AbstractRoute(eqx.Module):
    """The path of one tendon in the backbone's cross section.

    Subclasses implement `__call__(s) -> (r, dr, ddr)`, each a 3-vector in the
    attached frame with zero $z$ entry, and `radius_range(end)`, the smallest and
    largest distance $\\|r(s)\\|$ from the backbone centroid on $[0, \\text{end}]$
    (used to refuse routes through the centroid or outside the cross section).
    """

    @abc.abstractmethod
    def __call__(self, s) -> tuple[Vec3, Vec3, Vec3]:
        """$r(s)$, $\\dot r(s)$ and $\\ddot r(s)$ (m, dimensionless, 1/m)."""

    @abc.abstractmethod
    def radius_range(self, end: float) -> tuple[float, float]:
        """(min, max) of $\\|r(s)\\|$ over $s \\in [0, \\text{end}]$ (concrete values)."""

    def describe(self) -> dict:
        """A JSON-ready summary: the route kind (as in robot files) and its parameters."""
        out = {"route": self.kind}
        for name, value in vars(self).items():
            if name != "second_derivatives":
                out[name] = np.asarray(value).tolist()
        return out

    @property
    @abc.abstractmethod
    def kind(self) -> str:
        """The route's name in robot files."""

    def _samples(self, s):
        """$(x, y, \\dot x, \\dot y, \\ddot x, \\ddot y)$ at `s`: the planar entries of
        `__call__` (the $z$ entries are zero). Built-in routes compute them directly;
        they are what [`route_samples`][] evaluates, vectorised over routes of a kind."""
        r, dr, ddr = self(s)
        return r[0], r[1], dr[0], dr[1], ddr[0], ddr[1]

    @classmethod
    def _stack_group(cls, routes):
        """One route of this kind whose array fields carry a leading axis over
        `routes` (all of this kind, with fields of equal shapes: see `_group_key`)."""
        return jax.tree.map(lambda *xs: jnp.stack(xs), *routes)

    def _group_key(self):
        """Routes with the same key are evaluated together, by one `jax.vmap`."""
        return (type(self),) + tuple(
            jnp.shape(x) for x in jax.tree.leaves(self)
        )


class StraightRoute(AbstractRoute):
    """A tendon parallel to the backbone at a fixed offset, $r = [x, y, 0]$ (Table
    4.1, tendons 1–4).

    **Arguments:**

    - `offset`: $[x, y]$ in the backbone frame (m).
    """

    offset: Float[Array, "2"]

    @property
    def kind(self) -> str:
        return "straight"

    def __init__(self, offset: ArrayLike):
        offset = _as_float(offset)
        if offset.shape != (2,):
            raise ValueError(f"offset must be [x, y], got shape {offset.shape}")
        self.offset = offset

    def __call__(self, s):
        r = _planar(self.offset[0], self.offset[1])
        zero = jnp.zeros(3, r.dtype)
        return r, zero, zero

    def _samples(self, s):
        zero = jnp.zeros_like(self.offset[0])
        return self.offset[0], self.offset[1], zero, zero, zero, zero

    def radius_range(self, end):
        radius = float(np.hypot(*np.asarray(self.offset)))
        return radius, radius


class HelicalRoute(AbstractRoute):
    """A helix around the backbone: $r = \\rho [\\cos\\theta, \\sin\\theta, 0]$ with
    $\\theta = 2\\pi k s + \\varphi$ (Table 4.1, tendon 5 with $k = 1/\\ell$).

    Positive `turns_per_length` winds counter-clockwise seen from the base looking
    along $+z$: a right-handed helix.

    **Arguments:**

    - `radius`: $\\rho$ (m).
    - `turns_per_length`: $k$ (turns per metre, 1/m); negative for a left-handed helix.
    - `phase`: $\\varphi$ (rad), the angle at $s = 0$ from the local $x$ axis.
    """

    radius: Float[Array, ""]
    turns_per_length: Float[Array, ""]
    phase: Float[Array, ""]

    @property
    def kind(self) -> str:
        return "helical"

    def __init__(self, radius, turns_per_length, phase=0.0):
        self.radius = _as_float(radius)
        self.turns_per_length = _as_float(turns_per_length)
        self.phase = _as_float(phase)

    def __call__(self, s):
        x, y, dx, dy, ddx, ddy = self._samples(s)
        return _planar(x, y), _planar(dx, dy), _planar(ddx, ddy)

    def _samples(self, s):
        rate = 2.0 * jnp.pi * self.turns_per_length
        theta = rate * s + self.phase
        return _angle_samples(self.radius, rate, None, jnp.cos(theta), jnp.sin(theta))

    def radius_range(self, end):
        radius = abs(float(self.radius))
        return radius, radius


class PolynomialAngleRoute(AbstractRoute):
    """A tendon at a fixed radius whose angle is a polynomial in $s$ (eq. 4.28):
    $r = \\rho [\\cos\\theta(s), \\sin\\theta(s), 0]$,
    $\\theta(s) = c_0 + c_1 s + c_2 s^2 + \\dots$ ($s$ in m, $\\theta$ in rad).

    **Arguments:**

    - `radius`: $\\rho$ (m).
    - `coefficients`: $[c_0, c_1, \\dots]$, lowest order first.
    """

    radius: Float[Array, ""]
    coefficients: Float[Array, " degree+1"]

    @property
    def kind(self) -> str:
        return "polynomial_angle"

    def __init__(self, radius, coefficients):
        self.radius = _as_float(radius)
        coefficients = _as_float(coefficients)
        if coefficients.ndim != 1 or coefficients.shape[0] == 0:
            raise ValueError(
                f"coefficients must be a non-empty list, got shape {coefficients.shape}"
            )
        self.coefficients = coefficients

    def _angle(self, s):
        # Horner's scheme for theta, theta', theta''.
        c = self.coefficients
        theta = jnp.zeros_like(s) + c[-1]
        d1 = jnp.zeros_like(theta)
        d2 = jnp.zeros_like(theta)
        for k in range(c.shape[0] - 2, -1, -1):
            d2 = d2 * s + 2.0 * d1
            d1 = d1 * s + theta
            theta = theta * s + c[k]
        return theta, d1, d2

    def __call__(self, s):
        x, y, dx, dy, ddx, ddy = self._samples(s)
        return _planar(x, y), _planar(dx, dy), _planar(ddx, ddy)

    def _samples(self, s):
        theta, d1, d2 = self._angle(s)
        return _angle_samples(self.radius, d1, d2, jnp.cos(theta), jnp.sin(theta))

    def _group_key(self):
        # Any degree: the group pads its coefficients with leading zeros of the
        # highest orders, which leaves Horner's scheme exact (0 * s + 0 = 0).
        return (type(self),)

    @classmethod
    def _stack_group(cls, routes):
        degree = max(rt.coefficients.shape[0] for rt in routes)
        padded = [
            eqx.tree_at(
                lambda rt: rt.coefficients,
                rt,
                jnp.pad(rt.coefficients, (0, degree - rt.coefficients.shape[0])),
            )
            for rt in routes
        ]
        return super()._stack_group(padded)

    def radius_range(self, end):
        radius = abs(float(self.radius))
        return radius, radius


class TabulatedRoute(AbstractRoute):
    """A route through sampled points $(s_j, x_j, y_j)$, interpolated by a natural cubic
    spline in each coordinate (continuous $r$, $\\dot r$ and $\\ddot r$; analytic
    derivatives). Beyond the samples the end cubics are extended.

    **Arguments:**

    - `arc_lengths`: $s_j$, strictly increasing, at least two (m). They should cover
      $[0, \\text{end}]$ of the tendon.
    - `offsets`: $[x_j, y_j]$, shape (samples, 2) (m).

    The spline's second derivatives are computed here with `jax.numpy`, so a route
    built inside a traced function is differentiable with respect to its samples.
    """

    arc_lengths: Float[Array, " samples"]
    offsets: Float[Array, "samples 2"]
    second_derivatives: Float[Array, "samples 2"]

    @property
    def kind(self) -> str:
        return "tabulated"

    def __init__(self, arc_lengths: ArrayLike, offsets: ArrayLike):
        s = _as_float(arc_lengths)
        xy = _as_float(offsets)
        if s.ndim != 1 or s.shape[0] < 2:
            raise ValueError(
                f"arc_lengths must list at least two samples, got shape {s.shape}"
            )
        if xy.shape != (s.shape[0], 2):
            raise ValueError(
                f"offsets must have shape ({s.shape[0]}, 2) to match arc_lengths, "
                f"got {xy.shape}"
            )
        s_np = _concrete(s)
        if s_np is not None and not np.all(np.diff(s_np) > 0):
            raise ValueError(
                f"arc_lengths must be strictly increasing, got {s_np.tolist()}"
            )
        self.arc_lengths = s
        self.offsets = xy
        self.second_derivatives = _natural_spline_moments(s, xy)

    def __call__(self, s):
        x, y, M = self.arc_lengths, self.offsets, self.second_derivatives
        i = jnp.clip(jnp.searchsorted(x, s, side="right") - 1, 0, x.shape[0] - 2)
        h = x[i + 1] - x[i]
        a = (x[i + 1] - s) / h
        b = (s - x[i]) / h
        y0, y1, m0, m1 = y[i], y[i + 1], M[i], M[i + 1]
        val = a * y0 + b * y1 + ((a**3 - a) * m0 + (b**3 - b) * m1) * h**2 / 6.0
        d1 = (y1 - y0) / h - (3.0 * a**2 - 1.0) * h * m0 / 6.0 + (
            3.0 * b**2 - 1.0
        ) * h * m1 / 6.0
        d2 = a * m0 + b * m1
        return _planar(val[0], val[1]), _planar(d1[0], d1[1]), _planar(d2[0], d2[1])

    def radius_range(self, end):
        grid = np.linspace(0.0, float(end), 1025)
        samples = np.asarray(self.arc_lengths)
        grid = np.concatenate([grid, samples[(samples >= 0) & (samples <= end)]])
        r = np.asarray(jax.vmap(lambda t: self(t)[0])(jnp.asarray(grid)))
        radius = np.hypot(r[:, 0], r[:, 1])
        return float(radius.min()), float(radius.max())


def tendon_tangent(u, v, rx, ry, dx, dy):
    """$\\hat u r_i + \\dot r_i + v$: the derivative of tendon $i$'s path in the body
    frame (eq. 4.8, $\\dot p_i = R(\\hat u r_i + \\dot r_i + v)$), as its three
    components.

    `u` and `v` are sequences of three components that broadcast against the route
    samples `rx, ry, dx, dy` (the planar entries of $r_i$ and $\\dot r_i$, as from
    [`route_samples`][]); `v = None` stands for $v = e_3$ (no shear or extension)."""
    x = dx - u[2] * ry
    y = dy + u[2] * rx
    z = u[0] * ry - u[1] * rx
    if v is None:
        return x, y, z + 1.0
    return x + v[0], y + v[1], z + v[2]


def route_samples(routes, s) -> Float[Array, "6 routes"]:
    """$[x, y, \\dot x, \\dot y, \\ddot x, \\ddot y]$ of every route of `routes` at
    `s` (a scalar, or one arc length per route), shape (6, routes): the planar entries
    of $r_i, \\dot r_i, \\ddot r_i$ (their $z$ entries are zero).

    Routes of one kind (and of equal parameter shapes) are evaluated together by one
    `jax.vmap` over their stacked parameters, so the traced program holds one
    evaluation per kind rather than one per tendon."""
    s = jnp.asarray(s)
    groups: dict = {}
    for i, route in enumerate(routes):
        groups.setdefault(route._group_key(), []).append(i)
    blocks, order = [], []
    for indices in groups.values():
        members = [routes[i] for i in indices]
        stacked = type(members[0])._stack_group(members)
        if s.ndim == 0:
            at = s
            axes = (0, None)
        else:
            at = s[np.asarray(indices)] if len(indices) < len(routes) else s
            axes = (0, 0)
        blocks.append(
            jax.vmap(lambda rt, t: jnp.stack(rt._samples(t)), in_axes=axes, out_axes=1)(
                stacked, at
            )
        )
        order.extend(indices)
    out = blocks[0] if len(blocks) == 1 else jnp.concatenate(blocks, axis=1)
    if order != sorted(order):
        out = out[:, np.argsort(np.asarray(order))]
    return out


def _natural_spline_moments(s, values):
    """Second derivatives $M_j$ of the natural cubic spline through `values` at `s`."""
    n = s.shape[0]
    if n == 2:
        return jnp.zeros_like(values)
    h = jnp.diff(s)
    slopes = jnp.diff(values, axis=0) / h[:, None]
    rhs = 6.0 * (slopes[1:] - slopes[:-1])  # (n-2, 2)
    main = 2.0 * (h[:-1] + h[1:])
    off = h[1:-1]
    A = jnp.diag(main) + jnp.diag(off, 1) + jnp.diag(off, -1)
    inner = jnp.linalg.solve(A, rhs)
    zero = jnp.zeros((1, values.shape[1]), values.dtype)
    return jnp.concatenate([zero, inner, zero], axis=0)
