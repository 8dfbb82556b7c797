"""Calibration of model parameters from measured shapes, by gradients through the
solver (dissertation 3.5.2, 4.4.3).

The user names which array fields of a robot model are free and how each is
parametrised (positivity, a range, an offset rotation), gives a set of experiments
(actuation, load, measured backbone points with their arc lengths), and picks a loss.
[`fit`][] then minimises the loss with any optax optimiser; each step solves every
experiment's boundary-value problem in one vmapped batch, warm-started from the last
step, and the gradient comes by implicit differentiation at the solutions.

Measured-data files are CSV, one row per measured point (see [`load_experiments`][]).
"""

import csv
import dataclasses
import functools
import math
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax
import optimistix as optx
from jax.flatten_util import ravel_pytree
from jaxtyping import Array, Bool, Float

from ._core.integrate import AbstractIntegrator, batched_integrator, resolve_integrator
from ._core.problem import AbstractRobotModel
from ._core.shooting import Newton
from ._core.solve import DEFAULT_INTEGRATOR, DEFAULT_NEWTON, solve
from ._load import Load
from .lie import euler_xyz

# --------------------------------------------------------------------------------------
# Parametrisations of free parameters
# --------------------------------------------------------------------------------------


class AbstractTransform(eqx.Module):
    """Maps an unconstrained optimisation variable $z$ to a parameter value, given the
    parameter's nominal (starting) value; $z = $ `initial(nominal)` reproduces it."""

    def initial(self, nominal):
        return jnp.zeros_like(nominal)

    def value(self, z, nominal):
        raise NotImplementedError


class Positive(AbstractTransform):
    """value = nominal · exp(z): stays positive, optimised on a log scale (stiffnesses,
    moduli)."""

    def value(self, z, nominal):
        return nominal * jnp.exp(z)


class Offset(AbstractTransform):
    """value = nominal + scale · z (positions; `scale` sets the step's units)."""

    scale: float = 1.0

    def value(self, z, nominal):
        return nominal + self.scale * z


class Bounded(AbstractTransform):
    """value = lower + (upper − lower) · sigmoid(z), strictly inside (lower, upper)
    (the bounded dimensionless parameters of Table 3.3)."""

    lower: float
    upper: float

    def initial(self, nominal):
        frac = (nominal - self.lower) / (self.upper - self.lower)
        if not bool(jnp.all((frac > 0) & (frac < 1))):
            raise ValueError(
                f"nominal value {np.asarray(nominal)} lies outside the bounds "
                f"({self.lower}, {self.upper})"
            )
        return jnp.log(frac) - jnp.log1p(-frac)

    def value(self, z, nominal):
        return self.lower + (self.upper - self.lower) * jax.nn.sigmoid(z)


class RotationOffset(AbstractTransform):
    """value = nominal @ R_x(z₀) R_y(z₁) R_z(z₂): small XYZ Euler-angle corrections
    (rad) of a rotation matrix, e.g. the base frame (δα, δβ, δγ of Table 3.8)."""

    def initial(self, nominal):
        return jnp.zeros(3, nominal.dtype)

    def value(self, z, nominal):
        return nominal @ euler_xyz(z)


class SharedScale(AbstractTransform):
    """One positive factor exp(z) applied to several arrays at once: `where` returns a
    tuple of fields (e.g. Young's modulus at fixed Poisson ratio scales both the
    bending–torsion and the shear–extension stiffness of a rod)."""

    def initial(self, nominal):
        return jnp.zeros((), jnp.result_type(float))

    def value(self, z, nominal):
        return tuple(n * jnp.exp(z) for n in nominal)


@dataclasses.dataclass(frozen=True)
class FreeParameter:
    """One free parameter: a name, where it sits in the model, how it is parametrised.

    **Arguments:**

    - `name`: used in reports.
    - `where`: a function model → array field (as in `eqx.tree_at`), e.g.
      `lambda m: m.bending_torsion_stiffness`, or a tuple of fields for
      [`SharedScale`][].
    - `transform`: [`Positive`][] (default), [`Offset`][], [`Bounded`][] or
      [`RotationOffset`][] or [`SharedScale`][].
    """

    name: str
    where: Callable
    transform: AbstractTransform = Positive()


# --------------------------------------------------------------------------------------
# Experiments
# --------------------------------------------------------------------------------------


class Experiments(eqx.Module):
    """A set of E experiments with up to M measured backbone points each.

    **Fields:** `actuation` (E, n_q); `tip_force`, `tip_moment` (E, 3);
    `arc_length` (E, M) in m; `points` (E, M, 3) measured positions in m (global
    frame); `mask` (E, M) true where a point was measured; `ids` (E,) experiment ids.
    """

    actuation: Float[Array, "E nq"]
    tip_force: Float[Array, "E 3"]
    tip_moment: Float[Array, "E 3"]
    arc_length: Float[Array, "E M"]
    points: Float[Array, "E M 3"]
    mask: Bool[Array, "E M"]
    ids: tuple = eqx.field(static=True, default=())

    @property
    def count(self) -> int:
        return self.actuation.shape[0]

    def loads(self) -> Load:
        """The batch of tip loads, as a [`Load`][] with a leading axis."""
        return jax.vmap(lambda f, m: Load(tip_force=f, tip_moment=m))(
            self.tip_force, self.tip_moment
        )


