"""The local executor: chunk after chunk on this process's JAX devices."""

from __future__ import annotations

from typing import Any

from ..._core.batch import _mesh
from .base import AbstractExecutor, run_chunk


class LocalExecutor(AbstractExecutor):
    """Solve every chunk in this process, each one split over `devices` along the batch
    axis (`jax.shard_map` over a 1-D mesh).

    **Arguments:**

    - `devices`: JAX devices (a list, or a count of the local ones); default all local
      devices (several CPU devices: `XLA_FLAGS=--xla_force_host_platform_device_count=K`
      before JAX is imported).
    """

    def __init__(self, devices=None):
        self.mesh = _mesh(devices)  # checks the count now, before any work
        self.devices = list(self.mesh.devices.flat)

    def run(self, job, todo, inputs, on_done) -> None:
        for k in todo:
            start, q = inputs(k)
            on_done(run_chunk(job, k, start, q, self.devices))

    def describe(self) -> dict[str, Any]:
        return {"executor": "local", "devices": len(self.devices),
                "platform": self.devices[0].platform}
