"""How accurate is a fixed-step solve, and how many steps does a robot need?

```python
import jax
jax.config.update("jax_enable_x64", True)
import ctr_jax
from ctr_jax import accuracy, workspace

robot = ctr_jax.load_robot("table5_1")
qs = workspace.draw_actuations(robot, 100, scheme="random", seed=0)
accuracy.integration_error(robot, qs[0]).error        # estimated tip error (m), 16 RK4 steps
choice = accuracy.choose_steps(robot, qs, tol=1e-6)   # smallest step count meeting 1 µm
print(choice.table)
ctr_jax.solve(robot, qs[0], integrator=choice.integrator())
```

**The estimate.** [`ctr_jax.FixedStep`][] with $n$ steps of a method of order $p$ has a
tip error $e_n \\approx C n^{-p}$ once $n$ is in the asymptotic range. Solving again with
$2n$ steps (warm-started from the first solve's `unknowns`) gives
$t_n - t_{2n} = e_n (1 - 2^{-p})$, so (step doubling, Richardson)

$$e_n \\approx \\lVert t_n - t_{2n} \\rVert \\, \\frac{2^p}{2^p - 1}, \\qquad
e_{2n} \\approx \\frac{\\lVert t_n - t_{2n} \\rVert}{2^p - 1}.$$

It is an estimate of the error of the *discretised* model against the exact solution of
the same model: it says nothing about modelling error, and it is only as good as the
asymptotic assumption. On the built-in robots (`benchmarks/accuracy.py`, RK4, Tsit5 and
Dopri8 at every step count with a true error over 1 nm) the largest estimate over 64
actuations is within 0.93–1.07 of the largest true error, and the estimate at one
actuation within 0.75–1.25 of its own error. It can be a few per cent optimistic where
convergence is not yet asymptotic (the cantilever at $PL^2/EI = 10$ from 16 steps on),
which is why [`choose_steps`][] also compares each candidate with the next one.

**Sweeping step counts without recompiling.** `FixedStep.steps_per_segment` is static,
so every step count is a new compiled program (tens of seconds for a concentric-tube
robot on a CPU). [`TracedFixedStep`][] runs the same solver steps with the step count as
traced data: one compiled program serves every step count (of one model structure and
solver). [`choose_steps`][] and the accuracy benchmark use it; its arithmetic and its
speed are those of `FixedStep(solver, n)`.
"""

import math
import warnings
from collections.abc import Sequence

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from ._core.integrate import (
    RK4,
    AbstractIntegrator,
    FixedStep,
    forward_mode_solver,
    resolve_integrator,
)
from ._core.problem import AbstractRobotModel
from ._core.shooting import Newton
from ._core.solve import DEFAULT_INTEGRATOR, DEFAULT_NEWTON, solve
from ._load import Load

DEFAULT_CANDIDATES: tuple[int, ...] = (2, 3, 4, 6, 8, 12, 16, 20, 24, 32, 48, 64)

# Orders of solvers whose `order(terms)` cannot be called (by class name).
_ORDERS = {
    "RK4": 4,
    "Euler": 1,
    "Heun": 2,
    "Midpoint": 2,
    "Ralston": 2,
    "Bosh3": 3,
    "Tsit5": 5,
    "Dopri5": 5,
    "Dopri8": 8,
}

# --- solvers: order, forward-mode fix; a fixed-step integrator with traced steps ------


def solver_order(solver: diffrax.AbstractSolver) -> int:
    """The order $p$ of a diffrax solver: `solver.order(terms)` for an ODE term when the
    solver answers, else a table of the usual explicit methods.

    **Raises:** `ValueError` for a solver of unknown order.
    """
    try:
        p = solver.order(diffrax.ODETerm(lambda t, y, args: y))
    except Exception:  # any failure falls back to the table
        p = None
    if p is None:
        p = _ORDERS.get(type(solver).__name__)
    if p is None or int(p) < 1:
        raise ValueError(
            f"cannot tell the order of {type(solver).__name__}: its order(terms) returned "
            "nothing and it is not one of " + ", ".join(sorted(_ORDERS))
        )
    return int(p)


