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

The spatial grid is fixed: the explicit midpoint rule with `steps` steps, the history
stored at every node and half-node where the vector field is evaluated. A trajectory is
a `lax.scan` over time steps, differentiable end to end (each step's root by the
implicit function theorem).

Limits today: a single rod (Cosserat or Kirchhoff, one reference-shape section), tip
and distributed loads that may vary in time, its own weight; the clamped base does not
move. Single shooting limits how small a step may be: an implicit step turns the beam
equation into one whose bending response grows by $e$ over
$l = (EI/(\\rho A c_0^2))^{1/4}$, and the shooting Jacobian's condition number grows
like $e^{2\\ell/l}$; [`simulate`][] refuses steps below [`min_time_step`][] (0.7 ms
for a 0.5 m, 2 mm steel rod under BDF2) rather than fail in mid-run. Multiple shooting
would lift it.
"""

import math
from collections.abc import Callable
from typing import ClassVar, NamedTuple

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int

from ._core.integrate import FixedStep
from ._core.problem import AbstractRobotModel, Segment
from ._core.shooting import Newton
from ._core.solve import solve
from ._lie import cross, hat, transpose_times
from ._load import Load
from .models._sections import circular_section
from .models.rod import Rod

#: Newton for a time step: warm-started from the last step, no continuation.
STEP_NEWTON = Newton(tol=1e-8, max_steps=30, continuation=False, max_total_steps=30)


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

    def __check_init__(self):
        if self.rod.section_lengths.shape[0] != 1:
            raise ValueError(
                "DynamicRod: the rod must have one reference-shape section (got "
                f"{self.rod.section_lengths.shape[0]})"
            )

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
        if not (drag >= 0 and math.isfinite(drag)):
            raise ValueError(f"drag = {drag!r}: must be >= 0 (N*s/m^2)")
        area, second_moment = circular_section(outer_diameter, inner_diameter)
        g = jnp.asarray(gravity, dtype=jnp.result_type(float))
        sections = None if not any(curvature) else [(length, tuple(curvature))]
        rod = Rod.from_material(
            length, outer_diameter, youngs_modulus, inner_diameter=inner_diameter,
            shear_modulus=shear_modulus, poisson_ratio=poisson_ratio, model=model,
            weight_per_length=density * area * g, sections=sections,
        )
        J = jnp.stack([second_moment, second_moment, 2.0 * second_moment])
        return cls(
            rod=rod,
            mass_per_length=jnp.asarray(density * area, float),
            inertia_per_length=density * J,
            shear_extension_damping=viscosity * jnp.stack([area, area, 3.0 * area]),
            bending_torsion_damping=viscosity * J,
            drag=jnp.asarray(drag, float),
        )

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


# Grid values carried between time steps: v, u, q, ω at every evaluation point.
_V, _U, _Q, _W = slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12)


class _RodStep(AbstractRobotModel):
    """One implicit time step of a [`DynamicRod`][] as a static shooting problem.

    State $[p, R, n, m, q, \\omega]$ (24; $n, m$ spatial); unknowns $[n(0); m(0)]$;
    distal conditions $n(\\ell) = F$, $m(\\ell) = L$. `history` holds $[v_h, u_h, q_h,
    \\omega_h]$ at the grid points $s_j = j\\,h/2$ (nodes and half-nodes of the midpoint
    rule, $j = 0 \\dots 2N$)."""

    dyn: DynamicRod
    c0: Float[Array, ""]
    history: Float[Array, "grid 12"]
    steps: int = eqx.field(static=True)

    scan_segments: ClassVar[bool] = True

    @property
    def num_states(self) -> int:
        return 24

    @property
    def num_unknowns(self) -> int:
        return 6

    @property
    def num_actuators(self) -> int:
        return 0

    def num_segments(self, load: Load) -> int:
        if load.num_point_loads:
            raise ValueError("simulate: point loads are not supported yet (use tip and "
                             "distributed loads)")
        return 1

    def breakpoints(self, q, load):
        L = self.dyn.rod.length
        return jnp.stack([jnp.zeros((), L.dtype), L])

    def initial_state(self, unknowns, q, load):
        rod = self.dyn.rod
        zero = jnp.zeros(6, unknowns.dtype)
        return jnp.concatenate([rod.base_position, rod.base_rotation.reshape(9), unknowns,
                                zero])

    def _index(self, s):
        h2 = 0.5 * self.dyn.rod.length / self.steps
        return jnp.clip(jnp.round(s / h2).astype(int), 0, 2 * self.steps)

    def kinematics(self, s, y):
        """$v, u, q, \\omega$ and their time derivatives at arc length `s` (a grid
        point) from the state and the history."""
        dyn, rod = self.dyn, self.dyn.rod
        R = y[3:12].reshape(3, 3)
        n, m, q, w = y[12:15], y[15:18], y[18:21], y[21:24]
        h = self.history[self._index(s)]
        e3 = jnp.array([0.0, 0.0, 1.0], y.dtype)
        u_star = rod.section_curvatures[0]
        Kbt, Bbt = rod.bending_torsion_stiffness, dyn.bending_torsion_damping
        u = (transpose_times(R, m) + Kbt * u_star - Bbt * h[_U]) / (Kbt + self.c0 * Bbt)
        if rod.shear_extension:
            Kse, Bse = rod.shear_extension_stiffness, dyn.shear_extension_damping
            v = (transpose_times(R, n) + Kse * e3 - Bse * h[_V]) / (Kse + self.c0 * Bse)
            v_t = self.c0 * v + h[_V]
        else:
            v, v_t = e3, jnp.zeros(3, y.dtype)
        u_t = self.c0 * u + h[_U]
        q_t = self.c0 * q + h[_Q]
        w_t = self.c0 * w + h[_W]
        return v, u, q, w, v_t, u_t, q_t, w_t

    def vector_field(self, s, y, q_act, load, segment: Segment):
        dyn, rod = self.dyn, self.dyn.rod
        R = y[3:12].reshape(3, 3)
        n = y[12:15]
        v, u, q, w, v_t, u_t, q_t, w_t = self.kinematics(s, y)
        p_s = R @ v
        R_s = R @ hat(u)
        f = load.distributed_force + rod.weight_per_length - dyn.drag * (R @ q)
        rhoJ = dyn.inertia_per_length
        n_s = dyn.mass_per_length * (R @ (cross(w, q) + q_t)) - f
        m_s = R @ (cross(w, rhoJ * w) + rhoJ * w_t) - cross(p_s, n) - load.distributed_moment
        q_s = v_t - cross(u, q) + cross(w, v)
        w_s = u_t - cross(u, w)
        return jnp.concatenate([p_s, R_s.reshape(9), n_s, m_s, q_s, w_s])

    def residual(self, y_end, q, load):
        return jnp.concatenate([y_end[12:15] - load.tip_force,
                                y_end[15:18] - load.tip_moment])

    def residual_scale(self, q, load):
        return self.dyn.rod.residual_scale(q, load)

    def pose(self, y):
        return y[:3], y[3:12].reshape(3, 3)

    def default_integrator(self):
        return FixedStep(solver=diffrax.Midpoint(), steps_per_segment=self.steps)


def _grid_values(step: _RodStep, load: Load, states):
    """$[v, u, q, \\omega]$ at every grid point (2N + 1, 12), and the states there, from
    the dense states at the N + 1 nodes: the half-nodes are the midpoint rule's own
    stage states, $y_k + \\frac h2 f(s_k, y_k)$."""
    L = step.dyn.rod.length
    h = L / step.steps
    s_nodes = jnp.arange(step.steps + 1) * h
    seg = Segment(0, jnp.zeros((), L.dtype), L)
    f = jax.vmap(lambda s, y: step.vector_field(s, y, None, load, seg))
    mids = states[:-1] + 0.5 * h * f(s_nodes[:-1], states[:-1])
    ys = jnp.zeros((2 * step.steps + 1, 24), states.dtype)
    ys = ys.at[0::2].set(states).at[1::2].set(mids)
    s_all = jnp.arange(2 * step.steps + 1) * (0.5 * h)

    def values(s, y):
        v, u, q, w, *_ = step.kinematics(s, y)
        return jnp.concatenate([v, u, q, w])

    return jax.vmap(values)(s_all, ys), ys


class Trajectory(NamedTuple):
    """A simulated motion.

    **Fields:** `t` (K + 1,) times (s), `t[0] = 0` the initial static state;
    `s` (N + 1,) node arc lengths; `position` (K + 1, N + 1, 3) and `rotation`
    (K + 1, N + 1, 3, 3) of the backbone; `tip_position` (K + 1, 3); `velocity`
    (K + 1, N + 1, 3): $p_t = Rq$ at the nodes; `base_wrench` (K + 1, 6): $[n(0);
    m(0)]$; `kinetic_energy`, `elastic_energy`, `potential_energy` (K + 1,): the last
    is the work potential of the rod's weight, the distributed force and the tip force
    (dead loads); `converged`, `iterations` and `residual_norm` (scaled, as in
    [`Solution`][]) (K + 1,) per time step."""

    t: Float[Array, " K"]
    s: Float[Array, " N"]
    position: Float[Array, "K N 3"]
    rotation: Float[Array, "K N 3 3"]
    tip_position: Float[Array, "K 3"]
    velocity: Float[Array, "K N 3"]
    base_wrench: Float[Array, "K 6"]
    kinetic_energy: Float[Array, " K"]
    elastic_energy: Float[Array, " K"]
    potential_energy: Float[Array, " K"]
    converged: Bool[Array, " K"]
    iterations: Int[Array, " K"]
    residual_norm: Float[Array, " K"]

    @property
    def total_energy(self):
        return self.kinetic_energy + self.elastic_energy + self.potential_energy


def _simpson(values, h2):
    """Composite Simpson's rule over grid values spaced `h2` (an odd count)."""
    w = jnp.ones(values.shape[0]).at[1:-1:2].set(4.0).at[2:-1:2].set(2.0)
    return h2 / 3.0 * jnp.tensordot(w, values, axes=1)


