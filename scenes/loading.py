"""Load a scene file into a ray-castable :class:`~uasim.scenes.raycast.Scene` (world ENU, Z up, metres).

USD (.usd/.usda/.usdc/.usdz), from forestgen or any other tool:

- Mesh prims (n-gons fan-triangulated, ``orientation = "leftHanded"`` honoured, ``doubleSided``,
  ``primvars:st`` UVs, GeomSubset material bindings) and the implicit Cube, Sphere, Cylinder, Cone
  and Capsule (tessellated); world transforms at the time code through ``UsdGeom.XformCache``;
  references and instanceable prims (instance proxies are traversed).
- Invisible prims and prims of purpose ``guide`` or ``proxy`` are skipped (what a final render
  shows: purposes ``default`` and ``render``).
- Y-up stages are turned to Z-up, ``(x, y, z)_yup -> (x, -z, y)``; ``metersPerUnit`` is honoured.
  A stage that authors neither gets USD's documented fallbacks: ``upAxis = "Y"`` and
  ``metersPerUnit = 0.01`` (centimetres), as every USD tool reads it.
- PointInstancers stay instanced: prototypes are read once (the ``lod`` variant set's ``full`` and
  ``low`` variants when present), instances as numpy arrays; ``invisibleIds`` and ``inactiveIds``
  are skipped, velocities are not extrapolated. The Scene tiles them (see :mod:`uasim.scenes.raycast`).
- Semantic class: the ``class`` taxonomy of UsdSemantics.LabelsAPI on the prim or its nearest
  ancestor, else the prim name lower-cased without a numeric suffix (``Cube_001`` -> ``cube``).
- Material: the bound UsdPreviewSurface ``diffuseColor`` (or a connected texture's ``fallback``) as
  albedo, and as reflectance the first of the material's attributes in :data:`REFLECTANCE_ATTRIBUTES`:
  ``uasim:lidarReflectance`` (what forestgen writes), then a custom property ``lidarReflectance`` or
  ``helios_reflectance`` as Blender's USD exporter writes custom properties
  (``userProperties:<name>``); the class default (:data:`uasim.scenes.materials.DEFAULT_MATERIALS`)
  for whatever is missing.
- Instance ids: an instancer's ``ids`` (a forest's tree ids); every other geometry prim gets a
  stable id after the largest instancer id, in traversal order (names in ``Scene.instance_names``).

OBJ, PLY, GLB and glTF are read by :func:`uasim.scenes.files.read_mesh_file` (one instance per
scene-graph node, class from the node name; an OBJ's MTL may give ``helios_reflectance``, as HELIOS++
scenes do, or ``uasim_reflectance``). glTF is Y-up by its specification and is turned Z-up;
OBJ and PLY are taken as Z-up metres.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from uasim.scenes.files import (
    MESH_SUFFIXES,
    USD_SUFFIXES,
    Z_FROM_Y,
    check_scene_path,
    class_from_name,
    read_mesh_file,
)
from uasim.scenes.materials import Material, default_material
from uasim.scenes.raycast import InstancedMeshes, PackedMeshes, Scene
from uasim.config import check_choice, check_positive
from uasim.errors import InputError

__all__ = ["MESH_SUFFIXES", "REFLECTANCE_ATTRIBUTES", "USD_SUFFIXES", "load_scene"]

# Material-prim attributes that give the LIDAR reflectance, in order: forestgen's, then custom
# properties as Blender's USD exporter writes them.
REFLECTANCE_ATTRIBUTES = ("uasim:lidarReflectance", "userProperties:lidarReflectance",
                          "userProperties:helios_reflectance")

# Tessellation of implicit prims: 128 segments around keep a unit-radius circle's chord sag at
# 1 - cos(pi / 128) = 0.03 % of the radius; an icosphere of subdivision 5 sags by about 0.02 %.
_SEGMENTS = 128
_SPHERE_SUBDIVISIONS = 5


NEAR_DETAILS = ("full", "clusters", "leaves")


def load_scene(
    path: str | os.PathLike, *, time_code=None, lod_distance_m: float = 80.0, tile_size_m: float = 64.0,
    near_detail: str = "full",
) -> Scene:
    """Load ``path`` (USD, OBJ, PLY, GLB/glTF) into a Scene.

    ``time_code``: the USD time at which transforms and points are read (default: the stage's start
    time when it has one, else the default time). ``lod_distance_m``: instanced geometry (trees)
    farther than this from a query uses the low-detail prototype. ``tile_size_m``: side of the square
    tiles instances are bucketed into. ``near_detail``: the ``lod`` variant of a prototype used within
    ``lod_distance_m`` (``low`` beyond): ``full`` (forestgen's crown shells: the flight default, fast),
    ``clusters`` or ``leaves`` (branches and leaf quads; prototypes without that variant use ``full``).
    Raises InputError for a missing, unreadable or empty file.
    """
    check_choice("near_detail", near_detail, NEAR_DETAILS)
    lod_distance_m = check_positive("lod_distance_m", lod_distance_m, allow_zero=True)
    tile_size_m = check_positive("tile_size_m", tile_size_m)
    path = check_scene_path(path)
    kwargs = {"lod_distance_m": lod_distance_m, "tile_size_m": tile_size_m}
    if path.suffix.lower() in USD_SUFFIXES:
        return _load_usd(path, time_code, kwargs, near_detail)
    return _load_trimesh(path, kwargs)


# ----------------------------------------------------------------------------------------------------
# Shared bookkeeping


class _Labels:
    """Class names and materials numbered in order of first use; static prim names."""

    def __init__(self) -> None:
        self.classes: dict[str, int] = {}
        self.materials: dict[Material, int] = {}
        self.static_names: list[str] = []

    def class_id(self, name: str) -> int:
        return self.classes.setdefault(name, len(self.classes))

    def material_id(self, material: Material) -> int:
        return self.materials.setdefault(material, len(self.materials))


def _fan(counts: np.ndarray, indices: np.ndarray, flip: bool) -> tuple[np.ndarray, np.ndarray]:
    """Fan-triangulate polygons: (corner positions (T, 3) into ``indices``, face of each triangle).

    Polygon f with c vertices starting at s gives (s, s+k, s+k+1) for k = 1..c-2.
    """
    counts = counts.astype(np.int64)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    ntri = np.maximum(counts - 2, 0)
    face = np.repeat(np.arange(len(counts)), ntri)
    first = np.concatenate([[0], np.cumsum(ntri)[:-1]])
    k = np.arange(int(ntri.sum())) - np.repeat(first, ntri) + 1
    s = starts[face]
    corners = np.stack([s, s + k + 1, s + k] if flip else [s, s + k, s + k + 1], axis=1)
    return corners, face


# ----------------------------------------------------------------------------------------------------
# USD


def _load_usd(path: Path, time_code, kwargs, near_detail: str = "full") -> Scene:
    from pxr import Usd, UsdGeom

    from uasim.forestgen.usd import open_stage

    stage = open_stage(path)  # composition errors (missing or non-USD sublayers, references) are InputErrors
    if time_code is None:
        time = Usd.TimeCode(stage.GetStartTimeCode()) if stage.HasAuthoredTimeCodeRange() else Usd.TimeCode.Default()
    else:
        try:
            time = time_code if isinstance(time_code, Usd.TimeCode) else Usd.TimeCode(float(time_code))
        except (TypeError, ValueError):
            raise InputError(f"time_code must be a number, got {time_code!r}") from None

    fix = np.eye(4) * UsdGeom.GetStageMetersPerUnit(stage)
    fix[3, 3] = 1.0
    if UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.y:
        fix = Z_FROM_Y @ fix
    reader = _UsdReader(stage, time, fix, near_detail)
    reader.read_stage()
    if not reader.static_parts and not any(len(layer.ids) for layer in reader.layers):
        raise InputError(f"scene {str(path)!r} has no geometry")
    # Static prims are numbered after the largest instancer id, in traversal order.
    base = max([int(layer.ids.max()) + 1 for layer in reader.layers if len(layer.ids)] + [0])
    parts = []
    for k, part in enumerate(reader.static_parts):
        parts.append(PackedMeshes(part.vertices, part.faces, np.full(len(part.faces), base + k, np.int64),
                                  part.class_id, part.material_id, part.uv))
    names = {base + k: name for k, name in enumerate(reader.labels.static_names)}
    tree_table = _tree_table(path, reader) if reader.forest else None
    return Scene(
        PackedMeshes.concatenate(parts),
        reader.layers,
        class_names=list(reader.labels.classes),
        materials=list(reader.labels.materials),
        instance_names=names,
        tree_table=tree_table,
        **kwargs,
    )


def _tree_table(path: Path, reader):
    """uasim.forestgen's tree table of the file (forestgen.read_tree_table, the file alone)."""
    from uasim.forestgen.usd import read_tree_table

    try:
        return read_tree_table(path)
    except InputError:  # tree prototypes, but not forestgen's /World/Forest layout
        return None


def _matrix(gf_matrix) -> np.ndarray:
    """A Gf.Matrix4d (row vectors, p' = p M) as a numpy (4, 4) acting on column vectors."""
    return np.array(gf_matrix, dtype=np.float64).T


class _UsdReader:
    """One pass over a stage: static triangles, instancers, labels and materials."""

    def __init__(self, stage, time, fix: np.ndarray, near_detail: str = "full"):
        from pxr import UsdGeom

        self.near_detail = near_detail
        self.stage = stage
        self.time = time
        self.fix = fix
        self.xcache = UsdGeom.XformCache(time)
        self.labels = _Labels()
        self.static_parts: list[PackedMeshes] = []
        self.layers: list[InstancedMeshes] = []
        self.forest = False  # a forestgen forest (prototypes carry uasim:refHeight)
        self._class_cache: dict[str, str] = {}
        self._material_cache: dict[tuple, int] = {}

    # -- traversal -----------------------------------------------------------------------------------

    def _skip(self, prim) -> bool:
        """Invisible, guide or proxy prims are not part of what a final render shows."""
        from pxr import UsdGeom

        img = UsdGeom.Imageable(prim)
        if img.ComputeVisibility(self.time) == UsdGeom.Tokens.invisible:
            return True
        return img.ComputePurpose() in (UsdGeom.Tokens.guide, UsdGeom.Tokens.proxy)

    def _walk(self, root, on_instancer):
        """Yield (prim, kind) for geometry prims under ``root``, pruning skipped subtrees."""
        from pxr import Usd, UsdGeom, UsdShade

        it = iter(Usd.PrimRange(root, Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate)))
        for prim in it:
            if prim.IsA(UsdShade.Material) or prim.IsA(UsdShade.Shader):
                it.PruneChildren()
                continue
            if not prim.IsA(UsdGeom.Imageable):
                continue
            if self._skip(prim):
                it.PruneChildren()
                continue
            if prim.IsA(UsdGeom.PointInstancer):
                it.PruneChildren()  # prototypes beneath it are drawn only through it
                if on_instancer is not None:
                    on_instancer(prim)
                continue
            if prim.IsA(UsdGeom.Mesh):
                yield prim, "mesh"
            elif prim.IsA(UsdGeom.Gprim) and _implicit_kind(prim) is not None:
                yield prim, "implicit"

    def read_stage(self) -> None:
        for prim, kind in self._walk(self.stage.GetPseudoRoot(), self._read_instancer):
            world = self.fix @ _matrix(self.xcache.GetLocalToWorldTransform(prim))
            part = self._read_gprim(prim, kind, world)
            if part is not None:
                self.static_parts.append(part)
                self.labels.static_names.append(str(prim.GetPath()))

    # -- geometry ------------------------------------------------------------------------------------

    def _read_gprim(self, prim, kind: str, world: np.ndarray) -> PackedMeshes | None:
        """World triangles of one Mesh or implicit prim with labels, or None if it has none."""
        from pxr import UsdGeom

        if kind == "mesh":
            got = self._mesh_arrays(prim)
        else:
            got = _implicit_mesh(prim, self.time)
        if got is None:
            return None
        vertices, faces, uv, face_of_tri, face_count = got
        if not len(faces):
            return None
        if np.linalg.det(world[:3, :3]) < 0:  # a mirroring transform turns the winding over
            faces = faces[:, [0, 2, 1]]
            uv = uv[:, [0, 2, 1]]
        vertices = vertices @ world[:3, :3].T + world[:3, 3]
        class_name = self._class_of(prim)
        double_sided = bool(UsdGeom.Gprim(prim).GetDoubleSidedAttr().Get(self.time))
        face_material = self._face_materials(prim, class_name, double_sided, face_count)
        nf = len(faces)
        return PackedMeshes(
            vertices, faces, np.zeros(nf, np.int64), np.full(nf, self.labels.class_id(class_name), np.int32),
            face_material[face_of_tri].astype(np.int32), uv,
        )

    def _mesh_arrays(self, prim):
        """(vertices, faces, uv corners, face of each triangle, polygon count) of a Mesh prim."""
        from pxr import UsdGeom

        mesh = UsdGeom.Mesh(prim)
        points = mesh.GetPointsAttr().Get(self.time)
        counts = mesh.GetFaceVertexCountsAttr().Get(self.time)
        indices = mesh.GetFaceVertexIndicesAttr().Get(self.time)
        if points is None or counts is None or indices is None or len(points) == 0 or len(counts) == 0:
            return None
        vertices = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        counts = np.asarray(counts, dtype=np.int64)
        indices = np.asarray(indices, dtype=np.int64)
        where = str(prim.GetPath())
        if counts.sum() != len(indices):
            raise InputError(
                f"mesh {where!r}: faceVertexCounts sum to {int(counts.sum())} but faceVertexIndices has {len(indices)}"
            )
        if len(indices) and (indices.min() < 0 or indices.max() >= len(vertices)):
            raise InputError(f"mesh {where!r}: faceVertexIndices must be in 0..{len(vertices) - 1}")
        if not np.isfinite(vertices).all():
            raise InputError(f"mesh {where!r}: points must be finite")
        left = mesh.GetOrientationAttr().Get(self.time) == UsdGeom.Tokens.leftHanded
        corners, face = _fan(counts, indices, flip=left)
        faces = indices[corners]
        uv = self._uv_corners(mesh, corners, face, faces, len(vertices), len(counts), len(indices))
        return vertices, faces, uv, face, len(counts)

    def _uv_corners(self, mesh, corners, face, faces, n_points: int, n_faces: int, n_corners: int) -> np.ndarray:
        """(T, 3, 2) float32 texture coordinates from primvars:st, NaN where absent."""
        from pxr import UsdGeom

        api = UsdGeom.PrimvarsAPI(mesh.GetPrim())
        primvar = api.GetPrimvar("st")
        if not primvar or not primvar.HasValue():
            primvar = next(
                (p for p in api.GetPrimvarsWithValues() if p.GetTypeName().role == "TextureCoordinate"), None
            )
        nan = np.full((len(faces), 3, 2), np.nan, np.float32)
        if primvar is None:
            return nan
        value = primvar.ComputeFlattened(self.time)
        if value is None or len(value) == 0:
            return nan
        st = np.asarray(value, dtype=np.float32).reshape(-1, 2)
        interp = primvar.GetInterpolation()
        if interp in (UsdGeom.Tokens.vertex, UsdGeom.Tokens.varying) and len(st) == n_points:
            return st[faces]
        if interp == UsdGeom.Tokens.faceVarying and len(st) == n_corners:
            return st[corners]
        if interp == UsdGeom.Tokens.uniform and len(st) == n_faces:
            return np.repeat(st[face][:, None, :], 3, axis=1)
        if interp == UsdGeom.Tokens.constant and len(st) >= 1:
            return np.broadcast_to(st[0], (len(faces), 3, 2)).copy()
        return nan

    # -- labels --------------------------------------------------------------------------------------

    def _class_of(self, prim) -> str:
        """The ``class`` label on the prim or its nearest ancestor, else the prim's name."""
        from pxr import UsdSemantics

        chain = []
        p = prim
        found = None
        while p and not p.IsPseudoRoot():
            key = str(p.GetPath())
            if key in self._class_cache:
                found = self._class_cache[key]
                break
            chain.append(key)
            if "class" in UsdSemantics.LabelsAPI.GetDirectTaxonomies(p):
                labels = UsdSemantics.LabelsAPI(p, "class").GetLabelsAttr().Get(self.time)
                if labels:
                    found = str(labels[0])
                    break
            p = p.GetParent()
        if found is None:
            # No labelled ancestor: cache a miss for the chain, answer with the prim's own name.
            for key in chain:
                self._class_cache[key] = None
            return class_from_name(prim.GetName())
        for key in chain:
            self._class_cache[key] = found
        return found

    def _face_materials(self, prim, class_name: str, double_sided: bool, face_count: int) -> np.ndarray:
        """Material id of each polygon: the prim's bound material, overridden by GeomSubsets."""
        from pxr import UsdShade

        api = UsdShade.MaterialBindingAPI(prim)
        out = np.full(face_count, self._material_id(api.ComputeBoundMaterial()[0], class_name, double_sided), np.int64)
        if prim.GetTypeName() == "Mesh":
            for subset in api.GetMaterialBindSubsets():
                mat = UsdShade.MaterialBindingAPI(subset.GetPrim()).ComputeBoundMaterial()[0]
                if not mat:
                    continue
                idx = np.asarray(subset.GetIndicesAttr().Get(self.time) or [], np.int64)
                idx = idx[(idx >= 0) & (idx < face_count)]
                out[idx] = self._material_id(mat, class_name, double_sided)
        return out

    def _material_id(self, mat, class_name: str, double_sided: bool) -> int:
        key = (str(mat.GetPath()) if mat else "", class_name, double_sided)  # class: the defaults differ
        mid = self._material_cache.get(key)
        if mid is None:
            mid = self.labels.material_id(self._material(mat, class_name, double_sided))
            self._material_cache[key] = mid
        return mid

    def _material(self, mat, class_name: str, double_sided: bool) -> Material:
        base = default_material(class_name)
        if not mat:
            return Material(base.name, base.albedo, base.reflectance, double_sided or base.double_sided)
        albedo = _preview_albedo(mat, self.time)
        reflectance = base.reflectance
        for name in REFLECTANCE_ATTRIBUTES:
            attr = mat.GetPrim().GetAttribute(name)
            value = attr.Get(self.time) if attr else None
            if value is None:
                continue
            try:
                reflectance = float(value)
            except (TypeError, ValueError):
                reflectance = float("nan")
            if not 0.0 <= reflectance <= 1.0:
                raise InputError(f"material {str(mat.GetPath())!r}: {name} must be a number in [0, 1], got {value!r}")
            break
        albedo = albedo if albedo is not None else base.albedo
        return Material(mat.GetPrim().GetName(), albedo, reflectance, double_sided)

    # -- instancers ----------------------------------------------------------------------------------

    def _read_instancer(self, prim) -> None:
        from pxr import UsdGeom

        pi = UsdGeom.PointInstancer(prim)
        t = self.time
        where = str(prim.GetPath())
        positions = pi.GetPositionsAttr().Get(t)
        n = 0 if positions is None else len(positions)
        if n == 0:
            return
        positions = np.asarray(positions, dtype=np.float64).reshape(n, 3)
        proto_indices = _array(pi.GetProtoIndicesAttr().Get(t), np.int64, n, None, f"instancer {where!r}: protoIndices")
        ids = _array(pi.GetIdsAttr().Get(t), np.int64, n, np.arange(n, dtype=np.int64), f"instancer {where!r}: ids")
        scales = _array(pi.GetScalesAttr().Get(t), np.float64, n, np.ones((n, 3)), f"instancer {where!r}: scales", 3)
        quat_attr = pi.GetOrientationsAttr()
        quat_f = pi.GetOrientationsfAttr() if hasattr(pi, "GetOrientationsfAttr") else None
        raw_q = quat_attr.Get(t) if quat_attr and quat_attr.HasAuthoredValue() else None
        if raw_q is None and quat_f and quat_f.HasAuthoredValue():
            raw_q = quat_f.Get(t)
        # Gf quaternions lie in memory as (i, j, k, real), so the numpy view is in that order.
        orientations = _array(raw_q, np.float64, n, np.tile([0.0, 0.0, 0.0, 1.0], (n, 1)),
                              f"instancer {where!r}: orientations", 4)
        keep = np.ones(n, bool)
        mask = pi.ComputeMaskAtTime(t)
        if mask is not None and len(mask) == n:
            keep &= np.asarray(mask, bool)
        targets = pi.GetPrototypesRel().GetTargets()
        keep &= (proto_indices >= 0) & (proto_indices < len(targets))
        if not keep.any() or not targets:
            return
        full, low = [], []
        classes = set()
        for target in targets:
            f_mesh, l_mesh, cls, is_tree = self._read_prototype(target)
            full.append(f_mesh)
            low.append(l_mesh)
            classes.add(cls)
            self.forest |= is_tree
        world = self.fix @ _matrix(self.xcache.GetLocalToWorldTransform(prim))
        label = classes.pop() if len(classes) == 1 else where
        self.layers.append(
            InstancedMeshes(
                tuple(full), tuple(low), positions[keep], orientations[keep], scales[keep], proto_indices[keep],
                ids[keep], world, label,
            )
        )

    def _read_prototype(self, target) -> tuple[PackedMeshes, PackedMeshes, str, bool]:
        """A prototype subtree in prototype space (its root's own transform included), both details."""
        from pxr import Usd

        root = self.stage.GetPrimAtPath(target)
        if not root:
            raise InputError(f"instancer prototype {str(target)!r} does not exist")
        is_tree = bool(root.GetAttribute("uasim:refHeight"))
        cls = self._class_of(root)
        vsets = root.GetVariantSets()
        names = vsets.GetVariantSet("lod").GetVariantNames() if vsets.HasVariantSet("lod") else []
        if "low" not in names:
            full = self._read_subtree(root)
            return full, full, cls, is_tree
        session = self.stage.GetSessionLayer()
        out = {}
        near = self.near_detail if self.near_detail in names else "full"
        try:
            for detail, variant in (("full", near), ("low", "low")):
                if variant in names:
                    with Usd.EditContext(self.stage, session):
                        vset = self.stage.GetPrimAtPath(target).GetVariantSets().GetVariantSet("lod")
                        vset.SetVariantSelection(variant)
                    self.xcache.Clear()
                self._class_cache.clear()  # recomposition makes new prims under the root
                out[detail] = self._read_subtree(self.stage.GetPrimAtPath(target))
        finally:
            with Usd.EditContext(self.stage, session):
                self.stage.GetPrimAtPath(target).GetVariantSets().GetVariantSet("lod").ClearVariantSelection()
            self.xcache.Clear()
            self._class_cache.clear()
        return out["full"], out["low"], cls, is_tree

    def _read_subtree(self, root) -> PackedMeshes:
        parent = root.GetParent()
        parts = []
        for prim, kind in self._walk(root, None):
            rel, _ = self.xcache.ComputeRelativeTransform(prim, parent)
            part = self._read_gprim(prim, kind, _matrix(rel))
            if part is not None:
                parts.append(part)
        return PackedMeshes.concatenate(parts)


