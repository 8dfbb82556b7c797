import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ctr_jax import lie

vec = st.lists(st.floats(-3.0, 3.0), min_size=3, max_size=3).map(np.array)
twist = st.lists(st.floats(-2.0, 2.0), min_size=6, max_size=6).map(np.array)

exp_so3 = jax.jit(lie.exp_so3)
log_so3 = jax.jit(lie.log_so3)
exp_se3 = jax.jit(lie.exp_se3)
log_se3 = jax.jit(lie.log_se3)


@given(vec, vec)
@settings(max_examples=30, deadline=None)
def test_hat_is_cross_product_and_vee_inverts_it(u, a):
    assert np.allclose(lie.hat(jnp.asarray(u)) @ a, np.cross(u, a)), "hat(u) a != u x a"
    assert np.allclose(lie.vee(lie.hat(jnp.asarray(u))), u)
    xi = jnp.concatenate([jnp.asarray(a), jnp.asarray(u)])
    assert np.allclose(lie.vee6(lie.hat6(xi)), xi)


@given(vec)
@settings(max_examples=40, deadline=None)
def test_exp_is_orthonormal_and_log_inverts_it(w):
    if np.linalg.norm(w) >= np.pi - 1e-3:  # log is defined on |w| < pi
        w = w / np.linalg.norm(w) * (np.pi - 1e-3)
    R = exp_so3(jnp.asarray(w))
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-12), "R R^T != I"
    assert np.isclose(np.linalg.det(R), 1.0), "det R != 1"
    assert np.allclose(log_so3(R), w, atol=1e-9), "log(exp(w)) != w"


def test_exp_matches_matrix_exponential():
    from scipy.linalg import expm

    rng = np.random.default_rng(0)
    for _ in range(5):
        xi = rng.normal(size=6)
        assert np.allclose(exp_se3(jnp.asarray(xi)), expm(np.asarray(lie.hat6(xi))),
                           atol=1e-12)


@pytest.mark.parametrize("theta", [0.0, 1e-9, 1e-5, 1.0, np.pi - 1e-7, np.pi])
def test_log_near_identity_and_half_turn(theta):
    axis = np.array([1.0, -2.0, 0.5]) / np.linalg.norm([1.0, -2.0, 0.5])
    R = exp_so3(jnp.asarray(theta * axis))
    w = log_so3(R)
    assert np.allclose(exp_so3(w), R, atol=1e-10), f"exp(log R) != R at theta={theta}"
    assert abs(np.linalg.norm(w) - theta) < 1e-7


@given(twist)
@settings(max_examples=30, deadline=None)
def test_log_se3_inverts_exp(xi):
    if np.linalg.norm(xi[3:]) >= np.pi - 1e-3:
        xi[3:] = xi[3:] / np.linalg.norm(xi[3:]) * (np.pi - 1e-3)
    assert np.allclose(log_se3(exp_se3(jnp.asarray(xi))), xi, atol=1e-8)


@given(twist, twist, twist)
@settings(max_examples=25, deadline=None)
def test_adjoint_is_a_homomorphism_and_maps_twists(a, b, xi):
    g, h = exp_se3(jnp.asarray(a)), exp_se3(jnp.asarray(b))
    assert np.allclose(lie.adjoint(g @ h), lie.adjoint(g) @ lie.adjoint(h), atol=1e-10)
    # Ad_g xi = (g xi^ g^-1)^v
    lhs = lie.adjoint(g) @ xi
    rhs = lie.vee6(g @ lie.hat6(jnp.asarray(xi)) @ lie.inverse_transform(g))
    assert np.allclose(lhs, rhs, atol=1e-10)
    assert np.allclose(lie.inverse_transform(g) @ g, np.eye(4), atol=1e-12)


def test_twists_from_derivatives():
    # g(t) = exp(t xi) g0 has spatial twist xi; g0 exp(t xi) has body twist xi.
    xi = jnp.array([0.3, -0.1, 0.2, 0.5, 0.4, -0.7])
    g0 = exp_se3(jnp.array([0.1, 0.2, 0.3, -0.4, 0.2, 0.1]))
    dg_s = jax.jacfwd(lambda t: exp_se3(t * xi) @ g0)(0.0)
    dg_b = jax.jacfwd(lambda t: g0 @ exp_se3(t * xi))(0.0)
    assert np.allclose(lie.spatial_twist(g0, dg_s), xi, atol=1e-12)
    assert np.allclose(lie.body_twist(g0, dg_b), xi, atol=1e-12)
    p, R = g0[:3, 3], g0[:3, :3]
    assert np.allclose(
        lie.spatial_twist_from_pose(p, R, dg_s[:3, 3], dg_s[:3, :3]), xi, atol=1e-12
    )


def test_exp_is_differentiable_at_zero():
    J = jax.jacfwd(lambda w: exp_so3(w) @ jnp.array([0.0, 0.0, 1.0]))(jnp.zeros(3))
    # d/dw (exp(w^) e3) at 0 = -e3^ = [[0,1,0],[-1,0,0],[0,0,0]]
    assert np.allclose(J, -np.asarray(lie.hat(jnp.array([0.0, 0.0, 1.0]))))
    assert np.all(np.isfinite(jax.grad(lambda w: jnp.sum(log_so3(exp_so3(w))))(jnp.zeros(3))))


def test_euler_xyz_composes_elementary_rotations():
    a, b, c = 0.3, -0.5, 1.1
    Rx = exp_so3(jnp.array([a, 0.0, 0.0]))
    Ry = exp_so3(jnp.array([0.0, b, 0.0]))
    Rz = exp_so3(jnp.array([0.0, 0.0, c]))
    assert np.allclose(lie.euler_xyz(jnp.array([a, b, c])), Rx @ Ry @ Rz)
