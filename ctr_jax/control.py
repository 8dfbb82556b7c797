"""Resolved-rate control and teleoperation (dissertation section 5.3).

A quasi-static inverse-kinematics controller: at every loop iteration the model is
solved at the current actuation (a warm [`realtime_solver`][] call: tip pose, body
Jacobian, compliance), the pose error to the commanded frame is turned into a
body twist (eq. 5.30), and one damped-least-squares step (eq. 5.28)

$$\\Delta q = \\Big(J^T W_0 J + \\sum_i W_i\\Big)^{-1}\\Big(J^T W_0 \\xi_0 + \\sum_i W_i v_i\\Big)$$

moves the actuators. It works for any model with actuators (concentric tubes, tendons,
rods with tip moments): the model supplies its Jacobian, the terms supply damping,
joint-limit avoidance or anything of the user's.

```python
ctrl = ctr_jax.control.ResolvedRates.for_robot(robot)      # weights of eqs. 5.32-5.33
state = ctrl.init(q0)
state, info = ctrl.step(state, p_command, R_command)       # jittable, one iteration
```

Units are the dissertation's: metres and radians. Twists are $[v; \\omega]$.
"""

from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float

from ._core.integrate import AbstractIntegrator, ModelDefault
from ._core.problem import AbstractRobotModel
from ._core.shooting import Newton
from ._core.solve import DEFAULT_NEWTON
from ._load import Load
from .lie import exp_so3, log_so3, vee
from .realtime import RealtimeResult, realtime_solver

# --- the damped-least-squares step ----------------------------------------------------


def _as_matrix(w, n):
    w = jnp.asarray(w)
    if w.ndim == 0:
        return w * jnp.eye(n)
    if w.ndim == 1:
        return jnp.diag(w)
    return w


def dls_step(
    jacobian: Float[Array, "6 n"],
    twist: Float[Array, " 6"],
    tracking_weight: Float[Array, "6 6"] | Float[Array, " 6"],
    terms: tuple = (),
) -> Float[Array, " n"]:
    """The actuator step of eq. 5.28,
    $(J^T W_0 J + \\sum W_i)^{-1}(J^T W_0 \\xi_0 + \\sum W_i v_i)$, by a Cholesky
    solve (never an explicit inverse).

    **Arguments:**

    - `jacobian`: $J$ (6, n), in the frame of `twist` (the body Jacobian for the step
      error of eq. 5.30).
    - `twist`: $\\xi_0$ (6,), the desired displacement $[v; \\omega]$.
    - `tracking_weight`: $W_0$, a (6, 6) matrix or its diagonal.
    - `terms`: pairs $(W_i, v_i)$ ((n, n) or diagonal (n,), and (n,)). With no term,
      $J^T W_0 J$ must be positive definite.

    **Returns:** $\\Delta q$ (n,). NaN when the system is not positive definite.
    """
    J = jnp.asarray(jacobian)
    n = J.shape[1]
    W0 = _as_matrix(tracking_weight, 6)
    A = J.T @ W0 @ J
    b = J.T @ (W0 @ jnp.asarray(twist))
    for W, v in terms:
        W = _as_matrix(W, n)
        A = A + W
        b = b + W @ jnp.asarray(v)
    A = 0.5 * (A + A.T)
    c, low = jax.scipy.linalg.cho_factor(A, lower=True)
    return jax.scipy.linalg.cho_solve((c, low), b)


def pose_error(p_p, R_p, p_c, R_c) -> Float[Array, " 6"]:
    """The step error of eq. 5.30, $\\xi_0 = (g_p^{-1} g_c - I)^\\vee$: the first-order
    twist from the predicted frame $g_p = (R_p, p_p)$ to the commanded frame
    $g_c = (R_c, p_c)$, in coordinates of $g_p$. $v = R_p^T (p_c - p_p)$;
    $\\omega$ is the vee of the skew part of $R_p^T R_c - I$ (exact to first order)."""
    v = R_p.T @ (p_c - p_p)
    D = R_p.T @ R_c
    return jnp.concatenate([v, vee(0.5 * (D - D.T))])


