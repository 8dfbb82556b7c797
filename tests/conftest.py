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


@pytest.fixture(autouse=True)
def _float64():
    assert jax.config.jax_enable_x64
    yield


@pytest.fixture(autouse=True, scope="module")
def _free_compiled_programs():
    """Drop every compiled program when a test module ends.

    On the CPU each compiled XLA program keeps a few memory mappings of its machine
    code alive for as long as JAX's caches hold it. The whole suite compiles thousands
    of programs, which grows the process past Linux's default limit of 65,530 mappings
    (`vm.max_map_count`); the next allocation then fails inside the compiler and the
    interpreter dies with a segmentation fault (seen at about 80 % of the suite). Each
    module keeps its own programs while it runs, so this costs only the compiles that
    two modules would otherwise share.
    """
    yield
    _free()


_MAPPINGS_LIMIT = 20_000  # under a third of the kernel's default limit of 65,530


@pytest.fixture(autouse=True)
def _free_compiled_programs_when_many():
    """Within a module too, once the mappings near a third of the limit (a module of
    many large programs; read from /proc where there is one)."""
    yield
    try:
        with open("/proc/self/maps") as maps:
            count = sum(1 for _ in maps)
    except OSError:
        return
    if count > _MAPPINGS_LIMIT:
        _free()


def _free():
    jax.clear_caches()
    gc.collect()
