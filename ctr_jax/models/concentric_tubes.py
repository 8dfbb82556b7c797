"""Tubes of a concentric-tube robot and their precurvature (dissertation, 3.2.1).

A tube is a straight transmission of length $L_s$ followed by a precurved part of
length $L_c$. Its precurvature $u^*(\\sigma)$ is given over the curved part, as a
function of $\\sigma \\in [0, L_c]$, the arc length measured from where the curved part
begins; the straight part has $u^* = 0$.
"""

import abc

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .._custom_types import Vec3
from ._sections import circular_section, shear_modulus_of


def _f(x):
    return jnp.asarray(x, dtype=jnp.result_type(float))


class AbstractPrecurvature(eqx.Module):
    """The precurvature $u^*(\\sigma)$ of a tube's curved part (1/m, local frame)."""

    @abc.abstractmethod
    def __call__(self, sigma) -> Vec3:
        """$u^*$ at $\\sigma$ (m from the start of the curved part)."""

    def derivative(self, sigma) -> Vec3:
        """$du^*/d\\sigma$ (used by the curvature-state form, eq. 3.54)."""
        return jax.jvp(self.__call__, (sigma,), (jnp.ones_like(sigma),))[1]


class ConstantPrecurvature(AbstractPrecurvature):
    """$u^* = [\\kappa, 0, 0]$: a circular arc bending about the tube's local x axis.

    **Arguments:** `curvature`: κ (1/m).
    """

    curvature: Float[Array, ""]

    def __init__(self, curvature):
        self.curvature = _f(curvature)

    def __call__(self, sigma):
        zero = jnp.zeros_like(sigma)
        return jnp.stack([self.curvature + zero, zero, zero])

    def derivative(self, sigma):
        return jnp.zeros(3, dtype=jnp.result_type(sigma, self.curvature))


class PolynomialPrecurvature(AbstractPrecurvature):
    """$u^*_j(\\sigma) = \\sum_k c_{jk} \\sigma^k$ for each component $j = x, y, z$.

    **Arguments:** `coefficients`: shape (3, degree + 1), constant term first (1/m,
    1/m², …).
    """

    coefficients: Float[Array, "3 terms"]

    def __init__(self, coefficients):
        c = _f(coefficients)
        if c.ndim != 2 or c.shape[0] != 3 or c.shape[1] < 1:
            raise ValueError(
                f"polynomial precurvature coefficients must have shape (3, terms), got {c.shape}"
            )
        self.coefficients = c

    def __call__(self, sigma):
        # Horner's scheme, highest power first.
        c = self.coefficients
        acc = c[:, -1] + jnp.zeros_like(sigma)
        for k in range(c.shape[1] - 2, -1, -1):
            acc = acc * sigma + c[:, k]
        return acc


class TabulatedPrecurvature(AbstractPrecurvature):
    """$u^*(\\sigma)$ interpolated linearly between samples (e.g. measured curvature,
    as in the experiment of 3.5); held constant beyond the first and last sample.

    **Arguments:** `arc_lengths`: increasing σ of the samples (m), shape (S,);
    `values`: $u^*$ at the samples (1/m), shape (S, 3).
    """

    arc_lengths: Float[Array, " S"]
    values: Float[Array, "S 3"]

    def __init__(self, arc_lengths, values):
        s, v = _f(arc_lengths), _f(values)
        if s.ndim != 1 or s.shape[0] < 2:
            raise ValueError(f"tabulated precurvature needs at least 2 samples, got {s.shape}")
        if v.shape != (s.shape[0], 3):
            raise ValueError(
                f"tabulated precurvature values must have shape ({s.shape[0]}, 3), got {v.shape}"
            )
        if not np.all(np.diff(np.asarray(s)) > 0):
            raise ValueError(
                f"tabulated precurvature arc lengths must increase, got {np.asarray(s).tolist()}"
            )
        self.arc_lengths, self.values = s, v

    def __call__(self, sigma):
        return jnp.stack(
            [jnp.interp(sigma, self.arc_lengths, self.values[:, j]) for j in range(3)]
        )


