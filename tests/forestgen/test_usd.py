"""Forest generation and the USD contract: round trip, determinism, metadata, validators."""

import itertools
import re

import numpy as np
import pytest
from pxr import Usd, UsdGeom, UsdSemantics, UsdShade

from uasim.forestgen.forest import ForestConfig, generate_forest
from uasim.forestgen.trees import PROTOTYPES_PER_SPECIES
from uasim.forestgen.usd import read_tree_table, scene_info, validate_stage, write_usd
from uasim.errors import InputError

SMALL = dict(size_m=(200.0, 150.0), density_per_m2=0.004)


@pytest.fixture(scope="module")
def mixed_forest():
    return generate_forest(ForestConfig(**SMALL, species=("palm", "conifer", "broadleaf"), seed=3,
                                        terrain_relief_m=5.0, terrain_resolution_m=10.0))


@pytest.mark.parametrize("suffix", [".usda", ".usdc", ".usd"])
def test_tree_table_round_trips_through_the_file(tmp_path, mixed_forest, suffix):
    path = write_usd(mixed_forest, tmp_path / f"f{suffix}")
    got, want = read_tree_table(path), mixed_forest.table
    assert len(got) == len(want) > 50
    np.testing.assert_array_equal(got.id, want.id)
    np.testing.assert_array_equal(got.species, want.species)
    for col in ("x_m", "y_m", "base_z_m", "height_m", "crown_radius_m", "trunk_radius_m", "crown_base_m"):
        np.testing.assert_allclose(getattr(got, col), getattr(want, col), rtol=1e-6, atol=1e-4, err_msg=col)
    # Orientations are stored as half-precision quaternions: yaw survives to about 1e-3 rad.
    dyaw = np.angle(np.exp(1j * (got.yaw_rad - want.yaw_rad)))
    assert np.max(np.abs(dyaw)) < 3e-3


def test_trees_sit_on_the_terrain(mixed_forest):
    t = mixed_forest.table
    np.testing.assert_allclose(t.base_z_m, mixed_forest.terrain.height_at(np.column_stack([t.x_m, t.y_m])))
    assert np.ptp(t.base_z_m) > 0.5


@pytest.mark.parametrize("suffix", [".usda", ".usdc"])
def test_same_seed_same_bytes_other_seed_other_forest(tmp_path, suffix):
    paths = []
    for i, seed in enumerate((7, 7, 8)):
        forest = generate_forest(ForestConfig(**SMALL, seed=seed))
        (tmp_path / str(i)).mkdir()
        paths.append(write_usd(forest, tmp_path / str(i) / f"forest{suffix}"))
    a, b, c = (p.read_bytes() for p in paths)
    assert a == b
    assert a != c
    # The texture maps beside the file too, byte for byte.
    maps = [sorted((p.parent / "forest_textures").iterdir()) for p in paths[:2]]
    assert [m.name for m in maps[0]] == [m.name for m in maps[1]] and len(maps[0]) >= 7
    assert all(x.read_bytes() == y.read_bytes() for x, y in zip(*maps))
    assert not np.array_equal(read_tree_table(paths[0]).x_m, read_tree_table(paths[2]).x_m)