def _energies(step: _RodStep, vals, ys, load: Load):
    dyn, rod = step.dyn, step.dyn.rod
    h2 = 0.5 * rod.length / step.steps
    v, u, q, w = vals[:, _V], vals[:, _U], vals[:, _Q], vals[:, _W]
    e3 = jnp.array([0.0, 0.0, 1.0], vals.dtype)
    kin = 0.5 * (dyn.mass_per_length * jnp.sum(q * q, axis=1)
                 + jnp.sum(dyn.inertia_per_length[None, :] * w * w, axis=1))
    du = u - rod.section_curvatures[0][None, :]
    ela = 0.5 * jnp.sum(rod.bending_torsion_stiffness[None, :] * du * du, axis=1)
    if rod.shear_extension:
        dv = v - e3[None, :]
        ela = ela + 0.5 * jnp.sum(rod.shear_extension_stiffness[None, :] * dv * dv, axis=1)
    p = ys[:, :3]
    pot = -(p @ (rod.weight_per_length + load.distributed_force))
    tip = -(jnp.dot(load.tip_force, ys[-1, :3]))
    return _simpson(kin, h2), _simpson(ela, h2), _simpson(pot, h2) + tip


#: Largest rod length over the bending decay length of one time step that single
#: shooting solves reliably: the shooting Jacobian's condition grows like e^(2L/l)
#: (L/l = 15.6 converged in every step of 2 s of free vibration, 17.2 failed in the
#: 13th step; `tests/test_dynamics.py`).
MAX_LENGTH_RATIO = 16.0


