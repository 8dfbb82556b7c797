"""External loads, shared by every model."""

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float


def _as_float(x, shape, name):
    arr = jnp.asarray(x, dtype=jnp.result_type(float))
    if arr.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")
    return arr


class Load(eqx.Module):
    """External loads on a robot, all in the base (global) frame, SI units.

    **Arguments:**

    - `tip_force`: force $F_\\ell$ at the distal end (N), shape (3,).
    - `tip_moment`: moment $L_\\ell$ at the distal end (N·m), shape (3,).
    - `distributed_force`: force per unit length $f$ (N/m), constant along the robot,
      shape (3,). A robot's own weight per length is added by the model.
    - `distributed_moment`: moment per unit length $l$ (N·m/m), shape (3,).
    - `point_arc_lengths`: arc lengths $s_j$ of point loads along the robot (m), shape
      (P,). Their number is structure (static); their values are data.
    - `point_forces`, `point_moments`: the point loads, shape (P, 3).

    All fields are arrays, so a load can be batched with `jax.vmap` and differentiated.
    """

    tip_force: Float[Array, "3"]
    tip_moment: Float[Array, "3"]
    distributed_force: Float[Array, "3"]
    distributed_moment: Float[Array, "3"]
    point_arc_lengths: Float[Array, " P"]
    point_forces: Float[Array, "P 3"]
    point_moments: Float[Array, "P 3"]

    def __init__(
        self,
        tip_force: ArrayLike = (0.0, 0.0, 0.0),
        tip_moment: ArrayLike = (0.0, 0.0, 0.0),
        distributed_force: ArrayLike = (0.0, 0.0, 0.0),
        distributed_moment: ArrayLike = (0.0, 0.0, 0.0),
        point_arc_lengths: ArrayLike = (),
        point_forces: ArrayLike | None = None,
        point_moments: ArrayLike | None = None,
    ):
        self.tip_force = jnp.asarray(tip_force, dtype=jnp.result_type(float))
        self.tip_moment = jnp.asarray(tip_moment, dtype=jnp.result_type(float))
        self.distributed_force = jnp.asarray(
            distributed_force, dtype=jnp.result_type(float)
        )
        self.distributed_moment = jnp.asarray(
            distributed_moment, dtype=jnp.result_type(float)
        )
        s = jnp.asarray(point_arc_lengths, dtype=jnp.result_type(float))
        if s.ndim != 1:
            raise ValueError(
                f"point_arc_lengths must be one-dimensional, got shape {s.shape}"
            )
        n = s.shape[0]
        zeros = jnp.zeros((n, 3), s.dtype)
        self.point_arc_lengths = s
        self.point_forces = (
            zeros if point_forces is None else _as_float(point_forces, (n, 3), "point_forces")
        )
        self.point_moments = (
            zeros
            if point_moments is None
            else _as_float(point_moments, (n, 3), "point_moments")
        )
        for name in ("tip_force", "tip_moment", "distributed_force", "distributed_moment"):
            shape = getattr(self, name).shape
            if shape[-1:] != (3,):
                raise ValueError(f"{name} must have shape (3,), got {shape}")

    @property
    def num_point_loads(self) -> int:
        return self.point_arc_lengths.shape[-1]

    @property
    def tip_wrench(self) -> Float[Array, "6"]:
        """$[F_\\ell; L_\\ell]$, the tip wrench (force first)."""
        return jnp.concatenate([self.tip_force, self.tip_moment], axis=-1)

    def with_tip_wrench(self, wrench: Float[Array, "6"]) -> "Load":
        """This load with the tip wrench replaced by `wrench` = [F; L]."""
        return eqx.tree_at(
            lambda ld: (ld.tip_force, ld.tip_moment), self, (wrench[:3], wrench[3:])
        )

    def scaled(self, factor) -> "Load":
        """Every load multiplied by `factor` (positions of point loads unchanged)."""
        fields = (
            "tip_force",
            "tip_moment",
            "distributed_force",
            "distributed_moment",
            "point_forces",
            "point_moments",
        )
        return eqx.tree_at(
            lambda ld: tuple(getattr(ld, f) for f in fields),
            self,
            tuple(getattr(self, f) * factor for f in fields),
        )
