"""USD output of a forest, and reading the tree table back from the file alone.

The layout is the contract in ARCHITECTURE.md: /World with a Terrain mesh, Looks (UsdPreviewSurface
materials), a Sun and a Sky light, and one PointInstancer /World/Forest holding every tree, with one
prototype per species (variant set ``lod``: ``full`` and ``low``). No per-tree prims, so a million
trees stay small and fast to write and to read.
"""

from __future__ import annotations

import functools
import math
import os
import re
from pathlib import Path
from typing import Any

import numpy as np

from uasim import __version__
from uasim.errors import InputError
from uasim.fileio import atomic_path
from uasim.progress import Phase, no_phase
from uasim.forestgen.textures import LEAF_TRANSMITTANCE
from uasim.forestgen.trees import PROTOTYPES_PER_SPECIES

__all__ = ["USD_SUFFIXES", "open_stage", "read_texture_files", "read_tree_table", "scene_info", "texture_folder",
           "validate_stage", "write_texture_files", "write_usd"]

USD_SUFFIXES = (".usda", ".usdc", ".usd")
FOREST_PATH = "/World/Forest"
# The prototypes' level-of-detail variants, finest first: leaf quads, leaf clusters, the crown shells
# (``full``, what ray-casting loads near a query by default) and the coarse shells (``low``, far away).
LOD_VARIANTS = ("leaves", "clusters", "full", "low")
PROTOTYPES_PATH = "/World/Forest/Prototypes"

# Ground look and 905 nm reflectance. Albedo: dry forest soil / litter, linear RGB. Reflectance: soil
# at near infrared is typically 0.2-0.4 (e.g. the ASTER/ECOSTRESS spectral library's soil spectra).
_GROUND_ALBEDO = (0.20, 0.16, 0.11)
_GROUND_REFLECTANCE = 0.30
# Sun: a mid-morning sun 45 degrees up from the south-east. Sky dome: soft fill light.
_SUN_AZIMUTH_DEG = 135.0
_SUN_ELEVATION_DEG = 45.0


def _pxr():
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux, UsdSemantics, UsdShade, Vt

    return Gf, Sdf, Usd, UsdGeom, UsdLux, UsdSemantics, UsdShade, Vt


def _check_suffix(path: Path) -> None:
    if path.suffix.lower() not in USD_SUFFIXES:
        raise InputError(f"output {str(path)!r} must end in one of {', '.join(USD_SUFFIXES)}")


def _material(stage, name: str, albedo, roughness: float, reflectance: float, maps: dict[str, str] | None = None):
    """A UsdPreviewSurface material; with ``maps`` (map name -> asset path of a PNG) its diffuseColor and
    normal come from UsdUVTexture readers of the mesh's ``st`` (the albedo as the texture's fallback)."""
    Gf, Sdf, Usd, UsdGeom, UsdLux, UsdSemantics, UsdShade, Vt = _pxr()
    root = f"/World/Looks/{name}"
    mat = UsdShade.Material.Define(stage, root)
    shader = UsdShade.Shader.Define(stage, f"{root}/PreviewSurface")
    shader.CreateIdAttr("UsdPreviewSurface")
    diffuse = shader.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f)
    diffuse.Set(Gf.Vec3f(*map(float, albedo)))
    shader.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(float(roughness))
    shader.CreateInput("metallic", Sdf.ValueTypeNames.Float).Set(0.0)
    mat.CreateSurfaceOutput().ConnectToSource(shader.ConnectableAPI(), "surface")
    if maps:
        reader = UsdShade.Shader.Define(stage, f"{root}/TexCoords")
        reader.CreateIdAttr("UsdPrimvarReader_float2")
        reader.CreateInput("varname", Sdf.ValueTypeNames.String).Set("st")
        st = reader.CreateOutput("result", Sdf.ValueTypeNames.Float2)
        for map_name in ("albedo", "normal"):
            tex = UsdShade.Shader.Define(stage, f"{root}/{map_name.capitalize()}Map")
            tex.CreateIdAttr("UsdUVTexture")
            tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(Sdf.AssetPath(maps[map_name]))
            tex.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(st)
            tex.CreateInput("wrapS", Sdf.ValueTypeNames.Token).Set("repeat")
            tex.CreateInput("wrapT", Sdf.ValueTypeNames.Token).Set("repeat")
            rgb = tex.CreateOutput("rgb", Sdf.ValueTypeNames.Float3)
            if map_name == "normal":
                tex.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set("raw")
                tex.CreateInput("scale", Sdf.ValueTypeNames.Float4).Set(Gf.Vec4f(2.0, 2.0, 2.0, 1.0))
                tex.CreateInput("bias", Sdf.ValueTypeNames.Float4).Set(Gf.Vec4f(-1.0, -1.0, -1.0, 0.0))
                shader.CreateInput("normal", Sdf.ValueTypeNames.Normal3f).ConnectToSource(rgb)
            else:
                tex.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set("sRGB")
                tex.CreateInput("fallback", Sdf.ValueTypeNames.Float4).Set(Gf.Vec4f(*map(float, albedo), 1.0))
                diffuse.ConnectToSource(rgb)
        if "translucency" in maps:  # UsdPreviewSurface has no input for it: renderers that know it read these
            prim = mat.GetPrim()
            prim.CreateAttribute("uasim:translucencyTexture", Sdf.ValueTypeNames.Asset, custom=True).Set(
                Sdf.AssetPath(maps["translucency"]))
            prim.CreateAttribute("uasim:leafTransmittance", Sdf.ValueTypeNames.Float, custom=True).Set(
                float(LEAF_TRANSMITTANCE))
    mat.GetPrim().CreateAttribute("uasim:lidarReflectance", Sdf.ValueTypeNames.Float, custom=True).Set(
        float(reflectance)
    )
    return mat