def test_stage_layout_metadata_and_semantics(tmp_path, mixed_forest):
    path = write_usd(mixed_forest, tmp_path / "f.usda")
    stage = Usd.Stage.Open(str(path))
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z
    assert UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    assert stage.GetDefaultPrim().GetPath() == "/World"
    data = stage.GetRootLayer().customLayerData
    assert data["uasim:seed"] == 3
    assert data["uasim:generator"]["density_per_m2"] == 0.004
    assert data["uasim:generator"]["species"] == ["palm", "conifer", "broadleaf"]
    assert "uasim:version" in data
    # One PointInstancer, no per-tree prims: the prim count does not depend on the tree count.
    instancers = [p for p in stage.Traverse() if p.IsA(UsdGeom.PointInstancer)]
    assert len(instancers) == 1
    n_prims = len(list(stage.Traverse()))
    assert n_prims < 120 < len(mixed_forest.table)
    inst = UsdGeom.PointInstancer(instancers[0])
    assert len(inst.GetPositionsAttr().Get()) == len(mixed_forest.table)
    assert len(inst.GetPrototypesRel().GetTargets()) == 3 * PROTOTYPES_PER_SPECIES
    # Every prototype of a species is used, chosen per tree id.
    assert len(set(inst.GetProtoIndicesAttr().Get())) == 3 * PROTOTYPES_PER_SPECIES
    # Semantics on terrain and prototypes.
    terrain = stage.GetPrimAtPath("/World/Terrain")
    assert list(UsdSemantics.LabelsAPI(terrain, "class").GetLabelsAttr().Get()) == ["ground"]
    for name, k in itertools.product(("palm", "conifer", "broadleaf"), range(PROTOTYPES_PER_SPECIES)):
        proto = stage.GetPrimAtPath(f"/World/Forest/Prototypes/{name}_{k}")
        assert proto.GetAttribute("uasim:species").Get() == name
        assert list(UsdSemantics.LabelsAPI(proto, "class").GetLabelsAttr().Get()) == ["tree"]
        assert list(UsdSemantics.LabelsAPI(proto, "species").GetLabelsAttr().Get()) == [name]
        vset = proto.GetVariantSets().GetVariantSet("lod")
        assert sorted(vset.GetVariantNames()) == ["clusters", "full", "leaves", "low"]
        assert vset.GetVariantSelection() == "leaves"
        parts = (("Trunk", "Bark"), ("Leaves", "Foliage")) + ((("Branches", "Bark"),) if name != "palm" else ())
        for part, look in parts:
            mesh = stage.GetPrimAtPath(f"/World/Forest/Prototypes/{name}_{k}/{part}")
            mat, _ = UsdShade.MaterialBindingAPI(mesh).ComputeBoundMaterial()
            assert mat.GetPath() == f"/World/Looks/{look}_{name}"
            shader = UsdShade.Shader(stage.GetPrimAtPath(f"{mat.GetPath()}/PreviewSurface"))
            assert shader.GetIdAttr().Get() == "UsdPreviewSurface"
            assert 0 < mat.GetPrim().GetAttribute("uasim:lidarReflectance").Get() < 1
    assert stage.GetPrimAtPath("/World/Sun").GetTypeName() == "DistantLight"
    assert stage.GetPrimAtPath("/World/Sky").GetTypeName() == "DomeLight"


def test_each_coarser_variant_has_fewer_triangles(tmp_path, mixed_forest):
    path = write_usd(mixed_forest, tmp_path / "f.usdc")
    stage = Usd.Stage.Open(str(path))
    for name in ("conifer", "broadleaf"):
        proto = stage.GetPrimAtPath(f"/World/Forest/Prototypes/{name}_0")
        counts = {}
        for detail in ("leaves", "clusters", "full", "low"):
            proto.GetVariantSets().GetVariantSet("lod").SetVariantSelection(detail)
            counts[detail] = sum(len(UsdGeom.Mesh(p).GetFaceVertexCountsAttr().Get()) for p in proto.GetChildren())
        assert counts["leaves"] > 2 * counts["clusters"] > 2 * counts["full"] > 6 * counts["low"], counts


@pytest.mark.parametrize("suffix", [".usda", ".usdc", ".usd"])
def test_every_validator_passes(tmp_path, mixed_forest, suffix):
    assert validate_stage(write_usd(mixed_forest, tmp_path / f"f{suffix}")) == []


def test_scene_info_counts(tmp_path, mixed_forest):
    path = write_usd(mixed_forest, tmp_path / "f.usdc")
    info = scene_info(path)
    assert info["trees"] == len(mixed_forest.table)
    assert info["species"] == mixed_forest.table.species_counts()
    assert info["bounds_m"] == [-100.0, -75.0, 100.0, 75.0]
    assert info["density_per_m2"] == pytest.approx(len(mixed_forest.table) / (200 * 150))
    assert info["triangles"] > info["triangles_static"] > 0
    assert info["generator"]["process"] == "cells"