CSV_COLUMNS = ("experiment", "q", "fx", "fy", "fz", "mx", "my", "mz", "s", "x", "y", "z")


def load_experiments(path: str | Path) -> Experiments:
    """Read measured data from a CSV file.

    Layout: a header row, then one row per measured point with the columns
    `experiment` (an id, any text), `q0 … q{n-1}` (the experiment's actuation, SI:
    rad and m; none for a robot without actuators), `fx fy fz mx my mz` (tip load, N
    and N·m, global frame), `s` (arc length of the point, m), `x y z` (measured
    position, m). Rows of one experiment must agree on actuation and load.

    Raises `ValueError` naming the file, line and column of any malformed entry.
    """
    path = Path(path)
    try:
        handle = path.open(newline="")
    except OSError as e:
        raise ValueError(f"{path}: cannot read ({e.strerror})") from None
    with handle:
        reader = csv.reader(handle)
        try:
            header = [h.strip() for h in next(reader)]
        except StopIteration:
            raise ValueError(f"{path}: empty file") from None
        q_cols = [h for h in header if h.startswith("q")]
        expected = ["experiment", *[f"q{i}" for i in range(len(q_cols))],
                    "fx", "fy", "fz", "mx", "my", "mz", "s", "x", "y", "z"]
        if header != expected:
            raise ValueError(
                f"{path}: line 1: header must be {','.join(expected)}, got {','.join(header)}"
            )
        experiments: dict[str, dict] = {}
        for line, row in enumerate(reader, start=2):
            if not row or all(not c.strip() for c in row):
                continue
            if len(row) != len(header):
                raise ValueError(
                    f"{path}: line {line}: {len(row)} columns, expected {len(header)}"
                )
            values = []
            for name, text in zip(header[1:], row[1:]):
                try:
                    v = float(text)
                except ValueError:
                    raise ValueError(
                        f"{path}: line {line}: {name} = {text!r}: not a number"
                    ) from None
                if not math.isfinite(v):
                    raise ValueError(f"{path}: line {line}: {name} = {text!r}: not finite")
                values.append(v)
            eid = row[0].strip()
            nq = len(q_cols)
            head = tuple(values[: nq + 6])
            s, xyz = values[nq + 6], values[nq + 7 :]
            if s < 0:
                raise ValueError(f"{path}: line {line}: s = {s}: must be non-negative")
            entry = experiments.setdefault(eid, {"head": head, "s": [], "p": []})
            if entry["head"] != head:
                raise ValueError(
                    f"{path}: line {line}: experiment {eid!r} changes its actuation or "
                    "load between rows"
                )
            entry["s"].append(s)
            entry["p"].append(xyz)
    if not experiments:
        raise ValueError(f"{path}: no measured points")
    return _pack(experiments, len(q_cols))


def _pack(experiments, nq) -> Experiments:
    E = len(experiments)
    M = max(len(e["s"]) for e in experiments.values())
    q = np.zeros((E, nq))
    f = np.zeros((E, 3))
    m = np.zeros((E, 3))
    s = np.zeros((E, M))
    p = np.zeros((E, M, 3))
    mask = np.zeros((E, M), bool)
    for i, e in enumerate(experiments.values()):
        head = e["head"]
        q[i], f[i], m[i] = head[:nq], head[nq : nq + 3], head[nq + 3 : nq + 6]
        k = len(e["s"])
        s[i, :k], p[i, :k], mask[i, :k] = e["s"], e["p"], True
    return Experiments(
        actuation=jnp.asarray(q), tip_force=jnp.asarray(f), tip_moment=jnp.asarray(m),
        arc_length=jnp.asarray(s), points=jnp.asarray(p), mask=jnp.asarray(mask),
        ids=tuple(experiments),
    )


def save_experiments(data: Experiments, path: str | Path) -> None:
    """Write experiments in the CSV layout of [`load_experiments`][] (round-trips)."""
    nq = data.actuation.shape[1]
    ids = data.ids or tuple(str(i) for i in range(data.count))
    with Path(path).open("w", newline="") as handle:
        w = csv.writer(handle)
        w.writerow(["experiment", *[f"q{i}" for i in range(nq)],
                    "fx", "fy", "fz", "mx", "my", "mz", "s", "x", "y", "z"])
        q, f, m = (np.asarray(a) for a in (data.actuation, data.tip_force, data.tip_moment))
        s, p, mask = np.asarray(data.arc_length), np.asarray(data.points), np.asarray(data.mask)
        for i in range(data.count):
            for j in np.flatnonzero(mask[i]):
                row = [*q[i], *f[i], *m[i], s[i, j], *p[i, j]]
                w.writerow([ids[i], *(repr(float(v)) for v in row)])


# --------------------------------------------------------------------------------------
# Backbone positions at arbitrary arc lengths
# --------------------------------------------------------------------------------------


