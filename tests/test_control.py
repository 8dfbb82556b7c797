"""Resolved-rate control (section 5.3): the DLS step's algebra, the pose error, motion
scaling, actuation limits, and the closed loop on the Table 5.1 robot."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import ctr_jax
from ctr_jax import Load, control
from ctr_jax.lie import exp_so3

ROBOT = ctr_jax.load_robot("table5_1")
Q0 = jnp.array([0.3, -0.5, 0.8, -0.25, -0.17, -0.05])


def test_dls_step_without_terms_solves_the_linearised_problem():
    rng = np.random.default_rng(0)
    J = jnp.asarray(rng.normal(size=(6, 6)))
    xi = jnp.asarray(rng.normal(size=6))
    W0 = jnp.asarray(rng.uniform(0.5, 2.0, size=6))
    dq = control.dls_step(J, xi, W0)
    np.testing.assert_allclose(J @ dq, xi, rtol=1e-10, atol=1e-12)


def test_damping_shrinks_and_bounds_the_step_near_a_singularity():
    U, _, Vt = np.linalg.svd(np.random.default_rng(1).normal(size=(6, 6)))
    xi = jnp.asarray(U[:, 5])  # asks for motion along the weakest direction
    J = jnp.asarray(U @ np.diag([1, 1, 1, 1, 1, 1e-5]) @ Vt)  # nearly singular

    def size(J, lam):
        terms = ((lam * jnp.ones(6), jnp.zeros(6)),) if lam else ()
        return float(jnp.linalg.norm(control.dls_step(J, xi, jnp.ones(6), terms)))

    sizes = [size(J, lam) for lam in (1e-8, 1e-3, 1.0)]
    assert sizes[0] > sizes[1] > sizes[2], sizes
    # Along the weak direction: |dq| = s / (s^2 + lambda) <= 1 / (2 sqrt(lambda)).
    for lam, got in zip((1e-8, 1e-3, 1.0), sizes):
        np.testing.assert_allclose(got, 1e-5 / (1e-10 + lam), rtol=1e-6)
    assert size(J, 0.0) == pytest.approx(1e5, rel=1e-6), "undamped: 1/s"
    # Exactly singular: damping keeps the step finite and bounded.
    Js = jnp.asarray(U @ np.diag([1, 1, 1, 1, 1, 0.0]) @ Vt)
    assert size(Js, 1e-3) < 1e-9
    assert np.isfinite(size(Js, 1e-3))


def test_pose_error_is_the_twist_to_first_order():
    R = exp_so3(jnp.array([0.3, -0.2, 0.5]))
    p = jnp.array([0.01, 0.02, 0.3])
    xi = jnp.array([1.0, -2.0, 0.5, 0.3, 0.1, -0.2])
    for eps in (1e-3, 1e-4):
        Rc = R @ exp_so3(eps * xi[3:])
        pc = p + R @ (eps * xi[:3])
        err = control.pose_error(p, R, pc, Rc) / eps
        np.testing.assert_allclose(err, xi, atol=5 * eps)


def test_motion_scaling_halves_positions_and_angles():
    w = jnp.array([0.2, -0.4, 0.1])
    p, R = control.scale_motion(jnp.array([0.02, 0.0, -0.01]), exp_so3(w), 0.5)
    np.testing.assert_allclose(p, [0.01, 0.0, -0.005])
    np.testing.assert_allclose(R, exp_so3(0.5 * w), atol=1e-14)
    _, R_id = control.scale_motion(jnp.zeros(3), jnp.eye(3), 0.5)
    np.testing.assert_array_equal(R_id, jnp.eye(3))


def test_admissible_step_never_crosses_the_translation_limits():
    q = jnp.array([0.0, 0.0, 0.0, -0.2, -0.1, -0.001])
    assert bool(ROBOT.is_admissible(q))
    out, t = control.admissible_step(ROBOT, q, jnp.array([5.0, 0, 0, 0.05, 0.05, 0.05]))
    assert 0.0 <= float(t) < 1.0 and bool(ROBOT.is_admissible(out))
    assert float(jnp.max(control.actuation_constraints(ROBOT, out))) <= 1e-12
    # Rotations are free: a rotation alone is never limited.
    out, t = control.admissible_step(ROBOT, q, jnp.array([5.0, -7.0, 1.0, 0, 0, 0]))
    assert float(t) == 1.0
    # The barrier pushes away from a limit it is near.
    _, v = control.JointLimits(jnp.ones(6), margin=2e-3)(ROBOT, q)
    assert float(v[5]) < 0.0, "the outer tube's base, 1 mm from the front, is pulled back"


@pytest.fixture(scope="module")
def ctrl():
    return control.ResolvedRates.for_robot(ROBOT, position_only=True, damping=1.0)


def test_tracking_a_line_reaches_sub_millimetre_error(ctrl):
    state = ctrl.init(Q0)
    p0 = np.asarray(state.solution.tip_position)
    # 10 mm along x and back up 5 mm in z, in 30 commanded poses, then hold the end.
    t = np.concatenate([np.linspace(0.0, 1.0, 30), np.ones(10)])[:, None]
    path = p0 + t * np.array([0.01, 0.0, -0.005])
    state, trace = control.track(ctrl, state, path, iterations_per_pose=2)
    assert bool(jnp.all(trace.accepted)) and bool(jnp.all(trace.converged))
    err = np.asarray(trace.position_error)
    assert err[5:].max() < 1e-3, err  # a damped loop lags a moving target a little
    assert err[-1] < 1e-5, "and converges on a held one"
    assert bool(jnp.all(jax.vmap(ROBOT.is_admissible)(trace.q)))


def test_pushing_against_a_limit_never_crosses_it(ctrl):
    state = ctrl.init(Q0)
    p0 = np.asarray(state.solution.tip_position)
    # Command the tip 0.3 m further along the base axis: the tubes run into their fronts.
    path = p0 + np.linspace(0.0, 1.0, 40)[:, None] * np.array([0.0, 0.0, 0.3])
    _, trace = control.track(ctrl, state, path)
    q = np.asarray(trace.q)
    assert np.all(np.isfinite(q))
    c = np.asarray(jax.vmap(lambda qq: control.actuation_constraints(ROBOT, qq))(trace.q))
    assert c.max() <= 1e-12


def test_a_failed_solve_keeps_the_last_good_actuation(ctrl):
    state = ctrl.init(Q0)
    p = state.solution.tip_position + jnp.array([0.002, 0.0, 0.0])
    R = state.solution.tip_rotation
    bad, info = ctrl.step(state, p, R, tip_wrench=jnp.full(6, jnp.nan))
    assert not bool(info.accepted) and not bool(info.converged)
    np.testing.assert_array_equal(bad.q, state.q)
    assert bool(jnp.all(jnp.isfinite(bad.q))) and int(bad.refused) == 1
    # A guard that trusts nothing refuses every step, and says it snapped.
    strict = control.ResolvedRates.for_robot(ROBOT, position_only=True, damping=1.0,
                                             snap_tolerance=-1.0)
    s2 = strict.init(Q0)
    s3, info = strict.step(s2, p, R)
    assert bool(info.snapped) and not bool(info.accepted)
    np.testing.assert_array_equal(s3.q, s2.q)


def test_clutch_freezes_and_re_anchors_without_a_jump(ctrl):
    state = ctrl.init(Q0)
    T = 24
    # The master moves 1 mm per sample along x; the clutch is out for samples 8..15.
    pm = np.zeros((T, 3))
    pm[:, 0] = 1e-3 * np.arange(T)
    Rm = np.broadcast_to(np.eye(3), (T, 3, 3))
    clutch = np.ones(T, bool)
    clutch[8:16] = False
    _, trace = control.teleoperate(ctrl, state, pm, Rm, clutch, scale=0.5)
    cmd = np.asarray(trace.command_position)
    # Clutch out: the command stays where it was.
    np.testing.assert_allclose(cmd[8:16], np.broadcast_to(cmd[7], (8, 3)), atol=0)
    # Clutch in: anchored at the robot's pose, so the command moves by one scaled
    # master step from it (no jump by the 8 mm the master travelled meanwhile).
    tip = np.asarray(trace.tip_position)
    assert np.linalg.norm(cmd[16] - tip[15]) < 1e-12
    # Scaled motion: 0.5 mm per master millimetre, in the frame the robot's tip had
    # at clutch-in (eq. 5.31).
    R0 = np.asarray(state.solution.tip_rotation)
    np.testing.assert_allclose(cmd[7] - cmd[1], R0 @ np.array([3e-3, 0, 0]), atol=1e-12)
    assert np.asarray(trace.position_error)[-1] < 1e-3


def test_loaded_controller_tracks_under_a_tip_force():
    load = Load(tip_force=(0.0, 0.0, -0.4))
    ctrl = control.ResolvedRates.for_robot(ROBOT, load, position_only=True, damping=1.0)
    state = ctrl.init(Q0)
    p0 = np.asarray(state.solution.tip_position)
    t = np.concatenate([np.linspace(0.0, 1.0, 20), np.ones(10)])[:, None]
    path = p0 + t * np.array([0.0, 0.008, 0.0])
    _, trace = control.track(ctrl, state, path, iterations_per_pose=2)
    assert bool(jnp.all(trace.accepted))
    err = np.asarray(trace.position_error)
    assert err[:20].max() < 1.5e-3 and err[-1] < 1e-5, err


def test_snap_guard_refuses_the_steps_across_a_fold():
    """The Table 3.1 robot's inner tube rotated past the fold of 3.2.8 (where the
    open-loop robot snaps), the loop given the followed branch's tip frames, continued
    smoothly past the fold: the stable part is tracked, the steps across the fold are
    refused, and the loop's tip never jumps (no snap), with no NaN command."""
    from ctr_jax.equilibria import follow_path

    robot = ctr_jax.load_robot("table3_1")
    angles = -np.radians(np.arange(0.0, 230.0, 2.0))
    qs = jnp.stack([jnp.array([a, 0.0, 0.0, 0.0]) for a in angles])
    path = follow_path(robot, qs)
    assert len(path.snap_indices) == 1
    k = path.snap_indices[0]
    assert 180.0 < np.degrees(-angles[k]) < 230.0
    tips = np.asarray(path.tip_position)
    open_jump = np.linalg.norm(tips[k] - tips[k - 1])
    cmd_p, cmd_R = control.continued_frames(path.tip_position,
                                            path.solutions.tip_rotation, k)
    np.testing.assert_allclose(cmd_p[: k], tips[: k])
    ctrl = control.ResolvedRates.for_robot(robot, damping=1.0)
    state, trace = control.track(ctrl, ctrl.init(qs[0]), cmd_p, cmd_R,
                                 iterations_per_pose=3)
    acc = np.asarray(trace.accepted)
    assert np.all(np.isfinite(np.asarray(trace.q)))
    assert acc[: k - 2].all(), "the stable part of the path is followed"
    assert np.asarray(trace.position_error)[: k - 2].max() < 2e-3
    assert not acc[k - 2 : k + 3].all(), "a step across the fold is refused"
    loop_step = np.linalg.norm(np.diff(np.asarray(trace.tip_position), axis=0), axis=1)
    assert open_jump > 0.02 and loop_step.max() < 0.25 * open_jump, (open_jump, loop_step.max())


