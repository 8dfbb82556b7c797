"""Cosserat rod statics (dissertation, chapter 2).

The state is $y = [p, R, n, m]$ with the internal force $n$ and moment $m$ in the
global frame (eq. 2.15):

$$p' = R v,\\quad R' = R \\hat u,\\quad n' = -f,\\quad m' = -p' \\times n - l,$$

$u = K_{BT}^{-1} R^T m + u^*$ and, with shear and extension, $v = K_{SE}^{-1} R^T n +
v^*$; the Kirchhoff rod (eq. 2.16) has $v = v^* = e_3$. The base is clamped at the
base pose; the distal conditions are $n(\\ell) = F_\\ell$, $m(\\ell) = L_\\ell$.
"""

import dataclasses
from typing import ClassVar, Literal, NamedTuple

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .._core.problem import AbstractRobotModel, Segment
from .._core.state import StateLayout
from .._load import Load
from ..lie import (
    cross,
    rotation_tangents,
    times,
    times_hat,
    times_hat_rows,
    transpose_times,
)
from ._sections import circular_section, shear_modulus_of

ROD_STATE = StateLayout(p=3, R=9, n=3, m=3)
"""The rod's state $y = [p, R, n, m]$: position, rotation (row-major), internal force
and moment (global frame). The tendon robot's state is the same."""


