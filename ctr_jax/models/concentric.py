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
import functools
import math
import warnings
from typing import ClassVar, Literal, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float

from .._core.actuation import ActuationSpec, ActuatorGroup, Rule, numpy_if_concrete
from .._core.problem import AbstractRobotModel, Segment
from .._core.state import StateLayout
from .._load import Load
from ..lie import rot_z, rotation_tangents, times_hat, times_hat_rows, transpose_times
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


LOADED_STEPS_PER_RADIAN = 10.5
"""Default RK4 steps per segment per radian of turning, loaded model (see
`AbstractConcentricTubeRobot.default_integrator`)."""
FREE_SPACE_STEPS_PER_RADIAN = 8.0
"""The same for the free-space model."""


@functools.cache
def free_space_state(num_tubes: int) -> StateLayout:
    """The free-space model's state (11 + 4n): position, Bishop frame, the cosine and
    sine of each tube's angle $\\psi_i$, each tube's twist $\\tau_i$, the exposed
    lengths of tubes 2…n (see [`ConcentricTubeRobot`][])."""
    n = num_tubes
    return StateLayout(p=3, R=9, cos=n, sin=n, tau=n, exposed=n - 1)


@functools.cache
def loaded_state(num_tubes: int) -> StateLayout:
    """The loaded model's state (16 + 4n): position, tube 1's material frame, internal
    force, the bending part of the moment $m^b_{xy}$ (or of the curvature $u_{1,xy}$ in
    the curvature form), each tube's twist $\\tau_i$, the cosine and sine of its angle
    $\\theta_i$ relative to tube 1, the exposed lengths of tubes 2…n (see
    [`LoadedConcentricTubeRobot`][])."""
    n = num_tubes
    return StateLayout(p=3, R=9, n=3, bending=2, tau=n, cos=n, sin=n, exposed=n - 1)


class _Section(NamedTuple):
    """Per-tube data on one segment, each of shape (tubes,)."""

    present: Array
    curved: Array
    EI: Array  # E_i I_i where present, else 0
    ratio: Array  # E_i I_i / G_i J_i
    GJ: Array
    ux: Array  # u*_i components (0 where straight or absent); uy, uz None if zero
    uy: Array | None
    uz: Array | None


def _lengths(robot):
    """$L_i$ as NumPy values where the tube parameters are concrete (the usual case:
    the actuation checks then run without JAX dispatch), else as traced arrays."""
    return (numpy_if_concrete(robot.straight_length)
            + numpy_if_concrete(robot.curved_length))


def tube_actuator_groups(robot) -> tuple[ActuatorGroup, ActuatorGroup]:
    """The actuator groups of concentric tubes: α (rad; sampled from $[-\\pi, \\pi]$,
    not limited) and β (m, limited to $[-L_i, 0]$), one per tube, innermost first, both
    0 at rest. (Module functions: an equinox bound method costs more to build than
    the check it serves.)"""
    n = robot.num_tubes
    zeros = np.zeros(n)
    lengths = _lengths(robot)
    per = "one per tube, innermost first"
    alpha = ActuatorGroup("alpha", "rad", np.full(n, -np.pi), np.full(n, np.pi),
                          zeros, limits="none", per=per)
    beta = ActuatorGroup(
        "beta", "m", -lengths, zeros, zeros, per=per,
        lower_reason="-L_i: the tube would lie entirely behind s = 0",
        upper_reason="tube bases stay behind s = 0",
    )
    return alpha, beta


def tube_actuation_rules(robot, size: int) -> list[Rule]:
    """Beyond each β's range: every inner tube's base behind the next one's
    ($\\beta_i \\le \\beta_{i+1}$) and its end beyond it
    ($\\beta_{i+1} + L_{i+1} \\le \\beta_i + L_i$), and the innermost tube's end
    in front of $s = 0$ ($\\beta_1 + L_1 > 0$); coefficient rows of length `size`
    (the tubes' actuators first)."""
    n = robot.num_tubes
    L = _lengths(robot)

    def row(entries):
        r = [0.0] * size
        for j, a in entries:
            r[j] = a
        return tuple(r)

    rules = []
    for i in range(n - 1):
        b, b_next = n + i, n + i + 1
        rules.append(Rule(
            row([(b, 1.0), (b_next, -1.0)]), 0.0,
            f"beta_{i + 1} = {{q[{b}]!r}} m > beta_{i + 2} = {{q[{b_next}]!r}} m: inner "
            "tube bases must lie behind outer ones (beta_1 <= ... <= beta_n)"))
        rules.append(Rule(
            row([(b_next, 1.0), (b, -1.0)]), L[i] - L[i + 1],
            f"beta_{i + 1} = {{q[{b}]!r}} m puts the end of tube {i + 1} behind the end "
            f"of tube {i + 2} (beta_{i + 2} = {{q[{b_next}]!r}} m): inner tubes must "
            "reach at least as far as outer ones (beta_i + L_i >= beta_i+1 + L_i+1)"))
    length = "" if not isinstance(L, np.ndarray) else f" (length {float(L[0])!r} m)"
    rules.append(Rule(
        row([(n, -1.0)]), L[0],
        f"beta_1 = {{q[{n}]!r}} m retracts the innermost tube{length} entirely behind "
        "s = 0", strict=True))
    return rules


def _tsum(terms):
    """A sum over the (few, static) tubes written out, of an array's entries along its
    first axis or of any iterable: XLA on CPU does not fuse a reduction with what
    follows it, and the vector fields are small enough that every unfused kernel costs
    more than its arithmetic."""
    terms = iter(terms)
    total = next(terms)
    for t in terms:
        total = total + t
    return total


def _first(n):
    """The one-hot vector $e_1$ over the tubes (tube 1 takes axial external moments)."""
    return np.arange(n) == 0


def _opt(x, fn):
    return None if x is None else fn(x)


