"""Integration of a model's initial-value problem, segment by segment.

Each segment $[s_k, s_{k+1}]$ is rescaled to the unit interval and integrated with
the same number of steps, so array shapes do not depend on where breakpoints fall
(batches vmap, and derivatives with respect to breakpoint positions stay exact).
"""

import abc
import dataclasses

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .._custom_types import Actuation, State, Unknowns
from .._load import Load
from .problem import AbstractRobotModel, Segment


class RK4(diffrax.AbstractSolver):
    """The classical fourth-order Runge–Kutta method as a lean diffrax solver.

    Written out by hand (no loop over stages), which lets XLA fuse the stages; diffrax's
    generic Runge–Kutta machinery is kept for the adaptive solvers.
    """

    term_structure = diffrax.AbstractTerm
    interpolation_cls = diffrax.LocalLinearInterpolation

    def order(self, terms):
        return 4

    def init(self, terms, t0, t1, y0, args):
        return None

    def step(self, terms, t0, t1, y0, args, solver_state, made_jump):
        del solver_state, made_jump
        h = t1 - t0
        half = 0.5 * h
        k1 = terms.vf(t0, y0, args)
        k2 = terms.vf(t0 + half, y0 + half * k1, args)
        k3 = terms.vf(t0 + half, y0 + half * k2, args)
        k4 = terms.vf(t1, y0 + h * k3, args)
        y1 = y0 + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        return y1, None, dict(y0=y0, y1=y1), None, diffrax.RESULTS.successful

    def func(self, terms, t0, y0, args):
        return terms.vf(t0, y0, args)


def forward_mode_solver(solver: diffrax.AbstractSolver) -> diffrax.AbstractSolver:
    """`solver`, made usable inside [`FixedStep`][].

    Newton's Jacobian is taken in forward mode, and a diffrax Runge–Kutta solver with
    `scan_kind=None` runs its stages in a checkpointed loop that cannot be
    forward-differentiated (`TypeError: can't apply forward-mode autodiff (jvp) to a
    custom_vjp function`). Such a solver is returned with `scan_kind="lax"`; any other
    solver is returned unchanged.
    """
    if isinstance(solver, diffrax.AbstractRungeKutta) and solver.scan_kind is None:
        return eqx.tree_at(lambda s: s.scan_kind, solver, "lax", is_leaf=lambda x: x is None)
    return solver


class AbstractIntegrator(eqx.Module):
    """How the core integrates one segment (rescaled to $\\tau \\in [0, 1]$)."""

    @abc.abstractmethod
    def integrate_segment(
        self, vector_field, y0: State, num_nodes: int | None
    ) -> tuple[State, Float[Array, "nodes state"] | None]:
        """Integrate $dy/d\\tau$ = `vector_field(tau, y)` from 0 to 1. Returns the end
        state and, when `num_nodes` is given, the states at `num_nodes` evenly spaced
        values of $\\tau$ (both ends included)."""


class FixedStep(AbstractIntegrator):
    """A fixed number of steps of an explicit diffrax solver on every segment.

    The fast default. Differentiable in forward and reverse mode (the steps run in a
    `lax.scan`), with exact derivatives with respect to moving breakpoints.

    **Arguments:**

    - `solver`: any explicit diffrax solver; default [`RK4`][].
    - `steps_per_segment`: steps on each segment (static).
    - `batched`: the integration runs vectorised over many samples (static; set by
      [`ctr_jax.solve_batch`][]). A single sample's step loop is compiled as one
      function (see `ctr_jax._xla`); a vectorised one runs faster as XLA's separate
      kernels, which this keeps it as.
    """

    solver: diffrax.AbstractSolver = RK4()
    steps_per_segment: int = eqx.field(static=True, default=16)
    batched: bool = eqx.field(static=True, default=False)

    def integrate_segment(self, vector_field, y0, num_nodes):
        n = self.steps_per_segment
        dt = 1.0 / n
        tableau = _explicit_tableau(self.solver)  # None for RK4: its own written-out step
        if tableau is None:
            solver = forward_mode_solver(self.solver)
            term = diffrax.ODETerm(lambda t, y, args: vector_field(t, y))
            state0 = solver.init(term, 0.0, dt, y0, None)

            def advance(t0, y, state):
                y1, _, _, state, _ = solver.step(
                    term, t0, t0 + dt, y, None, state, made_jump=False
                )
                return y1, state

        else:
            # An explicit tableau stepped here rather than by diffrax's generic loop,
            # which also forms the error estimate and the dense-output coefficients a
            # fixed step never uses: Dopri8 on the tendon prototype 5x faster batched.
            state0 = None
            c, A, b = (jnp.asarray(x, y0.dtype) for x in tableau)

            def advance(t0, y, state):
                def stage(K, j):
                    k = vector_field(t0 + c[j] * dt, y + dt * jnp.tensordot(A[j], K, 1))
                    return K.at[j].set(k), None

                K0 = jnp.zeros((c.shape[0], *y.shape), y.dtype)
                K, _ = jax.lax.scan(stage, K0, jnp.arange(c.shape[0]))
                return y + dt * jnp.tensordot(b, K, 1), state

        def body(carry, i):
            y, state = carry
            t0 = i * dt
            y1, state = advance(t0, y, state)
            if self.batched:
                y1 = _as_kernels(y1, t0)
            return (y1, state), (y1 if num_nodes is not None else None)

        steps = jnp.arange(n, dtype=y0.dtype)
        (y_end, _), ys = jax.lax.scan(body, (y0, state0), steps)
        if num_nodes is None:
            return y_end, None
        nodes = jnp.concatenate([y0[None], ys], axis=0)
        if num_nodes != n + 1:
            tau = jnp.linspace(0.0, 1.0, n + 1)
            nodes = jax.vmap(
                lambda col: jnp.interp(jnp.linspace(0.0, 1.0, num_nodes), tau, col),
                in_axes=1,
                out_axes=1,
            )(nodes)
        return y_end, nodes

    def nodes_per_segment(self) -> int:
        return self.steps_per_segment + 1


