import gc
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
jax.config.update("jax_numpy_dtype_promotion", "strict")


@pytest.fixture(autouse=True)
def _float64():
    assert jax.config.jax_enable_x64
    yield


_MAPPINGS_LIMIT = 30_000  # under half of the kernel's default limit of 65,530


@pytest.fixture(autouse=True)
def _free_compiled_programs_when_many():
    """Drop every compiled program once the process holds many memory mappings.

    On the CPU each compiled XLA program keeps a few memory mappings of its machine
    code alive for as long as JAX's caches hold it. The whole suite compiles thousands
    of programs, which grew one process past Linux's default limit of 65,530 mappings
    (`vm.max_map_count`); the next allocation then failed inside the compiler and the
    interpreter died with a segmentation fault (seen at about 80 % of the suite). One
    test adds at most about 1,300 mappings, so checking after each test (from /proc,
    where there is one) keeps well below the limit, and programs that several modules
    share are compiled again only after a clear (freeing them after every module cost
    more: each module recompiled the solvers of the robots it shares).
    """
    yield
    try:
        with open("/proc/self/maps") as maps:
            count = sum(1 for _ in maps)
    except OSError:
        return
    if count > _MAPPINGS_LIMIT:
        jax.clear_caches()
        gc.collect()
