"""The loaded concentric-tube model in plain NumPy/SciPy, for the workspace benchmark.

An independent re-implementation of the equations of
`ctr_jax.models.concentric.LoadedConcentricTubeRobot` (formulation `"moment"`, eq. 3.58;
eqs. 5.17–5.21 for a tip wrench): the same state, breakpoints, sections, vector field,
boundary conditions and residual scaling, integrated segment by segment between the
breakpoints with `scipy.integrate.solve_ivp` and shot on the unknowns
$[\\tau(0), m^b_{xy}(0)]$ with `scipy.optimize.root` (MINPACK `hybr`) from zero.

Supported: constant precurvature $u^*_i = [\\kappa_i, 0, 0]$ (planar circular arcs, as
in Table 5.1), a base pose, and a constant tip force and tip moment. Not supported:
varying precurvature, distributed loads and point loads (with none, the model's jumps
at the breakpoints are the identity, so the segments simply chain).

State, tubes innermost first (16 + 3n entries):

    y = [p (3), R1 (9, row-major), n (3), mb_x, mb_y, tau (n), theta (n), exposed (n-1)]
"""

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import root


class _Converged(Exception):
    """Raised inside the residual to stop `root` as soon as the tolerance is met."""

    def __init__(self, x):
        super().__init__()
        self.x = x