class TracedFixedStep(AbstractIntegrator):
    """[`ctr_jax.FixedStep`][] with the step count as traced data.

    The same steps of the same solver as `FixedStep(solver, steps)` (identical
    arithmetic, and the same speed), but changing `steps` does not recompile: one
    compiled program serves every step count. For sweeps over step counts
    ([`choose_steps`][], the accuracy benchmark). Tip-only: use it with
    `ctr_jax.solve(..., dense=False)`. Forward-mode derivatives only (the step loop has
    a traced trip count).

    **Arguments:**

    - `solver`: any explicit diffrax solver (default [`ctr_jax.RK4`][]); a diffrax
      Runge–Kutta solver is switched to `scan_kind="lax"` ([`forward_mode_solver`][]).
    - `steps`: steps per segment (a Python or traced integer).
    """

    solver: diffrax.AbstractSolver
    steps: Int[Array, ""]

    def __init__(self, solver: diffrax.AbstractSolver | None = None, steps=16):
        self.solver = forward_mode_solver(RK4() if solver is None else solver)
        self.steps = jnp.asarray(steps, jnp.int32)

    def with_steps(self, steps) -> "TracedFixedStep":
        """The same solver with another step count."""
        return eqx.tree_at(lambda i: i.steps, self, jnp.asarray(steps, jnp.int32))

    def integrate_segment(self, vector_field, y0, num_nodes):
        if num_nodes is not None:
            raise ValueError(
                "TracedFixedStep has no dense output: call ctr_jax.solve(..., dense=False)"
            )
        term = diffrax.ODETerm(lambda t, y, args: vector_field(t, y))
        dt = 1.0 / self.steps.astype(y0.dtype)
        state0 = self.solver.init(term, 0.0, dt, y0, None)

        def body(i, carry):
            y, state = carry
            t0 = i.astype(y0.dtype) * dt
            y1, _, _, state, _ = self.solver.step(
                term, t0, t0 + dt, y, None, state, made_jump=False
            )
            return y1, state

        y_end, _ = jax.lax.fori_loop(0, self.steps, body, (y0, state0))
        return y_end, None

    def nodes_per_segment(self) -> int:
        raise ValueError(
            "TracedFixedStep has no dense output: call ctr_jax.solve(..., dense=False)"
        )


# --- the step-doubling estimate ------------------------------------------------------------


class IntegrationError(eqx.Module):
    """A step-doubling estimate of the integration error of a fixed-step solve.

    Batched (leading axis N) when returned by [`integration_error_batch`][].

    **Fields:**

    - `error`: estimated tip-position error of the `steps`-step solution (m),
      $\\lVert t_n - t_{2n}\\rVert\\,2^p/(2^p-1)$; NaN unless both solves converged.
    - `refined_error`: the same for the `2 * steps` solution,
      $\\lVert t_n - t_{2n}\\rVert/(2^p-1)$.
    - `tip_position`, `refined_tip_position`: the two tips, shape (3,).
    - `converged`, `refined_converged`: whether each solve converged.
    - `steps`, `order`: $n$ and $p$ (static).
    """

    error: Float[Array, ""]
    refined_error: Float[Array, ""]
    tip_position: Float[Array, "3"]
    refined_tip_position: Float[Array, "3"]
    converged: Bool[Array, ""]
    refined_converged: Bool[Array, ""]
    steps: int = eqx.field(static=True)
    order: int = eqx.field(static=True)


def _fixed_step(model, integrator) -> FixedStep:
    # The model's own choice by default (what `solve` uses when given no integrator).
    integrator = resolve_integrator(model, DEFAULT_INTEGRATOR if integrator is None
                                    else integrator)
    if not isinstance(integrator, FixedStep):
        raise ValueError(
            "integration_error estimates the error of a fixed-step integrator "
            f"(ctr_jax.FixedStep); got {type(integrator).__name__}"
        )
    return FixedStep(
        solver=forward_mode_solver(integrator.solver),
        steps_per_segment=integrator.steps_per_segment,
    )


def _richardson(tip_n, tip_2n, ok_n, ok_2n, order):
    diff = jnp.sqrt(jnp.sum((tip_n - tip_2n) ** 2))
    diff = jnp.where(ok_n & ok_2n, diff, jnp.nan)
    factor = 2.0**order
    return diff * factor / (factor - 1.0), diff / (factor - 1.0)


def _check_q(model, q):
    q = jnp.asarray(model.default_actuation() if q is None else q, jnp.result_type(float))
    if q.shape != (model.num_actuators,):
        raise ValueError(
            f"q must have shape ({model.num_actuators},) for this "
            f"{type(model).__name__}, got {q.shape}"
        )
    return q


