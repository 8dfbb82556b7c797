"""Concentric-tube robots (dissertation, chapter 3 and 5.2).

Tubes are numbered innermost first; tube $i$ has length $L_i$, a straight part of
length $L_{s,i}$ and a precurved part. The actuation is the flat vector
$q = [\\alpha_1 \\dots \\alpha_n, \\beta_1 \\dots \\beta_n]$: base rotations (rad) and base
positions (m, $\\beta_i \\le 0$). Arc length $s = 0$ is where the tubes leave the
constraint; tube $i$ occupies $s \\in [\\beta_i, \\beta_i + L_i]$ and is curved beyond
$s = \\beta_i + L_{s,i}$. Behind $s = 0$ the tubes are held straight, so each tube's
torsion is constant there (eq. 3.23).

Torsion states. Both models carry, per tube, the angle of its material frame and
its elastic twist $\\tau_i = u_{iz} - u^*_{iz}$ (the axial moment over $G_iJ_i$), which is
continuous across every breakpoint even where $u^*_{iz}$ jumps. For the usual
precurvature ($u^*_z = 0$) $\\tau_i$ is the torsion $u_{iz}$ of the dissertation.

- [`ConcentricTubeRobot`][]: the free-space model (eqs. 3.19–3.25), in the backbone's
  Bishop frame, with the comparison models of 3.3 (`torsion = "transmissional"`,
  `"none"`).
- [`LoadedConcentricTubeRobot`][]: the externally loaded model (eq. 3.58; eqs.
  5.17–5.21 for a tip wrench), with point loads at any arc length and distributed
  loads. With zero load it has the same solutions as the free-space model.

Segments. The breakpoints are $0$, the sorted interior candidates (every tube's
straight-to-curved transition $\\beta_i + L_{s,i}$, every tube end $\\beta_i + L_i$ for
$i \\ge 2$, every point load), clipped to $[0, \\ell]$, and the tip
$\\ell = \\beta_1 + L_1$. They are sorted with `jnp.sort`, so they are differentiable in
β and a batch whose segments come in different orders still vmaps; the vector fields
decide which tubes are present and curved from the segment's midpoint.

External moments. Without friction the tubes exchange no axial moment; the axial part
of an external moment (tip, point or distributed) is taken by tube 1, the innermost
tube, which runs the whole length of the robot.
"""

import abc
from typing import Any, Literal

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .._core.problem import AbstractRobotModel, Segment
from .._load import Load
from .concentric_tubes import (
    AbstractPrecurvature,
    ConstantPrecurvature,
    PolynomialPrecurvature,
    TabulatedPrecurvature,
    Tube,
)

TorsionModel = Literal["full", "transmissional", "none"]


def _f(x):
    return jnp.asarray(x, dtype=jnp.result_type(float))


def _rot_z(c, s):
    """$R_z$ from $\\cos$ and $\\sin$ of the angle."""
    zero, one = jnp.zeros_like(c), jnp.ones_like(c)
    return jnp.stack(
        [jnp.stack([c, -s, zero]), jnp.stack([s, c, zero]), jnp.stack([zero, zero, one])]
    )


def _mat_hat_u(R, u):
    """$R \\hat u$ written out (3×3 times a skew matrix), flattened row-major."""
    ux, uy, uz = u
    rows = []
    for r in range(3):
        a, b, c = R[r, 0], R[r, 1], R[r, 2]
        rows += [b * uz - c * uy, c * ux - a * uz, a * uy - b * ux]
    return jnp.stack(rows)


def _mat_t_vec(R, v):
    """$R^T v$ written out."""
    return jnp.stack([R[0, j] * v[0] + R[1, j] * v[1] + R[2, j] * v[2] for j in range(3)])


