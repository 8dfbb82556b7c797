"""Array shape aliases used in signatures across the package."""

from jaxtyping import Array, ArrayLike, Bool, Float, Int  # noqa: F401

Scalar = Float[Array, ""]
Vec3 = Float[Array, "3"]
Vec6 = Float[Array, "6"]
Mat3 = Float[Array, "3 3"]
Mat4 = Float[Array, "4 4"]
Mat6 = Float[Array, "6 6"]
State = Float[Array, " state"]
Unknowns = Float[Array, " unknowns"]
Actuation = Float[Array, " actuation"]