@eqx.filter_jit
def integration_error(
    model: AbstractRobotModel,
    q: Float[Array, " actuation"] | None = None,
    load: Load | None = None,
    *,
    integrator: FixedStep | None = None,
    newton: Newton | None = None,
) -> IntegrationError:
    """Estimate the tip-position error of `solve(model, q, load, integrator=integrator)`
    by step doubling.

    Solves with $n$ = `integrator.steps_per_segment` steps and again with $2n$
    (warm-started from the first solve), and extrapolates with the solver's order $p$
    (see the module docstring). Jitted; `jax.vmap` it over `q` (or use
    [`integration_error_batch`][]).

    **Arguments:**

    - `model`: any [`ctr_jax.AbstractRobotModel`][].
    - `q`: actuation, shape (model.num_actuators,); default: the rest actuation.
    - `load`: a [`ctr_jax.Load`][]; default: none.
    - `integrator`: a [`ctr_jax.FixedStep`][] (any explicit diffrax solver of known
      order); default: the default of `ctr_jax.solve` (16 RK4 steps). A diffrax
      Runge–Kutta solver is run with `scan_kind="lax"` (see
      [`forward_mode_solver`][]).
    - `newton`: [`ctr_jax.Newton`][] settings; default: those of `ctr_jax.solve`.

    **Returns:** an [`IntegrationError`][].

    **Raises:** `ValueError` for an integrator that is not `FixedStep`, a solver of
    unknown order, or a `q` of the wrong shape.
    """
    fixed = _fixed_step(model, integrator)
    order = solver_order(fixed.solver)
    q = _check_q(model, q)
    load = Load() if load is None else load
    newton = DEFAULT_NEWTON if newton is None else newton
    n = fixed.steps_per_segment
    coarse = solve(model, q, load, integrator=fixed, newton=newton, dense=False)
    guess = jnp.where(coarse.converged, coarse.unknowns, model.initial_guess(q, load))
    fine = solve(
        model,
        q,
        load,
        guess=guess,
        integrator=FixedStep(solver=fixed.solver, steps_per_segment=2 * n),
        newton=newton,
        dense=False,
    )
    err, refined = _richardson(
        coarse.tip_position, fine.tip_position, coarse.converged, fine.converged, order
    )
    return IntegrationError(
        error=err,
        refined_error=refined,
        tip_position=coarse.tip_position,
        refined_tip_position=fine.tip_position,
        converged=coarse.converged,
        refined_converged=fine.converged,
        steps=n,
        order=order,
    )


def _check_actuations(model, actuations) -> np.ndarray:
    n_q = model.num_actuators
    if actuations is None:
        if n_q:
            raise ValueError(
                f"actuations: this {type(model).__name__} has {n_q} actuators; pass an "
                f"array of shape (N, {n_q})"
            )
        return np.zeros((1, 0))
    try:
        arr = np.asarray(actuations, dtype=float)
    except (TypeError, ValueError) as e:
        raise ValueError(f"actuations must be a numeric array of shape (N, {n_q}): {e}") from e
    if arr.ndim != 2 or arr.shape[1] != n_q:
        raise ValueError(
            f"actuations must have shape (N, {n_q}) for this {type(model).__name__} "
            f"(one row per actuation), got shape {arr.shape}"
        )
    if arr.shape[0] == 0:
        raise ValueError("actuations is empty: pass at least one actuation")
    if not np.all(np.isfinite(arr)):
        raise ValueError("actuations must be finite")
    return arr


def integration_error_batch(
    model: AbstractRobotModel,
    actuations: Float[Array, "N actuation"] | None,
    load: Load | None = None,
    *,
    integrator: FixedStep | None = None,
    newton: Newton | None = None,
) -> IntegrationError:
    """[`integration_error`][] at many actuations (one vmapped, jitted call).

    **Arguments:** as [`integration_error`][], with `actuations` of shape (N, n_q)
    (`None` for a model without actuators: its rest actuation, N = 1).

    **Returns:** an [`IntegrationError`][] whose array fields have a leading axis N.

    **Raises:** `ValueError` for an empty or wrongly shaped `actuations`, or as
    [`integration_error`][].
    """
    qs = jnp.asarray(_check_actuations(model, actuations), jnp.result_type(float))
    _fixed_step(model, integrator)  # fail early, outside the trace
    return _integration_error_batch(model, qs, load, integrator, newton)