def _as_kernels(y, t):
    """`y`, unchanged, after a sort of two numbers: XLA's CPU compiler never compiles a
    loop that sorts as one function, so the step loop around this stays a sequence of
    vectorised kernels. The sorted pair is built from the step's time `t` (never
    batched), so the sort is one tiny kernel per step whatever the batch size; adding
    zero times a finite number is not simplified away by XLA without fast math."""
    pair = jax.lax.sort(jnp.stack([t, -t]))
    return y + (0.0 * pair[0]).astype(y.dtype)


def batched_integrator(integrator: AbstractIntegrator) -> AbstractIntegrator:
    """`integrator` marked as running vectorised over a batch (for [`FixedStep`][];
    any other integrator is returned unchanged)."""
    if isinstance(integrator, FixedStep) and not integrator.batched:
        return dataclasses.replace(integrator, batched=True)
    return integrator


class ModelDefault(AbstractIntegrator):
    """The integrator the model chooses for itself (`model.default_integrator()`): the
    cheapest fixed-step setting that keeps the tip within the model's stated tolerance
    on its typical configurations. Every entry point's default."""

    def integrate_segment(self, vector_field, y0, num_nodes):
        raise TypeError("ModelDefault is resolved by `resolve_integrator` before use")

    def nodes_per_segment(self) -> int:
        raise TypeError("ModelDefault is resolved by `resolve_integrator` before use")


def resolve_integrator(model, integrator: AbstractIntegrator) -> AbstractIntegrator:
    """`integrator`, or the model's own choice for [`ModelDefault`][]."""
    if isinstance(integrator, ModelDefault):
        return model.default_integrator()
    return integrator


class Adaptive(AbstractIntegrator):
    """Adaptive step size with an embedded diffrax solver and a PID controller.

    Slower than [`FixedStep`][]; use it for reference solutions and accuracy checks.
    Differentiable in forward and reverse mode (`diffrax.DirectAdjoint`).

    **Arguments:**

    - `solver`: an embedded Runge–Kutta solver; default `diffrax.Dopri8()`.
    - `rtol`, `atol`: tolerances of the step-size controller.
    - `max_steps`: step limit per segment (static).
    - `nodes`: number of output nodes per segment for the sampled solution (static).
    """

    solver: diffrax.AbstractSolver = diffrax.Dopri8()
    rtol: float = 1e-10
    atol: float = 1e-12
    max_steps: int = eqx.field(static=True, default=512)
    nodes: int = eqx.field(static=True, default=33)

    def integrate_segment(self, vector_field, y0, num_nodes):
        term = diffrax.ODETerm(lambda t, y, args: vector_field(t, y))
        saveat = (
            diffrax.SaveAt(t1=True)
            if num_nodes is None
            else diffrax.SaveAt(ts=jnp.linspace(0.0, 1.0, num_nodes))
        )
        sol = diffrax.diffeqsolve(
            term,
            self.solver,
            t0=0.0,
            t1=1.0,
            dt0=None,
            y0=y0,
            saveat=saveat,
            stepsize_controller=diffrax.PIDController(rtol=self.rtol, atol=self.atol),
            max_steps=self.max_steps,
            adjoint=diffrax.DirectAdjoint(),
            throw=False,
        )
        ys = sol.ys
        return ys[-1], (None if num_nodes is None else ys)

    def nodes_per_segment(self) -> int:
        return self.nodes