class AbstractConcentricTubeRobot(AbstractRobotModel):
    """What every concentric-tube model shares: tubes, base pose, actuation,
    breakpoints.

    **Fields:**

    - `tubes`: tuple of [`Tube`][], innermost first.
    - `base_position`, `base_rotation`: pose of the $s = 0$ frame (default identity).
    """

    tubes: tuple[Tube, ...]
    base_position: Float[Array, "3"]
    base_rotation: Float[Array, "3 3"]

    # --- structure -------------------------------------------------------------------

    @property
    def num_tubes(self) -> int:
        return len(self.tubes)

    @property
    def num_actuators(self) -> int:
        return 2 * self.num_tubes

    def num_segments(self, load: Load) -> int:
        return 2 * self.num_tubes + self._num_point_loads(load)

    def _num_point_loads(self, load: Load) -> int:
        return 0

    # --- actuation ---------------------------------------------------------------------

    def split_actuation(self, q):
        """$(\\alpha, \\beta)$ from $q = [\\alpha; \\beta]$."""
        n = self.num_tubes
        return q[:n], q[n:]

    def default_actuation(self):
        """All α = 0; the outermost tube at β = 0 and each inner tube as far forward as
        the constraints allow (β = 0 unless it is shorter than the tube around it)."""
        lengths = [float(t.length) for t in self.tubes]
        n = self.num_tubes
        beta = [0.0] * n
        for i in range(n - 2, -1, -1):
            beta[i] = min(beta[i + 1], beta[i + 1] + lengths[i + 1] - lengths[i])
        return _f(np.concatenate([np.zeros(n), beta]))

    def check_actuation(self, q) -> None:
        """Raise `ValueError` naming the value for an inadmissible actuation:
        $\\beta_i \\le 0$, $\\beta_1 \\le \\dots \\le \\beta_n$,
        $\\beta_i + L_i \\ge \\beta_{i+1} + L_{i+1}$, and $\\beta_1 + L_1 > 0$."""
        q = np.asarray(q, dtype=float)
        n = self.num_tubes
        if q.shape != (2 * n,):
            raise ValueError(
                f"actuation must have shape ({2 * n},) = [alpha ({n}), beta ({n})], "
                f"got {q.shape}"
            )
        if not np.all(np.isfinite(q)):
            raise ValueError(f"actuation must be finite, got {q.tolist()}")
        beta = q[n:]
        lengths = [float(t.length) for t in self.tubes]
        tol = 1e-12
        for i in range(n):
            if beta[i] > tol:
                raise ValueError(
                    f"beta_{i + 1} = {beta[i]!r} m: must be <= 0 (tube bases stay behind s = 0)"
                )
        for i in range(n - 1):
            if beta[i] > beta[i + 1] + tol:
                raise ValueError(
                    f"beta_{i + 1} = {beta[i]!r} m > beta_{i + 2} = {beta[i + 1]!r} m: "
                    "inner tube bases must lie behind outer ones (beta_1 <= ... <= beta_n)"
                )
            end_i, end_o = beta[i] + lengths[i], beta[i + 1] + lengths[i + 1]
            if end_i < end_o - tol:
                raise ValueError(
                    f"beta_{i + 1} = {beta[i]!r} m puts the end of tube {i + 1} at "
                    f"{end_i!r} m, behind the end of tube {i + 2} at {end_o!r} m: inner "
                    "tubes must reach at least as far as outer ones "
                    "(beta_i + L_i >= beta_i+1 + L_i+1)"
                )
        if beta[0] + lengths[0] <= 0:
            raise ValueError(
                f"beta_1 = {beta[0]!r} m retracts the innermost tube (length "
                f"{lengths[0]!r} m) entirely behind s = 0"
            )

    def actuation_from_options(self, *, alpha=None, beta=None, tension=None):
        """$q = [\\alpha; \\beta]$ from `alpha` (rad, one per tube, innermost first;
        default 0) and `beta` (m, one per tube; default: see `default_actuation`)."""
        if tension is not None:
            raise ValueError("--tension: a concentric-tube robot has no tendons")
        n = self.num_tubes
        q0 = np.asarray(self.default_actuation())
        out = []
        for name, value, default in (("alpha", alpha, q0[:n]), ("beta", beta, q0[n:])):
            if value is None:
                out.append(default)
                continue
            value = np.asarray(value, dtype=float).reshape(-1)
            if value.shape != (n,):
                raise ValueError(
                    f"--{name}: expected {n} values (one per tube, innermost first), "
                    f"got {value.shape[0]}"
                )
            out.append(value)
        q = _f(np.concatenate(out))
        self.check_actuation(q)
        return q

    def homotopy(self, q, load, fraction):
        """Rotate the tubes from aligned (every $\\alpha_i = \\alpha_1$: all curvatures in
        one plane, zero torsion, fraction 0) to the asked-for angles, with the load
        scaled alike. Relative angles are taken in $(-\\pi, \\pi]$ (the same
        configuration; the shortest rotation path)."""
        n = self.num_tubes
        alpha, beta = q[:n], q[n:]
        rel = alpha - alpha[0]
        rel = rel - 2.0 * jnp.pi * jnp.round(rel / (2.0 * jnp.pi))
        alpha_f = alpha[0] + fraction * rel
        return jnp.concatenate([alpha_f, beta]), load.scaled(fraction)

    # --- geometry ------------------------------------------------------------------------

    def tube_ends(self, q):
        """Arc lengths $\\beta_i + L_i$ of the tube ends (may be < 0: fully retracted)."""
        _, beta = self.split_actuation(q)
        return jnp.stack([beta[i] + t.length for i, t in enumerate(self.tubes)])

    def tube_transitions(self, q):
        """Arc lengths $\\beta_i + L_{s,i}$ where each tube's curved part begins."""
        _, beta = self.split_actuation(q)
        return jnp.stack([beta[i] + t.straight_length for i, t in enumerate(self.tubes)])

    def arc_length(self, q):
        """$\\ell = \\beta_1 + L_1$, the tip."""
        return self.tube_ends(q)[0]

    def _interior_candidates(self, q, load):
        ell = self.arc_length(q)
        cands = [self.tube_transitions(q), self.tube_ends(q)[1:]]
        if self._num_point_loads(load):
            cands.append(load.point_arc_lengths)
        return jnp.clip(jnp.concatenate(cands), 0.0, ell)

    def breakpoints(self, q, load):
        ell = self.arc_length(q)
        interior = jnp.sort(self._interior_candidates(q, load))
        return jnp.concatenate([jnp.zeros((1,), ell.dtype), interior, ell[None]])

    def _section(self, q, s, s_mid):
        """Per tube: presence (0/1), $EI$, $GJ$ and $u^*(s)$ on the segment whose
        midpoint is `s_mid`."""
        ends, trans = self.tube_ends(q), self.tube_transitions(q)
        out = []
        for i, t in enumerate(self.tubes):
            present = (s_mid < ends[i]) if i > 0 else jnp.asarray(True)
            curved = s_mid > trans[i]
            sigma = jnp.maximum(s - trans[i], 0.0)
            ustar = jnp.where(curved, t.precurvature(sigma), 0.0)
            ustar = jnp.where(present, ustar, 0.0)
            out.append((present, curved, t.bending_stiffness, t.torsional_stiffness, ustar))
        return out

    def moment_scale(self):
        """$\\sum_i E_iI_i / L_1$ (N·m), the size of the moment residuals."""
        return sum(t.bending_stiffness for t in self.tubes) / self.tubes[0].length

    # --- outputs -----------------------------------------------------------------------

    def tube_mask(self, solution) -> Float[Array, "nodes tubes"]:
        """True where tube $i$ is present at the solution's nodes (from the exposed-length
        states, which grow with $s$ while the tube is present and then freeze)."""
        s = solution.s
        exposed = solution.states[:, self._exposed_slice()]
        cols = [jnp.ones_like(s, dtype=bool)]
        cols += [exposed[:, i] >= s - 1e-12 for i in range(self.num_tubes - 1)]
        return jnp.stack(cols, axis=1)

    def tube_ends_of(self, solution) -> Float[Array, " tubes"]:
        """Where each tube ends, clipped to $[0, \\ell]$, read from a solution."""
        exposed = solution.states[-1, self._exposed_slice()]
        return jnp.concatenate([solution.s[-1:], exposed])

    def plot_layers(self, solution):
        """The backbone of each tube, innermost first (cf. Figure 5.4); a tube's curve
        stops where the tube ends."""
        p = np.asarray(solution.position)
        mask = np.asarray(self.tube_mask(solution))
        layers = []
        for i in range(self.num_tubes):
            pi = p.copy()
            pi[~mask[:, i]] = np.nan
            layers.append((f"tube {i + 1}", pi))
        return layers

    @abc.abstractmethod
    def _torsion_slice(self) -> slice: ...

    @abc.abstractmethod
    def _angle_slice(self) -> slice: ...

    def _exposed_slice(self) -> slice:
        stop = self._angle_slice().stop
        return slice(stop, stop + self.num_tubes - 1)

    def _exposed_parts(self, sec):
        """d/ds of the exposed lengths of tubes 2…n: 1 where present."""
        if self.num_tubes == 1:
            return []
        return [jnp.stack([jnp.where(sec[i][0], 1.0, 0.0) for i in range(1, self.num_tubes)])]

    def describe(self) -> dict:
        return {
            "type": type(self).__name__,
            "tubes": [
                {
                    "outer_diameter": float(t.outer_diameter),
                    "inner_diameter": float(t.inner_diameter),
                    "straight_length": float(t.straight_length),
                    "curved_length": float(t.curved_length),
                    "youngs_modulus": float(t.youngs_modulus),
                    "shear_modulus": float(t.shear_modulus),
                }
                for t in self.tubes
            ],
        }

    def torsion(self, solution) -> Float[Array, "nodes tubes"]:
        """Elastic twist $\\tau_i = u_{iz} - u^*_{iz}$ of every tube at the nodes (1/m)."""
        return solution.states[:, self._torsion_slice()]


