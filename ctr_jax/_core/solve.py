"""The public entry point of the core: `solve`."""

import dataclasses
import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from .._load import Load
from .actuation import is_concrete
from .integrate import AbstractIntegrator, ModelDefault, integrate
from .problem import AbstractRobotModel
from .shooting import (
    AbstractShootingSolver,
    Newton,
    Result,
    check_shooting_solver,
    implicit_unknowns,
    jvp_with_zero_tangents,
)


class Solution(eqx.Module):
    """A solved configuration.

    When `converged` is false every shape field (`states`, `position`, `rotation`,
    `tip_position`, `tip_rotation`) is NaN: a failed solve is never returned as a shape.
    `unknowns` always holds the last iterate (use it, e.g., to warm-start).

    **Fields:**

    - `s`: arc lengths of the output nodes, shape (nodes,). Each breakpoint appears
      twice, before and after its transition. With `solve(..., dense=False)` the nodes
      are just the base and the tip.
    - `states`: the model state at the nodes, shape (nodes, state).
    - `position`: backbone positions, shape (nodes, 3), base frame.
    - `rotation`: material frames, shape (nodes, 3, 3).
    - `tip_position`, `tip_rotation`: the distal end's pose.
    - `unknowns`: $y_u(0)$ found by shooting.
    - `q`: the actuation solved for (the model's rest actuation where none was given).
    - `converged`, `residual_norm` (scaled, dimensionless), `iterations`.
    - `result`: how the solve ended, a [`Result`][]: `Result.successful`, `stalled`,
      `max_steps_reached` or `continuation_exhausted` (`sol.result ==
      Result.stalled`; `sol.message` says it in words).
    """

    s: Float[Array, " nodes"]
    states: Float[Array, "nodes state"]
    position: Float[Array, "nodes 3"]
    rotation: Float[Array, "nodes 3 3"]
    tip_position: Float[Array, "3"]
    tip_rotation: Float[Array, "3 3"]
    unknowns: Float[Array, " unknowns"]
    q: Float[Array, " actuation"]
    converged: Bool[Array, ""]
    residual_norm: Float[Array, ""]
    iterations: Int[Array, ""]
    result: Result

    @property
    def message(self) -> str:
        """Why the solve ended, in words (`""` when it converged). For one concrete
        solution; for a batch of them, compare `result` with the members of
        [`Result`][]."""
        return Result[self.result]


@eqx.filter_custom_jvp
def _known_distal_state(y_end, problem, *, integrator):
    """`y_end`, already computed, as the distal state of `problem`; its tangent is that
    of integrating `problem` again."""
    del problem, integrator
    return y_end


@_known_distal_state.def_jvp
def _known_distal_state_jvp(primals, tangents, *, integrator):
    _, problem = primals
    _, t_problem = tangents

    def distal(p):
        m, q, load, unknowns = p
        return integrate(m, integrator, unknowns, q, load)[0]

    return jvp_with_zero_tangents(distal, problem, t_problem)


DEFAULT_INTEGRATOR = ModelDefault()
DEFAULT_NEWTON = Newton()



def check_inputs(model: AbstractRobotModel, q=None, load=None, guess=None) -> None:
    """The checks every public entry point makes before solving: raise `ValueError`
    (or `TypeError` for a load that is not a [`Load`][]) naming the value, with the
    command line's messages.

    The model's structure against its data (`model.check_structure`: e.g. tendon ends
    moved with `eqx.tree_at` across the tip) and shapes are checked always; values —
    admissibility of `q` (`model.check_actuation`: tube order, β ≤ 0, tensions ≥ 0, …)
    and finiteness of the load and the guess — only where they are concrete (traced
    values are left to the solver, which reports `converged = False`)."""
    type(model).check_structure(model)  # through the class: no bound-method module
    nq = model.num_actuators
    name = type(model).__name__
    if load is not None and not isinstance(load, Load):
        raise TypeError(
            f"load must be a ctr_jax.Load (e.g. Load(tip_force=(0.0, 0.0, -0.1))), got a "
            f"{type(load).__name__}"
        )
    if q is not None:
        shape = tuple(jnp.shape(q))
        if nq == 0 and shape not in ((), (0,)):
            raise ValueError(f"a {name} has no actuators: leave q out (got shape {shape})")
        if nq and shape != (nq,):
            raise ValueError(
                f"q must have shape ({nq},), one value per actuator of the {name}; got "
                f"shape {shape} (nothing is broadcast)"
            )
        if nq and is_concrete(q):
            # Through the class: `model.check_actuation` builds an equinox bound-method
            # module on every access (~0.1-0.2 ms, most of this check's cost).
            type(model).check_actuation(model, q)
    if load is not None and not all(
        not is_concrete(x) or np.all(np.isfinite(np.asarray(x))) for x in jax.tree.leaves(load)
    ):
        for field in dataclasses.fields(load):
            value = getattr(load, field.name)
            if is_concrete(value) and not np.all(np.isfinite(np.asarray(value))):
                raise ValueError(
                    f"load.{field.name} = {np.asarray(value).tolist()}: must be finite"
                )
    if (load is not None and load.num_point_loads and is_concrete(load.point_arc_lengths)
            and (nq == 0 or q is None or is_concrete(q))):
        # Point loads must lie on the robot (a load beyond the tip would make the
        # integration run backwards): its length at this actuation, without them.
        qq = model.default_actuation() if (nq == 0 or q is None) else jnp.asarray(q, float)
        length = float(model.breakpoints(qq, Load())[-1])
        s = np.asarray(load.point_arc_lengths)
        if np.any((s < 0.0) | (s > length * (1 + 1e-12))):
            raise ValueError(
                f"load.point_arc_lengths = {s.tolist()}: point loads must lie on the "
                f"robot, 0 <= s <= {length:.6g} m (its length at this actuation)"
            )
    if guess is not None:
        nu = model.num_unknowns
        if tuple(jnp.shape(guess)) != (nu,):
            raise ValueError(f"guess must have shape ({nu},), got {tuple(jnp.shape(guess))}")
        if is_concrete(guess) and not np.all(np.isfinite(np.asarray(guess))):
            raise ValueError(f"guess = {np.asarray(guess).tolist()}: must be finite")


