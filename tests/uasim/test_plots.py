"""map.png: the collision's red X and its legend entry, the legend below the map, the title's counts."""

from __future__ import annotations

from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from uasim.plots import maneuvers_text, plot_map


def _run(collision=None, maneuvers=0):
    t = np.linspace(0.0, 10.0, 51)
    traj = {"t_s": t, "x_m": 10.0 * t, "y_m": 5.0 * np.sin(t / 3.0), "z_m": np.full_like(t, 10.0)}
    summary = {"outcome": "collision" if collision else "completed", "waypoints_reached": 1, "waypoints_total": 3,
               "avoidance_maneuvers": maneuvers, "collision": collision}
    return SimpleNamespace(trajectory=traj, route_m=np.array([[50.0, 0.0, 10.0], [100.0, 0.0, 10.0], [0.0, 0.0, 10.0]]),
                           origin_m=(0.0, 0.0, 10.0), sensor_range_m=30.0, tree_table=None,
                           lidar_hits_w=np.zeros((0, 3)), summary=summary)


COLLISION = {"position_m": [97.5, 1.2, 10.0], "what": "crown", "in_map": True, "in_map_before_s": 0.65}


def test_a_collision_is_a_red_x_with_a_legend_entry(tmp_path):
    parts = plot_map(tmp_path / "map.png", _run(COLLISION, maneuvers=1))
    marker = parts["collision"]
    assert marker.get_marker() == "X" and marker.get_color() == "#d62728"
    assert (marker.get_xdata()[0], marker.get_ydata()[0]) == (97.5, 1.2)
    labels = [t.get_text() for t in parts["legend"].get_texts()]
    assert labels[-1] == "collision: crown, in the map 0.7 s before"
    assert parts["title"] == "collision: 1/3 waypoints, 1 avoidance manoeuvre"
    assert cv2.imread(str(tmp_path / "map.png")) is not None


def test_the_legend_lies_below_the_map_off_every_waypoint(tmp_path):
    parts = plot_map(tmp_path / "map.png", _run(COLLISION))
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    ax, legend = parts["collision"].axes, parts["legend"]
    renderer = FigureCanvasAgg(legend.figure).get_renderer()  # the figure is closed: measure on a new canvas
    assert legend.get_window_extent(renderer).y1 <= ax.get_window_extent(renderer).y0


def test_without_a_collision_there_is_no_marker(tmp_path):
    parts = plot_map(tmp_path / "map.png", _run(maneuvers=3))
    assert parts["collision"] is None
    assert not any(t.get_text().startswith("collision") for t in parts["legend"].get_texts())
    assert parts["title"].endswith("3 avoidance manoeuvres")


@pytest.mark.parametrize("count, text", [(0, "0 avoidance manoeuvres"), (1, "1 avoidance manoeuvre"),
                                         (2, "2 avoidance manoeuvres")])
def test_manoeuvres_singular_and_plural(count, text):
    assert maneuvers_text(count) == text