def backbone_at(model: AbstractRobotModel, solution, q, load, s_query):
    """Backbone positions at arc lengths `s_query` from a solution, by cubic Hermite
    interpolation between integration nodes with the exact tangents $dp/ds$ from the
    model's vector field (fourth-order accurate, like the integrator).

    Arc lengths beyond the ends are clamped to them.
    """
    K = model.num_segments(load)
    nodes = solution.s.shape[0] // K
    s = solution.s.reshape(K, nodes)
    y = solution.states.reshape(K, nodes, -1)
    breaks = model.breakpoints(q, load)
    from ._core.problem import Segment

    dp = []
    for k in range(K):
        seg = Segment(k, breaks[k], breaks[k + 1])

        def tangent(sk, yk, seg=seg):
            dy = model.vector_field(sk, yk, q, load, seg)
            return jax.jvp(lambda yy: model.pose(yy)[0], (yk,), (dy,))[1]

        dp.append(jax.vmap(tangent)(s[k], y[k]))
    dp = jnp.stack(dp)
    p = jax.vmap(jax.vmap(lambda yy: model.pose(yy)[0]))(y)
    s_query = jnp.clip(s_query, breaks[0], breaks[-1])

    def one(sq):
        # The last segment whose start is <= sq (zero-length segments are skipped).
        k = jnp.clip(jnp.sum(breaks[1:-1] <= sq), 0, K - 1)
        s0, s1 = breaks[k], breaks[k + 1]
        h = jnp.maximum(s1 - s0, 1e-300)
        x = jnp.clip((sq - s0) / h * (nodes - 1), 0.0, nodes - 1 - 1e-12)
        i = jnp.floor(x).astype(int)
        t = x - jnp.floor(x)
        dt = h / (nodes - 1)
        h00, h10 = 2 * t**3 - 3 * t**2 + 1, t**3 - 2 * t**2 + t
        h01, h11 = -2 * t**3 + 3 * t**2, t**3 - t**2
        return (h00 * p[k, i] + h10 * dt * dp[k, i] + h01 * p[k, i + 1]
                + h11 * dt * dp[k, i + 1])

    return jax.vmap(one)(jnp.atleast_1d(s_query))


# --------------------------------------------------------------------------------------
# The fit
# --------------------------------------------------------------------------------------


def _robust(kind, delta):
    if kind == "euclidean":
        return lambda d2: jnp.sqrt(d2 + 1e-30)
    if kind == "squared":
        return lambda d2: d2
    if kind == "huber":
        return lambda d2: jnp.where(
            d2 <= delta**2, 0.5 * d2 / delta, jnp.sqrt(d2 + 1e-30) - 0.5 * delta
        )
    raise ValueError(f"loss must be 'euclidean', 'squared' or 'huber', got {kind!r}")


class CalibrationResult(eqx.Module):
    """What [`fit`][] found.

    **Fields:** `model` (with the fitted values), `values` (name → fitted value),
    `nominal` (name → starting value), `loss_history` (per step), `errors_before`,
    `errors_after` (E,): each experiment's mean point error (m) with the starting and
    fitted parameters; `converged_before`, `converged_after` (E,); `failed_steps`:
    how many steps had some experiment's solve fail; `insensitive`: names of free
    parameters the data does not depend on (their gradient was zero; left unchanged);
    `solves`: BVP solves done; `wall_time` (s); `variables`: the optimisation variables
    at the end (one array per free parameter, as [`make_loss`][] takes them).
    """

    model: AbstractRobotModel
    values: dict
    nominal: dict
    loss_history: np.ndarray
    errors_before: np.ndarray
    errors_after: np.ndarray
    converged_before: np.ndarray
    converged_after: np.ndarray
    failed_steps: int
    insensitive: tuple
    solves: int
    wall_time: float
    variables: list


def _numpy(x):
    return tuple(np.asarray(v) for v in x) if isinstance(x, tuple) else np.asarray(x)


def _flat(x):
    return list(x) if isinstance(x, tuple) else [x]


def _apply(model, free, z, nominals):
    values = []
    for p, zi, n in zip(free, z, nominals):
        values.extend(_flat(p.transform.value(zi, n)))
    return eqx.tree_at(
        lambda m: [node for p in free for node in _flat(p.where(m))], model, values
    )


