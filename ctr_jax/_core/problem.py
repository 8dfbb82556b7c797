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
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from .._custom_types import Actuation, Mat3, State, Unknowns, Vec3
from .._load import Load
from .actuation import ActuationSpec, ActuatorGroup, concrete, numpy_if_concrete, spec_of
from .state import StateLayout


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


class Event(NamedTuple):
    """What sits at one interior breakpoint, handed to a model's `jump`.

    The core lists the interior breakpoints as the model's own transitions
    ([`AbstractRobotModel.transitions`][], in the model's order) followed by the load's
    point loads, sorts that list once per solve ([`Events`][]), and tells `jump` at
    breakpoint `index` which entry of the list it is: `transition[j]` is true where the
    model's transition `j` sits here, `point_load[i]` where the load's point load `i`
    does; `passed[j]` where transition `j` sat at an earlier breakpoint (a part of the
    robot that has ended: ask this, not the arc length, which ties at a shared
    breakpoint). Two candidates at one arc length are two breakpoints (a zero-length
    segment between them), so each is applied exactly once, transitions first.
    """

    index: int | Int[Array, ""]  # k, 1 <= k < K (traced when the model scans segments)
    which: Int[Array, ""]
    passed: Bool[Array, " transitions"]  # transitions at earlier breakpoints
    num_transitions: int
    num_point_loads: int

    @property
    def transition(self) -> Bool[Array, " transitions"]:
        return self.which == jnp.arange(self.num_transitions)

    @property
    def point_load(self) -> Bool[Array, " points"]:
        return self.which - self.num_transitions == jnp.arange(self.num_point_loads)

    def point_wrench(self, load: Load) -> tuple[Vec3, Vec3]:
        """Force and moment of the point load at this breakpoint (global frame; zero
        where a transition sits)."""
        zero = jnp.zeros(3, load.tip_force.dtype)
        if not self.num_point_loads:
            return zero, zero
        hit = self.point_load[:, None]
        return (jnp.sum(jnp.where(hit, load.point_forces, 0.0), axis=0),
                jnp.sum(jnp.where(hit, load.point_moments, 0.0), axis=0))


class Events(eqx.Module):
    """The order of a solve's interior breakpoints: `order[k - 1]` is the position, in
    [model transitions, point loads], of interior breakpoint `k`. One per solve (a
    pytree: batched solves map it)."""

    order: Int[Array, " interior"]
    rank: Int[Array, " interior"]  # the inverse permutation: candidate -> position
    num_transitions: int = eqx.field(static=True)
    num_point_loads: int = eqx.field(static=True)

    def at(self, k) -> Event:
        passed = self.rank[: self.num_transitions] < k - 1
        return Event(k, self.order[k - 1], passed, self.num_transitions,
                     self.num_point_loads)


