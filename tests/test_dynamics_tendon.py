"""Tendon-robot dynamics (4.3 with the tendon loads of 4.2): the tendon robot without
tension is the rod, a sudden tension settles on the static model's solution, and the
`ctr-jax simulate` command."""

import json

import jax.numpy as jnp
import numpy as np
import pytest

import ctr_jax as cj
from ctr_jax import FixedStep, StraightRoute, TendonRobot
from ctr_jax.cli import main
from ctr_jax.dynamics import DynamicRod, DynamicTendonRobot, simulate

PROTO = cj.load_robot("tendon_prototype")


def test_an_untensioned_tendon_robot_moves_as_the_rod():
    """d'Alembert's inertia loads through the static tendon model (point-moment: the
    rod's vector field) give the rod's own dynamics to rounding."""
    rod = DynamicRod.from_material(0.5, 2e-3, 200e9, 7800.0, poisson_ratio=0.3)
    robot = TendonRobot(rod.rod, [StraightRoute(jnp.array([0.005, 0.0]))],
                        tendon_model="point_moment")
    dyn = DynamicTendonRobot.from_robot(robot, mass_per_length=float(rod.mass_per_length),
                                        inertia_per_length=rod.inertia_per_length)
    load = cj.Load(tip_force=(0.3, 0.0, 0.0))
    a = simulate(rod, duration=0.04, dt=2e-3, load=load, steps=20)
    b = simulate(dyn, duration=0.04, dt=2e-3, load=load, steps=20)
    assert bool(np.all(b.converged))
    assert float(np.max(np.abs(a.tip_position[-1] - a.tip_position[0]))) > 1e-3
    np.testing.assert_allclose(b.tip_position, a.tip_position, atol=1e-12)
    # The tendon's path length (straight, 5 mm off the axis) follows the bending.
    assert b.tendon_lengths.shape == (21, 1)
    assert float(b.tendon_lengths[-1, 0]) != pytest.approx(0.5, abs=1e-6)


@pytest.mark.parametrize("model", ["coupled", "point_moment"])
def test_a_sudden_tension_settles_on_the_static_solution(model):
    """The 4.4.1 prototype's backbone with a straight and the helical tendon, 1 N on
    each applied at once, drag 1 N·s/m², steps of 5 ms (the robot spans 7.7 bending
    decay lengths of a step: 2 shooting stretches): the tip overshoots and comes to
    rest on the static model's solution (its own default integrator) within 1e-6 m
    (measured 4.5e-7 m coupled, 2.4e-8 m point-moment), and on the static solution of
    the same grid to 2e-8 m."""
    robot = TendonRobot(PROTO.backbone, [StraightRoute(jnp.array([0.008, 0.0])),
                                         PROTO.routes[4]], tendon_model=model)
    dyn = DynamicTendonRobot.from_robot(robot, drag=1.0)
    tau = jnp.array([1.0, 1.0])
    steps = 24
    tr = simulate(dyn, duration=1.5, dt=5e-3, steps=steps, tension=tau)
    assert bool(np.all(tr.converged))
    np.testing.assert_allclose(tr.tension[-1], tau)
    static = cj.solve(robot, tau)
    same_grid = cj.solve(robot, tau, integrator=FixedStep(steps_per_segment=steps))
    start = np.asarray(tr.tip_position[0])
    travel = np.linalg.norm(np.asarray(static.tip_position) - start)
    overshoot = np.max(np.linalg.norm(np.asarray(tr.tip_position) - start, axis=1))
    assert travel > 0.05 and overshoot > 1.04 * travel
    np.testing.assert_allclose(tr.tip_position[-1], same_grid.tip_position, atol=2e-8)
    np.testing.assert_allclose(tr.tip_position[-1], static.tip_position, atol=1e-6)
    assert float(np.max(np.linalg.norm(tr.velocity[-1], axis=-1))) < 1e-6


def test_a_tension_step_at_one_millisecond_by_multiple_shooting():
    """The prototype's helical tendon pulled to 2 N at once, in steps of 1 ms: the
    rod spans 17 decay lengths of a step, beyond single shooting (refused), so each
    step is shot in 4 stretches; every step converges, mostly on one Jacobian, and the
    motion does not depend on the cut: 8 stretches give it to 1e-10 m. Where single
    shooting works (a 1 N ramp at 5 ms, 7.7 decay lengths: 2 stretches by default),
    both give the same motion."""
    from ctr_jax.dynamics import BDFAlpha, shooting_blocks

    dyn = DynamicTendonRobot.from_robot(PROTO.with_tendon_model("point_moment"), drag=1.0)
    unit = jnp.zeros(6).at[4].set(1.0)
    assert shooting_blocks(dyn, BDFAlpha(1e-3), 16) == 4
    with pytest.raises(ValueError, match="use blocks"):
        simulate(dyn, duration=0.03, dt=1e-3, steps=16, tension=2.0 * unit, blocks=1)
    four = simulate(dyn, duration=0.03, dt=1e-3, steps=16, tension=2.0 * unit)
    assert bool(np.all(four.converged)) and bool(np.all(four.result == cj.Result.successful))
    assert float(np.mean(four.iterations[1:])) < 2.5
    moved = np.linalg.norm(np.asarray(four.tip_position[-1] - four.tip_position[0]))
    assert moved > 5e-3

    def ramp(t):
        return unit * jnp.minimum(t / 0.05, 1.0)

    assert shooting_blocks(dyn, BDFAlpha(5e-3), 16) == 2
    single = simulate(dyn, duration=0.06, dt=5e-3, steps=16, tension=ramp, blocks=1)
    default = simulate(dyn, duration=0.06, dt=5e-3, steps=16, tension=ramp)
    assert bool(np.all(single.converged)) and bool(np.all(default.converged))
    np.testing.assert_allclose(default.tip_position, single.tip_position, atol=1e-10)


