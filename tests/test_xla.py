"""The XLA setting applied at import: single-sample loops compiled as one function,
batched loops kept as kernels, same numbers either way."""

import jax
import jax.numpy as jnp
import numpy as np

import ctr_jax
from ctr_jax import _xla
from ctr_jax._core.integrate import batched_integrator, integrate, resolve_integrator


def test_flags_are_merged_not_clobbered():
    entry = f"{_xla.OPTION}={_xla.SMALL_LOOP_BYTES}"
    assert _xla.tuned_xla_flags("") == f"--xla_backend_extra_options={entry}"
    assert _xla.tuned_xla_flags("--xla_dump_to=/tmp/x") == (
        f"--xla_dump_to=/tmp/x --xla_backend_extra_options={entry}"
    )
    merged = _xla.tuned_xla_flags("--xla_backend_extra_options=a=1 --foo")
    assert merged == f"--xla_backend_extra_options=a=1,{entry} --foo"
    mine = f"--xla_backend_extra_options={_xla.OPTION}=7"
    assert _xla.tuned_xla_flags(mine) == mine


def _compiled(f, *args):
    return jax.jit(f).lower(*args).compile().as_text()


def test_single_loops_are_one_function_batched_loops_are_kernels():
    model = ctr_jax.load_robot("table5_1")
    load = ctr_jax.Load(tip_force=(0.1, 0.0, 0.0))
    q = model.actuation_from_unit(jnp.full(model.num_actuators, 0.4))
    u = model.initial_guess(q, load) + 0.01
    single = resolve_integrator(model, ctr_jax.ModelDefault())
    batched = batched_integrator(single)
    assert batched.batched and not single.batched

    def tip(integ):
        return lambda u, q: integrate(model, integ, u, q, load)[0]

    # The step loops of a single integration (and of its Jacobian) are compiled as
    # one function each; a vectorised one keeps them as separate kernels.
    assert "xla_cpu_small_call" in _compiled(tip(single), u, q)
    assert "xla_cpu_small_call" in _compiled(jax.jacfwd(tip(single)), u, q)
    us, qs = jnp.tile(u, (16, 1)), jnp.tile(q, (16, 1))
    assert "xla_cpu_small_call" not in _compiled(jax.vmap(tip(batched)), us, qs)
    # The marker changes nothing numerically.
    a = jax.jit(jax.vmap(tip(single)))(us, qs)
    b = jax.jit(jax.vmap(tip(batched)))(us, qs)
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    np.testing.assert_allclose(np.asarray(a[0]), np.asarray(jax.jit(tip(single))(u, q)),
                               rtol=0, atol=1e-14)