def _array(value, dtype, n: int, default, what: str, width: int | None = None) -> np.ndarray:
    """A per-instance array of ``n`` rows from a Vt array, or ``default`` when it is not authored."""
    if value is None or len(value) == 0:
        if default is None:
            raise InputError(f"{what} is missing")
        return default
    arr = np.asarray(value, dtype=dtype)
    arr = arr.reshape(-1, width) if width else arr.reshape(-1)
    if len(arr) != n:
        raise InputError(f"{what} has {len(arr)} entries, positions has {n}")
    return arr


def _preview_albedo(mat, time) -> tuple[float, float, float] | None:
    """diffuseColor of the material's UsdPreviewSurface (or a connected texture's fallback), clipped."""
    from pxr import UsdShade

    shader = mat.ComputeSurfaceSource()[0]
    if not shader or shader.GetIdAttr().Get() != "UsdPreviewSurface":
        return None
    inp = shader.GetInput("diffuseColor")
    if not inp:
        return None
    value = None
    if inp.HasConnectedSource():
        for source in inp.GetConnectedSources()[0]:
            fallback = UsdShade.Shader(source.source.GetPrim()).GetInput("fallback")
            if fallback and fallback.Get(time) is not None:
                value = tuple(fallback.Get(time))[:3]
                break
    else:
        value = inp.Get(time)
    if value is None:
        return None
    return tuple(float(np.clip(c, 0.0, 1.0)) for c in tuple(value)[:3])