def shooting_length_ratio(dyn: DynamicRod, scheme: BDFAlpha) -> float:
    """$\\ell / l$ with $l = (EI/(\\rho A c_0^2))^{1/4}$: over $l$ the step's bending
    response grows or decays by $e$ (an implicit step turns the beam equation
    $EI\\,w^{(4)} = -\\rho A\\,w_{tt}$ into $EI\\,w^{(4)} \\approx -\\rho A c_0^2 w$)."""
    EI = float(jnp.min(dyn.rod.bending_torsion_stiffness[:2]))
    return float(dyn.rod.length) * (float(dyn.mass_per_length) * scheme.c0**2 / EI) ** 0.25


def min_time_step(dyn: DynamicRod, alpha: float = 0.0) -> float:
    """The smallest time step whose boundary-value problem single shooting solves
    reliably ([`MAX_LENGTH_RATIO`][]): $\\Delta t = \\frac{1.5 + α}{1 + α}\\,\\ell^2
    \\sqrt{\\rho A/EI} / (\\ell/l)^2_{max}$."""
    EI = float(jnp.min(dyn.rod.bending_torsion_stiffness[:2]))
    L = float(dyn.rod.length)
    c0_max = MAX_LENGTH_RATIO**2 / (L * L * math.sqrt(float(dyn.mass_per_length) / EI))
    return (1.5 + alpha) / ((1.0 + alpha) * c0_max)


