"""Force sensing from deflection (dissertation §5.4): uncertainty propagation and the
extended Kalman filter, for any model.

Pose sensitivities. The library's Jacobians are twists ($J^s$, $C^s$, see
[`ctr_jax.jacobians`][]); a filter measures coordinates. With the tip at $p$ and a
spatial twist column $[v; \\omega]$, the tip moves by $\\dot p = v + \\omega \\times p$
and turns by $\\omega$. [`pose_sensitivities`][] turns $J^s$ and $C^s$ into the
derivatives of the measured pose vector:

- `"planar"`: $(x, y, \\theta)$, for planar robots such as
  [`ctr_jax.models.planar.PlanarTendonRobot`][] (forces $(F_x, F_y)$);
- `"position"`: the tip position $(p_x, p_y, p_z)$ (forces $(F_x, F_y, F_z)$), for
  any robot, e.g. with an electromagnetic tracker at the tip;
- `"pose"`: the tip position and orientation, $(p, \\phi)$ with $\\phi$ the rotation
  vector of $R$ ($R = e^{\\hat\\phi}$; a 6-DOF tracker). Orientation differences are
  taken on the rotation group, $\\log(R_a R_b^T)$ in the base frame, whose rows of
  $J$ and $C$ are the spatial angular velocities $\\omega$.

Backbone points (`points=` of [`ForceEKF`][]): the positions at given arc lengths (a
few trackers or FBG stations along the robot) are measured too, with their $J$ and $C$
from the same forward-mode pass ([`ctr_jax.realtime_solver`][] with `points`).

Uncertainty (eqs. 5.42–5.45): [`pose_covariance`][] gives
$\\Sigma_p = J\\Sigma_\\tau J^T + C\\Sigma_F C^T$ at the tip and, with `along=True`,
at every node of the backbone (position only).

The filter (eqs. 5.46–5.52): [`ForceEKF`][], state $x = [p, \\tau, F]$, prediction
$\\bar\\mu = [g(\\tau, F), \\tau, F]$ with $G = [[0, J, C], [0, I]]$, measurement of
$p$ and $\\tau$ ($H = [I, 0]$) with covariance $Q$, input mean
$\\mu_{in} = [z_t, \\mu_{t-1}(F)]$ and covariance $\\mathrm{diag}(Q, \\Sigma_F)$. The
dissertation's $\\Sigma_F$ is the fixed prior 100 mN² I (`force_process_cov=None`);
with `force_process_cov` $W$ the force block is carried instead,
$\\Sigma_F \\leftarrow \\Sigma_{t-1}(F) + W$ (a random-walk force). Each step solves the
model once, warm-started, and takes $J$, $C$ from the same compiled call
([`ctr_jax.realtime_solver`][]); the update uses Cholesky solves and the Joseph form.
Everything is SI inside: [`dissertation_measurement_cov`][] converts (5.50)'s mm², deg²
and (mN m)² once. Beyond the dissertation: `iterations > 1` relinearises each step at
its updated estimate (the iterated EKF, for large deflections per step), and
`actuation_in_update=False` counts the actuation measurement once (the published
update uses it twice and is overconfident; `benchmarks/force_sensing.py` measures the
3σ coverage of each variant).
"""

import math
from typing import Literal

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float

from ._core.problem import AbstractRobotModel
from ._load import Load
from .lie import exp_so3, log_so3, spatial_twist_from_pose
from .realtime import realtime_solver

PoseKind = Literal["planar", "position", "pose"]
POSE_KINDS = ("planar", "position", "pose")


def _check_kind(kind):
    if kind not in POSE_KINDS:
        raise ValueError(f"measurement = {kind!r}: one of {', '.join(POSE_KINDS)}")


def force_dimension(kind: PoseKind) -> int:
    """Force components estimated for a pose kind: 2 for `"planar"`, 3 for
    `"position"` and `"pose"`."""
    _check_kind(kind)
    return 2 if kind == "planar" else 3


def pose_dimension(kind: PoseKind) -> int:
    """Entries of the pose vector: 3 for `"planar"` and `"position"`, 6 for `"pose"`."""
    _check_kind(kind)
    return 6 if kind == "pose" else 3


def pose_vector(p, R, kind: PoseKind):
    """The measured pose vector of a tip pose: $(x, y, \\theta)$, $p$ or $(p, \\phi)$."""
    if kind == "planar":
        return jnp.stack([p[0], p[1], jnp.arctan2(R[1, 0], R[0, 0])])
    if kind == "pose":
        return jnp.concatenate([p, log_so3(R)])
    return p


