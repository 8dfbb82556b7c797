"""Reference values for the planar elastica: an inextensible cantilever with a tip
load P perpendicular to its undeformed axis, in closed form (elliptic integrals).

With θ(s) the tangent angle from the undeformed axis (z) towards the load (x),
$EI θ'' = -P \\cos θ$, θ(0) = 0, θ'(L) = 0. In ψ = π/2 + θ this is the pendulum
$ψ'' = -(P/EI) \\sin ψ$ with amplitude ψ_m = π/2 + φ (φ = θ(L)). With
k = sin(ψ_m/2), sin(ψ/2) = k sin ζ and ζ_0 = arcsin(1/(√2 k)):

$$L\\sqrt{P/EI} = K(k) - F(ζ_0, k),$$
$$x_L \\sqrt{P/EI} = [2E(ζ, k) - F(ζ, k)]_{ζ_0}^{π/2} \\text{ with a minus sign},\\quad
z_L = \\sqrt{2 EI \\sin φ / P}.$$
"""

import numpy as np
from scipy.optimize import brentq
from scipy.special import ellipe, ellipeinc, ellipk, ellipkinc


def _zeta0(k):
    return np.arcsin(1.0 / (np.sqrt(2.0) * k))


def cantilever_tip(alpha):
    """Dimensionless tip position (x_L/L, z_L/L) and tip angle φ for the load
    parameter α = P L² / EI."""

    def mismatch(phi):
        k = np.sin(0.5 * (0.5 * np.pi + phi))
        m = k * k
        return ellipk(m) - ellipkinc(_zeta0(k), m) - np.sqrt(alpha)

    phi = brentq(mismatch, 1e-12, 0.5 * np.pi - 1e-12, xtol=1e-15, rtol=1e-15)
    k = np.sin(0.5 * (0.5 * np.pi + phi))
    m, z0 = k * k, _zeta0(k)
    x = -((2 * ellipe(m) - ellipk(m)) - (2 * ellipeinc(z0, m) - ellipkinc(z0, m)))
    x /= np.sqrt(alpha)
    z = np.sqrt(2.0 * np.sin(phi) / alpha)
    return x, z, phi