def dissertation_weights(num_tubes: int):
    """$W_0$ (eq. 5.32) and $W_1$ (eq. 5.33, as corrected in the design notes) for a
    concentric-tube robot with actuation $[\\alpha_1..\\alpha_n, \\beta_1..\\beta_n]$:
    1 mm of tip error weighs as much as 2° ($W_0$ = diag(10⁶ ×3, (90/π)² ×3)); 3° of
    tube rotation is damped as much as 1 mm of translation, ×40
    ($W_1 = 40$ diag((60/π)² per α, 10⁶ per β)). Returns their diagonals."""
    W0 = jnp.array([1e6] * 3 + [(90.0 / np.pi) ** 2] * 3)
    W1 = 40.0 * jnp.array([(60.0 / np.pi) ** 2] * num_tubes + [1e6] * num_tubes)
    return W0, W1


def _unit_damping(model, load, W0, integrator=None):
    """$\\mathrm{diag}(J^T W_0 J)$ with the body Jacobian at the default actuation: the
    tracking weight of each actuator's own tip motion (floored at 1e-12 of the largest,
    so an actuator that moves nothing still gets some damping)."""
    from ._jacobians import jacobians

    options = {} if integrator is None else {"integrator": integrator}
    jac = jacobians(model, model.default_actuation(), Load() if load is None else load,
                    **options)
    if not bool(jac.converged):
        raise ValueError(f"{type(model).__name__} does not converge at its default "
                         f"actuation; pass the damping terms yourself")
    d = jnp.sum(W0[:, None] * jac.body_jacobian**2, axis=0)
    return jnp.maximum(d, 1e-12 * jnp.max(d))


# --- terms ----------------------------------------------------------------------------


class AbstractTerm(eqx.Module):
    """One $(W_i, v_i)$ term of eq. 5.27: `term(model, q) -> (W, v)`."""

    def __call__(self, model, q):
        raise NotImplementedError


class Damping(AbstractTerm):
    """$W_1$ with $v_1 = 0$: penalises large actuator steps (bounded steps near a
    singularity). `weight`: (n,) diagonal or (n, n)."""

    weight: Array

    def __call__(self, model, q):
        return self.weight, jnp.zeros_like(q)


def actuation_constraints(model, q) -> Float[Array, " m"]:
    """Values $c(q)$ of the model's actuation constraints, admissible where every
    entry is ≤ 0. The model's `actuation_constraints` when it has one (concentric tubes:
    the ordering of the β), else its `actuation_bounds` as a box, else none."""
    own = getattr(model, "actuation_constraints", None)
    if callable(own):
        return own(q)
    try:
        lo, hi = model.actuation_bounds()
    except NotImplementedError:
        return jnp.zeros((0,), q.dtype)
    return jnp.concatenate([lo - q, q - hi])


class JointLimits(AbstractTerm):
    """Joint-limit avoidance: $v$ = the negative gradient of a barrier on the actuation
    constraints (eq. 5.27's avoidance term), scaled to a step of at most `margin`.

    The barrier is $\\Phi(q) = \\tfrac12\\sum_j \\max(0, 1 + c_j(q)/\\delta)^2$: zero
    farther than `margin` $\\delta$ from every constraint, growing as one is approached.
    `weight`: (n,) diagonal of $W$; `margin`: $\\delta$ in the constraints' units
    (metres for tube translations)."""

    weight: Array
    margin: float = 2e-3

    def __call__(self, model, q):
        def barrier(q):
            c = actuation_constraints(model, q)
            return 0.5 * jnp.sum(jnp.maximum(0.0, 1.0 + c / self.margin) ** 2)

        g = jax.grad(barrier)(q)
        size = jnp.linalg.norm(g)
        v = -self.margin * g / jnp.maximum(size, 1.0)
        return self.weight, v


class CustomTerm(AbstractTerm):
    """A user's own term: `fn(model, q) -> (W, v)`."""

    fn: Callable = eqx.field(static=True)

    def __call__(self, model, q):
        return self.fn(model, q)