@eqx.filter_jit
def _integration_error_batch(model, qs, load, integrator, newton):
    return jax.vmap(
        lambda q: integration_error(model, q, load, integrator=integrator, newton=newton)
    )(qs)


# --- choosing the step count ---------------------------------------------------------------


@eqx.filter_jit
def _tips(model, qs, load, integrator, guesses, newton):
    """Tip positions, convergence flags and unknowns of a vmapped tip-only solve."""

    def one(q, guess):
        sol = solve(
            model, q, load, guess=guess, integrator=integrator, newton=newton, dense=False
        )
        return sol.tip_position, sol.converged, sol.unknowns

    if guesses is None:
        return jax.vmap(lambda q: one(q, None))(qs)
    return jax.vmap(one)(qs, guesses)


def sweep_tips(
    model: AbstractRobotModel,
    actuations: Float[Array, "N actuation"],
    load: Load | None,
    integrator: TracedFixedStep,
    steps: Sequence[int],
    *,
    guesses: Float[Array, "N unknowns"] | None = None,
    start: int | None = None,
    newton: Newton | None = None,
) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """Tip positions of tip-only solves at every step count of `steps`, with one
    compiled program for all of them.

    **Arguments:**

    - `model`, `actuations` (N, n_q), `load` (`None`: no load).
    - `integrator`: a [`TracedFixedStep`][] (its own step count is ignored).
    - `steps`: the step counts per segment.
    - `guesses`: warm starts (N, num_unknowns) for every solve. Default: a cold solve
      at `start` steps (default: the step count in `steps` closest to 32) and every
      other step count warm-started from its `unknowns` (from the model's cold guess
      where it did not converge).
    - `newton`: [`ctr_jax.Newton`][] settings; default: those of `ctr_jax.solve`.

    **Returns:** `{steps: (tip_position (N, 3), converged (N,))}` as NumPy arrays.
    """
    load = Load() if load is None else load
    newton = DEFAULT_NEWTON if newton is None else newton
    qs = jnp.asarray(actuations, jnp.result_type(float))
    steps = sorted({int(n) for n in steps})
    out = {}
    if guesses is None:
        if start is None:
            start = min(steps, key=lambda n: (abs(math.log2(n / 32)), -n))
        tip, ok, unknowns = _tips(model, qs, load, integrator.with_steps(start), None, newton)
        cold = jax.vmap(lambda q: model.initial_guess(q, load))(qs)
        guesses = jnp.where(ok[:, None], unknowns, cold)
        out[start] = (np.asarray(tip), np.asarray(ok))
    for n in steps:
        if n not in out:
            tip, ok, _ = _tips(model, qs, load, integrator.with_steps(n), guesses, newton)
            out[n] = (np.asarray(tip), np.asarray(ok))
    return dict(sorted(out.items()))


class StepTable(eqx.Module):
    """Error estimates of every candidate step count, over a set of actuations.

    **Fields:**

    - `candidates`: the step counts, ascending.
    - `estimated_error`: per candidate, the largest step-doubling estimate over the
      actuations (m); `inf` where a solve at $n$ or $2n$ did not converge.
    - `next_difference`: per candidate, the largest $\\lVert t_n - t_{n'}\\rVert$ with
      $n'$ the next candidate ($2n$ for the last one) (m); `inf` likewise.
    - `converged`: per candidate, the fraction of actuations whose solve converged.
    - `tol`, `solver` (class name), `order`, `samples` (actuations used), `dropped`
      (actuations left out because no step count converged).
    """

    candidates: tuple[int, ...]
    estimated_error: np.ndarray
    next_difference: np.ndarray
    converged: np.ndarray
    tol: float
    solver: str
    order: int
    samples: int
    dropped: int = 0

    def passes(self) -> np.ndarray:
        """Per candidate: both the estimate and the next-candidate difference ≤ tol."""
        return (self.estimated_error <= self.tol) & (self.next_difference <= self.tol)

    @property
    def chosen(self) -> int | None:
        """The smallest passing candidate, or `None`."""
        ok = np.flatnonzero(self.passes())
        return self.candidates[int(ok[0])] if ok.size else None

    def as_dict(self) -> dict:
        """JSON-ready."""
        return {
            "candidates": list(self.candidates),
            "estimated_error": [float(x) for x in self.estimated_error],
            "next_difference": [float(x) for x in self.next_difference],
            "converged": [float(x) for x in self.converged],
            "passes": [bool(x) for x in self.passes()],
            "chosen": self.chosen,
            "tol": self.tol,
            "solver": self.solver,
            "order": self.order,
            "samples": self.samples,
            "dropped": self.dropped,
        }

    def __str__(self) -> str:
        lines = [
            f"{self.solver} (order {self.order}), {self.samples} actuations, "
            f"tol {self.tol:.3g} m",
            f"{'steps':>6} {'estimate (m)':>13} {'vs next (m)':>13} {'converged':>10}  ok",
        ]
        for n, e, d, c, ok in zip(
            self.candidates, self.estimated_error, self.next_difference, self.converged,
            self.passes(),
        ):
            lines.append(f"{n:>6} {e:>13.3e} {d:>13.3e} {c:>10.0%}  {'yes' if ok else 'no'}")
        return "\n".join(lines)


