"""Pinhole cameras (RGB and depth) with OpenCV lens distortion, rendered by ray casting.

Frames (see also :mod:`uasim.frames`): the world is ENU (x east, y north, z up), metres; the body is
FLU (x forward, y left, z up). A camera's *sensor* frame is its mount frame, FLU like the body's and
like the LIDAR's: with a zero mount pose the camera sits at the body origin and looks along body +x,
so a vehicle with yaw 0 sees along world +x. Images are formed in the *optical* frame of OpenCV
(x right, y down, z forward): ``sensor_from_optical`` below turns one into the other.

Pixel convention (OpenCV's): pixel ``(u, v)`` (column, row) has its centre at integer coordinates, the
top-left pixel's centre is ``(0, 0)``, and a point that ``cv2.projectPoints`` maps to ``(u, v)`` lies on
the ray this module casts through pixel ``(u, v)``. So the default principal point is the image
centre ``cx = (width_px - 1) / 2``, ``cy = (height_px - 1) / 2``, and ``hfov_deg`` spans the full image
width from the left edge of column 0 to the right edge of the last column:
``fx = (width_px / 2) / tan(hfov_deg / 2)`` (undistorted pinhole; with distortion the true field of
view differs). Rays are found by inverting the distortion with ``cv2.undistortPoints`` iterated to
convergence, and checked by re-projecting them (the config is rejected if the model does not invert
over the image).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from uasim.scenes.sensors import check_sensor_name
from uasim.config import check_choice, check_finite, check_positive, check_range
from uasim.errors import InputError
from uasim.frames import rotation_from_ypr
from uasim.memory import check_fits

__all__ = [
    "CAMERA_TYPES",
    "SENSOR_FROM_OPTICAL",
    "CameraConfig",
    "Frame",
    "optical_rays",
    "render_frame",
]

CAMERA_TYPES = ("camera", "depth_camera")
SHADING_MODES = ("full", "flat")
RENDERERS = ("uasim", "cycles")

#: Rotation from the OpenCV optical frame (x right, y down, z forward) to the FLU sensor frame.
SENSOR_FROM_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])

_MAX_SIDE_PX = 16384
# Memory of one frame, for CameraConfig.check_memory, bytes per pixel. Measured as the peak RSS growth
# of one render_frame in a fresh process (1e6 and 4e6 pixels, 95 % of them on a surface, in a forest):
# 155-177 B/pixel for an RGB camera in full shading (rays, Open3D's answer, labels, shadow rays,
# shading, the cached ray tables), 140 for a depth camera. The RGB figure, rounded up, serves both.
_FRAME_BYTES_PER_PIXEL = 180.0
# Largest re-projection error (pixels) accepted when inverting the lens distortion at a pixel centre.
_MAX_REPROJECTION_PX = 1e-6


def _opt_float(name: str, value):
    return None if value is None else check_finite(name, value)


@dataclass(frozen=True)
class CameraConfig:
    """A pinhole camera; every field can be set in a sensor TOML file by this name.

    type: ``"camera"`` (RGB, depth and labels) or ``"depth_camera"`` (depth and labels, no RGB).
    width_px, height_px: image size in pixels.
    hfov_deg: horizontal field of view of the undistorted pinhole, degrees (used when ``fx`` is not
        given; 90 when neither is).
    fx, fy, cx, cy: intrinsics in pixels (OpenCV convention, pixel centres at integers). ``fy``
        defaults to ``fx``; ``cx, cy`` to the image centre ``((w - 1) / 2, (h - 1) / 2)``.
    k1, k2, p1, p2, k3: OpenCV radial-tangential distortion, as ``cv2.projectPoints`` applies it.
    mount_xyz_m, mount_rpy_deg: mount pose on the vehicle (body FLU): position in metres; roll, pitch,
        yaw in degrees with :mod:`uasim.frames`' sign conventions (pitch > 0 looks up, yaw > 0 looks
        left), applied as ``Rz(yaw) Ry(-pitch) Rx(-roll)`` like a vehicle attitude. A nadir camera has
        ``mount_rpy_deg = [0, -90, 0]``.
    rate_hz: frame rate, Hz. mass_kg, power_w: for the vehicle's mass and power budget.
    range_min_m, range_max_m: valid planar depth (z along the optical axis), metres. Surfaces beyond
        ``range_max_m`` are not seen at all (the sky shows there); nearer than ``range_min_m`` they are
        seen and labelled but carry no depth (as a stereo depth camera reports none).
    depth_noise_subpixel, stereo_baseline_m: stereo depth error model of Intel's RealSense D400
        datasheet, RMS depth error = z^2 * subpixel / (fx * baseline): Gaussian noise with standard
        deviation ``a * z^2``, ``a = depth_noise_subpixel / (fx * stereo_baseline_m)`` [1/m], added to
        the planar depth. ``depth_noise_subpixel = 0`` (the default) turns the noise off.
    depth_png_scale_m: metres per count of the 16-bit depth PNGs (0 < scale <= 1; default 0.001, i.e.
        millimetres). A PNG holds depths up to 65535 counts (65.535 m at the default); a depth beyond
        that is written as 0, like no depth (the ``.npy`` depth keeps every depth). Use 0.01 for
        depths up to 655.35 m in centimetres.
    label_previews: also write 8-bit RGB views of the semantic and instance PNGs (``semantic_preview/``,
        ``instance_preview/``), which look black in an image viewer (default true; false saves the time
        of two more PNGs per frame).
    sun_azimuth_deg, sun_elevation_deg: direction toward the sun; azimuth counter-clockwise from +x
        (east) like every yaw in uasim and forestgen's ``/World/Sun``, elevation above the horizon.
        Defaults 210 and 40 (sun behind-right of a camera looking east, afternoon-like shadows).
    time_of_day_h: local apparent solar time in hours [0, 24); when given, the sun is placed by the
        solar position formula from ``latitude_deg`` and ``day_of_year`` (then the two sun angles must
        not be given).
    haze_visibility_m: meteorological visibility for the distance haze (Koschmieder extinction
        3.912 / visibility); 0 turns haze off.
    exposure_ev: exposure compensation in stops (x 2^ev on linear radiance before tone mapping).
    shading_mode: ``"full"`` (textures, sun, shadows, sky, haze) or ``"flat"`` (plain material albedo,
        no lighting: the "before" image).
    sun_disk: draw the sun's disk in the sky.
    renderer: ``"uasim"`` (this module's shading) or ``"cycles"`` (the RGB from Blender's Cycles through
        :mod:`uasim.scenes.cycles`, needs Blender's module; depth, normals and labels stay uasim's, from
        the scene's leafy ``lod`` variant so they line up); cycles_samples: samples per pixel (1..4096);
        cycles_denoise: Blender's denoiser.
    """

    type: Literal["camera", "depth_camera"] = "camera"
    name: str = "camera"
    width_px: int = 640
    height_px: int = 480
    hfov_deg: float | None = None
    fx: float | None = None
    fy: float | None = None
    cx: float | None = None
    cy: float | None = None
    k1: float = 0.0
    k2: float = 0.0
    p1: float = 0.0
    p2: float = 0.0
    k3: float = 0.0
    mount_xyz_m: tuple[float, ...] = (0.0, 0.0, 0.0)
    mount_rpy_deg: tuple[float, ...] = (0.0, 0.0, 0.0)
    rate_hz: float = 30.0
    mass_kg: float = 0.1
    power_w: float = 1.0
    range_min_m: float = 0.0
    range_max_m: float = 1000.0
    depth_noise_subpixel: float = 0.0
    stereo_baseline_m: float = 0.05
    depth_png_scale_m: float = 0.001
    label_previews: bool = True
    sun_azimuth_deg: float | None = None
    sun_elevation_deg: float | None = None
    time_of_day_h: float | None = None
    latitude_deg: float = 45.0
    day_of_year: int = 172
    haze_visibility_m: float = 4000.0
    exposure_ev: float = 0.0
    shading_mode: Literal["full", "flat"] = "full"
    sun_disk: bool = True
    renderer: Literal["uasim", "cycles"] = "uasim"
    cycles_samples: int = 16
    cycles_denoise: bool = False

    def __post_init__(self) -> None:
        set_ = functools.partial(object.__setattr__, self)
        check_choice("type", self.type, CAMERA_TYPES)
        check_choice("renderer", self.renderer, RENDERERS)
        samples = self.cycles_samples
        if isinstance(samples, bool) or not isinstance(samples, (int, np.integer)) or not 1 <= samples <= 4096:
            raise InputError(f"cycles_samples must be an integer in 1..4096, got {samples!r}")
        check_choice("shading_mode", self.shading_mode, SHADING_MODES)
        check_sensor_name(self.name)
        for field in ("width_px", "height_px"):
            value = getattr(self, field)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not 1 <= value <= _MAX_SIDE_PX:
                raise InputError(f"{field} must be an integer in 1..{_MAX_SIDE_PX}, got {value!r}")
            set_(field, int(value))
        if self.hfov_deg is not None:
            set_("hfov_deg", check_range("hfov_deg", self.hfov_deg, 0.0, 180.0, lo_open=True, hi_open=True))
        for field in ("fx", "fy"):
            if getattr(self, field) is not None:
                set_(field, check_positive(field, getattr(self, field)))
        if self.fy is not None and self.fx is None:
            raise InputError(f"fy is given ({self.fy!r}) but fx is not; give fx too, or hfov_deg alone")
        for field in ("cx", "cy"):
            set_(field, _opt_float(field, getattr(self, field)))
        for field in ("k1", "k2", "p1", "p2", "k3"):
            set_(field, check_finite(field, getattr(self, field)))
        for field in ("mount_xyz_m", "mount_rpy_deg"):
            value = getattr(self, field)
            try:
                items = tuple(value)
            except TypeError:
                raise InputError(f"{field} must be 3 numbers, got {value!r}") from None
            if len(items) != 3:
                raise InputError(f"{field} must be 3 numbers, got {value!r}")
            set_(field, tuple(check_finite(f"{field}[{i}]", v) for i, v in enumerate(items)))
        set_("rate_hz", check_positive("rate_hz", self.rate_hz))
        set_("mass_kg", check_positive("mass_kg", self.mass_kg, allow_zero=True))
        set_("power_w", check_positive("power_w", self.power_w, allow_zero=True))
        set_("range_min_m", check_positive("range_min_m", self.range_min_m, allow_zero=True))
        set_("range_max_m", check_positive("range_max_m", self.range_max_m))
        if self.range_max_m <= self.range_min_m:
            raise InputError(
                f"range_max_m must be > range_min_m ({self.range_min_m!r}), got {self.range_max_m!r}"
            )
        set_("depth_noise_subpixel", check_positive("depth_noise_subpixel", self.depth_noise_subpixel, allow_zero=True))
        set_("stereo_baseline_m", check_positive("stereo_baseline_m", self.stereo_baseline_m))
        set_("depth_png_scale_m", check_range("depth_png_scale_m", self.depth_png_scale_m, 0.0, 1.0, lo_open=True))
        if self.time_of_day_h is not None:
            given = [f for f in ("sun_azimuth_deg", "sun_elevation_deg") if getattr(self, f) is not None]
            if given:
                raise InputError(
                    f"time_of_day_h ({self.time_of_day_h!r}) and {given[0]} ({getattr(self, given[0])!r}) "
                    "both place the sun; give time_of_day_h or sun_azimuth_deg/sun_elevation_deg, not both"
                )
            set_("time_of_day_h", check_range("time_of_day_h", self.time_of_day_h, 0.0, 24.0, hi_open=True))
        if self.sun_azimuth_deg is not None:
            set_("sun_azimuth_deg", check_range("sun_azimuth_deg", self.sun_azimuth_deg, -360.0, 360.0))
        if self.sun_elevation_deg is not None:
            set_("sun_elevation_deg", check_range("sun_elevation_deg", self.sun_elevation_deg, -90.0, 90.0))
        set_("latitude_deg", check_range("latitude_deg", self.latitude_deg, -90.0, 90.0))
        doy = self.day_of_year
        if isinstance(doy, bool) or not isinstance(doy, (int, np.integer)) or not 1 <= doy <= 366:
            raise InputError(f"day_of_year must be an integer in 1..366, got {doy!r}")
        set_("day_of_year", int(doy))
        set_("haze_visibility_m", check_positive("haze_visibility_m", self.haze_visibility_m, allow_zero=True))
        set_("exposure_ev", check_range("exposure_ev", self.exposure_ev, -20.0, 20.0))
        for field in ("sun_disk", "label_previews", "cycles_denoise"):
            if not isinstance(getattr(self, field), bool):
                raise InputError(f"{field} must be true or false, got {getattr(self, field)!r}")
        if self.has_distortion:
            self.check_memory()  # inverting the distortion takes per-pixel arrays like a frame's
            optical_rays(self)  # raises InputError if the distortion cannot be inverted over the image

    def check_memory(self) -> float:
        """Bytes one frame needs (an estimate); InputError if that is more than this machine has available."""
        return check_fits(f"camera {self.name!r} ({self.width_px}x{self.height_px} px): a frame",
                          self.width_px * self.height_px, "pixels", _FRAME_BYTES_PER_PIXEL,
                          "lower width_px and height_px")

    def summary(self) -> dict:
        """Key parameters for listings (``uasim sensors list``)."""
        hfov = 2.0 * math.degrees(math.atan((self.width_px / 2.0) / self.fx_px))
        vfov = 2.0 * math.degrees(math.atan((self.height_px / 2.0) / self.fy_px))
        out = {
            "resolution_px": [self.width_px, self.height_px],
            "fov_deg": [round(hfov, 3), round(vfov, 3)],
            "range_m": [self.range_min_m, self.range_max_m],
        }
        if self.has_distortion:
            out["distortion"] = [self.k1, self.k2, self.p1, self.p2, self.k3]
        if self.depth_noise_subpixel > 0:
            out["depth_noise_a_per_m"] = self.depth_noise_a_per_m
        return out

    # ---- intrinsics -------------------------------------------------------------------------------
    @property
    def fx_px(self) -> float:
        """Horizontal focal length, pixels: ``fx`` if given, else from ``hfov_deg`` (default 90)."""
        if self.fx is not None:
            return self.fx
        hfov = 90.0 if self.hfov_deg is None else self.hfov_deg
        return (self.width_px / 2.0) / math.tan(math.radians(hfov) / 2.0)

    @property
    def fy_px(self) -> float:
        """Vertical focal length, pixels (``fy``, else equal to ``fx_px``: square pixels)."""
        return self.fx_px if self.fy is None else self.fy

    @property
    def cx_px(self) -> float:
        """Principal point column, pixels (OpenCV convention: pixel centres at integers)."""
        return (self.width_px - 1) / 2.0 if self.cx is None else self.cx

    @property
    def cy_px(self) -> float:
        """Principal point row, pixels."""
        return (self.height_px - 1) / 2.0 if self.cy is None else self.cy

    @property
    def camera_matrix(self) -> np.ndarray:
        """The 3x3 OpenCV camera matrix K (pixels)."""
        return np.array([[self.fx_px, 0.0, self.cx_px], [0.0, self.fy_px, self.cy_px], [0.0, 0.0, 1.0]])

    @property
    def distortion(self) -> np.ndarray:
        """OpenCV distortion vector ``(k1, k2, p1, p2, k3)``."""
        return np.array([self.k1, self.k2, self.p1, self.p2, self.k3])

    @property
    def has_distortion(self) -> bool:
        return any(v != 0.0 for v in (self.k1, self.k2, self.p1, self.p2, self.k3))

    @property
    def depth_noise_a_per_m(self) -> float:
        """Coefficient ``a`` of the depth noise standard deviation ``a * z^2`` (1/m); 0 when off."""
        return self.depth_noise_subpixel / (self.fx_px * self.stereo_baseline_m)

    # ---- mount ------------------------------------------------------------------------------------
    def body_from_sensor(self) -> np.ndarray:
        """(4, 4) transform of the FLU mount (sensor) frame into the body frame."""
        roll, pitch, yaw = (math.radians(a) for a in self.mount_rpy_deg)
        out = np.eye(4)
        out[:3, :3] = rotation_from_ypr(yaw, pitch, roll)
        out[:3, 3] = self.mount_xyz_m
        return out

    def body_from_camera(self) -> np.ndarray:
        """(4, 4) transform of the OpenCV optical frame (x right, y down, z forward) into the body frame."""
        out = self.body_from_sensor()
        out[:3, :3] = out[:3, :3] @ SENSOR_FROM_OPTICAL
        return out

    def world_from_camera(self, world_from_body: np.ndarray) -> np.ndarray:
        """(4, 4) optical-frame-to-world transform for a vehicle pose ``world_from_body``."""
        return _check_pose(world_from_body) @ self.body_from_camera()

    def sun_direction_w(self) -> np.ndarray:
        """Unit ENU vector toward the sun (from the two angles or from the time of day)."""
        from uasim.scenes.shading import solar_direction_w, sun_direction_w

        if self.time_of_day_h is not None:
            return solar_direction_w(self.time_of_day_h, self.latitude_deg, self.day_of_year)
        az = 210.0 if self.sun_azimuth_deg is None else self.sun_azimuth_deg
        el = 40.0 if self.sun_elevation_deg is None else self.sun_elevation_deg
        return sun_direction_w(az, el)


def _check_pose(world_from_body) -> np.ndarray:
    pose = np.asarray(world_from_body, dtype=float)
    if pose.shape != (4, 4):
        raise InputError(f"world_from_body must be a (4, 4) matrix, got shape {pose.shape}")
    if not np.all(np.isfinite(pose)):
        raise InputError("world_from_body must be finite, got NaN or inf entries")
    return pose


@functools.lru_cache(maxsize=16)
def _optical_rays_cached(width, height, fx, fy, cx, cy, dist) -> np.ndarray:
    import cv2

    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    pix = np.stack([u.ravel(), v.ravel()], axis=-1)
    K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    if any(dist):
        criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-13)
        xy = cv2.undistortPoints(
            pix.reshape(-1, 1, 2), K, np.asarray(dist), R=np.eye(3), P=np.eye(3), criteria=criteria
        ).reshape(-1, 2)
        back, _ = cv2.projectPoints(
            np.concatenate([xy, np.ones((len(xy), 1))], axis=1), np.zeros(3), np.zeros(3), K, np.asarray(dist)
        )
        err = float(np.abs(back.reshape(-1, 2) - pix).max()) if len(pix) else 0.0
        if not np.isfinite(err) or err > _MAX_REPROJECTION_PX:
            raise InputError(
                f"distortion (k1, k2, p1, p2, k3) = {tuple(dist)} cannot be inverted over the "
                f"{width}x{height} image (re-projection error {err:.3g} px); use smaller coefficients"
            )
    else:
        xy = np.stack([(pix[:, 0] - cx) / fx, (pix[:, 1] - cy) / fy], axis=-1)
    rays = np.concatenate([xy, np.ones((len(xy), 1))], axis=1)
    rays /= np.sqrt(np.einsum("ij,ij->i", rays, rays))[:, None]
    rays.setflags(write=False)
    return rays


def optical_rays(config: CameraConfig) -> np.ndarray:
    """Unit ray directions (H*W, 3) float64 in the optical frame, row-major over pixels (row v, column u).

    Cached per intrinsics and distortion. Raises :class:`InputError` if the distortion model does not
    invert over the image (re-projection error above 1e-6 px).
    """
    return _optical_rays_cached(
        config.width_px, config.height_px, config.fx_px, config.fy_px, config.cx_px, config.cy_px,
        (config.k1, config.k2, config.p1, config.p2, config.k3),
    )


@functools.lru_cache(maxsize=16)
def _ray_tables(config: CameraConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(optical rays (N, 3) float32, cos to the axis (N,) float32, per-ray cast range (checked
    float64 (N,), :class:`uasim.scenes.raycast.CheckedLengths`)).

    The rays in float32, as they are cast (Open3D takes float32): half the memory a frame reads to
    rotate them into the world (:func:`uasim.scenes.raycast.unit_rays` still sums in float64)."""
    from uasim.scenes.raycast import CheckedLengths  # not at import: it loads Open3D

    rays = optical_rays(config)
    cos_axis = np.ascontiguousarray(rays[:, 2])
    reach = CheckedLengths(config.range_max_m / cos_axis)
    cos32 = cos_axis.astype(np.float32)
    rays32 = rays.astype(np.float32)
    for arr in (rays32, cos32):
        arr.setflags(write=False)
    return rays32, cos32, reach


@dataclass(frozen=True)
class Frame:
    """One rendered camera frame; arrays are (H, W[, ...]), row 0 at the top of the image.

    depth_z_m: float32 planar depth (distance along the optical axis), metres; 0 where ``valid`` is
        False (no surface within range, or nearer than range_min_m). Noisy if the config says so.
    range_m: float32 distance from the camera centre along the pixel's ray, metres; 0 where not valid.
    valid: bool, the pixel has a depth.
    hit: bool, the pixel sees a surface (within range_max_m); False = sky.
    normal_w: float32 (H, W, 3) unit surface normal in the world frame, turned to face the camera;
        0 where no hit. :meth:`normal_camera` gives it in the optical frame.
    class_id: int32 index into ``class_names``; -1 where no hit.
    instance_id: int64 instance (for a forest: the tree id); -1 where no hit.
    rgb: uint8 (H, W, 3) sRGB image, or None for a depth_camera.
    world_from_camera: (4, 4) optical frame (x right, y down, z forward) to world.
    class_names: the scene's semantic class names.
    """

    depth_z_m: np.ndarray
    range_m: np.ndarray
    valid: np.ndarray
    hit: np.ndarray
    normal_w: np.ndarray
    class_id: np.ndarray
    instance_id: np.ndarray
    rgb: np.ndarray | None
    world_from_camera: np.ndarray
    class_names: tuple[str, ...]

    def normal_camera(self) -> np.ndarray:
        """float32 (H, W, 3) normals in the optical frame (x right, y down, z forward); 0 where no hit."""
        rot = self.world_from_camera[:3, :3].astype(np.float32)
        flat = self.normal_w.reshape(-1, 3)
        out = np.empty(flat.shape, np.float32)
        for s in range(0, len(flat), 4096):  # row-vector form of R_camera_from_world @ n, in blocks that
            np.dot(flat[s:s + 4096], rot, out=out[s:s + 4096])  # keep OpenBLAS on this thread
        return out.reshape(self.normal_w.shape)


def primary_rays(scene, config: CameraConfig, world_from_camera: np.ndarray) -> np.ndarray:
    """The float32 (H*W, 6) rays a frame casts, in the scene's raw frame (world minus raw_offset_m).

    The camera origin and the rotated unit pixel rays, built in float64 and rounded once, for
    :meth:`Scene.cast_unit_rays` with ``raw_frame=True``. A pose whose rotation is not orthonormal
    goes through :meth:`Scene.raw_rays`, which normalises the directions.
    """
    from uasim.scenes.raycast import is_rotation, rotate_rows, unit_rays  # not at import: it loads Open3D

    rot, origin_w = world_from_camera[:3, :3], world_from_camera[:3, 3]
    rays_c, _, _ = _ray_tables(config)
    if is_rotation(rot):  # the bytes of scenes.raycast.rays_from_pose, by a numba kernel
        return unit_rays(rays_c, rot, origin_w - scene.raw_offset_m)
    return scene.raw_rays(origin_w, rotate_rows(rays_c, rot))


def _labels_and_depth(hits, cos_axis: np.ndarray, range_min_m: float, shadow=None):
    """Planar depth, ray range and valid mask of a frame, and its label fields, in one pass over the pixels.

    Fills the fields :class:`~uasim.scenes.raycast.Hits` would compute from Open3D's answer when first read
    (``t_m``, ``hit``, ``normal_w``, ``instance_id``, ``class_id``), with the same values, so the frame
    and the shading read them without more passes (the shading takes materials and UVs through the
    triangle ids itself). None where ``hits`` does not come straight from a cast to a per-pixel
    range (then the caller computes the depth itself).

    ``shadow``: ``(scene, lighting, origin_w)`` of an RGB frame in full shading; the same pass then
    builds its shadow segments, which :func:`uasim.scenes.shading.render_rgb` takes from ``hits``.
    """
    from uasim.scenes.raycast import _LAZY, _RawCast

    raw = getattr(hits, "_raw", None)
    computed = [k for k in ("t_m", "hit", "normal_w", "instance_id", "class_id")
                if hits.__dict__.get(k, _LAZY) is not _LAZY]
    if not isinstance(raw, _RawCast) or np.ndim(raw.range_max) != 1 or computed:
        return None
    n = len(raw.t)
    tables = raw.tables
    normal = np.empty((n, 3), np.float32)
    instance = np.empty(n, tables.instance.dtype)
    class_id = np.empty(n, tables.class_id.dtype)
    z = np.empty(n, np.float32)
    range_m = np.empty(n, np.float32)
    valid = np.empty(n, np.bool_)
    hit = np.empty(n, np.bool_)
    t_m = np.empty(n, np.float32)
    from uasim.scenes import shading

    params = shading._segment_params(shadow[0], shadow[1]) if shadow is not None else None
    lanes = shading._segment_lanes()
    seg_count = np.zeros(lanes, np.int64)
    seg_lo, seg_hi = np.empty((lanes, 3), np.float32), np.empty((lanes, 3), np.float32)
    if params is not None:
        n_chunks = (n + shading._SEGMENT_CHUNK - 1) // shading._SEGMENT_CHUNK
        lane_rows = (n_chunks + lanes - 1) // lanes * shading._SEGMENT_CHUNK  # a lane's pixels, at most
        rows = lanes * lane_rows
        seg, seg_reach, seg_pixel = np.empty((rows, 6), np.float32), np.empty(rows, np.float32), np.empty(rows, np.int32)
        origin, seg_inputs = np.asarray(shadow[2], np.float64), params
    else:  # no shadow rays: empty outputs the kernel does not touch
        lane_rows = 0
        seg, seg_reach, seg_pixel = np.empty((0, 6), np.float32), np.empty(0, np.float32), np.empty(0, np.int32)
        origin = np.zeros(3)
        seg_inputs = (np.zeros(3, np.float32), np.zeros(3, np.float32), np.float32(0), np.float32(0), np.float32(0),
                      np.float32(0))
    shading._k_labels(
        np.ascontiguousarray(raw.t, np.float32), np.ascontiguousarray(raw.range_max, np.float64), raw.rays,
        np.ascontiguousarray(raw.normals, np.float32), np.ascontiguousarray(raw.primitive_ids, np.uint32),
        np.uint32(tables.triangle_count), tables.instance, tables.class_id, cos_axis,
        np.float32(range_min_m), hit, t_m, normal, instance, class_id, z, range_m, valid,
        params is not None, origin, *seg_inputs, lane_rows, seg, seg_reach, seg_pixel, seg_count, seg_lo, seg_hi)
    raw.hit = hit
    hits.__dict__.update(t_m=t_m, hit=hit, normal_w=normal, instance_id=instance, class_id=class_id)
    if params is not None:  # each lane's segments, contiguous, and the corners of all their starts
        used = np.flatnonzero(seg_count)
        parts = [(seg[w * lane_rows:w * lane_rows + seg_count[w]], seg_reach[w * lane_rows:w * lane_rows + seg_count[w]],
                  seg_pixel[w * lane_rows:w * lane_rows + seg_count[w]]) for w in used]
        box = np.zeros((2, 3))
        if len(used):
            box = np.stack([seg_lo[used].min(axis=0), seg_hi[used].max(axis=0)]).astype(np.float64)
        hits.__dict__["_sun_segments"] = (shading._params_key(params), parts, box)
    return z, range_m, valid


def render_frame(scene, config: CameraConfig, world_from_body: np.ndarray, rng: np.random.Generator) -> Frame:
    """Render one frame of ``config`` on the vehicle at ``world_from_body`` (4, 4) in ``scene``.

    One cast for the primary rays (all pixels) and, for an RGB camera in full shading, one occlusion
    cast of shadow rays toward the sun from the hit pixels that face it, both on the same geometry
    (:meth:`Scene.pin_geometry`). ``rng`` draws the depth noise (if enabled); everything else is
    deterministic.
    """
    from uasim.scenes import shading

    if not isinstance(config, CameraConfig):
        raise InputError(f"config must be a CameraConfig, got {type(config).__name__}")
    config.check_memory()
    world_from_camera = config.world_from_camera(world_from_body)
    h, w = config.height_px, config.width_px
    _, cos_axis, reach_m = _ray_tables(config)
    origin_w = world_from_camera[:3, 3]
    rays = primary_rays(scene, config, world_from_camera)
    with scene.pin_geometry():  # shadow rays test the geometry the primary rays hit, no rebuild between
        # Surfaces beyond range_max_m in planar depth are not seen: each ray reaches z = range_max_m.
        hits = scene.cast_unit_rays(rays, range_max_m=reach_m, origins_w=origin_w, raw_frame=True)
        a = config.depth_noise_a_per_m
        lighting = shading.lighting_from_config(config) if config.type == "camera" else None
        shadow = (scene, lighting, origin_w) if lighting is not None and lighting.mode == "full" else None
        fused = _labels_and_depth(hits, cos_axis, config.range_min_m, shadow) if a == 0.0 else None
        t_m = hits.t_m  # float32, inf where nothing is hit
        hit = np.asarray(hits.hit, dtype=bool)
        if fused is not None:
            z, range_m, valid = fused
        else:
            z = t_m * cos_axis
            valid = hit & (z >= np.float32(config.range_min_m)) if config.range_min_m > 0 else hit
            if a > 0.0:
                zv = z[valid].astype(np.float64)
                zv += rng.standard_normal(zv.shape) * (a * zv * zv)
                z[valid] = np.maximum(zv, 0.0)
                range_m = np.where(valid, z / cos_axis, np.float32(0.0))
            else:
                range_m = np.where(valid, t_m, np.float32(0.0))
            z = np.where(valid, z, np.float32(0.0))
        # The frame's label images; the shading reuses them at the hit pixels.
        normal_w = hits.normal_w.reshape(h, w, 3)
        class_id = hits.class_id.reshape(h, w)
        instance_id = hits.instance_id.reshape(h, w)

        rgb = None
        if config.type == "camera":
            rgb = shading.render_rgb(scene, hits, hit, rays[:, 3:], t_m, lighting, origin_w=origin_w)
            rgb = rgb.reshape(h, w, 3)

    return Frame(
        depth_z_m=z.astype(np.float32, copy=False).reshape(h, w),
        range_m=range_m.astype(np.float32, copy=False).reshape(h, w),
        valid=valid.reshape(h, w),
        hit=hit.reshape(h, w),
        normal_w=normal_w,
        class_id=class_id,
        instance_id=instance_id,
        rgb=rgb,
        world_from_camera=world_from_camera,
        class_names=tuple(scene.class_names),
    )