def admissible_step(model, q, dq, *, halvings: int = 20):
    """`q + t dq` with the largest $t \\in [0, 1]$ that keeps every actuation constraint
    satisfied (exact for linear constraints, such as the β ordering of concentric tubes
    and boxes; bisection otherwise). Returns `(q_new, t)`; `t = 0` keeps `q`."""
    c0 = actuation_constraints(model, q)
    if c0.shape[0] == 0:
        return q + dq, jnp.ones((), q.dtype)
    c1 = actuation_constraints(model, q + dq)
    # Linear constraints: c(q + t dq) = c0 + t (c1 - c0) <= 0.
    rate = c1 - c0
    limit = jnp.where(rate > 0, -jnp.minimum(c0, 0.0) / jnp.where(rate > 0, rate, 1.0), 1.0)
    t = jnp.clip(jnp.min(jnp.concatenate([limit, jnp.ones(1, q.dtype)])), 0.0, 1.0)

    def ok(t):
        return jnp.all(actuation_constraints(model, q + t * dq) <= 1e-12)

    def halve(_, t):
        return jnp.where(ok(t), t, 0.5 * t)

    t = jax.lax.fori_loop(0, halvings, halve, t)
    t = jnp.where(ok(t), t, 0.0)
    return q + t * dq, t


# --- the controller -------------------------------------------------------------------


class ControllerState(eqx.Module):
    """Where the loop stands: the actuation `q` and the model's solution there
    (`solution`: a [`RealtimeResult`][] with pose, J, C and the warm start), the tip
    wrench it was solved with, and how many steps were refused so far."""

    q: Array
    tip_wrench: Array
    solution: RealtimeResult
    refused: Array


class StepInfo(eqx.Module):
    """What one loop iteration did.

    - `accepted`: the new actuation was taken. When false, the last good actuation is
      kept (never a NaN command), and the flags say why:
    - `converged`: the solve at the candidate actuation converged;
    - `snapped`: the equilibrium jumped (tip moved far more than $J \\Delta q$
      predicts) or changed stability (the shooting Jacobian's determinant changed sign);
    - `position_error` (m), `angle_error` (rad): from the pose after the iteration to
      the commanded frame;
    - `step`: $\\Delta q$ applied (zero when refused); `limited`: the fraction of the DLS
      step the actuation constraints allowed.
    """

    accepted: Bool[Array, ""]
    converged: Bool[Array, ""]
    snapped: Bool[Array, ""]
    position_error: Float[Array, ""]
    angle_error: Float[Array, ""]
    step: Array
    limited: Float[Array, ""]