class ConcentricTubeRobot(AbstractConcentricTubeRobot):
    """The free-space concentric-tube model (eqs. 3.19–3.25).

    State $y = [p, R_B, \\psi_1 \\dots \\psi_n, \\tau_1 \\dots \\tau_n, e_2 \\dots e_n]$
    (11 + 3n):
    backbone position, Bishop frame $R_B$ ($u_{Bz} = 0$), each tube's angle $\\psi_i$
    about the tangent relative to $R_B$, its twist $\\tau_i$, and the exposed lengths
    $e_i$ of tubes 2…n ($e_i' = 1$ while the tube is present; for plots and masks):

    $$\\psi_i' = \\tau_i + u^*_{iz},\\quad \\tau_i' = \\frac{E_iI_i}{G_iJ_i}
    (u_{ix}u^*_{iy} - u_{iy}u^*_{ix}),\\quad u_B = \\frac{1}{EI}\\sum_j E_jI_j
    R_{\\psi_j} u^*_{j},\\quad u_{i,xy} = R_{\\psi_i}^T u_{B,xy}$$

    (eqs. 3.19, 3.20, 3.22, 3.25), sums over the tubes present. Unknowns
    $\\tau_i(0)$; $\\psi_i(0) = \\alpha_i - \\beta_i \\tau_i(0)$ (eq. 3.23); distal
    conditions $G_iJ_i\\tau_i(\\beta_i + L_i) = 0$ (eq. 3.24). The reported frame is
    tube 1's material frame $R_B R_z(\\psi_1)$.

    `torsion` (static) selects the model of 3.3: `"full"` (torsion everywhere, the
    model above), `"transmissional"` (torsionally rigid curved parts: torsion only in
    the straight transmissions), `"none"` (bending only: every tube keeps its base
    angle, $\\psi_i = \\alpha_i$).
    """

    torsion_model: str = eqx.field(static=True, default="full")

    def __check_init__(self):
        if self.torsion_model not in ("full", "transmissional", "none"):
            raise ValueError(
                f"torsion_model = {self.torsion_model!r}: must be one of full, "
                "transmissional, none"
            )

    @property
    def num_states(self) -> int:
        return 11 + 3 * self.num_tubes

    @property
    def num_unknowns(self) -> int:
        return self.num_tubes

    def _angle_slice(self):
        return slice(12, 12 + self.num_tubes)

    def _torsion_slice(self):
        return slice(12 + self.num_tubes, 12 + 2 * self.num_tubes)

    def initial_state(self, unknowns, q, load):
        alpha, beta = self.split_actuation(q)
        tau0 = unknowns
        if self.torsion_model == "none":
            psi0 = alpha
        else:
            psi0 = alpha - beta * tau0
        exposed = jnp.zeros(self.num_tubes - 1, psi0.dtype)
        return jnp.concatenate(
            [self.base_position, self.base_rotation.reshape(9), psi0, tau0, exposed]
        )

    def vector_field(self, s, y, q, load, segment: Segment):
        n = self.num_tubes
        R = y[3:12].reshape(3, 3)
        psi, tau = y[12 : 12 + n], y[12 + n : 12 + 2 * n]
        sec = self._section(q, s, segment.midpoint)
        c, sn = jnp.cos(psi), jnp.sin(psi)
        EI_sum = 0.0
        ubx = 0.0
        uby = 0.0
        for i, (present, _, EI, _, us) in enumerate(sec):
            w = jnp.where(present, EI, 0.0)
            EI_sum = EI_sum + w
            ubx = ubx + w * (c[i] * us[0] - sn[i] * us[1])
            uby = uby + w * (sn[i] * us[0] + c[i] * us[1])
        ubx, uby = ubx / EI_sum, uby / EI_sum
        dpsi, dtau = [], []
        for i, (present, curved, EI, GJ, us) in enumerate(sec):
            uix = c[i] * ubx + sn[i] * uby
            uiy = -sn[i] * ubx + c[i] * uby
            dt = (EI / GJ) * (uix * us[1] - uiy * us[0])
            if self.torsion_model == "full":
                dp = tau[i] + us[2]
            elif self.torsion_model == "transmissional":
                dp = jnp.where(curved, us[2], tau[i])
            else:
                dp = us[2]
            dpsi.append(jnp.where(present, dp, 0.0))
            dtau.append(jnp.where(present, dt, 0.0))
        ub = jnp.stack([ubx, uby, jnp.zeros_like(ubx)])
        dp = R[:, 2]
        dR = _mat_hat_u(R, ub)
        return jnp.concatenate(
            [dp, dR, jnp.stack(dpsi), jnp.stack(dtau), *self._exposed_parts(sec)]
        )

    def residual(self, y_end, q, load):
        n = self.num_tubes
        tau = y_end[12 + n : 12 + 2 * n]
        GJ = jnp.stack([t.torsional_stiffness for t in self.tubes])
        return GJ * tau

    def residual_scale(self, q, load):
        return jnp.full(self.num_tubes, self.moment_scale())

    def pose(self, y):
        R_B = y[3:12].reshape(3, 3)
        psi1 = y[12]
        return y[:3], R_B @ _rot_z(jnp.cos(psi1), jnp.sin(psi1))

    def with_torsion_model(self, torsion_model: TorsionModel) -> "ConcentricTubeRobot":
        """The same robot under another torsion model of 3.3."""
        return ConcentricTubeRobot(
            self.tubes, self.base_position, self.base_rotation, torsion_model
        )

    def loaded(self) -> "LoadedConcentricTubeRobot":
        """The same robot under the loaded model (eq. 3.58)."""
        return LoadedConcentricTubeRobot(self.tubes, self.base_position, self.base_rotation)


