"""What a model's actuation is, as data: named groups of actuators with units, ranges
and defaults, and linear admissibility rules. One description serves every reader:
the concrete check that names the offending value (command line, `solve`'s input
check, `solve_batch`), the traced admissibility test (workspace sampling), the
constraint values $c(q) \\le 0$ (controllers' joint limits), the sampling box, the
labels of reports and the keyword construction from per-group values.

Each end of a group's range is either a *limit* (part of admissibility, as a tube's
translation $-L_i \\le \\beta_i \\le 0$ or a tendon's $\\tau_i \\ge 0$) or only an end
of the box that workspace sampling draws from (a tube's rotation, periodic, drawn from
$[-\\pi, \\pi]$; a tendon's tension, sampled up to a scale). Infinite ends are no
constraint.
"""

import math
import weakref
from dataclasses import dataclass
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float

_TOL = 1e-12


def is_concrete(x) -> bool:
    """Whether `x` (an array or a pytree of them) has a value now: no leaf is being
    traced under `jit`, `vmap`, …"""
    return not any(isinstance(leaf, jax.core.Tracer) for leaf in jax.tree.leaves(x))


def concrete(x):
    """`x` as a NumPy array, or `None` while it is being traced."""
    if not is_concrete(x):
        return None
    return np.asarray(x)


def numpy_if_concrete(x):
    """`x` as a NumPy array where it is concrete (so that building a spec and checking
    a concrete actuation dispatch no JAX operation), else `x` itself (traced model
    parameters, e.g. under calibration)."""
    c = concrete(x)
    return x if c is None else c


@dataclass(frozen=True)
class ActuatorGroup:
    """A block of actuators of one kind, e.g. every tube's rotation.

    **Fields:**

    - `name`: the group's name (`"alpha"`, `"beta"`, `"tension"`, `"torque"`), also the
      keyword of [`ActuationSpec.from_groups`][].
    - `unit`: SI unit of its entries (`"rad"`, `"m"`, `"N"`, `"N*m"`).
    - `lower`, `upper`: the range of each entry (may be infinite).
    - `default`: the value when none is given (the robot at rest).
    - `limits`: which ends of the range are limits, part of admissibility (see the
      module): `"both"` (default), `"lower"`, `"upper"` or `"none"`.
    - `label`: an entry's name, a template with `{i}` (1-based); default
      `"{name}_{i}"`.
    - `lower_reason`, `upper_reason`: why a limit holds, for error messages.
    - `per`: what the entries go with, for messages (`"one per tube, innermost
      first"`).
    """

    name: str
    unit: str
    lower: Any  # (size,) arrays: NumPy, or JAX where the model's parameters are traced
    upper: Any
    default: Any
    limits: str = "both"
    label: str = ""
    lower_reason: str = ""
    upper_reason: str = ""
    per: str = ""

    def __post_init__(self):
        if self.limits not in ("both", "lower", "upper", "none"):
            raise ValueError(f"limits = {self.limits!r}: must be both, lower, upper or none")

    @property
    def size(self) -> int:
        return self.default.shape[0]

    def labels(self) -> list[str]:
        template = self.label or f"{self.name}_{{i}}"
        return [template.format(i=i + 1, i0=i) for i in range(self.size)]


class Rule(NamedTuple):
    """One linear admissibility rule $a^T q \\le b$ (`strict`: $<$), and its message,
    a template formatted with `q` (the actuation as a list of floats)."""

    coefficients: tuple[float, ...]
    bound: float | Float[Array, ""]
    message: str
    strict: bool = False