def pose_difference(a, b, kind: PoseKind):
    """$a \\ominus b$ for pose vectors: the plain difference, with the planar angle
    wrapped to $(-\\pi, \\pi]$ and, for `"pose"`, the orientation part
    $\\log(e^{\\hat\\phi_a} e^{-\\hat\\phi_b})$ (base frame). Entries after the pose
    (backbone points) are subtracted."""
    d = a - b
    if kind == "planar":
        return d.at[2].set(jnp.arctan2(jnp.sin(d[2]), jnp.cos(d[2])))
    if kind == "pose":
        return d.at[3:6].set(log_so3(exp_so3(a[3:6]) @ exp_so3(b[3:6]).T))
    return d


def pose_shift(a, d, kind: PoseKind):
    """$a \\oplus d$, the inverse of [`pose_difference`][]:
    $(a \\oplus d) \\ominus a = d$; the orientation part is
    $\\log(e^{\\hat d} e^{\\hat\\phi_a})$."""
    out = a + d
    if kind == "pose":
        return out.at[3:6].set(log_so3(exp_so3(d[3:6]) @ exp_so3(a[3:6])))
    return out


def pose_sensitivities(p, spatial_jacobian, spatial_compliance, kind: PoseKind):
    """$(J, C)$: derivatives of the pose vector with respect to the actuation and the
    tip force, from the spatial Jacobian and compliance at a tip at `p`.

    Column by column, $\\dot p = v + \\omega \\times p$; for `"planar"` the rows are
    $(\\dot x, \\dot y, \\omega_z)$ and the force columns $(F_x, F_y)$; for `"pose"`
    $(\\dot p, \\omega)$."""
    def pose_rows(X):
        v, w = X[:3], X[3:]
        dp = v + jnp.cross(w.T, p).T
        if kind == "planar":
            return jnp.stack([dp[0], dp[1], w[2]])
        if kind == "pose":
            return jnp.concatenate([dp, w])
        return dp

    nf = force_dimension(kind)
    return pose_rows(spatial_jacobian), pose_rows(spatial_compliance[:, :nf])


def _as_cov(name, value, n):
    a = np.asarray(value, dtype=float)
    if a.ndim == 0:
        a = a * np.eye(n)
    elif a.ndim == 1:
        a = np.diag(a)
    if a.shape != (n, n):
        raise ValueError(f"{name}: expected a covariance of shape ({n}, {n}) (or a "
                         f"scalar or {n} variances), got shape {np.shape(value)}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: every entry must be finite")
    if not np.allclose(a, a.T, rtol=1e-10, atol=1e-300):
        raise ValueError(f"{name}: must be symmetric")
    return a


def _check_spd(name, a):
    try:
        np.linalg.cholesky(a)
    except np.linalg.LinAlgError:
        raise ValueError(
            f"{name}: not positive definite (eigenvalues {np.linalg.eigvalsh(a).tolist()})"
        ) from None


def _covariance(name, value, n, *, spd=True, allow_none=True):
    if value is None:
        if allow_none:
            return np.zeros((n, n))
        raise ValueError(f"{name}: required")
    a = _as_cov(name, value, n)
    if spd:
        _check_spd(name, a)
    elif np.min(np.linalg.eigvalsh(a), initial=0.0) < -1e-12 * max(1.0, np.abs(a).max()):
        raise ValueError(f"{name}: not positive semi-definite")
    return a


class PoseCovariance(eqx.Module):
    """The linearised pose distribution of a solved configuration (eqs. 5.43, 5.45).

    **Fields:**

    - `mean`: the pose vector $g(\\mu_\\tau, \\mu_F)$.
    - `covariance`: $J\\Sigma_\\tau J^T + C\\Sigma_F C^T$.
    - `jacobian`, `compliance`: $J$ and $C$ of the pose vector.
    - `position_along`, `covariance_along`: node positions (nodes, 3) and their
      position covariances (nodes, 3, 3) at fixed arc length; `None` unless
      `along=True`.
    - `kind`: the pose vector's kind.
    """

    mean: Float[Array, " m"]
    covariance: Float[Array, "m m"]
    jacobian: Float[Array, "m actuation"]
    compliance: Float[Array, "m forces"]
    position_along: Float[Array, "nodes 3"] | None
    covariance_along: Float[Array, "nodes 3 3"] | None
    kind: str = eqx.field(static=True)