class LoadedConcentricTubeRobot(AbstractConcentricTubeRobot):
    """The externally loaded concentric-tube model (eq. 3.58; eqs. 5.17–5.21).

    State $y = [p, R_1, n, m^b_x, m^b_y, \\tau_1 \\dots \\tau_n, \\theta_1 \\dots
    \\theta_n, e_2 \\dots e_n]$ (16 + 3n): position, tube 1's material frame, internal force (base
    frame), the bending part of the total moment in tube 1's frame, each tube's twist,
    its angle $\\theta_i$ relative to tube 1 ($\\theta_1 \\equiv 0$), and the exposed
    lengths $e_i$ ($e_i' = 1$ while tube $i$ is present; for plots and masks):

    $$u_{1,xy} = \\frac{1}{EI}\\Big(m^b_{xy} + \\sum_j R_{\\theta_j} E_jI_j u^*_{j,xy}\\Big),
    \\quad u_{i,xy} = R_{\\theta_i}^T u_{1,xy},\\quad u_{iz} = \\tau_i + u^*_{iz}$$
    (eqs. 3.56, 3.57) and

    $$p' = R_1e_3,\\ R_1' = R_1\\hat u_1,\\ \\theta_i' = u_{iz} - u_{1z},\\
    \\tau_i' = \\frac{E_iI_i}{G_iJ_i}(u_{ix}u^*_{iy} - u_{iy}u^*_{ix})
    - \\frac{\\delta_{i1}}{G_1J_1} e_3^TR_1^T l,\\ n' = -f,\\
    m^{b\\prime}_{xy} = (-\\hat u_1 m^b - \\hat e_3 R_1^T n - R_1^T l)_{xy}$$

    (eq. 3.58) with $m^b_z = \\sum_i G_iJ_i\\tau_i$. Unknowns $[\\tau(0), m^b_{xy}(0)]$;
    $R_1(0) = R_0 R_z(\\alpha_1 - \\beta_1\\tau_1(0))$, $\\theta_i(0) = \\alpha_i - \\alpha_1 -
    (\\beta_i\\tau_i(0) - \\beta_1\\tau_1(0))$ (eq. 5.19); $n(0)$ follows from the loads
    (force balance). Distal conditions (eq. 5.20): $G_1J_1\\tau_1(\\ell) = e_3^TR_1^TL$,
    $G_iJ_i\\tau_i(\\beta_i + L_i) = 0$, $m^b_{xy}(\\ell) = (R_1^TL)_{xy}$. Point loads
    jump $n$ and $m$ at their arc lengths (3.4.4).

    `formulation` (static): `"moment"` (the $m^b$ states above) or `"curvature"` (the
    alternate form with $u_{1,xy}$ as states, eq. 3.54; used to cross-check).
    """

    formulation: str = eqx.field(static=True, default="moment")

    def __check_init__(self):
        if self.formulation not in ("moment", "curvature"):
            raise ValueError(
                f"formulation = {self.formulation!r}: must be 'moment' or 'curvature'"
            )

    def _num_point_loads(self, load):
        return load.num_point_loads

    @property
    def num_states(self) -> int:
        return 16 + 3 * self.num_tubes

    @property
    def num_unknowns(self) -> int:
        return self.num_tubes + 2

    def _torsion_slice(self):
        return slice(17, 17 + self.num_tubes)

    def _angle_slice(self):
        return slice(17 + self.num_tubes, 17 + 2 * self.num_tubes)

    def free_space(self, torsion_model: TorsionModel = "full") -> ConcentricTubeRobot:
        """The same robot under the free-space model (eqs. 3.19–3.25)."""
        return ConcentricTubeRobot(
            self.tubes, self.base_position, self.base_rotation, torsion_model
        )

    def with_formulation(self, formulation) -> "LoadedConcentricTubeRobot":
        return LoadedConcentricTubeRobot(
            self.tubes, self.base_position, self.base_rotation, formulation
        )

    # --- loads -----------------------------------------------------------------------

    def _point_arc_lengths(self, q, load):
        return jnp.clip(load.point_arc_lengths, 0.0, self.arc_length(q))

    def _proximal_force(self, q, load):
        """$n(0) = F_\\ell + f\\ell + \\sum_j F_j$: every external force lies distal."""
        ell = self.arc_length(q)
        n0 = load.tip_force + load.distributed_force * ell
        if load.num_point_loads:
            n0 = n0 + jnp.sum(load.point_forces, axis=0)
        return n0

    # --- the problem -------------------------------------------------------------------

    def initial_state(self, unknowns, q, load):
        n = self.num_tubes
        alpha, beta = self.split_actuation(q)
        tau0, mxy0 = unknowns[:n], unknowns[n:]
        a1 = alpha[0] - beta[0] * tau0[0]
        R0 = self.base_rotation @ _rot_z(jnp.cos(a1), jnp.sin(a1))
        theta0 = alpha - alpha[0] - (beta * tau0 - beta[0] * tau0[0])
        if self.formulation == "curvature":
            # The segment just after s = 0 decides u_1xy(0+) from m^b_xy(0).
            seg = self.breakpoints(q, load)
            sec = self._section(q, seg[0], 0.5 * (seg[0] + seg[1]))
            mxy0 = self._u1xy(mxy0, theta0, sec)
        return jnp.concatenate(
            [
                self.base_position,
                R0.reshape(9),
                self._proximal_force(q, load),
                mxy0,
                tau0,
                theta0,
                jnp.zeros(n - 1, theta0.dtype),
            ]
        )

    @staticmethod
    def _u1xy(mxy, theta, sec):
        """eq. 3.56."""
        c, s = jnp.cos(theta), jnp.sin(theta)
        EI_sum, ax, ay = 0.0, mxy[0], mxy[1]
        for i, (present, _, EI, _, us) in enumerate(sec):
            w = jnp.where(present, EI, 0.0)
            EI_sum = EI_sum + w
            ax = ax + w * (c[i] * us[0] - s[i] * us[1])
            ay = ay + w * (s[i] * us[0] + c[i] * us[1])
        return jnp.stack([ax / EI_sum, ay / EI_sum])

    @staticmethod
    def _mxy(u1xy, theta, sec):
        """Inverse of eq. 3.56: $m^b_{xy}$ from $u_{1,xy}$."""
        c, s = jnp.cos(theta), jnp.sin(theta)
        EI_sum, ax, ay = 0.0, 0.0, 0.0
        for i, (present, _, EI, _, us) in enumerate(sec):
            w = jnp.where(present, EI, 0.0)
            EI_sum = EI_sum + w
            ax = ax + w * (c[i] * us[0] - s[i] * us[1])
            ay = ay + w * (s[i] * us[0] + c[i] * us[1])
        return jnp.stack([EI_sum * u1xy[0] - ax, EI_sum * u1xy[1] - ay])

    def vector_field(self, s, y, q, load, segment: Segment):
        n = self.num_tubes
        R = y[3:12].reshape(3, 3)
        nf = y[12:15]
        xy = y[15:17]
        tau = y[17 : 17 + n]
        theta = y[17 + n : 17 + 2 * n]
        sec = self._section(q, s, segment.midpoint)
        c, sn = jnp.cos(theta), jnp.sin(theta)
        if self.formulation == "moment":
            u1xy = self._u1xy(xy, theta, sec)
        else:
            u1xy = xy
        u1x, u1y = u1xy[0], u1xy[1]
        u1z = tau[0] + sec[0][4][2]
        l_b = _mat_t_vec(R, load.distributed_moment)
        n_b = _mat_t_vec(R, nf)
        dtheta, dtau = [], []
        mbz = 0.0
        # For the curvature form (eq. 3.54): sum of R_θi K_i (θ_i' dR^T/dθ u_1 - u_i*')
        # + R_θi û_i K_i (u_i - u_i*) over tubes, and K = Σ K_i.
        acc_x, acc_y, EI_sum = 0.0, 0.0, 0.0
        for i, (present, curved, EI, GJ, us) in enumerate(sec):
            uix = c[i] * u1x + sn[i] * u1y
            uiy = -sn[i] * u1x + c[i] * u1y
            uiz = tau[i] + us[2]
            dt = (EI / GJ) * (uix * us[1] - uiy * us[0])
            if i == 0:
                dt = dt - l_b[2] / GJ
            dth = uiz - u1z
            dtau.append(jnp.where(present, dt, 0.0))
            dtheta.append(jnp.where(present, dth, 0.0))
            mbz = mbz + jnp.where(present, GJ * tau[i], 0.0)
            if self.formulation == "curvature":
                w = jnp.where(present, EI, 0.0)
                EI_sum = EI_sum + w
                # d/ds of u_i* in the tube frame, inside the curved part only.
                tube = self.tubes[i]
                trans = self.tube_transitions(q)[i]
                dus = jnp.where(
                    curved & present,
                    tube.precurvature.derivative(jnp.maximum(s - trans, 0.0)),
                    0.0,
                )
                # θ_i' dR_θ^T/dθ u_1 (xy part): dR^T/dθ = [[-s, c], [-c, -s]].
                ax = dth * (-sn[i] * u1x + c[i] * u1y) - dus[0]
                ay = dth * (-c[i] * u1x - sn[i] * u1y) - dus[1]
                # û_i K_i (u_i - u_i*), K_i = diag(EI, EI, GJ).
                kx, ky, kz = EI * (uix - us[0]), EI * (uiy - us[1]), GJ * (uiz - us[2])
                wx = uiy * kz - uiz * ky
                wy = uiz * kx - uix * kz
                bx, by = EI * ax + wx, EI * ay + wy
                acc_x = acc_x + jnp.where(present, c[i] * bx - sn[i] * by, 0.0)
                acc_y = acc_y + jnp.where(present, sn[i] * bx + c[i] * by, 0.0)
        u1 = jnp.stack([u1x, u1y, u1z])
        if self.formulation == "moment":
            mx, my = xy[0], xy[1]
            # -û m^b - ê3 R^T n - R^T l, xy components.
            dmx = -(u1y * mbz - u1z * my) + n_b[1] - l_b[0]
            dmy = -(u1z * mx - u1x * mbz) - n_b[0] - l_b[1]
            dxy = jnp.stack([dmx, dmy])
        else:
            # eq. 3.54: u_1xy' = -K^-1 (Σ ... + ê3 R^T n + R^T l)_xy.
            dxy = -jnp.stack([acc_x - n_b[1] + l_b[0], acc_y + n_b[0] + l_b[1]]) / EI_sum
        dp = R[:, 2]
        dR = _mat_hat_u(R, u1)
        dn = -load.distributed_force
        return jnp.concatenate(
            [dp, dR, dn, dxy, jnp.stack(dtau), jnp.stack(dtheta), *self._exposed_parts(sec)]
        )

    def jump(self, k, s, y, q, load):
        n = self.num_tubes
        s_break = self.breakpoints(q, load)
        if self.formulation == "curvature":
            # u_1xy jumps where the section changes; m^b_xy is continuous.
            theta = y[17 + n : 17 + 2 * n]
            before = self._section(q, s, 0.5 * (s_break[k - 1] + s_break[k]))
            after = self._section(q, s, 0.5 * (s_break[k] + s_break[k + 1]))
            mxy = self._mxy(y[15:17], theta, before)
        else:
            mxy = y[15:17]
        R = y[3:12].reshape(3, 3)
        nf = y[12:15]
        tau = y[17 : 17 + n]
        P = load.num_point_loads
        if P:
            num_bounds = 2 * n - 1
            which = jnp.argsort(self._interior_candidates(q, load))[k - 1]
            is_load = (which - num_bounds) == jnp.arange(P)
            force = jnp.sum(jnp.where(is_load[:, None], load.point_forces, 0.0), axis=0)
            moment = jnp.sum(jnp.where(is_load[:, None], load.point_moments, 0.0), axis=0)
            # Equilibrium of an element around s: n(s+) = n(s-) - F, m(s+) = m(s-) - L.
            nf = nf - force
            mb = _mat_t_vec(R, moment)
            mxy = mxy - mb[:2]
            tau = tau.at[0].add(-mb[2] / self.tubes[0].torsional_stiffness)
        if self.formulation == "curvature":
            mxy = self._u1xy(mxy, y[17 + n : 17 + 2 * n], after)
        return jnp.concatenate([y[:12], nf, mxy, tau, y[17 + n :]])

    def _end_mxy(self, y_end, q, load):
        if self.formulation == "moment":
            return y_end[15:17]
        n = self.num_tubes
        s_break = self.breakpoints(q, load)
        sec = self._section(q, s_break[-1], 0.5 * (s_break[-2] + s_break[-1]))
        return self._mxy(y_end[15:17], y_end[17 + n : 17 + 2 * n], sec)

    def residual(self, y_end, q, load):
        n = self.num_tubes
        R = y_end[3:12].reshape(3, 3)
        tau = y_end[17 : 17 + n]
        GJ = jnp.stack([t.torsional_stiffness for t in self.tubes])
        L_b = _mat_t_vec(R, load.tip_moment)
        torsion = (GJ * tau).at[0].add(-L_b[2])
        bending = self._end_mxy(y_end, q, load) - L_b[:2]
        return jnp.concatenate([torsion, bending])

    def residual_scale(self, q, load):
        return jnp.full(self.num_tubes + 2, self.moment_scale())

    def pose(self, y):
        return y[:3], y[3:12].reshape(3, 3)

    # --- outputs -----------------------------------------------------------------------

    def internal_wrench(self, solution, q, load=None):
        """Total internal force $n$ and moment $m$ (base frame) at the solution's nodes:
        $m = R_1 [m^b_x, m^b_y, \\sum_i G_iJ_i\\tau_i]$ (tubes present)."""
        load = Load() if load is None else load
        states = solution.states
        n = self.num_tubes
        ends = self.tube_ends(q)
        GJ = jnp.stack([t.torsional_stiffness for t in self.tubes])
        s_break = self.breakpoints(q, load)
        nodes = solution.s.shape[0] // (s_break.shape[0] - 1)
        # Which segment each node belongs to (nodes are laid out segment by segment).
        seg = jnp.repeat(jnp.arange(s_break.shape[0] - 1), nodes)
        mid = 0.5 * (s_break[seg] + s_break[seg + 1])
        present = jnp.stack([(mid < ends[i]) | (i == 0) for i in range(n)], axis=1)

        def one(y, mid_j):
            if self.formulation == "moment":
                mxy = y[15:17]
            else:
                sec = self._section(q, mid_j, mid_j)
                mxy = self._mxy(y[15:17], y[17 + n : 17 + 2 * n], sec)
            return mxy

        mxy = jax.vmap(one)(states, mid)
        mz = jnp.sum(jnp.where(present, GJ * states[:, 17 : 17 + n], 0.0), axis=1)
        mb = jnp.concatenate([mxy, mz[:, None]], axis=1)
        m = jnp.einsum("nij,nj->ni", solution.rotation, mb)
        return states[:, 12:15], m