class Tube(eqx.Module):
    """One tube (or wire) of a concentric-tube robot.

    **Fields:**

    - `outer_diameter`, `inner_diameter` (m; 0 for a solid wire).
    - `youngs_modulus` $E$, `shear_modulus` $G$ (Pa).
    - `straight_length` $L_s$, `curved_length` $L_c$ (m); the tube's length is
      $L = L_s + L_c$.
    - `precurvature`: an [`AbstractPrecurvature`][] of the curved part.

    Build one with [`Tube.from_material`][] (which also takes a Poisson ratio).
    """

    outer_diameter: Float[Array, ""]
    inner_diameter: Float[Array, ""]
    youngs_modulus: Float[Array, ""]
    shear_modulus: Float[Array, ""]
    straight_length: Float[Array, ""]
    curved_length: Float[Array, ""]
    precurvature: AbstractPrecurvature

    @classmethod
    def from_material(
        cls,
        *,
        outer_diameter: float,
        inner_diameter: float = 0.0,
        straight_length: float,
        curved_length: float,
        youngs_modulus: float,
        shear_modulus: float | None = None,
        poisson_ratio: float | None = None,
        curvature: float | None = None,
        precurvature: AbstractPrecurvature | None = None,
    ) -> "Tube":
        """A tube from its dimensions and material.

        **Arguments:** the fields above; exactly one of `shear_modulus` and
        `poisson_ratio` ($G = E / (2(1 + \\nu))$); exactly one of `curvature` (κ,
        1/m, for $u^* = [\\kappa, 0, 0]$) and `precurvature`.

        Raises `ValueError` naming the value for a non-physical tube.
        """
        for name, value in (
            ("outer_diameter", outer_diameter),
            ("youngs_modulus", youngs_modulus),
        ):
            if not value > 0:
                raise ValueError(f"{name} = {value!r}: must be positive")
        if not 0 <= inner_diameter < outer_diameter:
            raise ValueError(
                f"inner_diameter = {inner_diameter!r}: must lie in [0, outer_diameter = "
                f"{outer_diameter!r})"
            )
        for name, value in (
            ("straight_length", straight_length),
            ("curved_length", curved_length),
        ):
            if not value >= 0:
                raise ValueError(f"{name} = {value!r}: must be non-negative")
        if not straight_length + curved_length > 0:
            raise ValueError("straight_length + curved_length must be positive")
        if (curvature is None) == (precurvature is None):
            raise ValueError("give exactly one of curvature and precurvature")
        if precurvature is None:
            precurvature = ConstantPrecurvature(curvature)
        G = shear_modulus_of(youngs_modulus, shear_modulus, poisson_ratio)
        if not float(G) > 0:
            raise ValueError(f"shear_modulus = {float(G)!r}: must be positive")
        return cls(
            outer_diameter=_f(outer_diameter),
            inner_diameter=_f(inner_diameter),
            youngs_modulus=_f(youngs_modulus),
            shear_modulus=G,
            straight_length=_f(straight_length),
            curved_length=_f(curved_length),
            precurvature=precurvature,
        )

    @property
    def length(self) -> Float[Array, ""]:
        """$L = L_s + L_c$ (m)."""
        return self.straight_length + self.curved_length

    @property
    def second_moment(self) -> Float[Array, ""]:
        """$I = \\pi (D^4 - d^4)/64$ (m⁴); the polar moment is $J = 2I$."""
        return circular_section(self.outer_diameter, self.inner_diameter)[1]

    @property
    def bending_stiffness(self) -> Float[Array, ""]:
        """$EI$ (N·m²)."""
        return self.youngs_modulus * self.second_moment

    @property
    def torsional_stiffness(self) -> Float[Array, ""]:
        """$GJ = 2 G I$ (N·m²)."""
        return 2.0 * self.shear_modulus * self.second_moment
