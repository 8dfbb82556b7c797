"""Rod dynamics (dissertation, 4.3): implicit time steps through the static core.

The Cosserat rod PDE (eqs. 4.22–4.27) in body-frame velocities $q$ (linear) and
$\\omega$ (angular), with Kelvin–Voigt damping in the strain rates and optional linear
air drag,

$$p_s = Rv,\\quad R_s = R\\hat u,\\quad
n_s = \\rho A R(\\hat\\omega q + q_t) - f,\\quad
m_s = R\\rho(\\hat\\omega J\\omega + J\\omega_t) - p_s\\times n - l,$$
$$q_s = v_t - \\hat u q + \\hat\\omega v,\\quad \\omega_s = u_t - \\hat u\\omega,\\quad
n = R\\big(K_{SE}(v - v^*) + B_{SE}v_t\\big),\\quad m = R\\big(K_{BT}(u - u^*) +
B_{BT}u_t\\big),$$

is discretised in time by BDF-α (Till, Aloi and Rucker, IJRR 2019): every time
derivative is $y_t = c_0 y + y_h$, with $y_h$ built from the two previous steps, so
each time step is an ordinary boundary-value problem in $s$ (clamped base at rest,
tip wrench given) that the core solves by shooting, warm-started from the previous
step. α = 0 is BDF2 (second order, damps the highest frequencies); α = −0.5 is the
trapezoidal rule (no numerical damping). In the checks so far α in [−0.3, 0] ran
every step; the trapezoidal rule's undamped high frequencies stopped the shooting
after ~0.5 s of a free vibration (a step whose Newton iteration did not converge,
reported in `Trajectory.converged`).

The spatial grid is fixed: `steps` RK4 steps per segment, the history stored at every
stage of every step (the state the vector field sees there), so that the discrete
motion comes to rest exactly on the static solution of the same grid.
A trajectory is a `lax.scan` over time steps, differentiable end to end (each step's
root by the implicit function theorem).

Robots: a single rod ([`DynamicRod`][]: Cosserat or Kirchhoff, piecewise-constant
reference shape, Kelvin–Voigt damping, drag) and a tendon-driven robot
([`DynamicTendonRobot`][]: any [`TendonRobot`][], coupled or point-moment model, every
route, tendons that end early, tensions varying in time, drag). For the tendon robot
the inertia enters the static tendon model as d'Alembert loads per unit length,
$f_{in} = -\\rho A R(\\hat\\omega q + q_t)$ and $l_{in} = -R(\\hat\\omega\\rho J\\omega +
\\rho J\\omega_t)$, so eq. 4.27's tendon terms $f_t, l_t$ (eq. 4.15) are the static
model's own; Kelvin–Voigt damping would make the strains depend on their history along
$s$ and is not offered for tendon robots (use `drag`). Tip, distributed and point
loads may vary in time (point loads at fixed arc lengths); the clamped base does not
move.

Small steps need multiple shooting: an implicit step turns the beam equation into one
whose bending response grows by $e$ over $l = (EI/(\\rho A c_0^2))^{1/4}$, and a
single-shooting Jacobian's condition number grows like $e^{2\\ell/l}$ (beyond
float64's reach near $\\ell/l = 16$: [`min_time_step`][], 0.6 ms for a 0.5 m, 2 mm steel
rod under BDF2). [`simulate`][] therefore cuts each segment into stretches of at most
[`BLOCK_LENGTH_RATIO`][] decay lengths and shoots them together
([`MultipleShooting`][ctr_jax.MultipleShooting]), each step warm-started from the
last step's states at the joints; where the whole robot is that short, it shoots once.
"""

import math
from collections.abc import Callable
from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from ._core.actuation import is_concrete
from ._core.integrate import RK4, FixedStep
from ._core.multiple_shooting import MultipleShooting, MultipleShootingSystem
from ._core.problem import AbstractRobotModel, Segment
from ._core.shooting import Newton, Result
from ._core.solve import Solution, solve
from ._core.state import StateLayout
from ._load import Load
from .lie import cross, hat, transpose_times
from .models._sections import circular_section
from .models.rod import ROD_STATE, Rod
from .models.tendon import TendonRobot
from .models.tendon_routes import route_samples, tendon_tangent

#: Newton for a time step: warm-started from the last step; where that fails (a sudden
#: change of tension or load), continuation from the last step's inputs.
STEP_NEWTON = Newton(tol=1e-8, max_steps=30, continuation=True, max_total_steps=150)


class BDFAlpha(eqx.Module):
    """The BDF-α formula $y_t^{(i)} = c_0 y^{(i)} + c_1 y^{(i-1)} + c_2 y^{(i-2)} +
    d_1 y_t^{(i-1)}$ with $c_0 = \\frac{1.5 + α}{Δt(1 + α)}$, $c_1 = -2/Δt$,
    $c_2 = \\frac{0.5 + α}{Δt(1 + α)}$, $d_1 = \\frac{α}{1 + α}$ (Till et al. 2019).

    `alpha` in $[-0.5, 0]$: 0 is BDF2, −0.5 the trapezoidal rule (A-stable, no
    numerical damping)."""

    dt: float = eqx.field(static=True)
    alpha: float = eqx.field(static=True, default=0.0)

    def __check_init__(self):
        if not (self.dt > 0 and math.isfinite(self.dt)):
            raise ValueError(f"dt = {self.dt!r}: must be a positive number of seconds")
        if not (-0.5 <= self.alpha <= 0.0):
            raise ValueError(f"alpha = {self.alpha!r}: must lie in [-0.5, 0]")

    @property
    def c0(self) -> float:
        return (1.5 + self.alpha) / (self.dt * (1.0 + self.alpha))

    @property
    def c1(self) -> float:
        return -2.0 / self.dt

    @property
    def c2(self) -> float:
        return (0.5 + self.alpha) / (self.dt * (1.0 + self.alpha))

    @property
    def d1(self) -> float:
        return self.alpha / (1.0 + self.alpha)