def pose_covariance(
    model: AbstractRobotModel,
    q,
    load: Load | None = None,
    *,
    actuation_cov=None,
    force_cov=None,
    kind: PoseKind = "position",
    along: bool = False,
    parameter_cov: dict | None = None,
    **jacobian_options,
) -> PoseCovariance:
    """Tip (and, with `along=True`, backbone) uncertainty from actuator and tip-force
    covariances, linearised at the solution for `q` and `load` (eqs. 5.42–5.45).

    **Arguments:**

    - `model`, `q`, `load`: the configuration (the load's tip force is the mean force).
    - `actuation_cov`: $\\Sigma_\\tau$ (n_q × n_q, or variances, or one variance);
      default zero.
    - `force_cov`: $\\Sigma_F$ of the tip force (2 × 2 for `"planar"`, 3 × 3
      otherwise); default zero.
    - `kind`: `"position"`, `"planar"` or `"pose"` (rotation rows as spatial angular
      velocities).
    - `along`: also the position covariance at every node of the backbone.
    - `parameter_cov`: uncertain model parameters, `{field name: covariance}` (a
      top-level array field of the model, e.g. `"bending_stiffness"`; the covariance of
      its flattened entries, or their variances, or one variance); their effect
      $P\\Sigma_\\theta P^T$ is added to the tip's, with $P = \\partial p/\\partial\\theta$
      by forward-mode differentiation through the solve (tip only). Parameters are
      taken independent of each other and of $\\tau$ and $F$.
    - `jacobian_options`: passed to [`ctr_jax.jacobians`][] (`integrator`, `newton`, …).

    Raises `ValueError` for a covariance of the wrong shape, asymmetric or not positive
    semi-definite, and `RuntimeError` when the configuration does not converge.
    """
    from ._jacobians import jacobians

    _check_kind(kind)
    load = Load() if load is None else load
    nq, nf = model.num_actuators, force_dimension(kind)
    S_tau = _covariance("actuation_cov", actuation_cov, nq, spd=False)
    S_F = _covariance("force_cov", force_cov, nf, spd=False)
    jac = jacobians(model, q, load, along=along, **jacobian_options)
    if not bool(jac.converged):
        raise RuntimeError(
            f"the configuration q = {np.asarray(q).tolist()} did not converge "
            f"(residual {float(jac.residual_norm):.3g})"
        )
    J, C = pose_sensitivities(jac.tip_position, jac.spatial_jacobian,
                              jac.spatial_compliance, kind)
    cov = J @ S_tau @ J.T + C @ S_F @ C.T
    if parameter_cov:
        cov = cov + _parameter_part(model, q, load, parameter_cov, kind, jacobian_options)
    mean = pose_vector(jac.tip_position, jac.tip_rotation, kind)
    pos_along = cov_along = None
    if along:
        pos_along = jac.position

        def node_cov(p, Js, Cs):
            Jp, Cp = pose_sensitivities(p, Js, Cs, "position")
            if nf == 2:
                Cp = Cp[:, :2]
            return Jp @ S_tau @ Jp.T + Cp @ S_F @ Cp.T

        cov_along = jax.vmap(node_cov)(jac.position, jac.spatial_jacobian_along,
                                       jac.spatial_compliance_along)
    return PoseCovariance(mean, 0.5 * (cov + cov.T), J, C, pos_along, cov_along, kind)


def _parameter_part(model, q, load, parameter_cov, kind, options):
    """$\\sum_k P_k \\Sigma_k P_k^T$ over the named parameters."""
    import equinox as eqx

    from ._core.solve import solve

    solve_options = {k: v for k, v in options.items() if k in ("integrator", "newton")}
    total = 0.0
    for name, value in parameter_cov.items():
        if not isinstance(name, str) or not hasattr(model, name):
            raise ValueError(f"parameter_cov: {type(model).__name__} has no field {name!r}")
        theta = getattr(model, name)
        if not eqx.is_array(theta):
            raise ValueError(f"parameter_cov: {name!r} is not an array field")
        S = _covariance(f"parameter_cov[{name!r}]", value, int(np.size(theta)), spd=False)

        def tip_of(flat, name=name, theta=theta):
            m = eqx.tree_at(lambda mm: getattr(mm, name), model,
                            flat.reshape(jnp.shape(theta)))
            sol = solve(m, jnp.asarray(q), load, **solve_options)
            return sol.tip_position, sol.tip_rotation

        flat = jnp.ravel(theta).astype(float)
        (dp, dR), (p, R) = jax.jacfwd(lambda f: (lambda out: (out, out))(tip_of(f)),
                                      has_aux=True)(flat)
        # The parameters' columns as spatial twists, turned into pose rows like the
        # actuation's (orientation rows are angular velocities, as in J and C).
        X = jax.vmap(lambda a, b: spatial_twist_from_pose(p, R, a, b), in_axes=(1, 2),
                     out_axes=1)(dp, dR)
        P, _ = pose_sensitivities(p, X, jnp.zeros((6, 6), X.dtype), kind)
        total = total + P @ S @ P.T
    return total