class StepChoice(eqx.Module):
    """The result of [`choose_steps`][]: `choice.steps`, `choice.table`.

    **Fields:** `steps`, the chosen steps per segment; `table`, the [`StepTable`][].
    """

    steps: int
    table: StepTable

    def __iter__(self):
        # Unpacking `steps, table = choose_steps(...)` (this was a named tuple).
        warnings.warn(
            "unpacking a StepChoice is deprecated: use choice.steps and choice.table",
            DeprecationWarning, stacklevel=2)
        return iter((self.steps, self.table))

    def integrator(self, solver: diffrax.AbstractSolver | None = None) -> FixedStep:
        """`ctr_jax.FixedStep` with the chosen step count (and the solver it was chosen
        for, which the caller passes again; default RK4)."""
        solver = RK4() if solver is None else forward_mode_solver(solver)
        return FixedStep(solver=solver, steps_per_segment=self.steps)


class ToleranceNotReached(RuntimeError):
    """No candidate step count of [`choose_steps`][] met the tolerance; `table` holds
    the estimates."""

    def __init__(self, message: str, table: StepTable):
        super().__init__(message)
        self.table = table


def _check_candidates(candidates) -> tuple[int, ...]:
    try:
        values = list(candidates)
    except TypeError:
        raise ValueError(f"candidates must be a sequence of step counts, got {candidates!r}")
    if not values:
        raise ValueError("candidates is empty")
    out = set()
    for v in values:
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
            raise ValueError(f"candidates must be positive integers, got {v!r}")
        out.add(int(v))
    return tuple(sorted(out))


