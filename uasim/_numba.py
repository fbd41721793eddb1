"""The one module through which uasim (scenes and flightsim alike) imports numba, configured once.

Parallel kernels use numba's OpenMP threading layer. Left to choose, numba first probes for Intel TBB
and, when the installed TBB is too old, prints a warning in every process before falling back to
OpenMP; naming the layer skips the probe and the warning. A user's own ``NUMBA_THREADING_LAYER``
setting wins.
"""

from __future__ import annotations

import os

import numba

if "NUMBA_THREADING_LAYER" not in os.environ:
    numba.config.THREADING_LAYER = "omp"

__all__ = ["numba"]
