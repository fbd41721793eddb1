"""Daylight for the USD scene: the Preetham sky model baked to a lat-long map, and the sun's light.

Sky: A. J. Preetham, P. Shirley, B. Smits (1999), "A practical analytic model for daylight", Proc.
SIGGRAPH '99, 91-100, doi:10.1145/311535.311545. The luminance Y and chromaticities x, y of the clear
sky along a view direction at zenith angle theta and angle gamma from the sun follow the Perez et
al. (1993) distribution ``F(theta, gamma) = (1 + A exp(B / cos theta)) (1 + C exp(D gamma) + E cos^2 gamma)``
scaled to the zenith value, ``Y = Y_z F(theta, gamma) / F(0, theta_s)``, with coefficients linear in
the turbidity T (the paper's Appendix A.2) and the zenith luminance (kcd/m^2) and chromaticities of
its Eqs. A.3-A.5. xyY -> CIE XYZ -> linear sRGB (IEC 61966-2-1 primaries, D65).

Sun: the direct illuminance on a surface facing the sun, ``E = E_0 exp(-tau m)``, with the luminous
solar constant E_0 = 128 klux, the Kasten & Young (1989, Appl. Opt. 28:4735) air mass m and a clear-sky
luminous extinction tau = 0.1 T (T = 2.5: tau = 0.25; e.g. Darula & Kittler 2002 give 0.2-0.3 for
clear skies). Sun and sky keep their physical ratio; one exposure scale (:data:`SUN_ILLUMINANCE_UNITS`,
the sun's illuminance in the file's units) brings both to values that Blender's Cycles and other
renderers' default exposure render as a daylight frame.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["SUN_ILLUMINANCE_UNITS", "TURBIDITY", "bake_sky", "preetham_xyY", "sun_illuminance_lux",
           "sun_direction_w", "xyz_to_linear_srgb"]

TURBIDITY = 2.5  # a clear day (Preetham et al. 1999: 2 very clear .. 6 hazy)
LUMINOUS_SOLAR_CONSTANT_LUX = 128_000.0
# The sun's direct illuminance in the file's light units (UsdLux DistantLight intensity with
# normalize = true: illuminance on a surface facing the light). Chosen for the renderers' defaults:
# Blender imports a DistantLight as a sun of strength 4 x intensity W/m^2, so a 0.2-albedo floor
# under a 45 deg sun is a linear 0.2 * 6 * 0.71 / pi = 0.27, a well exposed value in Blender's AgX.
SUN_ILLUMINANCE_UNITS = 1.5

# Preetham et al. (1999), Appendix A.2: Perez coefficients (A..E) = a * T + b for Y, x and y.
_PEREZ = {
    "Y": ((0.1787, -1.4630), (-0.3554, 0.4275), (-0.0227, 5.3251), (0.1206, -2.5771), (-0.0670, 0.3703)),
    "x": ((-0.0193, -0.2592), (-0.0665, 0.0008), (-0.0004, 0.2125), (-0.0641, -0.8989), (-0.0033, 0.0452)),
    "y": ((-0.0167, -0.2608), (-0.0950, 0.0092), (-0.0079, 0.2102), (-0.0441, -1.6537), (-0.0109, 0.0529)),
}
# Zenith chromaticity: [T^2, T, 1] M [theta_s^3, theta_s^2, theta_s, 1] (Eqs. A.4, A.5).
_ZENITH_X = np.array([[0.00166, -0.00375, 0.00209, 0.0], [-0.02903, 0.06377, -0.03202, 0.00394],
                      [0.11693, -0.21196, 0.06052, 0.25886]])
_ZENITH_Y = np.array([[0.00275, -0.00610, 0.00317, 0.0], [-0.04214, 0.08970, -0.04153, 0.00516],
                      [0.15346, -0.26756, 0.06670, 0.26688]])
# CIE XYZ -> linear sRGB (IEC 61966-2-1).
_XYZ_TO_SRGB = np.array([[3.2406, -1.5372, -0.4986], [-0.9689, 1.8758, 0.0415], [0.0557, -0.2040, 1.0570]])


def sun_direction_w(azimuth_deg: float, elevation_deg: float) -> np.ndarray:
    """Unit ENU vector toward the sun; azimuth counter-clockwise from east (+x), elevation above the horizon."""
    az, el = math.radians(azimuth_deg), math.radians(elevation_deg)
    return np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])


def _perez(coeffs, cos_theta: np.ndarray, gamma: np.ndarray, turbidity: float) -> np.ndarray:
    a, b, c, d, e = (k * turbidity + m for k, m in coeffs)
    return (1.0 + a * np.exp(b / cos_theta)) * (1.0 + c * np.exp(d * gamma) + e * np.cos(gamma) ** 2)


def preetham_xyY(dirs_w: np.ndarray, sun_w: np.ndarray, turbidity: float = TURBIDITY) -> np.ndarray:
    """Sky (x, y, Y) (N, 3) along unit directions ``dirs_w`` (N, 3) for a sun along unit ``sun_w``;
    Y in cd/m^2. Directions below the horizon get the horizon's value (theta clamped to 89.9 deg)."""
    d = np.asarray(dirs_w, np.float64).reshape(-1, 3)
    s = np.asarray(sun_w, np.float64)
    theta_s = math.acos(min(max(s[2], -1.0), 1.0))
    cos_theta = np.maximum(d[:, 2], math.cos(math.radians(89.9)))
    gamma = np.arccos(np.clip(d @ s, -1.0, 1.0))
    t = turbidity
    chi = (4.0 / 9.0 - t / 120.0) * (math.pi - 2.0 * theta_s)
    zenith_y_kcd = (4.0453 * t - 4.9710) * math.tan(chi) - 0.2155 * t + 2.4192
    powers_t = np.array([t * t, t, 1.0])
    powers_s = np.array([theta_s**3, theta_s**2, theta_s, 1.0])
    zenith = {"x": powers_t @ _ZENITH_X @ powers_s, "y": powers_t @ _ZENITH_Y @ powers_s, "Y": 1000.0 * zenith_y_kcd}
    one, ts = np.array([1.0]), np.array([theta_s])
    out = np.empty((len(d), 3))
    for k, name in enumerate(("x", "y", "Y")):
        ratio = _perez(_PEREZ[name], cos_theta, gamma, t) / _perez(_PEREZ[name], one, ts, t)[0]
        out[:, k] = zenith[name] * ratio
    return out


