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
from typing import ClassVar, Literal, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from .._core.actuation import ActuationSpec, ActuatorGroup
from .._core.actuation import concrete as _concrete
from .._core.problem import AbstractRobotModel, Segment
from .._core.state import StateLayout
from .._load import Load
from ..lie import times_hat_rows
from .rod import ROD_STATE, Rod
from .tendon_routes import (
    AbstractRoute,
    HelicalRoute,
    PolynomialAngleRoute,
    StraightRoute,
    TabulatedRoute,
    _angle_samples,
    route_samples,
    tendon_tangent,
)

TENDON_MODELS = ("coupled", "point_moment")
_E3 = (0.0, 0.0, 1.0)


# --- small vector algebra, written out --------------------------------------------------
#
# The vector field runs 4 times per RK4 step, in every Newton iteration, and XLA compiles
# every copy of it, so its size sets the compile time. On CPU a contraction (einsum with
# the Levi-Civita symbol, a 3x3 matmul) becomes a dot kernel of its own, batched and slow
# under `jax.vmap`, with transposes around it; written out as elementwise arithmetic on
# 3-vector arrays (and arrays over tendons) it fuses with its neighbours. Sums over the
# tendons stay reductions (`jnp.sum`): they mark where XLA materialises the tendon sums,
# instead of copying their whole computation into every consumer.


