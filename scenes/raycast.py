"""The one ray-casting layer every sensor uses: a :class:`Scene` of labelled triangles over Open3D.

World frame: ENU (x east, y north, z up), metres. Every triangle carries an instance id (a tree id
for a forest), a semantic class and a material; :meth:`Scene.cast` returns them per ray in a
:class:`Hits`, batch first (one Open3D ``cast_rays`` call per cast, attribute lookup by numpy fancy
indexing, no Python loop per ray).

Big forests: Open3D has no instancing, so a scene keeps instanced geometry (a USD PointInstancer) as
prototypes plus per-instance transforms, bucketed into square tiles by base position. Each query
builds Open3D geometry only for the tiles it can reach (within its range of the query points, padded
by the largest instance's horizontal reach), in full detail within ``lod_distance_m`` and in the
prototype's low-detail variant beyond, with an LRU cache of tile triangles; the Open3D scene is
rebuilt only when a query needs tiles (or a level of detail) that the current one lacks. A query with
an infinite range reaches every tile: fine for small forests, slow for a million trees. Inside
:meth:`Scene.pin_geometry` later queries reuse the first query's tiles and details (a camera's
shadow rays test the geometry its primary rays hit, with no rebuild in between).

Sensors build their float32 rays themselves (:func:`rays_from_pose`) and cast them through the fast
paths :meth:`Scene.cast_unit_rays` and :meth:`Scene.cast_any_segments`. Large matrix products here
run in blocks small enough that OpenBLAS stays on the calling thread: its worker threads would
otherwise spin and take the cores from Open3D's.

Precision: Open3D casts in float32. Scenes within 4 km of the world origin are cast in world
coordinates; farther scenes are shifted by :attr:`Scene.raw_offset_m` first (so that float32 keeps
sub-millimetre resolution), and :meth:`Scene.raw_rays` gives the rays in that frame.
"""

from __future__ import annotations

import contextlib
import math
from collections import OrderedDict
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from uasim.scenes._open3d import o3d
from uasim.scenes.materials import Material, default_material
from uasim._numba import NUMBA_CACHE, numba
from uasim.errors import InputError

__all__ = ["Hits", "InstancedMeshes", "Material", "NearestSurface", "PackedMeshes", "Scene", "SceneMesh"]

_INVALID_ID = np.uint32(o3d.t.geometry.RaycastingScene.INVALID_ID)
# First-pass reach of clearance queries (m): collisions are decided within a few metres; points whose
# nearest surface is farther are answered exactly by a second, wider pass.
CLEARANCE_FIRST_PASS_M = 16.0
# Casts of at most this many rays with a finite range first test which rays hit within it (see
# Scene._cast_within); bigger casts (3-D LIDARs, cameras) mostly hit something and are cast directly.
SMALL_CAST_RAYS = 4096
# Extra reach, in tiles, of an unpinned Open3D scene build beyond what the query needs.
ACTIVATION_MARGIN_TILES = 0.5
# Float32 has a 24-bit mantissa: at 4096 m its spacing is 0.49 mm. Farther scenes are cast shifted.
_FLOAT32_SAFE_M = 4096.0


# ----------------------------------------------------------------------------------------------------
# Inputs: meshes


@dataclass(frozen=True)
class SceneMesh:
    """One labelled triangle mesh in world coordinates (metres, ENU).

    ``vertices`` (V, 3); ``faces`` (F, 3) vertex indices; ``uv`` texture coordinates, per vertex
    (V, 2) or per face corner (F, 3, 2), or None. ``instance_id`` is the id reported for hits on it.
    """

    vertices: np.ndarray
    faces: np.ndarray
    instance_id: int
    class_name: str
    material: Material
    uv: np.ndarray | None = None
    name: str = ""

    def __post_init__(self) -> None:
        label = f"mesh {self.name!r}" if self.name else "mesh"
        try:
            v = np.array(self.vertices, dtype=np.float64)
            f = np.array(self.faces)
        except (TypeError, ValueError):
            raise InputError(f"{label}: vertices and faces must be numeric arrays") from None
        if v.ndim != 2 or v.shape[1] != 3:
            raise InputError(f"{label}: vertices must have shape (V, 3), got {v.shape}")
        if f.size == 0:
            f = np.zeros((0, 3), np.int64)
        if f.ndim != 2 or f.shape[1] != 3 or not np.issubdtype(f.dtype, np.integer):
            raise InputError(f"{label}: faces must be integers of shape (F, 3), got {f.dtype} {f.shape}")
        if not np.isfinite(v).all():
            raise InputError(f"{label}: vertices must be finite")
        if f.size and (f.min() < 0 or f.max() >= len(v)):
            raise InputError(f"{label}: face indices must be in 0..{len(v) - 1}, got {f.min()}..{f.max()}")
        if not isinstance(self.material, Material):
            raise InputError(f"{label}: material must be a scenes.materials.Material, got {self.material!r}")
        uv = None
        if self.uv is not None:
            uv = np.array(self.uv, dtype=np.float32)
            if uv.shape == (len(v), 2):
                uv = uv[f]
            elif uv.shape != (len(f), 3, 2):
                raise InputError(f"{label}: uv must have shape (V, 2) or (F, 3, 2), got {uv.shape}")
        object.__setattr__(self, "vertices", v)
        object.__setattr__(self, "faces", f.astype(np.int64))
        object.__setattr__(self, "uv", uv)
        object.__setattr__(self, "instance_id", int(self.instance_id))
        object.__setattr__(self, "class_name", str(self.class_name))


@dataclass(frozen=True)
class PackedMeshes:
    """Triangles of many meshes in one set of arrays, with per-triangle labels.

    vertices (V, 3) float64 metres; faces (F, 3) int64; per triangle: instance (int64), class_id and
    material_id (int32, indices into the scene's lists), uv (F, 3, 2) float32 corners (NaN if none).
    """

    vertices: np.ndarray
    faces: np.ndarray
    instance: np.ndarray
    class_id: np.ndarray
    material_id: np.ndarray
    uv: np.ndarray

    @staticmethod
    def empty() -> PackedMeshes:
        return PackedMeshes(
            np.zeros((0, 3)), np.zeros((0, 3), np.int64), np.zeros(0, np.int64), np.zeros(0, np.int32),
            np.zeros(0, np.int32), np.zeros((0, 3, 2), np.float32),
        )

    @property
    def triangle_count(self) -> int:
        return len(self.faces)

    @staticmethod
    def concatenate(parts: Sequence[PackedMeshes]) -> PackedMeshes:
        parts = [p for p in parts if len(p.faces)]
        if not parts:
            return PackedMeshes.empty()
        if len(parts) == 1:
            return parts[0]
        starts = np.cumsum([0] + [len(p.vertices) for p in parts[:-1]])
        return PackedMeshes(
            np.concatenate([p.vertices for p in parts]),
            np.concatenate([p.faces + s for p, s in zip(parts, starts)]),
            np.concatenate([p.instance for p in parts]),
            np.concatenate([p.class_id for p in parts]),
            np.concatenate([p.material_id for p in parts]),
            np.concatenate([p.uv for p in parts]),
        )

    def transformed(self, world_from_local: np.ndarray) -> PackedMeshes:
        """The same triangles with vertices mapped by a (4, 4) transform (winding kept)."""
        m = np.asarray(world_from_local, np.float64)
        return PackedMeshes(
            self.vertices @ m[:3, :3].T + m[:3, 3], self.faces, self.instance, self.class_id,
            self.material_id, self.uv,
        )


@dataclass(frozen=True)
class InstancedMeshes:
    """Many placed copies of a few prototypes (what a USD PointInstancer describes).

    ``prototypes_full`` / ``prototypes_low``: one :class:`PackedMeshes` per prototype in prototype
    space (its ``instance`` column is ignored), in full and low detail (the same object where a
    prototype has one detail only). Per instance (N rows): ``positions`` (N, 3), ``orientations``
    (N, 4) unit quaternions in (i, j, k, real) order, ``scales`` (N, 3), ``proto_indices`` (N,),
    ``ids`` (N,) reported as the instance id of a hit. Instance i maps a prototype point p to
    ``world_from_instancer @ (positions[i] + R(orientations[i]) (scales[i] * p))``, the USD rule.
    ``label`` names instances in :attr:`Scene.instance_names` (``"tree"`` gives ``"tree 17"``).
    """

    prototypes_full: tuple[PackedMeshes, ...]
    prototypes_low: tuple[PackedMeshes, ...]
    positions: np.ndarray
    orientations: np.ndarray
    scales: np.ndarray
    proto_indices: np.ndarray
    ids: np.ndarray
    world_from_instancer: np.ndarray = field(default_factory=lambda: np.eye(4))
    label: str = "instance"

    def __post_init__(self) -> None:
        n = len(np.asarray(self.positions).reshape(-1, 3))
        pos = np.asarray(self.positions, np.float64).reshape(n, 3)
        quat = np.asarray(self.orientations, np.float64).reshape(-1, 4)
        scl = np.asarray(self.scales, np.float64).reshape(-1, 3)
        idx = np.asarray(self.proto_indices, np.int64).reshape(-1)
        ids = np.asarray(self.ids, np.int64).reshape(-1)
        for name, arr in (("orientations", quat), ("scales", scl), ("proto_indices", idx), ("ids", ids)):
            if len(arr) != n:
                raise InputError(f"instancer {self.label!r}: {name} has {len(arr)} rows, positions has {n}")
        if len(self.prototypes_full) != len(self.prototypes_low):
            raise InputError(f"instancer {self.label!r}: full and low prototype lists differ in length")
        if n and (idx.min() < 0 or idx.max() >= len(self.prototypes_full)):
            raise InputError(
                f"instancer {self.label!r}: proto_indices must be in 0..{len(self.prototypes_full) - 1}, "
                f"got {idx.min()}..{idx.max()}"
            )
        norm = np.linalg.norm(quat, axis=1, keepdims=True)
        quat = np.where(norm > 0, quat / np.where(norm > 0, norm, 1.0), [0.0, 0.0, 0.0, 1.0])
        object.__setattr__(self, "positions", pos)
        object.__setattr__(self, "orientations", quat)
        object.__setattr__(self, "scales", scl)
        object.__setattr__(self, "proto_indices", idx)
        object.__setattr__(self, "ids", ids)
        object.__setattr__(self, "world_from_instancer", np.asarray(self.world_from_instancer, np.float64))

    def base_positions_w(self, index=slice(None)) -> np.ndarray:
        """(n, 3) world positions (m) of the bases of instances ``index`` (all by default)."""
        w = self.world_from_instancer
        return self.positions[index] @ w[:3, :3].T + w[:3, 3]

    def instance_matrices(self, index: np.ndarray) -> np.ndarray:
        """World-from-prototype linear parts (n, 3, 3) and translations (n, 3) of instances ``index``."""
        q = self.orientations[index]
        x, y, z, w = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
        rot = np.empty((len(q), 3, 3))
        rot[:, 0, 0] = 1 - 2 * (y * y + z * z)
        rot[:, 0, 1] = 2 * (x * y - z * w)
        rot[:, 0, 2] = 2 * (x * z + y * w)
        rot[:, 1, 0] = 2 * (x * y + z * w)
        rot[:, 1, 1] = 1 - 2 * (x * x + z * z)
        rot[:, 1, 2] = 2 * (y * z - x * w)
        rot[:, 2, 0] = 2 * (x * z - y * w)
        rot[:, 2, 1] = 2 * (y * z + x * w)
        rot[:, 2, 2] = 1 - 2 * (x * x + y * y)
        w3 = self.world_from_instancer[:3, :3]
        lin = np.einsum("ij,njk->nik", w3, rot * self.scales[index][:, None, :])
        return lin, self.base_positions_w(index)

    def build(self, index: np.ndarray, detail: str) -> PackedMeshes:
        """World triangles of instances ``index`` (sorted int array) in ``detail`` ("full" or "low")."""
        protos = self.prototypes_full if detail == "full" else self.prototypes_low
        lin, trans = self.instance_matrices(index)
        parts = []
        pidx = self.proto_indices[index]
        for p in np.unique(pidx):
            proto = protos[p]
            if not len(proto.faces):
                continue
            sel = np.flatnonzero(pidx == p)
            n, nv, nf = len(sel), len(proto.vertices), len(proto.faces)
            # A stack of small (nv, 3) @ (3, 3) products: several times faster than the einsum, and
            # each one too small to wake OpenBLAS's threads (see _BLOCK_ROWS).
            verts = np.matmul(proto.vertices, lin[sel].transpose(0, 2, 1))
            verts += trans[sel][:, None, :]
            faces = proto.faces[None, :, :] + (np.arange(n, dtype=np.int64) * nv)[:, None, None]
            parts.append(
                PackedMeshes(
                    verts.reshape(-1, 3), faces.reshape(-1, 3), np.repeat(self.ids[index][sel], nf),
                    np.tile(proto.class_id, n), np.tile(proto.material_id, n), np.tile(proto.uv, (n, 1, 1)),
                )
            )
        return PackedMeshes.concatenate(parts)


