"""The one module through which uasim (scenes and flightsim alike) imports numba, configured once.

Parallel kernels use numba's OpenMP threading layer. Left to choose, numba first probes for Intel TBB
and, when the installed TBB is too old, prints a warning in every process before falling back to
OpenMP; naming the layer skips the probe and the warning. A user's own ``NUMBA_THREADING_LAYER``
setting wins.

OpenMP threads wait passively (``OMP_WAIT_POLICY=PASSIVE``, unless the user set it): by default
GNU OpenMP keeps its workers spinning for a while after each parallel kernel, and on a small
machine they then take the cores from the Open3D (TBB) cast that follows. Measured on two cores:
a VLP-16 scan whose ray builder runs in parallel went from 0.82 to 0.87 of the raw cast's speed,
and a camera frame from 0.72 to 0.74. libgomp reads the variable when it loads, which is at the
first parallel kernel, after this module.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import numba  # noqa: E402

if "NUMBA_THREADING_LAYER" not in os.environ:
    numba.config.THREADING_LAYER = "omp"

__all__ = ["numba", "watch_compiles"]


class _CompileListener(numba.core.event.Listener):
    """Calls ``on_start()`` when numba starts compiling and ``on_end()`` when the outermost compile ends."""

    def __init__(self, on_start, on_end) -> None:
        self._on_start, self._on_end = on_start, on_end
        self._depth = 0

    def on_start(self, event) -> None:
        self._depth += 1
        if self._depth == 1:
            self._on_start()

    def on_end(self, event) -> None:
        if self._depth == 0:  # registered while a compile was under way: its start was not seen
            return
        self._depth -= 1
        if self._depth == 0:
            self._on_end()


def watch_compiles(on_start, on_end):
    """Register callbacks for numba's compiles; returns the function that unregisters them.

    ``on_start()`` runs when numba starts compiling a kernel, ``on_end()`` when that compile (with the
    kernels it compiles in turn) ends. Loading a kernel from numba's cache is not a compile, so the
    callbacks run only while the cache is cold (the first run, or after a kernel's source changed).
    They run in the compiling thread.
    """
    listener = _CompileListener(on_start, on_end)
    numba.core.event.register("numba:compile", listener)
    return lambda: numba.core.event.unregister("numba:compile", listener)
