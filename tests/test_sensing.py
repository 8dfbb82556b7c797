"""Force sensing (§5.4): the planar robot, pose sensitivities, uncertainty and the EKF."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import ctr_jax
from ctr_jax import Load, sensing
from ctr_jax.models.planar import PlanarTendonRobot, dissertation_robot

ROBOT = dissertation_robot()
EI = float(ROBOT.bending_stiffness)
L = 0.242


def _pose(q, F=(0.0, 0.0)):
    sol = ctr_jax.solve(ROBOT, jnp.asarray(q), Load(tip_force=(F[0], F[1], 0.0)))
    assert bool(sol.converged)
    return np.asarray(sensing.pose_vector(sol.tip_position, sol.tip_rotation, "planar"))


def test_prototype_parameters():
    # §5.4.3: L = 242 mm, d = 0.8 mm, E = 210 GPa: EI ≈ 0.0042 N m².
    assert EI == pytest.approx(210e9 * np.pi * 0.8e-3**4 / 64)
    assert EI == pytest.approx(0.0042, rel=0.01)


def test_unloaded_shape_is_two_circular_arcs():
    """Without a force the curvature is piecewise constant (eq. 5.39): u = (τ1 + τ2)/EI
    on [0, L/2], τ2/EI on [L/2, L]."""
    t1, t2 = 0.12, -0.06
    u1, u2 = (t1 + t2) / EI, t2 / EI
    th1 = u1 * L / 2
    x1, y1 = np.sin(th1) / u1, (1 - np.cos(th1)) / u1
    th2 = th1 + u2 * L / 2
    x2 = x1 + (np.sin(th2) - np.sin(th1)) / u2
    y2 = y1 - (np.cos(th2) - np.cos(th1)) / u2
    np.testing.assert_allclose(_pose([t1, t2]), [x2, y2, th2], atol=1e-10)


def test_sensitivities_match_small_deflection_beam_theory():
    """At the straight configuration J and C are the linear cantilever's: a moment τ at
    s0 gives y = τ s0 (L - s0/2)/EI, θ = τ s0/EI; a tip force F_y gives y = F L³/3EI,
    θ = F L²/2EI; nothing moves along x."""
    jac = ctr_jax.jacobians(ROBOT, jnp.zeros(2), Load())
    J, C = sensing.pose_sensitivities(jac.tip_position, jac.spatial_jacobian,
                                      jac.spatial_compliance, "planar")
    s0 = L / 2
    J_beam = np.array([[0.0, 0.0],
                       [s0 * (L - s0 / 2) / EI, L**2 / (2 * EI)],
                       [s0 / EI, L / EI]])
    C_beam = np.array([[0.0, 0.0], [0.0, L**3 / (3 * EI)], [0.0, L**2 / (2 * EI)]])
    np.testing.assert_allclose(J, J_beam, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(C, C_beam, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("method", ["propagation", "autodiff"])
def test_pose_jacobians_match_finite_differences(method):
    q, F = np.array([0.12, -0.06]), np.array([0.02, -0.01])
    jac = ctr_jax.jacobians(ROBOT, jnp.asarray(q), Load(tip_force=(*F, 0.0)), method=method)
    J, C = sensing.pose_sensitivities(jac.tip_position, jac.spatial_jacobian,
                                      jac.spatial_compliance, "planar")
    h = 1e-6
    J_fd = np.stack([(_pose(q + h * e, F) - _pose(q - h * e, F)) / (2 * h)
                     for e in np.eye(2)], 1)
    C_fd = np.stack([(_pose(q, F + h * e) - _pose(q, F - h * e)) / (2 * h)
                     for e in np.eye(2)], 1)
    np.testing.assert_allclose(J, J_fd, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(C, C_fd, rtol=1e-6, atol=1e-6)


def test_pose_covariance_is_J_sigma_J_transpose_and_along_ends_at_the_tip():
    q = np.array([0.12, -0.06])
    S_tau = np.array([[1.0, 0.3], [0.3, 2.0]]) * 1e-6
    S_F = 1e-4 * np.eye(2)
    pc = sensing.pose_covariance(ROBOT, q, actuation_cov=S_tau, force_cov=S_F,
                                 kind="planar", along=True)
    J, C = np.asarray(pc.jacobian), np.asarray(pc.compliance)
    np.testing.assert_allclose(pc.covariance, J @ S_tau @ J.T + C @ S_F @ C.T, rtol=1e-12)
    # The last node is the tip: its position covariance is the tip's (x, y) block.
    np.testing.assert_allclose(pc.covariance_along[-1][:2, :2], pc.covariance[:2, :2],
                               rtol=1e-8, atol=1e-16)
    # The base does not move.
    np.testing.assert_allclose(pc.covariance_along[0], 0.0, atol=1e-20)
    # Figure 5.8's point: the tip ellipse is long and thin (ill-conditioned J).
    w = np.linalg.eigvalsh(sensing.pose_covariance(
        ROBOT, q, actuation_cov=1e-6, kind="planar").covariance[:2, :2])
    assert w[1] / w[0] > 100


def test_parameter_covariance_matches_finite_differences():
    """A 5 % uncertainty in EI, propagated through the solve, against the central
    difference of the tip in EI."""
    import equinox as eqx

    q = np.array([0.12, -0.06])
    var = (0.05 * EI) ** 2
    pc = sensing.pose_covariance(ROBOT, q, kind="planar",
                                 parameter_cov={"bending_stiffness": var})

    def pose(ei):
        m = eqx.tree_at(lambda r: r.bending_stiffness, ROBOT, jnp.asarray(ei))
        sol = ctr_jax.solve(m, jnp.asarray(q), Load())
        return np.asarray(sensing.pose_vector(sol.tip_position, sol.tip_rotation, "planar"))

    h = 1e-6 * EI
    d = (pose(EI + h) - pose(EI - h)) / (2 * h)
    np.testing.assert_allclose(pc.covariance, var * np.outer(d, d), rtol=1e-6, atol=1e-12)
    # The same robot measured as a 3-D pose: its (x, y, rotation about z) block is the
    # planar one, the rotation rows being angular velocities like J's and C's.
    pose6 = sensing.pose_covariance(ROBOT, q, kind="pose",
                                    parameter_cov={"bending_stiffness": var})
    block = np.asarray(pose6.covariance)[np.ix_([0, 1, 5], [0, 1, 5])]
    np.testing.assert_allclose(block, pc.covariance, rtol=1e-9, atol=1e-15)
    with pytest.raises(ValueError, match="no field"):
        sensing.pose_covariance(ROBOT, q, kind="planar", parameter_cov={"nope": 1.0})


def test_ellipse_has_the_covariance_axes():
    cov = np.array([[4.0, 1.0], [1.0, 2.0]])
    e = sensing.ellipse([1.0, -1.0], cov, sigma=3.0, num=400) - [1.0, -1.0]
    d2 = np.einsum("ni,ij,nj->n", e, np.linalg.inv(cov), e)
    np.testing.assert_allclose(d2, 9.0, rtol=1e-12)


_FILTERS = {}


def _ekf(carried=False):
    """One filter per kind for the whole module (each compiles its solver once)."""
    if carried not in _FILTERS:
        kw = {"force_process_cov": 1e-6} if carried else {}
        _FILTERS[carried] = sensing.ForceEKF(ROBOT, **kw)
    return _FILTERS[carried]


def test_noise_free_filter_recovers_the_force():
    """Exact measurements and a tiny Q: the first step is the linearised estimate (a
    second-order error), the next ones converge to the true force."""
    q, F = np.array([0.12, -0.06]), np.array([0.01, 0.01])
    z = np.concatenate([_pose(q, F), q])
    ekf, Q = _ekf(), 1e-16 * np.eye(5)
    st = ekf.step(ekf.init(z), z, Q)
    assert np.linalg.norm(np.asarray(ekf.force(st)) - F) < 0.05 * np.linalg.norm(F)
    for _ in range(4):
        st = ekf.step(st, z, Q)
    np.testing.assert_allclose(ekf.force(st), F, atol=1e-9)
    assert bool(st.converged)


def test_covariances_stay_symmetric_and_definite_over_1000_steps():
    q, F = np.array([0.12, -0.06]), np.array([0.03, 0.03])
    Q = sensing.dissertation_measurement_cov()
    z = sensing.noisy_measurements(np.tile(_pose(q, F), (1000, 1)), np.tile(q, (1000, 1)),
                                   Q, seed=3)
    for carried in (False, True):
        ekf = _ekf(carried)
        states = ekf.run(ekf.init(z[0]), z)
        P = np.asarray(states.covariance)
        assert np.all(np.asarray(states.converged))
        np.testing.assert_array_equal(P, np.swapaxes(P, 1, 2))
        # [τ, F] is Gaussian with a positive definite covariance; the pose is
        # p = g(τ, F), so the full matrix is only semi-definite (rank 4 of 7).
        assert np.all(np.linalg.eigvalsh(P[:, 3:, 3:]) > 0)
        w = np.linalg.eigvalsh(P)
        assert np.all(w > -1e-12 * w[:, -1:])


def test_three_sigma_coverage_of_the_dissertation_filter():
    """Over seeded runs of simulation (a) with 10 averaged measurements, the true force
    lies inside the 3σ ellipse about as often as a 2-D Gaussian's (98.9 %) — within
    the filter's known overconfidence (it uses the actuator measurement twice, in the
    input distribution and in the update): measured 93 %."""
    tau, F = sensing.force_jump_scenario(20)
    poses = sensing.true_poses(ROBOT, tau, F)
    ekf = _ekf()
    Q = sensing.dissertation_measurement_cov()
    inside = []
    for seed in range(12):
        z = sensing.noisy_measurements(poses, tau, Q, averaged=10, seed=seed)
        states = ekf.run(ekf.init(z[0]), z[1:], Q / 10)
        d2 = sensing.mahalanobis_squared(np.asarray(ekf.force(states)) - F[1:],
                                         ekf.force_covariance(states))
        inside.append(np.mean(np.asarray(d2) <= 9.0))
    assert sensing.coverage_probability(2) == pytest.approx(1 - np.exp(-4.5))
    assert 0.85 < np.mean(inside) <= 1.0


def test_using_the_actuation_measurement_once_is_less_confident():
    """The dissertation's update uses the actuation measurement a second time; without
    that the force covariance can only be larger (less information)."""
    q, F = np.array([0.12, -0.06]), np.array([0.03, 0.03])
    z = np.concatenate([_pose(q, F), q])
    twice = _ekf()
    once = sensing.ForceEKF(ROBOT, actuation_in_update=False)
    P2 = np.asarray(twice.force_covariance(twice.step(twice.init(z), z)))
    P1 = np.asarray(once.force_covariance(once.step(once.init(z), z)))
    assert np.min(np.linalg.eigvalsh(P1 - P2)) > 0


def test_position_filter_on_a_precurved_rod_estimates_a_3d_force():
    """Beyond the plane: a precurved rod, tip position measured to 10 µm, a constant 3-D
    tip force."""
    rod = ctr_jax.load_robot("precurved_rod")
    assert rod.num_actuators == 0
    F = np.array([0.004, -0.002, 0.003])
    Qm = 1e-10 * np.eye(3)
    p = sensing.true_poses(rod, np.zeros((1, 0)), F[None], kind="position")
    z = sensing.noisy_measurements(np.repeat(p, 30, 0), np.zeros((30, 0)), Qm, seed=0)
    ekf = sensing.ForceEKF(rod, measurement="position", measurement_cov=Qm,
                           force_prior_cov=0.01**2, force_process_cov=0.0, iterations=3)
    states = ekf.run(ekf.init(z[0]), z[1:])
    est, cov = np.asarray(ekf.force(states))[-1], np.asarray(ekf.force_covariance(states))[-1]
    sigma = np.sqrt(np.diag(cov))
    assert np.all(np.abs(est - F) < 4 * sigma + 1e-9)
    assert np.all(sigma < 0.01)
    # The same rod (no actuators) with a 6-DOF tracker and a mid-length point.
    w = jnp.concatenate([jnp.asarray(F), jnp.zeros(3)])
    sol = ctr_jax.solve(rod, None, Load(tip_force=tuple(F)))
    res = ctr_jax.realtime_solver(rod, points=(0.15,))(jnp.zeros(0), w, sol.unknowns)
    truth = np.concatenate([sensing.pose_vector(res.tip_position, res.tip_rotation, "pose"),
                            np.asarray(res.point_positions).ravel()])
    Q6 = np.diag([1e-10] * 3 + [1e-6] * 3 + [1e-10] * 3)
    z6 = sensing.noisy_measurements(np.tile(truth, (12, 1)), np.zeros((12, 0)), Q6, seed=0)
    ekf6 = sensing.ForceEKF(rod, measurement="pose", points=(0.15,), measurement_cov=Q6,
                            force_prior_cov=0.01**2, force_process_cov=0.0, iterations=8)
    states6 = ekf6.run(ekf6.init(z6[0]), z6[1:])
    est6 = np.asarray(ekf6.force(states6))[-1]
    cov6 = np.asarray(ekf6.force_covariance(states6))[-1]
    assert float(sensing.mahalanobis_squared(est6 - F, cov6)) < 16.0


def test_bad_inputs_get_clear_errors():
    with pytest.raises(ValueError, match="positive definite"):
        sensing.ForceEKF(ROBOT, measurement_cov=np.diag([1.0, 1.0, 1.0, 1.0, -1.0]))
    with pytest.raises(ValueError, match="symmetric"):
        sensing.ForceEKF(ROBOT, force_prior_cov=[[1.0, 0.5], [0.0, 1.0]])
    with pytest.raises(ValueError, match=r"shape \(5, 5\)"):
        sensing.ForceEKF(ROBOT, measurement_cov=np.eye(4))
    with pytest.raises(ValueError, match="iterations"):
        sensing.ForceEKF(ROBOT, iterations=0)
    ekf = _ekf()
    st = ekf.init(np.concatenate([_pose([0.1, 0.0]), [0.1, 0.0]]))
    with pytest.raises(ValueError, match="5 entries"):
        ekf.step(st, np.zeros(4))
    with pytest.raises(ValueError, match="finite"):
        ekf.step(st, np.full(5, np.nan))
    with pytest.raises(ValueError, match="measurement"):
        sensing.ForceEKF(ROBOT, measurement="orientation")
    with pytest.raises(ValueError, match="measurement_cov: required"):
        sensing.ForceEKF(ROBOT, measurement="position")
    with pytest.raises(ValueError, match="last torque acts at the tip"):
        PlanarTendonRobot(0.2, 1e-3, torque_arc_lengths=(0.1, 0.15))
    with pytest.raises(ValueError, match="point loads"):
        ctr_jax.solve(ROBOT, jnp.zeros(2), Load(point_arc_lengths=[0.1],
                                                 point_forces=[[0.0, 0.1, 0.0]]))


def test_step_is_jittable_inside_user_code():
    ekf = _ekf()
    q = np.array([0.12, -0.06])
    z = jnp.asarray(np.concatenate([_pose(q), q]))
    st = ekf.init(z)
    Q = jnp.asarray(sensing.dissertation_measurement_cov())
    twice = jax.jit(lambda s, z: ekf.step_compiled(ekf.step_compiled(s, z, Q), z, Q))
    out = twice(st, z)
    np.testing.assert_allclose(ekf.force(out), 0.0, atol=1e-12)


def test_sense_command_line(tmp_path, capsys):
    """`ctr-jax sense`: the CSV in, the estimates out (the same as the API's), clear
    errors with exit status 2."""
    import csv

    from ctr_jax.cli import main

    tau, F = sensing.force_jump_scenario(8)
    Q = sensing.dissertation_measurement_cov()
    z = sensing.noisy_measurements(sensing.true_poses(ROBOT, tau, F), tau, Q, seed=5)
    path = tmp_path / "m.csv"
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["time", "x", "y", "theta", "q1", "q2"])
        w.writerows([[i, *row] for i, row in enumerate(z)])
    out = tmp_path / "est.csv"
    assert main(["sense", "planar_prototype", "--measurements", str(path),
                 "--out", str(out)]) == 0
    with open(out) as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 7
    ekf = _ekf()
    states = ekf.run(ekf.init(z[0]), z[1:])
    got = np.array([[float(r["F_x"]), float(r["F_y"])] for r in rows])
    np.testing.assert_allclose(got, ekf.force(states), rtol=1e-7, atol=1e-12)
    np.testing.assert_allclose([float(r["sigma_F_y"]) for r in rows],
                               np.sqrt(np.asarray(ekf.force_covariance(states))[:, 1, 1]),
                               rtol=1e-5)
    capsys.readouterr()
    bad = tmp_path / "bad.csv"
    bad.write_text("x,y,theta,q1\n0,0,0,0\n0,0,0,0\n")
    assert main(["sense", "planar_prototype", "--measurements", str(bad)]) == 2
    assert "missing column(s) q2" in capsys.readouterr().err
    bad.write_text("x,y,theta,q1,q2\n0,0,0,0,oops\n0,0,0,0,0\n")
    assert main(["sense", "planar_prototype", "--measurements", str(bad)]) == 2
    assert "line 2" in capsys.readouterr().err
    assert main(["sense", "planar_prototype", "--measurements", str(path),
                 "--position-sigma", "0"]) == 2
    capsys.readouterr()
    assert main(["sense", "planar_prototype", "--measurements", str(path),
                 "--points", "0.1"]) == 2
    assert "--points" in capsys.readouterr().err
    bad.write_text("px,py,pz,rx,ry,q1\n0,0,0,0,0,0\n0,0,0,0,0,0\n")
    assert main(["sense", "precurved_rod", "--measurement", "pose", "--points", "0.15",
                 "--measurements", str(bad)]) == 2
    assert "missing column(s) rz, b1x, b1y, b1z" in capsys.readouterr().err


def test_pose_difference_and_shift_are_inverse_on_the_rotation_group():
    rng = np.random.default_rng(3)
    a = jnp.asarray(np.concatenate([rng.normal(size=3), 0.8 * rng.normal(size=3), [1.0]]))
    d = jnp.asarray(np.concatenate([rng.normal(size=3), 0.3 * rng.normal(size=3), [0.5]]))
    b = sensing.pose_shift(a, d, "pose")
    np.testing.assert_allclose(sensing.pose_difference(b, a, "pose"), d, atol=1e-12)
    # The orientation part is the spatial rotation from a to b: R_b = exp(d) R_a.
    from ctr_jax.lie import exp_so3

    np.testing.assert_allclose(exp_so3(b[3:6]), exp_so3(d[3:6]) @ exp_so3(a[3:6]),
                               atol=1e-12)
    # Planar angles wrap: 179° ⊖ (-179°) = -2°.
    t = np.radians
    diff = sensing.pose_difference(jnp.array([0.0, 0.0, t(179.0)]),
                                   jnp.array([0.0, 0.0, t(-179.0)]), "planar")
    np.testing.assert_allclose(diff[2], t(-2.0), atol=1e-12)


def _demo():
    from ctr_jax.workspace import demo_robot

    model, load, _, _ = demo_robot()
    return model, load


def test_realtime_backbone_points_match_the_tip_and_finite_differences():
    """`realtime_solver(points=…)`: a point at the tip has the tip's pose, J and C; a
    mid-point's position, J and C equal central differences of repeated solves."""
    model, load = _demo()
    L_rod = 0.3
    step = ctr_jax.realtime_solver(model, load, points=(0.12, L_rod))
    q = jnp.asarray([0.006, -0.003])  # tip moments (N m)
    w = jnp.asarray([0.01, -0.02, 0.005, 0.0, 0.0, 0.0])
    guess = model.initial_guess(q, load)
    out = step(q, w, guess)
    assert bool(out.converged)
    np.testing.assert_allclose(out.point_positions[1], out.tip_position, atol=1e-14)
    np.testing.assert_allclose(out.point_spatial_jacobian[1], out.spatial_jacobian,
                               atol=1e-12)
    np.testing.assert_allclose(out.point_spatial_compliance[1], out.spatial_compliance,
                               atol=1e-12)

    def point(qq, ww):
        res = step(jnp.asarray(qq), jnp.asarray(ww), out.unknowns)
        assert bool(res.converged)
        return np.asarray(res.point_positions[0])

    h = 1e-6
    p0 = np.asarray(out.point_positions[0])
    Jp, Cp = sensing.pose_sensitivities(p0, out.point_spatial_jacobian[0],
                                        out.point_spatial_compliance[0], "position")
    for j in range(2):
        e = jnp.zeros(2).at[j].set(h)
        dq = (point(q + e, w) - point(q - e, w)) / (2 * h)
        np.testing.assert_allclose(Jp[:, j], dq, rtol=1e-6, atol=1e-10)
    for j in range(3):
        e = jnp.zeros(6).at[j].set(h)
        dF = (point(q, w + e) - point(q, w - e)) / (2 * h)
        np.testing.assert_allclose(Cp[:, j], dF, rtol=1e-6, atol=1e-10)
    # The point lies on the backbone of the plain solve, at s = 0.12.
    sol = ctr_jax.solve(model, q, load.with_tip_wrench(w))
    s = np.asarray(sol.s)
    i = int(np.argmin(np.abs(s - 0.12)))
    if abs(s[i] - 0.12) < 1e-12:
        np.testing.assert_allclose(sol.position[i], p0, atol=1e-9)
    with pytest.raises(ValueError, match="points"):
        ctr_jax.realtime_solver(model, load, points=(0.0,))
    with pytest.raises(ValueError, match="beyond the tip"):
        ctr_jax.realtime_solver(model, load, points=(0.5,))
    with pytest.raises(ValueError, match="jacobians=True"):
        ctr_jax.realtime_solver(model, load, points=(0.1,), jacobians=False)


def test_pose_and_point_measurements_sharpen_the_3d_estimate():
    """A 6-DOF tracker at the tip and a position tracker at mid-length: the estimate
    stays within 4σ of the true force, and each added measurement shrinks its
    covariance (more information, in the Loewner order)."""
    model, load = _demo()
    q = np.array([0.006, -0.003])
    F = np.array([0.004, -0.002, 0.003])
    T = 12
    est = {}
    for kind, points in (("position", None), ("pose", None), ("pose", (0.15,))):
        ekf_kind = sensing.ForceEKF(model, load, measurement=kind, points=points,
                                    measurement_cov=np.diag(
                                        [1e-10] * 3 + [1e-6] * (3 if kind == "pose" else 0)
                                        + [1e-10] * (3 if points else 0) + [1e-8] * 2),
                                    force_prior_cov=0.01**2, force_process_cov=0.0,
                                    iterations=8, actuation_in_update=False)
        sol = ctr_jax.solve(model, jnp.asarray(q), load.with_tip_wrench(
            jnp.concatenate([jnp.asarray(F), jnp.zeros(3)])))
        truth = [np.asarray(sensing.pose_vector(sol.tip_position, sol.tip_rotation, kind))]
        if points:
            step = ctr_jax.realtime_solver(model, load, points=points)
            res = step(jnp.asarray(q), jnp.concatenate([jnp.asarray(F), jnp.zeros(3)]),
                       sol.unknowns)
            truth.append(np.asarray(res.point_positions).reshape(-1))
        truth = np.concatenate(truth)
        z = sensing.noisy_measurements(np.tile(truth, (T, 1)), np.tile(q, (T, 1)),
                                       ekf_kind.measurement_cov, seed=2)
        states = ekf_kind.run(ekf_kind.init(z[0]), z[1:])
        assert np.all(np.asarray(states.converged))
        f = np.asarray(ekf_kind.force(states))[-1]
        cov = np.asarray(ekf_kind.force_covariance(states))[-1]
        assert float(sensing.mahalanobis_squared(f - F, cov)) < 16.0
        est[(kind, points)] = cov
    c = list(est.values())
    assert np.min(np.linalg.eigvalsh(c[0] - c[1])) > 0
    assert np.min(np.linalg.eigvalsh(c[1] - c[2])) > 0
    with pytest.raises(ValueError, match="points"):
        sensing.ForceEKF(ROBOT, points=(0.1,))
    with pytest.raises(ValueError, match=r"pose \(6\), points \(3\), actuation \(2\)"):
        ekf_kind.step(ekf_kind.init(z[0]), np.zeros(5))