def _labels(prim, **taxonomies: str) -> None:
    from pxr import UsdSemantics

    for taxonomy, label in taxonomies.items():
        UsdSemantics.LabelsAPI.Apply(prim, taxonomy).CreateLabelsAttr([label])


def _mesh(stage, path: str, vertices, faces, normals, uv, material, *, double_sided: bool = False):
    Gf, Sdf, Usd, UsdGeom, UsdLux, UsdSemantics, UsdShade, Vt = _pxr()
    mesh = UsdGeom.Mesh.Define(stage, path)
    vertices = np.ascontiguousarray(vertices, np.float32)
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(vertices))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(faces), 3, np.int32)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(np.ascontiguousarray(faces, np.int32).ravel()))
    mesh.CreateNormalsAttr(Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(normals, np.float32)))
    mesh.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    mesh.CreateDoubleSidedAttr(bool(double_sided))
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    mesh.CreateExtentAttr(Vt.Vec3fArray.FromNumpy(np.stack([lo, hi]).astype(np.float32)))
    st = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.vertex)
    st.Set(Vt.Vec2fArray.FromNumpy(np.ascontiguousarray(uv, np.float32)))
    UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(material)
    return mesh


def _trimesh_arrays(tm):
    uv = getattr(tm.visual, "uv", None)
    if uv is None:
        uv = np.zeros((len(tm.vertices), 2))
    return np.asarray(tm.vertices), np.asarray(tm.faces), np.asarray(tm.vertex_normals), np.asarray(uv)


def _usd_value(value):
    """Plain Python value -> a value USD metadata dictionaries can hold (lists become typed arrays)."""
    from pxr import Vt

    if isinstance(value, (list, tuple)):
        if all(isinstance(v, str) for v in value):
            return Vt.StringArray(list(value))
        return Vt.DoubleArray([float(v) for v in value])
    return value


def _light_rotation(azimuth_deg: float, elevation_deg: float):
    """XYZ Euler angles (deg) that turn a DistantLight (shining along its -Z) to come from az/el.

    Azimuth is counter-clockwise from +x (east), elevation above the horizon.
    """
    return (0.0, 90.0 - elevation_deg, azimuth_deg)


class _Textures:
    """PNG maps written beside the USD file, in ``<stem>_textures/``, each once and atomically; asset paths
    relative to the file (``./<stem>_textures/<name>.png``)."""

    def __init__(self, usd_path: Path):
        self.folder = texture_folder(usd_path)
        self.written: dict[str, str] = {}

    def write(self, name: str, data: bytes) -> str:
        if name not in self.written:
            self.folder.mkdir(exist_ok=True)
            with atomic_path(self.folder / f"{name}.png") as tmp:
                tmp.write_bytes(data)
            self.written[name] = f"./{self.folder.name}/{name}.png"
        return self.written[name]

    def material_maps(self, kind: str, name: str, albedo) -> dict[str, str]:
        """Bake and write the maps of material ``name`` (texture kind ``kind``); map name -> asset path."""
        albedo = tuple(float(c) for c in albedo)
        return {m: self.write(f"{name}_{m}", _map_png(kind, albedo, m)) for m in _map_names(kind)}


def _map_names(kind: str) -> tuple[str, ...]:
    return ("albedo", "normal", "translucency") if kind == "foliage" else ("albedo", "normal")


@functools.lru_cache(maxsize=64)
def _map_png(kind: str, albedo: tuple[float, float, float], map_name: str) -> bytes:
    """PNG bytes of one baked map (cached: a sweep writes the same maps for every forest)."""
    from uasim.forestgen.textures import bake_maps, png_bytes

    return png_bytes(bake_maps(kind, albedo)[map_name])


