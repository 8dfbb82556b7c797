"""The one problem form every static model takes (dissertation, eq. 5.1–5.3).

    g' = g ξ̂(y, g),  y' = f(s, y, g, q, w)        on segments [s_k, s_{k+1}]
    g(0) = H(y_u, q, w),  y_k(0) = h(y_u, q, w)     proximal conditions
    b(y(ℓ), g(ℓ), q, w) = 0                         distal conditions

A model carries the pose inside its flat state vector (so the core integrates one
array) and tells the core how to read it back with `pose`.
"""

import abc
from typing import ClassVar, NamedTuple

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float

from .._custom_types import Actuation, Mat3, State, Unknowns, Vec3
from .._load import Load


class Segment(NamedTuple):
    """One integration segment $[s_k, s_{k+1}]$ handed to a model's vector field.

    `index` is a Python int (static); `start` and `end` are traced arc lengths, so a
    model that needs to know "which section am I in" looks at the segment's midpoint
    rather than its index, and segments may reorder under `jax.vmap`.
    """

    index: int
    start: Float[Array, ""]
    end: Float[Array, ""]

    @property
    def midpoint(self) -> Float[Array, ""]:
        return 0.5 * (self.start + self.end)


class AbstractRobotModel(eqx.Module):
    """A continuum-robot model as a shooting problem.

    Subclasses declare the state layout, the right-hand side, the proximal and distal
    boundary conditions and the segment breakpoints. The generic core
    ([`ctr_jax.solve`][]) integrates, shoots, and differentiates any subclass.

    Physical parameters are array fields (differentiable, batchable); counts and
    choices are static fields.
    """

    scan_segments: ClassVar[bool] = False
    """Integrate all segments in one `lax.scan` (much faster to compile). A model that
    sets it receives a traced `Segment.index` and a traced `k` in `jump`, so it must
    not branch on them in Python."""

    # --- structure -------------------------------------------------------------------

    @property
    @abc.abstractmethod
    def num_states(self) -> int:
        """Length of the flat state vector $y$ (pose included)."""

    @property
    @abc.abstractmethod
    def num_unknowns(self) -> int:
        """Length of $y_u(0)$, the unknown initial values found by shooting."""

    @property
    @abc.abstractmethod
    def num_actuators(self) -> int:
        """Length of the actuation vector $q$."""

    @abc.abstractmethod
    def num_segments(self, load: Load) -> int:
        """Number of integration segments (static; may depend on the load's structure)."""

    # --- the problem -------------------------------------------------------------------

    @abc.abstractmethod
    def breakpoints(self, q: Actuation, load: Load) -> Float[Array, " segments+1"]:
        """Sorted arc lengths $s_0 \\le s_1 \\le \\dots \\le s_K$ (may depend on $q$)."""

    @abc.abstractmethod
    def initial_state(self, unknowns: Unknowns, q: Actuation, load: Load) -> State:
        """The proximal map: $y(s_0)$ from $y_u$, $q$ and $w$ (eq. 5.2)."""

    @abc.abstractmethod
    def vector_field(
        self, s, y: State, q: Actuation, load: Load, segment: Segment
    ) -> State:
        """$dy/ds$ on `segment` (eq. 5.1)."""

    # --- optional: a batch-last kernel ----------------------------------------------------

    @property
    def has_rows_kernel(self) -> bool:
        """Whether the model writes its vector field on rows (`segment_data` and
        `vector_field_rows`), which lets [`ctr_jax.solve_batch`][] integrate a batch
        with the batch as the last axis of every state entry. Default: no."""
        return False

    def segment_data(self, q: Actuation, load: Load, segment: Segment):
        """Whatever `vector_field_rows` needs that is constant on `segment` (a pytree of
        arrays, for one sample; the core maps it over a batch with the batch last)."""
        raise NotImplementedError

    def vector_field_rows(self, s, y: list, data) -> list:
        """`vector_field` on the entries of the state: `y` is a list of `num_states`
        arrays of one shape (`(batch,)` in a batch-last integration), `s` the arc length
        of that shape and `data` from `segment_data`. Elementwise code only: each
        stage then runs as a few fused kernels over the batch."""
        raise NotImplementedError

    def jump(self, k: int, s, y: State, q: Actuation, load: Load) -> State:
        """The state just after interior breakpoint `k` (1 ≤ k < K) from the state just
        before it: point loads, tube ends and other transition conditions. Default:
        continuous."""
        del k, s, q, load
        return y

    @abc.abstractmethod
    def residual(self, y_end: State, q: Actuation, load: Load) -> Unknowns:
        """The distal conditions $b(y(\\ell), q, w)$, zero at a solution (eq. 5.3)."""

    @abc.abstractmethod
    def pose(self, y: State) -> tuple[Vec3, Mat3]:
        """Position $p$ and rotation $R$ stored in the state."""

    # --- hooks with sensible defaults ----------------------------------------------------

    def stability_coordinates(self, s, states, tangents, q: Actuation, load: Load):
        """The configuration part of state perturbations, for
        [`ctr_jax.stability`][] (the conjugate-point test of the second variation).

        `s` (nodes,), `states` (nodes, num_states) and `tangents` (nodes, num_states,
        k): k perturbations of a dense solution. Returns shape (nodes, num_unknowns,
        k): each perturbation's configuration at every node (positions and rotation
        angles for a rod, tube angles for concentric tubes), in coordinates dual to
        the rows of `residual` by virtual work (so the tip compliance they give is
        symmetric for conservative loads) and in the same order, and, for parts of the
        robot that end before the tip (a tube end), frozen at their value where they
        end. Models that do not declare it have no stability report."""
        raise NotImplementedError(
            f"{type(self).__name__} declares no stability coordinates"
        )

    def stability_model(self) -> "AbstractRobotModel":
        """The model whose equilibrium [`ctr_jax.stability`][] classifies in place of
        this one. Default: itself. A model with a pointwise constraint that makes the
        clamped-clamped test degenerate (an inextensible rod: a straight one cannot
        move its end along its axis) returns its unconstrained counterpart, whose
        critical loads differ by the constraint's order (here $P/EA$). It is
        linearised at this model's unknowns (which must mean the same in both)."""
        return self

    def residual_scale(self, q: Actuation, load: Load) -> Unknowns:
        """Characteristic size of each residual entry; convergence is judged on
        `residual / residual_scale` (dimensionless). Default: ones."""
        del q, load
        return jnp.ones(self.num_unknowns)

    def initial_guess(self, q: Actuation, load: Load) -> Unknowns:
        """Cold-start guess for $y_u(0)$. Default: zeros."""
        del q, load
        return jnp.zeros(self.num_unknowns)

    def homotopy(
        self, q: Actuation, load: Load, fraction, path=0
    ) -> tuple[Actuation, Load]:
        """The problem a fraction of the way from an easy one (`fraction = 0`) to the
        one asked for (`fraction = 1`); the solver follows it when Newton fails from the
        given guess. `path` (a traced integer in `[0, num_homotopy_paths)`) picks one of
        several such paths: when continuation along one fails (a fold: the branch
        followed ends before the target), the solver starts again along the next.
        Default: one path, scale the external load, keep the actuation."""
        del path
        return q, load.scaled(fraction)

    @property
    def num_homotopy_paths(self) -> int:
        """How many continuation paths `homotopy` offers (static). Default 1."""
        return 1

    def default_integrator(self):
        """The integrator used when none is given: the cheapest fixed-step setting that
        keeps the tip within about 1 µm of a converged reference on this model's typical
        configurations. Default: 16 RK4 steps per segment; models override it from their
        geometry (see `benchmarks/accuracy.py` for the measurements behind each rule)."""
        from .integrate import FixedStep

        return FixedStep()

    def default_actuation(self) -> Actuation:
        """The actuation used when none is given (the robot at rest)."""
        return jnp.zeros(self.num_actuators)

    def check_actuation(self, q) -> None:
        """Raise `ValueError` (naming the value) for an inadmissible concrete actuation.
        Called outside `jit` by the command line and by user-facing helpers."""
        q = jnp.asarray(q)
        if q.shape != (self.num_actuators,):
            raise ValueError(
                f"actuation must have shape ({self.num_actuators},), got {q.shape}"
            )

    def actuation_from_options(
        self, *, alpha=None, beta=None, tension=None
    ) -> Actuation:
        """The actuation vector from command-line style options: `alpha` (rad, one per
        tube), `beta` (m, one per tube), `tension` (N, one per tendon). Models that take
        some of them override this; the default takes none. Raises `ValueError` naming
        the option that does not apply or the value that is inadmissible."""
        for name, value in (("alpha", alpha), ("beta", beta), ("tension", tension)):
            if value is not None:
                raise ValueError(
                    f"--{name}: a {type(self).__name__} has no such actuation"
                )
        return self.default_actuation()

    def plot_layers(self, solution) -> list[tuple[str, Float[Array, "nodes 3"]]]:
        """Curves to draw for a solution, as (label, positions) pairs. Default: the
        backbone. Models add tubes, tendon paths, …"""
        return [("backbone", solution.position)]

    def describe(self) -> dict:
        """A JSON-ready summary of the robot for reports."""
        return {"type": type(self).__name__}

    def actuator_labels(self) -> list[tuple[str, str]]:
        """`(name, SI unit)` of each actuator, in actuation order, for reports (the
        Jacobian's columns are per unit of these). Default `("q1", "")`, …"""
        return [(f"q{i + 1}", "") for i in range(self.num_actuators)]

    # --- actuation space (workspace sampling, control) -----------------------------------

    def actuation_bounds(self) -> tuple[Actuation, Actuation]:
        """Lower and upper bounds of each actuator (a box around the admissible set).
        Models with actuators override this."""
        if self.num_actuators == 0:
            return jnp.zeros(0), jnp.zeros(0)
        raise NotImplementedError(f"{type(self).__name__} declares no actuation bounds")

    def actuation_from_unit(self, unit: Float[Array, " actuation"]) -> Actuation:
        """Map a point of the unit cube $[0, 1]^{n_q}$ onto an admissible actuation
        (for workspace sampling). Default: affine onto `actuation_bounds`; models whose
        admissible set is not a box (the ordered β of concentric tubes) override it."""
        lo, hi = self.actuation_bounds()
        return lo + unit * (hi - lo)

    def is_admissible(self, q: Actuation) -> Bool[Array, ""]:
        """Whether `q` satisfies the actuation constraints (traceable). Default: inside
        `actuation_bounds`."""
        lo, hi = self.actuation_bounds()
        return jnp.all((q >= lo) & (q <= hi))
