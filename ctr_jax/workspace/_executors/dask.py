"""The Dask executor: one task per chunk on the workers of a `dask.distributed` cluster,
each task solving its chunk and writing its own region of the store."""

from __future__ import annotations

import functools
import logging
import uuid
from typing import Any

import numpy as np

from .base import AbstractExecutor, ChunkJob, run_chunk

logger = logging.getLogger("ctr_jax.workspace")

EXTRA = "distributed"  # pip install "ctr_jax[distributed]"
_POLL_S = 1.0  # how often the worker list is checked while waiting for chunks


def _import_distributed():
    try:
        import cloudpickle
        import distributed
    except ImportError:
        raise ImportError(
            "the Dask executor (--workers, --scheduler) needs dask.distributed: "
            f'pip install "ctr_jax[{EXTRA}]"'
        ) from None
    return distributed, cloudpickle


class DaskExecutor(AbstractExecutor):
    """Solve the chunks as tasks of a `dask.distributed` cluster: each task solves one
    chunk on its worker's local JAX devices and writes it to the run's store, so the
    store must be on a file system every worker sees. The scheduler, retries and worker
    management are Dask's: the tasks of a worker that dies are run again elsewhere (a
    `LocalCluster`'s nanny also restarts the worker).

    **Arguments** (one of `workers`, `scheduler`, `client`):

    - `workers`: start a `LocalCluster` of this many worker processes (one thread each)
      for the run, and close it after.
    - `scheduler`: the address of a running scheduler (`tcp://host:8786`).
    - `client`: a connected `distributed.Client`, left open.
    - `compilation_cache`: a folder every worker sees, for JAX's persistent compilation
      cache, so that the workers (and a restarted one) compile each program once;
      default `ctr_jax`'s cache folder (`$CTR_JAX_CACHE_DIR`, else
      `~/.cache/ctr-jax/xla`). The environment variable `CTR_JAX_NO_CACHE` on a worker
      switches it off there.
    - `max_attempts`: how often a chunk whose task raised (or whose workers kept dying:
      Dask's `KilledWorker`) is submitted before the run fails.
    """

    def __init__(self, workers: int | None = None, *, scheduler: str | None = None,
                 client=None, compilation_cache=None, max_attempts: int = 3):
        given = [name for name, v in (("workers", workers), ("scheduler", scheduler),
                                      ("client", client)) if v is not None]
        if len(given) != 1:
            raise ValueError("DaskExecutor: give one of workers, scheduler or client; got "
                             f"{', '.join(given) if given else 'none'}")
        if workers is not None and (isinstance(workers, bool) or not isinstance(
                workers, (int, np.integer)) or workers <= 0):
            raise ValueError(f"workers must be a positive integer, got {workers!r}")
        if isinstance(max_attempts, bool) or not isinstance(max_attempts, int) or (
                max_attempts <= 0):
            raise ValueError(f"max_attempts must be a positive integer, got {max_attempts!r}")
        _import_distributed()  # fail now, naming the extra, not at the first chunk
        self.workers, self.scheduler, self.client = workers, scheduler, client
        self.compilation_cache = compilation_cache
        self.max_attempts = max_attempts
        self._seen_workers = 0

    def _connect(self):
        distributed, _ = _import_distributed()
        if self.client is not None:
            return self.client, None
        if self.scheduler is not None:
            return distributed.Client(self.scheduler), None
        cluster = distributed.LocalCluster(n_workers=int(self.workers), threads_per_worker=1,
                                           processes=True, dashboard_address=None)
        return distributed.Client(cluster), cluster

    def run(self, job: ChunkJob, todo, inputs, on_done) -> None:
        import jax

        from ..._cache import default_cache_dir

        distributed, cloudpickle = _import_distributed()
        if job.store is None:
            raise ValueError("the Dask executor writes to a store: give `out`")
        cache = self.compilation_cache
        cache = str(default_cache_dir() if cache is None else cache)
        # The job is unpickled in the task, after the worker's JAX is set up like this
        # process's (float64 arrays would otherwise arrive as float32).
        payload = cloudpickle.dumps(job)
        x64 = bool(jax.config.jax_enable_x64)
        run_id = uuid.uuid4().hex[:8]
        client, cluster = self._connect()
        try:
            known = set(client.nthreads())
            self._seen_workers = len(known)
            attempts = dict.fromkeys(todo, 0)
            futures = {}

            def submit(k):
                attempts[k] += 1
                start, q = inputs(k)
                key = f"ctr-jax-chunk-{k}-{run_id}-{attempts[k]}"
                futures[client.submit(_task, payload, x64, cache, k, start,
                                      np.asarray(q), key=key, pure=False)] = k

            for k in todo:
                submit(k)
            pending = set(futures)
            while pending:
                try:
                    finished, pending = distributed.wait(
                        pending, timeout=_POLL_S, return_when="FIRST_COMPLETED")
                except TimeoutError:
                    finished = set()
                for f in finished:
                    k = futures.pop(f)
                    if f.status == "finished":
                        chunk_done = f.result()
                        # Released at once: a result still held on a worker that dies
                        # would be computed again.
                        f.release()
                        on_done(chunk_done)
                        continue
                    error = f.exception()
                    f.release()
                    if attempts[k] >= self.max_attempts:
                        raise RuntimeError(
                            f"chunk {k} failed {attempts[k]} times; last: "
                            f"{type(error).__name__}: {error}") from error
                    logger.warning("chunk %d failed (%s: %s); submitting it again "
                                   "(attempt %d of %d)", k, type(error).__name__, error,
                                   attempts[k] + 1, self.max_attempts)
                    submit(k)
                    pending = set(futures)
                del finished
                known = self._check_workers(client, known)
        finally:
            if cluster is not None:
                client.close()
                cluster.close()
            elif self.client is None:
                client.close()

    def _check_workers(self, client, known: set) -> set:
        now = set(client.nthreads())
        for address in sorted(known - now):
            logger.warning("lost worker %s; Dask runs its chunks again on the others",
                           address)
        for address in sorted(now - known):
            logger.info("worker %s joined", address)
        self._seen_workers = max(self._seen_workers, len(now))
        return now

    def describe(self) -> dict[str, Any]:
        return {"executor": "dask", "workers": self._seen_workers}


_PREPARED: set = set()


def _prepare_worker(x64: bool, cache: str) -> None:
    """Once per worker process: JAX's float width as the client's, and the shared
    persistent compilation cache."""
    if (x64, cache) in _PREPARED:
        return
    import jax

    from ..._cache import enable_compilation_cache

    jax.config.update("jax_enable_x64", x64)
    enable_compilation_cache(cache)
    _PREPARED.add((x64, cache))


@functools.lru_cache(maxsize=4)
def _unpickle(payload: bytes) -> ChunkJob:
    import cloudpickle

    return cloudpickle.loads(payload)


def _task(payload: bytes, x64: bool, cache: str, k: int, start: int, q: np.ndarray):
    _prepare_worker(x64, cache)
    return run_chunk(_unpickle(payload), k, start, q)