def ellipse(mean2, cov2, sigma: float = 1.0, num: int = 100):
    """Points (num, 2) of the `sigma` ellipse of a 2-D Gaussian: the eigenvectors of
    `cov2` are its axes, $\\sigma\\sqrt{\\lambda_i}$ their half-lengths."""
    w, V = np.linalg.eigh(np.asarray(cov2, float))
    t = np.linspace(0.0, 2.0 * np.pi, num)
    circle = np.stack([np.cos(t), np.sin(t)])
    return (np.asarray(mean2, float)[:, None]
            + sigma * V @ (np.sqrt(np.maximum(w, 0.0))[:, None] * circle)).T


def dissertation_measurement_cov(num_actuators: int = 2):
    """$Q$ of eq. 5.50 in SI: 1 mm² for $x$ and $y$, 1 deg² for $\\theta$, 1 (mN m)²
    per actuator torque (the OCR's "1 m²" for $y$ is 1 mm²)."""
    return np.diag([1e-6, 1e-6, math.radians(1.0) ** 2] + [1e-6] * num_actuators)


DISSERTATION_FORCE_PRIOR = 1e-4 * np.eye(2)
"""$\\Sigma_F$ of eq. 5.52: 100 mN² on each force component, in N²."""


class FilterState(eqx.Module):
    """One step's estimate.

    **Fields:**

    - `mean`: $\\mu_t = [p, \\tau, F]$ (SI).
    - `covariance`: $\\Sigma_t$: symmetric; its $[\\tau, F]$ block positive definite,
      the whole semi-definite (the pose is $g(\\tau, F)$ to first order, rank
      $n_q + n_F$).
    - `unknowns`, `newton_jacobian`: the model's shooting unknowns and Jacobian, to
      warm-start the next prediction.
    - `converged`: whether this step's model solve converged (if not, the step kept
      the previous estimate and skipped the measurement).
    - `innovation`: $z_t - h(\\bar\\mu_t)$.
    """

    mean: Float[Array, " state"]
    covariance: Float[Array, "state state"]
    unknowns: Float[Array, " unknowns"]
    newton_jacobian: Float[Array, "unknowns unknowns"]
    converged: Bool[Array, ""]
    innovation: Float[Array, " measurements"]


