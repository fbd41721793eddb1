"""The one module through which uasim (scenes and flightsim alike) imports numba, configured once.

Threading. Parallel kernels use numba's OpenMP threading layer. Left to choose, numba first probes
for Intel TBB and, when the installed TBB is too old, prints a warning in every process before
falling back to OpenMP; naming the layer skips the probe and the warning. A user's own
``NUMBA_THREADING_LAYER`` setting wins.

OpenMP threads wait passively (``OMP_WAIT_POLICY=PASSIVE``, unless the user set it): by default
GNU OpenMP keeps its workers spinning for a while after each parallel kernel, and on a small
machine they then take the cores from the Open3D (TBB) cast that follows. Measured on two cores:
a VLP-16 scan whose ray builder runs in parallel went from 0.82 to 0.87 of the raw cast's speed,
and a camera frame from 0.72 to 0.74. libgomp reads the variable when it loads, which is at the
first parallel kernel, after this module.

Kernel cache. The compiled kernels are cached on disk (``cache=NUMBA_CACHE``), which saves about
10 s of compiling in every new process. numba writes its cache beside the source files, else under
the user's home; in a read-only install used with an unwritable home (a container, a shared
install) both fail and numba refuses to load the kernels ("cannot cache function"). So, unless the
user set ``NUMBA_CACHE_DIR``, the cache goes to the first writable of: the ``__pycache__`` folders
beside our sources (numba's own choice), ``$XDG_CACHE_HOME/uasim/numba`` (default
``~/.cache/uasim/numba``), and ``<temp dir>/uasim-numba-<user id>``. When none can be written the
kernels are compiled in every process without a cache (``NUMBA_CACHE`` is False).
"""

from __future__ import annotations

import importlib.util
import os
import tempfile
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")


_KERNEL_PACKAGES = ("uasim", "uasim.scenes", "uasim.flightsim")


def _writable(folder: Path) -> bool:
    """Whether files can be created in ``folder`` (made if missing); tried, not judged from permissions."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=folder):
            pass
    except OSError:
        return False
    return True


def _source_folders() -> list[Path]:
    folders = []
    for name in _KERNEL_PACKAGES:
        spec = importlib.util.find_spec(name)
        folders += [Path(p) for p in (spec.submodule_search_locations or [])] if spec else []
    return folders


def _user_cache_root() -> Path | None:
    xdg = os.environ.get("XDG_CACHE_HOME")
    if xdg:
        return Path(xdg)
    home = os.path.expanduser("~")
    return None if home == "~" else Path(home) / ".cache"


def choose_cache_dir() -> tuple[bool, str | None]:
    """``(caching on, NUMBA_CACHE_DIR to set or None for numba's default)``, by the order above."""
    if os.environ.get("NUMBA_CACHE_DIR"):
        return True, None
    if all(_writable(folder / "__pycache__") for folder in _source_folders()):
        return True, None
    candidates = []
    root = _user_cache_root()
    if root is not None:
        candidates.append(root / "uasim" / "numba")
    uid = os.getuid() if hasattr(os, "getuid") else "user"
    candidates.append(Path(tempfile.gettempdir()) / f"uasim-numba-{uid}")
    for folder in candidates:
        if _writable(folder):
            return True, str(folder)
    return False, None


NUMBA_CACHE, NUMBA_CACHE_DIR = choose_cache_dir()
if NUMBA_CACHE_DIR is not None:
    os.environ["NUMBA_CACHE_DIR"] = NUMBA_CACHE_DIR  # read by numba when it is imported, just below

# In the environment, not only in numba.config: numba reloads its config from the environment before
# each compile whenever a NUMBA_ variable has changed since it last looked, which put the layer back to
# "default" (and the TBB probe's warning on stderr) in processes that compiled after such a change.
os.environ.setdefault("NUMBA_THREADING_LAYER", "omp")

import numba  # noqa: E402

__all__ = ["NUMBA_CACHE", "NUMBA_CACHE_DIR", "numba", "watch_compiles"]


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
