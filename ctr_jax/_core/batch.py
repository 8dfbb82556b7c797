"""Batched solves that do each sample's work, not the worst sample's.

Under `jax.vmap` a `while_loop` runs until its slowest element is done: a batch of
random cold solves, most of which converge in five Newton iterations, pays for the one
that needs a hundred and fifty. [`solve_batch`][] instead runs Newton in short passes of
a fixed number of iterations over the batch. Between passes the host looks at which
samples have converged, takes them out, and packs the rest into the smallest of a few
bucket sizes (a few compiled shapes, not one per count). What Newton cannot solve from
the guess is warm-started from the nearest converged sample in actuation space, and
only what is left after that goes through the full solver with continuation
([`ctr_jax.solve`][], vmapped, in small buckets).

Every iteration of a pass costs the same for every sample: one forward-mode pass that
gives the residual and its Jacobian at the trial point. A trial that does not lower the
residual enough is not kept, and the next iteration tries half the step (a line search
spread over iterations), so no sample pays for another's backtracks.
"""

import dataclasses
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, PartitionSpec
from jaxtyping import Array, Bool, Float, Int

from .._load import Load
from .integrate import (
    AbstractIntegrator,
    batched_integrator,
    integrate_batch,
    resolve_integrator,
)
from .problem import AbstractRobotModel
from .shooting import Newton, Result, _norm
from .solve import DEFAULT_INTEGRATOR, DEFAULT_NEWTON

_BATCH = "batch"


class BatchSolution(eqx.Module):
    """The solutions of a batch, as NumPy arrays in the order of the actuations.

    **Fields:**

    - `tip_position` (N, 3), `tip_rotation` (N, 3, 3): the distal pose, NaN where the
      sample did not converge.
    - `unknowns` (N, n_u): $y_u(0)$ (the last iterate where not converged; use it to
      warm-start).
    - `converged` (N,), `residual_norm` (N,, scaled, dimensionless; the residual at the
      returned unknowns, evaluated there), `iterations` (N,): Newton iterations in all
      phases (each one residual and Jacobian evaluation).
    - `last_iterate_tip_position` (N, 3): the tip of the last iterate (the tip where
      converged; where not, only a place to mark the failure at).
    - `phase` (N,): how the sample was solved: 0 Newton from the guess, 1 Newton from
      the nearest converged neighbour, 2 the full solver with continuation, −1 not
      converged.
    - `result` (N,): how each sample ended, as the integer values of
      [`ctr_jax.Result`][] (`successful` 0, `stalled` 1, `max_steps_reached` 2,
      `continuation_exhausted` 3); `messages()` gives them in words.
    """

    tip_position: np.ndarray
    tip_rotation: np.ndarray
    unknowns: np.ndarray
    converged: np.ndarray
    residual_norm: np.ndarray
    iterations: np.ndarray
    last_iterate_tip_position: np.ndarray
    phase: np.ndarray
    result: np.ndarray

    @property
    def num_samples(self) -> int:
        return int(self.converged.shape[0])

    def messages(self) -> list[str]:
        """Why each sample ended, in words (`""` where it converged)."""
        return [Result._index_to_message[int(k)] for k in self.result]


class _Iterate(eqx.Module):
    """Per-sample Newton state carried between iterations and passes."""

    x: Float[Array, " u"]  # best point so far
    r: Float[Array, " u"]  # its scaled residual
    nrm: Float[Array, ""]  # the residual's max-norm
    y: Float[Array, " state"]  # its distal state
    H: Float[Array, "u u"]  # approximate inverse Jacobian at x
    direction: Float[Array, " u"]  # -H r
    lam: Float[Array, ""]  # step length of the next trial
    evaluated: Bool[Array, ""]  # x has been evaluated (r, nrm, y are valid)
    iterations: Int[Array, ""]  # evaluations after the one at the guess
    converged: Bool[Array, ""]
    stuck: Bool[Array, ""]  # this pass's line search ran out of halvings


def _start(guess, num_states):
    dtype = guess.dtype
    nu = guess.shape[0]
    return _Iterate(
        x=guess,
        r=jnp.full((nu,), jnp.inf, dtype),
        nrm=jnp.asarray(jnp.inf, dtype),
        y=jnp.full((num_states,), jnp.nan, dtype),
        H=jnp.zeros((nu, nu), dtype),
        direction=jnp.zeros_like(guess),
        lam=jnp.ones((), dtype),
        evaluated=jnp.asarray(False),
        iterations=jnp.asarray(0, jnp.int32),
        converged=jnp.asarray(False),
        stuck=jnp.asarray(False),
    )