@functools.lru_cache(maxsize=8)
def _sky_png(azimuth_deg: float, elevation_deg: float) -> tuple[bytes, float]:
    """PNG bytes of the baked sky and its radiance scale (see :func:`uasim.forestgen.sky.bake_sky`)."""
    from uasim.forestgen.sky import bake_sky, sun_direction_w
    from uasim.forestgen.textures import png_bytes, srgb_from_linear

    sky_map, scale, _ = bake_sky(sun_direction_w(azimuth_deg, elevation_deg))
    return png_bytes(srgb_from_linear(sky_map)), scale


def texture_folder(usd_path: str | os.PathLike) -> Path:
    """The folder of texture maps that :func:`write_usd` writes beside ``usd_path``: ``<stem>_textures``."""
    usd_path = Path(usd_path)
    return usd_path.parent / f"{usd_path.stem}_textures"


def read_texture_files(usd_path: str | os.PathLike) -> dict[str, bytes]:
    """The texture maps beside a forest file, file name -> bytes (empty when there are none): what a
    copy of the file needs in ``texture_folder(copy)`` (:func:`write_texture_files`)."""
    folder = texture_folder(usd_path)
    return {p.name: p.read_bytes() for p in sorted(folder.glob("*.png"))} if folder.is_dir() else {}


def write_texture_files(usd_path: str | os.PathLike, files: dict[str, bytes]) -> None:
    """Write maps read by :func:`read_texture_files` beside ``usd_path`` (a copy of the forest file)."""
    if files:
        folder = texture_folder(usd_path)
        folder.mkdir(exist_ok=True)
        for name, data in files.items():
            with atomic_path(folder / name) as tmp:
                tmp.write_bytes(data)


def _lights(stage, textures: _Textures) -> None:
    """The sun (a DistantLight of the sun's angular diameter, normalised: its intensity is the
    illuminance on a surface facing it) and the sky (a DomeLight with the Preetham sky baked for the
    same sun, lat-long). Units: :mod:`uasim.forestgen.sky`."""
    Gf, Sdf, Usd, UsdGeom, UsdLux, UsdSemantics, UsdShade, Vt = _pxr()
    from uasim.forestgen.sky import SUN_ILLUMINANCE_UNITS

    sun = UsdLux.DistantLight.Define(stage, "/World/Sun")
    sun.CreateIntensityAttr(float(SUN_ILLUMINANCE_UNITS))
    sun.CreateNormalizeAttr(True)
    sun.CreateAngleAttr(0.53)  # the sun's mean apparent diameter, degrees
    sun.CreateColorAttr(Gf.Vec3f(1.0, 0.96, 0.9))
    UsdGeom.XformCommonAPI(sun.GetPrim()).SetRotate(Gf.Vec3f(*_light_rotation(_SUN_AZIMUTH_DEG, _SUN_ELEVATION_DEG)))
    sky_png, scale = _sky_png(_SUN_AZIMUTH_DEG, _SUN_ELEVATION_DEG)
    sky = UsdLux.DomeLight.Define(stage, "/World/Sky")
    sky.CreateTextureFileAttr(Sdf.AssetPath(textures.write("sky_preetham", sky_png)))
    sky.CreateTextureFormatAttr(UsdLux.Tokens.latlong)
    sky.CreateIntensityAttr(float(scale))
    sky.CreateColorAttr(Gf.Vec3f(1.0, 1.0, 1.0))
    # A lat-long dome's own frame has its pole on +y and the map's centre on +z; this turns them to the
    # stage's +z and +x, the layout bake_sky writes (Blender's importer, which follows usdview, then
    # maps it to its world unrotated).
    UsdGeom.XformCommonAPI(sky.GetPrim()).SetRotate(Gf.Vec3f(90.0, 0.0, 90.0))
    for attr, value in (("uasim:sunAzimuthDeg", _SUN_AZIMUTH_DEG), ("uasim:sunElevationDeg", _SUN_ELEVATION_DEG)):
        sky.GetPrim().CreateAttribute(attr, Sdf.ValueTypeNames.Float, custom=True).Set(float(value))


def prototype_choice(tree_id: np.ndarray) -> np.ndarray:
    """Which of its species' PROTOTYPES_PER_SPECIES prototypes a tree is (N,) int64: a hash of its id,
    so the forest's random streams (and so its trees) do not change with it."""
    from uasim.forestgen.textures import hash01

    ids = np.asarray(tree_id, np.int64)
    u = hash01(ids & 0xFFFFFFFF, ids >> 32, np.int64(3), 0x7EE5)
    return np.minimum((u * PROTOTYPES_PER_SPECIES).astype(np.int64), PROTOTYPES_PER_SPECIES - 1)


