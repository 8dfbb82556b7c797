"""The analytic solution for two fully overlapping circular tubes (dissertation,
3.2.7–3.2.8, eqs. 3.26–3.39).

With $u_i^* = [\\kappa_i, 0, 0]$, over the overlapped length $L$ the relative angle
$\\theta = \\psi_2 - \\psi_1$ obeys the pendulum equation $\\theta'' = a \\sin\\theta$
(eq. 3.29) with

$$a = \\kappa_1\\kappa_2 \\frac{E_1I_1E_2I_2(G_1J_1 + G_2J_2)}{G_1J_1G_2J_2(E_1I_1 + E_2I_2)}
\\quad (3.28),$$

$\\theta(0) = \\theta_0$ and $\\theta'(L) = 0$. With $\\gamma = \\theta + \\pi(1 + 2n)$ (so
$\\gamma'' = -a\\sin\\gamma$) and $k = \\sin(\\gamma_L/2)$, the solution is (eq. 3.37,
written from the distal turning point)

$$\\theta(s) = 2\\sin^{-1}\\big(k\\,\\mathrm{sn}(\\sqrt a(s - L) + K(k), k)\\big) - \\pi(1+2n),
\\qquad \\theta'(s) = 2k\\sqrt a\\,\\mathrm{cn}(\\sqrt a (s - L) + K(k), k),$$

$K$ the complete elliptic integral of the first kind. The unknown $\\theta_L$ is fixed
by $\\theta(0) = \\theta_0$; it can have several roots (eq. 3.39: only one when
$L\\sqrt a < \\pi/2$).

These functions use NumPy/SciPy (not JAX): they are references, not solvers.
"""

import math

import numpy as np
from scipy import integrate, optimize, special


def two_tube_parameter(
    bending_stiffness_1, torsional_stiffness_1, curvature_1,
    bending_stiffness_2, torsional_stiffness_2, curvature_2,
) -> float:
    """The coefficient $a$ of eq. 3.28 (1/m²).

    **Arguments:** $E_iI_i$, $G_iJ_i$ (N·m²) and $\\kappa_i$ (1/m) of tubes 1 and 2.

    **Returns:** $a$.
    """
    EI1, GJ1, k1 = float(bending_stiffness_1), float(torsional_stiffness_1), float(curvature_1)
    EI2, GJ2, k2 = float(bending_stiffness_2), float(torsional_stiffness_2), float(curvature_2)
    return k1 * k2 * EI1 * EI2 * (GJ1 + GJ2) / (GJ1 * GJ2 * (EI1 + EI2))


def two_tube_parameter_of(robot) -> float:
    """$a$ (eq. 3.28) of a two-tube concentric-tube robot with constant precurvature."""
    EI = np.asarray(robot.bending_stiffness)
    GJ = np.asarray(robot.torsional_stiffness)
    kappa = [float(p.curvature) for p in robot.precurvatures]
    return two_tube_parameter(EI[0], GJ[0], kappa[0], EI[1], GJ[1], kappa[1])


def bifurcation_parameter(a: float, length: float) -> float:
    """The dimensionless $L\\sqrt a$ (3.2.8)."""
    return float(length) * math.sqrt(float(a))


def has_multiple_solutions(a: float, length: float) -> bool:
    """eq. 3.39: several equilibria exist (at $\\theta_0 = \\pi$) iff $L\\sqrt a \\ge \\pi/2$."""
    return bifurcation_parameter(a, length) >= math.pi / 2


def _gamma_wrap(x):
    """Into $(-\\pi, \\pi]$."""
    y = math.remainder(float(x), 2 * math.pi)
    return math.pi if y == -math.pi else y


def _gamma_of_s(s, gamma_L, a, length):
    k = math.sin(gamma_L / 2.0)
    m = k * k
    K = special.ellipk(m)
    u = math.sqrt(a) * (np.asarray(s, dtype=float) - length) + K
    sn, cn, _, _ = special.ellipj(u, m)
    return 2.0 * np.arcsin(np.clip(k * sn, -1.0, 1.0)), 2.0 * k * math.sqrt(a) * cn


_NEAR_UNTWISTED = 1e-2  # |θ_L| below which two_tube_angle integrates eq. 3.29


def _integrate_from_tip(theta_L: float, a: float, length: float, dense: bool = False):
    """eq. 3.29 integrated from $s = L$ ($\\theta = \\theta_L$, $\\theta' = 0$) back to
    0 (SciPy, rtol 1e-12)."""
    return integrate.solve_ivp(lambda s, y: [y[1], a * math.sin(y[0])], (length, 0.0),
                               [theta_L, 0.0], rtol=1e-12, atol=1e-15, dense_output=dense)


def _theta_0_by_integration(theta_L: float, a: float, length: float) -> float:
    """$\\theta(0)$ of eq. 3.29 integrated from the tip."""
    return float(_integrate_from_tip(theta_L, a, length).y[0, -1])


