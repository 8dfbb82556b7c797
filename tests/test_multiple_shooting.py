"""Multiple shooting (`ctr_jax.MultipleShooting`): on well-conditioned static problems
it finds single shooting's solution, across point loads and tendon terminations (the
continuity conditions go through the model's jumps), with or without segments side by
side; bad settings are refused."""

import dataclasses
from typing import ClassVar

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import ctr_jax as cj
from ctr_jax import FixedStep, MultipleShooting, StraightRoute, TendonRobot

ROD = cj.load_robot("cantilever")
PROTO = cj.load_robot("tendon_prototype")
GRID = FixedStep(steps_per_segment=32)


def _agree(model, q, load, blocks):
    single = cj.solve(model, q, load, integrator=GRID)
    multiple = cj.solve(model, q, load, integrator=GRID, newton=MultipleShooting(blocks=blocks))
    assert bool(single.converged) and bool(multiple.converged)
    assert multiple.result == cj.Result.successful
    np.testing.assert_allclose(multiple.unknowns, single.unknowns, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(multiple.tip_position, single.tip_position, atol=1e-11)
    return single, multiple


def test_a_rod_with_a_point_load_as_single_shooting():
    """Two segments (a point load at mid-length), four stretches each: seven joints,
    one of them through the point load's jump."""
    load = cj.Load(tip_force=(0.3, 0.0, -0.1), point_arc_lengths=[0.25],
                   point_forces=[[0.0, 0.4, 0.0]])
    single, _ = _agree(ROD, None, load, 4)
    # The load bends the rod in both directions: a real problem, not the straight rod.
    assert float(jnp.min(jnp.abs(single.tip_position[:2]))) > 1e-3


def test_a_tendon_robot_whose_tendon_ends_early_as_single_shooting():
    """The termination load of a tendon that ends at mid-length is a jump between
    stretches; the point-moment and coupled models both."""
    for model in ("point_moment", "coupled"):
        robot = TendonRobot(PROTO.backbone, [StraightRoute(jnp.array([0.008, 0.0])),
                                             PROTO.routes[4]],
                            ends=[0.12, PROTO.backbone.length], tendon_model=model)
        _agree(robot, jnp.array([1.5, 0.8]), cj.Load(), 2)


class _OneSegmentAtATime(type(ROD)):
    """The rod, with segments handed over one at a time (static segment indices)."""

    scan_segments: ClassVar[bool] = False


def test_models_that_take_static_segment_indices():
    rod = _OneSegmentAtATime(**{f.name: getattr(ROD, f.name) for f in dataclasses.fields(ROD)})
    load = cj.Load(tip_force=(0.2, 0.1, 0.0), point_arc_lengths=[0.3],
                   point_forces=[[0.0, 0.0, 0.5]])
    _agree(rod, None, load, 2)


def test_derivatives_through_the_nodes_match_finite_differences():
    """`solve_nodes` attaches implicit derivatives of the whole multiple-shooting system;
    d(tip)/d(tip force) by forward mode against central differences."""
    ms = MultipleShooting(blocks=4)
    integrator = FixedStep(steps_per_segment=16)

    def tip(fx):
        load = cj.Load(tip_force=jnp.stack([fx, 0.1 * fx, jnp.zeros_like(fx)]))
        q = ROD.default_actuation()
        _, stats, _, states = ms.solve_nodes(ROD, q, load, ROD.initial_guess(q, load),
                                             integrator)
        assert bool(stats.converged)
        return states[-1, :3]

    g = jax.jacfwd(tip)(jnp.asarray(0.4))
    h = 1e-5
    fd = (tip(jnp.asarray(0.4 + h)) - tip(jnp.asarray(0.4 - h))) / (2 * h)
    assert float(jnp.abs(g[0])) > 0.01
    np.testing.assert_allclose(g, fd, rtol=1e-6, atol=1e-10)


def test_bad_settings_are_refused():
    with pytest.raises(ValueError, match="blocks"):
        MultipleShooting(blocks=0)
    with pytest.raises(ValueError, match="must divide"):
        cj.solve(ROD, None, integrator=GRID, newton=MultipleShooting(blocks=3))
    with pytest.raises(TypeError, match="FixedStep"):
        cj.solve(ROD, None, integrator=cj.Adaptive(), newton=MultipleShooting(blocks=2))