def make_loss(model, free, data, *, loss="euclidean", huber_delta=1e-3,
              integrator=DEFAULT_INTEGRATOR, newton=DEFAULT_NEWTON):
    """The calibration objective as a function `(z, guesses) → (loss, aux)` of the
    optimisation variables `z` (one array per free parameter) and warm-start guesses
    (E, unknowns). `aux` has per-experiment errors (m), `converged` and the new
    `unknowns`. Experiments whose solve fails contribute nothing to the loss and are
    reported in `converged`."""
    nominals = [p.where(model) for p in free]
    rho = _robust(loss, huber_delta)
    loads = data.loads()
    # The experiments are solved as one vectorised batch.
    integrator = batched_integrator(resolve_integrator(model, integrator))

    def objective(z, guesses):
        m = _apply(model, free, z, nominals)

        def one(q, load, guess, s, pts, mask):
            sol = solve(m, q, load, guess=guess, integrator=integrator, newton=newton)
            pred = backbone_at(m, sol, q, load, s)
            d2 = jnp.sum((pred - pts) ** 2, axis=-1)
            ok = sol.converged
            d2 = jnp.where(ok & mask, d2, 0.0)
            cost = jnp.sum(jnp.where(mask, rho(d2), 0.0))
            err = jnp.sum(jnp.where(mask, jnp.sqrt(d2 + 1e-30), 0.0)) / jnp.maximum(
                jnp.sum(mask), 1).astype(d2.dtype)
            return jnp.where(ok, cost, 0.0), jnp.where(ok, err, jnp.nan), ok, sol.unknowns

        cost, err, ok, unknowns = jax.vmap(one)(
            data.actuation, loads, guesses, data.arc_length, data.points, data.mask)
        total = jnp.sum(cost) / data.count
        return total, {"errors": err, "converged": ok, "unknowns": unknowns}

    return objective, nominals


def fit(
    model: AbstractRobotModel,
    data: Experiments,
    free: Sequence[FreeParameter],
    *,
    loss: str = "euclidean",
    optimizer: optax.GradientTransformation | None = None,
    steps: int = 200,
    tol: float = 0.0,
    huber_delta: float = 1e-3,
    integrator: AbstractIntegrator = DEFAULT_INTEGRATOR,
    newton: Newton = DEFAULT_NEWTON,
    callback: Callable | None = None,
) -> CalibrationResult:
    """Fit the free parameters of `model` to measured data.

    **Arguments:**

    - `model`: the robot with nominal parameter values (the starting point).
    - `data`: [`Experiments`][] (e.g. from [`load_experiments`][]).
    - `free`: the [`FreeParameter`][]s.
    - `loss`: `"euclidean"` (the sum of point distances, as in the dissertation),
      `"squared"`, or `"huber"` (robust, quadratic below `huber_delta` metres).
    - `optimizer`: any optax transformation; default `optax.adam(0.02)` on the
      unconstrained variables (log-scale for [`Positive`][] parameters).
      `optax.lbfgs()` (with its line search) converges in far fewer steps on smooth
      losses such as `"squared"`.
    - `steps`: optimiser steps; `tol`: stop early when the loss changes by less.
    - `callback(step, loss)`: called after each step (progress reports).

    **Returns:** a [`CalibrationResult`][].
    """
    if data.actuation.shape[1] != model.num_actuators:
        raise ValueError(
            f"the experiments have {data.actuation.shape[1]} actuation columns, the "
            f"model has {model.num_actuators} actuators"
        )
    if not free:
        raise ValueError("no free parameters given")
    optimizer = _default_optimizer() if optimizer is None else optimizer
    nominals = [p.where(model) for p in free]
    settings = dict(loss=loss, huber_delta=huber_delta, integrator=integrator, newton=newton)

    def value_and_grad(z, guesses):
        return _value_and_grad(model, free, data, z, guesses, **settings)

    def update(z, opt_state, grads, value, guesses):
        return _optimizer_update(model, free, data, optimizer, z, opt_state, grads, value,
                                 guesses, **settings)

    z = [p.transform.initial(n) for p, n in zip(free, nominals)]
    opt_state = optimizer.init(z)

    start = time.perf_counter()
    guesses = jax.vmap(model.initial_guess)(data.actuation, data.loads())
    (loss0, aux0), grads0 = value_and_grad(z, guesses)
    insensitive = tuple(
        p.name for p, g in zip(free, grads0) if float(jnp.max(jnp.abs(g))) == 0.0
    )
    history, failed_steps = [float(loss0)], int(not bool(jnp.all(aux0["converged"])))
    guesses = jnp.where(aux0["converged"][:, None], aux0["unknowns"], guesses)
    grads, value = grads0, loss0
    for step in range(steps):
        z, opt_state = update(z, opt_state, grads, value, guesses)
        (value, aux), grads = value_and_grad(z, guesses)
        ok = aux["converged"]
        failed_steps += int(not bool(jnp.all(ok)))
        guesses = jnp.where(ok[:, None], aux["unknowns"], guesses)
        history.append(float(value))
        if callback is not None:
            callback(step, float(value))
        if tol > 0 and abs(history[-1] - history[-2]) < tol:
            break
    (value, aux_final), _ = value_and_grad(z, guesses)
    wall = time.perf_counter() - start
    fitted = _apply(model, free, z, nominals)
    return CalibrationResult(
        model=fitted,
        values={p.name: _numpy(p.where(fitted)) for p in free},
        nominal={p.name: _numpy(n) for p, n in zip(free, nominals)},
        loss_history=np.asarray(history),
        errors_before=np.asarray(aux0["errors"]),
        errors_after=np.asarray(aux_final["errors"]),
        converged_before=np.asarray(aux0["converged"]),
        converged_after=np.asarray(aux_final["converged"]),
        failed_steps=failed_steps,
        insensitive=insensitive,
        solves=(len(history) + 1) * data.count,
        wall_time=wall,
        variables=list(z),
    )


