"""Loading USD (any tool's), OBJ, PLY and GLB into a Scene: transforms, units, labels, materials."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from pxr import Gf, Sdf, Usd, UsdGeom, UsdSemantics, UsdShade, Vt

from uasim.scenes.loading import load_scene
from uasim.scenes.materials import DEFAULT_MATERIALS
from uasim.errors import InputError

MM = 1e-3


def new_stage(path, up="Z", meters_per_unit=1.0):
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z if up == "Z" else UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, meters_per_unit)
    stage.SetDefaultPrim(UsdGeom.Xform.Define(stage, "/World").GetPrim())
    return stage


def add_mesh(stage, path, points, counts, indices, **attrs):
    mesh = UsdGeom.Mesh.Define(stage, path)
    mesh.CreatePointsAttr([Gf.Vec3f(*map(float, p)) for p in points])
    mesh.CreateFaceVertexCountsAttr([int(c) for c in counts])
    mesh.CreateFaceVertexIndicesAttr([int(i) for i in indices])
    for name, value in attrs.items():
        getattr(mesh, f"Create{name}Attr")(value)
    return mesh


def add_square(stage, path, half=1.0, z=0.0):
    """A horizontal square at height z as one quad."""
    return add_mesh(stage, path, [(-half, -half, z), (half, -half, z), (half, half, z), (-half, half, z)], [4], [0, 1, 2, 3])


def down(scene, xy, z=10.0):
    xy = np.atleast_2d(np.asarray(xy, float))
    o = np.column_stack([xy, np.full(len(xy), z)])
    return scene.cast(o, np.tile([0.0, 0, -1], (len(xy), 1)))


def test_ngons_are_fan_triangulated(tmp_path):
    stage = new_stage(tmp_path / "ngon.usda")
    # a quad and a convex hexagon in the plane z = 1
    a = np.arange(6) * np.pi / 3
    hexagon = np.column_stack([5 + np.cos(a), np.sin(a), np.ones(6)])
    quad = [(0, 0, 1), (2, 0, 1), (2, 2, 1), (0, 2, 1)]
    add_mesh(stage, "/World/Shapes", np.vstack([quad, hexagon]), [4, 6], [0, 1, 2, 3, *range(4, 10)])
    stage.Save()
    scene = load_scene(tmp_path / "ngon.usda")
    assert scene.triangle_count() == 2 + 4
    hits = down(scene, [[1, 1], [1.9, 0.1], [5, 0], [5.4, 0.7], [3.5, 0]])
    assert hits.hit.tolist() == [True, True, True, True, False]
    np.testing.assert_allclose(hits.t_m[:4], 9.0, atol=MM)


def test_left_handed_orientation_and_double_sided(tmp_path):
    stage = new_stage(tmp_path / "lh.usda")
    add_mesh(stage, "/World/Card", [(0, 0, 0), (1, 0, 0), (0, 1, 0)], [3], [0, 1, 2],
             Orientation=UsdGeom.Tokens.leftHanded, DoubleSided=True)
    stage.Save()
    scene = load_scene(tmp_path / "lh.usda")
    assert scene.materials[0].double_sided
    # winding flipped to right-handed: the stored triangle's normal points down (-z)
    from uasim.scenes.raycast import PackedMeshes  # noqa: F401  (the scene keeps winding in its arrays)

    tri = scene._static.vertices32[scene._static.faces32[0]].astype(float)
    assert np.cross(tri[1] - tri[0], tri[2] - tri[0])[2] < 0
    hit = down(scene, [[0.2, 0.2]])
    assert hit.hit[0] and hit.normal_w[0, 2] == pytest.approx(1.0)  # facing the ray anyway


def test_time_sampled_xform_hierarchy(tmp_path):
    stage = new_stage(tmp_path / "anim.usda")
    parent = UsdGeom.Xform.Define(stage, "/World/Parent")
    parent.AddRotateZOp().Set(90.0)  # x -> y
    parent.AddScaleOp().Set(Gf.Vec3f(2.0, 2.0, 2.0))
    child = UsdGeom.Xform.Define(stage, "/World/Parent/Child")
    op = child.AddTranslateOp()
    op.Set(Gf.Vec3d(1, 0, 0), 0.0)
    op.Set(Gf.Vec3d(3, 0, 0), 10.0)
    add_square(stage, "/World/Parent/Child/Pad", half=0.25, z=0.5)
    stage.SetStartTimeCode(0)
    stage.SetEndTimeCode(10)
    stage.Save()
    # world = Rz(90) S(2) T(child): the pad centre (t_x, 0, 0.5) lands at (0, 2 t_x, 1)
    at0 = load_scene(tmp_path / "anim.usda")
    at10 = load_scene(tmp_path / "anim.usda", time_code=10)
    at5 = load_scene(tmp_path / "anim.usda", time_code=5.0)
    np.testing.assert_allclose(at0.bounds_m, (-0.5, 1.5, 1.0, 0.5, 2.5, 1.0), atol=1e-9)
    np.testing.assert_allclose(at10.bounds_m, (-0.5, 5.5, 1.0, 0.5, 6.5, 1.0), atol=1e-9)
    np.testing.assert_allclose(at5.bounds_m, (-0.5, 3.5, 1.0, 0.5, 4.5, 1.0), atol=1e-9)  # linear in time
    assert down(at0, [[0, 2]]).hit[0] and not down(at10, [[0, 2]]).hit[0]
    assert down(at10, [[0, 6]]).t_m[0] == pytest.approx(9.0, abs=MM)


def test_references_and_instanceable_prims(tmp_path):
    asset = new_stage(tmp_path / "asset.usda")
    add_square(asset, "/World/Top", half=0.5, z=1.0)
    asset.Save()
    stage = new_stage(tmp_path / "main.usda")
    for name, x in (("A", 0.0), ("B", 5.0)):
        prim = stage.DefinePrim(f"/World/{name}", "Xform")
        prim.GetReferences().AddReference(str(tmp_path / "asset.usda"))
        prim.SetInstanceable(True)
        UsdGeom.XformCommonAPI(prim).SetTranslate(Gf.Vec3d(x, 0, 0))
    stage.Save()
    assert Usd.Stage.Open(str(tmp_path / "main.usda")).GetPrimAtPath("/World/A").IsInstance()
    scene = load_scene(tmp_path / "main.usda")
    hits = down(scene, [[0, 0], [5, 0], [2.5, 0]])
    assert hits.hit.tolist() == [True, True, False]
    assert hits.instance_id[0] != hits.instance_id[1]
    assert {scene.instance_names[int(i)] for i in hits.instance_id[:2]} == {"/World/A/Top", "/World/B/Top"}  # the asset's default prim is referenced


def test_invisible_guide_and_proxy_prims_are_skipped(tmp_path):
    stage = new_stage(tmp_path / "vis.usda")
    add_square(stage, "/World/Shown", half=0.5).GetPrim()
    hidden = add_square(stage, "/World/Hidden", half=0.5, z=1.0)
    UsdGeom.XformCommonAPI(hidden.GetPrim()).SetTranslate(Gf.Vec3d(3, 0, 0))
    hidden.CreateVisibilityAttr(UsdGeom.Tokens.invisible)
    group = UsdGeom.Xform.Define(stage, "/World/HiddenGroup")
    group.CreateVisibilityAttr(UsdGeom.Tokens.invisible)
    inner = add_square(stage, "/World/HiddenGroup/Inner", half=0.5)
    UsdGeom.XformCommonAPI(inner.GetPrim()).SetTranslate(Gf.Vec3d(6, 0, 0))
    guide = add_square(stage, "/World/Guide", half=0.5)
    UsdGeom.XformCommonAPI(guide.GetPrim()).SetTranslate(Gf.Vec3d(9, 0, 0))
    guide.CreatePurposeAttr(UsdGeom.Tokens.guide)
    proxy = add_square(stage, "/World/Proxy", half=0.5)
    UsdGeom.XformCommonAPI(proxy.GetPrim()).SetTranslate(Gf.Vec3d(12, 0, 0))
    proxy.CreatePurposeAttr(UsdGeom.Tokens.proxy)
    render = add_square(stage, "/World/Render", half=0.5)
    UsdGeom.XformCommonAPI(render.GetPrim()).SetTranslate(Gf.Vec3d(15, 0, 0))
    render.CreatePurposeAttr(UsdGeom.Tokens.render)
    stage.Save()
    scene = load_scene(tmp_path / "vis.usda")
    hits = down(scene, [[0, 0], [3, 0], [6, 0], [9, 0], [12, 0], [15, 0]])
    assert hits.hit.tolist() == [True, False, False, False, False, True]
    assert scene.triangle_count() == 4


def _box_points(center, half):
    c, h = np.asarray(center, float), np.asarray(half, float)
    tm = trimesh.creation.box(extents=2 * h)
    return np.asarray(tm.vertices) + c, np.asarray(tm.faces)


def test_y_up_centimetre_stage_matches_metre_z_up_twin(tmp_path):
    verts_z, faces = _box_points([2.0, -3.0, 1.5], [0.5, 1.0, 1.5])
    ground_z = np.array([[-10, -10, 0], [10, -10, 0], [10, 10, 0], [-10, 10, 0]], float)
    twin_z = new_stage(tmp_path / "z_m.usda")
    add_mesh(twin_z, "/World/Box", verts_z, [3] * len(faces), faces.ravel())
    add_mesh(twin_z, "/World/Ground", ground_z, [4], [0, 1, 2, 3])
    twin_z.Save()
    # (x, y, z)_zup = (x, -z, y)_yup, so the Y-up coordinates are (x, z, -y); in centimetres x100
    to_y_cm = lambda v: np.column_stack([v[:, 0], v[:, 2], -v[:, 1]]) * 100.0  # noqa: E731
    twin_y = new_stage(tmp_path / "y_cm.usda", up="Y", meters_per_unit=0.01)
    add_mesh(twin_y, "/World/Box", to_y_cm(verts_z), [3] * len(faces), faces.ravel())
    add_mesh(twin_y, "/World/Ground", to_y_cm(ground_z), [4], [0, 1, 2, 3])
    twin_y.Save()
    a, b = load_scene(tmp_path / "z_m.usda"), load_scene(tmp_path / "y_cm.usda")
    np.testing.assert_allclose(a.bounds_m, b.bounds_m, atol=1e-6)
    np.testing.assert_allclose(a.bounds_m, (-10, -10, 0, 10, 10, 3.0), atol=1e-6)
    rng = np.random.default_rng(9)
    o = np.column_stack([rng.uniform(-6, 6, (300, 2)), rng.uniform(0.5, 8, 300)])
    d = rng.normal(size=(300, 3))
    d[:, 2] = -np.abs(d[:, 2])  # downward: every ray meets the ground or the box
    ha, hb = a.cast(o, d), b.cast(o, d)
    assert (ha.hit == hb.hit).all() and ha.hit.sum() > 100
    np.testing.assert_allclose(ha.point_w[ha.hit], hb.point_w[hb.hit], atol=MM)


def test_semantic_labels_from_ancestors_else_prim_name(tmp_path):
    stage = new_stage(tmp_path / "sem.usda")
    building = UsdGeom.Xform.Define(stage, "/World/House")
    UsdSemantics.LabelsAPI.Apply(building.GetPrim(), "class").CreateLabelsAttr(["building"])
    UsdSemantics.LabelsAPI.Apply(building.GetPrim(), "color").CreateLabelsAttr(["red"])  # not the class taxonomy
    wall = add_square(stage, "/World/House/Walls/Wall", half=0.5)
    car = add_square(stage, "/World/Car_001", half=0.5)
    UsdGeom.XformCommonAPI(car.GetPrim()).SetTranslate(Gf.Vec3d(3, 0, 0))
    own = add_square(stage, "/World/House/Door", half=0.5)
    UsdSemantics.LabelsAPI.Apply(own.GetPrim(), "class").CreateLabelsAttr(["door"])
    UsdGeom.XformCommonAPI(own.GetPrim()).SetTranslate(Gf.Vec3d(6, 0, 0))
    stage.Save()
    assert wall
    scene = load_scene(tmp_path / "sem.usda")
    hits = down(scene, [[0, 0], [3, 0], [6, 0]])
    assert [scene.class_names[c] for c in hits.class_id] == ["building", "car", "door"]
    # no material bound: the class default (a building is concrete-like)
    assert scene.materials[hits.material_id[0]].reflectance == DEFAULT_MATERIALS["building"].reflectance


def _preview_material(stage, path, color, reflectance=None, texture_fallback=None,
                      reflectance_attr="uasim:lidarReflectance"):
    mat = UsdShade.Material.Define(stage, path)
    shader = UsdShade.Shader.Define(stage, f"{path}/Surface")
    shader.CreateIdAttr("UsdPreviewSurface")
    diffuse = shader.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f)
    if texture_fallback is None:
        diffuse.Set(Gf.Vec3f(*color))
    else:
        tex = UsdShade.Shader.Define(stage, f"{path}/Texture")
        tex.CreateIdAttr("UsdUVTexture")
        tex.CreateInput("fallback", Sdf.ValueTypeNames.Float4).Set(Gf.Vec4f(*texture_fallback))
        diffuse.ConnectToSource(tex.ConnectableAPI(), "rgb")
    mat.CreateSurfaceOutput().ConnectToSource(shader.ConnectableAPI(), "surface")
    if reflectance is not None:
        mat.GetPrim().CreateAttribute(reflectance_attr, Sdf.ValueTypeNames.Float, custom=True).Set(reflectance)
    return mat


@pytest.mark.parametrize("attr", ["userProperties:lidarReflectance", "userProperties:helios_reflectance"])
def test_reflectance_from_blender_custom_properties(tmp_path, attr):
    """Blender's USD exporter writes a material's custom properties as userProperties:<name>."""
    stage = new_stage(tmp_path / "blender.usda")
    mat = _preview_material(stage, "/World/Looks/Bark", (0.3, 0.2, 0.1), reflectance=0.41, reflectance_attr=attr)
    UsdShade.MaterialBindingAPI.Apply(add_square(stage, "/World/Trunk", half=0.5).GetPrim()).Bind(mat)
    stage.Save()
    hits = down(load_scene(tmp_path / "blender.usda"), [[0, 0]])
    np.testing.assert_allclose(hits.reflectance, [0.41], atol=1e-6)


def test_materials_from_preview_surface_and_subsets(tmp_path):
    stage = new_stage(tmp_path / "mat.usda")
    red = _preview_material(stage, "/World/Looks/Red", (0.8, 0.1, 0.1), reflectance=0.66)
    green = _preview_material(stage, "/World/Looks/Green", (0.1, 0.7, 0.2))  # no LIDAR reflectance
    tex = _preview_material(stage, "/World/Looks/Tex", None, texture_fallback=(0.3, 0.2, 0.1, 1.0))
    a = add_square(stage, "/World/Trunk", half=0.5)
    UsdShade.MaterialBindingAPI.Apply(a.GetPrim()).Bind(red)
    b = add_square(stage, "/World/Foliage", half=0.5)
    UsdGeom.XformCommonAPI(b.GetPrim()).SetTranslate(Gf.Vec3d(3, 0, 0))
    UsdShade.MaterialBindingAPI.Apply(b.GetPrim()).Bind(green)
    # two quads, the second bound through a GeomSubset
    c = add_mesh(stage, "/World/Split", [(5, 0, 0), (6, 0, 0), (6, 1, 0), (5, 1, 0), (7, 0, 0), (7, 1, 0)],
                 [4, 4], [0, 1, 2, 3, 1, 4, 5, 2])
    api = UsdShade.MaterialBindingAPI.Apply(c.GetPrim())
    api.Bind(red)
    subset = api.CreateMaterialBindSubset("second", Vt.IntArray([1]))
    UsdShade.MaterialBindingAPI.Apply(subset.GetPrim()).Bind(tex)
    stage.Save()
    scene = load_scene(tmp_path / "mat.usda")
    hits = down(scene, [[0, 0], [3, 0], [5.5, 0.5], [6.5, 0.5]])
    mats = [scene.materials[m] for m in hits.material_id]
    assert [m.name for m in mats] == ["Red", "Green", "Red", "Tex"]
    np.testing.assert_allclose(mats[0].albedo, (0.8, 0.1, 0.1), atol=1e-6)
    # without uasim:lidarReflectance a material takes its prim's class default ("foliage"; "split"
    # is no known class, so the fallback)
    expected = [0.66, DEFAULT_MATERIALS["foliage"].reflectance, 0.66, DEFAULT_MATERIALS["default"].reflectance]
    np.testing.assert_allclose(hits.reflectance, expected, atol=1e-6)
    np.testing.assert_allclose(mats[3].albedo, (0.3, 0.2, 0.1), atol=1e-6)
    np.testing.assert_allclose(hits.albedo[1], (0.1, 0.7, 0.2), atol=1e-6)


def test_uv_primvars_vertex_and_face_varying(tmp_path):
    stage = new_stage(tmp_path / "uv.usda")
    v = add_square(stage, "/World/VertexUV", half=1.0)
    UsdGeom.PrimvarsAPI(v).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.vertex).Set(
        Vt.Vec2fArray([(0, 0), (1, 0), (1, 1), (0, 1)]))
    f = add_square(stage, "/World/FaceUV", half=1.0)
    UsdGeom.XformCommonAPI(f.GetPrim()).SetTranslate(Gf.Vec3d(5, 0, 0))
    pv = UsdGeom.PrimvarsAPI(f).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.faceVarying)
    pv.Set(Vt.Vec2fArray([(0, 0), (0.5, 0), (0.5, 0.5), (0, 0.5)]))
    stage.Save()
    scene = load_scene(tmp_path / "uv.usda")
    hits = down(scene, [[0.5, -0.5], [5.5, -0.5]])
    np.testing.assert_allclose(hits.uv, [[0.75, 0.25], [0.375, 0.125]], atol=1e-5)


def test_implicit_prims_are_tessellated(tmp_path):
    stage = new_stage(tmp_path / "implicit.usda")
    sphere = UsdGeom.Sphere.Define(stage, "/World/Ball")
    sphere.CreateRadiusAttr(2.0)
    cube = UsdGeom.Cube.Define(stage, "/World/Crate")
    cube.CreateSizeAttr(1.0)
    UsdGeom.XformCommonAPI(cube.GetPrim()).SetTranslate(Gf.Vec3d(10, 0, 0))
    cyl = UsdGeom.Cylinder.Define(stage, "/World/Pipe")
    cyl.CreateRadiusAttr(0.5)
    cyl.CreateHeightAttr(4.0)
    cyl.CreateAxisAttr(UsdGeom.Tokens.x)
    UsdGeom.XformCommonAPI(cyl.GetPrim()).SetTranslate(Gf.Vec3d(0, 10, 0))
    stage.Save()
    scene = load_scene(tmp_path / "implicit.usda")
    hits = scene.cast([[0, 0, 10.0], [10, 0, 10.0], [1.5, 10, 10.0], [2.5, 10, 10.0]], [[0, 0, -1.0]] * 4)
    # sphere top at 2, cube top at 0.5, pipe (axis x, |x| <= 2) top at 0.5
    np.testing.assert_allclose(hits.t_m[:3], [8.0, 9.5, 9.5], atol=2e-3)
    assert not hits.hit[3]
    assert [scene.class_names[c] for c in hits.class_id[:3]] == ["ball", "crate", "pipe"]


def test_point_instancer_matches_pxr_instance_transforms(tmp_path):
    """A generic instancer (turned, scaled, prototype with its own transform) against pxr's own math."""
    stage = new_stage(tmp_path / "inst.usda")
    inst = UsdGeom.PointInstancer.Define(stage, "/World/Scatter")
    UsdGeom.XformCommonAPI(inst.GetPrim()).SetTranslate(Gf.Vec3d(1, 2, 3))
    proto = UsdGeom.Xform.Define(stage, "/World/Scatter/Protos/Rock")
    UsdGeom.XformCommonAPI(proto.GetPrim()).SetTranslate(Gf.Vec3d(0, 0, 0.5))
    tri = [(0, 0, 0), (1, 0, 0), (0, 1, 0.2)]
    add_mesh(stage, "/World/Scatter/Protos/Rock/Shape", tri, [3], [0, 1, 2])
    inst.CreatePrototypesRel().SetTargets([proto.GetPath()])
    rng = np.random.default_rng(10)
    n = 5
    # unit quaternions (i, j, k, real) exact in half precision (pxr and we differ only in how a
    # slightly non-unit half quaternion is normalised)
    q = np.array([[0.5, 0.5, 0.5, 0.5], [0, 0, 0, 1], [0, 1, 0, 0], [0.5, -0.5, 0.5, 0.5], [0.5, 0.5, -0.5, 0.5]])
    inst.CreatePositionsAttr(Vt.Vec3fArray.FromNumpy(rng.uniform(-5, 5, (n, 3)).astype(np.float32)))
    inst.CreateOrientationsAttr(Vt.QuathArray.FromNumpy(q.astype(np.float16)))
    inst.CreateScalesAttr(Vt.Vec3fArray.FromNumpy(rng.uniform(0.5, 2, (n, 3)).astype(np.float32)))
    inst.CreateProtoIndicesAttr(Vt.IntArray([0] * n))
    inst.CreateIdsAttr(Vt.Int64Array([10, 11, 12, 13, 14]))
    inst.CreateInvisibleIdsAttr(Vt.Int64Array([12]))
    stage.Save()
    scene = load_scene(tmp_path / "inst.usda")
    layer = scene._layers[0].layer
    assert layer.ids.tolist() == [10, 11, 13, 14]
    got = layer.build(np.arange(4), "full").vertices.reshape(4, 3, 3)
    xforms = inst.ComputeInstanceTransformsAtTime(Usd.TimeCode.Default(), Usd.TimeCode.Default())
    world = np.array(inst.ComputeLocalToWorldTransform(Usd.TimeCode.Default()))
    assert len(xforms) == 4  # pxr applies the invisibleIds mask too
    expected = []
    for k in range(4):
        m = np.array(xforms[k]) @ world  # row vectors: p' = p M
        expected.append(np.column_stack([np.asarray(tri, float), np.ones(3)]) @ m)
    np.testing.assert_allclose(got, np.array(expected)[:, :, :3], atol=1e-5)
    assert scene.tree_table is None


