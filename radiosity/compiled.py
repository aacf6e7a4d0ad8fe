"""Whether this process runs the numba-compiled inner loops on small jobs too.

The inner loops with a compiled form (:mod:`radiosity.visibility_kernels`' segment preparation,
:mod:`radiosity.hr.gather_kernels`' gather loops and point-to-triangle form factors) run
compiled on large jobs, and on small ones in numpy, so that a small job (a sensor grid) never
pays for numba's import and first call (~1.5 s of CPU). A process that loads numba anyway (a
lightmap solve's texel gather) turns the compiled forms on for every job with :func:`enable`,
before its first rays.

The switch is stated, not inferred from ``"numba" in sys.modules``: the numpy and compiled
forms of the form factors and gather loops agree to rounding (~1e-15), not bit for bit, so a
result must not depend on whatever else happened to import numba in the process (a Dask
worker, an interactive session, the order of a test run).
"""

from __future__ import annotations

import os

__all__ = ["enable", "enabled"]

# numba reads its environment when first imported, so the kernel modules import this one first.
# OpenMP threads sleep when idle instead of spinning (they share 2 cores with Embree's).
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
# Embree's bundled TBB is older than numba's TBB layer accepts: probing it first prints a
# NumbaWarning; OpenMP (then numba's own workqueue) is tried before it unless the user chose.
os.environ.setdefault("NUMBA_THREADING_LAYER_PRIORITY", "omp workqueue tbb")

_ENABLED = False


def enable() -> None:
    """Run every job's inner loops compiled from now on in this process (numba is loaded)."""
    global _ENABLED
    from . import visibility_kernels  # noqa: F401  (numba and the cached preparation, now)

    _ENABLED = True


def enabled() -> bool:
    """Whether :func:`enable` was called in this process."""
    return _ENABLED