class DynamicRod(eqx.Module):
    """A rod with inertia and damping, for [`simulate`][].

    **Fields:**

    - `rod`: the elastic [`Rod`][] (stiffness, length, reference shape, own weight,
      base pose, Cosserat or Kirchhoff). One reference-shape section.
    - `mass_per_length`: $\\rho A$ (kg/m).
    - `inertia_per_length`: diagonal of $\\rho J$ (kg·m), $J$ the second moments of
      area $[I, I, 2I]$ of a circular section.
    - `shear_extension_damping`: diagonal of $B_{SE}$ (N·s); `bending_torsion_damping`:
      diagonal of $B_{BT}$ (N·m²·s) (Kelvin–Voigt).
    - `drag`: linear air drag per unit length, $f = -c\\,R q$ (N·s/m²).

    Build one with [`DynamicRod.from_material`][].
    """

    rod: Rod
    mass_per_length: Float[Array, ""]
    inertia_per_length: Float[Array, "3"]
    shear_extension_damping: Float[Array, "3"]
    bending_torsion_damping: Float[Array, "3"]
    drag: Float[Array, ""]

    @property
    def backbone(self) -> Rod:
        """The elastic rod."""
        return self.rod

    @property
    def static_model(self) -> Rod:
        """The static model of the same rod (the equilibrium at $t = 0$)."""
        return self.rod

    @classmethod
    def from_material(
        cls,
        length: float,
        outer_diameter: float,
        youngs_modulus: float,
        density: float,
        *,
        inner_diameter: float = 0.0,
        shear_modulus: float | None = None,
        poisson_ratio: float | None = None,
        model: str = "cosserat",
        viscosity: float = 0.0,
        drag: float = 0.0,
        gravity=(0.0, 0.0, 0.0),
        curvature=(0.0, 0.0, 0.0),
    ) -> "DynamicRod":
        """A rod of circular section (m, Pa, kg/m³).

        - `viscosity` $\\mu$ (Pa·s): Kelvin–Voigt damping $B_{SE} = \\mu\\,
          \\mathrm{diag}(A, A, 3A)$, $B_{BT} = \\mu\\,\\mathrm{diag}(I, I, 2I)$ (Till et
          al. 2019); 0 for none.
        - `drag`: linear air drag per unit length (N·s/m²).
        - `gravity`: acceleration (m/s², base frame); the rod's weight $\\rho A g$.
        - `curvature`: constant reference curvature $u^*$ (1/m).
        """
        if not (density > 0 and math.isfinite(density)):
            raise ValueError(f"density = {density!r}: must be a positive number (kg/m^3)")
        if not (viscosity >= 0 and math.isfinite(viscosity)):
            raise ValueError(f"viscosity = {viscosity!r}: must be >= 0 (Pa*s)")
        area, second_moment = circular_section(outer_diameter, inner_diameter)
        g = jnp.asarray(gravity, dtype=jnp.result_type(float))
        sections = None if not any(curvature) else [(length, tuple(curvature))]
        rod = Rod.from_material(
            length, outer_diameter, youngs_modulus, inner_diameter=inner_diameter,
            shear_modulus=shear_modulus, poisson_ratio=poisson_ratio, model=model,
            weight_per_length=density * area * g, sections=sections,
        )
        J = jnp.stack([second_moment, second_moment, 2.0 * second_moment])
        mass, inertia, drag = _mass_inertia_drag(rod, density * area, density * J, drag)
        return cls(
            rod=rod,
            mass_per_length=mass,
            inertia_per_length=inertia,
            shear_extension_damping=viscosity * jnp.stack([area, area, 3.0 * area]),
            bending_torsion_damping=viscosity * J,
            drag=drag,
        )

    @classmethod
    def from_rod(
        cls,
        rod: Rod,
        *,
        mass_per_length: float | None = None,
        inertia_per_length=None,
        drag: float = 0.0,
    ) -> "DynamicRod":
        """Give an existing [`Rod`][] (e.g. from a robot file) inertia and drag, no
        Kelvin–Voigt damping; `mass_per_length` and `inertia_per_length` as in
        [`DynamicTendonRobot.from_robot`][]."""
        if not isinstance(rod, Rod):
            raise TypeError(f"rod must be a Rod, got {type(rod).__name__}")
        mass, inertia, drag = _mass_inertia_drag(rod, mass_per_length, inertia_per_length,
                                                 drag)
        zero = jnp.zeros(3, mass.dtype)
        return cls(rod=rod, mass_per_length=mass, inertia_per_length=inertia,
                   shear_extension_damping=zero, bending_torsion_damping=zero, drag=drag)

    def natural_frequencies(self, modes: int = 2) -> list[float]:
        """Euler–Bernoulli natural frequencies of the straight clamped-free rod (Hz):
        $f_n = \\frac{(\\beta_n\\ell)^2}{2\\pi\\ell^2}\\sqrt{EI/\\rho A}$, $\\beta_n\\ell$ the
        roots of $\\cos x\\cosh x = -1$ (1.8751, 4.6941, 7.8548, …)."""
        roots = []
        for k in range(modes):
            x = (k + 0.5) * math.pi
            for _ in range(50):  # Newton on cos x cosh x + 1
                f = math.cos(x) * math.cosh(x) + 1.0
                df = -math.sin(x) * math.cosh(x) + math.cos(x) * math.sinh(x)
                x -= f / df
            roots.append(x)
        EI = float(self.rod.bending_torsion_stiffness[0])
        L = float(self.rod.length)
        c = math.sqrt(EI / float(self.mass_per_length))
        return [x * x / (2 * math.pi * L * L) * c for x in roots]


#: Standard gravity (m/s²): a backbone's weight per length over it is its mass per
#: length when none is given.
STANDARD_GRAVITY = 9.80665


