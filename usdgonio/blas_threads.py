"""One BLAS thread unless the user chose otherwise: imported by the command line before numpy.

numpy's and scipy's OpenBLAS libraries each start a thread per core when they are loaded, which
costs ~0.1 s of CPU a process (the Slater room's 169-sensor solve at a 1 % target: 1.43 -> 1.33 s,
medians of 16 paired runs, every pair lower, load 6-7), and no BLAS call of this package is large
enough to gain from them (batched 3 x 3 and small solves; the parallel loops are Embree's and
numba's). OpenBLAS reads its environment when it is
loaded, so this must run before anything imports numpy; any of :data:`VARIABLES` already set
(the user's own choice) leaves the environment as it is.
"""

from __future__ import annotations

import os

__all__ = ["VARIABLES"]

#: What OpenBLAS reads for its thread count, in its order of precedence.
VARIABLES = ("OPENBLAS_NUM_THREADS", "GOTO_NUM_THREADS", "OMP_NUM_THREADS")

if not any(k in os.environ for k in VARIABLES):
    os.environ["OPENBLAS_NUM_THREADS"] = "1"