class ResolvedRates(eqx.Module):
    """Damped-least-squares resolved-rate control of any model with actuators.

    **Arguments:**

    - `model`, `load`: the robot and its known load (its tip wrench can change per
      step, see [`step`][]).
    - `tracking_weight`: $W_0$, diagonal (6,) or (6, 6); `terms`: the $(W_i, v_i)$
      terms ([`Damping`][], [`JointLimits`][], [`CustomTerm`][]).
    - `snap_tolerance`: absolute tip-displacement mismatch (m) beyond
      `snap_relative` × the predicted displacement that counts as a snap.
    - `max_tip_step`: the largest tip translation (m) one iteration may ask for, as
      predicted by $J\\Delta q$ (the DLS step is scaled down to it; default 5 mm, i.e.
      1.25 m/s at 250 Hz; `None`: no limit). It keeps each step inside the region where
      the linear prediction, and so the snap guard, is meaningful: after the command
      has run ahead (refused steps, a clutch), the loop catches up in steps instead
      of one large jump of the actuators.
    - `integrator`, `newton`: as for [`ctr_jax.solve`][].

    [`for_robot`][] builds one with the dissertation's weights.
    """

    model: AbstractRobotModel
    load: Load
    tracking_weight: Array
    terms: tuple
    snap_tolerance: float
    snap_relative: float
    max_tip_step: float
    solver: Callable = eqx.field(static=True)

    def __init__(
        self,
        model,
        load=None,
        *,
        tracking_weight,
        terms=(),
        snap_tolerance: float = 2e-3,
        snap_relative: float = 3.0,
        max_tip_step: float | None = 5e-3,
        integrator: AbstractIntegrator = ModelDefault(),
        newton: Newton = DEFAULT_NEWTON,
    ):
        self.model = model
        self.load = Load() if load is None else load
        self.tracking_weight = jnp.asarray(tracking_weight)
        self.terms = tuple(terms)
        self.snap_tolerance = snap_tolerance
        self.snap_relative = snap_relative
        if max_tip_step is not None and not (max_tip_step > 0):
            raise ValueError(f"max_tip_step must be positive (m) or None, got {max_tip_step!r}")
        self.max_tip_step = float("inf") if max_tip_step is None else float(max_tip_step)
        self.solver = realtime_solver(model, self.load, integrator=integrator, newton=newton)

    @classmethod
    def for_robot(cls, model, load=None, *, position_only: bool = False,
                  damping: float = 40.0, **kwargs):
        """The controller of 5.3.2: $W_0$ of eq. 5.32 (rotation weights zero with
        `position_only`), damping $W_1$ of eq. 5.33 for concentric tubes (3° of tube
        rotation damped as much as 1 mm of translation, times `damping`, 40 in the
        dissertation's 250 Hz teleoperation; for another model, 10⁶ × `damping` per
        actuator unit), and joint-limit avoidance on the model's actuation constraints.

        With the factor 40 each iteration removes about 1/40 of a translation error (a
        smooth 0.16 s time constant at 250 Hz); `damping=1` halves it per iteration,
        for offline tracking with few iterations per pose.

        For other models (tendon tensions, tip moments) there is no published unit
        equivalence: each actuator is damped by `damping` times the tracking weight of
        the tip motion it causes, $W_{1,jj} = \\text{damping}\\,(J^T W_0 J)_{jj}$ with
        the body Jacobian at the model's default actuation (one solve here), so that
        `damping=1` again halves a tracking error per iteration along one actuator."""
        if hasattr(model, "num_tubes"):
            W0, W1 = dissertation_weights(model.num_tubes)
            W1 = W1 * (damping / 40.0)
            if position_only:
                W0 = W0.at[3:].set(0.0)
        else:
            W0, _ = dissertation_weights(0)
            if position_only:
                W0 = W0.at[3:].set(0.0)
            W1 = damping * _unit_damping(model, load, W0, kwargs.get("integrator"))
        terms = kwargs.pop("terms", (Damping(W1), JointLimits(0.25 * W1)))
        return cls(model, load, tracking_weight=W0, terms=terms, **kwargs)

    def init(self, q0, tip_wrench=None) -> ControllerState:
        """Solve at `q0` (cold) and start the loop there. Raises if it does not
        converge."""
        q0 = jnp.asarray(q0, float)
        w = self.load.tip_wrench if tip_wrench is None else jnp.asarray(tip_wrench, float)
        guess = self.model.initial_guess(q0, self.load.with_tip_wrench(w))
        out = self.solver(q0, w, guess)
        if not bool(out.converged):
            from ._core.solve import solve

            sol = solve(self.model, q0, self.load.with_tip_wrench(w), dense=False)
            if not bool(sol.converged):
                raise ValueError(f"the model does not converge at the initial actuation {q0}")
            out = self.solver(q0, w, sol.unknowns)
        return ControllerState(q=q0, tip_wrench=w, solution=out, refused=jnp.asarray(0))

    def step(self, state: ControllerState, p_command, R_command, tip_wrench=None):
        """One loop iteration toward the commanded frame `(R_command, p_command)`:
        DLS step from the current solution, actuation constraints enforced, a warm
        solve at the new actuation, the snap guard. Jittable (`eqx.filter_jit`).
        Returns `(new_state, StepInfo)`."""
        sol = state.solution
        w = state.tip_wrench if tip_wrench is None else jnp.asarray(tip_wrench)
        xi = pose_error(sol.tip_position, sol.tip_rotation, jnp.asarray(p_command),
                        jnp.asarray(R_command))
        values = tuple(term(self.model, state.q) for term in self.terms)
        dq = dls_step(sol.body_jacobian, xi, self.tracking_weight, values)
        dq = jnp.where(jnp.all(jnp.isfinite(dq)), dq, 0.0)
        Jv = sol.spatial_jacobian

        def predicted(dq):
            return Jv[:3] @ dq + jnp.cross(Jv[3:] @ dq, sol.tip_position)

        size = jnp.linalg.norm(predicted(dq))
        dq = dq * jnp.minimum(1.0, self.max_tip_step / jnp.maximum(size, 1e-300))
        q_new, t = admissible_step(self.model, state.q, dq)
        dq = q_new - state.q
        new = self.solver(q_new, w, sol.unknowns, sol.newton_jacobian)
        # Snap guard: the tip moved as the Jacobian predicts, and the equilibrium kept
        # its stability (no sign change of the shooting Jacobian's determinant).
        pred = predicted(dq)
        moved = new.tip_position - sol.tip_position
        mismatch = jnp.linalg.norm(moved - pred)
        jumped = mismatch > self.snap_tolerance + self.snap_relative * jnp.linalg.norm(pred)
        flipped = jnp.sign(jnp.linalg.det(new.newton_jacobian)) != jnp.sign(
            jnp.linalg.det(sol.newton_jacobian)
        )
        snapped = new.converged & (jumped | flipped)
        accepted = new.converged & ~snapped
        keep = lambda a, b: jax.tree.map(lambda x, y: jnp.where(accepted, x, y), a, b)  # noqa: E731
        solution = keep(new, sol)
        q = jnp.where(accepted, q_new, state.q)
        err = pose_error(solution.tip_position, solution.tip_rotation,
                         jnp.asarray(p_command), jnp.asarray(R_command))
        D = solution.tip_rotation.T @ jnp.asarray(R_command)
        angle = jnp.linalg.norm(log_so3(D))
        info = StepInfo(
            accepted=accepted,
            converged=new.converged,
            snapped=snapped,
            position_error=jnp.linalg.norm(err[:3]),
            angle_error=angle,
            step=jnp.where(accepted, dq, 0.0),
            limited=t,
        )
        return ControllerState(q=q, tip_wrench=w, solution=solution,
                               refused=state.refused + jnp.where(accepted, 0, 1)), info