def test_trajectory_gradient_in_the_tension_matches_finite_differences():
    """d(tip at 10 ms)/d(tension) through ten steps of 1 ms, each shot in 4 stretches:
    forward mode (implicit derivatives of the whole multiple-shooting system at every
    step) against central differences."""
    import jax

    dyn = DynamicTendonRobot.from_robot(PROTO.with_tendon_model("point_moment"), drag=1.0)
    unit = jnp.zeros(6).at[4].set(1.0)

    def tip(tau):
        return simulate(dyn, duration=0.01, dt=1e-3, steps=16,
                        tension=tau * unit).tip_position[-1]

    g = jax.jacfwd(tip)(jnp.asarray(1.0))
    h = 1e-4
    fd = (tip(jnp.asarray(1.0 + h)) - tip(jnp.asarray(1.0 - h))) / (2 * h)
    assert float(jnp.linalg.norm(g)) > 1e-3
    np.testing.assert_allclose(g, fd, rtol=1e-5, atol=1e-9)


def test_tension_schedules_are_checked():
    dyn = DynamicTendonRobot.from_robot(PROTO)
    with pytest.raises(ValueError, match="tension must be 6 values"):
        simulate(dyn, duration=0.01, dt=5e-3, tension=[1.0, 2.0])
    with pytest.raises(ValueError, match="at step 2"):
        simulate(dyn, duration=0.01, dt=5e-3,
                 tension=np.array([[0.0] * 6, [0, 0, -1.0, 0, 0, 0]]))
    rod = DynamicRod.from_material(0.5, 2e-3, 200e9, 7800.0, poisson_ratio=0.3)
    with pytest.raises(ValueError, match="no tendons"):
        simulate(rod, duration=0.01, dt=5e-3, tension=[1.0])
    with pytest.raises(ValueError, match="mass_per_length"):
        DynamicTendonRobot.from_robot(PROTO, mass_per_length=-1.0)


ROBOT = """
type = "tendon"
tendon_model = "point_moment"
cross_section_radius = 0.010
[backbone]
length = 0.242
outer_diameter = 0.8e-3
youngs_modulus = 210e9
poisson_ratio = 0.3125
model = "kirchhoff"
weight_per_length = [-0.47, 0.0, 0.0]
[[tendons]]
route = "straight"
offset = [0.0, 0.008]
"""


def test_simulate_command_writes_the_trajectory(tmp_path, capsys):
    robot = tmp_path / "one.toml"
    robot.write_text(ROBOT)
    schedule = tmp_path / "schedule.csv"
    schedule.write_text("# a tension ramp and hold\nt,tau1\n0,0\n0.05,1.0\n1,1.0\n")
    out = tmp_path / "run"
    rc = main(["simulate", str(robot), "--duration", "0.2", "--dt", "0.005", "--schedule",
               str(schedule), "--drag", "1", "--out", str(out), "--animate", "--frames", "5"])
    assert rc == 0, capsys.readouterr().err
    for name in ("trajectory.npz", "tip.csv", "tip.png", "summary.json", "simulate.gif"):
        assert (out / name).stat().st_size > 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["steps"] == 40 and summary["not_converged"] == 0
    assert summary["shooting_stretches"] >= 1
    rows = (out / "tip.csv").read_text().splitlines()
    assert len(rows) == 42 and rows[0].startswith("t,px,py,pz,tau1")
    data = np.load(out / "trajectory.npz")
    np.testing.assert_allclose(data["tension"][[0, 5, 10, 40], 0], [0.0, 0.5, 1.0, 1.0])
    # Tendon along +y bends the tip towards +y.
    assert data["tip_position"][-1, 1] > 0.01


@pytest.mark.parametrize("extra, message", [
    (["--dt", "0.005", "--tension", "1", "2"], "one tension per tendon"),
    (["--dt", "0.005", "--tension", "-1"], "tendons can only"),
    (["--dt", "1e-7"], "too small for this grid"),
    (["--dt", "0.005", "--blocks", "3"], "must divide"),
    (["--dt", "0.005", "--alpha", "0.3"], "--alpha"),
])
def test_simulate_command_refuses_bad_input(tmp_path, capsys, extra, message):
    robot = tmp_path / "one.toml"
    robot.write_text(ROBOT)
    args = ["simulate", str(robot), "--duration", "0.01", "--out", str(tmp_path / "run")]
    assert main(args + extra) == 2
    assert message in capsys.readouterr().err


def test_simulate_command_checks_the_schedule(tmp_path, capsys):
    robot = tmp_path / "one.toml"
    robot.write_text(ROBOT)
    bad = tmp_path / "bad.csv"
    bad.write_text("t,tau1\n0,0\n0.1,1\n0.05,1\n")
    assert main(["simulate", str(robot), "--duration", "0.01", "--dt", "0.005", "--out",
                 str(tmp_path / "run"), "--schedule", str(bad)]) == 2
    assert "t must increase" in capsys.readouterr().err
    bad.write_text("t,tau2\n0,0\n")
    assert main(["simulate", str(robot), "--duration", "0.01", "--dt", "0.005", "--out",
                 str(tmp_path / "run"), "--schedule", str(bad)]) == 2
    assert "unknown column" in capsys.readouterr().err