# ----------------------------------------------------------------------------------------------------
# Output: hits

_LAZY = object()  # marks a Hits field not computed yet


class _LazyField:
    """A dataclass field computed from the raw Open3D answer on first access, then kept.

    Scene.cast fills only ``t_m`` and ``hit``; a sensor pays only for the fields it reads. A Hits built
    by hand (all fields given) never computes anything.
    """

    def __set_name__(self, owner, name: str) -> None:
        self.name = name

    def __get__(self, obj, objtype=None):
        if obj is None:
            return _LAZY  # the dataclass default
        value = obj.__dict__.get(self.name, _LAZY)
        if value is _LAZY:
            value = obj._compute(self.name)
            obj.__dict__[self.name] = value
        return value

    def __set__(self, obj, value) -> None:
        obj.__dict__[self.name] = value


class _RawCast:
    """What one cast_rays call answered, plus the label tables of the scene it ran on.

    ``t`` is read at once; primitive ids, normals and barycentric coordinates stay Open3D tensors
    until first read, so a sensor that needs ranges only does not pay for them. ``hit`` (a triangle
    within ``range_max``: a number, or one per ray) is computed from ``t`` when first read unless
    given; a sensor whose kernel reads ``t`` and the range limits itself never builds it.
    """

    __slots__ = ("origins_w", "rays", "offset_m", "t", "_hit", "range_max", "tables", "_answer", "_cache")

    def __init__(self, origins_w, rays, offset_m, t, hit, answer, tables, range_max=np.inf):
        # (N, 3) float64 (possibly a broadcast view), (1, 3) for one origin shared by N rays, or None:
        # the origins are those of the rays
        self.origins_w = origins_w
        self.rays = rays  # (N, 6) float32 as cast: origins shifted by offset_m, unit directions
        self.offset_m = offset_m
        self.t = t  # (N,) float32 (inf on a miss)
        self._hit = hit  # (N,) bool, or None until first read
        self.range_max = range_max
        self.tables = tables  # _Active
        self._answer = answer  # the dict cast_rays returned (Open3D tensors, or numpy arrays)
        self._cache = {}

    @property
    def hit(self) -> np.ndarray:
        """bool (N,): a triangle within ``range_max`` (set by a kernel that computed it alongside)."""
        if self._hit is None:
            t, range_max = self.t, self.range_max
            if np.ndim(range_max) == 0 and range_max == np.inf:
                self._hit = t < np.inf
            elif np.ndim(range_max) == 0 and range_max < 1e38:  # finite in float32 too: t <= it excludes inf
                self._hit = t <= range_max
            else:
                self._hit = (t <= range_max) & (t < np.inf)
        return self._hit

    @hit.setter
    def hit(self, value: np.ndarray) -> None:
        self._hit = value

    def t_in_range(self) -> np.ndarray:
        """float32 (N,) ``t`` where ``hit``, inf elsewhere (a fresh array: callers may change it)."""
        if np.ndim(self.range_max) == 0 and self.range_max == np.inf:
            return self.t.copy()
        return np.where(self.hit, self.t, np.float32(np.inf))

    def _field(self, key: str) -> np.ndarray:
        value = self._cache.get(key)
        if value is None:
            value = self._answer[key]
            if not isinstance(value, np.ndarray):
                value = value.numpy()
            self._cache[key] = value
        return value

    primitive_ids = property(lambda self: self._field("primitive_ids"))
    normals = property(lambda self: self._field("primitive_normals"))
    bary = property(lambda self: self._field("primitive_uvs"))


class _Scattered:
    """One field of cast_rays' answer for the rows ``index`` of N rays, the others ``fill``; built by
    :meth:`numpy` when a Hits field first needs it (see Scene._cast_within)."""

    __slots__ = ("n", "index", "answer", "key", "fill", "tail")

    def __init__(self, n, index, answer, key, fill, tail):
        self.n, self.index, self.answer, self.key, self.fill, self.tail = n, index, answer, key, fill, tail

    def numpy(self) -> np.ndarray:
        dtype = np.uint32 if self.key == "primitive_ids" else np.float32
        out = np.full((self.n, *self.tail), self.fill, dtype)
        if self.answer is not None:
            out[self.index] = self.answer[self.key].numpy()
        return out


class _RawSubset:
    """The rows ``index`` of a :class:`_RawCast`, each array gathered when first read."""

    def __init__(self, parent, index: np.ndarray, hit: np.ndarray):
        if isinstance(parent, _RawSubset):  # a subset of a subset: index the original answer once
            parent, index = parent._parent, parent._index.take(index)
        self._parent, self._index = parent, index
        self.offset_m, self.tables, self.hit = parent.offset_m, parent.tables, hit

    def _gather(self, name: str) -> np.ndarray:
        value = self.__dict__.get(name)
        if value is None:
            value = _rows(getattr(self._parent, name), self._index)
            self.__dict__[name] = value
        return value

    @property
    def origins_w(self):
        o = self._parent.origins_w
        if o is None:
            return None
        if len(o) == 1 and len(self._parent.t) != 1:  # one shared origin (a single row): keep it
            return o
        if o.ndim == 2 and o.strides[0] == 0 and len(o):  # one shared origin: stay a broadcast view
            return np.broadcast_to(o[0], (len(self._index), 3))
        return self._gather("origins_w")

    rays = property(lambda self: self._gather("rays"))
    t = property(lambda self: self._gather("t"))
    primitive_ids = property(lambda self: self._gather("primitive_ids"))
    normals = property(lambda self: self._gather("normals"))
    bary = property(lambda self: self._gather("bary"))


@dataclass(frozen=True, eq=False)
class Hits:
    """Per-ray results of :meth:`Scene.cast`; every array has length N (the number of rays).

    t_m: float32 distance in metres along the unit ray direction; inf on a miss or beyond range_max_m.
    hit: bool. point_w: (N, 3) float64 world point, NaN on a miss. normal_w: (N, 3) float32 unit
    geometric normal of the hit triangle, turned to face the ray (toward its origin), 0 on a miss.
    instance_id: int64, -1 on a miss. class_id: int32 index into Scene.class_names, -1 on a miss.
    material_id: int32 index into Scene.materials, -1 on a miss. uv: (N, 2) float32 texture
    coordinates at the hit (barycentric interpolation of the corners), NaN where none or a miss.
    cos_incidence: float32 |cos| of the angle between ray and normal, 0 on a miss.

    Every field is computed on first access from what Open3D returned (and kept), so a sensor pays
    only for what it reads. ``take`` keeps them lazy (computed for the selected rays
    only); ``dataclasses.replace`` gives an ordinary Hits.
    """

    t_m: np.ndarray = _LazyField()
    hit: np.ndarray = _LazyField()
    point_w: np.ndarray = _LazyField()
    normal_w: np.ndarray = _LazyField()
    instance_id: np.ndarray = _LazyField()
    class_id: np.ndarray = _LazyField()
    material_id: np.ndarray = _LazyField()
    uv: np.ndarray = _LazyField()
    cos_incidence: np.ndarray = _LazyField()
    # Per-material lookup tables with one extra trailing row (0) that index -1 (a miss) picks.
    _reflectance_lut: np.ndarray = field(default_factory=lambda: np.zeros(1, np.float32), repr=False)
    _albedo_lut: np.ndarray = field(default_factory=lambda: np.zeros((1, 3), np.float32), repr=False)
    _raw: _RawCast | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        if self._raw is None:
            missing = [k for k in _HIT_FIELDS if self.__dict__.get(k, _LAZY) is _LAZY]
            if missing:
                raise TypeError(f"Hits() missing field(s): {', '.join(missing)}")

    def __len__(self) -> int:
        t = self.__dict__.get("t_m", _LAZY)
        return len(t if t is not _LAZY else self._raw.t)

    @property
    def albedo(self) -> np.ndarray:
        """float32 (N, 3) linear-RGB diffuse albedo of the hit material, 0 on a miss."""
        return self._albedo_lut[self.material_id]

    def take(self, index) -> Hits:
        """The hits of the rays selected by ``index`` (a boolean mask or integer indices).

        Fields not read yet stay lazy: they are computed for the selected rays only, when read.
        """
        raw = self._raw
        if raw is None:
            return Hits(
                *(getattr(self, k)[index] for k in _HIT_FIELDS), _reflectance_lut=self._reflectance_lut,
                _albedo_lut=self._albedo_lut,
            )
        index = np.asarray(index)
        index = np.flatnonzero(index) if index.dtype == bool else index.astype(np.intp, copy=False).reshape(-1)
        sub = _RawSubset(raw, index, raw.hit.take(index))
        out = Hits(self.t_m.take(index), self.hit.take(index), _reflectance_lut=self._reflectance_lut,
                   _albedo_lut=self._albedo_lut, _raw=sub)
        for k in _HIT_FIELDS[2:] + ("_tri_index", "_dot_value"):  # fields already computed: select them
            value = self.__dict__.get(k, _LAZY)
            if value is not _LAZY and value is not None:
                out.__dict__[k] = _rows(value, index)
        return out

    # -- lazy fields ---------------------------------------------------------------------------------

    # Column by column below: numpy is several times faster on (N,) columns than on (N, 3) rows.

    def _tri(self) -> np.ndarray:
        """Index (intp) of each ray's triangle in the label tables; the trailing miss row for a miss."""
        tri = self.__dict__.get("_tri_index")
        if tri is None:
            raw = self._raw
            tri = np.where(raw.hit, raw.primitive_ids, np.uint32(raw.tables.triangle_count))  # take casts it
            self.__dict__["_tri_index"] = tri
        return tri

    def _dot(self) -> np.ndarray:
        dot = self.__dict__.get("_dot_value")
        if dot is None:
            n, r = self._raw.normals, self._raw.rays
            dot = np.einsum("ij,ij->i", n, r[:, 3:])  # n0 r3 + n1 r4 + n2 r5, in this order
            self.__dict__["_dot_value"] = dot
        return dot

    def _compute(self, name: str) -> np.ndarray:
        raw = self._raw
        if raw is None:
            raise AttributeError(name)
        tables = raw.tables
        if name == "t_m":
            return raw.t_in_range()
        if name == "hit":
            return raw.hit
        if name == "instance_id":
            return tables.instance.take(self._tri())
        if name == "class_id":
            return tables.class_id.take(self._tri())
        if name == "material_id":
            return tables.material_id.take(self._tri())
        if name == "cos_incidence":
            return np.where(raw.hit, np.abs(self._dot()), np.float32(0.0))
        if name == "normal_w":
            sign = np.where(raw.hit, np.where(self._dot() > 0, np.float32(-1.0), np.float32(1.0)), np.float32(0.0))
            out = np.empty_like(raw.normals)
            for i in range(3):
                np.multiply(raw.normals[:, i], sign, out=out[:, i])
            return out
        if name == "point_w":
            t = np.where(raw.hit, raw.t, np.float32(np.nan))
            out = np.empty((len(t), 3))
            for i in range(3):
                if raw.origins_w is not None:
                    o = raw.origins_w[:, i]
                else:
                    o = raw.rays[:, i].astype(np.float64) + raw.offset_m[i]
                np.add(o, t * raw.rays[:, 3 + i], out=out[:, i])
            return out
        if name == "uv":
            if tables.uv is None:
                return np.full((len(raw.t), 2), np.nan, np.float32)
            corners = _rows(tables.uv, self._tri())  # (N, 3, 2)
            u, v = raw.bary[:, 0], raw.bary[:, 1]
            out = np.empty((len(u), 2), np.float32)
            for i in range(2):
                c0 = corners[:, 0, i]
                out[:, i] = c0 + u * (corners[:, 1, i] - c0) + v * (corners[:, 2, i] - c0)
            return out
        raise AttributeError(name)  # pragma: no cover

    @property
    def reflectance(self) -> np.ndarray:
        """float32 (N,) 905 nm Lambertian reflectance of the hit material, 0 on a miss."""
        if self._raw is not None and self.__dict__.get("material_id", _LAZY) is _LAZY:
            return self._raw.tables.reflectance.take(self._tri())
        return self._reflectance_lut[self.material_id]

    @property
    def lambertian_return(self) -> np.ndarray:
        """float32 (N,) ``reflectance * cos_incidence``: the share of light a Lambertian surface sends
        back along the ray, before the loss with range (an active sensor's return); 0 on a miss."""
        out = self.reflectance
        if self._raw is not None and self.__dict__.get("cos_incidence", _LAZY) is _LAZY:
            # |n . d| where the reflectance is 0 (a miss) multiplies to 0: no mask needed
            out *= np.abs(self._dot())
        else:
            out *= self.cos_incidence
        return out