class ForceEKF:
    """The extended Kalman filter of §5.4.4 for `model` (any [`AbstractRobotModel`][]).

    ```python
    ekf = ForceEKF(robot, measurement="planar", measurement_cov=Q)
    state = ekf.init(z0)                       # z = [pose, points, actuation] (SI)
    state = ekf.step(state, z)                 # one measurement, compiled
    states = ekf.run(state, zs)                # a sequence, shape (T, len(z))
    ekf.force(state), ekf.force_covariance(state)
    ```

    **Arguments:**

    - `model`: the robot; `load`: loads besides the tip force (default none).
    - `measurement`: `"planar"` ($x, y, \\theta$; forces $F_x, F_y$), `"position"`
      (tip position; forces $F_x, F_y, F_z$) or `"pose"` (tip position and rotation
      vector; forces $F_x, F_y, F_z$).
    - `points`: arc lengths (m) of backbone points whose positions are measured too
      (3 entries each, after the tip's pose, in this order); not with `"planar"`, and
      only for models that take point loads (a node is placed at each).
    - `measurement_cov`: $Q$ of $z = [p, \\tau]$ (SI; default
      [`dissertation_measurement_cov`][] for `"planar"`; required otherwise).
    - `force_prior_cov`: $\\Sigma_F$ of the input distribution (default 100 mN² per
      component, eq. 5.52).
    - `force_process_cov`: `None` for the dissertation's fixed prior, else $W$: the
      force block is carried and grows by $W$ per step.
    - `iterations`: 1 for the dissertation's EKF; more for the iterated EKF: the
      prediction relinearised at the updated $[\\tau, F]$, one model solve each, as
      Levenberg–Marquardt on the step's posterior cost
      $\\|z - h(\\theta)\\|^2_{Q^{-1}} + \\|\\theta - \\theta_0\\|^2_{\\Sigma_\\theta^{-1}}$
      (a point that does not lower it is rejected and the damping raised; without
      rejections this is the Gauss–Newton iterated EKF). Large deflections per step (a
      compliant robot, a precise tracker, a force far from the last estimate) need
      it; 8–10 on the tendon prototype, whose axial force is nearly unobservable.
    - `actuation_in_update`: `True` (the dissertation's $H = [I_5, 0]$): the actuation
      measurement is the input mean of $\\tau$ and is used again in the update, which
      counts its noise twice and makes the filter overconfident (3σ coverage 76–94 %
      in `benchmarks/force_sensing.py`); `False`: the update uses the pose rows only
      ($H = [I_3, 0, 0]$), each measurement once.
    - `max_iterations`: Newton iterations per prediction solve.
    """

    def __init__(self, model: AbstractRobotModel, load: Load | None = None, *,
                 measurement: PoseKind = "planar", points=None, measurement_cov=None,
                 force_prior_cov=None, force_process_cov=None, iterations: int = 1,
                 actuation_in_update: bool = True, max_iterations: int = 8):
        _check_kind(measurement)
        if isinstance(iterations, bool) or not isinstance(iterations, int) or iterations < 1:
            raise ValueError(f"iterations must be a positive integer, got {iterations!r}")
        self.iterations = iterations
        self.actuation_in_update = bool(actuation_in_update)
        self.model = model
        self.load = Load() if load is None else load
        self.kind = measurement
        self.points = None
        if points is not None:
            if measurement == "planar":
                raise ValueError("points: backbone points are measured in 3-D; use "
                                 "measurement='position' or 'pose'")
            self.points = tuple(float(a) for a in np.atleast_1d(np.asarray(points, float)))
        num_points = 0 if self.points is None else len(self.points)
        self.num_tip = pose_dimension(measurement)
        self.num_pose = self.num_tip + 3 * num_points
        self.num_actuators = model.num_actuators
        self.num_forces = force_dimension(measurement)
        nz = self.num_pose + self.num_actuators
        if measurement_cov is None:
            if measurement != "planar":
                raise ValueError(f"measurement_cov: required for measurement="
                                 f"{measurement!r}")
            measurement_cov = dissertation_measurement_cov(self.num_actuators)
        self.measurement_cov = _covariance("measurement_cov", measurement_cov, nz,
                                           allow_none=False)
        if force_prior_cov is None:
            force_prior_cov = 1e-4 * np.eye(self.num_forces)
        self.force_prior_cov = _covariance("force_prior_cov", force_prior_cov,
                                           self.num_forces, allow_none=False)
        self.force_process_cov = (None if force_process_cov is None else _covariance(
            "force_process_cov", force_process_cov, self.num_forces, spd=False))
        self._solver = realtime_solver(model, self.load, max_iterations=max_iterations,
                                       points=self.points)
        self._step = jax.jit(self._step_impl)
        self._run = jax.jit(self._run_impl)

    # --- state layout ---------------------------------------------------------------

    @property
    def num_measurements(self) -> int:
        return self.num_pose + self.num_actuators

    @property
    def num_states(self) -> int:
        return self.num_measurements + self.num_forces

    def force(self, state: FilterState):
        """The estimated tip force (N)."""
        return state.mean[..., self.num_measurements:]

    def force_covariance(self, state: FilterState):
        """Its covariance (N²)."""
        k = self.num_measurements
        return state.covariance[..., k:, k:]

    def pose(self, state: FilterState):
        """The estimated pose vector (and backbone points' positions, if measured)."""
        return state.mean[..., : self.num_pose]

    def pose_covariance(self, state: FilterState):
        """Its covariance."""
        return state.covariance[..., : self.num_pose, : self.num_pose]

    def _wrench(self, F):
        F3 = jnp.zeros(3, F.dtype).at[: self.num_forces].set(F)
        return jnp.concatenate([F3, jnp.zeros(3, F.dtype)])

    def _check_z(self, z, name="z"):
        z = np.asarray(z, float)
        if z.shape[-1:] != (self.num_measurements,):
            points = "" if self.points is None else f", points ({3 * len(self.points)})"
            raise ValueError(
                f"{name}: each measurement has {self.num_measurements} entries "
                f"([pose ({self.num_tip}){points}, actuation ({self.num_actuators})]), "
                f"got shape {z.shape}"
            )
        if not np.all(np.isfinite(z)):
            raise ValueError(f"{name}: every entry must be finite")
        return z

    def _measured(self, res):
        """The predicted measurement rows $h(\\theta)$ and their derivatives
        $[J, C]$ from one real-time solve."""
        J, C = pose_sensitivities(res.tip_position, res.spatial_jacobian,
                                  res.spatial_compliance, self.kind)
        h = pose_vector(res.tip_position, res.tip_rotation, self.kind)
        if self.points is not None:
            nf = self.num_forces

            def rows(p, Js, Cs):
                Jp, Cp = pose_sensitivities(p, Js, Cs, "position")
                return Jp, Cp[:, :nf]

            Jp, Cp = jax.vmap(rows)(res.point_positions, res.point_spatial_jacobian,
                                    res.point_spatial_compliance)
            n_rows = 3 * len(self.points)  # explicit: a robot may have no actuators
            J = jnp.concatenate([J, Jp.reshape(n_rows, J.shape[1])])
            C = jnp.concatenate([C, Cp.reshape(n_rows, nf)])
            h = jnp.concatenate([h, res.point_positions.reshape(-1)])
        return h, jnp.concatenate([J, C], axis=1)

    # --- the filter -----------------------------------------------------------------

    def init(self, z0, force0=None, force_cov0=None) -> FilterState:
        """The state before the first step: pose and actuation from the measurement
        `z0`, the force `force0` (default zero) with covariance `force_cov0` (default
        `force_prior_cov`). Solves the model cold once (and compiles)."""
        z0 = self._check_z(z0, "z0")
        nf = self.num_forces
        F0 = np.zeros(nf) if force0 is None else np.asarray(force0, float)
        if F0.shape != (nf,):
            raise ValueError(f"force0: expected shape ({nf},), got {F0.shape}")
        S_F = self.force_prior_cov if force_cov0 is None else _covariance(
            "force_cov0", force_cov0, nf, allow_none=False)
        q = jnp.asarray(z0[self.num_pose:])
        wrench = self._wrench(jnp.asarray(F0))
        res = self._solver(q, wrench, self.model.initial_guess(
            q, self.load.with_tip_wrench(wrench)))
        if not bool(res.converged):
            raise RuntimeError(f"the model did not converge at the first measurement "
                               f"(actuation {z0[self.num_pose:].tolist()})")
        n = self.num_states
        cov = np.zeros((n, n))
        k = self.num_measurements
        cov[:k, :k] = self.measurement_cov
        cov[k:, k:] = S_F
        return FilterState(
            mean=jnp.asarray(np.concatenate([z0, F0])),
            covariance=jnp.asarray(cov),
            unknowns=res.unknowns,
            newton_jacobian=res.newton_jacobian,
            converged=jnp.asarray(True),
            innovation=jnp.zeros(k),
        )

    def _step_impl(self, state: FilterState, z, Q):
        k, npo, nf = self.num_measurements, self.num_pose, self.num_forces
        nq = self.num_actuators
        kind = self.kind
        dtype = state.mean.dtype
        theta0 = jnp.concatenate([z[npo:], state.mean[k:]])  # the input mean of [τ, F]
        if self.force_process_cov is None:
            S_F = jnp.asarray(self.force_prior_cov, dtype)
        else:
            S_F = state.covariance[k:, k:] + jnp.asarray(self.force_process_cov, dtype)
        # Input distribution (5.51, 5.52): the measurement and the previous force.
        S_in = jnp.zeros((k + nf, k + nf), dtype).at[:k, :k].set(Q).at[k:, k:].set(S_F)
        eye = jnp.eye(nq + nf, dtype=dtype)
        # Rows of z used in the update: the pose and the actuation (5.49), or the pose
        # alone when the actuation measurement is used once (input only).
        m = k if self.actuation_in_update else npo
        Qm = Q[:m, :m]
        cho_Q = jax.scipy.linalg.cho_factor(Qm, lower=True)
        prior_info = jax.scipy.linalg.cho_solve(
            jax.scipy.linalg.cho_factor(S_in[npo:, npo:], lower=True), eye)

        def linearise(theta, unknowns, B):
            """The prediction (5.48) linearised at θ = [τ, F]: the covariance update
            (Cholesky solves, Joseph form), and for the step the posterior cost
            $r^T Q^{-1} r + d^T \\Sigma_\\theta^{-1} d$ at θ, its information matrix
            and its gradient (Gauss-Newton)."""
            tau, F = theta[:nq], theta[nq:]
            res = self._solver(tau, self._wrench(F), unknowns, B)
            h, A = self._measured(res)
            pose_bar = pose_shift(h, A @ (theta0 - theta), kind)
            G = jnp.zeros((k + nf, k + nf), dtype).at[:npo, npo:].set(A)
            G = G.at[npo:, npo:].set(eye)
            S_bar = G @ S_in @ G.T
            S_bar = 0.5 * (S_bar + S_bar.T)
            # z ⊖ h(μ̄) with H = [I, 0] (5.49): the angle on the circle, the rotation
            # on the group.
            innovation = jnp.concatenate([pose_difference(z[:npo], pose_bar, kind),
                                          z[npo:] - theta0[:nq]])
            cho = jax.scipy.linalg.cho_factor(S_bar[:m, :m] + Qm, lower=True)
            K = jax.scipy.linalg.cho_solve(cho, S_bar[:m, :]).T  # Σ̄ Hᵀ S⁻¹
            IKH = jnp.eye(k + nf, dtype=dtype).at[:, :m].add(-K)
            cov = IKH @ S_bar @ IKH.T + K @ Qm @ K.T
            # The same update as Gauss-Newton on the posterior cost in θ (the pose is
            # h(θ) and carries no information of its own).
            Am = jnp.concatenate([A, eye[:nq]])[:m]
            r = jnp.concatenate([pose_difference(z[:npo], h, kind), z[npo:] - tau])[:m]
            d = theta - theta0
            Qr = jax.scipy.linalg.cho_solve(cho_Q, jnp.concatenate([r[:, None], Am], 1))
            info = Am.T @ Qr[:, 1:] + prior_info
            grad = Am.T @ Qr[:, 0] - prior_info @ d
            cost = r @ Qr[:, 0] + d @ prior_info @ d
            ok = res.converged & jnp.all(jnp.isfinite(cov)) & jnp.isfinite(cost)
            return dict(theta=theta, cost=cost, info=0.5 * (info + info.T), grad=grad,
                        h=h, A=A, cov=0.5 * (cov + cov.T), unknowns=res.unknowns,
                        B=res.newton_jacobian, innovation=innovation), ok

        def lm_point(best, lam):
            """The Levenberg-Marquardt point from the best linearisation: λ = 0 is the
            Gauss-Newton point, i.e. the (iterated) EKF's update."""
            H = best["info"] + lam * jnp.diag(jnp.diag(best["info"]))
            step = jax.scipy.linalg.cho_solve(jax.scipy.linalg.cho_factor(H, lower=True),
                                              best["grad"])
            return best["theta"] + step

        def iterate(carry, _):
            trial, lam, best, u, Bm = carry
            out, ok = linearise(trial, u, Bm)
            accept = ok & (out["cost"] < best["cost"])
            best = jax.tree.map(lambda a, b: jnp.where(accept, a, b), out, best)
            # Marquardt's rule: a third of λ after a success, four times (from 1e-3)
            # after a failure.
            lam = jnp.where(accept, lam / 3.0, jnp.maximum(4.0 * lam, 1e-3))
            u = jnp.where(ok, out["unknowns"], u)
            Bm = jnp.where(ok, out["B"], Bm)
            return (lm_point(best, lam), lam, best, u, Bm), None

        nt = nq + nf
        blank = dict(theta=theta0, cost=jnp.asarray(jnp.inf, dtype),
                     info=jnp.eye(nt, dtype=dtype), grad=jnp.zeros(nt, dtype),
                     h=jnp.zeros(npo, dtype), A=jnp.zeros((npo, nt), dtype),
                     cov=state.covariance, unknowns=state.unknowns,
                     B=state.newton_jacobian, innovation=jnp.zeros(k, dtype))
        init = (theta0, jnp.asarray(0.0, dtype), blank, state.unknowns,
                state.newton_jacobian)
        (theta, _, best, _, _), _ = jax.lax.scan(iterate, init, None,
                                                 length=self.iterations)
        # The pose is h(θ) to first order about the best linearisation.
        pose = pose_shift(best["h"], best["A"] @ (theta - best["theta"]), kind)
        mean = jnp.concatenate([pose, theta])
        ok = jnp.isfinite(best["cost"]) & jnp.all(jnp.isfinite(mean))
        keep = lambda new, old: jnp.where(ok, new, old)  # noqa: E731
        return FilterState(
            mean=keep(mean, state.mean),
            covariance=keep(best["cov"], state.covariance),
            unknowns=keep(best["unknowns"], state.unknowns),
            newton_jacobian=keep(best["B"], state.newton_jacobian),
            converged=ok,
            innovation=best["innovation"],
        )

    def _q(self, Q):
        if Q is None:
            return jnp.asarray(self.measurement_cov)
        return jnp.asarray(_covariance("Q", Q, self.num_measurements, allow_none=False))

    def step(self, state: FilterState, z, Q=None) -> FilterState:
        """One filter step with measurement `z` (and its covariance `Q`, default
        `measurement_cov`; e.g. `measurement_cov / k` for the mean of k measurements).
        Compiled once; inside `jax.jit`, call `ekf.step_compiled` instead."""
        z = self._check_z(z)
        return self._step(state, jnp.asarray(z), self._q(Q))

    @property
    def step_compiled(self):
        """The jitted `(state, z, Q) -> state`, for use inside other compiled code (no
        input checks)."""
        return self._step

    def run(self, state: FilterState, measurements, Q=None) -> FilterState:
        """Filter a sequence of measurements (T, num_measurements) in one compiled
        `lax.scan`; returns the T states stacked (every field with a leading T axis)."""
        zs = self._check_z(measurements, "measurements")
        if zs.ndim != 2:
            raise ValueError(f"measurements: expected shape (T, {self.num_measurements}), "
                             f"got {zs.shape}")
        return self._run(state, jnp.asarray(zs), self._q(Q))

    def _run_impl(self, state, zs, Q):
        def body(st, z):
            new = self._step_impl(st, z, Q)
            return new, new

        return jax.lax.scan(body, state, zs)[1]