def _prototype(stage, sp, k: int, bark, foliage) -> str:
    """Prototype ``k`` of species ``sp``: an Xform with the ``lod`` variants (LOD_VARIANTS): ``leaves``
    and ``clusters`` (trunk, Weber-Penn branches and leaf quads of this prototype's seed:
    :func:`uasim.forestgen.trees.tree_model`), ``full`` and ``low`` (the species' trunk and crown
    shell, the same for every k). ``leaves`` is selected."""
    Gf, Sdf, Usd, UsdGeom, UsdLux, UsdSemantics, UsdShade, Vt = _pxr()
    from uasim.forestgen.trees import tree_model

    ppath = f"{PROTOTYPES_PATH}/{sp.name}_{k}"
    prim = UsdGeom.Xform.Define(stage, ppath).GetPrim()
    Usd.ModelAPI(prim).SetKind("component")
    _labels(prim, **{"class": "tree", "species": sp.name})
    prim.CreateAttribute("uasim:species", Sdf.ValueTypeNames.String, custom=True).Set(sp.name)
    full = sp.prototype("full")
    for attr, value in (
        ("uasim:refHeight", full.ref_height_m),
        ("uasim:refCrownRadius", full.ref_crown_radius_m),
        ("uasim:refTrunkRadius", full.ref_trunk_radius_m),
        ("uasim:refCrownBase", full.ref_crown_base_m),
    ):
        prim.CreateAttribute(attr, Sdf.ValueTypeNames.Float, custom=True).Set(float(value))
    vset = prim.GetVariantSets().AddVariantSet("lod")
    for detail in LOD_VARIANTS[::-1]:  # author "leaves" last so it stays selected
        vset.AddVariant(detail)
        vset.SetVariantSelection(detail)
        with vset.GetVariantEditContext():
            if detail in ("full", "low"):
                p = sp.prototype(detail)
                _mesh(stage, f"{ppath}/Trunk", *_trimesh_arrays(p.trunk), bark)
                _mesh(stage, f"{ppath}/Crown", *_trimesh_arrays(p.crown), foliage, double_sided=p.crown_double_sided)
                continue
            tree = tree_model(sp.name, k, detail)
            _mesh(stage, f"{ppath}/Trunk", *_trimesh_arrays(tree.trunk), bark)
            if len(tree.branches.faces):
                _mesh(stage, f"{ppath}/Branches", *_trimesh_arrays(tree.branches), bark)
            leaves = _mesh(stage, f"{ppath}/Leaves", *_trimesh_arrays(tree.leaves), foliage, double_sided=True)
            leaves.GetPrim().CreateAttribute("uasim:leafAreaM2", Sdf.ValueTypeNames.Float, custom=True).Set(
                float(tree.leaf_area_m2))
    return ppath


UNDERSTORY_PATH = "/World/Understory"
_UNDERSTORY_LOOKS = {  # material name -> (linear RGB albedo, roughness, 905 nm reflectance, texture kind)
    # Estimates: a yellow-green bush leaf, grey-brown decaying wood, grey granite-like rock; the 905 nm
    # values follow the foliage, bark and soil values above (no spectra checked).
    "Foliage_shrub": ((0.06, 0.12, 0.05), 0.7, 0.5, "foliage"),
    "Bark_shrub": ((0.16, 0.12, 0.09), 0.9, 0.35, "bark"),
    "Bark_deadwood": ((0.22, 0.18, 0.14), 0.9, 0.38, "bark"),
    "Rock": ((0.28, 0.27, 0.25), 0.8, 0.3, None),
}
_UNDERSTORY_PARTS = {"Stems": "Bark_shrub", "Leaves": "Foliage_shrub", "Log": "Bark_deadwood", "Rock": "Rock"}


def _index_of(names, values: np.ndarray) -> np.ndarray:
    """Position (N,) int64 of each of ``values`` in the sequence ``names`` (every value one of them)."""
    names = np.asarray(names)
    if len(values) == 0:
        return np.zeros(0, np.int64)
    order = np.argsort(names)
    return order[np.searchsorted(names[order], values)].astype(np.int64)


