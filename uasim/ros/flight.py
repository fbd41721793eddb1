"""A flight as ROS 2 topics: the recorder that watches :func:`uasim.flightsim.simulate.simulate` and the
bag it becomes.

Topics (stamps: :data:`uasim.ros.bag.EPOCH_NS` + simulation time; frames: :mod:`uasim.ros.messages`):

- ``/clock`` (rosgraph_msgs/Clock) and ``/tf`` (``odom`` -> ``base_link``) at the trajectory's log
  rate; ``/tf_static`` (latched): ``map`` -> ``odom`` (identity) and ``base_link`` -> every sensor's
  ``<name>_link`` from its mount pose, plus ``<camera>_link`` -> ``<camera>_optical``;
- ``/uav/odom`` (nav_msgs/Odometry, the true pose; twist in ``base_link``), ``/uav/battery``
  (sensor_msgs/BatteryState) and ``/uav/power`` (diagnostic_msgs/DiagnosticArray: energy, energy used,
  total, propulsion and sensor power as 17-digit decimals that read back exactly) at the log rate;
- ``/uav/imu/<name>`` (sensor_msgs/Imu) and ``/uav/gnss/<name>`` (sensor_msgs/NavSatFix) from the
  navigation sensors' logged measurements; the GNSS ENU positions become latitude, longitude and
  ellipsoidal height about the mission's ``origin_lat_deg``/``origin_lon_deg`` and the site altitude
  through pymap3d (WGS 84);
- ``/uav/lidar/<name>/points`` (sensor_msgs/PointCloud2, every scan, the returns in ``<name>_link``:
  x, y, z, intensity, t (s from the scan start) float32, ring uint16, return_number uint8,
  instance_id int32) and, for single-channel spinning scanners, ``/uav/lidar/<name>/scan``
  (sensor_msgs/LaserScan: per azimuth the nearest return, +inf where none);
- ``/uav/map`` (nav_msgs/OccupancyGrid, latched, 1 Hz): the vehicle's own map, cropped to the cells
  observed so far (-1 unknown, 0..100 the occupancy probability in percent);
- ``/uav/plan`` (nav_msgs/Path) at each avoidance decision: the avoidance plan while it overrides
  the guidance, then the waypoints still to fly;
- ``/forest/trees`` (visualization_msgs/MarkerArray, latched): a cylinder per trunk, an ellipsoid per
  crown, from the tree table;
- MCAP metadata ``uasim.config`` and ``uasim.summary`` (each top-level entry as JSON).

BatteryState has no electrical model behind it: the point-mass model knows energy and power, so
``voltage`` is :data:`NOMINAL_PACK_VOLTAGE_V` and current, charge and capacity are the power and
energy at that voltage (current negative while discharging, as ROS has it).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from uasim.ros.bag import BagWriter, stamp_ns
from uasim.ros.cdr import CdrBatch, sequence_cdr
from uasim.ros.messages import (CLOUD_DTYPE, header, pointcloud2_cdr, pose, quaternions_xyzw, ros_time,
                                transform_stamped)

__all__ = ["NOMINAL_PACK_VOLTAGE_V", "FlightRecorder", "LidarTopics", "SensorFrame", "cloud_points", "json_metadata",
           "write_flight_topics", "write_motion", "write_static_frames", "write_trees"]

# A 6S lithium-polymer pack's nominal voltage (V): what BatteryState's current and charge assume.
NOMINAL_PACK_VOLTAGE_V = 22.2
_MAP_PERIOD_S = 1.0


class SensorFrame:
    """A sensor's name, kind (``lidar``, ``camera``, ``imu``, ``gnss``) and mount ``body_from_sensor`` (4, 4)."""

    def __init__(self, name: str, kind: str, body_from_sensor: np.ndarray | None = None, config: Any = None):
        self.name, self.kind, self.config = name, kind, config
        self.body_from_sensor = np.eye(4) if body_from_sensor is None else np.asarray(body_from_sensor, float)

    @property
    def link(self) -> str:
        return f"{self.name}_link"


