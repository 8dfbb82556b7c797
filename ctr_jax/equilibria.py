"""Multiple equilibria and continuation (dissertation, 3.2.8).

A concentric-tube configuration can have several equilibria; one solve from one guess
finds one of them. [`find_equilibria`][] searches from a batch of guesses and keeps the
distinct roots; [`follow_path`][] follows one equilibrium branch along an actuation
path, each solve warm-started from the last, and reports where the branch disappears
and the robot snaps to another one.

Written against the core's interface ([`solve`][] with `guess=`), so it works for any
model, not only concentric-tube robots.
"""


import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float

from ._core.integrate import AbstractIntegrator, batched_integrator, resolve_integrator
from ._core.shooting import Newton, Result
from ._core.solve import DEFAULT_INTEGRATOR, Solution, check_inputs, solve
from ._load import Load

#: Newton from a guess without falling back to continuation (stays near the guess).
LOCAL_NEWTON = Newton(max_steps=40, continuation=False, max_total_steps=40)


class Equilibria(eqx.Module):
    """The distinct equilibria of one configuration.

    **Fields:** `solutions`: a [`Solution`][] whose fields have a leading axis, one entry
    per distinct equilibrium, sorted by their first unknown; `residual_norm`: the scaled
    residual of each (also in `solutions`); `count`: how many; `stability`: a
    [`Stability`][ctr_jax.stability.Stability] per equilibrium (stable, unstable or
    marginal, with its index), empty when the search was asked not to classify.
    """

    solutions: Solution
    residual_norm: Float[Array, " M"]
    count: int
    stability: tuple = ()

    @property
    def result(self) -> Result:
        """How each equilibrium's solve ended (`solutions.result`; all
        `Result.successful`, since only converged roots are kept)."""
        return self.solutions.result

    @property
    def stable(self) -> list[int]:
        """Indices of the equilibria classified stable."""
        return [k for k, st in enumerate(self.stability) if st.stable]


def default_guesses(model, num_guesses: int = 64, *, key=0, scale=None, q=None,
                    load: Load | None = None):
    """Starting guesses for [`find_equilibria`][]: the model's cold guess plus
    `num_guesses - 1` uniform draws.

    For concentric-tube models the torsion unknowns $\\tau_i(0)$ are drawn in
    $[-s, s]$ with $s$ = `scale` (default: three times the largest precurvature,
    1/m) and the bending unknowns of the loaded model start at zero. For other models
    (rods, tendon robots) every unknown is drawn around the model's cold guess at `q`
    and `load`, within `scale` (default: three times the model's residual scale, e.g.
    $3EI/\\ell^2$ and $3EI/\\ell$ for a rod's base force and moment) plus the cold
    guess's own size, so that buckled and other far-away roots are reached.

    **Returns:** array of shape (num_guesses, model.num_unknowns).
    """
    nu = model.num_unknowns
    q = model.default_actuation() if q is None else jnp.asarray(q, dtype=jnp.result_type(float))
    load = Load() if load is None else load
    k = jax.random.PRNGKey(key)
    if hasattr(model, "num_tubes"):
        if scale is None:
            kappas = [
                float(jnp.max(jnp.abs(p(jnp.asarray(0.0)))))
                for p in getattr(model, "precurvatures", ())
            ]
            scale = 3.0 * max(kappas + [1.0])
        n_tor = model.num_tubes
        draws = jax.random.uniform(k, (num_guesses - 1, n_tor), minval=-scale, maxval=scale)
        draws = jnp.concatenate([draws, jnp.zeros((num_guesses - 1, nu - n_tor))], axis=1)
        cold = model.initial_guess(model.default_actuation(), Load())
    else:
        cold = model.initial_guess(q, load)
        if scale is None:
            scale = 3.0 * jnp.abs(model.residual_scale(q, load)) + jnp.abs(cold)
        scale = jnp.broadcast_to(jnp.asarray(scale, cold.dtype), (nu,))
        draws = cold[None, :] + jax.random.uniform(
            k, (num_guesses - 1, nu), minval=-1.0, maxval=1.0) * scale[None, :]
    return jnp.concatenate([cold[None], draws.astype(cold.dtype)], axis=0)


@eqx.filter_jit
def _solve_batch(model, q, load, guesses, integrator, newton):
    integrator = batched_integrator(resolve_integrator(model, integrator))
    return jax.vmap(
        lambda g: solve(model, q, load, guess=g, integrator=integrator, newton=newton)
    )(guesses)