def _cross(a, b):
    """$a \\times b$ of two 3-vector arrays."""
    return jnp.stack(
        [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
    )


def _mv(M, x):
    """$M x$ for a 3×3 `M`, written out (no dot kernel)."""
    return M[:, 0] * x[0] + M[:, 1] * x[1] + M[:, 2] * x[2]


def _mm(A, B):
    """$A B$ for a 3×3 `A`, written out."""
    return A[:, 0:1] * B[0:1] + A[:, 1:2] * B[1:2] + A[:, 2:3] * B[2:3]


def _hat(a):
    zero = jnp.zeros_like(a[0])
    return jnp.stack(
        [
            jnp.stack([zero, -a[2], a[1]]),
            jnp.stack([a[2], zero, -a[0]]),
            jnp.stack([-a[1], a[0], zero]),
        ]
    )


def _solve3(M, c):
    """$M^{-1} c$ for a 3×3 `M` by the adjugate."""
    adj = jnp.stack([_cross(M[1], M[2]), _cross(M[2], M[0]), _cross(M[0], M[1])])
    det = jnp.sum(M[0] * adj[0])
    # Rows of M^{-1} are the columns of adj / det.
    return _mv(adj.T, c) / det


def _inverse3(M):
    adj = jnp.stack([_cross(M[1], M[2]), _cross(M[2], M[0]), _cross(M[0], M[1])])
    det = jnp.sum(M[0] * adj[0])
    return adj.T / det


_LEVI_CIVITA = np.zeros((3, 3, 3))
for _i, _j, _k in ((0, 1, 2), (1, 2, 0), (2, 0, 1)):
    _LEVI_CIVITA[_i, _j, _k], _LEVI_CIVITA[_i, _k, _j] = 1.0, -1.0


def _cross_lc(a, b):
    """$a \\times b$ along the last axis (either argument may carry a leading batch
    axis), as a contraction with the Levi-Civita symbol."""
    eps = jnp.asarray(_LEVI_CIVITA, dtype=jnp.result_type(a, b))
    return jnp.einsum("ijk,...j,...k->...i", eps, a, b)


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
        if tendon_model not in TENDON_MODELS:
            raise ValueError(
                f"tendon_model must be one of {', '.join(TENDON_MODELS)}, got "
                f"{tendon_model!r}"
            )
        limit = None
        if cross_section_radius is not None:
            if not (cross_section_radius > 0):
                raise ValueError(
                    f"cross_section_radius = {cross_section_radius!r}: must be positive"
                )
            limit = jnp.asarray(cross_section_radius, jnp.result_type(float))
        routes, ends, early = tendon_layout(
            routes, ends, backbone.length, cross_section_radius, owner="TendonRobot",
            carrier="a tendon robot", span=("in ", " (the backbone length)"))
        self.backbone = backbone
        self.routes = routes
        self.ends = ends
        self.cross_section_radius = limit
        self.tendon_model = tendon_model
        self.early = early

    # --- structure -----------------------------------------------------------------------

    @property
    def num_tendons(self) -> int:
        return len(self.routes)

    @property
    def num_states(self) -> int:
        return ROD_STATE.size

    @property
    def state_layout(self) -> StateLayout:
        """The backbone's, [`ROD_STATE`][]: $y = [p, R, n, m]$."""
        return ROD_STATE

    @property
    def num_unknowns(self) -> int:
        return 6

    @property
    def num_actuators(self) -> int:
        return self.num_tendons

    def default_integrator(self):
        """8 steps per segment of diffrax's 8th-order Dormand–Prince method (fixed
        steps): ≤ 1 µm max tip error on the 4.4.1 prototype with random tensions up to
        5 N on all six tendons (0.03 µm on the samples of `benchmarks/throughput.py`),
        where 16 RK4 steps were 50–450 µm off and RK4 needs more than 64 steps
        (`benchmarks/accuracy.py`). It also compiles in a third of RK4's time (the
        stages run in a loop, traced once)."""
        import diffrax

        from .._core.integrate import FixedStep

        return FixedStep(solver=diffrax.Dopri8(), steps_per_segment=8)

    def check_structure(self) -> None:
        check_early_tendons(self.ends, self.backbone.length, self.early, owner="TendonRobot")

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

    def transitions(self, q):
        """The backbone's section boundaries, then the ends of the tendons that end
        before the tip (in `early` order)."""
        early_ends = self.ends[jnp.asarray(self.early, dtype=int)]
        return jnp.concatenate([self.backbone.transitions(q), early_ends])

    def arc_length(self, q):
        del q
        return self.backbone.length

    def initial_state(self, unknowns, q, load):
        return self.backbone.initial_state(unknowns, q, load)

    def _early_mask(self):
        """Static: which tendons end before the tip."""
        return np.isin(np.arange(self.num_tendons), np.asarray(self.early, dtype=int))

    def _active_tensions(self, q, s_mid):
        """$\\tau_i$ where tendon $i$ is present at `s_mid`, zero beyond its end."""
        if not self.early:
            return q
        return jnp.where(self._early_mask() & ~(s_mid < self.ends), 0.0, q)

    def vector_field(self, s, y, q, load, segment: Segment):
        rod = self.backbone
        R = ROD_STATE.get(y, "R", shape=(3, 3))
        n, m = ROD_STATE.get(y, "n"), ROD_STATE.get(y, "m")
        R_t = R.T
        Rt_n, Rt_m = _mv(R_t, n), _mv(R_t, m)
        u = Rt_m / rod.bending_torsion_stiffness + rod._precurvature(segment.midpoint)
        if rod.shear_extension:
            v = Rt_n / rod.shear_extension_stiffness + jnp.asarray(_E3, y.dtype)
            dp = _mv(R, v)
        else:
            v = jnp.asarray(_E3, y.dtype)
            dp = R[:, 2]
        f_e = load.distributed_force + rod.weight_per_length
        l_e = load.distributed_moment
        dR = _mm(R, _hat(u))
        dn = -f_e
        dm = -_cross(dp, n) - l_e
        if self.tendon_model == "coupled":
            f_t, l_t = self._tendon_loads(s, y, R, Rt_n, Rt_m, v, u, f_e, l_e, q, segment)
            dn = dn - f_t
            dm = dm - l_t
        return ROD_STATE.pack(p=dp, R=dR.reshape(9), n=dn, m=dm)

    def _tendon_loads(self, s, y, R, Rt_n, Rt_m, v, u, f_e, l_e, q, segment):
        """$f_t$, $l_t$ of eq. 4.15 (global frame), with $\\dot u$, $\\dot v$ from eq.
        4.16 (shear and extension) or 4.17 (Kirchhoff)."""
        rod = self.backbone
        tau = self._active_tensions(q, segment.midpoint)
        X = route_samples(self.routes, s)  # (6, tendons)
        rx, ry, dx, dy, ddx, ddy = X
        zero = jnp.zeros_like(rx)
        u0, u1, u2 = u[0], u[1], u[2]
        # Eq. 4.14 in body coordinates, all tendons at once (rows: x, y, z entries;
        # the routes' z entries are zero): the tangent t_i of the tendon and
        # k_i = τ_i / |ṗ_i|, so that A_i = k_i (I - t_i t_iᵀ) (eq. 4.15).
        pb = jnp.stack(tendon_tangent(u, v, rx, ry, dx, dy))
        norm = jnp.sqrt(jnp.sum(pb * pb, axis=0, keepdims=True))
        t = pb / norm
        k = tau[None, :] / norm  # (1, tendons)
        e = pb + jnp.stack([dx, dy, zero])
        w = jnp.stack(
            [u1 * e[2] - u2 * e[1] + ddx, u2 * e[0] - u0 * e[2] + ddy, u0 * e[1] - u1 * e[0]]
        )
        a_i = k * (w - t * jnp.sum(t * w, axis=0, keepdims=True))

        def r_cross(x):
            """$r_i \\times x_i$ for every tendon (x: 3 rows)."""
            return jnp.stack([ry * x[2], -(rx * x[2]), rx * x[1] - ry * x[0]])

        ab = jnp.sum(jnp.concatenate([a_i, r_cross(a_i)]), axis=1)
        a, b = ab[:3], ab[3:]
        rt = r_cross(t)
        r3 = jnp.stack([rx, ry, zero])
        both = jnp.concatenate([r3, rt], axis=1)  # (3, 2 tendons)
        k2 = jnp.concatenate([k, k], axis=1)
        eye = jnp.eye(3, dtype=y.dtype)
        H = jnp.sum(k[0] * (rx * rx + ry * ry)) * eye - jnp.sum(
            (k2 * both)[:, None, :] * both[None, :, :], axis=2
        )
        R_t = R.T
        # K_BT (u - u*) = R^T m and K_SE (v - v*) = R^T n; u*, v* are constant on a
        # segment, so their derivatives vanish.
        c = -_cross(u, Rt_m) - _cross(v, Rt_n) - _mv(R_t, l_e) - b
        K_bt = jnp.diag(rod.bending_torsion_stiffness)
        if rod.shear_extension:
            d = -_cross(u, Rt_n) - _mv(R_t, f_e) - a
            kt = k * t
            outer = jnp.sum(kt[:, None, :] * jnp.concatenate([t, rt])[None, :, :], axis=2)
            A = jnp.sum(k) * eye - outer[:, :3]
            G = -_hat(jnp.sum(k * r3, axis=1)) - outer[:, 3:]
            B = G.T
            # Eq. 4.16 by block elimination of dv:
            # (K_BT + H - B P^-1 G) du = c - B P^-1 d,  dv = P^-1 (d - G du).
            P_inv = _inverse3(jnp.diag(rod.shear_extension_stiffness) + A)
            BP = _mm(B, P_inv)
            du = _solve3(K_bt + H - _mm(BP, G), c - _mv(B, _mv(P_inv, d)))
            dv = _mv(P_inv, d - _mv(G, du))
            body = jnp.stack(
                [a + _mv(A, dv) + _mv(G, du), b + _mv(B, dv) + _mv(H, du)], axis=1
            )
        else:
            du = _solve3(K_bt + H, c)  # eq. 4.17
            c_i = r_cross(jnp.broadcast_to(du[:, None], t.shape))
            g_i = k * (c_i - t * jnp.sum(t * c_i, axis=0, keepdims=True))
            GH = jnp.sum(jnp.concatenate([g_i, r_cross(g_i)]), axis=1)
            body = jnp.stack([a - GH[:3], b - GH[3:]], axis=1)
        f_l = _mm(R, body)
        return f_l[:, 0], f_l[:, 1]

    # --- the batch-last kernel -------------------------------------------------------------

    @property
    def has_rows_kernel(self) -> bool:
        # Both tendon models, both backbones, every route kind and tendons that end
        # early have their rows; a subclass that changes the vector field (or the
        # coupled model's tendon loads) is integrated vmapped unless it says otherwise.
        return (
            type(self).vector_field is TendonRobot.vector_field
            and type(self)._tendon_loads is TendonRobot._tendon_loads
        )

    def _route_groups(self) -> list[list[int]]:
        """Static: the tendons in groups of one route kind (as `route_samples` groups
        them), in the order the rows kernel holds them."""
        groups: dict = {}
        for i, route in enumerate(self.routes):
            groups.setdefault(route._group_key(), []).append(i)
        return list(groups.values())

    def segment_data(self, q, load, segment) -> "TendonSegmentData":
        """The constants of `segment` for `vector_field_rows` (one sample): the
        backbone's (stiffnesses, precurvature, distributed loads with its own weight)
        and, for the coupled model, the tensions of the tendons present on the segment
        (zero beyond a tendon's end, by `_active_tensions`), in the order of
        `_route_groups`."""
        rod = self.backbone
        tensions = None
        if self.tendon_model == "coupled":
            tensions = self._active_tensions(q, segment.midpoint)
            order = np.concatenate(self._route_groups())
            if not np.array_equal(order, np.arange(self.num_tendons)):
                tensions = tensions[order]
        return TendonSegmentData(
            bending_stiffness=rod.bending_torsion_stiffness,
            shear_stiffness=rod.shear_extension_stiffness if rod.shear_extension else None,
            precurvature=rod._precurvature(segment.midpoint),
            force_rate=-(load.distributed_force + rod.weight_per_length),
            moment_rate=-load.distributed_moment,
            tensions=tensions,
        )

    def vector_field_rows(self, s, y, data: "TendonSegmentData"):
        """`vector_field` on the entries of the state (`y` a list of 18 rows of one
        shape, `(batch,)` in a batch-last integration; see
        `ctr_jax._core.integrate.integrate_batch`), the 3×3 algebra written out (`R`
        row-major). The same equations in another layout (`tests/test_batch.py` pins
        the two equal). The point-moment model's field is the plain rod's."""
        rod = self.backbone
        coupled = self.tendon_model == "coupled"
        R, n, m = ROD_STATE.get(y, "R"), ROD_STATE.get(y, "n"), ROD_STATE.get(y, "m")
        K_bt, K_se, us = data.bending_stiffness, data.shear_stiffness, data.precurvature
        # u = K_BT^{-1} R^T m + u*, v = K_SE^{-1} R^T n + e3 (divided, as in
        # `vector_field`; XLA multiplies by the reciprocal of a constant stiffness).
        Rt_m = _rows_transpose_times(R, m)
        u = [Rt_m[j] / K_bt[j] + us[j] for j in range(3)]
        Rt_n = _rows_transpose_times(R, n) if coupled or rod.shear_extension else None
        if rod.shear_extension:
            v = [Rt_n[0] / K_se[0], Rt_n[1] / K_se[1], Rt_n[2] / K_se[2] + 1.0]
            dp = _rows_times(R, v)
        else:
            v = None  # e3
            dp = [R[2], R[5], R[8]]
        fr, ml = data.force_rate, data.moment_rate
        dn = [fr[0], fr[1], fr[2]]
        # m' = -p' × n - l (- l_t)
        dm = [
            (dp[2] * n[1] - dp[1] * n[2]) + ml[0],
            (dp[0] * n[2] - dp[2] * n[0]) + ml[1],
            (dp[1] * n[0] - dp[0] * n[1]) + ml[2],
        ]
        if coupled:
            f_t, l_t = self._tendon_loads_rows(s, R, Rt_n, Rt_m, v, u, data)
            dn = [dn[i] - f_t[i] for i in range(3)]
            dm = [dm[i] - l_t[i] for i in range(3)]
        return [*dp, *times_hat_rows(R, u[0], u[1], u[2]), *dn, *dm]

    def _tendon_loads_rows(self, s, R, Rt_n, Rt_m, v, u, data):
        """`_tendon_loads` on rows: $f_t$, $l_t$ of eq. 4.15 (global frame, lists of 3
        rows) with $\\dot u$, $\\dot v$ from eq. 4.16 or 4.17 (`v` is `None` for
        $v = e_3$). Per-tendon quantities are arrays (tendons, *s.shape), summed over
        the tendons once; everything after the sums is written out on rows.

        The sums of eq. 4.15 are rearranged, not the equations: with
        $A_i = k_i (I - t_i t_i^T)$, $\\sum_i A_i \\hat r_i = -G$ and
        $\\sum_i \\hat r_i A_i \\hat r_i = -H$, so the Kirchhoff backbone's
        $\\sum_i A_i (\\dot u \\times r_i)$ and $\\sum_i r_i \\times A_i (\\dot u \\times
        r_i)$ are $G \\dot u$ and $H \\dot u$, and every tendon sum is taken before
        the 3×3 solve. Quotients are divisions where their values have many uses (XLA
        computes a division once, and copies cheap arithmetic into each consumer)."""
        cosserat = self.backbone.shear_extension
        rx, ry, dx, dy, ddx, ddy = _route_rows(self.routes, self._route_groups(), s)
        tau = data.tensions
        u0, u1, u2 = (x[None] for x in u)  # against the tendon axis
        # Eq. 4.14 in body coordinates: the tendon's tangent t_i and k_i = τ_i / |ṗ_i|.
        pb0, pb1, pb2 = tendon_tangent(
            (u0, u1, u2), [x[None] for x in v] if cosserat else None, rx, ry, dx, dy)
        norm = jnp.sqrt(pb0 * pb0 + pb1 * pb1 + pb2 * pb2)
        t0, t1, t2 = pb0 / norm, pb1 / norm, pb2 / norm
        k = tau / norm
        e0, e1 = pb0 + dx, pb1 + dy
        w0 = u1 * pb2 - u2 * e1 + ddx
        w1 = u2 * e0 - u0 * pb2 + ddy
        w2 = u0 * e1 - u1 * e0
        tw = t0 * w0 + t1 * w1 + t2 * w2
        # a_i = A_i w_i
        ai0 = tau * (w0 - t0 * tw) / norm
        ai1 = tau * (w1 - t1 * tw) / norm
        ai2 = tau * (w2 - t2 * tw) / norm
        kt0, kt1, kt2 = k * t0, k * t1, k * t2
        rt0, rt1, rt2 = ry * t2, -(rx * t2), rx * t1 - ry * t0  # r_i × t_i
        krx, kry = k * rx, k * ry
        krt0, krt1, krt2 = k * rt0, k * rt1, k * rt2

        def total(x):
            return jnp.sum(x, axis=0)

        a = [total(ai0), total(ai1), total(ai2)]
        b = [total(ry * ai2), -total(rx * ai2), total(rx * ai1 - ry * ai0)]
        # H = Σ k_i (|r_i|² I - r_i r_iᵀ - (r_i × t_i)(r_i × t_i)ᵀ)
        H = _sym3(
            total(kry * ry - krt0 * rt0),
            total(krx * rx - krt1 * rt1),
            total(krx * rx + kry * ry - krt2 * rt2),
            -total(krx * ry + krt0 * rt1),
            -total(krt0 * rt2),
            -total(krt1 * rt2),
        )
        # G = -hat(Σ k_i r_i) - Σ k_i t_i (r_i × t_i)ᵀ
        kt, rt = (kt0, kt1, kt2), (rt0, rt1, rt2)
        C = [[total(kt[i] * rt[j]) for j in range(3)] for i in range(3)]
        sx, sy = total(krx), total(kry)
        G = [
            [-C[0][0], -C[0][1], -C[0][2] - sy],
            [-C[1][0], -C[1][1], -C[1][2] + sx],
            [sy - C[2][0], -sx - C[2][1], -C[2][2]],
        ]
        Gt = [[G[j][i] for j in range(3)] for i in range(3)]
        # K_BT (u - u*) = R^T m and K_SE (v - v*) = R^T n; u*, v* are constant on a
        # segment. data.moment_rate = -l_e, data.force_rate = -f_e.
        Mt, Nt = Rt_m, Rt_n
        lt = _rows_transpose_times(R, data.moment_rate)
        if cosserat:
            vxN = [
                v[1] * Nt[2] - v[2] * Nt[1],
                v[2] * Nt[0] - v[0] * Nt[2],
                v[0] * Nt[1] - v[1] * Nt[0],
            ]
        else:
            vxN = [-Nt[1], Nt[0], None]  # e3 × R^T n
        c = []
        for i in range(3):
            j, l = (i + 1) % 3, (i + 2) % 3
            ci = -(u[j] * Mt[l] - u[l] * Mt[j]) + lt[i] - b[i]
            c.append(ci if vxN[i] is None else ci - vxN[i])
        K_bt = data.bending_stiffness
        if cosserat:
            ft = _rows_transpose_times(R, data.force_rate)
            d = []
            for i in range(3):
                j, l = (i + 1) % 3, (i + 2) % 3
                d.append(-(u[j] * Nt[l] - u[l] * Nt[j]) + ft[i] - a[i])
            sk = total(k)
            A = _sym3(
                sk - total(kt0 * t0),
                sk - total(kt1 * t1),
                sk - total(kt2 * t2),
                -total(kt0 * t1),
                -total(kt0 * t2),
                -total(kt1 * t2),
            )
            K_se = data.shear_stiffness
            # Eq. 4.16 by block elimination of dv, P = K_SE + A = adj(P) / det(P):
            # (K_BT + H - Gᵀ P^-1 G) du = c - Gᵀ P^-1 d,  dv = P^-1 (d - G du).
            P = _sym3(K_se[0] + A[0][0], K_se[1] + A[1][1], K_se[2] + A[2][2],
                      A[0][1], A[0][2], A[1][2])
            adj_P, det_P = _adjugate_sym3(P)
            GtA = [[_dot3(Gt[i], adj_P[j]) for j in range(3)] for i in range(3)]

            def entry(i, j):
                x = H[i][j] - _dot3(GtA[i], Gt[j]) / det_P
                return K_bt[i] + x if i == j else x

            M = _sym3(entry(0, 0), entry(1, 1), entry(2, 2), entry(0, 1), entry(0, 2),
                      entry(1, 2))
            du = _solve_sym3(M, [c[i] - _dot3(GtA[i], d) / det_P for i in range(3)])
            Gdu = _mv3(G, du)
            z = [d[i] - Gdu[i] for i in range(3)]
            dv = [_dot3(adj_P[i], z) / det_P for i in range(3)]
            Adv, Gtdv, Hdu = _mv3(A, dv), _mv3(Gt, dv), _mv3(H, du)
            body_f = [a[i] + Adv[i] + Gdu[i] for i in range(3)]
            body_l = [b[i] + Gtdv[i] + Hdu[i] for i in range(3)]
        else:
            # Eq. 4.17.
            M = _sym3(K_bt[0] + H[0][0], K_bt[1] + H[1][1], K_bt[2] + H[2][2], H[0][1],
                      H[0][2], H[1][2])
            du = _solve_sym3(M, c)
            Gdu, Hdu = _mv3(G, du), _mv3(H, du)
            body_f = [a[i] + Gdu[i] for i in range(3)]
            body_l = [b[i] + Hdu[i] for i in range(3)]
        return _rows_times(R, body_f), _rows_times(R, body_l)

    def _termination_loads(self, which, y, q):
        """Force and moment (global frame, each (3, len(which))) that the tendons
        `which` (a static list) apply where they end, from the state just before their
        ends (eq. 4.18, 4.19):
        $F_i = -\\tau_i \\dot p_i / \\|\\dot p_i\\|$, $L_i = (R r_i) \\times F_i$."""
        rod = self.backbone
        idx = np.asarray(which, dtype=int)
        s = self.ends[idx]
        R = ROD_STATE.get(y, "R", shape=(3, 3))
        # The precurvature look-up at a section end picks the section before it.
        u_star = jax.vmap(rod._precurvature)(s).T  # (3, tendons)
        n, m = ROD_STATE.get(y, "n"), ROD_STATE.get(y, "m")
        # The rod's constitutive law at each end's precurvature: (3, tendons) each.
        v, u = jax.vmap(lambda us: rod.constitutive_strains(R, n, m, us), in_axes=1,
                        out_axes=1)(u_star)
        X = route_samples([self.routes[i] for i in which], s)
        rx, ry, dx, dy = X[0], X[1], X[2], X[3]
        pb = jnp.stack(tendon_tangent(u, v, rx, ry, dx, dy))
        norm = jnp.sqrt(jnp.sum(pb * pb, axis=0, keepdims=True))
        F = (-q[idx][None, :] * _mm(R, pb)) / norm
        Rr = R[:, 0:1] * rx[None, :] + R[:, 1:2] * ry[None, :]
        return F, _cross(Rr, F)

    def termination_load(self, i: int, y, q):
        """Force and moment (global frame) that tendon `i` applies where it ends, from
        the state just before its end (eq. 4.18, 4.19):
        $F_i = -\\tau_i \\dot p_i / \\|\\dot p_i\\|$, $L_i = (R r_i) \\times F_i$."""
        F, L = self._termination_loads([i], y, q)
        return F[:, 0], L[:, 0]

    def jump(self, event, s, y, q, load):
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
        force, moment = event.point_wrench(load)
        early = list(self.early)
        # The transitions are the backbone's section boundaries, then the early ends:
        # here[j] / ended[j]: early tendon j ends at this breakpoint / ended before it.
        first_end = rod.section_lengths.shape[0] - 1
        here = event.transition[first_end:]
        if early:
            F, L = self._termination_loads(early, y, q)
            F = jnp.sum(jnp.where(here[None, :], F, 0.0), axis=1)
            L = jnp.sum(jnp.where(here[None, :], L, 0.0), axis=1)
        if self.tendon_model == "point_moment":
            if early:
                moment = moment + L
            # Eq. 4.20: n(σ+) = n(σ-) - F(σ), m(σ+) = m(σ-) - L(σ).
            return ROD_STATE.add(y, n=-force, m=-moment)

        section_ends = jnp.cumsum(rod.section_lengths)[:-1]
        u_star_before = rod.section_curvatures[jnp.sum(s > section_ends)]
        u_star_after = rod.section_curvatures[jnp.sum(s >= section_ends)]
        tau_before, tau_after = q, q
        if early:
            # Ended at an earlier breakpoint (also one at this same arc length), and
            # ending here: the event record, not s, which ties at a shared breakpoint.
            def on_early(flags):
                return jnp.zeros(self.num_tendons, bool).at[np.asarray(early)].set(flags)

            ended = on_early(event.passed[first_end:])
            tau_before = jnp.where(ended, 0.0, q)
            tau_after = jnp.where(ended | on_early(here), 0.0, q)
        X = route_samples(self.routes, s)
        zero = jnp.zeros_like(X[0])
        routes = (jnp.stack([X[0], X[1], zero], 1), jnp.stack([X[2], X[3], zero], 1))
        total_before = self._section_wrench(y, tau_before, u_star_before, routes)
        target = total_before - jnp.concatenate([force, moment])
        # Start from eq. 4.20 with the termination loads of eq. 4.18–4.19.
        wrench = ROD_STATE.span("n", "m")
        x = y[wrench] - jnp.concatenate([force, moment])
        if early:
            x = x - jnp.concatenate([F, L])

        def balance(x):
            after = y.at[wrench].set(x)
            return self._section_wrench(after, tau_after, u_star_after, routes) - target

        def newton(_, x):
            return x - jnp.linalg.solve(jax.jacfwd(balance)(x), balance(x))

        x = jax.lax.fori_loop(0, 4, newton, x)
        return y.at[wrench].set(x)

    def _section_wrench(self, y, tau, u_star, routes):
        """$[n + \\sum_i \\tau_i t_i;\\ m + \\sum_i (R r_i) \\times \\tau_i t_i]$: the
        wrench carried across a cross section by the backbone and the tendons together.

        Written with Levi-Civita contractions: `jump` differentiates it inside its
        Newton loop, under the shooting Jacobian, and there the few dot kernels make a
        smaller program than the written-out arithmetic of the vector field."""
        rod = self.backbone
        R = ROD_STATE.get(y, "R", shape=(3, 3))
        n, m = ROD_STATE.get(y, "n"), ROD_STATE.get(y, "m")
        u = (R.T @ m) / rod.bending_torsion_stiffness + u_star
        v = jnp.asarray(_E3, y.dtype)
        if rod.shear_extension:
            v = v + (R.T @ n) / rod.shear_extension_stiffness
        r, dr = routes
        pb = _cross_lc(u[None, :], r) + dr + v[None, :]
        pull = tau[:, None] * pb / jnp.sqrt(jnp.sum(pb * pb, axis=-1, keepdims=True))
        return jnp.concatenate(
            [n + R @ jnp.sum(pull, axis=0), m + R @ jnp.sum(_cross_lc(r, pull), axis=0)]
        )

    def residual(self, y_end, q, load):
        force, moment = load.tip_force, load.tip_moment
        at_tip = [i for i in range(self.num_tendons) if i not in self.early]
        if at_tip:
            F, L = self._termination_loads(at_tip, y_end, q)
            if self.tendon_model == "coupled":
                force = force + jnp.sum(F, axis=1)
            moment = moment + jnp.sum(L, axis=1)
        return jnp.concatenate([ROD_STATE.get(y_end, "n") - force,
                                ROD_STATE.get(y_end, "m") - moment])

    def residual_scale(self, q, load):
        return self.backbone.residual_scale(q, load)

    def stability_model(self) -> "TendonRobot":
        """The same robot on the backbone's [`Rod.stability_model`][] (shear and
        extension)."""
        backbone = self.backbone.stability_model()
        if backbone is self.backbone:
            return self
        return eqx.tree_at(lambda r: r.backbone, self, backbone)

    def stability_coordinates(self, s, states, tangents, q, load):
        """The backbone's pose perturbations (see [`Rod`][])."""
        return self.backbone.stability_coordinates(s, states, tangents, q, load)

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
            + jnp.cross(L * axis, load.tip_force)
            + jnp.cross(0.5 * L**2 * axis, f)
            + jnp.sum(load.point_moments, axis=0)
        )
        if load.num_point_loads:
            arms = load.point_arc_lengths[:, None] * axis[None, :]
            moment = moment + jnp.sum(jnp.cross(arms, load.point_forces), axis=0)
        # The tendons cross the base section (coupled) or end (point moment) carrying
        # τ_i along their tangents (straight robot: e3 + dr_i).
        s = jnp.zeros((), p0.dtype) if self.tendon_model == "coupled" else self.ends
        X = route_samples(self.routes, s)
        rx, ry = X[0], X[1]
        t = jnp.stack([X[2], X[3], jnp.ones_like(rx)])
        t = t / jnp.sqrt(jnp.sum(t * t, axis=0, keepdims=True))
        r_t = jnp.stack([ry * t[2], -(rx * t[2]), rx * t[1] - ry * t[0]])
        if self.tendon_model == "coupled":
            force = force - jnp.sum(q[None, :] * _mm(R0, t), axis=1)
        moment = moment - jnp.sum(q[None, :] * _mm(R0, r_t), axis=1)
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

    @property
    def actuation_spec(self) -> ActuationSpec:
        """One tension $\\tau_i \\ge 0$ (N) per tendon, no upper limit, 0 at rest."""
        m = self.num_tendons
        group = ActuatorGroup("tension", "N", np.zeros(m), np.full(m, np.inf), np.zeros(m),
                              per="one per tendon", lower_reason="tendons can only pull")
        return ActuationSpec((group,))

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