def test_empty_forest_is_a_valid_scene(tmp_path):
    forest = generate_forest(ForestConfig(size_m=(10.0, 10.0), density_per_m2=1e-5, seed=0))
    path = write_usd(forest, tmp_path / "empty.usda")
    assert len(read_tree_table(path)) == len(forest.table)
    assert validate_stage(path) == []


def test_clearing_radius_keeps_the_launch_site_free():
    t = generate_forest(ForestConfig(size_m=(100.0, 100.0), density_per_m2=0.05, clearing_radius_m=20.0)).table
    assert len(t) > 100
    assert np.hypot(t.x_m, t.y_m).min() >= 20.0


def test_changing_species_does_not_move_trees():
    a = generate_forest(ForestConfig(**SMALL, species=("conifer",), seed=2)).table
    b = generate_forest(ForestConfig(**SMALL, species=("palm", "broadleaf"), seed=2)).table
    np.testing.assert_array_equal(a.x_m, b.x_m)
    assert set(np.unique(b.species)) == {"palm", "broadleaf"}


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(density_per_m2=0.0), "density_per_m2 must satisfy 1e-05 <= density_per_m2 <= 1.0, got 0.0"),
        (dict(density_per_m2=5), "density_per_m2 must satisfy 1e-05 <= density_per_m2 <= 1.0, got 5"),
        (dict(density_per_m2=1e-9), "density_per_m2 must satisfy 1e-05 <= density_per_m2 <= 1.0, got 1e-09"),
        (dict(density_per_m2=float("nan")), "density_per_m2 must be finite"),
        (dict(size_m=(-1.0, 10.0)), "size_m width must be > 0"),
        (dict(process="strauss"), "unknown process 'strauss'; choose one of: cells, poisson, thomas, matern-hardcore"),
        (dict(species=("oak",)), "unknown species 'oak'"),
        (dict(seed=-1), "seed must be an integer with 0 <= seed < 2**63, got -1"),
        (dict(seed=2**63), "seed must be an integer with 0 <= seed < 2**63, got 9223372036854775808"),
        (dict(seed=10**29), "seed must be an integer with 0 <= seed < 2**63, got 1.00000e+29"),
        (dict(density_map="/nonexistent.png"), "density_map image '/nonexistent.png' does not exist"),
    ],
)
def test_bad_config_names_the_value(kwargs, message):
    with pytest.raises(InputError, match=re.escape(message)):
        ForestConfig(**kwargs)


def test_bad_outputs_leave_nothing(tmp_path):
    forest = generate_forest(ForestConfig(size_m=(20.0, 20.0), density_per_m2=0.01))
    with pytest.raises(InputError, match="must end in one of .usda, .usdc, .usd"):
        write_usd(forest, tmp_path / "f.obj")
    with pytest.raises(InputError, match="does not exist"):
        write_usd(forest, tmp_path / "missing" / "f.usda")
    assert list(tmp_path.iterdir()) == []


def test_reading_bad_files(tmp_path):
    with pytest.raises(InputError, match="does not exist"):
        read_tree_table(tmp_path / "nope.usda")
    bad = tmp_path / "bad.usda"
    bad.write_text("#usda 1.0\n(\n this is not usd\n")
    with pytest.raises(InputError, match="cannot open scene"):
        read_tree_table(bad)
    plain = tmp_path / "plain.usda"
    plain.write_text('#usda 1.0\ndef Xform "World" {}\n')
    with pytest.raises(InputError, match="has no forest"):
        read_tree_table(plain)