class FlightRecorder:
    """A :class:`uasim.flightsim.protocols.FlightMonitor` that keeps what a bag needs beyond the
    :class:`~uasim.pipeline.FlightRun`: each scan's pose, world hits and per-hit attributes (put in
    the sensor frame when the bag is written, :func:`sensor_clouds`), the map each second (occupancy
    percent, cropped to the observed cells) and each avoidance plan.

    ``lidars``: the :class:`SensorFrame` of each range sensor, in ``simulate``'s order (None for one
    that writes the map itself, the oracle); ``reach_m``: the farthest any of them writes the map (m).
    """

    def __init__(self, lidars: Sequence[SensorFrame | None], *, reach_m: float):
        self.lidars = list(lidars)
        self.reach_m = float(reach_m)
        # Per range sensor: (t_s, world_from_sensor (4, 4), hits_w (K, 3), per-hit attributes) per scan.
        self.scans: list[list[tuple[float, np.ndarray, np.ndarray, dict]]] = [[] for _ in self.lidars]
        self.maps: list[tuple[float, dict]] = []
        self.plans: list[tuple[float, np.ndarray, int]] = []
        # The map as occupancy percent (-1 unknown), brought up to date each tick where it can have
        # changed: within the sensors' reach of where the vehicle was since the last tick.
        self._occupancy: np.ndarray | None = None
        self._observed = np.array([np.iinfo(np.int64).max] * 2 + [-1, -1])  # cells seen: ix0, iy0, ix1, iy1
        self._recent = np.array([np.inf, np.inf, -np.inf, -np.inf])  # (x, y) box since the last tick, m
        self._last: np.ndarray | None = None
        self._recent_step_m = 0.0

    def _moved(self, xy) -> None:
        xy = np.asarray(xy, float)[:2]
        if self._last is not None:  # the way between two reports lies within their distance of both
            self._recent_step_m = max(self._recent_step_m, float(np.hypot(*(xy - self._last))))
            self._recent = np.r_[np.minimum(self._recent[:2], self._last), np.maximum(self._recent[2:], self._last)]
        self._last = xy
        self._recent = np.r_[np.minimum(self._recent[:2], xy), np.maximum(self._recent[2:], xy)]

    def scanned(self, index: int, t_s: float, world_from_body: np.ndarray, scan) -> None:
        self._moved(world_from_body[:2, 3])
        frame = self.lidars[index]
        if frame is not None:  # into the sensor frame when the bag is written, all scans at once
            self.scans[index].append((float(t_s), world_from_body @ frame.body_from_sensor, scan.hits_w,
                                      dict(scan.attributes)))

    def ticked(self, t_s: float, position_m, grid) -> None:
        self._moved(position_m)
        if self._occupancy is None:
            self._occupancy = np.full((grid.ny, grid.nx), -1, np.int8)
        res, pad = grid.resolution_m, self.reach_m + self._recent_step_m + 2.0 * grid.resolution_m
        box = self._recent
        ix0, ix1 = (int(np.clip(np.floor((v - grid.xmin_m) / res), 0, grid.nx)) for v in (box[0] - pad, box[2] + pad + res))
        iy0, iy1 = (int(np.clip(np.floor((v - grid.ymin_m) / res), 0, grid.ny)) for v in (box[1] - pad, box[3] + pad + res))
        self._recent, self._recent_step_m = np.array([np.inf, np.inf, -np.inf, -np.inf]), 0.0
        log = grid.log_odds[iy0:iy1, ix0:ix1]
        percent = np.rint(np.float32(100.0) / (np.float32(1.0) + np.exp(-log)))
        self._occupancy[iy0:iy1, ix0:ix1] = np.where(log == 0.0, np.float32(-1.0), percent).astype(np.int8)
        rows, cols = np.flatnonzero(log.any(axis=1)), np.flatnonzero(log.any(axis=0))
        if rows.size:
            seen = self._observed
            self._observed = np.array([min(seen[0], ix0 + cols[0]), min(seen[1], iy0 + rows[0]),
                                       max(seen[2], ix0 + cols[-1] + 1), max(seen[3], iy0 + rows[-1] + 1)])
        x0, y0, x1, y1 = (int(v) for v in self._observed)
        if x1 < 0:
            self.maps.append((float(t_s), {"grid": grid, "empty": True}))
            return
        self.maps.append((float(t_s), {"grid": grid, "empty": False, "ix0": x0, "iy0": y0,
                                       "data": self._occupancy[y0:y1, x0:x1].copy()}))

    def decided(self, t_s: float, plan_xy_m: np.ndarray, waypoints_reached: int) -> None:
        self.plans.append((float(t_s), np.array(plan_xy_m, dtype=float).reshape(-1, 2), int(waypoints_reached)))