class Rod(AbstractRobotModel):
    """A single elastic rod, clamped at its base, under tip, point and distributed loads.

    **Fields:**

    - `length`: $\\ell$ (m).
    - `bending_torsion_stiffness`: diagonal of $K_{BT}$, $[EI_{xx}, EI_{yy}, GJ]$
      (N·m²).
    - `shear_extension_stiffness`: diagonal of $K_{SE}$, $[GA, GA, EA]$ (N).
    - `section_lengths`: lengths of the reference-shape sections, base first (m);
      they add up to `length`.
    - `section_curvatures`: constant reference curvature $u^*$ of each section (1/m),
      shape (sections, 3); `[κ, 0, 0]` bends about the local x axis.
    - `weight_per_length`: the rod's own distributed force, global frame (N/m).
    - `base_position`, `base_rotation`: the pose $g(0)$ of the clamped base.
    - `shear_extension`: `True` for the Cosserat rod (eq. 2.15), `False` for the
      Kirchhoff rod (eq. 2.16). Static.

    Build one from materials and dimensions with [`Rod.from_material`][].
    """

    length: Float[Array, ""]
    bending_torsion_stiffness: Float[Array, "3"]
    shear_extension_stiffness: Float[Array, "3"]
    section_lengths: Float[Array, " sections"]
    section_curvatures: Float[Array, "sections 3"]
    weight_per_length: Float[Array, "3"]
    base_position: Float[Array, "3"]
    base_rotation: Float[Array, "3 3"]
    shear_extension: bool = eqx.field(static=True, default=False)

    scan_segments: ClassVar[bool] = True

    @classmethod
    def from_material(
        cls,
        length: float,
        outer_diameter: float,
        youngs_modulus: float,
        *,
        inner_diameter: float = 0.0,
        shear_modulus: float | None = None,
        poisson_ratio: float | None = None,
        model: Literal["kirchhoff", "cosserat"] = "kirchhoff",
        weight_per_length=(0.0, 0.0, 0.0),
        sections=None,
        base_position=(0.0, 0.0, 0.0),
        base_rotation=None,
    ) -> "Rod":
        """A rod of circular (solid or annular) section.

        **Arguments:**

        - `length`, `outer_diameter`, `inner_diameter` (m); `youngs_modulus` (Pa);
          exactly one of `shear_modulus` (Pa) and `poisson_ratio`.
        - `model`: `"kirchhoff"` (no shear or extension) or `"cosserat"`.
        - `sections`: optional list of `(length, curvature_vector)` pairs for a piecewise
          constant-curvature reference shape, base first; the rod is straight beyond
          the last one. Default: straight.
        - `base_position`, `base_rotation`: base pose (default identity).
        """
        if model not in ("kirchhoff", "cosserat"):
            raise ValueError(f"model must be 'kirchhoff' or 'cosserat', got {model!r}")
        if not (outer_diameter > 0):
            raise ValueError(f"outer_diameter must be positive, got {outer_diameter}")
        if not (0 <= inner_diameter < outer_diameter):
            raise ValueError(
                f"inner_diameter must lie in [0, outer_diameter), got {inner_diameter}"
            )
        if not (length > 0):
            raise ValueError(f"length must be positive, got {length}")
        E = jnp.asarray(youngs_modulus, dtype=jnp.result_type(float))
        G = shear_modulus_of(E, shear_modulus, poisson_ratio)
        area, second_moment = circular_section(outer_diameter, inner_diameter)
        lengths, curvatures = _sections_array(length, sections)
        return cls(
            length=jnp.asarray(length, dtype=jnp.result_type(float)),
            bending_torsion_stiffness=jnp.stack(
                [E * second_moment, E * second_moment, 2.0 * G * second_moment]
            ),
            shear_extension_stiffness=jnp.stack([G * area, G * area, E * area]),
            section_lengths=lengths,
            section_curvatures=curvatures,
            weight_per_length=jnp.asarray(weight_per_length, dtype=jnp.result_type(float)),
            base_position=jnp.asarray(base_position, dtype=jnp.result_type(float)),
            base_rotation=jnp.eye(3)
            if base_rotation is None
            else jnp.asarray(base_rotation, dtype=jnp.result_type(float)),
            shear_extension=(model == "cosserat"),
        )

    # --- structure -----------------------------------------------------------------------

    @property
    def num_states(self) -> int:
        return ROD_STATE.size

    @property
    def state_layout(self) -> StateLayout:
        """[`ROD_STATE`][]: $y = [p, R, n, m]$."""
        return ROD_STATE

    @property
    def num_unknowns(self) -> int:
        return 6

    @property
    def num_actuators(self) -> int:
        return 0

    def num_segments(self, load: Load) -> int:
        return self.section_lengths.shape[0] + load.num_point_loads

    # --- the problem ---------------------------------------------------------------------

    def _section_ends(self):
        return jnp.cumsum(self.section_lengths)

    def transitions(self, q):
        """The section boundaries."""
        del q
        return self._section_ends()[:-1]

    def arc_length(self, q):
        del q
        return self.length

    def initial_state(self, unknowns, q, load):
        # y_u = [n(0); m(0)] is the span of the blocks n and m, at the end of the state.
        return jnp.concatenate([self.base_position, self.base_rotation.reshape(9), unknowns])

    def _precurvature(self, s_mid):
        ends = self._section_ends()
        index = jnp.sum(s_mid > ends[:-1])
        return self.section_curvatures[index]

    def strains(self, y, s_mid):
        """Body-frame $v$ and $u$ from the state (constitutive law, eq. 2.12)."""
        R = ROD_STATE.get(y, "R", shape=(3, 3))
        n, m = ROD_STATE.get(y, "n"), ROD_STATE.get(y, "m")
        return self.constitutive_strains(R, n, m, self._precurvature(s_mid))

    def constitutive_strains(self, R, n, m, u_star):
        """Body-frame $v = K_{se}^{-1} R^T n + e_3$ and $u = K_{bt}^{-1} R^T m + u^*$
        (eq. 2.12; $v = e_3$ without shear and extension) from the internal force and
        moment in the global frame and the precurvature `u_star` there. The one
        constitutive law of the rod, which the tendon robot reads too."""
        u = transpose_times(R, m) / self.bending_torsion_stiffness + u_star
        if self.shear_extension:
            v = transpose_times(R, n) / self.shear_extension_stiffness + jnp.array(
                [0.0, 0.0, 1.0]
            )
        else:
            v = jnp.array([0.0, 0.0, 1.0], dtype=u.dtype)
        return v, u

    def vector_field(self, s, y, q, load, segment: Segment):
        R = ROD_STATE.get(y, "R", shape=(3, 3))
        n = ROD_STATE.get(y, "n")
        v, u = self.strains(y, segment.midpoint)
        # Products written out (see `ctr_jax.lie.times`): this runs ~10^4 times a solve.
        dp = times(R, v) if self.shear_extension else R[:, 2]
        dR = times_hat(R, u[0], u[1], u[2])
        f = load.distributed_force + self.weight_per_length
        dn = -f
        dm = -cross(dp, n) - load.distributed_moment
        return ROD_STATE.pack(p=dp, R=dR, n=dn, m=dm)

    # --- the batch-last kernel -------------------------------------------------------------

    @property
    def has_rows_kernel(self) -> bool:
        # Every option of the rod has its rows; a subclass that changes the vector field
        # is integrated vmapped unless it says otherwise.
        return type(self).vector_field is Rod.vector_field

    def segment_data(self, q, load, segment) -> "RodSegmentData":
        """The constants of `segment` for `vector_field_rows` (one sample): every option
        of the rod (shear and extension, precurvature, distributed and own-weight
        loads) enters through them; point loads are jumps."""
        del q
        f = load.distributed_force + self.weight_per_length
        return RodSegmentData(
            bending_inverse=1.0 / self.bending_torsion_stiffness,
            precurvature=self._precurvature(segment.midpoint),
            shear_inverse=(1.0 / self.shear_extension_stiffness
                           if self.shear_extension else None),
            force_rate=-f,
            moment_rate=-load.distributed_moment,
        )

    def vector_field_rows(self, s, y, data: "RodSegmentData"):
        """`vector_field` on the entries of the state (`y` a list of 18 rows of one
        shape, `(batch,)` in a batch-last integration; see
        `ctr_jax._core.integrate.integrate_batch`), the 3×3 products written out (`R`
        row-major). The same equations in another layout (`tests/test_batch.py` pins
        the two equal)."""
        del s
        R, n, m = ROD_STATE.get(y, "R"), ROD_STATE.get(y, "n"), ROD_STATE.get(y, "m")
        kb, us = data.bending_inverse, data.precurvature
        # u = K_BT^{-1} R^T m + u*
        ux, uy, uz = (
            (R[j] * m[0] + R[3 + j] * m[1] + R[6 + j] * m[2]) * kb[j] + us[j]
            for j in range(3)
        )
        if self.shear_extension:
            # v = K_SE^{-1} R^T n + e3, p' = R v
            ks = data.shear_inverse
            vx, vy, vz = (
                (R[j] * n[0] + R[3 + j] * n[1] + R[6 + j] * n[2]) * ks[j]
                for j in range(3)
            )
            vz = vz + 1.0
            dp = [R[3 * i] * vx + R[3 * i + 1] * vy + R[3 * i + 2] * vz for i in range(3)]
        else:
            dp = [R[2], R[5], R[8]]
        # m' = -p' × n - l
        ml = data.moment_rate
        dm = [
            (dp[2] * n[1] - dp[1] * n[2]) + ml[0],
            (dp[0] * n[2] - dp[2] * n[0]) + ml[1],
            (dp[1] * n[0] - dp[0] * n[1]) + ml[2],
        ]
        fr = data.force_rate
        return [*dp, *times_hat_rows(R, ux, uy, uz), fr[0], fr[1], fr[2], *dm]

    def jump(self, event, s, y, q, load):
        force, moment = event.point_wrench(load)
        # Equilibrium of an element around s: n(s+) = n(s-) - F, m(s+) = m(s-) - L.
        return ROD_STATE.add(y, n=-force, m=-moment)

    def residual(self, y_end, q, load):
        return jnp.concatenate([ROD_STATE.get(y_end, "n") - load.tip_force,
                                ROD_STATE.get(y_end, "m") - load.tip_moment])

    def residual_scale(self, q, load):
        EI = self.bending_torsion_stiffness[0]
        force = EI / self.length**2
        moment = EI / self.length
        return jnp.concatenate([jnp.full(3, force), jnp.full(3, moment)])

    def stability_model(self) -> "Rod":
        """The shear-extensible rod (eq. 2.15) with this rod's stiffnesses: the
        Kirchhoff rod's inextensibility makes the clamped-clamped conjugate-point
        test degenerate on straight parts (their ends cannot move axially). Both take
        the base wrench as unknowns; critical loads differ by $O(P/EA)$."""
        if self.shear_extension:
            return self
        return dataclasses.replace(self, shear_extension=True)

    def stability_coordinates(self, s, states, tangents, q, load):
        """$[\\delta p;\\ \\mathrm{vee}(\\delta R\\,R^T)]$, base frame: dual by virtual
        work to the residual's spatial force and moment about the tip."""
        R = ROD_STATE.get(states, "R", shape=(3, 3))
        dR = tangents[:, ROD_STATE.slice("R"), :].reshape(tangents.shape[0], 3, 3, -1)
        dp = tangents[:, ROD_STATE.slice("p"), :]
        return jnp.concatenate([dp, rotation_tangents(R, dR)], axis=1)

    def describe(self) -> dict:
        return {
            "type": "Rod",
            "length": float(self.length),
            "bending_torsion_stiffness": np.asarray(self.bending_torsion_stiffness).tolist(),
            "shear_extension": bool(self.shear_extension),
            "shear_extension_stiffness": np.asarray(self.shear_extension_stiffness).tolist(),
            "section_lengths": np.asarray(self.section_lengths).tolist(),
            "section_curvatures": np.asarray(self.section_curvatures).tolist(),
            "weight_per_length": np.asarray(self.weight_per_length).tolist(),
            "base_position": np.asarray(self.base_position).tolist(),
        }

    def pose(self, y):
        return ROD_STATE.get(y, "p"), ROD_STATE.get(y, "R", shape=(3, 3))

    def default_integrator(self):
        """32 RK4 steps per segment: ≤ 1 µm max tip error on the built-in rods up to
        a transverse tip load of $PL^2/EI = 10$ (20 steps: 0.6 µm) and on the buckled
        cantilever beyond its Euler load (a tip turned by ~130°; 20 steps: 3.0 µm,
        32: 0.45 µm by the $h^4$ rule, `tests/test_stability.py` against the elastica),
        against RK4 at 256 steps (`benchmarks/accuracy.py`)."""
        from .._core.integrate import FixedStep

        return FixedStep(steps_per_segment=32)

    # --- outputs ---------------------------------------------------------------------------

    def internal_wrench(self, states):
        """Internal force $n$ and moment $m$ (global frame) at the solution's nodes."""
        return ROD_STATE.get(states, "n"), ROD_STATE.get(states, "m")