def true_poses(model: AbstractRobotModel, actuations, forces, load: Load | None = None,
               kind: PoseKind = "planar"):
    """Ground truth for a simulation: the pose vector of `model` at every row of
    `actuations` (T, n_q) under the tip force of the same row of `forces` (T, 2 or 3),
    solved by [`ctr_jax.solve_batch`][]. Raises `RuntimeError` if one does not
    converge."""
    from ._core.batch import solve_batch

    _check_kind(kind)
    q = np.asarray(actuations, float)
    F = np.asarray(forces, float)
    nf = force_dimension(kind)
    if q.ndim != 2 or F.shape != (q.shape[0], nf):
        raise ValueError(f"actuations (T, n_q) and forces (T, {nf}) expected, got "
                         f"{q.shape} and {F.shape}")
    base = Load() if load is None else load
    F3 = np.zeros((q.shape[0], 3))
    F3[:, :nf] = F
    loads = jax.vmap(lambda f: base.with_tip_wrench(
        jnp.concatenate([f, jnp.asarray(base.tip_moment)])))(jnp.asarray(F3))
    sol = solve_batch(model, q, loads)
    if not np.all(sol.converged):
        bad = np.flatnonzero(~sol.converged)
        raise RuntimeError(f"ground truth: rows {bad.tolist()} did not converge")
    return np.asarray(jax.vmap(lambda p, R: pose_vector(p, R, kind))(
        jnp.asarray(sol.tip_position), jnp.asarray(sol.tip_rotation)))