# --- trajectories and teleoperation ----------------------------------------------------


def continued_frames(positions, rotations, k: int):
    """Commanded frames that follow `positions` (T, 3), `rotations` (T, 3, 3) up to
    index `k - 1` and from there repeat the last increment: $g_i = \\Delta^{i-k+1}
    g_{k-1}$ with $\\Delta = g_{k-1} g_{k-2}^{-1}$ (a smooth continuation, e.g. of a
    path past the point where its equilibrium branch ends). Needs $2 \\le k \\le T$."""
    p = np.asarray(positions, float).copy()
    R = np.asarray(rotations, float).copy()
    if not 2 <= k <= p.shape[0]:
        raise ValueError(f"k = {k}: needs 2 <= k <= {p.shape[0]}")
    dR = R[k - 1] @ R[k - 2].T
    dp = p[k - 1] - dR @ p[k - 2]
    for i in range(k, p.shape[0]):
        R[i] = dR @ R[i - 1]
        p[i] = dR @ p[i - 1] + dp
    return p, R


def scale_motion(p_rel, R_rel, factor, *, min_angle: float = 1e-9):
    """Motion scaling of 5.3.2: the relative position times `factor`; the relative
    rotation through its axis-angle, the angle times `factor` (left alone below
    `min_angle`, where the axis is undefined)."""
    w = log_so3(R_rel)
    angle = jnp.linalg.norm(w)
    R = jnp.where(angle > min_angle, exp_so3(factor * w), R_rel)
    return factor * p_rel, R


class Trace(eqx.Module):
    """A whole run: per iteration the actuation, tip pose, command, errors and flags
    (arrays with a leading time axis)."""

    q: Array
    tip_position: Array
    tip_rotation: Array
    command_position: Array
    command_rotation: Array
    position_error: Array
    angle_error: Array
    accepted: Array
    snapped: Array
    converged: Array