# --- robot files ---------------------------------------------------------------------------


def _tube_keys():
    from .._schema import Key, non_negative, positive

    return {
        "outer_diameter": Key("number", required=True, check=positive),
        "inner_diameter": Key("number", default=0.0, check=non_negative),
        "straight_length": Key("number", required=True, check=non_negative),
        "curved_length": Key("number", required=True, check=non_negative),
        "curvature": Key("number"),
        "precurvature": Key("table"),
        "youngs_modulus": Key("number", required=True, check=positive),
        "shear_modulus": Key("number", check=positive),
        "poisson_ratio": Key(
            "number", check=lambda x: None if -1.0 < x < 0.5 else "must lie in (-1, 0.5)"
        ),
    }


def _precurvature_keys():
    from .._schema import Key

    return {
        "kind": Key(
            "string", required=True, choices=("constant", "polynomial", "tabulated")
        ),
        "curvature": Key("number"),
        "coefficients_x": Key("vector"),
        "coefficients_y": Key("vector"),
        "coefficients_z": Key("vector"),
        "arc_lengths": Key("vector"),
        "values": Key("tables"),
        "curvature_x": Key("vector"),
        "curvature_y": Key("vector"),
        "curvature_z": Key("vector"),
    }


def _precurvature_from_toml(table, where, source) -> AbstractPrecurvature:
    from .._schema import RobotFileError, check_table

    p = check_table(table, _precurvature_keys(), table=where, source=source)
    kind = p["kind"]
    allowed = {
        "constant": {"curvature"},
        "polynomial": {"coefficients_x", "coefficients_y", "coefficients_z"},
        "tabulated": {"arc_lengths", "curvature_x", "curvature_y", "curvature_z"},
    }[kind]
    for key, value in p.items():
        if key != "kind" and value is not None and key not in allowed:
            raise RobotFileError(
                f"{source}: [{where}] {key}: not a key of kind = {kind!r} "
                f"(allowed: {', '.join(sorted(allowed))})"
            )
    if kind == "constant":
        if p["curvature"] is None:
            raise RobotFileError(f"{source}: [{where}] curvature: missing required key")
        return ConstantPrecurvature(p["curvature"])
    if kind == "polynomial":
        rows = [p[f"coefficients_{a}"] or [] for a in "xyz"]
        if not any(rows):
            raise RobotFileError(
                f"{source}: [{where}] coefficients_x: give at least one of "
                "coefficients_x, coefficients_y, coefficients_z"
            )
        terms = max(len(r) for r in rows)
        c = np.zeros((3, terms))
        for j, r in enumerate(rows):
            c[j, : len(r)] = r
        return PolynomialPrecurvature(c)
    s = p["arc_lengths"]
    if s is None:
        raise RobotFileError(f"{source}: [{where}] arc_lengths: missing required key")
    if len(s) < 2 or not all(b > a for a, b in zip(s, s[1:])):
        raise RobotFileError(
            f"{source}: [{where}] arc_lengths = {s!r}: must be at least 2 increasing values"
        )
    cols = []
    for a in "xyz":
        v = p[f"curvature_{a}"]
        if v is None:
            v = [0.0] * len(s)
        if len(v) != len(s):
            raise RobotFileError(
                f"{source}: [{where}] curvature_{a} = {v!r}: must have {len(s)} entries, "
                "one per arc length"
            )
        cols.append(v)
    return TabulatedPrecurvature(s, np.stack(cols, axis=1))