class AbstractConcentricTubeRobot(AbstractRobotModel):
    """What every concentric-tube model shares: tubes, base pose, actuation,
    breakpoints.

    Tube parameters are stored stacked, one entry per tube (innermost first), so the
    vector fields are vectorised over tubes; [`Tube`][] objects are views
    (`robot.tubes`).

    **Fields:**

    - `outer_diameter`, `inner_diameter` (m), `youngs_modulus`, `shear_modulus` (Pa),
      `straight_length`, `curved_length` (m): shape (tubes,).
    - `precurvatures`: one [`AbstractPrecurvature`][] per tube.
    - `base_position`, `base_rotation`: pose of the $s = 0$ frame.
    """

    outer_diameter: Float[Array, " tubes"]
    inner_diameter: Float[Array, " tubes"]
    youngs_modulus: Float[Array, " tubes"]
    shear_modulus: Float[Array, " tubes"]
    straight_length: Float[Array, " tubes"]
    curved_length: Float[Array, " tubes"]
    precurvatures: tuple[AbstractPrecurvature, ...]
    base_position: Float[Array, "3"]
    base_rotation: Float[Array, "3 3"]
    steps_per_segment: int | None = eqx.field(static=True, default=None)
    """RK4 steps per segment of the default integrator; `None`: from the geometry (see
    `default_integrator`)."""

    # All segments in one `lax.scan`: the vector fields read the segment's midpoint and
    # `jump` indexes breakpoints with jnp, never the segment index in Python.
    scan_segments: ClassVar[bool] = True
    steps_per_radian: ClassVar[float] = LOADED_STEPS_PER_RADIAN

    # --- structure -------------------------------------------------------------------

    @property
    def num_tubes(self) -> int:
        return len(self.precurvatures)

    @property
    def num_actuators(self) -> int:
        return 2 * self.num_tubes

    def num_segments(self, load: Load) -> int:
        return 2 * self.num_tubes + self.num_point_loads(load)

    def num_point_loads(self, load: Load) -> int:
        return 0  # the free-space model takes no point loads

    @property
    def tubes(self) -> tuple[Tube, ...]:
        """The tubes, innermost first, as [`Tube`][] objects."""
        return tuple(
            Tube(
                self.outer_diameter[i],
                self.inner_diameter[i],
                self.youngs_modulus[i],
                self.shear_modulus[i],
                self.straight_length[i],
                self.curved_length[i],
                self.precurvatures[i],
            )
            for i in range(self.num_tubes)
        )

    @property
    def lengths(self) -> Float[Array, " tubes"]:
        """$L_i = L_{s,i} + L_{c,i}$ (m)."""
        return self.straight_length + self.curved_length

    @property
    def bending_stiffness(self) -> Float[Array, " tubes"]:
        """$E_iI_i$ (N·m²), $I = \\pi (D^4 - d^4)/64$."""
        D, d = self.outer_diameter, self.inner_diameter
        return self.youngs_modulus * (jnp.pi / 64.0) * (D**4 - d**4)

    @property
    def torsional_stiffness(self) -> Float[Array, " tubes"]:
        """$G_iJ_i$ (N·m²), $J = 2I$."""
        D, d = self.outer_diameter, self.inner_diameter
        return self.shear_modulus * (jnp.pi / 32.0) * (D**4 - d**4)

    @property
    def _planar(self) -> bool:
        return all(isinstance(p, ConstantPrecurvature) for p in self.precurvatures)

    # --- actuation ---------------------------------------------------------------------

    def split_actuation(self, q):
        """$(\\alpha, \\beta)$ from $q = [\\alpha; \\beta]$."""
        n = self.num_tubes
        return q[:n], q[n : 2 * n]

    @property
    def actuation_spec(self) -> ActuationSpec:
        """$q = [\\alpha; \\beta]$: see [`tube_actuator_groups`][] and
        [`tube_actuation_rules`][]."""
        return ActuationSpec(tube_actuator_groups(self),
                             tube_actuation_rules(self, 2 * self.num_tubes))

    def actuation_from_unit(self, unit):
        """The unit cube onto admissible actuations: α affinely onto $[-\\pi, \\pi]$;
        $\\beta_n \\in [-L_n, 0]$, then each inner $\\beta_i$ between its bounds
        $\\max(\\beta_{i+1} + L_{i+1} - L_i, -L_i) \\le \\beta_i \\le \\beta_{i+1}$
        (with $\\beta_1 + L_1 > 0$)."""
        n = self.num_tubes
        L = self.lengths
        alpha = -jnp.pi + 2.0 * jnp.pi * unit[:n]
        betas = [None] * n
        betas[n - 1] = -unit[2 * n - 1] * L[n - 1]
        for i in range(n - 2, -1, -1):
            hi = betas[i + 1]
            lo = jnp.maximum(hi + L[i + 1] - L[i], -L[i] * (1.0 - 1e-6))
            betas[i] = hi + unit[n + i] * (jnp.minimum(lo, hi) - hi)
        if n == 1:
            betas[0] = -unit[1] * L[0] * (1.0 - 1e-6)
        return jnp.concatenate([alpha, jnp.stack(betas)])

    def homotopy(self, q, load, fraction, path=0):
        """Rotate the tubes from aligned (fraction 0: every tube at the base angle of a
        reference tube; for planar precurvature all in one plane with zero torsion) to
        the asked-for angles, with the load scaled alike. Angles relative to the
        reference are taken in $(-\\pi, \\pi]$ (the same configuration, the shortest
        rotation).

        Paths differ in the reference tube: path 0 rotates the tubes about tube 1's
        angle, path 1 about the outermost tube's, path $k \\ge 2$ about tube $k$'s. Where
        two tubes are nearly opposed, the branch followed from one reference can fold
        before the target while the one followed from another reaches it."""
        n = self.num_tubes
        alpha, beta = self.split_actuation(q)
        order = jnp.asarray([0, n - 1, *range(1, n - 1)][:n])
        a_ref = alpha[order[path]]
        rel = alpha - a_ref
        rel = rel - 2.0 * jnp.pi * jnp.round(rel / (2.0 * jnp.pi))
        alpha_f = a_ref + fraction * rel
        return jnp.concatenate([alpha_f, beta]), load.scaled(fraction)

    @property
    def num_homotopy_paths(self) -> int:
        return self.num_tubes

    # --- geometry ------------------------------------------------------------------------

    def tube_ends(self, q):
        """Arc lengths $\\beta_i + L_i$ of the tube ends (< 0: fully retracted)."""
        return self.split_actuation(q)[1] + self.lengths

    def tube_transitions(self, q):
        """Arc lengths $\\beta_i + L_{s,i}$ where each tube's curved part begins."""
        return self.split_actuation(q)[1] + self.straight_length

    def arc_length(self, q):
        """$\\ell = \\beta_1 + L_1$, the tip."""
        return q[self.num_tubes] + self.lengths[0]

    clip_breakpoints: ClassVar[bool] = True  # retracting tubes pass the tip

    def transitions(self, q):
        """Every tube's straight-to-curved transition, then the ends of tubes 2…n."""
        return jnp.concatenate([self.tube_transitions(q), self.tube_ends(q)[1:]])

    def _section(self, q, s, s_mid) -> _Section:
        """Which tubes are present and curved on the segment with midpoint `s_mid`,
        their stiffnesses and $u^*(s)$."""
        n = self.num_tubes
        ends, trans = self.tube_ends(q), self.tube_transitions(q)
        present = (s_mid < ends) | _first(n)
        curved = (s_mid > trans) & present
        EI_all = self.bending_stiffness
        GJ = self.torsional_stiffness
        EI = jnp.where(present, EI_all, 0.0)
        if self._planar:
            kappa = jnp.stack([p.curvature for p in self.precurvatures])
            return _Section(
                present, curved, EI, EI_all / GJ, GJ, jnp.where(curved, kappa, 0.0), None, None
            )
        sigma = jnp.maximum(s - trans, 0.0)
        u = jnp.stack([self.precurvatures[i](sigma[i]) for i in range(n)])
        u = jnp.where(curved[:, None], u, 0.0)
        return _Section(present, curved, EI, EI_all / GJ, GJ, u[:, 0], u[:, 1], u[:, 2])

    def segment_data(self, q, load, segment) -> "SegmentData":
        """The constants of `segment` for `vector_field_rows` (one sample)."""
        mid = segment.midpoint
        planar = self._planar
        sec = self._section(q, mid, mid)
        if not planar:
            sec = sec._replace(ux=None, uy=None, uz=None)
        return SegmentData(
            sec,
            1.0 / jnp.sum(sec.EI),
            1.0 / sec.GJ[0],
            None if planar else self.tube_transitions(q),
            load.distributed_force,
            load.distributed_moment,
        )

    def _u_star_rows(self, s, data):
        """$u^*_i(s)$ of every tube as lists of rows $(u^*_x, u^*_y, u^*_z)$ (`None` for
        the y and z lists when the precurvature is planar)."""
        n = self.num_tubes
        sec = data.section
        if self._planar:
            return [sec.ux[i] for i in range(n)], None, None
        ux, uy, uz = [], [], []
        for i in range(n):
            sigma = jnp.maximum(s - data.transitions[i], 0.0)
            u = _precurvature_rows(self.precurvatures[i], sigma)
            curved = sec.curved[i]
            ux.append(jnp.where(curved, u[0], 0.0))
            uy.append(jnp.where(curved, u[1], 0.0))
            uz.append(jnp.where(curved, u[2], 0.0))
        return ux, uy, uz

    def _precurvature_derivative(self, q, s, sec):
        """$du^*_i/ds$ on the segment, shape (tubes, 3) (zero where straight)."""
        if self._planar:
            return jnp.zeros((self.num_tubes, 3), s.dtype)
        sigma = jnp.maximum(s - self.tube_transitions(q), 0.0)
        du = jnp.stack(
            [self.precurvatures[i].derivative(sigma[i]) for i in range(self.num_tubes)]
        )
        return jnp.where(sec.curved[:, None], du, 0.0)

    def moment_scale(self):
        """$\\sum_i E_iI_i / L_1$ (N·m), the size of the moment residuals."""
        return jnp.sum(self.bending_stiffness) / self.lengths[0]

    # --- outputs -----------------------------------------------------------------------

    def tube_mask(self, solution) -> Bool[Array, "nodes tubes"]:
        """True where tube $i$ is present at the solution's nodes (from the
        exposed-length states, which grow with $s$ while a tube is present and then
        freeze)."""
        s = solution.s
        exposed = self.state_layout.get(solution.states, "exposed")
        cols = [jnp.ones_like(s, dtype=bool)]
        cols += [exposed[:, i] >= s - 1e-12 for i in range(self.num_tubes - 1)]
        return jnp.stack(cols, axis=1)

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

    @property
    def num_states(self) -> int:
        return self.state_layout.size

    @property
    @abc.abstractmethod
    def state_layout(self) -> StateLayout:
        """Both models' states have the blocks `p`, `R`, `tau` (twists), `cos`, `sin`
        (of the tube angles) and `exposed` (lengths of tubes 2…n)."""

    def _exposed_rates(self, sec):
        """d/ds of the exposed lengths of tubes 2…n: 1 where present."""
        return jnp.where(sec.present[1:], 1.0, 0.0)

    def describe(self) -> dict:
        keys = ("outer_diameter", "inner_diameter", "straight_length", "curved_length",
                "youngs_modulus", "shear_modulus")
        return {
            "type": type(self).__name__,
            "tubes": [
                {k: float(getattr(self, k)[i]) for k in keys} for i in range(self.num_tubes)
            ],
        }

    def tube_angles(self, solution) -> Float[Array, "nodes tubes"]:
        """Each tube's angle about the backbone tangent at the nodes (rad, in
        $(-\\pi, \\pi]$): $\\psi_i$ relative to the Bishop frame in the free-space model,
        $\\theta_i$ relative to tube 1 in the loaded model."""
        layout, states = self.state_layout, solution.states
        return jnp.arctan2(layout.get(states, "sin"), layout.get(states, "cos"))

    def torsion(self, solution) -> Float[Array, "nodes tubes"]:
        """Elastic twist $\\tau_i = u_{iz} - u^*_{iz}$ of every tube at the nodes (1/m)."""
        return self.state_layout.get(solution.states, "tau")

    def _fields(self):
        return (
            self.outer_diameter,
            self.inner_diameter,
            self.youngs_modulus,
            self.shear_modulus,
            self.straight_length,
            self.curved_length,
            self.precurvatures,
            self.base_position,
            self.base_rotation,
            self.steps_per_segment,
        )

    def default_integrator(self):
        """RK4 with `steps_per_segment` steps, by default
        $\\min(48, \\max(8, \\lceil c\\,\\max_i \\kappa_i L_{c,i} \\rceil))$ with
        $\\kappa_i L_{c,i}$ the largest turning angle of a tube's curved part (rad) and
        $c$ = 10.5 steps per radian for the loaded model, 8 for the free-space model
        (no load, smaller errors). Calibrated on the built-in robots against RK4 at 256
        (loaded) or 128 (free space) steps, `benchmarks/accuracy.py` and 200 random
        configurations respectively: loaded, 64 random configurations with and without
        a 0.4 N tip force, ≤ 0.7 µm max tip error on every robot (Table 5.1: 32 steps;
        Tables 3.2 and 5.3: 13 and 8; a robot with 50 mm curved parts: 8); free space
        ≤ 0.36 µm (Table 5.1: 25 steps, 24 gave 0.31 µm; Table 3.1: 23, 22 gave
        0.09 µm; Table 3.2: 10, 8 gave 0.36 µm; Table 5.3: 8)."""
        from .._core.integrate import FixedStep

        steps = self.steps_per_segment
        if steps is None:
            steps = default_steps(self.precurvatures, self.curved_length,
                                  self.steps_per_radian)
        return FixedStep(steps_per_segment=steps)