def _mass_inertia_drag(rod: Rod, mass_per_length, inertia_per_length, drag):
    """Checked $\\rho A$, $\\rho J$ and drag; defaults from the rod's weight and its
    section's $I/A = EI/EA$."""
    if mass_per_length is None:
        weight = float(jnp.linalg.norm(rod.weight_per_length))
        if not weight > 0:
            raise ValueError(
                "give mass_per_length (kg/m): the backbone has no weight_per_length "
                "to infer it from"
            )
        mass_per_length = weight / STANDARD_GRAVITY
    if not (mass_per_length > 0 and math.isfinite(mass_per_length)):
        raise ValueError(f"mass_per_length = {mass_per_length!r}: must be positive (kg/m)")
    if not (drag >= 0 and math.isfinite(drag)):
        raise ValueError(f"drag = {drag!r}: must be >= 0 (N*s/m^2)")
    mass = jnp.asarray(mass_per_length, float)
    if inertia_per_length is None:
        gyration = rod.bending_torsion_stiffness[0] / rod.shear_extension_stiffness[2]
        inertia = mass * jnp.stack([gyration, gyration, 2.0 * gyration])
    else:
        inertia = jnp.asarray(inertia_per_length, float)
        if inertia.shape != (3,) or not bool(jnp.all(inertia >= 0)):
            raise ValueError(
                f"inertia_per_length must be 3 values >= 0 (kg*m), got {inertia!r}")
    return mass, inertia, jnp.asarray(drag, float)


class DynamicTendonRobot(eqx.Module):
    """A tendon-driven robot with inertia, for [`simulate`][].

    **Fields:**

    - `robot`: the [`TendonRobot`][] (backbone, routes, tendon ends, coupled or
      point-moment model).
    - `mass_per_length`: $\\rho A$ of the robot (kg/m), backbone and whatever it
      carries (support disks, tendons).
    - `inertia_per_length`: diagonal of $\\rho J$ (kg·m).
    - `drag`: linear drag per unit length, $f = -c\\,R q$ (N·s/m²): the damping
      offered for tendon robots.

    Build one with [`DynamicTendonRobot.from_robot`][].
    """

    robot: TendonRobot
    mass_per_length: Float[Array, ""]
    inertia_per_length: Float[Array, "3"]
    drag: Float[Array, ""]

    @classmethod
    def from_robot(
        cls,
        robot: TendonRobot,
        *,
        mass_per_length: float | None = None,
        inertia_per_length=None,
        drag: float = 0.0,
    ) -> "DynamicTendonRobot":
        """Give `robot` inertia and drag.

        - `mass_per_length` (kg/m): default the mass whose weight is the backbone's
          `weight_per_length` (for the prototype of 4.4.1, 0.47 N/m → 47.9 g/m: rod,
          disks and glue).
        - `inertia_per_length`: $\\rho J$ (kg·m, 3 entries); default
          `mass_per_length` times the backbone section's $[I, I, 2I]/A$
          ($= EI/EA$ from its stiffnesses).
        - `drag` (N·s/m²).
        """
        if not isinstance(robot, TendonRobot):
            raise TypeError(f"robot must be a TendonRobot, got {type(robot).__name__}")
        mass, inertia, drag = _mass_inertia_drag(robot.backbone, mass_per_length,
                                                 inertia_per_length, drag)
        return cls(robot=robot, mass_per_length=mass, inertia_per_length=inertia, drag=drag)

    @property
    def backbone(self) -> Rod:
        """The elastic backbone."""
        return self.robot.backbone

    @property
    def static_model(self) -> TendonRobot:
        """The static model of the same robot (the equilibrium at $t = 0$)."""
        return self.robot


# Grid values carried between time steps: v, u, q, ω at every evaluation point.
_V, _U, _Q, _W = slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12)

STEP_STATE = ROD_STATE.extended(q=3, omega=3, z=1)
"""The state of one implicit time step: the static model's $[p, R, n, m]$
([`ROD_STATE`][]), then the body velocities $q$, $\\omega$ and the stage marker $z$."""
_STATIC = slice(0, ROD_STATE.size)  # the static model's state within a step's
_Z = STEP_STATE.offset("z")


