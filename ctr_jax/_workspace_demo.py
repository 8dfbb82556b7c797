"""The built-in robot of the workspace demo: a rod actuated by the bending moment at its
tip (the Table 5.1 concentric-tube robot is run by passing its robot file)."""

from typing import ClassVar

import jax.numpy as jnp
from jaxtyping import Array, Float

from ._core.problem import AbstractRobotModel
from ._load import Load
from .models.rod import Rod


class TipMomentRod(AbstractRobotModel):
    """A clamped [`Rod`][] whose actuation is the bending moment $[M_x, M_y]$ (base
    frame, N·m) applied at its tip, $|M_i| \\le$ `max_moment`: a two-actuator robot
    built from the rod model alone.

    **Fields:**

    - `rod`: the rod.
    - `max_moment`: the actuation limit (N·m).
    """

    rod: Rod
    max_moment: Float[Array, ""]

    # As the rod's: its segments in one scan, and its batch-last kernel (the actuation
    # enters only the distal conditions), so `solve_batch` runs the rod's rows.
    scan_segments: ClassVar[bool] = Rod.scan_segments

    @property
    def num_states(self):
        return self.rod.num_states

    @property
    def state_layout(self):
        return self.rod.state_layout

    @property
    def num_unknowns(self):
        return self.rod.num_unknowns

    @property
    def num_actuators(self):
        return 2

    def num_segments(self, load):
        return self.rod.num_segments(load)

    def transitions(self, q):
        return self.rod.transitions(q)

    def arc_length(self, q):
        return self.rod.arc_length(q)

    def initial_state(self, unknowns, q, load):
        return self.rod.initial_state(unknowns, q, load)

    def vector_field(self, s, y, q, load, segment):
        return self.rod.vector_field(s, y, q, load, segment)

    @property
    def has_rows_kernel(self):
        return self.rod.has_rows_kernel

    def segment_data(self, q, load, segment):
        return self.rod.segment_data(q, load, segment)

    def vector_field_rows(self, s, y, data):
        return self.rod.vector_field_rows(s, y, data)

    def jump(self, event, s, y, q, load):
        return self.rod.jump(event, s, y, q, load)

    def residual(self, y_end, q, load):
        zero = jnp.zeros(3, q.dtype)
        actuated = jnp.concatenate([zero, q, zero[:1]])
        return self.rod.residual(y_end, q, load) - actuated

    def residual_scale(self, q, load):
        return self.rod.residual_scale(q, load)

    def pose(self, y):
        return self.rod.pose(y)

    def actuation_bounds(self):
        ones = jnp.ones(2, self.max_moment.dtype)
        return -self.max_moment * ones, self.max_moment * ones

    def describe(self) -> dict:
        return {"type": "TipMomentRod", "length": float(self.rod.length),
                "max_moment": float(self.max_moment)}


def demo_robot():
    """`(model, load, samples, title)` of the built-in demo robot: a nitinol rod actuated
    by its tip moment, under its own weight."""
    rod = Rod.from_material(0.3, 1.0e-3, 60e9, shear_modulus=23.1e9)
    EI = float(rod.bending_torsion_stiffness[0])
    model = TipMomentRod(rod, jnp.asarray(1.5 * EI / 0.3))
    # Its own weight: nitinol (6450 kg/m³), 1 mm across, g along -z.
    load = Load(distributed_force=(0.0, 0.0, -6450 * 9.81 * 3.14159265 * 0.5e-3**2))
    return model, load, 4000, "nitinol rod actuated by its tip moment, under its weight"