class AbstractRobotModel(eqx.Module):
    """A continuum-robot model as a shooting problem.

    Subclasses declare the state (its size and its named blocks), the right-hand side,
    the proximal and distal boundary conditions and the segment breakpoints. The generic
    core ([`ctr_jax.solve`][]) integrates, shoots, and differentiates any subclass.

    Physical parameters are array fields (differentiable, batchable); counts and
    choices are static fields.
    """

    scan_segments: ClassVar[bool] = False
    """Integrate all segments in one `lax.scan` (much faster to compile). A model that
    sets it receives a traced `Segment.index` and a traced `event.index` in `jump`, so it must
    not branch on them in Python."""

    # --- structure -------------------------------------------------------------------

    @property
    @abc.abstractmethod
    def num_states(self) -> int:
        """Length of the flat state vector $y$ (pose included)."""

    @property
    def state_layout(self) -> StateLayout:
        """The named blocks of $y$ at static offsets ([`StateLayout`][]), with
        `state_layout.size == num_states`: how the model, its outputs and a model
        composed on it (`state_layout.extended(...)`) read the state. Default: one block
        `state` of `num_states` entries (a state without names)."""
        return StateLayout(state=self.num_states)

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

    # --- segments and events: declared by the model, merged and sorted by the core ------

    clip_breakpoints: ClassVar[bool] = False
    """Clip the interior breakpoints to $[0, \\ell]$ (a model whose transitions and
    point loads can pass its tip, as the tubes' do when the tip retracts)."""

    def transitions(self, q: Actuation) -> Float[Array, " transitions"]:
        """Arc lengths of the model's own interior transitions (section ends, tube
        transitions and ends, tendon ends): a fixed number, in a fixed order, which
        `jump` reads back from its [`Event`][]. Default: none."""
        del q
        return jnp.zeros(0)

    def arc_length(self, q: Actuation) -> Float[Array, ""]:
        """$\\ell$, the distal end (may depend on $q$). Needed by the default
        `breakpoints`."""
        raise NotImplementedError(
            f"{type(self).__name__} declares neither arc_length nor breakpoints"
        )

    def num_point_loads(self, load: Load) -> int:
        """How many of the load's point loads enter the model (static). Default: all."""
        return load.num_point_loads

    def interior_candidates(self, q: Actuation, load: Load) -> Float[Array, " interior"]:
        """[transitions, point-load arc lengths], unsorted (clipped to $[0, \\ell]$ if
        `clip_breakpoints`)."""
        parts = [jnp.asarray(self.transitions(q))]
        if self.num_point_loads(load):
            parts.append(load.point_arc_lengths)
        interior = jnp.concatenate(parts)
        if self.clip_breakpoints:
            interior = jnp.clip(interior, 0.0, self.arc_length(q))
        return interior

    def breakpoints(self, q: Actuation, load: Load) -> Float[Array, " segments+1"]:
        """Sorted arc lengths $s_0 \\le s_1 \\le \\dots \\le s_K$ (may depend on $q$).
        Default: $0$, the sorted interior candidates, `arc_length(q)`."""
        ell = jnp.asarray(self.arc_length(q))
        interior = jnp.sort(self.interior_candidates(q, load)).astype(ell.dtype)
        return jnp.concatenate([jnp.zeros((1,), ell.dtype), interior, ell[None]])

    def events(self, q: Actuation, load: Load) -> Events:
        """Which candidate each interior breakpoint is (the sort of `breakpoints`).

        A model that lists its breakpoints itself (overrides `breakpoints` and declares
        no `transitions`) gets events that name nothing: `event.index` only, no
        transition or point load."""
        interior = self.interior_candidates(q, load)
        points = self.num_point_loads(load)
        count = self.num_segments(load) - 1
        if interior.shape[0] != count:
            return Events(jnp.full((count,), -1), jnp.zeros(0, int), 0, 0)
        order = jnp.argsort(interior)
        return Events(order, jnp.argsort(order), interior.shape[0] - points, points)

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

    def jump(self, event: Event, s, y: State, q: Actuation, load: Load) -> State:
        """The state just after an interior breakpoint (`event.index` = k, 1 ≤ k < K)
        from the state just before it: point loads, tube ends and other transition
        conditions; `event` says which transition or point load sits there. Default:
        continuous."""
        del event, s, q, load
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

    # --- actuation: declared once, read by every user (see `_core/actuation.py`) ---------

    @property
    def actuation_spec(self) -> ActuationSpec:
        """The actuation as data: named groups with units, ranges and defaults, and
        linear admissibility rules ([`ActuationSpec`][]). The methods below read it;
        models with actuators declare it. Default: no actuators, or one generic group
        `q1, q2, …` ranging over `actuation_bounds` where a model overrides that, else
        unbounded."""
        n = self.num_actuators
        if n == 0:
            return ActuationSpec(())
        if type(self).actuation_bounds is not AbstractRobotModel.actuation_bounds:
            lo, hi = (numpy_if_concrete(b) for b in self.actuation_bounds())
            limits = "both"
        else:
            lo, hi, limits = np.full(n, -np.inf), np.full(n, np.inf), "none"
        group = ActuatorGroup("q", "", lo, hi, np.zeros(n), limits=limits, label="q{i}")
        return ActuationSpec((group,))

    def default_actuation(self) -> Actuation:
        """The actuation used when none is given (the robot at rest): the groups'
        defaults."""
        return spec_of(self).default()

    def check_structure(self) -> None:
        """Raise `ValueError` where the model's static structure no longer matches its
        data: a model changed with `eqx.tree_at` after construction in a way that would
        change its segments (e.g. a tendon moved to end before the tip). Called by
        [`check_inputs`][ctr_jax.check_inputs] and `solve_batch`; concrete values only.
        Default: nothing to check."""

    def check_actuation(self, q) -> None:
        """Raise `ValueError` (naming the value) for an inadmissible concrete actuation:
        the shape, a non-finite entry, the first limit or rule of `actuation_spec` it
        breaks. Called outside `jit` by the command line and by user-facing helpers."""
        spec_of(self).check(q)

    def actuation_from_options(self, **values) -> Actuation:
        """The actuation vector from values per actuator group, by the group's name
        (`alpha=` rad and `beta=` m, one per tube; `tension=` N, one per tendon; …; a
        group not given takes its default; `None` is not given). Raises `ValueError`
        naming a group the model does not have, a wrong count, or the inadmissible
        value."""
        return spec_of(self).from_groups(**values)

    def plot_layers(self, solution) -> list[tuple[str, Float[Array, "nodes 3"]]]:
        """Curves to draw for a solution, as (label, positions) pairs. Default: the
        backbone. Models add tubes, tendon paths, …"""
        return [("backbone", solution.position)]

    def describe(self) -> dict:
        """A JSON-ready summary of the robot for reports."""
        return {"type": type(self).__name__}

    def actuator_labels(self) -> list[tuple[str, str]]:
        """`(name, SI unit)` of each actuator, in actuation order, for reports (the
        Jacobian's columns are per unit of these)."""
        return spec_of(self).labels()

    # --- actuation space (workspace sampling, control) -----------------------------------

    def actuation_bounds(self) -> tuple[Actuation, Actuation]:
        """Lower and upper bounds of each actuator (a box around the admissible set, for
        sampling): the groups' ranges. Raises `NotImplementedError` where a range is
        unbounded (tendon tensions have no upper limit)."""
        lo, hi = spec_of(self).box()
        known = [concrete(b) for b in (lo, hi)]
        # Traced ranges are finite by construction (an infinite range is a constant).
        if all(k is not None for k in known) and not np.all(np.isfinite(np.concatenate(known))):
            raise NotImplementedError(
                f"{type(self).__name__} declares no bounds for every actuator"
            )
        return lo, hi

    def actuation_from_unit(self, unit: Float[Array, " actuation"]) -> Actuation:
        """Map a point of the unit cube $[0, 1]^{n_q}$ onto an admissible actuation
        (for workspace sampling). Default: affine onto `actuation_bounds`; models whose
        admissible set is not a box (the ordered β of concentric tubes) override it."""
        lo, hi = self.actuation_bounds()
        return lo + unit * (hi - lo)

    def is_admissible(self, q: Actuation) -> Bool[Array, ""]:
        """Whether `q` satisfies every limit and rule of `actuation_spec` (traceable;
        the rules of `check_actuation`)."""
        return spec_of(self).is_admissible(q)

    def actuation_constraints(self, q: Actuation) -> Float[Array, " constraints"]:
        """The same limits and rules as values $c(q) \\le 0$ (traceable; for
        controllers' joint-limit handling, `ctr_jax.control`)."""
        return spec_of(self).constraint_values(q)