_HIT_FIELDS = ("t_m", "hit", "point_w", "normal_w", "instance_id", "class_id", "material_id", "uv", "cos_incidence")


@dataclass(frozen=True)
class NearestSurface:
    """Per query point: the nearest surface point and its labels (:meth:`Scene.nearest_surface`).

    ``distance_m`` float64 (N,), inf where nothing; ``point_w`` float64 (N, 3), NaN where nothing;
    ``instance_id`` int64, ``class_id`` and ``material_id`` int32 (N,), -1 where nothing.
    """

    distance_m: np.ndarray
    point_w: np.ndarray
    instance_id: np.ndarray
    class_id: np.ndarray
    material_id: np.ndarray

    @classmethod
    def missing(cls, n: int) -> NearestSurface:
        return cls(np.full(n, np.inf), np.full((n, 3), np.nan), np.full(n, -1, np.int64), np.full(n, -1, np.int32),
                   np.full(n, -1, np.int32))

    def replaced(self, mask: np.ndarray, other: NearestSurface) -> NearestSurface:
        """These answers with the rows ``mask`` taken from ``other`` (answers for those rows only)."""
        fields = {}
        for name in ("distance_m", "point_w", "instance_id", "class_id", "material_id"):
            value = getattr(self, name).copy()
            value[mask] = getattr(other, name)
            fields[name] = value
        return NearestSurface(**fields)


# ----------------------------------------------------------------------------------------------------
# Internals: Open3D geometry, tiles, names


@dataclass(frozen=True)
class _Geometry:
    """One Open3D geometry's float32 arrays (shifted by the scene offset) and labels."""

    vertices32: np.ndarray
    faces32: np.ndarray
    instance: np.ndarray
    class_id: np.ndarray
    material_id: np.ndarray
    uv: np.ndarray
    has_uv: bool

    @staticmethod
    def from_packed(packed: PackedMeshes, offset_m: np.ndarray) -> _Geometry:
        return _Geometry(
            np.ascontiguousarray(packed.vertices - offset_m, np.float32),
            np.ascontiguousarray(packed.faces, np.uint32),
            packed.instance, packed.class_id, packed.material_id, packed.uv, bool(not np.isnan(packed.uv).all()),
        )

    @property
    def triangle_count(self) -> int:
        return len(self.faces32)


@dataclass(frozen=True)
class _Active:
    """The Open3D scene of the current geometry set (one merged geometry) and its label tables.

    Each table has one extra trailing row, the miss sentinel (-1, NaN uv, 0 reflectance), so that
    ``table[where(hit, primitive_id, triangle_count)]`` labels every ray with one gather.
    """

    scene: object | None
    tiles: dict
    instance: np.ndarray
    class_id: np.ndarray
    material_id: np.ndarray
    reflectance: np.ndarray
    uv: np.ndarray | None
    triangle_count: int
    # Per instancer layer: int8 (tile_count,) detail of each tile in this scene (0 absent, 1 low, 2 full).
    detail: tuple = ()
    # A prepared scene's (route points (K, 2) metres, reach m): see Scene.prepare.
    route: tuple | None = None


_DETAIL_CODE = {"low": 1, "full": 2}
# Tilings whose grid rectangle has more cells than this keep no dense tile grid (the query check then
# takes the dictionary path); a 32 km square forest in 64 m tiles has 250,000.
_MAX_GRID_CELLS = 16_000_000


class _Tiling:
    """Instances of one InstancedMeshes bucketed into square tiles by world base position."""

    def __init__(self, layer: InstancedMeshes, tile_size_m: float):
        self.layer = layer
        self.tile_size_m = tile_size_m
        n = len(layer.positions)
        lo, hi, reach = _instance_bounds(layer)
        self.bounds_lo, self.bounds_hi = lo, hi
        self.pad_m = reach  # the largest horizontal distance from a base to its geometry
        if n == 0:
            self.origin_xy = np.zeros(2)
            self.nx = self.ny = 0
            self.keys = self.tile_ix = self.tile_iy = np.zeros(0, np.int64)
            self.starts = self.counts = np.zeros(0, np.int64)
            self.order = np.zeros(0, np.int64)
            return
        base_w = layer.base_positions_w()
        self.origin_xy = base_w[:, :2].min(axis=0)
        cell = np.floor((base_w[:, :2] - self.origin_xy) / tile_size_m).astype(np.int64)
        del base_w
        self.nx, self.ny = int(cell[:, 0].max()) + 1, int(cell[:, 1].max()) + 1
        key = cell[:, 0] * self.ny + cell[:, 1]
        del cell
        self.order = np.argsort(key, kind="stable")  # stable: instances stay in file order within a tile
        self.keys, self.starts, self.counts = np.unique(key[self.order], return_index=True, return_counts=True)
        self.tile_ix, self.tile_iy = self.keys // self.ny, self.keys % self.ny
        self.grid = None  # (nx, ny) int32 tile index of each grid cell, -1 where no instance lies
        if self.nx * self.ny <= _MAX_GRID_CELLS:
            self.grid = np.full((self.nx, self.ny), -1, np.int32)
            self.grid[self.tile_ix, self.tile_iy] = np.arange(self.tile_count, dtype=np.int32)

    def covered(self, have: np.ndarray, lo_xy, hi_xy, range_m: float, lod_distance_m: float, exact: bool) -> bool:
        """Whether a scene whose tiles have the details ``have`` (int8 per tile: 0 absent, 1 low, 2 full)
        holds every tile :meth:`reach` would give for this query: at exactly the detail it asks for
        (``exact``), or at that detail or finer."""
        if self.tile_count == 0:
            return True
        if self.grid is None:
            want = self.reach(np.asarray(lo_xy), np.asarray(hi_xy), range_m, lod_distance_m)
            got = [int(have[t]) for t in want]
            need = [_DETAIL_CODE[d] for d in want.values()]
            return all((g == n) if exact else (g >= n) for g, n in zip(got, need))
        return _covers_kernel(
            self.grid, have, float(lo_xy[0]), float(lo_xy[1]), float(hi_xy[0]), float(hi_xy[1]), float(range_m),
            float(lod_distance_m), float(self.pad_m), float(self.tile_size_m), float(self.origin_xy[0]),
            float(self.origin_xy[1]), bool(exact),
        )

    @property
    def tile_count(self) -> int:
        return len(self.starts)

    def reach(self, lo_xy: np.ndarray, hi_xy: np.ndarray, range_m: float, lod_distance_m: float) -> dict[int, str]:
        """Tiles whose instances may lie within ``range_m`` of the box [lo_xy, hi_xy]: tile -> detail."""
        if self.tile_count == 0:
            return {}
        ts = self.tile_size_m
        cand = self._candidates(lo_xy, hi_xy, range_m + self.pad_m)
        cx0 = self.origin_xy[0] + self.tile_ix[cand] * ts
        cy0 = self.origin_xy[1] + self.tile_iy[cand] * ts
        dx = np.maximum(0.0, np.maximum(cx0 - hi_xy[0], lo_xy[0] - (cx0 + ts)))
        dy = np.maximum(0.0, np.maximum(cy0 - hi_xy[1], lo_xy[1] - (cy0 + ts)))
        dist = np.hypot(dx, dy) - self.pad_m  # lower bound on the distance to any geometry of the tile
        keep = dist <= range_m
        reach, full = cand[keep], dist[keep] <= lod_distance_m
        return {int(t): ("full" if f else "low") for t, f in zip(reach, full)}

    def _candidates(self, lo_xy: np.ndarray, hi_xy: np.ndarray, reach_m: float) -> np.ndarray:
        """Tiles in the grid rectangle covering the box grown by ``reach_m`` (all tiles if that is more).

        Enumerates the rectangle's cells and finds them by binary search, so a query's cost depends
        on the area it reaches, not on how many tiles the forest has.
        """
        everything = np.arange(self.tile_count)
        if not math.isfinite(reach_m):
            return everything
        ts, (ox, oy) = self.tile_size_m, self.origin_xy
        ix0 = max(0, math.floor((lo_xy[0] - reach_m - ox) / ts))
        ix1 = min(self.nx - 1, math.floor((hi_xy[0] + reach_m - ox) / ts))
        iy0 = max(0, math.floor((lo_xy[1] - reach_m - oy) / ts))
        iy1 = min(self.ny - 1, math.floor((hi_xy[1] + reach_m - oy) / ts))
        if ix1 < ix0 or iy1 < iy0:
            return everything[:0]
        if (ix1 - ix0 + 1) * (iy1 - iy0 + 1) >= self.tile_count:
            return everything
        gx, gy = np.meshgrid(np.arange(ix0, ix1 + 1), np.arange(iy0, iy1 + 1), indexing="ij")
        want = (gx * self.ny + gy).ravel()
        pos = np.minimum(np.searchsorted(self.keys, want), self.tile_count - 1)
        return pos[self.keys[pos] == want]

    def build(self, tile: int, detail: str) -> PackedMeshes:
        s, c = self.starts[tile], self.counts[tile]
        return self.layer.build(self.order[s : s + c], detail)