def integrate(
    model: AbstractRobotModel,
    integrator: AbstractIntegrator,
    unknowns: Unknowns,
    q: Actuation,
    load: Load,
    dense: bool = False,
):
    """Integrate the model from its proximal end to its distal end.

    **Returns:** `(y_end, s_nodes, y_nodes)`; the node arrays are `None` unless
    `dense`. Nodes are per segment (both ends included), so a breakpoint appears twice:
    once before and once after its jump.
    """
    integrator = resolve_integrator(model, integrator)
    s_break = model.breakpoints(q, load)
    num_segments = model.num_segments(load)
    y = model.initial_state(unknowns, q, load)
    num_nodes = integrator.nodes_per_segment() if dense else None
    events = model.events(q, load) if num_segments > 1 else None
    if model.scan_segments:
        return _integrate_scanned(
            model, integrator, y, q, load, s_break, num_segments, num_nodes, events
        )
    s_nodes, y_nodes = [], []
    for k in range(num_segments):
        s0, s1 = s_break[k], s_break[k + 1]
        h = s1 - s0
        segment = Segment(k, s0, s1)

        def vf(tau, yy, s0=s0, h=h, segment=segment):
            return h * model.vector_field(s0 + tau * h, yy, q, load, segment)

        y, nodes = integrator.integrate_segment(vf, y, num_nodes)
        if dense:
            s_nodes.append(s0 + jnp.linspace(0.0, 1.0, num_nodes) * h)
            y_nodes.append(nodes)
        if k + 1 < num_segments:
            y = model.jump(events.at(k + 1), s1, y, q, load)
    if not dense:
        return y, None, None
    return y, jnp.concatenate(s_nodes), jnp.concatenate(y_nodes, axis=0)


def _integrate_scanned(
    model, integrator, y, q, load, s_break, num_segments, num_nodes, events
):
    """All segments in one `lax.scan` (one copy of the step in the compiled program:
    compile time no longer grows with the number of segments). The segment index
    handed to the model is traced."""

    def body(y, k):
        s0, s1 = s_break[k], s_break[k + 1]
        h = s1 - s0
        segment = Segment(k, s0, s1)

        def vf(tau, yy):
            return h * model.vector_field(s0 + tau * h, yy, q, load, segment)

        y_end, nodes = integrator.integrate_segment(vf, y, num_nodes)
        if num_segments > 1:
            jumped = model.jump(
                events.at(jnp.minimum(k + 1, num_segments - 1)), s1, y_end, q, load
            )
            y_next = jnp.where(k + 1 < num_segments, jumped, y_end)
        else:
            y_next = y_end
        if num_nodes is None:
            return y_next, None
        return y_next, (s0 + jnp.linspace(0.0, 1.0, num_nodes) * h, nodes, y_end)

    y_last, out = jax.lax.scan(body, y, jnp.arange(num_segments))
    if num_nodes is None:
        return y_last, None, None
    s_nodes, y_nodes, y_ends = out
    # The state at the distal end is before any jump (there is none after the last
    # segment), which `y_last` already is.
    del y_ends
    return y_last, s_nodes.reshape(-1), y_nodes.reshape(-1, y_nodes.shape[-1])


def _uses_rows_kernel(model, integrator) -> bool:
    return (
        model.has_rows_kernel
        and model.scan_segments
        and isinstance(integrator, FixedStep)
        and (type(integrator.solver) is RK4 or _explicit_tableau(integrator.solver) is not None)
    )


def _explicit_tableau(solver):
    """`(c, A, b)` of an explicit Runge–Kutta diffrax solver (`diffrax.AbstractERK`:
    Heun, Bosh3, Tsit5, Dopri5, Dopri8, …) as NumPy arrays, the stages whose weight
    and every later use are zero dropped: with a "same stage as last" tableau (Dopri8's
    14th stage is the next step's first) a fixed step needs one evaluation fewer than
    it has stages, as diffrax's own loop does. `None` for any other solver."""
    if not isinstance(solver, diffrax.AbstractERK):
        return None
    tableau = solver.tableau
    stages = tableau.num_stages
    A = np.zeros((stages, stages))
    for i, row in enumerate(tableau.a_lower):
        A[i + 1, : i + 1] = np.asarray(row)
    c = np.concatenate([[0.0], np.asarray(tableau.c)])
    b = np.asarray(tableau.b_sol, dtype=float)
    while stages > 1 and b[stages - 1] == 0.0:
        stages -= 1
    return c[:stages], A[:stages, :stages], b[:stages]


