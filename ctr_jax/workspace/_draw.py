"""Actuation samples: bounds, the unit cube onto the admissible set, `draw_actuations`."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._core.problem import AbstractRobotModel
from ._sequences import SCHEMES, UnitSequence, grid

# --- drawing the samples -----------------------------------------------------------------


def resolve_bounds(model: AbstractRobotModel, bounds=None):
    """The sampling box: the model's `actuation_bounds()` or user `bounds` checked
    against them.

    **Arguments:**

    - `model`: the robot.
    - `bounds`: `None`, or `(lower, upper)`, each of shape (n_q,), in the model's
      actuation order and SI units; a NaN (or `None`) entry keeps the model's bound.

    **Returns:** `(lower, upper, user_given)` as NumPy arrays and a bool.

    Raises `ValueError` naming the actuator and value when a bound lies outside the
    model's constraints, when lower > upper, or when the shapes are wrong.
    """
    n = model.num_actuators
    try:
        lo_m, hi_m = (np.asarray(b, dtype=float).reshape(n) for b in model.actuation_bounds())
    except NotImplementedError:
        # No box of its own (tendon tensions have no upper limit): the user's bounds,
        # every one given, and the model's `is_admissible` filter what is sampled.
        if bounds is None:
            labels = ", ".join(f"{name} ({unit})" for name, unit in model.actuator_labels())
            raise ValueError(
                f"a {type(model).__name__} declares no actuation bounds: give bounds for "
                f"each of its {n} actuators ({labels}; on the command line --bounds LO HI "
                f"once per actuator, e.g. --bounds 0 5 for a tension in N)"
            ) from None
        lo_m, hi_m = np.full(n, -np.inf), np.full(n, np.inf)
    if bounds is None:
        return lo_m, hi_m, False
    try:
        lo, hi = bounds
    except (TypeError, ValueError):
        raise ValueError(f"bounds must be a pair (lower, upper), got {bounds!r}") from None

    def as_array(x, name):
        x = np.asarray([np.nan if v is None else v for v in np.atleast_1d(x)], dtype=float)
        if x.shape != (n,):
            raise ValueError(
                f"bounds: {name} must have {n} entries (one per actuator of the "
                f"{type(model).__name__}), got {x.shape[0]}"
            )
        return x

    lo, hi = as_array(lo, "lower"), as_array(hi, "upper")
    lo = np.where(np.isnan(lo), lo_m, lo)
    hi = np.where(np.isnan(hi), hi_m, hi)
    unbounded = np.flatnonzero(~(np.isfinite(lo) & np.isfinite(hi)))
    if unbounded.size:
        raise ValueError(
            f"bounds: actuator {int(unbounded[0])} has no finite bound of its own; give "
            f"both its lower and upper bound"
        )
    tol = 1e-12 * np.maximum(1.0, np.maximum(np.abs(lo_m), np.abs(hi_m)))
    for i in range(n):
        if lo[i] > hi[i]:
            raise ValueError(
                f"bounds: actuator {i}: lower bound {lo[i]:g} is above upper bound "
                f"{hi[i]:g}"
            )
        if lo[i] < lo_m[i] - tol[i] or hi[i] > hi_m[i] + tol[i]:
            raise ValueError(
                f"bounds: actuator {i}: [{lo[i]:g}, {hi[i]:g}] lies outside the robot's "
                f"constraints [{lo_m[i]:g}, {hi_m[i]:g}]"
            )
    return np.clip(lo, lo_m, hi_m), np.clip(hi, lo_m, hi_m), True


@eqx.filter_jit
def _from_unit(model, unit):
    q = jax.vmap(model.actuation_from_unit)(unit)
    return q, jax.vmap(model.is_admissible)(q)


@eqx.filter_jit
def _admissible(model, q):
    return jax.vmap(model.is_admissible)(q)


def draw_actuations(
    model: AbstractRobotModel, samples: int, *, scheme: str = "random", seed: int = 0,
    bounds=None,
) -> np.ndarray:
    """The admissible actuations a workspace run solves, shape (N, n_q).

    Deterministic in (`model`, `samples`, `scheme`, `seed`, `bounds`); see the module
    docstring for how bounds and non-box admissible sets are handled. N equals
    `samples` except for `scheme="grid"`, which takes the largest full grid of at most
    `samples` points (and only its admissible points when `bounds` are given).
    """
    samples = _check_samples(samples)
    if scheme not in SCHEMES:
        raise ValueError(f"scheme must be one of {', '.join(SCHEMES)}; got {scheme!r}")
    return _draw(model, samples, scheme, seed, *resolve_bounds(model, bounds))


def _draw(model, samples: int, scheme: str, seed: int, lo, hi, user: bool) -> np.ndarray:
    """[`draw_actuations`][] with its arguments already checked and the bounds
    resolved ([`resolve_bounds`][]), for [`ctr_jax.workspace.sample`][], which checks
    them once for the whole run."""
    n = model.num_actuators
    dtype = jnp.result_type(float)
    if n == 0:
        return np.zeros((samples, 0))
    if not user:
        unit = grid(samples, n) if scheme == "grid" else UnitSequence(scheme, n, seed).take(
            samples
        )
        q, ok = _from_unit(model, jnp.asarray(unit, dtype))
        q, ok = np.asarray(q, dtype=float), np.asarray(ok)
        if not ok.all():
            bad = int(np.flatnonzero(~ok)[0])
            raise RuntimeError(
                f"{type(model).__name__}.actuation_from_unit returned an inadmissible "
                f"actuation {q[bad].tolist()} for the unit point {unit[bad].tolist()}"
            )
        return q
    if scheme == "grid":
        q = lo + grid(samples, n) * (hi - lo)
        return q[np.asarray(_admissible(model, jnp.asarray(q, dtype)))]
    stream = UnitSequence(scheme, n, seed)
    accepted: list[np.ndarray] = []
    count, tried, limit = 0, 0, 100 * samples + 100_000
    while count < samples:
        block = max(1024, 2 * (samples - count))
        q = lo + stream.take(block) * (hi - lo)
        ok = np.asarray(_admissible(model, jnp.asarray(q, dtype)))
        tried += block
        accepted.append(q[ok])
        count += int(ok.sum())
        if tried >= limit and count < samples:
            raise ValueError(
                f"bounds: lower={lo.tolist()}, upper={hi.tolist()}: only {count} of "
                f"{tried} points in this box are admissible actuations of the "
                f"{type(model).__name__}"
            )
    return np.concatenate(accepted)[:samples]


def _check_samples(samples) -> int:
    if isinstance(samples, bool) or not isinstance(samples, (int, np.integer)):
        raise ValueError(f"samples must be a positive integer, got {samples!r}")
    if samples <= 0:
        raise ValueError(f"samples must be a positive integer, got {samples}")
    return int(samples)