def _prototype_corners(layer: InstancedMeshes) -> tuple[np.ndarray, np.ndarray]:
    """(P, 8, 3) corners of each prototype's AABB (both details) and (P,) whether it has triangles."""
    corners = np.zeros((len(layer.prototypes_full), 8, 3))
    valid = np.zeros(len(layer.prototypes_full), bool)
    signs = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)], float)
    for p, (full, low) in enumerate(zip(layer.prototypes_full, layer.prototypes_low)):
        verts = [m.vertices[np.unique(m.faces)] for m in (full, low) if len(m.faces)]
        if verts:
            v = np.concatenate(verts)
            a, b = v.min(axis=0), v.max(axis=0)
            corners[p] = a + signs * (b - a)
            valid[p] = True
    return corners, valid


def _instance_reach(layer: InstancedMeshes, index: np.ndarray) -> np.ndarray:
    """(n,) the largest horizontal distance (m) from each instance's base to its geometry: the farthest
    transformed corner of its prototype's AABB (|A p| is convex, so a box's farthest point is a corner)."""
    corners, _ = _prototype_corners(layer)
    lin, _ = layer.instance_matrices(index)
    offsets = np.einsum("nij,nkj->nki", lin[:, :2, :], corners[layer.proto_indices[index]])  # (n, 8, 2)
    return np.sqrt((offsets**2).sum(-1)).max(axis=1)


def _instance_bounds(layer: InstancedMeshes, chunk: int = 65536) -> tuple[np.ndarray, np.ndarray, float]:
    """World AABB (lo, hi) of all instances, and the largest horizontal base-to-geometry distance.

    Each prototype's AABB corners (both details) are transformed per instance, in chunks.
    """
    n = len(layer.positions)
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    reach = 0.0
    if n == 0:
        return lo, hi, reach
    corners, valid = _prototype_corners(layer)
    for s in range(0, n, chunk):
        index = np.arange(s, min(n, s + chunk))
        index = index[valid[layer.proto_indices[index]]]
        if not len(index):
            continue
        lin, trans = layer.instance_matrices(index)
        pts = np.einsum("nij,nkj->nki", lin, corners[layer.proto_indices[index]]) + trans[:, None, :]
        lo = np.minimum(lo, pts.reshape(-1, 3).min(axis=0))
        hi = np.maximum(hi, pts.reshape(-1, 3).max(axis=0))
        reach = max(reach, float(np.sqrt(((pts[:, :, :2] - trans[:, None, :2]) ** 2).sum(-1)).max()))
    return lo, hi, reach


@numba.njit(cache=NUMBA_CACHE, nogil=True)
def _covers_kernel(grid, have, lo_x, lo_y, hi_x, hi_y, range_m, lod_m, pad_m, ts, ox, oy, exact):
    """:meth:`_Tiling.covered` over the dense tile grid, with the arithmetic of :meth:`_Tiling.reach`."""
    nx, ny = grid.shape
    reach = range_m + pad_m
    if math.isfinite(reach):
        ix0 = max(0, math.floor((lo_x - reach - ox) / ts))
        ix1 = min(nx - 1, math.floor((hi_x + reach - ox) / ts))
        iy0 = max(0, math.floor((lo_y - reach - oy) / ts))
        iy1 = min(ny - 1, math.floor((hi_y + reach - oy) / ts))
    else:
        ix0, ix1, iy0, iy1 = 0, nx - 1, 0, ny - 1
    for ix in range(ix0, ix1 + 1):
        cx0 = ox + ix * ts
        dx = max(0.0, max(cx0 - hi_x, lo_x - (cx0 + ts)))
        for iy in range(iy0, iy1 + 1):
            t = grid[ix, iy]
            if t < 0:
                continue
            cy0 = oy + iy * ts
            dy = max(0.0, max(cy0 - hi_y, lo_y - (cy0 + ts)))
            dist = math.hypot(dx, dy) - pad_m
            if not dist <= range_m:
                continue
            need = 2 if dist <= lod_m else 1
            got = have[t]
            if (got != need) if exact else (got < need):
                return False
    return True


@numba.njit(cache=NUMBA_CACHE, nogil=True)
def _near_route_kernel(route_xy, cx, cy, half_diag, slack):
    """Whether a box of centre (cx, cy) and half-diagonal ``half_diag`` lies within ``slack`` of a route point."""
    for k in range(len(route_xy)):
        if math.hypot(route_xy[k, 0] - cx, route_xy[k, 1] - cy) + half_diag <= slack:
            return True
    return False


class _InstanceNames(Mapping):
    """id -> name for static prims (a dict) and instancers (``"<label> <id>"``), without per-tree objects."""

    def __init__(self, static: Mapping[int, str], layers: Sequence[InstancedMeshes]):
        self._static = dict(static)
        self._layers = [(layer.label, np.unique(layer.ids)) for layer in layers]

    def __getitem__(self, key) -> str:
        key = int(key)
        for label, ids in self._layers:
            i = np.searchsorted(ids, key)
            if i < len(ids) and ids[i] == key:
                return f"{label} {key}"
        return self._static[key]

    def __iter__(self) -> Iterator[int]:
        yield from self._static
        for _, ids in self._layers:
            for i in ids:
                yield int(i)

    def __len__(self) -> int:
        return len(self._static) + sum(len(ids) for _, ids in self._layers)

    def __repr__(self) -> str:
        return f"<instance names: {len(self)} entries>"


def _as_points(name: str, value, n: int | None = None) -> np.ndarray:
    """float64 (N, 3) from (N, 3) or (3,) (broadcast to n rows); raise InputError otherwise."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a numeric array of shape (N, 3)") from None
    if arr.ndim == 1 and arr.shape == (3,) and n is not None:
        arr = np.broadcast_to(arr, (n, 3))
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise InputError(f"{name} must have shape (N, 3), got {arr.shape}")
    if n is not None and len(arr) != n:
        raise InputError(f"{name} has {len(arr)} rows, expected {n}")
    if not np.isfinite(arr).all():
        raise InputError(f"{name} must be finite")
    return arr


def _rows(a: np.ndarray, index: np.ndarray) -> np.ndarray:
    """``a[index]`` for integer indices: np.take gathers (N, k) rows several times faster."""
    return np.take(a, index, axis=0)


def _bbox(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """float64 (lo, hi) of the first three columns of (N, >= 3) points (NaN propagates, as in min/max).

    One compiled pass over the rows when they are C-contiguous float32 or float64 (200,000 shadow
    segments: 0.4 ms instead of 1-2 ms of strided column reductions)."""
    if len(points) == 1:
        p = np.array(points[0, :3], np.float64)
        return p, p
    if (isinstance(points, np.ndarray) and points.dtype in (np.float32, np.float64) and points.ndim == 2
            and points.shape[1] >= 3 and points.flags.c_contiguous):
        out = np.empty((2, 3))
        _bbox_kernel(points, out)
        return out[0], out[1]
    cols = [points[:, i] for i in range(3)]
    return np.array([c.min() for c in cols], np.float64), np.array([c.max() for c in cols], np.float64)


@numba.njit(cache=NUMBA_CACHE, nogil=True)
def _lengths_ok_kernel(arr, allow_inf):  # pragma: no cover - compiled
    """Every value >= 0 (not NaN), and finite unless ``allow_inf`` (no early exit: it vectorises)."""
    bad = 0
    for i in range(len(arr)):
        v = arr[i]
        bad |= np.int64(not v >= 0.0) | np.int64((not allow_inf) and v == np.inf)
    return bad == 0


@numba.njit(cache=NUMBA_CACHE, nogil=True)
def _bbox_kernel(points, out):  # pragma: no cover - compiled
    """out[0] = column minima, out[1] = column maxima of points[:, :3] (N >= 1); NaN for a column
    holding a NaN."""
    lo0, lo1, lo2 = np.inf, np.inf, np.inf
    hi0, hi1, hi2 = -np.inf, -np.inf, -np.inf
    nan0, nan1, nan2 = False, False, False
    for i in range(len(points)):
        x, y, z = np.float64(points[i, 0]), np.float64(points[i, 1]), np.float64(points[i, 2])
        lo0 = x if x < lo0 else lo0
        hi0 = x if x > hi0 else hi0
        lo1 = y if y < lo1 else lo1
        hi1 = y if y > hi1 else hi1
        lo2 = z if z < lo2 else lo2
        hi2 = z if z > hi2 else hi2
        nan0 |= x != x
        nan1 |= y != y
        nan2 |= z != z
    out[0, 0], out[0, 1], out[0, 2] = lo0, lo1, lo2
    out[1, 0], out[1, 1], out[1, 2] = hi0, hi1, hi2
    for c, bad in ((0, nan0), (1, nan1), (2, nan2)):
        if bad:
            out[0, c] = np.nan
            out[1, c] = np.nan


def _as_length(name: str, value) -> float:
    """A non-negative length in metres (inf allowed) from a number; raise InputError otherwise."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a number >= 0, got {value!r}") from None
    if not v >= 0:
        raise InputError(f"{name} must be >= 0, got {value!r}")
    return v


class CheckedLengths:
    """Per-ray ranges (metres) checked once, for a sensor that casts with the same table every time
    (a camera's per-pixel reach): :meth:`Scene.cast_unit_rays` takes it as ``range_max_m`` without
    checking the N values again. ``values``: a read-only float64 (N,) copy; ``max_m`` their maximum."""

    __slots__ = ("values", "max_m")

    def __init__(self, values, name: str = "range_max_m"):
        arr = np.asarray(values, np.float64)
        if arr.ndim != 1:
            raise InputError(f"{name} must be an array of numbers, got shape {arr.shape}")
        arr = np.array(_as_lengths(name, arr, len(arr)))  # a copy of our own: nobody else can change it
        arr.setflags(write=False)
        self.values = arr
        self.max_m = float(arr.max()) if len(arr) else 0.0

    def __len__(self) -> int:
        return len(self.values)


