"""JAX's persistent compilation cache, switched on for ctr-jax's programs.

Compiling a solver takes seconds; the compiled program depends only on the robot's
structure (tube and segment counts, integrator, shapes), not on its values. With the
cache on, a second process that solves the same kind of robot loads the program from
disk instead of compiling it again. The command line turns it on by itself;
library users call [`enable_compilation_cache`][] once, before their first solve.
"""

import os
from pathlib import Path

ENV_DIR = "CTR_JAX_CACHE_DIR"
ENV_OFF = "CTR_JAX_NO_CACHE"


def default_cache_dir() -> Path:
    """`$CTR_JAX_CACHE_DIR`, else `$XDG_CACHE_HOME/ctr-jax/xla`, else
    `~/.cache/ctr-jax/xla`."""
    if os.environ.get(ENV_DIR):
        return Path(os.environ[ENV_DIR]).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "ctr-jax" / "xla"


def enable_compilation_cache(path=None) -> Path | None:
    """Store compiled programs in `path` (default [`default_cache_dir`][]) and reuse
    them in later processes. Returns the folder, or `None` when the environment
    variable `CTR_JAX_NO_CACHE` is set (to any non-empty value) or the folder cannot be
    created (the cache is an optimisation: nothing fails without it).

    Every program is cached, however short its compile time: a solve's programs take
    seconds to compile, and the cache key includes the JAX version and the machine.
    """
    if os.environ.get(ENV_OFF):
        return None
    import jax

    folder = Path(path).expanduser() if path is not None else default_cache_dir()
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    jax.config.update("jax_compilation_cache_dir", str(folder))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return folder


__all__ = ["default_cache_dir", "enable_compilation_cache"]
