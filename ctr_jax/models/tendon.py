"""Tendon-driven continuum robots (dissertation, chapter 4).

An elastic backbone (a [`Rod`][]: straight or precurved, Kirchhoff or Cosserat, with
its own weight) actuated by frictionless tendons routed along general paths
$r_i(s)$ in its cross section (eq. 4.8) and tensioned at the base by $\\tau_i \\ge 0$.

Two models on the same robot description:

- `"coupled"`: the coupled Cosserat-rod and Cosserat-string model. The tendons load
  the backbone by the distributed force and moment of eq. 4.13 and by the termination
  force and moment of eq. 4.18–4.19 where each tendon ends. With shear and extension
  the strain rates come from eq. 4.16, without (Kirchhoff backbone) from eq. 4.17.
- `"point_moment"`: the classical approximation of section 4.2.8: a plain Cosserat rod
  (eq. 2.15) with only the termination moment of eq. 4.19 at each tendon end.

The state is the rod's, $y = [p, R, n, m]$ with the backbone's internal force and moment
in the global frame, so the proximal map, the unknowns $y_u = [n(0), m(0)]$ and the
point-load jumps (eq. 4.20) are those of the plain rod, and a robot with all tensions
zero *is* the rod. The coupled model's $\\dot v, \\dot u$ from eq. 4.16 / 4.17 give
$\\dot n = -f_e - f_t$ and $\\dot m = -\\dot p \\times n - l_e - l_t$ with $f_t, l_t$ of
eq. 4.15.
"""

from collections.abc import Sequence
from typing import ClassVar, Literal

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from .._core.problem import AbstractRobotModel, Segment
from .._load import Load
from .rod import Rod
from .tendon_routes import (
    AbstractRoute,
    HelicalRoute,
    PolynomialAngleRoute,
    StraightRoute,
    TabulatedRoute,
    _concrete,
)

TENDON_MODELS = ("coupled", "point_moment")
_E3 = (0.0, 0.0, 1.0)


_LEVI_CIVITA = np.zeros((3, 3, 3))
for _i, _j, _k in ((0, 1, 2), (1, 2, 0), (2, 0, 1)):
    _LEVI_CIVITA[_i, _j, _k], _LEVI_CIVITA[_i, _k, _j] = 1.0, -1.0


def _cross(a, b):
    """$a \\times b$ along the last axis (either argument may carry a leading batch
    axis). Written as contractions with the Levi-Civita symbol: a few dot products
    instead of dozens of slices keep the compiled graph small."""
    eps = jnp.asarray(_LEVI_CIVITA, dtype=jnp.result_type(a, b))
    return jnp.einsum("ijk,...j,...k->...i", eps, a, b)


def _hat(a):
    """$\\hat a$ with $\\hat a\\, b = a \\times b$."""
    eps = jnp.asarray(_LEVI_CIVITA, dtype=a.dtype)
    return jnp.einsum("ijk,j->ik", eps, a)


def _solve3(M, c):
    """$M^{-1} c$ for a 3×3 `M` by the adjugate: a few dozen flops and a small
    compiled graph (a pivoted LU is much larger, and it is traced many times)."""
    c0 = _cross(M[1], M[2])
    c1 = _cross(M[2], M[0])
    c2 = _cross(M[0], M[1])
    det = M[0] @ c0
    # Rows of M^{-1} are the columns of [c0 c1 c2] / det.
    return (c0 * c[0] + c1 * c[1] + c2 * c[2]) / det


def _inverse3(M):
    c0 = _cross(M[1], M[2])
    c1 = _cross(M[2], M[0])
    c2 = _cross(M[0], M[1])
    det = M[0] @ c0
    return jnp.stack([c0, c1, c2], axis=1) / det


