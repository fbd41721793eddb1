"""Recording compositions: a flight (:func:`write_flight_bag`, from :func:`uasim.pipeline.run_flight`)
and a render along a trajectory (:func:`record_render`, ``uasim render --trajectory ... --bag``)."""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from uasim.progress import Phase, no_phase
from uasim.ros.bag import BagWriter, bag_output, check_bag_path, stamp_ns
from uasim.ros.flight import (FlightRecorder, LidarTopics, SensorFrame, cloud_points, json_metadata,
                              write_flight_topics, write_motion, write_static_frames, write_trees)

__all__ = ["flight_recorder", "record_render", "sensor_frames", "write_flight_bag"]

_NAV_TYPES = ("imu", "gnss")


def sensor_frames(configs: Sequence[Any]) -> list[SensorFrame]:
    """The mounted frame of every LIDAR, camera, IMU and GNSS in ``configs`` (the oracle has none)."""
    frames = []
    for c in configs:
        kind = getattr(c, "type", None)
        if kind == "lidar":
            frames.append(SensorFrame(c.name, "lidar", c.body_from_sensor(), c))
        elif kind in ("camera", "depth_camera"):
            frames.append(SensorFrame(c.name, "camera", c.body_from_sensor(), c))
        elif kind in _NAV_TYPES:
            frames.append(SensorFrame(c.name, kind, None, c))
    return frames


def flight_recorder(range_sensors: Sequence[Any], map_resolution_m: float) -> FlightRecorder:
    """A recorder for ``simulate``'s range sensors (LIDARs in a scene; others write the map only)."""
    from uasim.scenes.lidar import LidarRangeSensor

    reach = [float(s.map_reach_m(map_resolution_m)) if callable(getattr(s, "map_reach_m", None))
             else float(s.range_max_m) for s in range_sensors]
    return FlightRecorder([SensorFrame(s.name, "lidar", s.config.body_from_sensor(), s.config)
                           if isinstance(s, LidarRangeSensor) else None for s in range_sensors],
                          reach_m=max(reach, default=0.0))


def _config_metadata(config) -> dict[str, Any]:
    return {"case_id": config.case_id(), "seed": config.seed, "forest_seed": config.forest_seed_used,
            "noise_seed": config.noise_seed_used, **config.canonical()}


def write_flight_bag(run, config, scene, path: str | os.PathLike, *, cameras: bool = False, overwrite: bool = False,
                     phase: Phase | None = None) -> Path:
    """Write the bag of a flown ``run`` (recorded: ``run.recording``) of ``config`` in ``scene`` to ``path``.

    ``cameras``: render every camera of the suite along the trajectory at its ``rate_hz`` into the bag
    (depth noise from a third child of the noise seed, one per camera in suite order).
    """
    from uasim.scenes.render import trajectory_frames

    phase = phase or no_phase
    phase("writing the bag")
    frames = sensor_frames(config.sensor_configs)
    mission = config.mission_config
    origin = (mission.origin_lat_deg, mission.origin_lon_deg, float(config.sim_config.site_altitude_m))
    nav = {c.name: c for c in config.sensor_configs if getattr(c, "type", None) in _NAV_TYPES}
    cams = [f.config for f in frames if f.kind == "camera"] if cameras else []
    with bag_output(path, overwrite=overwrite, manifest={"command": "fly", "seed": config.seed}) as where:
        with BagWriter(where) as bag:
            write_flight_topics(bag, run, run.recording, frames, nav_configs=nav, origin_lla=origin,
                                config=_config_metadata(config))
            if cams:
                from uasim.ros.camera import CameraTopics
                from uasim.scenes.camera import render_frame

                seeds = np.random.SeedSequence(config.noise_seed_used).spawn(3)[2].spawn(len(cams))
                for cfg, seq in zip(cams, seeds):
                    times, poses = trajectory_frames(run.trajectory, cfg.rate_hz)
                    topics, rng = CameraTopics(bag, cfg), np.random.default_rng(seq)
                    advance = phase(f"rendering {cfg.name}", len(times))
                    for k, (t_s, pose) in enumerate(zip(times, poses)):
                        topics.write(float(t_s), render_frame(scene, cfg, pose, rng))
                        advance(k + 1)
    return Path(path)