def tube_from_toml(table: Any, where: str, source: str) -> Tube:
    """One `[[tubes]]` table."""
    from .._schema import RobotFileError, check_table

    t = check_table(table, _tube_keys(), table=where, source=source)
    if t["inner_diameter"] >= t["outer_diameter"]:
        raise RobotFileError(
            f"{source}: [{where}] inner_diameter = {t['inner_diameter']!r}: must be smaller "
            f"than outer_diameter = {t['outer_diameter']!r}"
        )
    if (t["shear_modulus"] is None) == (t["poisson_ratio"] is None):
        raise RobotFileError(
            f"{source}: [{where}] shear_modulus: give exactly one of shear_modulus and "
            "poisson_ratio"
        )
    if (t["curvature"] is None) == (t["precurvature"] is None):
        raise RobotFileError(
            f"{source}: [{where}] curvature: give exactly one of curvature and "
            "[precurvature]"
        )
    if t["straight_length"] + t["curved_length"] <= 0:
        raise RobotFileError(
            f"{source}: [{where}] curved_length = {t['curved_length']!r}: the tube length "
            "straight_length + curved_length must be positive"
        )
    precurvature = (
        None
        if t["precurvature"] is None
        else _precurvature_from_toml(t["precurvature"], f"{where}.precurvature", source)
    )
    return Tube.from_material(
        outer_diameter=t["outer_diameter"],
        inner_diameter=t["inner_diameter"],
        straight_length=t["straight_length"],
        curved_length=t["curved_length"],
        youngs_modulus=t["youngs_modulus"],
        shear_modulus=t["shear_modulus"],
        poisson_ratio=t["poisson_ratio"],
        curvature=t["curvature"],
        precurvature=precurvature,
    )