class _Step(AbstractRobotModel):
    """One implicit time step of a [`DynamicRod`][] or [`DynamicTendonRobot`][] as a
    static shooting problem.

    State $[p, R, n, m, q, \\omega, z]$ (`STEP_STATE`, 25; $n, m$ spatial): the static
    model's 18, the body velocities and a stage marker $z$; unknowns, breakpoints,
    jumps and distal conditions are the static model's. `history` holds $[v_h, u_h, q_h,
    \\omega_h]$ at the four RK4 stages of every step of every segment.

    RK4 evaluates the vector field twice at each half-node, at two different states,
    and the BDF-α history must be the one of the state the stage sees, else the
    motion settles beside the static solution (by $O(c_0 h^3)$). The marker tells
    the stages apart: $dz/ds$ is 1 at nodes and 0 at half-nodes, so in step $n$ (from
    $z_n = n h/3$) the stages see $z - z_n = 0,\\ h/2,\\ 0,\\ 0$ at
    $s_n,\\ s_n + h/2,\\ s_n + h/2,\\ s_n + h$, and the last differs from the next
    step's first ($z_{n+1} = z_n + h/3$). It carries no tangent."""

    dyn: DynamicRod | DynamicTendonRobot
    c0: Float[Array, ""]
    history: Float[Array, "segments steps 4 12"]
    steps: int = eqx.field(static=True)
    # The last step's inputs and unknowns (None at t = 0): where Newton from the warm
    # start fails, continuation moves the inputs from the last step's to this one's.
    previous: tuple | None = None

    scan_segments: ClassVar[bool] = True

    @property
    def static(self):
        return self.dyn.static_model

    @property
    def num_states(self) -> int:
        return STEP_STATE.size

    @property
    def state_layout(self) -> StateLayout:
        """[`STEP_STATE`][]: the static model's state, then $q$, $\\omega$, $z$."""
        return STEP_STATE

    @property
    def num_unknowns(self) -> int:
        return 6

    @property
    def num_actuators(self) -> int:
        return self.static.num_actuators

    def num_segments(self, load: Load) -> int:
        return self.static.num_segments(load)

    def breakpoints(self, q, load):
        return self.static.breakpoints(q, load)

    def events(self, q, load):
        return self.static.events(q, load)

    def initial_state(self, unknowns, q, load):
        y = self.static.initial_state(unknowns, q, load)
        return jnp.concatenate([y, jnp.zeros(STEP_STATE.size - ROD_STATE.size, y.dtype)])

    def jump(self, event, s, y, q, load):
        # The marker restarts with every segment.
        return jnp.concatenate([self.static.jump(event, s, y[_STATIC], q, load),
                                y[STEP_STATE.span("q", "omega")], jnp.zeros(1, y.dtype)])

    def residual(self, y_end, q, load):
        return self.static.residual(y_end[_STATIC], q, load)

    def residual_scale(self, q, load):
        return self.static.residual_scale(q, load)

    def initial_guess(self, q, load):
        if self.previous is None:
            return self.static.initial_guess(q, load)
        return self.previous[2]

    def homotopy(self, q, load, fraction, path=0):
        """At t = 0 the static model's; in a time step, from the last step's tensions
        and loads (fraction 0, started from the last step's unknowns) to this step's:
        a sudden tension step is then followed in stages within the step."""
        if self.previous is None:
            return self.static.homotopy(q, load, fraction, path)
        q_prev, load_prev, _ = self.previous
        blend = jax.tree.map(lambda a, b: a + fraction * (b - a), (q_prev, load_prev),
                             (q, load))
        return blend

    @property
    def num_homotopy_paths(self) -> int:
        return 1 if self.previous is not None else self.static.num_homotopy_paths

    def pose(self, y):
        return STEP_STATE.get(y, "p"), STEP_STATE.get(y, "R", shape=(3, 3))

    def default_integrator(self):
        return FixedStep(solver=RK4(), steps_per_segment=self.steps)

    def _slot(self, s, z, segment: Segment):
        """(step, stage) of the RK4 evaluation at `s` with marker `z`, and whether `s`
        is a node."""
        N = self.steps
        length = segment.end - segment.start
        h = jnp.where(length > 0, length / N, 1.0)
        r2 = jnp.round(2.0 * (s - segment.start) / h).astype(int)
        half = r2 % 2 == 1
        n = r2 // 2
        d = (z - n.astype(h.dtype) * h / 3.0) / h
        first = d > -1.0 / 6.0
        interval = jnp.where(half | first, n, n - 1)
        stage = jnp.where(half, jnp.where(d > 0.25, 1, 2), jnp.where(first, 0, 3))
        return jnp.clip(interval, 0, N - 1), stage, ~half

    def _history(self, s, y, segment: Segment):
        interval, stage, _ = self._slot(s, y[_Z], segment)
        return self.history[segment.index, interval, stage]

    def kinematics(self, s, y, segment: Segment, h=None):
        """$v, u, q, \\omega$ and their time derivatives at arc length `s` (a stage
        of `segment`'s steps) from the state and the history there (or `h`)."""
        dyn, rod = self.dyn, self.dyn.backbone
        R = STEP_STATE.get(y, "R", shape=(3, 3))
        n, m = STEP_STATE.get(y, "n"), STEP_STATE.get(y, "m")
        q, w = STEP_STATE.get(y, "q"), STEP_STATE.get(y, "omega")
        if h is None:
            h = self._history(s, y, segment)
        e3 = jnp.array([0.0, 0.0, 1.0], y.dtype)
        u_star = rod._precurvature(segment.midpoint)
        Kbt = rod.bending_torsion_stiffness
        if isinstance(dyn, DynamicRod):
            Bbt, Bse = dyn.bending_torsion_damping, dyn.shear_extension_damping
        else:
            Bbt = Bse = jnp.zeros(3, y.dtype)
        u = (transpose_times(R, m) + Kbt * u_star - Bbt * h[_U]) / (Kbt + self.c0 * Bbt)
        if rod.shear_extension:
            Kse = rod.shear_extension_stiffness
            v = (transpose_times(R, n) + Kse * e3 - Bse * h[_V]) / (Kse + self.c0 * Bse)
            v_t = self.c0 * v + h[_V]
        else:
            v, v_t = e3, jnp.zeros(3, y.dtype)
        u_t = self.c0 * u + h[_U]
        q_t = self.c0 * q + h[_Q]
        w_t = self.c0 * w + h[_W]
        return v, u, q, w, v_t, u_t, q_t, w_t

    def vector_field(self, s, y, q_act, load, segment: Segment):
        dyn, rod = self.dyn, self.dyn.backbone
        R = STEP_STATE.get(y, "R", shape=(3, 3))
        n = STEP_STATE.get(y, "n")
        v, u, q, w, v_t, u_t, q_t, w_t = self.kinematics(s, y, segment)
        rhoJ = dyn.inertia_per_length
        # d'Alembert's loads per unit length: inertia and drag.
        f_in = -dyn.mass_per_length * (R @ (cross(w, q) + q_t)) - dyn.drag * (R @ q)
        l_in = -(R @ (cross(w, rhoJ * w) + rhoJ * w_t))
        q_s = v_t - cross(u, q) + cross(w, v)
        w_s = u_t - cross(u, w)
        if isinstance(dyn, DynamicRod):
            # Written out: the Kelvin–Voigt strains above are not the static rod's.
            p_s = R @ v
            R_s = R @ hat(u)
            n_s = -(load.distributed_force + rod.weight_per_length + f_in)
            m_s = -cross(p_s, n) - load.distributed_moment - l_in
            base = ROD_STATE.pack(p=p_s, R=R_s.reshape(9), n=n_s, m=m_s)
        else:
            loaded = eqx.tree_at(
                lambda ld: (ld.distributed_force, ld.distributed_moment), load,
                (load.distributed_force + f_in, load.distributed_moment + l_in),
            )
            base = dyn.robot.vector_field(s, y[_STATIC], q_act, loaded, segment)
        marker = jnp.where(self._slot(s, y[_Z], segment)[2], 1.0, 0.0).astype(y.dtype)
        return jnp.concatenate([base, q_s, w_s, marker[None]])