def _finite_or_zero(a):
    return jnp.where(jnp.all(jnp.isfinite(a)), a, 0.0)


def _pass(model, integrator, q, load, it: _Iterate, iterations, tol, max_backtracks):
    """One pass over a batch (every argument with a leading batch axis): the residual
    and its Jacobian at every sample's best point (one forward-mode batched
    integration, a tangent per unknown), then `iterations - 1` trials that each cost
    one plain batched integration, with Broyden's ("good") update of the inverse
    Jacobian after every accepted trial and a halving of the step after every rejected
    one. The integrations run batch-last where the model allows
    (`integrate_batch`); the Newton bookkeeping is per sample."""
    scale = jax.vmap(model.residual_scale)(q, load)
    nu = model.num_unknowns

    def fn(U):
        y_end = integrate_batch(model, integrator, U, q, load)
        r = jax.vmap(model.residual)(y_end, q, load) / scale
        return r, y_end

    # d(r, y)/du_j for every sample at once: the samples are independent, so one
    # tangent e_j per sample gives column j of every sample's Jacobian.
    basis = jnp.broadcast_to(jnp.eye(nu, dtype=it.x.dtype)[:, None, :], (nu, *it.x.shape))
    (r, y), (dr, _) = jax.vmap(
        lambda t: jax.jvp(fn, (it.x,), (t,)), out_axes=((None, None), 0)
    )(basis)
    J = jnp.moveaxis(dr, 0, -1)  # (batch, residuals, unknowns)
    fresh = jax.vmap(lambda i, Ji, ri, yi: _fresh(i, Ji, ri, yi, tol))(it, J, r, y)

    def trial(_, st):
        x_t = st.x + st.lam[:, None] * st.direction
        r_t, y_t = fn(x_t)
        return jax.vmap(lambda si, xi, ri, yi: _trial_update(si, xi, ri, yi, tol,
                                                             max_backtracks))(st, x_t, r_t, y_t)

    out = jax.lax.fori_loop(1, iterations, trial, fresh)
    # A sample that had converged before this pass is left as it was.
    return jax.vmap(lambda c, a, b: jax.tree.map(lambda u, v: jnp.where(c, u, v), a, b))(
        it.converged, it, out
    )


def _fresh(it, J, r, y, tol):
    """A sample's iterate after a Jacobian evaluation at its best point."""
    H = _finite_or_zero(jnp.linalg.inv(J))
    nrm = _norm(r)
    return _Iterate(
        x=it.x,
        r=r,
        nrm=nrm,
        y=y,
        H=H,
        direction=-H @ r,
        lam=jnp.ones_like(it.lam),
        evaluated=jnp.asarray(True),
        iterations=it.iterations + jnp.where(it.evaluated, 1, 0),
        converged=nrm <= tol,
        stuck=~jnp.isfinite(nrm),
    )


def _trial_update(st, x_t, r_t, y_t, tol, max_backtracks):
    """A sample's iterate after its trial point `x_t` was evaluated."""
    n_t = _norm(r_t)
    lam_next = 0.5 * st.lam
    out_of_halvings = lam_next < 0.5**max_backtracks
    accept = (n_t <= (1.0 - 1e-4 * st.lam) * st.nrm) | (out_of_halvings & (n_t < st.nrm))
    # Broyden: H += (s - H dr) s^T H / (s^T H dr).
    s_ = x_t - st.x
    dr = r_t - st.r
    Hdr = st.H @ dr
    denom = s_ @ Hdr
    ok = jnp.abs(denom) > 1e-300
    H_new = st.H + jnp.outer(s_ - Hdr, s_ @ st.H) / jnp.where(ok, denom, 1.0)
    H_new = jnp.where(ok & jnp.all(jnp.isfinite(H_new)), H_new, st.H)
    new = _Iterate(
        x=jnp.where(accept, x_t, st.x),
        r=jnp.where(accept, r_t, st.r),
        nrm=jnp.where(accept, n_t, st.nrm),
        y=jnp.where(accept, y_t, st.y),
        H=jnp.where(accept, H_new, st.H),
        direction=jnp.where(accept, _finite_or_zero(-H_new @ r_t), st.direction),
        lam=jnp.where(accept, 1.0, lam_next),
        evaluated=st.evaluated,
        iterations=st.iterations + 1,
        converged=accept & (n_t <= tol),
        stuck=(~accept) & out_of_halvings,
    )
    finished = st.converged | st.stuck
    return jax.tree.map(lambda a, b: jnp.where(finished, a, b), st, new)