def default_steps(precurvatures, curved_length,
                  per_radian: float = LOADED_STEPS_PER_RADIAN) -> int:
    """The default RK4 steps per segment of a concentric-tube robot (see
    `AbstractConcentricTubeRobot.default_integrator`; `per_radian` is
    `LOADED_STEPS_PER_RADIAN` or `FREE_SPACE_STEPS_PER_RADIAN`); 32 when the geometry is
    traced."""
    try:
        lc = np.asarray(curved_length, dtype=float)
        turning = 0.0
        for p, length in zip(precurvatures, lc):
            sigma = jnp.linspace(0.0, float(length), 33)
            u = np.asarray(jax.vmap(p)(sigma))
            turning = max(turning, float(np.max(np.linalg.norm(u, axis=1))) * float(length))
    except (jax.errors.ConcretizationTypeError, jax.errors.TracerArrayConversionError):
        return 32
    return int(min(48, max(8, math.ceil(per_radian * turning))))


def _bending_sum(EI, ux, uy, c, s, mx=0.0, my=0.0):
    """$m + \\sum_j E_jI_j R_{\\theta_j} u^*_{j,xy}$ and $\\sum_j E_jI_j$ (eq. 3.56), the
    sums written out over the tubes. Every argument is indexed by tube (an array with
    the tube axis first, or a list of rows); `uy=None` for $u^*_y = 0$."""
    n = len(c)
    if uy is None:
        ax = mx + _tsum(EI[i] * ux[i] * c[i] for i in range(n))
        ay = my + _tsum(EI[i] * ux[i] * s[i] for i in range(n))
    else:
        ax = mx + _tsum(EI[i] * (c[i] * ux[i] - s[i] * uy[i]) for i in range(n))
        ay = my + _tsum(EI[i] * (s[i] * ux[i] + c[i] * uy[i]) for i in range(n))
    return ax, ay, _tsum(EI[i] for i in range(n))