class TendonRobot(AbstractRobotModel):
    """A tendon-driven continuum robot: a [`Rod`][] backbone and tendons.

    The actuation $q$ is the vector of tendon tensions $\\tau_i \\ge 0$ (N), one per
    tendon, in the order of `routes`.

    **Arguments:**

    - `backbone`: the elastic backbone, a [`Rod`][] (stiffness, length, reference
      shape, own weight, base pose, `shear_extension` choosing eq. 4.16 or 4.17).
    - `routes`: one [`AbstractRoute`][] per tendon ([`StraightRoute`][],
      [`HelicalRoute`][], [`PolynomialAngleRoute`][], [`TabulatedRoute`][]).
    - `ends`: arc length $\\ell_i$ where each tendon is attached (m), in
      $(0, \\ell]$; default: all at the tip. Tendons that end before the tip make a
      multi-section robot; their termination loads are jumps at $\\ell_i$ (eq. 4.20).
    - `tendon_model`: `"coupled"` (eq. 4.13–4.20) or `"point_moment"` (section 4.2.8).
    - `cross_section_radius`: largest admissible distance of a tendon from the
      centroid (m), e.g. the radius of the support disks; default: not checked.

    Routes that touch the centroid ($\\|r_i\\| = 0$, no moment arm) or leave the cross
    section are refused with a `ValueError`.

    Whether a tendon ends before the tip is structure (fixed at construction); the
    end positions themselves are data (differentiable).
    """

    backbone: Rod
    routes: tuple[AbstractRoute, ...]
    ends: Float[Array, " tendons"]
    cross_section_radius: Float[Array, ""] | None
    tendon_model: str = eqx.field(static=True)
    early: tuple[int, ...] = eqx.field(static=True)

    # Segments in one `lax.scan`: `jump` and `vector_field` only use traced
    # breakpoint data (never the segment index in Python).
    scan_segments: ClassVar[bool] = True

    def __init__(
        self,
        backbone: Rod,
        routes: Sequence[AbstractRoute],
        ends: ArrayLike | None = None,
        *,
        tendon_model: Literal["coupled", "point_moment"] = "coupled",
        cross_section_radius: float | None = None,
    ):
        if not isinstance(backbone, Rod):
            raise TypeError(f"backbone must be a Rod, got {type(backbone).__name__}")
        routes = tuple(routes)
        if len(routes) == 0:
            raise ValueError("a tendon robot needs at least one tendon route")
        for i, route in enumerate(routes):
            if not isinstance(route, AbstractRoute):
                raise TypeError(
                    f"routes[{i}] must be a tendon route (StraightRoute, HelicalRoute, "
                    f"PolynomialAngleRoute, TabulatedRoute), got {type(route).__name__}"
                )
        if tendon_model not in TENDON_MODELS:
            raise ValueError(
                f"tendon_model must be one of {', '.join(TENDON_MODELS)}, got "
                f"{tendon_model!r}"
            )
        length = backbone.length
        dtype = jnp.result_type(float)
        if ends is None:
            ends = jnp.full((len(routes),), length, dtype)
        ends = jnp.asarray(ends, dtype)
        if ends.shape != (len(routes),):
            raise ValueError(
                f"ends must have one entry per tendon ({len(routes)}), got shape "
                f"{ends.shape}"
            )
        ends_np, length_np = _concrete(ends), _concrete(length)
        if ends_np is None or length_np is None:
            raise ValueError("TendonRobot must be built from concrete tendon ends")
        length_f = float(length_np)
        early = []
        for i, end in enumerate(ends_np.tolist()):
            if not (0.0 < end <= length_f * (1 + 1e-12)):
                raise ValueError(
                    f"ends[{i}] = {end!r}: a tendon must end in (0, {length_f}] m "
                    "(the backbone length)"
                )
            if end < length_f * (1 - 1e-12):
                early.append(i)
        ends = jnp.minimum(ends, length)
        limit = None
        if cross_section_radius is not None:
            if not (cross_section_radius > 0):
                raise ValueError(
                    f"cross_section_radius = {cross_section_radius!r}: must be positive"
                )
            limit = jnp.asarray(cross_section_radius, dtype)
        for i, route in enumerate(routes):
            check_route(route, float(ends_np[i]), cross_section_radius, name=f"routes[{i}]")
        self.backbone = backbone
        self.routes = routes
        self.ends = ends
        self.cross_section_radius = limit
        self.tendon_model = tendon_model
        self.early = tuple(early)

    # --- structure -----------------------------------------------------------------------

    @property
    def num_tendons(self) -> int:
        return len(self.routes)

    @property
    def num_states(self) -> int:
        return 18

    @property
    def num_unknowns(self) -> int:
        return 6

    @property
    def num_actuators(self) -> int:
        return self.num_tendons

    def num_segments(self, load: Load) -> int:
        return self.backbone.num_segments(load) + len(self.early)

    def with_tendon_model(self, tendon_model: Literal["coupled", "point_moment"]):
        """The same robot under the other model (`"coupled"` or `"point_moment"`)."""
        if tendon_model not in TENDON_MODELS:
            raise ValueError(
                f"tendon_model must be one of {', '.join(TENDON_MODELS)}, got "
                f"{tendon_model!r}"
            )
        limit = self.cross_section_radius
        return TendonRobot(
            self.backbone,
            self.routes,
            self.ends,
            tendon_model=tendon_model,
            cross_section_radius=None if limit is None else float(limit),
        )

    # --- the problem ---------------------------------------------------------------------

    def _interior_candidates(self, load):
        rod = self.backbone
        section_ends = jnp.cumsum(rod.section_lengths)[:-1]
        early_ends = self.ends[jnp.asarray(self.early, dtype=int)]
        return jnp.concatenate([section_ends, load.point_arc_lengths, early_ends])

    def breakpoints(self, q, load):
        interior = jnp.sort(self._interior_candidates(load))
        zero = jnp.zeros((1,), self.backbone.length.dtype)
        return jnp.concatenate([zero, interior, self.backbone.length[None]])

    def initial_state(self, unknowns, q, load):
        return self.backbone.initial_state(unknowns, q, load)

    def _active_tensions(self, q, s_mid):
        """$\\tau_i$ where tendon $i$ is present at `s_mid`, zero beyond its end."""
        tau = []
        for i in range(self.num_tendons):
            if i in self.early:
                tau.append(jnp.where(s_mid < self.ends[i], q[i], 0.0))
            else:
                tau.append(q[i])
        return tau

    def _route_samples(self, s):
        """$r_i, \\dot r_i, \\ddot r_i$ of every tendon at `s`, each (tendons, 3)."""
        samples = [route(s) for route in self.routes]
        return tuple(jnp.stack([x[j] for x in samples]) for j in range(3))

    def vector_field(self, s, y, q, load, segment: Segment):
        if self.tendon_model == "point_moment":
            return self.backbone.vector_field(s, y, q, load, segment)
        rod = self.backbone
        R = y[3:12].reshape(3, 3)
        n, m = y[12:15], y[15:18]
        v, u = rod.strains(y, segment.midpoint)
        f_e = load.distributed_force + rod.weight_per_length
        l_e = load.distributed_moment
        tau = jnp.stack(self._active_tensions(q, segment.midpoint))
        r, dr, ddr = self._route_samples(s)  # (tendons, 3)
        # Eq. 4.14 in body coordinates, all tendons at once: the tangent t_i of the
        # tendon and k_i = τ_i / |ṗ_i|, so that A_i = k_i (I - t_i t_iᵀ) (eq. 4.15).
        pb = _cross(u[None, :], r) + dr + v[None, :]
        norm = jnp.sqrt(jnp.sum(pb * pb, axis=-1))
        t = pb / norm[:, None]
        k = tau / norm
        w = _cross(u[None, :], pb + dr) + ddr
        a_i = k[:, None] * (w - t * jnp.sum(t * w, axis=-1, keepdims=True))
        a = jnp.sum(a_i, axis=0)
        b = jnp.sum(_cross(r, a_i), axis=0)

        def tendon_G(x):
            """$G x$ and $H x$ for a body vector $x$ ($B = G^T$, $H$ symmetric)."""
            c_i = _cross(r, x[None, :])
            g_i = k[:, None] * (c_i - t * jnp.sum(t * c_i, axis=-1, keepdims=True))
            return -jnp.sum(g_i, axis=0), -jnp.sum(_cross(r, g_i), axis=0)

        eye = jnp.eye(3, dtype=y.dtype)
        rt = _cross(r, t)
        r2 = jnp.sum(r * r, axis=-1)
        H = (
            jnp.sum(k * r2) * eye
            - jnp.einsum("i,ij,ik->jk", k, r, r)
            - jnp.einsum("i,ij,ik->jk", k, rt, rt)
        )
        Rt_n, Rt_m = R.T @ n, R.T @ m
        # K_BT (u - u*) = R^T m and K_SE (v - v*) = R^T n; u*, v* are constant on a
        # segment, so their derivatives vanish.
        c = -_cross(u, Rt_m) - _cross(v, Rt_n) - R.T @ l_e - b
        K_bt = jnp.diag(rod.bending_torsion_stiffness)
        if rod.shear_extension:
            d = -_cross(u, Rt_n) - R.T @ f_e - a
            A = jnp.sum(k) * eye - jnp.einsum("i,ij,ik->jk", k, t, t)
            G = -_hat(jnp.sum(k[:, None] * r, axis=0)) - jnp.einsum(
                "i,ij,ik->jk", k, t, rt
            )
            B = G.T
            # Eq. 4.16 by block elimination of dv:
            # (K_BT + H - B P^-1 G) du = c - B P^-1 d,  dv = P^-1 (d - G du).
            P_inv = _inverse3(jnp.diag(rod.shear_extension_stiffness) + A)
            du = _solve3(K_bt + H - B @ P_inv @ G, c - B @ (P_inv @ d))
            dv = P_inv @ (d - G @ du)
            f_t = R @ (a + A @ dv + G @ du)
            l_t = R @ (b + B @ dv + H @ du)
        else:
            du = _solve3(K_bt + H, c)  # eq. 4.17
            G_du, H_du = tendon_G(du)
            f_t = R @ (a + G_du)
            l_t = R @ (b + H_du)
        dp = R @ v
        dR = R @ _hat(u)
        dn = -f_e - f_t
        dm = -_cross(dp, n) - l_e - l_t
        return jnp.concatenate([dp, dR.reshape(9), dn, dm])

    def termination_load(self, i: int, y, q):
        """Force and moment (global frame) that tendon `i` applies where it ends, from
        the state just before its end (eq. 4.18, 4.19):
        $F_i = -\\tau_i \\dot p_i / \\|\\dot p_i\\|$, $L_i = (R r_i) \\times F_i$."""
        rod = self.backbone
        s = self.ends[i]
        R = y[3:12].reshape(3, 3)
        # The precurvature look-up at a section end picks the section before it.
        v, u = rod.strains(y, s)
        r, dr, _ = self.routes[i](s)
        pb = _cross(u, r) + dr + v
        F = -q[i] * (R @ pb) / jnp.sqrt(pb @ pb)
        L = _cross(R @ r, F)
        return F, L

    def jump(self, k, s, y, q, load):
        """The transition at interior breakpoint `k` (eq. 4.18–4.20).

        Point loads and tendon terminations change $n$ and $m$ by eq. 4.20. In the
        coupled model a jump of the curvature (a point moment, a tendon ending, a
        precurvature step) or, with extension, of the strain also kinks every tendon
        that runs on: its tangent $\\dot p_i \\propto R(\\hat u r_i + \\dot r_i + v)$
        changes across $s$, and the kinked tendon presses on the backbone with
        $\\tau_i (t_i^+ - t_i^-)$. Eq. 4.20 leaves this out; here the state after the
        breakpoint is the one that keeps the wrench carried by the whole cross section,
        backbone and tendons, $n + \\sum_i \\tau_i t_i$ and
        $m + \\sum_i (R r_i) \\times \\tau_i t_i$, in balance with the point loads
        (solved by a few Newton steps from eq. 4.20), so global equilibrium holds
        exactly.
        """
        rod = self.backbone
        num_bounds = rod.section_lengths.shape[0] - 1
        num_points = load.num_point_loads
        which = jnp.argsort(self._interior_candidates(load))[k - 1]
        force = jnp.zeros(3, y.dtype)
        moment = jnp.zeros(3, y.dtype)
        if num_points:
            is_load = which - num_bounds == jnp.arange(num_points)
            force = jnp.sum(jnp.where(is_load[:, None], load.point_forces, 0.0), axis=0)
            moment = jnp.sum(
                jnp.where(is_load[:, None], load.point_moments, 0.0), axis=0
            )
        ends_here = {
            i: which == num_bounds + num_points + j for j, i in enumerate(self.early)
        }
        if self.tendon_model == "point_moment":
            for i, here in ends_here.items():
                _, L = self.termination_load(i, y, q)
                moment = moment + jnp.where(here, L, 0.0)
            # Eq. 4.20: n(σ+) = n(σ-) - F(σ), m(σ+) = m(σ-) - L(σ).
            return y.at[12:15].add(-force).at[15:18].add(-moment)

        section_ends = jnp.cumsum(rod.section_lengths)[:-1]
        u_star_before = rod.section_curvatures[jnp.sum(s > section_ends)]
        u_star_after = rod.section_curvatures[jnp.sum(s >= section_ends)]
        tau_before, tau_after = [], []
        for i in range(self.num_tendons):
            if i in ends_here:
                reaches = jnp.where(s <= self.ends[i], q[i], 0.0)
                tau_before.append(reaches)
                tau_after.append(jnp.where(ends_here[i], 0.0, reaches))
            else:
                tau_before.append(q[i])
                tau_after.append(q[i])
        tau_before, tau_after = jnp.stack(tau_before), jnp.stack(tau_after)
        routes = self._route_samples(s)
        total_before = self._section_wrench(y, tau_before, u_star_before, routes)
        target = total_before - jnp.concatenate([force, moment])
        # Start from eq. 4.20 with the termination loads of eq. 4.18–4.19.
        x = y[12:18] - jnp.concatenate([force, moment])
        for i, here in ends_here.items():
            F, L = self.termination_load(i, y, q)
            x = x - jnp.where(here, jnp.concatenate([F, L]), 0.0)

        def balance(x):
            after = y.at[12:18].set(x)
            return self._section_wrench(after, tau_after, u_star_after, routes) - target

        def newton(_, x):
            return x - jnp.linalg.solve(jax.jacfwd(balance)(x), balance(x))

        x = jax.lax.fori_loop(0, 4, newton, x)
        return y.at[12:18].set(x)

    def _section_wrench(self, y, tau, u_star, routes):
        """$[n + \\sum_i \\tau_i t_i;\\ m + \\sum_i (R r_i) \\times \\tau_i t_i]$: the
        wrench carried across a cross section by the backbone and the tendons together."""
        rod = self.backbone
        R = y[3:12].reshape(3, 3)
        n, m = y[12:15], y[15:18]
        u = (R.T @ m) / rod.bending_torsion_stiffness + u_star
        v = jnp.asarray(_E3, y.dtype)
        if rod.shear_extension:
            v = v + (R.T @ n) / rod.shear_extension_stiffness
        r, dr, _ = routes
        pb = _cross(u[None, :], r) + dr + v[None, :]
        pull = tau[:, None] * pb / jnp.sqrt(jnp.sum(pb * pb, axis=-1, keepdims=True))
        return jnp.concatenate(
            [n + R @ jnp.sum(pull, axis=0), m + R @ jnp.sum(_cross(r, pull), axis=0)]
        )

    def residual(self, y_end, q, load):
        force, moment = load.tip_force, load.tip_moment
        for i in range(self.num_tendons):
            if i in self.early:
                continue
            F, L = self.termination_load(i, y_end, q)
            if self.tendon_model == "coupled":
                force = force + F
            moment = moment + L
        return jnp.concatenate([y_end[12:15] - force, y_end[15:18] - moment])

    def residual_scale(self, q, load):
        return self.backbone.residual_scale(q, load)

    def pose(self, y):
        return self.backbone.pose(y)

    def initial_guess(self, q, load):
        """The base wrench $[n(0); m(0)]$ that holds the robot in its straight,
        undeformed reference configuration against the tendons and the loads: exact
        for straight tendons without external load, a good start otherwise."""
        rod = self.backbone
        p0, R0 = rod.base_position, rod.base_rotation
        L = rod.length
        axis = R0[:, 2]
        f = load.distributed_force + rod.weight_per_length
        force = load.tip_force + L * f + jnp.sum(load.point_forces, axis=0)
        moment = (
            load.tip_moment
            + _cross(L * axis, load.tip_force)
            + _cross(0.5 * L**2 * axis, f)
            + jnp.sum(load.point_moments, axis=0)
        )
        if load.num_point_loads:
            arms = load.point_arc_lengths[:, None] * axis[None, :]
            moment = moment + jnp.sum(jax.vmap(_cross)(arms, load.point_forces), axis=0)
        e3 = jnp.asarray(_E3, p0.dtype)
        for i, route in enumerate(self.routes):
            if self.tendon_model == "coupled":
                # The tendon crosses the base section carrying τ_i along its tangent.
                r, dr, _ = route(jnp.zeros((), p0.dtype))
                t = dr + e3
                t = t / jnp.sqrt(t @ t)
                force = force - q[i] * (R0 @ t)
                moment = moment - q[i] * (R0 @ _cross(r, t))
            else:
                r, dr, _ = route(self.ends[i])
                t = dr + e3
                t = t / jnp.sqrt(t @ t)
                moment = moment - q[i] * (R0 @ _cross(r, t))
        del p0
        return jnp.concatenate([force, moment])

    def homotopy(self, q, load, fraction, path=0):
        """Continuation in tension and load (and the backbone's own weight): the
        fraction-0 problem is the unloaded, untensioned straight robot."""
        del path
        scaled = load.scaled(fraction)
        weight = self.backbone.weight_per_length
        scaled = eqx.tree_at(
            lambda ld: ld.distributed_force,
            scaled,
            scaled.distributed_force - (1.0 - fraction) * weight,
        )
        return q * fraction, scaled

    # --- actuation --------------------------------------------------------------------

    def check_actuation(self, q) -> None:
        """Raise `ValueError` unless `q` holds one finite, non-negative tension per
        tendon (N)."""
        arr = np.asarray(q, dtype=float)
        if arr.shape != (self.num_tendons,):
            raise ValueError(
                f"tension must have one value per tendon ({self.num_tendons}), got "
                f"{arr.reshape(-1).tolist()}"
            )
        for i, t in enumerate(arr.tolist()):
            if not np.isfinite(t):
                raise ValueError(f"tension[{i}] = {t!r}: must be finite")
            if t < 0:
                raise ValueError(
                    f"tension[{i}] = {t!r} N: tendons can only pull (tension must be "
                    ">= 0)"
                )

    def actuation_from_options(self, *, alpha=None, beta=None, tension=None):
        for name, value in (("alpha", alpha), ("beta", beta)):
            if value is not None:
                raise ValueError(f"--{name}: a tendon robot has no such actuation")
        if tension is None:
            return self.default_actuation()
        values = [float(t) for t in tension]
        if len(values) != self.num_tendons:
            raise ValueError(
                f"--tension: this robot has {self.num_tendons} tendons, got "
                f"{len(values)} values {values}"
            )
        self.check_actuation(values)
        return jnp.asarray(values, dtype=jnp.result_type(float))

    # --- outputs ----------------------------------------------------------------------

    def internal_wrench(self, states):
        """Backbone internal force $n$ and moment $m$ (global frame) at the nodes."""
        return self.backbone.internal_wrench(states)

    def tendon_paths(self, solution) -> Float[Array, "tendons nodes 3"]:
        """Tendon positions $p_i = p + R r_i$ (eq. 4.9) at the solution's nodes, NaN
        beyond each tendon's end."""
        s = solution.s
        rs = jnp.stack([jax.vmap(lambda t, rt=rt: rt(t)[0])(s) for rt in self.routes])
        paths = solution.position[None] + jnp.einsum(
            "nij,tnj->tni", solution.rotation, rs
        )
        beyond = s[None, :] > self.ends[:, None] * (1 + 1e-12)
        return jnp.where(beyond[..., None], jnp.nan, paths)

    def plot_layers(self, solution):
        layers = [("backbone", solution.position)]
        paths = np.asarray(self.tendon_paths(solution))
        for i, path in enumerate(paths):
            keep = np.all(np.isfinite(path), axis=1)
            layers.append((f"tendon {i + 1}", path[keep]))
        return layers

    def describe(self) -> dict:
        return {
            "type": "TendonRobot",
            "tendon_model": self.tendon_model,
            "shear_extension": bool(self.backbone.shear_extension),
            "tendons": [
                {**route.describe(), "end": float(end)}
                for route, end in zip(self.routes, np.asarray(self.ends))
            ],
        }