@eqx.filter_jit
@eqx.debug.assert_max_traces(max_traces=None)  # counted: tests check the compiled shapes
def _newton_pass(model, integrator, q, load, its, *, iterations, tol, max_backtracks, mesh):
    """One pass over every sample of a bucket (sharded over `mesh` along the batch
    axis)."""
    params, static = eqx.partition((model, integrator), eqx.is_array)

    def local(params, q, load, its):
        m, integ = eqx.combine(params, static)
        return _pass(m, integ, q, load, its, iterations, tol, max_backtracks)

    spec = PartitionSpec(_BATCH)
    return jax.shard_map(
        local,
        mesh=mesh,
        in_specs=(PartitionSpec(), spec, spec, spec),
        out_specs=spec,
        check_vma=False,
    )(params, q, load, its)


@eqx.filter_jit
def _homotopy(model, q, load, fraction, path):
    """The homotopy problems of every sample (fraction per sample, path static)."""
    return jax.vmap(lambda qi, li, f: model.homotopy(qi, li, f, path))(q, load, fraction)


@eqx.filter_jit
def _starts(guesses, num_states):
    return jax.vmap(lambda g: _start(g, num_states))(guesses)


@eqx.filter_jit
def _guesses(model, q, load):
    return jax.vmap(model.initial_guess)(q, load)


@eqx.filter_jit
def _poses(model, y):
    return jax.vmap(model.pose)(y)


def _mesh(devices) -> Mesh:
    if devices is None:
        devices = jax.local_devices()
    elif isinstance(devices, (int, np.integer)) and not isinstance(devices, bool):
        available = jax.local_devices()
        if not 1 <= devices <= len(available):
            raise ValueError(
                f"devices = {devices}: between 1 and {len(available)} devices are available"
            )
        devices = available[:devices]
    devices = list(devices)
    if not devices:
        raise ValueError("devices: no devices given")
    return Mesh(np.array(devices), (_BATCH,))


def _bucket_sizes(largest, smallest, num_devices):
    """`largest`, `largest / 4`, … down to `smallest` (rounded up to multiples of the
    device count): few shapes, since every one is compiled."""
    sizes, b = [], largest
    while b >= smallest:
        sizes.append(num_devices * math.ceil(b / num_devices))
        b //= 4
    return sorted(set(sizes))


def _pick(sizes, n):
    for b in sizes:
        if b >= n:
            return b
    return sizes[-1]


def _take(tree, rows):
    return jax.tree.map(lambda a: a[rows], tree)


def _angle_period(model):
    """Which actuators are angles (period 2π) for the neighbour search: those whose
    bounds span [−π, π]."""
    if model.num_actuators == 0:
        return np.zeros(0, bool), np.ones(0)
    try:
        lo, hi = (np.asarray(b, dtype=float) for b in model.actuation_bounds())
    except NotImplementedError:
        return np.zeros(model.num_actuators, bool), np.ones(model.num_actuators)
    width = hi - lo
    periodic = np.isclose(width, 2.0 * np.pi) & np.isclose(lo, -np.pi)
    return periodic, np.where(width > 0, width, 1.0)