def test_tendon_tensions_stay_non_negative():
    robot = ctr_jax.load_robot("tendon_prototype")
    q = jnp.array([0.1, 0.0, 0.5, 0.0, 0.0, 0.2])
    out, t = control.admissible_step(robot, q, jnp.array([-0.5, 0.3, 0.0, 0.0, 0.1, 0.0]))
    np.testing.assert_allclose(t, 0.2)
    np.testing.assert_allclose(out, [0.0, 0.06, 0.5, 0.0, 0.02, 0.2], atol=1e-15)
    assert bool(robot.is_admissible(out))


def test_damping_for_other_models_halves_an_error_along_one_actuator():
    """For a model without the dissertation's unit equivalence (tip moments of a rod),
    `for_robot` damps each actuator by the tracking weight of its own tip motion, so
    with `damping=1` a step asked for one actuator's motion is half of it."""
    from ctr_jax.workspace import demo_robot

    model, load, _, _ = demo_robot()
    ctrl = control.ResolvedRates.for_robot(model, load, position_only=True, damping=1.0)
    state = ctrl.init(model.default_actuation())
    J = state.solution.body_jacobian
    xi = 1e-3 * J[:, 0]
    values = tuple(term(model, state.q) for term in ctrl.terms[:1])  # damping alone
    dq = control.dls_step(J, xi, ctrl.tracking_weight, values)
    np.testing.assert_allclose(dq, [0.5e-3, 0.0], rtol=1e-6, atol=1e-12)