def _understory(stage, understory, textures: _Textures) -> None:
    """/World/Understory: a PointInstancer of the placed shrubs, logs and rocks, one prototype per kind
    (labelled with its class: shrub, deadwood, rock), scaled uniformly and turned by yaw."""
    Gf, Sdf, Usd, UsdGeom, UsdLux, UsdSemantics, UsdShade, Vt = _pxr()
    from uasim.forestgen.understory import CLASSES, KINDS, understory_meshes

    kinds = [k for k in KINDS if np.any(understory.kind == k)]
    looks = {}
    for name, (albedo, rough, refl, kind) in _UNDERSTORY_LOOKS.items():
        maps = textures.material_maps(kind, name.lower(), albedo) if kind else None
        looks[name] = _material(stage, name, albedo, rough, refl, maps)
    instancer = UsdGeom.PointInstancer.Define(stage, UNDERSTORY_PATH)
    UsdGeom.Scope.Define(stage, f"{UNDERSTORY_PATH}/Prototypes")
    paths = []
    for kind in kinds:
        ppath = f"{UNDERSTORY_PATH}/Prototypes/{kind}"
        prim = UsdGeom.Xform.Define(stage, ppath).GetPrim()
        Usd.ModelAPI(prim).SetKind("component")
        _labels(prim, **{"class": CLASSES[kind]})
        for part, mesh in understory_meshes(kind).items():
            _mesh(stage, f"{ppath}/{part}", *_trimesh_arrays(mesh), looks[_UNDERSTORY_PARTS[part]],
                  double_sided=part == "Leaves")
        paths.append(ppath)
    instancer.CreatePrototypesRel().SetTargets([Sdf.Path(p) for p in paths])
    which = _index_of(kinds, understory.kind)
    n = understory.count
    half = understory.yaw_rad / 2.0
    quats = np.zeros((n, 4), np.float16)
    quats[:, 2], quats[:, 3] = np.sin(half), np.cos(half)
    positions = np.column_stack([understory.x_m, understory.y_m, understory.base_z_m]).astype(np.float32)
    instancer.CreatePositionsAttr(Vt.Vec3fArray.FromNumpy(positions))
    instancer.CreateOrientationsAttr(Vt.QuathArray.FromNumpy(quats))
    instancer.CreateScalesAttr(Vt.Vec3fArray.FromNumpy(np.repeat(understory.scale[:, None], 3, 1).astype(np.float32)))
    instancer.CreateProtoIndicesAttr(Vt.IntArray.FromNumpy(np.ascontiguousarray(which, np.int32)))
    instancer.CreateIdsAttr(Vt.Int64Array.FromNumpy(understory.id))
    lo = positions.min(axis=0) - [6.0, 6.0, 1.0]
    hi = positions.max(axis=0) + [6.0, 6.0, 3.0]
    instancer.CreateExtentAttr(Vt.Vec3fArray.FromNumpy(np.stack([lo, hi]).astype(np.float32)))


def write_usd(forest, path: str | os.PathLike, *, phase: Phase | None = None) -> Path:
    """Write ``forest`` (a :class:`uasim.forestgen.Forest`) to ``path`` (.usda text, .usdc or .usd binary).

    The file is written to a temporary sibling and renamed, so a failure leaves nothing behind. The
    same forest gives a byte-identical file. ``phase`` (:mod:`uasim.progress`) is told "building
    meshes" (the stage, terrain and tree prototypes) and "writing <file name>" (the instancer's
    arrays and the file).
    """
    Gf, Sdf, Usd, UsdGeom, UsdLux, UsdSemantics, UsdShade, Vt = _pxr()
    from uasim.forestgen.species import get_species

    path = Path(path)
    _check_suffix(path)
    phase = phase or no_phase
    phase("building meshes")
    config, table, terrain = forest.config, forest.table, forest.terrain
    textures = _Textures(path)
    with atomic_path(path) as tmp:
        args = {"format": "usdc"} if path.suffix.lower() == ".usd" else {}
        layer = Sdf.Layer.CreateNew(str(tmp), args=args)
        if layer is None:
            raise InputError(f"cannot create USD file {str(path)!r}")
        stage = Usd.Stage.Open(layer)
        UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
        UsdGeom.SetStageMetersPerUnit(stage, 1.0)
        world = UsdGeom.Xform.Define(stage, "/World")
        Usd.ModelAPI(world.GetPrim()).SetKind("assembly")
        stage.SetDefaultPrim(world.GetPrim())
        layer.customLayerData = {
            "uasim:generator": {k: _usd_value(v) for k, v in config.to_dict().items()},
            "uasim:seed": int(config.seed),
            "uasim:version": __version__,
            "uasim:trees": int(len(table)),
        }
        xmin, ymin, xmax, ymax = config.bounds_m
        world.GetPrim().CreateAttribute("uasim:boundsXY", Sdf.ValueTypeNames.Double4, custom=True).Set(
            Gf.Vec4d(xmin, ymin, xmax, ymax)
        )

        UsdGeom.Scope.Define(stage, "/World/Looks")
        ground_mat = _material(stage, "Ground", _GROUND_ALBEDO, 0.95, _GROUND_REFLECTANCE,
                               textures.material_maps("ground", "ground", _GROUND_ALBEDO))
        ground = _mesh(stage, "/World/Terrain", terrain.vertices, terrain.faces, terrain.normals, terrain.uv, ground_mat)
        _labels(ground.GetPrim(), **{"class": "ground"})

        _lights(stage, textures)

        instancer = UsdGeom.PointInstancer.Define(stage, FOREST_PATH)
        UsdGeom.Scope.Define(stage, PROTOTYPES_PATH)
        proto_paths = []
        for name in config.species:
            sp = get_species(name)
            bark = _material(stage, f"Bark_{name}", sp.bark_color, 0.9, sp.bark_lidar_reflectance,
                             textures.material_maps("bark", f"bark_{name}", sp.bark_color))
            foliage = _material(stage, f"Foliage_{name}", sp.foliage_color, 0.7, sp.foliage_lidar_reflectance,
                                textures.material_maps("foliage", f"foliage_{name}", sp.foliage_color))
            for k in range(PROTOTYPES_PER_SPECIES):
                proto_paths.append(_prototype(stage, sp, k, bark, foliage))
        instancer.CreatePrototypesRel().SetTargets([Sdf.Path(p) for p in proto_paths])
        if forest.understory is not None and forest.understory.count:
            _understory(stage, forest.understory, textures)

        phase(f"writing {path.name}")
        n = len(table)
        which = _index_of(config.species, table.species)
        which = which * PROTOTYPES_PER_SPECIES + prototype_choice(table.id)
        positions = np.column_stack([table.x_m, table.y_m, table.base_z_m]).astype(np.float32)
        half = table.yaw_rad / 2.0
        quats = np.zeros((n, 4), np.float16)  # numpy order (i, j, k, real)
        quats[:, 2] = np.sin(half)
        quats[:, 3] = np.cos(half)
        scales = np.column_stack([forest.scale_xy, forest.scale_xy, forest.scale_z]).astype(np.float32)
        instancer.CreatePositionsAttr(Vt.Vec3fArray.FromNumpy(positions.reshape(-1, 3)))
        instancer.CreateOrientationsAttr(Vt.QuathArray.FromNumpy(quats))
        instancer.CreateScalesAttr(Vt.Vec3fArray.FromNumpy(scales.reshape(-1, 3)))
        instancer.CreateProtoIndicesAttr(Vt.IntArray.FromNumpy(np.ascontiguousarray(which, np.int32)))
        instancer.CreateIdsAttr(Vt.Int64Array.FromNumpy(np.ascontiguousarray(table.id, np.int64)))
        if n:
            height_max = float(table.height_m.max())
            crown_max = float(table.crown_radius_m.max())
            lo = positions.min(axis=0) - [crown_max, crown_max, 0.0]
            hi = positions.max(axis=0) + [crown_max, crown_max, height_max]
            instancer.CreateExtentAttr(Vt.Vec3fArray.FromNumpy(np.stack([lo, hi]).astype(np.float32)))
        layer.Save()
        del stage, layer
    return path