def test_forest_stage_gives_tree_table_and_ids(tmp_path):
    from tests.scenes.test_tiles import write_forest

    xy = np.array([[0.0, 0.0], [4.0, 1.0], [-3.0, 2.0]])
    path = write_forest(tmp_path / "forest.usda", xy, [100, 205, 333])
    scene = load_scene(path)
    assert list(scene.tree_table.id) == [100, 205, 333]
    np.testing.assert_allclose(scene.tree_table.trunk_radius_m, 0.3, atol=1e-6)
    o = np.column_stack([xy + [0, -2.0], np.ones(3)])
    hits = scene.cast(o, [[0, 1.0, 0]] * 3, range_max_m=2.5)
    assert hits.instance_id.tolist() == [100, 205, 333]
    assert scene.instance_names[205] == "tree 205"


@pytest.mark.parametrize("suffix", [".obj", ".ply", ".glb"])
def test_trimesh_formats(tmp_path, suffix):
    box = trimesh.creation.box(extents=[2, 2, 2])
    box.apply_translation([0, 5, 0])  # along +y in the file's own axes
    sc = trimesh.Scene()
    sc.add_geometry(box, node_name="crate", geom_name="crate")
    path = tmp_path / f"box{suffix}"
    sc.export(str(path))
    scene = load_scene(path)
    lo, hi = np.array(scene.bounds_m[:3]), np.array(scene.bounds_m[3:])
    if suffix == ".glb":  # glTF is Y-up: its +y is our +z
        np.testing.assert_allclose((lo + hi) / 2, [0, 0, 5], atol=1e-6)
    else:
        np.testing.assert_allclose((lo + hi) / 2, [0, 5, 0], atol=1e-6)
    assert scene.triangle_count() == 12
    centre = (lo + hi) / 2
    hit = scene.cast(centre + [0, 0, 10], [[0, 0, -1.0]])
    assert hit.t_m[0] == pytest.approx(9.0, abs=MM)
    if suffix != ".ply":  # PLY has no node names
        assert scene.class_names == ["crate"]