def from_toml(data: dict[str, Any], source: str):
    """`type = "concentric_tube"`: `[[tubes]]` tables (innermost first), an optional
    `[base]` table, and an optional `model` key: `"loaded"` (default, eq. 3.58),
    `"free_space"` (eqs. 3.19–3.25), `"transmissional_torsion"` or `"bending_only"`
    (the comparison models of 3.3)."""
    from .._schema import RobotFileError
    from ..io import base_pose_from_toml, check_top_level

    check_top_level(data, ("tubes", "base", "model"), source)
    if "tubes" not in data:
        raise RobotFileError(f"{source}: [[tubes]]: missing required array of tables")
    tubes_data = data["tubes"]
    if not isinstance(tubes_data, list) or not all(isinstance(t, dict) for t in tubes_data):
        raise RobotFileError(
            f"{source}: tubes = {tubes_data!r}: must be an array of tables ([[tubes]])"
        )
    if not tubes_data:
        raise RobotFileError(f"{source}: tubes = []: a robot needs at least one tube")
    model = data.get("model", "loaded")
    choices = ("loaded", "free_space", "transmissional_torsion", "bending_only")
    if model not in choices:
        raise RobotFileError(
            f"{source}: model = {model!r}: must be one of {', '.join(choices)}"
        )
    tubes = tuple(
        tube_from_toml(t, f"tubes[{i}]", source) for i, t in enumerate(tubes_data)
    )
    for i in range(len(tubes) - 1):
        inner, outer = tubes[i], tubes[i + 1]
        if float(inner.outer_diameter) > float(outer.inner_diameter) + 1e-12:
            raise RobotFileError(
                f"{source}: [tubes[{i}]] outer_diameter = {float(inner.outer_diameter)!r}: "
                f"larger than the inner_diameter = {float(outer.inner_diameter)!r} of "
                f"tubes[{i + 1}] around it (tubes are listed innermost first)"
            )
    position, rotation = base_pose_from_toml(data, source)
    return make_robot(tubes, model=model, base_position=position, base_rotation=rotation)