@functools.cache
def _default_optimizer() -> optax.GradientTransformation:
    # One instance, so that every `fit` with the default shares its compiled steps.
    return optax.adam(0.02)


# `fit`'s two steps, compiled once per model structure, free parameters, data shape,
# optimiser and settings (closures built inside `fit` were compiled again on every
# call).
@eqx.filter_jit
@eqx.debug.assert_max_traces(max_traces=None)  # counted: tests check what compiles
def _value_and_grad(model, free, data, z, guesses, *, loss, huber_delta, integrator,
                    newton):
    objective, _ = make_loss(model, free, data, loss=loss, huber_delta=huber_delta,
                             integrator=integrator, newton=newton)
    return jax.value_and_grad(objective, has_aux=True)(z, guesses)


@eqx.filter_jit
@eqx.debug.assert_max_traces(max_traces=None)
def _optimizer_update(model, free, data, optimizer, z, opt_state, grads, value, guesses, *,
                      loss, huber_delta, integrator, newton):
    objective, _ = make_loss(model, free, data, loss=loss, huber_delta=huber_delta,
                             integrator=integrator, newton=newton)
    # Extra arguments serve line-search optimisers (optax.lbfgs); others ignore them.
    # Optimisers are third-party code written for JAX's standard dtype promotion (optax's
    # bias correction raises a Python float to its int32 step count), so they run under
    # it even where the caller asked for strict promotion.
    with jax.numpy_dtype_promotion("standard"):
        updates, opt_state = optimizer.update(
            grads, opt_state, z, value=value, grad=grads,
            value_fn=lambda zz: objective(zz, guesses)[0],
        )
    return optax.apply_updates(z, updates), opt_state


def predict_experiments(model, data: Experiments, *, integrator=DEFAULT_INTEGRATOR,
                        newton=DEFAULT_NEWTON):
    """Model predictions at the measured arc lengths of every experiment:
    returns (points (E, M, 3), converged (E,))."""
    return _predict(model, data, integrator=batched_integrator(
        resolve_integrator(model, integrator)), newton=newton)


@eqx.filter_jit
def _predict(model, data, *, integrator, newton):
    def one(q, load, s):
        sol = solve(model, q, load, integrator=integrator, newton=newton)
        return backbone_at(model, sol, q, load, s), sol.converged

    return jax.vmap(one)(data.actuation, data.loads(), data.arc_length)


def synthetic_experiments(model, actuation, tip_force, arc_lengths, *, noise=0.0,
                          seed=0, tip_moment=None, ids=None) -> Experiments:
    """Experiments generated by `model` itself (for tests and reproductions): solve
    every (actuation, tip force), sample the backbone at `arc_lengths` (E, M) and add
    isotropic Gaussian noise of standard deviation `noise` (m)."""
    actuation = jnp.atleast_2d(jnp.asarray(actuation, float))
    E = actuation.shape[0]
    tip_force = jnp.asarray(tip_force, float).reshape(E, 3)
    tip_moment = jnp.zeros((E, 3)) if tip_moment is None else jnp.asarray(tip_moment)
    s = jnp.asarray(arc_lengths, float).reshape(E, -1)
    data = Experiments(actuation=actuation, tip_force=tip_force, tip_moment=tip_moment,
                       arc_length=s, points=jnp.zeros(s.shape + (3,)),
                       mask=jnp.ones(s.shape, bool),
                       ids=tuple(ids) if ids is not None else tuple(str(i) for i in range(E)))
    points, ok = predict_experiments(model, data)
    if not bool(jnp.all(ok)):
        bad = [data.ids[i] for i in np.flatnonzero(~np.asarray(ok))]
        raise ValueError(f"the model did not converge for experiments {bad}")
    rng = np.random.default_rng(seed)
    points = points + noise * jnp.asarray(rng.normal(size=points.shape))
    return eqx.tree_at(lambda d: d.points, data, points)


def _residual_function(model, free, data, unravel, integrator, newton):
    """The least-squares residuals as a function `(z, guesses) → (r, errors, converged,
    unknowns)` of the flat optimisation variables (`unravel` makes them one array per
    free parameter): every experiment's point errors (E, 3M) in m, over √E, zero where
    a point is missing or its experiment's solve failed."""
    nominals = [p.where(model) for p in free]
    loads = data.loads()

    def residuals(zf, guesses):
        m = _apply(model, free, unravel(zf), nominals)

        def one(q, load, guess, s, pts, mask):
            sol = solve(m, q, load, guess=guess, integrator=integrator, newton=newton)
            pred = backbone_at(m, sol, q, load, s)
            ok = sol.converged
            r = jnp.where((ok & mask)[:, None], pred - pts, 0.0)
            err = jnp.sum(jnp.where(mask, jnp.linalg.norm(r, axis=-1), 0.0)) / jnp.maximum(
                jnp.sum(mask), 1).astype(r.dtype)
            return r.reshape(-1), jnp.where(ok, err, jnp.nan), ok, sol.unknowns

        r, err, ok, unknowns = jax.vmap(one)(
            data.actuation, loads, guesses, data.arc_length, data.points, data.mask)
        return r / jnp.sqrt(data.count), err, ok, unknowns

    return residuals