def find_equilibria(
    model,
    q,
    load: Load | None = None,
    *,
    guesses=None,
    num_guesses: int = 64,
    key: int = 0,
    integrator: AbstractIntegrator = DEFAULT_INTEGRATOR,
    newton: Newton = LOCAL_NEWTON,
    tol: float = 1e-6,
    free_space_seeds: bool = True,
    load_steps: int = 16,
    classify: bool = True,
) -> Equilibria:
    """All equilibria of one configuration reachable from a batch of guesses.

    Solves from every guess at once (a vmapped [`solve`][] with `guess=`, local Newton
    without continuation so each run stays near its guess), drops the runs that did
    not converge, and merges roots whose unknowns agree to `tol`, each unknown relative
    to the largest value among the roots and at least the model's residual scale (so
    that roots at zero merge too).

    **Arguments:**

    - `model`, `q`, `load`: the configuration (`q` may be left out for a robot
      without actuators).
    - `guesses`: shape (G, model.num_unknowns); default [`default_guesses`][]
      (`num_guesses`, `key`).
    - `integrator`, `newton`: passed to [`solve`][].
    - `tol`: the merge tolerance.
    - `free_space_seeds`: for a model with a free-space counterpart (the loaded
      concentric-tube model: `model.free_space()` and
      `model.unknowns_from_free_space`), also search the free-space model's
      equilibria and continue each in the load (`load_steps` uniform steps of the load
      fraction, each warm-started from the last; a branch that ends at a fold is
      dropped), and add the results to the guesses. Random guesses alone miss loaded
      equilibria that the free-space search finds easily.
    - `classify`: classify each equilibrium's stability ([`ctr_jax.stability`][]:
      the conjugate-point test, one dense integration with a tangent per unknown
      for each).

    **Returns:** [`Equilibria`][].
    """
    if isinstance(load_steps, bool) or not isinstance(load_steps, int) or load_steps < 1:
        raise ValueError(f"load_steps must be a positive integer, got {load_steps!r}")
    check_inputs(model, q, load)
    load = Load() if load is None else load
    q = model.default_actuation() if q is None else q
    q = jnp.asarray(q, dtype=jnp.result_type(float))
    if guesses is None:
        guesses = default_guesses(model, num_guesses, key=key, q=q, load=load)
    guesses = jnp.asarray(guesses, dtype=q.dtype)
    if free_space_seeds and hasattr(model, "unknowns_from_free_space"):
        free = find_equilibria(model.free_space(), q, Load(), num_guesses=num_guesses,
                               key=key, integrator=integrator, newton=newton, tol=tol,
                               classify=False)
        if free.count:
            seeds = jax.vmap(lambda u: model.unknowns_from_free_space(u, q))(
                free.solutions.unknowns)
            seeds = _continue_in_load(model, q, load, seeds, integrator, newton,
                                      load_steps)
            guesses = jnp.concatenate([guesses, seeds.astype(guesses.dtype)], axis=0)
    sols = _solve_batch(model, q, load, guesses, integrator, newton)
    ok = np.asarray(sols.converged)
    u = np.asarray(sols.unknowns)
    # Per unknown, a scale that cannot vanish: the largest value among the roots, but
    # at least the model's residual scale (the boundary conditions the unknowns are
    # shot for have that size), so roots at or near zero still merge.
    floor = np.abs(np.asarray(model.residual_scale(q, load), dtype=float))
    size = np.maximum(np.max(np.abs(u[ok]), axis=0) if ok.any() else floor, floor)
    keep: list[int] = []
    for j in np.nonzero(ok)[0]:
        if all(np.any(np.abs(u[j] - u[i]) > tol * size) for i in keep):
            keep.append(int(j))
    keep.sort(key=lambda j: tuple(u[j]))
    idx = jnp.asarray(keep, dtype=int)
    unique = jax.tree.map(lambda x: x[idx], sols)
    classes = ()
    if classify:
        from .stability import stability_of_roots

        classes = tuple(stability_of_roots(model, q, load, unique.unknowns, integrator))
    return Equilibria(solutions=unique, residual_norm=unique.residual_norm, count=len(keep),
                      stability=classes)


def _continue_in_load(model, q, load, unknowns, integrator, newton, steps):
    """Roots at zero load followed to `load` in `steps` uniform steps of the load
    fraction (every root at once); returns the unknowns of those that stay converged."""
    alive = np.ones(unknowns.shape[0], bool)
    u = unknowns
    for k in range(1, steps + 1):
        sols = _solve_batch(model, q, load.scaled(k / steps), u, integrator, newton)
        ok = np.asarray(sols.converged)
        alive &= ok
        u = jnp.where(jnp.asarray(ok)[:, None], sols.unknowns, u)
    return u[np.flatnonzero(alive)]


