"""The one module through which uasim imports Open3D.

Open3D's wheel links against ``libusb-1.0.so.0``, which fresh machines lack. The ``libusb-package``
wheel ships that library; loading it with ``RTLD_GLOBAL`` before the first ``import open3d`` satisfies
the dependency without any system package. Import ``o3d`` from here, never ``open3d`` directly.
"""

from __future__ import annotations

import ctypes
import importlib
import sys
import types

import libusb_package

_libusb_path = libusb_package.get_library_path()
if _libusb_path is not None:
    ctypes.CDLL(str(_libusb_path), mode=ctypes.RTLD_GLOBAL)

_PLOTLY_VIEWER = "open3d.visualization.draw_plotly"
_PLOTLY_NAMES = ("get_plotly_fig", "draw_plotly", "draw_plotly_server")


def _defer_plotly_viewer() -> None:
    """Let ``import open3d`` skip its Plotly viewer until someone uses it.

    ``open3d.visualization`` imports ``draw_plotly`` at once, which imports plotly and dash: 1.2 s of
    the 2.3 s that ``import open3d`` took (measured with ``python -X importtime``), paid by every
    ``uasim`` command and every sweep worker, none of which draws with Plotly. A stand-in module
    takes its place; its three functions import the real module on first call, put the real
    functions back into ``open3d.visualization`` and call them, so a user's own Plotly drawing works
    unchanged.
    """
    if _PLOTLY_VIEWER in sys.modules or "open3d" in sys.modules:
        return
    stand_in = types.ModuleType(_PLOTLY_VIEWER)

    def load_real():
        if sys.modules.get(_PLOTLY_VIEWER) is stand_in:
            del sys.modules[_PLOTLY_VIEWER]
        real = importlib.import_module(_PLOTLY_VIEWER)
        package = sys.modules["open3d.visualization"]
        for name in _PLOTLY_NAMES:
            setattr(package, name, getattr(real, name))
        return real

    def deferred(name):
        def call(*args, **kwargs):
            return getattr(load_real(), name)(*args, **kwargs)

        call.__name__ = name
        call.__doc__ = f"open3d.visualization.{name}, imported on first use (see uasim.scenes._open3d)."
        return call

    for name in _PLOTLY_NAMES:
        setattr(stand_in, name, deferred(name))
    sys.modules[_PLOTLY_VIEWER] = stand_in


_defer_plotly_viewer()
import open3d as o3d  # noqa: E402  (must follow the libusb load above)

__all__ = ["o3d"]