# The messages of USD's composition errors that name a file: the asset as USD resolved it, the layer
# (and prim) that brings it in, and USD's reason after " -- ".
_SUBLAYER_ERROR = re.compile(r"sublayer @(?P<asset>[^@]*)@ of layer @(?P<layer>[^@]*)@(?: -- (?P<reason>.*?))?;", re.S)
_ARC_ERROR = re.compile(r"asset @(?P<asset>[^@]*)@ for (?P<arc>\w+) introduced by @(?P<layer>[^@]*)@<(?P<prim>[^>]*)>")
_PRIM_ERROR = re.compile(r"Unresolved (?P<arc>\w+) prim path @(?P<asset>[^@]*)@<(?P<target>[^>]*)> "
                         r"introduced by @(?P<layer>[^@]*)@<(?P<prim>[^>]*)>")
_PARSE_LINE = re.compile(r":(\d+):\d+: parse error")
_USD_INTERNALS = re.compile(r"\S*pxrInternal\S*|\S+\.(?:cpp|h)\b|@anon:[^@]*@")


def open_stage(path: str | os.PathLike):
    """Open the USD stage at ``path``, or raise InputError; every stage uasim reads is opened here.

    USD's diagnostics during the open are caught instead of printed. A missing or unreadable file, and
    any composition error (a sublayer, reference or payload that is missing, is not USD, cannot be
    parsed, or lacks the prim it names) raise InputError naming the asset path as written in the file
    and the layer that refers to it, never USD's C++ names and source locations.
    """
    from pxr import Tf, Usd, UsdUtils

    path = Path(path)
    if not path.is_file():
        raise InputError(f"scene {str(path)!r} does not exist")
    delegate = UsdUtils.CoalescingDiagnosticDelegate()  # while it lives, USD prints no diagnostics
    try:
        stage = Usd.Stage.Open(str(path))
        errors = list(stage.GetCompositionErrors()) if stage is not None else []
    except Tf.ErrorException as exc:
        line = _PARSE_LINE.search(str(exc))
        detail = f" (parse error at line {line.group(1)})" if line else ""
        raise InputError(f"cannot open scene {str(path)!r}: not a readable USD file{detail}") from None
    finally:
        delegate.TakeUncoalescedDiagnostics()
        del delegate
    if stage is None:
        raise InputError(f"cannot open scene {str(path)!r}: not a readable USD file")
    if errors:
        raise InputError(f"cannot open scene {str(path)!r}: {_composition_problem(errors[0])}")
    return stage