def choose_steps(
    model: AbstractRobotModel,
    actuations: Float[Array, "N actuation"] | None,
    load: Load | None = None,
    *,
    tol: float = 1e-6,
    candidates: Sequence[int] = DEFAULT_CANDIDATES,
    solver: diffrax.AbstractSolver | None = None,
    newton: Newton | None = None,
) -> StepChoice:
    """The smallest fixed step count whose tip error is at most `tol` at every given
    actuation.

    For every candidate $n$ (and $2n$) the actuations are solved tip-only with
    [`TracedFixedStep`][] (one compiled program for all step counts), and a candidate
    passes when the largest step-doubling estimate $e_n$ (see
    [`integration_error`][]) is at most `tol` **and** its tips differ from those of
    the next candidate by at most `tol` (a check that does not rely on the asymptotic
    assumption). Actuations at which no step count converges are left out, with a
    warning.

    **Arguments:**

    - `model`: any [`ctr_jax.AbstractRobotModel`][].
    - `actuations`: shape (N, n_q), e.g. from [`ctr_jax.workspace.draw_actuations`][];
      `None` for a model without actuators (its rest actuation).
    - `load`: a [`ctr_jax.Load`][] applied at every actuation; default: none.
    - `tol`: the tip-position tolerance (m), > 0; default 1 µm.
    - `candidates`: step counts per segment to try.
    - `solver`: any explicit diffrax solver of known order (see [`solver_order`][]);
      default [`ctr_jax.RK4`][].
    - `newton`: [`ctr_jax.Newton`][] settings; default: those of `ctr_jax.solve`.

    **Returns:** a [`StepChoice`][] `(steps, table)`; `choice.integrator(solver)` is the
    matching [`ctr_jax.FixedStep`][].

    **Raises:** `ValueError` for empty or wrongly shaped actuations, a `tol` that is not
    a positive number, bad candidates or an unsupported solver; [`ToleranceNotReached`][]
    (a `RuntimeError`, with the table) when no candidate meets `tol`; `RuntimeError`
    when no actuation converges at all.
    """
    qs = _check_actuations(model, actuations)
    if isinstance(tol, bool) or not isinstance(tol, (int, float, np.floating, np.integer)):
        raise ValueError(f"tol must be a positive number (m), got {tol!r}")
    tol = float(tol)
    if not (math.isfinite(tol) and tol > 0):
        raise ValueError(f"tol must be a positive, finite number (m), got {tol!r}")
    cands = _check_candidates(candidates)
    solver = RK4() if solver is None else solver
    order = solver_order(solver)
    counts = set(cands) | {2 * n for n in cands}
    tips = sweep_tips(model, qs, load, TracedFixedStep(solver), counts, newton=newton)
    table = step_table(tips, cands, order=order, tol=tol, solver=type(solver).__name__)
    if table.dropped == qs.shape[0]:
        raise RuntimeError(
            f"choose_steps: no actuation converged at any step count of {sorted(counts)}"
        )
    if table.dropped:
        warnings.warn(
            f"choose_steps: {table.dropped} of {qs.shape[0]} actuations converge at no "
            "step count and are left out",
            RuntimeWarning,
            stacklevel=2,
        )
    if table.chosen is None:
        est = table.estimated_error
        best = int(np.argmin(est))
        raise ToleranceNotReached(
            f"choose_steps: no candidate step count reaches tol = {tol:.3g} m with "
            f"{table.solver}; the best is {cands[best]} steps with an estimated error of "
            f"{est[best]:.3g} m. Try larger candidates, a higher-order solver or a larger "
            f"tol.\n{table}",
            table,
        )
    return StepChoice(steps=table.chosen, table=table)


def step_table(
    tips: dict[int, tuple[np.ndarray, np.ndarray]],
    candidates: Sequence[int],
    *,
    order: int,
    tol: float,
    solver: str = "RK4",
) -> StepTable:
    """The [`StepTable`][] of `candidates` from tips already computed (e.g. by
    [`sweep_tips`][]); what [`choose_steps`][] decides on.

    **Arguments:** `tips`: `{steps: (tip_position (N, 3), converged (N,))}` holding
    every candidate $n$ and $2n$; `candidates`: ascending step counts; `order`: the
    solver's order $p$; `tol` (m); `solver`: a name for the table.

    **Returns:** the [`StepTable`][]; actuations converged at no step count are left
    out (`dropped`).
    """
    cands = tuple(sorted(int(n) for n in candidates))
    n_samples = next(iter(tips.values()))[1].shape[0]
    ever = np.zeros(n_samples, bool)
    for _, ok in tips.values():
        ever |= np.asarray(ok)

    def worst(n, m, factor):
        (tn, okn), (tm, okm) = tips[n], tips[m]
        d = np.linalg.norm(np.asarray(tn) - np.asarray(tm), axis=1) * factor
        d = np.where(np.asarray(okn) & np.asarray(okm), d, np.inf)[ever]
        return float(np.max(d)) if d.size else np.inf

    f = 2.0**order
    est = np.array([worst(n, 2 * n, f / (f - 1.0)) for n in cands])
    nxt = np.array(
        [worst(n, cands[i + 1] if i + 1 < len(cands) else 2 * n, 1.0) for i, n in enumerate(cands)]
    )
    conv = np.array(
        [float(np.mean(np.asarray(tips[n][1])[ever])) if ever.any() else 0.0 for n in cands]
    )
    return StepTable(
        candidates=cands,
        estimated_error=est,
        next_difference=nxt,
        converged=conv,
        tol=float(tol),
        solver=solver,
        order=int(order),
        samples=int(np.sum(ever)),
        dropped=int(np.sum(~ever)),
    )


__all__ = [
    "DEFAULT_CANDIDATES",
    "IntegrationError",
    "StepChoice",
    "StepTable",
    "TracedFixedStep",
    "ToleranceNotReached",
    "choose_steps",
    "forward_mode_solver",
    "integration_error",
    "integration_error_batch",
    "solver_order",
    "step_table",
    "sweep_tips",
]
