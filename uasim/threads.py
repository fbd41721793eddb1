"""Thread counts of the libraries uasim computes with, for processes that run one flight per core.

A sweep worker runs one flight on one thread; several workers share the machine's cores. Left alone,
every worker would start a full pool of OpenMP (numba kernels), BLAS and Open3D (TBB) threads, and
the pools would fight over the cores. :func:`limit_threads` sets the usual environment variables (read
by OpenMP and BLAS when they load, so they take effect in a process that has not loaded them yet, such
as a worker about to start), numba's thread count, and the count uasim's Open3D casts ask for
(:func:`open3d_threads`, which ``uasim.scenes.Scene`` reads; 0 means all cores).
"""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Iterator

__all__ = ["THREAD_ENV_VARS", "limit_threads", "limited_threads", "open3d_threads", "thread_env"]

THREAD_ENV_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "VECLIB_MAXIMUM_THREADS",
                   "NUMEXPR_NUM_THREADS", "NUMBA_NUM_THREADS", "UASIM_NUM_THREADS")

_open3d_threads: int | None = None


def thread_env(n: int = 1) -> dict[str, str]:
    """The environment variables that cap every thread pool at ``n`` threads (for a new process)."""
    return {name: str(int(n)) for name in THREAD_ENV_VARS}


def limit_threads(n: int = 1) -> None:
    """Cap this process's thread pools at ``n``: environment variables for libraries not loaded yet,
    numba's active thread count, and the thread count of uasim's Open3D casts."""
    global _open3d_threads
    n = int(n)
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    for name, value in thread_env(n).items():
        if name == "NUMBA_NUM_THREADS" and "numba" in sys.modules:
            continue  # numba reads it once, at import; set_num_threads below caps it instead
        os.environ[name] = value
    if "numba" in sys.modules:
        import numba

        numba.set_num_threads(min(n, numba.config.NUMBA_NUM_THREADS))
    _open3d_threads = n


def open3d_threads() -> int:
    """Threads an Open3D cast should use: the :func:`limit_threads` cap, else ``UASIM_NUM_THREADS``,
    else 0 (Open3D's default, every core)."""
    if _open3d_threads is not None:
        return _open3d_threads
    try:
        return max(0, int(os.environ.get("UASIM_NUM_THREADS", "0")))
    except ValueError:
        return 0


@contextlib.contextmanager
def limited_threads(n: int = 1) -> Iterator[None]:
    """:func:`limit_threads` for the duration of a block; the environment, numba's thread count and
    the Open3D cap are restored after it (libraries that loaded inside the block keep their pools)."""
    global _open3d_threads
    saved_env = {name: os.environ.get(name) for name in THREAD_ENV_VARS}
    saved_open3d = _open3d_threads
    saved_numba = None
    if "numba" in sys.modules:
        import numba

        saved_numba = numba.get_num_threads()
    limit_threads(n)
    try:
        yield
    finally:
        for name, value in saved_env.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value
        _open3d_threads = saved_open3d
        if saved_numba is not None:
            import numba

            numba.set_num_threads(saved_numba)