def _torsion_rate(ratio, ux, uy, uix, uiy):
    """$\\frac{E_iI_i}{G_iJ_i}(u_{ix}u^*_{iy} - u_{iy}u^*_{ix})$ for one tube (or, with
    arrays, every tube), zero where a tube is straight or absent (eqs. 3.20, 3.55)."""
    if uy is None:
        return -ratio * uiy * ux
    return ratio * (uix * uy - uiy * ux)


def _precurvature_rows(p, sigma):
    """$u^*(\\sigma)$ of one tube as three rows of the shape of `sigma`."""
    if jnp.ndim(sigma) == 0:
        u = p(sigma)
        return u[0], u[1], u[2]
    u = jax.vmap(p)(sigma.reshape(-1))
    return tuple(u[:, j].reshape(sigma.shape) for j in range(3))


class SegmentData(NamedTuple):
    """What a concentric-tube vector field needs from one segment: the section
    (`_Section`: which tubes are present and curved, stiffnesses, and for planar
    precurvature $u^*_x$), the arc lengths where the curved parts begin (general
    precurvature, evaluated at each $s$) and the distributed loads. Arrays keep the
    tube (or xyz) axis first, any batch axes after it."""

    section: _Section
    bending_inverse: Array  # 1 / sum of E_i I_i over the tubes present
    torsion_inverse: Array  # 1 / G_1 J_1
    transitions: Array | None
    distributed_force: Array  # (the free-space model ignores loads)
    distributed_moment: Array


