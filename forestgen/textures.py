"""Baked surface textures: the procedural noise uasim's camera shades with, and PNG maps of it for USD.

One source of texture for both renderers. The periodic value-noise textures (:func:`noise2`,
:func:`noise3`) and the bark and ground patterns built on them (:func:`bark_factor`,
:func:`ground_terms`) are what ``uasim.scenes.shading`` evaluates per pixel; :func:`bake_maps` samples
the same functions at the pixel centres of a texture image, so the albedo PNGs a USD file references
(``UsdUVTexture``) hold what uasim's camera computes there (before its per-tree tint and lighting).
Foliage is shaded by uasim from 3-D noise of the world position, which a 2-D map cannot hold: the leaf
map is a 2-D pattern of the same kind (clumps, holes, pale tips), not the same values.

Maps per material: ``albedo`` (sRGB), ``normal`` (tangent space, OpenGL convention: +y along +v,
stored raw ``0.5 n + 0.5``), and for leaves ``translucency`` (sRGB, the colour of light a leaf
passes). Texture coordinates: bark ``u`` around the trunk, ``v`` along it (0..1 over the trunk,
:data:`BARK_V_TEXELS` noise texels); ground ``st = (x, y) / GROUND_TILE_M`` (world metres); leaves
and crowns their mesh UVs. PNG files are written by :func:`png_bytes` (no timestamps or other
metadata): the same maps give the same bytes.
"""

from __future__ import annotations

import functools
import struct
import zlib

import numpy as np

__all__ = [
    "BARK_V_TEXELS",
    "GROUND_COARSE_PER_M",
    "GROUND_FINE_OFFSET",
    "GROUND_FINE_PER_M",
    "GROUND_TILE_M",
    "LEAF_TRANSMITTANCE",
    "MAP_KINDS",
    "bake_maps",
    "bark_factor",
    "bake_noise",
    "bilinear2",
    "ground_colour",
    "ground_samples",
    "ground_terms",
    "hash01",
    "noise2",
    "noise3",
    "png_bytes",
    "smoothstep",
    "srgb_from_linear",
]

MAP_KINDS = ("bark", "foliage", "ground")
T2 = 256  # 2-D noise texture side (texels)
T3 = 64  # 3-D noise texture side (texels)
BARK_V_TEXELS = 48.0  # bark: v = 0..1 along the trunk spans 48 noise texels (u = 0..1 spans 256)
GROUND_COARSE_PER_M = 3.0  # ground patches: 3 noise texels per metre (the noise repeats every 85.3 m)
GROUND_FINE_PER_M = 27.0  # litter and twigs: 27 texels per metre, 9 repeats per coarse repeat
GROUND_FINE_OFFSET = 91.0  # texels: decorrelates the fine lookup from the coarse one
GROUND_TILE_M = T2 / GROUND_COARSE_PER_M  # the ground pattern's period, metres (both scales repeat)
GROUND_MOSS_TINT = (0.62, 1.05, 0.42)  # colour factors of moss patches
GROUND_DRY_TINT = (1.6, 1.4, 1.1)  # colour factors of pale dry leaves
# Diffuse transmittance of a leaf layer: green leaves pass roughly as much light as they reflect in the
# visible (Jacquemoud & Baret 1990, PROSPECT; typical visible transmittance 0.05-0.2 for green leaves).
LEAF_TRANSMITTANCE = 0.2

# Map sizes (width, height) in pixels, and the normal maps' bump strength (height units per texel).
_MAP_SIZE = {"bark": (256, 48), "foliage": (256, 256), "ground": (1024, 1024)}
_BUMP = {"bark": 1.5, "foliage": 1.0, "ground": 0.8}


# ---- noise ----------------------------------------------------------------------------------------


def hash01(ix: np.ndarray, iy: np.ndarray, iz: np.ndarray, seed: int) -> np.ndarray:
    """Uniform [0, 1) float32 from integer lattice coordinates (the lowbias32 hash of C. Wellons, 2018)."""
    h = (np.asarray(ix).astype(np.uint32) * np.uint32(0x8DA6B343)) ^ (
        np.asarray(iy).astype(np.uint32) * np.uint32(0xD8163841)
    )
    h ^= np.asarray(iz).astype(np.uint32) * np.uint32(0xCB1AB31F)
    h ^= np.uint32(seed & 0xFFFFFFFF)
    h ^= h >> np.uint32(16)
    h *= np.uint32(0x7FEB352D)
    h ^= h >> np.uint32(15)
    h *= np.uint32(0x846CA68B)
    h ^= h >> np.uint32(16)
    return h.astype(np.float32) * np.float32(1.0 / 4294967296.0)