def noisy_measurements(poses, actuations, measurement_cov, *, averaged: int = 1,
                       seed: int = 0):
    """Measurements $z_t = [p_t, \\tau_t] + \\delta_t$ with $\\delta_t$ the mean of
    `averaged` independent draws from $N(0, Q)$ (so $N(0, Q/\\text{averaged})$),
    seeded. Returns (T, n_z)."""
    if isinstance(averaged, bool) or not isinstance(averaged, int) or averaged < 1:
        raise ValueError(f"averaged must be a positive integer, got {averaged!r}")
    truth = np.concatenate([np.asarray(poses, float), np.asarray(actuations, float)], 1)
    Q = _covariance("measurement_cov", measurement_cov, truth.shape[1], allow_none=False)
    rng = np.random.default_rng(seed)
    noise = rng.multivariate_normal(np.zeros(truth.shape[1]), Q / averaged,
                                    size=truth.shape[0])
    return truth + noise


def force_jump_scenario(steps: int = 40):
    """Simulation (a) of §5.4.5: the tip force jumps from zero to (30, 30) mN after the
    first step while the actuators keep moving (τ circles around (120, −60) mN m with
    a 20 mN m radius over the run). Returns (actuations (T, 2) N m, forces (T, 2) N)."""
    t = np.arange(steps) / steps
    tau = np.stack([0.120 + 0.020 * np.sin(2 * np.pi * t),
                    -0.060 + 0.020 * (np.cos(2 * np.pi * t) - 1.0)], 1)
    F = np.where(np.arange(steps)[:, None] >= 1, 0.030, 0.0) * np.ones((steps, 2))
    return tau, F