def _stage_values(step: _Step, q, load: Load, states):
    """$[v, u, q, \\omega]$ at the four RK4 stages of every step (segments, N, 4, 12),
    recomputed from the dense node states (N + 1 per segment) as the integration
    formed them; and, for the energies, the same values, the states and the arc
    lengths at nodes and half-nodes (segments, 2N + 1, ...; a half-node's state by
    cubic Hermite interpolation, $O(h^4)$)."""
    b = step.breakpoints(q, load)
    N = step.steps

    def one(k, a, e, y):
        seg = Segment(k, a, e)
        h = (e - a) / N
        s_n = a + jnp.arange(N, dtype=h.dtype) * h
        f = jax.vmap(lambda s, yy: step.vector_field(s, yy, q, load, seg))
        Y1 = y[:-1]
        k1 = f(s_n, Y1)
        Y2 = Y1 + 0.5 * h * k1
        k2 = f(s_n + 0.5 * h, Y2)
        Y3 = Y1 + 0.5 * h * k2
        k3 = f(s_n + 0.5 * h, Y3)
        Y4 = Y1 + h * k3
        stages = jnp.stack([Y1, Y2, Y3, Y4], axis=1)
        s_st = jnp.stack([s_n, s_n + 0.5 * h, s_n + 0.5 * h, s_n + h], axis=1)

        def values(s, yy, hist=None):
            return jnp.concatenate(step.kinematics(s, yy, seg, hist)[:4])

        vals = jax.vmap(jax.vmap(values))(s_st, stages)
        # Energies on nodes and half-nodes: the nodes' own states (the last node with
        # the last step's final-stage history, which the marker of the last step's
        # start selects for its slope), Hermite half-nodes with the history of their
        # first half-node stage.
        f_end = step.vector_field(e, y[-1].at[_Z].set(y[-2, _Z]), q, load, seg)
        slopes = jnp.concatenate([k1, f_end[None]])
        mids = 0.5 * (y[:-1] + y[1:]) + 0.125 * h * (slopes[:-1] - slopes[1:])
        ys = jnp.zeros((2 * N + 1, y.shape[1]), y.dtype).at[0::2].set(y).at[1::2].set(mids)
        rows = step.history[k]
        hist = jnp.zeros((2 * N + 1, 12), y.dtype).at[0:-1:2].set(rows[:, 0])
        hist = hist.at[-1].set(rows[-1, 3]).at[1::2].set(rows[:, 1])
        s_all = a + jnp.arange(2 * N + 1, dtype=h.dtype) * (0.5 * h)
        grid = jax.vmap(values)(s_all, ys, hist)
        return vals, grid, ys, s_all

    segments = b.shape[0] - 1
    nodes = states.reshape(segments, N + 1, states.shape[-1])
    return jax.vmap(one)(jnp.arange(segments), b[:-1], b[1:], nodes)


class Trajectory(eqx.Module):
    """A simulated motion.

    **Fields:** `t` (K + 1,) times (s), `t[0] = 0` the initial static state;
    `s` (nodes,) node arc lengths (per segment, both ends, as in [`Solution`][]);
    `position` (K + 1, nodes, 3) and `rotation` (K + 1, nodes, 3, 3) of the backbone;
    `tip_position` (K + 1, 3); `velocity` (K + 1, nodes, 3): $p_t = Rq$ at the nodes;
    `base_wrench` (K + 1, 6): $[n(0); m(0)]$; `tension` (K + 1, tendons) and
    `tendon_lengths` (K + 1, tendons): each tendon's path length from the base to its
    end (m; a tendon robot's, empty for a rod); `kinetic_energy`, `elastic_energy`,
    `potential_energy` (K + 1,): the last is the work potential of the dead loads (the
    robot's weight, the distributed, point and tip forces; not of moments) plus
    $\\sum_i \\tau_i \\ell_i$, the tensions' (conserved with the energy by the coupled
    model under constant tensions; the point-moment model is not conservative);
    `converged`, `iterations`, `residual_norm` (scaled, as in [`Solution`][]) and
    `result` (a [`Result`][]: how the step's shooting ended) (K + 1,) per time step."""

    t: Float[Array, " K"]
    s: Float[Array, " N"]
    position: Float[Array, "K N 3"]
    rotation: Float[Array, "K N 3 3"]
    tip_position: Float[Array, "K 3"]
    velocity: Float[Array, "K N 3"]
    base_wrench: Float[Array, "K 6"]
    tension: Float[Array, "K tendons"]
    tendon_lengths: Float[Array, "K tendons"]
    kinetic_energy: Float[Array, " K"]
    elastic_energy: Float[Array, " K"]
    potential_energy: Float[Array, " K"]
    converged: Bool[Array, " K"]
    iterations: Int[Array, " K"]
    residual_norm: Float[Array, " K"]
    result: Result

    @property
    def total_energy(self):
        return self.kinetic_energy + self.elastic_energy + self.potential_energy


def _simpson(values, h2):
    """Composite Simpson's rule over each segment's grid values (segments, 2N + 1,
    ...) spaced `h2` (segments,), summed over the segments."""
    G = values.shape[1]
    w = jnp.ones(G).at[1:-1:2].set(4.0).at[2:-1:2].set(2.0)
    per_segment = jnp.tensordot(values, w, axes=((1,), (0,)))
    h = (h2 / 3.0).reshape((-1,) + (1,) * (per_segment.ndim - 1))
    return jnp.sum(h * per_segment, axis=0)