class _CountingTrustRegion(optx.AbstractSearch):
    """optimistix's trust-region update of the Levenberg–Marquardt damping, which also
    counts the trial points whose loss is not finite (some solve failed there; the
    comparison with the last accepted loss then rejects the step)."""

    inner: optx.ClassicalTrustRegion = optx.ClassicalTrustRegion()

    def init(self, y, f_info_struct):
        return self.inner.init(y, f_info_struct), jnp.array(0)

    def step(self, first_step, y, y_eval, f_info, f_eval_info, state):
        inner, failed = state
        step_size, accept, result, inner = self.inner.step(
            first_step, y, y_eval, f_info, f_eval_info, inner)
        failed = failed + (~jnp.isfinite(f_eval_info.as_min())).astype(failed.dtype)
        return step_size, accept, result, (inner, failed)


@eqx.filter_jit
def _levenberg_marquardt(model, data, free, z0, guesses, include, guard, scale, max_steps,
                         tol, min_step_size, *, steps, integrator, newton, jacobian="matrix"):
    """Up to `max_steps` steps of `optimistix.LevenbergMarquardt` in the variables
    w = scale · z, from z0. Each step solves every experiment once, warm-started from
    the last accepted point's solutions. Only the experiments in `include` enter the
    residual; one in `guard` whose solve fails makes the residual NaN, so that the step
    is rejected (the others' residuals alone would look better than they are).
    Parameters with a zero scale keep z0.

    `jacobian="linearize"` leaves the linearisation of the residuals to optimistix
    (`jax.linearize`; for benchmarks/calibration.py), the default hands it the Jacobian
    as a matrix.

    Returns (z, guesses, steps taken, loss history per accepted step (NaN-padded),
    failed trial steps, (errors, converged) at the last accepted point, the Jacobian
    dr/dz there)."""
    z0f, unravel = ravel_pytree(z0)
    residuals = _residual_function(model, free, data, unravel, integrator, newton)
    sensitive = scale > 0
    safe_scale = jnp.where(sensitive, scale, 1.0)

    def base(w, guesses):
        zf = jnp.where(sensitive, w / safe_scale, z0f)
        r, err, ok, unknowns = residuals(zf, guesses)
        r = jnp.where(include.reshape(-1, 1), r, 0.0).reshape(-1)
        r = jnp.where(jnp.any(guard & ~ok), jnp.nan, r)
        return r, err, ok.astype(r.dtype), unknowns

    # The Jacobian as a matrix, by one batched forward-mode pass (implicit
    # differentiation through every solve), behind the linear map that optimistix
    # takes from `jax.linearize`. With optimistix's own linearisation of the solves
    # (its linear solve and trust-region test then re-run the linearised solves) the
    # fit compiled in 63 s instead of 37 s and ran in 0.51 s instead of 0.24 s (the
    # 40-experiment concentric-tube problem of benchmarks/calibration.py, 2 CPU cores;
    # 31 s instead of 14 s to compile the test-suite rod).
    @jax.custom_jvp
    def linearised(w, guesses):
        return base(w, guesses)

    @linearised.defjvp
    def _(primals, tangents):
        w, guesses = primals

        def push(t):
            out, t_out = jax.jvp(lambda v: base(v, guesses), (w,), (t,))
            return out, t_out[0]

        out, jac_t = jax.vmap(push, out_axes=(None, 0))(jnp.eye(w.shape[0], dtype=w.dtype))
        return out, (tangents[0] @ jac_t, *(jnp.zeros_like(o) for o in out[1:]))

    def fn(w, guesses):
        r, err, ok, unknowns = (linearised if jacobian == "matrix" else base)(w, guesses)
        return r, (err, ok > 0.5, unknowns)

    # The loss decides termination (`tol`), so optimistix's own test is off.
    solver = optx.LevenbergMarquardt(rtol=0.0, atol=0.0)
    solver = eqx.tree_at(lambda s: s.search, solver, _CountingTrustRegion())
    options, tags = {}, frozenset()
    w0 = z0f * safe_scale
    f_struct, aux_struct = jax.eval_shape(fn, w0, guesses)
    state = solver.init(fn, w0, guesses, options, f_struct, aux_struct, tags)
    dynamic, static = eqx.partition(state, eqx.is_array)
    history = jnp.full(steps + 1, jnp.nan, w0.dtype)  # z0, then accepted steps

    def cond(carry):
        _, _, _, k, _, done = carry
        return (k < max_steps) & ~done

    def body(carry):
        w, dynamic, guesses, k, history, _ = carry
        state = eqx.combine(static, dynamic)
        w, state, _ = solver.step(fn, w, guesses, options, state, tags)
        _, ok, unknowns = state.aux
        guesses = jnp.where(ok[:, None], unknowns, guesses)
        cost = jnp.sum(state.f_info.residual**2)
        n = state.num_accepted_steps
        previous = history[jnp.maximum(n - 2, 0)]
        history = history.at[n - 1].set(cost)
        accepted = state.num_steps_since_acceptance == 0
        done = ((accepted & (n > 1) & (previous - cost <= tol * cost)) | (cost == 0)
                | (state.search_state[0].step_size < min_step_size)
                | (state.result != optx.RESULTS.successful))
        return w, eqx.partition(state, eqx.is_array)[0], guesses, k + 1, history, done

    carry = (w0, dynamic, guesses, jnp.array(0), history, jnp.array(False))
    w, dynamic, guesses, k, history, _ = jax.lax.while_loop(cond, body, carry)
    state = eqx.combine(static, dynamic)
    jac = jax.vmap(state.f_info.jac.mv, out_axes=1)(jnp.eye(w.shape[0], dtype=w.dtype))
    zf = jnp.where(sensitive, w / safe_scale, z0f)
    err, ok, _ = state.aux
    return (unravel(zf), guesses, k, history, state.search_state[1], (err, ok),
            jac * safe_scale[None, :])


