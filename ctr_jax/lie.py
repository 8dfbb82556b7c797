"""Lie-group utilities on SO(3) and SE(3).

Conventions (as in the dissertation, chapter 2): twists are ordered $[v; \\omega]$
(linear part first), homogeneous transforms are $4 \\times 4$ matrices
$g = [[R, p], [0, 1]]$, and the adjoint is $\\mathrm{Ad}_g = [[R, \\hat p R], [0, R]]$.

Every function works on a single element; `jax.vmap` it for batches. The exponential
and logarithm are smooth at the identity (Taylor branches behind a double `where`), so
they can be differentiated there.
"""

import jax.numpy as jnp
from jaxtyping import Array, Float

from ._custom_types import Mat3, Mat4, Mat6, Vec3, Vec6

_SMALL = 1e-4


def hat(u: Vec3) -> Mat3:
    """The skew-symmetric matrix $\\hat u$ with $\\hat u\\, a = u \\times a$."""
    ux, uy, uz = u[0], u[1], u[2]
    zero = jnp.zeros_like(ux)
    return jnp.stack(
        [
            jnp.stack([zero, -uz, uy]),
            jnp.stack([uz, zero, -ux]),
            jnp.stack([-uy, ux, zero]),
        ]
    )


def transpose_times(R: Mat3, v: Vec3) -> Vec3:
    """$R^T v$ written out: in vector fields evaluated thousands of times per solve,
    XLA on CPU runs three fused multiply-adds faster than a 3×3 matrix product."""
    return R[0] * v[0] + R[1] * v[1] + R[2] * v[2]


def times(R: Mat3, v: Vec3) -> Vec3:
    """$R v$ written out (see [`transpose_times`][])."""
    return R[:, 0] * v[0] + R[:, 1] * v[1] + R[:, 2] * v[2]


def times_hat(R: Mat3, ux, uy, uz) -> Float[Array, "9"]:
    """$R \\hat u$ written out column by column ($\\hat u e_j = u \\times e_j$), flat
    row-major; `uz=None` for $u_z = 0$."""
    r1, r2, r3 = R[:, 0], R[:, 1], R[:, 2]
    if uz is None:
        c1, c2 = -uy * r3, ux * r3
    else:
        c1, c2 = uz * r2 - uy * r3, ux * r3 - uz * r1
    c3 = uy * r1 - ux * r2
    return jnp.stack([c1, c2, c3], axis=1).reshape(9)


def cross(a: Vec3, b: Vec3) -> Vec3:
    """$a \\times b$ written out."""
    return jnp.stack(
        [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
    )


def vee(u_hat: Mat3) -> Vec3:
    """Inverse of [`hat`][]: the vector of a skew-symmetric matrix (its skew part)."""
    return 0.5 * jnp.stack(
        [
            u_hat[2, 1] - u_hat[1, 2],
            u_hat[0, 2] - u_hat[2, 0],
            u_hat[1, 0] - u_hat[0, 1],
        ]
    )


def hat6(xi: Vec6) -> Mat4:
    """The $4 \\times 4$ matrix $\\hat\\xi$ of a twist $\\xi = [v; \\omega]$."""
    top = jnp.concatenate([hat(xi[3:]), xi[:3, None]], axis=1)
    return jnp.concatenate([top, jnp.zeros((1, 4), xi.dtype)], axis=0)


def vee6(xi_hat: Mat4) -> Vec6:
    """Inverse of [`hat6`][]: $[v; \\omega]$ of an element of se(3)."""
    return jnp.concatenate([xi_hat[:3, 3], vee(xi_hat[:3, :3])])


def _safe_norm(w: Vec3) -> tuple[Float[Array, ""], Float[Array, ""]]:
    theta2 = jnp.dot(w, w)
    small = theta2 < _SMALL**2
    theta = jnp.sqrt(jnp.where(small, 1.0, theta2))
    return jnp.where(small, 0.0, theta), small


def _safe_length(x):
    """|x| with a finite derivative at x = 0 (where it is set to zero)."""
    x2 = jnp.dot(x, x)
    positive = x2 > 1e-300
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, x2, 1.0)), 0.0)


