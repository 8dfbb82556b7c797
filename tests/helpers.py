"""Shared test helpers."""

import jax
import jax.numpy as jnp
import numpy as np


def tree_allclose(a, b, rtol=1e-8, atol=1e-10) -> bool:
    la, lb = jax.tree.leaves(a), jax.tree.leaves(b)
    if len(la) != len(lb):
        return False
    return all(np.allclose(x, y, rtol=rtol, atol=atol) for x, y in zip(la, lb))


def central_difference(fn, x, eps=None):
    """Central finite differences of `fn` at `x` (one column per entry of x), with
    ε = eps^(1/3)·scale by default."""
    x = jnp.asarray(x, dtype=jnp.float64)
    scale = jnp.maximum(jnp.abs(x), 1.0)
    h = (np.finfo(np.float64).eps ** (1 / 3)) * scale if eps is None else eps * scale
    cols = []
    for i in range(x.shape[0]):
        e = jnp.zeros_like(x).at[i].set(h[i])
        cols.append((jnp.asarray(fn(x + e)) - jnp.asarray(fn(x - e))) / (2 * h[i]))
    return jnp.stack(cols, axis=-1)
