"""A hybrid robot: concentric precurved tubes whose innermost tube is tendon-actuated
(the combination the dissertation names as future work in 6.1).

The tubes are those of the [`LoadedConcentricTubeRobot`][] (eq. 3.58): each rotated
by $\\alpha_i$ and translated by $\\beta_i$ at its base, sharing one bending curvature.
Tendons run along the innermost tube (tube 1), on routes $r_i(\\sigma)$ in its cross
section expressed in its material frame, with $\\sigma = s - \\beta_1$ the arc length
along tube 1 from its base, so routes and terminations travel with the tube as it is
translated. Each is tensioned by $\\tau_i \\ge 0$ at the actuation unit and ends (is
attached) at $\\sigma = e_i$ along tube 1, by default its tip.

Tendon model: the point-moment model of section 4.2.8 (as
[`TendonRobot`][] with `tendon_model = "point_moment"`). Each tendon applies, where it
ends, the moment $L_i = (R_1 r_i) \\times F_i$ of its termination force
$F_i = -\\tau_i R_1 t_i / \\|t_i\\|$, $t_i = \\hat u_1 r_i + \\dot r_i + e_3$ (eq. 4.18,
4.19, with tube 1's curvature $u_1$ just before the end), and nothing along its
length. The moment is an external point moment of the concentric-tube model: its
bending part is shared by the tubes present there, its axial part is taken by tube 1,
which carries the tendons. A tendon that ends behind $s = 0$ (tube 1 retracted so
far) loads the constraint, not the robot.

The actuation is $q = [\\alpha_1 \\dots \\alpha_n, \\beta_1 \\dots \\beta_n, \\tau_1
\\dots \\tau_m]$. With all tensions zero the robot is its tubes' loaded model.
"""

from collections.abc import Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from .._core.actuation import ActuationSpec, ActuatorGroup, concrete, spec_of
from .._load import Load
from ..lie import transpose_times
from .concentric import (
    LoadedConcentricTubeRobot,
    _first,
    tube_actuation_rules,
    tube_actuator_groups,
)
from .tendon import check_early_tendons, tendon_layout
from .tendon_routes import AbstractRoute, route_samples, tendon_tangent

MIN_STEPS = 32
"""Fewest default RK4 steps per segment (see `ConcentricTendonRobot`)."""