def solve(
    model: AbstractRobotModel,
    q: Float[Array, " actuation"] | None = None,
    load: Load | None = None,
    *,
    guess: Float[Array, " unknowns"] | None = None,
    integrator: AbstractIntegrator = DEFAULT_INTEGRATOR,
    newton: AbstractShootingSolver = DEFAULT_NEWTON,
    throw: bool = False,
    dense: bool = True,
    check: bool = True,
) -> Solution:
    """Solve the static boundary-value problem of `model` by shooting.

    **Arguments:**

    - `model`: any [`AbstractRobotModel`][] (rod, concentric-tube, tendon, …).
    - `q`: actuation, shape (model.num_actuators,); default: the model's rest actuation.
    - `load`: external [`Load`][]; default: none (the robot's own weight still acts).
    - `guess`: initial $y_u(0)$, e.g. the `unknowns` of a neighbouring solution (warm
      start); default: the model's cold-start guess.
    - `integrator`: [`FixedStep`][] or [`Adaptive`][]; default the model's own
      choice (`model.default_integrator()`, [`ModelDefault`][]).
    - `newton`: the shooting strategy, an [`AbstractShootingSolver`][]:
      [`Newton`][] (default; its settings: tolerance, iterations, continuation) or
      [`PropagatedNewton`][] (Newton with $B_u$ from derivative propagation, no
      continuation; for warm starts).
    - `throw`: raise a runtime error when the solve does not converge. Under `jax.vmap`
      keep it `False` (the default) and read `converged` per element.
    - `dense`: return the solution at every integration node (default) or, with
      `False`, at the base and the tip only: no integration beyond the shooting
      iterations themselves, for real-time loops that need the tip (static).
    - `check`: check the inputs first ([`check_inputs`][]: shapes, admissibility of a
      concrete `q`, a finite load); `False` skips the checks (0.2–0.5 ms per call:
      a warm Table 5.1 solve took 3.4–3.6 ms with them, 2.9–3.1 ms without) for inner
      loops whose inputs are known good.

    **Returns:** a [`Solution`][]. Derivatives of its fields with respect to the
    model's parameters, `q` and `load` are exact derivatives of the discretised
    solution, by the implicit function theorem at the root.

    Raises `ValueError` (`TypeError` for a load that is not a [`Load`][]) for a `q` of
    the wrong shape or an inadmissible concrete one, a non-finite load or guess.
    """
    check_shooting_solver(newton)
    if check:
        check_inputs(model, q, load, guess)
    if load is None:
        # The same program as an explicit `Load()`: one compilation for both.
        load = _no_load(jnp.result_type(float))
    return _solve(model, q, load, guess=guess, integrator=integrator, newton=newton,
                  throw=throw, dense=dense)


@functools.cache
def _no_load(dtype) -> Load:
    del dtype  # the cache key: `Load()` takes the default float type when built
    with jax.ensure_compile_time_eval():  # concrete arrays, even when first built in a trace
        return Load()


@eqx.filter_jit
@eqx.debug.assert_max_traces(max_traces=None)  # counted: tests check what compiles
def _solve(model, q, load, *, guess, integrator, newton, throw, dense) -> Solution:
    if q is None:
        q = model.default_actuation()
    if load is None:
        load = Load()
    q = jnp.asarray(q, dtype=jnp.result_type(float))
    if guess is None:
        guess = model.initial_guess(q, load)
    # The root search itself is not differentiated; derivatives come from the IFT.
    m0, q0, l0, g0 = jax.tree.map(
        lambda x: jax.lax.stop_gradient(x) if eqx.is_array(x) else x,
        (model, q, load, guess),
    )
    unknowns, stats, y_end = newton.shoot(m0, q0, l0, g0, integrator)
    unknowns = implicit_unknowns(model, q, load, unknowns, integrator)
    if dense:
        _, s, states = integrate(model, integrator, unknowns, q, load, dense=True)
    else:
        # The distal state of the last Newton evaluation; derivatives by integrating
        # again, only when differentiated.
        y_end = _known_distal_state(
            jax.lax.stop_gradient(y_end), (model, q, load, unknowns), integrator=integrator
        )
        y0 = model.initial_state(unknowns, q, load)
        states = jnp.stack([y0, y_end])
        s_break = model.breakpoints(q, load)
        s = jnp.stack([s_break[0], s_break[-1]])
    position, rotation = jax.vmap(model.pose)(states)
    ok = stats.converged
    if throw:
        ok = eqx.branched_error_if(
            ok, ~ok, stats.result._value,
            [f"ctr_jax.solve: the shooting problem did not converge: {message}"
             for message in Result._index_to_message],
        )
    nan_unless_ok = lambda x: jnp.where(ok, x, jnp.nan)  # noqa: E731
    return Solution(
        s=s,
        states=nan_unless_ok(states),
        position=nan_unless_ok(position),
        rotation=nan_unless_ok(rotation),
        tip_position=nan_unless_ok(position[-1]),
        tip_rotation=nan_unless_ok(rotation[-1]),
        unknowns=unknowns,
        q=q,
        converged=ok,
        residual_norm=stats.residual_norm,
        iterations=stats.iterations,
        result=stats.result,
    )