def _value_noise_grid(shape: tuple[int, ...], spacing: int, seed: int) -> np.ndarray:
    """Periodic value noise on a texel grid: hashed lattice values every ``spacing`` texels, smoothstep-interpolated."""
    cells = tuple(n // spacing for n in shape)
    grids = np.meshgrid(*[np.arange(c) for c in cells], indexing="ij")
    coords = [g.ravel() for g in grids] + [np.zeros(grids[0].size, np.int64)] * (3 - len(cells))
    out = hash01(coords[0], coords[1], coords[2], seed).reshape(cells)
    t = np.arange(spacing, dtype=np.float32) / spacing
    w = t * t * (3.0 - 2.0 * t)
    for axis in range(len(shape)):
        a = np.moveaxis(out, axis, -1)
        up = a[..., :, None] * (1.0 - w) + np.roll(a, -1, axis=-1)[..., :, None] * w
        out = np.moveaxis(up.reshape(a.shape[:-1] + (shape[axis],)), -1, axis)
    return out.astype(np.float32)


def bake_noise(shape: tuple[int, ...], channels: tuple[tuple[int, ...], ...], seed: int) -> np.ndarray:
    """Texture (*shape, C) float32: channel c is the fractal sum (amplitudes 1, 1/2, ...) of octaves of
    the given spacings, stored at 8-bit levels (k / 255, as a texture map holds them)."""
    out = np.empty(shape + (len(channels),), np.float32)
    for c, spacings in enumerate(channels):
        acc = np.zeros(shape, np.float32)
        norm = 0.0
        for k, spacing in enumerate(spacings):
            acc += np.float32(0.5**k) * _value_noise_grid(shape, spacing, seed + 101 * c + 7 * k)
            norm += 0.5**k
        out[..., c] = acc / np.float32(norm)
    return (np.round(out * np.float32(255.0)) / np.float32(255.0)).astype(np.float32)


@functools.lru_cache(maxsize=None)
def noise2() -> np.ndarray:
    """The baked periodic 2-D noise (256, 256, 4) float32, indexed [row y, column x].

    Channels (mean 0.5): 0 fbm (lattice 32, 16, 8, 4 texels), 1 fine (2, 1), 2 medium (8, 4),
    3 coarse (64, 32, 16).
    """
    tex = bake_noise((T2, T2), ((32, 16, 8, 4), (2, 1), (8, 4), (64, 32, 16)), 0x2D)
    tex.setflags(write=False)
    return tex


@functools.lru_cache(maxsize=None)
def noise3() -> np.ndarray:
    """The baked periodic 3-D noise (64, 64, 64, 4) float32, indexed [x, y, z].

    Channels: 0 coarse fbm (16, 8, 4 texels), 1 fine (2, 1), 2 and 3 medium (8, 4).
    """
    tex = bake_noise((T3, T3, T3), ((16, 8, 4), (2, 1), (8, 4), (8, 4)), 0x3D)
    tex.setflags(write=False)
    return tex


def bilinear2(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Bilinear samples (N, 4) float32 of :func:`noise2` at texel coordinates x, y (N,), periodic;
    integer coordinates are texel centres (the convention of ``cv2.remap``)."""
    flat = noise2().reshape(T2 * T2, 4)
    x = np.asarray(x, np.float64)
    y = np.asarray(y, np.float64)
    x0, y0 = np.floor(x), np.floor(y)
    fx, fy = (x - x0).astype(np.float32)[:, None], (y - y0).astype(np.float32)[:, None]
    ix, iy = x0.astype(np.int64) & (T2 - 1), y0.astype(np.int64) & (T2 - 1)  # T2 is a power of two
    jx, jy = (ix + 1) & (T2 - 1), (iy + 1) & (T2 - 1)
    top = np.take(flat, iy * T2 + ix, axis=0)
    top += (np.take(flat, iy * T2 + jx, axis=0) - top) * fx
    bottom = np.take(flat, jy * T2 + ix, axis=0)
    bottom += (np.take(flat, jy * T2 + jx, axis=0) - bottom) * fx
    top += (bottom - top) * fy
    return top


# ---- patterns (shared with uasim.scenes.shading) ---------------------------------------------------


def smoothstep(e0: float, e1: float, x: np.ndarray) -> np.ndarray:
    t = np.clip((x - np.float32(e0)) * np.float32(1.0 / (e1 - e0)), 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def bark_factor(t0: np.ndarray, t1: np.ndarray, t2: np.ndarray) -> np.ndarray:
    """Bark brightness factor (N,) from noise channels 0 (fbm), 1 (fine: cracks) and 2 (medium): streaks
    ``0.35 + 1.3 (0.55 t2 + 0.45 t0)``, darkened to 60 % in cracks (``t1 < 0.3``)."""
    f = np.float32(0.35) + np.float32(1.3) * (np.float32(0.55) * t2 + np.float32(0.45) * t0)
    return f * np.where(t1 < 0.3, np.float32(0.6), np.float32(1.0))


def ground_terms(coarse: np.ndarray, fine: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(moss, dry, brightness) fractions (N,) of the ground from noise samples (N, 4) at the coarse
    (patches) and fine (litter, twigs) scales. Colour per channel c: ``base`` tinted toward
    ``base * GROUND_MOSS_TINT[c]`` by moss, then toward ``base * GROUND_DRY_TINT[c]`` by dry, times
    brightness (:func:`ground_colour`)."""
    patch = 0.45 * coarse[:, 0] + 0.3 * coarse[:, 3] + 0.25 * coarse[:, 2] + 0.12 * (fine[:, 0] - 0.5)
    moss = smoothstep(0.56, 0.64, patch)
    dry = (1.0 - moss) * (0.5 * smoothstep(0.6, 0.72, fine[:, 2] + 0.3 * (fine[:, 1] - 0.5)))
    f = (0.5 + 1.0 * fine[:, 0]) * (0.55 + 0.9 * fine[:, 1])
    return moss.astype(np.float32), dry.astype(np.float32), f.astype(np.float32)


def ground_samples(x_m: np.ndarray, y_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Noise samples (coarse, fine), each (N, 4), of the ground pattern at world positions (metres)."""
    return (bilinear2(x_m * GROUND_COARSE_PER_M, y_m * GROUND_COARSE_PER_M),
            bilinear2(x_m * GROUND_FINE_PER_M + GROUND_FINE_OFFSET, y_m * GROUND_FINE_PER_M + GROUND_FINE_OFFSET))


def ground_colour(base: np.ndarray, moss: np.ndarray, dry: np.ndarray, f: np.ndarray) -> np.ndarray:
    """Ground colour (N, 3) from albedo ``base`` (N, 3) or (3,) and :func:`ground_terms`."""
    base = np.broadcast_to(np.asarray(base, np.float32), (len(f), 3))
    col = base + moss[:, None] * (base * np.asarray(GROUND_MOSS_TINT, np.float32) - base)
    col = col + dry[:, None] * (base * np.asarray(GROUND_DRY_TINT, np.float32) - col)
    return col * f[:, None]


def _leaf_pattern(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Leaf brightness factor and pale-tip fraction (N,) at texel coordinates of the leaf map: the
    camera's foliage formula with 2-D noise in place of its 3-D noise."""
    a = bilinear2(x * 0.25, y * 0.25)
    b = bilinear2(x + 17.0, y + 17.0)
    clumps = 0.6 * a[:, 0] + 0.4 * b[:, 0]
    f = 0.45 + 1.1 * clumps * (0.5 + 0.5 * a[:, 1] + 0.9 * (b[:, 1] - 0.5))
    f *= 1.0 - 0.4 * smoothstep(0.4, 0.28, clumps)
    return f.astype(np.float32), (0.35 * smoothstep(0.5, 0.65, clumps)).astype(np.float32)


# ---- maps -----------------------------------------------------------------------------------------


def srgb_from_linear(linear: np.ndarray) -> np.ndarray:
    """uint8 sRGB (IEC 61966-2-1 transfer function) of linear values in [0, 1]."""
    c = np.clip(np.asarray(linear, np.float64), 0.0, 1.0)
    s = np.where(c <= 0.0031308, 12.92 * c, 1.055 * c ** (1.0 / 2.4) - 0.055)
    return np.round(s * 255.0).astype(np.uint8)


def _pixel_centres(kind: str) -> tuple[np.ndarray, np.ndarray]:
    """Texture coordinates (s, t) of every pixel centre of a map, row 0 at the top (t = 1), (H, W)."""
    w, h = _MAP_SIZE[kind]
    s = (np.arange(w) + 0.5) / w
    t = 1.0 - (np.arange(h) + 0.5) / h
    return np.meshgrid(s, t)


def _normal_map(height: np.ndarray, bump: float) -> np.ndarray:
    """Tangent-space normals (H, W, 3) of a periodic height field (H, W), row 0 at the top; +y is +t."""
    dhds = 0.5 * (np.roll(height, -1, axis=1) - np.roll(height, 1, axis=1))
    dhdt = 0.5 * (np.roll(height, 1, axis=0) - np.roll(height, -1, axis=0))  # rows grow downward
    n = np.stack([-bump * dhds, -bump * dhdt, np.ones_like(height)], axis=-1)
    return n / np.linalg.norm(n, axis=-1, keepdims=True)


@functools.lru_cache(maxsize=64)
def bake_maps(kind: str, albedo: tuple[float, float, float]) -> dict[str, np.ndarray]:
    """The texture maps of a material: ``{"albedo", "normal"[, "translucency"]}`` as uint8 (H, W, 3).

    ``kind``: one of :data:`MAP_KINDS`; ``albedo``: the material's linear RGB albedo. Albedo maps are
    sRGB; the normal map is raw ``round(255 (0.5 n + 0.5))``. Read-only arrays, cached per argument.
    """
    s, t = _pixel_centres(kind)
    if kind == "bark":
        tex = bilinear2(s.ravel() * T2, t.ravel() * BARK_V_TEXELS)
        factor = bark_factor(tex[:, 0], tex[:, 1], tex[:, 2])
        colour = np.asarray(albedo, np.float32) * factor[:, None]
        height = factor
    elif kind == "ground":
        coarse, fine = ground_samples(s.ravel() * GROUND_TILE_M, t.ravel() * GROUND_TILE_M)
        moss, dry, factor = ground_terms(coarse, fine)
        colour = ground_colour(albedo, moss, dry, factor)
        height = factor
    elif kind == "foliage":
        factor, tips = _leaf_pattern(s.ravel() * T2, t.ravel() * T2)
        base = np.asarray(albedo, np.float32) * factor[:, None]
        colour = base + tips[:, None] * base * np.array([0.5, 0.2, -0.4], np.float32)
        height = factor
    else:
        raise ValueError(f"unknown map kind {kind!r}; choose one of: {', '.join(MAP_KINDS)}")
    shape = s.shape
    maps = {
        "albedo": srgb_from_linear(colour.reshape(shape + (3,))),
        "normal": np.round(255.0 * (0.5 * _normal_map(height.reshape(shape), _BUMP[kind]) + 0.5)).astype(np.uint8),
    }
    if kind == "foliage":  # transmitted light: greener and yellower than the reflected, a little brighter
        trans = colour * (LEAF_TRANSMITTANCE / max(float(np.mean(albedo)), 1e-3)) * np.array([1.1, 1.2, 0.6], np.float32)
        maps["translucency"] = srgb_from_linear(trans.reshape(shape + (3,)))
    for a in maps.values():
        a.setflags(write=False)
    return maps


def _chunk(tag: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF)


def png_bytes(image: np.ndarray) -> bytes:
    """A PNG file (8-bit grey (H, W) or RGB (H, W, 3)) of ``image`` uint8, with no metadata chunks:
    the same pixels give the same bytes."""
    img = np.ascontiguousarray(image, np.uint8)
    if img.ndim == 2:
        colour_type, channels = 0, 1
    elif img.ndim == 3 and img.shape[2] == 3:
        colour_type, channels = 2, 3
    else:
        raise ValueError(f"PNG image must be (H, W) or (H, W, 3), got shape {img.shape}")
    h, w = img.shape[:2]
    rows = np.concatenate([np.zeros((h, 1), np.uint8), img.reshape(h, w * channels)], axis=1)  # filter 0
    header = struct.pack(">IIBBBBB", w, h, 8, colour_type, 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", header) + _chunk(b"IDAT", zlib.compress(rows.tobytes(), 1))
            + _chunk(b"IEND", b""))