class ConcentricTubeRobot(AbstractConcentricTubeRobot):
    """The free-space concentric-tube model (eqs. 3.19–3.25).

    State $y = [p, R_B, \\cos\\psi_1 \\dots \\cos\\psi_n, \\sin\\psi_1 \\dots \\sin\\psi_n,
    \\tau_1 \\dots \\tau_n, e_2 \\dots e_n]$ (11 + 4n): backbone position, Bishop frame
    $R_B$ ($u_{Bz} = 0$), the cosine and sine of each tube's angle $\\psi_i$ about the
    tangent relative to $R_B$ (carried as states, $(\\cos\\psi)' = -\\sin\\psi\\,\\psi'$ and
    $(\\sin\\psi)' = \\cos\\psi\\,\\psi'$: a float64 sine costs a hundred multiplications on
    CPU, and the vector field needs only these), its twist $\\tau_i$, and the exposed
    lengths $e_i$ of tubes 2…n ($e_i' = 1$ while present; for plots and masks):

    $$\\psi_i' = \\tau_i + u^*_{iz},\\quad \\tau_i' = \\frac{E_iI_i}{G_iJ_i}
    (u_{ix}u^*_{iy} - u_{iy}u^*_{ix}),\\quad u_B = \\frac{1}{EI}\\sum_j E_jI_j
    R_{\\psi_j} u^*_{j},\\quad u_{i,xy} = R_{\\psi_i}^T u_{B,xy}$$

    (eqs. 3.19, 3.20, 3.22, 3.25), sums over the tubes present. Unknowns
    $\\tau_i(0)$; $\\psi_i(0) = \\alpha_i - \\beta_i \\tau_i(0)$ (eq. 3.23); distal
    conditions $G_iJ_i\\tau_i(\\beta_i + L_i) = 0$ (eq. 3.24). The reported frame is
    tube 1's material frame $R_B R_z(\\psi_1)$. External loads are ignored (use
    [`LoadedConcentricTubeRobot`][]).

    `torsion_model` (static) selects the model of 3.3: `"full"` (the model above),
    `"transmissional"` (torsionally rigid curved parts: twist only in the straight
    parts), `"none"` (bending only: every tube keeps its base angle,
    $\\psi_i = \\alpha_i$).
    """

    steps_per_radian: ClassVar[float] = FREE_SPACE_STEPS_PER_RADIAN
    torsion_model: str = eqx.field(static=True, default="full")

    def __check_init__(self):
        if self.torsion_model not in ("full", "transmissional", "none"):
            raise ValueError(
                f"torsion_model = {self.torsion_model!r}: must be one of full, "
                "transmissional, none"
            )

    @classmethod
    def from_tubes(
        cls,
        tubes,
        *,
        torsion_model: str = "full",
        base_position=(0.0, 0.0, 0.0),
        base_rotation=None,
    ) -> "ConcentricTubeRobot":
        """The free-space model of `tubes` (a sequence of [`Tube`][], innermost
        first), its integrator steps set by the precurvature (see
        `default_integrator`).

        - `torsion_model`: `"full"`, `"transmissional"` or `"none"` (see above).
        - `base_position`, `base_rotation`: pose of the $s = 0$ frame.
        """
        names = {"full": "free_space", "transmissional": "transmissional_torsion",
                 "none": "bending_only"}
        if torsion_model not in names:
            raise ValueError(
                f"torsion_model = {torsion_model!r}: must be one of {', '.join(names)}"
            )
        return make_robot(tubes, model=names[torsion_model], base_position=base_position,
                          base_rotation=base_rotation)

    @property
    def state_layout(self) -> StateLayout:
        """[`free_space_state`][]: $[p, R_B, \\cos\\psi, \\sin\\psi, \\tau, e]$."""
        return free_space_state(self.num_tubes)

    @property
    def num_unknowns(self) -> int:
        return self.num_tubes

    def initial_state(self, unknowns, q, load):
        alpha, beta = self.split_actuation(q)
        tau0 = unknowns
        psi0 = alpha if self.torsion_model == "none" else alpha - beta * tau0
        exposed = jnp.zeros(self.num_tubes - 1, psi0.dtype)
        return self.state_layout.pack(
            p=self.base_position, R=self.base_rotation.reshape(9), cos=jnp.cos(psi0),
            sin=jnp.sin(psi0), tau=tau0, exposed=exposed,
        )

    @property
    def has_rows_kernel(self) -> bool:
        return True

    def vector_field(self, s, y, q, load, segment: Segment):
        layout = self.state_layout
        R = layout.get(y, "R", shape=(3, 3))
        c, sn, tau = layout.get(y, "cos"), layout.get(y, "sin"), layout.get(y, "tau")
        sec = self._section(q, s, segment.midpoint)
        ax, ay, EI_sum = _bending_sum(sec.EI, sec.ux, sec.uy, c, sn)
        ubx, uby = ax / EI_sum, ay / EI_sum
        uix = c * ubx + sn * uby
        uiy = -sn * ubx + c * uby
        dtau = _torsion_rate(sec.ratio, sec.ux, sec.uy, uix, uiy)
        uz = 0.0 if sec.uz is None else sec.uz
        if self.torsion_model == "full":
            dpsi = tau + uz
        elif self.torsion_model == "transmissional":
            dpsi = jnp.where(sec.curved, uz, tau)
        else:
            dpsi = uz + jnp.zeros_like(tau)
        dpsi = jnp.where(sec.present, dpsi, 0.0)
        dR = times_hat(R, ubx, uby, None)
        return layout.pack(p=R[:, 2], R=dR, cos=-sn * dpsi, sin=c * dpsi, tau=dtau,
                           exposed=self._exposed_rates(sec))

    def vector_field_rows(self, s, y, data: SegmentData):
        """`vector_field` on the entries of the state (`y` a list of rows of one shape,
        `(batch,)` in a batch-last integration; see
        `ctr_jax._core.integrate.integrate_batch`), the sums over tubes written out.
        The same equations in another layout (`tests/test_batch.py` pins the two
        equal): per sample, the tube-vectorised form compiles in half the time."""
        n, layout = self.num_tubes, self.state_layout
        sec = data.section
        R = layout.get(y, "R")
        c, sn, tau = layout.get(y, "cos"), layout.get(y, "sin"), layout.get(y, "tau")
        ux, uy, uz = self._u_star_rows(s, data)
        ax, ay, _ = _bending_sum(sec.EI, ux, uy, c, sn)
        ubx, uby = ax * data.bending_inverse, ay * data.bending_inverse
        dc, ds, dtau = [], [], []
        for i in range(n):
            uix = c[i] * ubx + sn[i] * uby
            uiy = -sn[i] * ubx + c[i] * uby
            dtau.append(_torsion_rate(sec.ratio[i], ux[i], None if uy is None else uy[i],
                                      uix, uiy))
            uzi = 0.0 if uz is None else uz[i]
            if self.torsion_model == "full":
                dpsi = tau[i] + uzi
            elif self.torsion_model == "transmissional":
                dpsi = jnp.where(sec.curved[i], uzi, tau[i])
            else:
                dpsi = uzi + jnp.zeros_like(tau[i])
            if i > 0:  # tube 1 is always present
                dpsi = jnp.where(sec.present[i], dpsi, 0.0)
            dc.append(-sn[i] * dpsi)
            ds.append(c[i] * dpsi)
        exposed = [jnp.where(sec.present[i], 1.0, 0.0) + jnp.zeros_like(ubx)
                   for i in range(1, n)]
        return [R[2], R[5], R[8], *times_hat_rows(R, ubx, uby, None), *dc, *ds, *dtau,
                *exposed]

    def residual(self, y_end, q, load):
        return self.torsional_stiffness * self.state_layout.get(y_end, "tau")

    def stability_coordinates(self, s, states, tangents, q, load):
        """$\\delta\\psi_i$ (dual to the torsional moments $G_iJ_i\\tau_i$; a tube's angle
        stays constant beyond its end)."""
        del s, q, load
        layout = self.state_layout
        c, sn = layout.get(states, "cos")[..., None], layout.get(states, "sin")[..., None]
        dc, ds = tangents[:, layout.slice("cos"), :], tangents[:, layout.slice("sin"), :]
        return c * ds - sn * dc

    def residual_scale(self, q, load):
        return jnp.full(self.num_tubes, self.moment_scale())

    def pose(self, y):
        layout = self.state_layout
        R_B, p = layout.get(y, "R", shape=(3, 3)), layout.get(y, "p")
        # Tube 1's angle: the first entries of the cosines and sines.
        return p, R_B @ rot_z(y[layout.offset("cos")], y[layout.offset("sin")])

    def with_torsion_model(self, torsion_model: TorsionModel) -> "ConcentricTubeRobot":
        """The same robot under another torsion model of 3.3."""
        return ConcentricTubeRobot(*self._fields(), torsion_model)

    def loaded(self) -> "LoadedConcentricTubeRobot":
        """The same robot under the loaded model (eq. 3.58)."""
        return LoadedConcentricTubeRobot(*self._fields())


