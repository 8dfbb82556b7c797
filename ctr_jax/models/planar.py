"""The planar tendon-robot model of §5.4.2: an elastica in the plane driven by torques.

A backbone of bending stiffness $EI$ and length $L$ lies in the $xy$-plane, clamped at
the origin along $x$. Actuator torques $\\tau_k$ act at arc lengths
$s_1 < \\dots < s_n = L$ (the dissertation's robot: $\\tau_1$ at $L/2$, $\\tau_2$ at the
tip), an external force $F = (F_x, F_y)$ and moment $L_z$ at the tip. No shear or
extension. With the tangent angle $\\theta$ and curvature $u = d\\theta/ds$ (eqs.
5.35–5.38, a uniform distributed force $f$ and moment $l_z$ added):

$$x' = \\cos\\theta,\\quad y' = \\sin\\theta,\\quad \\theta' = u,\\quad
EI\\,u' = n_x \\sin\\theta - n_y \\cos\\theta - l_z,\\quad n(s) = F + f\\,(L - s),$$

with $x(0) = y(0) = \\theta(0) = 0$, the jumps $u^+(s_k) = u^-(s_k) - \\tau_k/EI$ and
$EI\\,u(L) = \\tau_n + L_z$ (eq. 5.39). The shooting unknown is $u(0)$.

Out-of-plane load components ($F_z$, $L_x$, $L_y$, $f_z$, $l_x$, $l_y$) do not enter
the planar model; point loads are not supported (a `ValueError` at trace time).
"""

import math
from typing import ClassVar

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .._core.actuation import ActuationSpec, ActuatorGroup, numpy_if_concrete
from .._core.problem import AbstractRobotModel, Segment
from .._core.state import StateLayout
from ..lie import rot_z

PLANAR_STATE = StateLayout(x=1, y=1, theta=1, u=1)
"""The planar robot's state $[x, y, \\theta, u]$: position in the plane, tangent angle
and curvature."""
_X, _Y, _THETA, _U = (PLANAR_STATE.offset(name) for name in PLANAR_STATE.names)