def xyz_to_linear_srgb(xyY: np.ndarray) -> np.ndarray:
    """Linear sRGB (N, 3) of CIE (x, y, Y) rows (N, 3), in the unit of Y."""
    x, y, big_y = xyY[:, 0], xyY[:, 1], xyY[:, 2]
    xyz = np.stack([x / y * big_y, big_y, (1.0 - x - y) / y * big_y], axis=1)
    return xyz @ _XYZ_TO_SRGB.T


def sun_illuminance_lux(elevation_deg: float, turbidity: float = TURBIDITY) -> float:
    """Direct illuminance (lux) on a surface facing the sun at this elevation (see the module docstring)."""
    h = max(elevation_deg, 0.0)
    m = 1.0 / (math.sin(math.radians(h)) + 0.50572 * (h + 6.07995) ** -1.6364)
    return LUMINOUS_SOLAR_CONSTANT_LUX * math.exp(-0.1 * turbidity * m)


def latlong_directions(width_px: int, height_px: int) -> np.ndarray:
    """Unit ENU directions (H, W, 3) of a lat-long map's pixel centres: row 0 the zenith, column
    ``i`` at azimuth ``pi - 2 pi (i + 0.5) / W`` counter-clockwise from +x (+x at the map's centre,
    +y at the left quarter), the layout Blender's equirectangular environment uses."""
    az = math.pi - 2.0 * math.pi * (np.arange(width_px) + 0.5) / width_px
    el = 0.5 * math.pi - math.pi * (np.arange(height_px) + 0.5) / height_px
    az, el = np.meshgrid(az, el)
    return np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=-1)


def bake_sky(sun_w: np.ndarray, *, width_px: int = 512, height_px: int = 256, turbidity: float = TURBIDITY,
             ground_albedo: float = 0.15) -> tuple[np.ndarray, float, float]:
    """The sky as a lat-long map: (linear RGB (H, W, 3) scaled to max 1, the scale in the file's light
    units (radiance = map x scale), and the sky's diffuse illuminance on a horizontal surface in the
    same units). Below the horizon: the light a ``ground_albedo`` Lambertian ground reflects of sun and
    sky, ``albedo (E_sun_h + E_sky_h) / pi``, grey."""
    sun_w = np.asarray(sun_w, np.float64) / np.linalg.norm(sun_w)
    elevation_deg = math.degrees(math.asin(sun_w[2]))
    dirs = latlong_directions(width_px, height_px)
    rgb_cd = xyz_to_linear_srgb(preetham_xyY(dirs.reshape(-1, 3), sun_w, turbidity)).reshape(dirs.shape)
    rgb_cd = np.maximum(rgb_cd, 0.0)
    units_per_lux = SUN_ILLUMINANCE_UNITS / sun_illuminance_lux(elevation_deg, turbidity)
    radiance = rgb_cd * units_per_lux
    # Horizontal illuminance of the sky: sum of L cos(theta) dOmega over the upper rows.
    el = 0.5 * math.pi - math.pi * (np.arange(height_px) + 0.5) / height_px
    d_omega = (2.0 * math.pi / width_px) * (math.pi / height_px) * np.cos(el)  # per pixel of each row
    up = el > 0
    lum = radiance @ np.array([0.2126, 0.7152, 0.0722])
    sky_h = float(np.sum(lum[up] * (np.sin(el[up]) * d_omega[up])[:, None]))
    ground = ground_albedo * (SUN_ILLUMINANCE_UNITS * sun_w[2] + sky_h) / math.pi
    radiance[~up] = ground
    scale = float(radiance.max())
    return radiance / scale, scale, sky_h