def _as_lengths(name: str, value, n: int, *, allow_inf: bool = True) -> np.ndarray:
    """float64 (N,) of non-negative lengths from a scalar or (N,) array."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a number or an array of N numbers, got {value!r}") from None
    if arr.ndim > 1 or (arr.ndim == 1 and len(arr) != n):
        raise InputError(f"{name} must be a number or an array of {n} numbers, got shape {arr.shape}")
    if arr.ndim == 1 and arr.flags.c_contiguous:  # one compiled pass (a camera frame's 300,000 ranges)
        ok = _lengths_ok_kernel(arr, allow_inf)
    else:
        ok = not (np.isnan(arr).any() or (arr < 0).any() or (not allow_inf and np.isinf(arr).any()))
    if not ok:
        bad = arr[np.isnan(arr) | (arr < 0) | (np.isinf(arr) & (not allow_inf))].ravel()[0]
        raise InputError(f"{name} must be >= 0, got {bad}")
    return np.broadcast_to(arr, (n,))


# ----------------------------------------------------------------------------------------------------
# Sensor rays: world rays from a pattern and a pose, without waking OpenBLAS's threads

# Rows per matrix product. OpenBLAS runs a product of m x n x k <= 262,144 on the calling thread;
# bigger ones wake its worker threads, which then spin for a while and take the cores from Open3D's
# ray-casting threads (a LIDAR scan ran 2.5x slower). Blocks of 4096 rows keep every product here
# single-threaded.
_BLOCK_ROWS = 4096


def homogeneous(directions: np.ndarray) -> np.ndarray:
    """float64 (N, 4) ``[d, 1]`` rows from (N, 3) directions, for :func:`rays_from_pose`."""
    out = np.empty((len(directions), 4))
    out[:, :3] = directions
    out[:, 3] = 1.0
    return out


def is_rotation(rotation: np.ndarray) -> bool:
    """Whether a (3, 3) matrix, or every matrix of a (T, 3, 3) stack, is orthonormal to 1e-9, so that
    it keeps unit vectors unit."""
    r = np.asarray(rotation, np.float64)
    if r.shape[-2:] != (3, 3) or r.ndim not in (2, 3):
        return False
    return _all_rotations_kernel(np.ascontiguousarray(r).reshape(-1, 3, 3))


@numba.njit(cache=NUMBA_CACHE, nogil=True)
def _all_rotations_kernel(stack):  # pragma: no cover - compiled
    """max |r^T r - I| <= 1e-9 for every r of the (T, 3, 3) stack (False for NaN), in one call: a
    trajectory scan holds one matrix per firing block, thousands per scan."""
    for k in range(stack.shape[0]):
        r = stack[k]
        for i in range(3):
            for j in range(3):
                dot = r[0, i] * r[0, j] + r[1, i] * r[1, j] + r[2, i] * r[2, j]
                err = abs(dot - (1.0 if i == j else 0.0))
                if not err <= 1e-9:
                    return False
    return True


def rotate_rows(v: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """float64 (N, 3) ``v @ rotation.T``: each row of ``v`` rotated, in single-threaded blocks."""
    rot_t = np.ascontiguousarray(np.asarray(rotation, np.float64).T)
    out = np.empty((len(v), 3))
    for s in range(0, len(v), _BLOCK_ROWS):
        np.dot(v[s:s + _BLOCK_ROWS], rot_t, out=out[s:s + _BLOCK_ROWS])
    return out


def rays_from_pose(directions_h: np.ndarray, rotation: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """float32 (N, 6) rays ``[origin, rotation @ d]`` for :meth:`Scene.cast_unit_rays`.

    ``directions_h`` (N, 4) float64 ``[d, 1]`` (:func:`homogeneous`) with unit sensor-frame
    directions d; ``rotation`` (3, 3) orthonormal (world from sensor); ``origin`` (3,) metres, in
    the frame the rays are cast in (``origin_w - scene.raw_offset_m`` for ``raw_frame=True``). One
    (4, 6) product per block, in float64 and rounded once to float32.
    """
    m = np.zeros((4, 6))
    m[:3, 3:] = np.asarray(rotation, np.float64).T
    m[3, :3] = origin
    out = np.empty((len(directions_h), 6), np.float32)
    for s in range(0, len(directions_h), _BLOCK_ROWS):
        out[s:s + _BLOCK_ROWS] = directions_h[s:s + _BLOCK_ROWS] @ m
    return out


# From this many rays (a camera frame, a VLP-16 scan) unit_rays builds them on all of numba's threads;
# fewer are built serially (a parallel launch costs more than a small ray set).
PARALLEL_RAYS = 100_000


def unit_rays(directions: np.ndarray, rotation: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """:func:`rays_from_pose` for unit (N, 3) ``directions`` and an orthonormal ``rotation``, in one
    compiled pass: the same bytes, about twice as fast, and no (N, 4) homogeneous copy. float32
    directions are read as they are (the products run in float64 all the same)."""
    out = np.empty((len(directions), 6), np.float32)
    d = directions if getattr(directions, "dtype", None) == np.float32 else np.asarray(directions, np.float64)
    kernel = _rays_kernel_parallel if len(d) >= PARALLEL_RAYS else _rays_kernel
    kernel(np.ascontiguousarray(d), np.ascontiguousarray(rotation, np.float64),
           np.ascontiguousarray(origin, np.float64), out)
    return out


def moving_unit_rays(directions: np.ndarray, pose_index: np.ndarray, rotations: np.ndarray,
                     origins: np.ndarray) -> np.ndarray:
    """:func:`unit_rays` with a pose per ray: ray ``r`` uses pose ``pose_index[r % B]`` (B = len(pose_index)).

    ``directions`` (R, 3) unit, sensor frame, R a multiple of B (sub-ray major, as a LIDAR pattern lays
    its sub-rays out: ray ``s * B + b`` is sub-ray ``s`` of pulse ``b``); ``rotations`` (T, 3, 3)
    orthonormal and ``origins`` (T, 3) of the T poses. Each ray is the bytes :func:`unit_rays` gives for
    its pose, without the (R, 3, 3) gathers a per-ray ``einsum`` needs.
    """
    d = directions if getattr(directions, "dtype", None) == np.float32 else np.asarray(directions, np.float64)
    pose_index = np.ascontiguousarray(pose_index, np.int64)
    if len(pose_index) == 0 or len(d) % len(pose_index):
        raise InputError(f"{len(d)} directions are not a whole number of {len(pose_index)} pulses")
    out = np.empty((len(d), 6), np.float32)
    _moving_rays_kernel(np.ascontiguousarray(d), pose_index, np.ascontiguousarray(rotations, np.float64),
                        np.ascontiguousarray(origins, np.float64), out)
    return out


@numba.njit(cache=NUMBA_CACHE, nogil=True, parallel=True)
def _moving_rays_kernel(dirs, pose_index, rot, origin, out):  # pragma: no cover - compiled
    """Rays of :func:`moving_unit_rays`, blocks of 8,192 in parallel; the sums of :func:`_rays_kernel`."""
    n, b = len(dirs), len(pose_index)
    for q in numba.prange((n + 8191) // 8192):
        for i in range(q * 8192, min(n, q * 8192 + 8192)):
            k = pose_index[i % b]
            d0, d1, d2 = dirs[i, 0], dirs[i, 1], dirs[i, 2]
            out[i, 0] = np.float32(origin[k, 0])
            out[i, 1] = np.float32(origin[k, 1])
            out[i, 2] = np.float32(origin[k, 2])
            out[i, 3] = np.float32(d0 * rot[k, 0, 0] + d1 * rot[k, 0, 1] + d2 * rot[k, 0, 2] + 0.0)
            out[i, 4] = np.float32(d0 * rot[k, 1, 0] + d1 * rot[k, 1, 1] + d2 * rot[k, 1, 2] + 0.0)
            out[i, 5] = np.float32(d0 * rot[k, 2, 0] + d1 * rot[k, 2, 1] + d2 * rot[k, 2, 2] + 0.0)


@numba.njit(cache=NUMBA_CACHE, nogil=True, parallel=True)
def _rays_kernel_parallel(dirs, rot, origin, out):  # pragma: no cover - compiled
    """:func:`_rays_kernel` over blocks of 8,192 rays in parallel (the same bytes)."""
    n = len(dirs)
    for q in numba.prange((n + 8191) // 8192):
        lo = q * 8192
        _rays_kernel(dirs[lo:min(n, lo + 8192)], rot, origin, out[lo:min(n, lo + 8192)])


@numba.njit(cache=NUMBA_CACHE, nogil=True)
def _rays_kernel(dirs, rot, origin, out):  # pragma: no cover - compiled
    """float32 (N, 6) rays ``[origin, rot @ d]`` of unit directions dirs (N, 3) float64 or float32
    (widened to float64), into ``out``.

    The bytes of :func:`rays_from_pose`: the sums in its order, in float64, rounded once (the trailing
    ``+ 0.0`` is its ``1 * 0`` term, which turns a sum of negative zeros into +0). Serial; large ray
    sets run it in blocks through :func:`_rays_kernel_parallel`.
    """
    o0, o1, o2 = np.float32(origin[0]), np.float32(origin[1]), np.float32(origin[2])
    for i in range(len(dirs)):
        d0, d1, d2 = dirs[i, 0], dirs[i, 1], dirs[i, 2]
        out[i, 0] = o0
        out[i, 1] = o1
        out[i, 2] = o2
        out[i, 3] = np.float32(d0 * rot[0, 0] + d1 * rot[0, 1] + d2 * rot[0, 2] + 0.0)
        out[i, 4] = np.float32(d0 * rot[1, 0] + d1 * rot[1, 1] + d2 * rot[1, 2] + 0.0)
        out[i, 5] = np.float32(d0 * rot[2, 0] + d1 * rot[2, 1] + d2 * rot[2, 2] + 0.0)


# ----------------------------------------------------------------------------------------------------
# The scene


class Scene:
    """Labelled triangles ready for batched ray casting (world ENU, metres).

    Build one with :meth:`from_meshes` or :func:`uasim.scenes.load_scene`. Attributes: ``class_names``
    (class_id -> name), ``materials`` (material_id -> Material), ``bounds_m`` (xmin, ymin, zmin, xmax,
    ymax, zmax) of all geometry, ``tree_table`` (a forestgen TreeTable for a forestgen file, else
    None), ``instance_names`` (instance id -> prim path or ``"tree 17"``), ``nthreads`` (Open3D
    threads, 0 = all, default :func:`uasim.threads.open3d_threads`; results do not depend on it).
    """

    def __init__(
        self,
        static: PackedMeshes,
        layers: Sequence[InstancedMeshes] = (),
        *,
        class_names: Sequence[str],
        materials: Sequence[Material],
        instance_names: Mapping[int, str] | None = None,
        tree_table=None,
        lod_distance_m: float = 80.0,
        tile_size_m: float = 64.0,
        tile_cache_triangles: int = 6_000_000,
    ):
        from uasim.config import check_positive
        from uasim.threads import open3d_threads

        self.lod_distance_m = check_positive("lod_distance_m", lod_distance_m, allow_zero=True)
        self.tile_size_m = check_positive("tile_size_m", tile_size_m)
        self.tile_cache_triangles = int(tile_cache_triangles)
        self.class_names = list(class_names)
        self.materials = list(materials)
        self.tree_table = tree_table
        self.nthreads = open3d_threads()
        self._layers = [_Tiling(layer, self.tile_size_m) for layer in layers]
        self.instance_names = _InstanceNames(instance_names or {}, [t.layer for t in self._layers])

        lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
        if static.triangle_count:
            used = static.vertices[np.unique(static.faces)]
            lo, hi = used.min(axis=0), used.max(axis=0)
        for t in self._layers:
            lo, hi = np.minimum(lo, t.bounds_lo), np.maximum(hi, t.bounds_hi)
        if not np.isfinite(lo).all():
            raise InputError("scene has no geometry (no triangles)")
        self.bounds_m = tuple(float(x) for x in (*lo, *hi))
        big = max(abs(x) for x in self.bounds_m) > _FLOAT32_SAFE_M
        self.raw_offset_m = np.round((lo + hi) / 2.0) if big else np.zeros(3)

        self._reflectance_lut = np.array([m.reflectance for m in self.materials] + [0.0], np.float32)
        self._albedo_lut = np.array([m.albedo for m in self.materials] + [(0.0, 0.0, 0.0)], np.float32)
        self._static = _Geometry.from_packed(static, self.raw_offset_m) if static.triangle_count else None
        self._static_packed = static
        self._cache: OrderedDict[tuple[int, int, str], _Geometry] = OrderedDict()
        self._cache_triangles = 0
        self._active: _Active | None = None
        self._clearance_active: _Active | None = None
        self._prepared: _Active | None = None  # see prepare()
        self._pin_depth = 0  # > 0 inside pin_geometry()
        self._pin_tiles: dict | None = None  # tile -> detail the pinned queries have used
        self.tile_builds = 0  # how many tiles' triangles were built (cache misses), for tests and benchmarks
        self.scene_builds = 0  # how many Open3D scenes were built

    # -- construction --------------------------------------------------------------------------------

    @classmethod
    def from_meshes(cls, meshes: Sequence[SceneMesh], **kwargs) -> Scene:
        """A static scene from :class:`SceneMesh` objects (or trimesh.Trimesh, labelled by index).

        Class names are numbered in order of first appearance, equal materials are shared.
        """
        meshes = list(meshes)
        if not meshes:
            raise InputError("scene has no geometry (no meshes given)")
        class_names: dict[str, int] = {}
        materials: dict[Material, int] = {}
        names: dict[int, str] = {}
        parts = []
        for i, m in enumerate(meshes):
            if not isinstance(m, SceneMesh):
                m = _scene_mesh_from_trimesh(m, i)
            cid = class_names.setdefault(m.class_name, len(class_names))
            mid = materials.setdefault(m.material, len(materials))
            nf = len(m.faces)
            names.setdefault(m.instance_id, m.name or f"{m.class_name} {m.instance_id}")
            parts.append(
                PackedMeshes(
                    m.vertices, m.faces, np.full(nf, m.instance_id, np.int64), np.full(nf, cid, np.int32),
                    np.full(nf, mid, np.int32),
                    m.uv if m.uv is not None else np.full((nf, 3, 2), np.nan, np.float32),
                )
            )
        return cls(
            PackedMeshes.concatenate(parts), (), class_names=list(class_names), materials=list(materials),
            instance_names=names, **kwargs,
        )

    # -- geometry management -------------------------------------------------------------------------

    def _tile_geometry(self, key: tuple[int, int, str]) -> _Geometry:
        geom = self._cache.get(key)
        if geom is not None:
            self._cache.move_to_end(key)
            return geom
        layer, tile, detail = key
        geom = _Geometry.from_packed(self._layers[layer].build(tile, detail), self.raw_offset_m)
        self.tile_builds += 1
        self._cache[key] = geom
        self._cache_triangles += geom.triangle_count
        return geom

    def _evict(self, keep: set) -> None:
        for key in list(self._cache):
            if self._cache_triangles <= self.tile_cache_triangles:
                break
            if key not in keep:
                self._cache_triangles -= self._cache.pop(key).triangle_count

    def _needed(self, lo_w: np.ndarray, hi_w: np.ndarray, range_m: float) -> dict[tuple[int, int], str]:
        needed: dict[tuple[int, int], str] = {}
        for li, tiling in enumerate(self._layers):
            for tile, detail in tiling.reach(lo_w[:2], hi_w[:2], range_m, self.lod_distance_m).items():
                needed[(li, tile)] = detail
        return needed

    def _activate(self, points_w: np.ndarray, range_m: float, box=None, *, slot: str = "cast") -> _Active:
        """Make the Open3D scene cover everything within ``range_m`` of the box around ``points_w``.

        ``box``: (lo, hi) of the points when the caller knows it (a shared origin), else computed.
        ``slot``: ``"cast"`` (rays; the pinned slot) or ``"clearance"`` (distance queries). Each slot
        keeps its own Open3D scene, so clearance queries around the vehicle and sensor casts out to
        their range do not force each other's scene to be rebuilt (Open3D also builds a separate
        closest-point structure on a scene's first distance query).
        """
        query = bool(self._layers) and len(points_w) > 0
        if query:
            lo, hi = box if box is not None else _bbox(points_w)
        clearance = slot == "clearance"
        act = self._clearance_active if clearance else self._active
        if not self._pin_depth or clearance:
            # Unpinned: decide from the dense tile grids, without building the dictionary of needed tiles.
            prepared = self._prepared
            if act is not None and act is not prepared and (not query or self._covers(act, lo, hi, range_m, exact=True)):
                return act  # tiles the current scene has beyond what is needed are out of reach
            if prepared is not None and (not query or self._prepared_covers(lo, hi, range_m)):
                if clearance:
                    self._clearance_active = prepared
                else:
                    self._active = prepared
                return prepared
        needed = self._needed(lo, hi, range_m) if query else {}
        if self._pin_depth and not clearance:
            if self._pin_tiles is not None:
                # Pinned: keep the detail the pinned queries chose; tiles they lacked join at this query's.
                grown = dict(self._pin_tiles)
                for k, v in needed.items():
                    grown.setdefault(k, v)
                needed = grown
            self._pin_tiles = needed
            if act is not None and all(act.tiles.get(k) == v for k, v in needed.items()):
                return act
        if clearance:
            self._clearance_active = None
        else:
            self._active = None  # drop the old Open3D scene before building the new one
        if query and not self._pin_depth:
            # Build with a margin of half a tile so a moving sensor reuses the scene for a while. The
            # extra tiles lie beyond this query's reach (they cannot change its answer), and a later
            # query reuses the scene only if every tile it needs is there at the detail it needs.
            margin = self._needed(lo, hi, range_m + ACTIVATION_MARGIN_TILES * self.tile_size_m)
            needed = {**margin, **needed}
        built = self._build_active(needed)
        if clearance:
            self._clearance_active = built
        else:
            self._active = built
        return built

    def _covers(self, act: _Active, lo: np.ndarray, hi: np.ndarray, range_m: float, *, exact: bool) -> bool:
        """Whether ``act`` holds every tile a query of ``range_m`` from the box [lo, hi] needs: at exactly
        the needed detail (``exact``) or at least at it."""
        return all(
            tiling.covered(act.detail[li], lo, hi, range_m, self.lod_distance_m, exact)
            for li, tiling in enumerate(self._layers)
        )

    def prepare(self, points_w, range_m: float, *, max_triangles: int = 3_000_000) -> bool:
        """Build one Open3D scene, kept from now on, for the queries a caller expects near ``points_w``.

        ``points_w`` (N, 3) metres: where queries will come from (a planned route sampled every few
        metres, say); ``range_m``: how far they reach (a sensor's range plus the distance the vehicle
        may stray from the route). The prepared scene holds the static geometry and, in full detail,
        every instance that may have geometry within ``range_m`` of a point (in plan view: its base is
        within ``range_m`` plus its own horizontal reach). An unpinned cast or clearance query of
        range r whose points all lie within ``range_m - r`` of one prepared point is answered from it
        (by the triangle inequality it holds everything the query can reach), in full detail even
        where the query alone would take the low-detail variant; any other query builds its own
        scene as it would without one. So an answer depends on the query
        and the prepared points only, never on which queries came before, and a flight along the
        route builds its Open3D geometry once instead of at every tile change.

        Nothing is built (False is returned) when the scene would hold more than ``max_triangles``
        triangles; True when it was built. Calling it again replaces the prepared scene.
        """
        from scipy.spatial import cKDTree

        points_w = _as_points("points_w", points_w)
        range_m = _as_length("range_m", range_m)
        if not math.isfinite(range_m):
            raise InputError(f"range_m must be finite, got {range_m}")
        self._prepared = None
        if not len(points_w):
            return False
        route_xy = np.ascontiguousarray(points_w[:, :2])
        tree = cKDTree(route_xy)
        chosen, triangles = [], self._static.triangle_count if self._static is not None else 0
        for tiling in self._layers:
            layer = tiling.layer
            dist, _ = tree.query(layer.base_positions_w()[:, :2], distance_upper_bound=range_m + tiling.pad_m)
            index = np.flatnonzero(np.isfinite(dist))
            index = index[dist[index] <= range_m + _instance_reach(layer, index)]  # each instance's own reach
            per_proto = np.array([p.triangle_count for p in layer.prototypes_full], np.int64)
            triangles += int(per_proto[layer.proto_indices[index]].sum()) if len(index) else 0
            chosen.append(index)
        if triangles > max_triangles:
            return False
        extra = [
            _Geometry.from_packed(tiling.layer.build(index, "full"), self.raw_offset_m)
            for tiling, index in zip(self._layers, chosen) if len(index)
        ]
        self._prepared = self._build_active({}, extra=extra, route=(route_xy, range_m))
        if self._prepared.scene is not None:  # Open3D builds its BVH on the first query: build it now
            self._prepared.scene.test_occlusions(o3d.core.Tensor.from_numpy(np.array([[0, 0, 0, 0, 0, 1]], np.float32)))
        return True

    def _prepared_covers(self, lo: np.ndarray, hi: np.ndarray, range_m: float) -> bool:
        """Whether the prepared scene holds everything a query of ``range_m`` from the box [lo, hi] reaches."""
        route_xy, reach_m = self._prepared.route
        slack = reach_m - range_m
        if not slack >= 0:
            return False
        cx, cy = 0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1])
        half_diag = 0.5 * math.hypot(hi[0] - lo[0], hi[1] - lo[1])
        return _near_route_kernel(route_xy, float(cx), float(cy), float(half_diag), float(slack))

    def _build_active(self, needed: dict, *, extra: Sequence[_Geometry] = (), route=None) -> _Active:
        """One Open3D scene of the static geometry, the ``needed`` tiles at their detail and ``extra``."""
        keys = sorted(needed)
        geoms = ([self._static] if self._static is not None else []) + [
            self._tile_geometry((li, tile, needed[(li, tile)])) for li, tile in keys
        ] + list(extra)
        counts = [g.triangle_count for g in geoms]
        total = int(sum(counts))
        scene = None
        if total:
            # One merged geometry: the primitive id is then the row in the label tables.
            starts = np.cumsum([0] + [len(g.vertices32) for g in geoms[:-1]]).astype(np.uint32)
            if len(geoms) > 1:
                vertices = np.concatenate([g.vertices32 for g in geoms])
                faces = np.concatenate([g.faces32 + s for g, s in zip(geoms, starts)])
            else:
                vertices, faces = geoms[0].vertices32, geoms[0].faces32
            scene = o3d.t.geometry.RaycastingScene(nthreads=self.nthreads)
            scene.add_triangles(o3d.core.Tensor.from_numpy(vertices), o3d.core.Tensor.from_numpy(faces))
            self.scene_builds += 1
        material_id = np.concatenate([g.material_id for g in geoms] + [np.array([-1], np.int32)])
        has_uv = any(g.has_uv for g in geoms)
        built = _Active(
            scene=scene,
            tiles=dict(needed),
            instance=np.concatenate([g.instance for g in geoms] + [np.array([-1], np.int64)]),
            class_id=np.concatenate([g.class_id for g in geoms] + [np.array([-1], np.int32)]),
            material_id=material_id,
            reflectance=self._reflectance_lut[material_id],
            uv=np.concatenate([g.uv for g in geoms] + [np.full((1, 3, 2), np.nan, np.float32)]) if has_uv else None,
            triangle_count=total,
            detail=tuple(self._detail_array(li, needed) for li in range(len(self._layers))),
            route=route,
        )
        keep = {(li, tile, needed[(li, tile)]) for li, tile in keys}
        for other in (self._active, self._clearance_active):  # the other slot's tiles stay cached too
            if other is not None:
                keep |= {(li, tile, detail) for (li, tile), detail in other.tiles.items()}
        self._evict(keep)
        return built

    def _detail_array(self, layer: int, needed: dict) -> np.ndarray:
        detail = np.zeros(self._layers[layer].tile_count, np.int8)
        for (li, tile), d in needed.items():
            if li == layer:
                detail[tile] = _DETAIL_CODE[d]
        return detail

    @contextlib.contextmanager
    def pin_geometry(self) -> Iterator[Scene]:
        """Within the block, every query sees the geometry of the block's first query (grown if needed).

        The first query chooses its tiles and levels of detail as always; later queries reuse them
        (a tile it had at low detail stays low), and tiles it lacked are added at the detail the later
        query needs. So secondary rays test the geometry the primary rays hit: shadow rays from a
        low-detail hit cannot shadow the hit point against the full-detail version of the same tree,
        and the Open3D scene is not rebuilt between the two casts. Results depend only on the queries
        made inside the block, not on earlier history. Blocks nest (the outermost one decides).
        """
        outer = self._pin_depth == 0
        if outer:
            self._pin_tiles = None
        self._pin_depth += 1
        try:
            yield self
        finally:
            self._pin_depth -= 1
            if outer:
                self._pin_tiles = None

    # -- queries -------------------------------------------------------------------------------------

    def _rays(self, origins_w, directions_w):
        """Validated (origins (N, 3) float64, rays (N, 6) float32 with unit directions, origin box).

        The box is (lo, hi) of the origins, or None when they must be scanned."""
        try:
            d = np.asarray(directions_w, dtype=np.float64)
            o = np.asarray(origins_w, dtype=np.float64)
        except (TypeError, ValueError):
            raise InputError("origins_w and directions_w must be numeric arrays of shape (N, 3)") from None
        if d.ndim != 2 or d.shape[1] != 3:
            raise InputError(f"directions_w must have shape (N, 3), got {d.shape}")
        n = len(d)
        if o.shape == (3,):
            shared = True
        elif o.ndim == 2 and o.shape[1] == 3:
            if len(o) != n:
                raise InputError(f"origins_w has {len(o)} rows, expected {n}")
            shared = False
        else:
            raise InputError(f"origins_w must have shape (N, 3) or (3,), got {o.shape}")
        if not math.isfinite(float(o.sum())):  # one reduction instead of an isfinite pass
            raise InputError("origins_w must be finite")
        dx, dy, dz = d[:, 0], d[:, 1], d[:, 2]  # columns: much faster than (N, 3) row operations
        norm = np.sqrt(dx * dx + dy * dy + dz * dz)
        if n and not (norm.min() > 0 and math.isfinite(float(norm.sum()))):
            bad = int(np.flatnonzero(~((norm > 0) & np.isfinite(norm)))[0])
            raise InputError(f"directions_w must be finite and non-zero; row {bad} is {tuple(d[bad])}")
        rays = np.empty((n, 6), np.float32)
        inv = 1.0 / norm
        for i in range(3):
            rays[:, i] = (o[i] if shared else o[:, i]) - self.raw_offset_m[i]
            np.multiply(d[:, i], inv, out=rays[:, 3 + i], casting="same_kind")
        box = (o, o) if shared else (_bbox(o) if n else None)
        return (np.broadcast_to(o, (n, 3)) if shared else o), rays, box

    def raw_rays(self, origins_w, directions_w) -> np.ndarray:
        """The (N, 6) float32 rays :meth:`cast` hands Open3D: shifted origins, unit directions."""
        return self._rays(origins_w, directions_w)[1]

    def cast(self, origins_w, directions_w, *, range_max_m=np.inf) -> Hits:
        """First hit of each ray within ``range_max_m`` (metres; a number, one per ray, or a
        :class:`CheckedLengths` of N ranges checked once for many casts).

        ``origins_w`` (N, 3) or (3,) for one shared origin; ``directions_w`` (N, 3), any non-zero
        length (normalised here). One Open3D cast_rays call; no Python loop per ray. Every field is
        computed when first read.
        """
        origins, rays, box = self._rays(origins_w, directions_w)
        return self._cast(origins, rays, range_max_m, box)

    def cast_unit_rays(self, rays_w, *, range_max_m=np.inf, origins_w=None, origins_box_w=None,
                       raw_frame: bool = False) -> Hits:
        """:meth:`cast` for rays a sensor has already built: the fast path, no per-ray checks.

        ``rays_w`` (N, 6) float32 C-contiguous ``[ox, oy, oz, dx, dy, dz]`` in world coordinates with
        unit directions (not checked: ``t_m`` is in units of each direction's length). Saves the
        float64 validation and normalisation of :meth:`cast` (about 15 ns a ray).

        ``origins_w``: the same origins in float64 world metres when the caller has them, (3,) for
        one shared origin or (N, 3); they give the tile query its box without a pass over the rays,
        and ``point_w`` its full precision. ``origins_box_w``: instead of ``origins_w``, the float64
        ``(lo, hi)`` world corners of a box holding every origin (a moving sensor's path during a
        scan), for the tile query. ``raw_frame``: the origins in ``rays_w`` are already
        shifted by :attr:`raw_offset_m` (as :meth:`raw_rays` gives them), which keeps float32
        precision in scenes far from the world origin; no copy is made.
        """
        rays = rays_w
        if not (isinstance(rays, np.ndarray) and rays.dtype == np.float32 and rays.ndim == 2 and rays.shape[1] == 6):
            kind = getattr(rays, "dtype", type(rays).__name__)
            raise InputError(f"rays_w must be a float32 array of shape (N, 6), got {kind} {np.shape(rays)}")
        rays = np.ascontiguousarray(rays)
        n = len(rays)
        origins = None
        if origins_box_w is not None:
            box = tuple(np.asarray(c, np.float64).reshape(3) for c in origins_box_w)
        elif origins_w is not None:
            o = np.asarray(origins_w, np.float64)
            if o.shape == (3,):
                box, origins = (o, o), o[None, :]  # one row: point_w broadcasts it
            elif o.shape == (n, 3):
                box, origins = (_bbox(o) if n else None), o
            else:
                raise InputError(f"origins_w must have shape (3,) or ({n}, 3), got {o.shape}")
        elif not n:
            box = None
        else:
            box = _bbox(rays)
            if raw_frame:
                box = (box[0] + self.raw_offset_m, box[1] + self.raw_offset_m)
        if not raw_frame and self.raw_offset_m.any():
            rays = rays.copy()
            rays[:, :3] -= self.raw_offset_m.astype(np.float32)
        return self._cast(origins, rays, range_max_m, box)

    def _cast(self, origins: np.ndarray | None, rays: np.ndarray, range_max_m, box=None) -> Hits:
        """Cast prepared rays; ``origins`` (N, 3) float64 world, or None to take them from ``rays``."""
        n = len(rays)
        if isinstance(range_max_m, CheckedLengths):
            if len(range_max_m) != n:
                raise InputError(f"range_max_m holds {len(range_max_m)} ranges for {n} rays")
            range_max, reach = range_max_m.values, range_max_m.max_m
        elif np.ndim(range_max_m) == 0:
            range_max = reach = _as_length("range_max_m", range_max_m)
        else:
            range_max = _as_lengths("range_max_m", range_max_m, n)
            reach = float(range_max.max()) if n else 0.0
        act = self._activate(origins if origins is not None else rays[:, :3], reach, box)
        if n == 0 or act.scene is None:
            return self._misses(n)
        if n <= SMALL_CAST_RAYS and np.ndim(range_max) == 0 and range_max < 1e38:
            ans = self._cast_within(act, rays, range_max)
        else:
            ans = act.scene.cast_rays(o3d.core.Tensor.from_numpy(rays), nthreads=self.nthreads)
        t = ans["t_hit"].numpy() if not isinstance(ans["t_hit"], np.ndarray) else ans["t_hit"]
        raw = _RawCast(origins, rays, self.raw_offset_m, t, None, ans, act, range_max=range_max)
        return Hits(_reflectance_lut=self._reflectance_lut, _albedo_lut=self._albedo_lut, _raw=raw)

    def _cast_within(self, act: _Active, rays: np.ndarray, range_max: float) -> dict:
        """cast_rays' answer for rays that only count within ``range_max`` metres: an any-hit test
        bounded by the range (test_occlusions stops at tfar) picks the rays that hit something that
        close, and only those are cast; the others are answered as misses (t inf, no triangle). On
        the default flight (360 rays, 30 m, about 15% hit) this is a fifth cheaper than casting all
        rays to the far end of the scene. The hits within range are the same."""
        n = len(rays)
        near = act.scene.test_occlusions(o3d.core.Tensor.from_numpy(rays), tfar=range_max, nthreads=self.nthreads)
        index = np.flatnonzero(near.numpy())
        t = np.full(n, np.inf, np.float32)
        ans = None
        if len(index):
            ans = act.scene.cast_rays(o3d.core.Tensor.from_numpy(np.ascontiguousarray(rays[index])),
                                      nthreads=self.nthreads)
            t[index] = ans["t_hit"].numpy()
        return {"t_hit": t, "primitive_ids": _Scattered(n, index, ans, "primitive_ids", _INVALID_ID, ()),
                "primitive_normals": _Scattered(n, index, ans, "primitive_normals", 0.0, (3,)),
                "primitive_uvs": _Scattered(n, index, ans, "primitive_uvs", 0.0, (2,))}

    def _misses(self, n: int) -> Hits:
        return Hits(
            t_m=np.full(n, np.inf, np.float32), hit=np.zeros(n, bool), point_w=np.full((n, 3), np.nan),
            normal_w=np.zeros((n, 3), np.float32), instance_id=np.full(n, -1, np.int64),
            class_id=np.full(n, -1, np.int32), material_id=np.full(n, -1, np.int32),
            uv=np.full((n, 2), np.nan, np.float32), cos_incidence=np.zeros(n, np.float32),
            _reflectance_lut=self._reflectance_lut, _albedo_lut=self._albedo_lut,
        )

    def cast_any(self, origins_w, directions_w, t_max) -> np.ndarray:
        """bool (N,): does anything lie on each ray within ``t_max`` metres (a number or one per ray)?

        An occlusion (shadow-ray) test through Open3D's test_occlusions. Rays start exactly at the
        origin: offset origins that lie on a surface (e.g. by 1e-4 m along its normal).
        """
        origins, rays, box = self._rays(origins_w, directions_w)
        n = len(rays)
        t_max = _as_lengths("t_max", t_max, n)
        act = self._activate(origins, float(t_max.max()) if n else 0.0, box)
        if n == 0 or act.scene is None:
            return np.zeros(n, bool)
        # Beyond the farthest corner of the scene bounds nothing can be hit: clip infinite lengths there.
        lo, hi = np.array(self.bounds_m[:3]), np.array(self.bounds_m[3:])
        far = np.linalg.norm(np.maximum(np.abs(origins - lo), np.abs(origins - hi)), axis=1) + 1.0
        length = np.minimum(t_max, far)
        # Directions scaled to the segment length and tfar = 1: one call with a per-ray limit.
        rays[:, 3:] *= length.astype(np.float32)[:, None]
        occluded = act.scene.test_occlusions(o3d.core.Tensor.from_numpy(rays), tfar=1.0, nthreads=self.nthreads)
        return occluded.numpy().astype(bool) & (length > 0)

    def cast_any_segments(self, segments_w, *, reach_m: float | None = None, raw_frame: bool = False,
                          starts_box=None) -> np.ndarray:
        """:meth:`cast_any` for segments a sensor has built: the fast path, no per-ray checks.

        ``segments_w`` (N, 6) float32 C-contiguous ``[sx, sy, sz, vx, vy, vz]``: each segment runs
        from its start s to s + v (v is not normalised; its length is the segment's, > 0), in world
        metres, or shifted by :attr:`raw_offset_m` when ``raw_frame``. ``reach_m``: the longest
        segment length if the caller knows it (else computed); ``starts_box``: (lo, hi) corners of
        the segment starts in the frame of ``segments_w``, if the caller has them (else computed).
        Returns bool (N,): does anything lie on the segment. One Open3D test_occlusions call.
        """
        seg = segments_w
        if not (isinstance(seg, np.ndarray) and seg.dtype == np.float32 and seg.ndim == 2 and seg.shape[1] == 6):
            kind = getattr(seg, "dtype", type(seg).__name__)
            raise InputError(f"segments_w must be a float32 array of shape (N, 6), got {kind} {np.shape(seg)}")
        n = len(seg)
        if n == 0:
            return np.zeros(0, bool)
        seg = np.ascontiguousarray(seg)
        lo, hi = _bbox(seg) if starts_box is None else (np.asarray(starts_box[0], np.float64),
                                                         np.asarray(starts_box[1], np.float64))
        if raw_frame:
            lo, hi = lo + self.raw_offset_m, hi + self.raw_offset_m
        elif self.raw_offset_m.any():
            seg = seg.copy()
            seg[:, :3] -= self.raw_offset_m.astype(np.float32)
        if reach_m is None:
            v = seg[:, 3:]
            reach_m = float(np.sqrt(np.einsum("ij,ij->i", v, v).max()))
        act = self._activate(seg[:, :3], float(reach_m), (lo, hi))
        if act.scene is None:
            return np.zeros(n, bool)
        occluded = act.scene.test_occlusions(o3d.core.Tensor.from_numpy(seg), tfar=1.0, nthreads=self.nthreads)
        return occluded.numpy().astype(bool)

    def clearance_m(self, points_w) -> np.ndarray:
        """float64 (N,): distance in metres from each point to the nearest surface (inf if none).

        Over a forest, tiles within ``CLEARANCE_FIRST_PASS_M`` (16 m, or ``tile_size_m`` if smaller) of
        the points are loaded first (what matters for collisions is near); points whose
        nearest surface is farther are answered again with every tile within that distance, so the
        result is exact (to Open3D's float32) either way.
        """
        points_w = _as_points("points_w", points_w)
        n = len(points_w)
        if n == 0:
            return np.zeros(0)
        radius = min(self.tile_size_m, CLEARANCE_FIRST_PASS_M)
        dist = self._distance(points_w, radius)
        if self._layers:
            far = dist > radius
            if far.any():
                again = points_w[far]
                dist[far] = self._distance(again, float(dist[far].max()) if np.isfinite(dist[far]).all() else np.inf)
        return dist

    def clearance_upto_m(self, points_w, upto_m: float) -> np.ndarray:
        """float64 (N,): :meth:`clearance_m` where it is below ``upto_m`` (m); elsewhere some value at
        least ``upto_m`` (inf if nothing is that near). Loads only the tiles within ``upto_m`` of the
        points, so "is anything within this distance?" costs no more than the distance asks."""
        points_w = _as_points("points_w", points_w)
        upto = float(upto_m)
        if not upto >= 0.0:
            raise InputError(f"upto_m must be >= 0, got {upto_m!r}")
        if len(points_w) == 0:
            return np.zeros(0)
        return self._distance(points_w, upto)

    def instance_plan_bounds(self, instance_id: int) -> tuple[np.ndarray, np.ndarray] | None:
        """The plan-view box ((2,) lo, (2,) hi, world metres) that holds every triangle labelled
        ``instance_id``, or None where the scene has none. For a placed instance: its base plus the
        farthest corner of its prototype's transformed bounding box; for static meshes: their vertices.
        So a point outside the box is not on that instance (what a collision report asks of many
        LIDAR returns before labelling the few that may lie on the struck obstacle)."""
        instance_id = int(instance_id)
        lo, hi = np.full(2, np.inf), np.full(2, -np.inf)
        st = self._static_packed
        if st.triangle_count:
            faces = st.faces[st.instance == instance_id]
            if len(faces):
                xy = st.vertices[np.unique(faces), :2]
                lo, hi = np.minimum(lo, xy.min(axis=0)), np.maximum(hi, xy.max(axis=0))
        for tiling in self._layers:
            layer = tiling.layer
            index = np.flatnonzero(layer.ids == instance_id)
            if len(index):
                base = layer.base_positions_w(index)[:, :2]
                reach = _instance_reach(layer, index)[:, None]
                lo, hi = np.minimum(lo, (base - reach).min(axis=0)), np.maximum(hi, (base + reach).max(axis=0))
        return (lo, hi) if np.all(lo <= hi) else None

    def nearest_surface(self, points_w) -> NearestSurface:
        """The nearest surface point of each query point, with its labels (world ENU, metres).

        Returns a :class:`NearestSurface`: ``distance_m`` (inf where the scene has nothing),
        ``point_w``, and the ``instance_id``, ``class_id`` and ``material_id`` of the triangle it lies
        on (-1 where nothing). Tiles are loaded as for :meth:`clearance_m`, so the answer is exact (to
        Open3D's float32) whatever the distance. What a collision hit, which surface a LIDAR return
        landed on.
        """
        points_w = _as_points("points_w", points_w)
        if len(points_w) == 0:
            return NearestSurface.missing(0)
        radius = min(self.tile_size_m, CLEARANCE_FIRST_PASS_M)
        out = self._closest(points_w, radius)
        if self._layers:
            far = out.distance_m > radius
            if far.any():
                reach = float(out.distance_m[far].max()) if np.isfinite(out.distance_m[far]).all() else np.inf
                out = out.replaced(far, self._closest(points_w[far], reach))
        return out

    def _closest(self, points_w: np.ndarray, radius_m: float) -> NearestSurface:
        act = self._activate(points_w, radius_m, slot="clearance")
        if act.scene is None:
            return NearestSurface.missing(len(points_w))
        query = np.ascontiguousarray(points_w - self.raw_offset_m, np.float32)
        ans = act.scene.compute_closest_points(o3d.core.Tensor.from_numpy(query), nthreads=self.nthreads)
        prim = ans["primitive_ids"].numpy()
        valid = prim != _INVALID_ID
        tri = np.where(valid, prim, np.uint32(act.triangle_count)).astype(np.intp)
        point = ans["points"].numpy().astype(np.float64) + self.raw_offset_m
        point[~valid] = np.nan
        distance = np.where(valid, np.linalg.norm(point - points_w, axis=1), np.inf)
        return NearestSurface(distance_m=distance, point_w=point, instance_id=act.instance.take(tri).astype(np.int64),
                              class_id=act.class_id.take(tri).astype(np.int32),
                              material_id=act.material_id.take(tri).astype(np.int32))

    def _distance(self, points_w: np.ndarray, radius_m: float) -> np.ndarray:
        act = self._activate(points_w, radius_m, slot="clearance")
        if act.scene is None:
            return np.full(len(points_w), np.inf)
        query = np.ascontiguousarray(points_w - self.raw_offset_m, np.float32)
        d = act.scene.compute_distance(o3d.core.Tensor.from_numpy(query), nthreads=self.nthreads)
        return d.numpy().astype(np.float64)

    def raw_scene_for(self, origins_w, range_max_m=np.inf):
        """The prepared Open3D RaycastingScene that :meth:`cast` would use for these origins.

        Its coordinates are world minus :attr:`raw_offset_m` (zero for scenes within 4 km of the
        origin); :meth:`raw_rays` builds matching rays. For benchmarks that time raw cast_rays.
        """
        origins_w = _as_points("origins_w", np.atleast_2d(np.asarray(origins_w, float)))
        range_m = _as_lengths("range_max_m", range_max_m, 1)[0]
        return self._activate(origins_w, float(range_m)).scene

    def triangle_count(self) -> int:
        """Triangles in the current Open3D scene (static geometry plus the tiles last needed).

        For a scene without instancers this is every triangle; over a forest it is what the last
        query needed, which does not grow with the forest's size at the same density.
        """
        if self._active is None:
            self._activate(np.zeros((0, 3)), 0.0)
        return self._active.triangle_count

    @property
    def active_tiles(self) -> tuple[tuple[int, int, int, str], ...]:
        """(instancer index, tile column, tile row, detail) of the tiles in the current Open3D scene."""
        if self._active is None:
            return ()
        out = []
        for (li, tile), detail in sorted(self._active.tiles.items()):
            t = self._layers[li]
            out.append((li, int(t.tile_ix[tile]), int(t.tile_iy[tile]), detail))
        return tuple(out)

    @property
    def instance_count(self) -> int:
        """Instances in all instancers (trees in a forest)."""
        return sum(len(t.layer.ids) for t in self._layers)

    def __repr__(self) -> str:
        return (
            f"Scene({len(self.class_names)} classes, {len(self.materials)} materials, "
            f"{self.instance_count} instanced, bounds_m={tuple(round(b, 3) for b in self.bounds_m)})"
        )


def _scene_mesh_from_trimesh(mesh, index: int) -> SceneMesh:
    """A SceneMesh from a trimesh.Trimesh: instance id ``index``, class from its name (or "default")."""
    vertices = getattr(mesh, "vertices", None)
    faces = getattr(mesh, "faces", None)
    if vertices is None or faces is None:
        raise InputError(f"meshes[{index}] must be a SceneMesh or a trimesh.Trimesh, got {type(mesh).__name__}")
    name = str(mesh.metadata.get("name", "")) if hasattr(mesh, "metadata") else ""
    class_name = name.lower() or "default"
    uv = getattr(getattr(mesh, "visual", None), "uv", None)
    uv = None if uv is None or len(uv) != len(vertices) else np.asarray(uv)
    return SceneMesh(np.asarray(vertices), np.asarray(faces), index, class_name, default_material(class_name), uv, name)