def nearest_neighbours(model, q_from, q_to):
    """Index into `q_to` of the nearest actuation to each row of `q_from`, in
    actuation space scaled by the actuation bounds (angles compared modulo 2π)."""
    periodic, width = _angle_period(model)
    a = np.asarray(q_from, float)[:, None, :]
    b = np.asarray(q_to, float)[None, :, :]
    best = np.empty(a.shape[0], np.int64)
    step = max(1, 2_000_000 // max(1, b.shape[1] * a.shape[2]))
    for i in range(0, a.shape[0], step):
        d = a[i: i + step] - b
        d = np.where(periodic, (d + np.pi) % (2.0 * np.pi) - np.pi, d) / width
        best[i: i + step] = np.argmin(np.sum(d * d, axis=-1), axis=1)
    return best


def _batch_load(load, n):
    """A load with a leading batch axis of size `n` (a single load is repeated)."""
    if load is None:
        load = Load()
    if not isinstance(load, Load):
        raise TypeError(f"load must be a ctr_jax.Load, got {type(load).__name__}")
    ndim = jnp.ndim(load.tip_force)
    if ndim == 1:
        return jax.tree.map(lambda a: np.broadcast_to(np.asarray(a), (n, *np.shape(a))), load)
    if ndim == 2 and load.tip_force.shape[0] == n:
        return jax.tree.map(np.asarray, load)
    raise ValueError(
        f"load: tip_force has shape {jnp.shape(load.tip_force)}; a batched load needs a "
        f"leading axis of the batch size {n} on every field"
    )


class _Passes:
    """Runs Newton phases on sets of rows, bucketed and sharded."""

    def __init__(self, model, integrator, newton, mesh, sizes, pass_iterations, tol):
        self.model, self.integrator, self.newton, self.mesh = model, integrator, newton, mesh
        self.sizes, self.pass_iterations, self.tol = sizes, pass_iterations, tol
        # The smallest bucket runs on one device: a pass over a few samples costs what its
        # steps' fixed overheads cost, and split over several devices of one process it
        # ran at half the speed (a 16-sample pass on 2 CPU devices: 21 ms against 10 ms
        # on one), while the stragglers it serves pass after pass are latency-bound.
        self.single = mesh if mesh.devices.size == 1 or len(sizes) == 1 else Mesh(
            mesh.devices.flat[:1], (_BATCH,))

    def _mesh_for(self, b):
        return self.single if b == self.sizes[0] else self.mesh

    def run(self, q, load, start):
        """Newton on the problems `(q[i], load[i])` from `start[i]`; returns the final
        `_Iterate` of every row as NumPy arrays."""
        n = q.shape[0]
        ns = self.model.num_states
        state = jax.tree.map(np.array, _starts(jnp.asarray(start), ns))
        if n == 0:
            return state
        active = np.arange(n)
        nrm_before = state.nrm.copy()
        budget = 3 * self.newton.max_steps
        largest = self.sizes[-1]
        while active.size:
            for lo in range(0, active.size, largest):
                part = active[lo: lo + largest]
                b = _pick(self.sizes, part.size)
                idx = np.concatenate([part, np.repeat(part[-1:], b - part.size)])
                out = _newton_pass(
                    self.model, self.integrator, jnp.asarray(q[idx]),
                    jax.tree.map(lambda a: jnp.asarray(a[idx]), load),
                    jax.tree.map(lambda a: jnp.asarray(a[idx]), state),
                    iterations=self.pass_iterations, tol=self.tol,
                    max_backtracks=self.newton.max_backtracks, mesh=self._mesh_for(b),
                )
                for field in dataclasses.fields(state):
                    getattr(state, field.name)[part] = np.asarray(getattr(out, field.name))[
                        : part.size
                    ]
            progressed = state.nrm < nrm_before
            nrm_before = state.nrm.copy()
            finished = state.converged | ~progressed | (state.iterations >= budget)
            active = active[~finished[active]]
        return state


def _continuation(passes, model, q, load, rows):
    """Follow every homotopy path of the model for `rows`, all at once: stages of
    adaptive length from fraction 0 (the easy problem, cold guess) to 1, each stage a
    Newton phase warm-started from the last solved one. Returns (solved rows, their
    unknowns at fraction 1, evaluations used per row)."""
    solved_rows, solved_x = [], []
    evaluations = np.zeros(q.shape[0], np.int64)
    todo = rows
    min_step = 1.0 / 1024.0
    for path in range(model.num_homotopy_paths):
        if not todo.size:
            break
        m = todo.size
        q_t, load_t = q[todo], _take(load, todo)

        def problem(fraction):
            qf, lf = _homotopy(model, jnp.asarray(q_t), jax.tree.map(jnp.asarray, load_t),
                               jnp.asarray(fraction, q.dtype), path)
            return np.asarray(qf), jax.tree.map(np.asarray, lf)

        q0, l0 = problem(np.zeros(m))
        st = passes.run(q0, l0, np.asarray(_guesses(model, jnp.asarray(q0),
                                                    jax.tree.map(jnp.asarray, l0))))
        evaluations[todo] += st.iterations + 1
        alive = st.converged.copy()
        good = np.zeros(m)
        x_good = st.x.copy()
        step = np.full(m, 0.125)
        while np.any(alive & (good < 1.0)):
            going = alive & (good < 1.0)
            act = np.flatnonzero(going)
            fractions = np.where(going, np.minimum(good + step, 1.0), good)
            target = fractions[act]
            qf, lf = problem(fractions)
            st = passes.run(qf[act], _take(lf, act), x_good[act])
            evaluations[todo[act]] += st.iterations + 1
            ok = st.converged
            good[act[ok]] = target[ok]
            x_good[act[ok]] = st.x[ok]
            step[act[ok]] = np.minimum(2.0 * step[act[ok]], 0.5)
            step[act[~ok]] *= 0.25
            alive[act[~ok & (step[act] < min_step)]] = False
        done = alive & (good >= 1.0)
        solved_rows.append(todo[done])
        solved_x.append(x_good[done])
        todo = todo[~done]
    if solved_rows:
        return np.concatenate(solved_rows), np.concatenate(solved_x), evaluations
    return np.zeros(0, np.int64), np.zeros((0, model.num_unknowns)), evaluations


def solve_batch(
    model: AbstractRobotModel,
    q,
    load: Load | None = None,
    *,
    guess=None,
    integrator: AbstractIntegrator = DEFAULT_INTEGRATOR,
    newton: Newton = DEFAULT_NEWTON,
    devices=None,
    pass_iterations: int = 6,
    max_bucket: int = 128,
    min_bucket: int = 4,
    neighbours: bool = True,
    check: bool = True,
) -> BatchSolution:
    """Solve `model` at every row of `q`: thousands of configurations a second.

    Newton runs in passes over the batch: each pass evaluates the residual and its
    Jacobian at every sample's best point (one forward-mode integration), then takes up
    to `pass_iterations` − 1 quasi-Newton steps (Broyden's update of the inverse
    Jacobian; one plain integration each, a rejected step halved at the next one).
    Converged samples leave between passes and the rest are packed into the smallest
    bucket that holds them (`max_bucket`, `max_bucket / 4`, … down to `min_bucket`
    samples per device: a few compiled shapes; batches of 64–128 per device run fastest
    on CPU, larger ones fall out of cache). A sample leaves its phase unconverged when
    a pass does not lower its residual or after 3 × `newton.max_steps` evaluations.
    Samples that this does not solve from the guess are warm-started from the nearest
    converged sample (in actuation space, scaled by the actuation bounds;
    `neighbours=False` skips this phase). What is left follows the model's homotopy
    (`model.homotopy`, every path in turn, when `newton.continuation`), batched the
    same way: stages of adaptive length from the easy problem, each a Newton phase
    warm-started from the last. Each phase may find another equilibrium than another
    would: every one reported is a root of the discretised problem asked for, its
    residual evaluated at the returned unknowns.

    Not jittable (the host packs the buckets); the solves themselves are compiled once
    per bucket size and run on every device in `devices` (default all; a count or a
    list), the batch split along its axis.

    **Arguments:**

    - `model`: any [`AbstractRobotModel`][].
    - `q`: actuations, shape (N, model.num_actuators).
    - `load`: one [`Load`][] for every sample, or a batched one (every field with a
      leading axis of size N, e.g. `jax.vmap(lambda f: Load(tip_force=f))(forces)`);
      default none.
    - `guess`: initial unknowns, shape (N, model.num_unknowns); default the model's
      cold guess.
    - `integrator`, `newton`: as for [`ctr_jax.solve`][] (`newton.tol`,
      `newton.max_steps`, `newton.max_backtracks` and `newton.continuation` apply;
      its own batched passes are a [`Newton`][], so `newton` must be one).
    - `devices`, `pass_iterations`, `max_bucket`, `min_bucket`, `neighbours`: see above.
    - `check`: check that every row of `q` is finite and admissible first (one vmapped
      `model.is_admissible`); `False` skips it for callers that drew `q` admissible,
      as [`ctr_jax.workspace.sample`][] does. Shapes and settings are checked always.

    **Returns:** a [`BatchSolution`][] of NumPy arrays.
    """
    if not isinstance(newton, Newton):
        raise TypeError(
            "solve_batch runs its own batched damped Newton passes: newton must be a "
            f"ctr_jax.Newton(...), got a {type(newton).__name__}"
        )
    type(model).check_structure(model)  # through the class: no bound-method module
    q = np.asarray(q, dtype=jnp.result_type(float))
    nq = model.num_actuators
    if q.ndim != 2 or q.shape[1] != nq:
        raise ValueError(
            f"q must have shape (N, {nq}) (one actuation per row), got {q.shape}"
        )
    if check and not np.all(np.isfinite(q)):
        raise ValueError("q: every actuation must be finite")
    if check and nq and q.shape[0]:
        ok = np.asarray(jax.vmap(model.is_admissible)(jnp.asarray(q)))
        if not ok.all():
            row = int(np.flatnonzero(~ok)[0])
            try:
                model.check_actuation(q[row])
            except ValueError as e:
                raise ValueError(f"q[{row}]: {e}") from None
            raise ValueError(f"q[{row}] = {q[row].tolist()}: not an admissible actuation")
    for name, value in (("pass_iterations", pass_iterations), ("max_bucket", max_bucket),
                        ("min_bucket", min_bucket)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
            raise ValueError(f"{name} must be a positive integer, got {value!r}")
    if min_bucket > max_bucket:
        raise ValueError(f"min_bucket = {min_bucket} > max_bucket = {max_bucket}")
    n = q.shape[0]
    load = _batch_load(load, n)
    integrator = batched_integrator(resolve_integrator(model, integrator))
    mesh = _mesh(devices)
    ndev = mesh.devices.size
    nu = model.num_unknowns
    dtype = q.dtype
    tol = newton.tolerance(dtype)
    if guess is None:
        guess = np.array(_guesses(model, jnp.asarray(q), jax.tree.map(jnp.asarray, load)))
    else:
        guess = np.asarray(guess, dtype=dtype)
        if guess.shape != (n, nu):
            raise ValueError(f"guess must have shape ({n}, {nu}), got {guess.shape}")

    x = guess.copy()
    y = np.full((n, model.num_states), np.nan, dtype)
    nrm = np.full(n, np.inf, dtype)
    iters = np.zeros(n, np.int64)
    converged = np.zeros(n, bool)
    phase = np.full(n, -1, np.int64)
    reason = np.full(n, _MAX_STEPS, np.int64)
    if n == 0:
        return _result(model, x, y, nrm, iters, converged, phase, reason)
    sizes = _bucket_sizes(ndev * max_bucket, ndev * min(min_bucket, max_bucket), ndev)
    passes = _Passes(model, integrator, newton, mesh, sizes, pass_iterations, tol)

    def newton_phase(rows, start, label):
        st = passes.run(q[rows], _take(load, rows), start)
        iters[rows] += st.iterations + (1 if label else 0)
        ok = st.converged
        # A phase ends unconverged at its evaluation budget or where a pass made no
        # progress (`_Passes.run`).
        out_of_steps = st.iterations >= 3 * newton.max_steps
        reason[rows] = np.where(ok, _SUCCESSFUL, np.where(out_of_steps, _MAX_STEPS,
                                                           _STALLED))
        # Failures keep their last iterate and residual unless a later phase solves them.
        better = ok | ~converged[rows]
        r = rows[better]
        x[r], y[r], nrm[r] = st.x[better], st.y[better], st.nrm[better]
        converged[rows[ok]] = True
        phase[rows[ok]] = label

    newton_phase(np.arange(n), guess, 0)

    if neighbours and np.any(converged) and not np.all(converged):
        failed, solved = np.flatnonzero(~converged), np.flatnonzero(converged)
        near = solved[nearest_neighbours(model, q[failed], q[solved])]
        newton_phase(failed, x[near], 1)

    if newton.continuation and not np.all(converged):
        failed = np.flatnonzero(~converged)
        rows, x_c, evaluations = _continuation(passes, model, q, load, failed)
        iters += evaluations
        reason[np.setdiff1d(failed, rows)] = _EXHAUSTED
        if rows.size:
            # The continuation ends on an equivalent problem (angles may differ by 2π):
            # converge on, and check the residual of, the problem asked for.
            newton_phase(rows, x_c, 2)
    reason[converged] = _SUCCESSFUL
    return _result(model, x, y, nrm, iters, converged, phase, reason)


_SUCCESSFUL, _STALLED, _MAX_STEPS, _EXHAUSTED = (
    int(r._value) for r in (Result.successful, Result.stalled, Result.max_steps_reached,
                            Result.continuation_exhausted))


def _result(model, x, y, nrm, iters, converged, phase, reason):
    n = x.shape[0]
    if n:
        p, R = (np.asarray(a) for a in _poses(model, jnp.asarray(np.nan_to_num(y))))
    else:
        p, R = np.zeros((0, 3)), np.zeros((0, 3, 3))
    last = np.where(np.isfinite(y).all(axis=1)[:, None], p, np.nan)
    p = np.where(converged[:, None], p, np.nan)
    R = np.where(converged[:, None, None], R, np.nan)
    return BatchSolution(
        tip_position=p,
        tip_rotation=R,
        unknowns=x,
        converged=converged,
        residual_norm=nrm,
        iterations=iters,
        last_iterate_tip_position=last,
        phase=phase,
        result=reason,
    )


__all__ = ["BatchSolution", "nearest_neighbours", "solve_batch"]