def check_route(
    route: AbstractRoute, end: float, cross_section_radius=None, *, name="route"
):
    """Refuse a route that touches the backbone centroid (no moment arm) or leaves the
    cross section on $[0, \\text{end}]$. Raises `ValueError` naming the route and value."""
    lo, hi = route.radius_range(end)
    if not (lo > 0.0):
        raise ValueError(
            f"{name}: {type(route).__name__} comes to distance {lo!r} m from the "
            "backbone centroid: a tendon needs a positive moment arm (radius > 0)"
        )
    if cross_section_radius is not None and hi > cross_section_radius * (1 + 1e-12):
        raise ValueError(
            f"{name}: {type(route).__name__} reaches distance {hi!r} m from the "
            f"centroid, outside cross_section_radius = {cross_section_radius!r} m"
        )


# --- robot files ----------------------------------------------------------------------


def from_toml(data, source: str) -> TendonRobot:
    """`type = "tendon"`: a `[backbone]` table (the keys of `[rod]`), `[[tendons]]`
    tables, `cross_section_radius` (m), optional `tendon_model` (`"coupled"`, default,
    or `"point_moment"`) and an optional `[base]` table.

    Tendon keys: `route` = `"straight"` (`offset = [x, y]`), `"helical"` (`radius`,
    `turns_per_length`, `phase` = 0), `"polynomial_angle"` (`radius`, `coefficients`:
    angle(s) = c0 + c1 s + …), `"tabulated"` (`arc_lengths`, `x`, `y`: samples of a
    natural cubic spline); and `end` (m, default the backbone length).
    """
    from .. import io
    from .._schema import Key, RobotFileError, check_table, positive

    io.check_top_level(
        data,
        ("backbone", "tendons", "cross_section_radius", "tendon_model", "base"),
        source,
    )
    top = check_table(
        {k: v for k, v in data.items() if k in ("cross_section_radius", "tendon_model")},
        {
            "cross_section_radius": Key("number", required=True, check=positive),
            "tendon_model": Key("string", default="coupled", choices=TENDON_MODELS),
        },
        table="",
        source=source,
    )
    if "backbone" not in data:
        raise RobotFileError(f"{source}: [backbone]: missing required table")
    rod = io.rod_table(data["backbone"], "backbone", source)
    if "tendons" not in data:
        raise RobotFileError(f"{source}: [[tendons]]: missing required tables")
    tables = check_table(
        {"tendons": data["tendons"]}, {"tendons": Key("tables", required=True)},
        table="", source=source,
    )["tendons"]
    if not tables:
        raise RobotFileError(f"{source}: [[tendons]]: at least one tendon is needed")
    position, rotation = io.base_pose_from_toml(data, source)
    backbone = io.rod_from_table(rod, position, rotation)
    limit = top["cross_section_radius"]
    routes, ends = [], []
    for i, table in enumerate(tables):
        where = f"tendons[{i}]"
        route, end = _tendon_from_table(table, where, source, rod["length"])
        try:
            check_route(route, end, limit, name=f"[{where}] route = {table['route']!r}")
        except ValueError as e:
            raise RobotFileError(f"{source}: {e}") from None
        routes.append(route)
        ends.append(end)
    return TendonRobot(
        backbone,
        routes,
        ends,
        tendon_model=top["tendon_model"],
        cross_section_radius=limit,
    )


