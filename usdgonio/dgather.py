"""The final gather split in chunks across Dask workers (``usdgonio solve --scheduler``).

The exact gather (:func:`radiosity.hr.gather.gather`) is independent per point and processes
points in batches of :data:`ALIGN`; :class:`SplitGather` cuts a gather's points into chunks whose
bounds are multiples of that batch, so every batch a worker computes is one the local gather
would have computed: the result is bit-for-bit the local one. The radiosity solution is shipped
once per worker (``Client.scatter(..., broadcast=True)``), not once per chunk; each chunk ships
only its points and normals and returns their lux.

Inside a Dask task (a ``usdgonio batch`` job) :func:`open_gather` uses the task's own client
(``distributed.worker_client``, which frees the task's thread while the chunks run).
"""

from __future__ import annotations

import contextlib
import time

import numpy as np

__all__ = ["SplitGather", "LocalGather", "open_gather", "ALIGN", "MIN_POINTS", "IN_WORKER"]

#: The exact gather's own batch of points (``gather(chunk=...)``'s default).
ALIGN = 256
#: Fewer points than this are gathered locally (shipping them would cost more than it saves).
MIN_POINTS = 4 * ALIGN
#: ``SolveOptions.scheduler`` value meaning "the Dask client of the task this solve runs in".
IN_WORKER = "worker"


def _gather_chunk(sol, points: np.ndarray, normals: np.ndarray, kw: dict) -> np.ndarray:
    from radiosity.hr.gather import gather

    return gather(sol, points, normals, **kw)


class SplitGather:
    """``exact(sol, points, normals, **kw)`` for :func:`radiosity.hr.texel_gather.gather_texels`,
    computed by a Dask ``client``'s workers.

    ``stats``: ``ship_seconds`` (scattering the solution to every worker), ``workers``,
    ``chunks``, ``points`` (gathered remotely), ``remote_seconds`` (wall time of the remote
    gathers, shipping of points included).
    """

    def __init__(self, client, sol, chunks_per_worker: int = 4):
        self.client = client
        self.sol = sol
        workers = client.scheduler_info().get("workers", {})
        self.n_workers = max(len(workers), 1)
        self.chunks_per_worker = int(chunks_per_worker)
        t0 = time.perf_counter()
        self.handle = client.scatter(sol, broadcast=True, hash=False)
        self.stats = {"workers": self.n_workers, "ship_seconds": time.perf_counter() - t0,
                      "chunks": 0, "points": 0, "remote_seconds": 0.0}

    def __call__(self, sol, points, normals, **kw):
        from radiosity.hr.gather import COMPILED_POINTS, gather

        x = np.asarray(points, float).reshape(-1, 3)
        n = np.asarray(normals, float).reshape(-1, 3)
        if sol is not self.sol or len(x) < MIN_POINTS or "chunk" in kw:
            return gather(sol, x, n, **kw)
        t0 = time.perf_counter()
        parts = self.n_workers * self.chunks_per_worker
        step = max(ALIGN, -(-len(x) // parts // ALIGN) * ALIGN)
        bounds = list(range(0, len(x), step)) + [len(x)]
        # the chunks run the inner loops the whole would (radiosity.hr.gather.kernels_for)
        kw = {"compiled": len(x) >= COMPILED_POINTS, **kw}
        futures = [self.client.submit(_gather_chunk, self.handle, x[a:b], n[a:b], kw,
                                      pure=False) for a, b in zip(bounds[:-1], bounds[1:])]
        parts = self.client.gather(futures)
        if kw.get("return_error"):   # (lux, error) per chunk
            out = tuple(np.concatenate(p) for p in zip(*parts))
        else:
            out = np.concatenate(parts)
        self.stats["chunks"] += len(futures)
        self.stats["points"] += len(x)
        self.stats["remote_seconds"] += time.perf_counter() - t0
        return out


class LocalGather:
    """The local exact gather, :func:`radiosity.hr.gather.gather`, with :meth:`close`."""

    @property
    def stats(self) -> dict:
        return {}

    def __call__(self, sol, points, normals, **kw) -> np.ndarray:
        from radiosity.hr.gather import gather

        return gather(sol, points, normals, **kw)

    def close(self) -> None:
        pass


def open_gather(scheduler: str | None, sol):
    """The exact gather to use for ``sol`` (call ``close()`` when done): local when
    ``scheduler`` is None, else a :class:`SplitGather` on the Dask scheduler at that address,
    or, for :data:`IN_WORKER`, on the client of the Dask task this runs in."""
    if scheduler is None:
        return LocalGather()
    stack = contextlib.ExitStack()
    if scheduler == IN_WORKER:
        from distributed import worker_client

        client = stack.enter_context(worker_client())
    else:
        from .batch import dask_client
        from .errors import UsdGonioError

        try:
            client = stack.enter_context(dask_client(scheduler))
        except (OSError, ValueError) as exc:
            raise UsdGonioError(f"--scheduler {scheduler}: cannot connect: {exc}") from None
    split = SplitGather(client, sol)
    split.close = stack.close
    return split
