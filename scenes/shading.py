"""Photoreal-style shading of ray-cast camera images: textures, sun and sky light, shadows, haze, tone map.

The model, per pixel, in linear RGB (radiance relative to a white Lambertian surface under a high sun):

- surface colour: the material's albedo, tinted per tree (a deterministic hash of the instance id),
  with a procedural bark texture (vertical streaks and cracks through the UVs), a leafy foliage
  texture (3-D noise of the world position at two scales, with bumped normals for leafy light and
  shade) and a ground texture (litter, moss patches, twigs); a crown darkens toward its base
  (self-shading) when the scene has a tree table;
- direct sun: Lambert ``max(n . s, 0)`` times the shadow ray's visibility, the sun's colour reddened
  with air mass (Kasten & Young 1989 air mass; Rayleigh optical depths after Bucholtz 1995, Appl.
  Opt. 34(15):2765, plus a grey aerosol depth); foliage also transmits a little light (leaves are
  translucent);
- ambient: a hemispherical sky term ``E_sky (1 + n_z) / 2`` and a ground bounce ``E_gnd (1 - n_z) / 2``;
- sky for misses: a gradient from the horizon colour to the zenith colour, brighter toward the sun
  (a forward-scattering glow), with an optional sun disk of 0.53 deg apparent diameter;
- distance haze: Koschmieder's law, transmittance ``exp(-3.912 r / V)`` for meteorological
  visibility V, toward the sky's colour just above the horizon in the ray's azimuth;
- tone mapping: exposure ``2^ev``, the ACES filmic curve fit of Narkowicz (2015, "ACES Filmic Tone
  Mapping Curve"), then the sRGB transfer function of IEC 61966-2-1, applied through a lookup table.

Textures depend only on world position, UV and instance id, never on a random stream: a surface looks
the same from every viewpoint (as multi-view reconstruction needs) and frames are reproducible. The
noise is baked once into small periodic textures (value noise with an integer hash), stored at 8-bit
levels like a texture map. A camera frame in full mode is shaded by fused per-pixel numba kernels
(bilinear/trilinear lookups in the baked arrays, then light, haze and tone map straight into the
uint8 image; see "fused per-pixel kernels" below); the numpy path (lookups through ``cv2.remap``)
is the reference they are tested against and serves the public per-array functions
(:func:`texture2`, :func:`textured_albedo`, ...).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from uasim.errors import InputError
from uasim.forestgen.textures import (BARK_V_TEXELS, GROUND_COARSE_PER_M, GROUND_FINE_OFFSET, GROUND_FINE_PER_M,
                                       bake_noise as _bake, bark_factor, ground_colour, ground_terms,
                                       hash01 as _hash01, noise2, noise3)
from uasim.forestgen.textures import smoothstep as _smoothstep

__all__ = [
    "KINDS",
    "Lighting",
    "apply_haze",
    "crown_height_fraction",
    "lighting_from_config",
    "material_kinds",
    "render_rgb",
    "shadow_rays",
    "sky_radiance",
    "solar_direction_w",
    "srgb_encode",
    "sun_direction_w",
    "sun_transmittance",
    "texture2",
    "texture3",
    "textured_albedo",
    "tone_curve",
    "tone_map",
    "tree_tint",
]

KINDS = ("plain", "bark", "foliage", "ground")
_PLAIN, _BARK, _FOLIAGE, _GROUND = range(4)
_KIND_WORDS = {
    _BARK: ("bark", "trunk", "wood", "branch", "stem"),
    _FOLIAGE: ("foliage", "leaf", "leaves", "crown", "needle", "canopy"),
    _GROUND: ("ground", "terrain", "soil", "grass", "floor"),
}

# Sky colours, linear RGB: a clear day sky, saturated blue overhead, paler toward the horizon;
# magnitudes relative to the direct sun's irradiance of 1 on a surface facing it.
_ZENITH = np.array([0.10, 0.20, 0.48], np.float32)
_HORIZON = np.array([0.42, 0.52, 0.64], np.float32)
_SKY_IRRADIANCE = np.array([0.17, 0.22, 0.32], np.float32)  # hemispherical sky light, horizontal surface
_GROUND_ALBEDO_BOUNCE = 0.04  # mean forest-floor albedo x view factor for light bounced upward
_SUN_ANGULAR_RADIUS_RAD = math.radians(0.53 / 2.0)  # the sun's mean apparent diameter, 0.53 deg
_KOSCHMIEDER = 3.912  # -ln(0.02): a 2 % contrast threshold defines the meteorological visibility
# Exposure that puts a sunlit mid-grey forest floor near the middle of the sRGB range (the automatic
# exposure a camera would pick); exposure_ev adds to it.
_BASE_EV = 0.7
_FOLIAGE_TRANSMISSION = 0.2  # fraction of sunlight a leaf layer passes (diffuse leaf transmittance)
# Foliage ambient gain: a crown's leaves scatter light among themselves (canopy multiple scattering)
_FOLIAGE_AMBIENT = 1.6


@dataclass(frozen=True)
class Lighting:
    """Illumination and rendering options.

    sun_direction_w: unit ENU vector toward the sun. haze_visibility_m: meteorological visibility,
    metres (0 = no haze). exposure_ev: exposure compensation, stops. sun_disk: draw the sun.
    mode: ``"full"`` or ``"flat"`` (material albedo only, no light: the unshaded "before" image).
    shadow_max_m: longest shadow ray, metres (occluders farther toward the sun are ignored).
    """

    sun_direction_w: tuple[float, float, float]
    haze_visibility_m: float = 4000.0
    exposure_ev: float = 0.0
    sun_disk: bool = True
    mode: str = "full"
    shadow_max_m: float = 1000.0

    def __post_init__(self) -> None:
        s = np.asarray(self.sun_direction_w, dtype=float)
        if s.shape != (3,) or not np.all(np.isfinite(s)) or np.linalg.norm(s) == 0:
            raise InputError(f"sun_direction_w must be a non-zero 3-vector, got {self.sun_direction_w!r}")
        object.__setattr__(self, "sun_direction_w", tuple(float(v) for v in s / np.linalg.norm(s)))
        if self.mode not in ("full", "flat"):
            raise InputError(f"unknown shading mode {self.mode!r}; choose one of: full, flat")

    @property
    def sun(self) -> np.ndarray:
        return np.asarray(self.sun_direction_w)

    @property
    def sun_elevation_rad(self) -> float:
        return math.asin(max(-1.0, min(1.0, self.sun_direction_w[2])))


def lighting_from_config(config) -> Lighting:
    """The :class:`Lighting` of a :class:`uasim.scenes.camera.CameraConfig`."""
    return Lighting(
        sun_direction_w=tuple(config.sun_direction_w()),
        haze_visibility_m=config.haze_visibility_m,
        exposure_ev=config.exposure_ev,
        sun_disk=config.sun_disk,
        mode=config.shading_mode,
        shadow_max_m=max(1000.0, float(config.range_max_m)),
    )


# ---- the sun and the sky ------------------------------------------------------------------------


def sun_direction_w(azimuth_deg: float, elevation_deg: float) -> np.ndarray:
    """Unit ENU vector toward the sun; azimuth counter-clockwise from +x (east), elevation up, degrees."""
    az, el = math.radians(azimuth_deg), math.radians(elevation_deg)
    return np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])


def solar_direction_w(time_of_day_h: float, latitude_deg: float, day_of_year: int) -> np.ndarray:
    """Unit ENU vector toward the sun at local apparent solar time ``time_of_day_h`` (hours).

    Declination by Cooper (1969, Solar Energy 12:333): ``23.45 deg sin(360 deg (284 + n) / 365)``;
    hour angle ``15 deg (t - 12)``; the sun's unit vector in the local east-north-up frame is then
    ``(-cos d sin H, sin d cos phi - cos d cos H sin phi, sin d sin phi + cos d cos H cos phi)``
    (Duffie & Beckman, "Solar Engineering of Thermal Processes", 4th ed., 2013, sec. 1.6).
    """
    decl = math.radians(23.45) * math.sin(math.radians(360.0 * (284 + day_of_year) / 365.0))
    hour = math.radians(15.0 * (time_of_day_h - 12.0))
    lat = math.radians(latitude_deg)
    east = -math.cos(decl) * math.sin(hour)
    north = math.sin(decl) * math.cos(lat) - math.cos(decl) * math.cos(hour) * math.sin(lat)
    up = math.sin(decl) * math.sin(lat) + math.cos(decl) * math.cos(hour) * math.cos(lat)
    v = np.array([east, north, up])
    return v / np.linalg.norm(v)


# Rayleigh optical depth of the whole atmosphere at 680, 550 and 440 nm (Bucholtz 1995 power-law fit
# tau_R ~ 0.0088 lambda_um^-4.05) and a grey aerosol depth of a clear continental day.
_TAU = 0.0088 * np.array([0.68, 0.55, 0.44]) ** -4.05 + 0.10


def sun_transmittance(elevation_rad: float) -> np.ndarray:
    """RGB fraction of sunlight crossing the atmosphere at this elevation, relative to the zenith sun.

    Air mass of Kasten & Young (1989, Appl. Opt. 28(22):4735):
    ``m = 1 / (sin h + 0.50572 (h_deg + 6.07995)^-1.6364)``. 0 once the sun is 1 deg below the horizon.
    """
    h_deg = math.degrees(elevation_rad)
    if h_deg <= -1.0:
        return np.zeros(3)
    h = max(h_deg, 0.0)
    m = 1.0 / (math.sin(math.radians(h)) + 0.50572 * (h + 6.07995) ** -1.6364)
    fade = min(1.0, (h_deg + 1.0) / 2.0)  # the disc sets over about 1 deg
    return fade * np.exp(-_TAU * (m - 1.0))


def _daylight(elevation_rad: float) -> float:
    """Sky brightness factor: 1 by day, falling through civil twilight (sun 6 deg below the horizon)."""
    x = min(max((math.degrees(elevation_rad) + 6.0) / 16.0, 0.0), 1.0)
    return 0.03 + 0.97 * x * x * (3 - 2 * x)


def _sky_terms(lighting: Lighting) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """(sun colour, horizon colour, zenith colour, daylight factor) for this sun."""
    el = lighting.sun_elevation_rad
    sun_rgb = sun_transmittance(el).astype(np.float32)
    day = _daylight(el)
    warm = 0.5 * (1.0 - min(1.0, max(el, 0.0) / math.radians(25.0)))  # low sun: a warmer horizon
    tone = sun_rgb / max(float(sun_rgb.max()), 1e-6)
    horizon = (_HORIZON * (1.0 - warm) + warm * 0.8 * tone * _HORIZON.max()) * day
    return sun_rgb, horizon.astype(np.float32), (_ZENITH * day).astype(np.float32), day


def sky_radiance(dirs_w: np.ndarray, lighting: Lighting, *, disk: bool | None = None) -> np.ndarray:
    """Linear RGB sky radiance (N, 3) float32 seen along unit view directions ``dirs_w`` (N, 3)."""
    d = np.asarray(dirs_w, dtype=np.float32).reshape(-1, 3)
    s = lighting.sun.astype(np.float32)
    sun_rgb, horizon, zenith, _ = _sky_terms(lighting)
    t = np.sqrt(np.clip(d[:, 2], 0.0, 1.0))[:, None]
    base = horizon + t * (zenith - horizon)
    # Below the horizon (seen only where no terrain is hit): a darker haze of the horizon colour.
    below = np.sqrt(np.clip(-d[:, 2], 0.0, 1.0))[:, None]
    base *= 1.0 - 0.5 * below
    cos_g = d[:, 0] * s[0] + d[:, 1] * s[1] + d[:, 2] * s[2]  # not d @ s: BLAS threads would wake
    np.clip(cos_g, 0.0, 1.0, out=cos_g)
    c2 = cos_g * cos_g
    c8 = c2 * c2
    c8 *= c8
    c64 = c8 * c8
    c64 *= c64
    c64 *= c64
    glow = 0.45 * c8 + 0.9 * c64
    out = base + glow[:, None] * (sun_rgb * (1.0 - 0.6 * t))
    if lighting.sun_disk if disk is None else disk:
        in_disk = cos_g >= math.cos(_SUN_ANGULAR_RADIUS_RAD)
        out[in_disk] += 40.0 * sun_rgb
    return out


# ---- procedural noise textures ------------------------------------------------------------------


_T2 = 256  # 2-D texture side (texels)
_T3 = 64  # 3-D texture side (texels)
_T3_TILE = _T3 + 1  # atlas tile: one slice plus a wrapped border column and row
_T3_COLS = 8  # atlas: 8 x 8 tiles of slices


_texture2 = noise2  # the baked 2-D noise, indexed [row y, column x] (see uasim.forestgen.textures)


@functools.lru_cache(maxsize=None)
def _texture2_u8() -> np.ndarray:
    """:func:`_texture2` as its uint8 levels (256 KB), for the kernels."""
    tex = np.round(_texture2() * np.float32(255.0)).astype(np.uint8)
    tex.setflags(write=False)
    return tex


_texture3 = noise3  # the baked 3-D noise, indexed [x, y, z]: the numpy path's atlas and the kernels' copy


@functools.lru_cache(maxsize=None)
def _texture3_atlas() -> np.ndarray:
    tex = _texture3()
    atlas = np.zeros((_T3_COLS * _T3_TILE, _T3_COLS * _T3_TILE, 4), np.float32)
    wrap = np.arange(_T3_TILE) % _T3
    for z in range(_T3):  # 64 slices, once per process
        r, c = divmod(z, _T3_COLS)
        sl = tex[:, :, z].transpose(1, 0, 2)  # rows = y, columns = x
        atlas[r * _T3_TILE:(r + 1) * _T3_TILE, c * _T3_TILE:(c + 1) * _T3_TILE] = sl[wrap][:, wrap]
    atlas.setflags(write=False)
    return atlas


def _remap(tex: np.ndarray, map_x: np.ndarray, map_y: np.ndarray, border: int) -> np.ndarray:
    """Bilinear samples (N, C) of ``tex`` at float32 pixel coordinates (N,) via one cv2.remap call."""
    import cv2

    n = len(map_x)
    if n == 0:
        return np.zeros((0, tex.shape[-1]), np.float32)
    width = 1024
    rows = -(-n // width)
    mx = np.zeros(rows * width, np.float32)
    my = np.zeros(rows * width, np.float32)
    mx[:n] = map_x
    my[:n] = map_y
    out = cv2.remap(tex, mx.reshape(rows, width), my.reshape(rows, width), cv2.INTER_LINEAR, borderMode=border)
    return out.reshape(-1, tex.shape[-1])[:n]


def _wrap(x: np.ndarray, period: float) -> np.ndarray:
    """``np.mod(x, period)`` for float32 x and a power-of-two period (exact, and 25x faster)."""
    k = x * np.float32(1.0 / period)
    np.floor(k, out=k)
    k *= np.float32(period)
    return np.subtract(x, k, out=k)


def _tex2(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """:func:`texture2` at texel coordinates given as float32 columns x, y (N,)."""
    import cv2

    return _remap(_texture2(), _wrap(x, _T2), _wrap(y, _T2), cv2.BORDER_WRAP)


def _tex3(x: np.ndarray, y: np.ndarray, z: np.ndarray, channels=None):
    """:func:`texture3` at texel coordinates given as float32 columns x, y, z (N,).

    Returns (N, 4), or with ``channels`` a list of those channels' (N,) columns (the z blend is then
    done for them only)."""
    import cv2

    x = _wrap(x, _T3)
    y = _wrap(y, _T3)
    zf = np.floor(z)
    fz = z - zf
    z0 = zf.astype(np.int32)
    z0 &= _T3 - 1
    off_x, off_y = _atlas_offsets()
    atlas = _texture3_atlas()
    v0 = _remap(atlas, x + off_x[0].take(z0), y + off_y[0].take(z0), cv2.BORDER_REPLICATE)
    v1 = _remap(atlas, x + off_x[1].take(z0), y + off_y[1].take(z0), cv2.BORDER_REPLICATE)
    w0 = 1.0 - fz
    if channels is None:
        return v0 * w0[:, None] + v1 * fz[:, None]
    out = []
    for c in channels:
        col = v0[:, c] * w0
        col += v1[:, c] * fz
        out.append(col)
    return out


@functools.lru_cache(maxsize=None)
def _atlas_offsets() -> tuple[np.ndarray, np.ndarray]:
    """Texel offsets (x, y) of slice z and of slice z + 1 in the 3-D texture's atlas, for z = 0..63."""
    z = np.arange(_T3)
    off_x = np.stack([(z % _T3_COLS) * _T3_TILE, ((z + 1) % _T3 % _T3_COLS) * _T3_TILE]).astype(np.float32)
    off_y = np.stack([(z // _T3_COLS) * _T3_TILE, ((z + 1) % _T3 // _T3_COLS) * _T3_TILE]).astype(np.float32)
    return off_x, off_y


def texture2(p: np.ndarray) -> np.ndarray:
    """Bilinear lookup (N, 4) float32 in the baked periodic 2-D noise texture at texel coordinates p (N, 2).

    Channels (values in [0, 1], mean 0.5): 0 fbm of ~32-texel features, 1 fine (~2 texels), 2 medium
    (~8), 3 coarse (~64). The texture repeats every 256 texels.
    """
    p = np.asarray(p, dtype=np.float32)
    return _tex2(p[:, 0], p[:, 1])


def texture3(p: np.ndarray) -> np.ndarray:
    """Trilinear lookup (N, 4) float32 in the baked periodic 3-D noise texture at texel coordinates p (N, 3).

    Channels (values in [0, 1]): 0 coarse fbm (~16-texel features), 1 fine (~2), 2 and 3 medium (~8).
    The texture repeats every 64 texels. Two bilinear lookups in an atlas of z slices, blended in z.
    """
    p = np.asarray(p, dtype=np.float32)
    return _tex3(p[:, 0], p[:, 1], p[:, 2])


def tree_tint(instance_id: np.ndarray) -> np.ndarray:
    """Per-instance colour factors (N, 3) float32, a deterministic hash of the id.

    Brightness 0.75..1.25 and a yellow-green to blue-green shift of +-15 %: the spread of crown
    colours between trees of one stand.
    """
    ids = np.asarray(instance_id, dtype=np.int64)
    lo, hi = ids & 0xFFFFFFFF, ids >> 32
    r1 = _hash01(lo, hi, np.int64(1), 0x51A3)
    r2 = _hash01(lo, hi, np.int64(2), 0x51A3)
    bright = 0.75 + 0.5 * r1
    shift = 0.3 * (r2 - 0.5)
    return np.stack([bright * (1.0 + shift), bright, bright * (1.0 - shift)], axis=1).astype(np.float32)


# ---- materials and textures ---------------------------------------------------------------------


def material_kinds(names) -> np.ndarray:
    """Texture kind index (into :data:`KINDS`) for each material or class name, found by keyword."""
    out = np.zeros(len(names), np.int8)
    for i, name in enumerate(names):  # once per material, not per pixel
        low = str(name).lower()
        for kind, words in _KIND_WORDS.items():
            if any(word in low for word in words):
                out[i] = kind
                break
    return out


def textured_albedo(
    kind: np.ndarray,
    albedo: np.ndarray,
    uv: np.ndarray,
    point_w: np.ndarray,
    instance_id: np.ndarray,
    crown_height_frac: np.ndarray | None = None,
) -> np.ndarray:
    """Surface colour (N, 3) float32 in linear RGB, in [0, 1].

    kind: (N,) texture kind index (see :func:`material_kinds`); albedo: (N, 3) material albedo;
    uv: (N, 2) texture coordinates (bark: u around the trunk, v along it; NaN where none); point_w:
    (N, 3) world position, metres; instance_id: (N,) for the per-tree tint; crown_height_frac: (N,)
    height within the crown, 0 at its base and 1 at the top (NaN or None where unknown).
    """
    order, groups = _group_by_kind(np.asarray(kind))
    colour = np.ascontiguousarray(np.take(np.asarray(albedo, dtype=np.float32), order, axis=0).T)  # (3, N)
    p = np.ascontiguousarray(np.take(np.asarray(point_w, dtype=np.float32), order, axis=0).T)
    uv = None if uv is None else np.take(np.asarray(uv, dtype=np.float32), order, axis=0)
    crown = None if crown_height_frac is None else np.asarray(crown_height_frac, dtype=np.float32).take(order)
    _texture(groups, colour, p, np.asarray(instance_id).take(order),
             None if uv is None else (lambda rows: uv[rows]),
             None if crown is None else (lambda rows: crown[rows]))
    out = np.empty((len(order), 3), np.float32)
    out[order] = colour.T
    return out


_KIND_ORDER = (_PLAIN, _GROUND, _BARK, _FOLIAGE)  # bark next to foliage: the trees are one run


def _group_by_kind(kind: np.ndarray) -> tuple[np.ndarray, dict[int, slice]]:
    """A permutation that groups ``kind`` (N,) by texture kind, and each kind's slice in that order."""
    parts = [np.flatnonzero(kind == k) for k in _KIND_ORDER]
    order = np.concatenate(parts) if len(kind) else np.zeros(0, np.intp)
    groups, at = {}, 0
    for k, part in zip(_KIND_ORDER, parts):
        groups[k] = slice(at, at + len(part))
        at += len(part)
    return order, groups


def _tints(instance_id: np.ndarray) -> np.ndarray:
    """:func:`tree_tint` of many pixels (3, N): hashed once per id of their span when that is shorter."""
    ids = np.asarray(instance_id, dtype=np.int64)
    if len(ids) == 0:
        return np.zeros((3, 0), np.float32)
    lo, hi = int(ids.min()), int(ids.max())
    if hi - lo < len(ids):  # few distinct ids (a frame sees each tree at many pixels): a table of the span
        table = np.ascontiguousarray(tree_tint(np.arange(lo, hi + 1, dtype=np.int64)).T)
        return np.take(table, ids - lo, axis=1)
    return np.ascontiguousarray(tree_tint(ids).T)


def _texture(groups: dict[int, slice], colour, p, instance_id, uv_of, crown_of) -> None:
    """In place: material albedo ``colour`` (3, N) float32 -> textured surface colour in [0, 1].

    Rows are grouped by texture kind (:func:`_group_by_kind`); ``groups`` maps a kind to its slice.
    ``p`` (3, N) float32 world positions, metres; ``instance_id`` (N,); ``uv_of(rows)`` (R, 2)
    float32 uv of a slice of rows (None: no uv); ``crown_of(rows)`` (R,) crown height fractions of a
    slice of rows (None: unknown). See :func:`textured_albedo`.
    """
    bark, foliage, ground = groups[_BARK], groups[_FOLIAGE], groups[_GROUND]
    trees = slice(bark.start, foliage.stop)
    if trees.stop > trees.start:
        tint = _tints(instance_id[trees])
        n_bark = bark.stop - bark.start
        tint[:, :n_bark] = 1.0 + 0.4 * (tint[:, :n_bark] - 1.0)  # bark varies less between trees
        colour[:, trees] *= tint

    if bark.stop > bark.start:
        n_bark = bark.stop - bark.start
        uvm = uv_of(bark) if uv_of is not None else np.full((n_bark, 2), np.nan, np.float32)
        has_uv = np.isfinite(uvm).all(axis=1)
        # Streaks: 32 across the circumference (u x 256 texels, periodic like the u seam) and
        # elongated along the trunk; without UVs, anisotropic 3-D noise (fine across, coarse along z).
        if has_uv.all():
            t = _tex2(uvm[:, 0] * np.float32(_T2), uvm[:, 1] * np.float32(BARK_V_TEXELS))
        else:
            t = np.empty((n_bark, 4), np.float32)
            if has_uv.any():
                sel = np.flatnonzero(has_uv)
                t[sel] = _tex2(uvm[sel, 0] * np.float32(_T2), uvm[sel, 1] * np.float32(BARK_V_TEXELS))
            sel = np.flatnonzero(~has_uv)
            at = sel + bark.start
            t[sel] = _tex3(p[0].take(at) * np.float32(40.0), p[1].take(at) * np.float32(40.0),
                           p[2].take(at) * np.float32(3.0))
        f = bark_factor(t[:, 0], t[:, 1], t[:, 2])
        colour[:, bark] *= f

    if foliage.stop > foliage.start:
        px, py, pz = p[0, foliage], p[1, foliage], p[2, foliage]
        # clumps of about a metre (ch 0) and 15 cm detail (ch 1); leaves and needle tufts of ~5 cm (b, ch 1)
        k12, k40, o17 = np.float32(12.0), np.float32(40.0), np.float32(17.0)
        a0, a1 = _tex3(px * k12, py * k12, pz * k12, (0, 1))
        b0, b1 = _tex3(px * k40 + o17, py * k40 + o17, pz * k40 + o17, (0, 1))
        clumps = 0.6 * a0 + 0.4 * b0
        f = 0.45 + 1.1 * clumps * (0.5 + 0.5 * a1 + 0.9 * (b1 - 0.5))
        f *= 1.0 - 0.4 * _smoothstep(0.4, 0.28, clumps)  # deep holes in the crown
        tips = 0.35 * _smoothstep(0.5, 0.65, clumps)  # sun-bleached, yellower tips
        shade = None
        if crown_of is not None:
            h = crown_of(foliage)
            h = np.where(np.isfinite(h), np.clip(h, 0.0, 1.0), np.float32(1.0))
            shade = 0.5 + 0.5 * np.sqrt(h)  # self-shading toward the crown base
        for c, k in enumerate(np.array([0.5, 0.2, -0.4], np.float32)):
            col = colour[c, foliage]
            col *= f
            col += tips * col * k
            if shade is not None:
                col *= shade

    if ground.stop > ground.start:
        x, y = p[0, ground], p[1, ground]
        kc, kf, off = np.float32(GROUND_COARSE_PER_M), np.float32(GROUND_FINE_PER_M), np.float32(GROUND_FINE_OFFSET)
        coarse = _tex2(x * kc, y * kc)  # patches: ch 0 ~11 m, ch 2 ~3 m, ch 3 ~21 m
        fine = _tex2(x * kf + off, y * kf + off)  # litter ~1.2 m (ch 0), twigs ~7 cm (ch 1), ~30 cm (ch 2)
        colour[:, ground] = ground_colour(colour[:, ground].T, *ground_terms(coarse, fine)).T

    np.clip(colour, 0.0, 1.0, out=colour)


def crown_height_fraction(tree_table, instance_id: np.ndarray, z_m: np.ndarray) -> np.ndarray:
    """Height within the crown (0 crown base, 1 top) of points on the trees of ``tree_table``; NaN elsewhere."""
    out = np.full(len(instance_id), np.nan, np.float32)
    if tree_table is None or len(tree_table) == 0 or len(instance_id) == 0:
        return out
    rows_of, base, span = _crown_lookup(tree_table)
    instance_id = np.asarray(instance_id, dtype=np.int64)
    row = rows_of(instance_id)
    found = np.flatnonzero(row >= 0)
    row = row[found]
    out[found] = (np.asarray(z_m)[found] - base[row]) / span[row]
    return out


_CROWN_CACHE: dict = {}


def _crown_lookup(tree_table):
    """(id -> table row (-1 if absent) function, crown base z (n,), crown depth (n,)) of a tree table.

    Built once per table (kept while the table lives): a frame looks up every foliage pixel."""
    import weakref

    key = id(tree_table)
    hit = _CROWN_CACHE.get(key)
    if hit is not None and hit[0]() is tree_table:
        return hit[1]
    ids = np.asarray(tree_table.id, dtype=np.int64)
    base_z = np.asarray(tree_table.base_z_m)
    base = base_z + np.asarray(tree_table.crown_base_m)
    top = base_z + np.asarray(tree_table.height_m)
    span = np.maximum(top - base, 1e-6)
    lo, hi = int(ids.min()), int(ids.max())
    if hi - lo <= 4 * len(ids) + 1024:  # dense ids (forestgen numbers its trees): a direct table
        table = np.full(hi - lo + 1, -1, np.int64)
        table[ids[::-1] - lo] = np.arange(len(ids))[::-1]  # the first row of a repeated id wins

        def rows_of(q):
            pos = q - lo
            ok = (pos >= 0) & (pos < len(table))
            return np.where(ok, table.take(np.where(ok, pos, 0)), -1)
    else:
        order = np.argsort(ids, kind="stable")
        sorted_ids = ids[order]

        def rows_of(q):
            pos = np.clip(np.searchsorted(sorted_ids, q), 0, len(ids) - 1)
            return np.where(sorted_ids[pos] == q, order[pos], -1)
    value = (rows_of, base, span)
    try:
        ref = weakref.ref(tree_table)
    except TypeError:  # not weak-referenceable: no cache
        return value
    if len(_CROWN_CACHE) > 8:
        _CROWN_CACHE.clear()
    _CROWN_CACHE[key] = (ref, value)
    return value


# ---- image formation ----------------------------------------------------------------------------


def apply_haze(radiance: np.ndarray, range_m: np.ndarray, dirs_w: np.ndarray, lighting: Lighting) -> np.ndarray:
    """Koschmieder haze: blend (N, 3) radiance toward the sky just above the horizon in the ray's azimuth."""
    if lighting.haze_visibility_m <= 0.0 or len(radiance) == 0:
        return radiance
    d = np.asarray(dirs_w, dtype=np.float32)
    rad = np.array(np.asarray(radiance, dtype=np.float32).T, order="C")
    _haze(rad, np.asarray(range_m, dtype=np.float32), d[:, 0], d[:, 1], lighting)
    return np.ascontiguousarray(rad.T)


def _haze(rad: np.ndarray, range_m: np.ndarray, dx: np.ndarray, dy: np.ndarray, lighting: Lighting) -> None:
    """In place on planar radiance (3, N): :func:`apply_haze` with the rays' x, y direction columns."""
    trans = np.multiply(range_m, np.float32(-_KOSCHMIEDER / lighting.haze_visibility_m), dtype=np.float32)
    np.exp(trans, out=trans)
    horiz = np.hypot(dx, dy)
    s = lighting.sun.astype(np.float32)
    # cosine between the sun and the ray's horizontal direction lifted to 2 deg above the horizon
    lift = np.float32(math.sin(math.radians(2.0)))
    cos_h = np.float32(math.cos(math.radians(2.0)))
    np.maximum(horiz, np.float32(1e-6), out=horiz)
    cos_g = dx * s[0]
    cos_g += dy * s[1]
    with np.errstate(invalid="ignore", divide="ignore"):
        cos_g *= cos_h / horiz
    cos_g += lift * s[2]
    cos_g += np.float32(1.0)
    cos_g *= np.float32(511.5)
    entry = np.clip(cos_g.astype(np.int32), 0, 1023)
    lut = _air_lut_planar(lighting.sun_direction_w)
    for c in range(3):
        air = lut[c].take(entry)
        rad[c] -= air
        rad[c] *= trans
        rad[c] += air


@functools.lru_cache(maxsize=64)
def _air_lut_planar(sun: tuple[float, float, float]) -> np.ndarray:
    lut = np.ascontiguousarray(_air_lut_cached(sun).T)
    lut.setflags(write=False)
    return lut


@functools.lru_cache(maxsize=64)
def _air_lut_cached(sun: tuple[float, float, float]) -> np.ndarray:
    """Sky colour 2 deg above the horizon tabulated over the cosine to the sun (1024, 3)."""
    s = np.asarray(sun)
    cos_g = np.linspace(-1.0, 1.0, 1024)
    el = math.radians(2.0)
    # directions at elevation 2 deg whose angle to the sun has these cosines (exact where reachable)
    horiz_sun = math.hypot(s[0], s[1])
    cos_az = np.clip((cos_g - math.sin(el) * s[2]) / max(math.cos(el) * horiz_sun, 1e-9), -1.0, 1.0)
    az = np.arccos(cos_az) + (math.atan2(s[1], s[0]) if horiz_sun > 0 else 0.0)
    d = np.stack([math.cos(el) * np.cos(az), math.cos(el) * np.sin(az), np.full(1024, math.sin(el))], axis=1)
    lut = sky_radiance(d, Lighting(tuple(s), sun_disk=False))
    lut.setflags(write=False)
    return lut


def srgb_encode(linear: np.ndarray) -> np.ndarray:
    """IEC 61966-2-1 sRGB transfer function of linear values, clipped to [0, 1]."""
    x = np.clip(linear, 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1.0 / 2.4) - 0.055)


def tone_curve(x: np.ndarray) -> np.ndarray:
    """The ACES filmic curve fit of Narkowicz (2015) on linear values: [0, inf) -> [0, 1)."""
    x = np.maximum(np.asarray(x, dtype=np.float64), 0.0)
    return np.clip((x * (2.51 * x + 0.03)) / (x * (2.43 * x + 0.59) + 0.14), 0.0, 1.0)


_LUT_SIZE = 16384
_LUT_MAX = 64.0  # linear values above saturate (the curve is at 254.9/255 by 16)


@functools.lru_cache(maxsize=1)
def _tone_lut() -> np.ndarray:
    """uint8 sRGB of the tone curve, indexed by sqrt(x / _LUT_MAX) * (_LUT_SIZE - 1) (fine in the darks)."""
    x = (np.arange(_LUT_SIZE) / (_LUT_SIZE - 1)) ** 2 * _LUT_MAX
    lut = np.round(255.0 * srgb_encode(tone_curve(x))).astype(np.uint8)
    lut.setflags(write=False)
    return lut


def tone_map(radiance: np.ndarray, exposure_ev: float = 0.0) -> np.ndarray:
    """Linear radiance (..., 3) -> uint8 sRGB: exposure, ACES filmic curve, sRGB encoding.

    Evaluated through a 16384-entry table indexed by sqrt(x) (step below 0.4 % of x above x = 1e-3).
    """
    x = np.array(radiance, dtype=np.float32)
    return _tone_lut().take(_tone_index(x, exposure_ev))


def _tone_index(x: np.ndarray, exposure_ev: float) -> np.ndarray:
    """int32 :func:`_tone_lut` entries of linear radiance ``x`` (float32, overwritten)."""
    scale = np.float32((_LUT_SIZE - 1) / math.sqrt(_LUT_MAX) * math.sqrt(2.0**exposure_ev))
    np.maximum(x, np.float32(0.0), out=x)
    np.sqrt(x, out=x)
    x *= scale
    np.minimum(x, np.float32(_LUT_SIZE - 1), out=x)
    x += np.float32(0.5)  # round to the nearest table entry
    return x.astype(np.int32)


def shadow_rays(scene, point_w: np.ndarray, normal_w: np.ndarray, lighting: Lighting):
    """The shadow rays toward the sun for surface points: ``(index, origins_w, lengths_m)``.

    Only points whose normal faces the sun get one (``index`` into the inputs); each starts 2 mm
    (plus float32 rounding at the scene's size) off the surface along the normal and ends where it
    rises above the scene's highest point (nothing can occlude beyond), at most
    ``lighting.shadow_max_m``. No rays when the sun is below the horizon.
    """
    p = np.ascontiguousarray(np.asarray(point_w, dtype=np.float32).T)
    n = np.ascontiguousarray(np.asarray(normal_w, dtype=np.float32).T)
    li, segments, _ = shadow_segments(scene, p, n, lighting)
    origins = segments[:, :3].astype(np.float64) + np.asarray(getattr(scene, "raw_offset_m", np.zeros(3)))
    lengths = np.linalg.norm(segments[:, 3:].astype(np.float64), axis=1) if len(li) else np.zeros(0)
    return li, origins, lengths


def shadow_segments(scene, p: np.ndarray, n: np.ndarray, lighting: Lighting):
    """Shadow rays as segments for :meth:`Scene.cast_any_segments`: ``(index, segments, reach_m)``.

    ``p``, ``n``: planar (3, N) float32 world points and unit normals. ``segments`` (K, 6) float32
    ``[start, sun * length]`` in the scene's raw frame (world minus ``raw_offset_m``) for the points
    ``index`` that face the sun (see :func:`shadow_rays`); ``reach_m`` the longest length.
    """
    s = lighting.sun
    if s[2] <= -0.02 or p.shape[1] == 0:
        return np.zeros(0, np.int64), np.zeros((0, 6), np.float32), 0.0
    s32 = s.astype(np.float32)
    facing = n[0] * s32[0]
    facing += n[1] * s32[1]
    facing += n[2] * s32[2]
    li = np.flatnonzero(facing > 0.0)
    top_m = float(scene.bounds_m[5])
    size_m = float(np.abs(np.asarray(scene.bounds_m, dtype=float)).max())
    offset = np.asarray(getattr(scene, "raw_offset_m", np.zeros(3)), np.float32)
    eps = np.float32(2e-3 + 4e-6 * size_m)
    reach = (np.float32(top_m) - p[2].take(li)) * np.float32(1.0 / max(float(s[2]), 1e-3))
    reach += np.float32(1.0)
    np.clip(reach, np.float32(0.0), np.float32(lighting.shadow_max_m), out=reach)
    import cv2

    if len(li) == 0:
        return li, np.zeros((0, 6), np.float32), 0.0
    columns = []
    for c in range(3):
        start = n[c].take(li)
        start *= eps
        start += p[c].take(li)
        if offset[c]:
            start -= offset[c]
        columns.append(start)
    columns += [reach * s32[c] for c in range(3)]
    seg = cv2.merge(columns).reshape(len(li), 6)  # interleaves the six columns in one pass
    return li, seg, float(reach.max())


def render_rgb(scene, hits, hit: np.ndarray, dirs_w: np.ndarray, t_m: np.ndarray, lighting: Lighting, *,
               origin_w: np.ndarray | None = None, kernels: bool = True) -> np.ndarray:
    """sRGB uint8 colours (N, 3) of N camera rays.

    ``hits``: :class:`~uasim.scenes.raycast.Hits` of the rays; ``hit`` (N,) which rays see a surface (within
    the camera's range); ``dirs_w`` (N, 3) unit ray directions, world; ``t_m`` (N,) ray lengths to the
    hits, metres; ``origin_w`` (3,): the rays' shared origin when they have one (hit points are then
    formed per column, as :attr:`Hits.point_w` forms them). In full mode one occlusion cast
    (``scene.cast_any_segments``) goes toward the sun from the hit points that face it. Shading runs
    at the hit pixels only. ``kernels``: full mode runs through the fused per-pixel numba kernels
    (:func:`_render_rgb_kernels`, when the hits come straight from a cast and ``origin_w`` is given);
    False (or otherwise) runs the numpy reference, float32 on planar (3, M) arrays grouped by kind.
    """
    n = len(dirs_w)
    if n == 0:
        return np.zeros((0, 3), np.uint8)
    hit = np.asarray(hit, dtype=bool)
    if kernels and lighting.mode == "full":
        rgb = _render_rgb_kernels(scene, hits, hit, dirs_w, t_m, lighting, origin_w)
        if rgb is not None:
            return rgb
    idx = np.flatnonzero(hit)
    miss = np.flatnonzero(~hit)
    materials = list(scene.materials)
    mat_table = np.array([m.albedo for m in materials] + [(0.5, 0.5, 0.5)], dtype=np.float32)
    material_id = np.asarray(hits.material_id).take(idx)

    if lighting.mode == "flat":
        out = np.empty((n, 3), np.float32)
        out[idx] = mat_table[material_id]
        out[miss] = _HORIZON
        return np.round(255.0 * srgb_encode(out)).astype(np.uint8)
    return _render_rgb_numpy(scene, hits, idx, miss, n, materials, mat_table, material_id, dirs_w, t_m, lighting,
                             origin_w)


def _render_rgb_numpy(scene, hits, idx, miss, n, materials, mat_table, material_id, dirs_w, t_m, lighting, origin_w):
    """The array-at-a-time reference of :func:`render_rgb` in full mode (see :func:`_render_rgb_kernels`)."""
    s = lighting.sun
    s32 = s.astype(np.float32)
    sun_rgb, horizon, _, day = _sky_terms(lighting)
    d = np.ascontiguousarray(dirs_w, dtype=np.float32)  # take() copies a strided input whole, each time
    t_m = np.ascontiguousarray(t_m, dtype=np.float32)

    # The hit pixels grouped by texture kind; every array below is planar (3, M) float32 in that order.
    kind_table = np.concatenate([material_kinds([m.name for m in materials]), [_PLAIN]]).astype(np.int8)
    kind = kind_table.take(material_id)
    plain = np.flatnonzero(kind == _PLAIN)
    if len(plain):  # materials with no telling name: use their semantic class name
        class_kind = np.concatenate([material_kinds(list(scene.class_names)), [_PLAIN]]).astype(np.int8)
        kind[plain] = class_kind.take(np.asarray(hits.class_id).take(idx.take(plain)))
    order, groups = _group_by_kind(kind)
    pix = idx.take(order)
    colour = np.take(np.ascontiguousarray(mat_table.T), material_id.take(order), axis=1)
    t_hit = t_m.take(pix)
    d_hit = np.take(d, pix, axis=0)
    p = np.empty((3, len(pix)), np.float32)
    if origin_w is not None:  # origin + t d in float64 (the sum Hits.point_w forms), rounded to float32
        for c in range(3):
            p[c] = (t_hit * d_hit[:, c]) + np.float64(origin_w[c])

        def height_m(rows):  # float64 z of some rows, as Hits.point_w has it
            return (t_hit[rows] * d_hit[rows, 2]) + np.float64(origin_w[2])
    else:
        point_w = np.take(np.ascontiguousarray(hits.point_w), pix, axis=0)
        p[:] = point_w.T

        def height_m(rows):
            return point_w[rows, 2]
    nrm = np.ascontiguousarray(np.take(np.ascontiguousarray(hits.normal_w, dtype=np.float32), pix, axis=0).T)
    instance_id = np.asarray(hits.instance_id).take(pix)
    tree_table = getattr(scene, "tree_table", None)
    crown_of = None
    if tree_table is not None:
        crown_of = lambda rows: crown_height_fraction(tree_table, instance_id[rows], height_m(rows))  # noqa: E731
    _texture(groups, colour, p, instance_id, lambda rows: np.asarray(hits.take(pix[rows]).uv, np.float32), crown_of)

    # Direct sun: shadow rays from the points that face it, up to where they clear the scene's top.
    visible = np.zeros(len(pix), np.float32)
    li, segments, reach_m = shadow_segments(scene, p, nrm, lighting)
    if len(li):
        occluded = np.asarray(scene.cast_any_segments(segments, reach_m=reach_m, raw_frame=True), dtype=bool)
        visible[li[~occluded]] = 1.0
    foliage = groups[_FOLIAGE]
    has_foliage = foliage.stop > foliage.start
    if has_foliage:  # leafy facets: jitter the normal by medium-scale 3-D noise (20 cm), in place
        k20, o5 = np.float32(20.0), np.float32(5.0)
        j = _tex3(p[0, foliage] * k20 + o5, p[1, foliage] * k20 + o5, p[2, foliage] * k20 + o5, (2, 3, 1))
        nb = nrm[:, foliage]
        for c in range(3):
            nb[c] += 1.1 * (j[c] - 0.5)
        norm = np.sqrt(nb[0] ** 2 + nb[1] ** 2 + nb[2] ** 2) + np.float32(1e-9)
        nb /= norm
    cos_sun = nrm[0] * s32[0]
    cos_sun += nrm[1] * s32[1]
    cos_sun += nrm[2] * s32[2]
    direct = np.clip(cos_sun, 0.0, 1.0)
    direct *= visible
    if has_foliage:
        # Leaves are translucent: sunlight diffused through the crown reaches its shaded side too.
        through = _FOLIAGE_TRANSMISSION * max(float(s[2]), 0.0) * (0.6 + 0.4 * np.clip(-cos_sun[foliage], 0.0, 1.0))
        np.maximum(direct[foliage], through, out=direct[foliage])
    sky_w = 0.5 + 0.5 * nrm[2]
    ground_w = 1.0 - sky_w
    sky_light = _SKY_IRRADIANCE * np.float32(day)
    bounce = _GROUND_ALBEDO_BOUNCE * (sun_rgb * max(float(s[2]), 0.0) + _SKY_IRRADIANCE * np.float32(day))
    bounce = bounce.astype(np.float32)
    # light scattered among the leaves takes the leaves' colour, not the sky's blue
    grey = float(_SKY_IRRADIANCE.mean()) * np.float32(day) * np.array([0.95, 1.05, 0.8], np.float32)
    leaf_light = np.float32(_FOLIAGE_AMBIENT) * grey
    for c in range(3):
        light = direct * sun_rgb[c]
        ambient = sky_w * sky_light[c]
        if has_foliage:
            np.multiply(sky_w[foliage], leaf_light[c], out=ambient[foliage])
        light += ambient
        light += ground_w * bounce[c]
        colour[c] *= light  # radiance
    if lighting.haze_visibility_m > 0.0 and len(pix):
        _haze(colour, t_hit, d_hit[:, 0], d_hit[:, 1], lighting)

    out = np.empty((3, n), np.float32)
    for c in range(3):
        out[c, pix] = colour[c]
    if len(miss):
        sky = sky_radiance(np.take(d, miss, axis=0), lighting)
        for c in range(3):
            out[c, miss] = sky[:, c]
    import cv2

    lut = _tone_lut()
    exposure = _BASE_EV + lighting.exposure_ev
    return cv2.merge([lut.take(_tone_index(out[c], exposure)) for c in range(3)]).reshape(n, 3)


# ---- fused per-pixel kernels (numba) ------------------------------------------------------------
#
# The full-mode shading of :func:`render_rgb` as kernels that read Open3D's answer and the cached
# tables directly. The shadow segments of the sun-facing hit pixels come from ``_k_labels``, which
# :mod:`uasim.scenes.camera` runs for a frame's depth, normals and ids and which writes them per lane in
# the same pass, or else from ``_k_segments`` (in pixel order); after the occlusion casts (one per
# lane), ``_k_shade`` does per pixel the textured colour, then sun, sky and bounce light, haze, tone
# map and sRGB (the sky for the misses), writing the uint8 image. In
# ``_k_shade`` and ``_k_labels`` each pixel is independent (prange, no reductions), so the result
# does not depend on the thread count; ``_k_shade`` deals out blocks of 1,024 pixels in stripes, so
# each thread gets some sky, crowns and ground (in halves, the ground half finished first and its
# thread idled: a quarter of the kernel's time on two cores). :func:`_render_rgb_numpy` is the
# array-at-a-time reference they are tested against (tests/scenes/test_shading_kernels.py).
# Differences from it: texture lookups are exact bilinear (trilinear) interpolation in the baked
# arrays, where cv2.remap rounds the interpolation weights to 1/32 texel and the reference adds the
# 3-D atlas offsets in float32. On the README scene 27 of 921,600 colour values differed, each by one
# 8-bit step, before the lookups dropped the coordinate wrap (which moves 3 of the benchmark frame's
# 921,600 values by one step); depth, normals and ids are the same bytes.

from uasim._numba import NUMBA_CACHE, numba  # noqa: E402

_F = np.float32


@numba.njit(cache=NUMBA_CACHE, nogil=True, inline="always")
def _nb_hash01(ix, iy, iz, seed):
    """:func:`_hash01` of one lattice point (numba widens integer products: each is masked to 32 bits)."""
    m = np.uint64(0xFFFFFFFF)
    h = (np.uint64(ix & 0xFFFFFFFF) * np.uint64(0x8DA6B343)) & m
    h ^= (np.uint64(iy & 0xFFFFFFFF) * np.uint64(0xD8163841)) & m
    h ^= (np.uint64(iz & 0xFFFFFFFF) * np.uint64(0xCB1AB31F)) & m
    h ^= np.uint64(seed & 0xFFFFFFFF)
    h ^= h >> np.uint64(16)
    h = (h * np.uint64(0x7FEB352D)) & m
    h ^= h >> np.uint64(15)
    h = (h * np.uint64(0x846CA68B)) & m
    h ^= h >> np.uint64(16)
    return np.float32(h) * np.float32(1.0 / 4294967296.0)


# Texel reads are scalar (no per-texel array views): a few percent faster in the shading kernel.
# The textures are uint8 levels (1.25 MB in all, float32 would be 5 MB): in a camera frame the
# shading runs after Open3D's casts have filled the caches, and the 8-bit textures made it a fifth
# faster there (14.1 -> 11.1 ms at 640 x 480), for the same texture values.
@numba.njit(cache=NUMBA_CACHE, nogil=True, inline="always")
def _nb_u8(v):
    """A uint8 texel level as float32 (0 to 255)."""
    return np.float32(v)


@numba.njit(cache=NUMBA_CACHE, nogil=True, inline="always")
def _nb_lerp2(tex, y0, y1, x0, x1, c, gx, fx, gy, fy):
    """Channel c of the bilinear blend of uint8 texels (y0|y1, x0|x1) with weights (gy|fy, gx|fx), in [0, 1]."""
    return ((_nb_u8(tex[y0, x0, c]) * gx + _nb_u8(tex[y0, x1, c]) * fx) * gy
            + (_nb_u8(tex[y1, x0, c]) * gx + _nb_u8(tex[y1, x1, c]) * fx) * fy) * np.float32(1.0 / 255.0)


@numba.njit(cache=NUMBA_CACHE, nogil=True, inline="always")
def _nb_lerp3(tex, z0, z1, y0, y1, x0, x1, c, gx, fx, gy, fy, gz, fz):
    """Channel c of the trilinear blend of uint8 texels (z0|z1, y0|y1, x0|x1), in :func:`_nb_lerp2`'s order."""
    near = (_nb_u8(tex[z0, y0, x0, c]) * gx + _nb_u8(tex[z0, y0, x1, c]) * fx) * gy + (
        _nb_u8(tex[z0, y1, x0, c]) * gx + _nb_u8(tex[z0, y1, x1, c]) * fx) * fy
    far = (_nb_u8(tex[z1, y0, x0, c]) * gx + _nb_u8(tex[z1, y0, x1, c]) * fx) * gy + (
        _nb_u8(tex[z1, y1, x0, c]) * gx + _nb_u8(tex[z1, y1, x1, c]) * fx) * fy
    return (near * gz + far * fz) * np.float32(1.0 / 255.0)


@numba.njit(cache=NUMBA_CACHE, nogil=True, inline="always")
def _nb_tex2(tex, x, y):
    """Bilinear sample (4 channels) of the periodic (256, 256, 4) uint8 texture [row y, column x].

    The period is applied to the integer texel index (``& 255``); the fraction ``x - floor(x)`` is
    exact in float32 at any coordinate, so no wrap of x itself is needed."""
    x0f, y0f = np.floor(x), np.floor(y)
    fx, fy = x - x0f, y - y0f
    gx, gy = np.float32(1.0) - fx, np.float32(1.0) - fy
    x0, y0 = int(x0f) & 255, int(y0f) & 255
    x1, y1 = (x0 + 1) & 255, (y0 + 1) & 255
    return (_nb_lerp2(tex, y0, y1, x0, x1, 0, gx, fx, gy, fy), _nb_lerp2(tex, y0, y1, x0, x1, 1, gx, fx, gy, fy),
            _nb_lerp2(tex, y0, y1, x0, x1, 2, gx, fx, gy, fy), _nb_lerp2(tex, y0, y1, x0, x1, 3, gx, fx, gy, fy))


@numba.njit(cache=NUMBA_CACHE, nogil=True, inline="always")
def _nb_tex3(tex, x, y, z):
    """Trilinear sample (4 channels) of the periodic (64, 64, 64, 4) uint8 texture stored [z, y, x] (the
    period applied to the texel indices, as in :func:`_nb_tex2`)."""
    x0f, y0f, z0f = np.floor(x), np.floor(y), np.floor(z)
    fx, fy, fz = x - x0f, y - y0f, z - z0f
    x0, y0, z0 = int(x0f) & 63, int(y0f) & 63, int(z0f) & 63
    x1, y1, z1 = (x0 + 1) & 63, (y0 + 1) & 63, (z0 + 1) & 63
    gx, gy, gz = np.float32(1.0) - fx, np.float32(1.0) - fy, np.float32(1.0) - fz
    return (_nb_lerp3(tex, z0, z1, y0, y1, x0, x1, 0, gx, fx, gy, fy, gz, fz),
            _nb_lerp3(tex, z0, z1, y0, y1, x0, x1, 1, gx, fx, gy, fy, gz, fz),
            _nb_lerp3(tex, z0, z1, y0, y1, x0, x1, 2, gx, fx, gy, fy, gz, fz),
            _nb_lerp3(tex, z0, z1, y0, y1, x0, x1, 3, gx, fx, gy, fy, gz, fz))


@numba.njit(cache=NUMBA_CACHE, nogil=True, inline="always")
def _nb_point(d, t, origin, j, c):
    """World coordinate c of hit j: origin + t d in float64, rounded to float32 (as render_rgb forms it)."""
    return np.float32(np.float64(t[j] * d[j, c]) + origin[c])


@numba.njit(cache=NUMBA_CACHE, nogil=True, inline="always")
def _nb_smooth(e0, e1, x):
    t = min(max((x - np.float32(e0)) * np.float32(1.0 / (e1 - e0)), np.float32(0.0)), np.float32(1.0))
    return t * t * (np.float32(3.0) - np.float32(2.0) * t)


@numba.njit(cache=NUMBA_CACHE, nogil=True, inline="always")
def _nb_ground(base, moss, dry, f, km, kd):
    """One channel of the ground colour: moss and dry-leaf tints, then the litter pattern."""
    col = base + moss * (base * km - base)
    col += dry * (base * kd - col)
    return col * f


@numba.njit(cache=NUMBA_CACHE, nogil=True, inline="always")
def _nb_faces_sun(hit, normal, sun, j):
    return hit[j] and normal[j, 0] * sun[0] + normal[j, 1] * sun[1] + normal[j, 2] * sun[2] > np.float32(0.0)


_SEGMENT_CHUNK = 8192


@numba.njit(cache=NUMBA_CACHE, nogil=True, inline="always")
def _nb_put_segment(seg, reach_out, pixel_out, m, j, n0, n1, n2, px, py, pz, sun, offset, eps, top_m, inv_sz,
                    shadow_max_m):
    """Row m of a shadow-segment table for pixel j (hit point p, sun-facing normal n): the start
    ``n * eps + p - offset`` and ``sun * reach``, the reach (to the scene top, clamped) and the
    pixel; returns the start. The one formula of ``_k_segments`` and ``_k_labels``."""
    r = (top_m - pz) * inv_sz + np.float32(1.0)
    r = min(max(r, np.float32(0.0)), shadow_max_m)
    sx = n0 * eps + px - offset[0]
    sy = n1 * eps + py - offset[1]
    sz = n2 * eps + pz - offset[2]
    seg[m, 0], seg[m, 1], seg[m, 2] = sx, sy, sz
    seg[m, 3], seg[m, 4], seg[m, 5] = r * sun[0], r * sun[1], r * sun[2]
    reach_out[m] = r
    pixel_out[m] = j
    return sx, sy, sz


@numba.njit(cache=NUMBA_CACHE, nogil=True, parallel=True)
def _k_segments(hit, d, t, origin, normal, sun, offset, eps, top_m, inv_sz, shadow_max_m, seg, reach_out, li_out,
                box_out):
    """Shadow segments of the hit pixels whose normal faces the sun, in pixel order (see shadow_segments).

    Row i of ``seg`` (``[start - offset, sun * length]``), ``reach_out[i]`` and ``li_out[i]`` (the
    pixel) for the i-th such pixel; returns their count, and the corners of the segment starts in
    ``box_out`` (2, 3) float64 (min row, max row; untouched for no segment). Chunks of pixels are
    counted, then filled at their offsets, so the rows do not depend on the thread count."""
    n = len(hit)
    n_chunks = (n + _SEGMENT_CHUNK - 1) // _SEGMENT_CHUNK
    start = np.zeros(n_chunks + 1, np.int64)
    lo = np.full((n_chunks, 3), np.inf)  # per chunk: corners of its segment starts
    hi = np.full((n_chunks, 3), -np.inf)
    for q in numba.prange(n_chunks):
        m = 0
        for j in range(q * _SEGMENT_CHUNK, min(n, (q + 1) * _SEGMENT_CHUNK)):
            if _nb_faces_sun(hit, normal, sun, j):
                m += 1
        start[q + 1] = m
    for q in range(n_chunks):
        start[q + 1] += start[q]
    for q in numba.prange(n_chunks):
        m = start[q]
        lo0, lo1, lo2 = np.float32(np.inf), np.float32(np.inf), np.float32(np.inf)
        hi0, hi1, hi2 = -np.float32(np.inf), -np.float32(np.inf), -np.float32(np.inf)
        for j in range(q * _SEGMENT_CHUNK, min(n, (q + 1) * _SEGMENT_CHUNK)):
            if not _nb_faces_sun(hit, normal, sun, j):
                continue
            x, y, z = _nb_put_segment(seg, reach_out, li_out, m, j, normal[j, 0], normal[j, 1], normal[j, 2],
                                      _nb_point(d, t, origin, j, 0), _nb_point(d, t, origin, j, 1),
                                      _nb_point(d, t, origin, j, 2), sun, offset, eps, top_m, inv_sz, shadow_max_m)
            lo0, lo1, lo2 = min(lo0, x), min(lo1, y), min(lo2, z)
            hi0, hi1, hi2 = max(hi0, x), max(hi1, y), max(hi2, z)
            m += 1
        lo[q, 0], lo[q, 1], lo[q, 2] = lo0, lo1, lo2
        hi[q, 0], hi[q, 1], hi[q, 2] = hi0, hi1, hi2
    if start[n_chunks]:
        for c in range(3):
            box_out[0, c] = lo[:, c].min()
            box_out[1, c] = hi[:, c].max()
    return start[n_chunks]


@numba.njit(cache=NUMBA_CACHE, nogil=True)
def _k_visible(li, occluded, visible):
    """``visible[li[i]] = 1`` for every segment i that nothing occludes (one pass, no index arrays)."""
    for i in range(len(occluded)):
        if not occluded[i]:
            visible[li[i]] = np.float32(1.0)


@numba.njit(cache=NUMBA_CACHE, nogil=True, inline="always")
def _nb_sky(d, j, sun, sun_rgb, horizon, zenith, disk_cos, disk, tone_lut, tone_scale, rgb):
    """Sky radiance along ray j (:func:`sky_radiance`), tone-mapped into rgb[j]."""
    top = np.float32(len(tone_lut) - 1)
    dx, dy, dz = d[j, 0], d[j, 1], d[j, 2]
    tt = np.sqrt(min(max(dz, np.float32(0.0)), np.float32(1.0)))
    below = np.sqrt(min(max(-dz, np.float32(0.0)), np.float32(1.0)))
    cg = min(max(dx * sun[0] + dy * sun[1] + dz * sun[2], np.float32(0.0)), np.float32(1.0))
    c2 = cg * cg
    c8 = c2 * c2
    c8 = c8 * c8
    c64 = c8 * c8
    c64 = c64 * c64
    c64 = c64 * c64
    glow = np.float32(0.45) * c8 + np.float32(0.9) * c64
    for c in range(3):
        base = (horizon[c] + tt * (zenith[c] - horizon[c])) * (np.float32(1.0) - np.float32(0.5) * below)
        rad = base + glow * (sun_rgb[c] * (np.float32(1.0) - np.float32(0.6) * tt))
        if disk and cg >= disk_cos:
            rad += np.float32(40.0) * sun_rgb[c]
        x = min(np.sqrt(max(rad, np.float32(0.0))) * tone_scale, top) + np.float32(0.5)
        rgb[j, c] = tone_lut[int(x)]


# fastmath 'contract' lets LLVM fuse multiply-adds (FMA): 12% faster, and the colours move by at
# most one 8-bit step (38 of the benchmark frame's 921,600 values); no other fast-math assumption.
@numba.njit(cache=NUMBA_CACHE, nogil=True, parallel=True, fastmath={"contract"})
def _k_shade(hit, d, t, origin, normal, prim, tab_material, class_id, instance_id, bary, uv_table, has_uv,
             mat_table, kind_table, class_kind, tree_ids, crown_lo, crown_rows, crown_base, crown_span, crown_tint,
             tex2, tex3, sun, visible, sun_rgb, sky_light, leaf_light, bounce, through_k, haze_k, air_lut, horizon, zenith,
             disk_cos, disk, tone_lut, tone_scale, rgb):
    """uint8 sRGB rows of ``rgb`` (N, 3): per hit pixel the textured colour (material albedo, per-tree
    tint, bark / foliage / ground texture, crown self-shading), then sun (``visible``: the shadow
    test, 0 or 1), sky and bounce light, haze and the tone map; the sky for the misses."""
    lift = np.float32(math.sin(math.radians(2.0)))
    cos_h = np.float32(math.cos(math.radians(2.0)))
    top = np.float32(len(tone_lut) - 1)
    n_rows = np.uint32(len(tab_material))  # triangles + the trailing miss row
    n_px = len(hit)
    n_blocks = (n_px + 1023) // 1024
    for q in numba.prange(64):  # blocks q, q + 64, ...: each thread gets all parts of the image
        for blk in range(q, n_blocks, 64):
            for j in range(blk * 1024, min(n_px, (blk + 1) * 1024)):
                if not hit[j]:
                    _nb_sky(d, j, sun, sun_rgb, horizon, zenith, disk_cos, disk, tone_lut, tone_scale, rgb)
                    continue
                tri_j = prim[j]  # a hit pixel's triangle: its row in the label tables
                if tri_j >= n_rows:  # a hit mask wider than Open3D's hits: the miss row, as Hits has it
                    tri_j = n_rows - 1
                m = tab_material[tri_j]
                kd = kind_table[m]
                if kd == 0:
                    kd = class_kind[class_id[j]]
                zf = np.float64(t[j] * d[j, 2]) + origin[2]  # float64 height, as Hits.point_w has it
                px, py, pz = _nb_point(d, t, origin, j, 0), _nb_point(d, t, origin, j, 1), np.float32(zf)
                r, g, b = mat_table[m, 0], mat_table[m, 1], mat_table[m, 2]
                if kd == 1 or kd == 2:  # bark, foliage: the per-tree tint (tree_tint)
                    iid = instance_id[j]
                    row = -1  # the tree's row in the crown table
                    if len(crown_rows):  # dense ids: a direct table
                        if crown_lo <= iid < crown_lo + len(crown_rows):
                            row = crown_rows[iid - crown_lo]
                    elif len(tree_ids) and kd == 2:  # sparse ids: a search, for the crown shading
                        row = np.searchsorted(tree_ids, iid)
                        if row >= len(tree_ids) or tree_ids[row] != iid:
                            row = -1
                    if row >= 0:  # the hashes below, computed once per tree
                        r1, r2 = crown_tint[row, 0], crown_tint[row, 1]
                    else:
                        r1 = _nb_hash01(iid & 0xFFFFFFFF, iid >> 32, 1, 0x51A3)
                        r2 = _nb_hash01(iid & 0xFFFFFFFF, iid >> 32, 2, 0x51A3)
                    bright = np.float32(0.75) + np.float32(0.5) * r1
                    shift = np.float32(0.3) * (r2 - np.float32(0.5))
                    tr, tg, tb = bright * (np.float32(1.0) + shift), bright, bright * (np.float32(1.0) - shift)
                    if kd == 1:
                        tr = np.float32(1.0) + np.float32(0.4) * (tr - np.float32(1.0))
                        tg = np.float32(1.0) + np.float32(0.4) * (tg - np.float32(1.0))
                        tb = np.float32(1.0) + np.float32(0.4) * (tb - np.float32(1.0))
                    r, g, b = r * tr, g * tg, b * tb
                if kd == 1:
                    u = np.float32(np.nan)
                    v2 = np.float32(np.nan)
                    if has_uv:
                        u0, v0 = uv_table[tri_j, 0, 0], uv_table[tri_j, 0, 1]
                        bu, bv = bary[j, 0], bary[j, 1]
                        u = u0 + bu * (uv_table[tri_j, 1, 0] - u0) + bv * (uv_table[tri_j, 2, 0] - u0)
                        v2 = v0 + bu * (uv_table[tri_j, 1, 1] - v0) + bv * (uv_table[tri_j, 2, 1] - v0)
                    if np.isfinite(u) and np.isfinite(v2):
                        t0, t1, t2, _ = _nb_tex2(tex2, u * np.float32(256.0), v2 * np.float32(48.0))  # BARK_V_TEXELS
                        f = np.float32(0.55) * t2 + np.float32(0.45) * t0
                        crack = t1
                    else:
                        t0, t1, t2, _ = _nb_tex3(tex3, px * np.float32(40.0), py * np.float32(40.0),
                                                 pz * np.float32(3.0))
                        f = np.float32(0.55) * t2 + np.float32(0.45) * t0
                        crack = t1
                    f = np.float32(0.35) + np.float32(1.3) * f
                    if crack < np.float32(0.3):
                        f *= np.float32(0.6)
                    r, g, b = r * f, g * f, b * f
                elif kd == 2:
                    xa, ya, za = px * np.float32(12.0), py * np.float32(12.0), pz * np.float32(12.0)
                    xb, yb = px * np.float32(40.0) + np.float32(17.0), py * np.float32(40.0) + np.float32(17.0)
                    zb = pz * np.float32(40.0) + np.float32(17.0)
                    a0, a1, _, _ = _nb_tex3(tex3, xa, ya, za)
                    b0, b1, _, _ = _nb_tex3(tex3, xb, yb, zb)
                    clumps = np.float32(0.6) * a0 + np.float32(0.4) * b0
                    f = np.float32(0.45) + np.float32(1.1) * clumps * (
                        np.float32(0.5) + np.float32(0.5) * a1 + np.float32(0.9) * (b1 - np.float32(0.5)))
                    f *= np.float32(1.0) - np.float32(0.4) * _nb_smooth(0.4, 0.28, clumps)
                    tips = np.float32(0.35) * _nb_smooth(0.5, 0.65, clumps)
                    shade = np.float32(1.0)
                    if row >= 0:  # found with the tint above
                        h = np.float32((zf - crown_base[row]) / crown_span[row])
                        if np.isfinite(h):
                            h = min(max(h, np.float32(0.0)), np.float32(1.0))
                        else:
                            h = np.float32(1.0)
                        shade = np.float32(0.5) + np.float32(0.5) * np.sqrt(h)
                    r, g, b = r * f, g * f, b * f
                    r = (r + tips * r * np.float32(0.5)) * shade
                    g = (g + tips * g * np.float32(0.2)) * shade
                    b = (b + tips * b * np.float32(-0.4)) * shade
                elif kd == 3:
                    xc, yc = px * np.float32(3.0), py * np.float32(3.0)
                    xf, yf = px * np.float32(27.0) + np.float32(91.0), py * np.float32(27.0) + np.float32(91.0)  # GROUND_FINE_*
                    c0, _, c2, c3 = _nb_tex2(tex2, xc, yc)
                    f0, f1, f2, _ = _nb_tex2(tex2, xf, yf)
                    patch = (np.float32(0.45) * c0 + np.float32(0.3) * c3 + np.float32(0.25) * c2
                             + np.float32(0.12) * (f0 - np.float32(0.5)))
                    moss = _nb_smooth(0.56, 0.64, patch)
                    dry = (np.float32(1.0) - moss) * (np.float32(0.5) * _nb_smooth(
                        0.6, 0.72, f2 + np.float32(0.3) * (f1 - np.float32(0.5))))
                    f = (np.float32(0.5) + np.float32(1.0) * f0) * (np.float32(0.55) + np.float32(0.9) * f1)
                    r, g, b = _nb_ground(r, moss, dry, f, np.float32(0.62), np.float32(1.6)), \
                        _nb_ground(g, moss, dry, f, np.float32(1.05), np.float32(1.4)), \
                        _nb_ground(b, moss, dry, f, np.float32(0.42), np.float32(1.1))
                col = (min(max(r, np.float32(0.0)), np.float32(1.0)), min(max(g, np.float32(0.0)), np.float32(1.0)),
                       min(max(b, np.float32(0.0)), np.float32(1.0)))
                # light
                n0, n1, n2 = normal[j, 0], normal[j, 1], normal[j, 2]
                fol = kd == 2
                if fol:  # leafy facets: the normal jittered by medium-scale 3-D noise (20 cm)
                    x = px * np.float32(20.0) + np.float32(5.0)
                    y = py * np.float32(20.0) + np.float32(5.0)
                    z = pz * np.float32(20.0) + np.float32(5.0)
                    _, j1, j2, j3 = _nb_tex3(tex3, x, y, z)
                    n0 = n0 + np.float32(1.1) * (j2 - np.float32(0.5))
                    n1 = n1 + np.float32(1.1) * (j3 - np.float32(0.5))
                    n2 = n2 + np.float32(1.1) * (j1 - np.float32(0.5))
                    norm = np.sqrt(n0 * n0 + n1 * n1 + n2 * n2) + np.float32(1e-9)
                    n0, n1, n2 = n0 / norm, n1 / norm, n2 / norm
                cs = n0 * sun[0] + n1 * sun[1] + n2 * sun[2]
                direct = min(max(cs, np.float32(0.0)), np.float32(1.0)) * visible[j]
                if fol:
                    back = min(max(-cs, np.float32(0.0)), np.float32(1.0))
                    through = through_k * (np.float32(0.6) + np.float32(0.4) * back)
                    direct = max(direct, through)
                sky_w = np.float32(0.5) + np.float32(0.5) * n2
                ground_w = np.float32(1.0) - sky_w
                tr = np.float32(1.0)
                entry = 0
                if haze_k != 0.0:
                    tr = np.exp(t[j] * haze_k)
                    dx, dy = d[j, 0], d[j, 1]
                    horiz = max(np.sqrt(dx * dx + dy * dy), np.float32(1e-6))
                    cg = (dx * sun[0] + dy * sun[1]) * (cos_h / horiz) + lift * sun[2] + np.float32(1.0)
                    entry = min(max(int(cg * np.float32(511.5)), 0), 1023)
                for c in range(3):
                    amb = sky_w * (leaf_light[c] if fol else sky_light[c])
                    rad = col[c] * (direct * sun_rgb[c] + amb + ground_w * bounce[c])
                    if haze_k != 0.0:
                        air = air_lut[entry, c]
                        rad = (rad - air) * tr + air
                    x = min(np.sqrt(max(rad, np.float32(0.0))) * tone_scale, top) + np.float32(0.5)
                    rgb[j, c] = tone_lut[int(x)]


@numba.njit(cache=NUMBA_CACHE, nogil=True, parallel=True)
def _k_labels(t_raw, reach, rays, normals, prim, tri_count, tab_instance, tab_class, cos_axis,
             range_min, hit_out, t_out, normal_out, instance_out, class_out, z_out, range_out,
             valid_out, shadow, origin, sun, offset, eps, top_m, inv_sz, shadow_max_m, lane_rows, seg, seg_reach,
             seg_pixel, seg_count, seg_lo, seg_hi):
    """A camera frame's label fields and depth from Open3D's answer, per pixel (see scenes.camera).

    ``t_raw``: Open3D's float32 ``t_hit``; ``reach``: float64 cast range of each ray. A pixel sees a
    surface where ``t <= reach`` (compared in float64, as Hits has it) and ``t < inf``; ``t_out`` is
    its ``t_m`` (inf elsewhere).

    The pixels go in chunks of ``_SEGMENT_CHUNK`` to ``len(seg_count)`` lanes run in parallel, lane
    w taking chunks w, w + lanes, ... With ``shadow``, the same pass writes the shadow segments of
    :func:`_k_segments` (same values): lane w puts its ``seg_count[w]`` segments, their reaches and
    pixels in rows ``w * lane_rows`` on, in pixel order, and the corners of their starts in
    ``seg_lo[w]``, ``seg_hi[w]``. So each lane's segments are already contiguous: no compaction."""
    zero = np.float32(0.0)
    inf = np.float32(np.inf)
    n = len(t_raw)
    n_chunks = (n + _SEGMENT_CHUNK - 1) // _SEGMENT_CHUNK
    n_lanes = len(seg_count)
    for w in numba.prange(n_lanes):
        m = w * lane_rows
        lo0, lo1, lo2 = inf, inf, inf
        hi0, hi1, hi2 = -inf, -inf, -inf
        for q in range(w, n_chunks, n_lanes):
            for j in range(q * _SEGMENT_CHUNK, min(n, (q + 1) * _SEGMENT_CHUNK)):
                tj = t_raw[j]
                h = np.float64(tj) <= reach[j] and tj < inf
                hit_out[j] = h
                t_out[j] = tj if h else inf
                k = prim[j] if h else np.uint32(tri_count)
                instance_out[j] = tab_instance[k]
                class_out[j] = tab_class[k]
                if h:  # the geometric normal turned to face the ray (toward its origin)
                    dot = normals[j, 0] * rays[j, 3] + normals[j, 1] * rays[j, 4] + normals[j, 2] * rays[j, 5]
                    sign = np.float32(-1.0) if dot > 0 else np.float32(1.0)
                    n0, n1, n2 = normals[j, 0] * sign, normals[j, 1] * sign, normals[j, 2] * sign
                    normal_out[j, 0], normal_out[j, 1], normal_out[j, 2] = n0, n1, n2
                    if shadow and n0 * sun[0] + n1 * sun[1] + n2 * sun[2] > zero:  # faces the sun: a shadow ray
                        tm = t_out[j]
                        px = np.float32(np.float64(tm * rays[j, 3]) + origin[0])  # as _nb_point forms it
                        py = np.float32(np.float64(tm * rays[j, 4]) + origin[1])
                        pz = np.float32(np.float64(tm * rays[j, 5]) + origin[2])
                        sx, sy, sz = _nb_put_segment(seg, seg_reach, seg_pixel, m, j, n0, n1, n2, px, py, pz, sun,
                                                     offset, eps, top_m, inv_sz, shadow_max_m)
                        lo0, lo1, lo2 = min(lo0, sx), min(lo1, sy), min(lo2, sz)
                        hi0, hi1, hi2 = max(hi0, sx), max(hi1, sy), max(hi2, sz)
                        m += 1
                else:  # normal * 0, as Hits.normal_w has it: a signed zero (NaN stays NaN)
                    for c in range(3):
                        v = normals[j, c]
                        normal_out[j, c] = np.float32(math.copysign(0.0, v)) if math.isfinite(v) else np.float32(np.nan)
                z = t_out[j] * cos_axis[j]
                v = h and (range_min <= zero or z >= range_min)
                valid_out[j] = v
                z_out[j] = z if v else zero
                range_out[j] = tj if v else zero
        if shadow:
            seg_count[w] = m - w * lane_rows
            seg_lo[w, 0], seg_lo[w, 1], seg_lo[w, 2] = lo0, lo1, lo2
            seg_hi[w, 0], seg_hi[w, 1], seg_hi[w, 2] = hi0, hi1, hi2


def _segment_lanes() -> int:
    """Lanes of the camera's label pass: numba's threads, at most 4 (each lane's shadow segments go
    to Open3D in one call of their own)."""
    return max(1, min(numba.get_num_threads(), 4))


def _segment_params(scene, lighting: Lighting):
    """The scene- and lighting-dependent inputs of the shadow-segment kernels, or None when the sun
    is below the horizon (no shadow rays): (sun float32 (3,), offset float32 (3,), eps, top_m,
    1 / sun_z, shadow_max_m as float32)."""
    if not lighting.sun[2] > -0.02:
        return None
    size_m = float(np.abs(np.asarray(scene.bounds_m, dtype=float)).max())
    offset = np.asarray(getattr(scene, "raw_offset_m", np.zeros(3)), np.float32)
    return (lighting.sun.astype(np.float32), offset, np.float32(2e-3 + 4e-6 * size_m),
            np.float32(scene.bounds_m[5]), np.float32(1.0 / max(float(lighting.sun[2]), 1e-3)),
            np.float32(lighting.shadow_max_m))


def _params_key(params) -> tuple:
    return tuple(float(v) for part in params for v in np.atleast_1d(part))


@functools.lru_cache(maxsize=None)
def _texture3_zyx() -> np.ndarray:
    """The baked 3-D noise texture (64, 64, 64, 4) as uint8 levels stored [z, y, x] (x fastest), for the kernels."""
    tex = _texture3()  # indexed [x, y, z]
    out = np.ascontiguousarray(np.round(tex.transpose(2, 1, 0, 3) * np.float32(255.0)).astype(np.uint8))
    out.setflags(write=False)
    return out


_EMPTY_F64 = np.zeros(0, np.float64)
_EMPTY_I64 = np.zeros(0, np.int64)
_EMPTY_TINT = np.zeros((0, 2), np.float32)


def _crown_sorted(tree_table):
    """Crown lookup of a tree table for the kernels, cached while the table lives.

    (sorted ids int64, lowest id, id - lowest -> row table int64 (empty unless the ids are dense),
    crown base z float64, crown depth float64, the two tint hashes of :func:`tree_tint` (R, 2)
    float32), rows in sorted-id order, the first of a repeated id.
    """
    if tree_table is None or len(tree_table) == 0:
        return _EMPTY_I64, 0, _EMPTY_I64, _EMPTY_F64, _EMPTY_F64, _EMPTY_TINT
    key = ("sorted", id(tree_table))
    hit = _CROWN_CACHE.get(key)
    if hit is not None and hit[0]() is tree_table:
        return hit[1]
    import weakref

    ids = np.asarray(tree_table.id, dtype=np.int64)
    base_z = np.asarray(tree_table.base_z_m, dtype=np.float64)
    base = base_z + np.asarray(tree_table.crown_base_m)
    span = np.maximum(base_z + np.asarray(tree_table.height_m) - base, 1e-6)
    order = np.argsort(ids, kind="stable")  # searchsorted finds the first row of a repeated id
    sorted_ids = np.ascontiguousarray(ids[order])
    lo, hi = int(sorted_ids[0]), int(sorted_ids[-1])
    rows = _EMPTY_I64
    if hi - lo <= 4 * len(ids) + 1024:
        rows = np.full(hi - lo + 1, -1, np.int64)
        rows[sorted_ids[::-1] - lo] = np.arange(len(ids))[::-1]  # the first of a repeated id wins
    tint = np.stack([_hash01(sorted_ids & 0xFFFFFFFF, sorted_ids >> 32, np.int64(k), 0x51A3) for k in (1, 2)], 1)
    value = (sorted_ids, lo, rows, np.ascontiguousarray(base[order], np.float64),
             np.ascontiguousarray(span[order], np.float64), np.ascontiguousarray(tint, np.float32))
    try:
        ref = weakref.ref(tree_table)
    except TypeError:
        return value
    if len(_CROWN_CACHE) > 8:
        _CROWN_CACHE.clear()
    _CROWN_CACHE[key] = (ref, value)
    return value


@functools.lru_cache(maxsize=64)
def _kind_tables(material_names: tuple, class_names: tuple) -> tuple[np.ndarray, np.ndarray]:
    kind_table = np.concatenate([material_kinds(list(material_names)), [_PLAIN]]).astype(np.int8)
    class_kind = np.concatenate([material_kinds(list(class_names)), [_PLAIN]]).astype(np.int8)
    return kind_table, class_kind


@functools.lru_cache(maxsize=64)
def _light_terms(lighting: Lighting):
    """The per-frame constants of :func:`_k_shade` for this lighting (cached: a frame's lighting repeats)."""
    s = lighting.sun
    sun_rgb, horizon, zenith, day = _sky_terms(lighting)
    sky_light = (_SKY_IRRADIANCE * np.float32(day)).astype(np.float32)
    bounce = (_GROUND_ALBEDO_BOUNCE * (sun_rgb * max(float(s[2]), 0.0) + _SKY_IRRADIANCE * np.float32(day)))
    grey = float(_SKY_IRRADIANCE.mean()) * np.float32(day) * np.array([0.95, 1.05, 0.8], np.float32)
    leaf_light = (np.float32(_FOLIAGE_AMBIENT) * grey).astype(np.float32)
    through_k = np.float32(_FOLIAGE_TRANSMISSION * max(float(s[2]), 0.0))
    haze_k = np.float32(-_KOSCHMIEDER / lighting.haze_visibility_m) if lighting.haze_visibility_m > 0 else np.float32(0)
    exposure = _BASE_EV + lighting.exposure_ev
    scale = np.float32((_LUT_SIZE - 1) / math.sqrt(_LUT_MAX) * math.sqrt(2.0**exposure))
    air = np.ascontiguousarray(_air_lut_cached(lighting.sun_direction_w), np.float32)
    return (s.astype(np.float32), sun_rgb.astype(np.float32), sky_light, leaf_light, bounce.astype(np.float32),
            through_k, haze_k, air, horizon.astype(np.float32), zenith.astype(np.float32),
            np.float32(math.cos(_SUN_ANGULAR_RADIUS_RAD)), bool(lighting.sun_disk), scale)


def _render_rgb_kernels(scene, hits, hit, dirs_w, t_m, lighting, origin_w):
    """:func:`render_rgb` in full mode through the fused kernels; None where they do not apply."""
    raw = getattr(hits, "_raw", None)
    if raw is None or not hasattr(raw, "primitive_ids") or origin_w is None:
        return None
    n = len(dirs_w)
    d = np.asarray(dirs_w, dtype=np.float32)  # a strided view of the rays is read in place
    t = np.ascontiguousarray(t_m, dtype=np.float32)
    hit = np.ascontiguousarray(hit, dtype=bool)
    materials = list(scene.materials)
    mat_table = np.array([m.albedo for m in materials] + [(0.5, 0.5, 0.5)], dtype=np.float32)
    kind_table, class_kind = _kind_tables(tuple(m.name for m in materials), tuple(scene.class_names))
    tables = raw.tables
    has_uv = tables.uv is not None
    uv_table = np.ascontiguousarray(tables.uv, np.float32) if has_uv else np.zeros((1, 3, 2), np.float32)
    bary = np.ascontiguousarray(raw.bary, np.float32) if has_uv else np.zeros((1, 2), np.float32)
    normal = np.ascontiguousarray(hits.normal_w, np.float32)
    tree_ids, crown_lo, crown_rows, crown_base, crown_span, crown_tint = _crown_sorted(
        getattr(scene, "tree_table", None))
    (s32, sun_rgb, sky_light, leaf_light, bounce, through_k, haze_k, air, horizon, zenith, disk_cos, disk,
     tone_scale) = _light_terms(lighting)
    origin = np.asarray(origin_w, np.float64)
    visible = np.zeros(n, np.float32)
    params = _segment_params(scene, lighting)
    if params is not None:
        made = hits.__dict__.get("_sun_segments")  # written by the camera's label pass for these params
        if made is not None and made[0] == _params_key(params):
            _, parts, box = made
        else:
            seg = np.empty((n, 6), np.float32)
            reach = np.empty(n, np.float32)
            li = np.empty(n, np.int32)
            box = np.zeros((2, 3))
            m = _k_segments(hit, d, t, origin, normal, *params, seg, reach, li, box)
            parts = [(seg[:m], reach[:m], li[:m])] if m else []
        reach_m = max((float(p[1].max()) for p in parts), default=0.0)
        for seg, _, li in parts:  # one occlusion cast per part (the label pass's lanes)
            occluded = np.asarray(scene.cast_any_segments(seg, reach_m=reach_m, raw_frame=True,
                                                          starts_box=(box[0], box[1])), dtype=bool)
            _k_visible(li, occluded, visible)
    rgb = np.empty((n, 3), np.uint8)
    _k_shade(hit, d, t, origin, normal, np.ascontiguousarray(raw.primitive_ids, np.uint32),
             np.ascontiguousarray(tables.material_id, np.int32), np.ascontiguousarray(hits.class_id, np.int32),
             np.ascontiguousarray(hits.instance_id, np.int64), bary, uv_table, has_uv, mat_table,
             kind_table, class_kind, tree_ids, np.int64(crown_lo), crown_rows, crown_base, crown_span, crown_tint,
             _texture2_u8(), _texture3_zyx(), s32, visible, sun_rgb, sky_light, leaf_light, bounce, through_k, haze_k,
             air, horizon, zenith, disk_cos, disk, _tone_lut(), tone_scale, rgb)
    return rgb