def force_ramp_scenario(repeats: int = 1):
    """Simulation (b) of §5.4.5: fixed actuators (120, −60) mN m; the force rises from
    zero to (100, 100) mN in steps of (20, 20) mN (each held for `repeats` filter
    steps), in the robot's stiff direction."""
    F = np.repeat(np.arange(6) * 0.020, repeats)[:, None] * np.ones((1, 2))
    tau = np.tile([0.120, -0.060], (F.shape[0], 1))
    return tau, F


def mahalanobis_squared(err, cov):
    """$e^T \\Sigma^{-1} e$ (Cholesky), batched over leading axes."""
    err = jnp.asarray(err)
    L = jnp.linalg.cholesky(jnp.asarray(cov))
    w = jax.scipy.linalg.solve_triangular(L, err[..., None], lower=True)[..., 0]
    return jnp.sum(w * w, axis=-1)


def coverage_probability(dim: int, sigmas: float = 3.0) -> float:
    """Probability that a `dim`-dimensional Gaussian lies inside its `sigmas` ellipsoid
    (1 − e^{−9/2} ≈ 0.9889 for 3σ in 2-D)."""
    return float(jax.scipy.special.gammainc(dim / 2.0, sigmas**2 / 2.0))


__all__ = [
    "DISSERTATION_FORCE_PRIOR",
    "FilterState",
    "ForceEKF",
    "PoseCovariance",
    "coverage_probability",
    "dissertation_measurement_cov",
    "ellipse",
    "force_dimension",
    "force_jump_scenario",
    "force_ramp_scenario",
    "noisy_measurements",
    "true_poses",
    "mahalanobis_squared",
    "pose_covariance",
    "pose_difference",
    "pose_dimension",
    "pose_sensitivities",
    "pose_shift",
    "pose_vector",
]