def _composition_problem(error) -> str:
    """One composition error (a Pcp error) in words: what is wrong with which asset, as written where."""
    text = str(error)
    if m := _SUBLAYER_ERROR.search(text):
        layer = m["layer"]
        written = _as_written(layer, m["asset"], lambda lyr: list(lyr.subLayerPaths))
        return f"sublayer {written!r} of layer {layer!r} {_asset_reason(m['asset'], m['reason'])}"
    if m := _PRIM_ERROR.search(text):
        layer, prim = m["layer"], m["prim"]
        written = _as_written(layer, m["asset"], lambda lyr: _arc_assets(lyr, prim))
        return (f"{m['arc']} {written!r} on prim {prim} in layer {layer!r} names the prim {m['target']}, "
                "which that file does not have")
    if m := _ARC_ERROR.search(text):
        layer, prim = m["layer"], m["prim"]
        written = _as_written(layer, m["asset"], lambda lyr: _arc_assets(lyr, prim))
        return f"{m['arc']} {written!r} on prim {prim} in layer {layer!r} {_asset_reason(m['asset'], None)}"
    cleaned = " ".join(_USD_INTERNALS.sub("", text).split())
    return f"composition error: {cleaned}"


def _asset_reason(resolved: str, usd_reason: str | None) -> str:
    """Why a layer could not be read, from the file itself: missing, not USD, or not parseable."""
    if not os.path.exists(resolved):
        return "does not exist"
    if not os.path.isfile(resolved):
        return "is not a file"
    if usd_reason and "file format" in usd_reason:
        return "is not a USD file (.usd, .usda, .usdc, .usdz)"
    line = _PARSE_LINE.search(usd_reason or "")
    return "is not a readable USD file" + (f" (parse error at line {line.group(1)})" if line else "")


def _arc_assets(layer, prim_path: str) -> list[str]:
    """Asset paths authored on ``prim_path`` in ``layer``: its references and payloads, as written."""
    spec = layer.GetPrimAtPath(prim_path)
    if spec is None:
        return []
    items = list(spec.referenceList.GetAddedOrExplicitItems()) + list(spec.payloadList.GetAddedOrExplicitItems())
    return [item.assetPath for item in items if item.assetPath]


def _as_written(layer_id: str, resolved: str, authored) -> str:
    """The asset path authored in layer ``layer_id`` (``authored(layer)`` lists them) that resolves to
    ``resolved``; ``resolved`` itself when the layer or the path cannot be found."""
    from pxr import Sdf

    layer = Sdf.Layer.Find(layer_id)
    if layer is None:
        return resolved
    for written in authored(layer):
        if os.path.normpath(layer.ComputeAbsolutePath(written)) == os.path.normpath(resolved):
            return written
    return resolved


def _forest_instancer(stage):
    from pxr import UsdGeom

    prim = stage.GetPrimAtPath(FOREST_PATH)
    if prim and prim.IsA(UsdGeom.PointInstancer):
        return UsdGeom.PointInstancer(prim)
    return None


def _array(attr, dtype, shape) -> np.ndarray:
    value = attr.Get() if attr else None
    if value is None or len(value) == 0:
        return np.zeros((0,) + tuple(shape[1:]), dtype)
    return np.asarray(value, dtype=dtype).reshape(shape)


def _table_from_stage(stage):
    from uasim.forestgen.forest import TreeTable

    instancer = _forest_instancer(stage)
    if instancer is None:
        return None
    protos = instancer.GetPrototypesRel().GetTargets()
    names, refs = [], []
    for p in protos:
        prim = stage.GetPrimAtPath(p)
        species_attr = prim.GetAttribute("uasim:species")
        names.append(species_attr.Get() if species_attr and species_attr.HasValue() else p.name)
        refs.append(
            [float(prim.GetAttribute(a).Get() or 0.0) for a in
             ("uasim:refHeight", "uasim:refCrownRadius", "uasim:refTrunkRadius", "uasim:refCrownBase")]
        )
    refs = np.array(refs, float).reshape(-1, 4)
    positions = _array(instancer.GetPositionsAttr(), np.float64, (-1, 3))
    n = len(positions)
    quats = _array(instancer.GetOrientationsAttr(), np.float64, (-1, 4))  # (i, j, k, real)
    scales = _array(instancer.GetScalesAttr(), np.float64, (-1, 3))
    if len(scales) != n:
        scales = np.ones((n, 3))
    idx = _array(instancer.GetProtoIndicesAttr(), np.int64, (-1,))
    ids = _array(instancer.GetIdsAttr(), np.int64, (-1,))
    if len(ids) != n:
        ids = np.arange(n, dtype=np.int64)
    yaw = (2.0 * np.arctan2(quats[:, 2], quats[:, 3])) % (2 * np.pi) if len(quats) == n else np.zeros(n)
    r = refs[idx] if n else np.zeros((0, 4))
    return TreeTable(
        id=ids,
        species=np.array(names, dtype=str)[idx] if n else np.array([], dtype=str),
        x_m=positions[:, 0],
        y_m=positions[:, 1],
        base_z_m=positions[:, 2],
        height_m=scales[:, 2] * r[:, 0],
        crown_radius_m=scales[:, 0] * r[:, 1],
        trunk_radius_m=scales[:, 0] * r[:, 2],
        crown_base_m=scales[:, 2] * r[:, 3],
        yaw_rad=yaw,
    )