class TendonSegmentData(NamedTuple):
    """What `TendonRobot.vector_field_rows` needs from one segment, for one sample
    (the xyz or tendon axis first, any batch axes after it)."""

    bending_stiffness: Array  # diag K_BT
    shear_stiffness: Array | None  # diag K_SE (None for a Kirchhoff backbone)
    precurvature: Array  # u* of the backbone's section
    force_rate: Array  # n' = -(f + the backbone's weight per length) (without f_t)
    moment_rate: Array  # -l (the part of m' that is not -p' × n - l_t)
    tensions: Array | None  # τ_i on the segment, in route-group order (None: point moment)


# --- the rows kernel's algebra --------------------------------------------------------
#
# Lists of rows (arrays of one shape, the batch): 3-vectors as lists of 3, 3×3 matrices
# as nested lists (`R` of the state as 9 rows, row-major).


def _rows_times(R, x):
    """$R x$, `R` as 9 rows (row-major)."""
    return [R[3 * i] * x[0] + R[3 * i + 1] * x[1] + R[3 * i + 2] * x[2] for i in range(3)]


def _rows_transpose_times(R, x):
    """$R^T x$, `R` as 9 rows (row-major)."""
    return [R[j] * x[0] + R[3 + j] * x[1] + R[6 + j] * x[2] for j in range(3)]