def _record(state, p_command, R_command, info) -> Trace:
    """One iteration's row of a [`Trace`][]."""
    sol = state.solution
    return Trace(state.q, sol.tip_position, sol.tip_rotation, p_command, R_command,
                 info.position_error, info.angle_error, info.accepted, info.snapped,
                 info.converged)


def track(controller: ResolvedRates, state: ControllerState, positions, rotations=None,
          *, iterations_per_pose: int = 1):
    """Run the loop along commanded frames (`positions` (T, 3), `rotations` (T, 3, 3);
    default: hold the initial tip orientation), `iterations_per_pose` iterations each.
    A `lax.scan`, compiled once. Returns `(final_state, Trace)`."""
    positions = jnp.asarray(positions, float)
    if rotations is None:
        rotations = jnp.broadcast_to(state.solution.tip_rotation, positions.shape[:1] + (3, 3))
    rotations = jnp.asarray(rotations, float)
    return _track(controller, state, positions, rotations, iterations_per_pose)


@eqx.filter_jit
def _track(controller, state, positions, rotations, iterations_per_pose):
    def body(st, cmd):
        p, R = cmd
        for _ in range(iterations_per_pose):
            st, info = controller.step(st, p, R)
        return st, _record(st, p, R, info)

    return jax.lax.scan(body, state, (positions, rotations))


def teleoperate(controller: ResolvedRates, state: ControllerState, master_positions,
                master_rotations, clutch, *, scale: float = 1.0):
    """Teleoperation (eq. 5.31): master-device frames $g_m$ over time (`master_positions`
    (T, 3), `master_rotations` (T, 3, 3)) and a clutch signal (T,) (true: engaged).
    While engaged the commanded frame is $g_c = g_p(t_0)\\,\\mathrm{scale}(g_m(t_0)^{-1}
    g_m)$ with $t_0$ the instant of the last clutch-in; while disengaged the command
    freezes at the robot's pose and the master moves freely; clutching in again
    re-anchors $t_0$ without a jump. One iteration per master sample. Returns
    `(final_state, Trace)`."""
    return _teleoperate(controller, state, jnp.asarray(master_positions, float),
                        jnp.asarray(master_rotations, float), jnp.asarray(clutch, bool),
                        jnp.asarray(scale, float))


@eqx.filter_jit
def _teleoperate(controller, state, pm, Rm, clutch, scale):
    sol = state.solution
    carry0 = (state, sol.tip_position, sol.tip_rotation, pm[0], Rm[0],
              sol.tip_position, sol.tip_rotation, jnp.asarray(False))

    def body(c, x):
        st, ap, aR, amp, amR, cp, cR, engaged = c
        p_m, R_m, on = x
        # Clutch in: anchor the robot's current pose and the master's.
        start = on & ~engaged
        ap = jnp.where(start, st.solution.tip_position, ap)
        aR = jnp.where(start, st.solution.tip_rotation, aR)
        amp = jnp.where(start, p_m, amp)
        amR = jnp.where(start, R_m, amR)
        p_rel, R_rel = scale_motion(amR.T @ (p_m - amp), amR.T @ R_m, scale)
        cmd_p = jnp.where(on, ap + aR @ p_rel, cp)
        cmd_R = jnp.where(on, aR @ R_rel, cR)
        st, info = controller.step(st, cmd_p, cmd_R)
        return (st, ap, aR, amp, amR, cmd_p, cmd_R, on), _record(st, cmd_p, cmd_R, info)

    c, trace = jax.lax.scan(body, carry0, (pm, Rm, clutch))
    return c[0], trace


__all__ = [
    "AbstractTerm",
    "ControllerState",
    "CustomTerm",
    "Damping",
    "JointLimits",
    "ResolvedRates",
    "StepInfo",
    "Trace",
    "actuation_constraints",
    "admissible_step",
    "dissertation_weights",
    "dls_step",
    "pose_error",
    "continued_frames",
    "scale_motion",
    "teleoperate",
    "track",
]