class PathResult(eqx.Module):
    """A followed equilibrium branch.

    **Fields:**

    - `actuations`: the path, shape (K, num_actuators).
    - `unknowns`, `tip_position`: per step, shapes (K, num_unknowns) and (K, 3).
    - `converged`: the step has a solution (after a snap, on the new branch);
      `result` (a [`Result`][] per step) says how each step's solve ended.
    - `on_branch`: the warm-started local Newton stayed on the followed branch.
    - `snapped`: the followed branch disappeared at this step (the robot snaps);
      `snap_indices` lists those steps.
    - `solutions`: the [`Solution`][] of every step, fields with a leading axis K.
    """

    actuations: Float[Array, "K q"]
    unknowns: Float[Array, "K u"]
    tip_position: Float[Array, "K 3"]
    converged: Bool[Array, " K"]
    on_branch: Bool[Array, " K"]
    snapped: Bool[Array, " K"]
    snap_indices: list
    solutions: Solution

    @property
    def result(self) -> Result:
        """How each step's solve ended (`solutions.result`)."""
        return self.solutions.result


def follow_path(
    model,
    actuations,
    load: Load | None = None,
    *,
    guess=None,
    integrator: AbstractIntegrator = DEFAULT_INTEGRATOR,
    jump_factor: float = 10.0,
) -> PathResult:
    """Follow an equilibrium along an actuation path (continuation, 3.2.8).

    Step $k$ is solved by local Newton from the unknowns of step $k - 1$ (the first
    from `guess`, default a full [`solve`][]). A step where that fails, or where the
    tip jumps by more than `jump_factor` times the largest tip increment seen so far
    on the branch, is a snap: the followed branch has disappeared (a fold, 3.2.8). The
    robot is then put on the equilibrium that a full [`solve`][] (damped Newton from
    the last state, continuation if needed) finds, and followed from there.

    **Arguments:**

    - `model`, `load`: the robot and a fixed load.
    - `actuations`: shape (K, num_actuators), small steps.
    - `guess`: unknowns of the equilibrium at the first actuation.

    **Returns:** [`PathResult`][].
    """
    load = Load() if load is None else load
    qs = jnp.asarray(actuations, dtype=jnp.result_type(float))
    us, tips, conv, onb, snaps, sols = [], [], [], [], [], []
    if guess is None:
        # An explicit cold guess shares the compilation of the snap solves below.
        cold = model.initial_guess(qs[0], load)
        first = solve(model, qs[0], load, guess=cold, integrator=integrator)
    else:
        first = solve(model, qs[0], load, guess=jnp.asarray(guess), integrator=integrator,
                      newton=LOCAL_NEWTON)
    prev = first
    largest_step = 0.0
    for k in range(qs.shape[0]):
        if k == 0:
            sol = first
            stayed = bool(sol.converged)
            snapped = False
        else:
            sol = solve(model, qs[k], load, guess=prev.unknowns, integrator=integrator,
                        newton=LOCAL_NEWTON)
            stayed = bool(sol.converged)
            if stayed:
                step = float(jnp.linalg.norm(sol.tip_position - prev.tip_position))
                if largest_step > 0.0 and step > jump_factor * largest_step:
                    stayed = False
                else:
                    largest_step = max(largest_step, step)
            snapped = not stayed
            if snapped:
                sol = solve(model, qs[k], load, guess=prev.unknowns, integrator=integrator)
                largest_step = 0.0
        sols.append(sol)
        us.append(sol.unknowns)
        tips.append(sol.tip_position)
        conv.append(bool(sol.converged))
        onb.append(stayed)
        snaps.append(snapped)
        if bool(sol.converged):
            prev = sol
    snapped = np.asarray(snaps)
    return PathResult(
        actuations=qs,
        unknowns=jnp.stack(us),
        tip_position=jnp.stack(tips),
        converged=jnp.asarray(conv),
        on_branch=jnp.asarray(onb),
        snapped=jnp.asarray(snapped),
        snap_indices=[int(i) for i in np.nonzero(snapped)[0]],
        solutions=jax.tree.map(lambda *x: jnp.stack(x), *sols),
    )


__all__ = [
    "Equilibria",
    "LOCAL_NEWTON",
    "PathResult",
    "default_guesses",
    "find_equilibria",
    "follow_path",
]