def _so3_coefficients(w: Vec3):
    """$A = \\sin\\theta/\\theta$, $B = (1-\\cos\\theta)/\\theta^2$,
    $C = (\\theta - \\sin\\theta)/\\theta^3$, with Taylor series near zero."""
    theta2 = jnp.dot(w, w)
    theta, small = _safe_norm(w)
    safe_theta = jnp.where(small, 1.0, theta)
    s, c = jnp.sin(safe_theta), jnp.cos(safe_theta)
    a = jnp.where(small, 1.0 - theta2 / 6.0 + theta2**2 / 120.0, s / safe_theta)
    b = jnp.where(
        small, 0.5 - theta2 / 24.0 + theta2**2 / 720.0, (1.0 - c) / safe_theta**2
    )
    cc = jnp.where(
        small,
        1.0 / 6.0 - theta2 / 120.0 + theta2**2 / 5040.0,
        (safe_theta - s) / safe_theta**3,
    )
    return a, b, cc


def exp_so3(w: Vec3) -> Mat3:
    """Rodrigues' formula: the rotation $\\exp(\\hat w)$."""
    a, b, _ = _so3_coefficients(w)
    w_hat = hat(w)
    return jnp.eye(3, dtype=w.dtype) + a * w_hat + b * (w_hat @ w_hat)


def log_so3(R: Mat3) -> Vec3:
    """The rotation vector $w$ with $\\exp(\\hat w) = R$ and $|w| \\le \\pi$.

    Accurate near the identity and near a half turn (where the axis comes from the
    symmetric part of $R$).
    """
    cos_theta = jnp.clip(0.5 * (jnp.trace(R) - 1.0), -1.0, 1.0)
    skew = vee(R)  # = sin(theta) * axis
    sin_theta = _safe_length(skew)
    theta = jnp.arctan2(sin_theta, cos_theta)
    near_zero = theta < _SMALL
    near_pi = cos_theta < -0.99
    # Generic branch: w = theta / sin(theta) * skew.
    safe_sin = jnp.where(near_zero | near_pi, 1.0, sin_theta)
    generic = theta / safe_sin * skew
    small = (1.0 + theta**2 / 6.0) * skew
    # Near pi: the axis from R + R^T = 2 cos I + 2 (1 - cos) a a^T.
    sym = 0.5 * (R + R.T) - cos_theta * jnp.eye(3, dtype=R.dtype)
    diag = jnp.diagonal(sym)
    k = jnp.argmax(diag)
    col = sym[:, k] / jnp.sqrt(jnp.maximum(diag[k], 1e-30))
    axis = col / jnp.maximum(_safe_length(col), 1e-30)
    axis = jnp.where(jnp.dot(axis, skew) < 0.0, -axis, axis)
    return jnp.where(near_zero, small, jnp.where(near_pi, theta * axis, generic))


def make_transform(R: Mat3, p: Vec3) -> Mat4:
    """The homogeneous transform $[[R, p], [0, 1]]$."""
    top = jnp.concatenate([R, p[:, None]], axis=1)
    bottom = jnp.concatenate([jnp.zeros((1, 3), R.dtype), jnp.ones((1, 1), R.dtype)], 1)
    return jnp.concatenate([top, bottom], axis=0)


def inverse_transform(g: Mat4) -> Mat4:
    """$g^{-1} = [[R^T, -R^T p], [0, 1]]$."""
    R, p = g[:3, :3], g[:3, 3]
    return make_transform(R.T, -R.T @ p)


def exp_se3(xi: Vec6) -> Mat4:
    """The rigid motion $\\exp(\\hat\\xi)$ of a twist $\\xi = [v; \\omega]$."""
    v, w = xi[:3], xi[3:]
    a, b, c = _so3_coefficients(w)
    w_hat = hat(w)
    w_hat2 = w_hat @ w_hat
    eye = jnp.eye(3, dtype=xi.dtype)
    R = eye + a * w_hat + b * w_hat2
    V = eye + b * w_hat + c * w_hat2
    return make_transform(R, V @ v)


def log_se3(g: Mat4) -> Vec6:
    """The twist $\\xi$ with $\\exp(\\hat\\xi) = g$ (rotation angle at most $\\pi$)."""
    R, p = g[:3, :3], g[:3, 3]
    w = log_so3(R)
    theta2 = jnp.dot(w, w)
    theta, small = _safe_norm(w)
    safe_theta = jnp.where(small, 1.0, theta)
    a, b, _ = _so3_coefficients(w)
    # V^{-1} = I - w_hat/2 + (1/theta^2)(1 - A / (2B)) w_hat^2
    d = jnp.where(
        small,
        1.0 / 12.0 + theta2 / 720.0,
        (1.0 - a / (2.0 * jnp.where(small, 1.0, b))) / safe_theta**2,
    )
    w_hat = hat(w)
    V_inv = jnp.eye(3, dtype=g.dtype) - 0.5 * w_hat + d * (w_hat @ w_hat)
    return jnp.concatenate([V_inv @ p, w])


