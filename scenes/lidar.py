"""LIDAR simulation on top of :meth:`uasim.scenes.Scene.cast`: scan patterns, realism, labelled point clouds.

Frames. The LIDAR frame is FLU like the body (x forward, y left, z up). A beam at azimuth ``az``
(counter-clockwise from +x, toward +y) and elevation ``el`` (up +) has the direction
``(cos el cos az, cos el sin az, sin el)``. The mount pose gives ``body_from_sensor``: translation
``mount_xyz_m`` and rotation ``Rz(yaw) Ry(-pitch) Rx(-roll)`` from ``mount_rpy_deg = (roll, pitch,
yaw)`` in the :mod:`uasim.frames` conventions (pitch > 0 tilts the sensor's x axis up, so a
downward-looking sensor has pitch -90).

Scan patterns (:meth:`Lidar.pattern`).
- ``spinning``: every ``horizontal_resolution_deg`` of azimuth all channels fire at once. A 360-degree
  FOV has ``floor(360 / res)`` azimuths ``0, res, 2 res, ...``; a smaller FOV ``floor(fov / res) + 1``
  azimuths from ``-fov/2`` to ``+fov/2`` (the Hokuyo convention: 270 deg at 0.25 deg = 1081 steps).
  The head turns once per ``1 / rate_hz``, so the beam at azimuth offset ``a`` fires at
  ``a / (360 rate_hz)`` after the scan start.
- ``rosette``: a Risley-prism pair (Livox style) in the first-order (paraxial) model of Marshall,
  "Risley prism scan patterns", Proc. SPIE 3787 (1999): the deflection is the sum of two equal
  rotating vectors, ``(FOV / 4) [exp(i 2 pi f1 t) + exp(i 2 pi f2 t)]``, filling a cone of full angle
  ``horizontal_fov_deg`` about +x. Points fire at ``points_per_s``; the pattern depends on absolute
  time, so consecutive scans continue the curve and coverage accumulates (non-repetitive for
  incommensurate frequencies).

Realism, each off-able (noise 0, dropout 0, divergence 0, min intensity 0 -> one exact ray per beam):
- Beam divergence: ``beam_divergence_mrad`` is the full angle at 1/e^2 of a Gaussian beam; the
  footprint is sampled by ``subrays`` rays on concentric rings (1, 7, 19, 37, 61 = 1 + 3k(k+1)) out
  to the 1/e^2 half angle, each carrying the pulse energy of its ring cell (Gaussian profile x cell
  area, normalised to 1).
- Echoes from the waveform, as full-waveform simulators and real receivers form them (HELIOS++:
  Winiwarter et al., Remote Sens. Environ. 269, 112772, 2022). Each sub-ray that hits adds a
  Gaussian pulse into the pulse's range waveform, centred at its range and weighted by its received
  energy; the pulse's FWHM in range is ``c * pulse_length_ns / 2`` (two-way), its standard deviation
  that over 2 sqrt(2 ln 2). The echoes are the waveform's peaks, more than one FWHM (the resolvable
  distance, :attr:`LidarConfig.resolvable_m`) apart; the first minimum between two peaks is their
  border, and each sub-ray belongs to the echo its range falls in. An echo's range is the
  energy-weighted mean of its sub-rays' ranges (the centroid of its part of the waveform), its
  intensity their summed energy (the waveform's integral over it), its labels those of its
  strongest sub-ray. A surface seen at grazing incidence smears its sub-rays over a range of up to
  metres: its waveform stays one broad peak, so it gives one echo, not several. Outside the span of
  its sub-rays' ranges a waveform only falls, so sub-rays within two standard deviations (less than
  the resolvable distance) always make one echo; such pulses (most) skip the waveform.
- ``pulse_length_ns`` comes from the data sheet where it gives one; where it does not, the preset
  says so and uses 5 ns (the default; HELIOS++ gives its RIEGL VZ-400 model 5 ns).
- Intensity of an echo = sum over its sub-rays of ``energy * reflectance * |cos incidence| *
  min(1, (intensity_reference_range_m / r) ** 2)``, the incidence being that of the beam axis on the
  triangle a sub-ray hit (within the footprint the directions differ by at most half the divergence,
  which changes |cos| by under 2e-3 for 3 mrad, so the axis stands for all): a Lambertian target
  (the LIDAR equation for an extended target, received power ~ rho cos(theta) / r^2; Jelalian,
  "Laser Radar Systems", 1992), normalised so a white (rho = 1) surface at normal incidence within
  the reference range returns 1.
- Loss of weak returns: echoes with intensity below ``min_return_intensity`` are not detected. The
  presets give the data sheet's "range R at reflectivity rho" pairs (``rated_range_m``,
  ``rated_reflectance``) with their source, and the threshold follows from the first:
  ``rho (r_ref / R) ** 2`` (:func:`detection_threshold`), so a target of that reflectance at normal
  incidence is detected up to R and not beyond. Further pairs test the model: for the Ouster OS1
  (120 m at 80 %, 40 m at 10 %) they give thresholds 0.0056 and 0.0063, 12 % apart.
- Returns: ``first``, ``last``, ``strongest`` or ``all`` (up to ``max_returns``, nearest first).
  ``return_number`` and ``num_returns`` describe the points the output holds: a point's rank
  (1 = nearest) among the kept points of its pulse, and their count. In ``all`` mode (below
  ``max_returns``) that is every detected echo; ``first``, ``last`` and ``strongest`` keep one point,
  numbered 1 of 1.
- Dropout: each pulse is lost with probability ``dropout_rate``.
- Range noise: Gaussian, ``noise_stddev_m``, along the beam (a negative range is clipped to 0).
- Motion distortion: every point keeps its firing time; with a pose function of time the pose is
  evaluated at each firing time, and the point is where the sensor at that time saw it.

The reported point lies on the nominal (central) beam direction at the measured range, as a real
sensor reports it; with divergence off it is the exact hit point.

Speed. A scan at a fixed pose builds its float32 rays and turns Open3D's answer into echoes, labels
and intensities in numba kernels (``uasim.scenes.raycast.unit_rays``, ``_returns_kernel``, compiled once and
cached on disk), which reproduce the numpy reference path (``Lidar._returns_numpy``, used where no
Open3D answer is at hand) bit for bit; sub-rays at equal range keep their sub-ray order (a stable
sort) in both. :class:`LidarRangeSensor` without realism skips echo processing altogether.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property
from typing import Any, Literal

from uasim._numba import NUMBA_CACHE, numba
import numpy as np

from uasim.scenes.pointcloud_io import PointCloud
from uasim.scenes.sensors import check_sensor_name
from uasim.config import check_choice, check_finite, check_positive, check_range
from uasim.errors import InputError
from uasim.frames import rotation_from_ypr
from uasim.memory import check_fits

__all__ = ["Lidar", "LidarConfig", "LidarRangeSensor", "PoseLike", "detection_threshold", "subray_offsets"]

PoseLike = np.ndarray | Callable[[Any], np.ndarray]
_SUBRAY_COUNTS = tuple(1 + 3 * k * (k + 1) for k in range(11))  # 1, 7, 19, ..., 331
_C_M_PER_NS = 0.299792458  # speed of light, m/ns
_FWHM_PER_SIGMA = 2.0 * math.sqrt(2.0 * math.log(2.0))
# Memory of one scan, for LidarConfig.check_memory: bytes per ray cast plus bytes per pulse. Measured as
# the peak RSS growth of one scan in a fresh process (16 channels, 1e6 and 4e6 rays, 10 m up in a
# forest, 99 % of pulses returning): at a fixed pose 210 B/ray with one ray per pulse and 57-85 B/ray
# with 7 sub-rays; along a pose track (per-ray origins and directions) 280-300 and 146-169 B/ray.
# The pose-track figures solve to about 130 B per ray (rays, Open3D's answer, echo kernel) plus 170 B
# per pulse (pattern, points and labels); the fixed pose needs less.
_SCAN_BYTES_PER_RAY = 130.0
_SCAN_BYTES_PER_PULSE = 170.0
# More azimuths than this per scan cannot be counted in float64 without losing steps.
_MAX_AZIMUTHS = 2**53
_RETURN_MODES = ("first", "last", "strongest", "all")


def _check_int(name: str, value: Any, lo: int, hi: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise InputError(f"{name} must be an integer, got {value!r}")
    if value < lo or (hi is not None and value > hi):
        allowed = f">= {lo}" if hi is None else f"in {lo}..{hi}"
        raise InputError(f"{name} must be {allowed}, got {value!r}")
    return int(value)


def _check_vector(name: str, value: Any, n: int) -> tuple[float, ...]:
    try:
        items = tuple(value)
    except TypeError:
        raise InputError(f"{name} must be {n} numbers, got {value!r}") from None
    if len(items) != n:
        raise InputError(f"{name} must be {n} numbers, got {value!r}")
    return tuple(check_finite(f"{name}[{i}]", v) for i, v in enumerate(items))


@dataclass(frozen=True)
class LidarConfig:
    """A LIDAR: scan pattern, realism, mount pose, mass and power. Angles in degrees, SI otherwise.

    Elevations: ``channels_deg`` (one per channel, ring = index in this tuple) when given; else
    ``channels`` beams evenly spread over ``vertical_fov_deg = (lowest, highest)`` (ring 0 lowest).
    See the module docstring for every model and for the frames.
    """

    name: str = "lidar"
    type: Literal["lidar"] = "lidar"
    pattern: Literal["spinning", "rosette"] = "spinning"
    channels_deg: tuple[float, ...] = ()
    vertical_fov_deg: tuple[float, ...] = (0.0, 0.0)
    channels: int = 1
    horizontal_fov_deg: float = 360.0
    horizontal_resolution_deg: float = 1.0
    rate_hz: float = 10.0
    range_min_m: float = 0.0
    range_max_m: float = 30.0
    # rosette (pattern = "rosette"): point rate and the two prism rotation frequencies (opposite signs
    # for counter-rotating prisms).
    points_per_s: float = 100_000.0
    rosette_frequencies_hz: tuple[float, ...] = (121.3, -78.7)
    # realism
    noise_stddev_m: float = 0.0
    dropout_rate: float = 0.0
    min_return_intensity: float | None = None
    # Detection calibrated from the data sheet: "range R at reflectance rho" pairs. The first sets
    # min_return_intensity when that is not given (a given one wins); further pairs document the sheet.
    rated_range_m: tuple[float, ...] = ()
    rated_reflectance: tuple[float, ...] = ()
    intensity_reference_range_m: float = 10.0
    beam_divergence_mrad: float = 0.0
    subrays: int = 7
    returns: Literal["first", "last", "strongest", "all"] = "strongest"
    max_returns: int = 2
    pulse_length_ns: float = 5.0
    # vehicle integration
    mount_xyz_m: tuple[float, ...] = (0.0, 0.0, 0.0)
    mount_rpy_deg: tuple[float, ...] = (0.0, 0.0, 0.0)
    mass_kg: float = 0.0
    power_w: float = 0.0

    def __post_init__(self) -> None:
        check_sensor_name(self.name)
        check_choice("type", self.type, ("lidar",))
        check_choice("pattern", self.pattern, ("spinning", "rosette"))
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731 (frozen dataclass)
        channels_deg = tuple(self.channels_deg)
        for i, el in enumerate(channels_deg):
            check_range(f"channels_deg[{i}]", el, -90.0, 90.0)
        set_("channels_deg", tuple(float(v) for v in channels_deg))
        vfov = _check_vector("vertical_fov_deg", self.vertical_fov_deg, 2)
        for i, el in enumerate(vfov):
            check_range(f"vertical_fov_deg[{i}]", el, -90.0, 90.0)
        if vfov[0] > vfov[1]:
            raise InputError(f"vertical_fov_deg must be (lowest, highest) with lowest <= highest, got {self.vertical_fov_deg!r}")
        set_("vertical_fov_deg", vfov)
        _check_int("channels", self.channels, 1, 4096)
        if not channels_deg and self.channels == 1 and vfov[0] != vfov[1]:
            raise InputError(
                f"vertical_fov_deg {vfov!r} spans an angle but channels = 1; give channels > 1 or equal ends"
            )
        if self.pattern == "rosette":
            check_range("horizontal_fov_deg", self.horizontal_fov_deg, 0.0, 180.0, lo_open=True, hi_open=True)
        else:
            check_range("horizontal_fov_deg", self.horizontal_fov_deg, 0.0, 360.0, lo_open=True)
        set_("horizontal_fov_deg", float(self.horizontal_fov_deg))
        check_positive("horizontal_resolution_deg", self.horizontal_resolution_deg)
        if self.pattern == "spinning" and self.horizontal_resolution_deg > self.horizontal_fov_deg:
            raise InputError(
                f"horizontal_resolution_deg must be <= horizontal_fov_deg ({self.horizontal_fov_deg}), "
                f"got {self.horizontal_resolution_deg!r}"
            )
        for name in ("horizontal_resolution_deg", "rate_hz", "range_max_m", "points_per_s",
                     "intensity_reference_range_m"):
            set_(name, check_positive(name, getattr(self, name)))
        rated_r = tuple(check_positive(f"rated_range_m[{i}]", v) for i, v in enumerate(self.rated_range_m))
        rated_rho = tuple(check_range(f"rated_reflectance[{i}]", v, 0.0, 1.0, lo_open=True)
                          for i, v in enumerate(self.rated_reflectance))
        if len(rated_r) != len(rated_rho):
            raise InputError(f"rated_range_m and rated_reflectance must be pairs: got {len(rated_r)} ranges and "
                             f"{len(rated_rho)} reflectances")
        set_("rated_range_m", rated_r)
        set_("rated_reflectance", rated_rho)
        if self.min_return_intensity is None:
            ref_m = check_positive("intensity_reference_range_m", self.intensity_reference_range_m)
            set_("min_return_intensity", detection_threshold(rated_r[0], rated_rho[0], ref_m) if rated_r else 0.0)
        for name in ("range_min_m", "noise_stddev_m", "min_return_intensity", "beam_divergence_mrad",
                     "mass_kg", "power_w"):
            set_(name, check_positive(name, getattr(self, name), allow_zero=True))
        if self.range_min_m >= self.range_max_m:
            raise InputError(f"range_min_m must be < range_max_m ({self.range_max_m}), got {self.range_min_m!r}")
        set_("dropout_rate", check_range("dropout_rate", self.dropout_rate, 0.0, 1.0, hi_open=True))
        check_range("beam_divergence_mrad", self.beam_divergence_mrad, 0.0, 100.0)
        _check_int("subrays", self.subrays, 1)
        if self.subrays not in _SUBRAY_COUNTS:
            raise InputError(f"subrays must be one of {', '.join(map(str, _SUBRAY_COUNTS))}, got {self.subrays!r}")
        check_choice("returns", self.returns, _RETURN_MODES)
        _check_int("max_returns", self.max_returns, 1, 15)
        set_("pulse_length_ns", check_range("pulse_length_ns", self.pulse_length_ns, 0.1, 100.0))
        freqs = _check_vector("rosette_frequencies_hz", self.rosette_frequencies_hz, 2)
        if self.pattern == "rosette" and (0.0 in freqs or freqs[0] == freqs[1]):
            raise InputError(f"rosette_frequencies_hz must be two different non-zero numbers, got {self.rosette_frequencies_hz!r}")
        set_("rosette_frequencies_hz", freqs)
        set_("mount_xyz_m", _check_vector("mount_xyz_m", self.mount_xyz_m, 3))
        set_("mount_rpy_deg", _check_vector("mount_rpy_deg", self.mount_rpy_deg, 3))
        if self.pattern == "spinning":
            steps = self.horizontal_fov_deg / self.horizontal_resolution_deg
            if not steps <= _MAX_AZIMUTHS:
                raise InputError(f"horizontal_resolution_deg {self.horizontal_resolution_deg!r} gives {steps:.3g} "
                                 f"azimuths per scan; at most {_MAX_AZIMUTHS:.3g}")
        if self.pattern == "rosette" and self.beams_per_scan < 1:
            raise InputError(f"points_per_s / rate_hz must give at least 1 point per scan, got {self.beams_per_scan}")

    # derived geometry -------------------------------------------------------------------------
    @property
    def elevations_deg(self) -> np.ndarray:
        """(C,) beam elevations in degrees, indexed by ring."""
        if self.channels_deg:
            return np.asarray(self.channels_deg, float)
        lo, hi = self.vertical_fov_deg
        return np.linspace(lo, hi, self.channels) if self.channels > 1 else np.array([lo])

    @property
    def azimuth_count(self) -> int:
        """Spinning azimuths per scan (counted, not built: see :attr:`azimuths_deg`)."""
        fov, res = self.horizontal_fov_deg, self.horizontal_resolution_deg
        if fov >= 360.0:
            return int(math.floor(360.0 / res + 1e-9))
        return int(math.floor(fov / res + 1e-9)) + 1

    @property
    def azimuths_deg(self) -> np.ndarray:
        """(A,) spinning azimuths in degrees, in firing order (exact multiples of the resolution)."""
        fov, res, n = self.horizontal_fov_deg, self.horizontal_resolution_deg, self.azimuth_count
        return np.arange(n) * res if fov >= 360.0 else -0.5 * fov + np.arange(n) * res

    @property
    def pulse_sigma_m(self) -> float:
        """Standard deviation in range (m) of the Gaussian pulse: FWHM c * pulse_length / 2 (two-way)."""
        return _C_M_PER_NS * self.pulse_length_ns / 2.0 / _FWHM_PER_SIGMA

    @property
    def resolvable_m(self) -> float:
        """Range separation (m) below which two echoes of one pulse merge: the pulse's FWHM in range."""
        return _C_M_PER_NS * self.pulse_length_ns / 2.0

    @property
    def beams_per_scan(self) -> int:
        """Pulses per scan: azimuths x channels (spinning) or ``points_per_s / rate_hz`` (rosette)."""
        if self.pattern == "rosette":
            return int(round(self.points_per_s / self.rate_hz))
        return self.azimuth_count * (len(self.channels_deg) or self.channels)

    @property
    def rays_per_scan(self) -> int:
        """Rays one scan casts: pulses x sub-rays (one ray per pulse without beam divergence)."""
        subrays = 1 if self.beam_divergence_mrad <= 0 or self.subrays == 1 else self.subrays
        return self.beams_per_scan * subrays

    def check_memory(self) -> float:
        """Bytes one scan needs (an estimate); InputError if that is more than this machine has available."""
        if self.pattern == "rosette":
            hint = "lower points_per_s or raise rate_hz"
        else:
            hint = "raise horizontal_resolution_deg or lower channels"
        if self.rays_per_scan > self.beams_per_scan:
            hint = hint.replace(" or lower", ", or lower") + " or subrays"
        per_ray = _SCAN_BYTES_PER_RAY + _SCAN_BYTES_PER_PULSE * self.beams_per_scan / self.rays_per_scan
        return check_fits(f"lidar {self.name!r}: a scan", self.rays_per_scan, "rays", per_ray, hint)

    def body_from_sensor(self) -> np.ndarray:
        """(4, 4) transform from the LIDAR frame (FLU) to the body frame (FLU), from the mount pose."""
        roll, pitch, yaw = np.radians(self.mount_rpy_deg)
        out = np.eye(4)
        out[:3, :3] = rotation_from_ypr(yaw, pitch, roll)
        out[:3, 3] = self.mount_xyz_m
        return out

    def summary(self) -> dict[str, Any]:
        """Key parameters for listings (``uasim sensors list``)."""
        out: dict[str, Any] = {"pattern": self.pattern}
        if self.pattern == "rosette":
            out.update(fov_deg=self.horizontal_fov_deg, points_per_s=self.points_per_s)
        else:
            el = self.elevations_deg
            out.update(channels=len(el), vertical_fov_deg=[float(el.min()), float(el.max())],
                       horizontal_fov_deg=self.horizontal_fov_deg,
                       horizontal_resolution_deg=self.horizontal_resolution_deg)
        out.update(range_m=[self.range_min_m, self.range_max_m], noise_stddev_m=self.noise_stddev_m,
                   beams_per_scan=self.beams_per_scan)
        return out