def _tree_table(scene_path):
    """The tree table of a forestgen USD scene, or None for another scene."""
    from uasim.forestgen.usd import open_stage, read_tree_table

    if Path(scene_path).suffix.lower() not in (".usd", ".usda", ".usdc", ".usdz"):
        return None
    stage = open_stage(scene_path)  # held: a prim of a released stage reads as invalid
    if not stage.GetPrimAtPath("/World/Forest"):
        return None
    return read_tree_table(scene_path)


def record_render(scene_path, *, poses: np.ndarray, times_s, sensors: Sequence[Any], out_dir, bag,
                  formats="ply", frame: str = "world", seed: int = 0, overwrite: bool = False,
                  phase: Phase | None = None) -> dict[str, list[Path]]:
    """:func:`uasim.scenes.render.render` along a trajectory, and the same scans and frames as a bag.

    The bag holds ``/clock`` and ``/tf`` at the frame poses, ``/tf_static`` for the sensors'
    mounts, each LIDAR scan as ``/uav/lidar/<name>/points`` (and ``.../scan`` for a single-channel
    scanner) in its sensor frame at the scan's start, and each camera frame as
    ``/uav/camera/<name>/image_raw``, ``.../depth``, ``.../camera_info``: the very scans and frames the
    output folder holds. Both are checked before any work; each is written whole or not at all.
    """
    from uasim.scenes.render import PoseTrack, _check_sensors, render

    bag = check_bag_path(bag, overwrite=overwrite)
    configs = _check_sensors(sensors)
    poses = np.asarray(poses, float).reshape(-1, 4, 4)
    times_s = np.atleast_1d(np.asarray(times_s, float))
    frames = sensor_frames(configs)
    by_name = {f.name: f for f in frames}
    track = PoseTrack(times_s, poses) if len(poses) > 1 else (lambda t: poses[0])
    manifest = {"command": "render", "seed": int(seed), "frames": len(poses)}
    with bag_output(bag, overwrite=overwrite, manifest=manifest) as where, BagWriter(where) as writer:
        t0 = stamp_ns(float(times_s[0]))
        write_static_frames(writer, frames, t0)
        write_motion(writer, times_s, poses)
        lidar_topics: dict[str, LidarTopics] = {}
        camera_topics: dict[str, Any] = {}

        def on_scan(cfg, t_s: float, cloud) -> None:
            f = by_name[cfg.name]
            if cfg.name not in lidar_topics:
                lidar_topics[cfg.name] = LidarTopics(writer, f)
            xyz = np.asarray(cloud.xyz, float)
            if cloud.frame == "world":  # into the sensor frame at the scan's start
                w_from_s = np.asarray(track(float(t_s)), float) @ f.body_from_sensor
                xyz = (xyz - w_from_s[:3, 3]) @ w_from_s[:3, :3]
            lidar_topics[cfg.name].write([t_s], [cloud_points(xyz, {
                "intensity": cloud.intensity, "t_s": cloud.t_s, "ring": cloud.ring,
                "return_number": cloud.return_number, "instance_id": cloud.instance_id})])

        def on_frame(cfg, t_s: float, rendered) -> None:
            from uasim.ros.camera import CameraTopics

            if cfg.name not in camera_topics:
                camera_topics[cfg.name] = CameraTopics(writer, cfg)
            camera_topics[cfg.name].write(t_s, rendered)

        written = render(scene_path, poses=poses, times_s=times_s, sensors=configs, out_dir=out_dir, formats=formats,
                         frame=frame, seed=seed, overwrite=overwrite, phase=phase or no_phase,
                         on_scan=on_scan, on_frame=on_frame)
        write_trees(writer, _tree_table(scene_path), t0)
        writer.add_metadata("uasim.render", json_metadata({
            "scene": str(scene_path), "sensors": [c.name for c in configs], "frames": len(poses), "seed": int(seed),
            "frame": frame}))
    return written