def fit_least_squares(
    model: AbstractRobotModel,
    data: Experiments,
    free: Sequence[FreeParameter],
    *,
    steps: int = 50,
    tol: float = 1e-8,
    damping: float = 1e-3,
    integrator: AbstractIntegrator = DEFAULT_INTEGRATOR,
    newton: Newton = DEFAULT_NEWTON,
) -> CalibrationResult:
    """Fit by Levenberg–Marquardt on the squared point errors, with
    `optimistix.LevenbergMarquardt`: the residual Jacobian (points × parameters)
    comes by forward-mode implicit differentiation through every experiment's
    solution, so a handful of steps reach the noise floor. Same arguments and result
    as [`fit`][] (whose loss history here is the squared-error sum over E, one entry
    per accepted step).

    **Arguments** besides those of [`fit`][]:

    - `steps`: at most this many steps (each solves every experiment once and
      differentiates the solutions; a rejected step counts too).
    - `tol`: stop when an accepted step improves the loss by less than `tol` relative.
    - `damping`: the starting Levenberg–Marquardt damping, relative to Marquardt's
      scaling $\\operatorname{diag}(J^\\top J)$ at the starting values (the variables are
      scaled once by the column norms of that Jacobian, so that optimistix's damping
      $\\lambda I$ is this scaling). optimistix's trust-region update adapts it from
      there (÷3.5 after a step that did as well as its linear model predicted, ×4
      after a rejected one); the fit also stops when the damping exceeds $10^{12}$.

    A trial step at which a solve fails is rejected (counted in `failed_steps`), never
    taken with that experiment missing from the loss. Experiments whose solve fails at
    the starting values are left out of the fit (see `converged_before`). Parameters
    the data does not depend on at the start (zero Jacobian columns) keep their values
    and are named in `insensitive`. `solves` counts the batches of E solves: two at
    the start (unscaled, then scaled variables) and one per step. The programs are
    compiled once per model structure, free parameters and data shape, so repeated
    fits with the same `free` list reuse them.
    """
    return _fit_least_squares(model, data, free, steps=steps, tol=tol, damping=damping,
                              integrator=integrator, newton=newton)


def _fit_least_squares(model, data, free, *, steps, tol, damping, integrator, newton,
                       jacobian="matrix", guard=True):
    """[`fit_least_squares`][], with the variants that benchmarks/calibration.py
    compares: `jacobian="linearize"` (see `_levenberg_marquardt`) and `guard=False`
    (a failed solve leaves its experiment out of the trial's loss instead of rejecting
    the step)."""
    if data.actuation.shape[1] != model.num_actuators:
        raise ValueError(
            f"the experiments have {data.actuation.shape[1]} actuation columns, the "
            f"model has {model.num_actuators} actuators"
        )
    if not free:
        raise ValueError("no free parameters given")
    free = tuple(free)
    nominals = [p.where(model) for p in free]
    z0 = [p.transform.initial(n) for p, n in zip(free, nominals)]
    integrator = batched_integrator(resolve_integrator(model, integrator))
    run = functools.partial(_levenberg_marquardt, steps=steps, integrator=integrator,
                            newton=newton, jacobian=jacobian)
    tol = jnp.asarray(tol, float)
    start = time.perf_counter()
    guesses = jax.vmap(model.initial_guess)(data.actuation, data.loads())
    n = sum(int(np.size(zi)) for zi in z0)
    every = jnp.ones(data.count, bool)
    # One step at the start (always accepted): the solutions there, which experiments
    # converge, and the Jacobian for the scaling. The fit proper then starts with the
    # same point again in the scaled variables (its first step) and takes up to
    # `steps` more.
    _, guesses, _, _, _, (err0, ok0), jac0 = run(
        model, data, free, z0, guesses, every, ~every, jnp.ones(n), jnp.asarray(1), tol,
        jnp.asarray(0.0))
    columns = jnp.sqrt(jnp.sum(jac0**2, axis=0))
    _, unravel = ravel_pytree(z0)
    insensitive = tuple(p.name for p, c in zip(free, unravel(columns))
                        if float(jnp.max(c)) == 0.0)
    z, guesses, taken, history, failed, (err1, ok1), _ = run(
        model, data, free, z0, guesses, ok0, ok0 if guard else ~every,
        math.sqrt(damping) * columns, jnp.asarray(steps + 1), tol,
        jnp.asarray(damping * 1e-12))
    history = np.asarray(history)
    jax.block_until_ready(z)
    wall = time.perf_counter() - start
    fitted = _apply(model, free, z, nominals)
    return CalibrationResult(
        model=fitted,
        values={p.name: _numpy(p.where(fitted)) for p in free},
        nominal={p.name: _numpy(n) for p, n in zip(free, nominals)},
        loss_history=history[np.isfinite(history)],
        errors_before=np.asarray(err0),
        errors_after=np.asarray(err1),
        converged_before=np.asarray(ok0),
        converged_after=np.asarray(ok1),
        failed_steps=int(not bool(jnp.all(ok0))) + int(failed),
        insensitive=insensitive,
        solves=(1 + int(taken)) * data.count,
        wall_time=wall,
        variables=list(z),
    )