_ROUTE_KEYS = {
    "straight": ("offset",),
    "helical": ("radius", "turns_per_length", "phase"),
    "polynomial_angle": ("radius", "coefficients"),
    "tabulated": ("arc_lengths", "x", "y"),
}


def _tendon_from_table(table, where, source, length):
    from .._schema import Key, RobotFileError, check_table, positive

    def nonempty(x):
        return None if len(x) > 0 else "must not be empty"

    spec = {
        "route": Key("string", required=True, choices=tuple(_ROUTE_KEYS)),
        "end": Key("number", default=length, check=positive),
        "offset": Key(
            "vector", check=lambda x: None if len(x) == 2 else "must be [x, y] (2 entries)"
        ),
        "radius": Key("number", check=positive),
        "turns_per_length": Key("number"),
        "phase": Key("number", default=0.0),
        "coefficients": Key("vector", check=nonempty),
        "arc_lengths": Key("vector", check=nonempty),
        "x": Key("vector", check=nonempty),
        "y": Key("vector", check=nonempty),
    }
    t = check_table(table, spec, table=where, source=source)
    kind = t["route"]
    allowed = set(_ROUTE_KEYS[kind]) | {"route", "end"}
    for key in table:
        if key not in allowed:
            raise RobotFileError(
                f"{source}: [{where}] {key}: not a key of route = {kind!r} "
                f"(its keys: {', '.join(sorted(allowed))})"
            )
    for key in _ROUTE_KEYS[kind]:
        if t[key] is None:
            raise RobotFileError(
                f"{source}: [{where}] {key}: missing, required by route = {kind!r}"
            )
    end = t["end"]
    if end > length * (1 + 1e-12):
        raise RobotFileError(
            f"{source}: [{where}] end = {end!r}: beyond the backbone length {length} m"
        )
    if kind == "straight":
        route = StraightRoute(t["offset"])
    elif kind == "helical":
        route = HelicalRoute(t["radius"], t["turns_per_length"], t["phase"])
    elif kind == "polynomial_angle":
        route = PolynomialAngleRoute(t["radius"], t["coefficients"])
    else:
        s, x, y = t["arc_lengths"], t["x"], t["y"]
        if not (len(s) == len(x) == len(y)):
            raise RobotFileError(
                f"{source}: [{where}]: arc_lengths, x and y must have the same length, "
                f"got {len(s)}, {len(x)}, {len(y)}"
            )
        if len(s) < 2 or not all(b > a for a, b in zip(s, s[1:])):
            raise RobotFileError(
                f"{source}: [{where}] arc_lengths = {s!r}: need at least two strictly "
                "increasing samples"
            )
        if s[0] > 0.0 or s[-1] < end * (1 - 1e-12):
            raise RobotFileError(
                f"{source}: [{where}] arc_lengths = {s!r}: samples must cover "
                f"[0, end = {end}] m"
            )
        route = TabulatedRoute(s, np.stack([x, y], axis=1))
    return route, end


__all__ = [
    "AbstractRoute",
    "HelicalRoute",
    "PolynomialAngleRoute",
    "StraightRoute",
    "TabulatedRoute",
    "TendonRobot",
    "check_route",
    "from_toml",
]