class RodSegmentData(NamedTuple):
    """What the rod's `vector_field_rows` needs from one segment, each of shape (3,)
    for one sample (xyz first, any batch axes after it)."""

    bending_inverse: Array  # 1 / diag K_BT
    precurvature: Array  # u* of the segment's section
    shear_inverse: Array | None  # 1 / diag K_SE (None for the Kirchhoff rod)
    force_rate: Array  # n' = -(f + the rod's weight per length)
    moment_rate: Array  # -l (the part of m' that is not -p' × n)


def _sections_array(length, sections):
    if not sections:
        return (
            jnp.asarray([length], dtype=jnp.result_type(float)),
            jnp.zeros((1, 3), jnp.result_type(float)),
        )
    lengths = [float(sec[0]) for sec in sections]
    curvatures = [np.asarray(sec[1], dtype=float).reshape(3) for sec in sections]
    total = sum(lengths)
    if any(not (x > 0) for x in lengths):
        raise ValueError(f"section lengths must be positive, got {lengths}")
    if total > length * (1 + 1e-12):
        raise ValueError(
            f"section lengths add up to {total} m, more than the rod length {length} m"
        )
    if total < length * (1 - 1e-12):
        lengths.append(length - total)
        curvatures.append(np.zeros(3))
    else:
        lengths[-1] += length - total
    return (
        jnp.asarray(lengths, dtype=jnp.result_type(float)),
        jnp.asarray(np.stack(curvatures), dtype=jnp.result_type(float)),
    )