def _tendon_lengths(step: _Step, vals, s_all, b, h2):
    """Path length of every tendon (eq. 4.8: $\\|\\dot p_i\\| = \\|v + \\hat u r_i +
    \\dot r_i\\|$ integrated where the tendon runs), shape (tendons,)."""
    robot = step.dyn.robot
    X = jax.vmap(jax.vmap(lambda s: route_samples(robot.routes, s)))(s_all)
    rx, ry, dx, dy = X[:, :, 0], X[:, :, 1], X[:, :, 2], X[:, :, 3]  # (S, G, tendons)
    # Components first, with an axis over the tendons: (3, S, G, 1).
    v, u = (jnp.moveaxis(vals[..., c], -1, 0)[..., None] for c in (_V, _U))
    ex, ey, ez = tendon_tangent(u, v, rx, ry, dx, dy)
    speed = jnp.sqrt(ex * ex + ey * ey + ez * ez)
    present = (0.5 * (b[:-1] + b[1:]))[:, None] < robot.ends[None, :]  # (S, tendons)
    return _simpson(jnp.where(present[:, None, :], speed, 0.0), h2)


def _energies(step: _Step, vals, ys, s_all, q, load: Load):
    dyn, rod = step.dyn, step.dyn.backbone
    b = step.breakpoints(q, load)
    h2 = (b[1:] - b[:-1]) / (2 * step.steps)
    v, u, qv, w = vals[..., _V], vals[..., _U], vals[..., _Q], vals[..., _W]
    e3 = jnp.array([0.0, 0.0, 1.0], vals.dtype)
    kin = 0.5 * (dyn.mass_per_length * jnp.sum(qv * qv, axis=-1)
                 + jnp.sum(dyn.inertia_per_length[None, None, :] * w * w, axis=-1))
    u_star = jax.vmap(rod._precurvature)(0.5 * (b[:-1] + b[1:]))  # (S, 3)
    du = u - u_star[:, None, :]
    ela = 0.5 * jnp.sum(rod.bending_torsion_stiffness[None, None, :] * du * du, axis=-1)
    if rod.shear_extension:
        dv = v - e3[None, None, :]
        ela = ela + 0.5 * jnp.sum(
            rod.shear_extension_stiffness[None, None, :] * dv * dv, axis=-1)
    p = ys[..., :3]
    pot = _simpson(-(p @ (rod.weight_per_length + load.distributed_force)), h2)
    pot = pot - jnp.dot(load.tip_force, ys[-1, -1, :3])
    if load.num_point_loads:
        # p at each point load's arc length: the node of the breakpoint it sits on.
        flat_s, flat_p = s_all.reshape(-1), p.reshape(-1, 3)
        at = jnp.argmin(jnp.abs(flat_s[None, :] - load.point_arc_lengths[:, None]), axis=1)
        pot = pot - jnp.sum(load.point_forces * flat_p[at])
    lengths = jnp.zeros(0, vals.dtype)
    if isinstance(dyn, DynamicTendonRobot):
        lengths = _tendon_lengths(step, vals, s_all, b, h2)
        pot = pot + jnp.dot(q, lengths)
    return _simpson(kin, h2), _simpson(ela, h2), pot, lengths


#: Largest rod length over the bending decay length of one time step that single
#: shooting solves reliably: the shooting Jacobian's condition grows like e^(2L/l)
#: (L/l = 15.6 converged in every step of 2 s of free vibration, 17.2 failed in the
#: 13th step; `tests/test_dynamics.py`).
MAX_LENGTH_RATIO = 16.0


def _bending(dyn) -> tuple[float, float, float]:
    rod = dyn.backbone
    EI = float(jnp.min(rod.bending_torsion_stiffness[:2]))
    return EI, float(rod.length), float(dyn.mass_per_length)


def shooting_length_ratio(dyn: DynamicRod | DynamicTendonRobot, scheme: BDFAlpha) -> float:
    """$\\ell / l$ with $l = (EI/(\\rho A c_0^2))^{1/4}$: over $l$ the step's bending
    response grows or decays by $e$ (an implicit step turns the beam equation
    $EI\\,w^{(4)} = -\\rho A\\,w_{tt}$ into $EI\\,w^{(4)} \\approx -\\rho A c_0^2 w$)."""
    EI, L, mass = _bending(dyn)
    return L * (mass * scheme.c0**2 / EI) ** 0.25


def min_time_step(dyn: DynamicRod | DynamicTendonRobot, alpha: float = 0.0) -> float:
    """The smallest time step whose boundary-value problem single shooting solves
    reliably ([`MAX_LENGTH_RATIO`][]): $\\Delta t = \\frac{1.5 + α}{1 + α}\\,\\ell^2
    \\sqrt{\\rho A/EI} / (\\ell/l)^2_{max}$."""
    EI, L, mass = _bending(dyn)
    c0_max = MAX_LENGTH_RATIO**2 / (L * L * math.sqrt(mass / EI))
    return (1.5 + alpha) / ((1.0 + alpha) * c0_max)


#: Default longest shooting stretch, in bending decay lengths $l$ of the time step
#: ([`shooting_length_ratio`][]): [`simulate`][] shoots the whole robot at once where
#: $\ell/l$ is within it, and otherwise cuts each segment into the fewest stretches that
#: are (multiple shooting). Single shooting ran small vibrations up to 15.6 but a sudden
#: tension failed at 7.7 and a sudden tip moment at 8.6; 4.3 ran both.
BLOCK_LENGTH_RATIO = 5.0