def _sym3(m00, m11, m22, m01, m02, m12):
    """The symmetric 3×3 matrix with these entries, as nested lists."""
    return [[m00, m01, m02], [m01, m11, m12], [m02, m12, m22]]


def _dot3(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _mv3(M, x):
    return [_dot3(M[i], x) for i in range(3)]


def _adjugate_sym3(M):
    """Adjugate (symmetric) and determinant of a symmetric 3×3 `M`."""
    c00 = M[1][1] * M[2][2] - M[1][2] * M[1][2]
    c01 = M[1][2] * M[0][2] - M[0][1] * M[2][2]
    c02 = M[0][1] * M[1][2] - M[1][1] * M[0][2]
    c11 = M[2][2] * M[0][0] - M[0][2] * M[0][2]
    c12 = M[0][2] * M[0][1] - M[1][2] * M[0][0]
    c22 = M[0][0] * M[1][1] - M[0][1] * M[0][1]
    det = M[0][0] * c00 + M[0][1] * c01 + M[0][2] * c02
    return _sym3(c00, c11, c22, c01, c02, c12), det


def _solve_sym3(M, c):
    """$M^{-1} c$ for a symmetric 3×3 `M` by the adjugate (divided by the
    determinant: XLA computes each entry once, where a product with $1/\\det$ would be
    copied into every consumer)."""
    adj, det = _adjugate_sym3(M)
    return [x / det for x in _mv3(adj, c)]


def _unit_angle(theta):
    """$(\\cos\\theta, \\sin\\theta)$, each divided by $|(\\cos\\theta, \\sin\\theta)|$
    ($= 1$ to rounding). XLA copies cheap arithmetic, the sine and cosine included,
    into every consumer, and a route's sine and cosine enter every tendon term (6
    consumers and up: a robot whose tendons are all helical ran 10× slower); a
    quotient it computes once and reads where it is used."""
    c, sn = jnp.cos(theta), jnp.sin(theta)
    h = jnp.sqrt(c * c + sn * sn)
    return c / h, sn / h


def _angle_route_rows(stacked, s):
    """`_samples` of a group of [`HelicalRoute`][]s or [`PolynomialAngleRoute`][]s
    (parameters stacked along a leading axis) at the arc lengths `s`, each of shape
    (group, *s.shape): the same formulas, the sine and cosine by `_unit_angle`."""
    lead = (-1,) + (1,) * s.ndim
    rho = stacked.radius.reshape(lead)
    if isinstance(stacked, HelicalRoute):
        rate = (2.0 * jnp.pi * stacked.turns_per_length).reshape(lead)
        c, sn = _unit_angle(rate * s[None] + stacked.phase.reshape(lead))
        return _angle_samples(rho, rate, None, c, sn)
    theta, d1, d2 = jax.vmap(lambda rt: rt._angle(s))(stacked)
    return _angle_samples(rho, d1, d2, *_unit_angle(theta))


def _route_rows(routes, groups, s):
    """$(x, y, \\dot x, \\dot y, \\ddot x, \\ddot y)$ of every route at the arc lengths
    `s` (any shape), each of shape (tendons, *s.shape) (a size-1 axis where a group
    does not depend on $s$: straight routes), the tendons in the order of `groups`
    (lists of indices into `routes`, routes of one kind and parameter shapes each).

    Routes of a group are evaluated together over their stacked parameters, as in
    [`route_samples`][]: the built-in analytic routes on the array `s` (elementwise),
    any other route (a [`TabulatedRoute`][]'s interval search and look-ups, a route
    of one's own) at one arc length at a time under a `jax.vmap` over `s`."""
    s = jnp.asarray(s)
    blocks = []
    for indices in groups:
        members = [routes[i] for i in indices]
        stacked = type(members[0])._stack_group(members)
        samples = type(members[0])._samples
        if samples is HelicalRoute._samples or samples is PolynomialAngleRoute._samples:
            out = _angle_route_rows(stacked, s)
        elif samples is StraightRoute._samples:
            out = jax.vmap(lambda rt: rt._samples(s))(stacked)
        else:
            flat = s.reshape(-1)
            out = jax.vmap(lambda rt: jax.vmap(rt._samples)(flat))(stacked)
            out = [x.reshape(x.shape[:1] + s.shape) for x in out]
        blocks.append([jnp.reshape(x, x.shape + (1,) * (1 + s.ndim - x.ndim)) for x in out])
    if len(blocks) == 1:
        return blocks[0]
    return [
        jnp.concatenate([jnp.broadcast_to(b[j], b[j].shape[:1] + s.shape) for b in blocks])
        for j in range(6)
    ]


def tendon_layout(routes, ends, length, cross_section_radius, *, owner, carrier, span):
    """Validated tendons of a model: `(routes, ends, early)`, the routes as a tuple,
    the ends (default: all at `length`) clipped to `length`, and the indices of the
    tendons that end before it (structure, fixed at construction).

    Refuses, naming the value: no routes, an entry that is not a route, ends of the
    wrong shape or traced, an end outside $(0, \\text{length}]$, and routes that
    [`check_route`][] refuses. `owner` (the class), `carrier` (what carries the tendons)
    and `span` (the text before and after the interval) word the messages."""
    routes = tuple(routes)
    if len(routes) == 0:
        raise ValueError(f"{carrier} needs at least one tendon route")
    for i, route in enumerate(routes):
        if not isinstance(route, AbstractRoute):
            raise TypeError(
                f"routes[{i}] must be a tendon route (StraightRoute, HelicalRoute, "
                f"PolynomialAngleRoute, TabulatedRoute), got {type(route).__name__}"
            )
    dtype = jnp.result_type(float)
    if ends is None:
        ends = jnp.full((len(routes),), length, dtype)
    ends = jnp.asarray(ends, dtype)
    if ends.shape != (len(routes),):
        raise ValueError(
            f"ends must have one entry per tendon ({len(routes)}), got shape {ends.shape}"
        )
    ends_np, length_np = _concrete(ends), _concrete(length)
    if ends_np is None or length_np is None:
        raise ValueError(f"{owner} must be built from concrete tendon ends")
    length_f = float(length_np)
    for i, end in enumerate(ends_np.tolist()):
        if not (0.0 < end <= length_f * (1 + 1e-12)):
            raise ValueError(
                f"ends[{i}] = {end!r}: a tendon must end {span[0]}(0, {length_f}] m"
                f"{span[1]}"
            )
    for i, route in enumerate(routes):
        check_route(route, float(ends_np[i]), cross_section_radius, name=f"routes[{i}]")
    return routes, jnp.minimum(ends, length), _early_tendons(ends_np, length_f)


def _early_tendons(ends_np, length: float) -> tuple[int, ...]:
    """The indices of the tendons that end before the tip (`length`, m)."""
    return tuple(i for i, end in enumerate(ends_np.tolist()) if end < length * (1 - 1e-12))


def check_early_tendons(ends, length, early, *, owner) -> None:
    """Refuse tendon ends that no longer match `early`, the tendons found to end before
    the tip when the model was built (structure: each is a segment boundary and a jump).
    Only concrete values are checked."""
    ends_np, length_np = _concrete(ends), _concrete(length)
    if ends_np is None or length_np is None:
        return
    now = _early_tendons(ends_np, float(length_np))
    if now != tuple(early):
        raise ValueError(
            f"{owner}: ends = {ends_np.tolist()} puts tendons {list(now)} before the tip "
            f"({float(length_np):.6g} m), but the robot was built with {list(early)} "
            "there: which tendons end early is structure, fixed when the robot is built. "
            f"Build a new {owner} with these ends instead of changing them with "
            "eqx.tree_at"
        )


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


__all__ = [
    "AbstractRoute",
    "HelicalRoute",
    "PolynomialAngleRoute",
    "StraightRoute",
    "TabulatedRoute",
    "TendonRobot",
    "check_route",
    "tendon_layout",
]