def make_robot(
    tubes,
    *,
    model: str = "loaded",
    base_position=(0.0, 0.0, 0.0),
    base_rotation=None,
) -> AbstractConcentricTubeRobot:
    """A concentric-tube robot from its tubes (innermost first).

    **Arguments:**

    - `tubes`: sequence of [`Tube`][].
    - `model`: `"loaded"` ([`LoadedConcentricTubeRobot`][]), `"free_space"`,
      `"transmissional_torsion"` or `"bending_only"` ([`ConcentricTubeRobot`][]).
    - `base_position`, `base_rotation`: pose of the $s = 0$ frame.
    """
    tubes = tuple(tubes)
    if not tubes:
        raise ValueError("a concentric-tube robot needs at least one tube")
    p0 = _f(base_position)
    R0 = jnp.eye(3) if base_rotation is None else _f(base_rotation)
    if model == "loaded":
        return LoadedConcentricTubeRobot(tubes, p0, R0)
    torsion = {"free_space": "full", "transmissional_torsion": "transmissional",
               "bending_only": "none"}
    if model not in torsion:
        raise ValueError(
            f"model = {model!r}: must be one of loaded, {', '.join(torsion)}"
        )
    return ConcentricTubeRobot(tubes, p0, R0, torsion[model])


__all__ = [
    "AbstractConcentricTubeRobot",
    "AbstractPrecurvature",
    "ConcentricTubeRobot",
    "ConstantPrecurvature",
    "LoadedConcentricTubeRobot",
    "PolynomialPrecurvature",
    "TabulatedPrecurvature",
    "Tube",
    "from_toml",
    "make_robot",
]