class ScipyConcentricTubeRobot:
    """The loaded model of a concentric-tube robot, tubes innermost first.

    **Arguments:** per-tube arrays (shape (n,)) `outer_diameter`, `inner_diameter` (m),
    `youngs_modulus`, `shear_modulus` (Pa), `straight_length`, `curved_length` (m),
    `curvature` (1/m, constant, about the tube's local x axis); `base_position` (3,),
    `base_rotation` (3, 3).
    """

    def __init__(self, outer_diameter, inner_diameter, youngs_modulus, shear_modulus,
                 straight_length, curved_length, curvature, base_position=(0.0, 0.0, 0.0),
                 base_rotation=None):
        D = np.asarray(outer_diameter, float)
        d = np.asarray(inner_diameter, float)
        self.n = D.shape[0]
        area4 = D**4 - d**4
        self.EI = np.asarray(youngs_modulus, float) * np.pi / 64.0 * area4
        self.GJ = np.asarray(shear_modulus, float) * np.pi / 32.0 * area4
        self.ratio = self.EI / self.GJ
        self.Ls = np.asarray(straight_length, float)
        self.L = self.Ls + np.asarray(curved_length, float)
        self.kappa = np.asarray(curvature, float)
        self.p0 = np.asarray(base_position, float)
        self.R0 = np.eye(3) if base_rotation is None else np.asarray(base_rotation, float)
        self.moment_scale = self.EI.sum() / self.L[0]

    @classmethod
    def from_model(cls, model):
        """The numbers of a ctr_jax concentric-tube model (constant precurvature only)."""
        kappa = []
        for p in model.precurvatures:
            if type(p).__name__ != "ConstantPrecurvature":
                raise ValueError(f"only constant precurvature is supported, got {p!r}")
            kappa.append(float(p.curvature))

        def arr(x):
            return np.asarray(x, dtype=float)

        return cls(arr(model.outer_diameter), arr(model.inner_diameter),
                   arr(model.youngs_modulus), arr(model.shear_modulus),
                   arr(model.straight_length), arr(model.curved_length), kappa,
                   arr(model.base_position), arr(model.base_rotation))

    @property
    def num_states(self):
        return 16 + 3 * self.n

    # --- geometry ------------------------------------------------------------------

    def breakpoints(self, q):
        """0, the clipped sorted transitions β_i + L_s,i and ends β_i + L_i (i ≥ 2), ℓ."""
        beta = np.asarray(q[self.n:], float)
        ell = beta[0] + self.L[0]
        interior = np.concatenate([beta + self.Ls, (beta + self.L)[1:]])
        interior = np.sort(np.clip(interior, 0.0, ell))
        return np.concatenate([[0.0], interior, [ell]])

    def section(self, q, s_mid):
        """(present, EI where present, u*_x where curved) on the segment around s_mid."""
        beta = np.asarray(q[self.n:], float)
        present = s_mid < beta + self.L
        present[0] = True
        curved = present & (s_mid > beta + self.Ls)
        return present, np.where(present, self.EI, 0.0), np.where(curved, self.kappa, 0.0)

    # --- the problem ---------------------------------------------------------------

    def initial_state(self, unknowns, q, tip_force):
        n = self.n
        alpha, beta = np.asarray(q[:n], float), np.asarray(q[n:], float)
        tau0, mxy0 = unknowns[:n], unknowns[n:]
        a1 = alpha[0] - beta[0] * tau0[0]
        c, s = np.cos(a1), np.sin(a1)
        Rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        theta0 = alpha - alpha[0] - (beta * tau0 - beta[0] * tau0[0])
        return np.concatenate([self.p0, (self.R0 @ Rz).reshape(9), tip_force, mxy0, tau0,
                               theta0, np.zeros(n - 1)])

    def vector_field(self, s, y, present, EI, ux):
        """dy/ds of eq. 3.58 with no distributed load, on one section."""
        n = self.n
        R = y[3:12].reshape(3, 3)
        nf = y[12:15]
        mx, my = y[15], y[16]
        tau = y[17:17 + n]
        theta = y[17 + n:17 + 2 * n]
        c, sn = np.cos(theta), np.sin(theta)
        EI_sum = EI.sum()
        # eq. 3.56: u_1,xy = (m_xy + sum_j R_theta_j EI_j u*_j,xy) / sum EI
        u1x = (mx + np.dot(EI * ux, c)) / EI_sum
        u1y = (my + np.dot(EI * ux, sn)) / EI_sum
        u1z = tau[0]
        uiy = -sn * u1x + c * u1y  # eq. 3.57
        nb = R.T @ nf
        dtau = -self.ratio * uiy * ux  # (EI/GJ)(u_x u*_y - u_y u*_x) with u*_y = 0
        dtheta = np.where(present, tau - u1z, 0.0)
        mbz = np.dot(np.where(present, self.GJ, 0.0), tau)
        dmx = -(u1y * mbz - u1z * my) + nb[1]
        dmy = -(u1z * mx - u1x * mbz) - nb[0]
        uhat = np.array([[0.0, -u1z, u1y], [u1z, 0.0, -u1x], [-u1y, u1x, 0.0]])
        dR = R @ uhat
        return np.concatenate([R[:, 2], dR.reshape(9), np.zeros(3), [dmx, dmy], dtau, dtheta,
                               present[1:].astype(float)])

    def integrate(self, unknowns, q, tip_force, rtol, atol, method):
        """The state at the tip ℓ, segment by segment (no jumps without point loads)."""
        y = self.initial_state(unknowns, q, tip_force)
        b = self.breakpoints(q)
        for k in range(len(b) - 1):
            s0, s1 = b[k], b[k + 1]
            if s1 <= s0:  # a segment of zero length leaves the state unchanged
                continue
            present, EI, ux = self.section(q, 0.5 * (s0 + s1))
            sol = solve_ivp(self.vector_field, (s0, s1), y, method=method, rtol=rtol,
                            atol=atol, args=(present, EI, ux))
            if sol.status < 0:
                return np.full_like(y, np.nan)
            y = sol.y[:, -1]
        return y

    def residual(self, y_end, tip_moment):
        """eq. 5.20: G_iJ_i tau_i = (R1^T L)_z δ_i1 and m^b_xy = (R1^T L)_xy at the tip."""
        n = self.n
        R = y_end[3:12].reshape(3, 3)
        Lb = R.T @ tip_moment
        torsion = self.GJ * y_end[17:17 + n]
        torsion[0] -= Lb[2]
        return np.concatenate([torsion, y_end[15:17] - Lb[:2]])

    def solver(self, rtol=1e-8, atol=1e-10, method="RK45", tol=1e-10, tip_force=None,
               tip_moment=None):
        """`solve(q) -> (tip position, unknowns, converged)`: shooting from zero
        unknowns with `root(method="hybr")`, stopped as soon as the scaled residual
        max |r| / scale is at most `tol`, or when `root` gives up."""
        n = self.n
        force = np.zeros(3) if tip_force is None else np.asarray(tip_force, float)
        moment = np.zeros(3) if tip_moment is None else np.asarray(tip_moment, float)
        scale = self.moment_scale
        # Unknowns scaled so that one unit gives a unit change in the scaled residual at
        # the base: tau_i in units of scale / G_iJ_i, m^b_xy in units of scale.
        unit = np.concatenate([scale / self.GJ, np.full(2, scale)])

        def end_state(x, q):
            return self.integrate(x * unit, q, force, rtol, atol, method)

        def solve(q):
            q = np.asarray(q, float)

            def fn(x):
                r = self.residual(end_state(x, q), moment) / scale
                if np.all(np.isfinite(r)) and np.max(np.abs(r)) <= tol:
                    raise _Converged(np.array(x))
                return r

            x0 = np.zeros(n + 2)
            try:
                sol = root(fn, x0, method="hybr", options={"xtol": 1e-12})
                x, ok = sol.x, False
            except _Converged as stop:
                x, ok = stop.x, True
            return end_state(x, q)[:3], x * unit, ok

        return solve
