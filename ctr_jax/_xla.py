"""The XLA setting ctr-jax applies when it is imported: small loops as one function.

On the CPU, XLA runs a compiled program as a sequence of kernels, and inside a
`while` loop every kernel of the body costs a fixed dispatch overhead per iteration.
A single shooting integration is hundreds of tiny steps, each of a few dozen tiny
kernels, so that overhead, not arithmetic, set its speed. XLA compiles a loop whose
body touches few bytes into one function instead (no per-kernel dispatch); its
threshold (`xla_cpu_small_while_loop_byte_threshold`, 1 KiB by default) leaves out
every loop of a solve. ctr-jax raises it to [`SMALL_LOOP_BYTES`][] before JAX starts
its CPU backend. Measured on the Table 5.1 robot (2-core machine, one core, float64):
one integration 774 → 171 µs, one forward-mode Jacobian 2.0 → 1.1 ms, compile time
halved.

Vectorised loops (a batch of samples, [`ctr_jax.solve_batch`][]) run faster as
kernels; the batched solver keeps its loops there (`FixedStep(batched=True)`).

The setting travels in the environment variable `XLA_FLAGS` (`--xla_backend_extra_options`)
and takes effect only if no JAX computation has run in the process yet: import
ctr_jax before running anything else in JAX. Set `CTR_JAX_NO_XLA_TUNING` (to any
non-empty value) to leave `XLA_FLAGS` alone; a threshold already in `XLA_FLAGS` is kept.
"""

import os
import sys

ENV_OFF = "CTR_JAX_NO_XLA_TUNING"
OPTION = "xla_cpu_small_while_loop_byte_threshold"
SMALL_LOOP_BYTES = 1 << 22
"""Bytes one iteration of a loop may touch and still be compiled as one function
(4 MiB: every single-sample integration, with up to a few dozen forward-mode tangents,
of the built-in robots)."""


def tuned_xla_flags(flags: str, threshold: int = SMALL_LOOP_BYTES) -> str:
    """`flags` (an `XLA_FLAGS` value) with the small-loop threshold added, merged into
    an existing `--xla_backend_extra_options` if there is one. Unchanged when the
    option is already set."""
    if OPTION in flags:
        return flags
    entry = f"{OPTION}={threshold}"
    parts = flags.split()
    for i, part in enumerate(parts):
        if part.startswith("--xla_backend_extra_options="):
            value = part.split("=", 1)[1]
            parts[i] = f"{part}{',' if value else ''}{entry}"
            return " ".join(parts)
    return " ".join(parts + [f"--xla_backend_extra_options={entry}"])


def configure() -> bool:
    """Apply the setting to `XLA_FLAGS` unless switched off. Returns whether it will
    take effect (False when switched off or when JAX's backends already started)."""
    if os.environ.get(ENV_OFF):
        return False
    os.environ["XLA_FLAGS"] = tuned_xla_flags(os.environ.get("XLA_FLAGS", ""))
    if "jax" not in sys.modules:  # nothing can have started a backend yet
        return True
    try:
        from jax._src import xla_bridge

        return not xla_bridge.backends_are_initialized()
    except (ImportError, AttributeError):  # pragma: no cover - private API moved
        return True


__all__ = ["SMALL_LOOP_BYTES", "configure", "tuned_xla_flags"]
