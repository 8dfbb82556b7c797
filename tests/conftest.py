import os

import jax
import pytest

# The command line switches JAX's persistent compilation cache on for the whole process
# (`ctr_jax._cache`); the tests call it in-process, and a suite that writes every one
# of its programs to disk only pays for the writes (and once crashed in JAX's executable
# serialisation). Tests compile afresh, as on a new machine.
os.environ.setdefault("CTR_JAX_NO_CACHE", "1")

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_rank_promotion", "raise")


@pytest.fixture(autouse=True)
def _float64():
    assert jax.config.jax_enable_x64
    yield
