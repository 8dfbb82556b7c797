"""Stability of an equilibrium: the second variation by conjugate points.

An equilibrium of a conservative robot (elastic tubes, rods and tendons under dead
loads) is stable when it is a strict local minimum of the total potential energy: the
second variation is positive definite. Its Morse index (the number of independent
directions in which the energy decreases) is counted, without forming the second
variation, from the perturbations of the shooting problem (the Jacobi fields) that the
core's forward-mode derivatives already give:

- **Clamped at both ends.** Perturb the unknown base wrench $y_u$: the perturbed
  solutions are Jacobi fields with a clamped base. A *conjugate point* is an arc length
  $s^\\ast \\in (0, \\ell)$ where a combination of them returns to the unperturbed
  configuration, $\\det(\\partial\\zeta(s^\\ast)/\\partial y_u) = 0$ with $\\zeta$ the
  configuration (positions and rotations, tube angles). By the Morse index theorem
  (Jacobi's condition; the stiffnesses are positive, so Legendre's condition holds) the
  problem with both ends clamped has as many unstable directions as conjugate points:
  the sign changes of that determinant along the robot, `dirichlet_index`.
- **The free (or loaded) tip.** The perturbations that keep the tip clamped are
  orthogonal, in the second variation, to the Jacobi fields that move it, so the index
  of the real problem is `dirichlet_index` plus the number of negative eigenvalues of
  the tip stiffness: the Hessian of the energy with respect to the tip configuration,
  the inverse of the compliance $C = (\\partial\\zeta(\\ell)/\\partial y_u)
  (\\partial b/\\partial y_u)^{-1}$ ($b$ the distal residual). Its signs are those of
  $C$'s symmetric part (Sylvester).

A fold of the equilibrium family (where the robot snaps, 3.2.8) is where the shooting
Jacobian $\\partial b/\\partial y_u$ is singular: an eigenvalue of $C$ passes through
infinity and the index changes by one. Near one the classification is `"marginal"`.

For the two-tube robot this is Gilbert, Ha and Dupont's criterion on the tip-to-base
angle map; for a cantilever it is Euler's buckling load (`tests/test_stability.py`
checks both). The test assumes conservative loads: a dead tip *moment* in three
dimensions is not, and `asymmetry` reports how far the compliance is from symmetric.
Limitation: a conjugate point of even multiplicity (an exact symmetry, e.g. a round
rod compressed along its axis beyond the clamped-clamped buckling load) does not change
the determinant's sign and is missed, so `index` is then short by two (its parity, and
the tip part, are still right).
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._core.integrate import AbstractIntegrator, integrate
from ._core.solve import DEFAULT_INTEGRATOR, Solution, check_inputs, solve
from ._load import Load

STABLE, UNSTABLE, MARGINAL = "stable", "unstable", "marginal"


class Stability(eqx.Module):
    """The stability of one equilibrium.

    **Fields:**

    - `classification`: `"stable"` (a strict local energy minimum), `"unstable"` or
      `"marginal"` (at a fold or another degenerate equilibrium: the shooting Jacobian
      is singular to `margin`).
    - `index`: the number of unstable directions (Morse index), `dirichlet_index +
      tip_index`; 0 when stable.
    - `dirichlet_index`: conjugate points of the problem with both ends clamped;
      `conjugate_points` their arc lengths (m, interpolated between nodes).
    - `tip_index`: negative eigenvalues of the tip compliance's symmetric part;
      `compliance_eigenvalues` all of them, each relative to the largest magnitude.
    - `margin`: the reciprocal condition number of the shooting Jacobian, rows scaled
      by the residual scale and columns equilibrated (1 well posed, 0 at a fold).
    - `asymmetry`: $\\|C - C^T\\| / \\|C + C^T\\|$ of the scaled compliance: 0 for
      conservative loads.
    """

    classification: str
    index: int
    dirichlet_index: int
    tip_index: int
    conjugate_points: tuple
    compliance_eigenvalues: np.ndarray
    margin: float
    asymmetry: float

    @property
    def stable(self) -> bool:
        return self.classification == STABLE

    def to_json(self) -> dict:
        """A JSON-ready summary (for the command line's `--json`)."""
        return {
            "classification": self.classification,
            "index": self.index,
            "dirichlet_index": self.dirichlet_index,
            "tip_index": self.tip_index,
            "conjugate_points": [float(s) for s in self.conjugate_points],
            "margin": self.margin,
            "asymmetry": self.asymmetry,
        }


class _Data(eqx.Module):
    s: jax.Array
    det_sign: jax.Array
    log_det: jax.Array
    compliance: jax.Array
    shooting_jacobian: jax.Array
    scale: jax.Array


def _stability_data(model, q, load, unknowns, integrator, refine: int = 0) -> _Data:
    """Everything the classification needs, from one dense integration and its
    forward-mode tangents along every unknown (vmappable over `unknowns`). With
    `refine` > 0, first that many Gauss–Newton steps on `model`'s own residual (least
    squares, so that a singular shooting Jacobian, at a degenerate root, is no
    obstacle): for a counterpart model linearised near, not at, its equilibrium."""
    scale = model.residual_scale(q, load)

    def scaled_residual(u):
        return model.residual(integrate(model, integrator, u, q, load)[0], q, load) / scale

    def gauss_newton(_, u):
        # The residual and its Jacobian from one trace of the integration.
        J, r = jax.jacfwd(lambda x: (scaled_residual(x),) * 2, has_aux=True)(u)
        return u - jnp.linalg.lstsq(J, r)[0]

    if refine:  # one traced copy of the step, however many
        unknowns = jax.lax.fori_loop(0, refine, gauss_newton, unknowns)

    def dense(u):
        y_end, s, states = integrate(model, integrator, u, q, load, dense=True)
        return (states, y_end), (states, y_end, s)

    # Tangents and the primal solution from one trace of the integration.
    (d_states, d_end), (states, y_end, s) = jax.jacfwd(dense, has_aux=True)(unknowns)
    # Configuration perturbation of each clamped-base Jacobi field at every node.
    zeta = model.stability_coordinates(s, states, d_states, q, load)
    sign, log_det = jnp.linalg.slogdet(zeta)
    residual_jacobian = jax.jacfwd(lambda y: model.residual(y, q, load))(y_end)
    shooting = residual_jacobian @ d_end
    compliance = jnp.linalg.solve(shooting.T, zeta[-1].T).T  # zeta(L) N^-1
    return _Data(s, sign, log_det, compliance, shooting, scale)


@eqx.filter_jit
def _stability_roots(model, q, load, unknowns, integrator, refine=0):
    return jax.vmap(lambda u: _stability_data(model, q, load, u, integrator, refine))(
        unknowns)


def _classify(data, marginal_tol: float) -> Stability:
    s = np.asarray(data.s, float)
    sign = np.asarray(data.det_sign, float)
    log_det = np.asarray(data.log_det, float)
    # Dirichlet conjugate points: sign changes of det(dzeta/dy_u) over s > 0 (at the
    # base the clamped fields have no configuration perturbation: det = 0 there).
    inside = (s > s[0] + 1e-12 * max(abs(s[-1]), 1.0)) & (sign != 0)
    ss, sg, ld = s[inside], sign[inside], log_det[inside]
    points = []
    for k in np.nonzero(sg[1:] != sg[:-1])[0]:
        # Interpolate where the determinant, signed and in the log scale of its two
        # neighbours, crosses zero.
        a, b = np.exp(ld[k] - max(ld[k], ld[k + 1])), np.exp(ld[k + 1] - max(ld[k], ld[k + 1]))
        points.append(float(ss[k] + (ss[k + 1] - ss[k]) * a / (a + b)))
    # The reference sign just past the base: for configuration coordinates dual to the
    # unknowns a short clamped piece has a positive definite compliance, det > 0.
    dirichlet = len(points) + (1 if (sg.size and sg[0] < 0) else 0)

    scale = np.asarray(data.scale, float)
    N = np.asarray(data.shooting_jacobian, float) / scale[:, None]
    col = np.linalg.norm(N, axis=0)
    col = np.where(col > 0, col, 1.0)
    sv = np.linalg.svd(N / col, compute_uv=False)
    margin = float(sv[-1] / sv[0]) if sv[0] > 0 and np.isfinite(sv).all() else 0.0

    C = np.asarray(data.compliance, float) * scale[:, None] * scale[None, :]
    sym, skew = 0.5 * (C + C.T), 0.5 * (C - C.T)
    eig = np.linalg.eigvalsh(sym) if np.isfinite(sym).all() else np.full(len(scale), np.nan)
    top = np.max(np.abs(eig)) if np.isfinite(eig).all() and np.any(eig) else 1.0
    eig = eig / top
    tip = int(np.sum(eig < -1e-12))
    asym = float(np.linalg.norm(skew) / max(np.linalg.norm(sym), 1e-300))
    index = dirichlet + tip
    if not (margin > marginal_tol) or not np.isfinite(eig).all():
        cls = MARGINAL
    else:
        cls = STABLE if index == 0 else UNSTABLE
    return Stability(cls, index, dirichlet, tip, tuple(points), eig, margin, asym)


def stability(
    model,
    q=None,
    load: Load | None = None,
    *,
    solution: Solution | None = None,
    integrator: AbstractIntegrator = DEFAULT_INTEGRATOR,
    marginal_tol: float = 1e-7,
) -> Stability:
    """Classify the equilibrium of `model` at `q` and `load` as stable, unstable or
    marginal (module docstring: the conjugate-point test of the second variation).

    **Arguments:**

    - `model`, `q`, `load`: the configuration (defaults as in [`solve`][]).
    - `solution`: its [`Solution`][] (e.g. one of several equilibria from
      [`find_equilibria`][]); default: `solve(model, q, load)`.
    - `integrator`: the integration of the perturbations (the one the solution was
      found with; default the model's own).
    - `marginal_tol`: the `margin` below which the equilibrium counts as marginal.

    **Returns:** [`Stability`][]. Raises `ValueError` for a solution that did not
    converge (an unconverged iterate is no equilibrium).
    """
    check_inputs(model, q, load)
    q = model.default_actuation() if q is None else jnp.asarray(q, dtype=jnp.result_type(float))
    load = Load() if load is None else load
    if solution is None:
        solution = solve(model, q, load, integrator=integrator)
    if not bool(solution.converged):
        raise ValueError("stability: the solution did not converge (no equilibrium to "
                         "classify)")
    return stability_of_roots(model, q, load, solution.unknowns[None], integrator,
                              marginal_tol)[0]


def stability_of_roots(model, q, load, unknowns, integrator=DEFAULT_INTEGRATOR,
                       marginal_tol: float = 1e-7) -> list[Stability]:
    """[`stability`][] of several equilibria at once: `unknowns` of shape (M, num_unknowns),
    one root each (all converged)."""
    if unknowns.shape[0] == 0:
        return []
    unknowns = jnp.asarray(unknowns)
    # A counterpart model (`stability_model`) has its equilibrium within the
    # constraint's order (P/EA for an inextensible rod) of this one: three Gauss-Newton
    # steps inside the same program reach it (a separate solver would cost a second
    # compiled program; linearising without them turned the neutral direction of a
    # round rod's buckled equilibria slightly unstable).
    target = model.stability_model()
    data = _stability_roots(target, q, load, unknowns, integrator,
                            refine=0 if target is model else 3)
    return [_classify(jax.tree.map(lambda x: x[k], data), marginal_tol)
            for k in range(unknowns.shape[0])]


__all__ = ["Stability", "stability", "stability_of_roots"]