def simulate(
    dyn: DynamicRod,
    *,
    duration: float,
    dt: float,
    load: Load | Callable | None = None,
    initial_load: Load | None = None,
    alpha: float = 0.0,
    steps: int = 40,
    newton: Newton = STEP_NEWTON,
) -> Trajectory:
    """Simulate `dyn` from rest for `duration` seconds in time steps `dt`.

    **Arguments:**

    - `load`: the load during the motion: a [`Load`][] (constant), a function of time
      $t$ (s) returning a [`Load`][] (traceable: it is mapped over the step times), or
      a [`Load`][] whose every array has a leading axis of one entry per step; default
      none.
    - `initial_load`: the load of the static equilibrium at $t = 0$ (default: none);
      e.g. a tip force released at $t = 0$ for a free vibration.
    - `alpha`: BDF-α parameter (0: BDF2; −0.5: trapezoidal, energy conserving).
    - `steps`: midpoint-rule steps along the rod (fixed grid).
    - `newton`: settings of each step's shooting (warm-started).

    **Returns:** [`Trajectory`][]; `converged` says whether every step's boundary-value
    problem was solved (a step that was not is reported, and the motion goes on from
    its last iterate).
    """
    if isinstance(steps, bool) or not isinstance(steps, int) or steps < 2:
        raise ValueError(f"steps = {steps!r}: must be an integer >= 2")
    if not (duration > 0 and math.isfinite(duration)):
        raise ValueError(f"duration = {duration!r}: must be a positive number of seconds")
    scheme = BDFAlpha(float(dt), float(alpha))
    num = int(round(duration / dt))
    if num < 1:
        raise ValueError(f"duration {duration} s is shorter than one step of {dt} s")
    ratio = shooting_length_ratio(dyn, scheme)
    if ratio > MAX_LENGTH_RATIO:
        raise ValueError(
            f"simulate: dt = {dt:g} s is too small for shooting along this rod: each step's "
            f"bending response decays over l = (EI/(rho A c0^2))^(1/4), and L/l = "
            f"{ratio:.1f} > {MAX_LENGTH_RATIO:g} makes the boundary-value problem's "
            f"condition number (~e^(2L/l)) exceed float64's reach; use dt >= "
            f"{min_time_step(dyn, alpha):.3g} s"
        )
    times = jnp.arange(1, num + 1) * dt
    if load is None:
        loads = jax.tree.map(lambda x: jnp.broadcast_to(x, (num, *jnp.shape(x))), Load())
    elif isinstance(load, Load):
        leaves = jax.tree.leaves(load)
        if leaves and all(jnp.ndim(x) >= 1 and jnp.shape(x)[0] == num for x in leaves) and \
                jnp.ndim(load.tip_force) == 2:
            loads = load
        else:
            loads = jax.tree.map(lambda x: jnp.broadcast_to(x, (num, *jnp.shape(x))), load)
    elif callable(load):
        loads = jax.vmap(load)(times)
        if not isinstance(loads, Load):
            raise TypeError("simulate: load(t) must return a ctr_jax.Load")
    else:
        raise TypeError(f"simulate: load must be a Load or a function of time, got "
                        f"{type(load).__name__}")
    initial_load = Load() if initial_load is None else initial_load
    return _simulate(dyn, scheme, loads, initial_load, steps, newton, times)


@eqx.filter_jit
def _simulate(dyn, scheme, loads, initial_load, steps, newton, times):
    G = 2 * steps + 1
    dtype = jnp.result_type(float)
    # t = 0: the static equilibrium on the same grid (no rates, no history).
    static = _RodStep(dyn, jnp.zeros((), dtype), jnp.zeros((G, 12), dtype), steps)
    sol0 = solve(static, None, initial_load, check=False)
    vals0, ys0 = _grid_values(static, initial_load, sol0.states)

    def record(step, sol, vals, ys, load):
        kin, ela, pot = _energies(step, vals, ys, load)
        R = sol.rotation
        vel = jnp.einsum("nij,nj->ni", R, vals[0::2, _Q])
        return (sol.position, R, sol.tip_position, vel, sol.states[0, 12:18], kin, ela, pot,
                sol.converged, sol.iterations, sol.residual_norm)

    out0 = record(static, sol0, vals0, ys0, initial_load)

    def advance(carry, load):
        y1, y2, yt1, u1, u2 = carry
        history = scheme.c1 * y1 + scheme.c2 * y2 + scheme.d1 * yt1
        step = _RodStep(dyn, jnp.asarray(scheme.c0, dtype), history, steps)
        # Warm start: the base wrench extrapolated linearly from the last two steps;
        # where Newton fails from there, again from the last step's.
        sol = solve(step, None, load, guess=2.0 * u1 - u2, newton=newton, check=False)
        sol = jax.lax.cond(
            sol.converged, lambda: sol,
            lambda: solve(step, None, load, guess=u1, newton=newton, check=False))
        vals, ys = _grid_values(step, load, sol.states)
        yt = scheme.c0 * vals + history
        return (vals, y1, yt, sol.unknowns, u1), record(step, sol, vals, ys, load)

    carry0 = (vals0, vals0, jnp.zeros_like(vals0), sol0.unknowns, sol0.unknowns)
    _, outs = jax.lax.scan(advance, carry0, loads)
    stacked = jax.tree.map(lambda a, b: jnp.concatenate([a[None], b]), out0, outs)
    (position, rotation, tip, vel, base, kin, ela, pot, conv, its, res) = stacked
    t = jnp.concatenate([jnp.zeros(1, dtype), times])
    s = jnp.linspace(0.0, dyn.rod.length, steps + 1)
    return Trajectory(t, s, position, rotation, tip, vel, base, kin, ela, pot, conv, its, res)


__all__ = [
    "BDFAlpha",
    "DynamicRod",
    "MAX_LENGTH_RATIO",
    "STEP_NEWTON",
    "Trajectory",
    "min_time_step",
    "shooting_length_ratio",
    "simulate",
]