def _implicit_kind(prim) -> str | None:
    name = prim.GetTypeName()
    return name if name in ("Cube", "Sphere", "Cylinder", "Cone", "Capsule") else None


def _implicit_mesh(prim, time):
    """Tessellate an implicit Cube/Sphere/Cylinder/Cone/Capsule in its local frame (USD's definitions)."""
    import trimesh
    from pxr import UsdGeom

    kind = _implicit_kind(prim)
    if kind == "Cube":
        size = float(UsdGeom.Cube(prim).GetSizeAttr().Get(time))
        tm = trimesh.creation.box(extents=[size] * 3)
        axis = "Z"
    elif kind == "Sphere":
        radius = float(UsdGeom.Sphere(prim).GetRadiusAttr().Get(time))
        tm = trimesh.creation.icosphere(subdivisions=_SPHERE_SUBDIVISIONS, radius=radius)
        axis = "Z"
    else:
        schema = {"Cylinder": UsdGeom.Cylinder, "Cone": UsdGeom.Cone, "Capsule": UsdGeom.Capsule}[kind](prim)
        radius = float(schema.GetRadiusAttr().Get(time))
        height = float(schema.GetHeightAttr().Get(time))
        axis = str(schema.GetAxisAttr().Get(time))
        if kind == "Cylinder":
            tm = trimesh.creation.cylinder(radius=radius, height=height, sections=_SEGMENTS)
        elif kind == "Cone":  # trimesh's cone stands on z = 0; USD's is centred on the origin
            tm = trimesh.creation.cone(radius=radius, height=height, sections=_SEGMENTS)
            tm.apply_translation([0.0, 0.0, -height / 2.0])
        else:
            tm = trimesh.creation.capsule(height=height, radius=radius, count=[_SEGMENTS, _SEGMENTS // 2])
    vertices = np.asarray(tm.vertices, np.float64)
    if axis == "X":
        vertices = vertices[:, [2, 0, 1]]  # z -> x keeps right-handedness (cyclic permutation)
    elif axis == "Y":
        vertices = vertices[:, [1, 2, 0]]  # z -> y
    faces = np.asarray(tm.faces, np.int64)
    return vertices, faces, np.full((len(faces), 3, 2), np.nan, np.float32), np.zeros(len(faces), np.int64), 1


# ----------------------------------------------------------------------------------------------------
# OBJ, PLY, glTF through trimesh


def _load_trimesh(path: Path, kwargs) -> Scene:
    labels = _Labels()
    parts, names = [], {}
    for iid, part in enumerate(read_mesh_file(path)):
        nf = len(part.faces)
        parts.append(PackedMeshes(
            part.vertices, part.faces, np.full(nf, iid, np.int64), np.full(nf, labels.class_id(part.class_name), np.int32),
            np.full(nf, labels.material_id(part.material), np.int32), part.uv,
        ))
        names[iid] = part.name
    if not parts:
        raise InputError(f"scene {str(path)!r} has no geometry")
    return Scene(PackedMeshes.concatenate(parts), (), class_names=list(labels.classes),
                 materials=list(labels.materials), instance_names=names, **kwargs)