def read_tree_table(path: str | os.PathLike):
    """The tree table of a forestgen USD file, read from the file alone (no generator state).

    Raises InputError when the file is missing, unreadable, or has no /World/Forest PointInstancer.
    """
    stage = open_stage(path)
    table = _table_from_stage(stage)
    if table is None:
        raise InputError(f"scene {str(path)!r} has no forest (no PointInstancer at {FOREST_PATH})")
    return table


def _mesh_triangles(mesh) -> int:
    counts = mesh.GetFaceVertexCountsAttr().Get()
    if counts is None:
        return 0
    c = np.asarray(counts, np.int64)
    return int(np.maximum(c - 2, 0).sum())


def scene_info(path: str | os.PathLike) -> dict[str, Any]:
    """Summary of a USD scene: tree count per species, triangle count, bounds, density, generator.

    Works on any USD stage; the forest entries are empty for stages without a forestgen instancer.
    Triangles count every mesh once, plus each tree's prototype (in its selected ``lod`` variant) once per instance.
    """
    from pxr import Usd, UsdGeom

    stage = open_stage(path)
    custom = dict(stage.GetRootLayer().customLayerData or {})
    instancer = _forest_instancer(stage)
    proto_root = stage.GetPrimAtPath(PROTOTYPES_PATH)
    static_tris = 0
    proto_tris: dict[str, int] = {}
    for prim in stage.Traverse():
        if not prim.IsA(UsdGeom.Mesh):
            continue
        tris = _mesh_triangles(UsdGeom.Mesh(prim))
        if proto_root and prim.GetPath().HasPrefix(proto_root.GetPath()):
            proto = prim.GetPath().GetParentPath().name
            proto_tris[proto] = proto_tris.get(proto, 0) + tris
        else:
            static_tris += tris
    table = _table_from_stage(stage)
    species = table.species_counts() if table is not None else {}
    tree_tris = 0
    if instancer is not None:
        idx = _array(instancer.GetProtoIndicesAttr(), np.int64, (-1,))
        counts = np.bincount(idx, minlength=len(instancer.GetPrototypesRel().GetTargets())) if len(idx) else []
        tree_tris = sum(proto_tris.get(p.name, 0) * int(c)
                        for p, c in zip(instancer.GetPrototypesRel().GetTargets(), counts))
    bounds = None
    world = stage.GetDefaultPrim()
    if world and world.HasAttribute("uasim:boundsXY"):
        bounds = [float(v) for v in world.GetAttribute("uasim:boundsXY").Get()]
    if bounds is None:
        box = UsdGeom.BBoxCache(Usd.TimeCode.Default(), [UsdGeom.Tokens.default_]).ComputeWorldBound(
            stage.GetPseudoRoot()
        ).ComputeAlignedRange()
        if not box.IsEmpty():
            lo, hi = box.GetMin(), box.GetMax()
            bounds = [float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])]
    area = (bounds[2] - bounds[0]) * (bounds[3] - bounds[1]) if bounds else 0.0
    trees = int(len(table)) if table is not None else 0
    generator = custom.get("uasim:generator", {})
    return {
        "path": str(path),
        "trees": trees,
        "species": species,
        "triangles": int(static_tris + tree_tris),
        "triangles_static": int(static_tris),
        "triangles_per_prototype": proto_tris,
        "bounds_m": bounds,
        "area_m2": area,
        "density_per_m2": trees / area if area > 0 else None,
        "generator": {k: (v if isinstance(v, (str, int, float, bool)) else list(v)) for k, v in dict(generator).items()},
        "seed": custom.get("uasim:seed"),
        "uasim_version": custom.get("uasim:version"),
        "up_axis": str(UsdGeom.GetStageUpAxis(stage)),
        "meters_per_unit": float(UsdGeom.GetStageMetersPerUnit(stage)),
        "file_bytes": os.path.getsize(path),
    }


def validate_stage(path: str | os.PathLike) -> list[str]:
    """Run every validator in ``pxr.UsdValidation.ValidationRegistry``; return error messages (empty = valid)."""
    from pxr import UsdValidation

    stage = open_stage(path)
    registry = UsdValidation.ValidationRegistry()
    context = UsdValidation.ValidationContext(registry.GetOrLoadAllValidators())
    return [
        f"{e.GetName()}: {e.GetMessage()}"
        for e in context.Validate(stage)
        if e.GetType() == UsdValidation.ValidationErrorType.Error
    ]