def detection_threshold(range_m: float, reflectance: float, reference_range_m: float) -> float:
    """The ``min_return_intensity`` at which a Lambertian target of ``reflectance`` at normal incidence
    is detected out to ``range_m`` and no farther: its echo intensity there,
    ``reflectance * min(1, (reference_range_m / range_m) ** 2)`` (see the module docstring)."""
    return float(reflectance * min(1.0, (reference_range_m / range_m) ** 2))


def _ring_count(subrays: int) -> int:
    """Rings K of a sub-ray layout of 1 + 3 K (K + 1) rays."""
    return int(round((-3 + math.sqrt(9 + 12 * (subrays - 1))) / 6))


def subray_offsets(beam_divergence_mrad: float, subrays: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sub-ray layout in a divergence cone: ``(alpha_rad, beta_rad, energy)``, each (S,).

    ``alpha`` is the angle off the beam axis, ``beta`` the angle around it, ``energy`` the fraction of
    the pulse energy (sums to 1). Rings k = 1..K at ``alpha = (k / K) * divergence / 2`` hold 6k rays;
    each ray's weight is its ring-cell area times the Gaussian profile ``exp(-2 (alpha / w) ** 2)``
    with ``w`` the 1/e^2 half angle. Divergence 0 or one sub-ray gives the beam axis alone.
    """
    if beam_divergence_mrad <= 0 or subrays == 1:
        return np.zeros(1), np.zeros(1), np.ones(1)
    rings = _ring_count(subrays)
    half_rad = 0.5e-3 * beam_divergence_mrad
    k = np.repeat(np.arange(1, rings + 1), 6 * np.arange(1, rings + 1))
    m = np.concatenate([np.arange(6 * j) for j in range(1, rings + 1)])
    alpha = np.concatenate([[0.0], half_rad * k / rings])
    beta = np.concatenate([[0.0], 2 * np.pi * m / (6 * k)])
    # Cell areas (in units of (half / K)^2): centre disc of radius 1/2, ring cells 2 pi k / (6 k).
    area = np.concatenate([[np.pi / 4], np.full(len(k), np.pi / 3)])
    energy = area * np.exp(-2.0 * (alpha / half_rad) ** 2)
    return alpha, beta, energy / energy.sum()


def subray_cell_rad(beam_divergence_mrad: float, subrays: int) -> float:
    """Angular size (rad) of the footprint cell each sub-ray of :func:`subray_offsets` stands for: the
    ring spacing (the centre cell is a disc of that diameter); 0 for a single ray."""
    if beam_divergence_mrad <= 0 or subrays == 1:
        return 0.0
    rings = _ring_count(subrays)
    return 0.5e-3 * beam_divergence_mrad / rings


def _perpendicular_basis(d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit vectors u, v (N, 3) with (d, u, v) right-handed orthonormal, for unit directions d (N, 3)."""
    helper = np.where(np.abs(d[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
    u = np.cross(helper, d)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    return u, np.cross(d, u)


@dataclass(frozen=True)
class _Pattern:
    directions_s: np.ndarray  # (B, 3) beam axes, sensor frame
    t_offsets_s: np.ndarray  # (B,)
    ring: np.ndarray  # (B,) uint16
    time_index: np.ndarray  # (B,) index into unique_t_s
    unique_t_s: np.ndarray  # (T,) distinct firing offsets
    # (S * B, 3) float32 sub-ray directions, sub-ray-major: rays_s[:B] are the beam axes. float32 as
    # they are cast (Open3D takes float32 rays), and half the memory a scan reads to build its rays.
    rays_s: np.ndarray
    energy: np.ndarray  # (S,) pulse-energy share of each sub-ray
    ray_energy: np.ndarray  # (S * B,) float32, the share of every ray


@dataclass(frozen=True)
class _ScanResult:
    cloud: PointCloud
    origin_w: np.ndarray  # (3,) sensor origin at the scan start
    miss_endpoints_w: np.ndarray  # (M, 3) range_max points of pulses without a return


class Lidar:
    """A LIDAR of a given :class:`LidarConfig`; caches its scan pattern.

    ``scan(scene, world_from_body, *, t0_s, rng)`` casts every beam (and sub-ray) of one scan in one
    :meth:`Scene.cast` call and returns a :class:`~uasim.scenes.pointcloud_io.PointCloud`.
    """

    def __init__(self, config: LidarConfig):
        if not isinstance(config, LidarConfig):
            raise InputError(f"Lidar needs a LidarConfig, got {type(config).__name__}")
        config.check_memory()  # before the scan pattern is built
        self.config = config
        self._body_from_sensor = config.body_from_sensor()
        self._rosette_cache: tuple[float, _Pattern] | None = None
        self._cell_rad = subray_cell_rad(config.beam_divergence_mrad, config.subrays)

    # patterns -----------------------------------------------------------------------------------
    def pattern(self, t0_s: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(directions_s (B, 3), t_offsets_s (B,), ring (B,))`` of one scan, in the LIDAR frame.

        A spinning pattern does not depend on ``t0_s`` (cached once); a rosette pattern does (it is
        a function of absolute time; the last one is cached).
        """
        p = self._pattern(t0_s)
        return p.directions_s, p.t_offsets_s, p.ring

    def _pattern(self, t0_s: float) -> _Pattern:
        if self.config.pattern == "spinning":
            return self._spinning
        if self._rosette_cache is None or self._rosette_cache[0] != t0_s:
            self._rosette_cache = (t0_s, self._rosette(t0_s))
        return self._rosette_cache[1]

    @cached_property
    def _spinning(self) -> _Pattern:
        cfg = self.config
        az_deg = cfg.azimuths_deg
        el = np.radians(cfg.elevations_deg)
        az = np.radians(az_deg)
        n_ch = len(el)
        cos_el, sin_el = np.cos(el)[None, :], np.sin(el)[None, :]
        dirs = np.stack(
            [cos_el * np.cos(az)[:, None], cos_el * np.sin(az)[:, None], np.broadcast_to(sin_el, (len(az), n_ch))],
            axis=-1,
        ).reshape(-1, 3)
        unique_t = (az_deg - az_deg[0]) / (360.0 * cfg.rate_hz)
        time_index = np.repeat(np.arange(len(az)), n_ch)
        ring = np.tile(np.arange(n_ch, dtype=np.uint16), len(az))
        return self._finish(dirs, unique_t, time_index, ring)

    def _rosette(self, t0_s: float) -> _Pattern:
        cfg = self.config
        n = cfg.beams_per_scan
        t = np.arange(n) / cfg.points_per_s
        f1, f2 = cfg.rosette_frequencies_hz
        amp = np.radians(cfg.horizontal_fov_deg) / 4.0
        phase1, phase2 = 2 * np.pi * f1 * (t0_s + t), 2 * np.pi * f2 * (t0_s + t)
        dy = amp * (np.cos(phase1) + np.cos(phase2))  # deflection toward +y (left)
        dz = amp * (np.sin(phase1) + np.sin(phase2))  # deflection toward +z (up)
        theta = np.hypot(dy, dz)
        phi = np.arctan2(dz, dy)
        dirs = np.stack([np.cos(theta), np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi)], axis=1)
        return self._finish(dirs, t, np.arange(n), np.zeros(n, np.uint16))

    def _finish(self, dirs, unique_t, time_index, ring) -> _Pattern:
        cfg = self.config
        alpha, beta, energy = subray_offsets(cfg.beam_divergence_mrad, cfg.subrays)
        if len(energy) == 1:
            rays = dirs.astype(np.float32)
        else:
            u, v = _perpendicular_basis(dirs)
            ca, sa = np.cos(alpha)[None, :, None], np.sin(alpha)[None, :, None]
            off = np.cos(beta)[None, :, None] * u[:, None, :] + np.sin(beta)[None, :, None] * v[:, None, :]
            rays = np.ascontiguousarray((ca * dirs[:, None, :] + sa * off).transpose(1, 0, 2).reshape(-1, 3),
                                        np.float32)
        for arr in (dirs, unique_t, time_index, ring, rays, energy):
            arr.flags.writeable = False
        ray_energy = np.repeat(energy.astype(np.float32), len(dirs))
        ray_energy.flags.writeable = False
        return _Pattern(dirs, unique_t[time_index], ring, time_index, unique_t, rays, energy, ray_energy)

    # poses ----------------------------------------------------------------------------------------
    def _world_from_sensor(self, world_from_body: PoseLike, times_s: np.ndarray) -> np.ndarray:
        """(4, 4) for a fixed pose, or (T, 4, 4) at ``times_s`` for a pose function of time."""
        if callable(world_from_body):
            poses = None
            try:  # a vectorised pose function: times (T,) -> (T, 4, 4)
                poses = np.asarray(world_from_body(times_s), float)
            except Exception:  # noqa: BLE001 - fall back to one call per time, which re-raises real errors
                poses = None
            if poses is None or poses.shape != (len(times_s), 4, 4):
                poses = np.stack([np.asarray(world_from_body(float(t)), float) for t in times_s])
            if poses.shape != (len(times_s), 4, 4) or not np.all(np.isfinite(poses)):
                raise InputError(f"the pose function must return finite (4, 4) matrices, got shape {poses.shape[1:]}")
            return poses @ self._body_from_sensor
        pose = np.asarray(world_from_body, float)
        if pose.shape != (4, 4) or not np.all(np.isfinite(pose)):
            raise InputError(f"world_from_body must be a finite (4, 4) matrix, got shape {pose.shape}")
        return pose @ self._body_from_sensor

    # scanning -------------------------------------------------------------------------------------
    def scan(self, scene, world_from_body: PoseLike, *, t0_s: float = 0.0, rng: np.random.Generator,
             frame: str = "world") -> PointCloud:
        """One scan starting at ``t0_s`` seconds; the points in ``frame`` ("world" or "sensor").

        ``world_from_body``: a (4, 4) pose held for the whole scan, or a function of time t (s, the
        absolute time) returning the (4, 4) pose then; it is called once with the array of firing
        times when it accepts arrays (returning (T, 4, 4)), else once per distinct firing time.
        ``rng`` drives dropout and noise only.
        """
        return self._run(scene, world_from_body, t0_s=t0_s, rng=rng, frame=frame).cloud

    def _run(self, scene, world_from_body: PoseLike, *, t0_s: float, rng: np.random.Generator,
             frame: str = "world", want_misses: bool = False) -> _ScanResult:
        from uasim.scenes.raycast import _RawCast, is_rotation, moving_unit_rays, rotate_rows, unit_rays

        cfg = self.config
        check_choice("frame", frame, ("world", "sensor"))
        if not isinstance(rng, np.random.Generator):
            raise InputError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        t0_s = check_finite("t0_s", t0_s)
        pat = self._pattern(t0_s)
        n_beams, n_sub = len(pat.directions_s), len(pat.energy)
        w_from_s = self._world_from_sensor(world_from_body, t0_s + pat.unique_t_s)
        moving = w_from_s.ndim == 3

        # Rays in the world frame, all beams and sub-rays at once.
        if moving:
            # One pose per distinct firing time (a column of a spinning LIDAR), indexed per pulse: no
            # per-ray (N, 3, 3) gathers. Points and misses are placed from the same poses below.
            rot = np.ascontiguousarray(w_from_s[:, :3, :3])
            org = np.ascontiguousarray(w_from_s[:, :3, 3])
            if is_rotation(rot):
                rays = moving_unit_rays(pat.rays_s, pat.time_index, rot, org - scene.raw_offset_m)
                hits = scene.cast_unit_rays(rays, range_max_m=cfg.range_max_m, raw_frame=True,
                                            origins_box_w=(org.min(axis=0), org.max(axis=0)))
            else:  # poses that are not rotations: Scene.cast normalises the directions
                ray_time = np.tile(pat.time_index, n_sub) if n_sub > 1 else pat.time_index
                hits = scene.cast(org[ray_time], np.einsum("nij,nj->ni", rot[ray_time], pat.rays_s),
                                  range_max_m=cfg.range_max_m)
        else:
            rot, org = w_from_s[:3, :3], w_from_s[:3, 3]
            if is_rotation(rot):  # unit directions stay unit: build the float32 rays directly
                rays = unit_rays(pat.rays_s, rot, org - scene.raw_offset_m)
                hits = scene.cast_unit_rays(rays, range_max_m=cfg.range_max_m, origins_w=org, raw_frame=True)
            else:  # a pose that is not a rotation: Scene.cast normalises the directions
                hits = scene.cast(org, rotate_rows(pat.rays_s, rot), range_max_m=cfg.range_max_m)

        # Echoes per pulse from the sub-ray hits inside the range window, detected and selected.
        if isinstance(hits._raw, _RawCast):  # Open3D's answer at hand: one fused kernel
            echo_ray, echo_beam, echo_range, echo_energy, rank, count, instance_id, class_id = self._returns_fused(
                hits, n_beams, pat.energy)
        else:
            valid = hits.hit & (hits.t_m >= cfg.range_min_m) if cfg.range_min_m > 0 else hits.hit
            echo_ray, echo_beam, echo_range, echo_energy, rank, count = self._returns_numpy(
                hits, valid, n_beams, pat.ray_energy)
            labels = hits.take(echo_ray)  # labels of the returned sub-rays only
            instance_id, class_id = labels.instance_id, labels.class_id
        if cfg.dropout_rate > 0:
            alive = np.flatnonzero(rng.random(n_beams)[echo_beam] >= cfg.dropout_rate)
            echo_ray, echo_beam, echo_range, echo_energy = (
                echo_ray[alive], echo_beam[alive], echo_range[alive], echo_energy[alive])
            rank, count = rank[alive], count[alive]
            instance_id, class_id = instance_id[alive], class_id[alive]
        range_m = echo_range.astype(np.float64)
        if cfg.noise_stddev_m > 0:
            range_m += rng.normal(0.0, cfg.noise_stddev_m, len(range_m))
            np.maximum(range_m, 0.0, out=range_m)  # a measured range is never negative

        # Points on the beam axis (sub-ray 0, ray index = pulse index) at the measured range.
        if frame == "world":
            if moving:
                xyz = np.empty((len(echo_beam), 3))
                _moving_beam_points_kernel(pat.directions_s, echo_beam, range_m, pat.time_index, rot, org, xyz)
            else:
                xyz = np.empty((len(echo_beam), 3))
                _beam_points_kernel(pat.directions_s, echo_beam, range_m, np.ascontiguousarray(rot),
                                    np.ascontiguousarray(org), xyz, 0)
        else:
            xyz = np.take(pat.directions_s, echo_beam, axis=0)
            xyz *= range_m[:, None]
        cloud = PointCloud(
            xyz=xyz,
            intensity=echo_energy,
            ring=pat.ring[echo_beam],
            t_s=pat.t_offsets_s[echo_beam],
            return_number=(rank + 1).astype(np.uint8),
            num_returns=count.astype(np.uint8),
            instance_id=instance_id,
            class_id=class_id,
            class_names=tuple(scene.class_names),
            frame=frame,
            t0_s=t0_s,
            range_m=range_m,
        )
        origin0 = (w_from_s[0] if moving else w_from_s)[:3, 3].copy()
        misses = np.empty((0, 3))
        if want_misses:  # pulses without a return end at range_max_m along their axis
            returned = np.zeros(n_beams, bool)
            returned[echo_beam] = True
            silent = np.flatnonzero(~returned)
            if moving:
                misses = np.empty((len(silent), 3))
                _moving_beam_points_kernel(pat.directions_s, silent, np.full(len(silent), float(cfg.range_max_m)),
                                           pat.time_index, rot, org, misses)
            else:
                misses = np.empty((len(silent), 3))
                _beam_points_kernel(pat.directions_s, silent, np.full(len(silent), float(cfg.range_max_m)),
                                    np.ascontiguousarray(rot), np.ascontiguousarray(org), misses, 0)
        return _ScanResult(cloud, origin0, misses)

    def _returns_numpy(self, hits, valid, n_beams, ray_energy):
        """Numpy reference of :meth:`_returns_fused` (without labels): per returned echo, in (pulse,
        range) order, its strongest sub-ray, pulse, range, energy, rank and echo count."""
        cfg = self.config
        n_sub = len(ray_energy) // n_beams
        if n_sub == 1:
            echo_ray = np.flatnonzero(valid)
            echo_beam = echo_ray
            echo_range = hits.t_m[echo_ray]
            echo_energy = self._energy(hits.take(echo_ray), echo_range)
        else:
            echo_ray, echo_beam, echo_range, echo_energy = self._echoes(hits, valid, n_beams, ray_energy)
        single = n_sub == 1 or len(echo_beam) < 2 or bool(np.all(echo_beam[1:] != echo_beam[:-1]))
        if cfg.min_return_intensity > 0:
            detected = np.flatnonzero(echo_energy >= cfg.min_return_intensity)
            echo_ray, echo_beam, echo_range, echo_energy = (
                echo_ray[detected], echo_beam[detected], echo_range[detected], echo_energy[detected])
        if single:  # at most one echo per pulse: every return mode keeps it
            rank = np.zeros(len(echo_beam), np.int64)
            count = np.ones(len(echo_beam), np.int64)
        else:
            rank, count, group, starts = _ranks(echo_beam)
            keep = self._select(echo_energy, rank, count, group, starts)
            if keep is not None:  # numbered among the points kept, which are what the output holds
                echo_ray, echo_beam, echo_range, echo_energy = (
                    echo_ray[keep], echo_beam[keep], echo_range[keep], echo_energy[keep])
                rank, count = _ranks(echo_beam)[:2]
        return echo_ray, echo_beam, echo_range, echo_energy, rank, count

    def _returns_fused(self, hits, n_beams, energy):
        """:meth:`_returns_numpy` plus instance and class ids, in one numba pass over Open3D's answer
        (``hits`` straight from a cast to ``range_max_m``; the kernel applies the range window to
        Open3D's ``t`` itself). Same values, same bytes."""
        cfg = self.config
        raw = hits._raw
        tables = raw.tables
        c = np.ascontiguousarray
        return _returns_kernel(
            c(raw.t, np.float32), np.float32(cfg.range_min_m), np.float32(cfg.range_max_m),
            c(raw.primitive_ids, np.uint32), c(raw.normals, np.float32), c(raw.rays, np.float32),
            np.asarray(tables.reflectance, np.float32), np.asarray(tables.instance, np.int64),
            np.asarray(tables.class_id, np.int32), np.asarray(energy, np.float32), n_beams,
            np.float32(cfg.intensity_reference_range_m), cfg.pulse_sigma_m, self._cell_rad, cfg.resolvable_m,
            np.float32(cfg.min_return_intensity), _MODE_CODES[cfg.returns], cfg.max_returns)

    def _energy(self, hits, range_m: np.ndarray, subray_energy=None, n_beams: int | None = None,
                cos_out: list | None = None) -> np.ndarray:
        """float32 received energy of every ray of ``hits`` at ranges ``range_m`` (N,).

        ``reflectance * |cos incidence| * min(1, (r_ref / r) ** 2) [* sub-ray energy]`` (module doc);
        0 for a miss (its reflectance and cosine are 0, its range inf). With ``n_beams`` (all the
        sub-rays of a cast, sub-ray-major) the incidence is the beam axis's: rays ``[:n_beams]``.
        ``cos_out``, a list, receives the float32 |cos incidence| of every ray.
        """
        ref = np.float32(self.config.intensity_reference_range_m)
        with np.errstate(divide="ignore"):
            gain = np.square(ref / range_m, dtype=np.float32)
        np.minimum(gain, np.float32(1.0), out=gain)
        raw = hits._raw
        if n_beams is not None and raw is not None:
            axes = np.tile(raw.rays[:n_beams, 3:], (len(range_m) // n_beams, 1))
            e = hits.reflectance
            cos = np.abs(np.einsum("ij,ij->i", raw.normals, axes))  # n0 a0 + n1 a1 + n2 a2, in this order
            e *= cos
        else:
            e = hits.lambertian_return
            cos = np.abs(hits.cos_incidence)
        if cos_out is not None:
            cos_out.append(cos)
        e *= gain
        if subray_energy is not None:
            e *= subray_energy
        return e

    def _echoes(self, hits, valid, n_beams, ray_energy):
        """Group the sub-ray hits of each pulse into echoes (vectorised over pulses).

        A pulse's echoes are the peaks of its waveform (:func:`_waveform_regions`). Returns per echo,
        in (pulse, range) order: the index of its strongest sub-ray, its pulse, its range
        (energy-weighted mean of its sub-rays; the nearest sub-ray's if the echo carries no energy) and
        its energy. Pulses whose hits all lie within two pulse sigmas (most of them), whose waveform
        has one peak, take a sort-free path: sums over the sub-rays of every pulse, then a gather.
        """
        cfg = self.config
        n_sub = len(ray_energy) // n_beams
        sep = np.float32(2.0 * cfg.pulse_sigma_m)
        # (S, B) layout: row s holds sub-ray s of every pulse, so reductions run across pulses.
        t = hits.t_m if self.config.range_min_m <= 0 else np.where(valid, hits.t_m, np.float32(np.inf))
        cos = []
        e = self._energy(hits, t, ray_energy, n_beams, cos_out=cos)  # 0 where t = inf
        cos = cos[0]
        r2 = t.reshape(n_sub, n_beams)  # inf where no valid hit
        e2 = e.reshape(n_sub, n_beams)
        hit2 = valid.reshape(n_sub, n_beams)
        r0 = np.where(hit2, r2, np.float32(0.0))  # ranges with 0 for no hit: max and weighted sums
        near = r2.min(axis=0)
        spread = r0.max(axis=0) - near  # -inf for a pulse without hits
        one = np.flatnonzero(spread < sep)
        one = one[near[one] < np.inf]
        many = np.flatnonzero(spread >= sep)

        # Pulses with one echo: sums over the sub-rays (row by row, as for the pulses alone).
        energy1 = _sum_rows(e2)[one]
        with np.errstate(invalid="ignore", divide="ignore"):
            mean1 = _sum_rows(np.multiply(r0, e2, out=r0))[one] / energy1
        range1 = np.where(energy1 > 0, mean1, near[one]).astype(np.float32)
        best = _first_argmax_rows(e2)[one]
        dark = np.flatnonzero(energy1 <= 0)  # no energy (reflectance 0): the first sub-ray that hit
        if len(dark):
            best[dark] = hit2[:, one[dark]].argmax(axis=0)
        strong1 = best * n_beams + one
        if len(many) == 0:
            return strong1, one, range1, energy1

        # Pulses with hits spread wider: sort, split at the waveform's minima, reduce.
        order = np.argsort(r2[:, many].T, axis=1, kind="stable")  # (M, S); equal ranges keep sub-ray order
        ray = order * n_beams + many[:, None]  # index of the k-th nearest sub-ray of each pulse
        rs = t.take(ray)
        es = e.take(ray)
        cs = cos.take(ray)
        new = np.zeros(rs.shape, bool)
        wave, region = np.empty(WAVEFORM_BINS), np.empty(n_sub + 1, np.int64)
        for j in range(len(many)):  # few pulses (edges); the reference path only
            m = int(np.count_nonzero(rs[j] < np.inf))
            n_regions = _waveform_regions(rs[j, :m].astype(np.float64), es[j, :m].astype(np.float64),
                                          cs[j, :m].astype(np.float64), m, cfg.pulse_sigma_m, self._cell_rad,
                                          cfg.resolvable_m, wave, region)
            new[j, region[:n_regions]] = True
        ok = np.flatnonzero(rs.ravel() < np.inf)
        new = new.ravel()[ok]
        ray = ray.ravel()[ok]
        r = t.take(ray)
        e = e.take(ray)
        starts = np.flatnonzero(new)
        gid = np.cumsum(new, dtype=np.intp)
        gid -= 1
        energy2 = np.add.reduceat(e, starts)
        with np.errstate(invalid="ignore", divide="ignore"):
            mean2 = np.add.reduceat(e * r, starts) / energy2
        range2 = np.where(energy2 > 0, mean2, r[starts]).astype(np.float32)
        strong2 = ray[_first_max(e, gid, starts)]
        beam2 = ray[starts] % n_beams

        # Merge the two sets by pulse (disjoint pulses, each sorted; a pulse's echoes keep range order).
        # An echo's merged position: its index in its own set plus the other set's echoes of earlier pulses.
        before2 = np.cumsum(np.bincount(beam2, minlength=n_beams))  # echoes of `many` pulses up to each pulse
        is_one = np.zeros(n_beams, np.intp)
        is_one[one] = 1
        at1 = np.arange(len(one)) + before2.take(one)  # a `one` pulse has no `many` echoes itself
        at2 = np.arange(len(beam2)) + np.cumsum(is_one).take(beam2)  # nor a `many` pulse a `one` echo
        out = []
        for a, b in ((strong1, strong2), (one, beam2), (range1, range2), (energy1, energy2)):
            merged = np.empty(len(a) + len(b), np.result_type(a, b))
            merged[at1] = a
            merged[at2] = b
            out.append(merged)
        return tuple(out)

    def _select(self, energy, rank, count, group, starts):
        """Indices of the echoes the return mode keeps (None: all)."""
        mode, max_returns = self.config.returns, self.config.max_returns
        if len(count) == 0 or count.max() <= 1:
            return None  # at most one echo per pulse: every mode keeps it
        if mode == "all":
            return None if rank.max() < max_returns else np.flatnonzero(rank < max_returns)
        if mode == "first":
            return starts
        if mode == "last":
            return np.flatnonzero(rank == count - 1)
        return _first_max(energy, group, starts)  # strongest (the nearest among equals)


def _sum_rows(values: np.ndarray) -> np.ndarray:
    """Column sums (B,) of a float32 (S, B) array, added in the order numpy sums S contiguous values.

    Below 8 rows numpy adds contiguous values one after the other, which row-by-row addition
    matches without a transposed copy; from 8 on it sums pairwise, so the sum runs over a copy.
    The order fixes the float32 rounding, hence the bytes of every echo range and intensity."""
    if len(values) < 8:
        return values.sum(axis=0)
    return np.ascontiguousarray(values.T).sum(axis=1)


def _first_argmax_rows(values: np.ndarray) -> np.ndarray:
    """``values.argmax(axis=0)`` for a short (S, B) array: the first row holding each column's maximum.

    S passes over B columns instead of numpy's per-column loop (which is slow for small S)."""
    top = values.max(axis=0)
    best = np.zeros(values.shape[1], np.intp)
    for s in range(len(values) - 1, 0, -1):
        best[values[s] == top] = s
    best[values[0] == top] = 0
    return best


def _first_max(values: np.ndarray, group: np.ndarray, starts: np.ndarray) -> np.ndarray:
    """Index of the first maximum of ``values`` in each run of equal ``group`` (runs begin at ``starts``)."""
    top = np.maximum.reduceat(values, starts)
    idx = np.flatnonzero(values == top.take(group))
    g = group.take(idx)
    first = np.empty(len(g), bool)
    first[:1] = True
    np.not_equal(g[1:], g[:-1], out=first[1:])
    return idx[first]


def _ranks(beam: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """For echoes sorted by pulse (then range): rank in the pulse, the pulse's echo count, the run
    index of each echo and the run starts."""
    n = len(beam)
    if n == 0:
        z = np.zeros(0, np.int64)
        return z, z, z, z
    start = np.r_[True, beam[1:] != beam[:-1]]
    group = np.cumsum(start) - 1
    starts = np.flatnonzero(start)
    rank = np.arange(n) - starts[group]
    count = np.diff(np.r_[starts, n])[group]
    return rank, count, group, starts


class LidarRangeSensor:
    """A LIDAR in a scene as a :class:`uasim.flightsim.protocols.RangeSensor` (duck-typed).

    ``sense(world_from_body, t_s, rng)`` returns a ``RangeScan`` with the sensor origin, the returned
    points (world frame) followed by the ``range_max_m`` points of pulses that returned nothing, and
    ``hit`` telling them apart. With ``detailed=True`` (a recorded flight) its ``attributes`` carry
    each return's ``intensity``, ``ring``, ``t_s`` (s from the scan start), ``return_number`` and
    ``instance_id``, the full echo model's; the points, and so the flight, are the same.
    """

    def __init__(self, scene, config: LidarConfig, *, detailed: bool = False):
        self.scene = scene
        self.config = config
        self.lidar = Lidar(config)
        self.name = config.name
        self.mass_kg = config.mass_kg
        self.power_w = config.power_w
        self.range_max_m = config.range_max_m
        self.rate_hz = config.rate_hz
        self.detailed = bool(detailed)
        # No realism configured: one exact ray per pulse and every hit returned (the lean path of sense).
        self._exact = (config.noise_stddev_m == 0 and config.dropout_rate == 0 and config.min_return_intensity == 0
                       and len(self.lidar._pattern(0.0).energy) == 1)

    def _sense_exact(self, world_from_body: np.ndarray, t_s: float, rng: np.random.Generator):
        """``(origin_w, endpoints_w, hit, attributes)`` of :meth:`sense` for a LIDAR without realism at a
        fixed pose: cast, then the hit points on each beam and the range_max points of the others (and,
        ``detailed``, the returns' attributes; else {}). The same arrays as the full scan gives; None
        when the pose is not a rotation (the full scan handles it)."""
        from uasim.scenes.raycast import is_rotation, unit_rays

        if not isinstance(rng, np.random.Generator):
            raise InputError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        cfg, lidar, scene = self.config, self.lidar, self.scene
        pat = lidar._pattern(check_finite("t0_s", t_s))
        w_from_s = lidar._world_from_sensor(world_from_body, pat.unique_t_s)  # checks the pose
        rot, org = w_from_s[:3, :3], w_from_s[:3, 3]
        if not is_rotation(rot):
            return None
        rays = unit_rays(pat.rays_s, rot, org - scene.raw_offset_m)
        hits = scene.cast_unit_rays(rays, range_max_m=cfg.range_max_m, origins_w=org, raw_frame=True)
        echoes = self._exact_echoes(hits, pat) if self.detailed else None  # before a Hits field is read
        if self.detailed and echoes is None:
            return None
        endpoints, hit = _lean_endpoints_kernel(
            hits.t_m, np.float32(cfg.range_min_m), float(cfg.range_max_m), pat.directions_s, np.ascontiguousarray(rot),
            np.ascontiguousarray(org))
        if echoes is None:
            return org.copy(), endpoints, hit, {}
        if len(echoes["beam"]) != int(np.count_nonzero(hit)):  # the kernel lists the hits first, in beam order
            return None
        beam = echoes.pop("beam")
        return org.copy(), endpoints, hit, {**echoes, "ring": pat.ring[beam], "t_s": pat.t_offsets_s[beam]}

    def _exact_echoes(self, hits, pat) -> dict | None:
        """The returns of a scan without realism from the cast :meth:`_sense_exact` made: the echo kernel
        the full scan runs, on the same answer (so the same values), one per beam that hit, in beam
        order, as the hit points are. None when Open3D's raw answer is not at hand (the full scan then)."""
        from uasim.scenes.raycast import _RawCast

        if not isinstance(hits._raw, _RawCast):
            return None
        _, beam, _, energy, rank, _, instance_id, _ = self.lidar._returns_fused(hits, len(pat.directions_s), pat.energy)
        return {"beam": beam, "intensity": energy, "return_number": (rank + 1).astype(np.uint8),
                "instance_id": instance_id}

    def sense(self, world_from_body: np.ndarray, t_s: float, rng: np.random.Generator):
        from uasim.flightsim.protocols import RangeScan

        if self._exact and isinstance(world_from_body, np.ndarray):
            lean = self._sense_exact(world_from_body, t_s, rng)
            if lean is not None:
                return RangeScan(origin_w=lean[0], endpoints_w=lean[1], hit=lean[2], attributes=lean[3])
        res = self.lidar._run(self.scene, world_from_body, t0_s=t_s, rng=rng, want_misses=True)
        cloud = res.cloud
        endpoints = np.concatenate([cloud.xyz, res.miss_endpoints_w])
        hit = np.r_[np.ones(len(cloud), bool), np.zeros(len(res.miss_endpoints_w), bool)]
        attributes = {}
        if self.detailed:
            attributes = {"intensity": cloud.intensity, "ring": cloud.ring, "t_s": cloud.t_s,
                          "return_number": cloud.return_number, "instance_id": cloud.instance_id}
        return RangeScan(origin_w=res.origin_w, endpoints_w=endpoints, hit=hit, attributes=attributes)


# ----------------------------------------------------------------------------------------------------
# Numba kernels for the scan path. Each reproduces, float32 operation for float32 operation,
# the numpy reference (Lidar._returns_numpy and rays_from_pose): sums in numpy's order (row by row
# below 8 sub-rays, numpy's pairwise blocks of 8 from 8 on, ``a[0] + pairwise(a[1:])`` as
# ``np.add.reduceat`` sums a segment), so echo ranges and intensities keep their bytes.

_MODE_CODES = {"first": 0, "last": 1, "strongest": 2, "all": 3}


@numba.njit(cache=NUMBA_CACHE, nogil=True)
def _pairwise_f32(a, start, n):  # pragma: no cover - compiled
    """numpy's float32 pairwise sum of ``a[start:start + n]`` (n <= 128: one block)."""
    if n < 8:
        res = np.float32(0.0)
        for i in range(n):
            res += a[start + i]
        return res
    r0, r1, r2, r3 = a[start], a[start + 1], a[start + 2], a[start + 3]
    r4, r5, r6, r7 = a[start + 4], a[start + 5], a[start + 6], a[start + 7]
    i = 8
    stop = n - n % 8
    while i < stop:
        r0 += a[start + i]
        r1 += a[start + i + 1]
        r2 += a[start + i + 2]
        r3 += a[start + i + 3]
        r4 += a[start + i + 4]
        r5 += a[start + i + 5]
        r6 += a[start + i + 6]
        r7 += a[start + i + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += a[start + i]
        i += 1
    return res


@numba.njit(cache=NUMBA_CACHE, nogil=True)
def _column_sum_f32(a, n):  # pragma: no cover - compiled
    """``_sum_rows`` of one pulse: ``a[:n]`` added in numpy's order for an (n, B) column sum."""
    if n < 8:
        res = a[0]
        for i in range(1, n):
            res += a[i]
        return res
    return _pairwise_f32(a, 0, n)


@numba.njit(cache=NUMBA_CACHE, nogil=True)
def _segment_sum_f32(a, start, n):  # pragma: no cover - compiled
    """``np.add.reduceat`` of one float32 segment: its first value plus numpy's pairwise sum of the rest."""
    if n == 1:
        return a[start]
    return a[start] + _pairwise_f32(a, start + 1, n - 1)


WAVEFORM_BINS = 8192  # most range bins of one pulse's waveform (bins widen for pulses spread further)


@numba.njit(cache=NUMBA_CACHE, nogil=True, error_model="numpy")
def _waveform_regions(rs, es, cs, m, sigma, cell_rad, res, wave, starts):  # pragma: no cover - compiled
    """Split the ``m`` range-sorted sub-ray returns of one pulse into echoes by its waveform.

    ``rs`` ranges (m, sorted), ``es`` received energies, ``cs`` |cos incidence|. The waveform is the
    sum of one Gaussian per sub-ray, weighted by its energy: the pulse (standard deviation ``sigma``,
    m) widened by the spread of ranges over the sub-ray's footprint cell, ``W = r * cell_rad *
    tan(theta)``, with a standard deviation of ``W / 2``, so that a few sub-rays stand for a
    continuous surface: Gaussians of that width spaced W apart add up flat (0.7 % ripple), as the
    abutting cells do, where the cells' own standard deviation ``W / sqrt(12)`` would leave a 19 %
    ripple, enough to split a grazing surface into false echoes. It is
    sampled every ``sigma / 4`` (wider when the pulse spreads over more than ``WAVEFORM_BINS`` bins)
    and each Gaussian cut at 4 of its sigmas. A bin is a peak when it carries energy and is the first maximum within ``res`` (the
    resolvable distance) on either side, so peaks lie more than ``res`` apart. The echoes' borders
    are the first minima of the waveform between neighbouring peaks; each sub-ray belongs to the
    echo its range falls in. Writes the index (into the sorted returns) where each echo starts to
    ``starts`` and returns their number (1 when no sub-ray carries energy).
    """
    starts[0] = 0
    widest = sigma
    for k in range(m):  # each sub-ray's sigma, kept in cs (cs is a scratch copy)
        c = cs[k]
        if c < 0.01:
            c = 0.01
        tan_inc = math.sqrt(max(0.0, 1.0 - c * c)) / c
        width = rs[k] * cell_rad * tan_inc
        cs[k] = math.sqrt(sigma * sigma + width * width / 4.0)
        if cs[k] > widest:
            widest = cs[k]
    lo = rs[0] - 4.0 * widest
    span = rs[m - 1] + 4.0 * widest - lo
    h = sigma / 4.0
    if span / h > len(wave) - 1:
        h = span / (len(wave) - 1)
    nb = int(span / h) + 1
    if nb > len(wave):
        nb = len(wave)
    for i in range(nb):
        wave[i] = 0.0
    for k in range(m):
        e = es[k]
        if e <= 0.0:
            continue
        sk = cs[k]
        reach = 4.0 * sk / h
        c = (rs[k] - lo) / h
        i0 = int(c - reach)
        i1 = int(c + reach) + 1
        if i0 < 0:
            i0 = 0
        if i1 > nb - 1:
            i1 = nb - 1
        for i in range(i0, i1 + 1):
            x = (i - c) * h / sk
            wave[i] += e / sk * math.exp(-0.5 * x * x)
    win = int(math.ceil(res / h))
    n_regions = 1
    prev = -1
    k = 0
    for i in range(nb):
        w = wave[i]
        if w <= 0.0:
            continue
        peak = True
        for j in range(max(0, i - win), i):
            if wave[j] >= w:
                peak = False
                break
        if peak:
            for j in range(i + 1, min(nb, i + win + 1)):
                if wave[j] > w:
                    peak = False
                    break
        if not peak:
            continue
        if prev >= 0:  # the border: the first minimum between the previous peak and this one
            v = prev
            for j in range(prev + 1, i + 1):
                if wave[j] < wave[v]:
                    v = j
            border = lo + v * h
            while k < m and rs[k] <= border:
                k += 1
            if k < m and k > starts[n_regions - 1]:  # the current echo holds sub-rays: start the next
                starts[n_regions] = k
                n_regions += 1
        prev = i
    return n_regions


@numba.njit(cache=NUMBA_CACHE, nogil=True, error_model="numpy")
def _returns_kernel(t_raw, range_min, range_max, prim, normals, rays, refl_tab, inst_tab, cls_tab, sub_energy,
                    n_beams, ref_m, sigma_m, cell_rad, res_m, min_intensity, mode, max_returns):  # pragma: no cover
    """Echoes of every pulse from one cast's Open3D answer, detected and selected.

    ``t_raw``: Open3D's float32 ``t_hit`` (inf on a miss); a sub-ray counts where ``range_min <= t <=
    range_max`` (float32). Rays are sub-ray-major (ray = s * n_beams + pulse). Per returned point, in
    (pulse, range) order: strongest sub-ray, pulse, range (float32), intensity (float32), rank, echo
    count, instance id, class id. See Lidar._returns_numpy, which this reproduces.

    A pulse whose sub-ray energies add up to less than ``min_intensity`` is dropped before its
    echoes are formed: an echo's energy is a float32 sum of some of those (non-negative) energies,
    at most n_sub float32 roundings (under 61 * 6e-8) above their exact sum, so no echo of such a
    pulse could pass detection; the 1e-4 margin covers the roundings.
    """
    n_sub = len(sub_energy)
    out_ray = np.empty(len(t_raw), np.int64)
    out_beam = np.empty(len(t_raw), np.int64)
    out_range = np.empty(len(t_raw), np.float32)
    out_energy = np.empty(len(t_raw), np.float32)
    out_rank = np.empty(len(t_raw), np.int64)
    out_count = np.empty(len(t_raw), np.int64)
    tv = np.empty(n_sub, np.float32)  # range of each sub-ray, inf where no valid hit
    ev = np.empty(n_sub, np.float32)  # received energy of each sub-ray
    wv = np.empty(n_sub, np.float32)  # range x energy
    order = np.empty(n_sub, np.int64)
    ers = np.empty(n_sub, np.float32)  # sorted energies, products
    wrs = np.empty(n_sub, np.float32)
    e_ray = np.empty(n_sub, np.int64)  # per echo of the pulse
    e_range = np.empty(n_sub, np.float32)
    rs_sorted = np.empty(n_sub, np.float64)  # sorted ranges, energies and |cos|, for the waveform
    es_sorted = np.empty(n_sub, np.float64)
    cs_sorted = np.empty(n_sub, np.float64)
    cv = np.empty(n_sub, np.float32)  # |cos incidence| of each sub-ray
    region = np.empty(n_sub + 1, np.int64)
    wave = np.empty(WAVEFORM_BINS, np.float64)
    single_span = np.float32(2.0 * sigma_m)
    e_energy = np.empty(n_sub, np.float32)
    inf = np.float32(np.inf)
    one_f = np.float32(1.0)
    zero_f = np.float32(0.0)
    n_out = 0
    for b in range(n_beams):
        for s in range(n_sub):  # a pulse into open sky returns nothing: skip it at once
            r = t_raw[s * n_beams + b]
            if r >= range_min and r <= range_max and r < inf:
                break
        else:
            continue
        a0, a1, a2 = rays[b, 3], rays[b, 4], rays[b, 5]  # the beam axis (sub-ray 0): its incidence
        near = inf
        far = zero_f
        total = 0.0
        for s in range(n_sub):
            i = s * n_beams + b
            r = t_raw[i]
            if not (r >= range_min and r <= range_max and r < inf):  # no valid hit: no range, no energy
                tv[s] = inf
                ev[s] = zero_f
                wv[s] = zero_f
                continue
            tri = prim[i]  # a valid ray hit a triangle
            dot = normals[i, 0] * a0 + normals[i, 1] * a1 + normals[i, 2] * a2
            gain = ref_m / r
            gain = gain * gain
            if gain > one_f:
                gain = one_f
            e = refl_tab[tri] * abs(dot)
            cv[s] = abs(dot)
            e = e * gain
            if n_sub > 1:
                e = e * sub_energy[s]
            tv[s] = r
            ev[s] = e
            wv[s] = r * e
            total += e
            if r < near:
                near = r
            if r > far:
                far = r
        if min_intensity > zero_f and total * (1.0 + 1e-4) < min_intensity:
            continue  # too weak for any of its echoes to be detected (see above)
        n_echo = 0
        if n_sub == 1:  # one ray per pulse: its own range and energy
            e_ray[0] = b
            e_range[0] = tv[0]
            e_energy[0] = ev[0]
            n_echo = 1
        elif far - near < single_span:  # within 2 sigma the waveform has one peak: sums over the sub-rays
            energy = _column_sum_f32(ev, n_sub)
            wsum = _column_sum_f32(wv, n_sub)
            best = 0
            if energy > zero_f:
                top = ev[0]
                for s in range(1, n_sub):
                    if ev[s] > top:
                        top = ev[s]
                        best = s
                e_range[0] = wsum / energy
            else:  # no energy: the nearest range, the first sub-ray that hit
                for s in range(n_sub):
                    if tv[s] < inf:
                        best = s
                        break
                e_range[0] = near
            e_ray[0] = best * n_beams + b
            e_energy[0] = energy
            n_echo = 1
        else:  # hits spread wider: sort (stable), split where the waveform has its minima
            m = 0
            for s in range(n_sub):
                if tv[s] < inf:
                    k = m
                    while k > 0 and tv[order[k - 1]] > tv[s]:
                        order[k] = order[k - 1]
                        k -= 1
                    order[k] = s
                    m += 1
            for k in range(m):
                s = order[k]
                ers[k] = ev[s]
                wrs[k] = ev[s] * tv[s]
                rs_sorted[k] = tv[s]
                es_sorted[k] = ev[s]
                cs_sorted[k] = cv[s]
            n_regions = _waveform_regions(rs_sorted, es_sorted, cs_sorted, m, sigma_m, cell_rad, res_m, wave, region)
            region[n_regions] = m
            g0 = 0
            for q_region in range(n_regions):
                k = region[q_region + 1]
                n_g = k - g0
                energy = _segment_sum_f32(ers, g0, n_g)
                wsum = _segment_sum_f32(wrs, g0, n_g)
                best = g0
                for q in range(g0 + 1, k):
                    if ers[q] > ers[best]:
                        best = q
                e_ray[n_echo] = order[best] * n_beams + b
                e_range[n_echo] = wsum / energy if energy > zero_f else tv[order[g0]]
                e_energy[n_echo] = energy
                n_echo += 1
                g0 = k
        # detection, then the return mode
        count = 0
        for q in range(n_echo):
            if min_intensity <= zero_f or e_energy[q] >= min_intensity:
                e_ray[count] = e_ray[q]
                e_range[count] = e_range[q]
                e_energy[count] = e_energy[q]
                count += 1
        if count == 0:
            continue
        lo, hi = 0, count
        if count > 1:
            if mode == 0:  # first
                hi = 1
            elif mode == 1:  # last
                lo = count - 1
            elif mode == 2:  # strongest, the nearest among equals
                best = 0
                for q in range(1, count):
                    if e_energy[q] > e_energy[best]:
                        best = q
                lo, hi = best, best + 1
            elif count > max_returns:  # all, up to max_returns
                hi = max_returns
        for q in range(lo, hi):  # numbered among the points kept, which are what the output holds
            out_ray[n_out] = e_ray[q]
            out_beam[n_out] = b
            out_range[n_out] = e_range[q]
            out_energy[n_out] = e_energy[q]
            out_rank[n_out] = q - lo
            out_count[n_out] = hi - lo
            n_out += 1
    ray = out_ray[:n_out]
    inst = np.empty(n_out, inst_tab.dtype)
    cls = np.empty(n_out, cls_tab.dtype)
    for j in range(n_out):
        tri = prim[ray[j]]  # every returned sub-ray hit a triangle within the range window
        inst[j] = inst_tab[tri]
        cls[j] = cls_tab[tri]
    return (ray, out_beam[:n_out], out_range[:n_out], out_energy[:n_out], out_rank[:n_out], out_count[:n_out],
            inst, cls)


@numba.njit(cache=NUMBA_CACHE, nogil=True)
def _beam_points_kernel(dirs, beams, range_m, rot, origin, out, row0):  # pragma: no cover - compiled
    """``out[row0 + k] = rot @ dirs[beams[k]] * range_m[k] + origin``: world points on beam axes.

    ``dirs`` (B, 3) float64 unit sensor-frame directions, ``beams`` (M,) int, ``range_m`` (M,) float64
    metres, ``rot`` (3, 3) world from sensor, ``origin`` (3,) metres; ``out`` (K, 3) float64."""
    for k in range(len(beams)):
        b = beams[k]
        d0, d1, d2 = dirs[b, 0], dirs[b, 1], dirs[b, 2]
        r = range_m[k]
        for i in range(3):
            out[row0 + k, i] = (d0 * rot[i, 0] + d1 * rot[i, 1] + d2 * rot[i, 2]) * r + origin[i]


@numba.njit(cache=NUMBA_CACHE, nogil=True)
def _moving_beam_points_kernel(dirs, beams, range_m, pose_index, rot, origin, out):  # pragma: no cover - compiled
    """:func:`_beam_points_kernel` with a pose per pulse: ``out[k] = rot[p] @ dirs[b] * range_m[k] + origin[p]``
    for ``b = beams[k]``, ``p = pose_index[b]``; ``rot`` (T, 3, 3), ``origin`` (T, 3)."""
    for k in range(len(beams)):
        b = beams[k]
        p = pose_index[b]
        d0, d1, d2 = dirs[b, 0], dirs[b, 1], dirs[b, 2]
        r = range_m[k]
        for i in range(3):
            out[k, i] = (d0 * rot[p, i, 0] + d1 * rot[p, i, 1] + d2 * rot[p, i, 2]) * r + origin[p, i]


@numba.njit(cache=NUMBA_CACHE, nogil=True)
def _lean_endpoints_kernel(t_m, range_min_m, range_max_m, dirs, rot, origin):  # pragma: no cover - compiled
    """Endpoints of a one-ray-per-pulse scan: the hits (``range_min_m <= t_m < inf``, float32 compare)
    at their range, in pulse order, then the other pulses at ``range_max_m``; and the hit flags."""
    n = len(t_m)
    returned = np.empty(n, np.int64)
    silent = np.empty(n, np.int64)
    n_hit = 0
    n_miss = 0
    for k in range(n):
        t = t_m[k]
        if t < np.inf and t >= range_min_m:
            returned[n_hit] = k
            n_hit += 1
        else:
            silent[n_miss] = k
            n_miss += 1
    out = np.empty((n, 3))
    hit_range = np.empty(n_hit)
    for k in range(n_hit):
        hit_range[k] = np.float64(t_m[returned[k]])
    _beam_points_kernel(dirs, returned[:n_hit], hit_range, rot, origin, out, 0)
    _beam_points_kernel(dirs, silent[:n_miss], np.full(n_miss, range_max_m), rot, origin, out, n_hit)
    hit = np.zeros(n, np.bool_)
    hit[:n_hit] = True
    return out, hit