class LoadedConcentricTubeRobot(AbstractConcentricTubeRobot):
    """The externally loaded concentric-tube model (eq. 3.58; eqs. 5.17–5.21).

    State $y = [p, R_1, n, m^b_x, m^b_y, \\tau_1 \\dots \\tau_n, \\cos\\theta_1 \\dots
    \\cos\\theta_n, \\sin\\theta_1 \\dots \\sin\\theta_n, e_2 \\dots e_n]$ (16 + 4n):
    position, tube 1's material frame, internal force (base frame), the bending part of
    the total moment in tube 1's frame, each tube's twist, the cosine and sine of its
    angle $\\theta_i$ relative to tube 1 ($\\theta_1 \\equiv 0$; carried as states since
    the vector field needs only them and a float64 sine is costly on CPU), and the
    exposed lengths $e_i$ ($e_i' = 1$ while tube $i$ is present). With

    $$u_{1,xy} = \\frac{1}{EI}\\Big(m^b_{xy} + \\sum_j R_{\\theta_j} E_jI_j u^*_{j,xy}\\Big),
    \\quad u_{i,xy} = R_{\\theta_i}^T u_{1,xy},\\quad u_{iz} = \\tau_i + u^*_{iz}$$

    (eqs. 3.56, 3.57):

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

    `formulation` (static): `"moment"` (the $m^b$ states above) or `"curvature"`
    (the alternate form with $u_{1,xy}$ as states, eq. 3.54, whose states jump where
    the section changes; it exists to cross-check the moment form). The unknowns are
    $[\\tau(0), m^b_{xy}(0)]$ in both.
    """

    formulation: str = eqx.field(static=True, default="moment")

    def __check_init__(self):
        if self.formulation not in ("moment", "curvature"):
            raise ValueError(
                f"formulation = {self.formulation!r}: must be 'moment' or 'curvature'"
            )

    @classmethod
    def from_tubes(
        cls, tubes, *, base_position=(0.0, 0.0, 0.0), base_rotation=None
    ) -> "LoadedConcentricTubeRobot":
        """The loaded model of `tubes` (a sequence of [`Tube`][], innermost first),
        its integrator steps set by the precurvature (see `default_integrator`).

        - `base_position`, `base_rotation`: pose of the $s = 0$ frame.
        """
        return make_robot(tubes, model="loaded", base_position=base_position,
                          base_rotation=base_rotation)

    def num_point_loads(self, load):
        return load.num_point_loads

    @property
    def state_layout(self) -> StateLayout:
        """[`loaded_state`][]: $[p, R_1, n, m^b_{xy}, \\tau, \\cos\\theta, \\sin\\theta,
        e]$ (the block `bending`: $m^b_{xy}$, or $u_{1,xy}$ in the curvature form)."""
        return loaded_state(self.num_tubes)

    @property
    def num_unknowns(self) -> int:
        return self.num_tubes + 2

    def _cos_sin(self, y):
        """$\\cos\\theta_i$ and $\\sin\\theta_i$ from the state."""
        layout = self.state_layout
        return layout.get(y, "cos"), layout.get(y, "sin")

    def free_space(self, torsion_model: TorsionModel = "full") -> ConcentricTubeRobot:
        """The same robot under the free-space model (eqs. 3.19–3.25), with the
        free-space model's default step count (see `default_integrator`)."""
        fields = list(self._fields())
        if self.steps_per_segment is not None:
            fields[-1] = default_steps(self.precurvatures, self.curved_length,
                                       ConcentricTubeRobot.steps_per_radian)
        return ConcentricTubeRobot(*fields, torsion_model)

    def unknowns_from_free_space(self, free_unknowns, q):
        """This model's unknowns at zero load for a root of the free-space model: the
        same torsions $\\tau_i(0)$, and no bending moment at the base (without load
        the internal moment vanishes along the whole robot)."""
        del q
        return jnp.concatenate([free_unknowns, jnp.zeros(2, free_unknowns.dtype)])

    def with_formulation(self, formulation) -> "LoadedConcentricTubeRobot":
        """The same robot with the `"moment"` or `"curvature"` state form."""
        return LoadedConcentricTubeRobot(*self._fields(), formulation)

    def _proximal_force(self, q, load):
        """$n(0) = F_\\ell + f\\ell + \\sum_j F_j$: every external force lies distal."""
        n0 = load.tip_force + load.distributed_force * self.arc_length(q)
        if load.num_point_loads:
            n0 = n0 + jnp.sum(load.point_forces, axis=0)
        return n0

    # --- the problem -------------------------------------------------------------------

    def _m_to_u(self, mxy, c, sn, sec):
        """eq. 3.56: $u_{1,xy}$ from $m^b_{xy}$ ($c, s$: cosines and sines of θ)."""
        ax, ay, EI_sum = _bending_sum(sec.EI, sec.ux, sec.uy, c, sn, mxy[0], mxy[1])
        return jnp.stack([ax, ay]) / EI_sum

    def _u_to_m(self, u1xy, c, sn, sec):
        """Inverse of eq. 3.56."""
        ax, ay, EI_sum = _bending_sum(sec.EI, sec.ux, sec.uy, c, sn)
        return jnp.stack([EI_sum * u1xy[0] - ax, EI_sum * u1xy[1] - ay])

    def initial_state(self, unknowns, q, load):
        n = self.num_tubes
        alpha, beta = self.split_actuation(q)
        tau0, xy0 = unknowns[:n], unknowns[n:]
        a1 = alpha[0] - beta[0] * tau0[0]
        R0 = self.base_rotation @ rot_z(jnp.cos(a1), jnp.sin(a1))
        theta0 = alpha - alpha[0] - (beta * tau0 - beta[0] * tau0[0])
        c0, s0 = jnp.cos(theta0), jnp.sin(theta0)
        if self.formulation == "curvature":
            b = self.breakpoints(q, load)
            xy0 = self._m_to_u(xy0, c0, s0, self._section(q, b[0], 0.5 * (b[0] + b[1])))
        return self.state_layout.pack(
            p=self.base_position, R=R0.reshape(9), n=self._proximal_force(q, load),
            bending=xy0, tau=tau0, cos=c0, sin=s0, exposed=jnp.zeros(n - 1, theta0.dtype),
        )

    @property
    def has_rows_kernel(self) -> bool:
        return self.formulation == "moment"

    def vector_field(self, s, y, q, load, segment: Segment):
        n, layout = self.num_tubes, self.state_layout
        R = layout.get(y, "R", shape=(3, 3))
        nf = layout.get(y, "n")
        xy = layout.get(y, "bending")
        tau = layout.get(y, "tau")
        c, sn = layout.get(y, "cos"), layout.get(y, "sin")
        sec = self._section(q, s, segment.midpoint)
        if self.formulation == "moment":
            ax, ay, EI_sum = _bending_sum(sec.EI, sec.ux, sec.uy, c, sn, xy[0], xy[1])
            u1x, u1y = ax / EI_sum, ay / EI_sum
        else:
            u1x, u1y = xy[0], xy[1]
        uz_star = jnp.zeros_like(tau) if sec.uz is None else sec.uz
        uiz = tau + uz_star
        u1z = uiz[0]
        uix = c * u1x + sn * u1y
        uiy = -sn * u1x + c * u1y
        n_b = transpose_times(R, nf)
        dtau = _torsion_rate(sec.ratio, sec.ux, sec.uy, uix, uiy)
        l_b = transpose_times(R, load.distributed_moment)
        # Scatters (`.at[0].add`) do not fuse on CPU: add a one-hot vector instead.
        dtau = dtau - _first(n).astype(dtau.dtype) * (l_b[2] / sec.GJ[0])
        dtheta = jnp.where(sec.present, uiz - u1z, 0.0)
        if self.formulation == "moment":
            mbz = _tsum(jnp.where(sec.present, sec.GJ * tau, 0.0))
            mx, my = xy[0], xy[1]
            # (-û1 m^b - ê3 R1^T n - R1^T l)_xy
            dmx = -(u1y * mbz - u1z * my) + n_b[1] - l_b[0]
            dmy = -(u1z * mx - u1x * mbz) - n_b[0] - l_b[1]
            dxy = jnp.stack([dmx, dmy])
        else:
            dxy = self._curvature_rate(q, s, sec, c, sn, u1x, u1y, uix, uiy, uiz, dtheta,
                                       n_b, l_b)
        dR = times_hat(R, u1x, u1y, u1z)
        return layout.pack(p=R[:, 2], R=dR, n=-load.distributed_force, bending=dxy,
                           tau=dtau, cos=-sn * dtheta, sin=c * dtheta,
                           exposed=self._exposed_rates(sec))

    def vector_field_rows(self, s, y, data: SegmentData):
        """The moment form of `vector_field` on the entries of the state (`y` a list of
        rows of one shape, `(batch,)` in a batch-last integration; see
        `ctr_jax._core.integrate.integrate_batch`), the sums over tubes and the 3×3
        products written out. The same equations in another layout
        (`tests/test_batch.py` pins the two equal)."""
        if self.formulation != "moment":
            raise NotImplementedError("vector_field_rows: the moment formulation only")
        n, layout = self.num_tubes, self.state_layout
        sec = data.section
        R, nf, tau = layout.get(y, "R"), layout.get(y, "n"), layout.get(y, "tau")
        mx, my = layout.get(y, "bending")
        c, sn = layout.get(y, "cos"), layout.get(y, "sin")
        ux, uy, uz = self._u_star_rows(s, data)
        ax, ay, _ = _bending_sum(sec.EI, ux, uy, c, sn, mx, my)
        u1x, u1y = ax * data.bending_inverse, ay * data.bending_inverse
        uiz = [tau[i] if uz is None else tau[i] + uz[i] for i in range(n)]
        u1z = uiz[0]
        f, l = data.distributed_force, data.distributed_moment
        # R^T n and R^T l, written out (R row-major).
        n_b = [R[j] * nf[0] + R[3 + j] * nf[1] + R[6 + j] * nf[2] for j in range(3)]
        l_b = [R[j] * l[0] + R[3 + j] * l[1] + R[6 + j] * l[2] for j in range(3)]
        dtau, dc, ds = [], [], []
        mbz = 0.0
        for i in range(n):
            uix = c[i] * u1x + sn[i] * u1y
            uiy = -sn[i] * u1x + c[i] * u1y
            rate = _torsion_rate(sec.ratio[i], ux[i], None if uy is None else uy[i], uix, uiy)
            if i == 0:
                rate = rate - l_b[2] * data.torsion_inverse
            dtau.append(rate)
            dtheta = uiz[i] - u1z if i == 0 else jnp.where(sec.present[i], uiz[i] - u1z, 0.0)
            dc.append(-sn[i] * dtheta)
            ds.append(c[i] * dtheta)
            mbz = mbz + (sec.GJ[i] * tau[i] if i == 0
                         else jnp.where(sec.present[i], sec.GJ[i] * tau[i], 0.0))
        # (-û1 m^b - ê3 R1^T n - R1^T l)_xy
        dmx = -(u1y * mbz - u1z * my) + n_b[1] - l_b[0]
        dmy = -(u1z * mx - u1x * mbz) - n_b[0] - l_b[1]
        exposed = [jnp.where(sec.present[i], 1.0, 0.0) + jnp.zeros_like(u1x)
                   for i in range(1, n)]
        return [R[2], R[5], R[8], *times_hat_rows(R, u1x, u1y, u1z), -f[0], -f[1], -f[2],
                dmx, dmy, *dtau, *dc, *ds, *exposed]

    def _curvature_rate(self, q, s, sec, c, sn, u1x, u1y, uix, uiy, uiz, dtheta, n_b, l_b):
        """eq. 3.54: $u_{1,xy}' = -K^{-1}\\big(\\sum_i R_{\\theta_i}(K_i(\\theta_i'
        \\frac{dR_{\\theta_i}^T}{d\\theta_i}u_1 - u_i^{*\\prime}) + \\hat u_i K_i(u_i -
        u_i^*)) + \\hat e_3R_1^Tn + R_1^Tl\\big)_{xy}$."""
        du = self._precurvature_derivative(q, s, sec)
        zero = jnp.zeros_like(uix)
        usx = sec.ux
        usy = zero if sec.uy is None else sec.uy
        usz = zero if sec.uz is None else sec.uz
        # θ_i' dR_θ^T/dθ u_1, xy part: dR^T/dθ = [[-s, c], [-c, -s]].
        ax = dtheta * (-sn * u1x + c * u1y) - du[:, 0]
        ay = dtheta * (-c * u1x - sn * u1y) - du[:, 1]
        EI = sec.EI
        GJ = jnp.where(sec.present, sec.GJ, 0.0)
        kx, ky, kz = EI * (uix - usx), EI * (uiy - usy), GJ * (uiz - usz)
        wx = uiy * kz - uiz * ky
        wy = uiz * kx - uix * kz
        bx, by = EI * ax + wx, EI * ay + wy
        acc_x = _tsum(c * bx - sn * by)
        acc_y = _tsum(sn * bx + c * by)
        EI_sum = _tsum(EI)
        return -jnp.stack([acc_x - n_b[1] + l_b[0], acc_y + n_b[0] + l_b[1]]) / EI_sum

    def jump(self, event, s, y, q, load):
        n, k, layout = self.num_tubes, event.index, self.state_layout
        c, sn = self._cos_sin(y)
        mxy = layout.get(y, "bending")
        if self.formulation == "curvature":
            # u_1xy jumps where the section changes; m^b_xy is continuous.
            b = self.breakpoints(q, load)
            before = self._section(q, s, 0.5 * (b[k - 1] + b[k]))
            after = self._section(q, s, 0.5 * (b[k] + b[k + 1]))
            mxy = self._u_to_m(mxy, c, sn, before)
        R = layout.get(y, "R", shape=(3, 3))
        nf = layout.get(y, "n")
        tau = layout.get(y, "tau")
        if load.num_point_loads:
            force, moment = event.point_wrench(load)
            # Equilibrium of an element around s: n(s+) = n(s-) - F, m(s+) = m(s-) - L.
            nf = nf - force
            mb = transpose_times(R, moment)
            mxy = mxy - mb[:2]
            tau = tau - _first(n).astype(tau.dtype) * (mb[2] / self.torsional_stiffness[0])
        if self.formulation == "curvature":
            mxy = self._m_to_u(mxy, c, sn, after)
        return layout.replace(y, n=nf, bending=mxy, tau=tau)

    def _end_mxy(self, y_end, q, load):
        if self.formulation == "moment":
            return self.state_layout.get(y_end, "bending")
        b = self.breakpoints(q, load)
        sec = self._section(q, b[-1], 0.5 * (b[-2] + b[-1]))
        return self._u_to_m(self.state_layout.get(y_end, "bending"), *self._cos_sin(y_end),
                            sec)

    def residual(self, y_end, q, load):
        n, layout = self.num_tubes, self.state_layout
        R = layout.get(y_end, "R", shape=(3, 3))
        tau = layout.get(y_end, "tau")
        L_b = transpose_times(R, load.tip_moment)
        torsion = self.torsional_stiffness * tau - _first(n).astype(tau.dtype) * L_b[2]
        bending = self._end_mxy(y_end, q, load) - L_b[:2]
        return jnp.concatenate([torsion, bending])

    def residual_scale(self, q, load):
        return jnp.full(self.num_tubes + 2, self.moment_scale())

    def stability_coordinates(self, s, states, tangents, q, load):
        """$[\\delta\\psi_1 \\dots \\delta\\psi_n,\\ \\delta\\phi_x, \\delta\\phi_y]$: each tube's
        angle about the tangent ($\\psi_i = \\psi_1 + \\theta_i$, $\\delta\\psi_1$ the
        z part of $\\mathrm{vee}(R_1^T\\delta R_1)$), frozen where the tube ends, and the
        x, y parts of that body rotation: dual to the residual's torsional moments
        and body bending moment."""
        n, layout = self.num_tubes, self.state_layout
        R = layout.get(states, "R", shape=(3, 3))
        dR = tangents[:, layout.slice("R"), :].reshape(tangents.shape[0], 3, 3, -1)
        phi = rotation_tangents(R, dR, "body")
        c, sn = self._cos_sin(states)
        c, sn = c[:, :, None], sn[:, :, None]
        dc = tangents[:, layout.slice("cos"), :]
        ds = tangents[:, layout.slice("sin"), :]
        psi = phi[:, 2:3, :] + (c * ds - sn * dc)
        # Beyond its end a tube's angle is the one it ended with.
        ends = self.tube_ends(q)
        last = jnp.clip(jnp.sum(s[:, None] <= ends[None, :], axis=0) - 1, 0, s.shape[0] - 1)
        at_end = psi[last, jnp.arange(n), :]
        psi = jnp.where((s[:, None] > ends[None, :])[:, :, None], at_end[None], psi)
        return jnp.concatenate([psi, phi[:, :2, :]], axis=1)

    def pose(self, y):
        layout = self.state_layout
        return layout.get(y, "p"), layout.get(y, "R", shape=(3, 3))

    # --- outputs -----------------------------------------------------------------------

    def internal_wrench(self, solution):
        """Total internal force $n$ and moment $m$ (base frame) at the solution's nodes,
        $m = R_1 [m^b_x, m^b_y, \\sum_i G_iJ_i\\tau_i]$ over the tubes present (moment
        form only)."""
        if self.formulation != "moment":
            raise ValueError("internal_wrench needs formulation = 'moment'")
        layout, states = self.state_layout, solution.states
        present = self.tube_mask(solution)
        twist = layout.get(states, "tau")
        mz = jnp.sum(
            jnp.where(present, self.torsional_stiffness[None, :] * twist, 0.0), axis=1
        )
        mb = jnp.concatenate([layout.get(states, "bending"), mz[:, None]], axis=1)
        m = jnp.einsum("nij,nj->ni", solution.rotation, mb)
        return layout.get(states, "n"), m


