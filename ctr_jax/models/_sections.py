"""Cross-section properties of circular rods and tubes."""

import jax.numpy as jnp


def circular_section(outer_diameter, inner_diameter=0.0):
    """Area $A$ and second moment $I$ of a solid or annular circular section.

    $A = \\pi (D^4 - d^4)/(4 (D^2 + d^2))$ written as $\\pi (D^2 - d^2)/4$, and
    $I = \\pi (D^4 - d^4)/64$; the polar moment is $J = 2I$.
    """
    D = jnp.asarray(outer_diameter, dtype=jnp.result_type(float))
    d = jnp.asarray(inner_diameter, dtype=jnp.result_type(float))
    area = jnp.pi * (D**2 - d**2) / 4.0
    second_moment = jnp.pi * (D**4 - d**4) / 64.0
    return area, second_moment


def shear_modulus_of(youngs_modulus, shear_modulus=None, poisson_ratio=None):
    """$G$ given directly, or from $E$ and Poisson's ratio, $G = E / (2 (1 + \\nu))$."""
    if (shear_modulus is None) == (poisson_ratio is None):
        raise ValueError("give exactly one of shear_modulus and poisson_ratio")
    if shear_modulus is not None:
        return jnp.asarray(shear_modulus, dtype=jnp.result_type(float))
    return jnp.asarray(youngs_modulus, dtype=jnp.result_type(float)) / (
        2.0 * (1.0 + poisson_ratio)
    )
