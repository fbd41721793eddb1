"""PNG figures of a flight: the map (the paper's Fig. 4) and the power profile (Fig. 5)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["maneuvers_text", "plot_map", "plot_power"]

_BANK_MARK_DEG = 5.0  # |bank| above this is shaded as a banking manoeuvre in power.png


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def maneuvers_text(count: int) -> str:
    """``"1 avoidance manoeuvre"``, ``"3 avoidance manoeuvres"``."""
    return f"{count} avoidance manoeuvre{'' if count == 1 else 's'}"


def _collision_label(collision: dict) -> str:
    """The legend entry of a collision: what was struck and whether the map held it."""
    seen = collision.get("in_map_before_s")
    if not collision.get("in_map", seen is not None):
        state = "not in the map"
    elif seen is None:
        state = "in the map"
    else:
        state = f"in the map {seen:.1f} s before"
    return f"collision: {collision['what']}, {state}"


def plot_map(path: str | Path, run) -> dict:
    """Trees, flown path, waypoints, LIDAR hits and a collision (a red X) in the x-y plane (metres).

    The legend sits below the map, never over the route. Returns the figure's parts for checks:
    ``{"title": str, "legend": Legend, "collision": Line2D or None}`` (the figure itself is closed).
    """
    plt = _pyplot()
    from matplotlib.collections import EllipseCollection
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    traj = run.trajectory
    x, y = np.asarray(traj["x_m"]), np.asarray(traj["y_m"])
    margin = max(run.sensor_range_m, 20.0)
    route = np.asarray(run.route_m).reshape(-1, 3)
    xs = np.concatenate([x, route[:, 0]])
    ys = np.concatenate([y, route[:, 1]])
    lo = np.array([xs.min(), ys.min()]) - margin
    hi = np.array([xs.max(), ys.max()]) + margin
    # 8 in wide; tall enough for the map at equal scale (about 7 in of axes width) plus title, axis
    # label and the legend below it.
    aspect = float((hi[1] - lo[1]) / (hi[0] - lo[0]))
    fig, ax = plt.subplots(figsize=(8, min(max(7.0 * aspect + 1.9, 4.0), 16.0)), dpi=110, layout="constrained")
    table = run.tree_table
    if table is not None and len(table):
        sel = (table.x_m > lo[0] - 10) & (table.x_m < hi[0] + 10) & (table.y_m > lo[1] - 10) & (table.y_m < hi[1] + 10)
        offsets = np.column_stack([table.x_m[sel], table.y_m[sel]])
        crowns = EllipseCollection(2 * table.crown_radius_m[sel], 2 * table.crown_radius_m[sel], 0.0, units="xy",
                                   offsets=offsets, offset_transform=ax.transData, facecolors="#7fb77e",
                                   edgecolors="none", alpha=0.35)
        ax.add_collection(crowns)
        trunks = EllipseCollection(2 * table.trunk_radius_m[sel], 2 * table.trunk_radius_m[sel], 0.0, units="xy",
                                   offsets=offsets, offset_transform=ax.transData, facecolors="#5b3a1e",
                                   edgecolors="none")
        ax.add_collection(trunks)
    hits = np.asarray(run.lidar_hits_w).reshape(-1, 3)
    if len(hits):
        step = max(1, len(hits) // 200_000)
        ax.scatter(hits[::step, 0], hits[::step, 1], s=0.6, c="#1f5fd6", linewidths=0)
    ref = np.asarray(getattr(run, "reference_path_m", np.zeros((0, 3)))).reshape(-1, 3)
    if len(ref):
        ax.plot(ref[:, 0], ref[:, 1], ls="--", lw=1.0, color="#9467bd")
    ax.plot(x, y, "k-", lw=1.2)
    waypoint = {"ls": "", "marker": "o", "mfc": "none", "mec": "r", "mew": 1.5}
    ax.plot(route[:, 0], route[:, 1], ms=10, **waypoint)
    ax.plot([run.origin_m[0]], [run.origin_m[1]], "r^", ms=10)
    handles = [Patch(color="#7fb77e", alpha=0.35), Patch(color="#5b3a1e"),
               Line2D([], [], ls="", marker=".", ms=6, color="#1f5fd6"), Line2D([], [], color="k", lw=1.2),
               Line2D([], [], ms=8, **waypoint), Line2D([], [], ls="", marker="^", ms=8, color="r")]
    labels = ["tree crowns (truth)", "trunks (truth)", "LIDAR hits", "flown path", "waypoints", "origin"]
    if len(ref):
        handles.append(Line2D([], [], ls="--", lw=1.0, color="#9467bd"))
        labels.append("feasibility reference path")
    s = run.summary
    collision = s.get("collision")
    marker = None
    if collision:
        cross = {"ls": "", "marker": "X", "color": "#d62728", "mec": "k", "mew": 0.8}
        cx, cy = collision["position_m"][:2]
        (marker,) = ax.plot([cx], [cy], ms=16, zorder=5, **cross)
        handles.append(Line2D([], [], ms=10, **cross))
        labels.append(_collision_label(collision))
    title = (f"{s.get('outcome', '')}: {s.get('waypoints_reached', '?')}/{s.get('waypoints_total', '?')} "
             f"waypoints, {maneuvers_text(int(s.get('avoidance_maneuvers', 0)))}")
    ax.set_title(title)
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.set_xlabel("x east [m]")
    ax.set_ylabel("y north [m]")
    legend = fig.legend(handles, labels, loc="outside lower center", ncol=3, fontsize=8, frameon=False)
    fig.savefig(path)
    plt.close(fig)
    return {"title": title, "legend": legend, "collision": marker}


def plot_power(path: str | Path, run) -> None:
    """Electrical power over time (total, propulsion, sensors) with banking manoeuvres shaded."""
    plt = _pyplot()
    traj = run.trajectory
    t = np.asarray(traj["t_s"])
    total = np.asarray(traj["power_w"])
    sensor = np.asarray(traj["sensor_power_w"])
    phi_deg = np.degrees(np.asarray(traj["phi_rad"]))
    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(10, 6), dpi=110, sharex=True, height_ratios=(3, 1))
    ax.plot(t, total, color="#c0392b", lw=1.0, label="total power")
    ax.plot(t, total - sensor, color="#e67e22", lw=0.8, alpha=0.8, label="propulsion")
    ax.plot(t, sensor, color="#2c3e50", lw=1.0, label="sensor suite")
    banking = np.abs(phi_deg) > _BANK_MARK_DEG
    for axis in (ax, ax2):
        axis.fill_between(t, 0, 1, where=banking, transform=axis.get_xaxis_transform(), color="#3498db",
                          alpha=0.15, lw=0, label=f"|bank| > {_BANK_MARK_DEG:g} deg" if axis is ax else None)
    ax.set_ylabel("power [W]")
    ax.set_ylim(bottom=0)
    ax.legend(loc="upper right", fontsize=8)
    energy_wh = run.summary.get("energy_used_j", 0.0) / 3600.0
    ax.set_title(f"power profile: {energy_wh:.2f} Wh used in {run.summary.get('duration_s', t[-1]):.0f} s")
    ax2.plot(t, phi_deg, color="#2980b9", lw=0.8)
    ax2.set_ylabel("bank [deg]")
    ax2.set_xlabel("time [s]")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