def two_tube_angle(s, theta_L: float, a: float, length: float):
    """$\\theta(s)$ and $\\theta'(s)$ (eq. 3.37) of the solution whose distal angle is
    `theta_L`.

    **Arguments:**

    - `s`: arc lengths in $[0, L]$ (m), measured from the start of the overlap.
    - `theta_L`: $\\theta(L)$ (rad); `a`: eq. 3.28 (1/m²); `length`: $L$ (m).

    **Returns:** `(theta, dtheta)`, arrays like `s` (rad, rad/m); θ is continuous and
    equals `theta_L` at $s = L$. Within 0.01 rad of $\\theta_L \\equiv 0$ (mod 2π) the
    elliptic form loses its digits ($k^2 \\to 1$); there eq. 3.29 is integrated
    numerically instead (SciPy, rtol 1e-12).
    """
    near = _gamma_wrap(theta_L)
    if abs(near) < _NEAR_UNTWISTED:
        # k² = 1 − O(θ_L²): the elliptic functions lose every digit; integrate instead.
        sol = _integrate_from_tip(near, a, length, dense=True)
        y = sol.sol(np.asarray(s, dtype=float))
        return y[0] + (float(theta_L) - near), y[1]
    gamma_L = _gamma_wrap(theta_L + math.pi)
    shift = gamma_L - theta_L  # π(1 + 2n)
    gamma, dgamma = _gamma_of_s(s, gamma_L, a, length)
    return gamma - shift, dgamma


def two_tube_residual(theta_L: float, theta_0: float, a: float, length: float) -> float:
    """$\\gamma(0) - \\gamma_0$: zero when `theta_L` satisfies $\\theta(0) = \\theta_0$
    (modulo $2\\pi$; cf. Figure 3.5)."""
    gamma_L = _gamma_wrap(theta_L + math.pi)
    gamma0 = _gamma_wrap(theta_0 + math.pi)
    g, _ = _gamma_of_s(0.0, gamma_L, a, length)
    return float(g) - gamma0


def two_tube_solutions(theta_0: float, a: float, length: float, *, samples: int = 4001):
    """Every distal angle $\\theta_L$ with $\\theta(0) = \\theta_0$ (3.2.8).

    Roots are sought as sign changes of $\\gamma(0) - \\gamma_0$ on a grid of
    $\\gamma_L \\in [-\\pi + d, \\pi - d]$ ($d$ the grid spacing), each refined with
    Brent's method. Near $\\gamma_L = \\pm\\pi$ (small $\\theta_L$, where the elliptic
    parameter $k^2 \\to 1$ loses every digit) the residual is taken from eq. 3.29
    integrated numerically instead, for $|\\theta_L| \\le d$: this is where the
    untwisted solution $\\theta \\equiv 0$ of $\\theta_0 = 0$ and its neighbours for
    small $\\theta_0$ ($\\theta_L \\approx \\theta_0 / \\cosh(L\\sqrt a)$) lie.

    **Arguments:** `theta_0` (rad), `a` (eq. 3.28, 1/m²), `length` $L$ (m);
    `samples`: grid points on $\\gamma_L$.

    **Returns:** a sorted NumPy array of the roots $\\theta_L \\in [0, 2\\pi)$ (rad).
    """
    gamma0 = _gamma_wrap(theta_0 + math.pi)
    d = 2 * math.pi / (samples - 1)
    grid = np.linspace(-math.pi + d, math.pi - d, samples - 2)

    def f(gl):
        g, _ = _gamma_of_s(0.0, gl, a, length)
        return float(g) - gamma0

    values = np.array([f(g) for g in grid])
    roots = []  # as gamma_L
    for i in range(grid.size - 1):
        fa, fb = values[i], values[i + 1]
        if fa == 0.0:
            roots.append(grid[i])
        elif fa * fb < 0.0:
            roots.append(optimize.brentq(f, grid[i], grid[i + 1], xtol=1e-14))
    if values[-1] == 0.0:
        roots.append(grid[-1])

    # |theta_L| <= d by integration: theta(0) is odd and increasing in theta_L there.
    theta_0_wrapped = _gamma_wrap(theta_0)

    def h(theta_L):
        return _theta_0_by_integration(theta_L, a, length) - theta_0_wrapped

    lo, hi = h(-d), h(d)
    if lo == 0.0 or hi == 0.0 or lo * hi < 0.0:
        theta_L = -d if lo == 0.0 else d if hi == 0.0 else optimize.brentq(
            h, -d, d, xtol=1e-15)
        roots.append(theta_L + math.pi)
    theta = np.mod(np.asarray(roots) - math.pi, 2 * math.pi)
    theta = np.sort(theta)
    if len(theta) > 1:
        keep = np.concatenate([[True], np.diff(theta) > 1e-9])
        theta = theta[keep]
    return theta


__all__ = [
    "bifurcation_parameter",
    "has_multiple_solutions",
    "two_tube_angle",
    "two_tube_parameter",
    "two_tube_parameter_of",
    "two_tube_residual",
    "two_tube_solutions",
]