def make_robot(
    tubes,
    *,
    model: str = "loaded",
    base_position=(0.0, 0.0, 0.0),
    base_rotation=None,
) -> AbstractConcentricTubeRobot:
    """A concentric-tube robot from its tubes (innermost first), the model chosen by
    name (as a robot file's `model` does); in code, prefer
    [`LoadedConcentricTubeRobot.from_tubes`][] or [`ConcentricTubeRobot.from_tubes`][].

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
    fields = [
        jnp.stack([getattr(t, k) for t in tubes])
        for k in ("outer_diameter", "inner_diameter", "youngs_modulus", "shear_modulus",
                  "straight_length", "curved_length")
    ]
    precurvatures = tuple(t.precurvature for t in tubes)
    fields += [precurvatures, p0, R0]
    if model == "loaded":
        return LoadedConcentricTubeRobot(*fields, default_steps(precurvatures, fields[5]))
    fields.append(default_steps(precurvatures, fields[5], ConcentricTubeRobot.steps_per_radian))
    torsion = {"free_space": "full", "transmissional_torsion": "transmissional",
               "bending_only": "none"}
    if model not in torsion:
        raise ValueError(
            f"model = {model!r}: must be one of loaded, {', '.join(torsion)}"
        )
    return ConcentricTubeRobot(*fields, torsion[model])


def concentric_tube_robot(tubes, **kwargs) -> AbstractConcentricTubeRobot:
    """Deprecated: use [`LoadedConcentricTubeRobot.from_tubes`][] (or
    [`ConcentricTubeRobot.from_tubes`][] for the free-space models). Arguments as
    [`make_robot`][]."""
    warnings.warn(
        "ctr_jax.concentric_tube_robot is deprecated: use "
        "LoadedConcentricTubeRobot.from_tubes(tubes) or "
        "ConcentricTubeRobot.from_tubes(tubes, torsion_model=...)",
        DeprecationWarning,
        stacklevel=2,
    )
    return make_robot(tubes, **kwargs)


__all__ = [
    "AbstractConcentricTubeRobot",
    "AbstractPrecurvature",
    "ConcentricTubeRobot",
    "ConstantPrecurvature",
    "LoadedConcentricTubeRobot",
    "PolynomialPrecurvature",
    "TabulatedPrecurvature",
    "Tube",
    "free_space_state",
    "loaded_state",
    "concentric_tube_robot",
    "make_robot",
]