# -- stages that pull in other files ----------------------------------------------------------------
def _stage_with(path, *, sublayer=None, reference=None, target="/Thing"):
    from pxr import Sdf, UsdUtils

    quiet = UsdUtils.CoalescingDiagnosticDelegate()  # noqa: F841 - USD warns of the broken arc as it is made
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.Cube.Define(stage, "/World/Box")
    if sublayer is not None:
        stage.GetRootLayer().subLayerPaths.append(sublayer)
    if reference is not None:
        stage.DefinePrim("/World/Ref").GetReferences().AddReference(Sdf.Reference(reference, target))
    stage.GetRootLayer().Save()
    return path


@pytest.mark.parametrize(
    "make, message",
    [
        (lambda d: _stage_with(d / "a.usda", sublayer="./missing.usda"),
         r"cannot open scene '.*a\.usda': sublayer './missing\.usda' of layer '.*a\.usda' does not exist$"),
        (lambda d: _stage_with(d / "a.usda", sublayer="./notes.txt"),
         r"sublayer './notes\.txt' of layer '.*a\.usda' is not a USD file \(\.usd, \.usda, \.usdc, \.usdz\)$"),
        (lambda d: _stage_with(d / "a.usda", sublayer="/etc/passwd"), r"sublayer '/etc/passwd' of layer .* is not a USD file"),
        (lambda d: _stage_with(d / "a.usda", sublayer="./broken.usda"),
         r"sublayer './broken\.usda' of layer .* is not a readable USD file \(parse error at line 2\)$"),
        (lambda d: _stage_with(d / "a.usda", reference="./missing.usda"),
         r"reference './missing\.usda' on prim /World/Ref in layer '.*a\.usda' does not exist$"),
        (lambda d: _stage_with(d / "a.usda", reference="./inner.usda", target="/Nope"),
         r"reference './inner\.usda' on prim /World/Ref in layer .* names the prim /Nope, which that file does not have$"),
        (lambda d: _stage_with(d / "outer.usda", sublayer=str(_stage_with(d / "mid.usda", sublayer="gone.usdc"))),
         r"cannot open scene '.*outer\.usda': sublayer 'gone\.usdc' of layer '.*mid\.usda' does not exist$"),
        (lambda d: d / "broken.usda", r"cannot open scene '.*broken\.usda': not a readable USD file \(parse error at line 2\)$"),
        (lambda d: d / "missing.usda", r"scene '.*missing\.usda' does not exist$"),
    ],
)
def test_open_stage_names_what_cannot_be_composed(tmp_path, capfd, make, message):
    from uasim.forestgen.usd import open_stage

    (tmp_path / "notes.txt").write_text("not USD\n")
    (tmp_path / "broken.usda").write_text("#usda 1.0\ngarbage {{\n")
    _stage_with(tmp_path / "inner.usda")
    path = make(tmp_path)
    capfd.readouterr()
    with pytest.raises(InputError, match=message) as err:
        open_stage(path)
    assert "pxrInternal" not in str(err.value) and ".cpp" not in str(err.value)
    for read in (read_tree_table, scene_info, validate_stage):  # every reader opens through open_stage
        with pytest.raises(InputError, match=message):
            read(path)
    assert capfd.readouterr().err == ""  # USD's own warnings are caught, not printed


def test_a_forest_that_cannot_fit_in_memory_is_refused_before_generation(monkeypatch):
    from uasim import memory

    monkeypatch.setattr(memory, "available_bytes", lambda: 2**30)
    config = ForestConfig(size_m=(10000.0, 10000.0), density_per_m2=0.05)
    assert config.expected_trees == pytest.approx(5e6)
    message = (r"^a forest of 10000 m x 10000 m at 0\.05 trees/m\^2 needs about 1\.6 GiB \(5e6 trees\), more than "
               r"the 1 GiB this machine has available; lower size_m or density_per_m2$")
    with pytest.raises(InputError, match=message):
        generate_forest(config)
    assert ForestConfig(size_m=(100.0, 100.0), density_per_m2=0.01).check_memory() == pytest.approx(100 * 350.0)