def test_load_is_deterministic(tmp_path):
    stage = new_stage(tmp_path / "det.usda")
    verts, faces = _box_points([0, 0, 1], [1, 1, 1])
    add_mesh(stage, "/World/Box", verts, [3] * len(faces), faces.ravel())
    add_square(stage, "/World/Ground", half=20)
    stage.Save()
    rng = np.random.default_rng(13)
    o, d = rng.uniform(-5, 5, (500, 3)), rng.normal(size=(500, 3))
    a = load_scene(tmp_path / "det.usda").cast(o, d)
    b = load_scene(tmp_path / "det.usda").cast(o, d)
    for name in ("t_m", "instance_id", "class_id", "material_id", "normal_w", "point_w"):
        assert getattr(a, name).tobytes() == getattr(b, name).tobytes()


def test_bad_files_are_named(tmp_path):
    with pytest.raises(InputError, match=r"scene '.*missing.usda' does not exist"):
        load_scene(tmp_path / "missing.usda")
    bad = tmp_path / "corrupt.usda"
    bad.write_text("#usda 1.0\n( this is not usd {{{\n")
    with pytest.raises(InputError, match=r"cannot open scene '.*corrupt.usda': "):
        load_scene(bad)
    binary = tmp_path / "garbage.usdc"
    binary.write_bytes(b"\x00\x01garbage" * 10)
    with pytest.raises(InputError, match=r"cannot open scene '.*garbage.usdc'"):
        load_scene(binary)
    empty = new_stage(tmp_path / "empty.usda")
    UsdGeom.Xform.Define(empty, "/World/Nothing")
    empty.Save()
    with pytest.raises(InputError, match=r"scene '.*empty.usda' has no geometry"):
        load_scene(tmp_path / "empty.usda")
    hidden = new_stage(tmp_path / "hidden.usda")
    add_square(hidden, "/World/Gone").CreateVisibilityAttr(UsdGeom.Tokens.invisible)
    hidden.Save()
    with pytest.raises(InputError, match=r"scene '.*hidden.usda' has no geometry"):
        load_scene(tmp_path / "hidden.usda")
    with pytest.raises(InputError, match=r"unknown format '.txt'; allowed: .usd, .usda"):
        load_scene(tmp_path / "scene.txt")
    badobj = tmp_path / "bad.glb"
    badobj.write_bytes(b"not a gltf at all")
    with pytest.raises(InputError, match=r"cannot open scene '.*bad.glb'"):
        load_scene(badobj)
    refl = new_stage(tmp_path / "refl.usda")
    m = _preview_material(refl, "/World/Looks/Bad", (0.5, 0.5, 0.5), reflectance=1.5)
    UsdShade.MaterialBindingAPI.Apply(add_square(refl, "/World/Sq").GetPrim()).Bind(m)
    refl.Save()
    with pytest.raises(InputError, match=r"material '/World/Looks/Bad': uasim:lidarReflectance must be a number in \[0, 1\], got 1.5"):
        load_scene(tmp_path / "refl.usda")
    broken = new_stage(tmp_path / "broken.usda")
    add_mesh(broken, "/World/M", [(0, 0, 0), (1, 0, 0), (0, 1, 0)], [3], [0, 1, 7])
    broken.Save()
    with pytest.raises(InputError, match=r"mesh '/World/M': faceVertexIndices must be in 0\.\.2"):
        load_scene(tmp_path / "broken.usda")
    with pytest.raises(InputError, match=r"time_code must be a number, got 'soon'"):
        load_scene(tmp_path / "refl.usda", time_code="soon")


