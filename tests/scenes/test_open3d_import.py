"""The one Open3D import: libusb first, and Open3D's Plotly viewer deferred until it is used."""

from __future__ import annotations

import subprocess
import sys

import pytest


def test_open3d_loads_without_plotly_and_the_viewer_still_works():
    pytest.importorskip("plotly")
    code = (
        "import sys\n"
        "from uasim.scenes._open3d import o3d\n"
        "assert 'plotly' not in sys.modules and 'dash' not in sys.modules\n"
        "fig = o3d.visualization.get_plotly_fig([o3d.geometry.TriangleMesh.create_box()])\n"
        "assert type(fig).__name__ == 'Figure' and 'plotly' in sys.modules\n"
        "real = sys.modules['open3d.visualization.draw_plotly']\n"
        "assert o3d.visualization.draw_plotly is real.draw_plotly and real.__file__.endswith('draw_plotly.py')\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