class ActuationSpec:
    """A model's actuation: its groups, in actuation order, and extra linear rules
    beyond the groups' limits (e.g. the order of the tube translations).

    Admissible: every limit and rule holds, to 1e-12 in the actuation's units (strict
    rules hold strictly). The rules' coefficients are structure (static); their bounds
    may depend on the model's parameters (traced under differentiation).

    A plain description, built by the model when asked (`model.actuation_spec`), not a
    pytree: it is cheap to build (the concrete checks run on every checked solve) and
    is read, never passed through `jit`."""

    __slots__ = ("groups", "bounds", "coefficients", "messages", "strict")

    def __init__(self, groups, rules=()):
        self.groups = tuple(groups)
        n = sum(g.size for g in self.groups)
        rows, bounds, messages, strict = [], [], [], []
        start = 0
        for g in self.groups:
            labels = g.labels()
            for side, ends, sign in (("lower", g.lower, -1.0), ("upper", g.upper, 1.0)):
                if g.limits not in ("both", side):
                    continue
                known = concrete(ends)
                for i in range(g.size):
                    if known is not None and math.isinf(known[i]):
                        continue
                    row = [0.0] * n
                    row[start + i] = sign
                    rows.append(tuple(row))
                    bounds.append(sign * (ends[i] if known is None else known[i]))
                    word = ">=" if side == "lower" else "<="
                    value = "" if known is None else f" {known[i]:g}"
                    reason = g.lower_reason if side == "lower" else g.upper_reason
                    text = f"must be {word}{value}" + (f" ({reason})" if reason else "")
                    messages.append(
                        f"{labels[i]} = {{q[{start + i}]!r}} {g.unit}: {text}"
                    )
                    strict.append(False)
            start += g.size
        for rule in rules:
            rows.append(tuple(float(a) for a in rule.coefficients))
            bounds.append(rule.bound)
            messages.append(rule.message)
            strict.append(bool(rule.strict))
        self.coefficients = tuple(rows)
        self.bounds = tuple(bounds)
        self.messages = tuple(messages)
        self.strict = tuple(strict)

    # --- layout ---------------------------------------------------------------------

    @property
    def concrete(self) -> bool:
        """Whether every range and bound is a concrete value (no model parameter is
        traced), so that the spec may be kept for the model."""
        values = [g.lower for g in self.groups] + [g.upper for g in self.groups]
        values += list(self.bounds)
        return all(isinstance(v, (np.ndarray, float, int, np.floating)) for v in values)

    @property
    def size(self) -> int:
        return sum(g.size for g in self.groups)

    def labels(self) -> list[tuple[str, str]]:
        """`(name, unit)` of each actuator, in actuation order."""
        return [(label, g.unit) for g in self.groups for label in g.labels()]

    def default(self) -> Float[Array, " actuators"]:
        if not self.groups:
            return jnp.zeros(0, jnp.result_type(float))
        return jnp.concatenate([jnp.asarray(g.default, jnp.result_type(float))
                                for g in self.groups])

    def box(self) -> tuple[Float[Array, " actuators"], Float[Array, " actuators"]]:
        """The groups' ranges, limits or sampling boxes alike."""
        if not self.groups:
            z = jnp.zeros(0, jnp.result_type(float))
            return z, z
        return (jnp.concatenate([g.lower for g in self.groups]),
                jnp.concatenate([g.upper for g in self.groups]))

    def from_groups(self, **values) -> Float[Array, " actuators"]:
        """$q$ from per-group values by name (`alpha=[...]`, `tension=[...]`; a group
        not given takes its default), checked. Raises `ValueError` naming a group the
        model does not have (as the command-line option `--name`), a wrong count, or
        the inadmissible value."""
        names = {g.name: g for g in self.groups}
        for name, value in values.items():
            if value is not None and name not in names:
                kinds = ", ".join(names) or "none"
                raise ValueError(
                    f"--{name}: this robot has no such actuation (its actuators: {kinds})"
                )
        parts = []
        for g in self.groups:
            value = values.get(g.name)
            if value is None:
                parts.append(np.asarray(g.default, dtype=float))
                continue
            value = np.asarray(value, dtype=float).reshape(-1)
            if value.shape != (g.size,):
                per = f" ({g.per})" if g.per else ""
                raise ValueError(
                    f"--{g.name}: expected {g.size} values{per}, got {value.shape[0]}"
                    + (f" {value.tolist()}" if value.size else "")
                )
            parts.append(value)
        q = jnp.asarray(np.concatenate(parts) if parts else np.zeros(0),
                        jnp.result_type(float))
        self.check(q)
        return q

    # --- admissibility ----------------------------------------------------------------

    def constraint_values(self, q) -> Float[Array, " rules"]:
        """$c(q) = A q - b$, admissible where every entry is $\\le 0$ (traceable)."""
        if not self.coefficients:
            return jnp.zeros((0,), jnp.result_type(q))
        A = jnp.asarray(np.asarray(self.coefficients), jnp.result_type(q))
        return A @ q - jnp.stack([jnp.asarray(b, A.dtype) for b in self.bounds])

    def is_admissible(self, q) -> Bool[Array, ""]:
        """Every limit and rule (traceable)."""
        c = self.constraint_values(q)
        strict = np.asarray(self.strict, dtype=bool)
        ok = jnp.where(jnp.asarray(strict), c < 0.0, c <= _TOL)
        return jnp.all(ok)

    def check(self, q) -> None:
        """Raise `ValueError` for a concrete inadmissible `q`: the shape, a non-finite
        entry, or the first rule it breaks, with the values named."""
        arr = np.asarray(q, dtype=float)
        n = self.size
        if arr.shape != (n,):
            layout = ", ".join(f"{g.name} ({g.size})" for g in self.groups)
            raise ValueError(
                f"actuation must have shape ({n},)"
                + (f" = [{layout}]" if layout else "") + f", got {arr.shape}"
            )
        values = [float(v) for v in arr]
        for label, v in zip((lab for lab, _ in self.labels()), values):
            if not math.isfinite(v):
                raise ValueError(f"{label} = {v!r}: must be finite (actuation {values})")
        if not self.messages:
            return
        c = np.asarray(self.coefficients) @ arr - np.asarray([float(b) for b in self.bounds])
        for j, message in enumerate(self.messages):
            if (c[j] >= 0.0) if self.strict[j] else (c[j] > _TOL):
                raise ValueError(message.format(q=values))


# Specs of models with concrete parameters, by model identity: building one costs
# ~0.1 ms (Table 5.1), several times the check it serves on every checked solve.
_SPECS: dict[int, tuple[weakref.ref, ActuationSpec]] = {}


def spec_of(model) -> ActuationSpec:
    """`model.actuation_spec`, built once per model object where its parameters are
    concrete (models are immutable; traced ones are rebuilt every time)."""
    key = id(model)
    entry = _SPECS.get(key)
    if entry is not None and entry[0]() is model:
        return entry[1]
    spec = model.actuation_spec
    if spec.concrete:
        try:
            ref = weakref.ref(model)
        except TypeError:
            return spec
        _SPECS[key] = (ref, spec)
        weakref.finalize(model, _SPECS.pop, key, None)
    return spec


__all__ = [
    "ActuationSpec",
    "ActuatorGroup",
    "Rule",
    "concrete",
    "is_concrete",
    "numpy_if_concrete",
    "spec_of",
]