def shooting_blocks(dyn: DynamicRod | DynamicTendonRobot, scheme: BDFAlpha, steps: int,
                    blocks: int | None = None) -> int:
    """Shooting stretches per segment for [`simulate`][]: `blocks` checked, or the
    default (see [`BLOCK_LENGTH_RATIO`][]): 1 (single shooting) where $\\ell/l$ is at
    most [`BLOCK_LENGTH_RATIO`][], else the smallest divisor of `steps` that brings
    each stretch within it."""
    ratio = shooting_length_ratio(dyn, scheme)
    if blocks is not None:
        if isinstance(blocks, bool) or not isinstance(blocks, int) or blocks < 1:
            raise ValueError(f"blocks = {blocks!r}: must be an integer >= 1")
        if steps % blocks:
            raise ValueError(f"blocks = {blocks} must divide steps = {steps}")
        if ratio / blocks > MAX_LENGTH_RATIO:
            raise ValueError(
                f"simulate: with blocks = {blocks} each shooting stretch spans "
                f"{ratio / blocks:.1f} bending decay lengths l = (EI/(rho A c0^2))^(1/4) of "
                f"this dt = {scheme.dt:g} s, over {MAX_LENGTH_RATIO:g}: its condition number "
                f"(~e^(2L/l)) exceeds float64's reach; use blocks >= "
                f"{math.ceil(ratio / MAX_LENGTH_RATIO)} (dividing steps) or the default")
        return blocks
    if ratio <= BLOCK_LENGTH_RATIO:
        return 1
    for m in range(2, steps + 1):
        if steps % m == 0 and ratio / m <= BLOCK_LENGTH_RATIO:
            return m
    raise ValueError(
        f"simulate: dt = {scheme.dt:g} s is too small for this grid: even one RK4 step "
        f"per shooting stretch spans {ratio / steps:.1f} bending decay lengths (over "
        f"{BLOCK_LENGTH_RATIO:g}); raise steps to at least "
        f"{math.ceil(ratio / BLOCK_LENGTH_RATIO)} or dt")


def _load_schedule(load, times, num) -> Load:
    def broadcast(ld):
        return jax.tree.map(lambda x: jnp.broadcast_to(x, (num, *jnp.shape(x))), ld)

    if load is None:
        return broadcast(Load())
    if isinstance(load, Load):
        leaves = jax.tree.leaves(load)
        if leaves and jnp.ndim(load.tip_force) == 2 and all(
                jnp.ndim(x) >= 1 and jnp.shape(x)[0] == num for x in leaves):
            return load
        if jnp.ndim(load.tip_force) != 1:
            raise ValueError(
                f"simulate: a load schedule needs a leading axis of one entry per step "
                f"({num}), got tip_force of shape {jnp.shape(load.tip_force)}")
        return broadcast(load)
    if callable(load):
        loads = jax.vmap(load)(times)
        if not isinstance(loads, Load):
            raise TypeError("simulate: load(t) must return a ctr_jax.Load")
        return loads
    raise TypeError(f"simulate: load must be a Load or a function of time, got "
                    f"{type(load).__name__}")


def _tension_schedule(dyn, tension, initial_tension, times, num):
    """Per-step tensions (num, tendons) and the initial ones (tendons,), checked."""
    robot = dyn.static_model
    m = robot.num_actuators
    if m == 0:
        if tension is not None or initial_tension is not None:
            raise ValueError("simulate: a rod has no tendons (tension is for a "
                             "DynamicTendonRobot)")
        return jnp.zeros((num, 0)), jnp.zeros(0)
    dtype = jnp.result_type(float)
    q0 = jnp.zeros(m, dtype) if initial_tension is None else jnp.asarray(initial_tension, dtype)
    if tension is None:
        qs = jnp.zeros((num, m), dtype)
    elif callable(tension):
        qs = jax.vmap(lambda t: jnp.asarray(tension(t), dtype))(times)
    else:
        qs = jnp.asarray(tension, dtype)
        if qs.shape == (m,):
            qs = jnp.broadcast_to(qs, (num, m))
    if qs.shape != (num, m):
        raise ValueError(
            f"simulate: tension must be {m} values (constant), an array of shape "
            f"({num}, {m}) (one row per step) or a function of time returning {m} "
            f"values; got shape {qs.shape}")
    if is_concrete(q0):
        robot.check_actuation(q0)
    if is_concrete(qs):
        arr = np.asarray(qs)
        bad = ~np.isfinite(arr) | (arr < 0)
        if bad.any():
            k, i = (int(x) for x in np.argwhere(bad)[0])
            raise ValueError(
                f"simulate: tension[{i}] = {arr[k, i]!r} N at step {k + 1} (t = "
                f"{float(times[k]):g} s): tensions must be finite and >= 0")
    return qs, q0


def simulate(
    dyn: DynamicRod | DynamicTendonRobot,
    *,
    duration: float,
    dt: float,
    load: Load | Callable | None = None,
    initial_load: Load | None = None,
    tension=None,
    initial_tension=None,
    alpha: float = 0.0,
    steps: int = 40,
    newton: Newton = STEP_NEWTON,
    blocks: int | None = None,
) -> Trajectory:
    """Simulate `dyn` from a static equilibrium for `duration` seconds in time steps
    `dt`.

    **Arguments:**

    - `dyn`: a [`DynamicRod`][] or a [`DynamicTendonRobot`][].
    - `load`: the load during the motion: a [`Load`][] (constant), a function of time
      $t$ (s) returning a [`Load`][] (traceable: it is mapped over the step times), or
      a [`Load`][] whose every array has a leading axis of one entry per step; default
      none. Point loads keep their arc lengths.
    - `initial_load`: the load of the static equilibrium at $t = 0$ (default: none);
      e.g. a tip force released at $t = 0$ for a free vibration.
    - `tension`, `initial_tension` (tendon robots): the tensions during the motion
      (N; one per tendon: constant, an array with one row per step, or a function of
      $t$) and at $t = 0$ (default zero: a tension step from rest).
    - `alpha`: BDF-α parameter (0: BDF2; −0.5: trapezoidal, energy conserving).
    - `steps`: RK4 steps along each segment (fixed grid).
    - `newton`: settings of each step's single shooting (warm-started).
    - `blocks`: multiple shooting with `blocks` stretches per segment (must divide
      `steps`); 1: single shooting with `newton`. Default: the fewest that keep every
      stretch within [`BLOCK_LENGTH_RATIO`][] decay lengths of the step (single
      shooting where the whole robot is).

    **Returns:** [`Trajectory`][]; `converged` says whether every step's boundary-value
    problem was solved. A step that is not solved ends the motion: from it on the
    shape fields are NaN and `converged` is false.
    """
    if not isinstance(dyn, (DynamicRod, DynamicTendonRobot)):
        raise TypeError(f"simulate: dyn must be a DynamicRod or a DynamicTendonRobot, got "
                        f"{type(dyn).__name__}")
    if isinstance(steps, bool) or not isinstance(steps, int) or steps < 2:
        raise ValueError(f"steps = {steps!r}: must be an integer >= 2")
    if not (duration > 0 and math.isfinite(duration)):
        raise ValueError(f"duration = {duration!r}: must be a positive number of seconds")
    scheme = BDFAlpha(float(dt), float(alpha))
    num = int(round(duration / dt))
    if num < 1:
        raise ValueError(f"duration {duration} s is shorter than one step of {dt} s")
    blocks = shooting_blocks(dyn, scheme, steps, blocks)
    times = jnp.arange(1, num + 1, dtype=float) * dt
    loads = _load_schedule(load, times, num)
    tensions, q0 = _tension_schedule(dyn, tension, initial_tension, times, num)
    initial_load = Load() if initial_load is None else initial_load
    P = loads.num_point_loads
    if initial_load.num_point_loads != P:
        if initial_load.num_point_loads:
            raise ValueError(
                f"simulate: initial_load has {initial_load.num_point_loads} point loads "
                f"and the motion's load {P}: the grid needs the same point positions")
        # The same grid at t = 0: zero point loads where the motion's are.
        initial_load = eqx.tree_at(
            lambda ld: (ld.point_arc_lengths, ld.point_forces, ld.point_moments),
            initial_load,
            (loads.point_arc_lengths[0], jnp.zeros((P, 3)), jnp.zeros((P, 3))),
            is_leaf=lambda x: x is None,
        )
    if P and is_concrete(loads.point_arc_lengths):
        arcs = np.asarray(loads.point_arc_lengths)
        first = np.asarray(initial_load.point_arc_lengths)
        if not (np.all(arcs == arcs[0]) and np.all(first == arcs[0])):
            raise ValueError("simulate: point loads must keep their arc lengths (the grid "
                             "is fixed); vary their forces instead")
    return _simulate(dyn, scheme, loads, tensions, initial_load, q0, steps, newton, times,
                     blocks)