def test_usdz_package(tmp_path):
    from pxr import UsdUtils

    stage = new_stage(tmp_path / "pkg.usdc")
    add_square(stage, "/World/Pad", half=1.0, z=0.5)
    stage.Save()
    assert UsdUtils.CreateNewUsdzPackage(str(tmp_path / "pkg.usdc"), str(tmp_path / "pkg.usdz"))
    scene = load_scene(tmp_path / "pkg.usdz")
    assert down(scene, [[0, 0]]).t_m[0] == pytest.approx(9.5, abs=MM)


@pytest.mark.parametrize(
    "text, message",
    [
        ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 99\n", r"not a valid OBJ file \(a face refers to a vertex that the file does not have\)$"),
        ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf -5 1 2\n", r"not a valid OBJ file \(a face refers to a vertex that the file does not have\)$"),
        ("v 0 0\nv 1 0 0\nf 1 2 3\n", r"not a valid OBJ file \("),
    ],
)
def test_malformed_mesh_files_are_named(tmp_path, text, message):
    from uasim.scenes.files import read_mesh_file, scene_info

    path = tmp_path / "bad.obj"
    path.write_text(text)
    for read in (read_mesh_file, scene_info, load_scene):
        with pytest.raises(InputError, match=r"^cannot open scene '.*bad\.obj': " + message):
            read(path)