class ConcentricTendonRobot(LoadedConcentricTubeRobot):
    """Concentric precurved tubes with a tendon-actuated innermost tube.

    **Arguments:**

    - `tubes`: the tubes, a [`LoadedConcentricTubeRobot`][] (e.g. from
      [`LoadedConcentricTubeRobot.from_tubes`][] or a robot file): geometry, materials,
      precurvatures, base pose, integrator steps.
      [`from_tubes`][ctr_jax.ConcentricTendonRobot.from_tubes] builds it from the
      [`Tube`][]s in the same call.
    - `routes`: one [`AbstractRoute`][] per tendon, in tube 1's cross section and
      material frame, as a function of the arc length along tube 1 from its base.
    - `ends`: arc length along tube 1, from its base, where each tendon is attached
      (m), in $(0, L_1]$; default: all at tube 1's tip. Tendons that end before the
      tip make a multi-section tendon robot.
    - `cross_section_radius`: largest admissible distance of a tendon from tube 1's
      axis (m); default: tube 1's outer radius.
    - `steps_per_segment`: RK4 steps per segment of the default integrator; default:
      the tubes' own (by their precurvature unless set, see
      [`LoadedConcentricTubeRobot.default_integrator`][ctr_jax.AbstractConcentricTubeRobot.default_integrator])
      but at least 32, since the
      tendons and the loads bend tube 1 well beyond its precurvature. On
      `robots/concentric_tendon.toml`, 64 random actuations against RK4 at 256 steps:
      tip error ≤ 0.13 µm without load at the tubes' 16 steps; under a tip force of
      0.1 N (PL²/EI ≈ 5 on the exposed part) 1.97 µm at 16 steps, 0.12 µm at 32.

    Routes that touch the axis (no moment arm) or leave the cross section, and ends
    outside tube 1, are refused with a `ValueError`.
    """

    routes: tuple[AbstractRoute, ...]
    ends: Float[Array, " tendons"]
    cross_section_radius: Float[Array, ""]
    early: tuple[int, ...] = eqx.field(static=True)

    def __init__(
        self,
        tubes: LoadedConcentricTubeRobot,
        routes: Sequence[AbstractRoute],
        ends: ArrayLike | None = None,
        *,
        cross_section_radius: float | None = None,
        steps_per_segment: int | None = None,
    ):
        if type(tubes) is not LoadedConcentricTubeRobot:
            raise TypeError(
                "tubes must be a LoadedConcentricTubeRobot "
                "(LoadedConcentricTubeRobot.from_tubes(tubes), or build both with "
                f"ConcentricTendonRobot.from_tubes), got {type(tubes).__name__}"
            )
        if tubes.formulation != "moment":
            raise ValueError("tubes must use the 'moment' formulation")
        for name in ("outer_diameter", "inner_diameter", "youngs_modulus",
                     "shear_modulus", "straight_length", "curved_length",
                     "precurvatures", "base_position", "base_rotation",
                     "formulation"):
            setattr(self, name, getattr(tubes, name))
        if steps_per_segment is None:
            steps_per_segment = max(MIN_STEPS,
                                    tubes.default_integrator().steps_per_segment)
        self.steps_per_segment = int(steps_per_segment)
        length = concrete(tubes.lengths[0])
        if length is None:
            raise ValueError("ConcentricTendonRobot must be built from concrete tubes")
        tube_radius = 0.5 * float(tubes.outer_diameter[0])
        limit = tube_radius if cross_section_radius is None else cross_section_radius
        if not (limit > 0):
            raise ValueError(f"cross_section_radius = {limit!r}: must be positive")
        self.routes, self.ends, self.early = tendon_layout(
            routes, ends, float(length), limit, owner="ConcentricTendonRobot",
            carrier="a tendon-actuated tube", span=("on tube 1, in ", " along it from its base"))
        self.cross_section_radius = jnp.asarray(limit, jnp.result_type(float))

    @classmethod
    def from_tubes(
        cls,
        tubes,
        routes: Sequence[AbstractRoute],
        ends: ArrayLike | None = None,
        *,
        base_position=(0.0, 0.0, 0.0),
        base_rotation=None,
        cross_section_radius: float | None = None,
        steps_per_segment: int | None = None,
    ) -> "ConcentricTendonRobot":
        """The hybrid robot from a sequence of [`Tube`][] (innermost first, the
        tendons on tube 1): [`LoadedConcentricTubeRobot.from_tubes`][] with the base
        pose, then the arguments above."""
        loaded = LoadedConcentricTubeRobot.from_tubes(
            tubes, base_position=base_position, base_rotation=base_rotation)
        return cls(loaded, routes, ends, cross_section_radius=cross_section_radius,
                   steps_per_segment=steps_per_segment)

    # --- structure -----------------------------------------------------------------------

    @property
    def num_tendons(self) -> int:
        return len(self.routes)

    @property
    def num_actuators(self) -> int:
        return 2 * self.num_tubes + self.num_tendons

    def check_structure(self) -> None:
        check_early_tendons(self.ends, self.lengths[0], self.early,
                            owner="ConcentricTendonRobot")

    def num_segments(self, load: Load) -> int:
        return super().num_segments(load) + len(self.early)

    @property
    def tubes_model(self) -> LoadedConcentricTubeRobot:
        """The tubes alone (no tendons): the robot at zero tension."""
        return LoadedConcentricTubeRobot(*self._fields(), self.formulation)

    def tensions(self, q) -> Float[Array, " tendons"]:
        """$\\tau$ from $q = [\\alpha; \\beta; \\tau]$."""
        return q[2 * self.num_tubes :]

    def tendon_end_arc_lengths(self, q) -> Float[Array, " tendons"]:
        """Arc lengths $\\beta_1 + e_i$ of the tendon ends along the robot (< 0:
        inside the constraint)."""
        return self.split_actuation(q)[1][0] + self.ends

    def transitions(self, q):
        """The tubes' transitions and ends (see the parent), then the tendons that end
        before tube 1's tip."""
        parts = [super().transitions(q)]
        if self.early:
            parts.append(self.tendon_end_arc_lengths(q)[np.asarray(self.early)])
        return jnp.concatenate(parts)

    # --- tendon terminations -------------------------------------------------------------

    def _termination_moments(self, which, s, s_mid, y, q):
        """Moments (global frame, shape (3, len(which))) of the tendons `which` (a
        static list) where they end at arc length `s`, from the state just before it
        (`s_mid`: the midpoint of the segment before)."""
        idx = np.asarray(which, dtype=int)
        layout = self.state_layout
        R = layout.get(y, "R", shape=(3, 3))
        c, sn = self._cos_sin(y)
        sec = self._section(q, s, s_mid)
        u1x, u1y = self._m_to_u(layout.get(y, "bending"), c, sn, sec)
        tau1 = y[layout.offset("tau")]  # tube 1's twist
        u1z = tau1 if sec.uz is None else tau1 + sec.uz[0]
        beta1 = self.split_actuation(q)[1][0]
        X = route_samples([self.routes[i] for i in which], s - beta1)
        rx, ry, dx, dy = X[0], X[1], X[2], X[3]
        t = jnp.stack(tendon_tangent((u1x, u1y, u1z), None, rx, ry, dx, dy))
        pull = -self.tensions(q)[idx][None, :] * t / jnp.sqrt(jnp.sum(t * t, axis=0, keepdims=True))
        # (R r) x (R pull) = R (r x pull), r = (rx, ry, 0).
        body = jnp.stack([ry * pull[2], -rx * pull[2], rx * pull[1] - ry * pull[0]])
        return R @ body

    def _apply_moment(self, y, moment):
        """$m(s^+) = m(s^-) - L$ for a point moment $L$ (global frame): its bending
        part on the tubes together, its axial part on tube 1."""
        n, layout = self.num_tubes, self.state_layout
        R = layout.get(y, "R", shape=(3, 3))
        mb = transpose_times(R, moment)
        mxy = layout.get(y, "bending") - mb[:2]
        tau = layout.get(y, "tau")
        tau = tau - _first(n).astype(tau.dtype) * (mb[2] / self.torsional_stiffness[0])
        return layout.replace(y, bending=mxy, tau=tau)

    def jump(self, event, s, y, q, load):
        """Point loads as in the tubes' model; each tendon ending here adds its
        termination moment, from the state before the breakpoint (at a tie with a
        point load, the termination first)."""
        if self.early:
            first = 2 * self.num_tubes - 1  # the tubes' transitions come first
            b = self.breakpoints(q, load)
            k = event.index
            L = self._termination_moments(self.early, s, 0.5 * (b[k - 1] + b[k]), y, q)
            ends = self.tendon_end_arc_lengths(q)[np.asarray(self.early)]
            here = event.transition[first:] & (ends > 0.0)
            moment = jnp.sum(jnp.where(here[None, :], L, 0.0), axis=1)
            y_after = super().jump(event, s, y, q, load)
            return self._apply_moment(y_after, moment)
        return super().jump(event, s, y, q, load)

    def residual(self, y_end, q, load):
        """The tubes' distal conditions (eq. 5.20) with the termination moments of the
        tendons that end at the tip added to the tip moment."""
        at_tip = [i for i in range(self.num_tendons) if i not in self.early]
        if at_tip:
            b = self.breakpoints(q, load)
            L = self._termination_moments(at_tip, b[-1], 0.5 * (b[-2] + b[-1]), y_end, q)
            load = eqx.tree_at(lambda ld: ld.tip_moment, load,
                               load.tip_moment + jnp.sum(L, axis=1))
        return super().residual(y_end, q, load)

    def homotopy(self, q, load, fraction, path=0):
        """The tubes' continuation (rotations from aligned, load scaled), with the
        tensions scaled from zero alike."""
        q_tubes, scaled = super().homotopy(q, load, fraction, path)
        return jnp.concatenate([q_tubes, fraction * self.tensions(q)]), scaled

    # --- actuation -----------------------------------------------------------------------

    @property
    def actuation_spec(self) -> ActuationSpec:
        """The tubes' α and β with their rules, then one tension $\\tau_i \\ge 0$ (N)
        per tendon, 0 at rest (no upper limit: see `actuation_bounds`)."""
        m = self.num_tendons
        tension = ActuatorGroup("tension", "N", np.zeros(m), np.full(m, np.inf),
                                np.zeros(m), per="one per tendon",
                                lower_reason="tendons can only pull")
        return ActuationSpec((*tube_actuator_groups(self), tension),
                             tube_actuation_rules(self, self.num_actuators))

    def actuation_bounds(self):
        """The tubes' box, and tensions in $[0, \\tau_{max}]$ with $\\tau_{max}$ the
        tension whose termination moment alone bends tube 1 through one radian over
        its length, $E_1I_1 / (L_1 \\max_i \\|r_i(e_i)\\|)$: a scale for sampling,
        not a limit (pass explicit bounds where the hardware allows more)."""
        lo, hi = spec_of(self).box()
        arms = route_samples(self.routes, self.ends)
        arm = jnp.max(jnp.sqrt(arms[0] ** 2 + arms[1] ** 2))
        top = self.bending_stiffness[0] / (self.lengths[0] * arm)
        n = 2 * self.num_tubes
        return lo, jnp.concatenate([hi[:n], jnp.full(self.num_tendons, top)])

    def actuation_from_unit(self, unit):
        n = 2 * self.num_tubes
        lo, hi = self.actuation_bounds()
        tubes = super().actuation_from_unit(unit[:n])
        return jnp.concatenate([tubes, lo[n:] + unit[n:] * (hi[n:] - lo[n:])])

    # --- outputs -------------------------------------------------------------------------

    def tendon_paths(self, solution) -> Float[Array, "tendons nodes 3"]:
        """Tendon positions $p_i = p + R_1 r_i$ (eq. 4.9) at the solution's nodes, NaN
        beyond each tendon's end. (Tube 1's translation is read from the solution:
        its tip is at $\\ell = \\beta_1 + L_1$.)"""
        s = solution.s
        beta1 = s[-1] - self.lengths[0]
        X = jax.vmap(lambda t: route_samples(self.routes, t - beta1))(s)  # (nodes, 6, m)
        r = jnp.stack([X[:, 0], X[:, 1], jnp.zeros_like(X[:, 0])], axis=-1)
        paths = solution.position[:, None] + jnp.einsum("nij,nmj->nmi", solution.rotation, r)
        beyond = s[:, None] > beta1 + self.ends[None, :] + 1e-12
        return jnp.moveaxis(jnp.where(beyond[..., None], jnp.nan, paths), 1, 0)

    def plot_layers(self, solution):
        layers = super().plot_layers(solution)
        return layers + [
            (f"tendon {i + 1}", path) for i, path in enumerate(self.tendon_paths(solution))
        ]

    def describe(self) -> dict:
        out = super().describe()
        out["tendons"] = self.num_tendons
        out["tendon_model"] = "point_moment"
        out["tendon_ends"] = np.asarray(self.ends).tolist()
        return out


__all__ = ["ConcentricTendonRobot"]