@eqx.filter_jit
def _simulate(dyn, scheme, loads, tensions, initial_load, q0, steps, newton, times, blocks):
    dtype = jnp.result_type(float)
    S = dyn.static_model.num_segments(initial_load)
    # t = 0: the static equilibrium on the same grid (no rates, no history).
    static = _Step(dyn, jnp.zeros((), dtype), jnp.zeros((S, steps, 4, 12), dtype), steps)
    sol0 = solve(static, q0, initial_load, check=False)
    vals0, grid0, ys0, s_all0 = _stage_values(static, q0, initial_load, sol0.states)

    def record(step, sol, grid, ys, s_all, load, q):
        kin, ela, pot, lengths = _energies(step, grid, ys, s_all, q, load)
        R = sol.rotation
        vel = jnp.einsum("nij,nj->ni", R, STEP_STATE.get(sol.states, "q"))
        base_wrench = sol.states[0, STEP_STATE.span("n", "m")]
        return (sol.position, R, sol.tip_position, vel, base_wrench, q, lengths,
                kin, ela, pot, sol.converged, sol.iterations, sol.residual_norm, sol.result)

    out0 = record(static, sol0, grid0, ys0, s_all0, initial_load, q0)

    ms = MultipleShooting(blocks=blocks, tol=newton.tol, max_total_steps=newton.max_steps)
    system = MultipleShootingSystem.build(static, initial_load, static.default_integrator(),
                                          blocks)

    def shoot(step, q, load, x1, x2):
        """This step's solution and its multiple-shooting iterate (the base unknowns
        alone for single shooting), warm-started by linear extrapolation from the last
        two steps'."""
        guess = 2.0 * x1 - x2
        if blocks == 1:
            # Where Newton fails from there, continuation from the last step's inputs
            # and unknowns (`_Step.homotopy`).
            sol = solve(step, q, load, guess=guess, newton=newton, check=False)
            return sol, sol.unknowns
        x, stats, s, states = ms.solve_nodes(step, q, load, guess, step.default_integrator())
        position, rotation = jax.vmap(step.pose)(states)
        sol = Solution(
            s=s, states=states, position=position, rotation=rotation,
            tip_position=position[-1], tip_rotation=rotation[-1],
            unknowns=x[: step.num_unknowns], q=q, converged=stats.converged,
            residual_norm=stats.residual_norm, iterations=stats.iterations,
            result=stats.result,
        )
        return sol, x

    def advance(carry, inputs):
        y1, y2, yt1, x1, x2, q1, load1 = carry
        load, q = inputs
        history = scheme.c1 * y1 + scheme.c2 * y2 + scheme.d1 * yt1
        u1 = x1[: static.num_unknowns]
        step = _Step(dyn, jnp.asarray(scheme.c0, dtype), history, steps, (q1, load1, u1))
        sol, x = shoot(step, q, load, x1, x2)
        vals, grid, ys, s_all = _stage_values(step, q, load, sol.states)
        yt = scheme.c0 * vals + history
        return ((vals, y1, yt, x, x1, q, load),
                record(step, sol, grid, ys, s_all, load, q))

    x0 = sol0.unknowns if blocks == 1 else system.from_states(sol0.unknowns, sol0.states)
    carry0 = (vals0, vals0, jnp.zeros_like(vals0), x0, x0, q0, initial_load)
    _, outs = jax.lax.scan(advance, carry0, (loads, tensions))
    stacked = jax.tree.map(lambda a, b: jnp.concatenate([a[None], b]), out0, outs)
    t = jnp.concatenate([jnp.zeros(1, dtype), times])
    return Trajectory(t, sol0.s, *stacked)


__all__ = [
    "BDFAlpha",
    "BLOCK_LENGTH_RATIO",
    "DynamicRod",
    "DynamicTendonRobot",
    "MAX_LENGTH_RATIO",
    "STANDARD_GRAVITY",
    "STEP_NEWTON",
    "Trajectory",
    "min_time_step",
    "shooting_blocks",
    "shooting_length_ratio",
    "simulate",
]