def adjoint(g: Mat4) -> Mat6:
    """$\\mathrm{Ad}_g = [[R, \\hat p R], [0, R]]$ for twists ordered $[v; \\omega]$."""
    R, p = g[:3, :3], g[:3, 3]
    top = jnp.concatenate([R, hat(p) @ R], axis=1)
    bottom = jnp.concatenate([jnp.zeros((3, 3), g.dtype), R], axis=1)
    return jnp.concatenate([top, bottom], axis=0)


def spatial_twist(g: Mat4, dg: Mat4) -> Vec6:
    """$(\\dot g\\, g^{-1})^\\vee$: the spatial twist of a derivative $\\dot g$ of $g$."""
    return vee6(dg @ inverse_transform(g))


def body_twist(g: Mat4, dg: Mat4) -> Vec6:
    """$(g^{-1} \\dot g)^\\vee$: the body twist of a derivative $\\dot g$ of $g$."""
    return vee6(inverse_transform(g) @ dg)


def spatial_twist_from_pose(
    p: Vec3, R: Mat3, dp: Vec3, dR: Mat3
) -> Vec6:
    """The spatial twist $(\\dot g g^{-1})^\\vee = [\\dot p - \\omega \\times p;\\ \\omega]$
    with $\\hat\\omega = \\dot R R^T$, from the derivatives of position and rotation."""
    omega = vee(dR @ R.T)
    return jnp.concatenate([dp - jnp.cross(omega, p), omega])


def euler_xyz(angles: Vec3) -> Mat3:
    """Rotation $R = R_x(a) R_y(b) R_z(c)$ from XYZ Euler angles (rad)."""
    e = jnp.eye(3, dtype=jnp.result_type(angles, float))
    return (
        exp_so3(angles[0] * e[0]) @ exp_so3(angles[1] * e[1]) @ exp_so3(angles[2] * e[2])
    )


def times_hat_rows(R, ux, uy, uz):
    """$R \\hat u$ from the nine entries of $R$ (row-major) as rows, the nine entries of
    the product likewise (see [`times_hat`][]); `uz=None` for $u_z = 0$."""
    out = []
    for i in range(3):
        r1, r2, r3 = R[3 * i], R[3 * i + 1], R[3 * i + 2]
        if uz is None:
            out += [-uy * r3, ux * r3]
        else:
            out += [uz * r2 - uy * r3, ux * r3 - uz * r1]
        out.append(uy * r1 - ux * r2)
    return out


def rot_z(c, s):
    """$R_z$ from $\\cos$ and $\\sin$ of the angle."""
    zero, one = jnp.zeros_like(c), jnp.ones_like(c)
    return jnp.stack(
        [jnp.stack([c, -s, zero]), jnp.stack([s, c, zero]), jnp.stack([zero, zero, one])]
    )


def rotation_tangents(R, dR, frame: str = "spatial"):
    """Angular parts of rotation perturbations: $\\mathrm{vee}(\\delta R\\,R^T)$
    (`frame="spatial"`) or $\\mathrm{vee}(R^T\\delta R)$ (`"body"`).

    `R` has shape (..., 3, 3) and `dR` (..., 3, 3, k): k perturbations of each
    rotation; returns shape (..., 3, k)."""
    if frame == "spatial":
        W = jnp.einsum("...ijk,...lj->...ilk", dR, R)
    elif frame == "body":
        W = jnp.einsum("...ji,...jlk->...ilk", R, dR)
    else:
        raise ValueError(f"frame must be 'spatial' or 'body', got {frame!r}")
    return jnp.stack([W[..., 2, 1, :], W[..., 0, 2, :], W[..., 1, 0, :]], axis=-2)


__all__ = [
    "adjoint",
    "body_twist",
    "cross",
    "euler_xyz",
    "exp_se3",
    "exp_so3",
    "hat",
    "hat6",
    "inverse_transform",
    "log_se3",
    "log_so3",
    "make_transform",
    "rot_z",
    "rotation_tangents",
    "spatial_twist",
    "spatial_twist_from_pose",
    "times",
    "times_hat",
    "times_hat_rows",
    "transpose_times",
    "vee",
    "vee6",
]
