"""Preloaded by every worker of a sweep's LocalCluster (``dask worker --preload uasim.sweep._worker``
works for an existing cluster too): one thread per pool, and the flight's modules imported while the
cluster starts, so the first run does not pay for the imports."""

from __future__ import annotations


def dask_setup(worker=None) -> None:
    """Dask's preload hook: cap the thread pools, then import what a flight uses."""
    from uasim.threads import limit_threads

    limit_threads(1)
    import uasim.flightsim.simulate  # noqa: F401
    import uasim.forestgen.usd  # noqa: F401
    import uasim.scenes.lidar  # noqa: F401
    import uasim.scenes.loading  # noqa: F401
    import uasim.pipeline  # noqa: F401
