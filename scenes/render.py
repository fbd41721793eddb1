"""Render sensors in a scene: LIDAR scans and camera frames at one pose or along a trajectory.

:func:`render` loads the scene once and, per sensor:

- LIDAR: one pose writes ``DIR/<sensor name>.<ext>``; a trajectory writes one scan per frame time,
  ``DIR/<sensor name>/000000.<ext>``, ``000001.<ext>``, ... Each scan of a trajectory is taken while
  moving: the pose at every firing time is interpolated between the frame poses (:class:`PoseTrack`),
  so motion distortion is simulated.
- camera / depth_camera: :func:`uasim.scenes.camera_io.write_camera_frames` writes ``DIR/<sensor name>/``.

Randomness: one ``SeedSequence(seed)`` spawns a child per sensor (by position in ``sensors``), and a
LIDAR's child spawns one per frame, so every file is reproducible from the seed alone, independent
of thread count and of the other sensors. Output goes to a temporary folder moved into place on
success (:func:`uasim.fileio.atomic_dir`): an error leaves nothing half-written.

Poses are ``world_from_body`` (4, 4) matrices, world ENU, body FLU (:mod:`uasim.frames`).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from uasim.scenes.pointcloud_io import FORMATS, write_point_cloud
from uasim.config import check_choice, check_inside_bounds, check_positive, check_seed
from uasim.errors import InputError
from uasim.fileio import atomic_dir, check_output_dir
from uasim.frames import world_from_body
from uasim.progress import Advance, Phase, no_phase

__all__ = ["PoseTrack", "parse_pose", "render", "trajectory_frames", "load_trajectory_frames"]

_POSE_HELP = "X,Y,Z,YAW_DEG[,PITCH_DEG,ROLL_DEG] numbers"


def parse_pose(text: str) -> np.ndarray:
    """``"X,Y,Z,YAW_DEG[,PITCH_DEG,ROLL_DEG]"`` (metres, degrees) -> world_from_body (4, 4).

    Yaw counter-clockwise from east, pitch nose up, roll toward +yaw (:mod:`uasim.frames`).
    """
    parts = [p.strip() for p in str(text).split(",")]
    try:
        values = [float(p) for p in parts]
    except ValueError:
        values = None
    if values is None or not np.all(np.isfinite(values)):
        raise InputError(f"--pose must be {_POSE_HELP}, got {text!r}")
    if len(values) not in (4, 6):
        raise InputError(f"--pose must be {_POSE_HELP}, got {text!r} ({len(values)} numbers; give 4 or 6)")
    x, y, z, yaw, pitch, roll = (values + [0.0, 0.0])[:6]
    return world_from_body(x, y, z, np.radians(yaw), np.radians(pitch), np.radians(roll))


class PoseTrack:
    """Pose as a function of time from poses at increasing times: linear position, slerp attitude.

    ``track(t)`` takes a time in seconds or an array (T,) and returns (4, 4) or (T, 4, 4); times
    outside ``[times_s[0], times_s[-1]]`` hold the end pose.
    """

    def __init__(self, times_s: np.ndarray, poses: np.ndarray):
        self.times_s = np.asarray(times_s, float).reshape(-1)
        self.poses = np.asarray(poses, float).reshape(-1, 4, 4)
        if len(self.times_s) != len(self.poses) or not len(self.times_s):
            raise InputError(f"PoseTrack needs as many times as poses (>= 1), got {len(self.times_s)} and {len(self.poses)}")
        if np.any(np.diff(self.times_s) <= 0):
            raise InputError("pose times must increase strictly")
        # Slerp between successive attitudes: R(t) = R_k exp(s [w_k]x), s = (t - t_k) / (t_k+1 - t_k), with
        # w_k the rotation vector of R_k^T R_k+1 (scipy's log map, once here). Evaluating it per call
        # with Rodrigues' formula gives scipy's Slerp to 1e-12 at about a third of its cost (1.3 ms against
        # 3.6 ms for the 1,800 firing times of a VLP-16 scan, measured on the 2-core host) for the thousands
        # of firing times of a scan.
        self._rotvec = np.zeros((max(len(self.times_s) - 1, 0), 3))
        if len(self.times_s) > 1:
            from scipy.spatial.transform import Rotation

            rot = self.poses[:, :3, :3]
            relative = np.einsum("kji,kjl->kil", rot[:-1], rot[1:])  # R_k^T R_k+1
            self._rotvec = Rotation.from_matrix(relative).as_rotvec()

    def __call__(self, t_s):
        t = np.asarray(t_s, float)
        flat = np.clip(t.reshape(-1), self.times_s[0], self.times_s[-1])
        out = np.zeros((len(flat), 4, 4))
        out[:, 3, 3] = 1.0
        if len(self.times_s) == 1:
            out[:] = self.poses[0]
            return out.reshape(t.shape + (4, 4))
        k = np.clip(np.searchsorted(self.times_s, flat, side="right") - 1, 0, len(self.times_s) - 2)
        s = (flat - self.times_s[k]) / (self.times_s[k + 1] - self.times_s[k])
        w = self._rotvec[k] * s[:, None]
        angle = np.linalg.norm(w, axis=1)
        small = angle < 1e-8
        safe = np.where(small, 1.0, angle)
        a = np.where(small, 1.0 - angle**2 / 6.0, np.sin(angle) / safe)  # sin(x)/x
        b = np.where(small, 0.5 - angle**2 / 24.0, (1.0 - np.cos(angle)) / safe**2)  # (1 - cos x)/x^2
        skew = np.zeros((len(flat), 3, 3))
        skew[:, 0, 1], skew[:, 0, 2], skew[:, 1, 2] = -w[:, 2], w[:, 1], -w[:, 0]
        skew[:, 1, 0], skew[:, 2, 0], skew[:, 2, 1] = w[:, 2], -w[:, 1], w[:, 0]
        step = np.eye(3) + a[:, None, None] * skew + b[:, None, None] * (skew @ skew)
        out[:, :3, :3] = self.poses[k, :3, :3] @ step
        for c in range(3):
            out[:, c, 3] = np.interp(flat, self.times_s, self.poses[:, c, 3])
        return out.reshape(t.shape + (4, 4))


def trajectory_frames(trajectory: Mapping[str, Any], rate_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """Frame times and poses at ``rate_hz`` along a flown trajectory, by interpolation between rows.

    ``trajectory``: columns ``t_s, x_m, y_m, z_m, psi_rad`` and optionally ``phi_rad`` (bank) and
    ``gamma_rad`` (flight-path angle, used as pitch), as :func:`uasim.flightsim.trajectory.read_trajectory_csv`
    returns them. Frames are at ``t_s[0] + k / rate_hz`` up to the last row. Returns ``(times_s (T,),
    poses (T, 4, 4))``.
    """
    rate_hz = check_positive("--rate", rate_hz)
    missing = [c for c in ("t_s", "x_m", "y_m", "z_m", "psi_rad") if c not in trajectory]
    if missing:
        raise InputError(f"trajectory lacks the columns {', '.join(missing)} (needs t_s, x_m, y_m, z_m, psi_rad)")
    t = np.asarray(trajectory["t_s"], float).reshape(-1)
    if len(t) == 0:
        raise InputError("trajectory has no rows")
    cols = {c: np.asarray(trajectory[c], float).reshape(-1) for c in ("x_m", "y_m", "z_m", "psi_rad")}
    for c in ("phi_rad", "gamma_rad"):
        cols[c] = np.asarray(trajectory[c], float).reshape(-1) if c in trajectory else np.zeros(len(t))
    for name, col in [("t_s", t), *cols.items()]:
        if len(col) != len(t) or not np.all(np.isfinite(col)):
            raise InputError(f"trajectory column {name} must hold {len(t)} finite numbers")
    if np.any(np.diff(t) <= 0):
        bad = int(np.flatnonzero(np.diff(t) <= 0)[0]) + 1
        raise InputError(f"trajectory time t_s must increase strictly; row {bad} has t_s = {t[bad]!r}")
    n = int(np.floor((t[-1] - t[0]) * rate_hz + 1e-9)) + 1
    if n > 1_000_000:
        raise InputError(f"--rate {rate_hz} gives {n} frames; at most 1,000,000")
    times = t[0] + np.arange(n) / rate_hz
    psi = np.unwrap(cols["psi_rad"])
    x, y, z = (np.interp(times, t, cols[c]) for c in ("x_m", "y_m", "z_m"))
    poses = world_from_body(
        x, y, z, np.interp(times, t, psi), np.interp(times, t, cols["gamma_rad"]), np.interp(times, t, cols["phi_rad"])
    )
    return times, poses


def load_trajectory_frames(path: str | os.PathLike, rate_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """Read a flight trajectory CSV (flightsim's ``trajectory.csv``) and sample it with :func:`trajectory_frames`."""
    from uasim.flightsim.trajectory import read_trajectory_csv

    return trajectory_frames(read_trajectory_csv(path), rate_hz)


def _check_formats(formats) -> tuple[str, ...]:
    if isinstance(formats, str):
        formats = formats.split(",")
    out = tuple(dict.fromkeys(str(f).strip().lower() for f in formats))
    if not out:
        raise InputError(f"--format needs at least one of: {', '.join(FORMATS)}")
    for f in out:
        check_choice("--format", f, list(FORMATS))
    return out


def _check_sensors(sensors) -> list:
    from uasim.scenes.sensors import load_sensor

    configs = [load_sensor(s) if isinstance(s, (str, os.PathLike)) else s for s in sensors]
    if not configs:
        raise InputError("give at least one --sensor")
    seen: set[str] = set()
    for cfg in configs:
        kind = getattr(cfg, "type", None)
        if kind not in ("lidar", "camera", "depth_camera"):
            raise InputError(f"sensor {getattr(cfg, 'name', cfg)!r} of type {kind!r} cannot be rendered; "
                             "render takes lidar, camera and depth_camera sensors")
        if cfg.name in seen:
            raise InputError(f"two sensors are named {cfg.name!r}; names must differ (they name the output files)")
        seen.add(cfg.name)
        cfg.check_memory()  # a scan or frame that cannot fit is refused before the scene is loaded
    return configs


def with_renderer(sensors: Sequence[Any], renderer: str) -> list[Any]:
    """The configs of ``sensors`` (configs, preset names or files) with every RGB camera's ``renderer``
    set to ``renderer`` (``"uasim"`` or ``"cycles"``), as ``uasim render --renderer`` asks."""
    import dataclasses

    from uasim.scenes.camera import RENDERERS

    check_choice("--renderer", renderer, RENDERERS)
    configs = _check_sensors(sensors)
    if not any(c.type == "camera" for c in configs):
        raise InputError(f"--renderer applies to camera sensors, and none of {', '.join(c.name for c in configs)} "
                         "is one")
    return [dataclasses.replace(c, renderer=renderer) if c.type == "camera" else c for c in configs]


def _frame_counter(advance: Advance, progress: Callable[[int], None] | None) -> Callable[[int], None]:
    """``frame_done(n)`` after ``n`` more frames: the phase's count goes on and ``progress(n)`` is called."""
    done = 0

    def frame_done(n: int) -> None:
        nonlocal done
        done += n
        advance(done)
        if progress is not None:
            progress(n)

    return frame_done


def render(
    scene_path: str | os.PathLike,
    *,
    poses: np.ndarray,
    times_s: Sequence[float] | np.ndarray,
    sensors: Sequence[Any],
    out_dir: str | os.PathLike,
    formats: Sequence[str] | str = ("ply",),
    frame: str = "world",
    seed: int = 0,
    progress: Callable[[int], None] | None = None,
    overwrite: bool = False,
    phase: Phase | None = None,
    on_scan: Callable[[Any, float, Any], None] | None = None,
    on_frame: Callable[[Any, float, Any], None] | None = None,
) -> dict[str, list[Path]]:
    """Render every sensor at ``poses`` (T, 4, 4) world_from_body and ``times_s`` (T,) seconds.

    Every pose must lie within the scene's (x, y) bounds (:func:`uasim.config.check_inside_bounds`).

    ``sensors``: configs (or names / paths for :func:`uasim.scenes.load_sensor`). ``formats``: point-cloud
    formats of LIDAR output ("ply", "kitti", "las"). ``frame``: LIDAR points in "world" or "sensor"
    coordinates. ``progress(n)`` is called with the number of frames just finished. ``phase``
    (:mod:`uasim.progress`) is told "loading the scene" and "rendering <sensor name>" (total: the
    frames). Returns ``{sensor name: [written paths]}`` (a camera's entry is its folder).

    ``out_dir`` is checked before any work and written atomically (:func:`uasim.fileio.atomic_dir`): it
    ends as the complete output of this call, with ``uasim-manifest.json``, or untouched. A folder uasim
    wrote before is replaced whole; any other non-empty folder is refused unless ``overwrite``.

    ``on_scan(config, t_s, cloud)`` and ``on_frame(config, t_s, frame)`` are handed every LIDAR scan
    (the :class:`~uasim.scenes.pointcloud_io.PointCloud` written) and camera frame (the rendered
    :class:`~uasim.scenes.camera.Frame`) as they are made (a recording).
    """
    from uasim.scenes.lidar import Lidar

    poses = np.asarray(poses, float)
    if poses.shape == (4, 4):
        poses = poses[None]
    times_s = np.atleast_1d(np.asarray(times_s, float))
    if poses.ndim != 3 or poses.shape[1:] != (4, 4) or len(poses) == 0:
        raise InputError(f"poses must have shape (T, 4, 4), got {poses.shape}")
    if times_s.shape != (len(poses),):
        raise InputError(f"times_s must have one time per pose ({len(poses)}), got shape {times_s.shape}")
    if not (np.isfinite(poses).all() and np.isfinite(times_s).all()):
        raise InputError("poses and times_s must be finite")
    if np.any(np.diff(times_s) <= 0):
        raise InputError("times_s must increase strictly")
    formats = _check_formats(formats)
    check_choice("--frame", frame, ("world", "sensor"))
    seed = check_seed("--seed", seed)
    configs = _check_sensors(sensors)
    out_dir = check_output_dir(out_dir, overwrite=overwrite)

    from uasim.scenes.loading import load_scene

    phase = phase or no_phase
    phase("loading the scene")
    cycles = [c for c in configs if c.type == "camera" and getattr(c, "renderer", "uasim") == "cycles"]
    if cycles:
        from uasim.scenes.cycles import blender_python

        blender_python()  # no Blender: one clear error before any work
        # Labels aligned with Cycles' pixels: the leafy variant Blender shows, over the whole view.
        scene = load_scene(scene_path, near_detail="leaves", lod_distance_m=max(c.range_max_m for c in cycles))
    else:
        scene = load_scene(scene_path)
    # A sensor far from the scene sees nothing: refuse such poses as flightsim refuses such waypoints.
    check_inside_bounds(poses[:, :3, 3], scene.bounds_m,
                        (lambda i: "pose") if len(poses) == 1 else (lambda i: f"pose at t = {times_s[i]:g} s"))
    children = np.random.SeedSequence(int(seed)).spawn(len(configs))
    single = len(poses) == 1
    track = None if single else PoseTrack(times_s, poses)
    written: dict[str, list[Path]] = {}
    manifest = {"command": "render", "scene": str(scene_path), "sensors": [c.name for c in configs],
                "frames": len(poses), "seed": int(seed)}
    with atomic_dir(out_dir, overwrite=overwrite, manifest=manifest) as tmp:
        for cfg, child in zip(configs, children):
            frame_done = _frame_counter(phase(f"rendering {cfg.name}", len(poses)), progress)
            if cfg.type == "lidar":
                lidar = Lidar(cfg)
                paths: list[Path] = []
                frame_seeds = child.spawn(len(poses))
                for k in range(len(poses)):
                    cloud = lidar.scan(scene, poses[0] if single else track, t0_s=float(times_s[k]),
                                       rng=np.random.default_rng(frame_seeds[k]), frame=frame)
                    if on_scan is not None:
                        on_scan(cfg, float(times_s[k]), cloud)
                    rel = Path(f"{cfg.name}") if single else Path(cfg.name) / f"{k:06d}"
                    for fmt in formats:
                        target = tmp / rel.with_name(rel.name + FORMATS[fmt])
                        target.parent.mkdir(parents=True, exist_ok=True)
                        write_point_cloud(target, cloud, fmt)
                        paths.append(out_dir / target.relative_to(tmp))
                    frame_done(1)
                written[cfg.name] = paths
            else:
                from uasim.scenes.camera_io import write_camera_frames

                sink = None if on_frame is None else (lambda t_s, f, cfg=cfg: on_frame(cfg, t_s, f))
                write_camera_frames(scene, cfg, poses, times_s, tmp / cfg.name, np.random.default_rng(child), frame_done,
                                    on_frame=sink, scene_path=scene_path)
                written[cfg.name] = [out_dir / cfg.name]
    return written