class NelderMeadResult(eqx.Module):
    """What [`fit_nelder_mead`][] found.

    **Fields:** `model` (with the fitted values), `values` (name → fitted value),
    `loss` (the lowest loss seen), `evaluations` (loss evaluations), `solves` (BVP
    solves), `wall_time` (s), `reached_target` (whether it stopped at `target`),
    `history` (the loss of every evaluation; infinite where a solve failed).

    `result["loss"]` reads a field too (this result was a dict before).
    """

    model: AbstractRobotModel
    values: dict
    loss: float
    evaluations: int
    solves: int
    wall_time: float
    reached_target: bool
    history: np.ndarray

    def __getitem__(self, name: str):
        if name not in {f.name for f in dataclasses.fields(self)}:
            raise KeyError(name)
        return getattr(self, name)


def fit_nelder_mead(
    model: AbstractRobotModel,
    data: Experiments,
    free: Sequence[FreeParameter],
    *,
    loss: str = "euclidean",
    target: float | None = None,
    max_evaluations: int = 4000,
    integrator: AbstractIntegrator = DEFAULT_INTEGRATOR,
    newton: Newton = DEFAULT_NEWTON,
) -> NelderMeadResult:
    """The derivative-free route of the dissertation (Nelder–Mead, as MATLAB's
    `fminsearch`), from the same start and on the same loss as [`fit`][], for
    comparison. Needs SciPy (`pip install scipy`; it comes with the `test` extra).

    Stops at `target` (a loss value, e.g. the one the gradient fit reached) or after
    `max_evaluations`. **Returns:** a [`NelderMeadResult`][].
    """
    try:
        from scipy.optimize import minimize
    except ModuleNotFoundError:  # pragma: no cover - depends on the environment
        raise ModuleNotFoundError("fit_nelder_mead needs SciPy: pip install scipy") from None
    from jax.flatten_util import ravel_pytree

    objective, nominals = make_loss(model, free, data, loss=loss, integrator=integrator,
                                    newton=newton)
    z0, unravel = ravel_pytree([p.transform.initial(n) for p, n in zip(free, nominals)])
    state = {"guesses": jax.vmap(model.initial_guess)(data.actuation, data.loads())}
    evaluate = jax.jit(lambda zf, g: objective(unravel(zf), g))
    history: list[float] = []

    class _Reached(Exception):
        pass

    def f(zf):
        value, aux = evaluate(jnp.asarray(zf), state["guesses"])
        ok = aux["converged"]
        state["guesses"] = jnp.where(ok[:, None], aux["unknowns"], state["guesses"])
        value = float(value) if bool(jnp.all(ok)) else float("inf")
        history.append(value)
        if target is not None and value <= target:
            state["best"] = np.asarray(zf)
            raise _Reached
        return value

    start = time.perf_counter()
    reached = False
    try:
        res = minimize(f, np.asarray(z0), method="Nelder-Mead",
                       options={"maxfev": max_evaluations, "xatol": 1e-10, "fatol": 1e-14,
                                "adaptive": True})
        best = res.x
    except _Reached:
        best, reached = state["best"], True
    wall = time.perf_counter() - start
    fitted = _apply(model, free, unravel(jnp.asarray(best)), nominals)
    return NelderMeadResult(
        model=fitted,
        values={p.name: _numpy(p.where(fitted)) for p in free},
        loss=min(history),
        evaluations=len(history),
        solves=len(history) * data.count,
        wall_time=wall,
        reached_target=reached,
        history=np.asarray(history),
    )


__all__ = [
    "AbstractTransform",
    "backbone_at",
    "Bounded",
    "CalibrationResult",
    "CSV_COLUMNS",
    "Experiments",
    "fit",
    "fit_least_squares",
    "fit_nelder_mead",
    "FreeParameter",
    "load_experiments",
    "make_loss",
    "NelderMeadResult",
    "Offset",
    "Positive",
    "predict_experiments",
    "RotationOffset",
    "save_experiments",
    "SharedScale",
    "synthetic_experiments",
]