def integrate_batch(
    model: AbstractRobotModel,
    integrator: AbstractIntegrator,
    unknowns: Float[Array, "batch unknowns"],
    q: Float[Array, "batch actuation"],
    load: Load,
) -> Float[Array, "batch state"]:
    """The distal state of every sample of a batch (`load` batched alike, every field
    with a leading batch axis).

    Where the model writes its vector field on rows (`model.has_rows_kernel`) and the
    integrator is fixed-step [`RK4`][] or another explicit Runge–Kutta method
    (`diffrax.Dopri8`, `diffrax.Tsit5`, …: its stages in a loop over the coefficient
    table), the batch is integrated *batch-last*: the state is a tuple of `num_states`
    arrays of shape (batch,), the model's `vector_field_rows` runs on them, and every
    stage is a handful of elementwise kernels over the batch. Under `jax.vmap` of a
    single integration the same work is a state of shape (batch, states) sliced,
    broadcast and concatenated at every stage, which XLA on CPU runs 2–3× slower
    (`benchmarks/kernels.py`). Otherwise the
    single-sample integration is vmapped. The results agree to rounding.
    """
    integrator = resolve_integrator(model, integrator)
    if not _uses_rows_kernel(model, integrator):
        return jax.vmap(lambda u, qq, ll: integrate(model, integrator, u, qq, ll)[0])(
            unknowns, q, load
        )
    one_load = jax.tree.map(lambda a: a[0], load)
    num_segments = model.num_segments(one_load)
    num_states = model.num_states
    s_break = jax.vmap(model.breakpoints)(q, load)
    events = jax.vmap(model.events)(q, load) if num_segments > 1 else None
    y0 = jax.vmap(model.initial_state)(unknowns, q, load)
    rows0 = tuple(y0[:, i] for i in range(num_states))
    n = integrator.steps_per_segment
    dt = 1.0 / n
    tableau = _explicit_tableau(integrator.solver)  # None for RK4

    def segment(rows, k):
        s0, s1 = s_break[:, k], s_break[:, k + 1]
        h = s1 - s0
        data = jax.vmap(
            lambda qq, ll, a, b: model.segment_data(qq, ll, Segment(k, a, b)), out_axes=-1
        )(q, load, s0, s1)

        # The segment's length is folded into the step (dy/ds, steps of h/n in s).
        hdt = h * dt
        sixth = hdt / 6.0

        def vf(tau, r):
            return model.vector_field_rows(s0 + tau * h, list(r), data)

        def axpy(a, r, k_):
            return tuple(x + a * d for x, d in zip(r, k_))

        if tableau is None:
            # RK4. The four stages run in a loop, so the vector field is traced once:
            # half the compile time of the stages written out, and no slower (the
            # stages' derivatives are materialised either way).
            coef = jnp.asarray([0.0, 0.5, 0.5, 1.0], y0.dtype)
            weight = jnp.asarray([1.0, 2.0, 2.0, 1.0], y0.dtype)

            def step(r, i):
                t0 = i * dt

                def stage(carry, j):
                    k_prev, acc = carry
                    k_ = vf(t0 + coef[j] * dt, axpy(coef[j] * hdt, r, k_prev))
                    return (tuple(k_), tuple(a + weight[j] * d for a, d in zip(acc, k_))), None

                zeros = tuple(jnp.zeros_like(x) for x in r)
                (_, acc), _ = jax.lax.scan(stage, (zeros, zeros), jnp.arange(4))
                return tuple(x + sixth * a for x, a in zip(r, acc)), None

        else:
            # A general explicit tableau: the stages in a loop (the vector field traced
            # once) over the stacked stage derivatives K (stages, states, batch); stage
            # j starts from y + h sum_i a_ji k_i, whose unset k_i are zero.
            c, A, b = (jnp.asarray(x, y0.dtype) for x in tableau)
            num_stages = c.shape[0]
            hdt_rows = hdt[None]  # (1, batch) against the stacked (states, batch)

            def step(r, i):
                t0 = i * dt
                y = jnp.stack(r)

                def stage(K, j):
                    y_j = y + hdt_rows * jnp.tensordot(A[j], K, axes=1)
                    k_ = vf(t0 + c[j] * dt, tuple(y_j))
                    return K.at[j].set(jnp.stack(k_)), None

                K0 = jnp.zeros((num_stages, *y.shape), y.dtype)
                K, _ = jax.lax.scan(stage, K0, jnp.arange(num_stages))
                return tuple(y + hdt_rows * jnp.tensordot(b, K, axes=1)), None

        rows, _ = jax.lax.scan(step, rows, jnp.arange(n, dtype=y0.dtype))
        if num_segments > 1:
            y = jnp.stack(rows, axis=1)
            kk = jnp.minimum(k + 1, num_segments - 1)
            jumped = jax.vmap(
                lambda yy, qq, ll, ss, ev: model.jump(ev.at(kk), ss, yy, qq, ll)
            )(y, q, load, s1, events)
            y = jnp.where(k + 1 < num_segments, jumped, y)
            rows = tuple(y[:, i] for i in range(num_states))
        return rows, None

    rows, _ = jax.lax.scan(segment, rows0, jnp.arange(num_segments))
    return jnp.stack(rows, axis=1)