def test_scene_info_of_mesh_files(tmp_path):
    from uasim.scenes.files import scene_info

    scene = trimesh.Scene()
    scene.add_geometry(trimesh.creation.box(extents=(2.0, 4.0, 6.0)), node_name="Shed_001")
    ball = trimesh.creation.icosphere(subdivisions=1)
    ball.apply_translation((10.0, 0.0, 0.0))
    scene.add_geometry(ball, node_name="rock")
    scene.export(tmp_path / "yard.glb")
    info = scene_info(tmp_path / "yard.glb")
    assert info["triangles"] == 12 + 80 and info["trees"] == 0 and info["classes"] == {"shed": 12, "rock": 80}
    assert info["bounds_m"] == pytest.approx([-1.0, -3.0, 11.0, 3.0])  # glTF is Y up: y_enu = -z_gltf
    assert info["up_axis"] == "Z" and info["density_per_m2"] is None
    loaded = load_scene(tmp_path / "yard.glb")
    assert sorted(loaded.class_names) == ["rock", "shed"]
    with pytest.raises(InputError, match=r"scene '.*yard\.txt' has an unknown format '\.txt'"):
        scene_info(tmp_path / "yard.txt")


def test_a_stage_with_a_missing_reference_is_not_loaded_in_part(tmp_path):
    from pxr import UsdUtils

    quiet = UsdUtils.CoalescingDiagnosticDelegate()  # noqa: F841 - USD warns as the broken arc is made
    stage = new_stage(tmp_path / "partial.usda")
    add_square(stage, "/World/Sq")
    stage.DefinePrim("/World/Ref").GetReferences().AddReference("./missing.usda")
    stage.Save()
    del quiet
    with pytest.raises(InputError, match=r"reference './missing\.usda' on prim /World/Ref in layer .* does not exist$"):
        load_scene(tmp_path / "partial.usda")