class PlanarTendonRobot(AbstractRobotModel):
    """The planar robot of §5.4.2 (see the module docstring for the equations).

    **Fields:**

    - `length`: $L$ (m).
    - `bending_stiffness`: $EI$ (N·m²).
    - `torque_arc_lengths`: $s_1 < \\dots < s_n$ where the actuator torques act
      (m); the last is the tip. Static.
    - `max_torque`: actuation bound $|\\tau_k| \\le$ this (N·m), for workspace sampling
      and control.

    Actuation $q = (\\tau_1, \\dots, \\tau_n)$ in N·m. The pose is
    $p = (x, y, 0)$, $R = R_z(\\theta)$; `ctr_jax.sensing.pose_vector(p, R, "planar")` gives
    $(x, y, \\theta)$.
    """

    length: Float[Array, ""]
    bending_stiffness: Float[Array, ""]
    max_torque: Float[Array, ""]
    torque_fractions: tuple[float, ...] = eqx.field(static=True)

    scan_segments: ClassVar[bool] = True

    def __init__(self, length, bending_stiffness, *, torque_arc_lengths=None,
                 max_torque=0.2):
        length_f = float(length)
        if not length_f > 0.0:
            raise ValueError(f"length = {length!r}: must be positive")
        if not float(bending_stiffness) > 0.0:
            raise ValueError(f"bending_stiffness = {bending_stiffness!r}: must be positive")
        if not float(max_torque) > 0.0:
            raise ValueError(f"max_torque = {max_torque!r}: must be positive")
        if torque_arc_lengths is None:
            torque_arc_lengths = (0.5 * length_f, length_f)
        s = [float(v) for v in torque_arc_lengths]
        if not s:
            raise ValueError("torque_arc_lengths: at least one torque (at the tip) is needed")
        if any(b <= a for a, b in zip([0.0] + s, s)):
            raise ValueError(
                f"torque_arc_lengths = {s}: must be increasing and positive"
            )
        if not math.isclose(s[-1], length_f, rel_tol=1e-12):
            raise ValueError(
                f"torque_arc_lengths = {s}: the last torque acts at the tip "
                f"(s = length = {length_f})"
            )
        self.length = jnp.asarray(length_f)
        self.bending_stiffness = jnp.asarray(float(bending_stiffness))
        self.max_torque = jnp.asarray(float(max_torque))
        self.torque_fractions = tuple(v / length_f for v in s)

    @classmethod
    def from_material(cls, length, diameter, youngs_modulus, **kwargs):
        """A solid round backbone: $EI = E\\pi d^4/64$."""
        EI = float(youngs_modulus) * math.pi * float(diameter) ** 4 / 64.0
        return cls(length, EI, **kwargs)

    # --- structure -----------------------------------------------------------------

    @property
    def num_states(self):
        return PLANAR_STATE.size

    @property
    def state_layout(self) -> StateLayout:
        """[`PLANAR_STATE`][]: $[x, y, \\theta, u]$."""
        return PLANAR_STATE

    @property
    def num_unknowns(self):
        return 1

    @property
    def num_actuators(self):
        return len(self.torque_fractions)

    def num_segments(self, load):
        if load.num_point_loads:
            raise ValueError("PlanarTendonRobot: point loads are not supported")
        return len(self.torque_fractions)

    # --- the problem ------------------------------------------------------------------

    def breakpoints(self, q, load):
        del q, load
        return self.length * jnp.asarray((0.0, *self.torque_fractions))

    def initial_state(self, unknowns, q, load):
        z = jnp.zeros((), unknowns.dtype)
        return jnp.stack([z, z, z, unknowns[0]])

    def _internal_force(self, s, load):
        n = load.tip_force + load.distributed_force * (self.length - s)
        return n[0], n[1]

    def vector_field(self, s, y, q, load, segment: Segment):
        del q, segment
        theta, u = y[_THETA], y[_U]
        c, sn = jnp.cos(theta), jnp.sin(theta)
        nx, ny = self._internal_force(s, load)
        du = (nx * sn - ny * c - load.distributed_moment[2]) / self.bending_stiffness
        return jnp.stack([c, sn, u, du])

    def jump(self, event, s, y, q, load):
        del s, load
        k = event.index
        # Breakpoint k (1 <= k < n) is where torque k acts (q[k - 1]).
        return y.at[_U].add(-q[k - 1] / self.bending_stiffness)

    def residual(self, y_end, q, load):
        return jnp.stack([
            y_end[_U] - (q[-1] + load.tip_moment[2]) / self.bending_stiffness
        ])

    def residual_scale(self, q, load):
        del q, load
        return jnp.ones(1) / self.length

    def stability_coordinates(self, s, states, tangents, q, load):
        """$\\delta\\theta$ (the residual is the tip curvature, $EI$ times the moment
        dual to θ)."""
        del s, states, q, load
        return tangents[:, PLANAR_STATE.slice("theta"), :]

    def initial_guess(self, q, load):
        # The base moment of the straight robot: every torque, the tip moment and the
        # tip force's moment about the base.
        m0 = jnp.sum(q) + load.tip_moment[2] + self.length * load.tip_force[1]
        return jnp.stack([m0 / self.bending_stiffness])

    def pose(self, y):
        return (jnp.stack([y[_X], y[_Y], jnp.zeros_like(y[_X])]),
                rot_z(jnp.cos(y[_THETA]), jnp.sin(y[_THETA])))

    def default_integrator(self):
        from .._core.integrate import FixedStep

        return FixedStep(steps_per_segment=32)

    # --- actuation --------------------------------------------------------------------

    @property
    def actuation_spec(self) -> ActuationSpec:
        """One torque per actuator (N·m), limited to $\\pm$`max_torque`, 0 at rest."""
        n = self.num_actuators
        top = numpy_if_concrete(self.max_torque) * np.ones(n)
        group = ActuatorGroup("torque", "N*m", -top, top, np.zeros(n), label="tau_{i}",
                              per="one per actuator")
        return ActuationSpec((group,))

    def describe(self) -> dict:
        return {
            "type": "PlanarTendonRobot",
            "length": float(self.length),
            "bending_stiffness": float(self.bending_stiffness),
            "torque_arc_lengths": [f * float(self.length) for f in self.torque_fractions],
        }


def dissertation_robot() -> PlanarTendonRobot:
    """The prototype of §5.4.3: a spring-steel backbone (ASTM A228), $L$ = 242 mm,
    $d$ = 0.8 mm, $E$ = 210 GPa ($EI \\approx$ 0.0042 N·m²), $\\tau_1$ at $L/2$ and
    $\\tau_2$ at the tip."""
    return PlanarTendonRobot.from_material(0.242, 0.8e-3, 210e9)


__all__ = ["PLANAR_STATE", "PlanarTendonRobot", "dissertation_robot"]