# ---- static frames ------------------------------------------------------------------------------
def write_static_frames(bag: BagWriter, frames: Sequence[SensorFrame], t_ns: int) -> None:
    """``/tf_static`` (latched): map -> odom, base_link -> each sensor link, camera link -> optical."""
    from uasim.scenes.camera import SENSOR_FROM_OPTICAL

    bag.topic("/tf_static", "tf2_msgs/msg/TFMessage", latched=True)
    identity = (0.0, 0.0, 0.0, 1.0)
    transforms = [transform_stamped(t_ns, "map", "odom", (0.0, 0.0, 0.0), identity)]
    for f in frames:
        q = quaternions_xyzw(f.body_from_sensor[:3, :3])[0]
        transforms.append(transform_stamped(t_ns, "base_link", f.link, f.body_from_sensor[:3, 3], q))
        if f.kind == "camera":
            # OpenCV optical frame (x right, y down, z forward) in the FLU mount frame.
            transforms.append(transform_stamped(t_ns, f.link, f"{f.name}_optical", (0.0, 0.0, 0.0),
                                                quaternions_xyzw(SENSOR_FROM_OPTICAL)[0]))
    bag.write("/tf_static", t_ns, bag.types["tf2_msgs/msg/TFMessage"](transforms=transforms))


# ---- the flight -----------------------------------------------------------------------------------
def _body_poses(traj: Mapping[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    from uasim.frames import world_from_body

    poses = world_from_body(traj["x_m"], traj["y_m"], traj["z_m"], traj["psi_rad"], traj["gamma_rad"], traj["phi_rad"])
    return poses.reshape(-1, 4, 4), quaternions_xyzw(poses.reshape(-1, 4, 4)[:, :3, :3])


def write_motion(bag: BagWriter, times_s: np.ndarray, world_from_body: np.ndarray) -> None:
    """``/clock`` and ``/tf`` (``odom`` -> ``base_link``) at each of ``times_s`` (s) from the poses (T, 4, 4)."""
    bag.topic("/clock", "rosgraph_msgs/msg/Clock")
    bag.topic("/tf", "tf2_msgs/msg/TFMessage")
    poses = np.asarray(world_from_body, float).reshape(-1, 4, 4)
    stamps = np.atleast_1d(stamp_ns(np.asarray(times_s, float)))
    n = len(stamps)
    if n == 0:
        return
    quats = quaternions_xyzw(poses[:, :3, :3])
    clock = CdrBatch(n).scalar(np.int32, stamps // 1_000_000_000).scalar(np.uint32, stamps % 1_000_000_000)
    tf = (CdrBatch(n).scalar(np.uint32, 1).stamp(stamps, "odom").string("base_link")
          .array(np.float64, poses[:, :3, 3]).array(np.float64, quats))
    _write_batch(bag, "/clock", stamps, clock)
    _write_batch(bag, "/tf", stamps, tf)


def _write_batch(bag: BagWriter, topic: str, stamps: np.ndarray, batch: CdrBatch) -> None:
    for ns, data in zip(stamps.tolist(), batch.messages()):
        bag.write_cdr(topic, ns, data)


def _vector(types, xyz):
    return types["geometry_msgs/msg/Vector3"](x=float(xyz[0]), y=float(xyz[1]), z=float(xyz[2]))


def _write_state(bag: BagWriter, traj: Mapping[str, np.ndarray], battery_j: float) -> None:
    """/clock, /tf, /uav/odom, /uav/battery and /uav/power at every trajectory row."""
    from uasim.flightsim.atmosphere import G0_MPS2
    from uasim.flightsim.navsensors import body_rates_and_specific_force

    for name, msgtype in (("/uav/odom", "nav_msgs/msg/Odometry"), ("/uav/battery", "sensor_msgs/msg/BatteryState"),
                          ("/uav/power", "diagnostic_msgs/msg/DiagnosticArray")):
        bag.topic(name, msgtype)
    t = np.asarray(traj["t_s"], float)
    poses, quats = _body_poses(traj)
    write_motion(bag, t, poses)
    n = len(t)
    if n == 0:
        return
    stamps = stamp_ns(t)
    psi, phi, gamma, v = (np.asarray(traj[k], float) for k in ("psi_rad", "phi_rad", "gamma_rad", "v_mps"))
    dt = np.diff(t, prepend=t[0])
    safe_dt = np.where(dt > 0, dt, 1.0)
    dphi = np.where(dt > 0, np.diff(phi, prepend=phi[0]) / safe_dt, 0.0)
    dgamma = np.where(dt > 0, np.diff(gamma, prepend=gamma[0]) / safe_dt, 0.0)
    rates_b = np.array([body_rates_and_specific_force(
        float(psi[k]), float(phi[k]), float(gamma[k]), float(v[k]),
        psi_dot_rad_s=G0_MPS2 * math.tan(float(phi[k])) / float(v[k]),
        phi_dot_rad_s=float(dphi[k]), gamma_dot_rad_s=float(dgamma[k]))[1] for k in range(n)]).reshape(n, 3)
    position = np.column_stack([traj["x_m"], traj["y_m"], traj["z_m"]])
    linear_b = np.column_stack([v, np.zeros(n), np.zeros(n)])
    zeros36 = np.zeros(36)
    odom = (CdrBatch(n).stamp(stamps, "odom").string("base_link")
            .array(np.float64, position).array(np.float64, quats).array(np.float64, zeros36)
            .array(np.float64, linear_b).array(np.float64, rates_b).array(np.float64, zeros36))
    _write_batch(bag, "/uav/odom", stamps, odom)

    energy = np.asarray(traj["energy_j"], float)
    power = np.asarray(traj["power_w"], float)
    sensor_power = np.asarray(traj["sensor_power_w"], float)
    volts = NOMINAL_PACK_VOLTAGE_V
    capacity_ah = battery_j / (volts * 3600.0)
    battery = (CdrBatch(n).stamp(stamps, "base_link")
               .scalar(np.float32, volts).scalar(np.float32, math.nan).scalar(np.float32, -power / volts)
               .scalar(np.float32, energy / (volts * 3600.0)).scalar(np.float32, capacity_ah)
               .scalar(np.float32, capacity_ah)
               .scalar(np.float32, energy / battery_j if battery_j > 0 else math.nan)
               # status discharging, health good, technology LiPo, present
               .scalar(np.uint8, 2).scalar(np.uint8, 1).scalar(np.uint8, 3).scalar(np.uint8, 1)
               .empty_sequence().empty_sequence().string("uav").string(""))
    _write_batch(bag, "/uav/battery", stamps, battery)
    columns = {"energy_j": energy, "energy_used_j": energy[0] - energy, "power_w": power,
               "propulsion_power_w": power - sensor_power, "sensor_power_w": sensor_power}
    diagnostics = (CdrBatch(n).stamp(stamps, "base_link").scalar(np.uint32, 1)  # one DiagnosticStatus
                   .scalar(np.uint8, 0).string("uav/power").string("").string("battery").scalar(np.uint32, len(columns)))
    for key, col in columns.items():
        diagnostics.string(key).strings(_exact_decimals(col))
    _write_batch(bag, "/uav/power", stamps, diagnostics)


def _exact_decimals(values: np.ndarray) -> np.ndarray:
    """Each float64 as text that reads back exactly (17 significant digits, sign first), all of one width
    (padded on the left with spaces where an exponent or a non-finite value is shorter or longer)."""
    texts = np.char.mod("%+.16e", np.asarray(values, float))
    width = max((len(t) for t in texts.tolist()), default=1)
    return np.char.encode(np.char.rjust(texts, width), "ascii")


def _write_nav(bag: BagWriter, nav_log: Mapping[str, Mapping[str, np.ndarray]], nav_configs: Mapping[str, Any],
               origin_lla: tuple[float, float, float]) -> None:
    import pymap3d

    for name, log in nav_log.items():
        cfg = nav_configs.get(name)
        stamps = stamp_ns(np.asarray(log["t_s"], float))
        if "accel_b_mps2" in log:
            topic = f"/uav/imu/{name}"
            bag.topic(topic, "sensor_msgs/msg/Imu")
            gyro_var = (cfg.gyro_white_std_rad_s ** 2) if cfg is not None else 0.0
            accel_var = (cfg.accel_white_std_mps2 ** 2) if cfg is not None else 0.0
            orient_cov = np.zeros(9)
            orient_cov[0] = -1.0  # no orientation estimate (REP 145)
            imu = (CdrBatch(len(stamps)).stamp(stamps, f"{name}_link").array(np.float64, (0.0, 0.0, 0.0, 1.0))
                   .array(np.float64, orient_cov).array(np.float64, np.asarray(log["gyro_b_rad_s"], float).reshape(-1, 3))
                   .array(np.float64, np.diag([gyro_var] * 3).reshape(-1))
                   .array(np.float64, np.asarray(log["accel_b_mps2"], float).reshape(-1, 3))
                   .array(np.float64, np.diag([accel_var] * 3).reshape(-1)))
            _write_batch(bag, topic, stamps, imu)
        else:
            topic = f"/uav/gnss/{name}"
            bag.topic(topic, "sensor_msgs/msg/NavSatFix")
            enu = np.asarray(log["position_w_m"], float).reshape(-1, 3)
            lat, lon, alt = pymap3d.enu2geodetic(enu[:, 0], enu[:, 1], enu[:, 2], *origin_lla)
            lat, lon, alt = (np.atleast_1d(np.asarray(a, float)) for a in (lat, lon, alt))
            h_var = cfg.horizontal_stddev_m ** 2 if cfg is not None else 0.0
            v_var = cfg.vertical_stddev_m ** 2 if cfg is not None else 0.0
            cov = np.diag([h_var, h_var, v_var]).reshape(-1)
            fix = (CdrBatch(len(stamps)).stamp(stamps, f"{name}_link").scalar(np.int8, 0).scalar(np.uint16, 1)  # fix, GPS
                   .scalar(np.float64, lat).scalar(np.float64, lon).scalar(np.float64, alt).array(np.float64, cov)
                   .scalar(np.uint8, 2))  # COVARIANCE_TYPE_DIAGONAL_KNOWN
            _write_batch(bag, topic, stamps, fix)


def _nearest_returns(cfg, scans: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Per scan and azimuth of a single-channel spinning LIDAR, the nearest return's range and
    intensity: (S, A) float32 each, +inf and 0 where none; from each scan's points in the sensor frame."""
    n = cfg.azimuth_count
    ranges = np.full((len(scans), n), np.inf, np.float32)
    intensities = np.zeros((len(scans), n), np.float32)
    points = np.concatenate(scans) if len(scans) else np.zeros(0, CLOUD_DTYPE)
    if len(points):
        res = math.radians(cfg.horizontal_resolution_deg)
        scan = np.repeat(np.arange(len(scans)), [len(p) for p in scans])
        rng = np.sqrt(points["x"].astype(np.float64) ** 2 + points["y"] ** 2 + points["z"] ** 2)
        beam = np.rint(points["t"].astype(np.float64) * cfg.rate_hz * 2.0 * math.pi / res).astype(np.int64) % n
        key = scan * n + beam
        order = np.lexsort((rng, key))  # per scan and beam, nearest first
        first = order[np.r_[True, key[order][1:] != key[order][:-1]]]
        ranges[scan[first], beam[first]] = rng[first]
        intensities[scan[first], beam[first]] = points["intensity"][first]
    return ranges, intensities


class LidarTopics:
    """The topics of one LIDAR (a :class:`SensorFrame`): ``/uav/lidar/<name>/points`` for every scan and,
    for a single-channel spinning scanner, ``/uav/lidar/<name>/scan`` (sensor_msgs/LaserScan: per
    azimuth the nearest return, +inf where none). ``write(times_s, scans)`` adds scans, each a
    :data:`~uasim.ros.messages.CLOUD_DTYPE` array in the sensor frame."""

    def __init__(self, bag: BagWriter, frame: SensorFrame) -> None:
        self.bag, self.frame = bag, frame
        self.points_topic = f"/uav/lidar/{frame.name}/points"
        self.scan_topic = f"/uav/lidar/{frame.name}/scan"
        bag.topic(self.points_topic, "sensor_msgs/msg/PointCloud2")
        cfg = frame.config
        self.single = cfg is not None and getattr(cfg, "pattern", "") == "spinning" and len(cfg.elevations_deg) == 1
        if self.single:
            bag.topic(self.scan_topic, "sensor_msgs/msg/LaserScan")

    def write(self, times_s: Sequence[float], scans: Sequence[np.ndarray]) -> None:
        stamps = np.atleast_1d(stamp_ns(np.asarray(times_s, float)))
        for ns, points in zip(stamps.tolist(), scans):
            self.bag.write_cdr(self.points_topic, ns, pointcloud2_cdr(ns, self.frame.link, points))
        if not self.single or len(stamps) == 0:
            return
        cfg = self.frame.config
        ranges, intensities = _nearest_returns(cfg, scans)
        res = math.radians(cfg.horizontal_resolution_deg)
        az0 = math.radians(float(cfg.azimuths_deg[0]))
        period = 1.0 / cfg.rate_hz
        n_beams = cfg.azimuth_count
        batch = (CdrBatch(len(stamps)).stamp(stamps, self.frame.link)
                 .scalar(np.float32, az0).scalar(np.float32, az0 + (n_beams - 1) * res).scalar(np.float32, res)
                 .scalar(np.float32, period * res / (2.0 * math.pi)).scalar(np.float32, period)
                 .scalar(np.float32, cfg.range_min_m).scalar(np.float32, cfg.range_max_m)
                 .scalar(np.uint32, n_beams).array(np.float32, ranges)
                 .scalar(np.uint32, n_beams).array(np.float32, intensities))
        _write_batch(self.bag, self.scan_topic, stamps, batch)


def cloud_points(xyz_s: np.ndarray, attributes: Mapping[str, np.ndarray] | None) -> np.ndarray:
    """A :data:`~uasim.ros.messages.CLOUD_DTYPE` array from sensor-frame points (N, 3) and per-point
    ``intensity``, ``t_s``, ``ring``, ``return_number``, ``instance_id`` (absent: one return, no label)."""
    out = np.zeros(len(xyz_s), CLOUD_DTYPE)
    out["x"], out["y"], out["z"] = xyz_s[:, 0], xyz_s[:, 1], xyz_s[:, 2]
    if attributes:
        out["intensity"] = attributes["intensity"]
        out["t"] = attributes["t_s"]
        out["ring"] = attributes["ring"]
        out["return_number"] = attributes["return_number"]
        out["instance_id"] = attributes["instance_id"]
    else:
        out["return_number"] = 1
        out["instance_id"] = -1
    return out


def sensor_clouds(scans: Sequence[tuple[float, np.ndarray, np.ndarray, Mapping]]) -> list[np.ndarray]:
    """Each recorded scan's returns as a :data:`~uasim.ros.messages.CLOUD_DTYPE` array in the sensor
    frame it was taken in, converted in one pass over all the scans."""
    if not scans:
        return []
    counts = np.array([len(hits) for _, _, hits, _ in scans])
    w_from_s = np.stack([pose for _, pose, _, _ in scans])
    hits_w = np.concatenate([np.asarray(hits, float).reshape(-1, 3) for _, _, hits, _ in scans])
    which = np.repeat(np.arange(len(scans)), counts)
    xyz_s = np.einsum("nji,nj->ni", w_from_s[which, :3, :3], hits_w - w_from_s[which, :3, 3])
    keys = ("intensity", "t_s", "ring", "return_number", "instance_id")
    attributes = None
    if all(attrs for _, _, _, attrs in scans):
        attributes = {k: np.concatenate([np.asarray(attrs[k]) for _, _, _, attrs in scans]) for k in keys}
    return np.split(cloud_points(xyz_s, attributes), np.cumsum(counts)[:-1])


def _write_scans(bag: BagWriter, recorder: FlightRecorder) -> None:
    for frame, scans in zip(recorder.lidars, recorder.scans):
        if frame is not None:
            LidarTopics(bag, frame).write([t for t, *_ in scans], sensor_clouds(scans))


def _write_maps(bag: BagWriter, recorder: FlightRecorder) -> None:
    bag.topic("/uav/map", "nav_msgs/msg/OccupancyGrid", latched=True)
    types = bag.types
    for t_s, snap in recorder.maps:
        grid, ns = snap["grid"], stamp_ns(t_s)
        if snap["empty"]:
            ix0 = iy0 = 0
            data = np.full((1, 1), -1, np.int8)
        else:
            ix0, iy0, data = snap["ix0"], snap["iy0"], snap["data"]
        res = grid.resolution_m
        origin = (grid.xmin_m + ix0 * res, grid.ymin_m + iy0 * res, 0.0)
        info = types["nav_msgs/msg/MapMetaData"](
            map_load_time=ros_time(ns), resolution=float(res), width=int(data.shape[1]), height=int(data.shape[0]),
            origin=pose(origin, (0.0, 0.0, 0.0, 1.0)))
        bag.write("/uav/map", ns, types["nav_msgs/msg/OccupancyGrid"](
            header=header(ns, "map"), info=info, data=np.ascontiguousarray(data).reshape(-1)))


def _write_plans(bag: BagWriter, recorder: FlightRecorder, route_m: np.ndarray, traj: Mapping[str, np.ndarray]) -> None:
    """``/uav/plan``: at each decision a nav_msgs/Path in ``map``, each pose facing along the path."""
    bag.topic("/uav/plan", "nav_msgs/msg/Path")
    route = np.asarray(route_m, float).reshape(-1, 3)
    plans = recorder.plans or [(0.0, np.zeros((0, 2)), 0)]
    t_log, z_log = np.asarray(traj["t_s"], float), np.asarray(traj["z_m"], float)
    paths = []
    for t_s, plan_xy, reached in plans:
        z = float(np.interp(t_s, t_log, z_log)) if len(t_log) else 0.0
        paths.append(np.vstack([np.column_stack([plan_xy, np.full(len(plan_xy), z)]), route[reached:]]))
    # Every pose of every path in one batch per alignment, then each message from its slice.
    xyz = np.concatenate(paths)
    ends = np.cumsum([len(p) for p in paths])
    starts = ends - np.array([len(p) for p in paths])
    k = np.arange(len(xyz))
    path_of = np.repeat(np.arange(len(paths)), [len(p) for p in paths])
    ahead = xyz[np.minimum(k + 1, ends[path_of] - 1)] - xyz[np.maximum(k - 1, starts[path_of])]
    yaw = np.where(np.hypot(ahead[:, 0], ahead[:, 1]) > 0, np.arctan2(ahead[:, 1], ahead[:, 0]), 0.0)
    quat = np.column_stack([np.zeros(len(xyz)), np.zeros(len(xyz)), np.sin(yaw / 2.0), np.cos(yaw / 2.0)])
    stamps = np.asarray(stamp_ns(np.array([t for t, _, _ in plans])), np.int64).reshape(-1)
    layouts = {origin: CdrBatch(len(xyz), origin=origin).stamp(stamps[path_of], "map").array(np.float64, xyz)
               .array(np.float64, quat).rows() for origin in (0, 4)}
    heads = CdrBatch(len(paths)).stamp(stamps, "map").rows()
    for j, ns in enumerate(stamps.tolist()):
        rows = {origin: rows_[starts[j]: ends[j]] for origin, rows_ in layouts.items()}
        bag.write_cdr("/uav/plan", ns, sequence_cdr(rows, heads[j].tobytes()))


def write_trees(bag: BagWriter, tree_table, t_ns: int) -> None:
    """``/forest/trees`` (latched MarkerArray): a brown cylinder per trunk (``trunks``), a green
    ellipsoid per crown (``crowns``), ids the tree ids."""
    bag.topic("/forest/trees", "visualization_msgs/msg/MarkerArray", latched=True)
    table = tree_table
    if table is None or len(table) == 0:
        bag.write_cdr("/forest/trees", t_ns, sequence_cdr({0: [], 4: []}))
        return
    x, y, z0 = (np.asarray(v, float) for v in (table.x_m, table.y_m, table.base_z_m))
    h, cb = np.asarray(table.height_m, float), np.asarray(table.crown_base_m, float)
    rt, rc = np.asarray(table.trunk_radius_m, float), np.asarray(table.crown_radius_m, float)
    trunks = (np.column_stack([x, y, z0 + h / 2.0]), np.column_stack([2 * rt, 2 * rt, h]), 3, (0.45, 0.3, 0.15, 1.0))
    crowns = (np.column_stack([x, y, z0 + (cb + h) / 2.0]), np.column_stack([2 * rc, 2 * rc, np.maximum(h - cb, 0.01)]),
              2, (0.15, 0.5, 0.2, 0.8))
    ids = np.asarray(table.id, np.int64)
    stamps = np.full(2 * len(ids), t_ns, np.int64)

    def rows(origin: int) -> list[np.ndarray]:
        out = []
        for ns, (centre, scale, kind, colour) in (("trunks", trunks), ("crowns", crowns)):
            n = len(ids)
            marker = (CdrBatch(n, origin=origin).stamp(stamps[:n], "map").string(ns).scalar(np.int32, ids)
                      .scalar(np.int32, kind).scalar(np.int32, 0)  # ADD
                      .array(np.float64, centre).array(np.float64, (0.0, 0.0, 0.0, 1.0)).array(np.float64, scale)
                      .array(np.float32, colour).scalar(np.int32, 0).scalar(np.uint32, 0)  # lifetime: forever
                      .scalar(np.uint8, 0).empty_sequence().empty_sequence().string("")  # points, colors, texture_resource
                      .stamp(np.zeros(n, np.int64), "").string("").empty_sequence()  # texture (CompressedImage)
                      .empty_sequence().string("").string("").string("").empty_sequence()  # uv, text, mesh, mesh_file
                      .scalar(np.uint8, 0))
            out.extend(marker.rows())
        return out

    bag.write_cdr("/forest/trees", t_ns, sequence_cdr({origin: rows(origin) for origin in (0, 4)}))


def json_metadata(data: Mapping[str, Any]) -> dict[str, str]:
    """Each top-level entry of ``data`` as compact JSON text (MCAP metadata holds strings)."""
    from uasim.pipeline import _json_default

    return {str(k): json.dumps(v, sort_keys=True, default=_json_default) for k, v in data.items()}


def write_flight_topics(bag: BagWriter, run, recorder: FlightRecorder, frames: Sequence[SensorFrame], *,
                        nav_configs: Mapping[str, Any], origin_lla: tuple[float, float, float],
                        config: Mapping[str, Any]) -> None:
    """Every topic of a flown :class:`~uasim.pipeline.FlightRun` (module docstring) and its metadata."""
    t0 = stamp_ns(0.0)
    write_static_frames(bag, frames, t0)
    write_trees(bag, run.tree_table, t0)
    battery_j = float(run.summary["aircraft"]["battery_wh"]) * 3600.0
    _write_state(bag, run.trajectory, battery_j)
    _write_nav(bag, run.nav_log, nav_configs, origin_lla)
    _write_scans(bag, recorder)
    _write_maps(bag, recorder)
    _write_plans(bag, recorder, run.route_m, run.trajectory)
    bag.add_metadata("uasim.config", json_metadata(config))
    bag.add_metadata("uasim.summary", json_metadata(run.summary))
